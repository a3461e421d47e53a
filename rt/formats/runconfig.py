"""The run configuration (``hilrt.run/1``, e.g. config/bench.yaml), validated.

Paths inside are relative to the run config's folder. See docs/run-config.md.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hilrt.rt.errors import InputError, finite_number
from hilrt.rt.formats.yamlio import load_yaml_mapping

RUN_FORMAT = "hilrt.run/1"
MODES = ("active", "off")
OVERRUN_POLICIES = ("skip", "stop")
DISK_POLICIES = ("stop_logging", "stop_loop")
TOP_KEYS = (
    "format",
    "description",
    "controller",
    "mode",
    "loop",
    "realtime",
    "driver",
    "log",
    "supervisor",
)
LOOP_KEYS = ("rate_hz", "duration_s", "free_run", "overrun", "sensor_stop_after")
OVERRUN_KEYS = ("policy", "stop_after", "grace_s")
REALTIME_KEYS = ("priority", "cpus", "lock_memory", "cpu_dma_latency_us", "spin_us")
LOG_KEYS = ("enabled", "path", "rotate_s", "rotate_mb", "min_free_mb", "disk_policy")


SUPERVISOR_KEYS = ("start", "ramp_s", "stop_ramp_s", "calibrate_s", "on_fault", "limits")
SUPERVISOR_LIMIT_KEYS = (
    "sensor_loss_s",
    "saturation_s",
    "state_norm_max",
    "slew_a_per_ms",
    "rms_limit_a",
    "rms_window_s",
)
SUPERVISOR_STARTS = ("disarmed", "armed")
ON_FAULT = ("latch", "stop")


@dataclass(frozen=True)
class SupervisorConfig:
    """The ``supervisor:`` section (docs/supervisor.md), SI units; None disables a limit."""

    start: str = "disarmed"
    ramp_s: float = 1.0
    """Soft start: ARMING ramps the output scale 0 -> 1 over this time."""
    stop_ramp_s: float = 0.5
    """Category-1 stop: STOPPING ramps the output scale to 0 within this time."""
    calibrate_s: float = 0.0
    """CALIBRATING window at 0 A before ARMING (0: none)."""
    on_fault: str = "latch"
    """latch: stay in FAULT at 0 A until reset; stop: end the run (exit as today)."""
    sensor_loss_s: float = 0.1
    saturation_s: float | None = 0.5
    state_norm_max: float | None = None
    slew_a_per_ms: float | None = None
    rms_limit_a: float | None = None
    rms_window_s: float = 10.0
    from_section: bool = True
    """False when mapped from a run config without the section (today's behaviour)."""


def parse_supervisor(
    data: Mapping[str, Any], source: str | None, *, rate_hz: float, sensor_stop_after: int
) -> SupervisorConfig:
    """The ``supervisor:`` section of a run-config mapping, validated.

    Without the section, the file keeps its meaning: ``mode: active`` starts armed
    with no ramps, ``off`` disarmed; ``loop.sensor_stop_after`` bad ticks end the run
    (on_fault: stop); no saturation or state-norm watchdog. With it, a top-level
    ``mode`` must agree with ``start``.
    """
    from hilrt.rt.validate import Fields

    top = Fields(data, source)
    ctrl = data.get("controller")
    mode = data.get("mode", "active" if ctrl else "off")
    loss_s = sensor_stop_after / rate_hz
    if data.get("supervisor") is None:
        return SupervisorConfig(
            start="armed" if mode == "active" else "disarmed",
            ramp_s=0.0,
            stop_ramp_s=0.0,
            on_fault="stop",
            sensor_loss_s=loss_s,
            saturation_s=None,
            from_section=False,
        )
    sec = top.sub("supervisor", SUPERVISOR_KEYS)
    lim = sec.sub("limits", SUPERVISOR_LIMIT_KEYS)
    start = sec.choice("start", SUPERVISOR_STARTS, "disarmed")
    if start == "armed" and ctrl is None:
        raise sec.error("start", "start 'armed' needs a controller file")
    if "mode" in data and (mode == "active") != (start == "armed"):
        raise sec.error("start", f"{start!r} contradicts mode {mode!r}; give one of them")
    nonneg = {"lo": 0.0}
    rms = lim.number("rms_limit_a", None, lo=0.0, lo_open=True)
    return SupervisorConfig(
        start=start,
        ramp_s=sec.number("ramp_s", 1.0, **nonneg),
        stop_ramp_s=sec.number("stop_ramp_s", 0.5, **nonneg),
        calibrate_s=sec.number("calibrate_s", 0.0, **nonneg),
        on_fault=sec.choice("on_fault", ON_FAULT, "latch"),
        sensor_loss_s=lim.number("sensor_loss_s", loss_s, lo=1.0 / rate_hz),
        saturation_s=lim.number("saturation_s", 0.5, lo=0.0, lo_open=True)
        if "saturation_s" not in lim.section or lim.section["saturation_s"] is not None
        else None,
        state_norm_max=lim.number("state_norm_max", None, lo=0.0, lo_open=True),
        slew_a_per_ms=lim.number("slew_a_per_ms", None, lo=0.0, lo_open=True),
        rms_limit_a=rms,
        rms_window_s=lim.number("rms_window_s", 10.0, lo=0.0, lo_open=True),
    )


@dataclass
class RunConfig:
    """Validated run settings (SI units)."""

    source: str | None
    base_dir: Path
    text: str
    rate_hz: float
    controller_path: Path | None
    mode: str
    driver: dict[str, Any]
    duration_s: float | None = None
    free_run: bool = False
    overrun_policy: str = "skip"
    overrun_stop_after: int = 10
    overrun_grace_s: float = 0.5
    sensor_stop_after: int = 500
    """Consecutive ticks with invalid/NaN leg channels (or driver faults) before a safe stop."""
    priority: int | None = 80
    cpus: list[int] | None = None
    lock_memory: bool = True
    cpu_dma_latency_us: int | None = 0
    """PM QoS request held while running (as cyclictest does): 0 keeps CPUs out of deep
    idle states; null leaves it alone."""
    spin_us: float = 0.0
    """Sleep to this long before each deadline, then spin (0: plain absolute sleep)."""
    log_enabled: bool = True
    log_path: str | None = None
    log_rotate_s: float | None = None
    log_rotate_bytes: int | None = None
    log_min_free_bytes: int = 0
    log_disk_policy: str = "stop_loop"
    status_interval_s: float = 0.5
    supervisor: SupervisorConfig = field(default_factory=lambda: SupervisorConfig())
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def period_ns(self) -> int:
        return round(1e9 / self.rate_hz)


def _number(sec, key, where, src, *, positive=True, integer=False, allow_none=False, default=None):
    raw = sec.get(key, default)
    if raw is None and allow_none:
        return None
    v = finite_number(raw, src, f"{where}{key}")
    if integer and int(v) != v:
        raise InputError(src, f"{where}{key}", f"must be an integer, got {raw!r}")
    if positive and v <= 0:
        raise InputError(src, f"{where}{key}", f"must be positive, got {raw!r}")
    return int(raw) if integer else v


def _spin_us(rt: Mapping[str, Any], src: str | None, rate_hz: float) -> float:
    spin = _number(rt, "spin_us", "realtime.", src, positive=False, default=0.0)
    if not 0.0 <= spin < 0.5e6 / rate_hz:
        raise InputError(
            src, "realtime.spin_us", f"must be in [0, half the period = {0.5e6 / rate_hz:g} us)"
        )
    return spin


def _dma_latency_us(rt: Mapping[str, Any], src: str | None) -> int | None:
    """The /dev/cpu_dma_latency request: a 32-bit integer >= 0 in us, or None."""
    v = _number(
        rt,
        "cpu_dma_latency_us",
        "realtime.",
        src,
        positive=False,
        integer=True,
        allow_none=True,
        default=0,
    )
    if v is not None and not 0 <= v < 1 << 31:
        raise InputError(
            src, "realtime.cpu_dma_latency_us", f"must be in 0..{(1 << 31) - 1} us or null, got {v}"
        )
    return v


def _mapping(data, key, src, where: str = "", keys: tuple[str, ...] | None = None):
    """The sub-mapping ``key`` (empty if absent); with ``keys``, unknown keys are refused."""
    v = data.get(key)
    v = {} if v is None else v
    if not isinstance(v, Mapping):
        raise InputError(src, f"{where}{key}", "must be a mapping")
    if keys is not None:
        _known(v, keys, f"{where}{key}.", src)
    return dict(v)


def _known(sec: Mapping[str, Any], keys: tuple[str, ...], where: str, src) -> None:
    for k in sec:
        if k not in keys:
            raise InputError(src, f"{where}{k}", f"unknown key (allowed: {', '.join(keys)})")


def _flag(sec: Mapping[str, Any], key: str, where: str, src, default: bool) -> bool:
    v = sec.get(key, default)
    if not isinstance(v, bool):
        raise InputError(src, f"{where}{key}", f"must be true or false, got {v!r}")
    return v


def parse_run_config(
    data: Mapping[str, Any], source: str | None, base_dir: Path, text: str = ""
) -> RunConfig:
    """Validate a run-config mapping; InputError naming the field."""
    src = source
    if data.get("format") != RUN_FORMAT:
        raise InputError(src, "format", f"expected '{RUN_FORMAT}', got {data.get('format')!r}")
    _known(data, TOP_KEYS, "", src)
    loop = _mapping(data, "loop", src, keys=LOOP_KEYS)
    rate = _number(loop, "rate_hz", "loop.", src, default=5000.0)
    if rate > 100_000:
        raise InputError(src, "loop.rate_hz", f"{rate:g} Hz is above the 100 kHz maximum")
    ctrl = data.get("controller")
    if ctrl is not None and not isinstance(ctrl, str):
        raise InputError(src, "controller", "must be a path to a hilrt.controller/1 file or null")
    mode = data.get("mode", "active" if ctrl else "off")
    if mode not in MODES:
        raise InputError(src, "mode", f"must be one of {MODES}, got {mode!r}")
    if mode == "active" and ctrl is None:
        raise InputError(src, "mode", "mode 'active' needs a controller file")
    driver = _mapping(data, "driver", src)
    if not isinstance(driver.get("name"), str):
        raise InputError(src, "driver.name", "missing driver name")
    ov = _mapping(loop, "overrun", src, "loop.", OVERRUN_KEYS)
    policy = ov.get("policy", "skip")
    if policy not in OVERRUN_POLICIES:
        raise InputError(src, "loop.overrun.policy", f"must be one of {OVERRUN_POLICIES}")
    rt = _mapping(data, "realtime", src, keys=REALTIME_KEYS)
    prio = rt.get("priority", 80)
    if prio is not None and (
        isinstance(prio, bool) or not isinstance(prio, int) or not 1 <= prio <= 99
    ):
        raise InputError(src, "realtime.priority", f"must be 1..99 or null, got {prio!r}")
    cpus = rt.get("cpus")
    if cpus is not None and (
        not isinstance(cpus, list)
        or not all(isinstance(c, int) and not isinstance(c, bool) and c >= 0 for c in cpus)
    ):
        raise InputError(src, "realtime.cpus", f"must be a list of CPU numbers, got {cpus!r}")
    lg = _mapping(data, "log", src, keys=LOG_KEYS)
    disk_policy = lg.get("disk_policy", "stop_loop")
    if disk_policy not in DISK_POLICIES:
        raise InputError(src, "log.disk_policy", f"must be one of {DISK_POLICIES}")
    rotate_mb = _number(lg, "rotate_mb", "log.", src, allow_none=True)
    min_free_mb = _number(lg, "min_free_mb", "log.", src, positive=False, default=0)
    duration = _number(loop, "duration_s", "loop.", src, allow_none=True)
    grace_s = _number(ov, "grace_s", "loop.overrun.", src, positive=False, default=0.5)
    if grace_s < 0:
        raise InputError(src, "loop.overrun.grace_s", f"must be >= 0, got {grace_s:g}")
    if min_free_mb < 0:
        raise InputError(src, "log.min_free_mb", f"must be >= 0, got {min_free_mb:g}")
    path = lg.get("path")
    if path is not None and not isinstance(path, str):
        raise InputError(src, "log.path", "must be a path")
    enabled = _flag(lg, "enabled", "log.", src, True)
    sensor_stop_after = _number(loop, "sensor_stop_after", "loop.", src, integer=True, default=500)
    return RunConfig(
        source=src,
        base_dir=base_dir,
        text=text,
        rate_hz=rate,
        controller_path=None if ctrl is None else (base_dir / ctrl).resolve(),
        mode=mode,
        driver=driver,
        duration_s=duration,
        free_run=_flag(loop, "free_run", "loop.", src, False),
        overrun_policy=policy,
        overrun_stop_after=_number(
            ov, "stop_after", "loop.overrun.", src, integer=True, default=10
        ),
        overrun_grace_s=grace_s,
        sensor_stop_after=sensor_stop_after,
        priority=prio,
        cpus=cpus,
        lock_memory=_flag(rt, "lock_memory", "realtime.", src, True),
        spin_us=_spin_us(rt, src, rate),
        cpu_dma_latency_us=_dma_latency_us(rt, src),
        log_enabled=enabled,
        log_path=None
        if path is None
        else os.path.normpath(base_dir / path) + ("/" if path.endswith("/") else ""),
        log_rotate_s=_number(lg, "rotate_s", "log.", src, allow_none=True),
        log_rotate_bytes=None if rotate_mb is None else int(rotate_mb * 1e6),
        log_min_free_bytes=int(min_free_mb * 1e6),
        log_disk_policy=disk_policy,
        supervisor=parse_supervisor(
            data, src, rate_hz=rate, sensor_stop_after=int(sensor_stop_after)
        ),
    )


def with_absolute_paths(value: Any, base_dir: Path) -> Any:
    """Copy of a config tree with relative file paths that exist under ``base_dir`` made
    absolute, for a run config copied elsewhere (experiments, the installed service)."""
    if isinstance(value, Mapping):
        return {k: with_absolute_paths(v, base_dir) for k, v in value.items()}
    if isinstance(value, list):
        return [with_absolute_paths(v, base_dir) for v in value]
    if isinstance(value, str) and value and not os.path.isabs(value) and "\n" not in value:
        candidate = base_dir / value
        with contextlib.suppress(OSError):
            if candidate.exists() and (os.sep in value or "." in value):
                return str(candidate.resolve())
    return value


def load_run_config(path: str | Path) -> RunConfig:
    """Load and validate a run config file."""
    path = Path(path)
    data = load_yaml_mapping(path)
    return parse_run_config(data, str(path), path.resolve().parent, path.read_text("utf-8"))
