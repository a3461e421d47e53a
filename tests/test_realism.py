"""drivers/sim/realism.py: sensor errors, k_M spread and fractional latency in the sim
driver and the CAN rig simulator, against rt.sampled's delayed plant and closed forms."""

from __future__ import annotations

import numpy as np
import pytest

from hilrt.drivers.sim import SimDriver
from hilrt.drivers.sim.realism import N_SENSED, parse_realism
from hilrt.rt.core.sampled import sampled_plant
from hilrt.rt.driver.interface import N_READING, Command, DriverContext, Reading
from hilrt.rt.errors import InputError
from hilrt.rt.formats.ssfile import load_plant
from hilrt.rt.paths import PLANTS_DIR

PERIOD_NS = 1_000_000
T = 1e-3
K_M = 5.0
PLANT = load_plant(PLANTS_DIR / "stewart_undamped.yaml")


def _drive(realism, currents, drv=None):
    if drv is None:
        drv = SimDriver(
            {"plant": PLANT, "force_constant_n_per_a": K_M, "seed": 4, "realism": realism}
        )
        drv.configure(DriverContext(period_ns=PERIOD_NS, source="run.yaml", current_limit_a=5.0))
    drv.activate()
    reading, command = Reading(), Command()
    command.enable = True
    out = np.zeros((len(currents), N_READING))
    for k, i_a in enumerate(currents):
        drv.read(reading, k, k * PERIOD_NS)
        out[k] = reading.values
        command.current_a[:] = i_a
        drv.write(command, k, k * PERIOD_NS)
    drv.deactivate()
    return drv, out


def _reference(currents, delay_ticks, force_factor):
    """Leg + payload readings from rt.sampled.sampled_plant's state-space (no excitation)."""
    Aa, _, Bu, Ca, _ = sampled_plant(PLANT, T, delay_ticks, actuator_gain=force_factor)
    x = np.zeros(Aa.shape[0])
    out = np.zeros((len(currents), N_SENSED))
    for k, i_a in enumerate(currents):
        out[k] = (Ca @ x)[:N_SENSED]
        x = Aa @ x + Bu @ (K_M * i_a)
    return out


@pytest.mark.parametrize("delay", [0.0, 0.37, 1.0, 1.6])
def test_latency_and_km_spread_match_the_sampled_plant(delay):
    currents = np.random.default_rng(2).uniform(-0.3, 0.3, (400, 6))
    drv, got = _drive({"actuation_latency_ticks": delay, "force_constant_rel": 0.2}, currents)
    factor = drv.realism.force_factor
    assert np.all(np.abs(factor - 1) <= 0.2) and np.ptp(factor) > 0
    ref = _reference(currents, delay, factor)
    np.testing.assert_allclose(got[:, :N_SENSED], ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())


def test_latency_changes_the_response():
    currents = np.random.default_rng(3).uniform(-0.3, 0.3, (50, 6))
    _, a = _drive({"actuation_latency_ticks": 0.5}, currents)
    _, b = _drive(None, currents)
    assert np.max(np.abs(a - b)) > 1e-3 * np.max(np.abs(b))


def test_sensor_errors_are_gain_bias_and_linear_drift():
    n = 200
    drv, got = _drive(
        {"accel_bias_mps2": 0.05, "accel_drift_mps2_per_s": 0.01, "accel_sensitivity_rel": 0.1},
        np.zeros((n, 6)),
    )
    r = drv.realism
    t = np.arange(n) * T
    expected = r.bias_mps2[None, :] + r.drift_mps2_per_s[None, :] * t[:, None]
    np.testing.assert_allclose(got[:, :N_SENSED], expected, atol=1e-12)
    np.testing.assert_array_equal(got[:, N_SENSED:], 0.0)  # base reference untouched
    assert np.all(np.abs(r.sensitivity - 1) <= 0.1)


def test_fixed_bias_sensitivity_and_a_bias_step_are_what_was_given():
    n, step_at = 100, 40
    bias = [0.01 * (j + 1) for j in range(N_SENSED)]
    rel = [0.02 * (j - 4) for j in range(N_SENSED)]
    cfg = {
        "accel_bias_mps2": bias,
        "accel_sensitivity_rel": rel,
        "accel_bias_step": {"channel": "leg2_accel", "at_s": step_at * T, "step_mps2": 0.098},
    }
    drv, got = _drive(cfg, np.zeros((n, 6)))
    np.testing.assert_array_equal(drv.realism.sensitivity, 1.0 + np.array(rel))
    expected = np.tile(bias, (n, 1))
    expected[step_at + 1 :, 1] += 0.098  # the reading after tick step_at on
    np.testing.assert_allclose(got[:, :N_SENSED], expected, atol=1e-12)
    # the other draws of the seed are unchanged by fixing these (the same stream)
    drawn = _drive({"accel_bias_mps2": 0.05, "force_constant_rel": 0.1}, np.zeros((2, 6)))
    fixed = _drive({"accel_bias_mps2": bias, "force_constant_rel": 0.1}, np.zeros((2, 6)))
    np.testing.assert_array_equal(drawn[0].realism.force_factor, fixed[0].realism.force_factor)


def test_same_seed_same_draws_and_activate_restarts():
    cfg = {"accel_bias_mps2": 0.05, "force_constant_rel": 0.1, "actuation_latency_ticks": 0.3}
    currents = np.random.default_rng(5).uniform(-0.3, 0.3, (30, 6))
    d1, a = _drive(cfg, currents)
    _, b = _drive(cfg, currents)
    np.testing.assert_array_equal(a, b)
    _, again = _drive(cfg, currents, drv=d1)  # activate restarts the run
    np.testing.assert_array_equal(again, a)
    seeded = _drive(dict(cfg, seed=99), currents)[0].realism
    assert not np.allclose(seeded.bias_mps2, d1.realism.bias_mps2)


@pytest.mark.parametrize(
    ("cfg", "field"),
    [
        ({"bogus": 1}, "driver.realism.bogus"),
        ({"actuation_latency_ticks": -0.1}, "driver.realism.actuation_latency_ticks"),
        ({"force_constant_rel": 0.9}, "driver.realism.force_constant_rel"),
        ({"seed": "x"}, "driver.realism.seed"),
        ([1], "driver.realism"),
        ({"accel_bias_mps2": [0.1] * 6}, "driver.realism.accel_bias_mps2"),
        (
            {"accel_sensitivity_rel": [0.0] * 8 + [0.7]},
            r"driver.realism.accel_sensitivity_rel\[8\]",
        ),
        ({"accel_bias_step": {"channel": "leg9", "at_s": 0, "step_mps2": 1}}, "channel"),
        ({"accel_bias_step": {"channel": "leg1_accel", "at_s": 1}}, "step_mps2"),
    ],
)
def test_bad_realism_names_the_field(cfg, field):
    with pytest.raises(InputError, match=field.replace(".", r"\.")):
        parse_realism(cfg, source="run.yaml", field="driver.realism", seed=0)


@pytest.mark.parametrize("name", ["bench-realistic.yaml", "can-realistic.yaml"])
def test_realistic_configs_configure_with_their_realism(name):
    from hilrt.drivers.can.rigsim import rig_from_run_config
    from hilrt.rt.formats.runconfig import load_run_config
    from hilrt.rt.paths import CONFIG_DIR

    cfg = load_run_config(CONFIG_DIR / name)
    if cfg.driver["name"] == "sim":
        drv = SimDriver(dict(cfg.driver))
        drv.configure(
            DriverContext(period_ns=cfg.period_ns, source=cfg.source, base_dir=cfg.base_dir)
        )
        assert drv.realism is not None and np.all(drv.realism.latency_ticks > 0)
        drv.close()
    else:
        rig = rig_from_run_config(
            CONFIG_DIR / name, bus_overrides={"interface": "virtual", "channel": "realistic"}
        )
        try:
            assert rig.realism is not None and np.all(rig.realism.latency_ticks > 0.6)
        finally:
            rig.close()
