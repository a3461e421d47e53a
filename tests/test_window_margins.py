"""Margins over the declared latency window (tools/design/margins.py), against a sampled loop
built here with scipy alone from the plant and controller files' text.

The reference loop: the files read with yaml, the period split at the landing time d T into
two zero-order-hold steps (scipy.signal.cont2discrete), the previous command held over
[0, d T) and the new one over [d T, T), the accelerometers' direct response to the force
applied at the sample instant; the gain margin is the smallest uniform gain g > 1 at which
an eigenvalue reaches the unit circle (a 0.25 dB grid, then brentq).
"""

from __future__ import annotations

import itertools
import math
import re

import numpy as np
import pytest
import scipy.optimize
import scipy.signal
import yaml

from hilrt.rt.paths import CONTROLLERS_DIR, PLANTS_DIR
from hilrt.tools.design.check import check
from hilrt.tools.design.margins import LATENCY_GRID_TICKS, latency_grid, worst_over

CONTROLLER_1KHZ = CONTROLLERS_DIR / "hinf_1khz.yaml"
PLANT = PLANTS_DIR / "stewart_undamped.yaml"


def _matrices(path):
    doc = yaml.safe_load(path.read_text())
    mats = {k: np.atleast_2d(np.asarray(doc[k], dtype=float)) for k in "ABCD"}
    return doc, mats


def _reference_loop(d_ticks: float):
    """g -> closed-loop matrix of the 1 kHz controller and the undamped plant, commands
    landing d_ticks (0 < d < 1) after the sample, every leg force times g."""
    assert 0.0 < d_ticks < 1.0
    pdoc, P = _matrices(PLANT)
    cdoc, K = _matrices(CONTROLLER_1KHZ)
    T = float(cdoc["sample_time_s"])
    force = [i for i, s in enumerate(pdoc["inputs"]) if s["name"].endswith("_force")]
    accel = [i for i, s in enumerate(pdoc["outputs"]) if re.fullmatch(r"leg\d_accel", s["name"])]
    assert len(force) == len(accel) == 6
    A, B = P["A"], P["B"][:, force]
    Cy, Dy = P["C"][accel], P["D"][np.ix_(accel, force)]
    n, nk = A.shape[0], K["A"].shape[0]
    zero = np.zeros((n, 6))
    Phi1, Gam1, *_ = scipy.signal.cont2discrete((A, B, np.eye(n), zero), d_ticks * T, "zoh")
    Phi2, Gam2, *_ = scipy.signal.cont2discrete((A, B, np.eye(n), zero), (1 - d_ticks) * T, "zoh")
    Ak, Bk, Ck, Dk = K["A"], K["B"], K["C"], K["D"]

    def closed(g: float) -> np.ndarray:
        # state [x; u_old; xk]; y = Cy x + g Dy u_old; u = Ck xk + Dk y
        Yx, Yo = Cy, g * Dy
        Ux, Uo, Uk = Dk @ Yx, Dk @ Yo, Ck
        top = Phi2 @ Phi1
        row_x = [top + g * Gam2 @ Ux, g * Phi2 @ Gam1 + g * Gam2 @ Uo, g * Gam2 @ Uk]
        row_o = [Ux, Uo, Uk]
        row_k = [Bk @ Yx, Bk @ Yo, Ak]
        return np.block([row_x, row_o, row_k])

    assert closed(1.0).shape == (n + 6 + nk, n + 6 + nk)
    return closed


def _reference_gain_margin_db(d_ticks: float) -> float:
    closed = _reference_loop(d_ticks)

    def excess(g):
        return float(np.max(np.abs(np.linalg.eigvals(closed(g))))) - 1.0

    assert excess(1.0) < 0
    grid = 10 ** (np.arange(0.0, 20.0, 0.25) / 20)
    for lo, hi in itertools.pairwise(grid):
        if excess(hi) >= 0:
            return 20 * math.log10(scipy.optimize.brentq(excess, lo, hi, xtol=1e-10))
    return math.inf


def _check_row(out: str, name: str) -> tuple[float, float]:
    """(value, worst latency in ticks) of one row of `hilrt check`'s table."""
    line = next(ln for ln in out.splitlines() if ln.strip().startswith(name))
    m = re.search(r"([-\d.]+) dB .*(?:ok|FAIL)\s+([\d.]+)(-?)\s*$", line)
    assert m, line
    at = float(m.group(2)) - (1e-6 if m.group(3) else 0.0)
    return float(m.group(1)), at


@pytest.fixture(scope="module")
def check_output():
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        check(CONTROLLER_1KHZ, plant_path=PLANT, robustness=False)
    return buf.getvalue()


def test_worst_gain_margin_of_the_1khz_controller_matches_scipy_alone(check_output):
    value_db, at_ticks = _check_row(check_output, "uniform gain margin up")
    assert 0.6 <= at_ticks <= 1.0
    ref_at = min(at_ticks, 1.0 - 1e-6)  # the reference loop is built for 0 < d < 1
    assert _reference_gain_margin_db(ref_at) == pytest.approx(value_db, abs=0.006)
    # and it is the worst: no point of the window is lower in the reference loop
    for d in (0.6, 0.8, 0.95, 1.0 - 1e-6):
        assert _reference_gain_margin_db(d) >= value_db - 0.006


def test_the_table_names_the_declared_window(check_output):
    assert "latency window 0.6-1 ticks" in check_output


def test_latency_grid_covers_the_window_and_the_left_limits():
    g = latency_grid(0.6, 2.3)
    assert g[0] == 0.6 and g[-1] == 2.3
    assert np.max(np.diff(g)) <= LATENCY_GRID_TICKS + 1e-12
    for k in (1, 2):
        assert np.any((g < k) & (g > k - 1e-5)) and np.any(np.isclose(g, k))
    assert list(latency_grid(0.0, 0.0)) == [0.0]
    assert latency_grid(1.0, 1.2)[0] == 1.0  # a window starting at a whole period: no 1-


def test_worst_over_refines_between_grid_points():
    """A parabola's minimum between grid points, and a maximum with highest=True."""
    grid = latency_grid(0.0, 1.0)
    value, at = worst_over(lambda x: (x - 0.633) ** 2 + 2.0, grid)
    assert at == pytest.approx(0.633, abs=2e-3) and value == pytest.approx(2.0, abs=1e-5)
    value, at = worst_over(lambda x: -((x - 0.21) ** 2), grid, highest=True)
    assert at == pytest.approx(0.21, abs=2e-3)


@pytest.mark.parametrize(
    "window",
    [{1000: [0.9, 1.0]}, {1000: [0.6]}, {1000: "wide"}, {-5: [0.0, 1.0]}, {1000: [0.6, 11.0]}],
)
def test_a_bad_window_names_its_field(window):
    """A window must be [low, high] around the rate's nominal (0.8 at 1 kHz), within 0..10."""
    from hilrt.rt.errors import InputError
    from hilrt.rt.formats.yamlio import load_yaml_mapping
    from hilrt.rt.paths import PLATFORM_FILE
    from hilrt.tools.design.synthesis import parse_settings

    data = load_yaml_mapping(PLATFORM_FILE)
    data["synthesis"] = dict(data["synthesis"], actuation_latency_window_ticks=window)
    with pytest.raises(InputError, match=r"synthesis\.actuation_latency_window_ticks"):
        parse_settings(data, "p.yaml")
    good = dict(data["synthesis"], actuation_latency_window_ticks={1000: [0.6, 1.0]})
    assert parse_settings(dict(data, synthesis=good), "p.yaml").actuation_latency_window_ticks == {
        1000.0: (0.6, 1.0)
    }
