"""benchmarks/bench_loop.py's /proc sampling and benchmarks/loop_stages.py's stage split."""

from __future__ import annotations

import os
import resource
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

import bench_loop  # noqa: E402
import loop_stages  # noqa: E402


def test_proc_counters_agree_with_getrusage():
    """minflt is the whole process's (RUSAGE_SELF), the context switches the main
    thread's (RUSAGE_THREAD): each /proc sample lies between two getrusage readings."""
    before_p = resource.getrusage(resource.RUSAGE_SELF)
    before_t = resource.getrusage(resource.RUSAGE_THREAD)
    _ = np.ones(1 << 20)  # touch fresh pages: minor faults
    got = bench_loop.proc_counters(os.getpid())
    after_p = resource.getrusage(resource.RUSAGE_SELF)
    after_t = resource.getrusage(resource.RUSAGE_THREAD)
    assert got is not None
    assert before_p.ru_minflt <= got["minflt"] <= after_p.ru_minflt
    assert before_p.ru_majflt <= got["majflt"] <= after_p.ru_majflt
    assert before_t.ru_nvcsw <= got["voluntary_ctxt_switches"] <= after_t.ru_nvcsw
    assert before_t.ru_nivcsw <= got["nonvoluntary_ctxt_switches"] <= after_t.ru_nivcsw


def test_proc_counters_of_a_gone_process_is_none():
    pid = os.fork()
    if pid == 0:
        os._exit(0)
    os.waitpid(pid, 0)
    assert bench_loop.proc_counters(pid) is None


def test_stages_cover_the_body_and_count_active_ticks(tmp_path):
    """Free-running, no log: exactly the asked ACTIVE ticks, every stage timed, and the
    stages tile the body (no gap, no overlap between the clock reads)."""
    stages, body = loop_stages.measure(
        str(ROOT / "config" / "bench.yaml"), 0.05, False, str(tmp_path), free_run=True
    )
    assert stages.shape == (250, len(loop_stages.STAGES))
    assert np.all(stages[:, :6] > 0)  # read .. write each take time (hand-off: none here)
    np.testing.assert_array_equal(stages.sum(axis=1), body)
