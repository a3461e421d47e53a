"""A stand-in for the loop process in logging tests: a real process that owns a LogHandle.

Run as a script (``python tests/logproducer.py --out X --n N ...``): it creates a
LogHandle (which spawns the real logger process), prints ``LOGGER <pid>``, pushes
the deterministic records of :func:`make_records` (ticks 0..n-1), some events,
then stops and prints the summary as one JSON line ``SUMMARY {...}``, or SIGKILLs
itself (``--kill-self``) to test parent death. Tests import :func:`make_records`
to know the expected values independently of the log.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time

import numpy as np

from hilrt.rt.formats import logschema as ls
from hilrt.rt.log.config import LogConfig
from hilrt.rt.log.handle import LogHandle

PERIOD_NS = 200_000
T0_NS = 1_000_000_000


def make_records(n: int, seed: int) -> np.ndarray:
    """n Tick records with seeded random values (times synthetic unless overwritten)."""
    rng = np.random.default_rng(seed)
    rec = np.zeros(n, dtype=ls.TICK_DTYPE)
    rec["tick"] = np.arange(n, dtype=np.uint64)
    rec["t_ns"] = T0_NS + np.arange(n, dtype=np.int64) * PERIOD_NS
    rec["leg_accel_mps2"] = rng.standard_normal((n, 6))
    rec["payload_accel_mps2"] = rng.standard_normal((n, 3))
    rec["base_accel_mps2"] = rng.standard_normal((n, 3))
    rec["excitation_mps2"] = np.where(rng.random(n) < 0.1, np.nan, rng.standard_normal(n))
    rec["valid_mask"] = rng.integers(0, 1 << 12, n, dtype=np.uint64)
    rec["force_cmd_n"] = 10 * rng.standard_normal((n, 6))
    rec["current_cmd_a"] = np.clip(rng.standard_normal((n, 6)), -0.42, 0.42)
    rec["saturated_mask"] = rng.integers(0, 1 << 6, n, dtype=np.uint64)
    rec["mode"] = (np.arange(n) >= n // 10).astype(np.uint64)
    rec["fault_code"] = np.where(rng.random(n) < 0.01, 2, 0).astype(np.uint64)
    rec["wake_latency_ns"] = rng.integers(-1000, 100_000, n)
    rec["compute_ns"] = rng.integers(10_000, 60_000, n)
    rec["overruns"] = np.cumsum(rng.random(n) < 0.001).astype(np.uint64)
    return rec


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--n", type=int, default=5000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--capacity", type=int, default=None)
    ap.add_argument(
        "--rate-hz", type=float, default=0.0, help="pace pushes (0: as fast as possible)"
    )
    ap.add_argument("--real-times", action="store_true", help="t_ns = CLOCK_MONOTONIC at push")
    ap.add_argument("--kill-self", action="store_true", help="SIGKILL self instead of stop()")
    ap.add_argument("--no-stop", action="store_true", help="just return (atexit must stop)")
    ap.add_argument("--signal-logger", action="store_true", help="send SIGINT/TERM/HUP to logger")
    ap.add_argument("--rotate-s", type=float, default=None)
    ap.add_argument("--rotate-bytes", type=int, default=None)
    ap.add_argument("--flush-s", type=float, default=1.0)
    ap.add_argument("--min-free-bytes", type=int, default=0)
    ap.add_argument("--disk-policy", default="stop_loop")
    ap.add_argument("--wait-loop-stop", action="store_true", help="after pushing, wait for it")
    args = ap.parse_args()

    cfg = LogConfig(
        output=args.out,
        period_ns=PERIOD_NS,
        run_config_yaml="driver:\n  name: sim\nperiod_s: 0.0002\n",
        controller_yaml="format: hilrt.controller/1\n",
        plant_yaml=None,
        driver={"driver": "sim", "seed": args.seed},
        counter_names=("rx_frames", "bus_errors"),
        rotate_s=args.rotate_s,
        rotate_bytes=args.rotate_bytes,
        flush_interval_s=args.flush_s,
        stats_interval_s=min(1.0, args.flush_s),
        min_free_bytes=args.min_free_bytes,
        disk_policy=args.disk_policy,
        chunk_bytes=64 * 1024 * 1024,
    )
    handle = LogHandle(cfg, tick_capacity=args.capacity)
    print(f"LOGGER {handle.pid}", flush=True)
    if args.signal_logger:
        for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            os.kill(handle.pid, s)
    records = make_records(args.n, args.seed)
    raw = records.view(np.uint8).reshape(args.n, ls.RECORD_SIZE)
    rec = handle.tick_record
    handle.push_event(int(records["t_ns"][0]), ls.EV_RUN_START, 0, 0.0)
    handle.push_event(int(records["t_ns"][0]), ls.EV_FAULT, 2, 0.0)
    pushed = 0
    t_start = time.monotonic()
    for k in range(args.n):
        rec.buf[:] = raw[k]
        if args.real_times:
            rec.t_ns[0] = time.monotonic_ns()
            raw[k] = rec.buf
        if handle.push_tick(rec):
            pushed += 1
        if k == args.n // 2:
            handle.push_event(int(rec.t_ns[0]), ls.EV_MODE, 1, 0.0)
            handle.counters[0] = 1234
            handle.counters[1] = 7
        if args.rate_hz > 0 and k % 50 == 0:
            ahead = t_start + (k + 1) / args.rate_hz - time.monotonic()
            if ahead > 0:
                time.sleep(ahead)
    if args.real_times:
        np.save(args.out.rstrip("/") + ".times.npy", records["t_ns"])
    print(f"PUSHED {pushed}", flush=True)
    if args.wait_loop_stop:
        deadline = time.monotonic() + 20
        while not handle.loop_stop_requested and time.monotonic() < deadline:
            time.sleep(0.01)
        print(f"LOOPSTOP {int(handle.loop_stop_requested)} {handle.loop_stop_reason}", flush=True)
    if args.kill_self:
        os.kill(os.getpid(), signal.SIGKILL)
    if args.no_stop:
        return 0
    summary = handle.stop(timeout=60)
    summary["producer_dropped"] = handle.dropped_ticks
    summary["pushed"] = pushed
    print("SUMMARY " + json.dumps(summary), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
