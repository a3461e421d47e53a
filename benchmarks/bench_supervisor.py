"""Per-tick cost of the safety supervisor (hilrt.rt.core.supervisor.Supervisor.step) and of the
amplifier stage limits, beside an empty method call, in one run on this machine.

Rows (median over ``--repeat`` blocks of ``--ticks`` calls each, ns per call):

* ``empty method``: a bound method that returns a float (the call overhead alone);
* ``step ACTIVE``: the fast path (nothing happening), the state the loop spends its time in;
* ``step ARMING``: the slow path (the soft-start ramp computed every tick);
* ``SlewLimit.apply`` / ``ThermalLimit.apply`` on currents below their limits.

    .venv/bin/python benchmarks/bench_supervisor.py [--ticks 200000] [--repeat 7]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from hilrt.rt.core import supervisor as sv
from hilrt.rt.core.amplifier_limits import SlewLimit, ThermalLimit

PERIOD_NS = 200_000


class _Empty:
    scale = 1.0

    def step(self, k, closed, fault, sat):
        return self.scale


def _per_call_ns(fn, n: int, repeat: int) -> float:
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter_ns()
        for k in range(n):
            fn(k, True, 0, 0)
        samples.append((time.perf_counter_ns() - t0) / n)
    return statistics.median(samples)


def _per_apply_ns(lim, n: int, repeat: int) -> float:
    cur = np.full(6, 0.01)
    apply = lim.apply
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter_ns()
        for _k in range(n):
            apply(cur)
        samples.append((time.perf_counter_ns() - t0) / n)
    return statistics.median(samples)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=200_000)
    ap.add_argument("--repeat", type=int, default=7)
    a = ap.parse_args()
    rows = {"empty method": _per_call_ns(_Empty().step, a.ticks, a.repeat)}
    active = sv.Supervisor(PERIOD_NS, ramp_s=0.0)
    active.event(0, sv.ARM)
    active.step(0, True, 0, 0)
    assert active.state == sv.ACTIVE
    rows["step ACTIVE (fast path)"] = _per_call_ns(active.step, a.ticks, a.repeat)
    arming = sv.Supervisor(PERIOD_NS, ramp_s=1e6)  # stays ARMING for the whole benchmark
    arming.event(0, sv.ARM)
    rows["step ARMING (ramp)"] = _per_call_ns(arming.step, a.ticks, a.repeat)
    assert arming.state == sv.ARMING
    n = a.ticks // 4
    rows["SlewLimit.apply"] = _per_apply_ns(SlewLimit(1.0, PERIOD_NS), n, a.repeat)
    rows["ThermalLimit.apply"] = _per_apply_ns(ThermalLimit(0.3, 10.0, PERIOD_NS), n, a.repeat)
    width = max(map(len, rows))
    for name, ns in rows.items():
        print(f"{name:<{width}}  {ns:8.1f} ns/call")
    extra = rows["step ACTIVE (fast path)"] - rows["empty method"]
    print(f"{'ACTIVE step beyond a bare call':<{width}}  {extra:8.1f} ns")


if __name__ == "__main__":
    main()
