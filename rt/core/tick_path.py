"""Which tick a run's loop runs, chosen once before the first tick; one start-up line says which.

From the fastest to the always-available, each where the one before cannot serve the run:

* **batch** (free runs only, :func:`batch_refusal`): quiet stretches of ticks in the compiled
  kernel (:func:`hilrt.rt.core.batch.run_batched`), the rest tick by tick as below;
* **fused** (:func:`fused_refusal`): a quiet tick is one C call from the driver's compiled
  read to the log hand-off (``hilrt_tick_fused``), bound here (:func:`bind_fused`) and run
  by :meth:`hilrt.rt.core.loop.Loop.run_ticks` while nothing in the tick needs Python;
* **compiled step** (:func:`tick_refusal`): the loop's tick with its fault check and its
  controller + output guard + scale + amplifier as one C call each
  (:class:`hilrt.rt.core.kernel.TickStep`), and the driver's compiled read and write where
  it offers them (:meth:`hilrt.rt.driver.interface.DaqDriver.compiled_io`);
* **Python tick**: the loop's tick with its numpy calls (no compiled kernel, or a run the
  kernel does not support).

Every path gives the same records to the bit (tests/test_tick_kernel.py,
tests/test_batch_kernel.py). :func:`choose` sets the loop's ``tick_kernel``, ``driver_io``,
``tick_line`` and ``kernel_line`` and returns the runner, ``run(n_ticks, status_every)``.
"""

from __future__ import annotations

from collections.abc import Callable

from hilrt.rt.core import batch
from hilrt.rt.core import kernel as kn
from hilrt.rt.core.console import logger as console_logger
from hilrt.rt.core.controller import Amplifier, DiscreteController
from hilrt.rt.formats import logschema as ls


def _step_refusal(parts) -> str | None:
    """What both compiled paths lack in the run's parts (None: nothing)."""
    if type(parts.controller) is not DiscreteController:
        return "no controller, or not the plain DiscreteController"
    if type(parts.amplifier) is not Amplifier:
        return "not the plain Amplifier"
    if parts.test_force is not None:
        return "identification test force"
    return None


def batch_refusal(loop) -> str | None:
    """Why this run cannot use the batch kernel (None: it can)."""
    parts = loop.parts
    if not parts.config.free_run:
        return "paced run"
    if loop.log is not None:
        return "logging on"
    if loop.live_commands is not None or loop.live_scale is not None:
        return "live view"
    why = _step_refusal(parts)
    if why is not None:
        return why
    if loop.slew is not None or loop.thermal is not None:
        return "slew or thermal limit"
    if kn.load() is None:
        return f"the compiled tick is {kn.unavailable_reason}"
    if loop.driver_io is None:
        return f"driver {parts.driver.name!r} has no compiled I/O for this config"
    rec, reading = loop.rec, loop.reading
    if reading.values.ctypes.data != rec.buf.ctypes.data + ls.READING_OFFSET:
        return "the reading is not the record's"
    return None


def tick_refusal(loop) -> str | None:
    """Why this run's tick cannot use the compiled per-tick step (None: it can). The
    calibration window, live scale, slew and thermal limits stay Python calls around it."""
    rec, reading = loop.rec, loop.reading
    why = _step_refusal(loop.parts)
    if why is not None:
        return why
    for name, a in (("force_cmd_n", rec.force_cmd_n), ("current_cmd_a", rec.current_cmd_a)):
        if a.ctypes.data != rec.buf.ctypes.data + ls.FIELD_OFFSETS[name]:
            return f"the record's {name} is not in its buffer"
    if not (reading.leg_accel_mps2.flags.c_contiguous and reading.valid.flags.c_contiguous):
        return "the reading's buffers are not contiguous"
    if kn.load() is None:
        return f"the compiled tick is {kn.unavailable_reason}"
    return None


def tick_step(loop) -> kn.TickStep:
    """The compiled per-tick step bound to this loop's reading, record and amplifier (the
    controller is bound by the tick loop; see :func:`tick_refusal` first)."""
    kernel, rec, amp = kn.load(), loop.rec, loop.parts.amplifier
    assert kernel is not None
    return kn.TickStep(
        kernel,
        loop.reading.leg_accel_mps2,
        loop.reading.valid,
        rec.buf,
        ls.FIELD_OFFSETS["force_cmd_n"],
        ls.FIELD_OFFSETS["current_cmd_a"],
        amp.saturations,
        amp.inv_km,
        amp.limit_a,
    )


def fused_refusal(loop) -> str | None:
    """Why this run's quiet ticks cannot be one fused C call each (hilrt.rt.core.kernel
    ``TickStep.fused``; None: they can). Needs the compiled per-tick step
    (:func:`tick_refusal`) and the driver's compiled I/O without a fault schedule; the slew
    and thermal limits are Python calls, so they keep every tick in Python."""
    if loop.slew is not None or loop.thermal is not None:
        return "slew or thermal limit"
    io = loop.driver_io
    if io is None:
        return f"driver {loop.parts.driver.name!r} has no compiled I/O for this config"
    if loop.reading.values.ctypes.data != loop.rec.buf.ctypes.data + ls.READING_OFFSET:
        return "the reading is not the record's"
    if io.faults_scheduled:
        return "injected faults"
    if loop.log is not None and loop.log.tick_ring_args(loop.rec.buf) is None:
        return "the log has no ring for a push in C"
    return None


def bind_fused(loop, step: kn.TickStep) -> None:
    """Bind ``step``'s fused tick to this loop's driver, compute record and log ring
    (after the driver's activation: its t0; see :func:`fused_refusal` first)."""
    log = loop.log
    ring = 0 if log is None else log.tick_ring_args(loop.rec.buf)
    step.bind_fused(loop.driver_io, loop.compute_record, ring, ring_wait=loop.parts.config.free_run)


def choose(loop) -> Callable[[int, int], int]:
    """The runner for this run (after the driver's activation: its compiled I/O is asked
    for here), the choice said on stderr."""
    why = tick_refusal(loop)
    loop.tick_kernel = tick_step(loop) if why is None else None
    loop.tick_line = "tick: compiled tick" if why is None else f"tick: Python tick (slower: {why})"
    loop.driver_io = None if why is not None else loop.parts.driver.compiled_io(loop.reading)
    if loop.driver_io is not None:
        loop.tick_line += ", driver read/write compiled"
        fused_why = fused_refusal(loop)
        if fused_why is None:
            bind_fused(loop, loop.tick_kernel)
            loop.tick_line += ", quiet ticks fused"
            if loop.sleep_in_c:
                loop.tick_line += " with their sleep"
        else:
            loop.tick_line += f", no fused tick ({fused_why})"
    say = console_logger("hilrt run")
    (say.info if kn.load() is not None else say.warning)("%s; %s", loop.tick_line, loop.sleep_line)
    if not loop.parts.config.free_run:
        return loop.run_ticks
    why = batch_refusal(loop)
    if why is None:
        loop.kernel_line = "free run: compiled batch kernel (hilrt.rt.core.batch)"
        say.info("%s", loop.kernel_line)
        return lambda n, every: batch.run_batched(loop, n, every)
    loop.kernel_line = f"free run: Python tick path ({why})"
    say.info("%s", loop.kernel_line)
    return loop.run_ticks
