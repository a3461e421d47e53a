"""`hilrt run`: argument parsing; the session is :func:`hilrt.rt.run.session.run`."""

from __future__ import annotations

import argparse
from typing import Any

from hilrt.rt.paths import BENCH_CONFIG


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run",
        help="run the real-time loop (default: the bench demo on the simulated plant)",
        description="Run the fixed-rate loop: read the DAQ, run the controller, saturate, "
        "write the amplifier currents, log every tick to MCAP. Ctrl-C or SIGTERM stops "
        "cleanly (0 A, log finished).",
    )
    p.add_argument("config", nargs="?", default=str(BENCH_CONFIG), help="run config YAML")
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        help="loop time to run, s (default: the config's loop.duration_s, 60 in bench.yaml; "
        "none: until Ctrl-C)",
    )
    p.add_argument(
        "--rate",
        type=float,
        default=None,
        help="loop rate, Hz (default: the config's loop.rate_hz)",
    )
    p.add_argument(
        "--log",
        default=None,
        help="MCAP file, or folder/ for time-named files (default: the config's log.path, "
        "else time-named files in ./logs/)",
    )
    p.add_argument(
        "--log-dir", default=None, help="folder for time-named, rotated files (default: as --log)"
    )
    p.add_argument("--no-log", action="store_true", help="run without logging")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace an existing log file (never a file the run reads)",
    )
    p.add_argument("--free-run", action="store_true", help="as fast as possible (simulation)")
    p.add_argument("--quiet", action="store_true", help="no live status line")
    p.add_argument(
        "--live",
        default=None,
        metavar="HOST:PORT",
        help="live view server bind (default: the run config's live:, 127.0.0.1:8765; "
        "port 0 picks a free one)",
    )
    p.add_argument("--no-live", action="store_true", help="run without the live view server")
    p.add_argument(
        "--timing-out",
        default=None,
        metavar="FILE.npz",
        help="after the run, save latency_ns, compute_ns (int64, ns; the last 65536 ticks), "
        "ticks, wall_s, overruns to FILE.npz (benchmarks/bench_loop.py; default: not saved)",
    )
    p.set_defaults(func=_run)


def overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The options as keyword arguments of :func:`hilrt.rt.run.session.load_config`."""
    return {
        "rate_hz": args.rate,
        "duration_s": args.duration,
        "free_run": args.free_run,
        "log_enabled": not args.no_log,
        "log_path": args.log,
        "log_dir": args.log_dir,
        "overwrite": args.overwrite,
        "live": args.live,
        "live_enabled": not args.no_live,
    }


def _run(args: argparse.Namespace) -> int:
    from hilrt.rt.run.session import run

    return run(args.config, quiet=args.quiet, timing_out=args.timing_out, **overrides(args))
