"""The real-time loop side by side with cyclictest, in one run: wake-up latency, body time,
logging on/off, free-running throughput, each beside its target.

Rows, measured one after the other (never concurrently), at the same period (200 us)
and SCHED_FIFO priority (80 when permitted):

* cyclictest (rt-tests), via hilrt.rt.latency.measure_cyclictest (as bench_latency.py);
* `hilrt run config/bench.yaml` in real time with logging on, and with ``--no-log``
  (a real process each; arrays from ``--timing-out``);
* `hilrt run --free-run --no-log` for throughput (ticks per wall-clock second).

The first ``--warmup`` seconds of every row are dropped (start-up, GC freeze, the
overrun grace period). Timing is only claimed here, as ratios measured in one run on
this (shared, 2-core) machine.

    /work/venv/bin/python benchmarks/bench_loop.py [--seconds 10] [--repeat 1]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import yaml

from hilrt.rt.formats.runconfig import with_absolute_paths
from hilrt.rt.formats.yamlio import load_yaml_mapping
from hilrt.rt.latency import fifo_permitted, measure_cyclictest, summarize_ns
from hilrt.rt.paths import BENCH_CONFIG

KEYS = ("p50", "p99", "p99.9", "max")


CPU: int | None = None
"""--cpu: the CPU the loop (realtime.cpus) and cyclictest (-a) are pinned to."""
SPIN_US = 0.0
"""--spin-us: the loop's realtime.spin_us (sleep short of the deadline, then spin)."""


def _config(tmp: Path) -> Path:
    """config/bench.yaml, pinned to CPU when --cpu is given (paths made absolute)."""
    if CPU is None and not SPIN_US:
        return BENCH_CONFIG
    data = with_absolute_paths(load_yaml_mapping(BENCH_CONFIG), BENCH_CONFIG.parent)
    rt = dict(data.get("realtime") or {}, spin_us=SPIN_US)
    if CPU is not None:
        rt["cpus"] = [CPU]
    data["realtime"] = rt
    path = tmp / "bench.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def hilrt_run(seconds: float, *extra: str) -> dict[str, np.ndarray]:
    """`hilrt run` as a process; its --timing-out arrays and the summary text."""
    with tempfile.TemporaryDirectory(prefix="hilrt-bench-loop-") as tmp:
        npz = Path(tmp) / "t.npz"
        argv = [sys.executable, "-m", "hilrt.tools.cli", "run", str(_config(Path(tmp))), "--quiet"]
        argv += ["--duration", repr(seconds), "--timing-out", str(npz), *extra]
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
        done = subprocess.run(argv, capture_output=True, text=True, env=env, check=False)
        if done.returncode != 0:
            raise RuntimeError(f"hilrt run failed ({done.returncode}): {done.stderr.strip()}")
        d = np.load(npz)
        return {k: d[k] for k in d.files} | {"stdout": done.stdout}


def realtime_row(seconds: float, warmup_s: float, log: bool, log_dir: Path) -> dict:
    extra = ["--log", str(log_dir / "bench.mcap")] if log else ["--no-log"]
    r = hilrt_run(seconds + warmup_s, *extra)
    skip = round(warmup_s * 5000)
    r["latency_ns"] = r["latency_ns"][skip:]
    r["compute_ns"] = r["compute_ns"][skip:]
    return r


def fmt_us(v: float) -> str:
    return f"{v / 1e3:9.1f}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=10.0, help="measured seconds per row")
    p.add_argument("--warmup", type=float, default=0.6, help="seconds dropped at each start")
    p.add_argument("--priority", type=int, default=80)
    p.add_argument("--repeat", type=int, default=1, help="alternate the rows this many times")
    p.add_argument("--cpu", type=int, default=None, help="pin the loop and cyclictest here")
    p.add_argument("--spin-us", type=float, default=0.0, help="the loop's realtime.spin_us")
    args = p.parse_args(argv)
    global CPU, SPIN_US
    CPU, SPIN_US = args.cpu, args.spin_us
    period_ns = 200_000
    prio = args.priority if fifo_permitted(args.priority) else None
    print(
        f"period {period_ns / 1e3:g} us, {args.seconds:g} s per row (+{args.warmup:g} s warm-up "
        f"dropped), {'SCHED_FIFO ' + str(prio) if prio else 'SCHED_OTHER (FIFO not permitted)'}, "
        f"{os.cpu_count()} CPUs, kernel {os.uname().release}, load {os.getloadavg()[0]:.2f}"
        + ("" if CPU is None else f", loop and cyclictest on CPU {CPU}")
        + (f", loop spins the last {SPIN_US:g} us" if SPIN_US else "")
    )
    cyc, on, off, free = [], [], [], []
    with tempfile.TemporaryDirectory(prefix="hilrt-bench-logs-") as tmp:
        for _ in range(args.repeat):  # alternate so drifting load hits every row alike
            c = measure_cyclictest(
                period_ns, args.seconds, priority=prio, cpu=CPU, warmup_s=args.warmup
            )
            if c is not None:
                cyc.append(c)
            on.append(realtime_row(args.seconds, args.warmup, True, Path(tmp)))
            off.append(realtime_row(args.seconds, args.warmup, False, Path(tmp)))
            free.append(hilrt_run(args.seconds, "--free-run", "--no-log"))
    lat = {
        "cyclictest": np.concatenate(cyc) if cyc else None,
        "hilrt run, logging on": np.concatenate([r["latency_ns"] for r in on]),
        "hilrt run, --no-log": np.concatenate([r["latency_ns"] for r in off]),
    }
    print()
    print("wake-up latency (us)")
    head = f"{'row':<24} {'n':>7} " + " ".join(f"{k:>9}" for k in KEYS) + "  overruns"
    print(head)
    print("-" * len(head))
    stats = {}
    overruns = {
        "hilrt run, logging on": sum(int(r["overruns"]) for r in on),
        "hilrt run, --no-log": sum(int(r["overruns"]) for r in off),
    }
    for label, a in lat.items():
        if a is None:
            print(f"{label:<24} not available (apt-get install rt-tests)")
            continue
        s = stats[label] = summarize_ns(a)
        o = overruns.get(label, int(np.count_nonzero(a > period_ns)))
        print(f"{label:<24} {int(s['n']):>7} " + " ".join(fmt_us(s[k]) for k in KEYS) + f"  {o:>8}")
    comp_on = np.concatenate([r["compute_ns"] for r in on])
    comp_off = np.concatenate([r["compute_ns"] for r in off])
    free_tps = [int(r["ticks"]) / float(r["wall_s"]) for r in free]
    print()
    print("loop body (read -> controller -> write -> log hand-off), us")
    for label, a in (("logging on", comp_on), ("--no-log", comp_off)):
        print(
            f"  {label:<12} median {np.median(a) / 1e3:6.2f}  p99 {np.percentile(a, 99) / 1e3:6.2f}"
            f"  max {a.max() / 1e3:8.1f}"
        )
    print(f"free-running (--no-log): {np.mean(free_tps):,.0f} ticks/s")
    print()
    print("targets")
    rows = []
    lon, loff = stats["hilrt run, logging on"], stats["hilrt run, --no-log"]
    c = stats.get("cyclictest")
    if c is not None:
        for label, s in (("logging on", lon), ("--no-log", loff)):
            d50 = (s["p50"] - c["p50"]) / 1e3
            rows.append(
                (f"wake p50 {label} - cyclictest p50", f"{d50:.1f} us", "<= 10 us", d50 <= 10)
            )
            r99 = s["p99"] / c["p99"]
            rows.append((f"wake p99 {label} / cyclictest p99", f"{r99:.2f}", "<= 1.5", r99 <= 1.5))
    ratio = lon["p99"] / loff["p99"]
    rows.append(("wake p99 logging on / off", f"{ratio:.2f}", "<= 1.1", ratio <= 1.1))
    med = np.median(comp_on) / 1e3
    rows.append(("loop body median (logging on)", f"{med:.2f} us", "<= 10 us", med <= 10))
    tps = float(np.mean(free_tps))
    rows.append(("free-running ticks/s", f"{tps:,.0f}", ">= 100,000", tps >= 100_000))
    w = max(len(r[0]) for r in rows)
    for name, got, target, ok in rows:
        print(f"  {name:<{w}}  {got:>12}  target {target:<11} {'met' if ok else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
