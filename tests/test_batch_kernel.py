"""The free-running batch kernel (hilrt.rt.core.batch, rt/core/kernel.c) against the loop's own
Python tick: every tick record bit for bit over long runs with sensor noise, quantization,
injected faults, saturation until FAULT, and the state-norm watchdog; plus what the
kernel refuses, RateKeeper.advance_free against real waits, and the watchdog itself."""

from __future__ import annotations

import numpy as np
import pytest
from loop_support import write_config

from hilrt.rt.core import kernel
from hilrt.rt.core import supervisor as sv
from hilrt.rt.core.loop import COUNTER_NAMES, Loop, prepare
from hilrt.rt.core.ratekeeper import RateKeeper
from hilrt.rt.formats import logschema as ls
from hilrt.rt.run.session import load_config

needs_kernel = pytest.mark.skipif(
    kernel.load() is None, reason=f"batch kernel unavailable: {kernel.unavailable_reason}"
)
TIMING = ("wake_latency_ns", "compute_ns")
"""Record fields that are measurements, not results (0 in batched ticks)."""


class Capture:
    """A log stand-in that keeps every tick record (with it the loop runs the Python tick:
    the kernel serves no log)."""

    def __init__(self, n: int):
        self.tick_record = ls.TickRecord()
        self.rows = np.zeros((n, ls.RECORD_SIZE), np.uint8)
        self.n = 0
        self.counters = np.zeros(len(COUNTER_NAMES), np.int64)
        self.loop_stop_requested, self.alive, self.pid = False, True, None

    def push_tick_buffer(self, buf) -> bool:
        if self.n < len(self.rows):
            self.rows[self.n] = buf
        self.n += 1
        return True

    push_tick_buffer_waiting = push_tick_buffer  # what a free run calls (LogHandle's twin)

    def tick_pusher(self, buf, *, wait=False):  # LogHandle's per-tick hand-off
        return lambda: self.push_tick_buffer(buf)

    def tick_ring_args(self, buf):  # LogHandle's ring for a push in C: none here
        return None

    def push_tick(self, record) -> bool:
        return True

    def push_event(self, *args) -> bool:
        return True


def _config(tmp_path, seconds, amplitude, norm_max=None, ramp_s=0.05, faults=True, calibrate_s=0.0):
    limits = {} if norm_max is None else {"state_norm_max": norm_max}
    driver = {
        "t0_ns": 10**12,
        "sensor_noise": {"legs_rms_mps2": 0.01, "quantization_step_mps2": 0.0005},
        "excitation": {"amplitude_mps2": amplitude, "duration_s": seconds},
    }
    if calibrate_s:  # the shaker starts once the rig is ACTIVE, as a lab arms
        driver["excitation"]["start_s"] = 2 * (calibrate_s + ramp_s)
    if faults:
        driver["faults"] = [
            {"at_s": 0.3, "channel": 2, "kind": "nan", "duration_s": 0.01},
            {"at_s": 0.5, "channel": 1, "kind": "stale", "duration_s": 0.02},
            {"at_s": 0.7, "channel": "payload_accel_z", "kind": "nan", "duration_s": 0.002},
        ]
    changes = {
        "loop": {"duration_s": seconds, "free_run": True},
        "log": {"enabled": False},
        "driver": driver,
        "supervisor": {
            "start": "armed",
            "ramp_s": ramp_s,
            "calibrate_s": calibrate_s,
            "limits": limits,
        },
    }
    return load_config(write_config(tmp_path, changes), free_run=True, log_enabled=False)


def _run(cfg, batched: bool):
    parts = prepare(cfg)
    n = round(cfg.duration_s * cfg.rate_hz)
    log = None if batched else Capture(n)
    loop = Loop(parts, log)
    if batched:
        loop.batch_records = np.zeros((n, ls.RECORD_SIZE), np.uint8)
    try:
        result = loop.run(cfg.duration_s)
    finally:
        parts.driver.close()
    rows = loop.batch_records if batched else log.rows[: log.n]
    ticks = rows.view(ls.TICK_DTYPE)[:, 0].copy()
    for name in TIMING:
        ticks[name] = 0
    return loop, result, ticks


def _same_run(tmp_path, cfg):
    py_loop, py, py_ticks = _run(cfg, batched=False)
    k_loop, kr, k_ticks = _run(cfg, batched=True)
    assert "Python tick path" in py_loop.kernel_line
    assert "compiled batch kernel" in k_loop.kernel_line
    assert len(py_ticks) == len(k_ticks) == py.ticks == kr.ticks
    assert np.array_equal(py_ticks["tick"], np.arange(py.ticks))  # every tick captured
    assert py_ticks.tobytes() == k_ticks.tobytes()  # bit for bit, every field and tick
    for name in (
        "saturations",
        "sensor_fault_ticks",
        "driver_fault_ticks",
        "output_fault_ticks",
        "state_ticks",
        "final_state",
        "fault_cause",
        "supervisor_records",
        "overruns",
    ):
        assert getattr(py, name) == getattr(kr, name), name
    return py, py_ticks


@needs_kernel
def test_noise_quantization_faults_and_saturation_to_fault_match_bit_for_bit(tmp_path):
    cfg = _config(tmp_path, 3.0, amplitude=30.0)
    res, ticks = _same_run(tmp_path, cfg)
    assert res.sensor_fault_ticks > 0 and min(res.saturations) > 0  # all of it exercised
    assert res.final_state == "FAULT" and res.fault_cause == "saturation_held"
    assert np.count_nonzero(ticks["saturated_mask"]) > 100
    assert np.any(ticks["valid_mask"] != ls.ALL_VALID_MASK)  # the stale channel


@needs_kernel
def test_state_norm_watchdog_trips_alike_while_active(tmp_path):
    cfg = _config(tmp_path, 1.0, amplitude=2.0, norm_max=0.1, ramp_s=0.002, faults=False)
    res, _ = _same_run(tmp_path, cfg)
    assert res.final_state == "FAULT" and res.fault_cause == "state_norm"
    assert res.state_ticks["ACTIVE"] > 0  # tripped in ACTIVE, i.e. inside a kernel batch
    trip = [r for r in res.supervisor_records if r.event == sv.STATE_NORM]
    assert trip and trip[0].tick % 16 == 0


@needs_kernel
def test_a_long_quiet_run_matches_bit_for_bit(tmp_path):
    cfg = _config(tmp_path, 4.0, amplitude=0.5, faults=False)
    res, ticks = _same_run(tmp_path, cfg)
    assert res.final_state == "ACTIVE" and not any(res.saturations)
    assert np.all(np.isfinite(ticks["force_cmd_n"])) and np.abs(ticks["force_cmd_n"]).max() > 0


@needs_kernel
def test_batches_after_a_calibration_window_subtract_its_offsets_bit_for_bit(tmp_path):
    """The shipped configs arm through a calibration window: it runs tick by tick, and the
    batches after it subtract the offsets it measured exactly as the Python tick does."""
    cfg = _config(tmp_path, 2.0, amplitude=0.5, faults=False, ramp_s=0.1, calibrate_s=0.2)
    res, ticks = _same_run(tmp_path, cfg)
    assert res.final_state == "ACTIVE" and res.state_ticks["CALIBRATING"] == 1000
    measured = [r for r in res.supervisor_records if r.event == sv.CALIBRATION_OK]
    assert measured  # the window's offsets were accepted, and subtracted from then on
    active = ticks["mode"] != 0
    assert np.abs(ticks["force_cmd_n"][active]).max() > 0


def test_the_watchdog_latches_fault_at_the_first_check_past_the_bound(tmp_path):
    """Python path: the state norm exceeds a tiny bound at once; the watchdog looks after
    tick 16 (the first multiple of 16 ticks) and latches FAULT there."""
    cfg = _config(tmp_path, 0.1, amplitude=0.5, norm_max=1e-12, faults=False)
    cfg.free_run = True
    parts = prepare(cfg)
    loop = Loop(parts, Capture(1000))
    try:
        res = loop.run(cfg.duration_s)
    finally:
        parts.driver.close()
    assert res.final_state == "FAULT" and res.fault_cause == "state_norm"
    trip = [r for r in res.supervisor_records if r.event == sv.STATE_NORM]
    assert [r.tick for r in trip] == [16]


def test_the_kernel_refuses_what_it_lacks(tmp_path):
    from hilrt.rt.core import tick_path

    cfg = _config(tmp_path, 0.1, amplitude=0.5, faults=False)
    cfg.driver["realism"] = {"force_constant_rel": 0.05}
    parts = prepare(cfg)
    try:
        assert "no compiled I/O" in tick_path.batch_refusal(Loop(parts, None))
        assert tick_path.batch_refusal(Loop(parts, Capture(1))) == "logging on"
        cfg.free_run = False
        assert tick_path.batch_refusal(Loop(parts, None)) == "paced run"
    finally:
        parts.driver.close()


@pytest.mark.parametrize("grace", [0, 5, 40])
@pytest.mark.parametrize("n", [1, 3, 17, 100])
def test_advance_free_equals_that_many_waits(grace, n):
    a = RateKeeper(200_000, free_running=True, grace_cycles=grace, record=64)
    b = RateKeeper(200_000, free_running=True, grace_cycles=grace, record=64)
    for keeper in (a, b):
        keeper.start()
        for _ in range(7):
            keeper.wait()
    for _ in range(n):
        a.wait()
    b.advance_free(n)
    assert a.stats() == b.stats()
    assert (a.last_latency_ns, a.last_slack_ns, a.last_missed, a.in_grace) == (
        b.last_latency_ns,
        b.last_slack_ns,
        b.last_missed,
        b.in_grace,
    )
    assert np.array_equal(a.recorded_latencies_ns(), b.recorded_latencies_ns())


def test_hilrt_kernel_0_keeps_the_python_path(tmp_path, monkeypatch):
    monkeypatch.setattr(kernel, "_tried", False)
    monkeypatch.setattr(kernel, "_loaded", None)
    monkeypatch.setenv("HILRT_KERNEL", "0")
    cfg = _config(tmp_path, 0.05, amplitude=0.5, faults=False)
    parts = prepare(cfg)
    loop = Loop(parts, None)
    try:
        res = loop.run(cfg.duration_s)
    finally:
        parts.driver.close()
    assert res.ticks == 250
    assert loop.kernel_line == (
        "free run: Python tick path (the compiled tick is disabled (HILRT_KERNEL=0))"
    )


@needs_kernel
def test_fused_ticks_through_a_full_log_ring_log_every_record_once(tmp_path):
    """A free run logging through a real logger whose tick ring holds 1,024 records and
    which reads it every 50 ms: the fused tick (rt/core/kernel.c hilrt_tick_fused) finds the
    ring full, hands the push back (FUSED_NOT_PUSHED) and the loop waits for room. The log
    holds every tick once, in order, equal to the batch kernel's records bit for bit."""
    from hilrt.rt.formats.logread import read_log
    from hilrt.rt.log.config import LogConfig
    from hilrt.rt.log.handle import LogHandle

    cfg = _config(tmp_path, 4.0, amplitude=0.5, faults=False)
    _, ref_result, ref = _run(cfg, batched=True)
    parts = prepare(cfg)
    out = tmp_path / "fused.mcap"
    lc = LogConfig(
        output=str(out),
        period_ns=cfg.period_ns,
        counter_names=COUNTER_NAMES,
        poll_interval_s=0.05,
    )
    handle = LogHandle(lc, tick_capacity=1024)
    loop = Loop(parts, handle)
    try:
        result = loop.run(cfg.duration_s)
    finally:
        summary = handle.stop()
        parts.driver.close()
    assert "quiet ticks fused" in loop.tick_line
    assert result.ticks == ref_result.ticks == len(ref)
    assert result.fused_ticks > result.ticks * 0.9
    log = read_log(out)
    assert max(s["ring_fill_max"] for s in log.stats) == 1024  # the ring was full
    assert summary["ticks_dropped"] == 0 and summary["finished"]
    ticks = log.ticks[:-1].copy()  # the stop record last
    assert np.array_equal(ticks["tick"], np.arange(result.ticks))
    for name in TIMING:
        ticks[name] = 0
    assert ticks.tobytes() == ref.tobytes()
