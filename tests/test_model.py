"""The linearized Stewart-platform model (tools/design/stewart.py) against independent physics.

Every expected value is computed here from the platform file's numbers: closed-form
vertical mode, finite differences of leg lengths, kinetic energy of rigid bodies,
python-control frequency responses of the shipped plant files.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import control
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hilrt.rt.formats.channels import LEG_ACCEL, LEG_FORCE, LEG_STROKE, PLANT_INPUTS, PLANT_OUTPUTS
from hilrt.rt.formats.ssfile import load_plant, to_statespace
from hilrt.rt.formats.yamlio import load_yaml_mapping
from hilrt.rt.paths import PLANTS_DIR, PLATFORM_FILE
from hilrt.tools.design.platform import parse_platform
from hilrt.tools.design.stewart import build_plant, inertia_matrices, jacobian, plant_matrices

F_GRID_HZ = np.geomspace(5.0, 100.0, 6000)


@pytest.fixture(scope="module")
def data() -> dict[str, Any]:
    return load_yaml_mapping(PLATFORM_FILE)


@pytest.fixture(scope="module")
def platform(data):
    return parse_platform(data, str(PLATFORM_FILE))


def _no_offsets(data: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(data)
    out["payload"]["com_offset_m"] = [0.0, 0.0, 0.0]
    out["top_platform"]["com_offset_m"] = [0.0, 0.0, 0.0]
    return out


def closed_form_vertical_hz(data: dict[str, Any]) -> float:
    """sqrt(6 k sin^2(theta) / m) / 2 pi from the file's numbers (massless legs)."""
    g = data["geometry"]
    sin_theta = g["height_m"] / g["leg_length_m"]
    k = float(data["legs"]["stiffness_n_per_m"])
    m = data["top_platform"]["mass_kg"] + data["payload"]["mass_kg"]
    return math.sqrt(6 * k * sin_theta**2 / m) / (2 * math.pi)


def vertical_mode_hz(sys: control.StateSpace) -> float:
    """The eigenfrequency closest to the payload-z resonance under base-z excitation."""
    ev = np.linalg.eigvals(sys.A)
    modes = np.abs(ev[ev.imag > 0]) / (2 * np.pi)
    T = sys["payload_accel_z", "base_accel_z"]
    mag = np.abs(T.frequency_response(2 * np.pi * F_GRID_HZ).complex).ravel()
    f_peak = F_GRID_HZ[np.argmax(mag)]
    return float(modes[np.argmin(np.abs(modes - f_peak))])


def _ss(A, B, C, D) -> control.StateSpace:
    return control.ss(
        A,
        B,
        C,
        D,
        inputs=[s.name for s in PLANT_INPUTS],
        outputs=[s.name for s in PLANT_OUTPUTS],
    )


# ---------------------------------------------------------------- vertical mode


def test_vertical_mode_of_the_shipped_plant(data):
    P = to_statespace(PLANTS_DIR / "stewart_undamped.yaml")
    f_v = vertical_mode_hz(P)
    assert 14.0 <= f_v <= 15.0  # Table 1: natural frequency 14.5 Hz
    # the CoM offsets couple the vertical mode with rocking: within 3 % of the closed form
    assert f_v == pytest.approx(closed_form_vertical_hz(data), rel=0.03)


def test_vertical_mode_without_offsets_is_the_closed_form(data):
    d = _no_offsets(data)
    p = parse_platform(d, "no_offsets.yaml")
    P = _ss(*plant_matrices(p, p.damping_n_s_per_m["undamped"]))
    assert vertical_mode_hz(P) == pytest.approx(closed_form_vertical_hz(d), rel=1e-6)


def test_decoupled_vertical_transmissibility_is_the_sdof_formula(data):
    """Without CoM offsets, payload z / base z is (k_v + j w c_v) / (k_v - m w^2 + j w c_v)."""
    d = _no_offsets(data)
    p = parse_platform(d, "no_offsets.yaml")
    c = p.damping_n_s_per_m["passive"]
    P = _ss(*plant_matrices(p, c))
    s2 = (d["geometry"]["height_m"] / d["geometry"]["leg_length_m"]) ** 2
    kv, cv = 6 * float(d["legs"]["stiffness_n_per_m"]) * s2, 6 * c * s2
    m = d["top_platform"]["mass_kg"] + d["payload"]["mass_kg"]
    f = np.geomspace(0.5, 2000.0, 200)
    w = 2 * np.pi * f
    expect = (kv + 1j * w * cv) / (kv - m * w**2 + 1j * w * cv)
    got = P["payload_accel_z", "base_accel_z"].frequency_response(w).complex.ravel()
    np.testing.assert_allclose(got, expect, rtol=1e-8)


def test_leg_inertia_lowers_the_vertical_mode(data):
    d = copy.deepcopy(data)
    d["legs"]["include_leg_inertia"] = True
    p = parse_platform(d, "legs.yaml")
    M, _ = inertia_matrices(p)
    np.testing.assert_allclose(M, M.T, rtol=0, atol=1e-14 * np.abs(M).max())
    assert np.min(np.linalg.eigvalsh(M)) > 0
    with_legs = vertical_mode_hz(_ss(*plant_matrices(p, 22.0)))
    p0 = parse_platform(data, "x.yaml")
    assert with_legs < vertical_mode_hz(_ss(*plant_matrices(p0, 22.0))) - 1.0


# ---------------------------------------------------------------- kinematics and inertia


def _leg_lengths(platform, q: np.ndarray) -> np.ndarray:
    """Exact leg lengths with the top platform moved by q = [dr; rotation vector]."""
    R = Rotation.from_rotvec(q[3:]).as_matrix()
    top = platform.top_joints_m @ R.T + q[:3] + [0.0, 0.0, platform.height_m]
    return np.linalg.norm(top - platform.base_joints_m, axis=1)


def test_jacobian_is_the_derivative_of_leg_lengths(platform):
    h = 1e-7
    fd = np.empty((6, 6))
    for j in range(6):
        e = np.zeros(6)
        e[j] = h
        fd[:, j] = (_leg_lengths(platform, e) - _leg_lengths(platform, -e)) / (2 * h)
    np.testing.assert_allclose(_leg_lengths(platform, np.zeros(6)), platform.leg_length_m)
    np.testing.assert_allclose(jacobian(platform).T, fd, rtol=0, atol=1e-8)


def _kinetic_energy(platform, qdot: np.ndarray) -> float:
    """Kinetic energy of top platform + payload (rigid, CoM offsets from P), base at rest."""
    v, w = qdot[:3], qdot[3:]
    total = 0.0
    for m, inertia, com in (
        (platform.top_mass_kg, platform.top_inertia_kgm2, platform.top_com_m),
        (platform.payload_mass_kg, platform.payload_inertia_kgm2, platform.payload_com_m),
    ):
        vc = v + np.cross(w, com)
        total += 0.5 * m * vc @ vc + 0.5 * w @ inertia @ w
    return total


def test_mass_matrix_is_the_kinetic_energy_hessian(platform):
    M, Mb = inertia_matrices(platform)
    eye = np.eye(6)
    expect = np.array(
        [
            [
                _kinetic_energy(platform, eye[i] + eye[j])
                - _kinetic_energy(platform, eye[i])
                - _kinetic_energy(platform, eye[j])
                for j in range(6)
            ]
            for i in range(6)
        ]
    )
    np.testing.assert_allclose(M, expect, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(M, M.T, rtol=0, atol=1e-15)
    assert np.min(np.linalg.eigvalsh(M)) > 0
    np.testing.assert_allclose(M[:3, :3], platform.moving_mass_kg * np.eye(3), rtol=1e-14)
    # base coupling: qdot . (M_b a_b) = sum of m (v_com . a_b) for every qdot, a_b
    rng = np.random.default_rng(7)
    for _ in range(5):
        qd, ab = rng.normal(size=6), rng.normal(size=3)
        v, w = qd[:3], qd[3:]
        power = platform.top_mass_kg * (v + np.cross(w, platform.top_com_m)) @ ab
        power += platform.payload_mass_kg * (v + np.cross(w, platform.payload_com_m)) @ ab
        assert qd @ Mb @ ab == pytest.approx(power, rel=1e-12)


# ---------------------------------------------------------------- plant files


def _dc_gain(plant, outputs, inputs) -> np.ndarray:
    oi = [plant.outputs.index(s) for s in outputs]
    ii = [plant.inputs.index(s) for s in inputs]
    A, B, C, D = plant.A, plant.B[:, ii], plant.C[oi], plant.D[np.ix_(oi, ii)]
    return D - C @ np.linalg.solve(A, B)


@pytest.mark.parametrize("config", ["undamped", "passive"])
def test_static_stiffness_in_joint_space(data, config):
    """Leg forces -> strokes at DC is 1/k on the diagonal: each leg a spring of stiffness k."""
    plant = load_plant(PLANTS_DIR / f"stewart_{config}.yaml")
    k = float(data["legs"]["stiffness_n_per_m"])
    G = _dc_gain(plant, LEG_STROKE, LEG_FORCE)
    np.testing.assert_allclose(G * k, np.eye(6), rtol=0, atol=1e-9)


def test_leg_accelerometers_see_the_base_at_dc(data, platform):
    """At DC the platform moves with the base: each leg reads tau_i . a_b."""
    plant = load_plant(PLANTS_DIR / "stewart_undamped.yaml")
    base = [s for s in PLANT_INPUTS if s.name.startswith("base_accel")]
    G = _dc_gain(plant, LEG_ACCEL, base)
    np.testing.assert_allclose(G, platform.leg_units, rtol=0, atol=1e-9)
    g = data["geometry"]
    np.testing.assert_allclose(G[:, 2], g["height_m"] / g["leg_length_m"], rtol=1e-9)


def test_transmissibility_one_at_dc_and_mass_line_at_high_frequency(platform):
    P = to_statespace(PLANTS_DIR / "stewart_undamped.yaml")
    T = P["payload_accel_z", "base_accel_z"]
    f = np.array([0.01, 0.1, 500.0, 1000.0, 2000.0])
    mag = np.abs(T.frequency_response(2 * np.pi * f).complex.ravel())
    assert mag[0] == pytest.approx(1.0, abs=1e-5)
    assert mag[1] == pytest.approx(1.0, abs=1e-3)
    assert mag[3] < 1e-3
    assert np.all(np.diff(mag[2:]) < 0)
    # damping line: the leg dampers make it fall as 1/f (|T(2f)|/|T(f)| -> 1/2) ...
    assert mag[4] / mag[3] == pytest.approx(0.5, rel=0.05)
    # ... and without damping it is the mass line 1/f^2 (ratio 1/4)
    P0 = _ss(*plant_matrices(platform, 0.0))
    m0 = np.abs(P0["payload_accel_z", "base_accel_z"].frequency_response(2 * np.pi * f).complex)
    m0 = m0.ravel()
    assert m0[0] == pytest.approx(1.0, abs=1e-5)
    assert m0[4] / m0[3] == pytest.approx(0.25, rel=0.01)


def test_passive_damping_lowers_the_vertical_peak():
    peaks = {}
    for config in ("undamped", "passive"):
        P = to_statespace(PLANTS_DIR / f"stewart_{config}.yaml")
        T = P["payload_accel_z", "base_accel_z"]
        peaks[config] = np.abs(T.frequency_response(2 * np.pi * F_GRID_HZ).complex).max()
    assert 20 * np.log10(peaks["undamped"] / peaks["passive"]) > 5.0


@pytest.mark.parametrize("config", ["undamped", "passive"])
def test_shipped_plant_files_are_the_model_of_the_shipped_platform(platform, config):
    shipped = load_plant(PLANTS_DIR / f"stewart_{config}.yaml")
    built = build_plant(platform, config)
    for key in "ABCD":  # to rounding: OpenBLAS picks its kernels by CPU (DYNAMIC_ARCH)
        a, b = getattr(built, key), getattr(shipped, key)
        np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-15 * np.abs(b).max(), err_msg=key)
    assert shipped.inputs == PLANT_INPUTS and shipped.outputs == PLANT_OUTPUTS
    assert shipped.provenance["leg_damping_n_s_per_m"] == platform.damping_n_s_per_m[config]
