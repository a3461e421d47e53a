"""The per-tick log record (``hilrt_msgs/msg/Tick``), event codes and log channel schemas.

One tick is one fixed-size record: every field is 8 bytes (uint64/int64/float64,
scalar or fixed-length array), so the little-endian CDR body of the ROS 2 message
has no padding and *is* the record: the ring slot, the numpy structured dtype and
the MCAP message payload (after the 4-byte CDR encapsulation header
``00 01 00 00``) are byte-for-byte the same. :data:`TICK_FIELDS` is the single
source of truth; the ros2msg text, the dtype and :class:`TickRecord` derive from it.

Bump :data:`SCHEMA_VERSION` for any change of the field table; readers check it
(channel metadata ``hilrt_schema_version`` and the ``hilrt.run`` metadata record).
See docs/log-format.md.
"""

from __future__ import annotations

import json
from typing import NamedTuple

import numpy as np

from hilrt.rt.formats.channels import N_READING

# Fault codes a driver may set in Reading.fault (0 = none). Any non-zero fault
# puts the amplifiers at 0 A for that tick; the loop logs it as an event.
FAULT_NONE = 0
FAULT_BUS_ERROR = 1
"""Error frames or a transient bus error."""
FAULT_BUS_OFF = 2
"""The bus controller went bus-off."""
FAULT_HARDWARE = 3
"""Any other hardware-reported fault (DAQ error, late hardware sample)."""

DRIVER_FAULT_NAMES = {
    FAULT_NONE: "none",
    FAULT_BUS_ERROR: "bus_error",
    FAULT_BUS_OFF: "bus_off",
    FAULT_HARDWARE: "hardware",
}
ALL_VALID_MASK = (1 << N_READING) - 1
"""``valid_mask`` of a tick whose every reading channel was valid."""


class Field(NamedTuple):
    """One Tick field: name, ROS 2 scalar type, array length (1 = scalar), unit/doc."""

    name: str
    ros_type: str
    count: int
    doc: str


TICK_FIELDS: tuple[Field, ...] = (
    Field("tick", "uint64", 1, "loop cycle index since start of run"),
    Field("t_ns", "int64", 1, "CLOCK_MONOTONIC time of the sample, ns"),
    Field("leg_accel_mps2", "float64", 6, "feedback, along leg axes, m/s^2"),
    Field("payload_accel_mps2", "float64", 3, "payload accelerations at the CoM, m/s^2"),
    Field("base_accel_mps2", "float64", 3, "base (shaker) accelerations, m/s^2"),
    Field("excitation_mps2", "float64", 1, "commanded shaker acceleration, NaN when unknown"),
    Field("valid_mask", "uint64", 1, "bit j: Reading channel j valid (12 channels)"),
    Field("force_cmd_n", "float64", 6, "controller output before saturation, N"),
    Field("current_cmd_a", "float64", 6, "current written to the amplifiers, A"),
    Field("saturated_mask", "uint64", 1, "bit i: leg i+1 clipped this tick"),
    Field("mode", "uint64", 1, "0 off, 1 active"),
    Field("fault_code", "uint64", 1, "0 none, driver FAULT_* codes, loop faults above 16"),
    Field("wake_latency_ns", "int64", 1, "actual wake-up minus deadline, ns"),
    Field("compute_ns", "int64", 1, "read -> write -> hand-off duration, ns"),
    Field("overruns", "uint64", 1, "cumulative overrun count"),
    Field(
        "supervisor_state", "uint64", 1, "hilrt.rt.core.supervisor state (0 DISARMED .. 5 FAULT)"
    ),
    Field("output_scale", "float64", 1, "force scale 0..1: supervisor's x live output_scale"),
    Field("test_force_n", "float64", 6, "identification test force added to force_cmd_n, N"),
)
V1_FIELDS = 15
"""Schema version 1 had the first 15 fields (no supervisor_state, output_scale)."""
V2_FIELDS = 17
"""Schema version 2 had the first 17 fields (no test_force_n)."""
_FIELDS_OF_VERSION = {1: V1_FIELDS, 2: V2_FIELDS}

SCHEMA_NAME = "hilrt_msgs/msg/Tick"
SCHEMA_VERSION = 3
"""Version of the Tick field table (and of this log format); bump on any change."""
READABLE_VERSIONS = (1, 2, 3)
"""Tick schema versions the readers accept (older records are read as the current
version, see :func:`complete_old`)."""
TICK_TOPIC = "/hilrt/tick"
EVENTS_TOPIC = "/hilrt/events"
STATS_TOPIC = "/hilrt/stats"
RUN_METADATA_NAME = "hilrt.run"

CDR_HEADER = b"\x00\x01\x00\x00"
"""CDR encapsulation header: plain CDR, little endian, options 0."""

MODE_OFF = 0
MODE_ACTIVE = 1

_NP_TYPES = {"uint64": "<u8", "int64": "<i8", "float64": "<f8"}


def _build_dtype() -> tuple[np.dtype, dict[str, int]]:
    names, formats, offsets = [], [], []
    offset = 0
    for f in TICK_FIELDS:
        names.append(f.name)
        formats.append(
            (_NP_TYPES[f.ros_type], (f.count,)) if f.count > 1 else _NP_TYPES[f.ros_type]
        )
        offsets.append(offset)
        offset += 8 * f.count
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": offset})
    return dtype, dict(zip(names, offsets, strict=True))


TICK_DTYPE, FIELD_OFFSETS = _build_dtype()
"""Structured dtype of one record (explicit offsets, no padding) and each field's byte offset."""
RECORD_SIZE: int = TICK_DTYPE.itemsize
"""Bytes per tick record (= CDR body length)."""

READING_OFFSET = FIELD_OFFSETS["leg_accel_mps2"]
if FIELD_OFFSETS["base_accel_mps2"] + 3 * 8 != READING_OFFSET + 8 * N_READING:
    raise AssertionError("leg, payload and base accelerations must be contiguous")


def ros2msg_text() -> str:
    """The ros2msg schema text of ``hilrt_msgs/msg/Tick`` (generated from TICK_FIELDS)."""
    lines = [f"# hilrt tick record, schema version {SCHEMA_VERSION}. All fields 8 bytes, SI units."]
    for f in TICK_FIELDS:
        t = f.ros_type if f.count == 1 else f"{f.ros_type}[{f.count}]"
        lines.append(f"{t} {f.name}  # {f.doc}")
    return "\n".join(lines) + "\n"


class TickRecord:
    """One preallocated tick record: a uint8 buffer of RECORD_SIZE and typed views into it.

    Every field of :data:`TICK_FIELDS` is an attribute: vector fields are arrays of
    their length, scalar fields 1-element arrays (``rec.tick[0] = k``). Writing
    through the views costs no allocation. ``reading_values`` is the float64[12]
    view over leg, payload and base accelerations (the order of
    :class:`hilrt.rt.driver.interface.Reading`), to pass as ``Reading(values=...)``.
    ``buf`` is what goes into the ring.
    """

    __slots__ = ("buf", "reading_values", *(f.name for f in TICK_FIELDS))

    def __init__(self) -> None:
        self.buf = np.zeros(RECORD_SIZE, dtype=np.uint8)
        for f in TICK_FIELDS:
            off = FIELD_OFFSETS[f.name]
            view = self.buf[off : off + 8 * f.count].view(_NP_TYPES[f.ros_type])
            setattr(self, f.name, view)
        self.reading_values = self.buf[READING_OFFSET : READING_OFFSET + 8 * N_READING].view("<f8")
        self.excitation_mps2[0] = np.nan

    def as_struct(self) -> np.void:
        """A copy of the record as one element of TICK_DTYPE (not for the real-time path)."""
        return self.buf.view(TICK_DTYPE)[0].copy()


def record_size(version: int) -> int:
    """Bytes of one tick record of schema ``version`` (1, 2 or 3)."""
    fields = TICK_FIELDS[: _FIELDS_OF_VERSION.get(version, len(TICK_FIELDS))]
    return sum(8 * f.count for f in fields)


def complete_old(ticks: np.ndarray, version: int) -> None:
    """Fill, in place, the fields a version-``version`` record did not have: v1 the
    supervisor fields (:func:`complete_v1`); v1 and v2 ``test_force_n`` = 0 (no test
    signal existed)."""
    if version == 1:
        complete_v1(ticks)
    if version < 3:
        ticks["test_force_n"] = 0.0


def complete_v1(ticks: np.ndarray) -> None:
    """Fill the fields version 1 did not have, in place, from what it recorded: mode
    active -> ACTIVE with scale 1, off -> DISARMED with scale 0 (the v1 loop knew only
    these two)."""
    from hilrt.rt.formats.supervisor_codes import ACTIVE, DISARMED

    active = ticks["mode"] == MODE_ACTIVE
    ticks["supervisor_state"] = np.where(active, ACTIVE, DISARMED)
    ticks["output_scale"] = active.astype(np.float64)


def decode_ticks(payloads: bytes | bytearray | memoryview | list | tuple) -> np.ndarray:
    """Decode one MCAP message payload (CDR header + record) or a sequence of them.

    Returns a structured array of TICK_DTYPE (shape (1,) or (n,)). Raises
    ValueError for a payload of the wrong size or encapsulation.
    """
    if isinstance(payloads, bytes | bytearray | memoryview):
        payloads = [payloads]
    out = np.empty(len(payloads), dtype=TICK_DTYPE)
    raw = out.view(np.uint8).reshape(len(payloads), RECORD_SIZE)
    for i, p in enumerate(payloads):
        p = bytes(p)
        if len(p) != 4 + RECORD_SIZE or p[:4] != CDR_HEADER:
            raise ValueError(f"not a Tick v{SCHEMA_VERSION} CDR payload ({len(p)} bytes)")
        raw[i] = np.frombuffer(p, dtype=np.uint8, offset=4)
    return out


def records_to_struct(records: np.ndarray) -> np.ndarray:
    """View an (n, RECORD_SIZE) uint8 array (e.g. from the ring) as TICK_DTYPE[n] (no copy)."""
    records = np.ascontiguousarray(records, dtype=np.uint8).reshape(-1, RECORD_SIZE)
    return records.view(TICK_DTYPE).reshape(-1)


# ----------------------------------------------------------------------------- events

EVENT_DTYPE = np.dtype(
    {
        "names": ["t_ns", "code", "iarg", "farg"],
        "formats": ["<i8", "<i8", "<i8", "<f8"],
        "offsets": [0, 8, 16, 24],
        "itemsize": 32,
    }
)
"""Fixed-size event record from the loop: CLOCK_MONOTONIC ns, event code, int and float args."""
EVENT_SIZE = EVENT_DTYPE.itemsize

# foxglove.LogLevel values
LEVEL_DEBUG = 1
LEVEL_INFO = 2
LEVEL_WARNING = 3
LEVEL_ERROR = 4
LEVEL_FATAL = 5


class EventType(NamedTuple):
    """How the logger turns an event code into a foxglove.Log message.

    ``template`` is formatted with ``i`` (int arg), ``f`` (float arg), ``fault``
    (fault name of the int arg) and ``mode`` (mode name of the int arg).
    """

    name: str
    level: int
    template: str


# Loop events (pushed by the loop through the event ring).
EV_RUN_START = 1
EV_RUN_STOP = 2
EV_MODE = 3
EV_OVERRUN = 4
EV_FAULT = 5
EV_FAULT_CLEARED = 6
EV_WARNING = 7
EV_SATURATION = 8
EV_INVALID_CHANNELS = 9
EV_INFO = 10
EV_SUPERVISOR = 11
"""A supervisor record: int arg hilrt.rt.core.supervisor.pack(...), float arg its value."""
# Logger events (made by the logger process itself).
EV_TICKS_DROPPED = 100
EV_EVENTS_DROPPED = 101
EV_TICK_GAP = 102
EV_DISK_LOW = 103
EV_ROTATED = 104
EV_HEARTBEAT_STALL = 105
EV_PARENT_DIED = 106
EV_LOGGER_STOP = 107
EV_LIVE = 108
"""A live-view event (a client's set or call, applied or refused; a scope capture), written
by the logger from the live server's text; ``name`` is the client (``client N``)."""


def json_value_schema(f: Field) -> dict:
    """The JSON type of one value of tick field ``f`` (float NaN is written as null)."""
    return {"type": ["number", "null"]} if f.ros_type == "float64" else {"type": "integer"}


def scope_column_schema(f: Field) -> dict:
    """A scope frame's column of ``f``: its values; for a vector field, ``count`` arrays."""
    col = {"type": "array", "items": json_value_schema(f)}
    if f.count == 1:
        return col
    return {"type": "array", "items": col, "minItems": f.count, "maxItems": f.count}


SCOPE_TOPIC = "/hilrt/scope"
SCOPE_SCHEMA_NAME = "hilrt.ScopeFrame"
SCOPE_SCHEMA: dict = {
    "title": SCOPE_SCHEMA_NAME,
    "description": "one triggered full-rate capture (docs/log-format.md, docs/live-view.md)",
    "type": "object",
    "properties": {
        "timestamp": {"type": "object"},
        "trigger_tick": {"type": "integer"},
        "reason": {"type": "string"},
        "first_tick": {"type": "integer"},
        "n": {"type": "integer"},
        "period_ns": {"type": "integer"},
        "settings": {"type": "object"},
        "data": {
            "type": "object",
            "description": "one array per tick field; vector fields one array per element",
            "properties": {f.name: scope_column_schema(f) for f in TICK_FIELDS},
        },
    },
}

EVENT_TYPES: dict[int, EventType] = {
    EV_RUN_START: EventType("run_start", LEVEL_INFO, "run started (tick {i})"),
    EV_RUN_STOP: EventType("run_stop", LEVEL_INFO, "run stopped (tick {i}, reason code {f:g})"),
    EV_MODE: EventType("mode", LEVEL_INFO, "mode -> {mode}"),
    EV_OVERRUN: EventType(
        "overrun",
        LEVEL_WARNING,
        "overruns: {i} deadlines missed since the last report, the worst tick {f:g} s late",
    ),
    EV_FAULT: EventType("fault", LEVEL_ERROR, "fault {fault} (code {i}), amplifiers at 0 A"),
    EV_FAULT_CLEARED: EventType("fault_cleared", LEVEL_INFO, "fault cleared (was code {i})"),
    EV_WARNING: EventType("warning", LEVEL_WARNING, "warning code {i} (value {f:g})"),
    EV_SATURATION: EventType("saturation", LEVEL_WARNING, "current saturated, leg mask {i:#x}"),
    EV_INVALID_CHANNELS: EventType(
        "invalid_channels", LEVEL_WARNING, "invalid sensor channels, mask {i:#x}"
    ),
    EV_INFO: EventType("info", LEVEL_INFO, "info code {i} (value {f:g})"),
    EV_SUPERVISOR: EventType("supervisor", LEVEL_INFO, "supervisor {i:#x} ({f:g})"),
    EV_TICKS_DROPPED: EventType(
        "ticks_dropped", LEVEL_ERROR, "{i} tick records dropped (ring full), total {f:.0f}"
    ),
    EV_EVENTS_DROPPED: EventType(
        "events_dropped", LEVEL_ERROR, "{i} event records dropped (ring full), total {f:.0f}"
    ),
    EV_TICK_GAP: EventType("tick_gap", LEVEL_ERROR, "{i} ticks missing before tick {f:.0f}"),
    EV_DISK_LOW: EventType(
        "disk_low", LEVEL_FATAL, "free disk space {f:.0f} B below threshold: {mode}"
    ),
    EV_ROTATED: EventType(
        "rotated", LEVEL_INFO, "log continues from file {i} (first tick {f:.0f})"
    ),
    EV_HEARTBEAT_STALL: EventType(
        "heartbeat_stall", LEVEL_ERROR, "loop heartbeat stalled for {f:.3f} s"
    ),
    EV_PARENT_DIED: EventType(
        "parent_died", LEVEL_FATAL, "loop process (pid {i}) died; logger drains and finishes"
    ),
    EV_LOGGER_STOP: EventType("logger_stop", LEVEL_INFO, "logger stopping ({mode})"),
    EV_LIVE: EventType("live", LEVEL_INFO, "{mode}"),
}

LOOP_FAULT_BASE = 16
"""Loop fault codes are above this; driver fault codes (drivers.base FAULT_*) below."""
FAULT_NAMES: dict[int, str] = dict(DRIVER_FAULT_NAMES)
MODE_NAMES = {MODE_OFF: "off", MODE_ACTIVE: "active"}


def format_event(
    code: int,
    iarg: int,
    farg: float,
    *,
    extra_types: dict[int, EventType] | None = None,
    fault_names: dict[int, str] | None = None,
    text: str | None = None,
) -> tuple[int, str, str]:
    """(level, message, name) of an event record; unknown codes still give a message.

    ``text`` replaces ``{mode}`` for logger events that carry a string.
    """
    et = (extra_types or {}).get(code) or EVENT_TYPES.get(code)
    if et is None:
        return LEVEL_WARNING, f"event code {code} (int {iarg}, float {farg:g})", "unknown"
    if code == EV_SUPERVISOR:
        from hilrt.rt.formats.supervisor_codes import FAULT, REFUSED, describe, unpack

        _old, new, _ev, outcome, _reason = unpack(iarg)
        level = LEVEL_ERROR if new == FAULT else LEVEL_WARNING if outcome == REFUSED else LEVEL_INFO
        return level, describe(iarg, farg), et.name
    faults = {**FAULT_NAMES, **(fault_names or {})}
    mode = text if text is not None else MODE_NAMES.get(iarg, str(iarg))
    try:
        msg = et.template.format(i=iarg, f=farg, fault=faults.get(iarg, f"code_{iarg}"), mode=mode)
    except (ValueError, KeyError, IndexError):
        msg = f"{et.name} (int {iarg}, float {farg:g})"
    return et.level, msg, et.name


# ----------------------------------------------------------------------------- JSON schemas

FOXGLOVE_LOG_SCHEMA = {
    "title": "foxglove.Log",
    "description": "A log message",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "title": "time",
            "properties": {
                "sec": {"type": "integer", "minimum": 0},
                "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
            },
            "description": "Timestamp of log message",
        },
        "level": {
            "title": "foxglove.LogLevel",
            "description": "Log level",
            "oneOf": [
                {"title": "UNKNOWN", "const": 0},
                {"title": "DEBUG", "const": 1},
                {"title": "INFO", "const": 2},
                {"title": "WARNING", "const": 3},
                {"title": "ERROR", "const": 4},
                {"title": "FATAL", "const": 5},
            ],
        },
        "message": {"type": "string", "description": "Log message"},
        "name": {"type": "string", "description": "Process or node name"},
        "file": {"type": "string", "description": "Filename"},
        "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
        # hilrt's raw event record, beside foxglove.Log's fields (declared, so viewers
        # offer them as plot/filter paths)
        "event": {"type": "string", "description": "hilrt event type name"},
        "code": {"type": "integer", "description": "hilrt event code (logschema.EV_*)"},
        "iarg": {"type": "integer", "description": "event integer argument"},
        "farg": {
            "type": ["number", "null"],
            "description": "event float argument (null: not finite)",
        },
    },
}

_INT = {"type": "integer"}
STATS_SCHEMA_NAME = "hilrt.Stats"
STATS_SCHEMA = {
    "title": STATS_SCHEMA_NAME,
    "description": f"hilrt loop statistics, last interval (schema version {SCHEMA_VERSION})",
    "type": "object",
    "properties": {
        "interval_s": {"type": "number", "description": "logger time covered, s"},
        "cycles": {**_INT, "description": "ticks logged in the interval"},
        "cycles_total": {**_INT, "description": "ticks logged since start"},
        "last_tick": {**_INT, "description": "last tick index logged"},
        "overruns": {**_INT, "description": "overruns in the interval"},
        "overruns_total": {**_INT, "description": "cumulative overruns (loop counter)"},
        "worst_wake_latency_ns": {**_INT, "description": "max wake latency in interval, ns"},
        "worst_compute_ns": {**_INT, "description": "max compute time in interval, ns"},
        "drops": {**_INT, "description": "tick records dropped (ring full) in interval"},
        "drops_total": {**_INT, "description": "tick records dropped since start"},
        "event_drops_total": {**_INT, "description": "event records dropped since start"},
        "tick_gaps_total": {**_INT, "description": "ticks missing from the logged sequence"},
        "saturations_per_leg": {"type": "array", "items": _INT, "description": "ticks clipped"},
        "saturations_total_per_leg": {"type": "array", "items": _INT},
        "fault_ticks": {**_INT, "description": "ticks with a non-zero fault_code in interval"},
        "invalid_channel_ticks": {**_INT, "description": "ticks with a channel invalid"},
        "mode": {**_INT, "description": "mode of the last tick"},
        "ring_fill_max": {**_INT, "description": "max records waiting in the tick ring"},
        "counters": {"type": "object", "description": "loop/driver counters (name -> value)"},
    },
}


def stats_schema(counter_names: tuple[str, ...] | list[str]) -> dict:
    """:data:`STATS_SCHEMA` with ``counters`` declaring each counter (an integer): viewers
    that need declared fields (Foxglove Studio <= 1.76 drops a topic with an undeclared
    object) then show ``counters.<name>``."""
    props = {str(n): {**_INT, "description": f"loop counter {n}"} for n in counter_names}
    counters = {**STATS_SCHEMA["properties"]["counters"], "properties": props}
    return {**STATS_SCHEMA, "properties": {**STATS_SCHEMA["properties"], "counters": counters}}


def schema_bytes(schema: dict) -> bytes:
    """Compact JSON encoding of a JSON schema for an MCAP Schema record."""
    return json.dumps(schema, separators=(",", ":")).encode()
