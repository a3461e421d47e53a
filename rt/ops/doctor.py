"""Real-time readiness checks for ``hilrt doctor``: each a row saying what to fix.

A :class:`Check` has a status: ``ok``, ``fix`` (should be fixed before a real run:
``hilrt doctor`` exits 1) or ``info`` (advice that does not block). The readers
take the text of the kernel files as arguments so the decisions are testable on
real strings; :func:`system_checks` reads the running machine.

Driver self-tests: ``hilrt doctor --driver NAME [--driver-config FILE]`` calls the
driver's :meth:`~hilrt.rt.driver.interface.DaqDriver.self_test` classmethod (the interface's
default configures the driver) and adds its rows (:class:`Check` or
``(name, status, value, fix)`` tuples).
"""

from __future__ import annotations

import glob
import os
import resource
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hilrt.rt.core.realtime import (
    CAP_IPC_LOCK,
    CAP_NAMES,
    CAP_SYS_NICE,
    ISOLATED_CPUS_PATH,
    capability_mask,
    choose_loop_cpu,
    isolated_cpus,
    parse_cpu_list,
)
from hilrt.rt.driver.interface import DaqDriver, DriverContext
from hilrt.rt.errors import InputError

OK, FIX, INFO = "ok", "fix", "info"
STATUSES = (OK, FIX, INFO)

LATENCY_P999_FRACTION = 0.25
"""Latency verdict: p99.9 must stay below this fraction of the period, and max below
one period (a wake-up later than a period is a missed deadline)."""


@dataclass(frozen=True)
class Check:
    """One row of the doctor's table."""

    name: str
    status: str
    value: str
    fix: str = ""

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"Check status must be one of {STATUSES}, got {self.status!r}")


def _read(path: str) -> str | None:
    try:
        return Path(path).read_text(encoding="utf-8", errors="replace").strip()
    except OSError:
        return None


# --------------------------------------------------------------------------- kernel


def preempt_model(
    realtime_flag: str | None, uname_version: str, debug_preempt: str | None
) -> tuple[str, bool]:
    """(model name, is PREEMPT_RT) from /sys/kernel/realtime, ``uname -v`` and
    /sys/kernel/debug/sched/preempt (dynamic preemption: the current model is in
    parentheses, e.g. 'none voluntary (full)')."""
    if (realtime_flag or "").strip() == "1" or "PREEMPT_RT" in uname_version:
        return "PREEMPT_RT", True
    if debug_preempt and "(" in debug_preempt:
        current = debug_preempt.split("(", 1)[1].split(")", 1)[0]
        return f"PREEMPT_DYNAMIC ({current})", False
    for tag in ("PREEMPT_DYNAMIC", "PREEMPT_VOLUNTARY", "PREEMPT_NONE", "PREEMPT"):
        if tag in uname_version.split():
            return tag, False
    return "no forced preemption (server kernel)", False


def check_kernel() -> Check:
    model, is_rt = preempt_model(
        _read("/sys/kernel/realtime"),
        os.uname().version,
        _read("/sys/kernel/debug/sched/preempt"),
    )
    if is_rt:
        return Check("kernel preemption", OK, model)
    return Check(
        "kernel preemption",
        FIX,
        model,
        "boot a PREEMPT_RT kernel (Debian: apt install linux-image-rt-amd64)",
    )


# --------------------------------------------------------------------------- limits, caps


def _lim(v: int) -> str:
    return "unlimited" if v == resource.RLIM_INFINITY else str(v)


def check_rtprio(priority: int, cap_eff: int) -> Check:
    soft, hard = resource.getrlimit(resource.RLIMIT_RTPRIO)
    value = f"soft {_lim(soft)}, hard {_lim(hard)}"
    if cap_eff >> CAP_SYS_NICE & 1:
        return Check("RLIMIT_RTPRIO", OK, value + " (CAP_SYS_NICE held)")
    if soft == resource.RLIM_INFINITY or soft >= priority:
        return Check("RLIMIT_RTPRIO", OK, value)
    return Check(
        "RLIMIT_RTPRIO",
        FIX,
        value + f" < priority {priority}",
        f"run as the service (LimitRTPRIO={priority}, AmbientCapabilities=CAP_SYS_NICE) or add "
        f"'{_user()} - rtprio {priority}' to /etc/security/limits.d/hilrt.conf",
    )


def check_memlock(cap_eff: int) -> Check:
    soft, hard = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    value = f"soft {_lim(soft)}, hard {_lim(hard)}"
    if cap_eff >> CAP_IPC_LOCK & 1:
        return Check("RLIMIT_MEMLOCK", OK, value + " (CAP_IPC_LOCK held)")
    if soft == resource.RLIM_INFINITY:
        return Check("RLIMIT_MEMLOCK", OK, value)
    return Check(
        "RLIMIT_MEMLOCK",
        FIX,
        value + " (mlockall needs unlimited)",
        "run as the service (LimitMEMLOCK=infinity, AmbientCapabilities=CAP_IPC_LOCK) or add "
        f"'{_user()} - memlock unlimited' to /etc/security/limits.d/hilrt.conf",
    )


def check_capabilities(cap_eff: int) -> Check:
    held = [name for num, name in sorted(CAP_NAMES.items()) if cap_eff >> num & 1]
    value = ", ".join(held) or "none of CAP_SYS_NICE, CAP_IPC_LOCK"
    if os.geteuid() == 0:
        value = f"root; {value}"
    return Check("capabilities", INFO, value, "the service runs as user hilrt with these two")


def _user() -> str:
    import pwd

    try:
        return pwd.getpwuid(os.geteuid()).pw_name
    except KeyError:
        return str(os.geteuid())


# --------------------------------------------------------------------------- CPUs


GOVERNOR_GLOB = "/sys/devices/system/cpu/cpu[0-9]*/cpufreq/scaling_governor"


def check_governor(sysfs_glob: str = GOVERNOR_GLOB) -> Check:
    governors = {}
    for path in sorted(glob.glob(sysfs_glob)):
        cpu = path.split("/cpu/")[1].split("/")[0]
        governors[cpu] = _read(path) or "?"
    if not governors:
        return Check("CPU frequency governor", INFO, "no cpufreq (fixed frequency or a VM)")
    kinds = sorted(set(governors.values()))
    value = ", ".join(kinds)
    if kinds == ["performance"]:
        return Check("CPU frequency governor", OK, value)
    return Check(
        "CPU frequency governor",
        FIX,
        value,
        "cpupower frequency-set -g performance (or echo performance > .../scaling_governor)",
    )


def _loop_cpu_or_last(loop_cpu: int | None) -> int:
    """The loop's CPU, or (none given) the one a run with no ``realtime.cpus`` pins itself
    to (:func:`hilrt.rt.core.realtime.choose_loop_cpu`), else the last CPU."""
    if loop_cpu is not None:
        return loop_cpu
    chosen = choose_loop_cpu(os.sched_getaffinity(0), isolated_cpus())
    return chosen[0] if chosen else (os.cpu_count() or 1) - 1


def check_isolation(loop_cpu: int | None, isolated_text: str | None, cmdline: str) -> Check:
    isolated = parse_cpu_list(isolated_text)
    args = {a.split("=", 1)[0]: a.split("=", 1)[-1] for a in cmdline.split()}
    extra = [k for k in ("nohz_full", "rcu_nocbs", "irqaffinity") if k in args]
    value = f"isolated {sorted(isolated) or 'none'}"
    if extra:
        value += f"; {', '.join(extra)} set"
    cpu = _loop_cpu_or_last(loop_cpu)
    fix = f"boot with isolcpus={cpu} nohz_full={cpu} rcu_nocbs={cpu} and run the loop on CPU {cpu}"
    if not isolated:
        return Check("isolated CPUs", FIX, value, fix)
    if loop_cpu is not None and loop_cpu not in isolated:
        return Check("isolated CPUs", FIX, value + f"; loop CPU {loop_cpu} not isolated", fix)
    return Check("isolated CPUs", OK, value)


def overrun_hint() -> str:
    """What a run says at its first overrun: the likely cause on this machine (the kernel and
    CPU-isolation checks that want fixing) and where to look next."""
    kernel = check_kernel()
    isolated = _read(ISOLATED_CPUS_PATH)
    causes = [f"a kernel without PREEMPT_RT ({kernel.value})"] if kernel.status == FIX else []
    if check_isolation(None, isolated, _read("/proc/cmdline") or "").status == FIX:
        causes.append("no isolated CPU for the loop")
    why = " and ".join(causes) if causes else "other work on the loop's CPU"
    return f"Likely cause: {why}; run `hilrt doctor` for what to fix. Further overruns: counts only"


def device_irqs_on(cpu: int, interrupts_text: str, affinity: Mapping[int, str]) -> list[str]:
    """Device interrupts (numbered lines of /proc/interrupts) delivered to ``cpu``: their
    ``effective_affinity_list`` (``affinity``, by IRQ number) holds it and they have fired
    there. Returned as ``"NAME (N on CPU cpu)"``, busiest first."""
    lines = interrupts_text.splitlines()
    n_cpus = len(lines[0].split()) if lines else 0
    if cpu >= n_cpus:
        return []
    found = []
    for line in lines[1:]:
        head, _, rest = line.partition(":")
        if not head.strip().isdigit():
            continue
        irq, fields = int(head), rest.split()
        counts = fields[:n_cpus]
        if len(counts) < n_cpus or not all(c.isdigit() for c in counts):
            continue
        if cpu in parse_cpu_list(affinity.get(irq)) and int(counts[cpu]) > 0:
            found.append((int(counts[cpu]), f"{fields[-1]} ({counts[cpu]} on CPU {cpu})"))
    return [name for _, name in sorted(found, reverse=True)]


def check_irq_affinity(loop_cpu: int | None, interrupts_text: str | None, affinity) -> Check:
    """Device interrupts on the loop's CPU: each one delays the wake-up it lands on (a
    disk's completions while the logger writes, a network card's)."""
    cpu = _loop_cpu_or_last(loop_cpu)
    if interrupts_text is None:
        return Check("device IRQs on loop CPU", INFO, "no /proc/interrupts")
    on = device_irqs_on(cpu, interrupts_text, affinity)
    if not on:
        return Check("device IRQs on loop CPU", OK, f"none on CPU {cpu}")
    others = ",".join(str(c) for c in range(os.cpu_count() or 1) if c != cpu) or "0"
    return Check(
        "device IRQs on loop CPU",
        FIX,
        "; ".join(on[:3]) + (f"; +{len(on) - 3} more" if len(on) > 3 else ""),
        f"boot with irqaffinity={others}, or echo {others} > /proc/irq/N/smp_affinity_list",
    )


def _irq_affinities(root: str = "/proc/irq") -> dict[int, str]:
    out = {}
    for d in Path(root).glob("[0-9]*"):
        text = _read(str(d / "effective_affinity_list")) or _read(str(d / "smp_affinity_list"))
        if text is not None:
            out[int(d.name)] = text
    return out


def check_smt(active_text: str | None) -> Check:
    active = (active_text or "").strip()
    if active == "1":
        return Check(
            "SMT (hyper-threading)",
            INFO,
            "on",
            "nosmt on the kernel command line, or isolate the loop CPU's sibling too",
        )
    return Check("SMT (hyper-threading)", OK, "off" if active == "0" else "not supported")


def check_rt_throttling(runtime_text: str | None) -> Check:
    value = (runtime_text or "?").strip()
    if value == "-1":
        return Check("RT throttling", INFO, "off", "a runaway SCHED_FIFO loop can hang its CPU")
    return Check("RT throttling", OK, f"sched_rt_runtime_us {value}")


# --------------------------------------------------------------------------- latency


def latency_check(name: str, summary: Mapping[str, float], period_ns: int) -> Check:
    """A latency row: p50/p99/p99.9/max in us; ``fix`` when p99.9 > 25 % of the period
    or max > one period."""
    value = "p50 {:.1f}, p99 {:.1f}, p99.9 {:.1f}, max {:.1f} us (n={})".format(
        summary["p50"] / 1e3,
        summary["p99"] / 1e3,
        summary["p99.9"] / 1e3,
        summary["max"] / 1e3,
        int(summary["n"]),
    )
    bad = summary["p99.9"] > LATENCY_P999_FRACTION * period_ns or summary["max"] > period_ns
    if summary["n"] == 0 or np.isnan(summary["p99.9"]):
        return Check(name, FIX, "no samples")
    if bad:
        return Check(
            name,
            FIX,
            value,
            f"p99.9 must be < {LATENCY_P999_FRACTION * period_ns / 1e3:.0f} us and max < "
            f"{period_ns / 1e3:.0f} us: fix the rows above (RT kernel, isolation, governor)",
        )
    return Check(name, OK, value)


def latency_checks(period_ns: int, seconds: float, priority: int, cpu: int | None) -> list[Check]:
    from hilrt.rt.ops.latency import (
        fifo_permitted,
        measure_cyclictest,
        measure_ratekeeper,
        summarize_ns,
    )

    prio = priority if fifo_permitted(priority) else None
    tag = f"{period_ns / 1e3:g} us, " + (f"FIFO {prio}" if prio else "SCHED_OTHER")
    rows = [
        latency_check(
            f"latency RateKeeper ({tag})",
            summarize_ns(measure_ratekeeper(period_ns, seconds, priority=prio, cpu=cpu)),
            period_ns,
        )
    ]
    try:
        cyc = measure_cyclictest(period_ns, seconds, priority=prio, cpu=cpu)
    except RuntimeError as exc:
        rows.append(Check(f"latency cyclictest ({tag})", INFO, f"failed: {exc}"))
        return rows
    if cyc is None:
        rows.append(Check("latency cyclictest", INFO, "not installed", "apt-get install rt-tests"))
    else:
        row = latency_check(f"latency cyclictest ({tag})", summarize_ns(cyc), period_ns)
        # cyclictest is the reference for the machine, not an action of its own.
        rows.append(Check(row.name, INFO if row.status == FIX else row.status, row.value))
    return rows


# --------------------------------------------------------------------------- drivers


def driver_checks(
    cls: type[DaqDriver], config: Mapping[str, Any], context: DriverContext
) -> list[Check]:
    """The rows of ``cls.self_test`` (the interface's default: the driver configures).

    A self-test that raises InputError is bad input (exit 2); any other exception is a
    finding (a FIX row), not a doctor crash."""
    name = cls.name or cls.__name__
    rows: list[Check] = []
    try:
        for item in cls.self_test(config, context):
            rows.append(item if isinstance(item, Check) else Check(*item))
    except InputError:
        raise
    except Exception as exc:
        rows.append(Check(f"driver {name}", FIX, f"self-test raised {type(exc).__name__}: {exc}"))
    return rows or [Check(f"driver {name}", INFO, "self-test returned no rows")]


# --------------------------------------------------------------------------- compiled tick


def check_compiled_tick(kernel, unavailable_reason: str) -> Check:
    """The compiled tick (hilrt.rt.core.kernel.load's result and reason): built at install,
    loadable and passing its known-answer check on the reference controller, or why not."""
    from hilrt.rt.core import kernel as kn
    from hilrt.rt.core import kernel_check

    name = "compiled tick"
    if kernel is None:
        if unavailable_reason.startswith("disabled"):
            return Check(name, INFO, f"{unavailable_reason}: the Python tick runs (slower)")
        if unavailable_reason.startswith("not built"):
            return Check(name, FIX, "not built at install: the Python tick runs (slower)", kn.FIX)
        return Check(
            name, FIX, unavailable_reason, "reinstall hilrt (pip install --force-reinstall)"
        )
    cf, amp = kernel_check.reference_controller(1e-4)
    why = kernel_check.known_answer(kernel, cf, amp, 100_000)
    if why is not None:
        return Check(
            name,
            FIX,
            f"failed its known-answer check ({why})",
            "reinstall hilrt (pip install --force-reinstall)",
        )
    return Check(name, OK, f"built at install and verified ({kernel.path.name})")


# --------------------------------------------------------------------------- all


def system_checks(priority: int, loop_cpu: int | None) -> list[Check]:
    """Every non-measuring check of the running machine and process."""
    cap_eff = capability_mask("CapEff")
    return [
        check_kernel(),
        _compiled_tick_row(),
        check_rtprio(priority, cap_eff),
        check_memlock(cap_eff),
        check_capabilities(cap_eff),
        check_governor(),
        check_isolation(loop_cpu, _read(ISOLATED_CPUS_PATH), _read("/proc/cmdline") or ""),
        check_irq_affinity(loop_cpu, _read("/proc/interrupts"), _irq_affinities()),
        check_smt(_read("/sys/devices/system/cpu/smt/active")),
        check_rt_throttling(_read("/proc/sys/kernel/sched_rt_runtime_us")),
        check_stale_shm(),
    ]


def _compiled_tick_row() -> Check:
    from hilrt.rt.core import kernel as kn

    return check_compiled_tick(kn.load(), kn.unavailable_reason)


def check_stale_shm() -> Check:
    """Shared memory left by killed runs (owner dead): removed, and said so."""
    from hilrt.rt.shmnames import remove_stale

    names, freed = remove_stale()
    if not names:
        return Check("stale shared memory", OK, "none")
    return Check("stale shared memory", INFO, f"removed {len(names)} ({freed / 1e6:.1f} MB)")


TABLE_WIDTH = 100
"""The doctor's table fits this many columns: long cells wrap within their column."""


def format_table(rows: Iterable[Check], width: int = TABLE_WIDTH) -> str:
    """The rows as an aligned text table (check, status, value, fix) at most ``width``
    columns wide: the value and fix columns wrap."""
    import textwrap

    header = ("check", "status", "value", "fix")
    cells = [header] + [(r.name, r.status.upper(), r.value, r.fix) for r in rows]
    name_w, status_w = (max(len(c[i]) for c in cells) for i in range(2))
    room = width - name_w - status_w - 6
    value_w = min(max(len(c[2]) for c in cells), max(room // 2, 10))
    fix_w = max(room - value_w, 10)
    lines = []
    for c in cells:
        value = textwrap.wrap(c[2], value_w) or [""]
        fix = textwrap.wrap(c[3], fix_w) or [""]
        for k in range(max(len(value), len(fix))):
            first = k == 0
            lines.append(
                f"{c[0] if first else '':<{name_w}}  {c[1] if first else '':<{status_w}}  "
                f"{value[k] if k < len(value) else '':<{value_w}}  "
                f"{fix[k] if k < len(fix) else ''}".rstrip()
            )
        if c is header:
            lines.append("-" * width)
    return "\n".join(lines)


def exit_status(rows: Iterable[Check]) -> int:
    """0 when no row needs fixing, else 1."""
    return 1 if any(r.status == FIX for r in rows) else 0


def doctor(
    *,
    config: str | None = None,
    period_us: float | None = None,
    priority: int | None = None,
    cpu: int | None = None,
    seconds: float = 3.0,
    driver: str | None = None,
    driver_config: str | None = None,
) -> int:
    """``hilrt doctor``: print the table of checks and the verdict; returns the exit status
    (0 ready, 1 something to fix). The loop's period (us, default 200), SCHED_FIFO
    priority (default 80) and CPU (default the last) come from the arguments, else from
    the run config ``config``; ``seconds`` of latency measurement per tool (0 skips it);
    ``driver``'s self-test with its YAML ``driver_config`` (or a run config's driver:)."""
    from hilrt.rt.errors import InputError

    if config is not None:  # the run config's figures, unless given on the command line
        from hilrt.rt.formats.runconfig import load_run_config

        cfg = load_run_config(config)
        if period_us is None:
            period_us = cfg.period_ns / 1e3
        if priority is None and cfg.priority is not None:
            priority = cfg.priority
        if cpu is None and cfg.cpus:
            cpu = cfg.cpus[0]
    period_us = 200.0 if period_us is None else period_us
    priority = 80 if priority is None else priority
    if not 1 <= priority <= 99:
        raise InputError(None, "--priority", f"must be 1..99, got {priority}")
    if period_us <= 0:
        raise InputError(None, "--period-us", f"must be > 0, got {period_us}")
    ncpu = os.cpu_count() or 1
    if cpu is not None and not 0 <= cpu < ncpu:
        raise InputError(None, "--cpu", f"no CPU {cpu} (this machine has 0..{ncpu - 1})")
    period_ns = round(period_us * 1000)
    measure_cpu = cpu if cpu is not None else ncpu - 1
    driver_cls = driver_cfg = None
    if driver is not None:  # resolve before measuring: bad input fails fast
        from hilrt.rt.driver.registry import driver_class
        from hilrt.rt.formats.yamlio import load_yaml_mapping

        driver_cls = driver_class(driver, None, "--driver")
        driver_cfg = load_yaml_mapping(driver_config) if driver_config else {}
        section = driver_cfg.get("driver")
        if isinstance(section, dict):  # a whole run config: use its driver section
            driver_cfg = {k: v for k, v in section.items() if k != "name"}

    rows = system_checks(priority, cpu)
    if seconds > 0:
        rows += latency_checks(period_ns, seconds, priority, measure_cpu)
    if driver_cls is not None:
        context = DriverContext(
            period_ns=period_ns,
            source=driver_config,
            base_dir=Path(driver_config).parent if driver_config else None,
        )
        rows += driver_checks(driver_cls, driver_cfg, context)
    print(format_table(rows))
    status = exit_status(rows)
    print("ready" if status == 0 else "not ready: fix the rows marked FIX")
    return status
