"""The H-infinity design: the shipped controller checked independently of tools/design/pipeline.py
(python-control, scipy), the synthesis helpers on small known systems, and one real
`hilrt synth` run that must reproduce the shipped files.
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
import warnings
from pathlib import Path

import control
import numpy as np
import pytest
import scipy.linalg

from hilrt.rt.core.sampled import closed_loop
from hilrt.rt.errors import InputError
from hilrt.rt.formats.ssfile import file_sha256, load_controller, load_plant, to_statespace
from hilrt.rt.formats.yamlio import load_yaml_mapping
from hilrt.rt.paths import CONTROLLERS_DIR, PLANTS_DIR, PLATFORM_FILE, PROJECT_ROOT
from hilrt.tools.design.platform import parse_platform
from hilrt.tools.design.synthesis import (
    check_rate,
    generalized_plant,
    parse_settings,
    reduce_controller,
    split_modes,
)

CONTROLLER = CONTROLLERS_DIR / "hinf_5khz.yaml"
UNDAMPED = PLANTS_DIR / "stewart_undamped.yaml"
PASSIVE = PLANTS_DIR / "stewart_passive.yaml"
EXCITATION_MPS2 = 0.5
BAND_HZ = (5.0, 100.0)
F_HZ = np.geomspace(*BAND_HZ, 8000)
PAYLOAD = ["payload_accel_x", "payload_accel_y", "payload_accel_z"]
FORCES = [f"leg{i}_force" for i in range(1, 7)]


def _hsv_discrete(A, B, C) -> np.ndarray:
    """Hankel singular values of a stable discrete system from its two Gramians."""
    Wc = scipy.linalg.solve_discrete_lyapunov(A, B @ B.T)
    Wo = scipy.linalg.solve_discrete_lyapunov(A.T, C.T @ C)
    return np.sort(np.sqrt(np.abs(np.linalg.eigvals(Wc @ Wo))))[::-1]


def _hsv_continuous(A, B, C) -> np.ndarray:
    Wc = scipy.linalg.solve_continuous_lyapunov(A, -B @ B.T)
    Wo = scipy.linalg.solve_continuous_lyapunov(A.T, -C.T @ C)
    return np.sort(np.sqrt(np.abs(np.linalg.eigvals(Wc @ Wo))))[::-1]


def sampled_loop(plant_path: Path, controller_path: Path) -> control.StateSpace:
    """The loop under the sim driver's timing, built with python-control only.

    The plant is sampled with ZOH (control.sample_system); the leg forces reach the
    accelerometers' feedthrough one tick late (a DAQ samples before it writes), so the
    force feedthrough D_u moves onto a one-tick delay state u_prev.
    """
    K = to_statespace(controller_path)
    P = to_statespace(plant_path)
    Pd = control.sample_system(P, K.dt, method="zoh")
    n, nw = Pd.nstates, 9
    A = np.block([[Pd.A, np.zeros((n, 6))], [np.zeros((6, n + 6))]])
    B = np.block([[Pd.B], [np.zeros((6, nw)), np.eye(6)]])
    C = np.hstack([Pd.C, Pd.D[:, nw:]])
    D = np.hstack([Pd.D[:, :nw], np.zeros((Pd.noutputs, 6))])
    plant = control.ss(
        A, B, C, D, K.dt, inputs=P.input_labels, outputs=P.output_labels, name="plant"
    )
    with warnings.catch_warnings():  # the wrench inputs and the strokes stay unconnected
        warnings.filterwarnings("ignore", "Unused", UserWarning)
        return control.interconnect(
            [plant, K], inputs=["base_accel_z"], outputs=PAYLOAD + FORCES, name="loop"
        )


def _peaks(sys, f_hz=F_HZ) -> tuple[np.ndarray, np.ndarray]:
    """Peak gain over the band per output of a SISO-input system, and where."""
    r = sys.frequency_response(2 * np.pi * f_hz)
    mag = np.abs(np.asarray(r.complex)).reshape(sys.noutputs, len(f_hz))
    return mag.max(axis=1), f_hz[mag.argmax(axis=1)]


@pytest.fixture(scope="module")
def controller():
    return load_controller(CONTROLLER)


@pytest.fixture(scope="module")
def loop():
    return sampled_loop(UNDAMPED, CONTROLLER)


# ---------------------------------------------------------------- the shipped controller


def test_shipped_controller_is_stable_and_labelled(controller):
    assert controller.sample_time_s == 1.0 / 5000.0
    assert np.max(np.abs(np.linalg.eigvals(controller.A))) < 1.0
    assert controller.saturation.current_limit_a == 0.42
    gamma = controller.provenance["gamma"]
    assert math.isfinite(gamma) and gamma > 0


def test_shipped_files_are_current(controller):
    """The controller names the exact platform and plant files it was designed from."""
    assert controller.provenance["platform_sha256"] == file_sha256(PLATFORM_FILE)
    assert controller.provenance["plant_sha256"] == file_sha256(UNDAMPED)


def _unfold(controller):
    """The reduced discrete controller inside the shipped one: strip the 6 high-pass states
    (first) and the gain backoff (design.py's fold order), using only the file's matrices."""
    prov = controller.provenance
    beta = prov["gain_backoff"]
    A, B, C, D = controller.A, controller.B, controller.C, controller.D
    if prov.get("sensor_high_pass_hz") is None:
        return A, B, C * beta, D * beta
    b = B[0, 0]  # high-pass: xh+ = a xh + b y, yh = c xh + d y; K sees yh
    assert np.allclose(B[:6], b * np.eye(6)) and np.allclose(A[:6, 6:], 0.0)
    a = A[0, 0]
    d = (1.0 + a) / 2.0  # Tustin of s/(s+w): a = (2 - wT)/(2 + wT), d = 2/(2 + wT)
    return A[6:, 6:], B[6:] / d, C[:, 6:] * beta, D / d * beta


def test_hankel_singular_values(controller):
    hsv = np.asarray(controller.provenance["hankel_singular_values"], dtype=float)
    assert hsv.ndim == 1 and len(hsv) >= controller.provenance["reduced_order"]
    assert np.all(np.isfinite(hsv)) and np.all(hsv >= 0)
    assert np.all(np.diff(hsv) <= 0)
    # Balanced truncation keeps the leading HSVs and (prewarped) Tustin preserves them:
    # the reduced discrete controller's own HSVs are the first n of the reported ones.
    Ak, Bk, Ck, _ = _unfold(controller)
    own = _hsv_discrete(Ak, Bk, Ck)
    np.testing.assert_allclose(own, hsv[: Ak.shape[0]], rtol=1e-6)


def test_no_dc_gain_from_the_sensors(controller):
    """The folded high-pass: K(z = 1) = 0, so a static sensor offset commands no force."""
    A, B, C, D = controller.A, controller.B, controller.C, controller.D
    k1 = D + C @ np.linalg.solve(np.eye(A.shape[0]) - A, B)
    assert np.max(np.abs(k1)) < 1e-6 * np.max(np.abs(_unfold(controller)[3]))


def test_sampled_loop_is_stable(controller, loop):
    plant = load_plant(UNDAMPED)
    ours = np.max(np.abs(np.linalg.eigvals(loop.A)))
    theirs = np.max(np.abs(np.linalg.eigvals(closed_loop(plant, controller).A)))
    assert ours < 1.0 and theirs < 1.0
    assert ours == pytest.approx(theirs, abs=1e-9)
    # the passive plant (more damping) must be stable under the same controller
    passive = sampled_loop(PASSIVE, CONTROLLER)
    assert np.max(np.abs(np.linalg.eigvals(passive.A))) < 1.0


def test_isolation_and_current_at_half_a_metre_per_s2(controller, loop):
    open_peak, _ = _peaks(to_statespace(UNDAMPED)[PAYLOAD, "base_accel_z"])
    closed, f_closed = _peaks(loop)
    open_db = 20 * np.log10(open_peak)
    closed_db = 20 * np.log10(closed[:3])
    assert open_db[2] - closed_db[2] >= 14.0  # z resonance magnification (the requirement)
    assert np.all(closed_db < open_db)  # better on every axis
    force_peak_n = closed[3:] * EXCITATION_MPS2
    current_a = force_peak_n / controller.saturation.force_constant_n_per_a
    assert np.max(current_a) <= 0.42
    # the design tool's own figures agree with this independent computation
    checks = controller.provenance["checks"]
    np.testing.assert_allclose(closed_db, checks["peak_magnification_db_discrete"], atol=0.02)
    assert np.max(current_a) == pytest.approx(checks["peak_leg_current_a_at_0p5_mps2"], rel=2e-3)
    assert np.all((f_closed[:3] > 5.0) & (f_closed[:3] < 100.0))


# ---------------------------------------------------------------- helpers on known systems


def test_split_modes_preserves_the_system():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(8, 8))
    B, C = rng.normal(size=(8, 2)), rng.normal(size=(3, 8))
    (A1, B1, C1), (A2, B2, C2) = split_modes(A, B, C, lambda re, im: re < 0)
    ev = np.linalg.eigvals(A)
    assert np.all(np.linalg.eigvals(A1).real < 0) and np.all(np.linalg.eigvals(A2).real >= 0)
    assert A1.shape[0] == np.sum(ev.real < 0)
    for s in (0.3j, 1.0 + 2.0j, -4.0):
        full = C @ np.linalg.solve(s * np.eye(8) - A, B)
        parts = C1 @ np.linalg.solve(s * np.eye(len(A1)) - A1, B1)
        parts = parts + C2 @ np.linalg.solve(s * np.eye(len(A2)) - A2, B2)
        np.testing.assert_allclose(parts, full, rtol=1e-9, atol=1e-12)


def test_reduce_controller_on_a_known_system():
    """Fast modes residualized (DC gain kept), HSVs equal the Gramians', order as asked."""
    rng = np.random.default_rng(5)
    slow = -np.diag([1.0, 2.0, 5.0, 10.0, 30.0, 60.0])
    fast = -np.diag([1e5, 2e5])
    A = scipy.linalg.block_diag(slow, fast)
    T = rng.normal(size=(8, 8))
    A = T @ A @ np.linalg.inv(T)
    B, C, D = rng.normal(size=(8, 2)), rng.normal(size=(2, 8)), rng.normal(size=(2, 2))
    K = control.ss(A, B, C, D)
    red = reduce_controller(K, 6, fast_limit_rad_s=1e4)
    assert (red.full_order, red.residualized_fast_modes, red.unstable_modes) == (8, 2, 0)
    assert red.order == 6
    # with every slow mode kept, the DC gain is exactly preserved by residualization
    dc_full = D - C @ np.linalg.solve(A, B)
    dc_red = red.D - red.C @ np.linalg.solve(red.A, red.B)
    np.testing.assert_allclose(dc_red, dc_full, rtol=1e-8)
    # HSVs of the slow part, independently from its Gramians
    (As, Bs, Cs), _ = split_modes(A, B, C, lambda re, im: math.hypot(re, im) < 1e4)
    np.testing.assert_allclose(red.hankel_singular_values, _hsv_continuous(As, Bs, Cs), rtol=1e-6)
    # truncation to 3: a balanced system whose own HSVs are the leading three
    red3 = reduce_controller(K, 3, fast_limit_rad_s=1e4)
    np.testing.assert_allclose(
        _hsv_continuous(red3.A, red3.B, red3.C), red.hankel_singular_values[:3], rtol=1e-6
    )


def test_generalized_plant_dimensions_and_delay():
    data = load_yaml_mapping(PLATFORM_FILE)
    platform = parse_platform(data, "p.yaml")
    settings = parse_settings(data, "p.yaml")
    plant = load_plant(UNDAMPED)
    P0 = generalized_plant(platform, plant, settings)
    P1 = generalized_plant(platform, plant, settings, delay_s=2e-4)
    # plant 12 + 6 copies of each weight's states, and 6 Pade states for the delay
    nw = sum(len(settings.weights[k].den) - 1 for k in ("W1", "Wu", "Wn"))
    assert (P0.nstates, P1.nstates) == (12 + 6 * nw, 18 + 6 * nw)
    assert (P0.ninputs, P0.noutputs) == (18, 18)
    # the all-pass Pade factor changes phase, never gain, of u -> y
    w = 2 * np.pi * np.array([20.0, 300.0, 2000.0])
    g0 = np.asarray(P0[12:, 12:].frequency_response(w).complex)
    g1 = np.asarray(P1[12:, 12:].frequency_response(w).complex)
    assert not np.allclose(g0, g1)
    s0 = [np.linalg.svd(g0[:, :, k], compute_uv=False) for k in range(3)]
    s1 = [np.linalg.svd(g1[:, :, k], compute_uv=False) for k in range(3)]
    np.testing.assert_allclose(s1, s0, rtol=1e-9)


def test_generalized_plant_with_base_acceleration_disturbance():
    """disturbance: base_acceleration: w is the base acceleration (3); the measurement rows
    from w are the plant file's leg accelerations from base acceleration, exactly."""
    import dataclasses

    data = load_yaml_mapping(PLATFORM_FILE)
    platform = parse_platform(data, "p.yaml")
    settings = dataclasses.replace(parse_settings(data, "p.yaml"), disturbance="base_acceleration")
    plant = load_plant(UNDAMPED)
    P = generalized_plant(platform, plant, settings)
    assert (P.ninputs, P.noutputs) == (15, 18)
    ref = to_statespace(UNDAMPED)
    w = 2 * np.pi * np.array([3.0, 14.3, 60.0])
    got = np.asarray(P[12:, :3].frequency_response(w).complex)
    want = np.asarray(ref[:6, :3].frequency_response(w).complex)
    np.testing.assert_allclose(got, want, rtol=1e-8, atol=1e-9 * np.abs(want).max())
    bad = {**data, "synthesis": {**data["synthesis"], "disturbance": "noise"}}
    with pytest.raises(InputError) as info:
        parse_settings(bad, "p.yaml")
    assert info.value.field == "synthesis.disturbance"


@pytest.mark.parametrize(
    ("key", "value", "field"),
    [
        ("Wu", {"num": [80.0, 8.0], "den": [1.0, 500.0, 50.0]}, "synthesis.weights.Wu"),
        ("Wu", {"num": [0.0, 80.0, 8.0], "den": [1.0, 500.0, 50.0]}, "synthesis.weights.Wu"),
        ("W1", {"num": [1.0, 1.0], "den": [1.0, -1.0]}, "synthesis.weights.W1"),
        ("Wn", {"num": [1.0, 2.0, 3.0], "den": [1.0, 3.0]}, "synthesis.weights.Wn"),
        ("Wn", {"num": "s+300", "den": [1.0, 3000.0]}, "synthesis.weights.Wn"),
        ("Wd", -1.0, "synthesis.weights.Wd"),
    ],
)
def test_parse_settings_refuses_bad_weights(key, value, field):
    data = load_yaml_mapping(PLATFORM_FILE)
    data["synthesis"]["weights"][key] = value
    with pytest.raises(InputError) as info:
        parse_settings(data, "p.yaml")
    assert (info.value.source, info.value.field) == ("p.yaml", field)


def test_check_rate():
    check_rate(200.0, (5.0, 100.0), "p.yaml", "synthesis.rate_hz")
    with pytest.raises(InputError) as info:
        check_rate(199.0, (5.0, 100.0), "p.yaml", "synthesis.rate_hz")
    assert info.value.field == "synthesis.rate_hz" and "twice" in info.value.message


# ---------------------------------------------------------------- one real synthesis


@pytest.fixture(scope="module")
def synth_run(tmp_path_factory):
    """`hilrt synth` on the shipped platform file, writing into a temp folder (~40 s)."""
    out = tmp_path_factory.mktemp("synth")
    target = out / "hinf_5khz.yaml"
    # the shipped designs miss requirements the platform file declares (docs/model.md): the
    # reproduction must miss the same ones, so it writes with --accept-failures
    cmd = ["synth", str(PLATFORM_FILE), "-o", str(target), "--accept-failures"]
    proc = subprocess.run(
        [sys.executable, "-m", "hilrt.tools.cli.main", *cmd],
        capture_output=True,
        text=True,
        cwd=PROJECT_ROOT,
        timeout=600,
    )
    return proc, out


def test_synth_reproduces_the_shipped_files(synth_run):
    proc, out = synth_run
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    written = load_controller(out / "hinf_5khz.yaml").provenance
    shipped_prov = load_controller(CONTROLLERS_DIR / "hinf_5khz.yaml").provenance

    def names(failures):
        return sorted(f.split(" ")[0:3] for f in failures)

    assert names(written["margins"]["failures"]) == names(shipped_prov["margins"]["failures"])
    assert names(written.get("requirements_overridden", [])) == names(
        shipped_prov.get("requirements_overridden", [])
    )
    assert sorted(p.name for p in out.iterdir()) == [
        "hinf_5khz.yaml",
        "stewart_passive.yaml",
        "stewart_undamped.yaml",
    ]
    for name in ("stewart_undamped.yaml", "stewart_passive.yaml"):
        new, shipped = load_plant(out / name), load_plant(PLANTS_DIR / name)
        for key in "ABCD":
            a, b = getattr(new, key), getattr(shipped, key)  # to rounding: OpenBLAS
            np.testing.assert_allclose(  # picks its kernels by CPU (DYNAMIC_ARCH)
                a, b, rtol=1e-13, atol=1e-15 * np.abs(b).max(), err_msg=f"{name} {key}"
            )
    # The same controller, though not the same matrices on every CPU (OpenBLAS picks its
    # kernels by CPU): the full-order H-infinity controller's weakly observable modes move
    # with rounding (its small Hankel singular values differ by tens of per cent between
    # an Intel and an AMD machine), and the two leading ones nearly coincide (171.58 /
    # 171.50), so the reduced basis rotates. Compared is what a realization cannot change
    # and what the reduction keeps: gamma, the frequency response, the margins.
    new, shipped = load_controller(out / "hinf_5khz.yaml"), load_controller(CONTROLLER)
    assert new.n_states == shipped.n_states
    assert new.provenance["gamma"] == pytest.approx(shipped.provenance["gamma"], rel=1e-9)
    f_hz = np.geomspace(0.1, 0.45 / new.sample_time_s, 400)
    h_new, h_shipped = (
        control.ss(c.A, c.B, c.C, c.D, c.sample_time_s).frequency_response(2 * np.pi * f_hz).complex
        for c in (new, shipped)
    )
    gap = np.abs(h_new - h_shipped).max(axis=(0, 1)) / np.abs(h_shipped).max(axis=(0, 1))
    assert gap.max() < 1e-2, (gap.max(), f_hz[gap.argmax()])
    m_new, m_shipped = new.provenance["margins"], shipped.provenance["margins"]
    for key in ("gain_up_db", "disk_margin", "z_reduction_db"):
        assert m_new[key] == pytest.approx(m_shipped[key], abs=0.01), key


def test_synth_prints_gamma_and_hsvs(synth_run):
    proc, out = synth_run
    m = re.search(r"^gamma: (\S+)", proc.stdout, re.MULTILINE)
    assert m, proc.stdout
    gamma = float(m.group(1))
    assert math.isfinite(gamma) and gamma > 0
    written = load_controller(out / "hinf_5khz.yaml").provenance
    assert gamma == pytest.approx(written["gamma"], abs=5e-5)  # printed with 4 decimals
    m = re.search(r"^Hankel singular values: (.+)$", proc.stdout, re.MULTILINE)
    hsv = np.array([float(v) for v in m.group(1).split()])
    assert np.all(np.isfinite(hsv)) and np.all(hsv >= 0) and np.all(np.diff(hsv) <= 0)
    np.testing.assert_allclose(hsv, written["hankel_singular_values"], rtol=5e-3)
    m = re.search(r"^peak leg current over the sweep: (\S+) A", proc.stdout, re.MULTILINE)
    assert float(m.group(1)) <= 0.42


def test_weights_by_rate_replace_the_named_weights_at_that_rate_only():
    import copy
    from dataclasses import replace

    data = copy.deepcopy(load_yaml_mapping(PLATFORM_FILE))
    own = {"num": [1.0, 200.0], "den": [1.0, 2000.0]}
    data["synthesis"]["weights_by_rate"] = {1000: {"Wu": own}}
    s = parse_settings(data, "p.yaml")
    at_1k = replace(s, rate_hz=1000.0).at_rate()
    assert at_1k.weights["Wu"].num == (1.0, 200.0) and at_1k.weights["Wu"].den == (1.0, 2000.0)
    assert at_1k.weights["W1"] == s.weights["W1"] and at_1k.weights["Wn"] == s.weights["Wn"]
    assert replace(s, rate_hz=5000.0).at_rate().weights == s.weights
    assert replace(s, rate_hz=1000.0).with_weights("paper", "p.yaml").weights_by_rate == {}
    for bad in ({1000: {"Wx": own}}, {1000: {"Wu": {"num": [1.0], "den": [1.0, -2.0]}}}):
        data["synthesis"]["weights_by_rate"] = bad
        with pytest.raises(InputError, match=r"synthesis\.weights_by_rate\.1000"):
            parse_settings(data, "p.yaml")
