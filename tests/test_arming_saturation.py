"""Arming onto sensor offsets, and an offset step while ACTIVE, with every shipped controller.

Real `hilrt run` free runs of the sim driver with realism (random per-leg accelerometer
offsets of 5 mg 1 sigma, sensitivity and k_M spread, actuation latency, sensor noise), the
arming sequence of the shipped rig configs (their `supervisor.calibrate_s` and `ramp_s`, no
shaker running while the offsets are measured), read back from the MCAP log with hilrt's
reader. Requirement: no leg saturates (saturated_mask 0, |current_cmd_a| below the
controller's current limit) while arming, nor after a 10 mg step of one leg's offset while
ACTIVE. And the shipped sim configs (config/bench*.yaml) run as shipped arm that way,
with their shaker starting after ACTIVE: the calibration window is accepted, ACTIVE is
reached, no leg saturates.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from loop_support import run_hilrt, write_config

from hilrt.rt.formats.logread import read_log
from hilrt.rt.formats.ssfile import load_controller
from hilrt.rt.formats.supervisor_codes import ACTIVE, ARMING, CALIBRATING
from hilrt.rt.paths import CONFIG_DIR, CONTROLLERS_DIR

G_MPS2 = 9.80665
OFFSET_SIGMA_MPS2 = 0.005 * G_MPS2
STEP_MPS2 = 0.010 * G_MPS2
AFTER_STEP_S = 1.0
"""Watched after the step: the closed loop's response to it has peaked well before."""
ARMING_CONFIG = CONFIG_DIR / "can-realistic.yaml"
"""The shipped rig config whose arming sequence (calibration window, soft start) is used."""
CONTROLLERS = sorted(CONTROLLERS_DIR.glob("*.yaml"))


def _arming_times() -> tuple[float, float]:
    sup = yaml.safe_load(ARMING_CONFIG.read_text())["supervisor"]
    return float(sup["calibrate_s"]), float(sup["ramp_s"])


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, dict]:
    """One run per controller: arm at tick 0 (calibration, soft start), then a bias step."""
    calibrate_s, ramp_s = _arming_times()
    step_at_s = calibrate_s + ramp_s + 0.2
    out = {}
    for path in CONTROLLERS:
        ctrl = load_controller(path)
        folder = tmp_path_factory.mktemp(path.stem)
        cfg = write_config(
            folder,
            {
                "controller": str(path),
                "loop": {
                    "rate_hz": round(1.0 / ctrl.sample_time_s),
                    "duration_s": step_at_s + AFTER_STEP_S,
                    "free_run": True,
                },
                "realtime": {"priority": None},
                "supervisor": {"start": "armed", "calibrate_s": calibrate_s, "ramp_s": ramp_s},
                "driver": {
                    "excitation": "<delete>",
                    "sensor_noise": {"legs_rms_mps2": 0.005, "payload_rms_mps2": 0.005},
                    "realism": {
                        "seed": 5,
                        "accel_bias_mps2": OFFSET_SIGMA_MPS2,
                        "accel_sensitivity_rel": 0.03,
                        "force_constant_rel": 0.1,
                        "actuation_latency_ticks": 0.25,
                        "accel_bias_step": {
                            "channel": "leg2_accel",
                            "at_s": step_at_s,
                            "step_mps2": STEP_MPS2,
                        },
                    },
                },
            },
        )
        log = folder / "run.mcap"
        done = run_hilrt(str(cfg), "--log", str(log), "--quiet", "--no-live", timeout=300)
        assert done.returncode == 0, done.stderr
        data = read_log(log)
        t = data.ticks[:-1]
        out[path.stem] = {
            "ticks": t,
            "step_tick": round(step_at_s / ctrl.sample_time_s),
            "limit_a": ctrl.saturation.current_limit_a,
            "bias": yaml.safe_load(json.loads(data.run["driver"])["realism_bias_mps2"])[:6],
        }
    return out


def _peak(t, rows) -> tuple[float, int]:
    return float(np.max(np.abs(t["current_cmd_a"][rows]))), int(
        np.count_nonzero(t["saturated_mask"][rows])
    )


@pytest.mark.parametrize("name", [p.stem for p in CONTROLLERS])
def test_arming_onto_random_offsets_saturates_no_leg(runs, name):
    r = runs[name]
    t = r["ticks"]
    assert np.max(np.abs(r["bias"])) > OFFSET_SIGMA_MPS2  # offsets the window must remove
    state = t["supervisor_state"]
    assert (state == CALIBRATING).any() and (state == ACTIVE).any()
    arming = np.arange(len(t)) < r["step_tick"]
    peak_a, saturated = _peak(t, arming)
    assert saturated == 0 and peak_a < r["limit_a"], (name, peak_a, saturated)
    assert np.isin(state[arming], (CALIBRATING, ARMING, ACTIVE)).all()


@pytest.mark.parametrize("name", [p.stem for p in CONTROLLERS])
def test_an_offset_step_while_active_saturates_no_leg(runs, name):
    r = runs[name]
    t = r["ticks"]
    after = np.arange(len(t)) >= r["step_tick"]
    assert (t["supervisor_state"][after][:1] == ACTIVE).all()
    peak_a, saturated = _peak(t, after)
    assert saturated == 0 and peak_a < r["limit_a"], (name, peak_a, saturated)


def test_the_rig_configs_arm_through_calibration_and_a_soft_start():
    for name in ("can.yaml", "can-realistic.yaml"):
        sup = yaml.safe_load(Path(CONFIG_DIR / name).read_text())["supervisor"]
        assert sup["calibrate_s"] > 0 and sup["ramp_s"] > 0, name


SIM_CONFIGS = sorted(CONFIG_DIR.glob("bench*.yaml"))
"""The shipped sim configs, run as shipped (their supervisor and excitation sections)."""
SETTLED_S = 1.0
"""Loop time run after the shipped excitation starts: its ramp and the first sweep cycles."""


@pytest.mark.parametrize("path", SIM_CONFIGS, ids=[p.stem for p in SIM_CONFIGS])
def test_a_shipped_sim_config_arms_as_a_lab_and_saturates_no_leg(path, tmp_path):
    cfg = yaml.safe_load(path.read_text())
    sup, exc = cfg["supervisor"], cfg["driver"]["excitation"]
    active_s = sup["calibrate_s"] + sup["ramp_s"]
    assert sup["start"] == "armed" and sup["calibrate_s"] > 0 and sup["ramp_s"] > 0
    assert exc["start_s"] > active_s  # the shaker starts once the supervisor is ACTIVE
    log = tmp_path / "run.mcap"
    seconds = repr(exc["start_s"] + SETTLED_S)
    done = run_hilrt(
        str(path), "--free-run", "--duration", seconds, "--log", str(log), "--quiet", "--no-live"
    )
    assert done.returncode == 0, done.stderr
    data = read_log(log)
    t = data.ticks[:-1]
    rate_hz = 1e9 / int(data.run["period_ns"])
    state = t["supervisor_state"]
    calibrating = np.flatnonzero(state == CALIBRATING)
    assert calibrating.size == round(sup["calibrate_s"] * rate_hz)  # the window was accepted
    first_active = int(np.argmax(state == ACTIVE))
    assert state[first_active] == ACTIVE and (state[first_active:] == ACTIVE).all()
    assert first_active / rate_hz == pytest.approx(active_s, abs=2.0 / rate_hz)
    k_start = round(exc["start_s"] * rate_hz)
    assert not np.any(t["excitation_mps2"][:k_start]) and np.any(t["excitation_mps2"][k_start:])
    limit_a = load_controller(CONFIG_DIR / cfg["controller"]).saturation.current_limit_a
    peak_a, saturated = _peak(t, slice(None))
    assert saturated == 0 and peak_a < limit_a, (path.name, peak_a, saturated)
