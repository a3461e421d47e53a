"""hilrt.platform/1-/3 (config/platform.yaml): validation and the derived joint geometry.

Geometry is checked against the file's own numbers (leg lengths, radii, height) and
every bad value must raise InputError naming the file and the field.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
import pytest

from hilrt.rt.errors import InputError
from hilrt.rt.formats.yamlio import load_yaml_mapping
from hilrt.rt.paths import PLATFORM_FILE
from hilrt.tools.design.platform import load_platform, parse_platform

SRC = "my_platform.yaml"


@pytest.fixture(scope="module")
def data() -> dict[str, Any]:
    return load_yaml_mapping(PLATFORM_FILE)


def edited(data: dict[str, Any], dotted: str, value: Any) -> dict[str, Any]:
    """A deep copy of the platform mapping with ``a.b.c`` set (or deleted if value is ...)."""
    out = copy.deepcopy(data)
    *path, last = dotted.split(".")
    node = out
    for key in path:
        node = node[key]
    if value is ...:
        del node[last]
    else:
        node[last] = value
    return out


def test_shipped_platform_geometry(data):
    p = load_platform(PLATFORM_FILE)
    g = data["geometry"]
    r_top, r_base = g["top_joint_radius_m"], g["base_joint_radius_m"]
    h, length = g["height_m"], g["leg_length_m"]
    assert p.source == str(PLATFORM_FILE)
    np.testing.assert_allclose(np.linalg.norm(p.top_joints_m[:, :2], axis=1), r_top, rtol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(p.base_joints_m[:, :2], axis=1), r_base, rtol=1e-12)
    assert np.all(p.top_joints_m[:, 2] == 0) and np.all(p.base_joints_m[:, 2] == 0)
    legs = p.top_joints_m + np.array([0.0, 0.0, h]) - p.base_joints_m
    # every leg has exactly Table 1's length (the base half-angle was solved for it)
    np.testing.assert_allclose(np.linalg.norm(legs, axis=1), length, rtol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(p.leg_units, axis=1), 1.0, rtol=1e-14)
    # all legs lean by the same angle: sin(theta) = height / length
    np.testing.assert_allclose(p.leg_units[:, 2], h / length, rtol=1e-12)
    # top joints in pairs about 60, 180, 300 deg, +- the half angle
    ang = np.degrees(np.arctan2(p.top_joints_m[:, 1], p.top_joints_m[:, 0])) % 360
    half = g["top_joint_half_angle_deg"]
    expect = np.array([60 - half, 60 + half, 180 - half, 180 + half, 300 - half, 300 + half])
    np.testing.assert_allclose(ang, expect, atol=1e-9)
    # the masses and inertias are the file's
    assert p.moving_mass_kg == data["top_platform"]["mass_kg"] + data["payload"]["mass_kg"]
    np.testing.assert_array_equal(p.top_inertia_kgm2, data["top_platform"]["inertia_kgm2"])
    assert p.damping_n_s_per_m == {
        k: float(v) for k, v in data["legs"]["damping_n_s_per_m"].items()
    }


def test_platform_is_threefold_symmetric(data):
    """Rotating the joint set by 120 deg maps it onto itself (legs 1,2 -> 3,4 -> 5,6)."""
    p = parse_platform(data, SRC)
    c, s = math.cos(2 * math.pi / 3), math.sin(2 * math.pi / 3)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    for joints in (p.top_joints_m, p.base_joints_m):
        rotated = joints @ R.T
        np.testing.assert_allclose(rotated, np.roll(joints, -2, axis=0), atol=1e-12)


def test_yaml_11_exponent_strings_are_numbers(tmp_path):
    """YAML 1.1 reads ``4.8e4`` (no dot, no exponent sign) as a string; every hilrt loader
    reads it as the number it is (the YAML 1.2 float, resolved once in yamlio)."""
    text = PLATFORM_FILE.read_text("utf-8")
    assert "stiffness_n_per_m: 4.8e+4" in text
    path = tmp_path / "platform.yaml"
    path.write_text(text.replace("stiffness_n_per_m: 4.8e+4", "stiffness_n_per_m: 4.8e4"))
    assert load_platform(path).leg_stiffness_n_per_m == 4.8e4
    assert load_yaml_mapping(path)["legs"]["stiffness_n_per_m"] == 4.8e4
    with pytest.raises(InputError, match=r"legs\.stiffness_n_per_m: must be a finite number"):
        parse_platform(
            edited(load_yaml_mapping(PLATFORM_FILE), "legs.stiffness_n_per_m", "4.8e4"), SRC
        )


BAD = [
    ("format", "hilrt.platform/4", "format", "expected"),
    ("top_platform.mass_kg", ..., "top_platform.mass_kg", "missing value"),
    ("payload.mass_kg", -4.85, "payload.mass_kg", "positive"),
    ("legs.stiffness_n_per_m", 0.0, "legs.stiffness_n_per_m", "positive"),
    ("legs.stiffness_n_per_m", "stiff", "legs.stiffness_n_per_m", "finite number"),
    ("geometry.height_m", float("nan"), "geometry.height_m", "finite number"),
    ("geometry.leg_length_m", 0.05, "geometry.leg_length_m", "can't reach"),
    ("geometry.base_joint_radius_m", 0.9, "geometry.leg_length_m", "can't reach"),
    ("geometry.top_joint_half_angle_deg", 60.0, "geometry.top_joint_half_angle_deg", "60"),
    (
        "payload.inertia_kgm2",
        [[0.005, 0.001, 0], [0, 0.005, 0], [0, 0, 0.008]],
        "payload.inertia_kgm2",
        "not symmetric",
    ),
    (
        "top_platform.inertia_kgm2",
        [[0.04, 0, 0], [0, -0.044, 0], [0, 0, 0.08]],
        "top_platform.inertia_kgm2",
        "not positive definite",
    ),
    ("top_platform.inertia_kgm2", [[1, 0], [0, 1]], "top_platform.inertia_kgm2", "3x3"),
    ("payload.com_offset_m", [0.0, 0.0], "payload.com_offset_m", "3 finite"),
    ("legs.count", 4, "legs.count", "6 legs"),
    ("legs.damping_n_s_per_m", 22.3, "legs.damping_n_s_per_m", "mapping"),
    ("legs.damping_n_s_per_m.passive", ..., "legs.damping_n_s_per_m.passive", "missing"),
    ("legs.damping_n_s_per_m.undamped", -1.0, "legs.damping_n_s_per_m.undamped", "non-negative"),
    ("legs.include_leg_inertia", "yes", "legs.include_leg_inertia", "true or false"),
    ("actuator.current_limit_a", 6.0, "actuator.current_limit_a", "at most 5"),
    ("actuator.force_constant_n_per_a", 0, "actuator.force_constant_n_per_a", "positive"),
    ("payload", ..., "payload", "missing section"),
]


@pytest.mark.parametrize(("key", "value", "field", "words"), BAD, ids=[b[0] for b in BAD])
def test_bad_platform_names_file_and_field(data, key, value, field, words):
    with pytest.raises(InputError) as info:
        parse_platform(edited(data, key, value), SRC)
    err = info.value
    assert err.source == SRC
    assert err.field == field
    assert words in err.message
    assert str(err).startswith(f"{SRC}: {field}: ")
    assert "\n" not in str(err)


def test_zero_damping_is_allowed(data):
    p = parse_platform(edited(data, "legs.damping_n_s_per_m.undamped", 0), SRC)
    assert p.damping_n_s_per_m["undamped"] == 0.0


def test_platform_1_files_still_read(data):
    """hilrt.platform/1 (no requirements, tolerances or /2 synthesis keys) parses as before."""
    old = edited(data, "format", "hilrt.platform/1")
    assert (
        parse_platform(old, SRC).leg_stiffness_n_per_m
        == parse_platform(data, SRC).leg_stiffness_n_per_m
    )


PER_LEG_K = [5.52e4, 4.08e4, 5.28e4, 4.32e4, 5.04e4, 4.56e4]
PER_LEG_KM = [5.94, 6.04, 5.84, 5.99, 5.89, 5.94]
SENS = [1.0, 1.0, 0.95, 1.0, 1.0, 1.0]


def _v3(data):
    out = edited(data, "format", "hilrt.platform/3")
    out = edited(out, "legs.stiffness_n_per_m", list(PER_LEG_K))
    out = edited(out, "actuator.force_constant_n_per_a", list(PER_LEG_KM))
    return edited(out, "legs.accelerometer_sensitivity", list(SENS))


def test_platform_3_per_leg_values(data):
    p = parse_platform(_v3(data), SRC)
    np.testing.assert_array_equal(p.leg_stiffnesses, PER_LEG_K)
    assert p.force_constant_n_per_a == pytest.approx(np.mean(PER_LEG_KM), rel=1e-15)
    np.testing.assert_allclose(p.actuator_gain * p.force_constant_n_per_a, PER_LEG_KM, rtol=1e-14)
    np.testing.assert_array_equal(p.accel_sensitivity, SENS)
    plain = parse_platform(data, SRC)  # /2: one number each, unit factors
    np.testing.assert_array_equal(plain.leg_stiffnesses, np.full(6, 4.8e4))
    np.testing.assert_array_equal(plain.actuator_gain, np.ones(6))


def test_platform_3_plant_has_the_per_leg_facts(data):
    """DC leg stroke per commanded leg force is diag(g_j / k_j) (H square: H^T (H K H^T)^-1
    H = K^-1), and each leg accelerometer row is s_i times the unit-sensitivity plant's."""
    from hilrt.rt.formats.channels import (
        LEG_ACCEL,
        LEG_FORCE,
        LEG_STROKE,
        PLANT_INPUTS,
        PLANT_OUTPUTS,
        index_of,
    )
    from hilrt.tools.design.stewart import build_plant

    p = parse_platform(_v3(data), SRC)
    plant = build_plant(p, "undamped")
    f, st = index_of(PLANT_INPUTS, LEG_FORCE), index_of(PLANT_OUTPUTS, LEG_STROKE)
    dc = plant.D[st, f] - plant.C[st] @ np.linalg.solve(plant.A, plant.B[:, f])
    np.testing.assert_allclose(dc, np.diag(p.actuator_gain / np.array(PER_LEG_K)), atol=1e-12)
    unit = build_plant(
        parse_platform(edited(_v3(data), "legs.accelerometer_sensitivity", ...), SRC), "undamped"
    )
    legs = index_of(PLANT_OUTPUTS, LEG_ACCEL)
    np.testing.assert_allclose(plant.C[legs], np.array(SENS)[:, None] * unit.C[legs], rtol=1e-14)
    np.testing.assert_array_equal(plant.C[st], unit.C[st])


K, KM, S = (
    "legs.stiffness_n_per_m",
    "actuator.force_constant_n_per_a",
    "legs.accelerometer_sensitivity",
)


@pytest.mark.parametrize(
    ("key", "value", "fmt", "field", "words"),
    [
        (K, PER_LEG_K, "hilrt.platform/2", K, "/3"),
        (K, PER_LEG_K[:5], None, K, "6 (per leg)"),
        (K, [*PER_LEG_K[:5], -1.0], None, f"{K}[5]", "positive"),
        (KM, ["x"] * 6, None, f"{KM}[0]", "finite"),
        (S, SENS, "hilrt.platform/2", S, "/3"),
        (S, [1.0, 0, 1, 1, 1, 1], None, S, "positive"),
        (S, [1.0] * 5, None, S, "6 finite"),
    ],
)
def test_bad_per_leg_values(data, key, value, fmt, field, words):
    """Per-leg lists only in /3, six positive finite numbers, each named by its index."""
    bad = edited(data, key, value) if fmt else edited(_v3(data), key, value)
    with pytest.raises(InputError) as info:
        parse_platform(bad, SRC)
    assert info.value.field == field and words in info.value.message, str(info.value)
    assert "\n" not in str(info.value)
