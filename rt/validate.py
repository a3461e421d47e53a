"""The one validation vocabulary every loader uses: typed values out of user mappings.

Every check of a file the user hands us (run config, controller, plant, platform, driver
sections, DBC options) reads its values through :func:`number`, :func:`flag`,
:func:`choice` or a :class:`Fields` reader over one mapping, so each kind of mistake gets
the same words everywhere and every message names the file and the field:

    run.yaml: loop.rate_hz: must be in [1, 100000], got 1e-300
    ctrl.yaml: saturation.current_limit_a: must be positive and at most 5, got 10
    run.yaml: driver.bus: unknown key (allowed: ...)

All of them raise :class:`~hilrt.rt.errors.InputError`; none of them returns a value that
is not finite. YAML's ``true``/``false`` are never numbers.

Every number also gets the bound of its unit, read from the field's SI suffix
(:data:`UNIT_BOUNDS`: ``_s`` durations up to :data:`MAX_DURATION_S`, ``_hz`` rates, ``_mb``
sizes, ``_mps2`` accelerations), and any other number the bound :data:`MAX_MAGNITUDE`: a huge
finite value (``1e308``) is refused naming the field, never carried into a product that
overflows.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from os import PathLike
from typing import Any

from hilrt.rt.errors import InputError

Source = str | PathLike[str] | None
REQUIRED: Any = object()
"""Default marker: the key must be present."""

MAX_DURATION_NS = 1 << 62
"""Longest duration any field may give, ns: half of what the int64 ns clock holds, so a
deadline ``now + duration`` never overflows (while ``now`` is below 146 years)."""
MAX_DURATION_S = MAX_DURATION_NS / 1e9
""":data:`MAX_DURATION_NS` in seconds (about 4.6e9 s)."""
MAX_FREQUENCY_HZ = 1e9
"""Largest frequency or rate any field may give, Hz: far above any sampled signal here
(loop rates have their own, tighter bound)."""
MAX_SIZE_MB = 1e9
"""Largest size any field may give, MB (10^6 bytes): a petabyte."""
MAX_ACCELERATION_MPS2 = 1e4
"""Largest acceleration any field may give, m/s^2 (about 1000 g): beyond any accelerometer's
range, and the input bound a controller must handle without overflowing a float."""
MAX_MAGNITUDE = float(1 << 53)
"""Largest magnitude of any other number (about 9.0e15): integers up to it are exact in a
float64, and its square cannot overflow."""
UNIT_BOUNDS: tuple[tuple[str, float], ...] = (
    ("_ns", float(MAX_DURATION_NS)),
    ("_us", MAX_DURATION_S * 1e6),
    ("_ms", MAX_DURATION_S * 1e3),
    ("_s", MAX_DURATION_S),
    ("_hz", MAX_FREQUENCY_HZ),
    ("_mb", MAX_SIZE_MB),
    ("_mps2", MAX_ACCELERATION_MPS2),
)
"""The magnitude bound of a number by the SI suffix of its field (``loop.duration_s``,
``driver.faults[0].at_s``); a compound unit (``slew_a_per_ms``) gets :data:`MAX_MAGNITUDE`."""


def unit_bound(field: str | None, unit: str | None = None) -> float:
    """The largest magnitude a number in ``unit`` (default: the suffix of ``field``'s last
    key, e.g. ``"s"`` for ``supervisor.ramp_s``) may have: :data:`UNIT_BOUNDS`, else
    :data:`MAX_MAGNITUDE`."""
    if unit is not None:
        name = f"_{unit}"
    else:
        name = (field or "").rsplit(".", 1)[-1].split("[", 1)[0].lower()
        if "_per_" in name:
            return MAX_MAGNITUDE
    for suffix, bound in UNIT_BOUNDS:
        if name.endswith(suffix):
            return bound
    return MAX_MAGNITUDE


def _range_text(lo: float, hi: float, lo_open: bool, hi_open: bool) -> str:
    if lo == 0 and lo_open:
        return "positive" if hi == math.inf else f"positive and at most {hi:g}"
    if lo == 0 and hi == math.inf:
        return "non-negative"
    if hi == math.inf:
        return f"{'>' if lo_open else '>='} {lo:g}"
    if lo == -math.inf:
        return f"{'<' if hi_open else '<='} {hi:g}"
    return f"in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"


def number(
    value: Any,
    source: Source,
    field: str,
    *,
    lo: float = -math.inf,
    hi: float = math.inf,
    lo_open: bool = False,
    hi_open: bool = False,
    integer: bool = False,
    what: str = "a finite number",
    unit: str | None = None,
) -> float:
    """``value`` as a float (an int when ``integer``) if it is a finite number within the
    bounds and within the bound of its unit (:func:`unit_bound`, ``unit`` or the field's
    suffix); else ``InputError(source, field, "must be ..., got VALUE")``. ``what`` names
    the expected value in the type message (e.g. ``"a number (N/A)"``)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(source, field, f"must be {what}, got {value!r}")
    if isinstance(value, int) and abs(value) > 1 << 64:  # float() of it may overflow
        raise InputError(source, field, f"must be {what}, got an integer of {_digits(value)}")
    if not math.isfinite(value):
        raise InputError(source, field, f"must be {what}, got {value!r}")
    if integer and value != int(value):
        raise InputError(source, field, f"must be an integer, got {value!r}")
    v = float(value)
    below = v < lo or (lo_open and v == lo)
    above = v > hi or (hi_open and v == hi)
    if below or above:
        raise InputError(
            source, field, f"must be {_range_text(lo, hi, lo_open, hi_open)}, got {value!r}"
        )
    bound = unit_bound(field, unit)
    if abs(v) > bound:
        raise InputError(source, field, f"must be at most {bound:.4g} in magnitude, got {value!r}")
    return int(value) if integer else v


def _digits(value: int) -> str:
    """``"N digits"`` of a (huge) integer, without converting it to text."""
    return f"about {int(abs(value).bit_length() * math.log10(2)) + 1} digits"


def finite_number(value: Any, source: Source, field: str, what: str = "a finite number") -> float:
    """``value`` as a float when it is a finite int or float (not a bool), else InputError."""
    return number(value, source, field, what=what)


def positive(value: Any, source: Source, field: str, hi: float = math.inf) -> float:
    """A finite number > 0 (and <= ``hi``)."""
    return number(value, source, field, lo=0.0, lo_open=True, hi=hi)


def flag(value: Any, source: Source, field: str) -> bool:
    """``value`` when it is a YAML boolean."""
    if not isinstance(value, bool):
        raise InputError(source, field, f"must be true or false, got {value!r}")
    return value


def choice(value: Any, choices: Sequence[Any], source: Source, field: str) -> Any:
    """``value`` when it is one of ``choices``."""
    if value not in choices:
        names = ", ".join(str(c) for c in choices)
        raise InputError(source, field, f"must be one of {names}; got {value!r}")
    return value


def known_keys(section: Mapping[str, Any], allowed: Sequence[str], source: Source, where: str):
    """Refuse any key of ``section`` not in ``allowed`` (``where`` is the field prefix)."""
    for key in section:
        if key not in allowed:
            raise InputError(
                source, f"{where}{key}", f"unknown key (allowed: {', '.join(allowed) or 'none'})"
            )


class Fields:
    """Typed reads from one mapping, every error naming ``prefix.key`` in ``source``.

    ``Fields(section, "run.yaml", "loop")`` reads ``loop.rate_hz`` etc.; an empty prefix
    reads top-level keys. Absent keys take the default; ``REQUIRED`` makes them mandatory;
    a default of None makes the value optional (None when absent or null).
    """

    def __init__(self, section: Any, source: Source, prefix: str = ""):
        if section is None:
            section = {}
        if not isinstance(section, Mapping):
            raise InputError(source, prefix or None, f"must be a mapping, got {section!r}")
        self.section: Mapping[str, Any] = section
        self.source = None if source is None else str(source)
        self.prefix = prefix

    def field(self, key: str) -> str:
        """The dotted field name of ``key``."""
        return f"{self.prefix}.{key}" if self.prefix else key

    def error(self, key: str, message: str) -> InputError:
        return InputError(self.source, self.field(key) if key else self.prefix or None, message)

    def raw(self, key: str, default: Any = REQUIRED) -> Any:
        """The value as given; InputError when ``REQUIRED`` and absent."""
        if key in self.section:
            return self.section[key]
        if default is REQUIRED:
            raise self.error(key, "missing value")
        return default

    def number(self, key: str, default: Any = REQUIRED, **bounds: Any) -> Any:
        """:func:`number` of the value (None when optional and absent or null)."""
        value = self.raw(key, default)
        if value is None and default is None:
            return None
        return number(value, self.source, self.field(key), **bounds)

    def positive(self, key: str, default: Any = REQUIRED, hi: float = math.inf) -> Any:
        return self.number(key, default, lo=0.0, lo_open=True, hi=hi)

    def flag(self, key: str, default: Any = REQUIRED) -> bool:
        return flag(self.raw(key, default), self.source, self.field(key))

    def choice(self, key: str, choices: Sequence[Any], default: Any = REQUIRED) -> Any:
        return choice(self.raw(key, default), choices, self.source, self.field(key))

    def text(self, key: str, default: Any = REQUIRED) -> Any:
        """A non-empty string (None when optional and absent or null)."""
        value = self.raw(key, default)
        if value is None and default is None:
            return None
        if not isinstance(value, str) or not value:
            raise self.error(key, f"must be a non-empty string, got {value!r}")
        return value

    def sub(self, key: str, allowed: Sequence[str] | None = None) -> Fields:
        """The reader of the sub-mapping ``key`` (empty when absent or null); with
        ``allowed``, unknown keys are refused."""
        sub = Fields(self.section.get(key), self.source, self.field(key))
        if allowed is not None:
            sub.only(allowed)
        return sub

    def only(self, allowed: Sequence[str]) -> None:
        """Refuse keys not in ``allowed``."""
        known_keys(self.section, allowed, self.source, f"{self.prefix}." if self.prefix else "")

    def __contains__(self, key: str) -> bool:
        return key in self.section
