"""The safety supervisor: one table-driven state machine, evaluated every tick.

States (the CiA 402 drive state machine and the stop categories of IEC 60204-1 in spirit)::

    DISARMED     0 A, amplifiers disabled; the only state arming starts from
    CALIBRATING  0 A for ``calibrate_s`` (sensor offsets and noise measured; a check
                 out of bounds returns to DISARMED: arming refused)
    ARMING       controller running from rest, its output ramped 0 -> 1 over ``ramp_s``
    ACTIVE       full controller output
    STOPPING     category-1 stop: output ramped to 0 over ``stop_ramp_s``, then DISARMED
    FAULT        category-0 stop: 0 A in the same tick, latched until ``reset``
                 (which returns to DISARMED, never to an armed state)

:data:`TABLE` (state x event -> cell) is the single source of the behaviour and is
reproduced in docs/supervisor.md; a cell is a next state (transition, recorded), ``=``
(no transition, recorded: e.g. the interlock closing while DISARMED), ``!`` (a request
refused, recorded with its reason) or ``-`` (nothing happens: the event cannot occur or
has no effect there). One guard sits outside the table: ``arm`` is refused while the
interlock is open, in every state.

Per tick the loop calls :meth:`Supervisor.step` with the interlock level, the tick's
fault code and saturation mask; it returns the output scale (0..1) to apply to the
controller's force. The fast path (ACTIVE, DISARMED or FAULT with nothing happening)
is one method call and four tests; everything else runs in ``_slow``. Nothing here
allocates an array; the per-state tick counts are ints updated at transitions only.
Requests (arm, disarm, reset) and the conditions the loop detects itself (overruns,
logger death, disk low, controller state norm) enter through :meth:`Supervisor.event`,
between ticks, from the loop's own thread (a signal handler only sets a flag the loop
reads), so the machine is never re-entered.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

from hilrt.rt.formats.supervisor_codes import (  # the log's code space, re-exported
    _QUIET_STATES,
    ACTIVE,
    ARM,
    ARMING,
    CALIBRATING,
    CALIBRATION_BAD,
    CALIBRATION_OK,
    DISARM,
    DISARMED,
    DISK_LOW,
    EVENT_NAMES,
    FAULT,
    FAULT_EVENTS,
    IGNORED,
    INTERLOCK_CLOSED,
    INTERLOCK_OPEN,
    LOGGER_DEAD,
    N_EVENTS,
    N_STATES,
    NOTED,
    OUTCOME_NAMES,
    OVERRUNS,
    RAMP_DONE,
    REASON_CALIBRATION,
    REASON_FAULT_LATCHED,
    REASON_INTERLOCK_OPEN,
    REASON_NONE,
    REASON_STOPPING,
    REASON_TEXT,
    REFUSED,
    REQUESTS,
    RESET,
    RUNNING_STATES,
    SATURATION_HELD,
    SENSOR_LOSS,
    STATE_NAMES,
    STATE_NORM,
    STOP_DONE,
    STOPPING,
    TRANSITION,
    describe,
    pack,
    unpack,
)

# ----------------------------------------------------------------------------- the table
_HARD_FAULTS = {SENSOR_LOSS: "FAULT", OVERRUNS: "FAULT", LOGGER_DEAD: "FAULT", DISK_LOW: "FAULT"}
_RUNNING_FAULTS = {
    INTERLOCK_OPEN: "FAULT",
    **_HARD_FAULTS,
    SATURATION_HELD: "FAULT",
    STATE_NORM: "FAULT",
}
_CELLS: dict[int, dict[int, str]] = {
    DISARMED: {ARM: "CALIBRATING", INTERLOCK_OPEN: "=", INTERLOCK_CLOSED: "=", **_HARD_FAULTS},
    CALIBRATING: {
        DISARM: "DISARMED",
        INTERLOCK_OPEN: "FAULT",
        CALIBRATION_OK: "ARMING",
        CALIBRATION_BAD: "DISARMED",
        **_HARD_FAULTS,
    },
    ARMING: {DISARM: "STOPPING", RAMP_DONE: "ACTIVE", **_RUNNING_FAULTS},
    ACTIVE: {DISARM: "STOPPING", **_RUNNING_FAULTS},
    STOPPING: {ARM: "!", STOP_DONE: "DISARMED", **_RUNNING_FAULTS},
    FAULT: {ARM: "!", RESET: "DISARMED", INTERLOCK_OPEN: "=", INTERLOCK_CLOSED: "="},
}
"""The cells that are not ``-``, per state. The controller does not run in DISARMED,
CALIBRATING and FAULT, so saturation and state norm cannot occur there; the interlock
cannot close in an armed state (opening it faults); faults do not stack in FAULT (the
first cause stays latched)."""

TABLE: tuple[tuple[str, ...], ...] = tuple(
    tuple(_CELLS[s].get(e, "-") for e in range(N_EVENTS)) for s in range(N_STATES)
)
"""TABLE[state][event]: a state name, ``=``, ``!`` or ``-`` (see the module docstring);
docs/supervisor.md shows the same table (a test compares them)."""


def _compile(table) -> tuple[tuple[int, ...], tuple[int, ...]]:
    nxt, out = [], []
    for s, row in enumerate(table):
        for cell in row:
            if cell in STATE_NAMES:
                nxt.append(STATE_NAMES.index(cell))
                out.append(TRANSITION)
            else:
                nxt.append(s)
                out.append({"=": NOTED, "!": REFUSED, "-": IGNORED}[cell])
    return tuple(nxt), tuple(out)


_NEXT, _OUTCOME = _compile(TABLE)
"""Flat tables indexed by ``state * N_EVENTS + event``."""


# ----------------------------------------------------------------------------- records
class Record(NamedTuple):
    """One recorded supervisor event (a transition, a note or a refusal)."""

    tick: int
    """The first tick that runs under the new state (for a request: the next tick)."""
    old: int
    new: int
    event: int
    outcome: int
    reason: int
    value: float
    """The event's detail: fault code, saturated leg mask, state norm, ... (0 if none)."""


# ----------------------------------------------------------------------------- machine
Notify = Callable[[int, int, float], None]
"""``notify(tick, packed_code, value)``, called for every recorded event (rare path)."""


class Supervisor:
    """The state machine of the module docstring.

    Parameters (SI units): ``period_ns`` the loop period; ``ramp_s`` soft-start time
    (ARMING: the j-th tick's scale is ``min(1, j / R)``, R = round(ramp_s / period));
    ``stop_ramp_s`` category-1 stop time (STOPPING: scale falls by ``1 / S`` per tick
    from where it was, so it is 0 at most S ticks after the stop began); ``calibrate_s``
    the CALIBRATING window; ``sensor_loss_s`` consecutive ticks with a fault code
    before ``sensor_loss``; ``saturation_s`` consecutive saturated ticks before
    ``saturation_held`` (None: never). ``calibration_check()`` gives the verdict at the
    end of the window as (ok, value); ``on_start()`` runs on every entry to ARMING (the
    loop resets the controller and the amplifier limits there); ``notify`` receives
    every record.
    """

    __slots__ = (
        "_arm_pending",
        "_bad_run",
        "_inv_ramp",
        "_inv_stop",
        "_k0",
        "_s0",
        "_sat_run",
        "calibrate_ticks",
        "calibration_check",
        "cause",
        "cause_value",
        "interlock_closed",
        "last_outcome",
        "last_reason",
        "notify",
        "on_start",
        "quiet",
        "ramp_ticks",
        "saturation_ticks",
        "scale",
        "sensor_loss_ticks",
        "state",
        "state_ticks",
        "stop_ticks",
        "transitions",
    )

    def __init__(
        self,
        period_ns: int,
        *,
        ramp_s: float = 0.0,
        stop_ramp_s: float = 0.0,
        calibrate_s: float = 0.0,
        sensor_loss_s: float = 0.1,
        saturation_s: float | None = None,
        calibration_check: Callable[[], tuple[bool, float]] | None = None,
        on_start: Callable[[], None] | None = None,
        notify: Notify | None = None,
    ):
        period_s = period_ns * 1e-9
        self.ramp_ticks = round(ramp_s / period_s)
        self.stop_ticks = round(stop_ramp_s / period_s)
        self.calibrate_ticks = round(calibrate_s / period_s)
        self.sensor_loss_ticks = max(1, round(sensor_loss_s / period_s))
        self.saturation_ticks = (
            1 << 62 if saturation_s is None else max(1, round(saturation_s / period_s))
        )
        self._inv_ramp = 1.0 / self.ramp_ticks if self.ramp_ticks else math.inf
        self._inv_stop = 1.0 / self.stop_ticks if self.stop_ticks else math.inf
        self.calibration_check = calibration_check
        self.on_start = on_start
        self.notify = notify
        self.state = DISARMED
        self.scale = 0.0
        """Output scale of the current tick, 0..1."""
        self.cause = -1
        """The event that latched FAULT (-1: none)."""
        self.cause_value = 0.0
        self.interlock_closed = True
        self.state_ticks = [0] * N_STATES
        """Ticks spent in each state, up to the last transition (see :meth:`ticks_in`)."""
        self.transitions = 0
        self.last_outcome = IGNORED
        self.last_reason = REASON_NONE
        self._k0 = 0
        self._s0 = 0.0
        self._bad_run = 0
        self._sat_run = 0
        self._arm_pending = False
        self.quiet = True
        """Nothing to evaluate per tick (a quiet state, no fault or saturation being counted,
        no request pending): the loop's compiled paths may run the tick. Set only here."""

    def arm_on_next_step(self) -> None:
        """ARM at the next :meth:`step`, once its interlock level is known (``start:
        armed``): refused and recorded, never a FAULT, when the interlock is open then."""
        self._arm_pending = True
        self.quiet = False

    # ------------------------------------------------------------------ hot path
    def step(self, k: int, closed: bool, fault: int, sat: int) -> float:
        """Evaluate tick ``k``: interlock level, this tick's fault code, the saturation
        mask (the latest known); returns the output scale for this tick."""
        if self.quiet and closed and not fault and not sat:
            return self.scale
        return self._slow(k, closed, fault, sat)

    def _slow(self, k: int, closed: bool, fault: int, sat: int) -> float:
        if closed != self.interlock_closed:
            self.interlock_closed = closed
            self.event(k, INTERLOCK_CLOSED if closed else INTERLOCK_OPEN)
        if self._arm_pending:
            self._arm_pending = False
            self.event(k, ARM)
        if fault:
            self._bad_run += 1
            if self._bad_run >= self.sensor_loss_ticks:
                self.event(k, SENSOR_LOSS, float(fault))
        else:
            self._bad_run = 0
        if sat:
            self._sat_run += 1
            if self._sat_run >= self.saturation_ticks:
                self.event(k, SATURATION_HELD, float(sat))
        else:
            self._sat_run = 0
        if self.state == CALIBRATING and k - self._k0 >= self.calibrate_ticks:
            # ticks k0 .. k-1 were sampled at 0 A: the verdict, and ARMING from this tick
            self._calibration_verdict(k)
        st = self.state
        if st == ARMING:
            n = k - self._k0 + 1
            if n >= self.ramp_ticks:
                self.event(k, RAMP_DONE)
            else:
                self.scale = n * self._inv_ramp
        elif st == STOPPING:
            s = self._s0 - (k - self._k0 + 1) * self._inv_stop
            if s <= 0.0:
                self.event(k, STOP_DONE)
            else:
                self.scale = s
        self.quiet = self._is_quiet()
        return self.scale

    def _is_quiet(self) -> bool:
        st = self.state
        return (
            st in _QUIET_STATES
            and self._bad_run == 0
            and self._sat_run == 0
            and self.interlock_closed
            and not self._arm_pending
        )

    # ------------------------------------------------------------------ events
    def event(self, k: int, ev: int, value: float = 0.0) -> int:
        """Apply event ``ev`` at tick ``k`` (for a request between ticks: the next tick's
        index); returns the outcome (TRANSITION, NOTED, REFUSED or IGNORED) and sets
        :attr:`last_outcome` / :attr:`last_reason`."""
        st = self.state
        i = st * N_EVENTS + ev
        outcome = _OUTCOME[i]
        reason = REASON_NONE
        if outcome == REFUSED:
            reason = REASON_FAULT_LATCHED if st == FAULT else REASON_STOPPING
        elif ev == ARM and outcome == TRANSITION and not self.interlock_closed:
            outcome, reason = REFUSED, REASON_INTERLOCK_OPEN
        self.last_outcome, self.last_reason = outcome, reason
        if outcome == IGNORED:
            return outcome
        if outcome != TRANSITION:
            self._record(k, st, st, ev, outcome, reason, value)
            return outcome
        new = _NEXT[i]
        if ev == CALIBRATION_BAD:
            reason = REASON_CALIBRATION
        self.state_ticks[st] += k - self._k0
        self._k0 = k
        self.state = new
        self.transitions += 1
        if new == FAULT:
            self.scale = 0.0
            self.cause, self.cause_value = ev, value
        elif new == DISARMED:
            self.scale = 0.0
            self.cause, self.cause_value = -1, 0.0
        elif new == STOPPING:
            self._s0 = self.scale
        elif new == ACTIVE:
            self.scale = 1.0
        self.quiet = self._is_quiet()
        self._record(k, st, new, ev, TRANSITION, reason, value)
        self.last_reason = reason
        if new == CALIBRATING:
            self.scale = 0.0
            if self.calibrate_ticks == 0:
                self._calibration_verdict(k)
        elif new == ARMING:
            self.scale = 0.0
            if self.on_start is not None:
                self.on_start()
        return TRANSITION

    def _calibration_verdict(self, k: int) -> None:
        ok, value = (True, 0.0) if self.calibration_check is None else self.calibration_check()
        self.event(k, CALIBRATION_OK if ok else CALIBRATION_BAD, value)

    def _record(self, k, old, new, ev, outcome, reason, value) -> None:
        if self.notify is not None:
            self.notify(k, pack(old, new, ev, outcome, reason), value)

    # ------------------------------------------------------------------ summary
    def ticks_in(self, k_end: int) -> list[int]:
        """Ticks spent in each state from tick 0 to ``k_end`` (exclusive)."""
        out = list(self.state_ticks)
        out[self.state] += k_end - self._k0
        return out

    @property
    def running(self) -> bool:
        """True in ARMING, ACTIVE and STOPPING (the controller runs)."""
        return self.state in RUNNING_STATES


__all__ = [
    "ACTIVE",
    "ARM",
    "ARMING",
    "CALIBRATING",
    "CALIBRATION_BAD",
    "CALIBRATION_OK",
    "DISARM",
    "DISARMED",
    "DISK_LOW",
    "EVENT_NAMES",
    "FAULT",
    "FAULT_EVENTS",
    "IGNORED",
    "INTERLOCK_CLOSED",
    "INTERLOCK_OPEN",
    "LOGGER_DEAD",
    "NOTED",
    "N_EVENTS",
    "N_STATES",
    "OUTCOME_NAMES",
    "OVERRUNS",
    "RAMP_DONE",
    "REASON_CALIBRATION",
    "REASON_FAULT_LATCHED",
    "REASON_INTERLOCK_OPEN",
    "REASON_NONE",
    "REASON_STOPPING",
    "REASON_TEXT",
    "REFUSED",
    "REQUESTS",
    "RESET",
    "RUNNING_STATES",
    "SATURATION_HELD",
    "SENSOR_LOSS",
    "STATE_NAMES",
    "STATE_NORM",
    "STOPPING",
    "STOP_DONE",
    "TABLE",
    "TRANSITION",
    "Record",
    "Supervisor",
    "describe",
    "pack",
    "unpack",
]
