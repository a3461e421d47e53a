"""Canonical signal names and SI units shared by plant, controller, drivers and logs.

Leg i (1..6) is numbered as in config/platform.yaml. Axes x, y, z are the base
frame: z vertical up (the shaker axis), x and y horizontal.
"""

from __future__ import annotations

from typing import NamedTuple


class Signal(NamedTuple):
    """A named scalar signal and its SI unit."""

    name: str
    unit: str


N_LEGS = 6
AXES = ("x", "y", "z")

LEG_ACCEL = tuple(Signal(f"leg{i}_accel", "m/s^2") for i in range(1, N_LEGS + 1))
"""Leg accelerometers, along each leg's axis (the feedback y)."""
PAYLOAD_ACCEL = tuple(Signal(f"payload_accel_{a}", "m/s^2") for a in AXES)
"""Evaluation accelerometers at the payload's centre of mass."""
BASE_ACCEL = tuple(Signal(f"base_accel_{a}", "m/s^2") for a in AXES)
"""Base (shaker) acceleration, the excitation reference."""
WRENCH = (
    *(Signal(f"wrench_f{a}", "N") for a in AXES),
    *(Signal(f"wrench_m{a}", "N*m") for a in AXES),
)
"""External wrench on the payload about the top platform's centre."""
LEG_FORCE = tuple(Signal(f"leg{i}_force", "N") for i in range(1, N_LEGS + 1))
"""Active leg forces (extension positive), the controller output."""
LEG_STROKE = tuple(Signal(f"leg{i}_stroke", "m") for i in range(1, N_LEGS + 1))
"""Leg extension from the nominal length (range ±5 mm)."""
LEG_CURRENT = tuple(Signal(f"leg{i}_current", "A") for i in range(1, N_LEGS + 1))
"""Amplifier current commands."""

PLANT_INPUTS = (*BASE_ACCEL, *WRENCH, *LEG_FORCE)
PLANT_OUTPUTS = (*LEG_ACCEL, *PAYLOAD_ACCEL, *LEG_STROKE)
CONTROLLER_INPUTS = LEG_ACCEL
CONTROLLER_OUTPUTS = LEG_FORCE

PLANT_BASE_Z = PLANT_INPUTS.index(BASE_ACCEL[AXES.index("z")])
"""Index of the plant input base_accel_z (the vertical shaker)."""
PLANT_PAYLOAD_Z = PLANT_OUTPUTS.index(PAYLOAD_ACCEL[AXES.index("z")])
"""Index of the plant output payload_accel_z (what the vertical reduction measures)."""

# Reading channel order (see hilrt.rt.driver.interface.Reading): legs, payload, base.
READING_CHANNELS = (*LEG_ACCEL, *PAYLOAD_ACCEL, *BASE_ACCEL)


def index_of(signals: tuple[Signal, ...], group: tuple[Signal, ...]) -> slice:
    """Slice of ``group`` (contiguous) inside ``signals``."""
    start = signals.index(group[0])
    return slice(start, start + len(group))


N_READING = len(READING_CHANNELS)
LEG_SLICE = slice(0, len(LEG_ACCEL))
PAYLOAD_SLICE = slice(LEG_SLICE.stop, LEG_SLICE.stop + len(PAYLOAD_ACCEL))
BASE_SLICE = slice(PAYLOAD_SLICE.stop, PAYLOAD_SLICE.stop + len(BASE_ACCEL))
"""Slices of a reading (``READING_CHANNELS`` order): legs, payload, base."""
