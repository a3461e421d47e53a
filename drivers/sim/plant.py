"""Exact discrete replay of a continuous hilrt.plant/1 at the loop period.

The timing convention and the ZOH discretization are the loop's, defined once in
:mod:`hilrt.rt.core.sampled`; :class:`DiscretePlant` steps them tick by tick.
"""

from __future__ import annotations

import numpy as np

from hilrt.rt.core.sampled import N_EXOGENOUS, zoh
from hilrt.rt.formats.ssfile import PlantFile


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
        self.step_matrix = self._step
        """[Ad Bd], so that x[k+1] = step_matrix @ stacked (read only)."""
        self.next_state = self._xnext
        """The buffer :meth:`step` computes x[k+1] into before copying it to the state."""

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

    def stepper(self):
        """:meth:`step` as a function of no arguments with its buffers bound (two numpy
        calls, no attribute lookup; the same arithmetic), for the real-time path."""
        dot, copy, xw, x, xnext = self._step.dot, np.copyto, self._xw, self._x, self._xnext

        def step() -> None:
            dot(xw, out=xnext)
            copy(x, xnext)

        return step
