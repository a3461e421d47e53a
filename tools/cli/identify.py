"""``hilrt identify``: argument parsing; the work is
:func:`hilrt.tools.identification.output.run`."""

from __future__ import annotations

import argparse

from hilrt.rt.paths import PLATFORM_FILE


def _identify(args: argparse.Namespace) -> int:
    from hilrt.tools.identification.output import run

    return run(
        args.logs,
        args.out,
        args.platform,
        args.damping,
        args.controller,
        args.settle,
        args.min_coherence,
        check=not args.no_check,
    )


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "identify",
        help="FRFs of the rig from identification logs, physical and black-box fits",
        description="Estimate the 6x6 FRF from leg force to leg acceleration (and from the "
        "base) with coherence from logs of runs with an identification: test signal (open "
        "loop: H1; closed loop: the indirect estimate), fit the Stewart model's per-leg "
        "stiffness, k_M and accelerometer sensitivity, damping and payload CoM to them, "
        "cross-check with a subspace fit, and write an identified platform file, plant "
        "files, plots and a report into --out (docs/identification.md).",
    )
    p.add_argument("logs", nargs="+", help="identification log(s) (.mcap)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--platform", default=str(PLATFORM_FILE), help="prior platform YAML")
    p.add_argument(
        "--damping",
        default="undamped",
        help="the platform's damping configuration the rig is in (undamped, passive)",
    )
    p.add_argument(
        "--controller",
        default=None,
        help="controller to check on the identified plant (default: the logged run's)",
    )
    p.add_argument("--settle", type=float, default=1.0, help="seconds skipped after the ramp")
    p.add_argument(
        "--min-coherence", type=float, default=0.5, help="refuse below this median coherence"
    )
    p.add_argument(
        "--no-check",
        action="store_true",
        help="skip the controller check on the identified rig (its tolerance sweep): the "
        "report says it was skipped",
    )
    p.set_defaults(func=_identify)
