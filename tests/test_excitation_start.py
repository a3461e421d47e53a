"""A sweep that starts after arming (``excitation.start_s``) analyses as one from tick 0.

Two real `hilrt run` free runs of the sim driver (the bench demo's plant and 5 kHz
controller, sensor noise on), with the same 10 s sweep: one armed at tick 0 with the
shaker running from tick 0, one armed as a lab arms (offset calibration at 0 A, soft
start, ACTIVE at 1.5 s) with the sweep starting at 2 s. `hilrt analyze` of both logs must
give the same table: the analysis reads the start from the log's run config.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from loop_support import run_hilrt, write_config

from hilrt.rt.formats.logread import read_log
from hilrt.rt.formats.supervisor_codes import ACTIVE
from hilrt.tools.cli.main import main

SWEEP = {"type": "sweep", "f0_hz": 5, "f1_hz": 100, "law": "log", "duration_s": 10, "axis": "z"}
NOISE = {"legs_rms_mps2": 0.005, "payload_rms_mps2": 0.005}
START_S = 2.0
CALIBRATE_S, RAMP_S = 0.5, 1.0
TAIL_S = 0.5


def _run(folder: Path, changes: dict) -> tuple[Path, Path]:
    cfg = write_config(folder, changes)
    log = folder / "run.mcap"
    done = run_hilrt(str(cfg), "--log", str(log), "--quiet", "--no-live", timeout=600)
    assert done.returncode == 0, done.stderr
    out = folder / "analysis"
    assert main(["analyze", str(log), "--out", str(out), "--no-progress"]) == 0
    return log, out


def _csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    common = {"realtime": {"priority": None}}
    from_tick0 = _run(
        tmp_path_factory.mktemp("tick0"),
        {
            **common,
            "loop": {"duration_s": SWEEP["duration_s"] + TAIL_S, "free_run": True},
            "driver": {"excitation": SWEEP, "sensor_noise": NOISE},
        },
    )
    after_arming = _run(
        tmp_path_factory.mktemp("late"),
        {
            **common,
            "supervisor": {"start": "armed", "calibrate_s": CALIBRATE_S, "ramp_s": RAMP_S},
            "loop": {"duration_s": START_S + SWEEP["duration_s"] + TAIL_S, "free_run": True},
            "driver": {"excitation": {**SWEEP, "start_s": START_S}, "sensor_noise": NOISE},
        },
    )
    return from_tick0, after_arming


def test_the_delayed_sweep_is_zero_until_start_and_starts_after_active(runs):
    _, (log, _) = runs
    t = read_log(log).ticks[:-1]
    k_start = round(START_S * 5000)
    assert np.all(t["excitation_mps2"][:k_start] == 0.0)
    assert np.any(t["excitation_mps2"][k_start : k_start + 500] != 0.0)
    first_active = int(np.argmax(t["supervisor_state"] == ACTIVE))
    assert abs(first_active - round((CALIBRATE_S + RAMP_S) * 5000)) <= 1
    assert first_active < k_start
    assert not np.any(t["saturated_mask"])


def test_analysis_of_a_delayed_sweep_gives_the_same_table(runs):
    (_, out0), (_, out1) = runs
    r0 = {r["axis"]: r for r in _csv(out0 / "results.csv")}
    r1 = {r["axis"]: r for r in _csv(out1 / "results.csv")}
    z0, z1 = r0["z"], r1["z"]
    # the excited axis: resonance within 0.1 %, peak within 1 %, magnification 0.05 dB
    assert float(z1["resonance_hz"]) == pytest.approx(float(z0["resonance_hz"]), rel=1e-3)
    assert float(z1["amplitude_mps2"]) == pytest.approx(float(z0["amplitude_mps2"]), rel=0.01)
    assert float(z1["magnification_db"]) == pytest.approx(float(z0["magnification_db"]), abs=0.05)
    # x, y respond only through coupling (-17 to -20 dB): their peaks within 10 %
    for axis in "xy":
        a0, a1 = float(r0[axis]["amplitude_mps2"]), float(r1[axis]["amplitude_mps2"])
        assert a1 == pytest.approx(a0, rel=0.1), axis
    # the tracked curves: the same windows (5.75-99.4 Hz), START_S later in loop time
    c0, c1 = _csv(out0 / "curves.csv"), _csv(out1 / "curves.csv")
    f0 = np.array([float(r["freq_hz"]) for r in c0])
    f1 = np.array([float(r["freq_hz"]) for r in c1])
    np.testing.assert_array_equal(f1, f0)
    assert f0[0] < 6.0 and f0[-1] > 99.0
    dt = np.array([float(b["t_s"]) - float(a["t_s"]) for a, b in zip(c0, c1, strict=True)])
    np.testing.assert_allclose(dt, START_S, atol=1e-4)
    # z transmissibility where the response is well above the noise (below 40 Hz): 0.2 dB
    low = f0 < 40.0
    tz0 = np.array([float(r["transmissibility_z_db"]) for r in c0])[low]
    tz1 = np.array([float(r["transmissibility_z_db"]) for r in c1])[low]
    np.testing.assert_allclose(tz1, tz0, atol=0.2)
