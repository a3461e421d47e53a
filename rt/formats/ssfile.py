"""The versioned state-space file formats: ``hilrt.plant/1`` and ``hilrt.controller/1``.

Both are YAML mappings with matrices as lists of lists (row-major) and named,
unit-carrying signals. See docs/file-formats.md for the full description.

Controller (discrete, sample time ``sample_time_s``), no hidden sign::

    x[k+1] = A x[k] + B y[k]
    u[k]   = C x[k] + D y[k]

with y the six leg accelerations in m/s^2 and u the six leg forces in N.

Plant (continuous)::

    dx/dt = A x + B w        y = C x + D w

with the inputs and outputs listed in the file.

Loading validates everything and raises :class:`~hilrt.rt.errors.InputError`
naming the file and the field. :func:`to_statespace` gives a python-control
``StateSpace`` in one call.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from hilrt.rt.errors import InputError
from hilrt.rt.formats.channels import (
    CONTROLLER_INPUTS,
    CONTROLLER_OUTPUTS,
    PLANT_INPUTS,
    PLANT_OUTPUTS,
    Signal,
)
from hilrt.rt.formats.yamlio import atomic_write_text, load_yaml_mapping
from hilrt.rt.validate import MAX_ACCELERATION_MPS2, known_keys, positive

PLANT_FORMAT = "hilrt.plant/1"
CONTROLLER_FORMAT = "hilrt.controller/1"

MAX_CURRENT_LIMIT_A = 5.0
"""Largest per-leg current limit a controller file may ask for (amplifier rating)."""
DEFAULT_CURRENT_LIMIT_A = 0.42
"""The rig's per-leg amplifier saturation (the paper's 0.42 A): the default wherever no
controller file states one (a controller-off run, a log that does not record it)."""


@dataclass
class StateSpaceFile:
    """Matrices, signals and free-form metadata common to both formats."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    inputs: tuple[Signal, ...]
    outputs: tuple[Signal, ...]
    name: str = ""
    description: str = ""
    provenance: dict[str, Any] = field(default_factory=dict)
    source: str | None = None
    """Path the file was loaded from (for messages)."""

    @property
    def n_states(self) -> int:
        return self.A.shape[0]


@dataclass
class PlantFile(StateSpaceFile):
    """A continuous-time plant (``hilrt.plant/1``)."""


SATURATION_KEYS = ("current_limit_a", "force_constant_n_per_a")


@dataclass
class Saturation:
    """Amplifier limits: per-leg current limit in A and VCM force constant in N/A."""

    current_limit_a: float = DEFAULT_CURRENT_LIMIT_A
    force_constant_n_per_a: float = 1.0


@dataclass
class ControllerFile(StateSpaceFile):
    """A discrete-time controller (``hilrt.controller/1``)."""

    sample_time_s: float = 0.0
    saturation: Saturation = field(default_factory=Saturation)


def zero_controller(sample_time_s: float) -> ControllerFile:
    """The controller that is off: no state, u = 0 (the sampled loop with the controller off)."""
    n_in, n_out = len(CONTROLLER_INPUTS), len(CONTROLLER_OUTPUTS)
    return ControllerFile(
        np.zeros((0, 0)),
        np.zeros((0, n_in)),
        np.zeros((n_out, 0)),
        np.zeros((n_out, n_in)),
        CONTROLLER_INPUTS,
        CONTROLLER_OUTPUTS,
        name="off",
        sample_time_s=float(sample_time_s),
    )


# ---------------------------------------------------------------- validation


def _matrix(data: Mapping[str, Any], key: str, source: str | None) -> np.ndarray:
    if key not in data:
        raise InputError(source, key, "missing matrix")
    value = data[key]
    if value is None or value == []:
        return np.zeros((0, 0))
    if not isinstance(value, list) or not all(isinstance(r, list) for r in value):
        raise InputError(source, key, "must be a list of lists (rows)")
    widths = {len(r) for r in value}
    if len(widths) != 1:
        raise InputError(source, key, f"rows have different lengths {sorted(widths)}")
    try:
        m = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(source, key, "entries must be numbers") from None
    if not np.all(np.isfinite(m)):
        r, c = np.argwhere(~np.isfinite(m))[0]
        raise InputError(source, f"{key}[{r}][{c}]", f"non-finite value {m[r, c]}")
    return m


def _signals(data: Mapping[str, Any], key: str, source: str | None) -> tuple[Signal, ...]:
    value = data.get(key)
    if not isinstance(value, list) or not value:
        raise InputError(source, key, "must be a non-empty list of {name, unit}")
    out = []
    for i, entry in enumerate(value):
        if (
            not isinstance(entry, Mapping)
            or not isinstance(entry.get("name"), str)
            or not (isinstance(entry.get("unit"), str))
        ):
            raise InputError(source, f"{key}[{i}]", "needs a string 'name' and 'unit'")
        out.append(Signal(entry["name"], entry["unit"]))
    return tuple(out)


def _check_format(data: Mapping[str, Any], expected: str, source: str | None) -> None:
    fmt = data.get("format")
    if fmt != expected:
        raise InputError(source, "format", f"expected '{expected}', got {fmt!r}")


def _check_shapes(A, B, C, D, n_in: int, n_out: int, source: str | None) -> None:
    n = A.shape[0] if A.size else 0
    if A.size and A.shape[0] != A.shape[1]:
        raise InputError(source, "A", f"must be square, is {A.shape[0]}x{A.shape[1]}")
    for key, m, shape in (
        ("B", B, (n, n_in)),
        ("C", C, (n_out, n)),
        ("D", D, (n_out, n_in)),
    ):
        if m.size == 0 and 0 in shape:
            continue
        if m.shape != shape:
            raise InputError(
                source,
                key,
                f"is {m.shape[0]}x{m.shape[1]}, expected {shape[0]}x{shape[1]} "
                f"({n} states, {n_in} inputs, {n_out} outputs)",
            )


def _check_signals(
    got: tuple[Signal, ...], expected: tuple[Signal, ...], key: str, source: str | None
) -> None:
    if got != expected:
        for i, (g, e) in enumerate(zip(got, expected, strict=False)):
            if g != e:
                raise InputError(
                    source, f"{key}[{i}]", f"expected {e.name} [{e.unit}], got {g.name} [{g.unit}]"
                )
        raise InputError(source, key, f"expected {len(expected)} entries, got {len(got)}")


def _provenance(data: Mapping[str, Any], source: str | None) -> dict[str, Any]:
    value = data.get("provenance")
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise InputError(source, "provenance", f"must be a mapping, got {value!r}")
    return dict(value)


def _matrices(data, source, n_in, n_out):
    A, B, C, D = (_matrix(data, k, source) for k in "ABCD")
    if A.size == 0:
        A = np.zeros((0, 0))
        B = np.zeros((0, n_in))
        C = np.zeros((n_out, 0))
    _check_shapes(A, B, C, D, n_in, n_out, source)
    return A, B, C, D


def parse_plant(data: Mapping[str, Any], source: str | None = None) -> PlantFile:
    """Validate a ``hilrt.plant/1`` mapping."""
    _check_format(data, PLANT_FORMAT, source)
    inputs = _signals(data, "inputs", source)
    outputs = _signals(data, "outputs", source)
    _check_signals(inputs, PLANT_INPUTS, "inputs", source)
    _check_signals(outputs, PLANT_OUTPUTS, "outputs", source)
    A, B, C, D = _matrices(data, source, len(inputs), len(outputs))
    if A.size:
        worst = float(np.max(np.linalg.eigvals(A).real))
        if worst >= 0.0:
            raise InputError(source, "A", f"plant is not stable (max Re(eig) = {worst:.3g} 1/s)")
    return PlantFile(
        A,
        B,
        C,
        D,
        inputs,
        outputs,
        name=str(data.get("name", "")),
        description=str(data.get("description", "")),
        provenance=_provenance(data, source),
        source=source,
    )


INPUT_BOUND_MPS2 = MAX_ACCELERATION_MPS2
"""The largest leg acceleration a controller must handle without overflowing a float."""
OVERFLOW_MARGIN = 1e300
"""A state or output magnitude (SI) above which the next product may overflow float64."""
_GAIN_HORIZON = 4096
"""Ticks of the impulse response summed for the peak-gain bound."""
_NEGLIGIBLE = 1e-17
"""A tick's term this small relative to the sum so far ends the sum early (below float64's
resolution of 2.2e-16)."""


MAX_ENTRY = 1e100
"""The largest magnitude of a controller matrix entry: products of two such entries and
an input stay far from float64's overflow, and the design checks stay computable."""


def _check_entries(A, B, C, D, source: str | None) -> None:
    """Refuse an entry beyond :data:`MAX_ENTRY`, naming it."""
    for key, m in zip("ABCD", (A, B, C, D), strict=True):
        big = np.argwhere(np.abs(m) > MAX_ENTRY)
        if big.size:
            r, c = big[0]
            raise InputError(
                source,
                f"{key}[{r}][{c}]",
                f"must be at most {MAX_ENTRY:g} in magnitude, got {m[r, c]:g}",
            )


def _check_no_overflow(A, B, C, D, source: str | None) -> None:
    """Refuse gains that overflow a float for inputs bounded by INPUT_BOUND_MPS2.

    Bounds the peak (l1) gain of the state and of the output, sum_k |A^k B| and
    |D| + sum_k |C A^k B| (row sums, first :data:`_GAIN_HORIZON` ticks): with every
    |y| <= INPUT_BOUND_MPS2 no state or output may exceed OVERFLOW_MARGIN. A truncated sum
    is a lower bound for a slowly decaying A; the loop's non-finite output check catches
    the rest at run time (docs/run-config.md).
    """
    with np.errstate(all="ignore"):
        y = INPUT_BOUND_MPS2
        state_gain = np.zeros(A.shape[0])
        out_gain = np.abs(D).sum(axis=1)
        P = B.astype(float)
        for _ in range(_GAIN_HORIZON if A.size else 0):
            step_x, step_u = np.abs(P).sum(axis=1), np.abs(C @ P).sum(axis=1)
            state_gain = state_gain + step_x
            out_gain = out_gain + step_u
            if not (np.all(np.isfinite(state_gain)) and np.all(np.isfinite(out_gain))):
                break
            # the terms left no longer change a float sum: stop (a decaying A gets there
            # long before the horizon)
            if step_x.sum() <= _NEGLIGIBLE * state_gain.sum() and (
                step_u.sum() <= _NEGLIGIBLE * out_gain.sum()
            ):
                break
            P = A @ P
        for key, what, g in (("B", "x", state_gain), ("C", "u", out_gain)):
            worst = float(np.max(g, initial=0.0)) * y if np.all(np.isfinite(g)) else math.inf
            if not worst < OVERFLOW_MARGIN:
                raise InputError(
                    source,
                    key,
                    f"gains overflow a float: |{what}| can reach {worst:.3g} for inputs "
                    f"bounded by {INPUT_BOUND_MPS2:g} m/s^2",
                )


TICK_MACS_PER_S = 1e9
"""The declared speed of the loop's controller step, multiply-adds per second: one
``(n + outputs) x (n + inputs)`` matrix-vector product per tick (numpy's dgemv). A
conservative figure: an order-1200 step measured about 2.3e9/s on the lab's 2-core PC."""
TICK_SHARE = 0.5
"""The share of the period the controller step may take; the rest is the driver's I/O,
the supervisor and the log."""


@dataclass(frozen=True)
class TickCost:
    """The estimated per-tick work of a controller at its sample time."""

    n_states: int
    n_inputs: int
    n_outputs: int
    period_s: float

    @property
    def multiply_adds(self) -> int:
        """Multiply-adds of one tick's product."""
        return (self.n_states + self.n_outputs) * (self.n_states + self.n_inputs)

    @property
    def estimate_s(self) -> float:
        """Estimated time of one tick's product at :data:`TICK_MACS_PER_S`, s."""
        return self.multiply_adds / TICK_MACS_PER_S

    @property
    def budget_s(self) -> float:
        """:data:`TICK_SHARE` of the period, s."""
        return TICK_SHARE * self.period_s

    @property
    def fits(self) -> bool:
        return self.estimate_s <= self.budget_s

    def describe(self) -> str:
        """One line: order, work, estimate against the budget."""
        return (
            f"order {self.n_states}: {self.multiply_adds:.3g} multiply-adds per tick, about "
            f"{self.estimate_s * 1e6:.3g} us at {TICK_MACS_PER_S:.3g}/s against "
            f"{TICK_SHARE:.0%} of the {self.period_s * 1e6:.4g} us period "
            f"({self.budget_s * 1e6:.4g} us)"
        )


def tick_cost(n_states: int, sample_time_s: float) -> TickCost:
    """The :class:`TickCost` of a controller of ``n_states`` states with the six leg
    accelerations in and the six leg forces out, at ``sample_time_s``."""
    return TickCost(n_states, len(CONTROLLER_INPUTS), len(CONTROLLER_OUTPUTS), sample_time_s)


def parse_controller(data: Mapping[str, Any], source: str | None = None) -> ControllerFile:
    """Validate a ``hilrt.controller/1`` mapping (dimensions, finiteness, |eig(A)| < 1)."""
    _check_format(data, CONTROLLER_FORMAT, source)
    ts = positive(data.get("sample_time_s"), source, "sample_time_s", hi=1.0)
    inputs = _signals(data, "inputs", source)
    outputs = _signals(data, "outputs", source)
    _check_signals(inputs, CONTROLLER_INPUTS, "inputs", source)
    _check_signals(outputs, CONTROLLER_OUTPUTS, "outputs", source)
    A, B, C, D = _matrices(data, source, len(inputs), len(outputs))
    cost = tick_cost(A.shape[0], ts)
    if not cost.fits:  # before the checks whose work grows as n^3
        raise InputError(
            source, "A", f"too large for the loop: {cost.describe()}; reduce the order or the rate"
        )
    if A.size:
        rho = float(np.max(np.abs(np.linalg.eigvals(A))))
        if rho >= 1.0:
            raise InputError(source, "A", f"controller is not stable (max |eig(A)| = {rho:.9g})")
    _check_no_overflow(A, B, C, D, source)
    _check_entries(A, B, C, D, source)
    sat = data.get("saturation")
    if not isinstance(sat, Mapping):
        raise InputError(
            source, "saturation", "missing mapping {current_limit_a, force_constant_n_per_a}"
        )
    known_keys(sat, SATURATION_KEYS, source, "saturation.")
    saturation = Saturation(
        current_limit_a=positive(
            sat.get("current_limit_a"), source, "saturation.current_limit_a", MAX_CURRENT_LIMIT_A
        ),
        force_constant_n_per_a=positive(
            sat.get("force_constant_n_per_a"), source, "saturation.force_constant_n_per_a"
        ),
    )
    return ControllerFile(
        A,
        B,
        C,
        D,
        inputs,
        outputs,
        name=str(data.get("name", "")),
        description=str(data.get("description", "")),
        provenance=_provenance(data, source),
        source=source,
        sample_time_s=ts,
        saturation=saturation,
    )


def load_plant(path: str | Path) -> PlantFile:
    """Load and validate a plant file."""
    return parse_plant(load_yaml_mapping(path), str(path))


def load_controller(path: str | Path) -> ControllerFile:
    """Load and validate a controller file."""
    return parse_controller(load_yaml_mapping(path), str(path))


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes (used in provenance)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


# ---------------------------------------------------------------- writing

_CONTROLLER_HEADER = """\
# hilrt.controller/1 - discrete state-space controller, run by hilrt's real-time loop.
# Every tick (sample time sample_time_s), with y the leg accelerations in m/s^2 and
# u the leg force commands in N, exactly (no hidden sign):
#     x[k+1] = A x[k] + B y[k]
#     u[k]   = C x[k] + D y[k]
# The amplifier current is i = u / force_constant_n_per_a, clipped per leg to
# +-current_limit_a. Generated by `hilrt synth`; see docs/file-formats.md.
"""

_PLANT_HEADER = """\
# hilrt.plant/1 - continuous linear plant, replayed by the simulated DAQ driver.
#     dx/dt = A x + B w        y = C x + D w
# with w and y the inputs and outputs listed below (SI units).
# Generated by `hilrt synth`; see docs/file-formats.md.
"""


def _rows(m: np.ndarray) -> list[list[float]]:
    return [[float(v) for v in row] for row in np.atleast_2d(m)]


def _plain(value: Any) -> Any:
    """Convert numpy scalars/arrays inside metadata into plain YAML types."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def _common(f: StateSpaceFile) -> dict[str, Any]:
    return {
        "inputs": [{"name": s.name, "unit": s.unit} for s in f.inputs],
        "outputs": [{"name": s.name, "unit": s.unit} for s in f.outputs],
        "A": _rows(f.A),
        "B": _rows(f.B),
        "C": _rows(f.C),
        "D": _rows(f.D),
        "provenance": _plain(f.provenance),
    }


def dump_controller(c: ControllerFile) -> str:
    """YAML text of a controller file (floats written with round-trip precision)."""
    data = {
        "format": CONTROLLER_FORMAT,
        "name": c.name,
        "description": c.description,
        "equations": ["x[k+1] = A x[k] + B y[k]", "u[k] = C x[k] + D y[k]"],
        "sample_time_s": float(c.sample_time_s),
        "saturation": {
            "current_limit_a": float(c.saturation.current_limit_a),
            "force_constant_n_per_a": float(c.saturation.force_constant_n_per_a),
        },
        **_common(c),
    }
    return _CONTROLLER_HEADER + yaml.safe_dump(
        data, sort_keys=False, default_flow_style=None, width=1 << 16
    )


def dump_plant(p: PlantFile) -> str:
    """YAML text of a plant file."""
    data = {
        "format": PLANT_FORMAT,
        "name": p.name,
        "description": p.description,
        "equations": ["dx/dt = A x + B w", "y = C x + D w"],
        **_common(p),
    }
    return _PLANT_HEADER + yaml.safe_dump(
        data, sort_keys=False, default_flow_style=None, width=1 << 16
    )


def save_controller(c: ControllerFile, path: str | Path) -> None:
    """Validate, then write atomically."""
    text = dump_controller(c)
    parse_controller(yaml.safe_load(text), str(path))
    atomic_write_text(path, text)


def save_plant(p: PlantFile, path: str | Path) -> None:
    """Validate, then write atomically."""
    text = dump_plant(p)
    parse_plant(yaml.safe_load(text), str(path))
    atomic_write_text(path, text)


# ---------------------------------------------------------------- python-control


def to_statespace(f: StateSpaceFile | str | Path):
    """The file as a python-control ``StateSpace`` (discrete for controllers), named signals.

    ``f`` may be a path: ``to_statespace("config/controllers/hinf_5khz.yaml")``.
    """
    import control

    if isinstance(f, str | Path):
        data = load_yaml_mapping(f)
        f = (
            parse_controller(data, str(f))
            if data.get("format") == CONTROLLER_FORMAT
            else (parse_plant(data, str(f)))
        )
    dt = f.sample_time_s if isinstance(f, ControllerFile) else 0
    return control.ss(
        f.A,
        f.B,
        f.C,
        f.D,
        dt,
        inputs=[s.name for s in f.inputs],
        outputs=[s.name for s in f.outputs],
        name=f.name or None,
    )
