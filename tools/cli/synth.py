"""``hilrt synth``: argument parsing; the work is :func:`hilrt.tools.design.synth.synth`."""

from __future__ import annotations

import argparse

from hilrt.rt.paths import PLATFORM_FILE


def _synth(args: argparse.Namespace) -> int:
    from hilrt.tools.design.synth import synth

    return synth(
        args.platform,
        rate_hz=args.rate,
        order=args.order,
        output=args.output,
        plants_dir=args.plants_dir,
        weights=args.weights,
        robustness=not args.no_robustness,
        accept_failures=args.accept_failures,
        jobs=args.jobs,
        dask=args.dask,
        plant_only=args.plant_only,
    )


def add_sweep_arguments(p: argparse.ArgumentParser) -> None:
    """--jobs and --dask: where a tolerance sweep runs (the same figures either way)."""
    p.add_argument(
        "--jobs",
        type=int,
        default=None,
        help="worker processes for the tolerance sweep (default: every core; 1: serial)",
    )
    p.add_argument(
        "--dask",
        default=None,
        metavar="tcp://HOST:PORT",
        help="run the tolerance sweep on this Dask scheduler (needs the extra hilrt[dask])",
    )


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
        "--plant-only",
        action="store_true",
        help="write only the plant files (the model of the platform, seconds), no H-infinity "
        "design: into --plants-dir (default config/plants/)",
    )
    p.add_argument(
        "--accept-failures",
        action="store_true",
        help="write the controller even if it misses a requirement (recorded in its provenance)",
    )
    add_sweep_arguments(p)
    p.set_defaults(func=_synth)
