"""Linearized 6-DOF model of the Stewart platform (paper §2, eq. 11-24), as a hilrt.plant/1.

Coordinates: q = [dr; dtheta], the small translation of the top-joint circle's centre P
relative to the (translating) base and the small rotation of the top platform, in the base
frame. With base translation only, a leg's extension is dl = H_p^T q (eq. 12), so

    M q'' + H_p C H_p^T q' + H_p K H_p^T q = H_p F_a + w - M_b a_b          (eq. 21)

with H_p = [tau_i ; p_i x tau_i] (6x6), M the task-space inertia (J_p of eq. 19) of the
top platform and payload about P (plus the legs when included), M_b the inertia coupling
to the base acceleration a_b (3 translations), w the external wrench about P. The state
is x = [q; q'] (12 states, eq. 23). Outputs:

* leg accelerometers along the legs: y_i = tau_i . (a_b + a_Pi) = (H_p^T q'')_i + tau_i . a_b
  (eq. 27: absolute acceleration of the top joint along the leg);
* payload acceleration at its centre of mass r: a_b + q''_t + alpha x r;
* leg strokes H_p^T q.

Per-leg facts of a hilrt.platform/3 file (an identified rig): K = diag(k_i); the leg-force
input columns are scaled by the actuator gains g_i = k_M,i / k_M and the leg-accelerometer
output rows by the sensitivities s_i (all 1 for a /1 or /2 file).
"""

from __future__ import annotations

import numpy as np

from hilrt.rt.core.sampled import FORCE_SLICE
from hilrt.rt.formats.channels import LEG_ACCEL, PLANT_INPUTS, PLANT_OUTPUTS, index_of
from hilrt.rt.formats.ssfile import PlantFile
from hilrt.tools.design.platform import DAMPING_CONFIGS, Platform

N_DOF = 6
LEG_ROWS = index_of(PLANT_OUTPUTS, LEG_ACCEL)


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix: skew(a) @ b == a x b."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def jacobian(platform: Platform) -> np.ndarray:
    """H_p (6x6): column i is [tau_i; p_i x tau_i]; leg extension rates are H_p^T q'."""
    tau = platform.leg_units
    p = platform.top_joints_m
    return np.vstack([tau.T, np.cross(p, tau).T])


def point_map(r: np.ndarray) -> np.ndarray:
    """G (3x6): velocity of the point r (from P) relative to the base, G q' = v + omega x r."""
    return np.hstack([np.eye(3), -skew(r)])


def combined_com_m(platform: Platform) -> np.ndarray:
    """Centre of mass of top platform + payload, from P."""
    m1, m2 = platform.top_mass_kg, platform.payload_mass_kg
    return (m1 * platform.top_com_m + m2 * platform.payload_com_m) / (m1 + m2)


def _rigid_body(mass: float, inertia: np.ndarray, com: np.ndarray):
    """Task-space inertia about P and base coupling of one rigid body moving with the top."""
    G = point_map(com)
    S = np.hstack([np.zeros((3, 3)), np.eye(3)])
    M = mass * G.T @ G + S.T @ inertia @ S
    Mb = mass * G.T  # coupling: its CoM's absolute velocity is v_b + G q'
    return M, Mb


def _legs(platform: Platform):
    """Task-space inertia and base coupling of the six legs' two parts (small swing)."""
    M = np.zeros((6, 6))
    Mb = np.zeros((6, 3))
    L = platform.leg_length_m
    for p, tau in zip(platform.top_joints_m, platform.leg_units, strict=True):
        G = point_map(p)  # top joint's relative velocity
        P = np.eye(3) - np.outer(tau, tau)
        W = skew(tau) @ G / L  # leg angular velocity (no spin)
        Ud = (platform.lower_com_m / L) * P @ G
        Uu = (np.eye(3) - (platform.upper_com_m / L) * P) @ G
        It = platform.lower_inertia_kgm2[1] + platform.upper_inertia_kgm2[1]
        M += platform.lower_mass_kg * Ud.T @ Ud + platform.upper_mass_kg * Uu.T @ Uu
        M += It * W.T @ W
        Mb += platform.lower_mass_kg * Ud.T + platform.upper_mass_kg * Uu.T
    return M, Mb


def inertia_matrices(platform: Platform) -> tuple[np.ndarray, np.ndarray]:
    """(M, M_b): task-space inertia about P (6x6, SPD) and base-acceleration coupling (6x3)."""
    M1, B1 = _rigid_body(platform.top_mass_kg, platform.top_inertia_kgm2, platform.top_com_m)
    M2, B2 = _rigid_body(
        platform.payload_mass_kg, platform.payload_inertia_kgm2, platform.payload_com_m
    )
    M, Mb = M1 + M2, B1 + B2
    if platform.include_leg_inertia:
        Ml, Bl = _legs(platform)
        M, Mb = M + Ml, Mb + Bl
    return M, Mb


def plant_matrices(platform: Platform, leg_damping_n_s_per_m: float):
    """Continuous (A, B, C, D) with the inputs/outputs of rt.channels.PLANT_INPUTS/OUTPUTS."""
    H = jacobian(platform)
    M, Mb = inertia_matrices(platform)
    Minv = np.linalg.inv(M)
    Kq = H @ np.diag(platform.leg_stiffnesses) @ H.T
    Cq = leg_damping_n_s_per_m * H @ H.T
    # q'' = Minv(-Kq q - Cq q' - Mb a_b + w + H F) = Aq [q; q'] + Bq [a_b; w; F]
    Aq = np.hstack([-Minv @ Kq, -Minv @ Cq])
    Bq = np.hstack([-Minv @ Mb, Minv, Minv @ H])
    A = np.vstack([np.hstack([np.zeros((6, 6)), np.eye(6)]), Aq])
    B = np.vstack([np.zeros((6, 15)), Bq])
    base_in = np.hstack([np.eye(3), np.zeros((3, 12))])  # selects a_b from the inputs
    tau = platform.leg_units
    G = point_map(combined_com_m(platform))
    C_leg = H.T @ Aq
    D_leg = H.T @ Bq + tau @ base_in
    C_pay = G @ Aq
    D_pay = G @ Bq + base_in
    C_str = np.hstack([H.T, np.zeros((6, 6))])
    D_str = np.zeros((6, 15))
    C = np.vstack([C_leg, C_pay, C_str])
    D = np.vstack([D_leg, D_pay, D_str])
    # hilrt.platform/3 per-leg facts: leg i's force is g_i times the commanded one (its k_M
    # over the controller's), and its accelerometer reads s_i times the true acceleration.
    g = platform.actuator_gain
    B[:, FORCE_SLICE] *= g[None, :]
    D[:, FORCE_SLICE] *= g[None, :]
    C[LEG_ROWS] *= platform.accel_sensitivity[:, None]
    D[LEG_ROWS] *= platform.accel_sensitivity[:, None]
    return A, B, C, D


def build_plant(platform: Platform, damping: str, provenance: dict | None = None) -> PlantFile:
    """The hilrt.plant/1 of ``platform`` with leg damping configuration ``damping``."""
    if damping not in DAMPING_CONFIGS:
        raise ValueError(f"damping must be one of {DAMPING_CONFIGS}")
    c = platform.damping_n_s_per_m[damping]
    A, B, C, D = plant_matrices(platform, c)
    return PlantFile(
        A,
        B,
        C,
        D,
        PLANT_INPUTS,
        PLANT_OUTPUTS,
        name=f"stewart_{damping}",
        description=f"Linearized Stewart platform ({platform.name}), leg damping {c:g} N*s/m "
        f"('{damping}'), base translation + wrench + leg forces in; leg accels, payload accels, "
        "leg strokes out.",
        provenance=dict(
            provenance or {},
            damping=damping,
            leg_damping_n_s_per_m=c,
            force_constant_n_per_a=float(platform.force_constant_n_per_a),
        ),
    )


def vertical_frequency_closed_form_hz(platform: Platform) -> float:
    """sqrt(sum k_i sin^2(theta) / m) / 2 pi with m the moving mass (legs massless)."""
    s = platform.height_m / platform.leg_length_m
    kv = float(np.sum(platform.leg_stiffnesses)) * s * s
    return float(np.sqrt(kv / platform.moving_mass_kg) / (2 * np.pi))


def modal_frequencies_hz(A: np.ndarray) -> np.ndarray:
    """Undamped natural frequencies of the oscillatory modes, ascending."""
    ev = np.linalg.eigvals(A)
    return np.sort(np.abs(ev[ev.imag > 0])) / (2 * np.pi)


def for_controller_k_m(
    platform: Platform, plant: PlantFile, k_m_n_per_a: float
) -> tuple[Platform, PlantFile, float]:
    """``platform`` and ``plant`` as seen by a controller that converts force to current with
    ``k_m_n_per_a`` (its saturation's k_M), and the ratio r = platform k_M / controller k_M.

    A plant's leg-force inputs are the forces a controller with the platform's (mean) k_M
    commands; with another k_M each leg gives r times the commanded force (k_M,i / k_M,ctrl
    = r g_i). Both are returned with r folded into the leg-force gains (unchanged for r = 1).
    """
    import dataclasses

    r = platform.force_constant_n_per_a / float(k_m_n_per_a)
    if r == 1.0:
        return platform, plant, r
    B, D = plant.B.copy(), plant.D.copy()
    B[:, FORCE_SLICE] *= r
    D[:, FORCE_SLICE] *= r
    return (
        dataclasses.replace(
            platform, actuator_gain=platform.actuator_gain * r, force_constant_n_per_a=k_m_n_per_a
        ),
        dataclasses.replace(
            plant,
            B=B,
            D=D,
            provenance=dict(plant.provenance, force_constant_n_per_a=float(k_m_n_per_a)),
        ),
        r,
    )
