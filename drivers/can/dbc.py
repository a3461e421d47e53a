"""The hilrt.can/1 frame layout: load a DBC with cantools and check it carries the rig.

A layout (see docs/can-driver.md and config/can/stewart.dbc) has:

* one SYNC message (name configurable, default ``HILRT_SYNC``) with an unsigned
  ``sync_counter`` signal: the controller sends it to start each cycle;
* sensor messages carrying every reading channel of
  :data:`hilrt.rt.formats.channels.READING_CHANNELS` by name (unit ``m/s^2``), each with
  an unsigned ``counter`` echoing the SYNC counter;
* command messages carrying every ``legN_current`` (unit ``A``), an ``enable``
  bit and a ``counter`` (the SYNC counter of the cycle the command belongs to);
* optionally a status message from the rig (name configurable, default
  ``HILRT_STATUS``) with a 1-bit ``interlock_closed`` signal, its own unsigned
  ``status_counter`` and a cycle time (the DBC attribute ``GenMsgCycleTime``, ms): the
  interlock input. A layout without it has no interlock (the reading stays closed).

Everything is classic CAN: standard 11-bit IDs, at most 8 data bytes, no
multiplexing. The signal ranges come from the DBC: the representable range of
the raw field intersected with the declared [min|max]. A decoded value outside
the declared range is a decode error (a sender marks an invalid sensor with an
out-of-range raw code, e.g. -16384 in the shipped DBC).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hilrt.rt.errors import InputError
from hilrt.rt.formats.channels import LEG_CURRENT, READING_CHANNELS

LAYOUT_FORMAT = "hilrt.can/1"
COUNTER = "counter"
SYNC_COUNTER = "sync_counter"
ENABLE = "enable"
ACCEL_UNIT = "m/s^2"
CURRENT_UNIT = "A"
DEFAULT_SYNC_MESSAGE = "HILRT_SYNC"
DEFAULT_STATUS_MESSAGE = "HILRT_STATUS"
INTERLOCK_CLOSED = "interlock_closed"
STATUS_COUNTER = "status_counter"


@dataclass(frozen=True)
class SignalRange:
    """Physical range and quantization step of one DBC signal (SI units of the signal)."""

    minimum: float
    maximum: float
    step: float


@dataclass
class SensorFrame:
    """A sensor message: which reading channels it carries and their limits."""

    message: Any  # cantools Message
    frame_id: int
    length: int
    names: tuple[str, ...]
    """Signal names, in the order of ``indices``."""
    indices: np.ndarray
    """Reading channel index of each signal (into Reading.values)."""
    minimum: np.ndarray
    maximum: np.ndarray
    step: np.ndarray


@dataclass
class CommandFrame:
    """A command message: which legs (0-based) it carries."""

    message: Any
    frame_id: int
    length: int
    names: tuple[str, ...]
    legs: tuple[int, ...]
    ranges: tuple[SignalRange, ...]


@dataclass
class StatusFrame:
    """The rig's status message: the interlock level and its own rolling counter."""

    message: Any
    frame_id: int
    length: int
    counter_modulo: int
    cycle_time_s: float
    """The longest the rig waits between two status frames (GenMsgCycleTime), s."""


@dataclass
class CanLayout:
    """A validated layout, ready for the driver and the rig simulator."""

    path: str
    db: Any  # cantools Database
    sync: Any  # cantools Message
    counter_modulo: int
    sensors: tuple[SensorFrame, ...]
    commands: tuple[CommandFrame, ...]
    status: StatusFrame | None = None

    @property
    def accel_step_mps2(self) -> np.ndarray:
        """Quantization step of each reading channel (m/s^2), in READING_CHANNELS order."""
        step = np.zeros(len(READING_CHANNELS))
        for f in self.sensors:
            step[f.indices] = f.step
        return step

    @property
    def current_step_a(self) -> np.ndarray:
        """Quantization step of each leg's current command (A)."""
        step = np.zeros(len(LEG_CURRENT))
        for f in self.commands:
            for leg, r in zip(f.legs, f.ranges, strict=True):
                step[leg] = r.step
        return step

    def cycle_frames(self) -> list[tuple[str, int]]:
        """(name, data bytes) of every frame of one cycle, in bus order."""
        return [
            (self.sync.name, self.sync.length),
            *((f.message.name, f.length) for f in self.sensors),
            *((f.message.name, f.length) for f in self.commands),
        ]

    def periodic_frames(self) -> list[tuple[str, int, float]]:
        """(name, data bytes, cycle time s) of the frames not sent every cycle (status)."""
        s = self.status
        return [] if s is None else [(s.message.name, s.length, s.cycle_time_s)]

    def sensor_frames_before_deadline(self) -> list[tuple[str, int]]:
        """The frames that may have to be on the bus before read()'s deadline: SYNC,
        sensors and (worst case, it answers that SYNC) the status frame."""
        extra = [] if self.status is None else [(self.status.message.name, self.status.length)]
        return self.cycle_frames()[: 1 + len(self.sensors)] + extra


def signal_range(signal: Any) -> SignalRange:
    """Representable range of a cantools signal, intersected with its declared min/max."""
    scale = float(signal.scale)
    offset = float(signal.offset)
    if signal.is_signed:
        raw_lo, raw_hi = -(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1
    else:
        raw_lo, raw_hi = 0, (1 << signal.length) - 1
    lo, hi = sorted((raw_lo * scale + offset, raw_hi * scale + offset))
    if signal.minimum is not None:
        lo = max(lo, float(signal.minimum))
    if signal.maximum is not None:
        hi = min(hi, float(signal.maximum))
    return SignalRange(lo, hi, abs(scale))


def load_database(path: str | Path, source: str | None = None, field: str = "driver.dbc"):
    """Parse a DBC file with cantools; InputError naming the file if it is missing or bad."""
    import cantools

    from hilrt.rt.formats import yamlio

    p = Path(path)
    if not p.is_file():
        raise InputError(source, field, f"DBC file {str(p)!r} not found")
    if p.stat().st_size > yamlio.MAX_INPUT_BYTES:  # the one input size cap
        raise InputError(p, None, f"file larger than {yamlio.MAX_INPUT_BYTES >> 20} MiB: refused")
    try:
        return cantools.database.load_file(str(p), database_format="dbc", strict=True)
    except Exception as exc:  # cantools raises several types (ParseError, Error, ...)
        raise InputError(p, None, f"cannot parse DBC: {' '.join(str(exc).split())}") from None


def _check_message_frame(path: str, msg: Any) -> None:
    where = f"message {msg.name}"
    if msg.is_extended_frame:
        raise InputError(path, where, "must use a standard 11-bit ID (classic CAN layout)")
    if msg.is_fd or msg.length > 8:
        raise InputError(path, where, f"must be classic CAN (<= 8 bytes), has {msg.length}")
    if msg.is_multiplexed() or msg.is_container:
        raise InputError(path, where, "multiplexed/container messages are not supported")


def _counter(path: str, msg: Any, name: str) -> int:
    """Check the counter signal of ``msg``; returns its modulo."""
    try:
        sig = msg.get_signal_by_name(name)
    except KeyError:
        raise InputError(
            path, f"message {msg.name}", f"missing rolling counter signal {name!r}"
        ) from None
    if sig.is_signed or sig.is_float or sig.scale != 1 or sig.offset != 0:
        raise InputError(
            path, f"{msg.name}.{name}", "counter must be an unsigned integer (scale 1, offset 0)"
        )
    return 1 << sig.length


def _find(path: str, db: Any, name: str, unit: str, exclude: set[str]) -> tuple[Any, Any]:
    hits = [
        (m, s) for m in db.messages if m.name not in exclude for s in m.signals if s.name == name
    ]
    if not hits:
        raise InputError(path, f"signal {name}", "missing (expected in one message)")
    if len(hits) > 1:
        where = ", ".join(m.name for m, _ in hits)
        raise InputError(path, f"signal {name}", f"appears in several messages ({where})")
    msg, sig = hits[0]
    if (sig.unit or "") != unit:
        raise InputError(path, f"{msg.name}.{name}", f"unit must be {unit!r}, got {sig.unit!r}")
    if sig.scale == 0:
        raise InputError(path, f"{msg.name}.{name}", "scale must be non-zero")
    return msg, sig


def load_layout(
    path: str | Path,
    *,
    current_limit_a: float,
    sync_message: str = DEFAULT_SYNC_MESSAGE,
    status_message: str = DEFAULT_STATUS_MESSAGE,
    source: str | None = None,
) -> CanLayout:
    """Load and validate a hilrt.can/1 DBC (see module docstring). InputError names the
    DBC file and the message/signal at fault."""
    db = load_database(path, source)
    path = str(path)
    try:
        sync = db.get_message_by_name(sync_message)
    except KeyError:
        raise InputError(path, f"message {sync_message}", "missing SYNC message") from None
    _check_message_frame(path, sync)
    modulo = _counter(path, sync, SYNC_COUNTER)

    status = _status(path, db, status_message)
    # sensors, grouped by message in DBC order
    exclude = {sync.name} | ({status.message.name} if status else set())
    by_msg: dict[str, list[tuple[int, Any]]] = {}
    msgs: dict[str, Any] = {}
    for j, ch in enumerate(READING_CHANNELS):
        msg, sig = _find(path, db, ch.name, ACCEL_UNIT, exclude)
        by_msg.setdefault(msg.name, []).append((j, sig))
        msgs[msg.name] = msg
    current_msgs: dict[str, list[tuple[int, Any]]] = {}
    for leg, ch in enumerate(LEG_CURRENT):
        msg, sig = _find(path, db, ch.name, CURRENT_UNIT, exclude)
        if msg.name in by_msg:
            raise InputError(path, f"message {msg.name}", "mixes sensor and command signals")
        current_msgs.setdefault(msg.name, []).append((leg, sig))
        msgs[msg.name] = msg

    sensors = []
    for name, entries in by_msg.items():
        msg = msgs[name]
        _check_message_frame(path, msg)
        if _counter(path, msg, COUNTER) != modulo:
            raise InputError(path, f"{name}.{COUNTER}", "counter width differs from the SYNC's")
        ranges = [signal_range(s) for _, s in entries]
        for (_, s), r in zip(entries, ranges, strict=True):
            if not r.minimum < 0 < r.maximum:
                raise InputError(path, f"{name}.{s.name}", "range must include 0 m/s^2")
        sensors.append(
            SensorFrame(
                message=msg,
                frame_id=msg.frame_id,
                length=msg.length,
                names=tuple(s.name for _, s in entries),
                indices=np.array([j for j, _ in entries], dtype=np.intp),
                minimum=np.array([r.minimum for r in ranges]),
                maximum=np.array([r.maximum for r in ranges]),
                step=np.array([r.step for r in ranges]),
            )
        )

    commands = []
    for name, entries in current_msgs.items():
        msg = msgs[name]
        _check_message_frame(path, msg)
        if _counter(path, msg, COUNTER) != modulo:
            raise InputError(path, f"{name}.{COUNTER}", "counter width differs from the SYNC's")
        try:
            en = msg.get_signal_by_name(ENABLE)
        except KeyError:
            raise InputError(path, f"message {name}", f"missing {ENABLE!r} bit") from None
        if en.length != 1 or en.scale != 1 or en.offset != 0:
            raise InputError(path, f"{name}.{ENABLE}", "must be a 1-bit flag")
        known = {COUNTER, ENABLE, *(s.name for _, s in entries)}
        extra = [s.name for s in msg.signals if s.name not in known]
        if extra:
            raise InputError(path, f"{name}.{extra[0]}", "unexpected signal in a command message")
        ranges = tuple(signal_range(s) for _, s in entries)
        for (_, s), r in zip(entries, ranges, strict=True):
            if r.minimum > -current_limit_a or r.maximum < current_limit_a:
                raise InputError(
                    path,
                    f"{name}.{s.name}",
                    f"range [{r.minimum:g}, {r.maximum:g}] A cannot carry the saturation "
                    f"limit +-{current_limit_a:g} A",
                )
        commands.append(
            CommandFrame(
                message=msg,
                frame_id=msg.frame_id,
                length=msg.length,
                names=tuple(s.name for _, s in entries),
                legs=tuple(leg for leg, _ in entries),
                ranges=ranges,
            )
        )
    ids = [m.frame_id for m in (sync, *msgs.values(), *([status.message] if status else []))]
    if len(set(ids)) != len(ids):
        raise InputError(path, None, "layout messages must have distinct frame IDs")
    return CanLayout(path, db, sync, modulo, tuple(sensors), tuple(commands), status)


def _status(path: str, db: Any, name: str) -> StatusFrame | None:
    """The status message ``name`` checked (None when the DBC has none)."""
    try:
        msg = db.get_message_by_name(name)
    except KeyError:
        return None
    _check_message_frame(path, msg)
    try:
        sig = msg.get_signal_by_name(INTERLOCK_CLOSED)
    except KeyError:
        raise InputError(path, f"message {name}", f"missing {INTERLOCK_CLOSED!r} bit") from None
    if sig.length != 1 or sig.scale != 1 or sig.offset != 0 or sig.is_signed:
        raise InputError(path, f"{name}.{INTERLOCK_CLOSED}", "must be a 1-bit flag")
    modulo = _counter(path, msg, STATUS_COUNTER)
    cycle_ms = msg.cycle_time
    if not cycle_ms or cycle_ms <= 0:
        raise InputError(
            path,
            f"message {name}",
            'needs its cycle time (BA_ "GenMsgCycleTime" BO_ <id> <ms>): the driver\'s '
            "interlock timeout and the bus budget depend on it",
        )
    return StatusFrame(msg, msg.frame_id, msg.length, modulo, cycle_ms * 1e-3)
