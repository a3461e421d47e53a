"""The run session, ``hilrt run``'s Python API: load a run config with overrides, prepare
(all validation: nothing activated, no log file yet), start the logger, run the loop,
finish the log and report.

:func:`execute` runs a loaded :class:`~hilrt.rt.formats.runconfig.RunConfig` and returns
the ``LoopResult``; :func:`run` is the whole ``hilrt run`` (threads pinned, config loaded,
run, summary printed, exit status). This module imports nothing heavy at import time:
:func:`run` pins the math libraries' thread pools before numpy is first imported.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

from hilrt.rt.paths import BENCH_CONFIG, default_log_dir

EXIT_SAFETY_STOP = 3
"""The loop stopped on its own for safety (overruns, sensor faults, disk): 0 A, log finished."""

MATH_THREADS_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
"""Thread-pool sizes of the BLAS/OpenMP libraries; :func:`pin_math_threads` sets each to 1
(unless already set) so no worker threads compete with the loop (as the systemd unit does)."""


def pin_math_threads() -> None:
    """One BLAS/OpenMP thread (unless set). Effective only before numpy is first imported:
    the libraries read these variables when they load."""
    for name in MATH_THREADS_ENV:
        os.environ.setdefault(name, "1")


def load_config(
    path: str | os.PathLike[str] = BENCH_CONFIG,
    *,
    rate_hz: float | None = None,
    duration_s: float | None = None,
    free_run: bool = False,
    log_enabled: bool = True,
    log_path: str | None = None,
    log_dir: str | None = None,
    overwrite: bool = False,
    live: str | None = None,
    live_enabled: bool = True,
):
    """The validated RunConfig of ``path`` with ``hilrt run``'s overrides applied: loop rate
    (Hz), duration (s, loop time), free-running, logging off, log file (or ``folder/``),
    folder for time-named rotated files, replace an existing log file, live view bind
    ``HOST:PORT`` or off. Errors name the command-line option."""
    from hilrt.rt.errors import InputError
    from hilrt.rt.formats.runconfig import MAX_RATE_HZ, MIN_RATE_HZ, load_run_config
    from hilrt.rt.validate import number

    cfg = load_run_config(path)
    if rate_hz is not None:
        cfg.rate_hz = number(rate_hz, None, "--rate", lo=MIN_RATE_HZ, hi=MAX_RATE_HZ)
        if cfg.spin_us >= 0.5e6 / cfg.rate_hz:  # realtime.spin_us was checked at the file's rate
            raise InputError(
                cfg.source,
                "realtime.spin_us",
                f"must be in [0, half the period = {0.5e6 / cfg.rate_hz:g} us) at --rate "
                f"{cfg.rate_hz:g} Hz",
            )
    if duration_s is not None:
        cfg.duration_s = number(duration_s, None, "--duration", lo=0.0, lo_open=True, unit="s")
    if free_run:
        cfg.free_run = True
    if not log_enabled:
        cfg.log_enabled = False
    if log_path is not None:
        cfg.log_path = log_path
    if log_dir is not None:
        cfg.log_path = log_dir.rstrip("/") + "/"
    cfg.log_overwrite = bool(overwrite)
    if not log_enabled and live is None:  # the live view reads the logger's rings: off too
        live_enabled = False
    if live is not None or not live_enabled:
        from hilrt.rt.live.session import live_override

        cfg.live = live_override(cfg, live, live_enabled)
    return cfg


def open_log(cfg, parts, status_line: bool = False, side_channel: bool = False):
    """Start the logger process (after all validation). None when logging is off."""
    from hilrt.rt.core.loop import COUNTER_NAMES, LOOP_EVENT_TYPES, LOOP_FAULT_NAMES
    from hilrt.rt.formats.controller_meta import controller_metadata
    from hilrt.rt.log.config import LogConfig
    from hilrt.rt.log.handle import LogHandle
    from hilrt.rt.log.output import check_free_space, check_output_file, check_writable_folder

    if not cfg.log_enabled:
        return None
    # by default, a time-named file in the default folder: the logger takes the first free
    # name (hilrt-<UTC start>.mcap, _01, ...) atomically, so runs in one second never collide
    out = cfg.log_path or f"{default_log_dir()}/"
    attachments = parts.driver.attachments()
    plant_path = attachments.get("plant.yaml")
    inputs = [p for p in (cfg.source, cfg.controller_path, *attachments.values()) if p]
    if out.endswith("/") or cfg.log_rotate_s or cfg.log_rotate_bytes:
        folder = Path(out)
        check_writable_folder(folder, "log.path")  # time-named files: never an old one
    else:
        folder = Path(out).parent
        check_output_file(Path(out), "log.path", overwrite=cfg.log_overwrite, inputs=inputs)
    check_free_space(folder, cfg.log_min_free_bytes, cfg.source, "log.min_free_mb")
    _remove_stale_segments()  # after the last check: bad input stays one line on stderr
    ctrl_text = parts.controller_file and Path(cfg.controller_path).read_text("utf-8")
    plant_text = plant_path.read_text("utf-8") if plant_path else None
    lc = LogConfig(
        output=out,
        period_ns=cfg.period_ns,
        run_config_yaml=effective_config_text(cfg),
        controller_yaml=ctrl_text or "",
        plant_yaml=plant_text,
        run_config_path=str(cfg.source or ""),
        controller_path=str(cfg.controller_path or ""),
        plant_path=str(plant_path or ""),
        driver={k: str(v) for k, v in parts.driver.describe().items()},
        counter_names=COUNTER_NAMES,
        fault_names=LOOP_FAULT_NAMES,
        extra_event_types=LOOP_EVENT_TYPES,
        rotate_s=cfg.log_rotate_s,
        rotate_bytes=cfg.log_rotate_bytes,
        min_free_bytes=cfg.log_min_free_bytes,
        disk_policy=cfg.log_disk_policy,
        overwrite=cfg.log_overwrite,
        status_line=status_line,
        extra_metadata=controller_metadata(parts.controller_file),
    )
    return LogHandle(lc, side_channel=side_channel)


def _remove_stale_segments() -> None:
    """Shared memory a SIGKILLed earlier run left behind (its owner is dead): removed."""
    from hilrt.rt.core.console import logger as console_logger
    from hilrt.rt.shmnames import remove_stale

    names, freed = remove_stale()
    if names:
        console_logger("hilrt run").warning(
            "removed %d stale shared-memory segment(s) of dead runs (%.1f MB)",
            len(names),
            freed / 1e6,
        )


def effective_config_text(cfg) -> str:
    """The run config as run (the effective config): the file's values with the
    command-line overrides applied (loop rate, duration, free-run, log enabled and path)."""
    import yaml

    data = yaml.safe_load(cfg.text) or {}
    loop = dict(data.get("loop") or {})
    loop.update(rate_hz=cfg.rate_hz, duration_s=cfg.duration_s, free_run=cfg.free_run)
    data["loop"] = loop
    log = dict(data.get("log") or {})
    log.update(enabled=cfg.log_enabled, path=cfg.log_path)  # --log / --log-dir / --no-log
    data["log"] = log
    live = dict(data.get("live") or {})  # --live / --no-live
    live.update(enabled=cfg.live.enabled, host=cfg.live.host, port=cfg.live.port)
    data["live"] = live
    return yaml.safe_dump(data, sort_keys=False)


def summary_lines(cfg, result) -> list[str]:
    from hilrt.rt.ops.latency import summarize_ns

    lat, comp = summarize_ns(result.latency_ns), summarize_ns(result.compute_ns)
    lines = [
        f"stopped: {result.stop_name} after {result.ticks} ticks "
        f"({result.ticks / cfg.rate_hz:.2f} s loop time, {result.wall_s:.2f} s wall, "
        f"{result.ticks / max(result.wall_s, 1e-9):,.0f} ticks/s)",
    ]
    if not cfg.free_run:
        # the percentiles cover the last recorded ticks, start-up grace included; the worst
        # counts every tick after the grace: the max is the larger, never below the p99
        worst_ns = max(result.worst_latency_ns, lat["max"] if lat["n"] else 0)
        lines.append(
            f"wake-up latency: p50 {lat['p50'] / 1e3:.1f} us, "
            f"p99 {lat['p99'] / 1e3:.1f} us, max {worst_ns / 1e3:.1f} us; "
            f"overruns {result.overruns}"
        )
    lines.append(f"loop body: median {comp['p50'] / 1e3:.1f} us, p99 {comp['p99'] / 1e3:.1f} us")
    lines.append(f"saturated ticks per leg: {result.saturations}")
    if result.state_ticks:
        ticks = ", ".join(f"{name} {n}" for name, n in result.state_ticks.items() if n)
        cause = f" (latched: {result.fault_cause})" if result.fault_cause else ""
        lines.append(f"supervisor ticks: {ticks}; final state {result.final_state}{cause}")
    lines.append(
        f"sensor-fault ticks: {result.sensor_fault_ticks}, driver-fault ticks: "
        f"{result.driver_fault_ticks}, non-finite output ticks: {result.output_fault_ticks}"
    )
    if result.log:
        s = result.log
        lines.append(
            f"log: {', '.join(s.get('files', []))} - {s.get('ticks_written', 0)} ticks written, "
            f"{s.get('ticks_dropped', 0)} dropped, finished: {s.get('finished')}"
        )
        if s.get("discarded_disk_full"):
            lines.append(
                f"log: {s['discarded_disk_full']} ticks NOT logged after the disk "
                + ("was full" if s.get("disk_full") else "ran low (disk_policy stop_logging)")
            )
        if not s.get("finished"):
            lines.append(f"log: NOT finished: {s.get('reason', '?')}; run hilrt recover on it")
    return lines


def execute(cfg, status: bool = True) -> Any:
    """Prepare, open the log, run, finish. Returns the LoopResult (Python API).

    Signals during start-up (hilrt.rt.run.startup_signals): SIGTERM/SIGINT raise
    ``StartupStopError`` before anything is activated; SIGHUP/SIGUSR1/SIGUSR2 are held until
    the loop's handlers are in place (then delivered), and those stay until the log is
    finished.
    """
    import signal

    from hilrt.rt.core.console import logger as console_logger
    from hilrt.rt.core.loop import Loop, install_stop_signals, prepare, restore_signals
    from hilrt.rt.run import startup_signals

    took_hold = startup_signals.hold()  # False when hilrt run's entry point holds them
    old = {}
    try:
        startup_signals.check_stop()
        from hilrt.rt.live.session import check_live_port

        check_live_port(cfg)  # a taken live port: exit 2, so ctl never drives another run
        parts = prepare(cfg)  # all validation: nothing activated, no log file yet
        try:
            startup_signals.check_stop()
            log = open_log(
                cfg,
                parts,
                status_line=status and sys.stderr.isatty(),
                side_channel=cfg.live.enabled,
            )
        except BaseException:
            parts.driver.close()
            raise
        loop = Loop(parts, log)
        from hilrt.rt.live.session import open_live

        live = open_live(cfg, log, loop)
        if live is not None and live.pid is not None:
            loop.helper_pids["live"] = live.pid  # placed with the logger (Loop.run)
        console_logger("hilrt run").info(
            "%s Hz, driver %s, controller %s (%s), log %s%s",
            f"{cfg.rate_hz:g}",
            cfg.driver["name"],
            cfg.controller_path.name if cfg.controller_path else "none",
            "not run: open-loop identification, the test force alone"
            if parts.test_force is not None and parts.test_force.open_loop
            else f"{cfg.supervisor.start} at start",
            ", ".join(log.files) if log is not None else "off",
            ", free-running" if cfg.free_run else "",
        )
        old = install_stop_signals(loop)
        startup_signals.unblock_held()
        try:
            startup_signals.check_stop()  # the last start-up step: then the loop's handlers
            result = loop.run(cfg.duration_s)
        finally:
            # Stop requests now come too late to matter; Ctrl-C must not cut the log short.
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            if log is not None:
                log.loop_finished()  # no more ticks: the shutdown below is no loop stall
            if live is not None:  # first: its last events reach the log
                live_summary = live.stop()
            if log is not None:
                summary = log.stop()
            parts.driver.close()
    finally:
        startup_signals.block_held()  # until release: no default action (death) meanwhile
        restore_signals(old)
        if took_hold:
            startup_signals.release()
    if status and sys.stderr.isatty():
        sys.stderr.write("\n")
    if log is not None and not summary.get("finished"):
        console_logger("hilrt run").error("log not finished: %s", summary.get("reason", "?"))
    result.log = summary if log is not None else {}
    result.live = live_summary if live is not None else {}
    return result


def _inputs(cfg) -> list[Path]:
    return [Path(p) for p in (cfg.source, cfg.controller_path) if p]


def save_timing(path: str, result) -> None:
    """The run's timing arrays as .npz (after the run; never on the real-time path)."""
    import numpy as np

    np.savez(
        path,
        latency_ns=result.latency_ns,
        compute_ns=result.compute_ns,
        ticks=result.ticks,
        wall_s=result.wall_s,
        overruns=result.overruns,
        overrun_cycles=result.overrun_cycles,
        fused_ticks=result.fused_ticks,
    )


def exit_status(result) -> int:
    """``hilrt run``'s exit status: :data:`EXIT_SAFETY_STOP` after a safety stop, else 0."""
    from hilrt.rt.core.loop import SAFETY_STOPS

    return EXIT_SAFETY_STOP if result.stop_reason in SAFETY_STOPS else 0


def run(
    config: str | os.PathLike[str] = BENCH_CONFIG,
    *,
    quiet: bool = False,
    timing_out: str | None = None,
    **overrides: Any,
) -> int:
    """``hilrt run``: pin the math threads, load ``config`` with ``overrides`` (the keyword
    arguments of :func:`load_config`), run, print the summary, save the timing arrays to
    ``timing_out`` (.npz) if given; returns the exit status."""
    from hilrt.rt.run import startup_signals

    took_hold = startup_signals.hold()  # first: signals during start-up (see the module)
    pin_math_threads()  # before anything imports numpy
    try:
        cfg = load_config(config, **overrides)
        if timing_out:  # checked now, not after the whole run
            from hilrt.rt.log.output import check_output_file

            check_output_file(Path(timing_out), "--timing-out", overwrite=True, inputs=_inputs(cfg))
        result = execute(cfg, status=not quiet)
    except startup_signals.StartupStopError as stop:
        from hilrt.rt.core.console import logger as console_logger

        console_logger("hilrt run").info("%s: nothing activated", stop)
        return 0
    finally:
        if took_hold:
            startup_signals.release()
    for line in summary_lines(cfg, result):
        print(line)
    if timing_out:
        save_timing(timing_out, result)
    if result.log.get("files"):
        print(next_step(result.log["files"]))
    return exit_status(result)


def next_step(files: list[str]) -> str:
    """The line that ends a logged run: the command that analyses its log."""
    import shlex

    out = Path(files[0]).with_suffix(".analysis")
    return f"next: hilrt analyze {' '.join(map(shlex.quote, files))} --out {shlex.quote(str(out))}"
