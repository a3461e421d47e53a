"""The fixed-rate loop: read the DAQ, run the controller, saturate, write, hand off to the log.

:func:`hilrt.rt.core.prepare.prepare` (re-exported here) validates everything and builds the
parts (nothing activated, no log file); :class:`Loop` runs them; free runs go in batches
through :mod:`hilrt.rt.core.batch` where it supports the run. Where the compiled kernel is built
(rt/core/kernel.c; ``HILRT_KERNEL=0`` turns it off) the tick's fault check and its controller +
output guard + scale + amplifier are one C call each (:class:`hilrt.rt.core.kernel.TickStep`),
with the same records to the bit; with a driver's compiled I/O a quiet tick is one fused C
call from the read to the log hand-off (``hilrt_tick_fused``). Which of these runs is chosen
once per run in :mod:`hilrt.rt.core.tick_path` (docs/architecture.md).
The per-tick body (:meth:`Loop.run_ticks`) touches only preallocated buffers: the tick record
(hilrt.rt.formats.logschema.TickRecord) *is* the reading, the controller output and the
command, so handing a tick to the logger is one copy into shared memory. No logging call,
no f-string, no lock, no thread in this process.

Safety: the supervisor (hilrt.rt.core.supervisor, docs/supervisor.md) decides each tick's output
scale: DISARMED/CALIBRATING/FAULT 0 A, ARMING a soft-start ramp, STOPPING a controlled stop.
Any driver fault, NaN or invalid leg channel gives 0 A on that tick (the controller state is
held, not fed the bad sample); the transitions are logged as events; sensor loss for
``limits.sensor_loss_s``, an open interlock, saturation held too long, a diverging state
latch FAULT (0 A in that tick); with ``on_fault: stop``, or when the overrun policy says
so, or the logger asks (disk low) or dies, the loop stops safely: 0 A, amplifiers
disabled, log finished.

Size: over 500 lines because the tick body binds everything it touches as locals of one
function (no attribute lookups per tick), and what swaps those parts between ticks (reload,
calibration, the supervisor hooks) reads and writes the loop's own state beside it.
"""

from __future__ import annotations

import math
import signal
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hilrt.rt.core import batch, tick_path
from hilrt.rt.core import kernel as kn
from hilrt.rt.core import supervisor as sv
from hilrt.rt.core.amplifier_limits import SlewLimit, ThermalLimit
from hilrt.rt.core.console import logger as console_logger
from hilrt.rt.core.controller import DiscreteController
from hilrt.rt.core.prepare import Prepared, prepare  # noqa: F401 (the run API's names)
from hilrt.rt.core.ratekeeper import RateKeeper, ring_in_order
from hilrt.rt.core.realtime import CompiledSleeper, SpinFinishSleeper
from hilrt.rt.core.sensor_offsets import OffsetAccumulator, check_offsets
from hilrt.rt.driver.interface import Command, Reading, between_ticks_by
from hilrt.rt.errors import InputError
from hilrt.rt.formats import logschema as ls
from hilrt.rt.formats.channels import LEG_ACCEL
from hilrt.rt.formats.ssfile import load_controller

# Loop fault codes (above logschema.LOOP_FAULT_BASE) and stop reasons.
FAULT_SENSOR = ls.LOOP_FAULT_BASE + 1
"""NaN or invalid leg channel this tick."""
FAULT_OUTPUT = ls.LOOP_FAULT_BASE + 2
"""The controller's force is not finite (NaN or inf): 0 A, the supervisor latches FAULT."""
FAULT_DRIVER_EXCEPTION = ls.LOOP_FAULT_BASE + 3
"""The driver's read or write raised: 0 A, amplifiers disabled, the run stops (exit 3)."""
LOOP_FAULT_NAMES = {
    FAULT_SENSOR: "sensor (NaN or invalid leg channel)",
    FAULT_OUTPUT: "controller output not finite",
    FAULT_DRIVER_EXCEPTION: "driver raised an exception (see stderr)",
}
STOP_DONE = 0
STOP_SIGNAL = 1
STOP_OVERRUNS = 2
STOP_SENSORS = 3
STOP_LOGGER = 4
STOP_FAULT = 5
STOP_EXCEPTION = 6
STOP_NAMES = {
    STOP_DONE: "duration reached",
    STOP_SIGNAL: "signal",
    STOP_OVERRUNS: "consecutive overruns",
    STOP_SENSORS: "sensor faults in a row",
    STOP_LOGGER: "logger asked to stop (disk low or write failure) or died",
    STOP_FAULT: "supervisor fault (on_fault: stop)",
    STOP_EXCEPTION: "driver fault: an exception in the driver or the loop (see stderr)",
}
SAFETY_STOPS = (STOP_OVERRUNS, STOP_SENSORS, STOP_LOGGER, STOP_FAULT, STOP_EXCEPTION)
_FAULT_STOPS = {
    sv.SENSOR_LOSS: STOP_SENSORS,
    sv.OVERRUNS: STOP_OVERRUNS,
    sv.LOGGER_DEAD: STOP_LOGGER,
    sv.DISK_LOW: STOP_LOGGER,
}
"""The stop reason of a fault with ``on_fault: stop`` (others: STOP_FAULT)."""
COUNTER_NAMES = (
    "cycles",
    "overruns",
    "worst_latency_ns",
    "sensor_fault_ticks",
    "driver_fault_ticks",
    *(f"saturations_leg{i}" for i in range(1, 7)),
)
EV_CONTROLLER_RELOADED = 200
EV_CONTROLLER_REJECTED = 201
EV_CONTROLLER_JUMPED = 202
EV_SENSOR_OFFSET = 203
JUMP_TOLERANCE_N = 1e-9
"""A reload whose best starting state leaves an output mismatch above this (N, per leg)
cannot be bumpless (a static gain, or C without full row rank): logged as
``controller_reloaded_jump``, a warning."""
LOOP_EVENT_TYPES = {
    EV_CONTROLLER_RELOADED: ls.EventType(
        "controller_reloaded",
        ls.LEVEL_INFO,
        "controller file reloaded (SIGHUP), bumpless: measured output jump {f:.3g} N",
    ),
    EV_CONTROLLER_JUMPED: ls.EventType(
        "controller_reloaded_jump",
        ls.LEVEL_WARNING,
        "controller file reloaded (SIGHUP), NOT bumpless (static gain or C rank-deficient): "
        "measured output jump {f:.3g} N",
    ),
    EV_SENSOR_OFFSET: ls.EventType(
        "sensor_offset",
        ls.LEVEL_INFO,
        "calibration: leg {i} accelerometer offset {f:.4g} m/s^2, subtracted from now on",
    ),
    EV_CONTROLLER_REJECTED: ls.EventType(
        "controller_rejected",
        ls.LEVEL_ERROR,
        "controller reload (SIGHUP) rejected, the running controller continues (see stderr)",
    ),
}
_NO_TICK = int(np.iinfo(np.uint64).max)
"""The tick record's index before the first tick completes."""
ALL_VALID = ls.ALL_VALID_MASK
_VALID_BITS = (1 << np.arange(12)).astype(np.int64)


@dataclass
class LoopResult:
    """What the run did; printed as the summary and returned by the Python API."""

    ticks: int = 0
    stop_reason: int = STOP_DONE
    overruns: int = 0
    """Missed deadlines (every deadline that passed while a tick ran)."""
    overrun_cycles: int = 0
    """Ticks that ended after the next deadline (one per late tick, however late)."""
    fused_ticks: int = 0
    """Ticks run as one fused C call (rt/core/kernel.c ``hilrt_tick_fused``); the rest ran the
    Python tick (with its compiled steps where built)."""
    worst_latency_ns: int = 0
    latency_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    compute_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    saturations: list[int] = field(default_factory=list)
    sensor_fault_ticks: int = 0
    driver_fault_ticks: int = 0
    output_fault_ticks: int = 0
    """Ticks whose controller force was not finite (0 A that tick, FAULT latched)."""
    wall_s: float = 0.0
    log: dict[str, Any] = field(default_factory=dict)
    realtime_warnings: list[str] = field(default_factory=list)
    state_ticks: dict[str, int] = field(default_factory=dict)
    """Ticks spent in each supervisor state."""
    supervisor_records: list = field(default_factory=list)
    """The supervisor's records (hilrt.rt.core.supervisor.Record), in order."""
    final_state: str = "DISARMED"
    fault_cause: str | None = None
    """The event that latched FAULT, if the run ended in FAULT."""
    live: dict[str, Any] = field(default_factory=dict)
    """The live server's client report (hilrt.rt.live), empty without live view."""

    @property
    def stop_name(self) -> str:
        return STOP_NAMES.get(self.stop_reason, str(self.stop_reason))


class Loop:
    """The real-time loop over prepared parts; see the module docstring."""

    def __init__(self, parts: Prepared, log=None, status=None):
        self.parts = parts
        self.log = log
        """A hilrt.rt.log.handle.LogHandle, or None (logging off)."""
        self.status = status
        """Called as status(loop) about every status_interval_s, between ticks, or None."""
        cfg = parts.config
        self.rec = log.tick_record if log is not None else ls.TickRecord()
        self.reading = Reading(values=self.rec.reading_values)
        self.command = Command()
        self.command.current_a = self.rec.current_cmd_a
        self.keeper = RateKeeper(
            cfg.period_ns,
            policy=cfg.overrun_policy,
            stop_after=cfg.overrun_stop_after,
            grace_s=cfg.overrun_grace_s,
            # A hardware-timed driver (paces_loop) blocks in read() on its sample clock: the
            # keeper then does not sleep, and late samples are the driver's to detect.
            free_running=cfg.free_run or parts.driver.paces_loop,
            sleep_until=self._sleeper(),
            record=1 << 16,
        )
        self.stop_request = 0
        self.reload_request = False
        self.arm_request = -1
        """sv.ARM / sv.DISARM / sv.RESET asked for by a signal handler or the control
        channel (-1: none); the loop hands it to the supervisor between two ticks."""
        sc = cfg.supervisor
        self.supervisor = sv.Supervisor(
            cfg.period_ns,
            ramp_s=sc.ramp_s,
            stop_ramp_s=sc.stop_ramp_s,
            calibrate_s=sc.calibrate_s,
            calibration_check=self._check_calibration,
            sensor_loss_s=sc.sensor_loss_s,
            saturation_s=sc.saturation_s,
            on_start=self._on_start,
            notify=self._on_supervisor,
        )
        self.offsets = (
            OffsetAccumulator([s.name for s in LEG_ACCEL], self.supervisor.calibrate_ticks)
            if self.supervisor.calibrate_ticks >= 2
            else None
        )
        """Leg-accelerometer offsets measured in CALIBRATING (None: no calibration window)."""
        self.state_norm_max = sc.state_norm_max
        self.slew = None if sc.slew_a_per_ms is None else SlewLimit(sc.slew_a_per_ms, cfg.period_ns)
        self.thermal = (
            None
            if sc.rms_limit_a is None
            else ThermalLimit(sc.rms_limit_a, sc.rms_window_s, cfg.period_ns)
        )
        self.live_commands = None
        """The live view's command mailbox, served between ticks (hilrt.rt.live.loopside
        LoopCommands; hilrt.rt.live.session binds it), or None."""
        self.live_scale = None
        """The live view's ramped output scale (loopside.OutputScale), or None (1)."""
        self.helper_pids: dict[str, int] = {}
        """Helper processes besides the logger (the live server: ``{"live": pid}``), placed
        off the loop's CPUs with the logger before the first tick (:meth:`_place_helpers`)."""
        self.helper_placement = None
        """What :meth:`_place_helpers` did (hilrt.rt.core.realtime.HelperPlacement), or None."""
        self.supervisor_records: list[sv.Record] = []
        """Every supervisor record of the run (transitions, notes, refusals)."""
        self.compute_record = np.zeros(1 << 16, dtype=np.int64)
        self.sensor_fault_ticks = 0
        self.driver_fault_ticks = 0
        self.output_fault_ticks = 0
        """Ticks whose controller force was not finite (0 A; FAULT latched)."""
        self.ticks = 0
        self.counters = log.counters if log is not None else np.zeros(len(COUNTER_NAMES), np.int64)
        """The status counters (COUNTER_NAMES), shared with the logger when logging."""
        self.last_sat = 0
        """The last tick's saturation mask (the supervisor's input on the next tick)."""
        self.batch_records: np.ndarray | None = None
        """For verification: a (ticks, RECORD_SIZE) uint8 array the free-running batch path
        (hilrt.rt.core.batch) fills with every tick's record; None: not kept."""
        self.kernel_line = ""
        """How a free run ran: the compiled batch kernel, or the Python path and why."""
        self.tick_line = ""
        """Which tick step runs: the compiled one (rt/core/kernel.c) or the Python calls, why."""
        self.tick_kernel = None
        """The compiled per-tick step (hilrt.rt.core.kernel.TickStep), set by ``run`` when the
        kernel supports the run; None: the Python calls."""
        self.driver_io = None
        """The driver's compiled read and write for this run
        (hilrt.rt.driver.interface.CompiledIO, asked by ``run`` when the tick is compiled), or
        None."""
        from hilrt.rt.core.sdnotify import SdNotifier

        notifier = SdNotifier()
        self.notifier = notifier if notifier.enabled else None
        """systemd notify (READY=1 once ticking, STOPPING=1 on the way down), or None."""

    def _sleeper(self):
        """The keeper's sleep: None for a free run or a hardware-paced driver (no sleep)
        and for ctypes ``clock_nanosleep`` where the kernel is not built; the spin-finish
        sleeper with ``realtime.spin_us``; else the compiled sleep, which reads the
        wake-up time in C as cyclictest does (rt/core/kernel.c, ``HILRT_KERNEL=0`` turns it
        off). Sets :attr:`sleep_line` and :attr:`sleep_in_c`."""
        cfg = self.parts.config
        self.sleep_in_c = False
        """True with the compiled sleep: a fused tick then sleeps inside its own C call."""
        if cfg.free_run or self.parts.driver.paces_loop:
            self.sleep_line = "sleep: none (free run or hardware-paced driver)"
            return None
        if cfg.spin_us > 0:
            self.sleep_line = f"sleep: clock_nanosleep, then spin {cfg.spin_us:g} us"
            return SpinFinishSleeper(round(cfg.spin_us * 1e3)).sleep_until
        k = kn.load()
        if k is None:
            self.sleep_line = "sleep: clock_nanosleep via ctypes (no compiled tick)"
            return None
        self.sleep_line = "sleep: clock_nanosleep, wake-up time read in C (rt/core/kernel.c)"
        self.sleep_in_c = True
        return CompiledSleeper(k.sleep_until).sleep_until

    def _place_helpers(self, loop_cpus, fifo: bool) -> None:
        """Before the first tick of a real-time run (pinned or SCHED_FIFO): the logger and
        live-server processes to the CPUs the loop does not use, at SCHED_BATCH and lower
        priority (``realtime.helper_cpus`` / ``helper_nice``); one start-up line says where."""
        from hilrt.rt.core.realtime import place_helpers

        cfg = self.parts.config
        pids = dict(self.helper_pids)
        if self.log is not None and self.log.pid is not None:
            pids = {"logger": self.log.pid, **pids}
        if not pids or not (loop_cpus or fifo):
            return
        placed = place_helpers(
            pids, loop_cpus=loop_cpus, cpus=cfg.helper_cpus, nice=cfg.helper_nice
        )
        self.helper_placement = placed
        say = console_logger("hilrt run")
        say.info("%s", placed.line())
        for line in placed.warnings:
            say.warning("%s", line)

    def request_mode(self, active: bool) -> None:
        """Arm (soft start, filter from rest) or disarm (controlled stop) after the
        current tick (SIGUSR1 / SIGUSR2)."""
        self.arm_request = sv.ARM if active else sv.DISARM

    def request(self, event: int) -> None:
        """Hand ``sv.ARM``, ``sv.DISARM`` or ``sv.RESET`` to the supervisor after the
        current tick."""
        self.arm_request = event

    @property
    def active(self) -> bool:
        """True while the controller drives the legs (ARMING, ACTIVE, STOPPING)."""
        return self.supervisor.running

    def _on_start(self) -> None:
        """Every entry to ARMING: the filter starts from rest, the limits from 0 A."""
        if self.parts.controller is not None:
            self.parts.controller.reset()
        if self.slew is not None:
            self.slew.reset()

    def _check_calibration(self) -> tuple[bool, float]:
        """The CALIBRATING verdict (rare path, inside the tick that ends the window): the
        offsets and noise within the run config's bounds are accepted and logged, one event
        per leg; otherwise arming is refused, the reasons on stderr."""
        acc = self.offsets
        if acc is None:
            return True, 0.0
        sc = self.parts.config.supervisor
        try:
            m = acc.finish()
            bad = check_offsets(m, sc.max_offset_mps2, sc.max_noise_rms_mps2)
        except ValueError as exc:  # fewer than 2 finite samples in the window
            m, bad = None, [str(exc)]
        acc.accept(not bad)
        if bad:
            console_logger("hilrt run").error("calibration refused arming: %s", "; ".join(bad))
            return False, float(np.max(np.abs(m.offset_mps2))) if m is not None else 0.0
        if self.log is not None:
            for leg, off in enumerate(m.offset_mps2, start=1):
                self.log.push_event(int(self.reading.timestamp_ns), EV_SENSOR_OFFSET, leg, off)
        return True, float(np.max(np.abs(m.offset_mps2)))

    def _on_supervisor(self, k: int, code: int, value: float) -> None:
        """A supervisor record (rare path): log it; a fault ends the run when asked to."""
        rec = sv.Record(k, *sv.unpack(code), value)
        self.supervisor_records.append(rec)
        if self.log is not None:
            self.log.push_event(int(self.reading.timestamp_ns), ls.EV_SUPERVISOR, code, value)
        if rec.new == sv.FAULT and self.parts.config.supervisor.on_fault == "stop":
            self.request_stop(_FAULT_STOPS.get(rec.event, STOP_FAULT))

    def request_reload(self) -> None:
        """Reload the controller file after the current tick (SIGHUP)."""
        self.reload_request = True

    def _reload_controller(self, y: np.ndarray, u_now: np.ndarray, t_ns: int):
        """Load, validate and switch to the controller file again, bumplessly if it can.

        Runs between two ticks (file I/O: that cycle may overrun, and is counted). The new
        filter's state is set so C x0 + D y equals the old filter's next output with the
        input held (least squares; exact when C has full row rank), so the command does not
        jump: what remains is (D_new - D_old) times the input's change over one tick, and is
        measured and logged on the next tick (:meth:`_report_reload_jump`). A reload is only ever
        applied or rejected: any error (bad file, undecodable text, a failing solve) rejects
        it and the running controller continues. Returns ``(controller, event)``: the
        controller to use from the next tick on, and the event to log with the output step
        measured on that tick (None when rejected).
        """
        parts = self.parts
        old = parts.controller
        try:
            if parts.config.controller_path is None:
                raise InputError(parts.config.source, "controller", "no controller file to reload")
            cf = load_controller(parts.config.controller_path)
            new = DiscreteController(cf, parts.config.period_ns, str(parts.config.controller_path))
            sat = cf.saturation
            if (
                sat.force_constant_n_per_a
                != parts.controller_file.saturation.force_constant_n_per_a
                or sat.current_limit_a != parts.controller_file.saturation.current_limit_a
            ):
                raise InputError(
                    parts.config.controller_path,
                    "saturation",
                    "amplifier limits differ from the running controller's; restart "
                    "the service to change them",
                )
            # the old filter's next output with the input held: the new one continues it
            target = u_now if old is None else old.file.C @ old.state + old.file.D @ y
            x0 = new.bumpless_state(y, target)
            mismatch = float(np.max(np.abs(cf.C @ x0 + cf.D @ y - target)))
            if not math.isfinite(mismatch):
                raise InputError(parts.config.controller_path, None, "no finite starting state")
        except Exception as exc:  # a reload must never end the loop
            console_logger("hilrt run").error(
                "SIGHUP reload rejected, old controller keeps running: %s", exc
            )
            if self.log is not None:
                self.log.push_event(t_ns, EV_CONTROLLER_REJECTED, 0, 0.0)
            return old, None
        new.reset(x0)
        parts.controller, parts.controller_file = new, cf
        if mismatch > JUMP_TOLERANCE_N:
            console_logger("hilrt run").warning(
                "SIGHUP reload cannot be bumpless (%d states): the output may step by %.3g N",
                cf.n_states,
                mismatch,
            )
            return new, EV_CONTROLLER_JUMPED
        return new, EV_CONTROLLER_RELOADED

    def _on_exception(self, exc: Exception) -> None:
        """An exception escaped a tick (a driver's read or write, in practice): report it
        on stderr and in the log as a driver fault, and stop (0 A, amplifiers disabled by
        ``run``'s deactivate; exit 3)."""
        self.driver_fault_ticks += 1
        console_logger("hilrt run").error(
            "driver fault at tick %d: %s: %s; stopping at 0 A",
            self.ticks,
            type(exc).__name__,
            exc,
            exc_info=exc,
        )
        if self.log is not None:
            self.log.push_event(
                int(self.reading.timestamp_ns), ls.EV_FAULT, FAULT_DRIVER_EXCEPTION, 0.0
            )
        self.stop_request = STOP_EXCEPTION

    def _report_reload_jump(self, old, event: int, off: bool, scale: float) -> None:
        """Log the output jump a reload caused, measured on the tick after it (rare path):
        max over legs of |new controller's force - the old controller's on the same
        sample| (N, both scaled alike); 0 when the output was off that tick."""
        if self.log is None:
            return
        jump = 0.0
        if not off:
            u_old = np.zeros(6)
            old.step(self.reading.leg_accel_mps2, u_old)
            jump = float(np.max(np.abs(self.rec.force_cmd_n - scale * u_old)))
        n = self.parts.controller.n_states
        self.log.push_event(int(self.reading.timestamp_ns), event, n, jump)

    def request_stop(self, reason: int = STOP_SIGNAL) -> None:
        """Ask the loop to stop after the current tick (signal handlers call this)."""
        if not self.stop_request:
            self.stop_request = reason

    # ---------------------------------------------------------------- the hot path
    def run_ticks(self, n_ticks: int, status_every: int) -> int:
        """Run up to n_ticks (-1: until stopped) tick by tick: the loop's own tick, the
        real-time path and the batch path's ticks between batches
        (:func:`hilrt.rt.core.batch.run_batched`). Returns the stop reason."""
        rec, reading, command = self.rec, self.reading, self.command
        driver, keeper, amp = self.parts.driver, self.keeper, self.parts.amplifier
        ctrl = self.parts.controller
        # Every per-tick callable is bound here, once: the body does no attribute lookup
        # on the common path (a subclass's or a test's override is bound the same way).
        read, write, wait = driver.read, driver.write, keeper.wait
        between = driver.between_ticks  # the driver's background step, or None
        between_by = between_ticks_by(self.parts.config.period_ns)  # ... run only in a
        # tick that has used less than that (wake-up latency + body): never on a late one
        log = self.log
        rec_buf = rec.buf
        # one C call where the kernel is built; a free run waits for the logger (no
        # deadline, nothing dropped)
        push_tick = (
            None if log is None else log.tick_pusher(rec_buf, wait=self.parts.config.free_run)
        )
        push_event = log.push_event if log is not None else None
        counters = self.counters
        leg = reading.leg_accel_mps2
        valid = reading.valid
        force = rec.force_cmd_n
        current = rec.current_cmd_a
        zeros6 = np.zeros(6)
        finite0 = zeros6.dot  # 0 . x is 0 for finite x, NaN when any entry is NaN or inf
        valid_bytes, valid_legs_bytes = valid.tobytes, valid[:6].tobytes
        all12, all6 = b"\x01" * len(valid), b"\x01" * 6  # numpy's True is the byte 1
        ctrl_step = None if ctrl is None else ctrl.stepper(leg, force)
        # the compiled step (rt/core/kernel.c): fault check, then controller + output guard +
        # scale + amplifier, one C call each with the same arithmetic (None: Python calls)
        tk = self.tick_kernel
        tk_check = tk_tick = None
        tk_ptr = 0
        if tk is not None:
            tk.bind_controller(*ctrl.kernel_view(), ctrl.n_states)
            tk_check, tk_tick, tk_ptr = tk.check, tk.tick, tk.ptr
        # the fused tick (rt/core/kernel.c hilrt_tick_fused): a whole quiet tick in one C call,
        # read to push, run while ``fast`` (set by the Python tick when nothing in the next
        # one needs Python; cleared by anything between ticks) and the supervisor is quiet
        fused = None if tk is None else tk.fused
        fast, fused_mode = False, None
        NOT_RUN, NOT_PUSHED = int(kn.FUSED.NOT_RUN), int(kn.FUSED.NOT_PUSHED)
        NOT_SLEPT = int(kn.FUSED.NOT_SLEPT)
        # with the compiled sleep a fused tick sleeps inside its call: one C call from the
        # sleep to the push, the keeper's accounting before it and after it
        fused_sleep = fused is not None and self.sleep_in_c
        begin_wait, end_wait, keeper_sleep = keeper.begin_wait, keeper.end_wait, keeper.sleep
        woke_ns = None if tk is None else tk.woke_ns
        t_item = rec.t_ns.item  # the record's sample time as a Python int
        live_scale = self.live_scale
        amp_convert = amp.converter(force, current)
        scale_force = np.multiply
        mono = time.monotonic_ns
        slept = not keeper.free_running  # the body starts at the keeper's wake-up time
        comp = self.compute_record
        comp_mask = len(comp) - 1
        sup = self.supervisor
        sup_step = sup.step
        offsets, CALIBRATING = self.offsets, sv.CALIBRATING
        slew, thermal = self.slew, self.thermal
        limits = slew is not None or thermal is not None
        test, r_test = self.parts.test_force, rec.test_force_n
        run_ctrl = test is None or not test.open_loop
        norm2_max = -1.0 if self.state_norm_max is None else self.state_norm_max**2
        # the watchdog looks after every 16th tick (k ticks done, k a multiple of 16;
        # absolute, so a run split into several calls, hilrt.rt.core.batch, checks the same ticks)
        next_norm = -1 if norm2_max < 0 else batch.next_norm_check(self.ticks)
        live_service = self.live_commands.service if self.live_commands is not None else None
        live_step = self.live_scale.step if self.live_scale is not None else None
        r_sup, r_scale = rec.supervisor_state, rec.output_scale
        r_tick, r_valid, r_sat, r_mode, r_fault = (
            rec.tick,
            rec.valid_mask,
            rec.saturated_mask,
            rec.mode,
            rec.fault_code,
        )
        r_lat, r_comp, r_over, r_t = rec.wake_latency_ns, rec.compute_ns, rec.overruns, rec.t_ns
        r_exc = rec.excitation_mps2
        # Fields that rarely change are written only when they do: the record keeps them.
        self.init_record()
        prev_state, prev_scale = sup.state, sup.scale
        prev_fault = 0
        prev_sat = self.last_sat
        prev_all_valid = True
        old_ctrl = reload_event = None
        k = self.ticks
        end = -1 if n_ticks < 0 else k + n_ticks
        next_status = (k // status_every + 1) * status_every
        while k != end:
            if fast and fused_sleep and sup.quiet:  # sleep to push: one C call
                deadline = begin_wait()
                if keeper.last_missed:  # entered after its deadline: the record's count
                    r_over[0] = keeper.overruns
                c = fused(tk_ptr, k, deadline, 0, 0)
                if c == NOT_SLEPT:  # a signal (or a failed sleep): the keeper's own sleep
                    lat = end_wait(keeper_sleep(deadline))
                    c = NOT_RUN
                else:
                    lat = end_wait(woke_ns())
                t_start = keeper.woke_ns
            else:
                lat = wait()
                t_start = keeper.woke_ns if slept else mono()
                if keeper.last_missed:  # entered wait() after its deadline: the record's count
                    r_over[0] = keeper.overruns
                c = fused(tk_ptr, k, -1, t_start, lat) if fast and sup.quiet else NOT_RUN
            if c >= 0:  # the whole tick in one C call, the record pushed
                reading.timestamp_ns = t_item(0)
            elif c == NOT_PUSHED:  # a free run's full ring: wait for room
                reading.timestamp_ns = t_item(0)
                push_tick()
                c = comp[k & comp_mask]
            else:
                read(reading, k, t_start)
                fault = reading.fault
                if tk_check is not None:  # bit 0: a leg NaN/inf or invalid; bit 1: any invalid
                    chk = tk_check(tk_ptr)
                    all_valid = chk < 2
                    if chk & 1:
                        fault = fault or FAULT_SENSOR
                else:  # one dot checks the six legs for NaN/inf; one bytes compare the flags
                    all_valid = valid_bytes() == all12
                    if finite0(leg) != 0.0 or not (all_valid or valid_legs_bytes() == all6):
                        fault = fault or FAULT_SENSOR
                scale = sup_step(k, reading.interlock_closed, fault, prev_sat)
                if offsets is not None:  # a calibration window is configured
                    if sup.state == CALIBRATING:
                        offsets.add(leg)  # raw readings at 0 A
                    elif offsets.measured:
                        offsets.subtract(leg)
                gate = scale  # the supervisor's: > 0 in ARMING, ACTIVE, STOPPING
                if live_step is not None:  # the live view's output scale, ramped, on top
                    scale = scale * live_step()
                on = fault == 0 and gate != 0.0  # ARMING, ACTIVE, STOPPING (scale > 0)
                if on:
                    if tk_tick is not None:  # controller, guard, scale, amplifier: one C call
                        sat = tk_tick(tk_ptr, scale)
                        if sat < 0:  # NaN or inf force: never to the amplifiers
                            fault = FAULT_OUTPUT
                            scale = 0.0
                            on = False
                    elif run_ctrl:
                        ctrl_step()
                        if finite0(force) != 0.0:  # NaN or inf force: never to the amplifiers
                            fault = FAULT_OUTPUT
                            scale = 0.0
                            on = False
                    else:  # open-loop identification: the test force alone
                        force.fill(0.0)
                if on:
                    if tk_tick is None:
                        if scale != 1.0:
                            scale_force(force, scale, out=force)
                        if test is not None:  # r_test = scale * F_test[k]; force += r_test
                            test.add(k, scale, force, r_test)
                        sat = amp_convert()
                    if limits:
                        if thermal is not None:
                            thermal.apply(current)
                        if slew is not None:
                            slew.apply(current)
                    command.enable = True
                else:
                    force.fill(0.0)
                    current.fill(0.0)
                    r_test.fill(0.0)
                    sat = 0
                    command.enable = False
                write(command, k, t_start)
                # ---- bookkeeping (after the command is out)
                if old_ctrl is not None:  # the tick after a reload: the jump it caused
                    self._report_reload_jump(old_ctrl, reload_event, fault or scale == 0.0, scale)
                    old_ctrl = None
                r_tick[0] = k
                r_t[0] = reading.timestamp_ns
                r_exc[0] = reading.excitation_mps2
                r_lat[0] = lat
                if scale != prev_scale:
                    r_scale[0] = prev_scale = scale
                state = sup.state
                if state != prev_state:
                    r_sup[0] = prev_state = state
                    mode = ls.MODE_ACTIVE if sup.running else ls.MODE_OFF
                    if mode != r_mode[0]:
                        r_mode[0] = mode
                        if push_event is not None:
                            push_event(reading.timestamp_ns, ls.EV_MODE, mode, 0.0)
                if not all_valid:
                    r_valid[0] = int(np.dot(valid, _VALID_BITS))
                elif not prev_all_valid:
                    r_valid[0] = ALL_VALID
                prev_all_valid = all_valid
                if fault:
                    if fault == FAULT_SENSOR:
                        self.sensor_fault_ticks += 1
                    elif fault == FAULT_OUTPUT:
                        self.output_fault_ticks += 1
                        sup.event(
                            k, sv.STATE_NORM, math.inf
                        )  # the controller diverged: latch FAULT
                    else:
                        self.driver_fault_ticks += 1
                if fault != prev_fault:
                    r_fault[0] = fault
                if fault != prev_fault and push_event is not None:
                    if fault:
                        push_event(reading.timestamp_ns, ls.EV_FAULT, fault, 0.0)
                        if fault == FAULT_SENSOR:
                            push_event(
                                reading.timestamp_ns,
                                ls.EV_INVALID_CHANNELS,
                                int(np.dot(~valid | ~np.isfinite(reading.values), _VALID_BITS)),
                                0.0,
                            )
                    else:
                        push_event(reading.timestamp_ns, ls.EV_FAULT_CLEARED, prev_fault, 0.0)
                prev_fault = fault
                if sat != prev_sat:
                    r_sat[0] = sat
                    if sat and push_event is not None:
                        push_event(reading.timestamp_ns, ls.EV_SATURATION, sat, 0.0)
                    prev_sat = sat
                c = mono() - t_start
                r_comp[0] = c
                comp[k & comp_mask] = c
                if push_tick is not None:
                    push_tick()
                # the next tick fused when nothing in it needs Python (the supervisor's
                # quiet state is checked per tick; anything between ticks clears this)
                fast = (
                    fused is not None
                    and sup.quiet  # else the next tick's supervisor step has work
                    and fault == 0
                    and sat == 0
                    and all_valid
                    and (live_scale is None or live_scale.value == live_scale.target)
                )
                if fast:
                    want = (on, scale, offsets is not None and offsets.measured)
                    if want != fused_mode:
                        fused_mode = want
                        tk.set_fused_mode(on, scale, offsets.offsets if want[2] else None)
            if between is not None and lat + c < between_by:  # in the slack, not the body
                between()
            k += 1
            if k >= next_status:
                next_status = k + status_every
                self.ticks = k
                self.status_update(k, counters)
                fast = False
            if k == next_norm:  # the divergence watchdog, every 16 ticks
                next_norm = k + 16
                x = ctrl.state
                if sup.running and np.dot(x, x) > norm2_max:
                    sup.event(k, sv.STATE_NORM, float(np.sqrt(np.dot(x, x))))
                    fast = False
            # at most one live command; one compare when none
            if live_service is not None and live_service(k):
                fast = False
            if self.reload_request:
                self.reload_request = False
                fast = False
                old_ctrl = ctrl
                ctrl, reload_event = self._reload_controller(leg, force, reading.timestamp_ns)
                if reload_event is None:
                    old_ctrl = None
                else:
                    ctrl_step = ctrl.stepper(leg, force)
                    if tk is not None:
                        tk.bind_controller(*ctrl.kernel_view(), ctrl.n_states)
            if self.arm_request >= 0:  # SIGUSR1 / SIGUSR2 / control channel, next tick on
                ev, self.arm_request = self.arm_request, -1
                fast = False
                if ev == sv.ARM and ctrl is None:
                    console_logger("hilrt run").warning("arm refused: no controller file")
                else:
                    sup.event(k, ev)
            if keeper.must_stop:
                fast = False
                sup.event(k, sv.OVERRUNS, float(keeper.overruns))
                self.stop_request = self.stop_request or STOP_OVERRUNS
            if self.stop_request:
                break
        if k != self.ticks:  # the last tick's (a fused tick leaves it to the record)
            reading.excitation_mps2 = float(r_exc[0])
        self.ticks = k
        self.last_sat = prev_sat
        return self.stop_request

    def init_record(self) -> None:
        """The record's rarely changing fields from the current state (the tick body
        writes them only when they change): a tick runner calls it before its first tick
        (:meth:`run_ticks`, and the batch path before each batch)."""
        rec, sup = self.rec, self.supervisor
        rec.supervisor_state[0] = sup.state
        rec.output_scale[0] = sup.scale
        rec.mode[0] = ls.MODE_ACTIVE if sup.running else ls.MODE_OFF
        rec.saturated_mask[0] = self.last_sat  # what the body compares the next tick's with
        rec.fault_code[0] = 0
        rec.valid_mask[0] = ALL_VALID
        rec.overruns[0] = self.keeper.overruns

    def status_update(self, k: int, counters: np.ndarray) -> None:
        """Every status interval, between ticks (k ticks done): the shared counters, the
        status callback, and a safe stop when the logger asks or has died. Every tick
        runner calls it (:meth:`run_ticks`, the batch path between batches)."""
        counters[0] = k
        counters[1] = self.keeper.overruns
        counters[2] = self.keeper.worst_latency_ns
        counters[3] = self.sensor_fault_ticks
        counters[4] = self.driver_fault_ticks
        counters[5:11] = self.parts.amplifier.saturations
        self._report_overruns()
        if self.status is not None:
            self.status(self)
        # the logger asks (disk low, write failure) or has died: nothing would be
        # logged any more, so stop safely rather than run unrecorded
        log = self.log
        if log is not None and (log.loop_stop_requested or not log.alive):
            self.supervisor.event(k, sv.LOGGER_DEAD if not log.alive else sv.DISK_LOW)
            self.stop_request = self.stop_request or STOP_LOGGER

    def _report_overruns(self) -> None:
        """One ``overrun`` event for the deadlines missed since the last report (none when
        none were), between ticks: every status interval and once at the end, so a late
        tick costs its successor no event (each tick record still carries the count)."""
        missed, worst_ns = self.keeper.take_overruns()
        if missed and self.log is not None:
            ts = int(self.reading.timestamp_ns)
            self.log.push_event(ts, ls.EV_OVERRUN, missed, worst_ns * 1e-9)

    def _push_stop_record(self) -> None:
        """Log the stop record after ``driver.deactivate()``: tick index = ticks run (one
        past the last computed tick), t_ns = the last sample's + one period (now, when no
        tick ran), no sample (NaN, valid_mask 0), force and current 0, mode off: the log's
        last tick record is what the amplifiers hold from then on (docs/run-config.md)."""
        rec = self.rec
        period = self.parts.config.period_ns
        t_ns = int(rec.t_ns[0]) + period if self.ticks else time.monotonic_ns()
        _stop_record_fields(rec, self.ticks, t_ns, self.keeper.overruns, self.supervisor.state)
        self.log.push_tick(rec)

    # ---------------------------------------------------------------- lifecycle
    def run(self, duration_s: float | None) -> LoopResult:
        """Activate, run for ``duration_s`` of loop time (None: until stopped), deactivate."""
        from hilrt.rt.core.realtime import AUTO_CPUS, GcGuard, configure_realtime

        cfg = self.parts.config
        driver = self.parts.driver
        n_ticks = -1 if duration_s is None else max(1, round(duration_s * cfg.rate_hz))
        status_every = max(1, round(cfg.status_interval_s * cfg.rate_hz))
        result = LoopResult()
        rt_report = None
        if not cfg.free_run:
            # no realtime.cpus: the loop chooses its CPU (realtime.configure_realtime)
            cpus = AUTO_CPUS if cfg.cpus is None else cfg.cpus
            rt_report = configure_realtime(
                cfg.priority, cpus, cfg.lock_memory, cfg.cpu_dma_latency_us
            )
            say = console_logger("hilrt run")
            say.info("%s", rt_report.placement)
            self._place_helpers(rt_report.pinned, rt_report.sched_fifo_priority is not None)
            result.realtime_warnings = list(rt_report.warnings)
            for line in rt_report.warnings:  # before the first tick, not in the loop
                say.warning("%s", line)
        gc_guard = GcGuard()
        try:
            if self.parts.controller is not None:
                self.parts.controller.reset()
            driver.activate()
            now = time.monotonic_ns()
            if self.log is not None:
                self.log.push_event(now, ls.EV_RUN_START, 0, 0.0)
            if self.log is not None:  # DISARMED: the tick that arms logs its mode change
                self.log.push_event(now, ls.EV_MODE, ls.MODE_OFF, 0.0)
            if cfg.supervisor.start == "armed" and self.parts.controller is not None:
                # soft start from the first tick, once its interlock level is read
                self.supervisor.arm_on_next_step()
            run = tick_path.choose(self)
            gc_guard.freeze()
            # prefault the per-tick records (np.zeros pages are mapped lazily on first write)
            self.compute_record.fill(0)
            self.keeper.latencies_ns.fill(0)
            if self.notifier is not None:
                self.notifier.ready("loop running")
            self.keeper.start()
            t_wall = time.monotonic()  # ticks/s counts the ticking only, not start-up
            start_tick = self.ticks
            self.rec.tick[0] = _NO_TICK  # then the last completed tick (see _on_exception)
            try:
                reason = run(n_ticks, status_every)
            except Exception as exc:  # a driver fault: stop safely, exit 3
                last = int(self.rec.tick[0])
                self.ticks = start_tick if last == _NO_TICK else last + 1
                self._on_exception(exc)
            result.wall_s = time.monotonic() - t_wall
        finally:
            gc_guard.restore()
            self.command.zero()
            driver.deactivate()  # 0 A, amplifiers disabled; never raises
            if self.notifier is not None:
                self.notifier.stopping(STOP_NAMES.get(self.stop_request, "stopping"))
            reason = self.stop_request
            if self.log is not None:
                self._report_overruns()  # the last interval's
                self._push_stop_record()  # run_stop on the stop record's time (the ticks' base)
                t_stop = int(self.rec.t_ns[0])
                self.log.push_event(t_stop, ls.EV_RUN_STOP, self.ticks, float(reason))
            if rt_report is not None:
                rt_report.close()
        result.ticks = self.ticks
        result.stop_reason = reason
        result.overruns = self.keeper.overruns
        result.overrun_cycles = self.keeper.overrun_cycles
        tk = self.tick_kernel
        result.fused_ticks = 0 if tk is None or tk.fused is None else tk.fused_ticks
        result.worst_latency_ns = self.keeper.worst_latency_ns
        result.latency_ns = self.keeper.recorded_latencies_ns()  # one wait per tick
        result.compute_ns = ring_in_order(self.compute_record, self.ticks)
        result.saturations = [int(v) for v in self.parts.amplifier.saturations]
        result.sensor_fault_ticks = self.sensor_fault_ticks
        result.driver_fault_ticks = self.driver_fault_ticks
        result.output_fault_ticks = self.output_fault_ticks
        sup = self.supervisor
        result.state_ticks = dict(zip(sv.STATE_NAMES, sup.ticks_in(self.ticks), strict=True))
        result.supervisor_records = list(self.supervisor_records)
        result.final_state = sv.STATE_NAMES[sup.state]
        result.fault_cause = sv.EVENT_NAMES[sup.cause] if sup.state == sv.FAULT else None
        return result


def _stop_record_fields(
    rec: ls.TickRecord, tick: int, t_ns: int, overruns: int, state: int
) -> None:
    """Fill ``rec`` as the stop record: tick ``tick`` at ``t_ns``, no sample, 0 A, mode off,
    the supervisor in ``state`` (the summary's final state, e.g. FAULT after a safety stop)."""
    rec.tick[0] = tick
    rec.t_ns[0] = t_ns
    rec.reading_values[:] = math.nan
    rec.excitation_mps2[0] = math.nan
    rec.valid_mask[0] = 0
    rec.force_cmd_n[:] = 0.0
    rec.current_cmd_a[:] = 0.0
    rec.test_force_n[:] = 0.0
    rec.saturated_mask[0] = 0
    rec.mode[0] = ls.MODE_OFF
    rec.output_scale[0] = 0.0
    rec.fault_code[0] = 0
    rec.wake_latency_ns[0] = 0
    rec.compute_ns[0] = 0
    rec.overruns[0] = overruns
    rec.supervisor_state[0] = state


def install_stop_signals(loop: Loop) -> dict:
    """SIGINT/SIGTERM ask the loop to stop after the current tick, SIGHUP to reload the
    controller file, SIGUSR1/SIGUSR2 to arm / disarm (the supervisor: soft start, controlled
    stop); returns the old handlers."""
    old = {}
    for s in (signal.SIGINT, signal.SIGTERM):
        old[s] = signal.signal(s, lambda signum, frame: loop.request_stop(STOP_SIGNAL))
    # Always installed: their default action would kill the process without 0 A.
    old[signal.SIGHUP] = signal.signal(signal.SIGHUP, lambda signum, frame: loop.request_reload())
    old[signal.SIGUSR1] = signal.signal(
        signal.SIGUSR1, lambda signum, frame: loop.request_mode(True)
    )
    old[signal.SIGUSR2] = signal.signal(
        signal.SIGUSR2, lambda signum, frame: loop.request_mode(False)
    )
    return old


def restore_signals(old: dict) -> None:
    for s, h in old.items():
        signal.signal(s, h)
