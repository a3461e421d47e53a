"""The run configuration (``hilrt.run/1``, e.g. config/bench.yaml), validated.

Paths inside are relative to the run config's folder. See docs/run-config.md.
"""

from __future__ import annotations

import contextlib
import ipaddress
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hilrt.rt.formats.identification import TestSignalConfig, parse_identification
from hilrt.rt.formats.yamlio import load_yaml_document
from hilrt.rt.validate import Fields, number

RUN_FORMAT = "hilrt.run/1"
MIN_RATE_HZ = 1.0
MAX_RATE_HZ = 100_000.0
"""Loop rates a run may ask for, Hz (inclusive)."""
OVERRUN_POLICIES = ("skip", "stop")
DISK_POLICIES = ("stop_logging", "stop_loop")
TOP_KEYS = (
    "format",
    "description",
    "controller",
    "loop",
    "realtime",
    "driver",
    "log",
    "supervisor",
    "live",
    "identification",
)
LOOP_KEYS = ("rate_hz", "duration_s", "free_run", "overrun", "sensor_stop_after")
OVERRUN_KEYS = ("policy", "stop_after", "grace_s")
REALTIME_KEYS = (
    "priority",
    "cpus",
    "lock_memory",
    "cpu_dma_latency_us",
    "spin_us",
    "helper_cpus",
    "helper_nice",
    "require_kernel",
)
HELPER_NICE = 5
"""Default ``realtime.helper_nice``: the logger and live server at SCHED_BATCH, nice 5 -
below ordinary work, yet with a third of a nice-0 process's CFS weight, enough for the
logger at 10 kHz beside a few busy processes (0 records dropped in 20-40 s 10 kHz runs on
the shared 2-core machine, load 6-9, at nice 5 as at nice 0). Under heavier contention on
their CPU lower it (0) rather than lose records."""
LOG_KEYS = ("enabled", "path", "rotate_s", "rotate_mb", "min_free_mb", "disk_policy")


SUPERVISOR_KEYS = (
    "start",
    "ramp_s",
    "stop_ramp_s",
    "calibrate_s",
    "calibration",
    "on_fault",
    "limits",
)
CALIBRATION_KEYS = ("max_offset_mps2", "max_noise_rms_mps2")
SUPERVISOR_LIMIT_KEYS = (
    "sensor_loss_s",
    "saturation_s",
    "state_norm_max",
    "slew_a_per_ms",
    "rms_limit_a",
    "rms_window_s",
)
SUPERVISOR_STARTS = ("disarmed", "armed")
MODE_REFUSED = (
    "not a run-config key: supervisor.start says whether the outputs are armed at start; "
    "write mode: active as supervisor: {start: armed}, mode: off as supervisor: "
    "{start: disarmed}"
)
"""Why a top-level ``mode`` is refused, and how to say it."""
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
    """CALIBRATING window at 0 A before ARMING (0: none): each leg accelerometer's offset
    and noise are measured; out of bounds refuses arming, within they are subtracted from
    every reading until the next calibration."""
    max_offset_mps2: float = 0.5
    """Largest leg-accelerometer offset accepted at calibration, m/s^2 (about 50 mg)."""
    max_noise_rms_mps2: float = 0.05
    """Largest leg-accelerometer noise accepted at calibration, m/s^2 RMS."""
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
    """The ``supervisor:`` section of a run-config mapping, validated: ``start`` is the one
    field that says whether the outputs are armed when the run starts.

    Without the section the loop is the bare simulation loop: armed from tick 0 when the
    file names a controller (disarmed without), no ramps, ``loop.sensor_stop_after`` bad
    ticks end the run (on_fault: stop), no saturation or state-norm watchdog.
    """
    from hilrt.rt.validate import Fields

    top = Fields(data, source)
    ctrl = data.get("controller")
    loss_s = sensor_stop_after / rate_hz
    if data.get("supervisor") is None:
        return SupervisorConfig(
            start="armed" if ctrl else "disarmed",
            ramp_s=0.0,
            stop_ramp_s=0.0,
            on_fault="stop",
            sensor_loss_s=loss_s,
            saturation_s=None,
            from_section=False,
        )
    sec = top.sub("supervisor", SUPERVISOR_KEYS)
    lim = sec.sub("limits", SUPERVISOR_LIMIT_KEYS)
    cal = sec.sub("calibration", CALIBRATION_KEYS)
    start = sec.choice("start", SUPERVISOR_STARTS, "disarmed")
    if start == "armed" and ctrl is None:
        raise sec.error("start", "start 'armed' needs a controller file")
    nonneg = {"lo": 0.0}
    rms = lim.number("rms_limit_a", None, lo=0.0, lo_open=True)
    return SupervisorConfig(
        start=start,
        ramp_s=sec.number("ramp_s", 1.0, **nonneg),
        stop_ramp_s=sec.number("stop_ramp_s", 0.5, **nonneg),
        calibrate_s=sec.number("calibrate_s", 0.0, **nonneg),
        max_offset_mps2=cal.positive("max_offset_mps2", 0.5),
        max_noise_rms_mps2=cal.positive("max_noise_rms_mps2", 0.05),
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


LIVE_KEYS = (
    "enabled",
    "host",
    "port",
    "allow_remote",
    "remote_control",
    "hold_to_run",
    "rate_hz",
    "tls_cert",
    "tls_key",
    "allowed_origins",
)
LIVE_DEFAULT_HOST = "127.0.0.1"
LIVE_DEFAULT_PORT = 8765
LIVE_DEFAULT_ORIGINS = ("file://",)
"""Browser origins admitted by default: the Foxglove and Lichtblick desktop apps (Electron,
their pages served from file:// URLs). No web page can send this origin; ``null`` (which
sandboxed frames of any web page send) is never a safe addition."""
LIVE_RATE_MIN_HZ = 50
LIVE_RATE_MAX_HZ = 1000
LIVE_RATE_DEFAULT_HZ = 500
"""Decimated live tick channel rate bounds and default, Hz (hilrt.rt.live.decimate)."""


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and ``localhost``; False for anything else (0.0.0.0 too)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class LiveSection:
    """The ``live:`` section (docs/live-view.md): the live view server beside the logger.

    On by default on ``127.0.0.1:8765``; a non-loopback ``host`` needs ``allow_remote``
    (explicit opt-in), and remote clients only watch unless ``remote_control``.
    ``port`` 0 lets the system pick a free port (printed at start).
    """

    enabled: bool = True
    host: str = LIVE_DEFAULT_HOST
    port: int = LIVE_DEFAULT_PORT
    allow_remote: bool = False
    remote_control: bool = False
    hold_to_run: bool = False
    rate_hz: int = LIVE_RATE_DEFAULT_HZ
    tls_cert: Path | None = None
    tls_key: Path | None = None
    allowed_origins: tuple[str, ...] = LIVE_DEFAULT_ORIGINS
    """browser ``Origin`` values whose WebSocket handshake is accepted (exact match)"""


def check_live_bind(host: str, allow_remote: bool, source: str | None, field: str) -> None:
    """InputError when ``host`` is not a loopback address and remote binding is not asked for."""
    from hilrt.rt.errors import InputError

    if not is_loopback(host) and not allow_remote:
        raise InputError(
            source,
            field,
            f"{host!r} is not a loopback address: binding the live view there needs "
            "live.allow_remote: true in the run config (or use an SSH tunnel)",
        )


def parse_live(data: Mapping[str, Any], source: str | None, base_dir: Path) -> LiveSection:
    """The ``live:`` section of a run-config mapping, validated (absent: the defaults)."""
    sec = Fields(data, source).sub("live", LIVE_KEYS)
    host = sec.text("host", LIVE_DEFAULT_HOST)
    allow_remote = sec.flag("allow_remote", False)
    check_live_bind(host, allow_remote, source, "live.host")
    cert, key = sec.text("tls_cert", None), sec.text("tls_key", None)
    if (cert is None) != (key is None):
        raise sec.error("tls_cert" if cert is None else "tls_key", "give both tls_cert and tls_key")
    origins = sec.raw("allowed_origins", list(LIVE_DEFAULT_ORIGINS))
    if not isinstance(origins, list) or not all(isinstance(o, str) and o for o in origins):
        raise sec.error("allowed_origins", 'must be a list of origins ("https://host")')
    port = 0 if sec.raw("port", None) == "auto" else None
    return LiveSection(
        enabled=sec.flag("enabled", True),
        host=host,
        port=port
        if port is not None
        else sec.number("port", LIVE_DEFAULT_PORT, lo=0, hi=65535, integer=True),
        allowed_origins=tuple(origins),
        allow_remote=allow_remote,
        remote_control=sec.flag("remote_control", False),
        hold_to_run=sec.flag("hold_to_run", False),
        rate_hz=sec.number(
            "rate_hz", LIVE_RATE_DEFAULT_HZ, lo=LIVE_RATE_MIN_HZ, hi=LIVE_RATE_MAX_HZ, integer=True
        ),
        tls_cert=None if cert is None else (base_dir / cert).resolve(),
        tls_key=None if key is None else (base_dir / key).resolve(),
    )


@dataclass
class RunConfig:
    """Validated run settings (SI units)."""

    source: str | None
    base_dir: Path
    text: str
    rate_hz: float
    controller_path: Path | None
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
    helper_cpus: str | list[int] | None = "auto"
    """CPUs of the logger and live-server processes: "auto" (those the loop is not pinned
    to), a list, or None (as spawned); hilrt.rt.core.realtime.place_helpers."""
    helper_nice: int | None = HELPER_NICE
    """Their niceness (with SCHED_BATCH) while the loop runs real time; None: as spawned."""
    require_kernel: bool = False
    """Refuse to start (exit 2) unless the compiled tick is built and passes its known-answer
    check (hilrt.rt.core.kernel_check); false: run the Python tick instead, with a warning."""
    log_enabled: bool = True
    log_path: str | None = None
    log_rotate_s: float | None = None
    log_rotate_bytes: int | None = None
    log_min_free_bytes: int = 0
    log_disk_policy: str = "stop_loop"
    log_overwrite: bool = False
    """Replace an existing log file (``hilrt run --overwrite``; never a file the run reads)."""
    status_interval_s: float = 0.5
    supervisor: SupervisorConfig = field(default_factory=lambda: SupervisorConfig())
    live: LiveSection = field(default_factory=LiveSection)
    identification: TestSignalConfig | None = None
    """The ``identification:`` test signal (hilrt.rt.signals.testsignal), or None."""
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def period_ns(self) -> int:
        return round(1e9 / self.rate_hz)


def _nullable_number(f: Fields, key: str, default: Any, **bounds: Any) -> Any:
    """A number, or None when the key is given as null (absent: ``default``)."""
    value = f.raw(key, default)
    return None if value is None else number(value, f.source, f.field(key), **bounds)


def _cpu_list(value: Any) -> bool:
    """True for a list of CPU numbers."""
    return isinstance(value, list) and all(
        isinstance(c, int) and not isinstance(c, bool) and c >= 0 for c in value
    )


def parse_run_config(
    data: Mapping[str, Any], source: str | None, base_dir: Path, text: str = ""
) -> RunConfig:
    """Validate a run-config mapping; InputError naming the field."""
    top = Fields(data, source)
    if data.get("format") != RUN_FORMAT:
        raise top.error("format", f"expected '{RUN_FORMAT}', got {data.get('format')!r}")
    if "mode" in data:
        raise top.error("mode", MODE_REFUSED)
    top.only(TOP_KEYS)
    loop = top.sub("loop", LOOP_KEYS)
    rate = loop.number("rate_hz", 5000.0, lo=MIN_RATE_HZ, hi=MAX_RATE_HZ)
    ctrl = data.get("controller")
    if ctrl is not None and not isinstance(ctrl, str):
        raise top.error("controller", "must be a path to a hilrt.controller/1 file or null")
    driver = dict(top.sub("driver").section)
    if not isinstance(driver.get("name"), str):
        raise top.error("driver.name", "missing driver name")
    ov = loop.sub("overrun", OVERRUN_KEYS)
    rt = top.sub("realtime", REALTIME_KEYS)
    cpus = rt.raw("cpus", None)
    if cpus is not None and not _cpu_list(cpus):
        raise rt.error("cpus", f"must be a list of CPU numbers, got {cpus!r}")
    spin_us = rt.number("spin_us", 0.0, lo=0.0, hi=0.5e6 / rate, hi_open=True)
    helper_cpus = rt.raw("helper_cpus", "auto")
    if helper_cpus not in ("auto", None) and not (helper_cpus and _cpu_list(helper_cpus)):
        raise rt.error("helper_cpus", f"must be auto, null or a list of CPUs, got {helper_cpus!r}")
    lg = top.sub("log", LOG_KEYS)
    rotate_mb = lg.positive("rotate_mb", None)
    path = lg.raw("path", None)
    if path is not None and not isinstance(path, str):
        raise lg.error("path", "must be a path")
    sensor_stop_after = loop.number("sensor_stop_after", 500, lo=0, lo_open=True, integer=True)
    return RunConfig(
        source=source,
        base_dir=base_dir,
        text=text,
        rate_hz=rate,
        controller_path=None if ctrl is None else (base_dir / ctrl).resolve(),
        driver=driver,
        duration_s=loop.positive("duration_s", None),
        free_run=loop.flag("free_run", False),
        overrun_policy=ov.choice("policy", OVERRUN_POLICIES, "skip"),
        overrun_stop_after=ov.number("stop_after", 10, lo=0, lo_open=True, integer=True),
        overrun_grace_s=ov.number("grace_s", 0.5, lo=0.0),
        sensor_stop_after=sensor_stop_after,
        priority=_nullable_number(rt, "priority", 80, lo=1, hi=99, integer=True),
        cpus=cpus,
        lock_memory=rt.flag("lock_memory", True),
        spin_us=spin_us,
        helper_cpus=helper_cpus,
        helper_nice=_nullable_number(rt, "helper_nice", HELPER_NICE, lo=0, hi=19, integer=True),
        require_kernel=rt.flag("require_kernel", False),
        cpu_dma_latency_us=_nullable_number(
            rt, "cpu_dma_latency_us", 0, lo=0, hi=(1 << 31) - 1, integer=True
        ),
        log_enabled=lg.flag("enabled", True),
        log_path=None
        if path is None
        else os.path.normpath(base_dir / path) + ("/" if path.endswith("/") else ""),
        log_rotate_s=lg.positive("rotate_s", None),
        log_rotate_bytes=None if rotate_mb is None else int(rotate_mb * 1e6),
        log_min_free_bytes=int(lg.number("min_free_mb", 0, lo=0.0) * 1e6),
        log_disk_policy=lg.choice("disk_policy", DISK_POLICIES, "stop_loop"),
        supervisor=parse_supervisor(
            data, source, rate_hz=rate, sensor_stop_after=int(sensor_stop_after)
        ),
        live=parse_live(data, source, base_dir),
        identification=parse_identification(data.get("identification"), source, rate),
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
    data, text = load_yaml_document(path)
    return parse_run_config(data, str(path), path.resolve().parent, text)
