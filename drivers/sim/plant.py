"""Exact discrete replay of a continuous hilrt.plant/1 at the loop period.

Timing convention (the same as a DAQ that samples, computes, then writes):

* tick k samples the outputs ``y[k] = C x[k] + D [w[k]; u[k-1]]`` — the leg forces
  seen by the accelerometers at the sample instant are still the previous
  tick's, held by the DAC;
* the command ``u[k]`` is then held over [k, k+1), as is the exogenous input
  ``w[k]`` (base acceleration, wrench): ``x[k+1] = Ad x[k] + Bd [w[k]; u[k]]``
  with (Ad, Bd) the exact zero-order-hold discretization.

:func:`closed_loop` builds the LTI system this convention gives with a discrete
controller, for stability checks and for predicting what the loop will log.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from hilrt.rt.channels import LEG_FORCE, PLANT_INPUTS, index_of
from hilrt.rt.ssfile import ControllerFile, PlantFile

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


class DiscretePlant:
    """A plant file stepped exactly at ``period_s`` (see module docstring).

    One matrix product per call: ``sample`` and ``advance`` each do a single
    ``np.dot`` into preallocated buffers, so the real-time path never allocates.
    """

    def __init__(self, plant: PlantFile, period_s: float):
        self.plant = plant
        self.period_s = float(period_s)
        n = plant.n_states
        n_in = plant.B.shape[1]
        self.n_states = n
        Ad, Bd = zoh(plant.A, plant.B, self.period_s)
        self._step = np.hstack([Ad, Bd])  # x[k+1] = [Ad Bd] [x; w; u]
        self._out = np.hstack([plant.C, plant.D])  # y = [C D] [x; w; u_held]
        self._xw = np.zeros(n + n_in)  # [x; w; u]
        self._x = self._xw[:n]
        self._w = self._xw[n : n + N_EXOGENOUS]
        self._u = self._xw[n + N_EXOGENOUS :]
        self._xnext = np.zeros(n)
        self.outputs = np.zeros(plant.C.shape[0])
        """y[k] after :meth:`sample`, in the plant file's output order."""
        # Public views for callers that fuse their own products (the sim driver):
        self.stacked = self._xw
        """[x; w; u_held], the vector both products multiply (read only)."""
        self.output_matrix = self._out
        """[C D], so that y = output_matrix @ stacked (read only)."""
        self.exogenous = self._w
        """w (base accel, wrench), writable in place instead of :meth:`sample`."""
        self.force_n = self._u
        """Held leg forces u in N, writable in place, then :meth:`step`."""

    def reset(self) -> None:
        """Plant at rest, no force held."""
        self._xw[:] = 0.0

    @property
    def state(self) -> np.ndarray:
        return self._x

    def sample(self, exogenous: np.ndarray) -> np.ndarray:
        """Set w[k] (base accel x,y,z in m/s^2, then wrench) and compute y[k]."""
        self._w[:] = exogenous
        np.dot(self._out, self._xw, out=self.outputs)
        return self.outputs

    def advance(self, leg_force_n: np.ndarray) -> None:
        """Hold u[k] (leg forces in N) over the period and step the state to k+1."""
        self._u[:] = leg_force_n
        self.step()

    def step(self) -> None:
        """Step the state to k+1 with the forces already in :attr:`force_n` (as ``advance``)."""
        np.dot(self._step, self._xw, out=self._xnext)
        self._x[:] = self._xnext


def closed_loop(plant: PlantFile, controller: ControllerFile):
    """The sampled closed loop of ``plant`` and ``controller`` under the driver's timing.

    Returns a discrete python-control ``StateSpace`` with state
    [x_plant; u_prev; x_controller], input w (base accel, wrench) and outputs
    [plant outputs; leg forces u[k]]. Stable iff all |eig| < 1. The loop is closed
    on the plant's six leg-acceleration outputs (its first six).
    """
    import control

    ts = controller.sample_time_s
    Ad, Bd = zoh(plant.A, plant.B, ts)
    n, nk, nu = plant.n_states, controller.n_states, len(LEG_FORCE)
    Bw, Bu = Bd[:, :N_EXOGENOUS], Bd[:, FORCE_SLICE]
    C, Dw, Du = plant.C, plant.D[:, :N_EXOGENOUS], plant.D[:, FORCE_SLICE]
    Cy, Dyw, Dyu = C[:nu], Dw[:nu], Du[:nu]
    Ak, Bk, Ck, Dk = controller.A, controller.B, controller.C, controller.D
    # y[k] = Cy x + Dyw w + Dyu up;   u[k] = Ck xk + Dk y[k]
    # x+ = Ad x + Bw w + Bu u;  up+ = u;  xk+ = Ak xk + Bk y
    Ux = Dk @ Cy
    Uup = Dk @ Dyu
    Uxk = Ck
    Uw = Dk @ Dyw
    A = np.block(
        [
            [Ad + Bu @ Ux, Bu @ Uup, Bu @ Uxk],
            [Ux, Uup, Uxk],
            [Bk @ Cy, Bk @ Dyu, Ak],
        ]
    )
    B = np.vstack([Bw + Bu @ Uw, Uw, Bk @ Dyw])
    Cout = np.vstack([np.hstack([C, Du, np.zeros((C.shape[0], nk))]), np.hstack([Ux, Uup, Uxk])])
    Dout = np.vstack([Dw, Uw])
    assert A.shape == (n + nu + nk, n + nu + nk)
    names_in = [s.name for s in plant.inputs[:N_EXOGENOUS]]
    names_out = [s.name for s in plant.outputs] + [s.name for s in LEG_FORCE]
    return control.ss(A, B, Cout, Dout, ts, inputs=names_in, outputs=names_out)
