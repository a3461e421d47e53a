"""Identification test forces (the run config's ``identification:`` section).

An additive test force per leg, in N, added to the controller output before saturation
(``mode: closed_loop``) or driving the legs alone with the controller not run
(``mode: open_loop``). Signals (docs/identification.md):

* ``multisine`` - a periodic sum of cosines on the DFT lines ``k / period_s`` in
  ``[f0_hz, f1_hz]``; the lines are dealt round-robin to the excited legs (orthogonal
  frequency sets: at each line exactly one leg is excited); phases ``schroeder``
  (``phi_m = -pi m (m - 1) / M`` over a leg's M lines, a low crest factor) or ``random``;
* ``random``    - band-limited periodic random noise: every leg on every line in the band,
  independent uniform random phases per leg and per period (``realizations`` periods
  precomputed, then repeated), so the legs are uncorrelated and the signal is Gaussian-like;
* ``stepped_sine`` - ``steps`` log-spaced frequencies, each a whole number of cycles of
  ``dwell_s``, applied to one leg at a time (leg cycles fastest).

``amplitude_n`` is the **peak** force per leg, exactly: the samples of every period are
computed at set-up and scaled so that ``max |F| = amplitude_n`` on the tick grid (what the
loop applies). :func:`check_current` refuses a signal whose peak current
``amplitude_n / k_M`` exceeds ``current_fraction`` of the amplifier limit (default 1.0 open
loop, 0.5 closed loop, leaving room for the controller). The force starts after ``start_s``
with a cosine ramp of ``ramp_s``.

The per-tick path (:meth:`TestForce.add`) only indexes preallocated tables (multisine,
random) or fills a block of ``block_ticks`` closed-form sines (stepped sine).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from hilrt.rt.errors import InputError
from hilrt.rt.formats.identification import (
    BLOCK_TICKS,
    N_LEGS,
    TestSignalConfig,
    parse_identification,
)

# ---------------------------------------------------------------- closed-form generation


def line_indices(cfg: TestSignalConfig) -> np.ndarray:
    """DFT line numbers k (frequency ``k / period_s``) in ``[f0_hz, f1_hz]``."""
    return np.arange(math.ceil(cfg.f0_hz * cfg.period_s), math.floor(cfg.f1_hz * cfg.period_s) + 1)


def leg_lines(cfg: TestSignalConfig) -> dict[int, np.ndarray]:
    """Multisine: leg (0-based) -> its line numbers (round-robin, disjoint sets)."""
    k = line_indices(cfg)
    n = len(cfg.legs)
    return {leg: k[i::n] for i, leg in enumerate(cfg.legs)}


def schroeder_phases(m: int) -> np.ndarray:
    """Schroeder's phases ``-pi j (j - 1) / m``, j = 1..m (rad)."""
    j = np.arange(1, m + 1)
    return -np.pi * j * (j - 1) / m


def _periodic(lines_amp: np.ndarray, n_ticks: int) -> np.ndarray:
    """Real signal of one period from complex line amplitudes (n_ticks // 2 + 1,): irfft."""
    return np.fft.irfft(lines_amp, n=n_ticks) * n_ticks


def period_tables(cfg: TestSignalConfig, rate_hz: float) -> np.ndarray:
    """(realizations, period ticks, 6) force samples, N, scaled to the peak ``amplitude_n``."""
    n = round(cfg.period_s * rate_hz)
    n_real = cfg.realizations if cfg.signal == "random" else 1
    out = np.zeros((n_real, n, N_LEGS))
    rng = np.random.default_rng(cfg.seed)
    k_all = line_indices(cfg)
    for r in range(n_real):
        for i, leg in enumerate(cfg.legs):
            spec = np.zeros(n // 2 + 1, dtype=complex)
            if cfg.signal == "multisine":
                k = k_all[i :: len(cfg.legs)]
                if cfg.phases == "schroeder":
                    phi = schroeder_phases(len(k))
                else:
                    phi = rng.uniform(0.0, 2 * np.pi, len(k))
            else:
                k = k_all
                phi = rng.uniform(0.0, 2 * np.pi, len(k))
            spec[k] = np.exp(1j * phi)
            out[r, :, leg] = _periodic(spec, n)
    for leg in cfg.legs:  # one scale per leg over all realizations: the exact sampled peak
        out[:, :, leg] *= cfg.amplitude_n / np.max(np.abs(out[:, :, leg]))
    return out


def stepped_frequencies_hz(cfg: TestSignalConfig) -> np.ndarray:
    """Stepped sine: ``steps`` log-spaced frequencies, each rounded to whole cycles per dwell."""
    f = np.geomspace(cfg.f0_hz, cfg.f1_hz, cfg.steps)
    return np.maximum(np.round(f * cfg.dwell_s), 1.0) / cfg.dwell_s


def peak_force_n(cfg: TestSignalConfig) -> float:
    """Largest |test force| of any leg, N (exact: every signal is scaled to it)."""
    return cfg.amplitude_n


def check_current(
    cfg: TestSignalConfig,
    force_constant_n_per_a: float,
    current_limit_a: float,
    source: str | None,
    field: str = "identification",
) -> None:
    """InputError unless the test current stays within ``current_fraction`` of the limit."""
    if current_limit_a <= 0.0:
        raise InputError(source, field, "a test signal needs a controller file (amplifier limits)")
    i_peak = peak_force_n(cfg) / force_constant_n_per_a
    allowed = cfg.current_fraction * current_limit_a
    if i_peak > allowed * (1 + 1e-12):
        raise InputError(
            source,
            f"{field}.amplitude_n",
            f"{cfg.amplitude_n:g} N peak needs {i_peak:.4g} A per leg, above "
            f"{cfg.current_fraction:g} x {current_limit_a:g} A = {allowed:.4g} A "
            f"(k_M {force_constant_n_per_a:g} N/A); lower amplitude_n",
        )


class TestForce:
    """The test force of tick k (N, 6 legs), from preallocated tables; see module docstring."""

    def __init__(self, cfg: TestSignalConfig, rate_hz: float, block_ticks: int = BLOCK_TICKS):
        self.cfg = cfg
        self.rate_hz = float(rate_hz)
        self.open_loop = cfg.mode == "open_loop"
        self._start = round(cfg.start_s * rate_hz)
        self._ramp = round(cfg.ramp_s * rate_hz)
        if cfg.signal == "stepped_sine":
            self._freqs = stepped_frequencies_hz(cfg)
            self._dwell = round(cfg.dwell_s * rate_hz)
            self._table = None
        else:
            self._table = period_tables(cfg, rate_hz).reshape(-1, N_LEGS)
        self._block = np.zeros((block_ticks, N_LEGS))
        self._rows = list(self._block)
        self._block_start = -(1 << 62)
        self._n_block = block_ticks

    def block(self, start_tick: int, out: np.ndarray) -> None:
        """Forces of ticks ``start_tick ..`` into ``out`` (n, 6), N. Any order (stateless)."""
        n = out.shape[0]
        k = np.arange(start_tick, start_tick + n) - self._start
        out[:] = 0.0
        on = k >= 0
        if not np.any(on):
            return
        if self._table is not None:
            out[on] = self._table[np.mod(k[on], self._table.shape[0])]
        else:
            cfg = self.cfg
            step = k[on] // self._dwell
            n_legs = len(cfg.legs)
            fi = (step // n_legs) % len(self._freqs)
            leg = np.asarray(cfg.legs)[step % n_legs]
            t = (k[on] - step * self._dwell) / self.rate_hz
            out[np.nonzero(on)[0], leg] = cfg.amplitude_n * np.sin(2 * np.pi * self._freqs[fi] * t)
        if self._ramp > 0:
            r = np.clip(k / self._ramp, 0.0, 1.0)
            out *= (0.5 * (1.0 - np.cos(np.pi * r)))[:, None]

    def generate(self, n_ticks: int) -> np.ndarray:
        """Ticks 0 .. n_ticks-1 (n, 6), N (not for the real-time path)."""
        out = np.zeros((n_ticks, N_LEGS))
        self.block(0, out)
        return out

    def add(self, k: int, scale: float, force: np.ndarray, recorded: np.ndarray) -> None:
        """Real-time path: ``recorded = scale * F_test[k]``; ``force += recorded``."""
        i = k - self._block_start
        if not 0 <= i < self._n_block:
            self._block_start = k
            self.block(k, self._block)
            i = 0
        np.multiply(self._rows[i], scale, out=recorded)
        np.add(force, recorded, out=force)

    def describe(self) -> str:
        c = self.cfg
        legs = ",".join(str(j + 1) for j in c.legs)
        return (
            f"{c.signal} {c.f0_hz:g}-{c.f1_hz:g} Hz, {c.amplitude_n:g} N peak, legs {legs}, "
            f"{c.mode}"
        )


def build(
    cfg: TestSignalConfig | None,
    rate_hz: float,
    force_constant_n_per_a: float,
    current_limit_a: float,
    source: str | None,
) -> TestForce | None:
    """The checked test force of a run (None without an ``identification:`` section)."""
    if cfg is None:
        return None
    check_current(cfg, force_constant_n_per_a, current_limit_a, source)
    return TestForce(cfg, rate_hz)


def from_run_mapping(run: Mapping[str, Any], rate_hz: float) -> TestForce | None:
    """Rebuild a log's test force from its stored run-config mapping (no current check)."""
    cfg = parse_identification(run.get("identification"), None, rate_hz)
    return None if cfg is None else TestForce(cfg, rate_hz)
