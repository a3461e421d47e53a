"""Real-time primitives of the loop process: absolute sleeps, scheduling, memory locking, GC.

Modelled on openpilot's ``common/realtime.py``, for one process with one thread:

- :func:`sleep_until_ns` sleeps to an absolute CLOCK_MONOTONIC deadline with
  ``clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`` through ctypes. The timespec
  and its pointer are preallocated: a sleep creates no ctypes objects (only the
  Python ints of the arithmetic). Interrupted sleeps (EINTR) resume to the same
  deadline, after Python has had a chance to run its signal handlers.
- :func:`configure_realtime` applies CPU affinity, ``mlockall`` and SCHED_FIFO.
  Each step that is not permitted becomes a warning naming what is missing and
  how to fix it; nothing raises. The loop logs the returned :class:`RealtimeReport`.
  With ``cpus=AUTO_CPUS`` a SCHED_FIFO loop on two or more CPUs pins itself to one it
  chooses (:func:`choose_loop_cpu`: an isolated CPU, else the last allowed one).
- :class:`GcGuard` freezes and disables the garbage collector after warm-up and
  restores it on exit.

All times are integer nanoseconds of CLOCK_MONOTONIC (``time.monotonic_ns``).
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import errno
import gc
import os
import resource
import struct
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field

CLOCK_MONOTONIC = 1
TIMER_ABSTIME = 1
MCL_CURRENT = 1
MCL_FUTURE = 2
M_TRIM_THRESHOLD = -1
M_MMAP_MAX = -4

CAP_IPC_LOCK = 14
CAP_SYS_NICE = 23
CAP_NAMES = {CAP_IPC_LOCK: "CAP_IPC_LOCK", CAP_SYS_NICE: "CAP_SYS_NICE"}

NS_PER_S = 1_000_000_000

AUTO_CPUS = "auto"
"""``configure_realtime(cpus=AUTO_CPUS)``: the loop chooses its CPU (:func:`choose_loop_cpu`)."""
ISOLATED_CPUS_PATH = "/sys/devices/system/cpu/isolated"
"""The CPUs the kernel keeps free of other work (``isolcpus=``), as a CPU list."""

monotonic_ns = time.monotonic_ns
"""CLOCK_MONOTONIC in integer ns (the clock every deadline in hilrt is on)."""


class _Timespec(ctypes.Structure):
    _fields_ = (("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long))


_libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
_clock_nanosleep = _libc.clock_nanosleep
_clock_nanosleep.argtypes = (
    ctypes.c_int,
    ctypes.c_int,
    ctypes.POINTER(_Timespec),
    ctypes.POINTER(_Timespec),
)
_clock_nanosleep.restype = ctypes.c_int
_mlockall = _libc.mlockall
_mlockall.argtypes = (ctypes.c_int,)
_mlockall.restype = ctypes.c_int
_mallopt = _libc.mallopt
_mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
_mallopt.restype = ctypes.c_int


class AbsoluteSleeper:
    """``clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`` with a preallocated timespec.

    One instance per thread (the timespec is shared state). ``sleep_until(deadline_ns)``
    returns at or after ``deadline_ns`` (CLOCK_MONOTONIC, ns); a deadline in the past
    returns at once. ``interruptions`` counts EINTR retries.
    """

    __slots__ = ("_ptr", "_ts", "interruptions")

    def __init__(self) -> None:
        self._ts = _Timespec(0, 0)
        self._ptr = ctypes.pointer(self._ts)
        self.interruptions = 0

    def sleep_until(self, deadline_ns: int) -> None:
        """Sleep to the absolute CLOCK_MONOTONIC time ``deadline_ns`` (ns, >= 0)."""
        ts = self._ts
        ts.tv_sec = deadline_ns // NS_PER_S
        ts.tv_nsec = deadline_ns % NS_PER_S
        while True:
            # clock_nanosleep returns the error number itself (it does not set errno).
            rc = _clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, self._ptr, None)
            if rc == 0:
                return
            if rc != errno.EINTR:
                raise OSError(rc, f"clock_nanosleep: {os.strerror(rc)}")
            # EINTR: Python runs pending signal handlers between these lines (a handler
            # that raises ends the sleep); then sleep on to the same absolute deadline.
            self.interruptions += 1


class CompiledSleeper:
    """:class:`AbsoluteSleeper` through the compiled kernel (rt/core/kernel.c
    ``hilrt_sleep_until``): ``clock_nanosleep`` and the wake-up time's clock read in one C
    call, so the wake-up latency is measured where cyclictest measures it, before the
    return into Python (which the loop then counts in its body). ``sleep_until`` returns
    that wake-up time (CLOCK_MONOTONIC, ns); EINTR and errors as :class:`AbsoluteSleeper`.
    """

    __slots__ = ("_c", "interruptions")

    def __init__(self, compiled: Callable[[int], int]) -> None:
        self._c = compiled
        self.interruptions = 0

    def sleep_until(self, deadline_ns: int) -> int:
        """Sleep to ``deadline_ns`` (CLOCK_MONOTONIC, ns); the wake-up time (ns)."""
        c = self._c
        while True:
            woke = c(deadline_ns)
            if woke >= 0:
                return woke
            if woke != -errno.EINTR:
                raise OSError(-woke, f"clock_nanosleep: {os.strerror(-woke)}")
            # EINTR: Python runs pending signal handlers here (one that raises ends the
            # sleep); then sleep on to the same absolute deadline.
            self.interruptions += 1


class SpinFinishSleeper:
    """Sleep to ``spin_ns`` before the deadline, then spin on CLOCK_MONOTONIC up to it.

    The kernel's wake-up (and the cold-cache return into Python) then happens while the
    deadline is still ahead, so the loop starts within a clock read of it. Costs
    ``spin_ns`` of CPU per period; for a CPU reserved to the loop (isolcpus).
    """

    __slots__ = ("_sleep", "spin_ns")

    def __init__(self, spin_ns: int) -> None:
        self.spin_ns = int(spin_ns)
        self._sleep = AbsoluteSleeper().sleep_until

    def sleep_until(self, deadline_ns: int) -> None:
        early = deadline_ns - self.spin_ns
        if monotonic_ns() < early:
            self._sleep(early)
        while monotonic_ns() < deadline_ns:
            pass


_SLEEPER = AbsoluteSleeper()
sleep_until_ns = _SLEEPER.sleep_until
"""Module-level absolute sleep (for the loop's single thread); see :class:`AbsoluteSleeper`."""


# --------------------------------------------------------------------------- capabilities


def capability_mask(field_name: str = "CapEff", pid: int | str = "self") -> int:
    """A capability set of a process from /proc/PID/status (``CapEff``, ``CapAmb``, ...)."""
    with open(f"/proc/{pid}/status", encoding="ascii") as f:
        for line in f:
            if line.startswith(field_name + ":"):
                return int(line.split()[1], 16)
    raise ValueError(f"/proc/{pid}/status has no {field_name}")


def has_capability(cap: int, pid: int | str = "self") -> bool:
    """True when capability number ``cap`` is in the effective set of ``pid``."""
    return bool(capability_mask("CapEff", pid) >> cap & 1)


def parse_cpu_list(text: str | None) -> set[int]:
    """A kernel CPU list ('0-3,8,10-11') as a set; '' or None -> empty set."""
    cpus: set[int] = set()
    for part in (text or "").strip().split(","):
        part = part.strip()
        if not part:
            continue
        if "-" in part:
            lo, hi = part.split("-", 1)
            cpus.update(range(int(lo), int(hi.split(":")[0]) + 1))
        else:
            cpus.add(int(part))
    return cpus


def isolated_cpus() -> set[int]:
    """The kernel's isolated CPUs (:data:`ISOLATED_CPUS_PATH`; empty when none or unreadable)."""
    try:
        with open(ISOLATED_CPUS_PATH, encoding="ascii") as f:
            return parse_cpu_list(f.read())
    except OSError:
        return set()


def choose_loop_cpu(allowed: Iterable[int], isolated: Iterable[int]) -> tuple[int, str] | None:
    """The CPU a loop with no ``realtime.cpus`` pins itself to, and why: the last isolated
    CPU when the kernel has any (a process is often not allowed them by default, but may
    move there), else the last of the CPUs it may use. None with fewer than two allowed
    CPUs (nowhere to move the helper processes to)."""
    allowed, isolated = sorted(set(allowed)), sorted(set(isolated))
    if isolated and (set(allowed) - {isolated[-1]}):
        return isolated[-1], "isolated CPU"
    if len(allowed) < 2:
        return None
    return allowed[-1], "last CPU"


def _limit_text(value: int) -> str:
    return "unlimited" if value == resource.RLIM_INFINITY else str(value)


# --------------------------------------------------------------------------- configure


@dataclass
class RealtimeReport:
    """What :func:`configure_realtime` applied, and what it could not (with the fix)."""

    applied: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    sched_fifo_priority: int | None = None
    """The SCHED_FIFO priority in force, or None (SCHED_OTHER)."""
    cpus: tuple[int, ...] | None = None
    """The CPU affinity in force after the call."""
    pinned: tuple[int, ...] | None = None
    """The CPUs the loop was pinned to (given or chosen), or None (not pinned)."""
    placement: str = ""
    """One start-up line: where the loop runs and why (``loop on CPU 1 (chosen: ...)``)."""
    memory_locked: bool = False
    cpu_dma_latency_fd: int | None = None
    """Open /dev/cpu_dma_latency (the request holds while it stays open)."""

    @property
    def ok(self) -> bool:
        """True when everything asked for was applied."""
        return not self.warnings

    def lines(self) -> list[str]:
        """One line per fact, for the start-up log."""
        return [f"applied: {a}" for a in self.applied] + [f"warning: {w}" for w in self.warnings]

    def close(self) -> None:
        """Release the CPU wake-up latency request, if held."""
        if self.cpu_dma_latency_fd is not None:
            with contextlib.suppress(OSError):
                os.close(self.cpu_dma_latency_fd)
            self.cpu_dma_latency_fd = None


_FIX_SERVICE = "run it through systemd/hilrt.service (hilrt install-service)"


def _apply_affinity(cpus: Iterable[int], report: RealtimeReport, warn: bool = True) -> bool:
    wanted = sorted({int(c) for c in cpus})
    try:
        allowed = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, wanted)
    except OSError as exc:
        if warn:
            report.warnings.append(
                f"CPU affinity {wanted} not applied "
                f"({errno.errorcode.get(exc.errno, exc.errno)}): this process may use CPUs "
                f"{allowed} only (a cgroup cpuset or container limit); choose CPUs from that "
                "set or widen the cpuset (CPUAffinity= in the unit)"
            )
        return False
    report.cpus = report.pinned = tuple(sorted(os.sched_getaffinity(0)))
    report.applied.append(f"CPU affinity {list(report.cpus)}")
    return True


_CHOOSE_HINT = "set realtime.cpus to choose"


def _choose_affinity(report: RealtimeReport) -> None:
    """``cpus=AUTO_CPUS``, after the scheduler step: pin a SCHED_FIFO loop to the CPU
    :func:`choose_loop_cpu` picks (an isolated CPU it may not move to: the last allowed
    one instead). A loop at normal scheduling stays unpinned: the kernel may then move it
    off a busy CPU, which a pinned SCHED_OTHER thread would have to wait out."""
    allowed = sorted(os.sched_getaffinity(0))
    if report.sched_fifo_priority is None:
        report.placement = (
            f"loop not pinned (no SCHED_FIFO, CPUs {allowed}; {_CHOOSE_HINT} to pin it)"
        )
        return
    choice = choose_loop_cpu(allowed, isolated_cpus())
    if choice is None:
        report.placement = f"loop not pinned (one CPU: {allowed})"
        return
    cpu, why = choice
    if not _apply_affinity([cpu], report, warn=False):  # an isolated CPU outside the cpuset
        cpu, why = allowed[-1], "last CPU; the isolated ones are not allowed"
        _apply_affinity([cpu], report)
    report.placement = f"loop on CPU {cpu} (chosen: {why}; {_CHOOSE_HINT})"


def _apply_mlockall(report: RealtimeReport) -> None:
    soft, _hard = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    privileged = has_capability(CAP_IPC_LOCK)
    if soft != resource.RLIM_INFINITY and not privileged:
        # With a finite limit MCL_FUTURE would turn later allocations into MemoryError
        # once the limit is reached, mid-run: refuse instead of locking partially.
        report.warnings.append(
            f"memory not locked: RLIMIT_MEMLOCK is {_limit_text(soft)} bytes and the process "
            "lacks CAP_IPC_LOCK; set LimitMEMLOCK=infinity and AmbientCapabilities=CAP_IPC_LOCK "
            f"({_FIX_SERVICE}), or 'hilrt - memlock unlimited' in /etc/security/limits.d/, "
            "or setcap cap_ipc_lock+ep on the python binary"
        )
        return
    # Keep freed heap memory (no trim) and serve large blocks from the locked heap
    # rather than fresh mmaps, so the loop never page-faults after warm-up.
    _mallopt(M_TRIM_THRESHOLD, -1)
    _mallopt(M_MMAP_MAX, 0)
    if _mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        err = ctypes.get_errno()
        report.warnings.append(
            f"mlockall failed ({errno.errorcode.get(err, err)}: {os.strerror(err)}); "
            "RLIMIT_MEMLOCK "
            f"{_limit_text(soft)}, CAP_IPC_LOCK {'present' if privileged else 'missing'}; "
            f"in a container allow it (--cap-add IPC_LOCK, --ulimit memlock=-1) or {_FIX_SERVICE}"
        )
        return
    report.memory_locked = True
    report.applied.append("mlockall(MCL_CURRENT|MCL_FUTURE), malloc trim/mmap off")


def _apply_fifo(priority: int, report: RealtimeReport) -> None:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        soft, _hard = resource.getrlimit(resource.RLIMIT_RTPRIO)
        nice_cap = has_capability(CAP_SYS_NICE)
        if soft < priority and not nice_cap:
            why = f"RLIMIT_RTPRIO is {_limit_text(soft)} (< {priority}) and CAP_SYS_NICE is missing"
            fix = (
                f"set LimitRTPRIO={priority} and AmbientCapabilities=CAP_SYS_NICE "
                f"({_FIX_SERVICE}), or 'hilrt - rtprio {priority}' in /etc/security/limits.d/, "
                "or setcap cap_sys_nice+ep on the python binary"
            )
        else:
            why = "the kernel refused although the limit/capability allows it"
            fix = (
                "the cgroup has no real-time budget (cgroup v1 cpu.rt_runtime_us = 0, e.g. "
                "in a container: docker --cpu-rt-runtime=950000 --ulimit rtprio=99), "
                "or a seccomp/LSM policy blocks sched_setscheduler (RestrictRealtime=yes)"
            )
        report.warnings.append(f"SCHED_FIFO {priority} not permitted: {why}; fix: {fix}")
        return
    except OSError as exc:
        report.warnings.append(f"SCHED_FIFO {priority} not applied: {exc}")
        return
    report.sched_fifo_priority = os.sched_getparam(0).sched_priority
    report.applied.append(f"SCHED_FIFO priority {report.sched_fifo_priority}")


def _apply_dma_latency(latency_us: int, report: RealtimeReport) -> None:
    try:
        fd = os.open("/dev/cpu_dma_latency", os.O_WRONLY | os.O_CLOEXEC)
    except OSError as exc:
        report.warnings.append(
            f"/dev/cpu_dma_latency not set ({exc.strerror}): CPUs may enter deep idle states "
            "(add idle=poll or processor.max_cstate=1 to the kernel command line instead)"
        )
        return
    try:
        os.write(fd, struct.pack("i", int(latency_us)))
    except OSError as exc:  # the device refused the value: release it, warn, never raise
        os.close(fd)
        report.warnings.append(f"/dev/cpu_dma_latency not set ({exc.strerror})")
        return
    report.cpu_dma_latency_fd = fd
    report.applied.append(f"/dev/cpu_dma_latency {int(latency_us)} us")


def configure_realtime(
    priority: int | None,
    cpus: Iterable[int] | None = None,
    lock_memory: bool = True,
    cpu_dma_latency_us: int | None = None,
) -> RealtimeReport:
    """Make the calling thread real-time, as far as permitted; never raises for permissions.

    ``priority``: SCHED_FIFO priority 1..99 (None keeps SCHED_OTHER). ``cpus``: CPU
    numbers to pin to (None or ``[]`` keeps the affinity; :data:`AUTO_CPUS`: a SCHED_FIFO
    thread on two or more CPUs pins itself to the one :func:`choose_loop_cpu` picks).
    ``lock_memory``: ``mlockall`` current and future pages (only when RLIMIT_MEMLOCK is
    unlimited or CAP_IPC_LOCK is held). ``cpu_dma_latency_us``: hold a PM QoS request (as
    cyclictest does) while the report stays open. Order: affinity, memory, scheduler (so
    the FIFO thread never runs on a CPU it should not, and faults in its pages before it
    competes); a chosen CPU comes after the scheduler, whose outcome it depends on (still
    before the first tick). ``report.placement`` says where the loop runs and why.
    """
    if priority is not None and not 1 <= int(priority) <= 99:
        raise ValueError(f"SCHED_FIFO priority must be 1..99, got {priority}")
    report = RealtimeReport(cpus=tuple(sorted(os.sched_getaffinity(0))))
    auto = cpus == AUTO_CPUS
    if cpus and not auto:
        _apply_affinity(cpus, report)
    if lock_memory:
        _apply_mlockall(report)
    if cpu_dma_latency_us is not None:
        _apply_dma_latency(cpu_dma_latency_us, report)
    if priority is not None:
        _apply_fifo(int(priority), report)
    if auto:
        _choose_affinity(report)
    elif report.pinned is not None:
        report.placement = f"loop on {_cpus_text(report.pinned)} (given: realtime.cpus)"
    else:
        report.placement = f"loop not pinned (CPUs {list(report.cpus)})"
    return report


def _cpus_text(cpus: Iterable[int]) -> str:
    cpus = sorted(cpus)
    return f"CPU {cpus[0]}" if len(cpus) == 1 else f"CPUs {cpus}"


# --------------------------------------------------------------------------- garbage collector


class GcGuard:
    """Freeze and disable the cyclic garbage collector for the real-time phase.

    ``freeze()`` after warm-up: one full collection, then every surviving object
    moves to the permanent generation (``gc.freeze``) and automatic collection stops.
    ``restore()`` on exit: unfreeze and re-enable if it was enabled. Idempotent.
    """

    __slots__ = ("_frozen", "_was_enabled")

    def __init__(self) -> None:
        self._was_enabled = gc.isenabled()
        self._frozen = False

    def freeze(self) -> None:
        if self._frozen:
            return
        self._was_enabled = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()
        self._frozen = True

    def restore(self) -> None:
        if not self._frozen:
            return
        gc.unfreeze()
        if self._was_enabled:
            gc.enable()
        self._frozen = False

    @property
    def frozen(self) -> bool:
        return self._frozen


@contextlib.contextmanager
def gc_frozen() -> Iterator[GcGuard]:
    """``with gc_frozen(): run loop`` — GC frozen and off inside, restored after."""
    guard = GcGuard()
    guard.freeze()
    try:
        yield guard
    finally:
        guard.restore()


# --------------------------------------------------------------------------- helper processes


@dataclass
class HelperPlacement:
    """Where :func:`place_helpers` put the loop's helper processes, for the start-up report."""

    pids: dict[str, int]
    """Helper name -> process id (every thread of each was placed)."""
    cpus: tuple[int, ...] | None = None
    """The CPU affinity applied, or None (left as spawned)."""
    nice: int | None = None
    """The niceness applied (with SCHED_BATCH), or None (left as spawned)."""
    warnings: list[str] = field(default_factory=list)

    def line(self) -> str:
        """One line: which processes, where, at which priority."""
        who = ", ".join(f"{name} {pid}" for name, pid in self.pids.items()) or "none"
        where = "CPUs as spawned" if self.cpus is None else f"CPUs {list(self.cpus)}"
        prio = "priority as spawned" if self.nice is None else f"SCHED_BATCH nice {self.nice}"
        return f"helper processes ({who}): {where}, {prio}"


def helper_cpus(setting: str | list[int] | None, loop_cpus: Iterable[int] | None, pid: int):
    """The CPUs for a helper process ``pid``: ``"auto"`` the CPUs it may use that the loop
    is not pinned to (None when the loop is not pinned or nothing else is left), a list as
    given, None: leave."""
    if setting is None:
        return None
    if setting != "auto":
        return tuple(sorted(set(setting)))
    if not loop_cpus:
        return None
    others = sorted(os.sched_getaffinity(pid) - set(loop_cpus))
    return tuple(others) or None


LIVE_NICE_OFFSET = 10
"""How much nicer than the logger the live process runs: on a busy machine the logger, which
must write every tick, gets the CPU first; a starved live view drops frames, never records."""
HELPER_NICE_OFFSETS = {"live": LIVE_NICE_OFFSET}
"""Per helper name, niceness added to ``nice`` (relative: the order between helpers stays)."""


def place_helpers(
    pids: dict[str, int],
    *,
    loop_cpus: Iterable[int] | None,
    cpus: str | list[int] | None = "auto",
    nice: int | None,
) -> HelperPlacement:
    """Move every thread of each helper process (logger, live server) off the loop's CPUs
    (:func:`helper_cpus`) and to SCHED_BATCH at ``nice`` plus the helper's
    :data:`HELPER_NICE_OFFSETS` (the live process below the logger; None: leave). Never
    raises; a step not permitted becomes a warning (a process gone meanwhile is skipped)."""
    loop_cpus = None if loop_cpus is None else sorted(loop_cpus)
    placed = HelperPlacement(dict(pids), nice=nice)
    for name, pid in pids.items():
        try:
            want = helper_cpus(cpus, loop_cpus, pid)
            tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
        except OSError:
            continue
        for tid in tids:
            try:
                if want is not None:
                    os.sched_setaffinity(tid, want)
                    placed.cpus = want
                if nice is not None:
                    os.sched_setscheduler(tid, os.SCHED_BATCH, os.sched_param(0))
                    own = min(19, nice + HELPER_NICE_OFFSETS.get(name, 0))
                    os.setpriority(os.PRIO_PROCESS, tid, own)
            except ProcessLookupError:
                continue  # the thread ended meanwhile
            except OSError as exc:
                placed.warnings.append(f"{name} process {pid} not placed: {exc.strerror}")
                break
    return placed
