"""benchmarks/bench_loop.py's /proc sampling and late-tick causes."""

from __future__ import annotations

import os
import resource
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

import bench_loop  # noqa: E402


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


def test_ten_khz_stand_in_is_the_same_tustin_controller_at_half_the_period(tmp_path, monkeypatch):
    """Without config/bench-10khz.yaml the bench re-discretises the 5 kHz controller: both
    are Tustin images of one continuous K(s), so K_10k(e^{j W T/2}) = K_5k(e^{j w T}) where
    (4/T) tan(W T/4) = (2/T) tan(w T/2) (the same s = j (2/T) tan(w T/2)), closed form."""
    from hilrt.rt.formats.runconfig import load_run_config
    from hilrt.rt.formats.ssfile import load_controller

    monkeypatch.setattr(bench_loop, "CONFIG", ROOT / "config" / "bench.yaml")
    monkeypatch.setattr(bench_loop, "TEN_KHZ_CONFIG", tmp_path / "absent.yaml")
    path, label = bench_loop.ten_khz_config(tmp_path)
    assert "stand-in" in label
    cfg = load_run_config(path)
    assert cfg.rate_hz == 10000.0
    k5 = load_controller(ROOT / "config" / "controllers" / "hinf_5khz.yaml")
    k10 = load_controller(cfg.controller_path)
    T = k5.sample_time_s
    assert k10.sample_time_s == T / 2

    def response(c, z):
        n = c.A.shape[0]
        return c.C @ np.linalg.solve(z * np.eye(n) - c.A, c.B) + c.D

    for f_hz in (3.0, 40.0, 400.0):
        w = 2 * np.pi * f_hz
        big_w = (4 / T) * np.arctan(0.5 * np.tan(w * T / 2))
        want = response(k5, np.exp(1j * w * T))
        got = response(k10, np.exp(1j * big_w * T / 2))
        assert np.abs(got - want).max() <= 1e-6 * np.abs(want).max()


def test_late_ticks_are_told_apart_by_what_made_them_late(tmp_path):
    """Crafted records through a real logger: a tick whose wake-up alone passed the
    period, one whose wake-up + body did, one whose work after the body did (its
    successor's overrun count rose, its own times were short); the warm-up is skipped."""
    from hilrt.rt.log.config import LogConfig
    from hilrt.rt.log.handle import LogHandle

    period = 100_000
    out = tmp_path / "late.mcap"
    handle = LogHandle(LogConfig(output=str(out), period_ns=period))
    rec = handle.tick_record
    # tick: (wake-up latency, body) ns; the tick after a late one records one more overrun
    times = {1: (200_000, 1_000), 3: (150_000, 1_000), 5: (60_000, 50_000), 7: (10_000, 5_000)}
    overruns = 0
    for k in range(10):
        lat, comp = times.get(k, (5_000, 3_000))
        if k - 1 in times:
            overruns += 1
        rec.tick[0], rec.t_ns[0] = k, 10**9 + k * period
        rec.wake_latency_ns[0], rec.compute_ns[0], rec.overruns[0] = lat, comp, overruns
        assert handle.push_tick(rec)
    rec.tick[0] = 10  # the stop record
    handle.push_tick(rec)
    assert handle.stop()["finished"]
    got = bench_loop.late_tick_causes(out, period, skip=2)  # tick 1: the warm-up
    assert got == {"wake-up": 1, "wake-up + body": 1, "after the body": 1}
