"""``hilrt ctl``: drive a running loop from a shell, over its live server (Foxglove protocol).

Sub-commands: list, status, arm, disarm, reset, get [NAME...], set NAME VALUE, capture [...],
mark TEXT, watch FIELD. Without --url it addresses the one registered run (and presents
its token); with several it refuses to guess (exit 2). A refusal prints its reason and
exits 1; no server to connect to, exit 4 (docs/commands.md).
"""

from __future__ import annotations

import argparse

from hilrt.tools.ops.ctl import DEFAULT_URL


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "ctl", help="control a running loop over its live server", description=__doc__
    )
    p.add_argument(
        "--url",
        default=None,
        help=f"live server URL (default: the one running run, else {DEFAULT_URL})",
    )
    p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for answers")
    cmds = p.add_subparsers(dest="ctl_command", required=True)
    cmds.add_parser("list", help="the running runs: pid, URL, config, log")
    cmds.add_parser("status", help="state, controller, driver, pid, log, clients, faults")
    cmds.add_parser("arm", help="arm: the supervisor soft-starts the controller")
    cmds.add_parser("disarm", help="disarm: controlled stop to 0 A")
    cmds.add_parser("reset", help="reset a latched fault")
    g = cmds.add_parser("get", help="print parameters (all without names)")
    g.add_argument("names", nargs="*")
    s = cmds.add_parser("set", help="set a parameter; prints the value applied")
    s.add_argument("name")
    s.add_argument("value", help='JSON (0.5, true, "sine") or a bare string')
    c = cmds.add_parser("capture", help="arm a scope capture and wait for its frame")
    c.add_argument("--field", help="scalar tick field, e.g. current_cmd_a[0]")
    c.add_argument("--level", type=float)
    c.add_argument("--edge", choices=("rising", "falling", "either"))
    c.add_argument("--event", choices=("fault", "overrun", "state", "manual"))
    c.add_argument("--pre", type=float, dest="pre_fraction", help="pre-trigger fraction 0..1")
    c.add_argument("--length", type=float, dest="length_s", help="capture length, s")
    c.add_argument("--mode", choices=("single", "normal", "auto"))
    c.add_argument("--now", action="store_true", help="trigger at once (manual)")
    c.add_argument("--out", help="write the frame (JSON) here")
    c.add_argument("--wait", type=float, default=30.0, help="seconds to wait for the frame")
    m = cmds.add_parser("mark", help="a bookmark in the log")
    m.add_argument("text")
    w = cmds.add_parser("watch", help="print decimated values of FIELD (e.g. current_cmd_a[0])")
    w.add_argument("field")
    w.add_argument("--count", type=int, default=0, help="stop after N lines (0: never)")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from hilrt.tools.ops import ctl

    return ctl.run_command(args.url, args.ctl_command, vars(args), timeout_s=args.timeout)
