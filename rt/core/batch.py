"""The free-running batch path: quiet stretches of ticks in the compiled kernel, the rest
tick by tick in Python, with the same records to the bit.

``hilrt run --free-run --no-log`` (offline studies) runs here when
:func:`hilrt.rt.core.tick_path.batch_refusal` finds nothing the kernel (rt/core/kernel.c,
:mod:`hilrt.rt.core.kernel`) lacks. Between batches the loop's own Python tick
(:meth:`hilrt.rt.core.loop.Loop.run_ticks`) runs every tick the kernel must not: while the
supervisor is not quiet (arming ramp, stopping, a fault or saturation being counted), at an
injected fault, on a request (signal, reload, arm), and any tick with a non-finite reading
or controller output. A batch ends at the driver's next block refill or fault edge, at the
status interval, after a saturated tick and when the state-norm watchdog trips (the
supervisor hears of both on the next Python tick).

Supported (else ``batch_refusal`` names what is not, and the Python path runs it all): a
driver with compiled I/O for the run (:meth:`hilrt.rt.driver.interface.DaqDriver.compiled_io`;
the sim driver without ``realism``: sensor noise, quantization, excitation, injected faults
are fine), a :class:`~hilrt.rt.core.controller.DiscreteController`, no identification test
force, no slew or thermal limit, no log, no live view. A calibration window runs in
Python (the supervisor is not quiet in it); the batches after it subtract its offsets.

Records: per tick the kernel writes what the Python tick writes; ``wake_latency_ns`` and
``compute_ns`` are 0 in batched ticks (the compute record gets each batch's mean).
"""

from __future__ import annotations

import time

import numpy as np

from hilrt.rt.core import kernel as kn
from hilrt.rt.core.supervisor import STATE_NORM

PYTHON_CHUNK = 16
"""Ticks the Python path runs at a time while the kernel may not (a tick at a time when
records are kept)."""


def next_norm_check(ticks: int) -> int:
    """The tick count after which the state-norm watchdog next looks, with ``ticks`` done:
    the first multiple of 16 above it."""
    return (ticks // 16 + 1) * 16


def run_batched(loop, n_ticks: int, status_every: int) -> int:
    """Run up to ``n_ticks`` (-1: until stopped) as :meth:`Loop.run_ticks` would, the
    quiet stretches in the kernel. Returns the stop reason."""
    kernel = kn.load()
    assert kernel is not None
    parts, rec, reading, sup = loop.parts, loop.rec, loop.reading, loop.supervisor
    ctrl, amp, keeper = parts.controller, parts.amplifier, loop.keeper
    records = loop.batch_records
    if records is not None and (n_ticks < 0 or loop.ticks + n_ticks > len(records)):
        raise ValueError("batch_records must have a row for every tick of the run")
    M, cv, cw, phase = ctrl.kernel_view()
    phase_word = np.zeros(1, dtype=np.int64)
    vtmp = np.zeros(len(reading.values))
    p, w, f = kernel.args()
    p[kn.P.CM], p[kn.P.CV], p[kn.P.CW] = M.ctypes.data, cv.ctypes.data, cw.ctypes.data
    p[kn.P.PHASE], p[kn.P.REC] = phase_word.ctypes.data, rec.buf.ctypes.data
    p[kn.P.SATCOUNT], p[kn.P.VTMP] = amp.saturations.ctypes.data, vtmp.ctypes.data
    p[kn.P.VALID] = reading.valid.ctypes.data
    w[kn.W.NC] = ctrl.n_states
    kn.set_record_offsets(w)
    f[kn.F.INVKM], f[kn.F.LIMIT] = amp.inv_km, amp.limit_a
    f[kn.F.LIMIT2] = amp.limit_a * amp.limit_a  # the Amplifier's own fast-path bound
    norm2_max = -1.0 if loop.state_norm_max is None else loop.state_norm_max**2
    w[kn.W.NORMON], f[kn.F.NORM2MAX] = int(norm2_max >= 0), norm2_max
    counters = loop.counters
    comp, comp_mask = loop.compute_record, len(loop.compute_record) - 1
    mono = time.monotonic_ns
    loop.init_record()
    k = loop.ticks
    end = -1 if n_ticks < 0 else k + n_ticks
    next_status = (k // status_every + 1) * status_every

    def python_ticks(limit: int) -> None:
        """The loop's own tick for up to ``limit`` ticks (one at a time when keeping records)."""
        nonlocal k, next_status
        if records is not None:
            limit = 1
        k0 = k
        loop.run_ticks(limit, status_every)
        k = loop.ticks
        if records is not None and k > k0:
            records[k0] = rec.buf
        next_status = (k // status_every + 1) * status_every

    io = loop.driver_io
    kn.set_driver_io(p, w, io)
    period, window = io.period_ns, io.window
    run = kernel.bind(p, w, f)
    while k != end and not loop.stop_request:
        left = PYTHON_CHUNK if end < 0 else min(PYTHON_CHUNK, end - k)
        n = 0
        if (
            sup.quiet  # the supervisor's fast path: nothing to evaluate per tick
            and loop.last_sat == 0
            and not loop.reload_request
            and loop.arm_request < 0
            and reading.interlock_closed
            and reading.valid.all()
        ):
            i0, tick, n = window()
        if n <= 0:
            python_ticks(left)
            continue
        n = min(n, next_status - k)
        if end >= 0:
            n = min(n, end - k)
        loop.init_record()  # the state, scale and mode a Python tick would record now
        p[kn.P.RECOUT] = 0 if records is None else records[k:].ctypes.data
        t0 = io.t0_ns + (tick - k) * period  # the driver counts its own ticks
        w[kn.W.I0], w[kn.W.K0], w[kn.W.T0] = i0, k, t0
        gate = sup.scale
        w[kn.W.ENABLE], f[kn.F.GATE] = int(gate != 0.0), gate
        offs = loop.offsets  # subtracted once the calibration window's were accepted
        p[kn.P.OFFSETS] = offs.offsets.ctypes.data if offs is not None and offs.measured else 0
        w[kn.W.RUNNING] = int(sup.running)
        w[kn.W.NEXTNORM] = next_norm_check(k)
        phase_word[0] = phase[0]
        t = mono()
        done = run(n)
        dt = mono() - t
        phase[0] = int(phase_word[0])
        if done:
            io.advance(done)
            keeper.advance_free(done)
            comp[np.arange(k, k + done) & comp_mask] = dt // done
            reading.timestamp_ns = t0 + (k + done - 1) * period
            reading.excitation_mps2 = float(rec.excitation_mps2[0])
            loop.command.enable = gate != 0.0
            k += done
            loop.ticks = k
        reason = int(w[kn.W.REASON])
        loop.last_sat = int(w[kn.W.LASTSAT]) if reason == kn.R.SATURATED else 0
        if reason == kn.R.NORM:  # as the Python tick: the next tick's index, the norm
            sup.event(k, STATE_NORM, float(np.sqrt(f[kn.F.NORM2])))
        if k >= next_status:
            next_status = k + status_every
            loop.status_update(k, counters)
        if reason in (kn.R.SENSOR, kn.R.OUTPUT):  # that tick is the Python tick's
            python_ticks(1)
    loop.ticks = k
    return loop.stop_request
