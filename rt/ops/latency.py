"""Wake-up latency measurements: the RateKeeper and cyclictest, each as an array of ns.

Used by ``hilrt doctor`` and benchmarks/bench_latency.py. Each measurement runs in
its own child process, one after the other (never concurrently), under the same
period, priority, CPU and PM-QoS setting (cyclictest holds /dev/cpu_dma_latency at
0 us; the RateKeeper child does the same), and drops the same warm-up.

The RateKeeper child is :func:`ratekeeper_child`, run as
``python -m hilrt.rt.ops.latency_cli --period-ns N --cycles N [--priority P] [--cpu C]
--out F.npy``.
"""

from __future__ import annotations

import os
import resource
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from hilrt.rt.core.realtime import CAP_IPC_LOCK, CAP_SYS_NICE, has_capability

PERCENTILES = (("p50", 50.0), ("p99", 99.0), ("p99.9", 99.9))


def summarize_ns(latencies_ns: np.ndarray) -> dict[str, float]:
    """p50/p99/p99.9 (linear interpolation, numpy's default) and max, in ns; n samples."""
    a = np.asarray(latencies_ns, dtype=np.float64)
    if a.size == 0:
        return {"n": 0, **{k: float("nan") for k, _ in PERCENTILES}, "max": float("nan")}
    out: dict[str, float] = {"n": int(a.size)}
    for key, q in PERCENTILES:
        out[key] = float(np.percentile(a, q))
    out["max"] = float(a.max())
    return out


def fifo_permitted(priority: int) -> bool:
    """True when this process may use SCHED_FIFO at ``priority``."""
    soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
    return has_capability(CAP_SYS_NICE) or soft == resource.RLIM_INFINITY or soft >= priority


def mlock_permitted() -> bool:
    soft, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    return has_capability(CAP_IPC_LOCK) or soft == resource.RLIM_INFINITY


def warmup_cycles(period_ns: int, warmup_s: float) -> int:
    return round(warmup_s * 1e9 / period_ns)


def measure_ratekeeper(
    period_ns: int,
    seconds: float,
    *,
    priority: int | None = None,
    cpu: int | None = None,
    warmup_s: float = 0.2,
) -> np.ndarray:
    """RateKeeper wake-up latencies (ns) over ``seconds`` after ``warmup_s``, in a child process.

    ``priority`` None -> SCHED_OTHER. The child pins to ``cpu``, locks memory when
    permitted, freezes the GC and holds /dev/cpu_dma_latency at 0 like cyclictest.
    """
    cycles = round(seconds * 1e9 / period_ns)
    skip = warmup_cycles(period_ns, warmup_s)
    with tempfile.TemporaryDirectory(prefix="hilrt-lat-") as tmp:
        out = Path(tmp) / "lat.npy"
        argv = [sys.executable, "-m", "hilrt.rt.ops.latency_cli", "--period-ns", str(period_ns)]
        argv += ["--cycles", str(cycles + skip), "--out", str(out)]
        if priority is not None:
            argv += ["--priority", str(priority)]
        if cpu is not None:
            argv += ["--cpu", str(cpu)]
        done = subprocess.run(argv, capture_output=True, text=True, check=False)
        if done.returncode != 0:
            raise RuntimeError(f"latency child failed: {done.stderr.strip()}")
        data = np.load(out)
    return data[skip:]


def cyclictest_path() -> str | None:
    return shutil.which("cyclictest")


def measure_cyclictest(
    period_ns: int,
    seconds: float,
    *,
    priority: int | None = None,
    cpu: int | None = None,
    warmup_s: float = 0.2,
) -> np.ndarray | None:
    """cyclictest's per-cycle latencies (ns; ``-v -N``) at the same settings, None if absent.

    One thread (``-t1``), absolute timers (its default ``clock_nanosleep`` with
    TIMER_ABSTIME), interval ``period_ns`` rounded to us (cyclictest's unit).
    """
    exe = cyclictest_path()
    if exe is None:
        return None
    interval_us = max(1, round(period_ns / 1000))
    cycles = round(seconds * 1e6 / interval_us)
    skip = warmup_cycles(interval_us * 1000, warmup_s)
    argv = [exe, "-q", "-v", "-N", "-t1", "-d0", f"-i{interval_us}", f"-l{cycles + skip}"]
    argv.append(f"-p{priority if priority is not None else 0}")
    if mlock_permitted():
        argv.append("-m")
    if cpu is not None:
        argv.append(f"-a{cpu}")
    done = subprocess.run(argv, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"cyclictest failed ({done.returncode}): {done.stderr.strip()}")
    values = []
    for line in done.stdout.splitlines():
        parts = line.split(":")
        if len(parts) == 3 and parts[0].strip().isdigit():
            values.append(int(parts[2]))
    return np.asarray(values[skip:], dtype=np.int64)


def ratekeeper_child(
    period_ns: int, cycles: int, out: str, *, priority: int | None = None, cpu: int | None = None
) -> int:
    """The RateKeeper child of :func:`measure_ratekeeper` (``python -m hilrt.rt.ops.latency_cli``):
    ``cycles`` wake-ups at ``period_ns`` under ``priority`` on ``cpu``, latencies (ns) to
    ``out`` (.npy)."""
    from hilrt.rt.core.ratekeeper import RateKeeper
    from hilrt.rt.core.realtime import configure_realtime, gc_frozen

    report = configure_realtime(
        priority,
        None if cpu is None else [cpu],
        lock_memory=mlock_permitted(),
        cpu_dma_latency_us=0 if os.access("/dev/cpu_dma_latency", os.W_OK) else None,
    )
    for line in report.warnings:
        print(f"warning: {line}", file=sys.stderr)
    keeper = RateKeeper(period_ns, record=cycles)
    wait = keeper.wait
    with gc_frozen():
        keeper.start()
        for _ in range(cycles):
            wait()
    report.close()
    np.save(out, keeper.recorded_latencies_ns())
    return 0
