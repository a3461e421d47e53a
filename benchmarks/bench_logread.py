"""Log reading speed: hilrt's vectorised reader vs message-by-message mcap + mcap_ros2.

Generates a log of ``--ticks`` ticks (default 1,000,000 = 200 s at 5 kHz) with the
logger's own file writer (one chunk per second, an event and a stats message per
second, smooth signals plus noise so compression is realistic), then reads it
both ways in this one run and prints ticks/s of each and the ratio. The baseline
is the obvious independent path: ``mcap.reader.make_reader`` with mcap_ros2's
``DecoderFactory`` and ``iter_decoded_messages`` over the tick topic, copying the
fields into a numpy structured array. ``--baseline-ticks`` stops the baseline
early (its rate is then measured on that prefix) for a quicker run.

    python benchmarks/bench_logread.py [--ticks N] [--out FILE] [--baseline-ticks M]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from hilrt.rt.formats import logschema as ls
from hilrt.rt.formats.logread import read_log
from hilrt.rt.log.config import LogConfig
from hilrt.rt.log.mcapfile import McapLogFile as _McapFile

PERIOD_NS = 200_000


def generate(path: Path, n: int) -> float:
    cfg = LogConfig(output=str(path), period_ns=PERIOD_NS, overwrite=True)
    f = _McapFile(path, cfg, {"schema_version": str(ls.SCHEMA_VERSION)}, [], time.time_ns())
    rng = np.random.default_rng(0)
    per_chunk = int(1e9 // PERIOD_NS)
    t0 = time.perf_counter()
    offset = time.time_ns() - time.monotonic_ns()
    for start in range(0, n, per_chunk):
        m = min(per_chunk, n - start)
        k = np.arange(start, start + m)
        t = k * PERIOD_NS * 1e-9
        rec = np.zeros(m, dtype=ls.TICK_DTYPE)
        rec["tick"] = k
        rec["t_ns"] = 10**9 + k * PERIOD_NS + rng.integers(0, 20_000, m)
        base = np.sin(2 * np.pi * 7.3 * t)
        rec["base_accel_mps2"] = np.stack([0.01 * base, 0.01 * base, base], 1)
        rec["leg_accel_mps2"] = base[:, None] * 0.4 + 0.01 * rng.standard_normal((m, 6))
        rec["payload_accel_mps2"] = base[:, None] * 0.1 + 0.01 * rng.standard_normal((m, 3))
        rec["excitation_mps2"] = base
        rec["valid_mask"] = 0xFFF
        rec["force_cmd_n"] = -3.0 * rec["leg_accel_mps2"]
        rec["current_cmd_a"] = np.clip(rec["force_cmd_n"] / 10.0, -0.42, 0.42)
        rec["mode"] = 1
        rec["wake_latency_ns"] = rng.integers(1_000, 80_000, m)
        rec["compute_ns"] = rng.integers(20_000, 60_000, m)
        raw = rec.view(np.uint8).reshape(m, ls.RECORD_SIZE)
        lt = (rec["t_ns"] + offset).astype(np.uint64)
        f.write_ticks(raw, lt, rec["tick"])
        f.write_json(f.event_ch, int(lt[-1]), {"level": 2, "message": "tick", "name": "bench"})
        f.write_json(f.stats_ch, int(lt[-1]), {"cycles": m, "cycles_total": start + m})
        f.flush()
    f.close({"ticks": str(n)})
    return time.perf_counter() - t0


def baseline(path: Path, limit: int | None) -> tuple[int, float, float]:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    names = [fl.name for fl in ls.TICK_FIELDS]
    t0 = time.perf_counter()
    c0 = time.process_time()
    rows = []
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for i, (_s, _c, _m, msg) in enumerate(
            reader.iter_decoded_messages(topics=[ls.TICK_TOPIC], log_time_order=False)
        ):
            rows.append(tuple(getattr(msg, nm) for nm in names))
            if limit is not None and i + 1 >= limit:
                break
    arr = np.array(rows, dtype=ls.TICK_DTYPE)
    return len(arr), time.perf_counter() - t0, time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=1_000_000)
    ap.add_argument("--out", type=Path, default=None, help="keep the generated log here")
    ap.add_argument("--baseline-ticks", type=int, default=None)
    args = ap.parse_args()
    tmp = None
    path = args.out
    if path is None:
        tmp = tempfile.TemporaryDirectory()
        path = Path(tmp.name) / "bench.mcap"
    gen_s = generate(path, args.ticks)
    size = os.path.getsize(path)
    print(
        f"generated {args.ticks} ticks in {gen_s:.1f} s: {size / 1e6:.1f} MB "
        f"({size / args.ticks:.0f} B/tick, {ls.RECORD_SIZE} B record)"
    )
    read_log(path)  # warm the page cache (and this process's memory) for both readers
    best = best_cpu = float("inf")
    for _ in range(3):
        t0, c0 = time.perf_counter(), time.process_time()
        data = read_log(path)
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
        assert data.complete and len(data.ticks) == args.ticks
        del data
    n_base, base_s, base_cpu = baseline(path, args.baseline_ticks)
    fast, fast_cpu = args.ticks / best, args.ticks / best_cpu
    slow, slow_cpu = n_base / base_s, n_base / base_cpu
    print(
        f"load average (1 min) during the run: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores"
    )
    print(f"{'':30} {'ticks/s (wall)':>16} {'ticks/s (CPU)':>16}")
    print(f"{'hilrt logread.read_log':30} {fast:16,.0f} {fast_cpu:16,.0f}   best of 3")
    print(f"{'mcap + mcap_ros2 per message':30} {slow:16,.0f} {slow_cpu:16,.0f}   {n_base} ticks")
    print(f"{'ratio':30} {fast / slow:15.1f}x {fast_cpu / slow_cpu:15.1f}x")
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
