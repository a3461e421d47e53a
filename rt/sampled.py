"""The loop's timing model: exact ZOH discretization and the sampled closed loop.

Timing convention (the same as a DAQ that samples, computes, then writes):

* tick k samples the outputs ``y[k] = C x[k] + D [w[k]; u[k-1]]`` — the leg forces
  seen by the accelerometers at the sample instant are still the previous
  tick's, held by the DAC;
* the command ``u[k]`` is then held over [k, k+1), as is the exogenous input
  ``w[k]`` (base acceleration, wrench): ``x[k+1] = Ad x[k] + Bd [w[k]; u[k]]``
  with (Ad, Bd) the exact zero-order-hold discretization.

One definition for everyone: the simulated plant (``hilrt.drivers.sim.plant``) steps it,
the design checks (``hilrt.tools.design``) and the tests close the loop with
:func:`closed_loop` to predict what the loop will log.
"""

from __future__ import annotations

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
