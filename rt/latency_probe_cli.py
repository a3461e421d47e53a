"""The measuring child of :func:`hilrt.rt.latency.measure_hilrt`: the rate keeper alone,
SCHED_FIFO where permitted, its wake-up latencies (int64 ns) saved to ``--out`` as .npy.

``python -m hilrt.rt.latency_probe_cli --period-ns N --cycles N [--priority P] [--cpu C]
--out F.npy``
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

from hilrt.rt.latency import mlock_permitted


def main(argv: list[str] | None = None) -> int:
    from hilrt.rt.ratekeeper import RateKeeper
    from hilrt.rt.realtime import configure_realtime, gc_frozen

    p = argparse.ArgumentParser(prog="python -m hilrt.rt.latency_probe_cli")
    p.add_argument("--period-ns", type=int, required=True)
    p.add_argument("--cycles", type=int, required=True)
    p.add_argument("--priority", type=int)
    p.add_argument("--cpu", type=int)
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    report = configure_realtime(
        args.priority,
        None if args.cpu is None else [args.cpu],
        lock_memory=mlock_permitted(),
        cpu_dma_latency_us=0 if os.access("/dev/cpu_dma_latency", os.W_OK) else None,
    )
    for line in report.warnings:
        print(f"warning: {line}", file=sys.stderr)
    keeper = RateKeeper(args.period_ns, record=args.cycles)
    wait = keeper.wait
    with gc_frozen():
        keeper.start()
        for _ in range(args.cycles):
            wait()
    report.close()
    np.save(args.out, keeper.recorded_latencies_ns())
    return 0


if __name__ == "__main__":
    sys.exit(main())
