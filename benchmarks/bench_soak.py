"""Soak: `hilrt run` on the bench demo in real time at 5 kHz with logging, for an hour.

Reports what a long run must not do: drop log records, miss deadlines, grow in memory,
leave files or shared memory behind. One real `hilrt run` process (SCHED_FIFO 80 when
permitted) on the simulated plant under a repeating 5-100 Hz sweep, logging to a fresh
folder with rotation; every ``--sample-s`` the resident set (VmRSS) of the loop process
and of its logger child is read from /proc. At the end:

* ticks run and written, records dropped (tick ring full), tick gaps in the files
  (read back with hilrt.rt.formats.logread), overruns (missed deadlines), worst
  wake-up latency, and the summary's stop reason and exit status;
* RSS of both processes over time: first sample after start-up, maximum, last, and the
  least-squares slope (MB/h) over the samples after the first minute;
* the log files (count, sizes) and any /dev/shm segment left by the run.

    .venv/bin/python benchmarks/bench_soak.py                 # 60 min (the default)
    .venv/bin/python benchmarks/bench_soak.py --minutes 4     # a short soak
    .venv/bin/python benchmarks/bench_soak.py --minutes 4 --json soak.json
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from hilrt.rt.formats.logread import read_log
from hilrt.rt.formats.runconfig import with_absolute_paths
from hilrt.rt.formats.yamlio import load_yaml_mapping
from hilrt.rt.paths import BENCH_CONFIG
from hilrt.rt.shmnames import SHM_DIR, owner_pid

SWEEP = {
    "type": "sweep",
    "f0_hz": 5.0,
    "f1_hz": 100.0,
    "law": "log",
    "duration_s": 60.0,
    "amplitude_mps2": 0.5,
    "axis": "z",
    "end": "repeat",
}


def soak_config(folder: Path, seconds: float, rotate_s: float) -> Path:
    """config/bench.yaml for ``seconds`` of real time, logging to folder/logs/ (rotated)."""
    data = with_absolute_paths(load_yaml_mapping(BENCH_CONFIG), BENCH_CONFIG.parent)
    data["loop"] = dict(data["loop"], duration_s=float(seconds), free_run=False)
    data["driver"] = dict(data["driver"], excitation=SWEEP)
    data["log"] = dict(data.get("log") or {}, enabled=True, rotate_s=float(rotate_s))
    path = folder / "soak.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def rss_mb(pid: int) -> float | None:
    """VmRSS of ``pid`` in MB (10^6 B), None when it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024 / 1e6
    except OSError:
        return None
    return None


def logger_pid(pid: int) -> int | None:
    """The logger child of the run process (a multiprocessing spawn, not the resource
    tracker)."""
    try:
        kids = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return None
    for k in kids:
        try:
            cmd = Path(f"/proc/{k}/cmdline").read_bytes()
        except OSError:
            continue
        if b"spawn_main" in cmd and b"resource_tracker" not in cmd:
            return int(k)
    return None


def slope_mb_per_h(t_s: list[float], mb: list[float], skip_s: float = 60.0) -> float | None:
    """Least-squares growth of the samples after ``skip_s`` (start-up), MB/h."""
    pts = [(t, m) for t, m in zip(t_s, mb, strict=True) if t >= skip_s and m is not None]
    if len(pts) < 3:
        return None
    t, m = np.array(pts).T
    return float(np.polyfit(t, m, 1)[0] * 3600.0)


def _describe(series: list[float | None]) -> dict[str, float | None]:
    vals = [v for v in series if v is not None]
    if not vals:
        return {"first": None, "max": None, "last": None}
    return {"first": vals[0], "max": max(vals), "last": vals[-1]}


def soak(minutes: float, sample_s: float, rotate_s: float, keep: Path | None) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="hilrt-soak-")) if keep is None else keep
    tmp.mkdir(parents=True, exist_ok=True)
    seconds = minutes * 60.0
    cfg = soak_config(tmp, seconds, rotate_s)
    logs = tmp / "logs"
    npz = tmp / "timing.npz"
    argv = [sys.executable, "-m", "hilrt.tools.cli.main", "run", str(cfg), "--quiet"]
    argv += ["--log-dir", str(logs), "--timing-out", str(npz)]
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    t0 = time.monotonic()
    proc = subprocess.Popen(
        argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )
    samples: dict[str, list] = {"t_s": [], "loop_rss_mb": [], "logger_rss_mb": []}
    lpid = None
    while proc.poll() is None:
        time.sleep(sample_s)
        lpid = lpid or logger_pid(proc.pid)
        samples["t_s"].append(round(time.monotonic() - t0, 1))
        samples["loop_rss_mb"].append(rss_mb(proc.pid))
        samples["logger_rss_mb"].append(rss_mb(lpid) if lpid else None)
    out, err = proc.communicate()
    wall = time.monotonic() - t0
    pids = {proc.pid, *([lpid] if lpid else [])}
    leftover = [p.name for p in SHM_DIR.iterdir() if owner_pid(p.name) in pids]
    files = sorted(logs.glob("*.mcap"))
    ticks_on_disk = gaps = 0
    for f in files:
        data = read_log(f)
        t = data.ticks["tick"].astype(np.int64)
        ticks_on_disk += len(t)
        if len(t) > 1:
            gaps += int(np.clip(np.diff(t) - 1, 0, None).sum())
    summary = {
        "minutes": minutes,
        "wall_s": round(wall, 1),
        "exit_status": proc.returncode,
        "stdout": out.strip().splitlines(),
        "stderr_lines": len(err.strip().splitlines()),
    }
    m = re.search(r"(\d+) ticks written, (\d+) dropped, finished: (\w+)", out)
    stop = re.search(r"stopped: (.*?) after (\d+) ticks", out)
    over = re.search(r"overruns (\d+)", out)
    lat = re.search(r"max ([\d.]+) us; overruns", out)
    summary.update(
        ticks_run=int(stop.group(2)) if stop else None,
        stop_reason=stop.group(1) if stop else None,
        ticks_written=int(m.group(1)) if m else None,
        ticks_dropped=int(m.group(2)) if m else None,
        log_finished=(m.group(3) == "True") if m else None,
        overruns=int(over.group(1)) if over else None,
        worst_wake_latency_us=float(lat.group(1)) if lat else None,
        ticks_on_disk=ticks_on_disk,
        tick_gaps_on_disk=gaps,
        files=[{"name": f.name, "mb": round(f.stat().st_size / 1e6, 2)} for f in files],
        shm_left=leftover,
        loop_rss_mb=_describe(samples["loop_rss_mb"]),
        logger_rss_mb=_describe(samples["logger_rss_mb"]),
        loop_rss_slope_mb_per_h=slope_mb_per_h(samples["t_s"], samples["loop_rss_mb"]),
        logger_rss_slope_mb_per_h=slope_mb_per_h(samples["t_s"], samples["logger_rss_mb"]),
        samples=samples,
        folder=str(tmp),
    )
    if npz.exists():
        d = np.load(npz)
        lat_ns = d["latency_ns"]
        summary["latency_last_65536_ticks_us"] = {
            "p50": float(np.percentile(lat_ns, 50) / 1e3),
            "p99": float(np.percentile(lat_ns, 99) / 1e3),
            "max": float(lat_ns.max() / 1e3),
        }
    return summary


def report(s: dict) -> str:
    def mb(d: dict) -> str:
        if d["first"] is None:
            return "n/a"
        return f"first {d['first']:.1f}, max {d['max']:.1f}, last {d['last']:.1f} MB"

    def slope(v: float | None) -> str:
        return "n/a" if v is None else f"{v:+.2f} MB/h"

    lines = [
        f"soak: {s['minutes']:g} min requested, {s['wall_s']:.0f} s wall, exit {s['exit_status']}",
        f"  stop: {s['stop_reason']} after {s['ticks_run']} ticks",
        f"  ticks written {s['ticks_written']}, on disk {s['ticks_on_disk']}, dropped "
        f"{s['ticks_dropped']}, gaps on disk {s['tick_gaps_on_disk']}, finished "
        f"{s['log_finished']}",
        f"  missed deadlines (overruns) {s['overruns']}, worst wake-up latency "
        f"{s['worst_wake_latency_us']} us",
        f"  loop RSS:   {mb(s['loop_rss_mb'])}; slope after 1 min "
        f"{slope(s['loop_rss_slope_mb_per_h'])}",
        f"  logger RSS: {mb(s['logger_rss_mb'])}; slope after 1 min "
        f"{slope(s['logger_rss_slope_mb_per_h'])}",
        f"  files: {len(s['files'])} ({sum(f['mb'] for f in s['files']):.1f} MB): "
        + ", ".join(f"{f['name']} {f['mb']} MB" for f in s["files"]),
        f"  shared memory left by the run: {s['shm_left'] or 'none'}",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=60.0, help="real time to run (default 60)")
    p.add_argument("--sample-s", type=float, default=10.0, help="RSS sampling interval, s")
    p.add_argument("--rotate-s", type=float, default=600.0, help="log rotation interval, s")
    p.add_argument("--keep", type=Path, default=None, help="folder for the logs (kept)")
    p.add_argument("--json", type=Path, default=None, help="also write the result as JSON")
    args = p.parse_args(argv)
    if not 0 < args.minutes <= 24 * 60 or args.sample_s <= 0 or args.rotate_s <= 0:
        p.error("--minutes in (0, 1440], --sample-s and --rotate-s > 0")
    s = soak(args.minutes, args.sample_s, args.rotate_s, args.keep)
    print(report(s))
    if args.json:
        args.json.write_text(json.dumps(s, indent=1))
    return 0 if s["exit_status"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
