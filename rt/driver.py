"""The DAQ driver interface every hardware or simulated driver implements.

Lifecycle, as in ros2_control's hardware interfaces::

    driver = DriverClass(config, period_ns=..., source=...)   # parse + validate only
    driver.configure()      # open resources, check the hardware; outputs stay off
    driver.activate()       # outputs enabled, commanding 0 A
    loop: driver.read(reading); ...; driver.write(command)   # once per tick
    driver.deactivate()     # commands 0 A and disables outputs; never raises
    driver.close()          # release resources; never raises

``__init__`` and ``configure`` raise :class:`~hilrt.rt.errors.InputError` for bad
configuration (one line naming file and field) and never touch an output.
``read`` and ``write`` are on the real-time path: they fill preallocated buffers,
never allocate arrays, never log, never raise for sensor or bus faults — they
mark channels invalid or set ``reading.fault`` and count the event instead.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from hilrt.rt.formats.channels import BASE_ACCEL, LEG_ACCEL, N_LEGS, PAYLOAD_ACCEL, READING_CHANNELS

N_READING = len(READING_CHANNELS)
LEG_SLICE = slice(0, len(LEG_ACCEL))
PAYLOAD_SLICE = slice(LEG_SLICE.stop, LEG_SLICE.stop + len(PAYLOAD_ACCEL))
BASE_SLICE = slice(PAYLOAD_SLICE.stop, PAYLOAD_SLICE.stop + len(BASE_ACCEL))

# Fault codes a driver may set in Reading.fault (0 = none). Any non-zero fault
# puts the amplifiers at 0 A for that tick; the loop logs it as an event.
FAULT_NONE = 0
FAULT_BUS_ERROR = 1
"""Error frames or a transient bus error."""
FAULT_BUS_OFF = 2
"""The bus controller went bus-off."""
FAULT_HARDWARE = 3
"""Any other hardware-reported fault (DAQ error, late hardware sample)."""

FAULT_NAMES = {
    FAULT_NONE: "none",
    FAULT_BUS_ERROR: "bus_error",
    FAULT_BUS_OFF: "bus_off",
    FAULT_HARDWARE: "hardware",
}


class Reading:
    """One tick's sensor sample, preallocated and filled in place by ``read``.

    ``values`` holds, in this order (all m/s^2): the six leg accelerations along
    the leg axes (feedback), the three payload accelerations at the centre of
    mass (evaluation), the three base accelerations (excitation reference).
    ``leg_accel_mps2`` etc. are views into it. ``valid[j]`` is False when channel
    j was not fresh or not decodable this tick. ``timestamp_ns`` is the
    CLOCK_MONOTONIC time of the sample. ``excitation_mps2`` is the commanded
    shaker acceleration (vertical) where the driver knows it, else NaN.
    """

    __slots__ = (
        "base_accel_mps2",
        "excitation_mps2",
        "fault",
        "interlock_closed",
        "leg_accel_mps2",
        "payload_accel_mps2",
        "timestamp_ns",
        "valid",
        "values",
    )

    def __init__(self, values: np.ndarray | None = None) -> None:
        """``values``: optional float64 buffer of N_READING to fill (e.g. a view into a
        log record), so a reading costs no copy."""
        self.values = np.zeros(N_READING) if values is None else values
        if self.values.shape != (N_READING,) or self.values.dtype != np.float64:
            raise ValueError(f"Reading buffer must be float64[{N_READING}]")
        self.valid = np.ones(N_READING, dtype=bool)
        self.leg_accel_mps2 = self.values[LEG_SLICE]
        self.payload_accel_mps2 = self.values[PAYLOAD_SLICE]
        self.base_accel_mps2 = self.values[BASE_SLICE]
        self.timestamp_ns = 0
        self.excitation_mps2 = float("nan")
        self.fault = FAULT_NONE
        self.interlock_closed = True
        """The interlock (emergency stop, door) input: False while open. Drivers without
        one leave it True; the supervisor faults within the tick it opens."""


class Command:
    """One tick's amplifier command: six leg currents in A, and the enable flag."""

    __slots__ = ("current_a", "enable")

    def __init__(self) -> None:
        self.current_a = np.zeros(N_LEGS)
        self.enable = False

    def zero(self) -> None:
        """0 A on every leg, amplifiers disabled."""
        self.current_a[:] = 0.0
        self.enable = False


class DaqDriver(ABC):
    """Base class of DAQ drivers; found by name through the ``hilrt.drivers`` entry point.

    ``config`` is the driver's mapping from the run config (``driver:`` section,
    without ``name``); ``source`` names that file for error messages;
    ``period_ns`` is the loop period.
    """

    name: ClassVar[str] = ""
    paces_loop: ClassVar[bool] = False
    """True for hardware-timed drivers whose ``read`` blocks until the next sample:
    the loop then does not sleep itself."""

    def __init__(self, config: Mapping[str, Any], *, period_ns: int, source: str | None = None):
        self.config = dict(config)
        self.period_ns = int(period_ns)
        self.source = source
        self.counters: dict[str, int] = {}
        """Monotonic event counters (drops, faults, ...) read by the loop's statistics."""

    @abstractmethod
    def configure(self) -> None:
        """Open and check resources; outputs stay disabled. InputError on bad config."""

    @abstractmethod
    def activate(self) -> None:
        """Enable outputs at 0 A."""

    @abstractmethod
    def read(self, reading: Reading) -> None:
        """Fill ``reading`` for this tick (real-time path)."""

    @abstractmethod
    def write(self, command: Command) -> None:
        """Send ``command`` (real-time path)."""

    @abstractmethod
    def deactivate(self) -> None:
        """Command 0 A and disable outputs. Must never raise."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release resources. Must never raise."""

    def describe(self) -> dict[str, Any]:
        """Facts about the driver for the log's metadata (strings and numbers)."""
        return {"driver": self.name}
