"""``hilrt check CONTROLLER [--plant PLANT]``: argument parsing; the work is
:func:`hilrt.tools.design.check.check`.

The same checks as `hilrt synth` (:mod:`hilrt.tools.design.margins`): stability, uniform gain
margin up and down, disk margin, latency tolerance, sensor-offset current, z reduction
and the tolerance sweep over the platform file's ``tolerances:``. Exit 0 when every
requirement of the platform file is met, 1 when one is missed (each named on stderr),
2 for bad input.
"""

from __future__ import annotations

import argparse

from hilrt.rt.paths import PLANTS_DIR, PLATFORM_FILE
from hilrt.tools.cli.synth import add_sweep_arguments


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "check",
        help="robustness margins of a controller file against the platform's requirements",
        description="Compute, on the exact sampled loop, the margins `hilrt synth` checks "
        "(stability, uniform gain margin, disk margin, extra actuation latency, sensor-offset "
        "current, z reduction, tolerance sweep) for CONTROLLER and compare them with the "
        "platform file's requirements. Exit 1 naming each requirement missed.",
    )
    p.add_argument("controller", help="hilrt.controller/1 file")
    p.add_argument(
        "--plant",
        default=str(PLANTS_DIR / "stewart_undamped.yaml"),
        help="hilrt.plant/1 file for the nominal checks (default: the shipped undamped plant)",
    )
    p.add_argument(
        "--platform",
        default=str(PLATFORM_FILE),
        help="platform file: requirements, tolerances, band, the sweep's models",
    )
    p.add_argument(
        "--latency-ticks",
        type=float,
        default=None,
        help="nominal extra actuation latency in periods (default: the controller's "
        "provenance, else the platform file's synthesis.actuation_latency_ticks for its rate)",
    )
    p.add_argument("--no-robustness", action="store_true", help="skip the tolerance sweep")
    add_sweep_arguments(p)
    p.set_defaults(func=_check)


def _check(args: argparse.Namespace) -> int:
    from hilrt.tools.design.check import check

    return check(
        args.controller,
        plant_path=args.plant,
        platform_path=args.platform,
        latency_ticks=args.latency_ticks,
        robustness=not args.no_robustness,
        jobs=args.jobs,
        dask=args.dask,
    )
