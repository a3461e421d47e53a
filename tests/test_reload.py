"""SIGHUP reloads the controller file with full validation and a bumpless transfer.

A real `hilrt run` process in real time on the simulated plant: a valid new controller (the
shipped one with its output matrices scaled by 0.8) is switched in with a measured output jump
no larger than its feedthrough change makes of the input's one-tick change (plus 1e-6 N, the
bound documented in docs/run-config.md); an invalid one (unstable A)
is rejected while the running controller keeps going, and the rejection is logged.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from loop_support import start_logging_run

from hilrt.rt.formats.logread import read_log

pytestmark = pytest.mark.realtime

ROOT = Path(__file__).resolve().parent.parent
JUMP_BOUND_N = 1e-6


def _write_controller(path: Path, data: dict) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(yaml.safe_dump(data, sort_keys=False))
    tmp.replace(path)


def test_sighup_reload_bumpless_and_rejection(tmp_path):
    shipped = yaml.safe_load((ROOT / "config/controllers/hinf_5khz.yaml").read_text())
    ctrl = tmp_path / "ctrl.yaml"
    _write_controller(ctrl, shipped)
    sine = {"type": "sine", "frequency_hz": 15.0, "amplitude_mps2": 0.5}
    proc, _, log = start_logging_run(tmp_path, {"controller": str(ctrl)}, excitation=sine)
    try:
        time.sleep(1.5)
        scaled = dict(shipped)
        scaled["C"] = (np.array(shipped["C"]) * 0.8).tolist()
        scaled["D"] = (np.array(shipped["D"]) * 0.8).tolist()
        _write_controller(ctrl, scaled)
        proc.send_signal(signal.SIGHUP)
        time.sleep(1.5)
        bad = dict(shipped)
        bad["A"] = (np.array(shipped["A"]) * 1.5).tolist()
        _write_controller(ctrl, bad)
        proc.send_signal(signal.SIGHUP)
        time.sleep(1.5)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "reload rejected" in err and "not stable" in err
    data = read_log(log)
    names = [e.get("event") for e in data.events]
    assert names.count("controller_reloaded") == 1, names
    assert names.count("controller_rejected") == 1, names
    assert names.index("controller_reloaded") < names.index("controller_rejected")
    reloaded = next(e for e in data.events if e.get("event") == "controller_reloaded")
    # The jump measured on the tick after the switch (new output - the old controller's on
    # the same sample) is what the feedthrough change makes of the input's one-tick change:
    # |(D_new - D_old) (y[k+1] - y[k])|, k the last tick of the old controller.
    ticks = data.ticks
    k1 = int(np.searchsorted(data.log_time_ns, reloaded["log_time_ns"]))
    assert data.log_time_ns[k1] == reloaded["log_time_ns"]
    dy = ticks["leg_accel_mps2"][k1] - ticks["leg_accel_mps2"][k1 - 1]
    d_new, d_old = 0.8 * np.array(shipped["D"]), np.array(shipped["D"])
    feedthrough = float(np.max(np.abs((d_new - d_old) @ dy)))
    assert abs(reloaded["farg"]) <= feedthrough + JUMP_BOUND_N, (reloaded["farg"], feedthrough)
    # The controller kept acting after the rejection (currents are not all zero at the end).
    tail = ticks["current_cmd_a"][-2000:-10]
    assert np.max(np.abs(tail)) > 1e-4
