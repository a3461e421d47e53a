"""The ``hilrt`` command: one sub-command per module, registered in COMMANDS.

Each command module defines ``register(subparsers)`` which adds its parser and
sets ``func`` (called with the parsed args, returning the exit status). Command
modules import their heavy dependencies inside ``func`` so ``hilrt --help`` is fast.

Bad input anywhere surfaces as :class:`~hilrt.rt.errors.InputError`: printed as
one line on stderr, exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys

from hilrt.rt.errors import EXIT_BAD_INPUT, InputError

COMMANDS = (
    "hilrt.tools.synth_cli",  # hilrt synth
    "hilrt.rt.run_cli",  # hilrt run
    "hilrt.tools.analyze_cli",  # hilrt analyze / experiment / compare / export
    "hilrt.tools.recover_cli",  # hilrt recover
    "hilrt.rt.doctor_cli",  # hilrt doctor / install-service
    "hilrt.tools.ctl_cli",  # hilrt ctl
)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # usage errors: one line, exit 2
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="hilrt", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for module in COMMANDS:
        if importlib.util.find_spec(module) is None:  # command not built yet in this checkout
            continue
        importlib.import_module(module).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except InputError as exc:
        print(f"hilrt {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"hilrt {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
