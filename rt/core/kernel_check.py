"""The compiled tick's known-answer check, run before a run's driver exists.

:func:`known_answer` steps a short sequence of ticks through the compiled tick
(:class:`hilrt.rt.core.kernel.TickStep`: the leg check, then controller + output guard + scale
+ amplifier clip) and through the Python tick's own calls (``DiscreteController.stepper``,
``Amplifier.converter``), each on a fresh copy of the run's controller and amplifier, and
compares them record for record: force (N), current (A), clipped-leg mask, controller state,
saturation counts, to the bit. The inputs span 1e-3 to 1e9 m/s^2 so that legs clip and
saturate; the last tick is a NaN reading (the output guard). The fused tick
(``hilrt_tick_fused``) runs the same readings through a replay of rows as compiled I/O
(:func:`replay_io`, no driver): the ticks it runs must match the Python tick's, the
ones that clip or are not finite must be handed back unchanged. The batch kernel of free runs
(``hilrt_kernel_run``) runs them too, less calibration offsets, each call to the first clipped
tick or the NaN row (:func:`_batch_check`). :func:`verify_for_run` refuses
the kernel for the whole process on any difference (the run uses the Python tick and says
why), and turns ``realtime.require_kernel: true`` without a verified kernel into an
InputError.
"""

from __future__ import annotations

import copy
import time

import numpy as np

from hilrt.rt.core import kernel as kn
from hilrt.rt.core.controller import Amplifier, DiscreteController
from hilrt.rt.driver.interface import CompiledIO
from hilrt.rt.errors import InputError
from hilrt.rt.formats import logschema as ls
from hilrt.rt.formats.channels import CONTROLLER_INPUTS, CONTROLLER_OUTPUTS
from hilrt.rt.formats.runconfig import RunConfig
from hilrt.rt.formats.ssfile import ControllerFile

N_LEGS = 6
KNOWN_ANSWER_TICKS = 48
"""Ticks compared (the last one a NaN reading)."""
SCALES = (1.0, 1.0, 0.5, 0.125)
"""Output scales cycled through (the soft start's and the stop ramp's gate)."""


def reference_controller(sample_time_s: float) -> tuple[ControllerFile, Amplifier]:
    """A 4-state controller and a 0.42 A amplifier for a run with no controller of its own."""
    rng = np.random.default_rng(26)
    a = rng.standard_normal((4, 4))
    a *= 0.9 / max(abs(np.linalg.eigvals(a)))  # stable: the state stays bounded
    cf = ControllerFile(
        a,
        rng.standard_normal((4, N_LEGS)),
        rng.standard_normal((N_LEGS, 4)),
        rng.standard_normal((N_LEGS, N_LEGS)),
        CONTROLLER_INPUTS,
        CONTROLLER_OUTPUTS,
        name="known-answer reference",
        sample_time_s=sample_time_s,
    )
    return cf, Amplifier(10.0, 0.42)


def _leg_checks(kernel: kn.Kernel) -> str | None:
    """The compiled leg check against the rule it implements, on a few fault patterns."""
    leg, valid, rec = np.zeros(N_LEGS), np.ones(12, dtype=np.bool_), ls.TickRecord()
    step = kn.TickStep(kernel, leg, valid, rec.buf, 0, 0, np.zeros(N_LEGS, np.int64), 1.0, 1.0)
    for bad_leg, value, invalid in ((None, 0.0, None), (3, np.nan, None), (0, np.inf, None),
                                    (None, 0.0, 8), (None, 0.0, 2)):  # fmt: skip
        leg[:], valid[:] = 1.5, True
        if bad_leg is not None:
            leg[bad_leg] = value
        if invalid is not None:
            valid[invalid] = False
        want = (0 if valid.all() else 2) | int(not (np.isfinite(leg).all() and valid[:6].all()))
        got = step.check(step.ptr)
        if got != want:
            return f"leg check {got}, the Python tick {want} (leg {bad_leg}, invalid {invalid})"
    return None


def _inputs(k: int) -> np.ndarray:
    """Tick k's leg readings (m/s^2): 1e-3 to 1e9 so legs clip; the last tick NaN."""
    if k == KNOWN_ANSWER_TICKS - 1:
        return np.full(N_LEGS, np.nan)  # the output guard: a NaN force never reaches a leg
    return np.random.default_rng(k).standard_normal(N_LEGS) * 10.0 ** (k % 13 - 3)


def replay_io(kernel: kn.Kernel, rows: np.ndarray, period_ns: int, t0_ns: int) -> CompiledIO:
    """Compiled I/O whose reading of row j is ``rows[j]`` (12 values, all valid; the
    excitation its column 2) and whose write steps nothing (kernel.c ``hilrt_rows_read`` /
    ``hilrt_rows_write``): the fused tick's own code run on known readings, no driver
    involved. ``rows`` must stay alive while it is used."""
    if rows.dtype != np.float64 or not rows.flags.c_contiguous or rows.shape[1] != 12:
        raise ValueError("the replayed rows must be contiguous float64 (n, 12)")
    return CompiledIO(
        read=kernel.rows_read,
        write=kernel.rows_write,
        context=int(rows.ctypes.data),
        counters=np.array([0, len(rows), 0], dtype=np.int64),
        t0_ns=t0_ns,
        period_ns=period_ns,
        window=lambda: (0, 0, 0),
        advance=lambda n: None,
    )


class _Pair:
    """A fresh copy of the run's controller and amplifier for each side: the compiled step
    (``step``, on ``rec``, ``leg`` and ``valid``) and the Python tick's calls (``ctrl_step``
    from ``leg_p`` into ``force_p``, ``convert`` into ``current_p``)."""

    def __init__(self, kernel: kn.Kernel, cf: ControllerFile, amplifier: Amplifier, period_ns: int):
        self.ctrl_c, self.ctrl_p = (
            DiscreteController(cf, period_ns),
            DiscreteController(cf, period_ns),
        )
        self.amp_c, self.amp_p = copy.deepcopy(amplifier), copy.deepcopy(amplifier)
        self.amp_c.saturations[:] = self.amp_p.saturations[:] = 0
        self.rec, self.leg = ls.TickRecord(), np.zeros(N_LEGS)
        self.valid = np.ones(12, dtype=np.bool_)
        off, amp = ls.FIELD_OFFSETS, self.amp_c
        self.step = kn.TickStep(
            kernel, self.leg, self.valid, self.rec.buf, off["force_cmd_n"],
            off["current_cmd_a"], amp.saturations, amp.inv_km, amp.limit_a,
        )  # fmt: skip
        self.step.bind_controller(*self.ctrl_c.kernel_view(), self.ctrl_c.n_states)
        self.leg_p, self.force_p = np.zeros(N_LEGS), np.zeros(N_LEGS)
        self.current_p = np.zeros(N_LEGS)
        self.ctrl_step = self.ctrl_p.stepper(self.leg_p, self.force_p)
        self.convert = self.amp_p.converter(self.force_p, self.current_p)


def _fused_check(
    kernel: kn.Kernel, cf: ControllerFile, amplifier: Amplifier, period_ns: int
) -> str | None:
    """The fused tick (``hilrt_tick_fused``) against the Python tick on the same readings:
    the ticks it runs give the same record (reading, force, current, tick, sample time,
    excitation, wake-up latency) and state; a tick the Python tick clips or finds not
    finite it hands back (FUSED.NOT_RUN) with nothing changed (then the Python tick's
    result stands in for it, as in the loop)."""
    pair = _Pair(kernel, cf, amplifier, period_ns)
    ctrl_c, ctrl_p, step, rec = pair.ctrl_c, pair.ctrl_p, pair.step, pair.rec
    force_p, current_p, leg_p = pair.force_p, pair.current_p, pair.leg_p
    ctrl_step, convert = pair.ctrl_step, pair.convert
    rows = np.zeros((KNOWN_ANSWER_TICKS, 12))
    for k in range(KNOWN_ANSWER_TICKS):
        rows[k, :N_LEGS] = _inputs(k)
    t0 = 1_000_000_007
    view = replay_io(kernel, rows, period_ns, t0)
    step.bind_fused(view, np.zeros(64, dtype=np.int64), 0, ring_wait=False)
    ran = 0
    for k in range(KNOWN_ANSWER_TICKS):
        scale = SCALES[k % len(SCALES)]
        step.set_fused_mode(True, scale, None)
        before = ctrl_c.state.copy()
        leg_p[:] = rows[k, :N_LEGS]
        ctrl_step()
        np.multiply(force_p, scale, out=force_p)
        runs = bool(np.isfinite(force_p).all()) and convert() == 0
        row, tick = int(view.counters[kn.C.ROW]), int(view.counters[kn.C.TICK])
        # odd ticks through the call's own sleep (to a deadline already past: no wait)
        deadline = time.monotonic_ns() - 1000 if k % 2 else -1
        got = step.fused(step.ptr, 1000 + k, deadline, 0, 17 + k)
        lat = 17 + k if deadline < 0 else step.woke_ns() - deadline
        if not runs:
            if got != kn.FUSED.NOT_RUN or view.counters[kn.C.ROW] != row:
                return f"fused tick {k}: ran ({got}) a tick the Python tick clips or guards"
            if ctrl_c.state.tobytes() != before.tobytes():
                return f"fused tick {k}: handed back, but the state changed"
            view.counters[kn.C.ROW], view.counters[kn.C.TICK] = row + 1, tick + 1
            ctrl_c.reset(ctrl_p.state.copy())  # the tick the Python tick runs instead
        else:
            ran += 1
            want = {
                "leg_accel_mps2": rows[k, :N_LEGS], "force_cmd_n": force_p,
                "current_cmd_a": current_p, "tick": [1000 + k],
                "t_ns": [t0 + tick * period_ns], "excitation_mps2": [rows[k, 2]],
                "wake_latency_ns": [lat],
            }  # fmt: skip
            if got < 0 or view.counters[kn.C.ROW] != row + 1:
                return f"fused tick {k}: handed back ({got}) a tick the Python tick runs"
            for name, value in want.items():
                field = getattr(rec, name)[: len(value)]
                if field.tobytes() != np.asarray(value, dtype=field.dtype).tobytes():
                    return f"fused tick {k}: {name} {field.tolist()}, want {list(value)}"
        if ctrl_c.state.tobytes() != ctrl_p.state.tobytes():
            return f"fused tick {k}: state {ctrl_c.state.tolist()}, want {ctrl_p.state.tolist()}"
    if step.fused_ticks != ran or ran == 0 or ran == KNOWN_ANSWER_TICKS:
        return f"fused ticks counted {step.fused_ticks}, run {ran} of {KNOWN_ANSWER_TICKS}"
    return None


BATCH_OFFSETS_MPS2 = np.array([0.01, -0.02, 0.0, 0.5, -1e-3, 2.0])
"""Calibration offsets the batch check subtracts (m/s^2), as a run after its window."""


def _batch_check(
    kernel: kn.Kernel, cf: ControllerFile, amplifier: Amplifier, period_ns: int
) -> str | None:
    """The batch kernel (``hilrt_kernel_run``, free runs) against the Python tick on the
    same replayed readings, less :data:`BATCH_OFFSETS_MPS2`: the first call with the output
    off (0 A, the controller not stepped), then calls at the cycled scales, each to the
    first saturated tick (where the kernel must stop) or the NaN row (where it must hand
    back). Every record it writes (reading, force, current, clipped legs, tick, time,
    excitation) and the state, to the bit."""
    pair = _Pair(kernel, cf, amplifier, period_ns)
    ctrl_c, ctrl_p, amp_c = pair.ctrl_c, pair.ctrl_p, pair.amp_c
    force_p, current_p, leg_p = pair.force_p, pair.current_p, pair.leg_p
    ctrl_step, convert, rec = pair.ctrl_step, pair.convert, pair.rec
    n_rows = KNOWN_ANSWER_TICKS
    rows = np.zeros((n_rows, 12))
    for k in range(n_rows):
        rows[k, :N_LEGS] = _inputs(k)
    t0, k0 = 1_000_000_007, 5000
    view = replay_io(kernel, rows, period_ns, t0)
    out = np.zeros((n_rows, ls.RECORD_SIZE), dtype=np.uint8)
    M, cv, cw, phase = ctrl_c.kernel_view()
    phase_word, vtmp = np.zeros(1, dtype=np.int64), np.zeros(12)
    offsets = BATCH_OFFSETS_MPS2.copy()
    p, w, f = kernel.args()
    p[kn.P.CM], p[kn.P.CV], p[kn.P.CW] = M.ctypes.data, cv.ctypes.data, cw.ctypes.data
    p[kn.P.PHASE], p[kn.P.REC] = phase_word.ctypes.data, rec.buf.ctypes.data
    p[kn.P.SATCOUNT], p[kn.P.VTMP] = amp_c.saturations.ctypes.data, vtmp.ctypes.data
    p[kn.P.VALID], p[kn.P.OFFSETS] = pair.valid.ctypes.data, offsets.ctypes.data
    p[kn.P.RECOUT] = out.ctypes.data
    w[kn.W.NC], w[kn.W.NORMON] = ctrl_c.n_states, 0
    kn.set_record_offsets(w)
    kn.set_driver_io(p, w, view)
    f[kn.F.INVKM], f[kn.F.LIMIT] = amplifier.inv_km, amplifier.limit_a
    f[kn.F.LIMIT2] = amplifier.limit_a * amplifier.limit_a
    run = kernel.bind(p, w, f)
    records = ls.TickRecord()
    k, call, clipped = 0, 0, 0
    while k < n_rows:
        enable = call > 0
        gate = SCALES[call % len(SCALES)] if enable else 0.0
        n = 3 if call == 0 else n_rows - k
        w[kn.W.I0], w[kn.W.K0], w[kn.W.T0] = k, k0 + k, t0 - k0 * period_ns
        w[kn.W.ENABLE], f[kn.F.GATE], w[kn.W.RUNNING] = int(enable), gate, 1
        phase_word[0] = phase[0]
        done = run(n)
        phase[0] = int(phase_word[0])
        reason = int(w[kn.W.REASON])
        for j in range(k, k + done):
            np.subtract(rows[j, :N_LEGS], offsets, out=leg_p)
            sat_p = 0
            if enable:
                ctrl_step()
                if gate != 1.0:
                    np.multiply(force_p, gate, out=force_p)
                sat_p = convert()
            else:
                force_p[:] = current_p[:] = 0.0
            records.buf[:] = out[j - k]
            want = {
                "leg_accel_mps2": leg_p, "force_cmd_n": force_p, "current_cmd_a": current_p,
                "saturated_mask": [sat_p], "tick": [k0 + j], "t_ns": [t0 + j * period_ns],
                "excitation_mps2": [rows[j, 2]], "wake_latency_ns": [0],
            }  # fmt: skip
            for name, value in want.items():
                field = getattr(records, name)[: len(value)]
                if field.tobytes() != np.asarray(value, dtype=field.dtype).tobytes():
                    return f"batch tick {j}: {name} {field.tolist()}, want {list(value)}"
            clipped += sat_p != 0
            if sat_p and j != k + done - 1:
                return f"batch tick {j}: clipped, but the batch went on"
        if ctrl_c.state.tobytes() != ctrl_p.state.tobytes():
            return f"batch call {call}: state {ctrl_c.state.tolist()}, want {ctrl_p.state.tolist()}"
        k += done
        if reason == kn.R.SENSOR:  # handed back unrun: only the NaN row may be
            break
        want_reason = kn.R.ALL if done == n else kn.R.SATURATED
        if done == 0 or reason != want_reason or (done < n and not sat_p):
            return f"batch call {call}: stopped after {done} of {n} ticks (reason {reason})"
        call += 1
    if k != n_rows - 1:
        return f"batch: handed back at tick {k}, the NaN reading is tick {n_rows - 1}"
    if not np.array_equal(amp_c.saturations, pair.amp_p.saturations):
        return f"batch saturation counts {amp_c.saturations}, want {pair.amp_p.saturations}"
    if clipped == 0 and amplifier.limit_a > 0:
        return "no batch tick clipped: the check did not reach the amplifier's clip"
    return None


def known_answer(
    kernel: kn.Kernel, cf: ControllerFile, amplifier: Amplifier, period_ns: int
) -> str | None:
    """The first difference between the compiled and the Python tick (None: identical):
    the leg check, the per-tick step, the fused tick and the batch kernel."""
    why = (
        _leg_checks(kernel)
        or _fused_check(kernel, cf, amplifier, period_ns)
        or _batch_check(kernel, cf, amplifier, period_ns)
    )
    if why is not None:
        return why
    pair = _Pair(kernel, cf, amplifier, period_ns)
    ctrl_c, ctrl_p, step, rec, leg = pair.ctrl_c, pair.ctrl_p, pair.step, pair.rec, pair.leg
    amp_c, amp_p, force_p, current_p = pair.amp_c, pair.amp_p, pair.force_p, pair.current_p
    leg_p, ctrl_step, convert = pair.leg_p, pair.ctrl_step, pair.convert
    clipped = 0
    for k in range(KNOWN_ANSWER_TICKS):
        y = _inputs(k)
        scale = SCALES[k % len(SCALES)]
        leg[:], leg_p[:] = y, y
        sat_c = step.tick(step.ptr, scale)
        ctrl_step()
        if not np.isfinite(force_p).all():
            sat_p = -1
        else:
            if scale != 1.0:
                np.multiply(force_p, scale, out=force_p)
            sat_p = convert()
            clipped += sat_p != 0
        if sat_c != sat_p:
            return f"tick {k}: clipped legs {sat_c:#x}, the Python tick {sat_p:#x}"
        for name, got, want in (
            ("force_cmd_n", rec.force_cmd_n, force_p),
            ("state", ctrl_c.state, ctrl_p.state),
        ) + ((("current_cmd_a", rec.current_cmd_a, current_p),) if sat_p >= 0 else ()):
            if got.tobytes() != want.tobytes():
                return f"tick {k}: {name} {got.tolist()}, the Python tick {want.tolist()}"
    if not np.array_equal(amp_c.saturations, amp_p.saturations):
        return f"saturation counts {amp_c.saturations}, the Python tick {amp_p.saturations}"
    if clipped == 0 and amplifier.limit_a > 0:
        return "no tick clipped: the check did not reach the amplifier's clip"
    return None


def verify(cf: ControllerFile | None, amplifier: Amplifier, period_ns: int) -> str | None:
    """The known-answer check on the loaded kernel (none loaded: nothing to check, None);
    on a difference the kernel is refused for this process and the difference returned."""
    kernel = kn.load()
    if kernel is None:
        return None
    if cf is None:  # no controller of the run's own: the reference one
        cf, amplifier = reference_controller(period_ns * 1e-9)
    why = known_answer(kernel, cf, amplifier, period_ns)
    if why is not None:
        kn.refuse(f"failed its known-answer check ({why})")
    return why


def verify_for_run(cf: ControllerFile | None, amplifier: Amplifier, cfg: RunConfig) -> None:
    """Before the run's driver exists: :func:`verify`; InputError when the run config
    requires the compiled tick (``realtime.require_kernel``) and it is not available."""
    verify(cf, amplifier, cfg.period_ns)
    if cfg.require_kernel and kn.load() is None:
        raise InputError(
            cfg.source,
            "realtime.require_kernel",
            f"true, but the compiled tick is {kn.unavailable_reason}",
        )
