"""PNG plots of analysed runs (matplotlib, Agg backend, no display needed).

Every function writes one PNG to ``path`` and returns nothing; inputs are the
result objects of :mod:`hilrt.tools.analysis.fits` and plain numpy arrays in SI units.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from hilrt.tools.analysis.fits import Resonance, SweepCurves

AXIS_COLOURS = {"x": "tab:blue", "y": "tab:purple", "z": "tab:red"}


def _save(fig, path: str | Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def amplitude_frequency(
    curves: SweepCurves,
    resonances: Sequence[Resonance],
    path: str | Path,
    title: str = "",
) -> None:
    """Payload acceleration amplitude against frequency per axis, with the base
    excitation amplitude (as in the paper's Figure 11), peaks marked."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    order = np.argsort(curves.freq_hz, kind="stable")
    f = curves.freq_hz[order]
    ax.plot(f, np.abs(curves.reference[order]), color="k", lw=1.0, label="base (excitation)")
    for j, name in enumerate(curves.names):
        ax.plot(f, curves.amplitude_mps2[order, j], color=AXIS_COLOURS.get(name), label=name)
    for r in resonances:
        ax.plot(r.freq_hz, r.peak_mps2, "o", color=AXIS_COLOURS.get(r.axis), ms=5)
        ax.annotate(
            f"{r.axis}: {r.freq_hz:.2f} Hz, {r.peak_mps2:.3g} m/s²",
            (r.freq_hz, r.peak_mps2),
            textcoords="offset points",
            xytext=(6, 4),
            fontsize=8,
        )
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("acceleration amplitude (m/s²)")
    ax.set_xlim(float(np.nanmin(f)), float(np.nanmax(f)))
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title or "payload acceleration amplitude vs frequency")
    _save(fig, path)


def overlay_curves(
    runs: Sequence[tuple[str, SweepCurves]], path: str | Path, title: str = ""
) -> None:
    """One panel per axis; each run's amplitude curve overlaid (log frequency axis)."""
    names = runs[0][1].names
    fig, axes = plt.subplots(len(names), 1, figsize=(8, 2.6 * len(names)), sharex=True)
    axes = np.atleast_1d(axes)
    for label, c in runs:
        order = np.argsort(c.freq_hz, kind="stable")
        for j, ax in enumerate(axes):
            ax.semilogy(c.freq_hz[order], c.amplitude_mps2[order, j], label=label)
    for j, ax in enumerate(axes):
        ax.set_ylabel(f"{names[j]} (m/s²)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[0].set_title(title or "payload acceleration amplitude, runs compared")
    axes[-1].set_xlabel("frequency (Hz)")
    _save(fig, path)


STATE_COLOURS = {
    "DISARMED": "0.85",
    "CALIBRATING": "tab:cyan",
    "ARMING": "tab:olive",
    "ACTIVE": "tab:green",
    "STOPPING": "tab:orange",
    "FAULT": "tab:red",
}
"""Colour of each supervisor state in the timeline strip and the shading."""


def _state_strip(ax, t_s: np.ndarray, spans, scale: np.ndarray | None, step: int) -> None:
    """The supervisor state timeline: one coloured band per state run, labelled, and
    the output scale (0..1) over it."""
    from hilrt.rt.formats.supervisor_codes import STATE_NAMES

    end_t = t_s[-1] + (t_s[1] - t_s[0] if t_s.size > 1 else 0.0)
    seen = set()
    for a, b, name in spans:
        t1 = t_s[b] if b < t_s.size else end_t
        ax.axvspan(
            t_s[a],
            t1,
            color=STATE_COLOURS.get(name, "0.5"),
            alpha=0.6,
            lw=0,
            label=None if name in seen else name,
        )
        seen.add(name)
    if scale is not None:
        ax.plot(t_s[::step], np.asarray(scale)[::step], color="k", lw=0.8, label="output scale")
    ax.set_ylim(-0.05, 1.1)
    ax.set_yticks([0, 1])
    ax.set_ylabel("scale")
    order = {n: i for i, n in enumerate(STATE_NAMES)}
    h, labels = ax.get_legend_handles_labels()
    pairs = sorted(zip(labels, h, strict=True), key=lambda p: order.get(p[0], 99))
    ax.legend([p[1] for p in pairs], [p[0] for p in pairs], fontsize=7, ncol=7, loc="upper left")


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
    """The six leg currents over time with the ±limit lines (the paper's Figure 12);
    with ``spans`` (:class:`~hilrt.tools.analysis.fits.SupervisorSummary` spans) a strip
    below shows the supervisor state timeline and the output scale."""
    step = max(1, t_s.size // max_points)
    if spans:
        fig, (ax, strip) = plt.subplots(
            2, 1, figsize=(8, 5), sharex=True, gridspec_kw={"height_ratios": [3, 1]}
        )
        _state_strip(strip, t_s, spans, scale, step)
        strip.set_xlabel("time (s)")
    else:
        fig, ax = plt.subplots(figsize=(8, 4))
        ax.set_xlabel("time (s)")
    for leg in range(current_a.shape[1]):
        ax.plot(t_s[::step], current_a[::step, leg], lw=0.7, label=f"leg {leg + 1}")
    for s in (1, -1):
        ax.axhline(s * limit_a, color="k", ls="--", lw=1.0)
    ax.text(t_s[0], limit_a, f" ±{limit_a:g} A limit", va="bottom", fontsize=8)
    ax.set_ylabel("current command (A)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=6, loc="lower center")
    ax.set_title(title or "leg currents")
    _save(fig, path)


def timing(
    t_s: np.ndarray,
    wake_latency_ns: np.ndarray,
    overruns: np.ndarray,
    period_ns: float,
    path: str | Path,
    title: str = "",
    spans=None,
) -> None:
    """Wake-latency histogram (log counts) and latency over time with overruns marked;
    with ``spans`` the latency plot is shaded by supervisor state."""
    lat_us = np.asarray(wake_latency_ns, dtype=float) / 1e3
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.8))
    a1.hist(lat_us, bins=100, log=True, color="tab:blue")
    a1.axvline(period_ns / 1e3, color="tab:red", ls="--", lw=1, label="one period")
    a1.set_xlabel("wake-up latency (µs)")
    a1.set_ylabel("ticks")
    a1.legend(fontsize=8)
    step = max(1, t_s.size // 20000)
    a2.plot(t_s[::step], lat_us[::step], lw=0.5)
    ov = np.asarray(overruns)
    new = np.flatnonzero(np.diff(ov, prepend=ov[:1]) > 0)
    if new.size:
        a2.plot(t_s[new], lat_us[new], "rx", ms=5, label=f"overruns ({int(ov.max())})")
        a2.legend(fontsize=8)
    if spans:
        end_t = t_s[-1] if t_s.size else 0.0
        for a, b, name in spans:
            t1 = t_s[b] if b < t_s.size else end_t
            a2.axvspan(t_s[a], t1, color=STATE_COLOURS.get(name, "0.5"), alpha=0.15, lw=0)
    a2.set_xlabel("time (s)")
    a2.set_ylabel("wake-up latency (µs)")
    for a in (a1, a2):
        a.grid(True, alpha=0.3)
    fig.suptitle(title or "loop timing")
    _save(fig, path)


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
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for j, name in enumerate(names):
        ax.plot(t_s[::step], signals[::step, j], lw=0.7, label=name, color=AXIS_COLOURS.get(name))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("acceleration (m/s²)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title)
    _save(fig, path)


def h1_magnitude(freq_hz: np.ndarray, h: np.ndarray, names: Sequence[str], path, title=""):
    """|H1| in dB against frequency per response."""
    fig, ax = plt.subplots(figsize=(8, 4))
    for j, name in enumerate(names):
        ax.semilogx(
            freq_hz[1:], 20 * np.log10(np.abs(h[1:, j])), label=name, color=AXIS_COLOURS.get(name)
        )
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("|H1| (dB)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title or "H1 estimate, base z to payload")
    _save(fig, path)
