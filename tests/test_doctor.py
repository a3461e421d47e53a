"""hilrt doctor: the decisions on real kernel strings, the numbers against independent
computations, and the real CLI (as root and as an unprivileged user) with its exit codes."""

from __future__ import annotations

import os
import resource
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hilrt.rt.driver.interface import DaqDriver, DriverContext
from hilrt.rt.errors import InputError
from hilrt.rt.ops.doctor import (
    FIX,
    INFO,
    OK,
    Check,
    check_compiled_tick,
    check_irq_affinity,
    check_isolation,
    check_memlock,
    check_rtprio,
    check_smt,
    device_irqs_on,
    driver_checks,
    exit_status,
    format_table,
    latency_check,
    parse_cpu_list,
    preempt_model,
)
from hilrt.rt.ops.latency import measure_cyclictest, measure_ratekeeper, summarize_ns

IS_ROOT = os.geteuid() == 0


def test_preempt_model_from_real_kernel_strings():
    assert preempt_model("1", "#1 SMP PREEMPT_DYNAMIC", None) == ("PREEMPT_RT", True)
    rt = "#1 SMP PREEMPT_RT Debian 6.1.119-1 (2024-11-22)"
    assert preempt_model(None, rt, None) == ("PREEMPT_RT", True)
    dyn = "#1 SMP PREEMPT_DYNAMIC Debian 6.1.119-1 (2024-11-22)"
    assert preempt_model(None, dyn, "none voluntary (full) lazy") == (
        "PREEMPT_DYNAMIC (full)",
        False,
    )
    assert preempt_model(None, dyn, None) == ("PREEMPT_DYNAMIC", False)
    assert preempt_model(None, "#1 SMP PREEMPT Tue Jan 2", None) == ("PREEMPT", False)
    assert not preempt_model("0", "#1 SMP Debian 6.1.119-1", None)[1]


def test_cpu_list_parser_matches_the_kernel_view():
    assert parse_cpu_list("0-3,8,10-11") == {0, 1, 2, 3, 8, 10, 11}
    assert parse_cpu_list("") == set() and parse_cpu_list(None) == set()
    online = Path("/sys/devices/system/cpu/online").read_text()
    assert parse_cpu_list(online) == set(range(os.cpu_count()))


def test_isolation_check():
    assert check_isolation(1, "", "quiet").status == FIX
    assert check_isolation(1, "1", "isolcpus=1 nohz_full=1").status == OK
    row = check_isolation(0, "1", "isolcpus=1")
    assert row.status == FIX and "loop CPU 0 not isolated" in row.value
    assert "isolcpus=0" in row.fix


def test_smt_check():
    assert check_smt("1").status == INFO and check_smt("0").status == OK


def test_limit_checks_follow_this_process():
    soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
    row = check_rtprio(80, cap_eff=0)  # judged without capabilities
    assert row.status == (OK if soft == resource.RLIM_INFINITY or soft >= 80 else FIX)
    assert check_rtprio(80, cap_eff=1 << 23).status == OK
    mem_soft, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    row = check_memlock(cap_eff=0)
    assert row.status == (OK if mem_soft == resource.RLIM_INFINITY else FIX)
    assert check_memlock(cap_eff=1 << 14).status == OK


def test_summary_matches_a_hand_computed_percentile():
    rng = np.random.default_rng(7)
    a = rng.integers(1_000, 90_000, size=1001)
    s = summarize_ns(a)
    srt = np.sort(a)
    for key, q in (("p50", 50), ("p99", 99), ("p99.9", 99.9)):
        pos = q / 100 * (len(srt) - 1)  # linear interpolation between order statistics
        lo = int(np.floor(pos))
        expected = srt[lo] + (pos - lo) * (srt[min(lo + 1, len(srt) - 1)] - srt[lo])
        assert s[key] == pytest.approx(expected)
    assert s["max"] == srt[-1] and s["n"] == 1001


def test_latency_verdict_thresholds():
    period = 200_000
    good = summarize_ns(np.full(1000, 10_000))
    assert latency_check("x", good, period).status == OK
    late_tail = summarize_ns(np.r_[np.full(990, 10_000), np.full(10, 60_000)])
    assert latency_check("x", late_tail, period).status == FIX  # p99.9 > 50 us
    one_miss = summarize_ns(np.r_[np.full(99_999, 10_000), [250_000]])
    row = latency_check("x", one_miss, period)
    assert row.status == FIX and "max 250.0" in row.value


def test_measurements_record_one_latency_per_cycle():
    period = 1_000_000
    a = measure_ratekeeper(period, 0.2, warmup_s=0.05)
    assert a.dtype == np.int64 and len(a) == 200 and a.min() >= 0
    c = measure_cyclictest(period, 0.2, warmup_s=0.05)
    if c is not None:  # rt-tests installed
        assert len(c) == 200 and c.min() >= 0


class _Driver(DaqDriver):
    """A driver whose self-test reports what it was given; the hooks do nothing."""

    name = "fake"
    CONFIG_KEYS = ("gain",)
    configured = 0

    def on_configure(self):
        type(self).configured += 1

    def on_activate(self):
        pass

    def on_deactivate(self):
        pass

    def read(self, reading, tick, t_ns):
        pass

    def write(self, command, tick, t_ns):
        pass


class _Reporting(_Driver):
    @classmethod
    def self_test(cls, config, context):
        yield Check("fake link", OK, f"period {context.period_ns} ns, gain {config['gain']}")
        yield ("fake amplifier", FIX, "no response", "check the cable")


class _Crashing(_Driver):
    name = "crash"

    @classmethod
    def self_test(cls, config, context):
        raise RuntimeError("boom")


class _BadConfig(_Driver):
    name = "badcfg"

    @classmethod
    def self_test(cls, config, context):
        raise InputError(context.source, "driver.gain", "missing")


class _Silent(_Driver):
    name = "silent"

    @classmethod
    def self_test(cls, config, context):
        return iter(())


def test_driver_self_test_hook():
    rows = driver_checks(_Reporting, {"gain": 2}, DriverContext(period_ns=200_000))
    assert [r.status for r in rows] == [OK, FIX]
    assert rows[0].value == "period 200000 ns, gain 2" and rows[1].fix == "check the cable"
    assert exit_status(rows) == 1
    crash = driver_checks(_Crashing, {}, DriverContext(period_ns=1))
    assert crash[0].status == FIX and "RuntimeError: boom" in crash[0].value
    assert driver_checks(_Silent, {}, DriverContext(period_ns=1))[0].status == INFO
    with pytest.raises(InputError) as err:
        driver_checks(_BadConfig, {}, DriverContext(period_ns=1, source="d.yaml"))
    assert str(err.value).startswith("d.yaml: driver.gain: ")


def test_default_self_test_configures_and_releases_the_driver():
    before = _Driver.configured
    rows = driver_checks(_Driver, {"name": "fake", "gain": 2}, DriverContext(period_ns=1))
    assert [(r.name, r.status) for r in rows] == [("driver fake", OK)]
    assert _Driver.configured == before + 1
    with pytest.raises(InputError) as err:  # bad input is exit 2, not a FIX row
        driver_checks(_Driver, {"gian": 2}, DriverContext(period_ns=1, source="d.yaml"))
    assert str(err.value).startswith("d.yaml: driver.gian: unknown key")
    assert _Driver.configured == before + 1  # refused before on_configure


def test_table_has_every_row_and_exit_status_follows_fix_rows():
    rows = [Check("a", OK, "1"), Check("b", INFO, "2", "do x")]
    assert exit_status(rows) == 0
    table = format_table(rows).splitlines()
    assert len(table) == 4 and table[0].split()[:3] == ["check", "status", "value"]
    assert table[3].split()[:3] == ["b", "INFO", "2"] and table[3].endswith("do x")
    assert exit_status([*rows, Check("c", FIX, "3")]) == 1
    with pytest.raises(ValueError):
        Check("d", "bad", "")


def doctor(*args: str, prefix: tuple[str, ...] = ()) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*prefix, sys.executable, "-m", "hilrt.tools.cli.main", "doctor", *args],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def _status_column(stdout: str) -> dict[str, str]:
    rows = {}
    for line in stdout.splitlines()[2:]:
        for status in (" OK ", " FIX ", " INFO "):
            if status in line:
                rows[line.split(status)[0].strip()] = status.strip()
    return rows


def test_doctor_cli_table_and_exit_code():
    done = doctor("--seconds", "0.3", "--cpu", str(os.cpu_count() - 1))
    assert done.returncode in (0, 1), done.stderr
    rows = _status_column(done.stdout)
    for name in ("kernel preemption", "RLIMIT_RTPRIO", "RLIMIT_MEMLOCK", "isolated CPUs"):
        assert name in rows
    assert any(n.startswith("latency RateKeeper") for n in rows)
    assert any(n.startswith("latency cyclictest") for n in rows)
    assert done.returncode == (1 if "FIX" in rows.values() else 0)
    if IS_ROOT:
        assert rows["RLIMIT_RTPRIO"] == "OK"  # root holds CAP_SYS_NICE


@pytest.mark.skipif(
    not (IS_ROOT and shutil.which("setpriv") and shutil.which("prlimit")),
    reason="needs root, setpriv and prlimit",
)
def test_doctor_without_privileges_says_what_to_fix():
    # uid 0 with every capability dropped (bounding set empty) and the distribution's
    # default limits: like a normal user, but able to read a venv under /root.
    drop = ("prlimit", "--rtprio=0:0", "--memlock=65536:65536", "setpriv")
    drop += ("--inh-caps=-all", "--bounding-set=-all", "--")
    done = doctor("--seconds", "0", prefix=drop)
    assert done.returncode == 1, done.stderr
    rows = _status_column(done.stdout)
    assert rows["RLIMIT_RTPRIO"] == "FIX" and rows["RLIMIT_MEMLOCK"] == "FIX"
    assert "LimitRTPRIO=80" in done.stdout and "memlock unlimited" in done.stdout


def test_doctor_runs_an_installed_drivers_hook():
    from hilrt.rt.paths import CONFIG_DIR

    # the sim driver has no self-test of its own: the interface's default configures it
    done = doctor(
        "--seconds", "0", "--driver", "sim", "--driver-config", str(CONFIG_DIR / "bench.yaml")
    )
    assert done.returncode in (0, 1), done.stderr
    assert _status_column(done.stdout).get("driver sim") == "OK", done.stdout
    # with no section the sim driver lacks its plant: bad input, exit 2, one line
    done = doctor("--seconds", "0", "--driver", "sim")
    assert done.returncode == 2 and "driver.plant" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1


def test_doctor_bad_input_exits_2():
    done = doctor("--priority", "120", "--seconds", "0")
    assert done.returncode == 2 and "--priority" in done.stderr
    done = doctor("--driver", "no-such-driver", "--seconds", "0")
    assert done.returncode == 2 and "no-such-driver" in done.stderr


def test_doctor_takes_the_loop_figures_from_a_run_config(tmp_path):
    from hilrt.rt.paths import CONFIG_DIR

    done = doctor("--config", str(CONFIG_DIR / "can.yaml"), "--seconds", "0.2")
    assert done.returncode in (0, 1), done.stderr
    rows = _status_column(done.stdout)
    # config/can.yaml runs at 1 kHz with FIFO 80: the latency rows measure at that period
    assert any(n.startswith("latency RateKeeper (1000 us") for n in rows), rows
    bad = tmp_path / "run.yaml"
    bad.write_text("format: hilrt.run/1\nloop: {rate_hz: -5}\ndriver: {name: sim}\n")
    done = doctor("--config", str(bad), "--seconds", "0")
    assert done.returncode == 2 and "loop.rate_hz" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1


INTERRUPTS = """\
           CPU0       CPU1
 26:          0          1  IO-APIC   4-edge      ttyS0
 36:          0      73041 PCI-MSIX-0000:00:02.0   1-edge      virtio1-req.0
 39:       4800          0 PCI-MSIX-0000:00:03.0   2-edge      virtio2-output.0
 42:          0       3259 PCI-MSIX-0000:00:04.0   2-edge      virtio3-tx
NMI:          0          0   Non-maskable interrupts
LOC:    1121591    9368454   Local timer interrupts
"""


def test_irq_check_names_the_device_interrupts_delivered_to_the_loop_cpu():
    """From /proc/interrupts (this machine's, as seen) and the effective affinities: the
    disk's and the network's IRQs fire on CPU 1; the timer (LOC) is not a device IRQ."""
    affinity = {26: "0-1", 36: "1", 39: "0", 42: "1"}
    assert device_irqs_on(1, INTERRUPTS, affinity) == [
        "virtio1-req.0 (73041 on CPU 1)",
        "virtio3-tx (3259 on CPU 1)",
        "ttyS0 (1 on CPU 1)",
    ]
    row = check_irq_affinity(1, INTERRUPTS, affinity)
    assert row.status == FIX and row.value.startswith("virtio1-req.0") and "irqaffinity=" in row.fix
    moved = {26: "0", 36: "0", 39: "0", 42: "0"}  # after irqaffinity=0
    assert check_irq_affinity(1, INTERRUPTS, moved).status == OK
    assert device_irqs_on(0, INTERRUPTS, affinity) == ["virtio2-output.0 (4800 on CPU 0)"]
    assert check_irq_affinity(1, None, {}).status == INFO


def test_compiled_tick_row_says_built_verified_or_what_to_fix(tmp_path):
    from hilrt.rt.core import kernel

    k = kernel.load()
    row = check_compiled_tick(k, kernel.unavailable_reason)
    if k is None:
        assert row.status in (FIX, INFO) and row.value
    else:
        assert (row.status, row.value) == (OK, f"built at install and verified ({k.path.name})")
    row = check_compiled_tick(None, f"not built at install; fix: {kernel.FIX}")
    assert row.status == FIX and "Python tick runs (slower)" in row.value
    assert row.fix == kernel.FIX
    assert check_compiled_tick(None, "disabled (HILRT_KERNEL=0)").status == INFO
    if k is not None:  # a file cut short: refused before it is loaded, reinstall to fix
        cut = tmp_path / "cut.so"
        cut.write_bytes(k.path.read_bytes()[:4096])
        assert kernel.load(cut) is None
        row = check_compiled_tick(None, kernel.unavailable_reason)
        assert row.status == FIX and "truncated" in row.value and "reinstall" in row.fix
        assert kernel.load(kernel.module_path()) is not None


def test_doctor_cli_has_the_compiled_tick_row():
    done = doctor()
    assert "compiled tick" in _status_column(done.stdout), done.stdout


def test_doctor_table_fits_100_columns_with_every_word_kept():
    done = doctor("--seconds", "0")
    assert done.returncode in (0, 1), done.stderr
    assert max(len(line) for line in done.stdout.splitlines()) <= 100
    value, fix = " ".join(f"v{i}" for i in range(60)), " ".join(f"f{i}" for i in range(60))
    table = format_table([Check("long row", FIX, value, fix)]).splitlines()
    assert max(len(line) for line in table) <= 100 and len(table) > 4
    words = " ".join(table[2:]).split()
    assert words[:2] == ["long", "row"] and words[2] == "FIX"
    assert [w for w in words if w.startswith("v")] == value.split()
    assert [w for w in words if w.startswith("f")] == fix.split()
