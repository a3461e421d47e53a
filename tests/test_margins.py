"""Margins on the sampled loop (tools/design/margins.py, rt/core/sampled.py's perturbed closed
loop).

Independent references: fine-grid integration of the continuous plant (fractional delay),
python-control's own interconnection of the ZOH plant, a z^-1 delay and the controller
(poles, DC gain), a plant rebuilt with stiffer springs (per-leg spring perturbation).
"""

from __future__ import annotations

import dataclasses
import math

import control
import numpy as np
import pytest
import scipy.linalg

from hilrt.rt.core.sampled import FORCE_SLICE, closed_loop, delayed_zoh
from hilrt.rt.errors import InputError
from hilrt.rt.formats.ssfile import load_controller, load_plant
from hilrt.rt.formats.yamlio import load_yaml_mapping
from hilrt.rt.paths import CONTROLLERS_DIR, PLANTS_DIR, PLATFORM_FILE
from hilrt.tools.design.margins import (
    Requirements,
    Sample,
    Tolerances,
    compute_margins,
    failures,
    nominal_sample,
    offset_current,
    offset_step,
    parse_requirements,
    parse_tolerances,
    perturbed_plant,
)
from hilrt.tools.design.platform import load_platform
from hilrt.tools.design.stewart import build_plant

PLANT = load_plant(PLANTS_DIR / "stewart_undamped.yaml")
C5 = load_controller(CONTROLLERS_DIR / "hinf_5khz.yaml")


def _ref_loop(plant, ctrl, gain=1.0, extra_delay_ticks=0):
    """Closed loop by python-control: ZOH plant (u -> leg accels), z^-1 on the force the
    sample sees, optional pure delays, controller; positive feedback u = K y."""
    ts = ctrl.sample_time_s
    P = control.sample_system(
        control.ss(plant.A, plant.B[:, FORCE_SLICE], plant.C[:6], np.zeros((6, 6))), ts, "zoh"
    )
    # the sample sees the held force u[k-1] through D: y = C x + D u[k-1]
    z1 = control.ss(np.zeros((6, 6)), np.eye(6), np.eye(6), np.zeros((6, 6)), ts)
    Dyu = control.ss([], [], [], plant.D[:6, FORCE_SLICE], ts)
    G = P + Dyu * z1
    for _ in range(extra_delay_ticks):
        G = G * z1
    K = control.ss(ctrl.A, ctrl.B, ctrl.C, ctrl.D, ts)
    return control.feedback(gain * G, K, sign=+1)


def test_delayed_zoh_matches_fine_integration():
    """B0/B1 of a fractional delay equal integrating the held inputs on a fine grid."""
    A = np.array([[0.0, 1.0], [-400.0, -3.0]])
    B = np.array([[0.0], [1.0]])
    T, d = 1e-3, 1.3
    Ad, B0, B1, m = delayed_zoh(A, B, T, d)
    assert m == 1
    # x[k+1] from x = 0 with u[k-m] = 1 (new) and u[k-m-1] = 0 (old): only B0 contributes
    n = 20000
    h = T / n
    f = d - m
    x = np.zeros(2)
    E = scipy.linalg.expm(A * h)
    G = np.linalg.solve(A, (E - np.eye(2)) @ B)[:, 0]
    for i in range(n):
        u = 1.0 if i * h >= f * T - 1e-15 else 0.0
        x = E @ x + G * u
    np.testing.assert_allclose(x, B0[:, 0], rtol=1e-6)
    np.testing.assert_allclose(B0 + B1, np.linalg.solve(A, (Ad - np.eye(2)) @ B), rtol=1e-10)


@pytest.mark.parametrize("delay", [0, 1, 2])
def test_closed_loop_poles_match_python_control(delay):
    ref = _ref_loop(PLANT, C5, extra_delay_ticks=delay)
    ours = closed_loop(PLANT, C5, delay_ticks=float(delay))
    a = np.sort(np.abs(np.linalg.eigvals(ours.A)))[-12:]
    b = np.sort(np.abs(ref.poles()))[-12:]
    np.testing.assert_allclose(a, b, atol=1e-6)


@pytest.mark.parametrize("delay", [0.3, 0.8, 1.5])
def test_actuation_latency_does_not_delay_the_excitation(delay):
    """With no controller the latency of the commands cannot matter: the base excitation's
    response equals python-control's ZOH plant (a regression: the exogenous inputs were
    discretized with the delayed input matrix, scaling them by about 1 - f)."""
    from hilrt.rt.formats.ssfile import zero_controller

    ts = 1e-3
    cl = closed_loop(PLANT, zero_controller(ts), delay_ticks=delay)
    ref = control.sample_system(control.ss(PLANT.A, PLANT.B, PLANT.C, PLANT.D), ts, "zoh")
    w = 2 * np.pi * np.array([5.0, 14.3, 40.0])
    z = np.exp(1j * w * ts)
    for zk in z:
        ours = cl.C[: PLANT.C.shape[0]] @ np.linalg.solve(zk * np.eye(cl.nstates) - cl.A, cl.B)
        ours += cl.D[: PLANT.C.shape[0]]
        theirs = ref.C @ np.linalg.solve(zk * np.eye(ref.nstates) - ref.A, ref.B[:, :9])
        theirs += ref.D[:, :9]
        np.testing.assert_allclose(ours, theirs, rtol=1e-8, atol=1e-10)


def test_fractional_delay_interpolates_between_integer_delays():
    """d -> 1 from below approaches d = 1 (the modified-z plant is continuous in d)."""
    a = np.linalg.eigvals(closed_loop(PLANT, C5, delay_ticks=1.0).A)
    b = np.linalg.eigvals(closed_loop(PLANT, C5, delay_ticks=1.0 - 1e-9).A)
    assert abs(np.max(np.abs(a)) - np.max(np.abs(b))) < 1e-6


@pytest.fixture(scope="module")
def margins5():
    return compute_margins(PLANT, C5, band_hz=(5.0, 100.0), requirements=Requirements())


def test_gain_margin_is_where_the_reference_loop_goes_unstable(margins5):
    gm = 10 ** (margins5.gain_up_db / 20)
    assert math.isfinite(gm)
    below = np.max(np.abs(_ref_loop(PLANT, C5, gain=gm * 0.99).poles()))
    above = np.max(np.abs(_ref_loop(PLANT, C5, gain=gm * 1.01).poles()))
    assert below < 1.0 < above


def test_an_offset_step_above_its_fraction_is_a_named_failure(margins5):
    st = margins5.offset_step
    assert st is not None and st.peak_a > 0
    limit = C5.saturation.current_limit_a
    tight = Requirements(offset_step_current_fraction=0.5 * st.peak_a / limit)
    assert any(f.startswith("sensor offset step: ") for f in failures(margins5, tight))
    loose = Requirements(offset_step_current_fraction=2.0 * st.peak_a / limit)
    assert not any(f.startswith("sensor offset step") for f in failures(margins5, loose))


def test_disk_margin_is_conservative(margins5):
    """Any uniform gain inside the disk is stable: the disk's gain bound <= the real margin."""
    a = margins5.disk_margin
    assert 0 < a < 2
    assert 20 * math.log10((2 + a) / (2 - a)) <= margins5.gain_up_db + 1e-6


def _controller_and_zoh_plant(ctrl):
    """python-control's K(z) and ZOH plant P(z) (leg forces -> leg accelerations)."""
    ts = ctrl.sample_time_s
    K = control.ss(ctrl.A, ctrl.B, ctrl.C, ctrl.D, ts)
    P = control.sample_system(
        control.ss(PLANT.A, PLANT.B[:, FORCE_SLICE], PLANT.C[:6], PLANT.D[:6, FORCE_SLICE]),
        ts,
        "zoh",
    )
    return K, P


def test_offset_step_matches_python_controls_step_response():
    """Peak leg current after a 10 mg step on one accelerometer: python-control's step
    response of u = K (G u + n), G the ZOH plant with the held force seen through D."""
    ts = C5.sample_time_s
    P = control.sample_system(
        control.ss(PLANT.A, PLANT.B[:, FORCE_SLICE], PLANT.C[:6], np.zeros((6, 6))), ts, "zoh"
    )
    z1 = control.ss(np.zeros((6, 6)), np.eye(6), np.eye(6), np.zeros((6, 6)), ts)
    G = P + control.ss([], [], [], PLANT.D[:6, FORCE_SLICE], ts) * z1
    K = control.ss(C5.A, C5.B, C5.C, C5.D, ts)
    T = control.feedback(K, G, sign=+1)
    k_m = C5.saturation.force_constant_n_per_a
    t = np.arange(round(1.0 / ts)) * ts  # the peak comes well within 1 s
    y = control.step_response(T, T=t).outputs * 0.0980665 / k_m  # (legs, channels, time)
    st = offset_step(PLANT, C5, 0.0, 0.0980665, k_m)
    assert st.peak_a == pytest.approx(np.max(np.abs(y)), rel=1e-6)
    leg, ch, k = np.unravel_index(np.argmax(np.abs(y)), y.shape)
    assert (st.leg, st.channel) == (leg, ch) and st.at_s == pytest.approx(t[k])
    assert st.end_a < 0.05 * st.peak_a  # decayed within the horizon (the high-pass)


def test_offset_current_matches_python_control_dc_gain():
    """Steady current for a 10 mg offset, against control's DC gain of the loop (no high-pass)."""
    for ctrl in (C5, load_controller(CONTROLLERS_DIR / "hinf_1khz.yaml")):
        K, P = _controller_and_zoh_plant(ctrl)
        # u = K (P u + n)  ->  u = (I - K P)^-1 K n at z = 1
        T = control.feedback(K, P, sign=+1)
        k_m = ctrl.saturation.force_constant_n_per_a
        dc = np.asarray(T.dcgain()).reshape(6, 6) * 0.0980665 / k_m
        i, ch = offset_current(PLANT, ctrl, 0.0, 0.0980665, k_m)
        assert i == pytest.approx(np.max(np.abs(dc)), rel=1e-6, abs=1e-9)
        assert np.max(np.abs(dc[:, ch])) == pytest.approx(i, rel=1e-6, abs=1e-9)


def test_per_leg_spring_perturbation_equals_a_rebuilt_plant():
    platform = load_platform(PLATFORM_FILE)
    s = dataclasses.replace(nominal_sample(), stiffness=np.full(6, 1.1))
    ours = perturbed_plant(platform, s)
    stiffer = dataclasses.replace(
        platform, leg_stiffness_n_per_m=platform.leg_stiffness_n_per_m * 1.1
    )
    ref = build_plant(stiffer, "undamped")
    np.testing.assert_allclose(
        np.sort_complex(np.linalg.eigvals(ours.A)),
        np.sort_complex(np.linalg.eigvals(ref.A)),
        rtol=1e-9,
    )
    np.testing.assert_allclose(ours.C, ref.C, rtol=1e-9, atol=1e-9)


def test_sample_gains_enter_the_loop():
    """Actuator x g and sensor x 1/g on every leg cancel exactly (same closed-loop poles)."""
    g = 1.3
    a = closed_loop(PLANT, C5, actuator_gain=g, sensor_gain=1 / g).A
    b = closed_loop(PLANT, C5).A
    np.testing.assert_allclose(
        np.sort(np.abs(np.linalg.eigvals(a))), np.sort(np.abs(np.linalg.eigvals(b))), atol=1e-8
    )
    assert isinstance(nominal_sample(), Sample)


@pytest.mark.parametrize(
    ("section", "field"),
    [
        ({"requirements": {"gain_margin_up_db": "six"}}, "requirements.gain_margin_up_db"),
        ({"requirements": {"nope": 1}}, "requirements.nope"),
        ({"tolerances": {"damping_factor": [2.0, 3.0]}}, "tolerances.damping_factor"),
        ({"tolerances": {"samples": -1}}, "tolerances.samples"),
    ],
)
def test_bad_requirements_and_tolerances_name_the_field(section, field):
    with pytest.raises(InputError, match=field.replace(".", r"\.")):
        parse_requirements(section, "p.yaml")
        parse_tolerances(section, "p.yaml")


def test_defaults_for_platform_1_files():
    assert parse_requirements({}, None) == Requirements()
    assert parse_tolerances({}, None) == Tolerances()


# ---------------------------------------------------------------- the shipped controllers


def _ref_fractional_loop(plant, ctrl, gain: float, delay_ticks: float) -> np.ndarray:
    """Closed-loop A of the loop with a command landing ``delay_ticks`` after the sample,
    built from scratch with scipy's expm (not rt.sampled): the force u[k] is held from
    (k + d) T; the sample at k T sees the force held then through D (u[k - m - 1])."""
    ts = ctrl.sample_time_s
    A, Bu, Cy, Dy = plant.A, plant.B[:, FORCE_SLICE], plant.C[:6], plant.D[:6, FORCE_SLICE]
    n = A.shape[0]
    m = math.floor(delay_ticks)
    f = delay_ticks - m

    def phi_gamma(t):
        M = scipy.linalg.expm(np.block([[A, Bu], [np.zeros((6, n + 6))]]) * t)
        return M[:n, :n], M[:n, n:]

    Phi, _ = phi_gamma(ts)
    Pa, G0 = phi_gamma((1 - f) * ts)  # the new command, held for (1 - f) T
    _, Gf = phi_gamma(f * ts)
    G1 = Pa @ Gf  # the previous command, held for the first f T
    # state [x, u[k-1], ..., u[k-m-1]]: the plant uses u[k-m] (new) and u[k-m-1] (old)
    q = m + 1
    N = n + 6 * q
    Aa = np.zeros((N, N))
    Aa[:n, :n] = Phi
    col = lambda j: slice(n + 6 * (j - 1), n + 6 * j)  # noqa: E731  u[k-j]
    Bnew = np.zeros((N, 6))
    if m == 0:
        Bnew[:n] = G0 * gain
    else:
        Aa[:n, col(m)] = G0 * gain
    Aa[:n, col(m + 1)] += G1 * gain
    Bnew[col(1)] = np.eye(6)
    for j in range(2, q + 1):
        Aa[col(j), col(j - 1)] = np.eye(6)
    Cs = np.zeros((6, N))
    Cs[:, :n] = Cy
    Cs[:, col(m + 1)] = Dy * gain
    Ak, Bk, Ck, Dk = ctrl.A, ctrl.B, ctrl.C, ctrl.D
    nk = Ak.shape[0]
    # u[k] = Ck xk + Dk y[k], xk+ = Ak xk + Bk y[k], y[k] = Cs X[k]
    top = np.hstack([Aa + Bnew @ Dk @ Cs, Bnew @ Ck])
    bot = np.hstack([Bk @ Cs, Ak])
    return np.vstack([top, bot]) if nk else Aa + Bnew @ Dk @ Cs


SHIPPED = ("hinf_5khz.yaml", "hinf_1khz.yaml", "hinf_10khz.yaml")


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_controller_meets_the_requirements_in_an_independent_loop(name):
    """Every shipped controller against the shipped undamped plant, at its recorded nominal
    latency, in a loop built here: stable for uniform gain 0.05 .. +6 dB, for 0 .. nominal
    + 1.5 ticks of latency, 10 mg offset current <= 10 % of the limit (python-control DC
    gain) and as a step <= its fraction of the limit, z reduction >= its design target
    (frequency response of this loop) unless the controller records that it misses it."""
    ctrl = load_controller(CONTROLLERS_DIR / name)
    req = parse_requirements(load_yaml_mapping(PLATFORM_FILE), None)
    nom = float(ctrl.provenance["margins"]["nominal_latency_ticks"])
    rho = lambda g, d: np.max(np.abs(np.linalg.eigvals(_ref_fractional_loop(PLANT, ctrl, g, d))))  # noqa: E731
    assert rho(1.0, nom) < 1.0
    # the reference loop is the project's loop (same eigenvalues), independently built
    ours = np.max(np.abs(np.linalg.eigvals(closed_loop(PLANT, ctrl, delay_ticks=nom).A)))
    assert rho(1.0, nom) == pytest.approx(ours, abs=1e-9)
    g_up = 10 ** (req.gain_margin_up_db / 20)
    for g in np.concatenate([np.linspace(0.05, 1.0, 12), np.geomspace(1.0, g_up, 25)]):
        assert rho(g, nom) < 1.0, f"unstable at gain {g:.3f}"
    for d in np.arange(0.0, nom + req.latency_ticks + 1e-9, 0.05):
        assert rho(1.0, d) < 1.0, f"unstable at latency {d:.2f} ticks"
    # offset: u = (I - K P)^-1 K n at z = 1, python-control's DC gains
    ts = ctrl.sample_time_s
    K, P = _controller_and_zoh_plant(ctrl)
    K1, P1 = np.asarray(K.dcgain()).reshape(6, 6), np.asarray(P.dcgain()).reshape(6, 6)
    amps = np.linalg.solve(np.eye(6) - K1 @ P1, K1) * req.offset_mps2
    amps /= ctrl.saturation.force_constant_n_per_a
    assert np.max(np.abs(amps)) <= req.offset_current_fraction * ctrl.saturation.current_limit_a
    # ... and as a step (offset_step: python-control's step response above)
    st = offset_step(PLANT, ctrl, nom, req.offset_mps2, ctrl.saturation.force_constant_n_per_a)
    assert st.peak_a <= req.offset_step_current_fraction * ctrl.saturation.current_limit_a
    # z reduction: peak |payload z / base z| open (continuous) vs this closed loop (sampled)
    zi = 2
    pz = next(i for i, sig in enumerate(PLANT.outputs) if sig.name == "payload_accel_z")
    f = np.geomspace(5.0, 100.0, 4000)
    s = 2j * np.pi * f
    A, B, C, D = PLANT.A, PLANT.B[:, zi], PLANT.C[pz], PLANT.D[pz, zi]
    open_db = 20 * np.log10(
        max(abs(C @ np.linalg.solve(sk * np.eye(A.shape[0]) - A, B) + D) for sk in s)
    )
    cl = closed_loop(PLANT, ctrl, delay_ticks=nom)
    Acl, Bcl, Ccl, Dcl = cl.A, cl.B[:, zi], cl.C[pz], cl.D[pz, zi]
    z = np.exp(s * ts)
    closed_db = 20 * np.log10(
        max(abs(Ccl @ np.linalg.solve(zk * np.eye(Acl.shape[0]) - Acl, Bcl) + Dcl) for zk in z)
    )
    # a controller shipped below its z design target says so in its provenance (and only
    # then): the verdict found here is the recorded one
    overridden = ctrl.provenance.get("requirements_overridden", [])
    recorded_miss = any(f.startswith("z reduction:") for f in overridden)
    assert (open_db - closed_db < req.z_reduction_design_target_db) == recorded_miss
