"""The compiled per-tick step (rt/core/kernel.c hilrt_kernel_check / hilrt_kernel_tick, bound by
hilrt.rt.core.kernel.TickStep; the sim driver's compiled read / write, drivers/sim/plant_kernel.c)
against the Python
calls: two real ``hilrt run`` processes, ``HILRT_KERNEL=0`` and the default, logging every
tick; the logs (read with hilrt.rt.formats.logread) hold the same tick records byte for
byte apart from the two measured times, with sensor noise, quantization, NaN / stale /
interlock faults, saturation until FAULT, a calibration window, the slew and thermal limits
and the watchdog."""

from __future__ import annotations

import os
import subprocess

import numpy as np
import pytest
from loop_support import hilrt_run_argv, write_config

from hilrt.rt.core import kernel
from hilrt.rt.core import supervisor as sv
from hilrt.rt.formats import logschema as ls
from hilrt.rt.formats.logread import read_log

needs_kernel = pytest.mark.skipif(
    kernel.load() is None, reason=f"kernel unavailable: {kernel.unavailable_reason}"
)
TIMING = ("wake_latency_ns", "compute_ns")
"""Record fields that are measurements, not results."""


def _run(cfg, log, compiled: bool, free_run: bool = True):
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", HILRT_KERNEL="1" if compiled else "0")
    timing = log.with_suffix(".npz")
    argv = hilrt_run_argv(
        str(cfg), *(["--free-run"] if free_run else []), "--log", str(log), "--quiet",
        "--no-live", "--timing-out", timing,
    )  # fmt: skip
    done = subprocess.run(argv, capture_output=True, text=True, timeout=300, env=env)
    assert done.returncode in (0, 3), done.stderr  # 3: a supervisor fault stop is fine
    ticks = read_log(log).ticks.copy()
    for name in TIMING if free_run else (*TIMING, "overruns"):  # paced: as the machine ran
        ticks[name] = 0
    return done, ticks, int(np.load(timing)["fused_ticks"])


def _config(tmp_path, amplitude, supervisor=None, faults=True, free_run=True):
    driver = {
        "t0_ns": 10**12,
        "sensor_noise": {"legs_rms_mps2": 0.01, "quantization_step_mps2": 0.0005},
        "excitation": {"amplitude_mps2": amplitude, "duration_s": 2.0},
    }
    if faults:
        driver["faults"] = [
            {"at_s": 0.3, "channel": 2, "kind": "nan", "duration_s": 0.01},
            {"at_s": 0.5, "channel": 1, "kind": "stale", "duration_s": 0.02},
            {"at_s": 0.7, "channel": "payload_accel_z", "kind": "nan", "duration_s": 0.002},
            {"at_s": 0.9, "kind": "interlock_open", "duration_s": 0.001},
        ]
    changes = {
        "loop": {"duration_s": 2.0, "free_run": free_run},
        "realtime": {"priority": None},
        "driver": driver,
        "supervisor": {"start": "armed", "ramp_s": 0.05, **(supervisor or {})},
    }
    return write_config(tmp_path, changes)


def _same(tmp_path, cfg):
    """Both runs' records equal: (the records, the compiled run's stderr, its fused ticks)."""
    py, py_ticks, py_fused = _run(cfg, tmp_path / "python.mcap", compiled=False)
    c, c_ticks, c_fused = _run(cfg, tmp_path / "compiled.mcap", compiled=True)
    assert "tick: Python tick (slower: the compiled tick is disabled (HILRT_KERNEL=0))" in py.stderr
    assert "tick: compiled tick, driver read/write compiled" in c.stderr
    assert py.returncode == c.returncode
    assert len(py_ticks) == len(c_ticks) > 1000
    assert py_ticks.tobytes() == c_ticks.tobytes()  # every field of every tick, bit for bit
    assert py_fused == 0
    return py_ticks, c.stderr, c_fused


@needs_kernel
def test_faults_noise_and_saturation_to_fault_give_the_same_records(tmp_path):
    ticks, _, _ = _same(tmp_path, _config(tmp_path, amplitude=30.0))
    sat = ticks["saturated_mask"]
    assert np.count_nonzero(sat) > 100  # the clip ran in both
    assert np.any(ticks["fault_code"] != 0)  # sensor faults: 0 A those ticks
    assert np.any(ticks["valid_mask"] != ls.ALL_VALID_MASK)  # the stale channel
    faulted = ticks["fault_code"] != 0
    assert np.all(ticks["current_cmd_a"][faulted] == 0.0)


@needs_kernel
def test_calibration_slew_thermal_and_watchdog_give_the_same_records(tmp_path):
    supervisor = {
        "calibrate_s": 0.05,
        "calibration": {"max_offset_mps2": 100.0, "max_noise_rms_mps2": 100.0},
        "limits": {"slew_a_per_ms": 0.05, "rms_limit_a": 0.05, "rms_window_s": 0.2},
    }
    ticks, _, _ = _same(tmp_path, _config(tmp_path, amplitude=8.0, supervisor=supervisor))
    on = np.abs(ticks["current_cmd_a"]).max(axis=1) > 0
    assert np.count_nonzero(on) > 1000  # the output was on, after the calibration window
    assert np.any(ticks["supervisor_state"] == sv.CALIBRATING)  # it ran (offsets subtracted)
    assert np.any(np.diff(ticks["output_scale"]) != 0)  # the soft start ran


@needs_kernel
def test_fused_ticks_give_the_same_records_through_calibration_saturation_and_fault(tmp_path):
    """The fused tick (rt/core/kernel.c hilrt_tick_fused: read to push in one call) runs the
    quiet ticks: ACTIVE with the measured offsets subtracted, FAULT at 0 A. The ticks it
    hands back (a clipped leg), the calibration, the soft start and the saturation count
    run in Python. The records are the Python path's bit for bit."""
    supervisor = {
        "calibrate_s": 0.05,
        "calibration": {"max_offset_mps2": 100.0, "max_noise_rms_mps2": 100.0},
        "limits": {"saturation_s": 0.2},
    }
    cfg = _config(tmp_path, amplitude=2.0, supervisor=supervisor, faults=False)
    ticks, stderr, fused = _same(tmp_path, cfg)
    assert "quiet ticks fused" in stderr
    assert fused > len(ticks) // 2  # most ticks fused, none in the Python run
    state = ticks["supervisor_state"][:-1]
    for s in (sv.CALIBRATING, sv.ARMING, sv.ACTIVE, sv.FAULT):
        assert np.count_nonzero(state == s) > 100
    assert np.count_nonzero(ticks["saturated_mask"]) > 100  # handed back to Python


@needs_kernel
def test_the_state_norm_watchdog_latches_fault_alike(tmp_path):
    """A small state bound trips the watchdog (reading the controller state the compiled
    step advanced in place) at the same tick in both: FAULT, 0 A from then on."""
    cfg = _config(tmp_path, 2.0, supervisor={"limits": {"state_norm_max": 1e-3}}, faults=False)
    ticks, _, fused = _same(tmp_path, cfg)
    assert fused > 0  # the watchdog read a state the fused ticks advanced
    fault = np.flatnonzero(ticks["supervisor_state"][:-1] == sv.FAULT)
    assert len(fault) > 0 and np.abs(ticks["current_cmd_a"][:-1]).max() > 0
    assert np.all(ticks["current_cmd_a"][fault] == 0.0)


@needs_kernel
def test_realism_keeps_the_compiled_tick_but_the_python_driver_io(tmp_path):
    from hilrt.rt.core.loop import Loop, prepare
    from hilrt.rt.core.tick_path import tick_refusal
    from hilrt.rt.driver.interface import Reading
    from hilrt.rt.run.session import load_config

    cfg = load_config(_config(tmp_path, 0.5, faults=False), free_run=True, log_enabled=False)
    cfg.driver["realism"] = {"force_constant_rel": 0.05}
    parts = prepare(cfg)
    try:
        assert tick_refusal(Loop(parts, None)) is None
        assert parts.driver.compiled_io(Reading()) is None  # realism: the numpy read/write
    finally:
        parts.driver.close()


@needs_kernel
@pytest.mark.realtime
def test_paced_fused_ticks_sleep_in_their_call_and_give_the_same_records(tmp_path):
    """Paced (not free-running), a quiet tick is one C call from its sleep to the push
    (hilrt_tick_fused with a deadline: the wake-up time read in C right after
    clock_nanosleep); the records are the Python path's bit for bit but for the measured
    times and the overrun count (how late this machine ran)."""
    cfg = _config(tmp_path, amplitude=2.0, faults=False, free_run=False)
    _, py_ticks, _ = _run(cfg, tmp_path / "python.mcap", compiled=False, free_run=False)
    c, c_ticks, fused = _run(cfg, tmp_path / "compiled.mcap", compiled=True, free_run=False)
    assert "quiet ticks fused with their sleep" in c.stderr
    assert "wake-up time read in C" in c.stderr
    assert fused > 0
    assert len(py_ticks) == len(c_ticks) > 1000
    assert py_ticks.tobytes() == c_ticks.tobytes()
