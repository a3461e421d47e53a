"""Per-stage timing of the loop's Python tick, on the very objects ``hilrt.rt.core.loop`` builds.

The loop runs a quiet tick as one fused C call (rt/core/kernel.c ``hilrt_tick_fused``; its
share of ticks is ``fused_ticks`` in ``hilrt run --timing-out``); this is the tick it runs
otherwise (the supervisor not quiet, a fault, a clipped leg, a block edge the driver's
between-ticks step has not switched, the first tick after anything between ticks) and
wherever the fused tick is not available.

:func:`measure` loads a run config, calls :func:`hilrt.rt.core.loop.prepare`, opens the log as
``hilrt run`` does (a real logger process, unless ``log`` is False) and builds a
:class:`hilrt.rt.core.loop.Loop`; then it runs the tick body's stages in the body's order, on
the loop's own buffers (reading, record, command), with a clock read between stages:

    read -> fault check -> supervisor -> controller -> amplifier -> write ->
    bookkeeping (the record fields every tick writes) -> hand-off (push_tick)

and, after the body as in the loop, the driver's ``between_ticks`` step (the sim driver's
next excitation block, a few numpy calls at a time), timed on its own (``between_ns``).

With the compiled kernel (rt/core/kernel.c; ``HILRT_KERNEL=0`` turns it off) the stages run
it as the loop does: the fault check is one C call, the controller stage one C call for
controller + output guard + scale + amplifier (the amplifier stage then only sets the
enable flag), and the sim driver's read and write one C call each.

Ticks are paced by the loop's own RateKeeper (the same sleep, so the same cold caches
after it) unless the config free-runs; the supervisor is armed at tick 0 and only ticks
in ACTIVE (scale 1) are kept. This is a copy of the body's common path (no faults, no
events), not the body itself: the sum of the stage medians is printed beside the body
median ``hilrt run`` measures, and the gap is what the copy leaves out. Durations in ns,
each including one ``time.monotonic_ns`` call (``clock_ns`` is that call's median).

Run as a child process (it sets SCHED_FIFO, CPU pinning and mlockall like the loop):

    python benchmarks/loop_stages.py CONFIG --seconds 5 --out stages.npz [--no-log]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

STAGES = (
    "driver read",
    "fault check",
    "supervisor step",
    "controller step",
    "amplifier convert",
    "driver write",
    "bookkeeping",
    "record hand-off",
)
"""The body's stages, in the body's order (rt/core/loop.py Loop._run_ticks)."""


def clock_overhead_ns(n: int = 20000) -> float:
    """The median of ``monotonic_ns() - monotonic_ns()`` back to back (ns)."""
    mono = time.monotonic_ns
    d = np.empty(n, dtype=np.int64)
    for i in range(n):
        a = mono()
        d[i] = mono() - a
    return float(np.median(d))


def measure(
    config: str,
    seconds: float,
    log: bool,
    log_dir: str,
    rate_hz: float | None = None,
    free_run: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Stage durations (ns), shape (ticks, len(STAGES)), and the body (ns, read start to
    hand-off end) of ``seconds`` of ACTIVE ticks; ``free_run``: no pacing, no real time."""
    from hilrt.rt.core import supervisor as sv
    from hilrt.rt.core.loop import Loop, prepare
    from hilrt.rt.core.realtime import GcGuard, configure_realtime
    from hilrt.rt.driver.interface import between_ticks_by
    from hilrt.rt.run.session import load_config, open_log

    cfg = load_config(
        config,
        rate_hz=rate_hz,
        free_run=free_run,
        log_enabled=log,
        log_path=str(Path(log_dir) / "stages.mcap") if log else None,
        overwrite=True,
    )
    parts = prepare(cfg)
    handle = open_log(cfg, parts)
    loop = Loop(parts, handle)
    rt = None
    if not cfg.free_run:
        rt = configure_realtime(cfg.priority, cfg.cpus, cfg.lock_memory, cfg.cpu_dma_latency_us)
        loop._place_helpers(cfg.cpus, rt.sched_fifo_priority is not None)
    rec, reading, command = loop.rec, loop.reading, loop.command
    driver, keeper, amp, ctrl = parts.driver, loop.keeper, parts.amplifier, parts.controller
    push_tick = handle.tick_pusher(rec.buf) if handle is not None else None  # as the loop
    leg, valid, force, current = (
        reading.leg_accel_mps2,
        reading.valid,
        rec.force_cmd_n,
        rec.current_cmd_a,
    )
    from hilrt.rt.core import batch

    tk = batch.tick_step(loop) if batch.tick_refusal(loop) is None else None
    if tk is not None:
        tk.bind_controller(*ctrl.kernel_view(), ctrl.n_states)
    tk_check = tk_tick = None
    if tk is not None:
        tk_check, tk_tick = tk.check, tk.tick
    tk_ptr = 0 if tk is None else tk.ptr
    zeros6 = np.zeros(6)
    finite0 = zeros6.dot
    valid_bytes, valid_legs_bytes = valid.tobytes, valid[:6].tobytes
    all12, all6 = b"\x01" * len(valid), b"\x01" * 6
    wait = keeper.wait
    ctrl_step = ctrl.stepper(leg, force)
    amp_convert = amp.converter(force, current)
    scale_force = np.multiply
    sup = loop.supervisor
    sup_step = sup.step
    offsets = loop.offsets
    r_tick, r_t, r_exc, r_lat, r_comp = (
        rec.tick,
        rec.t_ns,
        rec.excitation_mps2,
        rec.wake_latency_ns,
        rec.compute_ns,
    )
    mono = time.monotonic_ns
    slept = not keeper.free_running
    active_ticks = round(seconds * cfg.rate_hz)
    out = np.zeros((active_ticks, len(STAGES)), dtype=np.int64)
    body = np.zeros(active_ticks, dtype=np.int64)
    after = np.zeros(active_ticks, dtype=np.int64)
    gc_guard = GcGuard()
    driver.activate()
    compiled_io = getattr(driver, "use_compiled_io", None)
    if tk is not None and compiled_io is not None:
        compiled_io()  # as Loop._choose_path: the sim driver's read/write in C too
    read, write = driver.read, driver.write  # after activate: the lifecycle unshadows them
    between = driver.between_ticks
    between_by = between_ticks_by(cfg.period_ns)  # as the loop
    try:
        ctrl.reset()
        sup.event(0, sv.ARM)
        gc_guard.freeze()
        keeper.start()
        k = n = 0
        prev_sat = 0
        limit = active_ticks + round(30 * cfg.rate_hz)  # arming can never take this long
        while n < active_ticks and k < limit:
            lat = wait()
            t0 = keeper.woke_ns if slept else mono()  # as the loop: from the wake-up
            read(reading, k, t0)
            t1 = mono()
            fault = reading.fault
            if tk_check is not None:
                if tk_check(tk_ptr) & 1:
                    fault = fault or 1
            else:
                all_valid = valid_bytes() == all12
                if finite0(leg) != 0.0 or not (all_valid or valid_legs_bytes() == all6):
                    fault = fault or 1
            t2 = mono()
            scale = sup_step(k, reading.interlock_closed, fault, prev_sat)
            if offsets is not None:
                if sup.state == sv.CALIBRATING:
                    offsets.add(leg)
                elif offsets.measured:
                    offsets.subtract(leg)
            t3 = mono()
            on = fault == 0 and scale != 0.0
            if on:
                if tk_tick is not None:
                    prev_sat = tk_tick(tk_ptr, scale)
                    if prev_sat < 0:
                        on, prev_sat = False, 0
                else:
                    ctrl_step()
                    if finite0(force) != 0.0:
                        on = False
            t4 = mono()
            if on:
                if tk_tick is None:
                    if scale != 1.0:
                        scale_force(force, scale, out=force)
                    prev_sat = amp_convert()
                command.enable = True
            else:
                force.fill(0.0)
                current.fill(0.0)
                command.enable = False
            t5 = mono()
            write(command, k, t0)
            t6 = mono()
            r_tick[0] = k
            r_t[0] = reading.timestamp_ns
            r_exc[0] = reading.excitation_mps2
            r_lat[0] = lat
            t7 = mono()
            r_comp[0] = t7 - t0
            if push_tick is not None:
                push_tick()
            t8 = mono()
            if between is not None and lat + t7 - t0 < between_by:
                between()
            t9 = mono()
            k += 1
            if sup.state == sv.ACTIVE and fault == 0:
                row = out[n]
                row[0], row[1], row[2], row[3] = t1 - t0, t2 - t1, t3 - t2, t4 - t3
                row[4], row[5], row[6], row[7] = t5 - t4, t6 - t5, t7 - t6, t8 - t7
                body[n] = t8 - t0
                after[n] = t9 - t8
                n += 1
    finally:
        gc_guard.restore()
        command.zero()
        driver.deactivate()
        if handle is not None:
            handle.stop()
        driver.close()
        if rt is not None:
            rt.close()
    return out[:n], body[:n], after[:n]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("config")
    p.add_argument("--seconds", type=float, default=5.0, help="ACTIVE seconds measured")
    p.add_argument("--rate", type=float, default=None, help="loop rate override (Hz)")
    p.add_argument("--no-log", action="store_true", help="no logger process, no hand-off")
    p.add_argument("--out", required=True, help=".npz: stages_ns, body_ns, between_ns, clock_ns")
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="hilrt-stages-") as tmp:
        stages, body, after = measure(a.config, a.seconds, not a.no_log, tmp, a.rate)
    np.savez(a.out, stages_ns=stages, body_ns=body, between_ns=after, clock_ns=clock_overhead_ns())
    return 0


if __name__ == "__main__":
    sys.exit(main())
