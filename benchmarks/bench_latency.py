"""Wake-up latency side by side in one run: cyclictest vs the RateKeeper.

Same period (default 200 us), SCHED_FIFO priority (when permitted), CPU, PM-QoS
and warm-up for every row; measured one after the other, never concurrently.
Prints p50/p99/p99.9/max per row and each row's ratio to the first (reference)
row. Timing numbers are only claimed here, as ratios measured in one run.

    .venv/bin/python benchmarks/bench_latency.py [--period-us 200] [--seconds 5]

Adding a row (e.g. the full ``hilrt run`` loop with logging on/off): write a
function ``(period_ns, seconds, priority, cpu) -> np.ndarray | None`` returning
per-cycle wake-up latencies in ns (None = not available here) and append
``("label", function)`` to ROWS.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable

import numpy as np

from hilrt.rt.ops.latency import (
    fifo_permitted,
    measure_cyclictest,
    measure_ratekeeper,
    summarize_ns,
)

Measurement = Callable[[int, float, "int | None", "int | None"], "np.ndarray | None"]


def cyclictest_row(period_ns: int, seconds: float, priority: int | None, cpu: int | None):
    return measure_cyclictest(period_ns, seconds, priority=priority, cpu=cpu)


def ratekeeper_row(period_ns: int, seconds: float, priority: int | None, cpu: int | None):
    return measure_ratekeeper(period_ns, seconds, priority=priority, cpu=cpu)


ROWS: list[tuple[str, Measurement]] = [
    ("cyclictest", cyclictest_row),
    ("RateKeeper (python, clock_nanosleep)", ratekeeper_row),
]


def print_table(results: list[tuple[str, np.ndarray | None]], period_ns: int) -> None:
    """One line per row: percentiles in us, and ratios to the first row with data."""
    keys = ("p50", "p99", "p99.9", "max")
    ref = next((summarize_ns(a) for _, a in results if a is not None and len(a)), None)
    width = max(len(label) for label, _ in results)
    head = f"{'row':<{width}}  {'n':>7}  " + "  ".join(f"{k + ' us':>10}" for k in keys)
    head += "  " + "  ".join(f"{k + ' ratio':>12}" for k in keys) + "  missed"
    print(head)
    print("-" * len(head))
    for label, a in results:
        if a is None:
            print(f"{label:<{width}}  not available")
            continue
        s = summarize_ns(a)
        line = f"{label:<{width}}  {int(s['n']):>7}  "
        line += "  ".join(f"{s[k] / 1e3:>10.1f}" for k in keys)
        ratios = [s[k] / ref[k] if ref and ref[k] > 0 else float("nan") for k in keys]
        line += "  " + "  ".join(f"{r:>12.2f}" for r in ratios)
        line += f"  {int(np.count_nonzero(a > period_ns)):>6}"
        print(line)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--period-us", type=float, default=200.0)
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--priority", type=int, default=80)
    p.add_argument("--cpu", type=int, default=(os.cpu_count() or 1) - 1)
    p.add_argument("--repeat", type=int, default=1, help="alternate the rows this many times")
    args = p.parse_args(argv)
    period_ns = round(args.period_us * 1000)
    prio = args.priority if fifo_permitted(args.priority) else None
    print(
        f"period {period_ns / 1e3:g} us, {args.seconds:g} s per row, "
        f"{'SCHED_FIFO ' + str(prio) if prio else 'SCHED_OTHER (FIFO not permitted)'}, "
        f"CPU {args.cpu}, kernel {os.uname().release} {os.uname().version}"
    )
    collected: dict[str, list[np.ndarray]] = {label: [] for label, _ in ROWS}
    missing: set[str] = set()
    for _ in range(args.repeat):  # alternate rows so drifting load hits all alike
        for label, fn in ROWS:
            a = fn(period_ns, args.seconds, prio, args.cpu)
            if a is None:
                missing.add(label)
            else:
                collected[label].append(a)
    results = [
        (label, None if label in missing else np.concatenate(collected[label])) for label, _ in ROWS
    ]
    print_table(results, period_ns)
    return 0


if __name__ == "__main__":
    sys.exit(main())
