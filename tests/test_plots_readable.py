"""Every plot `hilrt analyze`, `compare`, `experiment` and `identify` write reads at a glance:
checked through matplotlib's own objects on the figure as it is saved (Agg renderer):
every axis with tick labels has a label with a unit, no two texts overlap, nothing is
clipped by the figure edge, and no legend inside an axes covers data."""

from __future__ import annotations

import re
from pathlib import Path

import identify_support as rig
import matplotlib.figure
import numpy as np
import pytest
from matplotlib.lines import Line2D
from matplotlib.text import Text
from synthlog import PERIOD_NS, empty_ticks, write_log
from test_analyze_cli import SWEEP, _sweep_log

from hilrt.rt.signals.excitation import parse_excitation
from hilrt.tools.analysis import experiment
from hilrt.tools.cli.main import main

UNIT = re.compile(r"\(.+\)$")
"""A label whose last line ends in a parenthesised unit, e.g. 'time (s)'."""
TOL_PX = 1.0


def _in_view(axis) -> list[Text]:
    """The tick labels ``axis`` draws: visible, non-empty, at a tick inside the view."""
    lo, hi = sorted(axis.get_view_interval())
    span = (hi - lo) * 1e-9 + 1e-300
    out = []
    for tick in axis.get_major_ticks() + axis.get_minor_ticks():
        if not (lo - span <= tick.get_loc() <= hi + span):
            continue
        for lab in (tick.label1, tick.label2):
            if lab.get_visible() and lab.get_text().strip():
                out.append(lab)
    return out


def _inside(b, xy: np.ndarray) -> np.ndarray:
    """Which display points ``xy`` (n, 2) lie inside the box ``b``."""
    return (xy[:, 0] >= b.x0) & (xy[:, 0] <= b.x1) & (xy[:, 1] >= b.y0) & (xy[:, 1] <= b.y1)


def _shown(t: Text) -> bool:
    return t.get_visible() and bool(t.get_text().strip())


def problems(fig: matplotlib.figure.Figure) -> list[str]:
    """What makes ``fig`` hard to read (empty when it reads at a glance)."""
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    fb = fig.bbox
    out = []
    sup = {"x": fig._supxlabel, "y": fig._supylabel}
    ticklabels: list[Text] = []
    for ax in fig.axes:
        if not ax.get_visible() or not ax.axison:
            continue
        where = ax.get_title() or fig.get_suptitle() or "axes"
        for k, axis in (("x", ax.xaxis), ("y", ax.yaxis)):
            shown = _in_view(axis)
            ticklabels += shown
            if not shown:
                continue
            label = axis.get_label().get_text() or (sup[k].get_text() if sup[k] else "")
            if not UNIT.search(label.strip().splitlines()[-1] if label.strip() else ""):
                out.append(f"{where}: {k} label {label!r} has no unit")
        leg = ax.get_legend()
        if leg is not None and leg.get_visible():
            lb, abox = leg.get_window_extent(r), ax.bbox
            for art in ax.lines:
                if not isinstance(art, Line2D) or not art.get_visible():
                    continue
                xy = art.get_transform().transform(np.column_stack(art.get_data()))
                if xy.shape[0] > 1:  # points along each segment too
                    s = np.linspace(0, 1, 16)[:, None, None]
                    xy = (xy[:-1] * (1 - s) + xy[1:] * s).reshape(-1, 2)
                xy = xy[np.all(np.isfinite(xy), axis=1)]
                if np.any(_inside(abox, xy) & _inside(lb, xy)):
                    out.append(f"{where}: the legend covers {art.get_label()!r}")
    texts = [t for t in fig.findobj(Text) if _shown(t)]
    all_ticks = {id(t) for ax in fig.axes for a in (ax.xaxis, ax.yaxis) for t in _all_labels(a)}
    texts = [t for t in texts if id(t) not in all_ticks] + ticklabels
    boxes = [(t, t.get_window_extent(r)) for t in texts]
    for t, b in boxes:
        if (
            b.x0 < fb.x0 - TOL_PX
            or b.y0 < fb.y0 - TOL_PX
            or b.x1 > fb.x1 + TOL_PX
            or b.y1 > fb.y1 + TOL_PX
        ):
            out.append(f"{t.get_text()!r} is clipped by the figure edge")
    for i, (t1, b1) in enumerate(boxes):
        for t2, b2 in boxes[i + 1 :]:
            w = min(b1.x1, b2.x1) - max(b1.x0, b2.x0)
            h = min(b1.y1, b2.y1) - max(b1.y0, b2.y0)
            if w > TOL_PX and h > TOL_PX:
                out.append(f"{t1.get_text()!r} overlaps {t2.get_text()!r}")
    return out


def _all_labels(axis) -> list[Text]:
    return [
        lab
        for tick in axis.get_major_ticks() + axis.get_minor_ticks()
        for lab in (tick.label1, tick.label2)
    ]


@pytest.fixture
def saved(monkeypatch):
    """Every figure saved while the test runs: {file name: problems}."""
    found: dict[str, list[str]] = {}
    original = matplotlib.figure.Figure.savefig

    def savefig(self, fname, *args, **kw):
        original(self, fname, *args, **kw)
        found[Path(fname).name] = problems(self)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", savefig)
    return found


def _assert_readable(found: dict[str, list[str]], expected: set[str]) -> None:
    assert expected <= set(found), sorted(found)
    bad = {name: p for name, p in found.items() if p}
    assert not bad, bad


def test_checks_catch_an_unreadable_figure(saved, tmp_path):
    """The checks fail on the defects they look for."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(3, 2))
    ax.plot([0, 1], [0, 1], label="data")
    ax.set_xlabel("frequency")  # no unit
    ax.text(0.5, 0.5, "one", transform=ax.transAxes)
    ax.text(0.5, 0.5, "two", transform=ax.transAxes)  # on top of "one"
    ax.set_title("a title far too long to fit into a figure this narrow, cut on both sides")
    ax.legend(loc="center")  # on the line
    fig.savefig(tmp_path / "bad.png")
    p = " | ".join(saved["bad.png"])
    for what in ("x label 'frequency' has no unit", "'one' overlaps 'two'", "clipped", "covers"):
        assert what in p, p
    plt.close(fig)


def _states_sweep_log(path: Path) -> Path:
    """The analysis tests' sweep with supervisor states and a latency spike."""
    from hilrt.rt.formats.logread import read_log

    src = _sweep_log(path)
    t = read_log(src).ticks
    n = t.size
    t["supervisor_state"] = np.where(np.arange(n) < n // 10, 2, 3)
    t["output_scale"] = np.clip(np.arange(n) / (n // 10), 0, 1)
    t["wake_latency_ns"][n // 3] = 15_000_000
    return write_log(
        path,
        t,
        {"driver": {"name": "sim", "excitation": dict(SWEEP)}},
        controller={"saturation": {"current_limit_a": 0.42}},
    )


def test_analyze_and_compare_plots(saved, tmp_path):
    log = _states_sweep_log(tmp_path / "sweep.mcap")
    assert main(["analyze", str(log), "--out", str(tmp_path / "a"), "--no-progress"]) == 0
    other = _sweep_log(tmp_path / "damped.mcap", peak_z=1.0)
    assert main(["compare", str(log), str(other), "--out", str(tmp_path / "c")]) == 0
    _assert_readable(
        saved, {"amplitude_frequency.png", "leg_currents.png", "timing.png", "compare.png"}
    )


def test_analyze_sine_and_random_plots(saved, tmp_path):
    period_s = PERIOD_NS * 1e-9
    for name, exc in (
        ("sine", {"type": "sine", "frequency_hz": 15.0, "amplitude_mps2": 0.5, "ramp_s": 0.0}),
        ("rnd", {"type": "random", "f0_hz": 5.0, "f1_hz": 100.0, "rms_mps2": 0.5, "ramp_s": 0.0}),
    ):
        gen = parse_excitation(exc, period_s=period_s, seed=3)
        n = int(10.0 / period_s)
        ticks = empty_ticks(n)
        ticks["base_accel_mps2"] = gen.generate(n)
        ticks["payload_accel_mps2"] = 2.0 * ticks["base_accel_mps2"]
        ticks["current_cmd_a"] = 0.1 * ticks["base_accel_mps2"][:, 2:3]
        log = write_log(tmp_path / f"{name}.mcap", ticks, {"driver": {"excitation": exc}})
        assert main(["analyze", str(log), "--out", str(tmp_path / name)]) == 0
    _assert_readable(saved, {"payload.png", "h1.png"})


def test_experiment_plots(saved, tmp_path, monkeypatch):
    """`hilrt experiment sweep` with the loop replaced by synthetic logs of the requested
    sweep (the plots, not the simulation, are under test here)."""

    def fake_run_loop(config, log_path, duration_s):
        exc = config["driver"]["excitation"]
        gen = parse_excitation(exc, period_s=PERIOD_NS * 1e-9)
        peak = {"undamped": 4.0, "passive": 2.0}.get(log_path.stem, 1.0)
        _sweep_log(log_path, peak_z=peak, sweep=dict(exc, duration_s=gen.duration_s))

    monkeypatch.setattr(experiment, "run_loop", fake_run_loop)
    out = tmp_path / "exp"
    args = ["experiment", "sweep", "--f0", "5", "--f1", "40", "--sweep-duration", "20"]
    args += ["--jobs", "1"]  # in this process: the replaced loop is this process's
    assert main([*args, "--out", str(out)]) == 0
    _assert_readable(
        saved,
        {
            "compare.png",
            *(
                f"{c}_{p}.png"
                for c in ("undamped", "passive", "hinf")
                for p in ("amplitude_frequency", "leg_currents", "timing")
            ),
        },
    )


def test_identify_plots(saved, tmp_path):
    log = rig.run(tmp_path, "open_loop", 13.0, 1.5)
    assert main(["identify", str(log), "--out", str(tmp_path / "id")]) == 0
    _assert_readable(
        saved,
        {
            "bode_forces_magnitude.png",
            "bode_forces_phase.png",
            "bode_payload_magnitude.png",
            "coherence.png",
        },
    )
