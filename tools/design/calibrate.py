"""`hilrt calibrate`: fit the platform file's assumed values to the paper's Tables 2-4.

Fitted (the ASSUMPTIONs of config/platform.yaml that the paper does not give):
payload.com_offset_m (x, y, z), geometry.base_joint_radius_m,
geometry.top_joint_half_angle_deg and legs.damping_n_s_per_m {undamped, passive}.

Residuals, for the undamped and the passive configuration and each payload axis x, y, z:
the model's peak magnification (dB) minus the table's, and its resonance frequency (Hz)
minus the table's, where the peak is that of payload acceleration / base z acceleration
over the 5-100 Hz band (as tools/synthesis.vertical_figures reports it). The fit is
scipy.optimize.least_squares (trust region reflective) within bounds, starting from the
file's current values; damping is fitted in log space. ``--write`` replaces just those
values in the YAML text (comments and layout kept), atomically.
"""

from __future__ import annotations

import copy
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hilrt.rt.errors import InputError
from hilrt.rt.formats.channels import AXES
from hilrt.rt.formats.yamlio import atomic_write_text, load_yaml_mapping
from hilrt.tools.design.platform import DAMPING_CONFIGS, parse_platform
from hilrt.tools.design.stewart import plant_matrices

BAND_HZ = (5.0, 100.0)
EXCITATION_MPS2 = 0.5
INFEASIBLE_RESIDUAL = 1e3
"""Residual given to every entry when a trial geometry can't be built (legs can't reach)."""


@dataclass(frozen=True)
class Parameter:
    """One fitted value: its dotted path in the YAML file, bounds, and how it is written."""

    path: tuple[str | int, ...]
    lower: float
    upper: float
    log: bool = False
    decimals: int = 4

    @property
    def name(self) -> str:
        return ".".join(str(p) if isinstance(p, str) else f"[{p}]" for p in self.path).replace(
            ".[", "["
        )


PARAMETERS = (
    Parameter(("payload", "com_offset_m", 0), -0.03, 0.03),
    Parameter(("payload", "com_offset_m", 1), -0.03, 0.03),
    Parameter(("payload", "com_offset_m", 2), 0.0, 0.08),
    Parameter(("geometry", "base_joint_radius_m"), 0.15, 0.35),
    Parameter(("geometry", "top_joint_half_angle_deg"), 1.0, 45.0, decimals=2),
    Parameter(("legs", "damping_n_s_per_m", "undamped"), 0.01, 1e4, log=True, decimals=1),
    Parameter(("legs", "damping_n_s_per_m", "passive"), 0.01, 1e4, log=True, decimals=1),
)


def paper_tables() -> dict[str, tuple[tuple[float, float, float], ...]]:
    """Tables 2-4 (resonance Hz, amplitude m/s^2, magnification dB per axis x, y, z)."""
    from hilrt.tools.design.pipeline import PAPER_TABLES

    return {k: PAPER_TABLES[k] for k in DAMPING_CONFIGS}


def _get(data: Mapping[str, Any], path: Sequence[str | int]) -> Any:
    node: Any = data
    for key in path:
        node = node[key]
    return node


def _set(data: dict[str, Any], path: Sequence[str | int], value: float) -> None:
    node: Any = data
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value


def current_values(data: Mapping[str, Any], source: str | None) -> np.ndarray:
    """The fitted parameters' values in the file (validated first)."""
    parse_platform(data, source)
    return np.array([float(_get(data, p.path)) for p in PARAMETERS])


def with_values(data: Mapping[str, Any], values: Sequence[float]) -> dict[str, Any]:
    """A deep copy of the platform mapping with the fitted parameters set to ``values``."""
    out = copy.deepcopy(dict(data))
    for p, v in zip(PARAMETERS, values, strict=True):
        _set(out, p.path, float(v))
    return out


@dataclass(frozen=True)
class AxisMatch:
    """Model vs paper for one configuration and payload axis."""

    config: str
    axis: str
    model_hz: float
    model_gain: float
    paper_hz: float
    paper_amplitude_mps2: float
    paper_db: float

    @property
    def model_db(self) -> float:
        return 20.0 * math.log10(self.model_gain)

    @property
    def model_amplitude_mps2(self) -> float:
        return self.model_gain * EXCITATION_MPS2


def match(data: Mapping[str, Any], source: str | None = None) -> list[AxisMatch]:
    """The model's vertical-excitation peaks per configuration and axis, next to the paper's."""
    from hilrt.tools.design.freqresp import peak
    from hilrt.tools.design.synthesis import BASE_Z, PAYLOAD

    platform = parse_platform(data, source)
    tables = paper_tables()
    rows = []
    for config in DAMPING_CONFIGS:
        A, B, C, D = plant_matrices(platform, platform.damping_n_s_per_m[config])
        for i, axis in enumerate(AXES):
            pk = peak(A, B, C, D, PAYLOAD.start + i, BASE_Z, *BAND_HZ)
            f, amp, db = tables[config][i]
            rows.append(AxisMatch(config, axis, pk.frequency_hz, pk.gain, f, amp, db))
    return rows


def residuals_of(rows: Sequence[AxisMatch]) -> np.ndarray:
    """[dB error, Hz error] per configuration and axis (12 entries)."""
    return np.array([v for r in rows for v in (r.model_db - r.paper_db, r.model_hz - r.paper_hz)])


def cost_of(data: Mapping[str, Any], source: str | None = None) -> float:
    """least_squares' cost 0.5 * sum(residual^2) of a platform mapping."""
    r = residuals_of(match(data, source))
    return float(0.5 * r @ r)


def _to_x(values: np.ndarray) -> np.ndarray:
    return np.array([math.log(v) if p.log else v for p, v in zip(PARAMETERS, values, strict=True)])


def _from_x(x: np.ndarray) -> np.ndarray:
    return np.array([math.exp(v) if p.log else v for p, v in zip(PARAMETERS, x, strict=True)])


def _bounds() -> tuple[np.ndarray, np.ndarray]:
    lo = np.array([math.log(p.lower) if p.log else p.lower for p in PARAMETERS])
    hi = np.array([math.log(p.upper) if p.log else p.upper for p in PARAMETERS])
    return lo, hi


def rounded(values: Sequence[float]) -> np.ndarray:
    """Values rounded as they are written into the file."""
    return np.array([round(float(v), p.decimals) for p, v in zip(PARAMETERS, values, strict=True)])


@dataclass
class Fit:
    """Result of :func:`calibrate`: start and fitted values (rounded as written) and costs."""

    start: np.ndarray
    values: np.ndarray
    start_cost: float
    cost: float
    nfev: int
    status: str
    rows: list[AxisMatch]


def calibrate(
    data: Mapping[str, Any],
    source: str | None = None,
    start: Sequence[float] | None = None,
    max_nfev: int | None = None,
) -> Fit:
    """Fit :data:`PARAMETERS` to Tables 2-4 from ``start`` (default: the file's values)."""
    import scipy.optimize

    x0_values = current_values(data, source) if start is None else np.asarray(start, float)
    lo, hi = _bounds()
    for p, v in zip(PARAMETERS, x0_values, strict=True):
        if not p.lower <= v <= p.upper:
            raise InputError(
                source,
                p.name,
                f"{v:g} is outside the calibration bounds [{p.lower:g}, {p.upper:g}]",
            )

    def fun(x: np.ndarray) -> np.ndarray:
        try:
            return residuals_of(match(with_values(data, _from_x(x)), source))
        except InputError:  # a trial geometry the legs can't reach
            return np.full(2 * len(DAMPING_CONFIGS) * len(AXES), INFEASIBLE_RESIDUAL)

    x0 = _to_x(x0_values)
    start_cost = float(0.5 * np.sum(fun(x0) ** 2))
    res = scipy.optimize.least_squares(
        fun, x0, bounds=(lo, hi), x_scale="jac", max_nfev=max_nfev, method="trf"
    )
    fitted = rounded(_from_x(res.x))
    final = with_values(data, fitted)
    try:
        rows = match(final, source)
    except InputError:  # rounding pushed the geometry out of reach: keep the start
        fitted, final = rounded(x0_values), with_values(data, rounded(x0_values))
        rows = match(final, source)
    cost = float(0.5 * np.sum(residuals_of(rows) ** 2))
    if cost > start_cost:  # never hand back something worse than the start
        fitted = np.asarray(x0_values, dtype=float)
        rows = match(with_values(data, fitted), source)
        cost = start_cost
    return Fit(x0_values, fitted, start_cost, cost, int(res.nfev), str(res.message), rows)


# ---------------------------------------------------------------- textual YAML update

_KEY_LINE = re.compile(r"^(?P<indent>\s*)(?P<key>[A-Za-z_][\w]*):(?P<rest>.*)$")
_VALUE_COMMENT = re.compile(r"^(?P<space>\s*)(?P<value>[^#]*?)(?P<gap>\s*)(?P<comment>#.*)?$")


def _format(p: Parameter, v: float) -> str:
    return f"{v:.{p.decimals}f}"


def update_text(text: str, values: Sequence[float], source: str | None = None) -> str:
    """The platform file's text with the fitted parameters replaced in place.

    Only the value tokens change: keys, comments and every other line stay as they are.
    Block-style keys are located by indentation; flow lists (``[x, y, z]``) are edited
    element-wise.
    """
    targets: dict[tuple[str, ...], dict[int | None, str]] = {}
    for p, v in zip(PARAMETERS, values, strict=True):
        keys = tuple(k for k in p.path if isinstance(k, str))
        index = p.path[-1] if isinstance(p.path[-1], int) else None
        targets.setdefault(keys, {})[index] = _format(p, float(v))
    return replace_values(text, targets, source)


def replace_values(
    text: str,
    targets: dict[tuple[str, ...], dict[int | None, str]],
    source: str | None = None,
    comments: dict[tuple[str, ...], str] | None = None,
) -> str:
    """``text`` with the values at the block-style key paths of ``targets`` replaced
    (``{path: {None: value}}``, or ``{path: {i: value}}`` for element i of a flow list);
    a path in ``comments`` gets that comment (``# ...``) instead of its old one."""
    comments = comments or {}
    lines = text.splitlines(keepends=True)
    stack: list[tuple[int, str]] = []
    done: set[tuple[str, ...]] = set()
    for n, line in enumerate(lines):
        body = line.rstrip("\r\n")
        if not body.strip() or body.lstrip().startswith("#"):
            continue
        m = _KEY_LINE.match(body)
        if not m:
            continue
        indent = len(m.group("indent"))
        while stack and stack[-1][0] >= indent:
            stack.pop()
        stack.append((indent, m.group("key")))
        path = tuple(k for _, k in stack)
        if path not in targets:
            continue
        vc = _VALUE_COMMENT.match(m.group("rest"))
        old = vc.group("value")
        new = _replace_value(old, targets[path], source, ".".join(path))
        comment = comments.get(path, vc.group("comment") or "")
        gap = vc.group("gap") or (" " if comment else "")
        if comment:  # keep the comment's column when the new value fits
            gap = " " * max(1, len(old) + len(gap) - len(new))
        newline = line[len(body) :]
        lines[n] = f"{m.group('indent')}{m.group('key')}:{vc.group('space')}{new}{gap}{comment}"
        lines[n] += newline
        done.add(path)
    missing = [".".join(k) for k in targets if k not in done]
    if missing:
        raise InputError(source, missing[0], "not found as a block-style key in the file's text")
    return "".join(lines)


def _replace_value(old: str, new: dict[int | None, str], source, field: str) -> str:
    if None in new:
        return new[None]
    s = old.strip()
    if not (s.startswith("[") and s.endswith("]")):
        raise InputError(source, field, "expected a flow list [x, y, z] to update")
    items = [i.strip() for i in s[1:-1].split(",")]
    for i, v in new.items():
        items[i] = v
    return "[" + ", ".join(items) + "]"


def write_values(path: str | Path, values: Sequence[float]) -> None:
    """Update the fitted values in the file's text, check the result, write atomically."""
    import yaml

    path = Path(path)
    text = path.read_text(encoding="utf-8")
    new_text = update_text(text, values, str(path))
    old_data, new_data = yaml.safe_load(text), yaml.safe_load(new_text)
    expect = with_values(
        old_data, [float(_format(p, v)) for p, v in zip(PARAMETERS, values, strict=True)]
    )
    if new_data != expect:  # only the fitted values may change
        raise InputError(path, None, "textual update changed more than the fitted values")
    parse_platform(new_data, str(path))
    atomic_write_text(path, new_text)


# ---------------------------------------------------------------- report


def format_values(fit: Fit) -> list[str]:
    out = [f"{'parameter':<36} {'start':>10} {'fitted':>10}"]
    for p, a, b in zip(PARAMETERS, fit.start, fit.values, strict=True):
        out.append(f"{p.name:<36} {a:>10.{p.decimals}f} {b:>10.{p.decimals}f}")
    return out


def format_table(rows: Sequence[AxisMatch]) -> list[str]:
    """Model vs paper per configuration and axis: resonance, amplitude at 0.5 m/s^2, dB."""
    out = [
        f"{'config':<9} {'axis':<4} {'f model':>8} {'f paper':>8} "
        f"{'amp model':>10} {'amp paper':>10} {'dB model':>9} {'dB paper':>9}",
        f"{'':<9} {'':<4} {'[Hz]':>8} {'[Hz]':>8} {'[m/s^2]':>10} {'[m/s^2]':>10} {'':>9} {'':>9}",
    ]
    for r in rows:
        out.append(
            f"{r.config:<9} {r.axis:<4} {r.model_hz:>8.3f} {r.paper_hz:>8.3f} "
            f"{r.model_amplitude_mps2:>10.3f} {r.paper_amplitude_mps2:>10.3f} "
            f"{r.model_db:>9.3f} {r.paper_db:>9.3f}"
        )
    return out


def run(
    platform: str | Path,
    *,
    write: bool = False,
    max_nfev: int | None = None,
    report_only: bool = False,
) -> int:
    """`hilrt calibrate [PLATFORM] [--write] [--max-nfev N] [--report]`: fit (at most
    ``max_nfev`` evaluations), print the fitted values and the match table, and with
    ``write`` replace the values in the file; ``report_only``: the file's match table."""
    source = str(platform)
    data = load_yaml_mapping(platform)
    if max_nfev is not None and max_nfev < 1:
        raise InputError(None, "--max-nfev", f"must be a positive integer, got {max_nfev}")
    if report_only:  # the file's values as they are, no fit
        rows = match(data, source)
        r = residuals_of(rows)
        print(f"cost 0.5*sum(r^2) of the file's values: {0.5 * r @ r:.4f}")
        print(f"open-loop peaks, payload / base z over {BAND_HZ[0]:g}-{BAND_HZ[1]:g} Hz:")
        print("\n".join(format_table(rows)))
        return 0
    fit = calibrate(data, source, max_nfev=max_nfev)
    print(f"least_squares: {fit.status} ({fit.nfev} evaluations)")
    print(f"cost 0.5*sum(r^2): start {fit.start_cost:.4f}, fitted {fit.cost:.4f}")
    print("\n".join(format_values(fit)))
    print(
        f"\nopen-loop peaks, payload / base z over {BAND_HZ[0]:g}-{BAND_HZ[1]:g} Hz, amplitude "
        f"at {EXCITATION_MPS2} m/s^2 vertical excitation (paper: Tables 2-4):"
    )
    print("\n".join(format_table(fit.rows)))
    if write:
        write_values(platform, fit.values)
        print(f"wrote {source} (re-run `hilrt synth` to regenerate the plant and controller files)")
    return 0
