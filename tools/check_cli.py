"""`hilrt check CONTROLLER [--plant PLANT]`: the design's margin checks on any controller file.

The same checks as `hilrt synth` (:mod:`hilrt.tools.margins`): stability, uniform gain
margin up and down, disk margin, latency tolerance, sensor-offset current, z reduction
and the tolerance sweep over the platform file's ``tolerances:``. Exit 0 when every
requirement of the platform file is met, 1 when one is missed (each named on stderr),
2 for bad input.
"""

from __future__ import annotations

import argparse
import sys
import time

from hilrt.rt.paths import PLANTS_DIR, PLATFORM_FILE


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
    p.set_defaults(func=run)


def nominal_latency(controller, settings, given: float | None) -> float:
    """--latency-ticks, else the controller's recorded nominal, else the platform's by rate."""
    if given is not None:
        return given
    recorded = (controller.provenance or {}).get("margins", {})
    if isinstance(recorded, dict) and "nominal_latency_ticks" in recorded:
        return float(recorded["nominal_latency_ticks"])
    return float(settings.actuation_latency_ticks.get(round(1.0 / controller.sample_time_s), 0.0))


def run(args: argparse.Namespace) -> int:
    import math

    from hilrt.rt.errors import InputError
    from hilrt.rt.formats.ssfile import load_controller, load_plant
    from hilrt.rt.formats.yamlio import load_yaml_mapping
    from hilrt.tools.margins import compute_margins, parse_requirements, parse_tolerances, table
    from hilrt.tools.platform import parse_platform
    from hilrt.tools.synthesis import parse_settings

    t0 = time.monotonic()
    if args.latency_ticks is not None and not (
        math.isfinite(args.latency_ticks) and args.latency_ticks >= 0
    ):
        raise InputError(None, "--latency-ticks", f"must be >= 0, got {args.latency_ticks}")
    controller = load_controller(args.controller)
    if controller.saturation is None:
        raise InputError(args.controller, "saturation", "needed (k_M and the current limit)")
    plant = load_plant(args.plant)
    data = load_yaml_mapping(args.platform)
    platform = parse_platform(data, args.platform)
    settings = parse_settings(data, args.platform)
    requirements = parse_requirements(data, args.platform)
    tolerances = parse_tolerances(data, args.platform)
    latency = nominal_latency(controller, settings, args.latency_ticks)
    m = compute_margins(
        plant,
        controller,
        band_hz=settings.band_hz,
        requirements=requirements,
        nominal_latency_ticks=latency,
        platform=None if args.no_robustness else platform,
        tolerances=None if args.no_robustness else tolerances,
    )
    print(f"{args.controller} on {args.plant} ({1.0 / controller.sample_time_s:g} Hz):")
    print("\n".join(table(m, requirements)))
    print(f"done in {time.monotonic() - t0:.1f} s")
    for f in m.failures:
        print(f"hilrt check: requirement missed: {f}", file=sys.stderr)
    return 1 if m.failures else 0
