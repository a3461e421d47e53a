"""Base-acceleration excitation for the simulated driver, like a shaker controller.

Every generator gives the base acceleration (x, y, z in m/s^2, base frame) at the
tick times ``t = k * period_s`` (tick 0 at ``t = 0``, the loop's time) and fills *blocks* of
consecutive ticks in one vectorised call (:meth:`Excitation.fill`), so the
driver's per-tick path only indexes a preallocated array. Blocks must be filled
in order (the random generator carries its filter state); any block length gives
the same samples.

Types (``excitation: {type: ...}`` in the driver config, see docs/sim-driver.md):

* ``sweep``  - phase-continuous sine sweep, ``log`` or ``linear`` law; the phase is
  the analytic integral of :func:`sweep_frequency_hz`;
* ``sine``   - fixed frequency;
* ``random`` - band-limited Gaussian noise (Butterworth band-pass, second-order
  sections filtered in turn with carried state), seeded, scaled to the requested RMS;
* ``replay`` - a recorded base acceleration from a CSV file or a hilrt MCAP log,
  linearly interpolated at the loop rate;
* ``none``   - zero.

Scalar types act along ``axis`` (``x``, ``y``, ``z`` or a 3-vector, normalised).
All types start at ``start_s`` seconds of loop time (default 0, rounded to a whole tick
``S``; zero before it), as a lab starts its shaker once the platform is armed: tick ``k``
carries the sample the undelayed excitation has at tick ``k - S``, so the sweep's law,
the random stream and the replay all begin at ``S``. They start with a cosine ramp of
``ramp_s`` seconds (default :data:`DEFAULT_RAMP_S`) from there: the output is multiplied
by ``(1 - cos(pi t / ramp_s)) / 2`` for ``t < ramp_s`` (``t`` from the start), so the
shaker never starts with a step. :meth:`Excitation.frequency_hz` and
:meth:`SweepExcitation.phase` take loop time and honour the start.

:func:`parse_excitation` validates a config mapping (``InputError`` naming the field).
The run config stored in a log is enough to rebuild the exact excitation:
``parse_excitation(run["driver"]["excitation"], period_s=..., seed=...)`` and, for
a sweep, ``exc.frequency_hz(t_s)`` at the log's ``t_s = tick * period``.

Size: five generators and their one parser share the closed-form sweep laws that analysis
also uses; one module keeps a single definition of each law next to its validation.
"""

from __future__ import annotations

import copy
import csv
import math
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import scipy.signal

from hilrt.rt.errors import InputError
from hilrt.rt.validate import Fields

EXCITATION_TYPES = ("sweep", "sine", "random", "replay", "none")
SWEEP_LAWS = ("log", "linear")
SWEEP_ENDS = ("hold", "repeat", "stop")
REPLAY_ENDS = ("stop", "repeat")
DEFAULT_RAMP_S = 0.1
DEFAULT_AMPLITUDE_MPS2 = 0.5
DEFAULT_F0_HZ = 5.0
DEFAULT_F1_HZ = 100.0
DEFAULT_LOG_RATE_OCT_PER_MIN = 1.0
DEFAULT_LINEAR_RATE_HZ_PER_S = 1.0
REPLAY_3D_COLUMNS = ("base_accel_x", "base_accel_y", "base_accel_z")
_AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


# ---------------------------------------------------------------- sweep law (pure)


def sweep_duration_s(f0_hz: float, f1_hz: float, law: str, rate: float) -> float:
    """Duration of a sweep f0 -> f1 at ``rate`` (octaves/min for ``log``, Hz/s for ``linear``)."""
    if law == "log":
        return 60.0 * math.log2(f1_hz / f0_hz) / rate
    if law == "linear":
        return (f1_hz - f0_hz) / rate
    raise ValueError(f"unknown sweep law {law!r}")


def _sweep_time(t: np.ndarray, duration_s: float, end: str) -> np.ndarray:
    return np.mod(t, duration_s) if end == "repeat" else t


def sweep_frequency_hz(
    t_s: float | np.ndarray,
    f0_hz: float,
    f1_hz: float,
    duration_s: float,
    law: str = "log",
    end: str = "hold",
) -> np.ndarray:
    """Instantaneous frequency in Hz of the sweep at time ``t_s`` (s from tick 0).

    ``log``: ``f = f0 (f1/f0)^(t/T)``; ``linear``: ``f = f0 + (f1 - f0) t / T``, with
    ``T = duration_s``. After ``T``: ``hold`` stays at f1, ``repeat`` restarts at f0
    (``t mod T``), ``stop`` gives NaN (the signal is zero). Vectorised over ``t_s``.
    """
    t = np.asarray(t_s, dtype=float)
    tt = np.minimum(_sweep_time(t, duration_s, end), duration_s)
    if law == "log":
        f = f0_hz * np.exp(math.log(f1_hz / f0_hz) * tt / duration_s)
    elif law == "linear":
        f = f0_hz + (f1_hz - f0_hz) * tt / duration_s
    else:
        raise ValueError(f"unknown sweep law {law!r}")
    if end == "stop":
        f = np.where(t > duration_s, np.nan, f)
    return f


def sweep_phase_rad(
    t_s: float | np.ndarray,
    f0_hz: float,
    f1_hz: float,
    duration_s: float,
    law: str = "log",
    end: str = "hold",
) -> np.ndarray:
    """Phase ``2 pi * integral_0^t f`` in rad of :func:`sweep_frequency_hz` (exact, closed form).

    With ``repeat`` the phase restarts at 0 at every ``t = n T``.
    """
    t = np.asarray(t_s, dtype=float)
    out = np.zeros(t.shape)
    for _ in sweep_phase_steps(t, out, f0_hz, f1_hz, duration_s, law, end):
        pass
    return out if out.ndim else out[()]


def sweep_phase_steps(
    t_s: np.ndarray,
    out: np.ndarray,
    f0_hz: float,
    f1_hz: float,
    duration_s: float,
    law: str = "log",
    end: str = "hold",
) -> Iterator[None]:
    """:func:`sweep_phase_rad` of ``t_s`` into ``out`` (same shape, float), a generator
    that yields after every numpy call, so a block's fill can be spread over the slack
    of several ticks (:meth:`Excitation.fill_steps`); exhausted, it is the closed form."""
    if law not in SWEEP_LAWS:
        raise ValueError(f"unknown sweep law {law!r}")
    t = _sweep_time(t_s, duration_s, end)
    tt = np.minimum(t, duration_s)
    yield
    if law == "log":
        k = math.log(f1_hz / f0_hz) / duration_s  # 1/s
        np.multiply(k, tt, out=out)
        yield
        np.expm1(out, out=out)
        yield
        np.multiply(2.0 * math.pi * f0_hz, out, out=out)
        np.divide(out, k, out=out)
    else:
        c = (f1_hz - f0_hz) / duration_s  # Hz/s
        np.multiply(f0_hz, tt, out=out)  # 2 pi (f0 tt + 0.5 c tt tt)
        yield
        tt2 = 0.5 * c * tt
        tt2 *= tt
        yield
        out += tt2
        out *= 2.0 * math.pi
    yield
    # beyond T (hold, stop): continue at f1 (stop zeroes the signal separately)
    beyond = np.subtract(t, duration_s)
    np.maximum(beyond, 0.0, out=beyond)
    yield
    beyond *= 2.0 * math.pi * f1_hz
    out += beyond


# ---------------------------------------------------------------- generators


class Excitation:
    """Base acceleration generator; subclasses implement :meth:`_scalar` or :meth:`_fill3`
    (generators that yield between their numpy calls: see :meth:`fill_steps`).

    ``direction`` is the unit vector scalar excitations act along; ``period_s`` the
    tick period; ``ramp_s`` the cosine start ramp (0 = none); ``start_s`` the loop time
    the excitation begins at, rounded to the tick :attr:`start_tick` (zero before).
    """

    kind = "none"

    def __init__(
        self,
        *,
        period_s: float,
        direction: Sequence[float],
        ramp_s: float,
        start_s: float = 0.0,
    ):
        self.period_s = float(period_s)
        self.direction = np.array(direction, dtype=float)
        self.ramp_s = float(ramp_s)
        self.start_tick = round(float(start_s) / self.period_s)
        """The first tick of the excitation (its time 0)."""
        self.start_s = self.start_tick * self.period_s
        """Loop time of :attr:`start_tick`, s."""
        self._t = np.zeros(0)
        self._s = np.zeros(0)
        self._ticks = np.zeros(0)  # 0, 1, .. n - 1: a block's tick offsets
        self._next_tick = 0

    # -- public
    def reset(self) -> None:
        """Back to tick 0 (the same samples again; random restarts its seeded stream)."""
        self._next_tick = 0

    def fill(self, start_tick: int, out: np.ndarray) -> None:
        """Write ticks ``start_tick .. start_tick+n-1`` into ``out`` (shape (n, 3), m/s^2).

        Blocks must follow each other (``start_tick`` = previous end); ``reset``
        first to start over.
        """
        for _ in self.fill_steps(start_tick, out):
            pass

    def fill_steps(self, start_tick: int, out: np.ndarray) -> Iterator[None]:
        """:meth:`fill` as a generator that yields between its numpy calls (a few per
        step), so a driver can spread one block over the slack after several ticks
        (drivers/sim/driver.py). Exhausting it is :meth:`fill`, the same samples bit
        for bit; the block counts as filled (the next one may start) once exhausted.
        """
        n = out.shape[0]
        if start_tick != self._next_tick:
            raise ValueError(f"blocks must be consecutive: expected tick {self._next_tick}")
        if self._t.shape[0] != n:
            self._t = np.zeros(n)
            self._s = np.zeros(n)
            self._ticks = np.arange(n, dtype=float)
        # ticks before the start are zero; the rest are the excitation from its tick 0
        j0 = min(n, max(0, self.start_tick - start_tick))
        if j0:
            out[:j0] = 0.0
            yield
        if j0 < n:
            m = n - j0
            t = self._t[:m]
            np.add(self._ticks[:m], float(start_tick + j0 - self.start_tick), out=t)
            yield
            t *= self.period_s
            yield
            live = out[j0:]
            yield from self._fill3(t, live)
            if self.ramp_s > 0.0 and t[0] < self.ramp_s:
                yield
                r = 0.5 * (1.0 - np.cos(np.pi * np.minimum(t, self.ramp_s) / self.ramp_s))
                live *= r[:, None]
        self._next_tick = start_tick + n

    def generate(self, n_ticks: int, block_ticks: int = 4096) -> np.ndarray:
        """``n_ticks`` samples (n, 3) from tick 0, filled block by block, by a copy of this
        generator (a driver using this one is not disturbed)."""
        gen = copy.deepcopy(self)
        gen.reset()
        out = np.zeros((n_ticks, 3))
        for start in range(0, n_ticks, block_ticks):
            gen.fill(start, out[start : start + block_ticks])
        return out

    def frequency_hz(self, t_s: float | np.ndarray) -> np.ndarray:
        """Instantaneous excitation frequency in Hz at loop time ``t_s`` (NaN where not
        defined, and before the start)."""
        te = self.excitation_time_s(t_s)
        return np.where(te >= 0.0, self._frequency(te), np.nan)

    def excitation_time_s(self, t_s: float | np.ndarray) -> np.ndarray:
        """Loop time ``t_s`` as the excitation's own time (0 at its start, negative before)."""
        return np.asarray(t_s, dtype=float) - self.start_s

    def describe(self) -> str:
        """One line for logs and reports."""
        start = f", starts at {self.start_s:g} s" if self.start_tick else ""
        return f"{self._what()}, ramp {self.ramp_s:g} s{start}{self._where()}"

    # -- subclass hooks
    def _frequency(self, te: np.ndarray) -> np.ndarray:
        """Frequency in Hz at the excitation's own time ``te`` (NaN: not defined)."""
        return np.full(np.shape(te), np.nan)

    def _what(self) -> str:
        return "none"

    def _where(self) -> str:
        return ", axis [" + ", ".join(f"{v:.6g}" for v in self.direction) + "]"

    def _fill3(self, t: np.ndarray, out: np.ndarray) -> Iterator[None]:
        """``out`` (n, 3) at times ``t``; a generator yielding between numpy calls."""
        s = self._s[: t.shape[0]]
        yield from self._scalar(t, s)
        yield
        np.multiply(s[:, None], self.direction, out=out)

    def _scalar(self, t: np.ndarray, out: np.ndarray) -> Iterator[None]:
        """The scalar signal along ``direction`` at ``t`` into ``out``; a generator
        yielding between numpy calls."""
        out[:] = 0.0
        yield


class NoExcitation(Excitation):
    """Zero base acceleration."""

    def describe(self) -> str:
        return "none"


class SineExcitation(Excitation):
    """``amplitude * sin(2 pi f t + phase)``."""

    kind = "sine"

    def __init__(self, *, frequency_hz: float, amplitude_mps2: float, phase_rad: float, **kw):
        super().__init__(**kw)
        self.frequency_hz_ = float(frequency_hz)
        self.amplitude_mps2 = float(amplitude_mps2)
        self.phase_rad = float(phase_rad)

    def _frequency(self, te):
        return np.full(np.shape(te), self.frequency_hz_)

    def _what(self) -> str:
        return (
            f"sine {self.frequency_hz_:g} Hz, {self.amplitude_mps2:g} m/s^2, "
            f"phase {self.phase_rad:g} rad"
        )

    def _scalar(self, t, out):
        np.multiply(t, 2.0 * math.pi * self.frequency_hz_, out=out)
        out += self.phase_rad
        yield
        np.sin(out, out=out)
        out *= self.amplitude_mps2


class SweepExcitation(Excitation):
    """Phase-continuous sine sweep: ``amplitude * sin(sweep_phase_rad(t) + phase)``."""

    kind = "sweep"

    def __init__(
        self,
        *,
        f0_hz: float,
        f1_hz: float,
        amplitude_mps2: float,
        law: str,
        duration_s: float,
        end: str,
        phase_rad: float = 0.0,
        **kw,
    ):
        super().__init__(**kw)
        self.f0_hz, self.f1_hz = float(f0_hz), float(f1_hz)
        self.amplitude_mps2 = float(amplitude_mps2)
        self.law, self.end = law, end
        self.duration_s = float(duration_s)
        self.phase_rad = float(phase_rad)

    def _frequency(self, te):
        return sweep_frequency_hz(te, self.f0_hz, self.f1_hz, self.duration_s, self.law, self.end)

    def phase(self, t_s):
        """Phase in rad at loop time ``t_s`` (without ``phase_rad``; 0 before the start)."""
        te = np.maximum(self.excitation_time_s(t_s), 0.0)
        return sweep_phase_rad(te, self.f0_hz, self.f1_hz, self.duration_s, self.law, self.end)

    def _what(self) -> str:
        return (
            f"sweep {self.law} {self.f0_hz:g}-{self.f1_hz:g} Hz in {self.duration_s:g} s, "
            f"{self.amplitude_mps2:g} m/s^2, end {self.end}"
        )

    def _scalar(self, t, out):
        yield from sweep_phase_steps(
            t, out, self.f0_hz, self.f1_hz, self.duration_s, self.law, self.end
        )
        yield
        out += self.phase_rad
        np.sin(out, out=out)
        out *= self.amplitude_mps2
        if self.end == "stop":
            yield
            out[t > self.duration_s] = 0.0


class RandomExcitation(Excitation):
    """Band-limited Gaussian noise: white Gaussian through a Butterworth band-pass.

    The filter (order ``order`` per edge, second-order sections) runs with its
    state carried from block to block, so the blocks join seamlessly; the gain
    is normalised with the filter's exact noise gain (impulse-response energy)
    so the stationary RMS is ``rms_mps2``.
    """

    kind = "random"

    def __init__(
        self,
        *,
        f0_hz: float,
        f1_hz: float,
        rms_mps2: float,
        order: int,
        seed: int | np.random.SeedSequence,
        **kw,
    ):
        super().__init__(**kw)
        self.f0_hz, self.f1_hz = float(f0_hz), float(f1_hz)
        self.rms_mps2 = float(rms_mps2)
        self.order = int(order)
        self._seed = seed
        fs = 1.0 / self.period_s
        self.sos = scipy.signal.butter(
            self.order, [self.f0_hz, self.f1_hz], btype="bandpass", fs=fs, output="sos"
        )
        n_imp = int(max(1 << 16, 200.0 * fs / self.f0_hz))
        impulse = np.zeros(n_imp)
        impulse[0] = 1.0
        self._sections = [(np.array(row[:3]), np.array(row[3:])) for row in self.sos]
        """``(b, a)`` of each second-order section (a[0] = 1), filtered in turn."""
        h = scipy.signal.sosfilt(self.sos, impulse)
        self._gain = self.rms_mps2 / math.sqrt(float(np.dot(h, h)))
        self.reset()

    def reset(self) -> None:
        super().reset()
        self._rng = np.random.Generator(np.random.PCG64(self._seed))
        self._zi = np.zeros((self.sos.shape[0], 2))

    def _what(self) -> str:
        return (
            f"random {self.f0_hz:g}-{self.f1_hz:g} Hz (Butterworth order {self.order}), "
            f"{self.rms_mps2:g} m/s^2 RMS"
        )

    def _scalar(self, t, out):
        # the cascade one section (one lfilter, ~10 us) per step: sosfilt's argument
        # checks alone cost ~60 us per call, too long for the slack after one tick
        self._rng.standard_normal(out=out)
        zi, lfilter = self._zi, scipy.signal.lfilter
        for j, (b, a) in enumerate(self._sections):
            yield
            out[:], zi[j] = lfilter(b, a, out, zi=zi[j])
        out *= self._gain


class ReplayExcitation(Excitation):
    """A recorded base acceleration, linearly interpolated at the tick times.

    ``t_s`` are the recording's times (strictly increasing); tick time ``t``
    plays the recording at ``t_s[0] + t``. ``values`` is (n,) along ``direction``
    or (n, 3) for x, y, z. After the end: ``stop`` gives 0, ``repeat`` wraps with
    period ``t_s[-1] - t_s[0]``.
    """

    kind = "replay"

    def __init__(self, *, t_s: np.ndarray, values: np.ndarray, end: str, file: str, **kw):
        super().__init__(**kw)
        self.t_s = np.asarray(t_s, dtype=float)
        self.values = np.asarray(values, dtype=float)
        self.end = end
        self.file = file

    def _what(self) -> str:
        span = self.t_s[-1] - self.t_s[0]
        return f"replay {self.file} ({len(self.t_s)} samples, {span:g} s), end {self.end}"

    def _where(self) -> str:
        return "" if self.values.ndim == 2 else super()._where()

    def _times(self, t: np.ndarray) -> np.ndarray:
        span = self.t_s[-1] - self.t_s[0]
        return self.t_s[0] + (np.mod(t, span) if self.end == "repeat" else t)

    def _fill3(self, t, out):
        tr = self._times(t)
        if self.values.ndim == 1:
            yield
            s = np.interp(tr, self.t_s, self.values, left=0.0, right=0.0)
            np.multiply(s[:, None], self.direction, out=out)
        else:
            for j in range(3):
                yield
                out[:, j] = np.interp(tr, self.t_s, self.values[:, j], left=0.0, right=0.0)


# ---------------------------------------------------------------- config parsing


_COMMON_KEYS = ("type", "axis", "ramp_s", "start_s")
_KEYS = {
    "none": (),
    "sine": ("frequency_hz", "amplitude_mps2", "phase_rad"),
    "sweep": ("f0_hz", "f1_hz", "amplitude_mps2", "law", "rate", "duration_s", "end", "phase_rad"),
    "random": ("f0_hz", "f1_hz", "rms_mps2", "order"),
    "replay": ("file", "end"),
}


def parse_axis(value: Any, f: Fields) -> np.ndarray:
    """``x``/``y``/``z`` or a non-zero 3-vector -> unit vector."""
    if isinstance(value, str):
        if value not in _AXES:
            raise f.error("axis", f"must be x, y, z or a 3-vector; got {value!r}")
        return np.array(_AXES[value])
    if (
        isinstance(value, Sequence)
        and len(value) == 3
        and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
    ):
        d = np.array(value, dtype=float)
        norm = float(np.linalg.norm(d))
        if not np.all(np.isfinite(d)) or norm == 0.0:
            raise f.error("axis", f"must be a finite non-zero 3-vector; got {value!r}")
        return d / norm
    raise f.error("axis", f"must be x, y, z or a 3-vector; got {value!r}")


def load_replay_csv(path: Path, source_field: str) -> tuple[np.ndarray, np.ndarray]:
    """Read a replay CSV: header ``t_s`` plus ``base_accel_x,base_accel_y,base_accel_z``
    (returns (n, 3)) or exactly one other column (returns (n,)). InputError naming the
    file, and the line or column, for anything malformed."""
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except FileNotFoundError:
        raise InputError(None, source_field, f"replay file not found: {path}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, None, f"cannot read replay CSV: {exc}") from None
    rows = [r for r in rows if r and not (len(r) == 1 and not r[0].strip())]
    if not rows:
        raise InputError(path, None, "empty replay CSV (needs a header with t_s)")
    header = [h.strip() for h in rows[0]]
    if "t_s" not in header:
        raise InputError(path, "line 1", f"header needs a t_s column, got {header}")
    if all(c in header for c in REPLAY_3D_COLUMNS):
        cols = REPLAY_3D_COLUMNS
    else:
        others = [h for h in header if h != "t_s"]
        if len(others) != 1:
            raise InputError(
                path,
                "line 1",
                f"need t_s and {', '.join(REPLAY_3D_COLUMNS)}, or t_s and one column; got {header}",
            )
        cols = (others[0],)
    idx = [header.index("t_s")] + [header.index(c) for c in cols]
    data = np.zeros((len(rows) - 1, len(idx)))
    for r, row in enumerate(rows[1:]):
        if len(row) != len(header):
            raise InputError(
                path, f"line {r + 2}", f"has {len(row)} fields, header has {len(header)}"
            )
        for c, i in enumerate(idx):
            try:
                v = float(row[i])
            except ValueError:
                raise InputError(
                    path, f"line {r + 2}", f"{header[i]}: not a number: {row[i]!r}"
                ) from None
            if not math.isfinite(v):
                raise InputError(path, f"line {r + 2}", f"{header[i]}: non-finite value {v}")
            data[r, c] = v
    if data.shape[0] < 2:
        raise InputError(path, None, "replay CSV needs at least 2 samples")
    t = data[:, 0]
    bad = np.nonzero(np.diff(t) <= 0.0)[0]
    if bad.size:
        raise InputError(path, f"line {bad[0] + 3}", "t_s must be strictly increasing")
    values = data[:, 1:] if len(cols) == 3 else data[:, 1]
    return t, values


def _load_replay_mcap(path: Path, field: str) -> tuple[np.ndarray, np.ndarray]:
    """Base acceleration of a hilrt MCAP log, through :mod:`hilrt.rt.formats.logread`."""
    from hilrt.rt.formats.logread import read_base_accel

    t_s, values = read_base_accel(path)  # (n,) s from the first tick, (n, 3) m/s^2; InputError
    t_s, values = np.asarray(t_s, dtype=float), np.asarray(values, dtype=float)
    if values.shape != (t_s.shape[0], 3):
        raise InputError(path, "base_accel_mps2", f"expected (n, 3) samples, got {values.shape}")
    bad = np.nonzero(~np.all(np.isfinite(values), axis=1))[0]
    if bad.size:
        raise InputError(
            path, "base_accel_mps2", f"{bad.size} non-finite samples, first at record {bad[0]}"
        )
    return t_s, values


def parse_excitation(
    cfg: Mapping[str, Any] | None,
    *,
    period_s: float,
    source: str | None = None,
    field: str = "driver.excitation",
    base_dir: str | Path | None = None,
    seed: int | np.random.SeedSequence = 0,
    load_files: bool = True,
) -> Excitation:
    """Validate an excitation mapping and build its generator (``None`` -> no excitation).

    ``period_s`` is the tick period (frequencies must stay below Nyquist);
    relative replay files resolve against ``base_dir``; ``seed`` seeds ``random``.
    With ``load_files=False`` a replay file is only checked for existence later:
    a placeholder (zero) generator is returned.
    """
    if cfg is None:
        cfg = {"type": "none"}
    if not isinstance(cfg, Mapping):
        raise InputError(source, field, f"must be a mapping with a 'type'; got {cfg!r}")
    f = Fields(cfg, source, field)
    kind = f.choice("type", EXCITATION_TYPES, "") if "type" in cfg else None
    if kind is None:
        raise f.error("type", f"missing (one of {', '.join(EXCITATION_TYPES)})")
    f.only(_COMMON_KEYS + _KEYS[kind])
    nyquist = 0.5 / period_s
    kw: dict[str, Any] = {
        "period_s": period_s,
        "direction": parse_axis(cfg.get("axis", "z"), f),
        "ramp_s": f.number("ramp_s", DEFAULT_RAMP_S, lo=0.0),
        "start_s": f.number("start_s", 0.0, lo=0.0),
    }
    if kind == "none":
        return NoExcitation(**kw)
    if kind == "sine":
        freq = f.number("frequency_hz", lo=0.0, lo_open=True)
        if freq >= nyquist:
            raise f.error("frequency_hz", f"must be below the Nyquist frequency {nyquist:g} Hz")
        return SineExcitation(
            frequency_hz=freq,
            amplitude_mps2=f.number("amplitude_mps2", DEFAULT_AMPLITUDE_MPS2, lo=0.0),
            phase_rad=f.number("phase_rad", 0.0),
            **kw,
        )
    if kind in ("sweep", "random"):
        f0 = f.number("f0_hz", DEFAULT_F0_HZ, lo=0.0, lo_open=True)
        f1 = f.number("f1_hz", DEFAULT_F1_HZ, lo=0.0, lo_open=True)
        if f1 <= f0:
            raise f.error("f1_hz", f"must be above f0_hz = {f0:g} Hz; got {f1:g}")
        if f1 >= nyquist:
            raise f.error("f1_hz", f"must be below the Nyquist frequency {nyquist:g} Hz")
    if kind == "sweep":
        law = f.choice("law", SWEEP_LAWS, "log")
        if "rate" in cfg and "duration_s" in cfg:
            raise f.error("rate", "give either rate or duration_s, not both")
        if "duration_s" in cfg:
            duration = f.number("duration_s", lo=0.0, lo_open=True)
        else:
            default = DEFAULT_LOG_RATE_OCT_PER_MIN if law == "log" else DEFAULT_LINEAR_RATE_HZ_PER_S
            rate = f.number("rate", default, lo=0.0, lo_open=True)
            duration = sweep_duration_s(f0, f1, law, rate)
        return SweepExcitation(
            f0_hz=f0,
            f1_hz=f1,
            amplitude_mps2=f.number("amplitude_mps2", DEFAULT_AMPLITUDE_MPS2, lo=0.0),
            law=law,
            duration_s=duration,
            end=f.choice("end", SWEEP_ENDS, "hold"),
            phase_rad=f.number("phase_rad", 0.0),
            **kw,
        )
    if kind == "random":
        order = f.number("order", 4, lo=1, hi=10, integer=True)
        return RandomExcitation(
            f0_hz=f0,
            f1_hz=f1,
            rms_mps2=f.number("rms_mps2", DEFAULT_AMPLITUDE_MPS2, lo=0.0),
            order=order,
            seed=seed,
            **kw,
        )
    # replay
    file = cfg.get("file")
    if not isinstance(file, str | Path) or not str(file):
        raise f.error("file", "missing path of a CSV (t_s, base_accel_x/y/z) or .mcap log")
    end = f.choice("end", REPLAY_ENDS, "stop")
    path = Path(file)
    if not path.is_absolute() and base_dir is not None:
        path = Path(base_dir) / path
    if not load_files:
        return NoExcitation(**kw)
    if not path.is_file():
        raise InputError(source, f"{field}.file", f"replay file not found: {path}")
    if path.suffix.lower() == ".mcap":
        t_s, values = _load_replay_mcap(path, f"{field}.file")
    else:
        t_s, values = load_replay_csv(path, f"{field}.file")
    return ReplayExcitation(t_s=t_s, values=values, end=end, file=str(file), **kw)
