"""The loop's timing model: exact ZOH discretization and the sampled closed loop.

Timing convention (the same as a DAQ that samples, computes, then writes):

* tick k samples the outputs ``y[k] = C x[k] + D [w[k]; u[k-1]]`` — the leg forces
  seen by the accelerometers at the sample instant are still the previous
  tick's, held by the DAC;
* the command ``u[k]`` is then held over [k, k+1), as is the exogenous input
  ``w[k]`` (base acceleration, wrench): ``x[k+1] = Ad x[k] + Bd [w[k]; u[k]]``
  with (Ad, Bd) the exact zero-order-hold discretization.

One definition for everyone: the simulated plant (``hilrt.drivers.sim.plant``) steps it,
the design checks (``hilrt.tools.design.pipeline``, ``hilrt.tools.design.margins``) and the
tests close the loop with :func:`closed_loop` to predict what the loop will log. The same function,
with its perturbation arguments, is the loop the robustness margins are computed on:
extra actuation latency (fractional ticks, exact), actuator and sensor gains.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg

from hilrt.rt.formats.channels import LEG_FORCE, PLANT_INPUTS, index_of
from hilrt.rt.formats.ssfile import ControllerFile, PlantFile

FORCE_SLICE = index_of(PLANT_INPUTS, LEG_FORCE)
N_EXOGENOUS = FORCE_SLICE.start
"""Plant inputs before the leg forces: base acceleration (3) and wrench (6)."""


def zoh(A: np.ndarray, B: np.ndarray, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretization via the block matrix exponential."""
    n, m = B.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n] = A
    block[:n, n:] = B
    e = scipy.linalg.expm(block * period_s)
    return e[:n, :n], e[:n, n:]


def delayed_zoh(
    A: np.ndarray, B: np.ndarray, period_s: float, delay_ticks: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Exact ZOH discretization with the input delayed by ``delay_ticks`` = m + f periods.

    The command u[j] is applied from (j + d) T on (the modified z-transform), so over
    [kT, kT + fT) the held input is u[k-m-1] and over [kT + fT, (k+1)T) it is u[k-m]::

        x[k+1] = Ad x[k] + B0 u[k-m] + B1 u[k-m-1]
        B0 = Gamma((1-f) T),  B1 = Gamma(T) - Gamma((1-f) T),  Gamma(t) = int_0^t e^(A s) ds B

    Returns (Ad, B0, B1, m). ``delay_ticks`` = 0 is the plain ZOH (B1 = 0).
    """
    if not (math.isfinite(delay_ticks) and delay_ticks >= 0.0):
        raise ValueError(f"delay_ticks must be finite and >= 0, got {delay_ticks!r}")
    m = math.floor(delay_ticks)
    f = delay_ticks - m
    Ad, gamma_t = zoh(A, B, period_s)
    if f == 0.0:
        return Ad, gamma_t, np.zeros_like(gamma_t), m
    _, gamma_new = zoh(A, B, (1.0 - f) * period_s)
    return Ad, gamma_new, gamma_t - gamma_new, m


def _gain(g, n: int) -> np.ndarray:
    """A per-channel gain: None (identity), a scalar, a vector of n, or an n x n matrix."""
    if g is None:
        return np.eye(n)
    g = np.asarray(g, dtype=float)
    if g.ndim == 0:
        return float(g) * np.eye(n)
    return np.diag(g) if g.ndim == 1 else g


def sampled_plant(plant: PlantFile, period_s: float, delay_ticks: float = 0.0, actuator_gain=None):
    """The plant as the loop sees it, sampled: (Aa, Bw, Bu, Ca, Dw).

    State xa = [x; h_1 .. h_(m+1)] with h_j = u[k-j] (the held commands);
    ``xa[k+1] = Aa xa + Bw w[k] + Bu u[k]``, all plant outputs at the sample instant
    ``Ca xa + Dw w[k]`` (no direct term from u[k]: the sample sees the held command).
    Applied leg forces are ``actuator_gain @ u`` (None = identity).
    """
    nu = len(LEG_FORCE)
    Ad, B0, B1, m = delayed_zoh(plant.A, plant.B, period_s, delay_ticks)
    Gu = _gain(actuator_gain, nu)
    n, nh = plant.n_states, (m + 1) * nu
    na = n + nh
    B_new, B_old = B0[:, FORCE_SLICE] @ Gu, B1[:, FORCE_SLICE] @ Gu
    Aa = np.zeros((na, na))
    Aa[:n, :n] = Ad
    Aa[:n, n + m * nu :] = B_old  # u[k-m-1] = h_(m+1)
    Bu = np.zeros((na, nu))
    if m == 0:
        Bu[:n] = B_new
    else:
        Aa[:n, n + (m - 1) * nu : n + m * nu] = B_new  # u[k-m] = h_m
    Bu[n : n + nu] = np.eye(nu)  # h_1[k+1] = u[k]
    for j in range(1, m + 1):  # h_(j+1)[k+1] = h_j[k]
        Aa[n + j * nu : n + (j + 1) * nu, n + (j - 1) * nu : n + j * nu] = np.eye(nu)
    # the exogenous inputs (base acceleration, wrench) are not delayed: held over the whole
    # period, Gamma(T) = B0 + B1 (B0 alone would scale them by about 1 - f)
    Bw = np.vstack([(B0 + B1)[:, :N_EXOGENOUS], np.zeros((nh, N_EXOGENOUS))])
    C, Du = plant.C, plant.D[:, FORCE_SLICE] @ Gu
    Ca = np.hstack([C, np.zeros((C.shape[0], m * nu)), Du])
    return Aa, Bw, Bu, Ca, plant.D[:, :N_EXOGENOUS]


def closed_loop(
    plant: PlantFile,
    controller: ControllerFile,
    *,
    delay_ticks: float = 0.0,
    actuator_gain=None,
    sensor_gain=None,
):
    """The sampled closed loop of ``plant`` and ``controller`` under the driver's timing.

    Returns a discrete python-control ``StateSpace`` with state
    [x_plant; u[k-1] .. u[k-m-1]; x_controller] (m = floor(delay_ticks); just u[k-1]
    without delay), input w (base accel, wrench) and outputs [plant outputs;
    commanded leg forces u[k]]. Stable iff all |eig| < 1. The loop is closed on the
    plant's six leg-acceleration outputs (its first six).

    Perturbations (defaults: the nominal loop): ``delay_ticks`` extra actuation latency
    in periods (fractional, exact: :func:`delayed_zoh`); ``actuator_gain`` applied
    force = actuator_gain @ u (k_M or amplifier error: scalar, 6-vector or 6x6);
    ``sensor_gain`` the controller sees sensor_gain @ y (accelerometer sensitivity).
    """
    import control

    ts = controller.sample_time_s
    nu = len(LEG_FORCE)
    Aa, Bw, Bu, Ca, Dw = sampled_plant(plant, ts, delay_ticks, actuator_gain)
    Gy = _gain(sensor_gain, nu)
    Cy, Dyw = Gy @ Ca[:nu], Gy @ Dw[:nu]
    Ak, Bk, Ck, Dk = controller.A, controller.B, controller.C, controller.D
    na, nk = Aa.shape[0], controller.n_states
    # u[k] = Ck xk + Dk (Cy xa + Dyw w);  xa+ = Aa xa + Bw w + Bu u;  xk+ = Ak xk + Bk y
    Ux, Uxk, Uw = Dk @ Cy, Ck, Dk @ Dyw
    A = np.block([[Aa + Bu @ Ux, Bu @ Uxk], [Bk @ Cy, Ak]])
    B = np.vstack([Bw + Bu @ Uw, Bk @ Dyw])
    Cout = np.vstack([np.hstack([Ca, np.zeros((Ca.shape[0], nk))]), np.hstack([Ux, Uxk])])
    Dout = np.vstack([Dw, Uw])
    assert A.shape == (na + nk, na + nk)
    names_in = [s.name for s in plant.inputs[:N_EXOGENOUS]]
    names_out = [s.name for s in plant.outputs] + [s.name for s in LEG_FORCE]
    return control.ss(A, B, Cout, Dout, ts, inputs=names_in, outputs=names_out)


def loop_at_plant_input(plant: PlantFile, controller: ControllerFile, delay_ticks: float = 0.0):
    """L = -K P_d: the loop broken at the commanded leg forces, negative-feedback form.

    P_d is :func:`sampled_plant` from u[k] to the leg accelerations; (I + L)^-1 is the
    input sensitivity of :func:`closed_loop`. A discrete ``StateSpace``, 6 in, 6 out.
    """
    import control

    ts = controller.sample_time_s
    nu = len(LEG_FORCE)
    Aa, _, Bu, Ca, _ = sampled_plant(plant, ts, delay_ticks)
    P = control.ss(Aa, Bu, Ca[:nu], np.zeros((nu, nu)), ts)
    K = control.ss(controller.A, controller.B, controller.C, controller.D, ts)
    return -(K * P)
