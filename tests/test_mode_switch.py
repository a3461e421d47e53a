"""SIGUSR1 / SIGUSR2 switch a running `hilrt run` to mode active / off.

A real process in real time on the simulated plant, started with mode off: after SIGUSR1 the
controller drives the legs, starting from rest (its first output is exactly D y, the state
having been reset); after SIGUSR2 the currents are 0 A again. Each switch is an event.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from loop_support import start_logging_run

from hilrt.rt.formats.logread import read_log
from hilrt.rt.formats.runconfig import load_run_config
from hilrt.rt.formats.ssfile import load_controller

pytestmark = pytest.mark.realtime


def test_signals_switch_mode_and_activation_resets_the_filter(tmp_path):
    sine = {"type": "sine", "frequency_hz": 15.0, "amplitude_mps2": 0.5}
    disarmed = {"supervisor": {"start": "disarmed", "ramp_s": 0, "stop_ramp_s": 0}}
    proc, cfg, log = start_logging_run(tmp_path, disarmed, excitation=sine)
    try:
        time.sleep(1.0)
        proc.send_signal(signal.SIGUSR1)
        time.sleep(1.5)
        proc.send_signal(signal.SIGUSR2)
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    d = read_log(log)
    ticks = d.ticks[:-1]  # without the stop record
    mode = ticks["mode"].astype(int)
    edges = np.flatnonzero(np.diff(mode)) + 1
    assert list(mode[edges]) == [1, 0], edges  # off -> active -> off, once each
    on, off = edges
    current = ticks["current_cmd_a"]
    assert np.all(current[:on] == 0) and np.all(current[off:] == 0)
    assert np.max(np.abs(current[on:off])) > 0.05  # the controller acts at 15 Hz
    cf = load_controller(load_run_config(cfg).controller_path)
    first = ticks[on]
    assert np.allclose(first["force_cmd_n"], cf.D @ first["leg_accel_mps2"], rtol=0, atol=1e-12)
    modes = [e["iarg"] for e in d.events if e.get("event") == "mode"]
    assert modes == [0, 1, 0], modes


def test_signals_without_a_controller_do_not_kill_the_run(tmp_path):
    """SIGHUP/SIGUSR1 by default end a process without 0 A: with no controller they are
    handled too (nothing to reload, nothing to activate) and the run stops only on SIGTERM."""
    proc, _, log = start_logging_run(tmp_path, {"controller": None})
    try:
        for sig in (signal.SIGUSR1, signal.SIGHUP, signal.SIGUSR2):
            proc.send_signal(sig)
            time.sleep(0.3)
            assert proc.poll() is None
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "no controller file to reload" in err
    ticks = read_log(log).ticks
    assert np.all(ticks["current_cmd_a"] == 0) and np.all(ticks["mode"] == 0)


def test_loop_stops_safely_when_its_logger_dies(tmp_path):
    """SIGKILL of the logger process: the loop stops within a status interval (0.5 s), at
    0 A, with exit status 3 — it does not keep commanding the legs unrecorded."""
    proc, _, _ = start_logging_run(tmp_path)
    try:
        children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()
        assert children, "the logger child process"
        for child in children:
            os.kill(int(child), signal.SIGKILL)
        killed = time.monotonic()
        out, err = proc.communicate(timeout=30)
        stopped_after_s = time.monotonic() - killed
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 3, err
    assert "logger" in out and stopped_after_s < 10
