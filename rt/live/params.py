"""The online parameters: their table, and the check every set goes through.

A parameter is ``loop`` (applied by the loop between ticks through the command
mailbox; its index in :data:`LOOP_TARGETS` is the mailbox ``target``), ``server``
(applied in the live server process: decimation rate, trigger settings) or
read-only (published, never set). :meth:`Registry.check` refuses, with a reason,
a value of the wrong type, a non-finite number, one out of bounds, a step larger
than ``max_step``, an unknown choice, and a set of the same parameter sooner than
``min_interval_s`` after the last accepted one ("too fast"). It changes nothing;
the caller applies the returned value and calls :meth:`Registry.accepted`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from hilrt.rt.errors import InputError
from hilrt.rt.live import decimate, scope
from hilrt.rt.validate import choice, finite_number, flag

KINDS = ("float", "int", "bool", "enum", "str")


class RefusedError(Exception):
    """A set or call that is not applied; ``str()`` is the reason (one line)."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: type, bounds and rate limits (SI units, see ``unit``)."""

    name: str
    kind: str
    where: str
    """'loop', 'server' or 'readonly'"""
    default: Any = None
    minimum: float | None = None
    maximum: float | None = None
    choices: tuple[str, ...] = ()
    max_step: float | None = None
    """largest total change within any STEP_WINDOW_S, however many sets (None: any)"""
    min_interval_s: float = 0.05
    """sets of this parameter closer than this are refused as too fast"""
    unit: str = ""
    doc: str = ""


EXCITATION_KINDS = ("sine", "noise")
STEP_WINDOW_S = 1.0
"""The window of ``ParamSpec.max_step``: changes are limited per second, not per set."""


def _bound(v: float, unit: str) -> str:
    """A bound as text, with its unit unless dimensionless."""
    return f"{v:g} {unit}" if unit and unit != "1" else f"{v:g}"


LOOP_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        "output_scale",
        "float",
        "loop",
        1.0,
        0.0,
        1.0,
        unit="1",
        doc="factor on the controller's output; the loop ramps to it at 1 /s",
    ),
    ParamSpec("excitation.on", "bool", "loop", False, doc="shaker excitation on (sim driver)"),
    ParamSpec(
        "excitation.kind",
        "enum",
        "loop",
        "sine",
        choices=EXCITATION_KINDS,
        doc="sine or band-limited noise (sim driver)",
    ),
    ParamSpec(
        "excitation.amplitude_mps2",
        "float",
        "loop",
        0.0,
        0.0,
        2.0,
        max_step=0.5,
        unit="m/s^2",
        doc="shaker acceleration amplitude (sim driver)",
    ),
    ParamSpec(
        "excitation.frequency_hz",
        "float",
        "loop",
        10.0,
        0.5,
        200.0,
        unit="Hz",
        doc="sine frequency (sim driver)",
    ),
)
LOOP_TARGETS: tuple[str, ...] = tuple(p.name for p in LOOP_PARAMS)
"""Mailbox target index -> loop parameter name (both processes use this table)."""

_T = scope.TriggerSettings()
SERVER_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        "live.rate_hz",
        "int",
        "server",
        decimate.RATE_DEFAULT_HZ,
        decimate.RATE_MIN_HZ,
        decimate.RATE_MAX_HZ,
        unit="Hz",
        doc="decimated tick channel rate",
    ),
    ParamSpec("scope.source", "enum", "server", _T.source, choices=scope.SOURCES),
    ParamSpec("scope.field", "str", "server", _T.field, doc="scalar tick field, name[i]"),
    ParamSpec("scope.level", "float", "server", _T.level, -1e12, 1e12),
    ParamSpec("scope.edge", "enum", "server", _T.edge, choices=scope.EDGES),
    ParamSpec("scope.event", "enum", "server", _T.event, choices=scope.EVENTS),
    ParamSpec("scope.pre_fraction", "float", "server", _T.pre_fraction, 0.0, 1.0),
    ParamSpec(
        "scope.length_s", "float", "server", _T.length_s, 0.001, scope.MAX_LENGTH_S, unit="s"
    ),
    ParamSpec("scope.mode", "enum", "server", _T.mode, choices=scope.MODES),
    ParamSpec("scope.auto_timeout_s", "float", "server", _T.auto_timeout_s, 0.01, 60.0, unit="s"),
)
READONLY_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("state", "str", "readonly", "unknown", doc="supervisor state (DISARMED .. FAULT)"),
    ParamSpec("controller.name", "str", "readonly", ""),
    ParamSpec("controller.margins", "str", "readonly", ""),
    ParamSpec("driver", "str", "readonly", ""),
    ParamSpec("counters.overruns", "int", "readonly", 0),
    ParamSpec("counters.ticks", "int", "readonly", 0),
    ParamSpec(
        "counters.tap_lost", "int", "readonly", 0, doc="tick records the live view never saw"
    ),
    ParamSpec(
        "counters.messages_dropped",
        "int",
        "readonly",
        0,
        doc="live messages dropped from clients' full queues (all clients, exact)",
    ),
    ParamSpec("scope.state", "str", "readonly", "idle"),
    ParamSpec("scope.captures", "int", "readonly", 0),
)


class Registry:
    """The parameter table and the current values (in the live server process)."""

    def __init__(self, specs: tuple[ParamSpec, ...] | None = None) -> None:
        specs = specs or (LOOP_PARAMS + SERVER_PARAMS + READONLY_PARAMS)
        self.specs = {p.name: p for p in specs}
        self.values: dict[str, Any] = {p.name: p.default for p in specs}
        self._last_set: dict[str, float] = {}
        self._changes: dict[str, list[tuple[float, float]]] = {}
        """per parameter with max_step: (time s, |change|) of the last STEP_WINDOW_S"""

    def check(self, name: str, value: Any, now_s: float) -> Any:
        """The value to apply (float, int, bool or str); RefusedError with the reason."""
        spec = self.specs.get(name)
        if spec is None:
            raise RefusedError(f"{name}: unknown parameter")
        if spec.where == "readonly":
            raise RefusedError(f"{name}: read-only")
        v = typed(spec, value)
        if spec.kind in ("float", "int"):
            if spec.minimum is not None and v < spec.minimum:
                raise RefusedError(
                    f"{name}: {v!r} below the minimum {_bound(spec.minimum, spec.unit)}"
                )
            if spec.maximum is not None and v > spec.maximum:
                raise RefusedError(
                    f"{name}: {v!r} above the maximum {_bound(spec.maximum, spec.unit)}"
                )
            cur = self.values.get(name)
            if spec.max_step is not None and cur is not None:
                recent = sum(d for t, d in self._changes.get(name, []) if now_s - t < STEP_WINDOW_S)
                if recent + abs(v - cur) > spec.max_step + 1e-12:
                    raise RefusedError(
                        f"{name}: change {abs(v - cur):g} from {cur:g} would exceed "
                        f"{_bound(spec.max_step, spec.unit)} within {STEP_WINDOW_S:g} s "
                        f"({recent:g} already)"
                    )
        last = self._last_set.get(name)
        if last is not None and now_s - last < spec.min_interval_s:
            raise RefusedError(f"{name}: too fast (sets at least {spec.min_interval_s:g} s apart)")
        if spec.name == "scope.field":
            try:
                scope.parse_field(v)
            except ValueError as exc:
                raise RefusedError(f"{name}: {exc}") from None
        return v

    def accepted(self, name: str, value: Any, now_s: float) -> None:
        """Record an applied value (after the loop's ack for loop parameters)."""
        spec = self.specs[name]
        if spec.max_step is not None and self.values.get(name) is not None:
            window = [c for c in self._changes.get(name, []) if now_s - c[0] < STEP_WINDOW_S]
            window.append((now_s, abs(value - self.values[name])))
            self._changes[name] = window
        self.values[name] = value
        self._last_set[name] = now_s


def typed(spec: ParamSpec, value: Any) -> Any:
    """``value`` as the spec's type (float, int, bool, str); RefusedError otherwise."""
    name = spec.name
    if spec.kind == "float":
        try:
            return finite_number(value, None, name)
        except InputError as exc:
            raise RefusedError(str(exc)) from None
    if spec.kind == "int":
        ok = isinstance(value, int) and not isinstance(value, bool)
        if isinstance(value, float) and math.isfinite(value) and value == int(value):
            return int(value)
        if not ok:
            raise RefusedError(f"{name}: must be an integer, got {value!r}")
        return int(value)
    try:
        if spec.kind == "bool":
            return flag(value, None, name)
        if spec.kind == "enum":
            if not isinstance(value, str):  # unhashable values cannot be looked up
                raise InputError(None, name, f"must be one of {', '.join(spec.choices)}")
            return choice(value, spec.choices, None, name)
    except InputError as exc:
        raise RefusedError(str(exc)) from None
    if not isinstance(value, str):
        raise RefusedError(f"{name}: must be a string, got {value!r}")
    return value


def loop_value(spec: ParamSpec, value: Any) -> float:
    """A loop parameter's value as the mailbox float (bool 0/1, enum choice index)."""
    if spec.kind == "enum":
        return float(spec.choices.index(value))
    return float(value)


def from_loop_value(spec: ParamSpec, x: float) -> Any:
    """Inverse of :func:`loop_value` (the value the loop acknowledged)."""
    if spec.kind == "enum":
        return spec.choices[int(x)]
    if spec.kind == "bool":
        return bool(x)
    if spec.kind == "int":
        return int(x)
    return x
