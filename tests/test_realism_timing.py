"""The anti-alias filter and per-leg (bus-timed) actuation latency of drivers/sim/realism.py,
against independent constructions: python-control's series connection and frequency
response, scipy's Butterworth, and superposition of the scalar-latency reference."""

from __future__ import annotations

import control
import numpy as np
import pytest
from scipy import signal
from test_realism import K_M, T, _drive  # the same sim driver run (1 ms, 5 N/A)

from hilrt.drivers.can.budget import frame_bits
from hilrt.drivers.can.dbc import load_layout
from hilrt.drivers.can.rigsim import command_latency_ticks, rig_from_run_config
from hilrt.drivers.sim.antialias import N_FILTERED, with_anti_alias
from hilrt.drivers.sim.realism import N_SENSED, parse_realism
from hilrt.rt.core.sampled import FORCE_SLICE, sampled_plant
from hilrt.rt.errors import InputError
from hilrt.rt.formats.ssfile import load_plant
from hilrt.rt.paths import CONFIG_DIR, PLANTS_DIR

PLANT = load_plant(PLANTS_DIR / "stewart_undamped.yaml")


@pytest.mark.parametrize(("cutoff_hz", "order"), [(150.0, 2), (400.0, 4)])
def test_filtered_plant_is_plant_times_butterworth(cutoff_hz, order):
    aug = with_anti_alias(PLANT, cutoff_hz, order)
    b, a = signal.butter(order, 2 * np.pi * cutoff_hz, analog=True)
    for f_hz in (3.0, 14.5, 90.0, 300.0):
        s = 2j * np.pi * f_hz
        g = PLANT.C @ np.linalg.solve(s * np.eye(PLANT.n_states) - PLANT.A, PLANT.B) + PLANT.D
        g_aug = aug.C @ np.linalg.solve(s * np.eye(aug.n_states) - aug.A, aug.B) + aug.D
        h = signal.freqs(b, a, [2 * np.pi * f_hz])[1][0]
        np.testing.assert_allclose(g_aug[:N_FILTERED], h * g[:N_FILTERED], rtol=1e-9)
        np.testing.assert_allclose(g_aug[N_FILTERED:], g[N_FILTERED:], rtol=1e-9)


def test_sim_driver_samples_the_filtered_signal_exactly():
    """Readings (legs + payload) equal python-control's series(plant, filters), ZOH-sampled."""
    cutoff, order = 120.0, 2
    currents = np.random.default_rng(7).uniform(-0.3, 0.3, (300, 6))
    _, got = _drive({"anti_alias": {"cutoff_hz": cutoff, "order": order}}, currents)
    b, a = signal.butter(order, 2 * np.pi * cutoff, analog=True)
    lp = control.tf2ss(control.tf(b, a))
    n_out = PLANT.C.shape[0]
    filters = control.append(*([lp] * N_FILTERED + [control.ss([], [], [], 1.0)] * (n_out - 9)))
    g = control.ss(PLANT.A, PLANT.B[:, FORCE_SLICE], PLANT.C, PLANT.D[:, FORCE_SLICE])
    gd = control.c2d(control.series(g, filters), T, "zoh")
    ref = control.forced_response(gd, U=(K_M * currents).T).outputs.T[:, :N_SENSED]
    scale = np.abs(ref).max()
    np.testing.assert_allclose(got[:, :N_SENSED], ref, atol=1e-9 * scale)
    _, raw = _drive(None, currents)
    assert np.max(np.abs(raw[:, :N_SENSED] - ref)) > 1e-2 * scale  # the filter matters


def test_per_leg_latency_is_superposition_of_single_latencies():
    delays = [0.2, 0.45, 0.7, 1.0, 1.3, 0.0]
    currents = np.random.default_rng(8).uniform(-0.3, 0.3, (300, 6))
    drv, got = _drive({"actuation_latency_ticks": delays}, currents)
    np.testing.assert_array_equal(drv.realism.latency_ticks, delays)
    ref = np.zeros((len(currents), N_SENSED))
    for leg, d in enumerate(delays):
        Aa, _, Bu, Ca, _ = sampled_plant(PLANT, T, d)
        x = np.zeros(Aa.shape[0])
        u = np.zeros(6)
        for k, i_a in enumerate(currents):
            ref[k] += (Ca @ x)[:N_SENSED]
            u[:] = 0.0
            u[leg] = K_M * i_a[leg]
            x = Aa @ x + Bu @ u
    np.testing.assert_allclose(got[:, :N_SENSED], ref, atol=1e-9 * np.abs(ref).max())


def test_bus_timing_latency_counts_the_frames_before_each_leg():
    layout = load_layout(CONFIG_DIR / "can" / "stewart.dbc", current_limit_a=0.42, source="x")
    got = command_latency_ticks(layout, period_s=1e-3, bitrate_bps=500_000.0, compute_s=1e-4)
    before = sum(frame_bits(n) for _, n in layout.sensor_frames_before_deadline())
    t_s = (before + 1e-4 * 500_000.0) / 500_000.0  # sensors, then the controller's compute
    expected = np.zeros(6)
    for f in layout.commands:
        t_s += frame_bits(f.length) / 500_000.0
        expected[list(f.legs)] = t_s / 1e-3
    np.testing.assert_allclose(got, expected, rtol=1e-12)
    assert got.min() > 0.0 and np.ptp(got) > 0.0  # later frames land later
    nxt = command_latency_ticks(layout, period_s=1e-3, bitrate_bps=5e5, apply="next_sync")
    np.testing.assert_array_equal(nxt, 1.0)


def test_can_realistic_rig_uses_the_bus_timing():
    rig = rig_from_run_config(
        CONFIG_DIR / "can-realistic.yaml",
        bus_overrides={"interface": "virtual", "channel": "timing"},
    )
    try:
        layout = rig.layout
        expected = command_latency_ticks(layout, period_s=1e-3, bitrate_bps=1e6, compute_s=5e-5)
        np.testing.assert_allclose(rig.realism.latency_ticks, expected)
    finally:
        rig.close()


@pytest.mark.parametrize(
    ("cfg", "field"),
    [
        ({"actuation_latency_ticks": [0.1] * 5}, "driver.realism.actuation_latency_ticks"),
        ({"actuation_latency_ticks": [0.1] * 5 + [-1]}, r"actuation_latency_ticks\[5\]"),
        ({"anti_alias": {"cutoff_hz": 0}}, "driver.realism.anti_alias.cutoff_hz"),
        ({"anti_alias": {"cutoff_hz": 100, "order": 2.5}}, "driver.realism.anti_alias.order"),
        ({"anti_alias": {"cutoff_hz": 100, "order": 9}}, "driver.realism.anti_alias.order"),
        ({"anti_alias": {"cutoff": 100}}, "driver.realism.anti_alias.cutoff"),
        ({"anti_alias": 100}, "driver.realism.anti_alias"),
    ],
)
def test_bad_timing_and_filter_name_the_field(cfg, field):
    with pytest.raises(InputError, match=field.replace(".", r"\.")):
        parse_realism(cfg, source="run.yaml", field="driver.realism", seed=0)


def test_rig_refuses_two_latency_sources_and_unknown_keys(tmp_path):
    import yaml

    from hilrt.rt.formats.runconfig import with_absolute_paths
    from hilrt.rt.formats.yamlio import load_yaml_mapping

    base = with_absolute_paths(load_yaml_mapping(CONFIG_DIR / "can-realistic.yaml"), CONFIG_DIR)
    both = dict(base)
    rig = dict(base["driver"]["rig"], realism={"actuation_latency_ticks": 0.5})
    both["driver"] = dict(base["driver"], rig=rig)
    path = tmp_path / "run.yaml"
    path.write_text(yaml.safe_dump(both))
    with pytest.raises(InputError, match=r"driver\.rig\.command_timing"):
        rig_from_run_config(path, bus_overrides={"interface": "virtual", "channel": "x"})
    bogus = dict(base)
    bogus["driver"] = dict(base["driver"], rig=dict(base["driver"]["rig"], latency=1))
    path.write_text(yaml.safe_dump(bogus))
    with pytest.raises(InputError, match=r"driver\.rig\.latency"):
        rig_from_run_config(path, bus_overrides={"interface": "virtual", "channel": "x"})
