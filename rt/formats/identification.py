"""The run config's ``identification:`` section: the test signal's declared parameters,
validated (SI units; legs 0-based). The forces themselves are generated at run time by
:mod:`hilrt.rt.signals.testsignal` (the signals and their rules: docs/identification.md)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from hilrt.rt.validate import Fields

SIGNALS = ("multisine", "random", "stepped_sine")
MODES = ("open_loop", "closed_loop")
PHASES = ("schroeder", "random")
KEYS = (
    "signal",
    "mode",
    "legs",
    "amplitude_n",
    "f0_hz",
    "f1_hz",
    "period_s",
    "phases",
    "realizations",
    "steps",
    "dwell_s",
    "start_s",
    "ramp_s",
    "seed",
    "current_fraction",
)
N_LEGS = 6
DEFAULT_CURRENT_FRACTION = {"open_loop": 1.0, "closed_loop": 0.5}
BLOCK_TICKS = 64


@dataclass(frozen=True)
class TestSignalConfig:
    """The validated ``identification:`` section (SI units; legs 0-based)."""

    signal: str
    mode: str
    legs: tuple[int, ...]
    amplitude_n: float
    f0_hz: float
    f1_hz: float
    period_s: float
    phases: str
    realizations: int
    steps: int
    dwell_s: float
    start_s: float
    ramp_s: float
    seed: int
    current_fraction: float

    def to_mapping(self) -> dict[str, Any]:
        """The section as written in a run config (legs 1-based): parses back to itself."""
        d = dict(self.__dict__)
        d["legs"] = [j + 1 for j in self.legs]
        return d


def parse_identification(
    data: Any, source: str | None, rate_hz: float, field: str = "identification"
) -> TestSignalConfig | None:
    """Validate the ``identification:`` mapping (None/absent -> no test signal)."""
    if data is None:
        return None
    f = Fields(data, source, field)
    f.only(KEYS)
    signal = f.choice("signal", SIGNALS)
    mode = f.choice("mode", MODES, "open_loop")
    legs_raw = f.raw("legs", list(range(1, N_LEGS + 1)))
    if (
        not isinstance(legs_raw, list)
        or not legs_raw
        or not all(isinstance(j, int) and not isinstance(j, bool) for j in legs_raw)
        or not all(1 <= j <= N_LEGS for j in legs_raw)
        or len(set(legs_raw)) != len(legs_raw)
    ):
        raise f.error("legs", f"must be a list of distinct leg numbers 1..6, got {legs_raw!r}")
    nyquist = 0.5 * rate_hz
    f0 = f.positive("f0_hz", 2.0)
    f1 = f.positive("f1_hz", 200.0)
    if f1 <= f0:
        raise f.error("f1_hz", f"must be above f0_hz = {f0:g} Hz; got {f1:g}")
    if f1 >= nyquist:
        raise f.error("f1_hz", f"must be below the Nyquist frequency {nyquist:g} Hz")
    period = f.positive("period_s", 4.0, hi=600.0)
    ticks = period * rate_hz
    if abs(ticks - round(ticks)) > 1e-6 * ticks:
        raise f.error("period_s", f"must be a whole number of ticks at {rate_hz:g} Hz")
    if signal != "stepped_sine":
        n_lines = math.floor(f1 * period) - math.ceil(f0 * period) + 1
        if n_lines < len(legs_raw):
            raise f.error(
                "period_s", f"gives {max(n_lines, 0)} lines in the band, fewer than the legs"
            )
    return TestSignalConfig(
        signal=signal,
        mode=mode,
        legs=tuple(j - 1 for j in legs_raw),
        amplitude_n=f.positive("amplitude_n"),
        f0_hz=f0,
        f1_hz=f1,
        period_s=period,
        phases=f.choice("phases", PHASES, "schroeder"),
        realizations=f.number("realizations", 8, lo=1, hi=64, integer=True),
        steps=f.number("steps", 30, lo=1, hi=10000, integer=True),
        dwell_s=f.positive("dwell_s", 1.0),
        start_s=f.number("start_s", 0.0, lo=0.0),
        ramp_s=f.number("ramp_s", 0.5, lo=0.0),
        seed=f.number("seed", 0, lo=0, integer=True),
        current_fraction=f.number(
            "current_fraction", DEFAULT_CURRENT_FRACTION[mode], lo=0.0, lo_open=True, hi=1.0
        ),
    )
