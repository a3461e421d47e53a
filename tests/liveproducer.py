"""A stand-in for the loop process in live-view tests: ticks into the logger's ring, a
live process tapping it, and the loop's side of the command mailbox.

Run as a script (``python tests/liveproducer.py --out X --seconds S``): creates a
LogHandle (real logger process, MCAP at X) and a LiveHandle (real live process,
port printed as ``PORT <n>``), then pushes :func:`logproducer.make_records`-style
ticks paced at ``--rate-hz`` with CLOCK_MONOTONIC times. Between ticks it serves the
mailbox with :class:`~hilrt.rt.live.loopside.LoopCommands`: arm/disarm set the record's
mode (1/0), output_scale ramps a factor applied to ``current_cmd_a``, each applied
command is pushed as an EV_INFO event (iarg: op, farg: value). Ends after
``--seconds`` or when ``STOPFILE`` (``--stop-file``) appears; prints ``SUMMARY {json}``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from logproducer import make_records

from hilrt.rt.formats import logschema as ls
from hilrt.rt.live import mailbox as mb
from hilrt.rt.live import params as pr
from hilrt.rt.live.config import LiveConfig
from hilrt.rt.live.loopside import LoopCommands, LoopRefusedError, OutputScale
from hilrt.rt.live.process import LiveHandle
from hilrt.rt.log.config import LogConfig
from hilrt.rt.log.handle import LogHandle

PERIOD_NS = 200_000


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--rate-hz", type=int, default=500)
    ap.add_argument("--stop-file", default="")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--token", default="", help="the live server's credential (none: open)")
    args = ap.parse_args()
    handle = LogHandle(
        LogConfig(output=args.out, period_ns=PERIOD_NS, run_config_yaml="period_s: 0.0002\n")
    )
    live = LiveHandle(
        LiveConfig(period_ns=PERIOD_NS, port=0, rate_hz=args.rate_hz, token=args.token),
        handle._ticks.name,
        handle._events.name,
    )
    print(f"PORT {live.port}", flush=True)
    state = {"mode": 0, "fault": 0}
    scale = OutputScale(PERIOD_NS * 1e-9, rate_per_s=1.0, initial=1.0)
    loop_values = [0.0] * len(pr.LOOP_TARGETS)

    def op(code):
        def h(value, text, client):
            if code == mb.OP_ARM:
                if state["fault"]:
                    raise LoopRefusedError(mb.REASON_NOT_IN_THIS_STATE)
                state["mode"] = 1
            elif code == mb.OP_DISARM:
                state["mode"] = 0
            elif code == mb.OP_RESET_FAULT:
                state["fault"] = 0
            else:
                raise LoopRefusedError(mb.REASON_NOT_SUPPORTED)
            handle.push_event(time.monotonic_ns(), ls.EV_INFO, code, float(state["mode"]))
            return float(state["mode"])

        return h

    def setter(i):
        def h(value, text, client):
            v = scale.set(value) if i == 0 else value
            loop_values[i] = v
            handle.push_event(time.monotonic_ns(), ls.EV_INFO, 100 + i, v)
            return v

        return h

    cmds = LoopCommands(
        live.mailbox,
        {c: op(c) for c in (mb.OP_ARM, mb.OP_DISARM, mb.OP_RESET_FAULT, mb.OP_RELOAD)},
        {i: setter(i) for i in range(len(pr.LOOP_TARGETS))},
    )
    n = int(args.seconds * 1e9 / PERIOD_NS)
    block = 50
    base = make_records(block * 200, args.seed)
    base["fault_code"] = 0
    rec = handle.tick_record
    rs = rec.buf.view(ls.TICK_DTYPE)
    t0 = time.monotonic()
    k = 0
    while k < n:
        if args.stop_file and os.path.exists(args.stop_file):
            break
        for _ in range(block):
            rec.buf[:] = base[k % len(base) : k % len(base) + 1].view(np.uint8)
            rs["tick"] = k
            rs["t_ns"] = time.monotonic_ns()
            rs["mode"] = state["mode"]
            rs["supervisor_state"] = 3 if state["mode"] else 0  # ACTIVE / DISARMED
            rs["current_cmd_a"] *= scale.step()
            handle.push_tick(rec)
            cmds.service()
            k += 1
        ahead = t0 + k * PERIOD_NS * 1e-9 - time.monotonic()
        if ahead > 0:
            time.sleep(ahead)
    live_summary = live.stop()
    summary = handle.stop(timeout=60)
    summary["live"] = live_summary
    summary["pushed"] = k
    summary["commands"] = cmds.taken
    print("SUMMARY " + json.dumps(summary), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
