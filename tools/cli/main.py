"""hilrt runs an H-infinity vibration-isolation controller on a VCM Stewart platform in a
fixed-rate real-time loop, with the tools to design it, simulate it and analyse the logs."""

# How it works: one sub-command per module in COMMANDS. Each defines
# ``register(subparsers)``, which adds its parser and sets ``func`` (called with the parsed
# args, returning the exit status). Command modules import nothing heavy (no numpy) at
# import time, so ``hilrt --help`` is fast and ``hilrt run`` can pin the math libraries'
# threads before numpy loads. Bad input anywhere surfaces as InputError: one line on
# stderr, exit status 2.

from __future__ import annotations

import argparse
import difflib
import importlib
import importlib.util
import sys

from hilrt.rt.errors import EXIT_BAD_INPUT, InputError

COMMANDS = (
    "hilrt.tools.cli.synth",  # hilrt synth
    "hilrt.tools.cli.check",  # hilrt check
    "hilrt.tools.cli.calibrate",  # hilrt calibrate
    "hilrt.rt.run.cli",  # hilrt run
    "hilrt.tools.cli.analyze",  # hilrt analyze / compare / export
    "hilrt.tools.cli.experiment",  # hilrt experiment
    "hilrt.tools.cli.recover",  # hilrt recover
    "hilrt.rt.ops.doctor_cli",  # hilrt doctor / install-service
    "hilrt.tools.cli.ctl",  # hilrt ctl
    "hilrt.tools.cli.init",  # hilrt init
    "hilrt.tools.cli.identify",  # hilrt identify
    "hilrt.tools.cli.bringup",  # hilrt bringup
)


class HelpFormatter(argparse.HelpFormatter):
    """Every option's help ends with its default, unless it already states one (or it has
    none to state: None, False)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        shown = "default" in text or action.default in (None, False, argparse.SUPPRESS)
        if shown or not (action.option_strings or action.nargs in ("?", "*")):
            return text
        return f"{text} (default: %(default)s)"


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kw):
        kw.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kw)

    def error(self, message: str) -> None:  # usage errors: one line, exit 2
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message}\n")

    def _check_value(self, action: argparse.Action, value) -> None:
        if action.choices is not None and value not in action.choices:
            guess = _did_you_mean(str(value), [str(c) for c in action.choices])
            if guess:
                raise argparse.ArgumentError(action, f"invalid choice: {value!r}{guess}")
        super()._check_value(action, value)

    def parse_args(self, args=None, namespace=None):
        ns, extra = self.parse_known_args(args, namespace)
        if extra:
            options = [o for p in _chosen(self, list(args or [])) for o in p._option_string_actions]
            first = next((e for e in extra if e.startswith("-")), "")
            guess = _did_you_mean(first.split("=", 1)[0], options) if first else ""
            self.error(f"unrecognized arguments: {' '.join(extra)}{guess}")
        return ns


def _did_you_mean(word: str, candidates: list[str]) -> str:
    """'; did you mean X?' for the closest candidate, or ''."""
    close = difflib.get_close_matches(word, candidates, n=1)
    return f"; did you mean {close[0]!r}?" if close else ""


def _chosen(parser: argparse.ArgumentParser, argv: list[str]) -> list[argparse.ArgumentParser]:
    """The parser and the sub-command parsers ``argv`` names, outermost first."""
    chain = [parser]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for i, word in enumerate(argv):
                if word in action.choices:
                    return chain + _chosen(action.choices[word], argv[i + 1 :])
    return chain


class _Version(argparse.Action):
    """``--version``: the installed version, looked up only when asked."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, **kw):
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kw)

    def __call__(self, parser, namespace, values, option_string=None):
        from hilrt.rt.paths import hilrt_version

        sys.stdout.write(f"hilrt {hilrt_version()}\n")
        parser.exit(0)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="hilrt", description=__doc__.replace("\n", " ").strip())
    parser.add_argument("--version", action=_Version, help="print the version and exit")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for module in COMMANDS:
        if importlib.util.find_spec(module) is None:  # command not built yet in this checkout
            continue
        importlib.import_module(module).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    service = argv[:1] == ["run"]
    if service:  # first: a signal during start-up must not kill the service
        from hilrt.rt.run import startup_signals

        startup_signals.hold()
    try:
        parser = build_parser()
        if not argv:  # bare hilrt: the help
            parser.print_help()
            return 0
        args = parser.parse_args(argv)
        try:
            return int(args.func(args) or 0)
        except InputError as exc:
            print(f"hilrt {args.command}: error: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
        except KeyboardInterrupt:
            print(f"hilrt {args.command}: interrupted", file=sys.stderr)
            return 130
    finally:
        if service:
            startup_signals.release()


if __name__ == "__main__":
    sys.exit(main())
