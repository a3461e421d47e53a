"""``hilrt recover IN.mcap -o OUT.mcap``: argument parsing (work:
:mod:`hilrt.tools.analysis.recover`)."""

from __future__ import annotations

import argparse


def _recover(args: argparse.Namespace) -> int:
    from hilrt.rt.shmnames import remove_stale
    from hilrt.tools.analysis.recover import recover

    print("\n".join(recover(args.input, args.output, force=args.force).lines()))
    names, freed = remove_stale()  # what the crash left in /dev/shm, owner dead
    if names:
        print(f"removed {len(names)} stale shared-memory segment(s) ({freed / 1e6:.1f} MB)")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``hilrt recover`` to the ``hilrt`` command."""
    p = subparsers.add_parser(
        "recover",
        help="write a finished copy of an unfinished (crashed, cut) MCAP log",
        description="Read IN up to its last complete chunk and write every record that "
        "survived into OUT (chunked, indexed, with a summary), with a hilrt.recovery metadata "
        "record; print what was lost. Bad input leaves no output.",
    )
    p.add_argument("input", help="the unfinished .mcap log")
    p.add_argument("-o", "--output", required=True, help="the finished copy to write")
    p.add_argument("--force", action="store_true", help="replace OUTPUT if it exists")
    p.set_defaults(func=_recover)
