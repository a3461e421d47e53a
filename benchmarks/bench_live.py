"""The live view's cost to the loop, measured in one run: wake-up latency p99 and missed
deadlines with no live client vs two clients subscribed to every channel, in many short
interleaved phases (none, two, none, two, ...), and the live server's CPU share.

One real-time ``hilrt run config/bench.yaml`` (5 kHz, sim driver, live view on a free
port, decimated channel at ``--live-rate`` Hz): the loop pinned to ``--cpu`` at SCHED_FIFO
``--priority``; the logger, the live server (every thread), this script and its two
client processes (hilrt's protocol client, tools/ops/ctl.py) on the other CPUs. Per-tick
wake-up latencies and the overrun counter come from the run's MCAP log (the loop's own
tick records), split by CLOCK_MONOTONIC phase boundaries taken here; CPU times from
/proc/PID/stat (all threads). Each two-client phase is compared with the mean of the
no-client phases on either side of it (a drift of the machine's load cancels); the
spread of those ratios and the ratio between neighbouring no-client phases (the noise
floor: the same condition twice) say how far the median can be trusted.

    .venv/bin/python benchmarks/bench_live.py [--phases 16] [--seconds 3] [--live-rate 500]
"""

from __future__ import annotations

import argparse
import json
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

TOPICS = (*SCHEMAS, EVENTS_TOPIC)
"""Every channel the live server advertises."""
LINE = re.compile(r"live view: ws://127\.0\.0\.1:(\d+) \(process (\d+);")
CLK_TCK = os.sysconf("SC_CLK_TCK")
PERIOD_NS = 200_000
"""config/bench.yaml's loop period (5 kHz; checked against the run's config)."""


def cpu_s(pid: int) -> float:
    """User + system CPU time of process ``pid`` (all its threads), s (/proc/PID/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def pin_process(pid: int, cpus: set[int]) -> int:
    """Pin every thread of ``pid`` to ``cpus``; the number of threads pinned."""
    n = 0
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            os.sched_setaffinity(int(tid), cpus)
            n += 1
        except (OSError, ValueError):
            pass  # a thread that just ended
    return n


def children(pid: int) -> list[int]:
    out = []
    for tid in os.listdir(f"/proc/{pid}/task"):
        text = Path(f"/proc/{pid}/task/{tid}/children").read_text()
        out += [int(x) for x in text.split()]
    return out


def load() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


# ------------------------------------------------------------------ client process
def client_main(url: str) -> int:
    """A client process: commands on stdin (open, count, close), answers on stdout."""
    from hilrt.tools.ops.ctl import LiveClient

    c = None
    for line in sys.stdin:
        cmd = line.strip()
        if cmd == "open":
            c = LiveClient(url, keep=False)
            for topic in TOPICS:
                c.subscribe(topic)
            print("ok", flush=True)
        elif cmd == "count":
            print(json.dumps(dict(c.received) if c else {}), flush=True)
        elif cmd == "close":
            if c is not None:
                c.close()
            c = None
            print("ok", flush=True)
    return 0


class ClientProc:
    """One client process pinned to ``cpus``."""

    def __init__(self, url: str, cpus: set[int]) -> None:
        self.p = subprocess.Popen(
            [sys.executable, __file__, "--client", url],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        pin_process(self.p.pid, cpus)

    def ask(self, cmd: str) -> str:
        self.p.stdin.write(cmd + "\n")
        self.p.stdin.flush()
        return self.p.stdout.readline().strip()

    def count(self) -> dict[str, int]:
        return json.loads(self.ask("count"))

    def end(self) -> None:
        self.p.stdin.close()
        self.p.wait(10)


# ------------------------------------------------------------------ the run
def start(tmp: Path, live_rate: int, cpu: int, priority: int) -> tuple[subprocess.Popen, Path]:
    data = with_absolute_paths(load_yaml_mapping(BENCH_CONFIG), BENCH_CONFIG.parent)
    data["loop"] = dict(data["loop"], duration_s=None)
    if round(1e9 / data["loop"]["rate_hz"]) != PERIOD_NS:
        sys.exit(f"{BENCH_CONFIG}: loop.rate_hz is not {1e9 / PERIOD_NS:g}")
    data["realtime"] = dict(data["realtime"], priority=priority, cpus=[cpu])
    data["live"] = {"rate_hz": live_rate}
    cfg = tmp / "run.yaml"
    cfg.write_text(yaml.safe_dump(data, sort_keys=False))
    log = tmp / "run.mcap"
    argv = [sys.executable, "-m", "hilrt.tools.cli.main", "run", str(cfg), "--log", str(log)]
    proc = subprocess.Popen(
        [*argv, "--quiet", "--live", "127.0.0.1:0"],
        stdout=subprocess.PIPE,
        stderr=(tmp / "stderr.txt").open("w"),
        text=True,
        env=dict(os.environ, OPENBLAS_NUM_THREADS="1"),
    )
    return proc, log


def wait_live(proc: subprocess.Popen, err: Path) -> tuple[int, int]:
    deadline = time.monotonic() + 60
    while not (m := LINE.search(err.read_text())):
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            sys.exit(f"hilrt run did not start the live view:\n{err.read_text()}")
        time.sleep(0.05)
    return int(m.group(1)), int(m.group(2))


def wake_times_ns(ticks: np.ndarray, period_ns: int) -> np.ndarray:
    """CLOCK_MONOTONIC wake-up time of each logged tick, ns.

    The sim driver stamps tick k at t0 + k periods, but a missed deadline makes the loop
    skip cycles (rt/core/ratekeeper.py: tick k wakes at deadline t0 + (k + 1 + missed so far)
    periods, + its wake-up latency); without that the phases would slide against the
    log by the run's missed periods (seconds on a loaded machine). The start-up grace
    cycles' misses are not in the record's counter: a constant offset of a few periods."""
    over = ticks["overruns"].astype(np.int64)
    return ticks["t_ns"] + (over + 1) * period_ns + ticks["wake_latency_ns"]


def phase_stats(ticks: np.ndarray, wake: np.ndarray, t0: int, t1: int) -> dict[str, float]:
    """Wake-up latency p50/p99/max (us), missed deadlines and ticks woken in [t0, t1) ns."""
    sel = ticks[(wake >= t0) & (wake < t1)]
    lat = sel["wake_latency_ns"] / 1e3
    over = sel["overruns"].astype(np.int64)
    return {
        "ticks": len(sel),
        "p50_us": float(np.percentile(lat, 50)),
        "p99_us": float(np.percentile(lat, 99)),
        "max_us": float(lat.max()),
        "missed": int(over[-1] - over[0]),
        "lat": lat,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--phases", type=int, default=16, help="phases, none/two alternating (>= 6)")
    ap.add_argument("--seconds", type=float, default=3.0, help="length of each phase, s")
    ap.add_argument("--warmup", type=float, default=3.0, help="dropped start-up time, s")
    ap.add_argument("--live-rate", type=int, default=500, help="decimated channel rate, Hz")
    ap.add_argument("--cpu", type=int, default=1, help="the loop's CPU")
    ap.add_argument("--priority", type=int, default=80, help="the loop's SCHED_FIFO priority")
    ap.add_argument("--client", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.client:
        return client_main(args.client)
    if args.phases < 3:
        sys.exit("--phases must be at least 3")
    others = set(os.sched_getaffinity(0)) - {args.cpu}
    if not others:
        sys.exit(f"no CPU besides {args.cpu} for the live server and clients")
    os.sched_setaffinity(0, others)  # this script; its children inherit it
    print(
        f"load average (1, 5, 15 min) at start: {load()}; loop on CPU {args.cpu} "
        f"(SCHED_FIFO {args.priority}), everything else on CPUs {sorted(others)}"
    )
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        proc, log = start(tmp, args.live_rate, args.cpu, args.priority)
        port, live_pid = wait_live(proc, tmp / "stderr.txt")
        url = f"ws://127.0.0.1:{port}"
        rows, pinned = [], {}
        clients = [ClientProc(url, others) for _ in range(2)]
        try:
            time.sleep(args.warmup)  # the loop pins itself; then its children go elsewhere
            for child in children(proc.pid):
                pinned[child] = pin_process(child, others)
            for k in range(args.phases):
                two = k % 2 == 1
                if two:
                    for c in clients:
                        c.ask("open")
                    time.sleep(0.5)  # subscriptions settle before the phase starts
                n0 = [c.count() for c in clients] if two else []
                k0 = sum(cpu_s(c.p.pid) for c in clients)
                c0, t0 = cpu_s(live_pid), time.monotonic_ns()
                time.sleep(args.seconds)
                c1, t1 = cpu_s(live_pid), time.monotonic_ns()
                k1 = sum(cpu_s(c.p.pid) for c in clients)
                n1 = [c.count() for c in clients] if two else []
                if two:
                    for c in clients:
                        c.ask("close")
                    time.sleep(0.3)
                wall = (t1 - t0) / 1e9
                rates = [
                    {t: (b.get(t, 0) - a.get(t, 0)) / wall for t in TOPICS}
                    for a, b in zip(n0, n1, strict=True)
                ]
                rows.append(
                    {
                        "two": two,
                        "t0": t0,
                        "t1": t1,
                        "cpu": (c1 - c0) / wall,
                        "client_cpu": (k1 - k0) / wall,
                        "rates": rates,
                    }
                )
        finally:
            for c in clients:
                c.end()
            proc.send_signal(signal.SIGINT)
            out = proc.communicate(timeout=120)[0]
        ticks = read_log(log).ticks
    print(
        f"load average at end: {load()}; threads pinned off the loop CPU: "
        f"{sum(pinned.values())} in {len(pinned)} child processes (logger, live server, ...)"
    )
    wake = wake_times_ns(ticks, PERIOD_NS)
    for r in rows:
        r.update(phase_stats(ticks, wake, r["t0"], r["t1"]))
    periods = args.seconds * 1e9 / PERIOD_NS
    print(f"(a phase is {periods:.0f} periods: ticks + missed, when it lines up with the log)")
    print("phase clients  ticks   p50 us  p99 us   max us  missed  live CPU %  tick msg/s/client")
    for k, r in enumerate(rows):
        rate = " ".join(f"{x[TICK_TOPIC]:.0f}" for x in r["rates"]) if r["two"] else "-"
        print(
            f"{k:5d} {2 if r['two'] else 0:7d} {r['ticks']:6d} {r['p50_us']:8.1f} "
            f"{r['p99_us']:7.1f} {r['max_us']:8.1f} {r['missed']:7d} {100 * r['cpu']:11.2f}  {rate}"
        )
    report(rows, args)
    print(out.strip().splitlines()[-1] if out.strip() else "")
    return 0


def report(rows: list[dict], args) -> None:
    """The ratios the issue asks for, their spread and the noise floor."""
    ratios, floors = [], []
    for k, r in enumerate(rows):
        near = [rows[j] for j in (k - 1, k + 1) if 0 <= j < len(rows) and not rows[j]["two"]]
        if r["two"] and near:
            ratios.append(r["p99_us"] / np.mean([n["p99_us"] for n in near]))
        if not r["two"] and k + 2 < len(rows):
            floors.append(rows[k + 2]["p99_us"] / r["p99_us"])
    q = np.percentile(ratios, [0, 25, 50, 75, 100])
    print(
        f"wake-up p99 ratio two clients / none (each two-client phase vs its neighbours, "
        f"{len(ratios)} pairs): median {q[2]:.3f}, quartiles {q[1]:.3f}..{q[3]:.3f}, "
        f"range {q[0]:.3f}..{q[4]:.3f}"
    )
    f = np.abs(np.log(floors))
    print(
        f"noise floor, none vs the next none phase: |ratio - 1| median "
        f"{np.expm1(np.median(f)):.3f}, max {np.expm1(f.max()):.3f} ({len(floors)} pairs)"
    )
    two = [r for r in rows if r["two"]]
    none = [r for r in rows if not r["two"]]
    pooled = [np.percentile(np.concatenate([r["lat"] for r in g]), 99) for g in (two, none)]
    print(
        f"pooled wake-up p99: two clients {pooled[0]:.1f} us, none {pooled[1]:.1f} us, "
        f"ratio {pooled[0] / pooled[1]:.3f}"
    )
    m = [sum(r["missed"] for r in g) for g in (two, none)]
    n = [sum(r["ticks"] for r in g) for g in (two, none)]
    ratio = f"{(m[0] / n[0]) / (m[1] / n[1]):.2f}" if m[1] else "n/a (none missed)"
    print(
        f"missed deadlines: two clients {m[0]} in {n[0]} ticks, none {m[1]} in {n[1]} "
        f"ticks, ratio per tick {ratio}"
    )
    c2 = np.mean([r["cpu"] for r in two])
    c0 = np.mean([r["cpu"] for r in none])
    tick_rate = np.mean([x[TICK_TOPIC] for r in two for x in r["rates"]])
    cl = np.mean([r["client_cpu"] for r in two])
    print(f"the two client processes: {100 * cl:.1f} % of one core together (two-client phases)")
    if tick_rate < 0.95 * args.live_rate:
        print(
            f"WARNING: the clients got {tick_rate:.0f} of {args.live_rate} tick messages/s: the "
            "live process (niceness +10) was starved on the non-loop CPUs (machine load), so "
            "the two-client phases carried less than the configured traffic"
        )
    print(
        f"live server CPU at {args.live_rate} Hz decimation: {100 * c2:.2f} % of one core "
        f"with two clients, {100 * c0:.2f} % with none; {TICK_TOPIC} received "
        f"{tick_rate:.0f} msg/s per client; {1e6 * (c2 - c0) / max(tick_rate, 1):.0f} us of "
        f"live-process CPU per tick message published to both (above the no-client baseline)"
    )


if __name__ == "__main__":
    sys.exit(main())
