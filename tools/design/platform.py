"""The platform description (``hilrt.platform/3``, config/platform.yaml) and its geometry.

``hilrt.platform/3`` adds the per-leg values an identification measures (``hilrt
identify``): ``legs.stiffness_n_per_m`` and ``actuator.force_constant_n_per_a`` may be a
list of six (legs 1..6) instead of one number, and ``legs.accelerometer_sensitivity``
(six factors, measured / true acceleration, default 1) is new. The model
(:func:`hilrt.tools.design.stewart.plant_matrices`) uses them; a per-leg k_M enters as the
actuator gain ``k_M,i / mean(k_M)``, the mean being the controller's k_M.
``hilrt.platform/2`` adds the optional ``requirements:`` and ``tolerances:`` sections
(read by :mod:`hilrt.tools.design.margins`) and the synthesis keys ``paper_weights``,
``sensor_high_pass_hz`` and ``actuation_latency_ticks`` (:mod:`hilrt.tools.design.synthesis`);
``hilrt.platform/1`` files are still read, with those at their defaults.

Frames: the base frame has its origin at the centre of the base-joint circle, z up.
At rest the top-joint plane is ``height_m`` above it. Leg i runs from base joint
b_i to top joint p_i (p_i measured from the top-joint circle's centre P), with
unit vector tau_i from base to top. Angles in radians internally, lengths in m.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hilrt.rt.errors import InputError
from hilrt.rt.formats.ssfile import MAX_CURRENT_LIMIT_A
from hilrt.rt.formats.yamlio import load_yaml_mapping
from hilrt.rt.validate import flag, known_keys, number

PLATFORM_FORMAT = "hilrt.platform/3"
PLATFORM_FORMATS = ("hilrt.platform/1", "hilrt.platform/2", PLATFORM_FORMAT)
"""Every version this reader accepts (newest last)."""
DAMPING_CONFIGS = ("undamped", "passive")


@dataclass(frozen=True)
class Platform:
    """Validated platform parameters (SI) plus the derived joint geometry."""

    source: str | None
    name: str
    top_joint_radius_m: float
    base_joint_radius_m: float
    height_m: float
    leg_length_m: float
    top_half_angle_rad: float
    base_half_angle_rad: float
    top_mass_kg: float
    top_inertia_kgm2: np.ndarray
    top_com_m: np.ndarray
    payload_mass_kg: float
    payload_inertia_kgm2: np.ndarray
    payload_com_m: np.ndarray
    leg_stiffness_n_per_m: float | np.ndarray
    """One spring for all legs, or (hilrt.platform/3) six, N/m; :attr:`leg_stiffnesses`."""
    stroke_limit_m: float
    upper_mass_kg: float
    upper_inertia_kgm2: np.ndarray
    lower_mass_kg: float
    lower_inertia_kgm2: np.ndarray
    include_leg_inertia: bool
    lower_com_m: float
    upper_com_m: float
    damping_n_s_per_m: dict[str, float]
    force_constant_n_per_a: float
    """The nominal k_M (the controller's), N/A: a per-leg file's mean."""
    current_limit_a: float
    top_joints_m: np.ndarray
    """p_i, 6x3, from the top-joint circle's centre (rest pose, base-frame axes)."""
    base_joints_m: np.ndarray
    """b_i, 6x3, from the base-joint circle's centre."""
    actuator_gain: np.ndarray = field(default_factory=lambda: np.ones(6))
    """Per leg, k_M,i / force_constant_n_per_a (hilrt.platform/3; 1 otherwise)."""
    accel_sensitivity: np.ndarray = field(default_factory=lambda: np.ones(6))
    """Per leg accelerometer, measured / true acceleration (hilrt.platform/3; 1 otherwise)."""

    @property
    def leg_stiffnesses(self) -> np.ndarray:
        """The six legs' spring stiffness, N/m (equal unless the file gives them per leg)."""
        return np.broadcast_to(np.asarray(self.leg_stiffness_n_per_m, dtype=float), (6,)).copy()

    @property
    def leg_units(self) -> np.ndarray:
        """tau_i, 6x3 unit vectors from base joint to top joint."""
        legs = self.top_joints_m + np.array([0.0, 0.0, self.height_m]) - self.base_joints_m
        return legs / np.linalg.norm(legs, axis=1, keepdims=True)

    @property
    def moving_mass_kg(self) -> float:
        return self.top_mass_kg + self.payload_mass_kg


def _num(section: Mapping[str, Any], key: str, where: str, src, *, allow_zero=False) -> float:
    """``section[key]``: a finite number > 0 (>= 0 with ``allow_zero``; a physical value)."""
    if key not in section:
        raise InputError(src, f"{where}.{key}", "missing value")
    return number(section[key], src, f"{where}.{key}", lo=0.0, lo_open=not allow_zero)


def _per_leg(section, key: str, where: str, src, per_leg_ok: bool) -> float | np.ndarray:
    """``section[key]``: a number > 0, or (hilrt.platform/3) a list of six such numbers."""
    v = section.get(key)
    if not isinstance(v, list):
        return _num(section, key, where, src)
    if not per_leg_ok:
        raise InputError(src, f"{where}.{key}", "a per-leg list needs format hilrt.platform/3")
    if len(v) != 6:
        raise InputError(src, f"{where}.{key}", f"must be one number or 6 (per leg), got {v!r}")
    return np.array(
        [number(x, src, f"{where}.{key}[{i}]", lo=0.0, lo_open=True) for i, x in enumerate(v)]
    )


def _section(data: Mapping[str, Any], key: str, src) -> Mapping[str, Any]:
    s = data.get(key)
    if s is None:
        raise InputError(src, key, "missing section")
    if not isinstance(s, Mapping):
        raise InputError(src, key, f"must be a mapping of its fields, got a {type(s).__name__}")
    return s


def _vector(section, key, where, src, n=3) -> np.ndarray:
    v = section.get(key)
    try:
        a = np.array(v, dtype=float)
    except (TypeError, ValueError):
        a = np.zeros(0)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise InputError(src, f"{where}.{key}", f"must be a list of {n} finite numbers, got {v!r}")
    return a


def _inertia(section, key, where, src) -> np.ndarray:
    v = section.get(key)
    try:
        a = np.array(v, dtype=float)
    except (TypeError, ValueError):
        a = np.zeros(0)
    if a.shape != (3, 3) or not np.all(np.isfinite(a)):
        raise InputError(src, f"{where}.{key}", "must be a 3x3 matrix of finite numbers")
    if not np.allclose(a, a.T, rtol=1e-9, atol=1e-12):
        raise InputError(src, f"{where}.{key}", "inertia matrix is not symmetric")
    if np.min(np.linalg.eigvalsh(a)) <= 0:
        raise InputError(src, f"{where}.{key}", "inertia matrix is not positive definite")
    return a


def _joint_ring(radius: float, half_angle: float, centres_deg: tuple[float, ...]) -> np.ndarray:
    """Joints in pairs at centre -/+ half_angle, ordered leg 1..6 around the circle."""
    angles = []
    for c in centres_deg:
        angles += [math.radians(c) - half_angle, math.radians(c) + half_angle]
    return np.array([[radius * math.cos(a), radius * math.sin(a), 0.0] for a in angles])


def solve_base_half_angle(
    r_top: float, r_base: float, height: float, length: float, half_top: float
):
    """Base-pair half-angle giving legs of ``length``; None when legs can't reach.

    Leg 1 joins the base joint at +beta (pair centred on 0 deg) with the top joint at
    60 - half_top deg (pair centred on 60 deg): the angular gap is 60 deg - half_top - beta.
    """
    if length <= height:
        return None
    span2 = length**2 - height**2  # horizontal span squared
    cos_gap = (r_top**2 + r_base**2 - span2) / (2 * r_top * r_base)
    if not -1.0 <= cos_gap <= 1.0:
        return None
    beta = math.radians(60.0) - half_top - math.acos(cos_gap)
    if not 0.0 < beta < math.radians(60.0):
        return None
    return beta


_SECTION_KEYS = {
    "": (
        "format", "name", "description", "geometry", "top_platform", "payload", "legs",
        "actuator", "gravity_mps2", "synthesis", "provenance", "calibration",
        "requirements", "tolerances",  # hilrt.platform/2: tools/design/margins.py reads them
    ),
    "geometry": (
        "top_joint_radius_m", "base_joint_radius_m", "height_m", "leg_length_m",
        "top_joint_half_angle_deg",
    ),
    "top_platform": ("mass_kg", "inertia_kgm2", "com_offset_m"),
    "payload": ("mass_kg", "inertia_kgm2", "com_offset_m"),
    "legs": (
        "count", "stiffness_n_per_m", "stroke_limit_m", "upper_mass_kg", "upper_inertia_kgm2",
        "lower_mass_kg", "lower_inertia_kgm2", "include_leg_inertia",
        "lower_com_from_base_joint_m", "upper_com_from_top_joint_m", "damping_n_s_per_m",
        "accelerometer_sensitivity",  # hilrt.platform/3
    ),
    "actuator": ("force_constant_n_per_a", "current_limit_a"),
}  # fmt: skip
"""The keys each platform section may have (a typo is an InputError, as in the run config)."""


def _refuse_unknown_keys(data, g, tp, pl, lg, ac, src) -> None:
    for where, section in (
        ("", data), ("geometry", g), ("top_platform", tp), ("payload", pl), ("legs", lg),
        ("actuator", ac),
    ):  # fmt: skip
        known_keys(section, _SECTION_KEYS[where], src, f"{where}." if where else "")


def parse_platform(data: Mapping[str, Any], source: str | None = None) -> Platform:
    """Validate a platform mapping; InputError naming the field for anything non-physical."""
    src = source
    if data.get("format") not in PLATFORM_FORMATS:
        raise InputError(
            src, "format", f"expected one of {list(PLATFORM_FORMATS)}, got {data.get('format')!r}"
        )
    g = _section(data, "geometry", src)
    tp = _section(data, "top_platform", src)
    pl = _section(data, "payload", src)
    lg = _section(data, "legs", src)
    ac = _section(data, "actuator", src)
    r_top = _num(g, "top_joint_radius_m", "geometry", src)
    r_base = _num(g, "base_joint_radius_m", "geometry", src)
    height = _num(g, "height_m", "geometry", src)
    length = _num(g, "leg_length_m", "geometry", src)
    half_top = math.radians(_num(g, "top_joint_half_angle_deg", "geometry", src, allow_zero=True))
    if half_top >= math.radians(60.0):
        raise InputError(src, "geometry.top_joint_half_angle_deg", "must be below 60 deg")
    beta = solve_base_half_angle(r_top, r_base, height, length, half_top)
    if beta is None:
        raise InputError(
            src,
            "geometry.leg_length_m",
            f"legs of {length:g} m can't reach from a {r_base:g} m base circle to a {r_top:g} m "
            f"top circle {height:g} m above it with these joint angles",
        )
    _refuse_unknown_keys(data, g, tp, pl, lg, ac, src)
    if number(lg.get("count", 6), src, "legs.count", integer=True, what="the integer 6") != 6:
        raise InputError(src, "legs.count", "a Stewart platform has 6 legs")
    damping = lg.get("damping_n_s_per_m")
    if not isinstance(damping, Mapping):
        raise InputError(src, "legs.damping_n_s_per_m", "missing mapping {undamped, passive}")
    damp = {
        k: _num(damping, k, "legs.damping_n_s_per_m", src, allow_zero=True) for k in DAMPING_CONFIGS
    }
    include = flag(lg.get("include_leg_inertia", False), src, "legs.include_leg_inertia")
    limit = number(
        ac.get("current_limit_a"),
        src,
        "actuator.current_limit_a",
        lo=0.0,
        lo_open=True,
        hi=MAX_CURRENT_LIMIT_A,
    )
    v3 = data.get("format") == PLATFORM_FORMAT
    k_m = _per_leg(ac, "force_constant_n_per_a", "actuator", src, v3)
    k_m_mean = float(np.mean(k_m))
    sens = np.ones(6)
    if "accelerometer_sensitivity" in lg:
        if not v3:
            raise InputError(src, "legs.accelerometer_sensitivity", "needs hilrt.platform/3")
        sens = _vector(lg, "accelerometer_sensitivity", "legs", src, n=6)
        if np.any(sens <= 0):
            raise InputError(src, "legs.accelerometer_sensitivity", "must be positive factors")
    top = _joint_ring(r_top, half_top, (60.0, 180.0, 300.0))
    # leg i's top joint: pair (60,180,300) each split; base pairs at (0,120,240). Leg 1 goes from
    # base +beta (near 0 deg) to top 60-half (near 60 deg); leg 2 from base 120-beta to top 60+half.
    base_angles = []
    for c in (0.0, 120.0, 240.0):
        base_angles += [math.radians(c) + beta, math.radians(c + 120.0) - beta]
    base = np.array([[r_base * math.cos(a), r_base * math.sin(a), 0.0] for a in base_angles])
    return Platform(
        source=src,
        name=str(data.get("name", "")),
        top_joint_radius_m=r_top,
        base_joint_radius_m=r_base,
        height_m=height,
        leg_length_m=length,
        top_half_angle_rad=half_top,
        base_half_angle_rad=beta,
        top_mass_kg=_num(tp, "mass_kg", "top_platform", src),
        top_inertia_kgm2=_inertia(tp, "inertia_kgm2", "top_platform", src),
        top_com_m=_vector(tp, "com_offset_m", "top_platform", src),
        payload_mass_kg=_num(pl, "mass_kg", "payload", src),
        payload_inertia_kgm2=_inertia(pl, "inertia_kgm2", "payload", src),
        payload_com_m=_vector(pl, "com_offset_m", "payload", src),
        leg_stiffness_n_per_m=_per_leg(lg, "stiffness_n_per_m", "legs", src, v3),
        stroke_limit_m=_num(lg, "stroke_limit_m", "legs", src),
        upper_mass_kg=_num(lg, "upper_mass_kg", "legs", src),
        upper_inertia_kgm2=_vector(lg, "upper_inertia_kgm2", "legs", src),
        lower_mass_kg=_num(lg, "lower_mass_kg", "legs", src),
        lower_inertia_kgm2=_vector(lg, "lower_inertia_kgm2", "legs", src),
        include_leg_inertia=include,
        lower_com_m=_num(lg, "lower_com_from_base_joint_m", "legs", src, allow_zero=True),
        upper_com_m=_num(lg, "upper_com_from_top_joint_m", "legs", src, allow_zero=True),
        damping_n_s_per_m=damp,
        force_constant_n_per_a=k_m_mean,
        current_limit_a=limit,
        top_joints_m=top,
        base_joints_m=base,
        actuator_gain=np.asarray(k_m, dtype=float) / k_m_mean * np.ones(6),
        accel_sensitivity=sens,
    )


def load_platform(path: str | Path) -> Platform:
    """Load and validate config/platform.yaml (or another hilrt.platform/1, /2 or /3 file)."""
    return parse_platform(load_yaml_mapping(path), str(path))
