"""The CAN DAQ driver: python-can bus, hilrt.can/1 frame layout from a DBC (cantools).

Run config (``driver:`` section)::

    driver:
      name: can
      bus: {interface: socketcan, channel: can0, bitrate: 1000000}   # python-can's keys
      dbc: ../can/stewart.dbc        # relative to the run config's folder
      deadline_fraction: 0.6         # read() waits for sensor frames until 0.6 period
      utilisation_limit: 0.8         # bus budget bound
      reopen_after_s: 0.2            # bus-off: first re-open attempt, then doubling
      reopen_max_s: 5.0
      interlock_timeout_s: 0.03      # status frame older than this: interlock open
      free_run_timeout_s: 1.0        # free run: wait this long for the rig's answer

Relative paths resolve against the run config's folder and the per-leg current clip is the
controller file's (both from
:class:`~hilrt.rt.driver.interface.DriverContext`); a ``current_limit_a`` in the driver
section may only lower it (an amplifier rated below the controller's limit).

Per tick: :meth:`read` sends SYNC (counter k mod 2^w), then receives sensor frames
until every one is fresh or the deadline passes; :meth:`write` sends the current
commands with the same counter. The rig's status frame (when the DBC has one) sets
``reading.interlock_closed``: open when the frame says so, and also before the first
frame, and when no frame with a new ``status_counter`` arrived for
``interlock_timeout_s`` (fail-safe). Bad frames are dropped and counted in
``self.counters``; channels without a fresh frame are ``valid = False``. Error
frames give FAULT_BUS_ERROR, bus-off FAULT_BUS_OFF (0 A sent, re-open with
back-off); nothing raises out of read/write. See docs/can-driver.md.

Free run (``DriverContext.free_run``): the driver and the rig step in lockstep. ``read``
waits for every frame of the cycle up to ``free_run_timeout_s`` instead of the deadline,
so a free run is the same tick for tick however loaded the machine is. A rig silent that
long is a fault: FAULT_BUS_ERROR that tick (``lockstep_timeouts``), the missing channels
invalid, and from then on the real-time deadline until a cycle is complete again - a dead
rig costs one timeout, not one per tick.

Size: the per-tick protocol (SYNC, receive until deadline, decode, stale/duplicate checks,
error frames, bus-off and re-open) is one state machine over shared per-tick state; it is
kept in one class on purpose (the layout, budget, faults and bus helpers are separate).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from typing import Any, ClassVar

from hilrt.drivers.can.budget import DEFAULT_UTILISATION_LIMIT, cycle_budget
from hilrt.drivers.can.bus import budget_bitrate_bps, bus_kwargs, open_bus
from hilrt.drivers.can.dbc import (
    COUNTER,
    DEFAULT_STATUS_MESSAGE,
    ENABLE,
    INTERLOCK_CLOSED,
    STATUS_COUNTER,
    SYNC_COUNTER,
    CanLayout,
    load_layout,
)
from hilrt.drivers.can.faults import ERROR_BUS_OFF, ERROR_RESTARTED, classify_error_frame
from hilrt.rt.driver.interface import (
    FAULT_BUS_ERROR,
    FAULT_BUS_OFF,
    FAULT_NONE,
    Command,
    DaqDriver,
    DriverContext,
    Reading,
)
from hilrt.rt.errors import InputError
from hilrt.rt.formats.ssfile import MAX_CURRENT_LIMIT_A
from hilrt.rt.validate import Fields

COUNTER_NAMES = (
    "frames_ok",
    "missing_frames",
    "unknown_id",
    "bad_dlc",
    "decode_error",
    "stale_counter",
    "duplicate",
    "sensor_saturated",
    "error_frames",
    "bus_off",
    "bus_off_ticks",
    "restarted",
    "recoveries",
    "reopens",
    "reopen_failures",
    "send_errors",
    "recv_errors",
    "bad_command",
    "commands_clipped",
    "fault_ticks",
    "status_frames",
    "status_stale",
    "status_bad",
    "status_timeouts",
    "lockstep_timeouts",
)
"""Keys of CanDriver.counters (all monotonic)."""

SEND_FAILURES_FOR_BUS_OFF = 3
"""Consecutive ticks whose sends all fail before the driver treats the bus as off."""


class CanDriver(DaqDriver):
    """python-can + DBC driver (see module docstring)."""

    name: ClassVar[str] = "can"
    paces_loop: ClassVar[bool] = False

    CONFIG_KEYS: ClassVar[tuple[str, ...]] = (
        "bus",
        "dbc",
        "current_limit_a",
        "deadline_fraction",
        "utilisation_limit",
        "reopen_after_s",
        "reopen_max_s",
        "send_timeout_s",
        "sync_message",
        "budget_bitrate",
        "status_message",
        "interlock_timeout_s",
        "free_run_timeout_s",
        "rig",
    )
    """Keys of the driver section (``rig`` is read by the rig simulator only)."""

    def __init__(self, config):
        super().__init__(config)
        self.counters = dict.fromkeys(COUNTER_NAMES, 0)
        self.layout: CanLayout | None = None
        self.budget = None
        self._bus = None

    def _parse(self) -> None:
        """Validate the driver section against the context (nothing opened)."""
        c, source, period_ns = self.config, self.source, self.period_ns
        f = Fields(c, source, "driver")

        def in_range(key: str, default: float, hi: float) -> float:
            return f.number(key, default, lo=0.0, lo_open=True, hi=hi)

        self._bus_kwargs = bus_kwargs(c.get("bus"), source)
        dbc = c.get("dbc")
        if not isinstance(dbc, str) or not dbc:
            raise InputError(source, "driver.dbc", "needs the path of the DBC file")
        self.dbc_path = self.context.resolve(dbc)
        ctx_limit = self.context.current_limit_a
        self._current_limit_a = min(
            ctx_limit, in_range("current_limit_a", ctx_limit, MAX_CURRENT_LIMIT_A)
        )
        self.deadline_fraction = in_range("deadline_fraction", 0.6, 0.95)
        self.utilisation_limit = in_range("utilisation_limit", DEFAULT_UTILISATION_LIMIT, 1.0)
        self.reopen_after_s = in_range("reopen_after_s", 0.2, 3600.0)
        self.reopen_max_s = in_range("reopen_max_s", 5.0, 3600.0)
        self.send_timeout_s = in_range("send_timeout_s", 0.1 * period_ns * 1e-9, 1.0)
        self.sync_message = str(c.get("sync_message", "HILRT_SYNC"))
        self.status_message = f.text("status_message", DEFAULT_STATUS_MESSAGE)
        self._interlock_timeout = c.get("interlock_timeout_s")
        if self._interlock_timeout is not None:
            self._interlock_timeout = in_range("interlock_timeout_s", 0.0, 60.0)
        self.bitrate_bps = budget_bitrate_bps(c, self._bus_kwargs, source)
        self.free_run_timeout_s = in_range("free_run_timeout_s", 1.0, 60.0)
        """Free run: how long read() waits for the rig's answer before it is a fault, s."""

    @property
    def current_limit_a(self) -> float:
        """The clip this driver enforces, A: the controller file's, or the driver section's
        when lower."""
        return self._current_limit_a

    # ------------------------------------------------------------ lifecycle

    def on_configure(self) -> None:
        """Validate, load and check the DBC and the bus budget, open the bus. Outputs off."""
        self._parse()
        layout = load_layout(
            self.dbc_path,
            current_limit_a=self.current_limit_a,
            sync_message=self.sync_message,
            status_message=self.status_message,
            source=self.source,
        )
        self.interlock_timeout_s = self._status_timeout(layout)
        rate_hz = 1e9 / self.period_ns
        budget = cycle_budget(
            layout.cycle_frames(),
            bitrate_bps=self.bitrate_bps,
            rate_hz=rate_hz,
            periodic=layout.periodic_frames(),
        )
        if budget.utilisation > self.utilisation_limit:
            raise InputError(
                self.source,
                "rate",
                f"{rate_hz:g} Hz loop does not fit the CAN bus ({self.dbc_path.name}): "
                + budget.explain(self.utilisation_limit),
            )
        before = cycle_budget(
            layout.sensor_frames_before_deadline(), bitrate_bps=self.bitrate_bps, rate_hz=rate_hz
        )
        deadline_s = self.deadline_fraction * self.period_ns * 1e-9
        if before.cycle_time_s > deadline_s:
            raise InputError(
                self.source,
                "driver.deadline_fraction",
                f"deadline {deadline_s * 1e6:.0f} us is shorter than the "
                f"{before.cycle_time_s * 1e6:.0f} us the SYNC and sensor frames take "
                f"({before.bits_per_cycle} bits at {self.bitrate_bps:g} bit/s)",
            )
        self.layout = layout
        self.budget = budget
        self._preallocate(layout)
        self._bus = open_bus(self._bus_kwargs, self.source)
        self._poll_state = self._interface_reports_state(self._bus)

    def _status_timeout(self, layout: CanLayout) -> float | None:
        """The interlock timeout, s (None: the layout has no status frame). Default: three
        status cycles or three loop periods, whichever is longer; never shorter than one
        status cycle plus one period (a frame is only seen at a tick)."""
        if layout.status is None:
            return None
        cycle_s, period_s = layout.status.cycle_time_s, self.period_ns * 1e-9
        if self._interlock_timeout is None:
            return 3.0 * max(cycle_s, period_s)
        if self._interlock_timeout < cycle_s + period_s:
            raise InputError(
                self.source,
                "driver.interlock_timeout_s",
                f"{self._interlock_timeout:g} s is shorter than the status frame's cycle "
                f"({cycle_s:g} s, {layout.status.message.name}) plus one period "
                f"({period_s:g} s): the interlock would open between two frames",
            )
        return self._interlock_timeout

    def _preallocate(self, layout: CanLayout) -> None:
        import can

        self._can = can
        self._modulo = layout.counter_modulo
        self._deadline_ns = int(self.deadline_fraction * self.period_ns)
        self._free_run = self.context.free_run
        self._period_ns = self.period_ns
        self._lockstep = self._free_run
        """Free run and the rig answering: read() waits up to ``free_run_timeout_s``."""
        self._lockstep_ns = int(self.free_run_timeout_s * 1e9)
        self._sync_def = layout.sync
        self._sync_values = {SYNC_COUNTER: 0}
        for s in layout.sync.signals:  # a SYNC may carry other (constant 0) signals
            self._sync_values.setdefault(s.name, 0)
        self._sync_msg = can.Message(
            arbitration_id=layout.sync.frame_id,
            is_extended_id=False,
            data=bytearray(layout.sync.length),
        )
        self._sensors = layout.sensors
        self._slot_by_id = {f.frame_id: i for i, f in enumerate(layout.sensors)}
        self._fresh = [False] * len(layout.sensors)
        # per sensor frame: tuples (name, reading index, min, max) as Python scalars
        self._sensor_fields = [
            tuple(
                (n, int(j), float(lo), float(hi))
                for n, j, lo, hi in zip(f.names, f.indices, f.minimum, f.maximum, strict=True)
            )
            for f in layout.sensors
        ]
        self._commands = layout.commands
        self._cmd_values = []
        self._cmd_msgs = []
        for f in layout.commands:
            values: dict[str, Any] = dict.fromkeys(f.names, 0.0)
            values[ENABLE] = 0
            values[COUNTER] = 0
            self._cmd_values.append(values)
            self._cmd_msgs.append(
                can.Message(
                    arbitration_id=f.frame_id, is_extended_id=False, data=bytearray(f.length)
                )
            )
        self._cmd_fields = [tuple(zip(f.names, f.legs, strict=True)) for f in layout.commands]
        self._current_a = [0.0] * 6
        st = layout.status
        self._status_def = None if st is None else st.message
        self._status_id = -1 if st is None else st.frame_id
        self._status_len = 0 if st is None else st.length
        self._status_timeout_ns = int((self.interlock_timeout_s or 0.0) * 1e9)
        self._status_counter = -1
        self._status_t_ns = 0
        self._status_closed = False
        self._status_wait = st is not None
        """True until the first status frame: read() waits for it as for a sensor frame."""
        self._status_timed_out = False
        self._tick = 0
        self._counter = 0
        self._tick_fault = FAULT_NONE
        self._pending_fault = FAULT_NONE
        self._send_failed_ticks = 0
        self._send_failed_this_tick = False
        self._bus_off = False
        self._reopen_at_ns = 0
        self._backoff_s = self.reopen_after_s

    @staticmethod
    def _interface_reports_state(bus) -> bool:
        import can

        return type(bus).state is not can.BusABC.state

    def on_activate(self) -> None:
        """Outputs may be enabled from the next write (enable bit from Command.enable)."""

    def on_deactivate(self) -> None:
        """Send 0 A with the amplifiers disabled."""
        if self.layout is None or self._bus is None:
            return
        with contextlib.suppress(Exception):
            self._send_commands(zero=True)

    def on_close(self) -> None:
        """Shut the bus down."""
        bus, self._bus = self._bus, None
        if bus is not None:
            with contextlib.suppress(Exception):
                bus.shutdown()

    def describe(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "driver": self.name,
            "dbc": str(self.dbc_path),
            "interface": str(self._bus_kwargs.get("interface")),
            "channel": str(self._bus_kwargs.get("channel")),
            "bitrate_bps": self.bitrate_bps,
            "deadline_fraction": self.deadline_fraction,
            "interlock": "none" if self.interlock_timeout_s is None else self.status_message,
        }
        if self.layout is not None and self.budget is not None:
            d["bits_per_cycle"] = self.budget.bits_per_cycle
            d["bus_utilisation"] = round(self.budget.utilisation, 4)
            d["accel_step_mps2"] = float(self.layout.accel_step_mps2.max())
            d["current_step_a"] = float(self.layout.current_step_a.max())
        return d

    @classmethod
    def self_test(cls, config, context: DriverContext):
        """Rows for ``hilrt doctor --driver can``: DBC layout, bus budget, the bus opens,
        whether the rig answers a SYNC with every frame, and how long that took.

        The SYNC is answered in lockstep, as in a free run: the driver waits up to
        ``free_run_timeout_s`` for the whole answer, so "the rig answers" says whether it
        is there and speaks the DBC, not whether this machine was idle. The answer time is
        an ``info`` row beside the real-time deadline (``hilrt doctor``'s latency rows
        are the verdict on timing)."""
        period_ns = context.period_ns
        with cls(config) as drv:
            # InputError for a bad DBC, budget or bus: the doctor says so
            drv.configure(dataclasses.replace(context, free_run=True))
            b = drv.budget
            yield (
                "can layout",
                "ok",
                f"{drv.dbc_path.name}: {len(drv.layout.sensors)} sensor, "
                f"{len(drv.layout.commands)} command frames",
                "",
            )
            yield (
                "can budget",
                "ok",
                f"{b.bits_per_cycle} bits/cycle, "
                f"{100 * b.utilisation:.1f} % at {1e9 / period_ns:g} Hz",
                "",
            )
            reading = Reading()
            drv.read(reading, 0, context.clock_ns())  # a SYNC; outputs stay off (inactive)
            answer_ns = time.monotonic_ns() - reading.timestamp_ns
            drv._send_commands(zero=True)  # 0 A, amplifiers disabled
            got = int(reading.valid.sum())
            yield (
                "can rig answers SYNC",
                "ok" if reading.valid.all() else "fix",
                f"{got}/{len(reading.valid)} channels fresh, counters {drv.counters['frames_ok']}"
                f" ok, {drv.counters['missing_frames']} missing",
                "" if reading.valid.all() else "check the rig node, wiring, termination, bitrate",
            )
            if reading.valid.all():
                yield (
                    "can answer time",
                    "info",
                    f"{answer_ns * 1e-6:.1f} ms (real-time deadline "
                    f"{drv._deadline_ns * 1e-6:g} ms)",
                    "",
                )
            if drv.layout.status is not None:
                closed = reading.interlock_closed
                seen = drv.counters["status_frames"] > 0
                yield (
                    "can interlock",
                    "ok" if closed else "fix",
                    ("closed" if closed else "open" if seen else "no status frame")
                    + f" ({drv.layout.status.message.name}, timeout "
                    f"{drv.interlock_timeout_s * 1e3:g} ms)",
                    ""
                    if closed
                    else "close the e-stop / door chain"
                    if seen
                    else "the rig must send its status frame with its first SYNC answer",
                )

    # ------------------------------------------------------------ real-time path

    def _send(self, msg) -> bool:
        bus = self._bus
        if bus is None:
            return False
        try:
            bus.send(msg, self.send_timeout_s)
            return True
        except Exception:  # CanOperationError, OSError (ENOBUFS, ENETDOWN), ...
            self.counters["send_errors"] += 1
            self._send_failed_this_tick = True
            return False

    def read(self, reading: Reading, tick: int, t_ns: int) -> None:
        """SYNC, then sensor frames until all are fresh or the deadline (real-time path)."""
        t0 = time.monotonic_ns()
        reading.timestamp_ns = t0
        counter = self._tick % self._modulo
        self._counter = counter
        self._tick += 1
        self._tick_fault = self._pending_fault
        self._pending_fault = FAULT_NONE
        if self._bus_off:
            self._bus_off_tick(t0)
        if self._poll_state and self._bus is not None:
            self._check_state()
        self._sync_values[SYNC_COUNTER] = counter
        self._sync_msg.data[:] = self._sync_def.encode(self._sync_values, strict=False)
        self._send(self._sync_msg)

        fresh = self._fresh
        n_frames = len(fresh)
        for i in range(n_frames):
            fresh[i] = False
        n_fresh = 0
        lockstep = self._lockstep
        deadline = t0 + (self._lockstep_ns if lockstep else self._deadline_ns)
        timed_out = False
        bus = self._bus
        values = reading.values
        valid = reading.valid
        while (n_fresh < n_frames or self._status_wait) and bus is not None:
            remaining_ns = deadline - time.monotonic_ns()
            if remaining_ns <= 0:
                timed_out = True
                break
            try:
                msg = bus.recv(remaining_ns * 1e-9)
            except Exception:
                self.counters["recv_errors"] += 1
                self._tick_fault = max(self._tick_fault, FAULT_BUS_ERROR)
                break
            if msg is None:
                timed_out = True
                break
            if msg.is_error_frame:
                self._on_error_frame(msg.arbitration_id)
                continue
            if msg.arbitration_id == self._status_id and not msg.is_extended_id:
                self._on_status(msg)
                continue
            slot = self._slot_by_id.get(msg.arbitration_id)
            if slot is None or msg.is_extended_id or msg.is_remote_frame:
                self.counters["unknown_id"] += 1
                continue
            frame = self._sensors[slot]
            if msg.dlc != frame.length or len(msg.data) != frame.length:
                self.counters["bad_dlc"] += 1
                continue
            try:
                decoded = frame.message.decode(msg.data, decode_choices=False)
            except Exception:
                self.counters["decode_error"] += 1
                continue
            fields = self._sensor_fields[slot]
            bad = False
            for name, _, lo, hi in fields:
                v = decoded[name]
                if v < lo or v > hi:
                    bad = True
            if bad:  # bad content is a decode error whenever the frame arrives
                self.counters["decode_error"] += 1
                continue
            if decoded[COUNTER] != counter:
                self.counters["stale_counter"] += 1
                continue
            if fresh[slot]:
                self.counters["duplicate"] += 1
                continue
            for name, j, lo, hi in fields:
                v = decoded[name]
                values[j] = v
                if v <= lo or v >= hi:  # at the rail: the sensor or its ADC saturated
                    valid[j] = False
                    self.counters["sensor_saturated"] += 1
                else:
                    valid[j] = True
            fresh[slot] = True
            n_fresh += 1
        self.counters["frames_ok"] += n_fresh
        if lockstep and timed_out:
            self._lockstep = False  # the rig is silent: a fault, then real-time deadlines
            self.counters["lockstep_timeouts"] += 1
            self._tick_fault = max(self._tick_fault, FAULT_BUS_ERROR)
        elif n_fresh == n_frames and self._free_run:
            self._lockstep = True  # a complete cycle: the rig answers again
        if n_fresh < n_frames:
            self.counters["missing_frames"] += n_frames - n_fresh
            for i in range(n_frames):
                if not fresh[i]:
                    for _, j, _, _ in self._sensor_fields[i]:
                        valid[j] = False

        if self._send_failed_this_tick:
            self._tick_fault = max(self._tick_fault, FAULT_BUS_ERROR)
        if self._bus_off and n_fresh == n_frames and self._tick_fault == FAULT_NONE:
            self._bus_off = False  # every frame arrived cleanly: the bus is back
            self._backoff_s = self.reopen_after_s
            self.counters["recoveries"] += 1
        if self._bus_off:
            self._tick_fault = FAULT_BUS_OFF
            self.counters["bus_off_ticks"] += 1
        if self._tick_fault != FAULT_NONE:
            self.counters["fault_ticks"] += 1
        reading.fault = self._tick_fault
        if self._status_def is not None:
            reading.interlock_closed = self._interlock_closed(self._status_now_ns())

    def _on_status(self, msg) -> None:
        """A status frame: a new counter refreshes the interlock level and its timer."""
        if msg.dlc != self._status_len or msg.is_remote_frame:
            self.counters["status_bad"] += 1
            return
        try:
            d = self._status_def.decode(msg.data, decode_choices=False)
        except Exception:
            self.counters["status_bad"] += 1
            return
        if d[STATUS_COUNTER] == self._status_counter:  # repeated: the sender is stuck
            self.counters["status_stale"] += 1
            return
        self._status_counter = d[STATUS_COUNTER]
        self._status_t_ns = self._status_now_ns()
        self._status_closed = d[INTERLOCK_CLOSED] == 1
        self._status_wait = False
        self._status_timed_out = False
        self.counters["status_frames"] += 1

    def _status_now_ns(self) -> int:
        """The interlock timer's clock, ns: CLOCK_MONOTONIC in real time; in a free run the
        simulated time of this tick (ticks x period), so the interlock does not depend on
        how fast the machine runs the lockstep."""
        return self._tick * self._period_ns if self._free_run else time.monotonic_ns()

    def _interlock_closed(self, now_ns: int) -> bool:
        """The interlock level for this tick: closed only while the last fresh status
        frame said so and is younger than the timeout."""
        if self._status_counter < 0:
            return False
        if now_ns - self._status_t_ns > self._status_timeout_ns:
            if not self._status_timed_out:
                self._status_timed_out = True
                self.counters["status_timeouts"] += 1
            return False
        return self._status_closed

    def write(self, command: Command, tick: int, t_ns: int) -> None:
        """Send this tick's currents (0 A, disabled, on any fault)."""
        zero = not command.enable or self._bus_off or self._tick_fault != FAULT_NONE
        if not zero:
            lim = self._current_limit_a
            cur = self._current_a
            src = command.current_a
            clipped = False
            for i in range(len(cur)):
                v = float(src[i])
                if not math.isfinite(v):
                    self.counters["bad_command"] += 1
                    zero = True
                    break
                if v > lim:
                    v = lim
                    clipped = True
                elif v < -lim:
                    v = -lim
                    clipped = True
                cur[i] = v
            if clipped:
                self.counters["commands_clipped"] += 1
        self._send_commands(zero)
        if self._send_failed_this_tick:
            self._send_failed_ticks += 1
            self._pending_fault = FAULT_BUS_ERROR
            if self._send_failed_ticks >= SEND_FAILURES_FOR_BUS_OFF and not self._bus_off:
                self._enter_bus_off(time.monotonic_ns())
        else:
            self._send_failed_ticks = 0
        self._send_failed_this_tick = False

    def _send_commands(self, zero: bool) -> None:
        cur = self._current_a
        enable = 0 if zero else 1
        for f, values, msg, fields in zip(
            self._commands, self._cmd_values, self._cmd_msgs, self._cmd_fields, strict=True
        ):
            for name, leg in fields:
                values[name] = 0.0 if zero else cur[leg]
            values[ENABLE] = enable
            values[COUNTER] = self._counter
            msg.data[:] = f.message.encode(values, strict=False)
            self._send(msg)

    # ------------------------------------------------------------ faults

    def _on_error_frame(self, arbitration_id: int) -> None:
        kind = classify_error_frame(arbitration_id)
        self.counters["error_frames"] += 1
        if kind == ERROR_BUS_OFF:
            if not self._bus_off:
                self._enter_bus_off(time.monotonic_ns())
        elif kind == ERROR_RESTARTED:
            self.counters["restarted"] += 1
            self._tick_fault = max(self._tick_fault, FAULT_BUS_ERROR)
        else:
            self._tick_fault = max(self._tick_fault, FAULT_BUS_ERROR)

    def _check_state(self) -> None:
        try:
            state = self._bus.state
        except Exception:
            return
        if state is self._can.BusState.ERROR and not self._bus_off:
            self._enter_bus_off(time.monotonic_ns())

    def _enter_bus_off(self, now_ns: int) -> None:
        self._bus_off = True
        self.counters["bus_off"] += 1
        self._backoff_s = self.reopen_after_s
        self._reopen_at_ns = now_ns + int(self._backoff_s * 1e9)
        if self._bus is not None:  # never let queued (non-zero) commands go out later
            with contextlib.suppress(Exception):
                self._bus.flush_tx_buffer()

    def _bus_off_tick(self, now_ns: int) -> None:
        """Back-off re-open while bus-off persists (allocates; only in the fault state)."""
        if now_ns < self._reopen_at_ns:
            return
        self._backoff_s = min(2.0 * self._backoff_s, self.reopen_max_s)
        self._reopen_at_ns = now_ns + int(self._backoff_s * 1e9)
        bus, self._bus = self._bus, None
        if bus is not None:
            with contextlib.suppress(Exception):
                bus.shutdown()
        try:
            self._bus = self._can.Bus(**self._bus_kwargs)
            self.counters["reopens"] += 1
        except Exception:
            self.counters["reopen_failures"] += 1
