"""`hilrt identify` round trip (issue 14): a simulated rig perturbed from platform.yaml
(tests/identify_support.py) is identified from a free-running loop with the test signal,
open and closed loop; the recovered parameters are checked against the perturbation.

CI runs 13 s of 5 kHz per mode (about 10 s of loop and 10 s of identify each on this
machine), not the issue's 60 s: benchmarks/bench_identify.py runs and times the 60 s case.
"""

from __future__ import annotations

import subprocess
import sys

import identify_support as rig
import numpy as np
import pytest
import yaml

from hilrt.rt.formats import testsignal
from hilrt.rt.formats.logread import read_log
from hilrt.rt.formats.ssfile import load_controller
from hilrt.rt.paths import CONTROLLERS_DIR
from hilrt.tools.platform import load_platform

DURATION_S = 13.0
AMPLITUDE_N = {"open_loop": 1.5, "closed_loop": 1.0}


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ident")
    return {
        mode: rig.run(folder, mode, DURATION_S, AMPLITUDE_N[mode])
        for mode in ("open_loop", "closed_loop")
    }


def identify_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hilrt.tools.cli", "identify", *args],
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_the_loop_records_the_test_force_it_adds(logs):
    for mode, path in logs.items():
        log = read_log(path)
        t = log.ticks[:-1]
        run = yaml.safe_load(log.attachment("run_config.yaml"))
        tf = testsignal.from_run_mapping(run, float(log.run["rate_hz"]))
        expect = tf.generate(len(t)) * t["output_scale"][:, None]
        assert np.array_equal(t["test_force_n"], expect), mode
        active = t["output_scale"] > 0
        if mode == "open_loop":  # the controller is not run: the test force alone
            assert np.array_equal(t["force_cmd_n"], t["test_force_n"])
        else:
            assert np.max(np.abs(t["force_cmd_n"][active] - t["test_force_n"][active])) > 0.01
        k_m = load_controller(CONTROLLERS_DIR / "hinf_5khz.yaml").saturation.force_constant_n_per_a
        assert np.allclose(t["current_cmd_a"], t["force_cmd_n"] / k_m)  # never saturated
        assert t["saturated_mask"].max() == 0


@pytest.mark.parametrize("mode", ["open_loop", "closed_loop"])
def test_round_trip_recovers_the_perturbed_rig(logs, mode, tmp_path):
    platform, truth, _ = rig.perturbed_rig()
    out = tmp_path / "out"
    done = identify_cli(str(logs[mode]), "--out", str(out))
    assert done.returncode == 0, done.stderr
    ident = load_platform(out / "identified_platform.yaml")  # parses as a platform
    legs = yaml.safe_load((out / "identified_platform.yaml").read_text())["provenance"][
        "identified"
    ]["legs"]
    k = np.array(legs["stiffness_n_per_m"])
    k_m = np.array(legs["force_constant_n_per_a"])
    s = np.array(legs["accelerometer_sensitivity"])
    assert np.all(np.abs(k / truth.stiffness_n_per_m - 1) < 0.03), k
    assert np.all(np.abs(k_m / (platform.force_constant_n_per_a * truth.actuator_gain) - 1) < 0.03)
    assert np.all(np.abs(s / truth.sensitivity - 1) < 0.03), s
    assert np.linalg.norm(ident.payload_com_m - truth.payload_com_m) < 1e-3
    assert "IDENTIFIED from" in (out / "identified_platform.yaml").read_text()
    report = (out / "report.md").read_text()
    assert "sampled closed loop stable" in report
    assert "`hilrt check` on the identified plant: the controller" in report
    rows = (out / "frf.csv").read_text().splitlines()
    assert len(rows) > 1 + 6 * 7 * 50
    for name in ("bode_forces_magnitude", "bode_forces_phase", "coherence"):
        assert (out / f"{name}.png").stat().st_size > 10_000


def _decimated_copy(src, dst):
    """The log with every other tick dropped (a wrong rate for its metadata)."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(src, "rb") as f, open(dst, "wb") as g:
        r = make_reader(f)
        w = Writer(g)
        w.start()
        ids = {}
        for schema, channel, message in r.iter_messages():
            if channel.id not in ids:
                sid = w.register_schema(schema.name, schema.encoding, schema.data)
                ids[channel.id] = w.register_channel(
                    channel.topic, channel.message_encoding, sid, dict(channel.metadata)
                )
            if channel.topic == "/hilrt/tick" and message.sequence % 2:
                continue
            w.add_message(ids[channel.id], message.log_time, message.data, message.publish_time)
        for a in r.iter_attachments():
            w.add_attachment(a.log_time, a.create_time, a.name, a.media_type, a.data)
        for m in r.iter_metadata():
            w.add_metadata(m.name, dict(m.metadata))
        w.finish()


def _short_run(folder, changes):
    import yaml as _yaml

    from hilrt.rt.session import execute, load_config

    path = rig.run_config(folder, "open_loop", 3.0, 1.0)
    data = _yaml.safe_load(path.read_text())
    for key, value in changes.items():
        section, _, sub = key.partition(".")
        if value is None:
            data[section].pop(sub) if sub else data.pop(section)
        elif sub:
            data[section][sub] = value
        else:
            data[section] = value
    path.write_text(_yaml.safe_dump(data))
    execute(load_config(str(path)), status=False)
    return folder / "id-open_loop.mcap"


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("no_test", "no identification test signal"),
        ("short", "too short"),
        ("rate", "wrong rate"),
        ("coherence", "coherence too low"),
    ],
)
def test_bad_inputs_exit_2_with_one_line(logs, tmp_path, case, message):
    if case == "no_test":
        log = _short_run(tmp_path, {"identification": None, "loop.duration_s": 1.0})
    elif case == "short":
        log = _short_run(tmp_path, {})
    elif case == "rate":
        log = tmp_path / "decimated.mcap"
        _decimated_copy(logs["open_loop"], log)
    else:
        log = _short_run(
            tmp_path,
            {
                "loop.duration_s": 5.0,
                "identification.period_s": 1.0,
                "driver.excitation": {"type": "none"},
                "driver.sensor_noise": {"legs_rms_mps2": 0.5},
                "identification.amplitude_n": 0.01,
            },
        )
    done = identify_cli(str(log), "--out", str(tmp_path / "out"))
    assert done.returncode == 2, done.stdout + done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], done.stderr
    assert str(log) in lines[0]
    assert not (tmp_path / "out").exists()  # nothing written
