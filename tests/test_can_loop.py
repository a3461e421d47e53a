"""The full loop over CAN: `hilrt.rt.run.session.execute()` with the CAN driver on
python-can's real virtual bus against the rig simulator (a thread of this process, as
the virtual bus is in-process only), compared tick for tick with the same run on the
simulated driver.

At the CAN budget's rate, 1 kHz (the shipped DBC's cycle is 740 bits worst case plus a
65-bit status frame every 10 ms: 1072 Hz at 80 % of 1 Mbit/s), with the shipped H-infinity
design re-discretized at 1 ms.
Free-running, the driver and the rig step in lockstep: each tick waits for the rig's whole
answer (up to the driver's ``free_run_timeout_s``, a fault), so however loaded the machine,
no frame is missed and the run is the same tick for tick:

* no tick of either run is a fault tick, and the rig answered every SYNC;
* the CAN run's forces are the controller file run on the CAN run's own readings,
  within 1e-9;
* the CAN run's readings are the simulated driver's readings under the same
  (DBC-quantized) currents, within half the DBC's acceleration step;
* the CAN run's forces equal the simulated driver's closed loop within the worst-case
  effect of the DBC's quantization (acceleration step 0.001 m/s^2, current step 2e-5 A) through the
  exact sampled, fault-switched closed loop (the l1 norm of its impulse response up to
  that tick), checked at the ticks where the difference is largest.
"""

from __future__ import annotations

import itertools
import os

import numpy as np
import pytest
import yaml
from loop_support import CONTROLLER_5KHZ, PLANT_UNDAMPED, REPO, read_mcap, rediscretize

from hilrt.drivers.can.bus import open_bus
from hilrt.drivers.can.dbc import load_layout
from hilrt.drivers.can.rigsim import RigSimulator
from hilrt.drivers.sim import SimDriver
from hilrt.rt.core.sampled import FORCE_SLICE, zoh
from hilrt.rt.driver.interface import Command, DriverContext, Reading
from hilrt.rt.formats.runconfig import load_run_config
from hilrt.rt.formats.ssfile import load_controller, load_plant, save_controller
from hilrt.rt.run.session import execute
from hilrt.rt.signals.excitation import parse_excitation

DBC = REPO / "config" / "can" / "stewart.dbc"
RATE_HZ = 1000
PERIOD_S = 1.0 / RATE_HZ
N = 5 * RATE_HZ
SEED = 1
ACCEL_STEP = 0.001  # the shipped DBC's steps (checked in test_can_dbc)
CURRENT_STEP = 2e-5
LIMIT_A = 0.42
SWEEP = {
    "type": "sweep",
    "f0_hz": 8.0,
    "f1_hz": 25.0,
    "law": "log",
    "duration_s": 5.0,
    "amplitude_mps2": 0.3,  # currents well inside 0.42 A: a linear loop
    "axis": "z",
}
_channels = itertools.count()


def _config(folder, name, driver, controller, log):
    data = {
        "format": "hilrt.run/1",
        "controller": str(controller),
        "loop": {"rate_hz": RATE_HZ, "duration_s": N / RATE_HZ, "free_run": True},
        "driver": driver,
        "log": {"path": str(log)},
        "live": {"enabled": False},  # no port shared with other runs
    }
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return load_run_config(path)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("canloop")
    ctrl_path = tmp / "hinf_1khz.yaml"
    save_controller(
        rediscretize(load_controller(CONTROLLER_5KHZ), PERIOD_S, "hinf_1khz"), ctrl_path
    )
    cf = load_controller(ctrl_path)
    k_m = cf.saturation.force_constant_n_per_a
    channel = f"hilrt-canloop-{os.getpid()}-{next(_channels)}"
    bus = open_bus({"interface": "virtual", "channel": channel}, "rig")
    exc_seed, _ = np.random.SeedSequence(SEED).spawn(2)  # as the sim driver derives it
    rig = RigSimulator(
        bus,
        load_layout(DBC, current_limit_a=LIMIT_A),
        load_plant(PLANT_UNDAMPED),
        period_s=PERIOD_S,
        force_constant_n_per_a=k_m,
        excitation=parse_excitation(SWEEP, period_s=PERIOD_S, seed=exc_seed),
    )
    rig.start_thread()
    can_driver = {
        "name": "can",
        "bus": {"interface": "virtual", "channel": channel, "bitrate": 1_000_000},
        "dbc": str(DBC),
        "deadline_fraction": 0.95,
    }
    try:
        can_result = execute(_config(tmp, "can", can_driver, ctrl_path, tmp / "can.mcap"), False)
    finally:
        rig.close()
    sim_driver = {"name": "sim", "plant": str(PLANT_UNDAMPED), "seed": SEED, "excitation": SWEEP}
    sim_result = execute(_config(tmp, "sim", sim_driver, ctrl_path, tmp / "sim.mcap"), False)
    return {
        "cf": cf,
        "can": read_mcap(tmp / "can.mcap")["ticks"],
        "sim": read_mcap(tmp / "sim.mcap")["ticks"],
        "can_result": can_result,
        "sim_result": sim_result,
        "rig": rig,
    }


def _controller_forces(cf, leg: np.ndarray) -> np.ndarray:
    """The controller file stepped by hand on the leg readings (m/s^2): forces, N."""
    x = np.zeros(cf.n_states)
    out = np.zeros_like(leg)
    for k in range(len(leg)):
        out[k] = cf.C @ x + cf.D @ leg[k]
        x = cf.A @ x + cf.B @ leg[k]
    return out


def test_both_runs_complete_in_lockstep_without_a_fault_tick(runs):
    """The rig is a thread on the same loaded cores, yet the free run waits for each of its
    answers: not one frame missed, so no fault tick in the log or the run's counts."""
    can, sim = runs["can_result"], runs["sim_result"]
    assert can.ticks == N and sim.ticks == N
    assert can.driver_fault_ticks == can.sensor_fault_ticks == 0
    assert sim.driver_fault_ticks == sim.sensor_fault_ticks == 0
    assert not runs["can"]["fault_code"][:N].any() and not runs["sim"]["fault_code"][:N].any()
    assert max(can.saturations) == 0 and max(sim.saturations) == 0  # linear runs
    assert runs["rig"].counters["syncs"] >= N and runs["rig"].counters["command_timeouts"] == 0


def test_can_forces_are_the_controller_on_the_can_readings(runs):
    t, cf = runs["can"], runs["cf"]
    leg = t["leg_accel_mps2"][:N]
    want = _controller_forces(cf, leg)
    assert np.abs(want).max() > 0.2
    assert np.abs(t["force_cmd_n"][:N] - want).max() <= 1e-9
    k_m = cf.saturation.force_constant_n_per_a
    assert np.abs(t["current_cmd_a"][:N] - np.clip(want / k_m, -LIMIT_A, LIMIT_A)).max() <= 1e-12


def test_can_readings_are_the_sim_plant_under_the_same_currents(runs):
    t = runs["can"]
    k_m = runs["cf"].saturation.force_constant_n_per_a
    applied = np.round(np.clip(t["current_cmd_a"][:N], -LIMIT_A, LIMIT_A) / CURRENT_STEP)
    applied *= CURRENT_STEP
    sim = SimDriver(
        {
            "plant": str(PLANT_UNDAMPED),
            "force_constant_n_per_a": k_m,
            "excitation": SWEEP,
            "seed": SEED,
        }
    )
    period_ns = round(PERIOD_S * 1e9)
    sim.configure(DriverContext(period_ns=period_ns))
    sim.activate()
    reading, command = Reading(), Command()
    ref = np.zeros((N, 12))
    for k in range(N):
        sim.read(reading, k, k * period_ns)
        ref[k] = reading.values
        command.current_a[:] = applied[k]
        command.enable = True
        sim.write(command, k, k * period_ns)
    sim.deactivate()
    got = np.column_stack(
        [t["leg_accel_mps2"][:N], t["payload_accel_mps2"][:N], t["base_accel_mps2"][:N]]
    )
    mask = t["valid_mask"][:N].astype(np.int64)
    valid = ((mask[:, None] >> np.arange(12)) & 1).astype(bool)
    assert np.abs(ref).max() > 0.5 and np.abs(ref).max() < 16.0  # inside the DBC range
    err = np.abs(got - ref)[valid]
    assert err.max() <= ACCEL_STEP / 2 + 1e-9
    assert err.max() > 1e-6  # quantized: not a float passthrough


def _error_system(plant, cf):
    """(A, B, C, D) of CAN run minus exact run, state [dx_plant; du_held; dx_ctrl], inputs
    [reading error (6 legs); force error (6 legs)], output the force difference."""
    Ad, Bd = zoh(plant.A, plant.B, cf.sample_time_s)
    Bu = Bd[:, FORCE_SLICE]
    Cy, Dyu = plant.C[:6], plant.D[:6, FORCE_SLICE]
    Ak, Bk, Ck, Dk = cf.A, cf.B, cf.C, cf.D
    nk = cf.n_states
    Ux, Uup = Dk @ Cy, Dk @ Dyu
    A = np.block([[Ad + Bu @ Ux, Bu @ Uup, Bu @ Ck], [Ux, Uup, Ck], [Bk @ Cy, Bk @ Dyu, Ak]])
    B = np.hstack([np.vstack([Bu @ Dk, Dk, Bk]), np.vstack([Bu, np.eye(6), np.zeros((nk, 6))])])
    C = np.hstack([Ux, Uup, Ck])
    D = np.hstack([Dk, np.zeros((6, 6))])
    return A, B, C, D


def _bound_at(k: int, sys, err: np.ndarray) -> np.ndarray:
    """Worst |force difference| per leg at tick k: sum over m <= k of |H(k, m)| err."""
    A, B, C, D = sys
    total = np.abs(D) @ err
    G = C.copy()
    for _ in range(k):
        total += np.abs(G @ B) @ err
        G = G @ A
    return total


def test_can_forces_equal_the_sim_run_within_the_dbc_quantization(runs):
    can, sim, cf = runs["can"], runs["sim"], runs["cf"]
    diff = np.abs(can["force_cmd_n"][:N] - sim["force_cmd_n"][:N])
    k_m = cf.saturation.force_constant_n_per_a
    err = np.r_[np.full(6, ACCEL_STEP / 2), np.full(6, k_m * CURRENT_STEP / 2)]
    system = _error_system(load_plant(PLANT_UNDAMPED), cf)
    worst = np.argsort(diff.max(axis=1))[-12:]
    checks = np.unique(np.r_[worst, np.linspace(1, N - 1, 4).astype(int)])
    for k in checks:
        bound = _bound_at(int(k), system, err)
        assert np.all(diff[k] <= bound + 1e-9), (k, diff[k], bound)
    assert diff.max() > 0  # quantization is there: not the same floats
    assert diff.max() < 0.05 * np.abs(sim["force_cmd_n"][:N]).max()
