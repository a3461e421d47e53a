"""hilrt.rt.core.realtime: absolute sleeps with real signals, configure_realtime in real
child processes (privileged and dropped to an unprivileged user), the GC guard."""

from __future__ import annotations

import errno
import gc
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from hilrt.rt.core.realtime import (
    AUTO_CPUS,
    AbsoluteSleeper,
    CompiledSleeper,
    GcGuard,
    RealtimeReport,
    choose_loop_cpu,
    configure_realtime,
    gc_frozen,
    isolated_cpus,
    monotonic_ns,
    sleep_until_ns,
)

pytestmark = pytest.mark.realtime

IS_ROOT = os.geteuid() == 0


@pytest.fixture(params=["ctypes", "compiled"])
def make_sleeper(request):
    """Both sleepers the loop uses: ctypes clock_nanosleep, and the compiled kernel's
    (which also returns the wake-up time it read)."""
    if request.param == "ctypes":
        return AbsoluteSleeper
    k = request.getfixturevalue("compiled_kernel")
    return lambda: CompiledSleeper(k.sleep_until)


SETPRIV = shutil.which("setpriv")
PRLIMIT = shutil.which("prlimit")


def test_monotonic_ns_is_clock_monotonic():
    a = time.clock_gettime_ns(time.CLOCK_MONOTONIC)
    b = monotonic_ns()
    c = time.clock_gettime_ns(time.CLOCK_MONOTONIC)
    assert a <= b <= c


def test_sleep_until_returns_at_or_after_the_deadline():
    for delay_ns in (0, 50_000, 1_000_000, 3_000_000):
        deadline = monotonic_ns() + delay_ns
        sleep_until_ns(deadline)
        assert monotonic_ns() >= deadline


def test_past_deadline_returns_without_error(make_sleeper):
    sleeper = make_sleeper()
    sleeper.sleep_until(0)  # CLOCK_MONOTONIC 0 is long past
    sleeper.sleep_until(monotonic_ns() - 1_000_000)
    assert sleeper.interruptions == 0


def test_invalid_deadline_raises_the_returned_error_number(make_sleeper):
    # A negative absolute time is EINVAL, returned (not in errno) by clock_nanosleep.
    with pytest.raises(OSError) as info:
        make_sleeper().sleep_until(-5)
    assert info.value.errno == errno.EINVAL


def test_eintr_is_retried_to_the_same_deadline_and_handlers_run(make_sleeper):
    hits = []
    old = signal.signal(signal.SIGALRM, lambda *_: hits.append(monotonic_ns()))
    sleeper = make_sleeper()
    try:
        signal.setitimer(signal.ITIMER_REAL, 0.01, 0.01)
        deadline = monotonic_ns() + 150_000_000
        sleeper.sleep_until(deadline)
        woke = monotonic_ns()
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0, 0)
        signal.signal(signal.SIGALRM, old)
    assert woke >= deadline
    assert sleeper.interruptions >= 1
    # The Python handler ran during the sleep (between retries), not only after it.
    assert hits and hits[0] < deadline


def test_a_raising_signal_handler_ends_the_sleep():
    class StopError(Exception):
        pass

    def handler(*_):
        raise StopError

    old = signal.signal(signal.SIGALRM, handler)
    deadline = monotonic_ns() + 20_000_000_000
    try:
        signal.setitimer(signal.ITIMER_REAL, 0.05)
        with pytest.raises(StopError):
            sleep_until_ns(deadline)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0, 0)
        signal.signal(signal.SIGALRM, old)
    assert monotonic_ns() < deadline


def test_compiled_sleep_returns_its_wake_up_time(compiled_kernel):
    """The wake-up time the compiled sleep reads in C lies between the deadline and the
    clock read after it returns (it is CLOCK_MONOTONIC, as monotonic_ns)."""
    sleeper = CompiledSleeper(compiled_kernel.sleep_until)
    for delay_ns in (-1_000_000, 0, 50_000, 2_000_000):
        before = monotonic_ns()
        deadline = before + delay_ns
        woke = sleeper.sleep_until(deadline)
        after = monotonic_ns()
        assert max(before, deadline) <= woke <= after


def test_sleep_creates_no_lasting_objects(make_sleeper):
    sleeper = make_sleeper()
    sleep = sleeper.sleep_until
    for _ in range(100):
        sleep(0)
    before = sys.getallocatedblocks()
    for _ in range(20_000):
        sleep(0)
    assert sys.getallocatedblocks() - before < 20


def test_priority_out_of_range_is_rejected():
    with pytest.raises(ValueError):
        configure_realtime(0)
    with pytest.raises(ValueError):
        configure_realtime(100)


CHILD = textwrap.dedent(
    """
    import json, os, sys
    from hilrt.rt.core.realtime import configure_realtime
    prio, cpus = json.loads(sys.argv[1])
    r = configure_realtime(prio, cpus, lock_memory=True)
    vmlck = [l.split()[1] for l in open("/proc/self/status") if l.startswith("VmLck:")][0]
    print(json.dumps({
        "applied": r.applied, "warnings": r.warnings, "ok": r.ok,
        "fifo": r.sched_fifo_priority, "locked": r.memory_locked, "cpus": r.cpus,
        "pinned": r.pinned, "placement": r.placement,
        "policy": os.sched_getscheduler(0), "param": os.sched_getparam(0).sched_priority,
        "affinity": sorted(os.sched_getaffinity(0)), "vmlck_kb": int(vmlck),
    }))
    """
)


def _run_child(prefix: list[str], prio, cpus) -> dict:
    done = subprocess.run(
        [*prefix, sys.executable, "-c", CHILD, json.dumps([prio, cpus])],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


@pytest.mark.skipif(not IS_ROOT, reason="needs root (CAP_SYS_NICE, CAP_IPC_LOCK)")
def test_configure_realtime_applies_everything_when_permitted():
    cpu = os.cpu_count() - 1
    out = _run_child([], 10, [cpu])
    assert out["ok"], out["warnings"]
    assert out["policy"] == os.SCHED_FIFO and out["param"] == 10 and out["fifo"] == 10
    assert out["affinity"] == [cpu] and out["cpus"] == [cpu]
    assert out["locked"] and out["vmlck_kb"] > 0
    assert len(out["applied"]) == 3


@pytest.mark.skipif(not (IS_ROOT and SETPRIV and PRLIMIT), reason="needs root, setpriv and prlimit")
def test_configure_realtime_warns_with_the_fix_when_not_permitted():
    drop = [PRLIMIT, "--rtprio=0:0", "--memlock=65536:65536", SETPRIV]
    drop += ["--reuid=65534", "--regid=65534", "--clear-groups", "--inh-caps=-all"]
    drop += ["--bounding-set=-all", "--"]
    # the child runs as nobody: it must be able to reach this interpreter and this
    # checkout (a clone in a 0700 folder, as `mktemp -d` makes, is out of its reach)
    probe = subprocess.run(
        [*drop, sys.executable, "-c", "import hilrt.rt.core.realtime"],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    if probe.returncode != 0:
        last = (probe.stderr.strip().splitlines() or ["no output"])[-1]
        pytest.skip(f"uid 65534 cannot import hilrt from here: {last}")
    out = _run_child(drop, 80, [10_000])
    assert not out["ok"]
    text = " ".join(out["warnings"])
    assert len(out["warnings"]) == 3
    assert "SCHED_FIFO 80 not permitted" in text and "RLIMIT_RTPRIO is 0" in text
    assert "CAP_SYS_NICE" in text and "LimitRTPRIO" in text
    assert "RLIMIT_MEMLOCK is 65536" in text and "LimitMEMLOCK=infinity" in text
    assert "CPU affinity [10000] not applied" in text
    # Nothing half-applied: still SCHED_OTHER, nothing locked.
    assert out["policy"] == os.SCHED_OTHER and out["fifo"] is None
    assert out["vmlck_kb"] == 0 and not out["locked"]


def test_the_loop_cpu_is_the_last_isolated_one_else_the_last_allowed():
    assert choose_loop_cpu([0, 1], []) == (1, "last CPU")
    assert choose_loop_cpu([3, 0, 2], set()) == (3, "last CPU")
    assert choose_loop_cpu([0, 1, 2, 3], [2, 3]) == (3, "isolated CPU")
    assert choose_loop_cpu([0, 1], [2, 3]) == (3, "isolated CPU")  # isolated: not in the set
    assert choose_loop_cpu([0], []) is None  # nowhere to move the helpers to
    assert choose_loop_cpu([3], [3]) is None


ALLOWED = sorted(os.sched_getaffinity(0))


@pytest.mark.skipif(
    not IS_ROOT or len(ALLOWED) < 2, reason="needs root (SCHED_FIFO) and two CPUs in the set"
)
def test_auto_cpus_pins_a_fifo_thread_to_the_cpu_it_chooses():
    out = _run_child([], 10, AUTO_CPUS)
    if out["fifo"] is None:
        pytest.skip(f"SCHED_FIFO refused here: {out['warnings']}")
    cpu, why = choose_loop_cpu(ALLOWED, isolated_cpus())
    if out["affinity"] != [cpu] and why == "isolated CPU":  # outside this cpuset
        cpu, why = ALLOWED[-1], "last CPU; the isolated ones are not allowed"
    assert out["affinity"] == [cpu] and out["pinned"] == [cpu]
    assert out["placement"] == f"loop on CPU {cpu} (chosen: {why}; set realtime.cpus to choose)"
    assert out["ok"], out["warnings"]


@pytest.mark.parametrize(
    ("prio", "cpus", "says"),
    [(None, AUTO_CPUS, "no SCHED_FIFO"), (None, [], "loop not pinned (CPUs")],
    ids=["auto-without-fifo", "empty-list"],
)
def test_auto_cpus_at_normal_scheduling_and_an_empty_list_leave_the_affinity(prio, cpus, says):
    out = _run_child([], prio, cpus)
    assert out["affinity"] == ALLOWED and out["pinned"] is None
    assert says in out["placement"] and not any("affinity" in w for w in out["warnings"])


def test_report_lines_name_applied_and_warnings():
    r = RealtimeReport(applied=["SCHED_FIFO priority 80"], warnings=["memory not locked: x"])
    assert r.lines() == ["applied: SCHED_FIFO priority 80", "warning: memory not locked: x"]
    assert not r.ok


def test_gc_guard_freezes_disables_and_restores():
    assert gc.isenabled()
    junk = [[i] for i in range(1000)]
    guard = GcGuard()
    guard.freeze()
    try:
        assert not gc.isenabled()
        assert gc.get_freeze_count() >= len(junk)
        guard.freeze()  # idempotent
    finally:
        guard.restore()
    assert gc.isenabled() and gc.get_freeze_count() == 0
    guard.restore()  # idempotent
    assert gc.isenabled()


def test_gc_guard_keeps_a_disabled_collector_disabled():
    gc.disable()
    try:
        with gc_frozen() as guard:
            assert guard.frozen and not gc.isenabled()
        assert not gc.isenabled() and gc.get_freeze_count() == 0
    finally:
        gc.enable()


def test_spin_finish_sleeper_never_returns_before_the_deadline():
    from hilrt.rt.core.realtime import SpinFinishSleeper, monotonic_ns

    sleeper = SpinFinishSleeper(50_000)
    for offset_ns in (-10_000, 0, 20_000, 200_000, 1_000_000):
        deadline = monotonic_ns() + offset_ns
        sleeper.sleep_until(deadline)
        assert monotonic_ns() >= deadline
