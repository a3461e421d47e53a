"""``hilrt calibrate``: argument parsing; the work is :func:`hilrt.tools.design.calibrate.run`."""

from __future__ import annotations

import argparse

from hilrt.rt.paths import PLATFORM_FILE


def _calibrate(args: argparse.Namespace) -> int:
    from hilrt.tools.design.calibrate import run

    return run(args.platform, write=args.write, max_nfev=args.max_nfev, report_only=args.report)


def register(sub: argparse._SubParsersAction) -> None:
    c = sub.add_parser(
        "calibrate",
        help="fit the platform file's assumed values to the paper's Tables 2-4",
        description="Fit payload.com_offset_m, geometry.base_joint_radius_m, "
        "geometry.top_joint_half_angle_deg and legs.damping_n_s_per_m {undamped, passive} "
        "(scipy least_squares, from the file's current values) so that the model's open-loop "
        "resonance frequencies and peak magnifications under vertical base excitation match "
        "Tables 2-4 of the paper; print the fitted values and the match table. With --write, "
        "replace those values in the file's text (comments kept, atomic write).",
    )
    c.add_argument("platform", nargs="?", default=str(PLATFORM_FILE), help="platform YAML")
    c.add_argument("--write", action="store_true", help="update the values in the file")
    c.add_argument("--max-nfev", type=int, default=None, help="limit on least_squares' evaluations")
    c.add_argument(
        "--report", action="store_true", help="only print the match table of the file's values"
    )
    c.set_defaults(func=_calibrate)
