"""Validation of the NI-DAQmx driver's config section (pure: no nidaqmx needed).

::

    driver:
      name: nidaq
      sample_clock_source: ""            # "" = the AI task's onboard clock
      ao_timing: on_demand               # or sample_clock (AO on the AI clock, +1 tick)
      read_timeout_s: 0.01               # default: 10 periods
      ai:
        terminal_config: DIFF            # DEFAULT, RSE, NRSE, DIFF, PSEUDO_DIFF
        range_v: 10.0                    # +-range of the ADC
        channels:                        # keyed by hilrt signal name
          leg1_accel: {physical: Dev1/ai0, sensitivity_mv_per_mps2: 10.2, offset_v: 0.0}
          ...                            # leg1..6, payload_accel_x/y/z, base_accel_z
      ao:
        range_v: 10.0
        channels:
          leg1_current: {physical: Dev1/ao0, transconductance_a_per_v: 0.1, offset_v: 0.0}
          ...                            # leg1..6_current
      interlock:                         # optional: the interlock (e-stop) DI line
        line: Dev1/port0/line0
        closed_level: high               # high | low
      self_test:                         # wired loopback for `hilrt doctor --driver nidaq`
        pairs: [{ao: Dev1/ao0, ai: Dev1/ai0}]
        levels_v: [-2.0, -1.0, 0.0, 1.0, 2.0]
        samples: 100
        gain_tolerance: 0.005
        offset_tolerance_v: 0.005

``base_accel_x`` and ``base_accel_y`` are optional (the rig has a vertical base
reference only); unmeasured reading channels are NaN and ``valid = False``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from hilrt.drivers.nidaq.interlock import InterlockConfig, parse_interlock
from hilrt.rt.driver.interface import DriverContext
from hilrt.rt.errors import InputError
from hilrt.rt.formats.channels import (
    BASE_ACCEL,
    LEG_ACCEL,
    LEG_CURRENT,
    PAYLOAD_ACCEL,
    READING_CHANNELS,
)
from hilrt.rt.validate import number

TERMINAL_CONFIGS = ("DEFAULT", "RSE", "NRSE", "DIFF", "PSEUDO_DIFF")
AO_TIMINGS = ("on_demand", "sample_clock")
REQUIRED_AI = (*LEG_ACCEL, *PAYLOAD_ACCEL, BASE_ACCEL[2])
OPTIONAL_AI = BASE_ACCEL[:2]
CONFIG_KEYS = (
    "sample_clock_source",
    "ao_timing",
    "read_timeout_s",
    "ai",
    "ao",
    "self_test",
    "current_limit_a",
    "interlock",
)


@dataclass(frozen=True)
class AiChannel:
    signal: str
    index: int
    """Reading channel index."""
    physical: str
    sensitivity_mv_per_mps2: float
    offset_v: float


@dataclass(frozen=True)
class AoChannel:
    signal: str
    leg: int
    physical: str
    transconductance_a_per_v: float
    offset_v: float


@dataclass(frozen=True)
class SelfTestConfig:
    pairs: tuple[tuple[str, str], ...] = ()
    levels_v: tuple[float, ...] = (-2.0, -1.0, 0.0, 1.0, 2.0)
    samples: int = 100
    gain_tolerance: float = 0.005
    offset_tolerance_v: float = 0.005


@dataclass(frozen=True)
class NidaqConfig:
    ai: tuple[AiChannel, ...]
    ao: tuple[AoChannel, ...]
    ai_range_v: float
    ao_range_v: float
    terminal_config: str
    ao_timing: str
    sample_clock_source: str
    read_timeout_s: float
    current_limit_a: float
    self_test: SelfTestConfig = field(default_factory=SelfTestConfig)
    interlock: InterlockConfig | None = None

    @property
    def device(self) -> str:
        """Device of the first AI channel ("Dev1" of "Dev1/ai0")."""
        return self.ai[0].physical.split("/")[0]


def _num(value: Any, src: str | None, fld: str, *, positive: bool = False, default=None) -> float:
    """A finite number (> 0 when ``positive``); ``default`` when the value is absent."""
    if value is None and default is not None:
        value = default
    return number(value, src, fld, lo=0.0, lo_open=True) if positive else number(value, src, fld)


def _mapping(value: Any, src: str | None, fld: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise InputError(src, fld, "must be a mapping")
    return value


def _physical(entry: Mapping, src: str | None, fld: str, seen: dict[str, str]) -> str:
    phys = entry.get("physical")
    if not isinstance(phys, str) or "/" not in phys:
        raise InputError(src, f"{fld}.physical", f"needs a DAQmx channel like Dev1/ai0: {phys!r}")
    if phys in seen:
        raise InputError(src, f"{fld}.physical", f"{phys} already used by {seen[phys]}")
    seen[phys] = fld
    return phys


def parse_config(cfg: Mapping[str, Any], context: DriverContext) -> NidaqConfig:
    """Validate the ``driver:`` mapping (without ``name``) against the loop's context;
    InputError naming ``driver.<field>``. The current limit is the controller file's
    (``context.current_limit_a``), or the section's ``current_limit_a`` when lower."""
    src, period_ns = context.source, context.period_ns
    for key in cfg:
        if key not in CONFIG_KEYS:
            allowed = ", ".join(CONFIG_KEYS)
            raise InputError(src, f"driver.{key}", f"unknown key (allowed: {allowed})")
    limit = min(
        context.current_limit_a,
        _num(
            cfg.get("current_limit_a"),
            src,
            "driver.current_limit_a",
            positive=True,
            default=context.current_limit_a,
        ),
    )
    ai_cfg = _mapping(cfg.get("ai"), src, "driver.ai")
    ao_cfg = _mapping(cfg.get("ao"), src, "driver.ao")
    ai_range = _num(ai_cfg.get("range_v"), src, "driver.ai.range_v", positive=True, default=10.0)
    ao_range = _num(ao_cfg.get("range_v"), src, "driver.ao.range_v", positive=True, default=10.0)
    term = ai_cfg.get("terminal_config", "DIFF")
    if term not in TERMINAL_CONFIGS:
        raise InputError(
            src, "driver.ai.terminal_config", f"must be one of {', '.join(TERMINAL_CONFIGS)}"
        )
    seen: dict[str, str] = {}

    chans = _mapping(ai_cfg.get("channels"), src, "driver.ai.channels")
    known = {s.name for s in (*REQUIRED_AI, *OPTIONAL_AI)}
    for name in chans:
        if name not in known:
            raise InputError(
                src, f"driver.ai.channels.{name}", f"unknown signal (known: {sorted(known)})"
            )
    names = [s.name for s in READING_CHANNELS]
    ai = []
    for sig in (*REQUIRED_AI, *OPTIONAL_AI):
        fld = f"driver.ai.channels.{sig.name}"
        if sig.name not in chans:
            if sig in OPTIONAL_AI:
                continue
            raise InputError(src, fld, "missing (needs physical, sensitivity_mv_per_mps2)")
        e = _mapping(chans[sig.name], src, fld)
        phys = _physical(e, src, fld, seen)
        sens = _num(
            e.get("sensitivity_mv_per_mps2"), src, f"{fld}.sensitivity_mv_per_mps2", positive=True
        )
        off = _num(e.get("offset_v", 0.0), src, f"{fld}.offset_v")
        if abs(off) >= ai_range:
            raise InputError(
                src, f"{fld}.offset_v", f"{off:g} V is outside the +-{ai_range:g} V ADC range"
            )
        ai.append(AiChannel(sig.name, names.index(sig.name), phys, sens, off))
    ai.sort(key=lambda c: c.index)

    chans = _mapping(ao_cfg.get("channels"), src, "driver.ao.channels")
    for name in chans:
        if name not in {s.name for s in LEG_CURRENT}:
            raise InputError(src, f"driver.ao.channels.{name}", "unknown signal (leg1..6_current)")
    ao = []
    for leg, sig in enumerate(LEG_CURRENT):
        fld = f"driver.ao.channels.{sig.name}"
        if sig.name not in chans:
            raise InputError(src, fld, "missing (needs physical, transconductance_a_per_v)")
        e = _mapping(chans[sig.name], src, fld)
        phys = _physical(e, src, fld, seen)
        g = _num(
            e.get("transconductance_a_per_v"), src, f"{fld}.transconductance_a_per_v", positive=True
        )
        off = _num(e.get("offset_v", 0.0), src, f"{fld}.offset_v")
        need = limit / g + abs(off)
        if need > ao_range:
            raise InputError(
                src,
                fld,
                f"+-{limit:g} A at {g:g} A/V needs +-{limit / g:g} V (+ {abs(off):g} V offset) "
                f"= {need:g} V, beyond the +-{ao_range:g} V DAC range",
            )
        ao.append(AoChannel(sig.name, leg, phys, g, off))

    timing = cfg.get("ao_timing", "on_demand")
    if timing not in AO_TIMINGS:
        raise InputError(src, "driver.ao_timing", f"must be one of {', '.join(AO_TIMINGS)}")
    clock = cfg.get("sample_clock_source", "")
    if not isinstance(clock, str):
        raise InputError(src, "driver.sample_clock_source", 'must be a string ("" = onboard)')
    period_s = period_ns * 1e-9
    timeout = _num(
        cfg.get("read_timeout_s"),
        src,
        "driver.read_timeout_s",
        positive=True,
        default=10 * period_s,
    )
    if timeout <= period_s:
        raise InputError(src, "driver.read_timeout_s", "must exceed one loop period")
    return NidaqConfig(
        ai=tuple(ai),
        ao=tuple(ao),
        ai_range_v=ai_range,
        ao_range_v=ao_range,
        terminal_config=term,
        ao_timing=timing,
        sample_clock_source=clock,
        read_timeout_s=timeout,
        current_limit_a=limit,
        self_test=_self_test(cfg.get("self_test"), src, ai_range, ao_range),
        interlock=_interlock(cfg.get("interlock"), src, seen),
    )


def _interlock(cfg: Any, src: str | None, seen: dict[str, str]) -> InterlockConfig | None:
    il = parse_interlock(cfg, src)
    if il is not None and il.line in seen:
        raise InputError(src, "driver.interlock.line", f"{il.line} already used by {seen[il.line]}")
    return il


def _self_test(cfg: Any, src: str | None, ai_range: float, ao_range: float) -> SelfTestConfig:
    if cfg is None:
        return SelfTestConfig()
    cfg = _mapping(cfg, src, "driver.self_test")
    pairs = cfg.get("pairs", [])
    if not isinstance(pairs, list):
        raise InputError(src, "driver.self_test.pairs", "must be a list of {ao, ai}")
    out = []
    for i, p in enumerate(pairs):
        if not isinstance(p, Mapping) or not all(isinstance(p.get(k), str) for k in ("ao", "ai")):
            raise InputError(src, f"driver.self_test.pairs[{i}]", "needs string ao and ai")
        out.append((p["ao"], p["ai"]))
    levels = cfg.get("levels_v", list(SelfTestConfig.levels_v))
    if not isinstance(levels, list) or len(levels) < 2:
        raise InputError(src, "driver.self_test.levels_v", "needs at least two voltages")
    lv = [_num(v, src, f"driver.self_test.levels_v[{i}]") for i, v in enumerate(levels)]
    if max(abs(v) for v in lv) > min(ai_range, ao_range):
        raise InputError(src, "driver.self_test.levels_v", "levels beyond the AI or AO range")
    samples = number(cfg.get("samples", 100), src, "driver.self_test.samples", lo=1, integer=True)
    return SelfTestConfig(
        pairs=tuple(out),
        levels_v=tuple(lv),
        samples=samples,
        gain_tolerance=_num(
            cfg.get("gain_tolerance", 0.005), src, "driver.self_test.gain_tolerance", positive=True
        ),
        offset_tolerance_v=_num(
            cfg.get("offset_tolerance_v", 0.005),
            src,
            "driver.self_test.offset_tolerance_v",
            positive=True,
        ),
    )
