"""``hilrt experiment sweep|fixed``: argument parsing; the work is
:mod:`hilrt.tools.analysis.experiment`.

Options left out take the defaults of :func:`~hilrt.tools.analysis.experiment.sweep` and
:func:`~hilrt.tools.analysis.experiment.fixed` (the help states them).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from hilrt.rt.formats.channels import AXES


def _given(args: argparse.Namespace, names: dict[str, str]) -> dict[str, Any]:
    """Keyword arguments {parameter: value} of the options given on the command line."""
    return {p: getattr(args, a) for a, p in names.items() if getattr(args, a) is not None}


_COMMON = {
    "amplitude": "amplitude_mps2",
    "out": "out",
    "config": "config",
    "axis": "axis",
    "jobs": "jobs",
}


def _sweep(args: argparse.Namespace) -> int:
    from hilrt.tools.analysis.experiment import sweep

    names = {
        "f0": "f0_hz",
        "f1": "f1_hz",
        "law": "law",
        "rate": "rate",
        "sweep_duration": "sweep_duration_s",
        "tail": "tail_s",
        **_COMMON,
    }
    sys.stdout.write(sweep(keep_logs=args.keep_logs, **_given(args, names)))
    return 0


def _fixed(args: argparse.Namespace) -> int:
    from hilrt.tools.analysis.experiment import fixed

    names = {"freq": "freq_hz", "duration": "duration_s", **_COMMON}
    sys.stdout.write(fixed(keep_logs=args.keep_logs, **_given(args, names)))
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "experiment",
        help="run the paper's three configurations on the simulated plant",
        description="Run the loop free-running on the simulated plant without damping, "
        "with passive damping and with the H-infinity controller; analyse the logs and print "
        "the results beside the paper's Tables 2-4 and the peak leg currents.",
    )
    sub = p.add_subparsers(dest="mode", required=True, parser_class=type(p))
    s = sub.add_parser("sweep", help="sinusoidal sweep (paper §4.2.1, Tables 2-4)")
    s.add_argument("--f0", type=float, help="start frequency, Hz (default 5)")
    s.add_argument("--f1", type=float, help="stop frequency, Hz (default 100)")
    s.add_argument("--law", choices=("log", "linear"), help="sweep law (default log)")
    s.add_argument(
        "--rate", type=float, help="octaves/min (log) or Hz/s (linear); default 1 octave/min"
    )
    s.add_argument(
        "--sweep-duration", type=float, metavar="S", help="sweep duration in s (instead of --rate)"
    )
    s.add_argument("--tail", type=float, help="seconds run after the sweep (default 0.5)")
    s.set_defaults(func=_sweep)
    f = sub.add_parser("fixed", help="fixed-frequency test (paper §4.2.2, Figure 12)")
    f.add_argument("--freq", type=float, help="frequency, Hz (default 15)")
    f.add_argument("--duration", type=float, help="run length, s (default 10)")
    f.set_defaults(func=_fixed)
    for mode, q in (("sweep", s), ("fixed", f)):
        q.add_argument(
            "--amplitude", type=float, help="excitation amplitude, m/s^2 (default 0.5, the paper's)"
        )
        q.add_argument(
            "--out",
            metavar="DIR",
            help=f"output folder (default experiment-{mode} in the current directory); the "
            "files written are listed at the end",
        )
        q.add_argument(
            "--jobs",
            type=int,
            metavar="N",
            help="worker processes for the three cases (default: every core; 1: one after "
            "the other); the results are the same either way",
        )
        q.add_argument("--keep-logs", action="store_true", help="keep the three MCAP logs")
        q.add_argument(
            "--axis",
            choices=AXES,
            help="direction of the base motion (default z, the paper's; x or y: horizontal "
            "base motion, a test the paper did not run, every row predicted)",
        )
        q.add_argument(
            "--config",
            metavar="RUN_CONFIG",
            help="run config every case starts from: loop rate, the sim driver's realism "
            "and the H-infinity case's controller (default: the shipped config/bench.yaml)",
        )
