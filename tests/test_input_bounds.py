"""Bounds on every number, the controller's tick cost, and the inputs that could hang or
crash: each refused with one exit-2 line naming the file and the field, nothing written."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml
from loop_support import CONTROLLER_5KHZ, REPO, run_hilrt, write_config

from hilrt.rt.errors import InputError
from hilrt.rt.formats.channels import CONTROLLER_INPUTS, CONTROLLER_OUTPUTS
from hilrt.rt.formats.runconfig import load_run_config
from hilrt.rt.formats.ssfile import (
    TICK_MACS_PER_S,
    TICK_SHARE,
    load_controller,
    parse_controller,
)
from hilrt.rt.formats.yamlio import atomic_write_text, load_yaml_mapping, parse_yaml
from hilrt.rt.validate import MAX_DURATION_S, number

HUGE = 1e308

# (run-config changes, the field the error must name)
RUN_FIELDS = [
    ({"loop": {"duration_s": HUGE}}, "loop.duration_s"),
    ({"loop": {"overrun": {"grace_s": HUGE}}}, "loop.overrun.grace_s"),
    ({"supervisor": {"ramp_s": HUGE}}, "supervisor.ramp_s"),
    ({"supervisor": {"stop_ramp_s": HUGE}}, "supervisor.stop_ramp_s"),
    ({"supervisor": {"calibrate_s": HUGE}}, "supervisor.calibrate_s"),
    ({"supervisor": {"limits": {"sensor_loss_s": HUGE}}}, "supervisor.limits.sensor_loss_s"),
    ({"supervisor": {"limits": {"saturation_s": HUGE}}}, "supervisor.limits.saturation_s"),
    ({"supervisor": {"limits": {"state_norm_max": HUGE}}}, "supervisor.limits.state_norm_max"),
    ({"log": {"min_free_mb": HUGE}}, "log.min_free_mb"),
    ({"log": {"rotate_mb": HUGE}}, "log.rotate_mb"),
]


@pytest.mark.parametrize(("changes", "field"), RUN_FIELDS, ids=[f for _, f in RUN_FIELDS])
def test_huge_finite_numbers_in_the_run_config_are_refused_naming_the_field(
    tmp_path, changes, field
):
    with pytest.raises(InputError) as err:
        load_run_config(write_config(tmp_path, changes))
    assert err.value.field == field and "\n" not in str(err.value)
    assert "1e+308" in str(err.value)


@pytest.mark.parametrize(
    ("entry", "field"),
    [
        ({"at_s": HUGE, "channel": 0, "kind": "nan"}, "driver.faults[0].at_s"),
        (
            {"at_s": 0.1, "channel": 0, "kind": "nan", "duration_s": HUGE},
            "driver.faults[0].duration_s",
        ),
    ],
)
def test_huge_fault_times_are_refused_at_prepare(tmp_path, entry, field):
    from hilrt.rt.core.prepare import prepare

    cfg = load_run_config(write_config(tmp_path, {"driver": {"faults": [entry]}}))
    with pytest.raises(InputError) as err:
        prepare(cfg)
    assert err.value.field == field


def test_the_longest_duration_fits_the_int64_ns_clock(tmp_path):
    cfg = load_run_config(write_config(tmp_path, {"loop": {"duration_s": MAX_DURATION_S}}))
    deadline_ns = time.monotonic_ns() + int(cfg.duration_s * 1e9)
    assert deadline_ns < np.iinfo(np.int64).max
    with pytest.raises(InputError, match=r"loop\.duration_s"):
        load_run_config(write_config(tmp_path, {"loop": {"duration_s": MAX_DURATION_S * 1.01}}))


def test_unit_bounds_follow_the_field_suffix():
    assert number(1e4, "f", "x.amplitude_mps2") == 1e4
    for field, value in (("x.amplitude_mps2", 1.01e4), ("x.rate_hz", 2e9), ("x.size_mb", 2e9)):
        with pytest.raises(InputError, match=field.replace(".", r"\.")):
            number(value, "f", field)
    assert number(1e12, "f", "x.slew_a_per_ms") == 1e12  # a compound unit: the general bound
    with pytest.raises(InputError, match="an integer of about 5001 digits"):
        number(10**5000, "f", "x.count")


def test_refused_duration_from_the_command_line_writes_no_log(tmp_path):
    cfg = write_config(tmp_path, {"loop": {"duration_s": HUGE}})
    log = tmp_path / "run.mcap"
    done = run_hilrt(str(cfg), "--free-run", "--no-live", "--log", str(log))
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "loop.duration_s" in lines[0] and str(cfg) in lines[0]
    assert not log.exists()


# ---------------------------------------------------------------- YAML


def test_duplicate_keys_are_refused_with_both_lines(tmp_path):
    path = tmp_path / "run.yaml"
    path.write_text("format: hilrt.run/1\nloop:\n  rate_hz: 5000\n  rate_hz: 1000\n")
    with pytest.raises(InputError) as err:
        load_run_config(path)
    assert str(err.value) == (
        f"{path}: line 4: malformed YAML: duplicate key 'rate_hz' (first at line 3)"
    )


@pytest.mark.parametrize("literal", ["9" * 5000, "-" + "1" * 4400, "0x" + "f" * 5000])
def test_a_huge_integer_is_refused_naming_the_field(tmp_path, literal):
    path = write_config(tmp_path, {"loop": {"sensor_stop_after": 12345}})
    path.write_text(path.read_text().replace("12345", literal))
    with pytest.raises(InputError) as err:
        load_run_config(path)
    assert err.value.field == "loop.sensor_stop_after"
    assert "digits" in str(err.value) and len(str(err.value)) < 400


def test_the_fast_number_path_gives_the_values_of_the_full_resolver():
    text = "a: [1, 2.5, -3.0e-3, 012, 0x1f, 1_000, .inf, +7, 0, 1:30, 09, 1., .5, x, null, 1e3]"
    got = parse_yaml(text, "f")["a"]
    assert got[:13] == [1, 2.5, -0.003, 10, 31, 1000, float("inf"), 7, 0, 90, 9.0, 1.0, 0.5]
    assert got[13:] == ["x", None, 1000.0]
    big = [[float(v) for v in row] for row in np.random.default_rng(0).standard_normal((4, 5))]
    assert parse_yaml(yaml.safe_dump({"m": big}), "f")["m"] == big


def test_a_fifo_as_run_config_is_refused_without_waiting(tmp_path):
    fifo = tmp_path / "run.yaml"
    os.mkfifo(fifo)
    done = subprocess.run(
        [sys.executable, "-m", "hilrt.tools.cli.main", "run", str(fifo), "--no-live"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].endswith(
        f"{fifo}: is a pipe, socket or device, not a regular file"
    )


def test_a_path_too_long_is_one_line(tmp_path):
    long_path = str(tmp_path / ("c" * 5000 + ".yaml"))
    with pytest.raises(InputError) as err:
        load_yaml_mapping(long_path)
    assert "File name too long" in str(err.value) and len(str(err.value)) < 400
    from hilrt.rt.core.prepare import prepare

    cfg = load_run_config(write_config(tmp_path, {"controller": long_path}))
    with pytest.raises(InputError, match="File name too long"):
        prepare(cfg)


def test_atomic_writes_follow_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "a.yaml", "x: 1\n")
        os.umask(0o077)
        atomic_write_text(tmp_path / "b.yaml", "x: 1\n")
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(tmp_path / "a.yaml").st_mode) == 0o644
    assert stat.S_IMODE(os.stat(tmp_path / "b.yaml").st_mode) == 0o600
    os.chmod(tmp_path / "a.yaml", 0o640)
    atomic_write_text(tmp_path / "a.yaml", "x: 2\n")  # a replaced file keeps its mode
    assert stat.S_IMODE(os.stat(tmp_path / "a.yaml").st_mode) == 0o640


# ---------------------------------------------------------------- controller cost


def _controller(n: int, ts: float) -> dict:
    base = load_yaml_mapping(CONTROLLER_5KHZ)
    a = np.diag(np.full(n, 0.5))
    return {
        **base,
        "sample_time_s": ts,
        "A": a.tolist(),
        "B": np.full((n, len(CONTROLLER_INPUTS)), 1e-3).tolist(),
        "C": np.full((len(CONTROLLER_OUTPUTS), n), 1e-3).tolist(),
    }


def test_an_order_1200_controller_at_5khz_is_refused_before_its_eigenvalues(monkeypatch):
    def no_eig(_a):
        raise AssertionError("the cost check must come first")

    monkeypatch.setattr(np.linalg, "eigvals", no_eig)
    with pytest.raises(InputError) as err:
        parse_controller(_controller(1200, 2e-4), "big.yaml")
    text = str(err.value)
    macs = (1200 + 6) * (1200 + 6)
    assert err.value.field == "A" and "order 1200" in text
    assert f"{macs:.3g} multiply-adds" in text
    assert f"{macs / TICK_MACS_PER_S * 1e6:.3g} us" in text
    assert f"({TICK_SHARE * 200:.4g} us)" in text


def test_the_shipped_controllers_are_far_within_the_budget():
    from hilrt.rt.formats.ssfile import tick_cost

    for rate in ("1", "5", "10"):
        cf = load_controller(REPO / "config" / "controllers" / f"hinf_{rate}khz.yaml")
        cost = tick_cost(cf.n_states, cf.sample_time_s)
        assert cost.estimate_s * 10 < cost.budget_s
        assert cost.multiply_adds == (cf.n_states + 6) ** 2


def test_huge_matrix_entries_are_refused_by_run_and_check(tmp_path):
    data = load_yaml_mapping(CONTROLLER_5KHZ)
    data["B"][0][0] = 1e200
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(data))
    done = subprocess.run(
        [sys.executable, "-m", "hilrt.tools.cli.main", "check", str(path), "--no-robustness"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 2, done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and "B[0][0]" in done.stderr


def test_synth_refuses_a_rate_the_loop_cannot_run():
    done = subprocess.run(
        [sys.executable, "-m", "hilrt.tools.cli.main", "synth", "--rate", "1e308"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2 and "--rate" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1


def test_a_legs_list_is_named_as_the_wrong_type(tmp_path):
    from hilrt.rt.paths import PLATFORM_FILE
    from hilrt.tools.design.platform import parse_platform

    data = load_yaml_mapping(PLATFORM_FILE)
    data["legs"] = [1, 2]
    with pytest.raises(InputError, match="legs: must be a mapping of its fields, got a list"):
        parse_platform(data, "platform.yaml")


def test_an_excitation_amplitude_beyond_any_accelerometer_is_refused(tmp_path):
    cfg = load_run_config(
        write_config(
            tmp_path,
            {
                "driver": {
                    "excitation": {"type": "sine", "frequency_hz": 10, "amplitude_mps2": HUGE}
                }
            },
        )
    )
    from hilrt.rt.core.prepare import prepare

    with pytest.raises(InputError, match="amplitude_mps2"):
        prepare(cfg)
