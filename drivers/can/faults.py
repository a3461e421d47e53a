"""CAN error frames as python-can reports them, and the rig simulator's fault kinds.

python-can gives error frames as ``Message(is_error_frame=True)``. On SocketCAN
the error class is in the CAN ID (``linux/can/error.h``), and python-can keeps
the low 11 bits of it in ``arbitration_id`` for these (non-extended) frames, so
bus-off is ``arbitration_id & CAN_ERR_BUSOFF`` and "controller restarted" is
``arbitration_id & CAN_ERR_RESTARTED``. Other adapters report bus state through
``bus.state`` (``BusState.ERROR`` = bus-off), which the driver also polls when the
interface implements it. The rig simulator emulates the SocketCAN encoding on
the ``virtual`` bus (see docs/can-driver.md for what is and is not emulated).
"""

from __future__ import annotations

from dataclasses import dataclass

# linux/can/error.h: error class (mask) in can_id
CAN_ERR_TX_TIMEOUT = 0x001
CAN_ERR_LOSTARB = 0x002
CAN_ERR_CRTL = 0x004
CAN_ERR_PROT = 0x008
CAN_ERR_TRX = 0x010
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_BUSERROR = 0x080
CAN_ERR_RESTARTED = 0x100
# data[1] of a CAN_ERR_CRTL frame
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20

ERROR_BUS = 1
"""A transient bus error (protocol, ACK, controller warning...)."""
ERROR_BUS_OFF = 2
ERROR_RESTARTED = 3


def classify_error_frame(arbitration_id: int) -> int:
    """ERROR_BUS_OFF, ERROR_RESTARTED or ERROR_BUS for an error frame's ID bits."""
    if arbitration_id & CAN_ERR_BUSOFF:
        return ERROR_BUS_OFF
    if arbitration_id & CAN_ERR_RESTARTED:
        return ERROR_RESTARTED
    return ERROR_BUS


FAULT_KINDS = (
    "drop",  # frame `frame` not sent
    "bad_dlc",  # frame sent one byte short
    "bad_payload",  # first signal carries an out-of-range raw code
    "late",  # frame held back and sent after the deadline (before the next cycle's frames)
    "duplicate",  # frame sent twice
    "out_of_order",  # this cycle's frames sent in reverse order (must be accepted)
    "unknown_id",  # an extra frame with an ID not in the layout
    "silence",  # no sensor frame at all
    "error_frame",  # a bus-error error frame (CAN_ERR_PROT | CAN_ERR_BUSERROR)
    "bus_off",  # bus-off error frame, silence for `ticks` cycles, then restarted
    "interlock_open",  # the interlock input opens (status frame says 0); to the end by default
    "status_silence",  # no status frame
    "status_stale",  # status frames repeat the last status_counter (a stuck sender)
)
"""Faults the rig simulator injects, per cycle (see :class:`RigFault`)."""

FOREVER_TICKS = 1 << 62
"""``ticks`` of a fault that lasts to the end of the run."""
FRAME_FAULTS = frozenset({"drop", "bad_dlc", "bad_payload", "late", "duplicate"})


@dataclass
class RigFault:
    """One injected fault: ``kind`` on ``ticks`` consecutive cycles from cycle ``at_tick``
    (rig cycle = number of SYNCs received before), on sensor frame index ``frame``
    (0-based, DBC order) for the per-frame kinds. ``ticks`` defaults to 1, except for
    ``interlock_open``: an opened interlock stays open to the end unless ``ticks`` is
    given (as in the sim driver's schedule)."""

    kind: str
    at_tick: int = 0
    ticks: int | None = None
    frame: int = 0

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault kind {self.kind!r} (known: {', '.join(FAULT_KINDS)})")
        if self.ticks is None:
            self.ticks = FOREVER_TICKS if self.kind == "interlock_open" else 1
        if self.ticks < 1 or self.at_tick < 0 or self.frame < 0:
            raise ValueError("at_tick and frame must be >= 0, ticks >= 1")

    def active(self, tick: int) -> bool:
        return self.at_tick <= tick < self.at_tick + self.ticks
