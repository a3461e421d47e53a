"""The simulated DAQ driver: exact plant replay, lifecycle, noise, faults, bad configs.

The reference numbers come from independent computations: python-control's
continuous frequency response (with the exact sampled-data aliasing sum for the
zero-order-held input), scipy's cont2discrete + dlsim, and closed-form statistics.
"""

from __future__ import annotations

import collections
import math
import sys
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
import scipy.signal

from hilrt.drivers.sim import SimDriver
from hilrt.drivers.sim.plant import DiscretePlant
from hilrt.rt.driver.interface import (
    N_READING,
    Command,
    DaqDriver,
    DriverContext,
    DriverState,
    LifecycleError,
    Reading,
)
from hilrt.rt.driver.registry import driver_class
from hilrt.rt.errors import InputError
from hilrt.rt.formats.channels import PLANT_INPUTS, PLANT_OUTPUTS, READING_CHANNELS
from hilrt.rt.formats.ssfile import PlantFile, load_plant, save_plant, to_statespace
from hilrt.rt.paths import PLANTS_DIR

PERIOD_NS = 200_000  # 5 kHz
T = PERIOD_NS * 1e-9
K_M = 7.5  # N/A
STEWART = PLANTS_DIR / "stewart_undamped.yaml"

IN = {s.name: i for i, s in enumerate(PLANT_INPUTS)}
OUT = {s.name: i for i, s in enumerate(PLANT_OUTPUTS)}
CH = {s.name: i for i, s in enumerate(READING_CHANNELS)}
CONTEXT = DriverContext(period_ns=PERIOD_NS, source="run.yaml")
MISSING = object()
"""A config value meaning: leave the key out."""


def mass_spring_plant(m=2.0, fn_hz=(8.0, 9.0, 10.0), zeta=0.1) -> PlantFile:
    """A payload of mass m on springs in x, y, z (natural frequencies fn_hz, damping zeta)
    above a moving base; six tilted legs push along unit vectors e_i.

    State [r; dr/dt] with r the payload position relative to the base (m).
    """
    ang = np.arange(6) * np.pi / 3
    E = np.array([[0.5 * np.cos(a), 0.5 * np.sin(a), math.sqrt(0.75)] for a in ang]).T  # 3x6
    w = 2 * np.pi * np.array(fn_hz)
    K, Cd = np.diag(m * w**2), np.diag(2 * zeta * m * w)
    eye, zero = np.eye(3), np.zeros((3, 3))
    A = np.block([[zero, eye], [-K / m, -Cd / m]])
    B = np.zeros((6, 15))
    B[3:, 0:3] = -eye  # base acceleration
    B[3:, 3:6] = eye / m  # wrench forces (moments do nothing here)
    B[3:, 9:15] = E / m  # leg forces
    Cp = np.hstack([-K / m, -Cd / m])  # absolute payload acceleration
    Dp = np.zeros((3, 15))
    Dp[:, 3:6] = eye / m
    Dp[:, 9:15] = E / m
    C = np.vstack([E.T @ Cp, Cp, np.hstack([E.T, np.zeros((6, 3))])])
    D = np.vstack([E.T @ Dp, Dp, np.zeros((6, 15))])
    return PlantFile(A, B, C, D, PLANT_INPUTS, PLANT_OUTPUTS, name="mass-spring test plant")


PLANT = mass_spring_plant()


def plants():
    out = [pytest.param(PLANT, id="mass_spring")]
    if STEWART.is_file():
        out.append(pytest.param(STEWART, id="stewart_undamped"))
    return out


def make_driver(**cfg) -> SimDriver:
    """An unconfigured driver on the mass-spring plant; ``configure(CONTEXT)`` next."""
    cfg.setdefault("plant", PLANT)
    cfg.setdefault("force_constant_n_per_a", K_M)
    return SimDriver(cfg)


def step(driver: SimDriver, reading: Reading, command: Command) -> None:
    """One tick: read then write, with the driver's own tick index and the tick clock."""
    k, t_ns = driver.tick, driver.context.clock_ns()
    driver.read(reading, k, t_ns)
    driver.write(command, k, t_ns)


def run(driver: SimDriver, n: int, currents: np.ndarray | None = None):
    """Drive ``n`` ticks; returns readings (n, 12), valid (n, 12), excitation, timestamps."""
    reading, command = Reading(), Command()
    vals = np.zeros((n, N_READING))
    valid = np.zeros((n, N_READING), dtype=bool)
    exc = np.zeros(n)
    ts = np.zeros(n, dtype=np.int64)
    for k in range(n):
        t_ns = driver.context.clock_ns()
        driver.read(reading, k, t_ns)
        vals[k], valid[k], exc[k], ts[k] = (
            reading.values,
            reading.valid,
            reading.excitation_mps2,
            reading.timestamp_ns,
        )
        if currents is not None:
            command.enable = True
            command.current_a[:] = currents[k]
        driver.write(command, k, t_ns)
    return vals, valid, exc, ts


def sine_fit(y: np.ndarray, omega_t: np.ndarray) -> complex:
    """Complex amplitude H of y = Im(H e^{j omega t}) (least squares)."""
    X = np.c_[np.cos(omega_t), np.sin(omega_t)]
    a, b = np.linalg.lstsq(X, y, rcond=None)[0]
    return complex(b, a)


def sampled_response(sys, omega: float, n_alias: int = 20000) -> np.ndarray:
    """Exact steady-state phasors y[k]/w[k] of a continuous strictly proper path driven by
    the zero-order hold of a sampled sine and sampled at the ticks: the aliasing sum
    (1 - e^{-j w T}) sum_n Hc(j W_n) / (j W_n T), W_n = w + n 2 pi / T. Shape (nout, nin)."""
    n = np.arange(-n_alias, n_alias + 1)
    Om = omega + n * 2 * np.pi / T
    H = np.asarray(sys(1j * Om)).reshape(sys.noutputs, sys.ninputs, len(Om))
    return (1 - np.exp(-1j * omega * T)) * np.sum(H / (1j * Om * T), axis=-1)


# ---------------------------------------------------------------- DiscretePlant exactness


def test_one_tick_matches_cont2discrete_and_dlsim():
    rng = np.random.default_rng(3)
    n = 300
    w = rng.normal(size=(n, 9))
    u = rng.normal(size=(n, 6)) * 3.0
    dp = DiscretePlant(PLANT, T)
    y = np.zeros((n, 15))
    x = np.zeros((n, PLANT.n_states))
    for k in range(n):
        x[k] = dp.state
        y[k] = dp.sample(w[k])
        dp.advance(u[k])
    Ad, Bd, C, D, _ = scipy.signal.cont2discrete((PLANT.A, PLANT.B, PLANT.C, PLANT.D), T, "zoh")
    v = np.hstack([w, u])  # the state sees [w[k]; u[k]] held over [k, k+1)
    _, _, x_ref = scipy.signal.dlsim((Ad, Bd, C, D, T), v)
    u_prev = np.vstack([np.zeros(6), u[:-1]])  # the outputs see the force held since k-1
    y_ref = x_ref @ C.T + np.hstack([w, u_prev]) @ D.T
    np.testing.assert_allclose(x, x_ref, rtol=0, atol=1e-12 * np.max(np.abs(x_ref)))
    np.testing.assert_allclose(y, y_ref, rtol=0, atol=1e-12 * np.max(np.abs(y_ref)))


def test_sine_steady_state_equals_continuous_frequency_response():
    f = 20.0
    omega = 2 * np.pi * f
    sys = to_statespace(PLANT)
    outs = [OUT["payload_accel_z"], OUT["leg1_accel"], OUT["leg4_accel"], OUT["leg6_stroke"]]
    sub = sys[outs, [IN["base_accel_z"]]]
    assert np.all(sub.D == 0)  # strictly proper path: the aliasing sum below is exact
    dp = DiscretePlant(PLANT, T)
    n = 25000  # 5 s: the transient (tau = 0.16 s) has decayed below 1e-13
    y = np.zeros((n, len(outs)))
    w, zero = np.zeros(9), np.zeros(6)
    for k in range(n):
        w[2] = math.sin(omega * k * T)
        y[k] = dp.sample(w)[outs]
        dp.advance(zero)
    k = np.arange(n - 2500, n)  # the last 0.5 s: 10 whole periods
    measured = np.array([sine_fit(y[k, j], omega * k * T) for j in range(len(outs))])
    exact = sampled_response(sub, omega)[:, 0]
    np.testing.assert_allclose(measured, exact, rtol=1e-8)
    # against the continuous response itself: the hold costs sinc(wT/2) and a
    # half-period delay, and nothing else above the aliasing level
    hc = np.asarray(sub(1j * omega))[:, 0]
    zoh = np.sinc(omega * T / 2 / np.pi) * np.exp(-1j * omega * T / 2)
    np.testing.assert_allclose(measured / (hc * zoh), 1.0, atol=2e-5)
    assert np.all(np.abs(measured / hc - 1) > 1e-2)  # the half-period delay is real


# ---------------------------------------------------------------- the driver


def test_registered_as_sim():
    assert driver_class("sim") is SimDriver


def test_fixed_sine_payload_amplitude_from_frequency_response():
    f, amp = 20.0, 0.5
    omega = 2 * np.pi * f
    drv = make_driver(
        excitation={"type": "sine", "frequency_hz": f, "amplitude_mps2": amp}, t0_ns=10**12
    )
    drv.configure(CONTEXT)
    drv.activate()
    n = 25000
    vals, valid, exc, ts = run(drv, n)
    drv.deactivate()
    drv.close()
    t = np.arange(n) * T
    base = amp * np.sin(omega * t)
    np.testing.assert_allclose(vals[1000:, CH["base_accel_z"]], base[1000:], atol=1e-12)
    np.testing.assert_allclose(exc, vals[:, CH["base_accel_z"]], atol=0)
    assert np.all(vals[:, [CH["base_accel_x"], CH["base_accel_y"]]] == 0)
    assert np.all(valid)
    np.testing.assert_array_equal(ts, 10**12 + np.arange(n) * PERIOD_NS)
    k = np.arange(n - 2500, n)
    z = sine_fit(vals[k, CH["payload_accel_z"]], omega * k * T)
    sub = to_statespace(PLANT)[[OUT["payload_accel_z"]], [IN["base_accel_z"]]]
    expected = amp * abs(sampled_response(sub, omega)[0, 0])
    assert abs(z) == pytest.approx(expected, rel=1e-8)
    # and within the hold's sinc loss of the continuous transmissibility (D = 0, undamped
    # textbook formula with zeta: |1 + 2 j zeta r| / |1 - r^2 + 2 j zeta r|)
    r, zeta = f / 10.0, 0.1
    trans = abs(1 + 2j * zeta * r) / abs(1 - r**2 + 2j * zeta * r)
    assert abs(z) == pytest.approx(amp * trans, rel=1e-4)
    assert max(abs(sine_fit(vals[k, CH[c]], omega * k * T)) for c in ("payload_accel_x",)) < 1e-12


@pytest.mark.parametrize("plant", plants())
def test_driver_matches_independent_simulation(plant, tmp_path):
    """Sweep excitation plus random enabled currents: every reading equals a dlsim run."""
    if isinstance(plant, Path):
        plant_file = load_plant(plant)
    else:
        plant_file = plant
        plant = tmp_path / "plant.yaml"
        save_plant(plant_file, plant)
    n = 4000
    rng = np.random.default_rng(11)
    currents = rng.normal(scale=0.1, size=(n, 6))
    drv = SimDriver(
        {
            "plant": plant.name,
            "force_constant_n_per_a": K_M,
            "excitation": {"type": "sweep", "f0_hz": 5, "f1_hz": 200, "duration_s": 0.8},
            "block_ticks": 333,
        }
    )
    drv.configure(
        DriverContext(period_ns=PERIOD_NS, source=str(tmp_path / "run.yaml"), base_dir=plant.parent)
    )
    drv.activate()
    vals, _, exc, _ = run(drv, n, currents)
    base = drv.excitation.generate(n)
    Ad, Bd, C, D, _ = scipy.signal.cont2discrete(
        (plant_file.A, plant_file.B, plant_file.C, plant_file.D), T, "zoh"
    )
    w = np.hstack([base, np.zeros((n, 6))])
    u = currents * K_M
    _, _, x = scipy.signal.dlsim((Ad, Bd, C, D, T), np.hstack([w, u]))
    u_prev = np.vstack([np.zeros(6), u[:-1]])
    y = x @ C.T + np.hstack([w, u_prev]) @ D.T
    ref = np.hstack([y[:, :9], base])
    np.testing.assert_allclose(vals, ref, rtol=0, atol=1e-10 * np.max(np.abs(ref)))
    np.testing.assert_array_equal(exc, base[:, 2])
    more = run(drv, 700)[2]  # generate() used a copy: the driver's own stream goes on
    np.testing.assert_array_equal(more, drv.excitation.generate(n + 700)[n:, 2])
    d = drv.describe()
    assert d["plant_sha256"] and d["plant_name"] == plant_file.name
    assert d["excitation_type"] == "sweep" and "sweep log 5-200 Hz" in d["excitation"]


def test_disabled_command_and_deactivate_give_zero_force():
    drv = make_driver(excitation={"type": "none"})
    drv.configure(CONTEXT)
    drv.activate()
    r, c = Reading(), Command()
    c.current_a[:] = 0.3
    c.enable = False
    for _ in range(50):
        step(drv, r, c)
    assert np.all(r.values == 0)  # at rest: no excitation, no force
    r.valid[:] = False  # whatever the loop did with the flags, the driver sets them
    step(drv, r, c)
    assert np.all(r.valid)
    c.enable = True
    for _ in range(50):
        step(drv, r, c)
    assert np.max(np.abs(r.payload_accel_mps2)) > 0.1  # the force moved it
    drv.deactivate()
    assert np.all(drv.plant.force_n == 0)
    drv.read(r, drv.tick, 0)  # reading stays allowed while inactive
    with pytest.raises(LifecycleError):
        drv.write(c, drv.tick, 0)  # an enabled command after deactivate is refused
    assert np.all(drv.plant.force_n == 0)  # and the plant still holds 0 N
    drv.read(r, drv.tick, 0)
    assert np.all(drv.plant.force_n == 0)
    drv.deactivate()  # twice is fine
    drv.close()
    SimDriver({"plant": PLANT, "force_constant_n_per_a": 1.0}).deactivate()  # never configured


def test_activate_restarts_the_run_deterministically():
    cfg = {
        "excitation": {"type": "random"},
        "sensor_noise": {"legs_rms_mps2": 0.01, "quantization_step_mps2": 0.001},
        "seed": 5,
    }
    drv = make_driver(**cfg)
    drv.configure(CONTEXT)
    drv.activate()
    first = run(drv, 3000)[0]
    drv.deactivate()
    drv.activate()
    again = run(drv, 3000)[0]
    np.testing.assert_array_equal(first, again)
    other = make_driver(**cfg)
    other.configure(CONTEXT)
    other.activate()
    np.testing.assert_array_equal(run(other, 3000)[0], first)
    cfg["seed"] = 6
    diff = make_driver(**cfg)
    diff.configure(CONTEXT)
    diff.activate()
    assert np.max(np.abs(run(diff, 3000)[0] - first)) > 0.01


def test_sensor_noise_statistics_and_independence_from_excitation():
    rms = {"legs_rms_mps2": 0.01, "payload_rms_mps2": 0.02, "base_rms_mps2": 0.03}
    quiet = make_driver(excitation={"type": "none"}, sensor_noise=rms, seed=1)
    quiet.configure(CONTEXT)
    quiet.activate()
    noise = run(quiet, 20000)[0]  # plant at rest: the readings are the noise
    for sl, want in ((slice(0, 6), 0.01), (slice(6, 9), 0.02), (slice(9, 12), 0.03)):
        got = noise[:, sl]
        assert np.sqrt(np.mean(got**2, axis=0)) == pytest.approx(np.full(got.shape[1], want), 0.03)
        assert np.all(np.abs(np.mean(got, axis=0)) < 4 * want / math.sqrt(20000))
    corr = np.corrcoef(noise.T)
    assert np.max(np.abs(corr - np.eye(N_READING))) < 0.05  # independent channels
    # the excitation is the same with and without noise (separate seeded streams)
    a = make_driver(excitation={"type": "random"}, seed=1)
    b = make_driver(excitation={"type": "random"}, sensor_noise=rms, seed=1)
    for d in (a, b):
        d.configure(CONTEXT)
        d.activate()
    ra, rb = run(a, 2000), run(b, 2000)
    np.testing.assert_array_equal(ra[2], rb[2])
    added = rb[0] - ra[0]  # the noise alone, on top of identical plant readings
    assert np.std(added) == pytest.approx(
        math.sqrt((6 * 0.01**2 + 3 * 0.02**2 + 3 * 0.03**2) / 12), rel=0.05
    )


def test_quantization_step_and_error_statistics():
    q = 0.004
    noise = {"legs_rms_mps2": 0.05, "payload_rms_mps2": 0.05, "base_rms_mps2": 0.05}
    raw = make_driver(excitation={"type": "sine", "frequency_hz": 30}, sensor_noise=noise, seed=2)
    quant = make_driver(
        excitation={"type": "sine", "frequency_hz": 30},
        sensor_noise={**noise, "quantization_step_mps2": q},
        seed=2,
    )
    for d in (raw, quant):
        d.configure(CONTEXT)
        d.activate()
    vr, vq = run(raw, 10000)[0], run(quant, 10000)[0]
    steps = vq / q
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-9)
    err = vq - vr
    assert np.max(np.abs(err)) <= q / 2 * (1 + 1e-9)
    assert np.sqrt(np.mean(err**2)) == pytest.approx(q / math.sqrt(12), rel=0.03)
    assert abs(np.mean(err)) < 0.02 * q


def test_fault_injection_stale_and_nan():
    faults = [
        {"at_s": 0.2, "channel": "payload_accel_z", "kind": "nan", "duration_s": 0.01},
        {"at_s": 0.3, "channel": 0, "kind": "stale", "duration_s": 0.004},
    ]
    drv = make_driver(excitation={"type": "sine", "frequency_hz": 20}, faults=faults)
    ref = make_driver(excitation={"type": "sine", "frequency_hz": 20})
    for d in (drv, ref):
        d.configure(CONTEXT)
        d.activate()
    n = 2000
    vals, valid, _, _ = run(drv, n)
    good = run(ref, n)[0]
    k_nan = np.arange(1000, 1050)
    k_stale = np.arange(1500, 1520)
    jz = CH["payload_accel_z"]
    assert np.all(np.isnan(vals[k_nan, jz])) and np.all(valid[k_nan, jz])
    assert np.all(vals[k_stale, 0] == good[1499, 0])  # frozen at the last fresh sample
    assert not np.any(valid[k_stale, 0])
    bad = np.zeros((n, N_READING), dtype=bool)
    bad[k_nan, jz] = True
    bad[k_stale, 0] = True
    np.testing.assert_array_equal(vals[~bad], good[~bad])  # everything else untouched
    expected_valid = np.ones((n, N_READING), dtype=bool)
    expected_valid[k_stale, 0] = False
    np.testing.assert_array_equal(valid, expected_valid)
    assert drv.counters["sim_faults_injected"] == 2


def test_non_contiguous_reading_buffer():
    drv = make_driver(excitation={"type": "sine", "frequency_hz": 20})
    ref = make_driver(excitation={"type": "sine", "frequency_hz": 20})
    for d in (drv, ref):
        d.configure(CONTEXT)
        d.activate()
    record = np.zeros(2 * N_READING)
    r_strided = Reading.__new__(Reading)
    Reading.__init__(r_strided)
    r_strided.values = record[::2]  # a strided view: np.dot cannot write into it
    r, c = Reading(), Command()
    for _ in range(600):
        step(drv, r_strided, c)
        step(ref, r, c)
    np.testing.assert_array_equal(record[::2], r.values)


def test_per_tick_path_calls_no_array_constructor_and_retains_nothing():
    drv = make_driver(
        excitation={"type": "random"},
        sensor_noise={"legs_rms_mps2": 0.01, "quantization_step_mps2": 0.001},
        faults=[{"at_s": 100.0, "channel": 0, "kind": "nan"}],
        block_ticks=4096,
    )
    drv.configure(CONTEXT)
    drv.activate()
    r, c = Reading(), Command()
    c.enable = True
    c.current_a[:] = 0.01
    for _ in range(10):  # first block filled, views bound
        step(drv, r, c)
    calls = collections.Counter()

    def profile(frame, event, arg):
        if event == "c_call":  # builtins such as np.zeros, np.asarray, list.append
            calls["c:" + getattr(arg, "__qualname__", repr(arg))] += 1
        elif event == "call":
            calls[frame.f_code.co_qualname] += 1

    sys.setprofile(profile)
    for k in range(10, 1510):  # inside one block: no refill
        drv.read(r, k, k * PERIOD_NS)
        drv.write(c, k, k * PERIOD_NS)
    sys.setprofile(None)
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    for k in range(1510, 3010):
        drv.read(r, k, k * PERIOD_NS)
        drv.write(c, k, k * PERIOD_NS)
    current = tracemalloc.get_traced_memory()[0]
    tracemalloc.stop()
    del calls["c:setprofile"]
    allowed = {"SimDriver.read", "SimDriver.write", "SimDriver._apply_faults"}
    # the bound plant step and sensor path (DiscretePlant.stepper, SimDriver._post)
    allowed |= {"DiscretePlant.stepper.<locals>.step", "SimDriver._post.<locals>.post"}
    allowed |= {"copyto", "c:ndarray.dot"}  # numpy's dispatch wrapper, the bound product
    allowed |= {"c:ndarray.fill"}  # in place (valid flags)
    assert set(calls) <= allowed, calls
    # per tick: two products (reading, plant step); three copies (exogenous row in, the
    # plant state, the stale-fault memory)
    assert calls["c:ndarray.dot"] == 2 * 1500 and calls["copyto"] == 3 * 1500
    assert current - before < 256  # nothing retained per tick


@pytest.mark.parametrize(
    "excitation",
    [
        {"type": "random"},
        {"type": "sweep", "f0_hz": 5, "f1_hz": 200, "duration_s": 0.05, "end": "stop"},
    ],
    ids=["random", "sweep_stop"],
)
def test_blocks_filled_between_ticks_give_the_same_samples_in_bounded_steps(excitation):
    """The double-buffered fill: with ``between_ticks`` after every tick (the loop) or
    never (the batch path, a bare read/write), the readings are the same to the bit and
    equal the generator's own one-shot output; each step makes a few C calls, and the
    next block is always ready before ``read`` reaches it."""
    cfg = dict(
        excitation=excitation,
        sensor_noise={"legs_rms_mps2": 0.01, "quantization_step_mps2": 0.001},
        block_ticks=100,  # noise steps of 32 rows: the last one short
    )
    n = 1050
    currents = np.random.default_rng(5).normal(scale=0.05, size=(n, 6))
    bare = make_driver(**cfg)
    bare.configure(CONTEXT)
    bare.activate()
    want = run(bare, n, currents)

    drv = make_driver(**cfg)
    drv.configure(CONTEXT)
    drv.activate()
    reading, command = Reading(), Command()
    vals, exc = np.zeros((n, N_READING)), np.zeros(n)
    step_calls, steps_with_work = [], 0
    calls = collections.Counter()

    def profile(frame, event, arg):
        if event == "c_call":
            calls["c"] += 1

    for k in range(n):
        drv.read(reading, k, drv.context.clock_ns())
        vals[k], exc[k] = reading.values, reading.excitation_mps2
        command.enable = True
        command.current_a[:] = currents[k]
        drv.write(command, k, 0)
        busy = drv._pending is not None
        calls.clear()
        sys.setprofile(profile)
        drv.between_ticks()
        sys.setprofile(None)
        if busy:
            steps_with_work += 1
            step_calls.append(calls["c"] - 1)  # less the setprofile call itself
    np.testing.assert_array_equal(vals, want[0])
    np.testing.assert_array_equal(exc, want[2])
    blocks = n // 100 - 1  # block 0 and 1 are filled at activate
    assert bare.counters["sim_blocks_finished_in_read"] == blocks
    assert drv.counters["sim_blocks_finished_in_read"] == 0
    # a few numpy calls per step (scipy's lfilter wrapper, one filter section, makes 17
    # builtin calls itself), never a whole block's fill: that is 80+ in one step
    assert max(step_calls) <= 20, step_calls
    # about twenty steps fill a block of 100 ticks: well within its ticks
    assert steps_with_work <= 25 * blocks
    # the samples are the generator's, filled in one call from tick 0
    gen = drv.excitation.generate(n, block_ticks=n)
    np.testing.assert_array_equal(exc, gen[:, 2])


# ---------------------------------------------------------------- configuration


def test_plant_path_resolution(tmp_path, monkeypatch):
    save_plant(PLANT, tmp_path / "p.yaml")
    here = DriverContext(period_ns=PERIOD_NS, source=str(tmp_path / "run.yaml"), base_dir=tmp_path)
    elsewhere = DriverContext(period_ns=PERIOD_NS, base_dir=tmp_path / "elsewhere")
    # relative to the run config's folder (context.base_dir); absolute paths as given
    for plant, context in (
        ("p.yaml", here),
        (tmp_path / "p.yaml", elsewhere),
        (str(tmp_path / "p.yaml"), CONTEXT),
    ):
        drv = SimDriver({"plant": plant, "force_constant_n_per_a": 1.0})
        drv.configure(context)
        assert drv.plant_path == tmp_path / "p.yaml"
        assert drv.describe()["plant_file"] == str(tmp_path / "p.yaml")
    monkeypatch.chdir(tmp_path)  # no base_dir: the working directory
    drv = SimDriver({"plant": "p.yaml", "force_constant_n_per_a": 1.0})
    drv.configure(CONTEXT)
    assert drv.plant_path.resolve() == (tmp_path / "p.yaml").resolve()
    drv = SimDriver({"plant": "p.yaml", "force_constant_n_per_a": 1.0})
    with pytest.raises(InputError) as err:
        drv.configure(elsewhere)  # relative to base_dir, not to the working directory
    assert err.value.field == "driver.plant" and "elsewhere" in str(err.value)
    drv = SimDriver({"plant": "missing.yaml", "force_constant_n_per_a": 1.0})
    with pytest.raises(InputError) as err:
        drv.configure(here)
    assert err.value.field == "driver.plant" and "missing.yaml" in str(err.value)
    assert err.value.source == str(tmp_path / "run.yaml")
    (tmp_path / "bad.yaml").write_text("format: hilrt.plant/1\n")
    drv = SimDriver({"plant": "bad.yaml", "force_constant_n_per_a": 1.0})
    with pytest.raises(InputError) as err:
        drv.configure(here)
    assert err.value.source == str(tmp_path / "bad.yaml")


def test_replay_file_resolved_and_checked_at_configure(tmp_path):
    (tmp_path / "rec.csv").write_text("t_s,a\n0,0\n1,1\n")
    context = DriverContext(period_ns=PERIOD_NS, source="run.yaml", base_dir=tmp_path)
    drv = make_driver(excitation={"type": "replay", "file": "rec.csv"})
    drv.configure(context)
    assert drv.excitation.kind == "replay"
    drv = make_driver(excitation={"type": "replay", "file": "no.csv"})
    with pytest.raises(InputError) as err:
        drv.configure(context)
    assert err.value.field == "driver.excitation.file"


@pytest.mark.parametrize(
    ("cfg", "field"),
    [
        ({"plant": MISSING}, "driver.plant"),
        ({"plant": None}, "driver.plant"),
        ({"force_constant_n_per_a": None}, "driver.force_constant_n_per_a"),
        ({"force_constant_n_per_a": -1.0}, "driver.force_constant_n_per_a"),
        ({"force_constant_n_per_a": 0}, "driver.force_constant_n_per_a"),
        ({"force_constant_n_per_a": True}, "driver.force_constant_n_per_a"),
        ({"force_constant_n_per_a": float("nan")}, "driver.force_constant_n_per_a"),
        ({"seed": -1}, "driver.seed"),
        ({"seed": 1.5}, "driver.seed"),
        ({"block_ticks": 0}, "driver.block_ticks"),
        ({"t0_ns": 1.5}, "driver.t0_ns"),
        ({"sampel_rate": 5}, "driver.sampel_rate"),
        ({"excitation": {"type": "sine", "frequency_hz": -3}}, "driver.excitation.frequency_hz"),
        ({"excitation": {"type": "sweep", "f1_hz": 3000}}, "driver.excitation.f1_hz"),
        ({"sensor_noise": {"legs_rms_mps2": -0.1}}, "driver.sensor_noise.legs_rms_mps2"),
        ({"sensor_noise": {"leg_rms": 0.1}}, "driver.sensor_noise.leg_rms"),
        ({"sensor_noise": [0.1]}, "driver.sensor_noise"),
        ({"faults": {"at_s": 1}}, "driver.faults"),
        (
            {"faults": [{"at_s": 1, "channel": "leg7_accel", "kind": "nan"}]},
            "driver.faults[0].channel",
        ),
        ({"faults": [{"at_s": 1, "channel": 12, "kind": "nan"}]}, "driver.faults[0].channel"),
        ({"faults": [{"at_s": 1, "channel": 0, "kind": "spike"}]}, "driver.faults[0].kind"),
        ({"faults": [{"at_s": -1, "channel": 0, "kind": "nan"}]}, "driver.faults[0].at_s"),
        ({"faults": [{"channel": 0, "kind": "nan"}]}, "driver.faults[0].at_s"),
        (
            {"faults": [{"at_s": 1, "channel": 0, "kind": "nan", "duration_s": 0}]},
            "driver.faults[0].duration_s",
        ),
    ],
)
def test_bad_config_names_field(cfg, field):
    base = {"plant": PLANT, "force_constant_n_per_a": K_M}
    base.update(cfg)
    base = {k: v for k, v in base.items() if v is not MISSING}
    drv = SimDriver(base)  # the constructor only stores the section
    with pytest.raises(InputError) as err:
        drv.configure(CONTEXT)
    assert err.value.field == field
    assert str(err.value).startswith(f"run.yaml: {field}: ")
    assert drv.state is DriverState.UNCONFIGURED  # nothing half-configured


def test_force_constant_defaults_to_the_context():
    drv = SimDriver({"plant": PLANT})
    drv.configure(DriverContext(period_ns=PERIOD_NS, force_constant_n_per_a=K_M))
    assert drv.force_constant_n_per_a == K_M
    own = SimDriver({"plant": PLANT, "force_constant_n_per_a": 2.5})  # the section wins
    own.configure(DriverContext(period_ns=PERIOD_NS, force_constant_n_per_a=K_M))
    assert own.force_constant_n_per_a == 2.5
    for d, k_m in ((drv, K_M), (own, 2.5)):  # and it is the gain the plant sees
        d.activate()
        r, c = Reading(), Command()
        c.enable, c.current_a[:] = True, 0.1
        step(d, r, c)
        np.testing.assert_array_equal(d.plant.force_n, np.full(6, 0.1 * k_m))


def test_bad_period():
    with pytest.raises(InputError) as err:
        SimDriver({"plant": PLANT, "force_constant_n_per_a": 1.0}).configure(
            DriverContext(period_ns=0, source="run.yaml")
        )
    assert err.value.field == "period"


@pytest.mark.skipif(not STEWART.is_file(), reason="config/plants/stewart_undamped.yaml not built")
def test_fixed_sine_on_the_stewart_plant():
    """The shipped plant (slowest mode decays at ~1.9 1/s): 6 s of a 40 Hz sine."""
    f, amp = 40.0, 0.5
    omega = 2 * np.pi * f
    plant = load_plant(STEWART)
    drv = SimDriver(
        {
            "plant": str(STEWART),
            "force_constant_n_per_a": K_M,
            "excitation": {"type": "sine", "frequency_hz": f, "amplitude_mps2": amp},
        }
    )
    drv.configure(CONTEXT)
    drv.activate()
    n = 30000
    vals = run(drv, n)[0]
    k = np.arange(n - 5000, n)  # the last second: 40 whole periods
    sys = to_statespace(plant)
    outs = [OUT["payload_accel_x"], OUT["payload_accel_y"], OUT["payload_accel_z"]]
    sub = sys[outs, [IN["base_accel_z"]]]
    assert np.all(np.abs(sub.D) < 1e-12)  # strictly proper: the aliasing sum is exact
    expected = amp * sampled_response(sub, omega)[:, 0]
    measured = np.array(
        [
            sine_fit(vals[k, CH[c]], omega * k * T)
            for c in ("payload_accel_x", "payload_accel_y", "payload_accel_z")
        ]
    )
    z = 2  # the vertical response dominates; the others are checked against its size
    np.testing.assert_allclose(measured, expected, rtol=0, atol=1e-4 * abs(expected[z]))
    assert abs(measured[z]) == pytest.approx(amp * abs(np.asarray(sub(1j * omega))[z, 0]), rel=1e-3)


def test_k_m_from_the_key_else_the_plant_file_else_the_controller(tmp_path):
    import dataclasses

    stewart = load_plant(STEWART)
    recorded = dataclasses.replace(
        stewart, provenance=dict(stewart.provenance, force_constant_n_per_a=2.5)
    )
    save_plant(recorded, tmp_path / "built.yaml")
    save_plant(dataclasses.replace(stewart, provenance={}), tmp_path / "bare.yaml")
    ctx = DriverContext(
        period_ns=PERIOD_NS, source="run.yaml", base_dir=tmp_path, force_constant_n_per_a=4.0
    )
    cases = [
        ({"plant": "built.yaml"}, 2.5, "plant file"),
        ({"plant": "built.yaml", "force_constant_n_per_a": 3.0}, 3.0, "driver."),
        ({"plant": "bare.yaml"}, 4.0, "controller file"),
    ]
    for cfg, k_m, source in cases:
        drv = SimDriver({**cfg, "excitation": {"type": "none"}})
        drv.configure(ctx)
        assert drv.describe()["force_constant_source"].startswith(source), cfg
        drv.activate()
        r, c = Reading(), Command()
        c.enable = True
        c.current_a[:] = 0.1
        drv.read(r, 0, 0)
        drv.write(c, 0, 0)
        np.testing.assert_allclose(drv.plant.force_n, 0.1 * k_m)  # the held force: k_M i
        drv.deactivate()
        drv.close()


def test_built_plants_record_the_k_m_their_force_inputs_assume():
    from hilrt.rt.paths import PLATFORM_FILE
    from hilrt.tools.design.platform import load_platform
    from hilrt.tools.design.stewart import build_plant, for_controller_k_m

    platform = load_platform(PLATFORM_FILE)
    built = build_plant(platform, "undamped")
    assert built.provenance["force_constant_n_per_a"] == platform.force_constant_n_per_a
    _, seen, r = for_controller_k_m(platform, built, 2.0)  # inputs: forces at k_M 2 N/A
    assert r != 1.0 and seen.provenance["force_constant_n_per_a"] == 2.0


def test_compiled_io_reads_and_writes_as_the_numpy_calls_to_the_bit():
    """The driver's compiled I/O (drivers/sim/plant_kernel.c, declared on the driver
    interface as ``compiled_io``): after it, ``read`` and ``write`` run one C call each and
    give the numpy path's readings bit for bit, with noise, quantization and saturating
    currents, across block edges; the functions the compiled tick calls are the same ones."""
    from hilrt.drivers.sim import plant_kernel
    from hilrt.rt.core import kernel

    if plant_kernel.load() is None:
        pytest.skip(f"compiled sim plant: {plant_kernel.unavailable_reason}")
    cfg = dict(
        sensor_noise={"legs_rms_mps2": 0.01, "quantization_step_mps2": 0.001},
        block_ticks=50,
        t0_ns=10**12,
    )
    n = 180
    currents = np.random.default_rng(7).normal(scale=0.3, size=(n, 6))
    plain, compiled = make_driver(**cfg), make_driver(**cfg)
    for driver in (plain, compiled):
        driver.configure(CONTEXT)
        driver.activate()
    want = run(plain, n, currents)
    io = compiled.compiled_io(Reading())
    assert io is not None and io.read == plant_kernel.load().io_read
    assert io.counters.dtype == np.int64 and len(io.counters) == len(kernel.C)
    got = run(compiled, n, currents)
    assert compiled._kread is not None and compiled._kwrite is not None  # the C calls ran
    for a, b in zip(want, got, strict=True):
        assert a.tobytes() == b.tobytes()
    assert int(io.counters[kernel.C.TICK]) == n


def test_compiled_io_is_declared_on_the_interface_with_none_by_default():
    driver = make_driver(realism={"force_constant_rel": 0.05})
    driver.configure(CONTEXT)
    driver.activate()
    assert DaqDriver.compiled_io(driver, Reading()) is None  # the interface's default
    assert driver.compiled_io(Reading()) is None  # realism: the numpy read and write
