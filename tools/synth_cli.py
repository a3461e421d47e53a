"""`hilrt synth` (platform file -> plant + H-infinity controller files) and `hilrt calibrate`."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from hilrt.rt.paths import CONTROLLERS_DIR, PLANTS_DIR, PLATFORM_FILE


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "synth",
        help="synthesize the H-infinity controller and plant files from the platform file",
        description="Build the linear plant model from the platform file, synthesize the "
        "H-infinity controller (paper §3), reduce it by Hankel singular values, discretize it "
        "at the loop rate, check it, and write config/plants/*.yaml and the controller file.",
    )
    p.add_argument("platform", nargs="?", default=str(PLATFORM_FILE), help="platform YAML")
    p.add_argument("--rate", type=float, default=None, help="loop rate in Hz (default: file's)")
    p.add_argument("--order", type=int, default=None, help="reduced order (default: auto)")
    p.add_argument("-o", "--output", default=None, help="controller file to write")
    p.add_argument("--plants-dir", default=None, help="folder for the plant files")
    p.add_argument(
        "--weights",
        choices=("file", "paper"),
        default="file",
        help="weight set: the file's synthesis.weights (default) or synthesis.paper_weights",
    )
    p.add_argument("--no-robustness", action="store_true", help="skip the tolerance sweep (faster)")
    p.add_argument(
        "--accept-failures",
        action="store_true",
        help="write the controller even if it misses a requirement (recorded in its provenance)",
    )
    p.set_defaults(func=run)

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


def _calibrate(args: argparse.Namespace) -> int:
    from hilrt.tools.calibrate import run as run_calibrate

    return run_calibrate(args)


def _progress(msg: str) -> None:
    """Progress goes to stdout with the report: stderr carries only the one-line error."""
    print(msg, flush=True)


def run(args: argparse.Namespace) -> int:
    import sys

    from hilrt.rt.errors import InputError
    from hilrt.tools.design import EXCITATION_MPS2, PAPER_TABLES, design, write_design
    from hilrt.tools.margins import table

    if args.order is not None and args.order < 1:
        raise InputError(None, "--order", f"must be a positive integer, got {args.order}")
    t0 = time.monotonic()
    d = design(
        args.platform,
        rate_hz=args.rate,
        order=args.order,
        progress=_progress,
        weights=args.weights,
        robustness=not args.no_robustness,
    )
    out = Path(args.output) if args.output else CONTROLLERS_DIR / f"{d.controller.name}.yaml"
    plants_dir = (
        Path(args.plants_dir)
        if args.plants_dir
        else (PLANTS_DIR if args.output is None else out.parent)
    )
    red = d.reduction
    print(f"gamma: {d.gamma:.4f}  (paper: 0.9158; see docs/model.md for why ours differs)")
    print(f"vertical mode: {d.vertical_mode_hz:.2f} Hz (paper: 14.5 Hz)")
    hsv = " ".join(f"{v:.3g}" for v in red.hankel_singular_values)
    print(
        f"full order {red.full_order}: {red.residualized_fast_modes} modes above the Nyquist rate "
        f"residualized, {red.unstable_modes} unstable kept"
    )
    print(f"Hankel singular values: {hsv}")
    print(f"chosen order: {red.order}")
    print(
        f"\npeak magnification, {EXCITATION_MPS2} m/s^2 vertical base excitation, "
        f"{d.settings.band_hz[0]:g}-{d.settings.band_hz[1]:g} Hz (model | paper):"
    )
    print(f"{'':>20} {'x*':>22} {'y*':>22} {'z':>22}")
    rows = (
        ("undamped (fitted)", "undamped"),
        ("passive (fitted)", "passive"),
        ("H-inf (predicted)", "hinf_discrete"),
    )
    for label, key in rows:
        paper = PAPER_TABLES["hinf" if key.startswith("hinf") else key]
        cells = []
        for pk, pp in zip(d.figures[key].payload, paper, strict=True):
            cells.append(f"{pk.db:6.2f} dB {pk.frequency_hz:5.2f}Hz|{pp[2]:6.2f}")
        print(f"{label:>20} " + " ".join(f"{c:>22}" for c in cells))
    red_db = [
        a - b
        for a, b in zip(
            d.figures["undamped"].magnification_db(),
            d.figures["hinf_discrete"].magnification_db(),
            strict=True,
        )
    ]
    print(
        f"{'H-inf reduction':>20} "
        + " ".join(f"{v:>19.2f} dB" for v in red_db)
        + "   (paper: 17.9 15.2 12.8 dB)"
    )
    print(
        "fitted: `hilrt calibrate` fits the model to these rows, so they match by construction; "
        "predicted: the H-inf row follows from the model.\n"
        "* x/y under vertical excitation are model-internal: they come from the fitted payload "
        "CoM offset, not comparable with the paper's x/y figures."
    )
    limit = d.controller.saturation.current_limit_a
    km = d.controller.saturation.force_constant_n_per_a
    low = 1.0 - d.tolerances.force_constant_rel
    print(
        f"peak leg current over the sweep: {d.peak_current_a:.3f} A at the nominal "
        f"k_M = {km:g} N/A (an ASSUMPTION, not fitted), "
        f"{d.peak_current_a / low:.3f} A at k_M x{low:g} (limit {limit:g} A)"
    )
    print()
    print("\n".join(table(d.margins, d.requirements)))
    if d.margins.failures and not args.accept_failures:
        for f in d.margins.failures:
            print(f"hilrt synth: requirement missed: {f}", file=sys.stderr)
        print(
            f"hilrt synth: refused, nothing written (--accept-failures writes it anyway); "
            f"{time.monotonic() - t0:.1f} s",
            file=sys.stderr,
        )
        return 1
    for f in d.margins.failures:  # only reached with --accept-failures
        print(f"requirement overridden (recorded in the provenance): {f}")
    for path in write_design(d, out, plants_dir, override=args.accept_failures):
        print(f"wrote {path}")
    print(f"done in {time.monotonic() - t0:.1f} s")
    return 0
