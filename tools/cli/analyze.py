"""``hilrt analyze``, ``hilrt compare`` and ``hilrt export``: argument parsing only.

The work is in :mod:`hilrt.tools.analysis.results` (analyze, compare) and
:mod:`hilrt.tools.analysis.export`, imported when the command runs.
"""

from __future__ import annotations

import argparse
import sys


def progress_flags(p: argparse.ArgumentParser) -> None:
    """``--progress`` / ``--no-progress`` (default: a bar when stderr is a terminal)."""
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--progress",
        dest="progress",
        action="store_true",
        default=None,
        help="always show a progress bar on stderr",
    )
    g.add_argument(
        "--no-progress", dest="progress", action="store_false", help="never show a progress bar"
    )


def _analyze(args: argparse.Namespace) -> int:
    from hilrt.tools.analysis.results import analyze

    text = analyze(
        args.log,
        args.out,
        kind=args.kind,
        freq_hz=args.freq,
        cycles=args.cycles,
        progress=args.progress,
    )
    sys.stdout.write(text)
    return 0


def _compare(args: argparse.Namespace) -> int:
    from hilrt.tools.analysis.results import compare

    sys.stdout.write(compare(args.logs, args.out, progress=args.progress))
    return 0


def _export(args: argparse.Namespace) -> int:
    from hilrt.tools.analysis.export import export_log

    n = export_log(
        args.log,
        args.channels,
        args.format,
        args.output,
        start_s=args.start,
        end_s=args.end,
        progress=args.progress,
    )
    sys.stdout.write(f"wrote {n} rows to {args.output}\n")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "analyze",
        help="analyse a run log: tables and plots",
        description="Find what the run excited (sweep, sine or random, from the run config "
        "embedded in the log), print the per-axis table of the paper's Tables 2-4 (resonance "
        "frequency, peak amplitude, magnification) and write results.csv, results.md, "
        "curves.csv and PNG plots into DIR. Bad input leaves nothing behind.",
    )
    p.add_argument(
        "log", metavar="LOG.mcap", nargs="+", help="a log, or all the files of a rotated run"
    )
    p.add_argument("--out", metavar="DIR", help="output folder (default LOG.analysis/)")
    p.add_argument(
        "--kind",
        default="auto",
        help="sweep, sine or random (default auto: from the run's excitation)",
    )
    p.add_argument("--freq", type=float, help="fixed-sine frequency in Hz (default: from the log)")
    p.add_argument(
        "--cycles",
        type=float,
        default=4.0,
        help="sweep tracking window, excitation cycles (default 4)",
    )
    progress_flags(p)
    p.set_defaults(func=_analyze)

    p = subparsers.add_parser("compare", help="overlay the sweep curves of several runs")
    p.add_argument("logs", nargs="+", metavar="LOG.mcap")
    p.add_argument(
        "--out", metavar="DIR", default="compare", help="output folder (default ./compare)"
    )
    progress_flags(p)
    p.set_defaults(func=_compare)

    p = subparsers.add_parser(
        "export",
        help="export tick fields of a log as CSV, Parquet, MATLAB MAT or ASAM MDF4",
        description="Write tick fields of a run log for other tools: csv, parquet (needs "
        "pyarrow), mat (the ControlDesk recording struct: X.Data time in s, Y(k).Name and "
        "Y(k).Data per signal) or mf4 (ASAM MDF 4, needs the mdf extra). The file is written "
        "atomically; bad input leaves nothing behind.",
    )
    p.add_argument("log", metavar="LOG.mcap")
    p.add_argument(
        "--channels",
        help="comma-separated tick fields, e.g. leg_accel_mps2,current_cmd_a "
        "(default: every field)",
    )
    p.add_argument(
        "--format",
        default="csv",
        help="csv (default), parquet (needs pyarrow), mat (MATLAB, ControlDesk struct) "
        "or mf4 (ASAM MDF 4, needs asammdf)",
    )
    p.add_argument(
        "--start",
        type=float,
        metavar="S",
        help="first time kept, s of run time (tick x period; default: the first tick)",
    )
    p.add_argument(
        "--end",
        type=float,
        metavar="S",
        help="last time kept, s of run time (default: the last tick)",
    )
    p.add_argument("-o", "--output", required=True, metavar="FILE")
    progress_flags(p)
    p.set_defaults(func=_export)
