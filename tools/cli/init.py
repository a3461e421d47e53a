"""`hilrt init DIR`: an editable working set of the shipped configuration files."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "init",
        help="write an editable working set (run configs, platform, plants, controllers, DBC)",
        description="Copy the shipped configuration files into DIR with a README.md saying what "
        "each is, so they can be edited outside the install. A non-empty DIR is refused "
        "unless --force (nothing is written); nothing outside DIR is touched.",
    )
    p.add_argument("dir", metavar="DIR", help="folder to create (or an empty one)")
    p.add_argument(
        "--force", action="store_true", help="write into a non-empty DIR (replaces those files)"
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hilrt.tools.ops.workspace import init_workspace

    written = init_workspace(args.dir, force=args.force)
    print(f"wrote {len(written)} files to {args.dir}")
    print(f"next: hilrt run {Path(args.dir) / 'bench.yaml'}")
    return 0
