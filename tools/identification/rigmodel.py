"""The per-leg parameters a rig identification fits, on the Stewart model.

:class:`RigParameters` are what differs between legs and rigs: per-leg spring stiffness
(N/m), one viscous leg damping (N*s/m), the payload's centre of mass (m, from the top-joint
circle's centre), per-leg actuator gain ``g_j = k_M,j / k_M,nominal`` (the force the leg
gives per newton commanded) and per-leg accelerometer sensitivity ``s_i`` (measured /
true acceleration). :func:`rig_platform` puts them into a Platform (the hilrt.platform/3
per-leg fields), so the plant is hilrt.tools.design.stewart's, one model. Masses and geometry
stay the platform file's (a weighed payload: the mass cannot be told apart from k_M by
force-to-acceleration data, docs/identification.md).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from hilrt.rt.core.sampled import FORCE_SLICE, zoh
from hilrt.rt.formats.channels import (
    PAYLOAD_ACCEL,
    PLANT_INPUTS,
    PLANT_OUTPUTS,
    index_of,
)
from hilrt.rt.formats.ssfile import PlantFile
from hilrt.tools.design.freqresp import points, response
from hilrt.tools.design.platform import Platform
from hilrt.tools.design.stewart import LEG_ROWS, plant_matrices

PAYLOAD_ROWS = index_of(PLANT_OUTPUTS, PAYLOAD_ACCEL)
N_LEGS = 6


@dataclass(frozen=True)
class RigParameters:
    """Per-rig parameters (SI); see the module docstring."""

    stiffness_n_per_m: np.ndarray
    damping_n_s_per_m: float
    payload_com_m: np.ndarray
    actuator_gain: np.ndarray
    sensitivity: np.ndarray

    @classmethod
    def nominal(cls, platform: Platform, damping_n_s_per_m: float) -> RigParameters:
        """The platform file's values (its per-leg ones where it has them)."""
        return cls(
            platform.leg_stiffnesses,
            float(damping_n_s_per_m),
            np.array(platform.payload_com_m, dtype=float),
            np.array(platform.actuator_gain, dtype=float),
            np.array(platform.accel_sensitivity, dtype=float),
        )


def rig_platform(platform: Platform, p: RigParameters) -> Platform:
    """The platform with ``p``'s per-leg stiffness, actuator gains, sensitivities and
    payload centre of mass (the damping is an argument of the plant, not of the platform)."""
    return dataclasses.replace(
        platform,
        leg_stiffness_n_per_m=np.asarray(p.stiffness_n_per_m, dtype=float),
        payload_com_m=np.asarray(p.payload_com_m, dtype=float),
        actuator_gain=np.asarray(p.actuator_gain, dtype=float),
        accel_sensitivity=np.asarray(p.sensitivity, dtype=float),
    )


def rig_matrices(platform: Platform, p: RigParameters):
    """Continuous (A, B, C, D) in PLANT_INPUTS / PLANT_OUTPUTS order, gains folded in."""
    return plant_matrices(rig_platform(platform, p), p.damping_n_s_per_m)


def rig_plant(platform: Platform, p: RigParameters, name: str, provenance: dict) -> PlantFile:
    """The hilrt.plant/1 of the rig."""
    A, B, C, D = rig_matrices(platform, p)
    return PlantFile(
        A,
        B,
        C,
        D,
        PLANT_INPUTS,
        PLANT_OUTPUTS,
        name=name,
        description=f"Stewart platform ({platform.name}) with per-leg stiffness, actuator "
        f"gains and accelerometer sensitivities, leg damping {p.damping_n_s_per_m:.4g} N*s/m",
        provenance=provenance,
    )


def leg_frf(
    platform: Platform,
    p: RigParameters,
    f_hz: np.ndarray,
    period_s: float,
    base_dirs: np.ndarray,
    rows: slice = LEG_ROWS,
) -> np.ndarray:
    """Sampled FRF (n_f, n_rows, 6 + k) from [recorded leg force command u[k] (N); base
    acceleration along the k unit vectors ``base_dirs`` (3, k)] to the plant outputs
    ``rows`` (default the leg accelerometers; PAYLOAD_ROWS: the payload's), under the
    loop's timing (hilrt.rt.core.sampled: y[k] sees u[k-1] through D, w[k] directly)."""
    A, B, C, D = rig_matrices(platform, p)
    Bu = np.hstack([B[:, FORCE_SLICE], B[:, :3] @ base_dirs])
    Du = np.hstack([D[rows, FORCE_SLICE], D[rows, :3] @ base_dirs])
    Ad, Bd = zoh(A, Bu, period_s)
    z = points(f_hz, period_s)
    G = response(Ad, Bd, C[rows], np.zeros_like(Du), z)  # (n_rows, m, n_f)
    G = np.moveaxis(G, 2, 0)
    G[:, :, :N_LEGS] += Du[None, :, :N_LEGS] / z[:, None, None]
    G[:, :, N_LEGS:] += Du[None, :, N_LEGS:]
    return G
