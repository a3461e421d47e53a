"""Sensor offsets at arm time (the supervisor's CALIBRATING state): a real
`hilrt run` on the simulated plant with biased leg accelerometers. The offsets the loop logs
are the mean of the raw readings it logged over the 0 A window (computed here from the
file), they are subtracted from every reading afterwards, and offsets beyond the bound refuse
arming."""

from __future__ import annotations

import numpy as np
from loop_support import run_hilrt

from hilrt.rt.formats.supervisor_codes import ACTIVE, ARMING, CALIBRATING, DISARMED

RATE_HZ = 5000


def _run(run_config, tmp_path, read_log, max_offset_mps2: float):
    cfg = run_config(
        {
            "loop": {"duration_s": 0.6, "free_run": True},
            "realtime": {"priority": None},
            "supervisor": {
                "start": "armed",
                "calibrate_s": 0.1,
                "ramp_s": 0.1,
                "calibration": {"max_offset_mps2": max_offset_mps2},
            },
            "driver": {
                "excitation": "<delete>",
                "realism": {"seed": 3, "accel_bias_mps2": 0.05},
            },
        }
    )
    log = tmp_path / "run.mcap"
    done = run_hilrt(str(cfg), "--log", str(log), "--quiet")
    assert done.returncode == 0, done.stderr
    return done, read_log(log)


def test_offsets_are_measured_at_zero_current_logged_and_subtracted(run_config, tmp_path, read_log):
    done, data = _run(run_config, tmp_path, read_log, max_offset_mps2=0.5)
    assert done.returncode == 0, done.stderr
    t = {k: v[:-1] for k, v in data["ticks"].items()}  # without the stop record
    state, leg, cur = t["supervisor_state"], t["leg_accel_mps2"], t["current_cmd_a"]
    window = state == CALIBRATING
    assert window.sum() == round(0.1 * RATE_HZ)
    assert not cur[window].any()  # 0 A while measuring
    raw_mean = leg[window].mean(axis=0)
    assert np.abs(raw_mean).max() > 1e-3  # the bias is there to measure
    logged = {e["iarg"]: e["farg"] for e in data["events"] if e.get("event") == "sensor_offset"}
    assert sorted(logged) == [1, 2, 3, 4, 5, 6]
    np.testing.assert_allclose([logged[j] for j in range(1, 7)], raw_mean, rtol=0, atol=1e-12)
    # afterwards the readings are offset-free: the plant is at rest and barely moved
    after = np.isin(state, (ARMING, ACTIVE))
    assert after.sum() > 0.3 * RATE_HZ
    assert np.abs(leg[after]).max() < 0.05 * np.abs(raw_mean).max()


def test_an_offset_beyond_the_bound_refuses_arming(run_config, tmp_path, read_log):
    done, data = _run(run_config, tmp_path, read_log, max_offset_mps2=1e-3)
    assert done.returncode == 0, done.stderr
    state, cur = data["ticks"]["supervisor_state"], data["ticks"]["current_cmd_a"]
    assert (state == CALIBRATING).any() and state[-2] == DISARMED
    assert not np.isin(state, (ARMING, ACTIVE)).any()
    assert not cur.any()
    assert "calibration refused arming" in done.stderr
    msgs = [e["message"] for e in data["events"] if e.get("event") == "supervisor"]
    assert any("calibration_bad" in m for m in msgs), msgs
