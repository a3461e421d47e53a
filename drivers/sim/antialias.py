"""An analog anti-alias filter in front of the ADC, folded into the continuous plant.

A real DAQ channel low-passes the accelerometer signal before it is sampled (signal
conditioner or ADC front end). Here each measured channel (legs and payload, the first
:data:`N_FILTERED` plant outputs) passes a Butterworth low-pass of ``order`` with its
-3 dB point at ``cutoff_hz``; the filter's states are appended to the plant's, so the
loop's exact ZOH discretisation (:mod:`hilrt.rt.core.sampled`) samples the *filtered* signal
exactly, with no per-tick cost beyond the larger state vector. The stroke outputs and
the base reference channels (the excitation itself) are not filtered.

For each filtered output ``y_i = C_i x + D_i u`` and the filter ``(Af, bf, cf, df)``:

    xf_i' = Af xf_i + bf (C_i x + D_i u),    z_i = cf xf_i + df (C_i x + D_i u)

so the augmented plant's transfer to ``z_i`` is ``G_i(s) * H(s)`` exactly.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy import signal

from hilrt.rt.formats.channels import LEG_ACCEL, PAYLOAD_ACCEL
from hilrt.rt.formats.ssfile import PlantFile

N_FILTERED = len(LEG_ACCEL) + len(PAYLOAD_ACCEL)
"""Plant outputs behind the filter: 6 leg + 3 payload accelerations (plant output order)."""
MAX_ORDER = 8


def butterworth_ss(cutoff_hz: float, order: int) -> tuple[np.ndarray, ...]:
    """Analog Butterworth low-pass (A, b, c, d) with unit DC gain, -3 dB at ``cutoff_hz``."""
    z, p, k = signal.butter(order, 2.0 * math.pi * cutoff_hz, analog=True, output="zpk")
    A, b, c, d = signal.zpk2ss(z, p, k)
    return A, b[:, 0], c[0], float(d[0, 0])


def with_anti_alias(plant: PlantFile, cutoff_hz: float, order: int) -> PlantFile:
    """``plant`` with the filter on its first :data:`N_FILTERED` outputs (module docstring)."""
    Af, bf, cf, df = butterworth_ss(cutoff_hz, order)
    n, nf = plant.n_states, Af.shape[0]
    m = N_FILTERED
    C_sel, D_sel = plant.C[:m], plant.D[:m]
    A = np.zeros((n + m * nf, n + m * nf))
    A[:n, :n] = plant.A
    B = np.vstack([plant.B, np.zeros((m * nf, plant.B.shape[1]))])
    C = np.hstack([plant.C, np.zeros((plant.C.shape[0], m * nf))])
    D = plant.D.copy()
    for i in range(m):
        rows = slice(n + i * nf, n + (i + 1) * nf)
        A[rows, rows] = Af
        A[rows, :n] = np.outer(bf, C_sel[i])
        B[rows] = np.outer(bf, D_sel[i])
        C[i, :n] = df * C_sel[i]
        C[i, rows] = cf
        D[i] = df * D_sel[i]
    return dataclasses.replace(
        plant,
        A=A,
        B=B,
        C=C,
        D=D,
        name=f"{plant.name} + anti-alias {cutoff_hz:g} Hz order {order}",
    )


__all__ = ["MAX_ORDER", "N_FILTERED", "butterworth_ss", "with_anti_alias"]
