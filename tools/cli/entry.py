"""The ``hilrt`` command's entry point (pyproject ``[project.scripts]``).

For ``hilrt run`` it holds the start-up signals (:mod:`hilrt.rt.run.startup_signals`:
SIGTERM/SIGINT a remembered stop, SIGHUP/SIGUSR1/SIGUSR2 blocked) before anything else is
imported, argparse and the sub-commands included, then hands over to
:func:`hilrt.tools.cli.main.main`. What comes before its first line (the interpreter's own
start-up, tens of milliseconds) keeps the signals' default actions: nothing is started yet.
"""

from __future__ import annotations

import sys


def main() -> int:
    """``hilrt``'s console script: exit status of the sub-command."""
    if sys.argv[1:2] == ["run"]:
        from hilrt.rt.run import startup_signals

        startup_signals.hold()  # released by hilrt.tools.cli.main.main when the run ends
    from hilrt.tools.cli.main import main as cli_main

    return cli_main()
