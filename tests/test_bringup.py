"""`hilrt bringup` on the simulated rig of tests/bringup_support.py: one run from the
shipped platform to an armed, verified controller, and each stop path from a prepared
folder (`--from`), each leaving 0 A, finished logs and a report naming the cause.

The stop paths that need no synthesis run the rig at 1 kHz with 0.8 periods of actuation
latency (the CAN loop's nominal, which the 1 kHz controller assumes): five times fewer
ticks per simulated second than 5 kHz, the same steps. The design and the end-to-end run
are at the shipped 5 kHz."""

from __future__ import annotations

import copy
import json
import re
import subprocess
import sys
from pathlib import Path

import bringup_support as rig
import numpy as np
import pytest
import yaml

from hilrt.rt.formats.logread import read_log
from hilrt.rt.formats.ssfile import load_controller, load_plant
from hilrt.rt.paths import CONTROLLERS_DIR, PLANTS_DIR, PLATFORM_FILE

CONTROLLER_1KHZ = CONTROLLERS_DIR / "hinf_1khz.yaml"
SWEEP_S = 120.0
"""The verification sweep: the shortest that resolves the rig's vertical resonance, with room."""
CLI = (sys.executable, "-m", "hilrt.tools.cli.main")
STEPS = ("readiness", "sensors", "identify", "fit", "design", "arm", "verify")


def rig_1khz(folder: Path, driver: dict | None = None, **top) -> Path:
    realism = {"accel_bias_mps2": rig.BIAS_MPS2, "actuation_latency_ticks": 0.8}
    return rig.write_rig(
        folder,
        **({"k_m_factors": top.pop("k_m_factors")} if "k_m_factors" in top else {}),
        controller=str(CONTROLLER_1KHZ),
        loop={"rate_hz": 1000, "duration_s": None, "free_run": True},
        driver={"realism": realism, **(driver or {})},
        **top,
    )


def bringup(config: Path, out: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*CLI, "bringup", str(config), "--out", str(out), "--yes", *args],
        capture_output=True,
        text=True,
        timeout=1500,
    )


def prepared(out: Path, config: Path, steps: dict[str, dict]) -> None:
    """A folder whose state records ``steps`` (name -> artifacts and figures) as done."""
    out.mkdir(parents=True, exist_ok=True)
    state = {
        "format": "hilrt.bringup/1",
        "run_config": str(config.resolve()),
        "steps": {
            name: {"status": "done", "wall_s": 0.0, "cause": "", "artifacts": {}, "figures": {}}
            | rec
            for name, rec in steps.items()
        },
    }
    (out / "bringup.json").write_text(json.dumps(state))


def state(out: Path) -> dict:
    return json.loads((out / "bringup.json").read_text())


def assert_logs_end_at_0_a(out: Path) -> list[Path]:
    """Every log the bring-up wrote is finished and ends with the loop's stop record: 0 A."""
    logs = sorted((out / "logs").glob("*.mcap"))
    assert logs
    for path in logs:
        log = read_log(path)
        assert log.complete, path
        last = log.ticks[-1]
        assert np.all(last["current_cmd_a"] == 0.0), path
    return logs


def assert_stopped(done, out: Path, step: str, code: int, *words: str) -> str:
    assert done.returncode == code, done.stdout + done.stderr
    report = (out / "report.md").read_text()
    number = STEPS.index(step) + 1
    verdict = next(ln for ln in report.splitlines() if ln.startswith("**STOPPED at step"))
    assert verdict.startswith(f"**STOPPED at step {number} "), verdict
    for w in words:
        assert w in verdict, (w, verdict)
    st = state(out)["steps"]
    assert st[step]["status"] == "stopped"
    assert not any(s in st for s in STEPS[number:])  # nothing after the stop ran
    assert not (out / "service.yaml").exists()
    assert re.search(rf"step {number} {step}: stopped in [0-9.]+ s", done.stdout)
    return report


def test_dead_sensor_channel_stops_naming_the_leg(tmp_path):
    stale = {"at_s": 0.0, "channel": "leg3_accel", "kind": "stale", "duration_s": 10.0}
    config = rig_1khz(tmp_path, driver={"faults": [stale]})
    out = tmp_path / "out"
    done = bringup(config, out)
    assert_stopped(done, out, "sensors", 1, "leg 3", "dead")
    (log_path,) = assert_logs_end_at_0_a(out)
    ticks = read_log(log_path).ticks[:-1]
    assert np.all((ticks["valid_mask"].astype(np.uint64) >> np.uint64(2)) & np.uint64(1) == 0)
    assert np.all(ticks["current_cmd_a"] == 0.0)  # DISARMED throughout
    st = state(out)["steps"]
    assert st["readiness"]["status"] == "done"
    offsets = st["sensors"]["figures"]["offsets_mps2"]
    live = [i for i in range(6) if i != 2]  # the calibration-free means are the rig's biases
    np.testing.assert_allclose(np.array(offsets)[live], np.array(rig.BIAS_MPS2)[live], atol=5e-4)


def test_low_coherence_stops_and_says_what_to_change(tmp_path):
    noise = {"legs_rms_mps2": 4.0, "payload_rms_mps2": 0.002, "base_rms_mps2": 0.002}
    sup = {"start": "disarmed", "calibrate_s": 0.5, "ramp_s": 1.0}
    sup["calibration"] = {"max_noise_rms_mps2": 10.0}  # the noisy rig may still arm
    config = rig_1khz(tmp_path, driver={"sensor_noise": noise}, supervisor=sup)
    out = tmp_path / "out"
    prepared(out, config, {"readiness": {}, "sensors": {}})
    done = bringup(config, out, "--from", "identify")
    report = assert_stopped(done, out, "identify", 1, "coherence too low")
    assert "--id-fraction 1" in report and "--id-duration" in report
    assert state(out)["steps"]["identify"]["status"] != "done"  # --from fit is refused
    med = state(out)["steps"]["identify"]["figures"]["coherence_median"]
    assert med < 0.5
    assert_logs_end_at_0_a(out)


def test_a_rig_far_from_the_prior_model_stops_before_the_fit(tmp_path):
    flipped = rig.K_M_FACTORS * np.array([1, -1, 1, 1, 1, 1])  # leg 2's coil wired backwards
    config = rig_1khz(tmp_path, k_m_factors=flipped)
    out = tmp_path / "out"
    prepared(out, config, {"readiness": {}, "sensors": {}})
    done = bringup(config, out, "--from", "identify")
    report = assert_stopped(done, out, "identify", 1, "far from the prior model")
    assert "wiring" in report
    figures = state(out)["steps"]["identify"]["figures"]
    assert figures["coherence_median"] >= 0.5  # well measured, just not the platform file's
    assert figures["prior_fit_percent"] < 40.0
    assert state(out)["steps"]["identify"]["status"] != "done"  # --from fit is refused
    assert_logs_end_at_0_a(out)


def test_saturation_during_identification_stops_at_0_a(tmp_path):
    config = rig_1khz(tmp_path)
    out = tmp_path / "out"
    prepared(out, config, {"readiness": {}, "sensors": {}})
    # closed loop, the run config's controller on, with a shaker far above its design level
    done = bringup(
        config, out, "--from", "identify", "--id-mode", "closed_loop", "--id-base-rms", "4.0"
    )
    report = assert_stopped(done, out, "identify", 3, "saturation during identification")
    (log_path,) = assert_logs_end_at_0_a(out)
    ticks = read_log(log_path).ticks
    mask = np.bitwise_or.reduce(ticks["saturated_mask"].astype(np.uint64))
    clipped = [i + 1 for i in range(6) if int(mask) >> i & 1]
    assert clipped
    verdict = next(ln for ln in report.splitlines() if ln.startswith("**STOPPED"))
    assert ", ".join(f"leg {i}" for i in clipped) in verdict
    first_fault = int(np.argmax(ticks["supervisor_state"] == 5))  # FAULT: 0 A from that tick
    assert first_fault > 0 and np.all(ticks["current_cmd_a"][first_fault:] == 0.0)


@pytest.mark.slow
def test_a_failing_check_stops_before_anything_is_armed(tmp_path):
    config = rig.write_rig(tmp_path)
    data = yaml.safe_load(PLATFORM_FILE.read_text())
    data["requirements"]["gain_margin_up_db"] = 30.0  # beyond the 20 dB the margin scan reaches
    # the paper's weights: a smaller generalized plant, a faster synthesis; fewer draws
    data["synthesis"]["weights"] = copy.deepcopy(data["synthesis"]["paper_weights"])
    data["tolerances"]["samples"] = 8
    platform = tmp_path / "platform.yaml"
    platform.write_text(yaml.safe_dump(data, sort_keys=False))
    out = tmp_path / "out"
    fit = {"platform": str(platform), "rig_plant": str(PLANTS_DIR / "stewart_undamped.yaml")}
    prepared(out, config, {s: {} for s in STEPS[:3]} | {"fit": {"artifacts": fit}})
    done = bringup(config, out, "--from", "design", "--jobs", "2")
    report = assert_stopped(done, out, "design", 1, "gain margin up")
    assert not (out / "design" / "controller.yaml").exists()
    assert not (out / "logs").exists()  # nothing ran
    row = next(
        ln
        for ln in (out / "design" / "check.txt").read_text().splitlines()
        if "uniform gain margin up" in ln
    )
    assert "FAIL" in row and ">= 30 dB" in row
    assert "gain margin up:" in report


def test_loop_response_mismatch_while_arming_stops_at_0_a(tmp_path):
    from hilrt.tools.bringup.arming import predicted_transmissibility

    k_m = load_controller(CONTROLLER_1KHZ).saturation.force_constant_n_per_a
    config = rig_1khz(tmp_path, driver={"force_constant_n_per_a": 2.0 * k_m})
    out = tmp_path / "out"
    fit = {"platform": str(PLATFORM_FILE), "rig_plant": str(PLANTS_DIR / "stewart_undamped.yaml")}
    design = {"artifacts": {"controller": str(CONTROLLER_1KHZ)}}
    design["figures"] = {"nominal_latency_ticks": 0.8, "z_reduction_db": 14.0}
    prepared(
        out, config, {s: {} for s in STEPS[:3]} | {"fit": {"artifacts": fit}, "design": design}
    )
    done = bringup(config, out, "--from", "arm")
    report = assert_stopped(done, out, "arm", 3, "loop-response mismatch")
    logs = assert_logs_end_at_0_a(out)
    scale = float(re.search(r"at output x([0-9.]+)", report).group(1))
    assert [p.name for p in logs][-1] == f"arm_x{scale:g}.mcap"  # stopped at the first mismatch
    # the physics: on the rig (k_M x2 and its spread, per-leg springs) the loop at that
    # scale differs from the model's by more than the tolerance somewhere in the band
    ctrl = load_controller(CONTROLLER_1KHZ)
    from hilrt.tools.bringup.arming import scaled

    f = np.linspace(5.0, 100.0, 400)
    model = predicted_transmissibility(
        load_plant(PLANTS_DIR / "stewart_undamped.yaml"), scaled(ctrl, scale), f, 0.8
    )
    true_plant = load_plant(tmp_path / "rig.yaml")
    actual = predicted_transmissibility(true_plant, scaled(ctrl, 2.0 * scale), f, 0.8)
    assert np.max(np.abs(20 * np.log10(np.abs(actual / model)))) > 2.0


def test_bad_input_is_one_line_and_writes_nothing(tmp_path):
    config = rig_1khz(tmp_path)
    out = tmp_path / "out"
    done = bringup(config, out, "--scales", "0.5,0.25,1")
    assert done.returncode == 2 and not out.exists()
    assert done.stderr.strip().count("\n") == 0 and "--scales" in done.stderr
    done = bringup(config, out, "--from", "arm")
    assert done.returncode == 2 and not out.exists()
    assert "bringup.json" in done.stderr
    asked = subprocess.run(  # no terminal to ask and no --yes
        [*CLI, "bringup", str(config), "--out", str(out)],
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert asked.returncode == 2 and "--yes" in asked.stderr and not out.exists()


def test_help_loads_no_heavy_module():
    code = (
        "import sys\nfrom hilrt.tools.cli.main import main\n"
        "try:\n    main(['bringup', '--help'])\nexcept SystemExit:\n    pass\n"
        "print('heavy' if {'numpy', 'scipy'} & set(sys.modules) else 'light')"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.stdout.strip().endswith("light") and "--from" in done.stdout


@pytest.fixture(scope="module")
def brought_up(tmp_path_factory):
    folder = tmp_path_factory.mktemp("bringup")
    config = rig.write_rig(folder)
    out = folder / "out"
    return folder, out, bringup(config, out, "--jobs", "2", "--sweep-s", str(SWEEP_S))


@pytest.mark.slow
def test_bringup_arms_a_controller_whose_measured_reduction_is_its_prediction(brought_up):
    from hilrt.tools.design.margins import sweep_figures
    from hilrt.tools.design.platform import load_platform
    from hilrt.tools.identification.tolerances import ROUND_TRIP_BOUND

    folder, out, done = brought_up
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr
    for number, step in enumerate(STEPS, 1):
        assert re.search(rf"step {number} {step}: done in [0-9.]+ s", done.stdout), step
    report = (out / "report.md").read_text()
    assert "**ARMED and verified" in report
    v = state(out)["steps"]["verify"]["figures"]
    assert abs(v["measured_z_reduction_db"] - v["predicted_z_reduction_db"]) <= 1.0
    assert v["within"] is True
    # the identification found the rig: k_M per leg within the round-trip bound of the truth
    platform, truth = rig.truth()
    ident = load_platform(out / "identified" / "identified_platform.yaml")
    k_true = platform.force_constant_n_per_a * truth.actuator_gain
    k_ident = ident.force_constant_n_per_a * ident.actuator_gain
    assert np.all(np.abs(k_ident / k_true - 1) < ROUND_TRIP_BOUND["force_constant_rel"])
    # the controller on the TRUE rig predicts what was measured (not only the identified model)
    ctrl = load_controller(out / "design" / "controller.yaml")
    red, rho, _ = sweep_figures(load_plant(folder / "rig.yaml"), ctrl, (5.0, 100.0), 0.0)
    assert rho < 1.0
    assert abs(v["measured_z_reduction_db"] - red) <= 1.0
    # the service's run config loads and runs the new controller
    service = yaml.safe_load((out / "service.yaml").read_text())
    assert Path(service["controller"]) == out / "design" / "controller.yaml"
    assert service["supervisor"]["calibrate_s"] >= 0.5 and service["supervisor"]["ramp_s"] >= 1.0
    assert_logs_end_at_0_a(out)
    for png in ("arm/transmissibility.png", "verify/sweeps.png"):
        assert (out / png).stat().st_size > 10_000


def test_sensor_verdicts_name_stuck_saturated_and_out_of_spec_channels():
    from hilrt.rt.formats.logschema import ALL_VALID_MASK
    from hilrt.tools.bringup.sensors import Spec, channel_stats, judge

    rng = np.random.default_rng(0)
    n = 2000
    ticks = np.zeros(
        n,
        dtype=[
            ("leg_accel_mps2", "f8", 6),
            ("payload_accel_mps2", "f8", 3),
            ("base_accel_mps2", "f8", 3),
            ("valid_mask", "u8"),
        ],
    )
    for name, k in (("leg_accel_mps2", 6), ("payload_accel_mps2", 3), ("base_accel_mps2", 3)):
        ticks[name] = rng.normal(0.0, 0.002, (n, k))
    ticks["valid_mask"] = ALL_VALID_MASK
    ticks["leg_accel_mps2"][:, 1] = 0.0123  # stuck: never changes
    ticks["leg_accel_mps2"][100:110, 3] = 60.0  # beyond the full scale
    ticks["leg_accel_mps2"][:, 5] += 0.8  # offset beyond the calibration bound
    ticks["valid_mask"][5] &= ~np.uint64(1 << 0)  # leg 1: one invalid sample
    spec = Spec(max_offset_mps2=0.5, max_noise_rms_mps2=0.05, full_scale_mps2=49.0)
    chans = judge(channel_stats(ticks), spec)
    problems = {c.label: " ".join(c.problems) for c in chans if c.problems}
    assert set(problems) == {"leg 1", "leg 2", "leg 4", "leg 6"}
    assert problems["leg 1"].startswith("dead: 1 samples")
    assert problems["leg 2"].startswith("stuck")
    assert "saturated" in problems["leg 4"] and "noise" in problems["leg 4"]
    assert problems["leg 6"].startswith("offset +0.8")
    assert chans[5].offset_mps2 == pytest.approx(np.mean(ticks["leg_accel_mps2"][:, 5]))
    assert chans[0].noise_rms_mps2 == pytest.approx(
        np.std(np.delete(ticks["leg_accel_mps2"][:, 0], 5))
    )
    # with no channel moving (a noise-free simulation) nothing is called stuck
    quiet = ticks.copy()
    quiet["valid_mask"] = ALL_VALID_MASK
    for name in ("leg_accel_mps2", "payload_accel_mps2", "base_accel_mps2"):
        quiet[name] = 0.0
    assert not any(c.problems for c in judge(channel_stats(quiet), spec))


def test_on_a_terminal_it_asks_before_driving_the_legs(tmp_path):
    import os
    import pty

    config = rig_1khz(tmp_path)
    out = tmp_path / "out"
    master, slave = pty.openpty()
    try:
        os.write(master, b"n\n")  # the answer to the first question: no
        done = subprocess.run(
            [*CLI, "bringup", str(config), "--out", str(out)],
            stdin=slave,
            capture_output=True,
            text=True,
            timeout=300,
        )
    finally:
        os.close(master)
        os.close(slave)
    assert "drives the legs" in done.stdout and "Go on? [y/N]" in done.stdout
    assert_stopped(done, out, "identify", 1, "declined at the prompt")
    st = state(out)["steps"]
    assert st["readiness"]["status"] == st["sensors"]["status"] == "done"  # asked nothing
    assert [p.name for p in assert_logs_end_at_0_a(out)] == ["sensors.mcap"]
