"""The live view's cost to the loop, measured in one run: wake-up latency p99 and missed
deadlines with no live client, then two clients subscribed to every channel, then none
again (A-B-A, so a drift of the machine's load shows), and the live server's CPU share.

One real-time `hilrt run config/bench.yaml` (5 kHz, sim driver, live view on a free
port, decimated channel at ``--live-rate`` Hz); phases of ``--seconds`` each after
``--warmup``. Per-tick wake-up latencies and the overrun counter come from the run's
MCAP log (the loop's own tick records), split by CLOCK_MONOTONIC phase boundaries taken
here; the live process's CPU time from /proc/PID/stat. Ratios on this (shared, 2-core)
machine are the claim, not absolute numbers.

    .venv/bin/python benchmarks/bench_live.py [--seconds 10] [--warmup 2] [--live-rate 500]
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from hilrt.rt.formats.logread import read_log
from hilrt.rt.formats.logschema import EVENTS_TOPIC
from hilrt.rt.formats.runconfig import with_absolute_paths
from hilrt.rt.formats.yamlio import load_yaml_mapping
from hilrt.rt.live.server import SCHEMAS, TICK_TOPIC
from hilrt.rt.paths import BENCH_CONFIG
from hilrt.tools.ctl import LiveClient

TOPICS = (*SCHEMAS, EVENTS_TOPIC)
"""Every channel the live server advertises."""
LINE = re.compile(r"live view: ws://127\.0\.0\.1:(\d+) \(process (\d+);")
CLK_TCK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    """User + system CPU time of ``pid``, s (/proc/PID/stat fields 14, 15)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def start(tmp: Path, live_rate: int) -> tuple[subprocess.Popen, Path, int, int]:
    data = with_absolute_paths(load_yaml_mapping(BENCH_CONFIG), BENCH_CONFIG.parent)
    data["loop"] = dict(data["loop"], duration_s=None)
    data["live"] = {"rate_hz": live_rate}
    cfg = tmp / "run.yaml"
    cfg.write_text(yaml.safe_dump(data, sort_keys=False))
    log, err = tmp / "run.mcap", tmp / "stderr.txt"
    argv = [sys.executable, "-m", "hilrt.tools.cli", "run", str(cfg), "--log", str(log)]
    proc = subprocess.Popen(
        [*argv, "--quiet", "--live", "127.0.0.1:0"],
        stdout=subprocess.PIPE,
        stderr=err.open("w"),
        text=True,
        env=dict(os.environ, OPENBLAS_NUM_THREADS="1"),
    )
    deadline = time.monotonic() + 60
    while not (m := LINE.search(err.read_text())):
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            sys.exit(f"hilrt run did not start the live view:\n{err.read_text()}")
        time.sleep(0.05)
    return proc, log, int(m.group(1)), int(m.group(2))


def phase_stats(ticks: np.ndarray, t0: int, t1: int) -> dict[str, float]:
    """p99 wake-up latency (us), missed deadlines and ticks of the ticks in [t0, t1) ns."""
    sel = ticks[(ticks["t_ns"] >= t0) & (ticks["t_ns"] < t1)]
    over = sel["overruns"].astype(np.int64)
    return {
        "ticks": len(sel),
        "p99_us": float(np.percentile(sel["wake_latency_ns"], 99)) / 1e3,
        "missed": int(over[-1] - over[0]) if len(sel) else 0,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="length of each phase, s")
    ap.add_argument("--warmup", type=float, default=2.0, help="dropped start-up time, s")
    ap.add_argument("--live-rate", type=int, default=500, help="decimated channel rate, Hz")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        proc, log, port, live_pid = start(Path(d), args.live_rate)
        bounds, cpu = [], []
        try:
            time.sleep(args.warmup)
            for clients in (0, 2, 0):
                conns = []
                if clients:
                    conns = [LiveClient(f"ws://127.0.0.1:{port}") for _ in range(clients)]
                    for c in conns:
                        for topic in TOPICS:
                            c.subscribe(topic)
                    time.sleep(0.5)  # subscriptions settle before the phase starts
                n0 = [c.received.get(TICK_TOPIC, 0) for c in conns]
                c0, t0 = cpu_s(live_pid), time.monotonic_ns()
                time.sleep(args.seconds)
                c1, t1 = cpu_s(live_pid), time.monotonic_ns()
                received = [
                    round((c.received.get(TICK_TOPIC, 0) - n) / args.seconds)
                    for c, n in zip(conns, n0, strict=True)
                ]
                for c in conns:
                    c.close()
                bounds.append((clients, t0, t1, received))
                cpu.append((c1 - c0) / ((t1 - t0) / 1e9))
        finally:
            proc.send_signal(signal.SIGINT)
            out = proc.communicate(timeout=120)[0]
        ticks = read_log(log).ticks
    rows = []
    for (clients, t0, t1, received), share in zip(bounds, cpu, strict=True):
        s = phase_stats(ticks, t0, t1)
        rows.append((clients, s, share, received))
        print(
            f"{clients} clients: {s['ticks']} ticks, wake-up p99 {s['p99_us']:.1f} us, "
            f"missed deadlines {s['missed']}, live server CPU {100 * share:.1f} % of one core"
            + (f", {TICK_TOPIC} received {received} msg/s per client" if clients else "")
        )
    before, two, after = rows
    for name, ref in (("before", before), ("after", after)):
        print(
            f"ratio two clients / none {name}: wake-up p99 "
            f"{two[1]['p99_us'] / ref[1]['p99_us']:.2f}, missed deadlines "
            f"{two[1]['missed']} vs {ref[1]['missed']}"
        )
    print(f"live server CPU at {args.live_rate} Hz decimation: {100 * two[2]:.1f} % of one core "
          f"with two clients, {100 * max(before[2], after[2]):.1f} % with none")  # fmt: skip
    print(out.strip().splitlines()[-1] if out.strip() else "")
    return 0


if __name__ == "__main__":
    sys.exit(main())
