"""`hilrt identify` round trip: a simulated rig perturbed from platform.yaml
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

from hilrt.rt.formats.logread import read_log
from hilrt.rt.formats.ssfile import load_controller
from hilrt.rt.paths import CONTROLLERS_DIR, PLATFORM_FILE
from hilrt.rt.signals import testsignal
from hilrt.tools.design.margins import parse_requirements, parse_tolerances
from hilrt.tools.design.platform import load_platform
from hilrt.tools.identification.tolerances import ROUND_TRIP_BOUND

DURATION_S = 13.0
STEPPED_STEPS, STEPPED_DWELL_S = 10, 1.0
"""60 s at 1 kHz; each dwell is 4 decay times of the resonance (docs/identification.md)."""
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
        [sys.executable, "-m", "hilrt.tools.cli.main", "identify", *args],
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
    text = (out / "identified_platform.yaml").read_text()
    ident = load_platform(out / "identified_platform.yaml")  # hilrt.platform/3, per leg
    b = ROUND_TRIP_BOUND
    k_m_true = platform.force_constant_n_per_a * truth.actuator_gain
    k_m = ident.force_constant_n_per_a * ident.actuator_gain
    assert np.all(
        np.abs(ident.leg_stiffnesses / truth.stiffness_n_per_m - 1) < b["leg_stiffness_rel"]
    )
    assert np.all(np.abs(k_m / k_m_true - 1) < b["force_constant_rel"]), k_m
    assert np.all(
        np.abs(ident.accel_sensitivity / truth.sensitivity - 1) < b["accel_sensitivity_rel"]
    )
    damping = ident.damping_n_s_per_m["undamped"]
    assert abs(damping / truth.damping_n_s_per_m - 1) < b["damping_rel"]
    assert np.linalg.norm(ident.payload_com_m - truth.payload_com_m) < b["payload_com_m"]
    assert "IDENTIFIED from" in text
    # the model of the identified file is the rig: its plant is the sim's (per-leg) plant
    from hilrt.tools.design.stewart import build_plant, for_controller_k_m
    from hilrt.tools.identification.rigmodel import rig_plant

    _, seen, r = for_controller_k_m(
        ident, build_plant(ident, "undamped"), platform.force_constant_n_per_a
    )
    sim = rig_plant(platform, truth, "truth", {})
    assert r == pytest.approx(np.mean(k_m) / platform.force_constant_n_per_a)
    bound = b["leg_stiffness_rel"] + b["force_constant_rel"]  # DC: stroke_i / force_i = g_i / k_i
    np.testing.assert_allclose(
        np.diag(dc_compliance(seen)), np.diag(dc_compliance(sim)), rtol=bound
    )
    # identified parameters get the identified tolerances, the rest keeps the prior's
    tol = parse_tolerances(yaml.safe_load(text), "identified")
    prior = parse_tolerances(yaml.safe_load(PLATFORM_FILE.read_text()), "prior")
    assert tol.payload_mass_rel == prior.payload_mass_rel
    assert tol.latency_spread_ticks == prior.latency_spread_ticks
    if tol.force_constant_rel != prior.force_constant_rel:  # the fit is demonstrated
        assert b["force_constant_rel"] <= tol.force_constant_rel < prior.force_constant_rel
        assert b["leg_stiffness_rel"] <= tol.leg_stiffness_rel < prior.leg_stiffness_rel
        assert b["payload_com_m"] <= tol.payload_com_m < prior.payload_com_m
        assert "IDENTIFIED: max(round-trip bound" in text
    report = (out / "report.md").read_text()
    assert "sampled closed loop stable" in report
    assert "## Tolerance set for the re-design" in report
    verdict = [ln for ln in report.splitlines() if "(the identified plant and tolerance set)" in ln]
    assert len(verdict) == 1 and ("meets every" in verdict[0] or "MISSES" in verdict[0])
    rows = (out / "frf.csv").read_text().splitlines()
    assert len(rows) > 1 + 6 * 7 * 50
    for name in ("bode_forces_magnitude", "bode_forces_phase", "coherence"):
        assert (out / f"{name}.png").stat().st_size > 10_000


def test_no_check_skips_the_controller_check(logs, tmp_path):
    """--no-check: the identification as without it, the report says the check was skipped."""
    out = tmp_path / "out"
    done = identify_cli(str(logs["open_loop"]), "--out", str(out), "--no-check")
    assert done.returncode == 0, done.stderr
    report = (out / "report.md").read_text()
    assert "skipped (--no-check)" in report and "skipped (--no-check)" in done.stdout
    assert "(the identified plant and tolerance set)" not in report
    assert "sampled closed loop" not in report
    assert load_platform(out / "identified_platform.yaml").leg_stiffnesses.shape == (6,)


def dc_compliance(plant) -> np.ndarray:
    """Static leg stroke per commanded leg force (6x6, m/N) of a continuous plant."""
    from hilrt.rt.core.sampled import FORCE_SLICE
    from hilrt.rt.formats.channels import LEG_STROKE, PLANT_OUTPUTS, index_of

    st = index_of(PLANT_OUTPUTS, LEG_STROKE)
    return plant.D[st, FORCE_SLICE] - plant.C[st] @ np.linalg.solve(
        plant.A, plant.B[:, FORCE_SLICE]
    )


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

    from hilrt.rt.run.session import execute, load_config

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


def _figure(table: str, label: str) -> list[float]:
    """The numbers on the `hilrt check` table's row starting with ``label``."""
    import re

    row = next(ln for ln in table.splitlines() if ln.strip().startswith(label))
    return [float(v) for v in re.findall(r"-?\d+\.\d+", row)]


@pytest.mark.slow
def test_redesign_on_the_identified_rig_predicts_the_true_rig(logs, tmp_path):
    """identify -> synth --platform identified -> hilrt check on the TRUE perturbed plant:
    the design's own margins (on the identified plant and tolerance set, in the controller's
    provenance) predict every figure `hilrt check` finds on the true rig, and the verdict
    per requirement found on the true rig is the one predicted (the synth runs with
    --accept-failures so that a miss shows here, named, instead of as no controller; with
    the current-weighted W_u a redesign on this rig misses the z design target and, by
    1 mA, the offset step: docs/model.md)."""
    out = tmp_path / "out"
    done = identify_cli(str(logs["closed_loop"]), "--out", str(out))
    assert done.returncode == 0, done.stderr
    synth, check, ctrl = rig.redesign_and_check(out, tmp_path)
    assert synth.returncode == 0, synth.stderr
    assert check.returncode in (0, 1), check.stderr
    predicted = load_controller(ctrl).provenance["margins"]
    table = check.stdout
    z, p5, gm = (
        _figure(table, "z reduction vs")[0],
        _figure(table, "z reduction p5")[0],
        _figure(table, "uniform gain margin up")[0],
    )
    tol_db = 0.3  # the identified parameters' errors (< 3 %) move these by about 0.1 dB
    assert z == pytest.approx(predicted["z_reduction_db"], abs=tol_db)
    assert p5 == pytest.approx(predicted["robustness"]["z_reduction_p5_db"], abs=tol_db)
    assert gm == pytest.approx(predicted["gain_up_db"], abs=tol_db)
    stable_pct = _figure(table, "tolerance set stable")[0]
    assert stable_pct == pytest.approx(100 * predicted["robustness"]["stable_fraction"], abs=2.0)
    missed = {
        ln.split("requirement missed: ")[1].split(":")[0]
        for ln in check.stderr.splitlines()
        if "requirement missed" in ln
    }
    req = parse_requirements(yaml.safe_load(PLATFORM_FILE.read_text()), "prior")
    targets = (
        (z, req.z_reduction_design_target_db),
        (p5, req.z_reduction_p5_design_target_db),
        (gm, req.gain_margin_up_db),
    )
    near = any(abs(a - b) < tol_db for a, b in targets)
    if not near:  # same verdict per requirement, predicted and found
        assert missed == {f.split(":")[0] for f in predicted["failures"]}, check.stderr
    assert check.returncode == (1 if missed else 0)


def test_identification_over_can_at_1khz(tmp_path):
    """config/can.yaml's 1 kHz CAN loop against the CAN rig simulator (virtual bus, virtual
    time: tests/identify_support.can_run): the logged test force is what the rig applied,
    and `hilrt identify` recovers the rig from that log."""
    platform, truth, _ = rig.perturbed_rig()
    log_path, applied = rig.can_run(tmp_path, 12.0, 1.0, f"hilrt-id-{tmp_path.name}")
    log = read_log(log_path)
    t = log.ticks[:-1]
    assert int(log.run["rate_hz"]) == 1000 and not np.any(t["fault_code"])
    run = yaml.safe_load(log.attachment("run_config.yaml"))
    expect = testsignal.from_run_mapping(run, 1000.0).generate(len(t)) * t["output_scale"][:, None]
    assert np.array_equal(t["test_force_n"], expect)
    k_m = load_controller(CONTROLLERS_DIR / "hinf_1khz.yaml").saturation.force_constant_n_per_a
    assert np.allclose(t["current_cmd_a"], t["test_force_n"] / k_m)  # open loop, unsaturated
    # the rig applies at SYNC k what tick k-1 commanded, in the DBC's 2e-5 A steps
    assert np.max(np.abs(applied[1 : len(t)] - t["current_cmd_a"][:-1])) <= 1e-5 + 1e-12
    out = tmp_path / "out"
    done = identify_cli(str(log_path), "--out", str(out))
    assert done.returncode == 0, done.stderr
    ident = load_platform(out / "identified_platform.yaml")
    b = ROUND_TRIP_BOUND
    assert np.all(
        np.abs(ident.leg_stiffnesses / truth.stiffness_n_per_m - 1) < b["leg_stiffness_rel"]
    )
    k_m_id = ident.force_constant_n_per_a * ident.actuator_gain
    k_m_true = platform.force_constant_n_per_a * truth.actuator_gain
    assert np.all(np.abs(k_m_id / k_m_true - 1) < b["force_constant_rel"])


def test_stepped_sine_through_identify(tmp_path):
    """A stepped sine (one leg at a time) is estimated on its stepped lines only."""
    truth = rig.perturbed_rig()[1]
    log_path = rig.stepped_sine_run(tmp_path, STEPPED_STEPS, STEPPED_DWELL_S)
    out = tmp_path / "out"
    done = identify_cli(str(log_path), "--out", str(out))
    assert done.returncode == 0, done.stderr
    freqs = testsignal.stepped_frequencies_hz(
        testsignal.parse_identification(
            yaml.safe_load(read_log(log_path).attachment("run_config.yaml"))["identification"],
            None,
            1000.0,
        )
    )
    bands = {float(r.split(",")[0]) for r in (out / "frf.csv").read_text().splitlines()[1:]}
    assert bands == {round(float(f), 4) for f in np.unique(freqs)}
    ident = load_platform(out / "identified_platform.yaml")
    err = np.abs(ident.leg_stiffnesses / truth.stiffness_n_per_m - 1)
    assert np.all(err < ROUND_TRIP_BOUND["leg_stiffness_rel"]), err
    k_m = ident.force_constant_n_per_a * ident.actuator_gain
    k_m_true = rig.load_platform(rig.PLATFORM_FILE).force_constant_n_per_a * truth.actuator_gain
    assert np.all(np.abs(k_m / k_m_true - 1) < ROUND_TRIP_BOUND["force_constant_rel"]), k_m
