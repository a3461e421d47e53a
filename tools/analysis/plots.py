"""PNG plots of analysed runs (matplotlib, Agg backend, no display needed).

Every function writes one PNG to ``path`` and returns nothing; inputs are the
result objects of :mod:`hilrt.tools.analysis.fits` and plain numpy arrays in SI units.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from hilrt.tools.analysis.fits import Resonance, SweepCurves

AXIS_COLOURS = {"x": "tab:blue", "y": "tab:purple", "z": "tab:red"}
LEG_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")
"""One colour per leg, the same in every figure."""
DB_LABEL = "magnification (dB re excitation amplitude)"
"""y label of the amplitude-frequency plots: ``20 log10(amplitude / A)``, as the tables."""
PaperPeaks = Mapping[str, tuple[float, float, float]]
"""Per axis the paper's (resonance Hz, amplitude m/s^2, magnification dB)."""


def new_figure(width_in: float, height_in: float, **kw):
    """A figure with constrained layout (titles, labels and outside legends fit)."""
    return plt.figure(figsize=(width_in, height_in), layout="constrained", **kw)


def save_figure(fig, path: str | Path, dpi: int = 110) -> None:
    """Write ``fig`` as PNG to ``path`` and close it."""
    fig.savefig(path, dpi=dpi)
    plt.close(fig)


def _db(amplitude_mps2: np.ndarray, reference_mps2: float) -> np.ndarray:
    return 20 * np.log10(np.asarray(amplitude_mps2) / reference_mps2)


def _legend_outside(ax, ncol: int = 1) -> None:
    """The legend of ``ax`` to the right of the axes, where it covers no data."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, ncol=ncol)


def amplitude_frequency(
    curves: SweepCurves,
    resonances: Sequence[Resonance],
    path: str | Path,
    title: str = "",
    paper: PaperPeaks | None = None,
) -> None:
    """Payload acceleration per axis and the tracked base acceleration against frequency
    (log axis), in dB relative to the nominal excitation amplitude (the paper's Figure 11,
    in the tables' unit); this run's peaks as filled markers, ``paper``'s as open ones."""
    a_ref = curves.excitation_amplitude_mps2
    fig = new_figure(9, 4.5)
    ax = fig.add_subplot()
    order = np.argsort(curves.freq_hz, kind="stable")
    f = curves.freq_hz[order]
    base = _db(np.abs(curves.reference[order]), a_ref)
    ax.semilogx(f, base, color="k", lw=1.0, label="base (excitation)")
    for j, name in enumerate(curves.names):
        ax.semilogx(
            f, _db(curves.amplitude_mps2[order, j], a_ref), color=AXIS_COLOURS.get(name), label=name
        )
    for r in resonances:
        ax.plot(
            r.freq_hz,
            r.magnification_db,
            "o",
            color=AXIS_COLOURS.get(r.axis),
            ms=6,
            label=f"{r.axis} peak: {r.freq_hz:.2f} Hz, {r.magnification_db:.1f} dB",
        )
    for axis, (hz, _, db) in (paper or {}).items():
        if np.isfinite(hz) and np.isfinite(db):
            ax.plot(
                hz,
                db,
                "D",
                mfc="none",
                color=AXIS_COLOURS.get(axis),
                ms=8,
                label=f"{axis} paper: {hz:.2f} Hz, {db:.1f} dB",
            )
    ax.set_xlabel("base excitation frequency (Hz)")
    ax.set_ylabel(DB_LABEL)
    ax.set_xlim(float(np.nanmin(f)), float(np.nanmax(f)))
    ax.grid(True, which="both", alpha=0.3)
    _legend_outside(ax)
    ax.set_title(title or "payload acceleration against base excitation frequency")
    save_figure(fig, path)


def overlay_curves(
    runs: Sequence[tuple[str, SweepCurves]],
    path: str | Path,
    title: str = "",
    paper: Mapping[str, PaperPeaks] | None = None,
) -> None:
    """One panel per axis: each run's payload curve in dB relative to its excitation
    amplitude on a log frequency axis, the first run's base level, and ``paper`` (per run
    label, the paper's peaks) as open markers in the run's colour."""
    names = runs[0][1].names
    fig = new_figure(9, 2.4 * len(names) + 0.6)
    axes = fig.subplots(len(names), 1, sharex=True, squeeze=False)[:, 0]
    colours = [f"C{i}" for i in range(len(runs))]
    c0 = runs[0][1]
    o0 = np.argsort(c0.freq_hz, kind="stable")
    for ax in axes:
        ax.semilogx(
            c0.freq_hz[o0],
            _db(np.abs(c0.reference[o0]), c0.excitation_amplitude_mps2),
            color="k",
            lw=0.8,
            ls="--",
            label="base (excitation)",
        )
    for (label, c), colour in zip(runs, colours, strict=True):
        order = np.argsort(c.freq_hz, kind="stable")
        for j, ax in enumerate(axes):
            ax.semilogx(
                c.freq_hz[order],
                _db(c.amplitude_mps2[order, j], c.excitation_amplitude_mps2),
                color=colour,
                label=label,
            )
            hz, _, db = (paper or {}).get(label, {}).get(names[j], (np.nan,) * 3)
            if np.isfinite(hz) and np.isfinite(db):
                ax.plot(hz, db, "D", mfc="none", color=colour, ms=7, label=f"{label}, paper")
    for j, ax in enumerate(axes):
        ax.set_ylabel(f"payload {names[j]} (dB)")
        ax.grid(True, which="both", alpha=0.3)
        _legend_outside(ax)
    fig.suptitle(title or "payload acceleration re excitation amplitude, runs compared")
    axes[-1].set_xlabel("base excitation frequency (Hz)")
    save_figure(fig, path)


STATE_COLOURS = {
    "DISARMED": "0.85",
    "CALIBRATING": "tab:cyan",
    "ARMING": "tab:olive",
    "ACTIVE": "tab:green",
    "STOPPING": "tab:orange",
    "FAULT": "tab:red",
}
"""Colour of each supervisor state in the timeline strip and the shading."""


def shade_states(ax, t_s: np.ndarray, spans, alpha: float, prefix: str = "") -> None:
    """One band per supervisor state run (``spans``: (first tick, end tick, name)), each
    state labelled once for the legend as ``prefix + name``."""
    end_t = t_s[-1] + (t_s[1] - t_s[0] if t_s.size > 1 else 0.0)
    seen = set()
    for a, b, name in spans:
        t1 = t_s[b] if b < t_s.size else end_t
        ax.axvspan(
            t_s[a],
            t1,
            color=STATE_COLOURS.get(name, "0.5"),
            alpha=alpha,
            lw=0,
            label=None if name in seen else prefix + name,
        )
        seen.add(name)


def _state_strip(ax, t_s: np.ndarray, spans, scale: np.ndarray | None, step: int) -> None:
    """The supervisor state timeline: one coloured band per state run, and the output
    scale (0..1) over it; the legend to the right of the strip."""
    from hilrt.rt.formats.supervisor_codes import STATE_NAMES

    shade_states(ax, t_s, spans, alpha=0.6)
    if scale is not None:
        ax.plot(t_s[::step], np.asarray(scale)[::step], color="k", lw=0.8, label="output scale")
    ax.set_ylim(-0.05, 1.1)
    ax.set_yticks([0, 1])
    ax.set_ylabel("scale (1)")
    ax.set_title("supervisor state and output scale", fontsize=9)
    order = {n: i for i, n in enumerate(STATE_NAMES)}
    h, labels = ax.get_legend_handles_labels()
    pairs = sorted(zip(labels, h, strict=True), key=lambda p: order.get(p[0], 99))
    ax.legend(
        [p[1] for p in pairs],
        [p[0] for p in pairs],
        fontsize=7,
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
    )


LEG_ROWS, LEG_COLS = 3, 2
"""The leg-current small multiples: legs 1-3 in the left column, 4-6 in the right."""


def leg_currents(
    t_s: np.ndarray,
    current_a: np.ndarray,
    limit_a: float,
    path: str | Path,
    title: str = "",
    max_points: int = 20000,
    spans=None,
    scale: np.ndarray | None = None,
) -> None:
    """The six leg current commands over time, one small panel per leg, with the ±limit
    lines (the paper's Figure 12); with ``spans``
    (:class:`~hilrt.tools.analysis.fits.SupervisorSummary` spans) a strip below shows the
    supervisor state timeline and the output scale."""
    step = max(1, t_s.size // max_points)
    height = 6.0
    if spans:
        fig = new_figure(9, height * 5 / 4)
        grid = fig.add_gridspec(LEG_ROWS + 1, LEG_COLS, height_ratios=[1] * LEG_ROWS + [0.75])
        strip = fig.add_subplot(grid[LEG_ROWS, :])
    else:
        fig = new_figure(9, height)
        grid = fig.add_gridspec(LEG_ROWS, LEG_COLS)
        strip = None
    first = None
    axes = []
    for leg in range(current_a.shape[1]):
        col, row = divmod(leg, LEG_ROWS)
        ax = fig.add_subplot(grid[row, col], sharex=first, sharey=first)
        first = first or ax
        axes.append(ax)
        ax.plot(t_s[::step], current_a[::step, leg], lw=0.7, color=LEG_COLOURS[leg % 6])
        for s in (1, -1):
            ax.axhline(s * limit_a, color="k", ls="--", lw=0.9)
        ax.set_title(f"leg {leg + 1}", fontsize=9)
        ax.grid(True, alpha=0.3)
        if col == 0:
            ax.set_ylabel("current (A)")
        if row == LEG_ROWS - 1 and strip is None:
            ax.set_xlabel("time (s)")
        else:
            ax.tick_params(labelbottom=False)
        if col > 0:
            ax.tick_params(labelleft=False)
    first.set_ylim(-1.25 * limit_a, 1.25 * limit_a)
    first.set_yticks([-limit_a, 0.0, limit_a])
    first.set_yticklabels([f"−{limit_a:g} limit", "0", f"+{limit_a:g} limit"])
    if strip is not None:
        strip.sharex(first)
        _state_strip(strip, t_s, spans, scale, step)
        strip.set_xlabel("time (s)")
    fig.suptitle(title or "leg current commands against the amplifier limit")
    save_figure(fig, path)


def _envelope(t_s: np.ndarray, y: np.ndarray, max_points: int) -> tuple[np.ndarray, np.ndarray]:
    """Per block of samples its maximum (times and values), so no peak is decimated away."""
    step = max(1, int(np.ceil(t_s.size / max_points)))
    n = t_s.size // step * step
    if step == 1 or n == 0:
        return t_s, y
    idx = y[:n].reshape(-1, step).argmax(axis=1) + np.arange(0, n, step)
    if n < t_s.size:
        idx = np.append(idx, n + int(np.argmax(y[n:])))
    return t_s[idx], y[idx]


def timing(
    t_s: np.ndarray,
    wake_latency_ns: np.ndarray,
    overruns: np.ndarray,
    period_ns: float,
    path: str | Path,
    title: str = "",
    spans=None,
    max_points: int = 20000,
) -> None:
    """Wake-up latency histogram (log counts) and latency over time (the maximum of each
    block of ticks, so the true maximum shows), the maximum and the period marked, the
    ticks where the overrun count rose marked along the top; with ``spans`` the latency
    plot is shaded by supervisor state."""
    lat_us = np.asarray(wake_latency_ns, dtype=float) / 1e3
    period_us = period_ns / 1e3
    fig = new_figure(12, 4.2)
    a1, a2 = fig.subplots(1, 2, width_ratios=[1, 1.6])
    i_max = int(np.argmax(lat_us))
    a1.hist(lat_us, bins=100, log=True, color="tab:blue")
    a1.axvline(period_us, color="tab:red", ls="--", lw=1)
    a1.axvline(lat_us[i_max], color="k", ls=":", lw=1, label="maximum (distribution)")
    a1.set_xlabel("wake-up latency (µs)")
    a1.set_ylabel("ticks per bin (count)")
    a1.set_title("distribution", fontsize=10)
    te, le = _envelope(t_s, lat_us, max_points)
    a2.plot(te, le, lw=0.5, color="tab:blue", label="latency (max per block)")
    a2.plot(t_s[i_max], lat_us[i_max], "kv", ms=6, label=f"maximum ({lat_us[i_max]:.4g} µs)")
    a2.axhline(period_us, color="tab:red", ls="--", lw=1, label=f"one period ({period_us:g} µs)")
    ov = np.asarray(overruns)
    new = np.flatnonzero(np.diff(ov, prepend=ov[:1]) > 0)
    if new.size:
        a2.plot(
            t_s[new],
            np.ones(new.size),
            "|",
            color="tab:red",
            ms=8,
            transform=a2.get_xaxis_transform(),
            label=f"overrun: a deadline missed ({int(ov.max())} in all)",
        )
    if spans:
        shade_states(a2, t_s, spans, alpha=0.15, prefix="state ")
    a2.set_xlabel("time (s)")
    a2.set_ylabel("wake-up latency (µs)")
    a2.set_title("over time", fontsize=10)
    h1, l1 = a1.get_legend_handles_labels()
    h2, l2 = a2.get_legend_handles_labels()
    a2.legend(h2 + h1, l2 + l1, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    for a in (a1, a2):
        a.grid(True, alpha=0.3)
    fig.suptitle(title or "loop timing: wake-up latency")
    save_figure(fig, path)


def fixed_sine(
    t_s: np.ndarray,
    signals: np.ndarray,
    names: Sequence[str],
    path: str | Path,
    title: str = "",
    max_points: int = 20000,
) -> None:
    """Time traces of a fixed-sine run (payload accelerations)."""
    step = max(1, t_s.size // max_points)
    fig = new_figure(9, 3.5)
    ax = fig.add_subplot()
    for j, name in enumerate(names):
        ax.plot(t_s[::step], signals[::step, j], lw=0.7, label=name, color=AXIS_COLOURS.get(name))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("payload acceleration (m/s²)")
    ax.grid(True, alpha=0.3)
    _legend_outside(ax)
    ax.set_title(title or "payload acceleration under a fixed sine")
    save_figure(fig, path)


def h1_magnitude(freq_hz: np.ndarray, h: np.ndarray, names: Sequence[str], path, title=""):
    """|H1| in dB against frequency per response."""
    fig = new_figure(9, 4)
    ax = fig.add_subplot()
    for j, name in enumerate(names):
        ax.semilogx(
            freq_hz[1:], 20 * np.log10(np.abs(h[1:, j])), label=name, color=AXIS_COLOURS.get(name)
        )
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("|H1| (dB re 1 (m/s²)/(m/s²))")
    ax.grid(True, which="both", alpha=0.3)
    _legend_outside(ax)
    ax.set_title(title or "H1 estimate, base z acceleration to payload acceleration")
    save_figure(fig, path)
