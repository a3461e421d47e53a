"""The supervisor's code space in the log: state numbers (the tick record's
``supervisor_state``), event and outcome codes, refusal reasons, and the packed int of an
``EV_SUPERVISOR`` event record (docs/log-format.md, docs/supervisor.md).

Part of the log format, so a reader decodes any log without the runtime; the state
machine itself is :mod:`hilrt.rt.core.supervisor`.
"""

from __future__ import annotations

# ----------------------------------------------------------------------------- states
DISARMED, CALIBRATING, ARMING, ACTIVE, STOPPING, FAULT = range(6)
STATE_NAMES = ("DISARMED", "CALIBRATING", "ARMING", "ACTIVE", "STOPPING", "FAULT")
N_STATES = len(STATE_NAMES)
RUNNING_STATES = (ARMING, ACTIVE, STOPPING)
"""States in which the controller runs and its (scaled) output reaches the amplifiers."""
_QUIET_STATES = (DISARMED, ACTIVE, FAULT)
"""States with nothing to do per tick unless an input changes (the supervisor's fast path)."""

# ----------------------------------------------------------------------------- events
(
    ARM,
    DISARM,
    RESET,
    INTERLOCK_OPEN,
    INTERLOCK_CLOSED,
    CALIBRATION_OK,
    CALIBRATION_BAD,
    RAMP_DONE,
    STOP_DONE,
    SENSOR_LOSS,
    SATURATION_HELD,
    STATE_NORM,
    OVERRUNS,
    LOGGER_DEAD,
    DISK_LOW,
) = range(15)
EVENT_NAMES = (
    "arm",
    "disarm",
    "reset",
    "interlock_open",
    "interlock_closed",
    "calibration_ok",
    "calibration_bad",
    "ramp_done",
    "stop_done",
    "sensor_loss",
    "saturation_held",
    "state_norm",
    "overruns",
    "logger_dead",
    "disk_low",
)
N_EVENTS = len(EVENT_NAMES)
REQUESTS = (ARM, DISARM, RESET)
"""Events a person (signal, CLI, live view) asks for; the others the loop detects."""
FAULT_EVENTS = (
    INTERLOCK_OPEN,
    SENSOR_LOSS,
    SATURATION_HELD,
    STATE_NORM,
    OVERRUNS,
    LOGGER_DEAD,
    DISK_LOW,
)
"""Events that latch FAULT from every state in which they can occur."""

# ----------------------------------------------------------------------------- outcomes
TRANSITION, NOTED, REFUSED, IGNORED = range(4)
OUTCOME_NAMES = ("transition", "noted", "refused", "ignored")

REASON_NONE = 0
REASON_INTERLOCK_OPEN = 1
REASON_FAULT_LATCHED = 2
REASON_STOPPING = 3
REASON_CALIBRATION = 4
REASON_TEXT = (
    "",
    "interlock open: close it, then arm",
    "fault latched: reset first, then arm",
    "stopping: arm again once DISARMED",
    "calibration out of bounds: arming refused",
)


def pack(old: int, new: int, event: int, outcome: int, reason: int) -> int:
    """One int carrying a record's codes (the log event's int argument)."""
    return old | new << 4 | event << 8 | outcome << 16 | reason << 20


def unpack(code: int) -> tuple[int, int, int, int, int]:
    """(old, new, event, outcome, reason) of :func:`pack`."""
    return code & 15, code >> 4 & 15, code >> 8 & 255, code >> 16 & 15, code >> 20 & 255


def describe(code: int, value: float = 0.0) -> str:
    """One line for a packed record, e.g. ``ACTIVE -> FAULT: interlock_open``."""
    old, new, ev, outcome, reason = unpack(code)
    so, sn = STATE_NAMES[old], STATE_NAMES[new]
    name = EVENT_NAMES[ev] if ev < N_EVENTS else f"event_{ev}"
    detail = f" (value {value:g})" if value else ""
    if outcome == TRANSITION:
        why = f"; {REASON_TEXT[reason]}" if reason else ""
        return f"{so} -> {sn}: {name}{detail}{why}"
    if outcome == REFUSED:
        return f"{name} refused in {so}: {REASON_TEXT[reason]}"
    return f"{so}: {name}{detail}"
