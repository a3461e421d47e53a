"""DiscreteController and Amplifier against scipy.signal.dlsim and plain numpy."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
import scipy.signal
from loop_support import CONTROLLER_5KHZ

import hilrt.rt.core.controller as controller_module
from hilrt.rt.core.controller import Amplifier, DiscreteController
from hilrt.rt.errors import InputError
from hilrt.rt.formats.channels import CONTROLLER_INPUTS, CONTROLLER_OUTPUTS
from hilrt.rt.formats.ssfile import ControllerFile, load_controller

PERIOD_NS = 200_000


@pytest.fixture(scope="module")
def cf() -> ControllerFile:
    return load_controller(CONTROLLER_5KHZ)


def _run(ctrl: DiscreteController, y: np.ndarray) -> np.ndarray:
    out = np.zeros((len(y), 6))
    u = np.zeros(6)
    for k in range(len(y)):
        ctrl.step(y[k], u)
        out[k] = u
    return out


def test_steps_equal_dlsim_of_the_file(cf):
    rng = np.random.default_rng(7)
    y = rng.normal(0.0, 1.0, (3000, 6))
    ctrl = DiscreteController(cf, PERIOD_NS)
    got = _run(ctrl, y)
    _, want, x = scipy.signal.dlsim((cf.A, cf.B, cf.C, cf.D, cf.sample_time_s), y)
    assert np.abs(want).max() > 0.1
    assert np.abs(got - want).max() <= 1e-10
    # the state after 3000 steps is x[3000] = A x[2999] + B y[2999]
    x_next = cf.A @ x[-1] + cf.B @ y[-1]
    assert np.abs(ctrl.state - x_next).max() <= 1e-10


def test_reset_restarts_from_zero_or_a_given_state(cf):
    rng = np.random.default_rng(1)
    y = rng.normal(size=(50, 6))
    ctrl = DiscreteController(cf, PERIOD_NS)
    first = _run(ctrl, y)
    ctrl.reset()
    assert not ctrl.state.any()
    assert np.array_equal(_run(ctrl, y), first)
    x0 = rng.normal(size=cf.n_states)
    ctrl.reset(x0)
    _, want, _ = scipy.signal.dlsim((cf.A, cf.B, cf.C, cf.D, cf.sample_time_s), y, x0=x0)
    assert np.abs(_run(ctrl, y) - want).max() <= 1e-10


def test_static_gain_controller_without_states():
    D = np.diag([1.0, -2.0, 3.0, 0.5, 0.0, -1.0])
    cf = ControllerFile(
        np.zeros((0, 0)),
        np.zeros((0, 6)),
        np.zeros((6, 0)),
        D,
        CONTROLLER_INPUTS,
        CONTROLLER_OUTPUTS,
        sample_time_s=2e-4,
    )
    ctrl = DiscreteController(cf, PERIOD_NS)
    y = np.arange(12.0).reshape(2, 6)
    assert np.array_equal(_run(ctrl, y), y @ D.T)


def test_sample_time_must_match_the_loop_period(cf):
    with pytest.raises(InputError) as e:
        DiscreteController(cf, 250_000, "k.yaml")
    assert str(e.value).startswith("k.yaml: sample_time_s: controller sample time 0.0002 s")
    DiscreteController(cf, PERIOD_NS)  # exactly 1/5000 s: accepted


def test_steps_keep_no_memory(cf):
    """2000 steps leave no memory held by rt/core/controller.py (a leak check; transient
    views are not measured)."""
    ctrl = DiscreteController(cf, PERIOD_NS)
    amp = Amplifier(4.95, 0.42)
    y, u, i = np.ones(6), np.zeros(6), np.zeros(6)
    for _ in range(10):  # warm up
        ctrl.step(y, u)
        amp.convert(u, i)
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    for _ in range(2000):
        ctrl.step(y, u)
        amp.convert(u, i)
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    # memory attributed to rt/core/controller.py's lines (numpy's C allocations included),
    # not to whatever else this test process runs meanwhile
    only = [tracemalloc.Filter(True, controller_module.__file__)]
    diff = after.filter_traces(only).compare_to(before.filter_traces(only), "lineno")
    grown = sum(s.size_diff for s in diff if s.size_diff > 0)
    assert grown == 0, f"{grown} bytes kept by 2000 steps: {diff[:3]}"


def test_bumpless_state_reproduces_the_current_output(cf):
    rng = np.random.default_rng(3)
    y, u_now = rng.normal(size=6), rng.normal(size=6)
    ctrl = DiscreteController(cf, PERIOD_NS)
    x0 = ctrl.bumpless_state(y, u_now)
    assert np.abs(cf.C @ x0 + cf.D @ y - u_now).max() <= 1e-9  # C is 6x21, full row rank


# ---------------------------------------------------------------- amplifier


def test_amplifier_clips_per_leg_and_counts():
    amp = Amplifier(4.95, 0.42)
    rng = np.random.default_rng(5)
    forces = rng.normal(0.0, 2.5, (500, 6))
    cur = np.zeros(6)
    masks = []
    for f in forces:
        masks.append(amp.convert(f, cur))
        want = np.clip(f / 4.95, -0.42, 0.42)
        assert np.abs(cur - want).max() <= 1e-15
    over = np.abs(forces / 4.95) > 0.42
    assert over.any() and not over.all()
    assert np.array_equal(masks, (over * (1 << np.arange(6))).sum(axis=1))
    assert np.array_equal(amp.saturations, over.sum(axis=0))


def test_amplifier_at_the_limit_is_not_saturated():
    amp = Amplifier(2.0, 0.5)
    cur = np.zeros(6)
    assert amp.convert(np.full(6, 1.0), cur) == 0 and np.all(cur == 0.5)
    assert amp.convert(np.r_[np.full(5, 1.0), -1.0000001], cur) == 1 << 5
    assert cur[5] == -0.5
