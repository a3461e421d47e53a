"""The real-time loop side by side with cyclictest, in one run: wake-up latency, body time,
missed deadlines against the operating system's floor,
page faults and context switches, logging on/off, free-running throughput, each beside
its target.

Two sections, each measured in one run, rows one after the other (never concurrently) at
the section's period and SCHED_FIFO priority (80 when permitted): 5 kHz (``--config``,
config/bench.yaml) and 10 kHz (``--config-10khz``, config/bench-10khz.yaml; where that is
not shipped, a stand-in: --config at 10 kHz with its controller re-discretised by Tustin).
The load averages are printed with each section (the machine may be shared). Then two
more 10 kHz sections: ``hilrt run config/bench-10khz.yaml`` exactly as shipped (no --cpu)
beside cyclictest, and the 10 kHz rows again beside a CPU-bound process pinned to the
helpers' core (the logger's and live server's), cyclictest's floor measured under the
same load (``--no-hog-section`` skips it).

* cyclictest (rt-tests), via hilrt.rt.ops.latency.measure_cyclictest (as bench_latency.py);
* `hilrt run CONFIG` in real time with logging on, and (5 kHz) with ``--no-log``
  (a real process each; arrays from ``--timing-out``; dropped tick records from its summary);
* `hilrt run --free-run --no-log` for throughput (ticks per wall-clock second);
* the share of ticks the loop ran as one fused C call (rt/core/kernel.c ``hilrt_tick_fused``,
  ``fused_ticks`` of ``--timing-out``);
* `hilrt run config/bench-10khz.yaml` as shipped (no --cpu, no --spin-us: the loop places
  itself, docs/realtime.md) beside cyclictest at its period and priority on the CPU the
  loop chooses, its own section and target row (with the 10 kHz section);

Missed deadlines against the floor: a tick misses its deadline when wake-up latency plus
body exceeds the period. The OS's share is cyclictest's wake-ups later than (period - the
logging-on body median) in the same run. Both sides skip the deadlines a late wake-up
passes (cyclictest's ``while (now > next) next += interval``, the RateKeeper's skip
policy), so a stall of several periods is one late sample in cyclictest but several
missed deadlines in hilrt's count: the floor in missed deadlines charges each late
cyclictest wake-up the deadlines it would cost a loop with the median body,
``ceil((latency + body - period) / period)``. hilrt's missed deadlines (the RateKeeper's
overruns) are reported per 100k ticks and as a ratio to that floor (the target), and
beside it, events against events: hilrt's late ticks (``overrun_cycles``) against
cyclictest's late wake-ups, and the issue's literal ratio (missed deadlines against late
wake-ups).

Page faults (minflt/majflt of /proc/PID/stat) and context switches
(voluntary/nonvoluntary_ctxt_switches of /proc/PID/status) of the ``hilrt run``
process are sampled from the warm-up's end (``READY=1`` on a notify socket the bench
owns, plus ``--warmup``) to just before the run ends, as rates per second.

The first ``--warmup`` seconds of every row are dropped (start-up, GC freeze, the
overrun grace period). Timing is only claimed here, as ratios measured in one run on
this (shared, 2-core) machine.

    .venv/bin/python benchmarks/bench_loop.py --cpu 1 [--seconds 10] [--seconds-10khz 60]
        [--rates 5000,10000] [--repeat 1]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import yaml

from hilrt.rt.core.realtime import choose_loop_cpu, isolated_cpus
from hilrt.rt.formats.runconfig import load_run_config, with_absolute_paths
from hilrt.rt.formats.yamlio import load_yaml_mapping
from hilrt.rt.ops.latency import fifo_permitted, measure_cyclictest, summarize_ns
from hilrt.rt.paths import BENCH_CONFIG

KEYS = ("p50", "p99", "p99.9", "max")
PROC_KEYS = ("minflt", "majflt", "voluntary_ctxt_switches", "nonvoluntary_ctxt_switches")
"""The per-process counters sampled from /proc/PID/stat and /proc/PID/status."""

CONFIG: Path = BENCH_CONFIG
"""The run config of the section being measured (--config, then --config-10khz)."""
TEN_KHZ_CONFIG: Path = BENCH_CONFIG.with_name("bench-10khz.yaml")
"""--config-10khz."""
RATE_HZ: float | None = None
"""The loop rate override (Hz; None: the config's): kept None, each config has its rate."""
CPU: int | None = None
"""--cpu: the CPU the loop (realtime.cpus) and cyclictest (-a) are pinned to."""
SPIN_US = 0.0
LIVE_CLIENT = False
"""--live-client: one live client (benchmarks/bench_live.py's, subscribed to every channel)
on the CPUs other than the loop's during each logging row."""
LIVE_URL = "ws://127.0.0.1:8765"
"""--spin-us: the loop's realtime.spin_us (sleep short of the deadline, then spin)."""


def _config(tmp: Path) -> Path:
    """The run config, pinned to CPU when --cpu is given (paths made absolute)."""
    if CPU is None and not SPIN_US:
        return CONFIG
    data = with_absolute_paths(load_yaml_mapping(CONFIG), CONFIG.parent)
    rt = dict(data.get("realtime") or {}, spin_us=SPIN_US)
    if CPU is not None:
        rt["cpus"] = [CPU]
    data["realtime"] = rt
    path = tmp / "bench.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _rate_args() -> list[str]:
    return [] if RATE_HZ is None else ["--rate", repr(RATE_HZ)]


def proc_counters(pid: int) -> dict[str, float] | None:
    """Page faults (stat fields 10 and 12) and context switches of process ``pid`` now,
    with the monotonic time (s) of the sample; None once the process is gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    f = stat[stat.rindex(")") + 2 :].split()  # f[0] is field 3 (state)
    out: dict[str, float] = {"t": time.monotonic(), "minflt": int(f[7]), "majflt": int(f[9])}
    for line in status.splitlines():
        key, _, value = line.partition(":")
        if key in PROC_KEYS:
            out[key] = int(value)
    return out


def _sample_rates(
    proc, sock: socket.socket, after_s: float, span_s: float, on_ready=None
) -> dict | None:
    """Wait for READY=1 (then call ``on_ready``), then the counters' rates (per s) over
    [after_s, after_s + span_s]."""
    while b"READY=1" not in sock.recv(4096):
        pass
    if on_ready is not None:
        on_ready()
    # from now on keep reading the notify socket: the logger's STATUS/WATCHDOG datagrams
    # would fill its queue (10 deep) and block the sender (the logger mid-run: dropped
    # records; the loop at its last sd_notify)
    threading.Thread(target=_drain, args=(sock,), daemon=True).start()
    time.sleep(after_s)
    a = proc_counters(proc.pid)
    time.sleep(max(0.1, span_s))
    b = proc_counters(proc.pid)
    if a is None or b is None:
        return None
    dt = b["t"] - a["t"]
    return {k: (b[k] - a[k]) / dt for k in PROC_KEYS} | {"span_s": dt}


def _drain(sock: socket.socket) -> None:
    """Read and drop datagrams until the socket is closed."""
    with contextlib.suppress(OSError):
        while True:
            sock.recv(4096)


def hilrt_run(
    seconds: float,
    *extra: str,
    sample: tuple[float, float] | None = None,
    env_extra: dict[str, str] | None = None,
    client: bool = False,
) -> dict:
    """`hilrt run` as a process; its --timing-out arrays and the summary text. ``sample``
    = (after_s, span_s): /proc counter rates from after_s past READY=1 for span_s;
    ``env_extra``: more environment (e.g. HILRT_KERNEL=0)."""
    with tempfile.TemporaryDirectory(prefix="hilrt-bench-loop-") as tmp:
        npz = Path(tmp) / "t.npz"
        argv = [
            sys.executable,
            "-m",
            "hilrt.tools.cli.main",
            "run",
            str(_config(Path(tmp))),
            "--quiet",
        ]
        argv += ["--duration", repr(seconds), "--timing-out", str(npz), *_rate_args(), *extra]
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", **(env_extra or {}))
        sock = None
        if sample is not None:
            addr = str(Path(tmp) / "notify.sock")
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            sock.bind(addr)
            sock.settimeout(120.0)
            env["NOTIFY_SOCKET"] = addr
        proc = subprocess.Popen(
            argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
        )
        rates = None
        live: list = []
        try:
            if sock is not None:
                on_ready = (lambda: live.append(_open_client())) if client else None
                rates = _sample_rates(proc, sock, *sample, on_ready=on_ready)
            received = live[0].count() if live and live[0] is not None else None
            out, err = proc.communicate()
        finally:
            for c in live:
                if c is not None:
                    with contextlib.suppress(Exception):
                        c.end()
            if sock is not None:
                sock.close()
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        if proc.returncode != 0:
            raise RuntimeError(f"hilrt run failed ({proc.returncode}): {err.strip()}")
        d = np.load(npz)
        return {k: d[k] for k in d.files} | {
            "stdout": out,
            "stderr": err,
            "proc": rates,
            "client_received": received,
        }


def _open_client():
    """One live client process on the CPUs other than the loop's, subscribed to every
    channel (bench_live.ClientProc); None (and a line) when it cannot connect."""
    import bench_live  # benchmarks/, beside this script

    allowed = set(os.sched_getaffinity(0))
    others = (allowed - {CPU}) or allowed
    c = bench_live.ClientProc(LIVE_URL, others)
    if c.ask("open") != "ok":
        print(f"  (live client could not connect to {LIVE_URL})")
        with contextlib.suppress(Exception):
            c.end()
        return None
    return c


def late_tick_causes(log_path: Path, period_ns: int, skip: int) -> dict[str, int]:
    """What made each late tick late, from the run's log (every tick's record, ticks from
    ``skip`` on): a tick is late when the wait after it was entered past its deadline (its
    successor's ``overruns`` rose). ``wake-up`` alone exceeded the period; ``wake-up + body``
    did together; ``after the body``: neither, so the work between the record's hand-off
    and the next sleep (the driver's between-ticks step, the status interval, the
    watchdog, a live command) pushed it past."""
    from hilrt.rt.formats.logread import read_log

    t = read_log(log_path).ticks[:-1]  # the stop record last
    over = t["overruns"].astype(np.int64)
    late = np.flatnonzero(np.diff(over) > 0)  # tick j ran late: tick j+1 records it
    late = late[late >= skip]
    lat = t["wake_latency_ns"][late].astype(np.int64)
    used = lat + t["compute_ns"][late].astype(np.int64)
    return {
        "wake-up": int(np.count_nonzero(lat > period_ns)),
        "wake-up + body": int(np.count_nonzero((used > period_ns) & (lat <= period_ns))),
        "after the body": int(np.count_nonzero(used <= period_ns)),
    }


def realtime_row(seconds: float, warmup_s: float, log: bool, log_dir: Path, rate_hz: float):
    extra = ["--log", str(log_dir / "bench.mcap"), "--overwrite"] if log else ["--no-log"]
    # sampled from the warm-up's end to 0.3 s before the loop's own end
    r = hilrt_run(
        seconds + warmup_s, *extra, sample=(warmup_s, seconds - 0.3), client=log and LIVE_CLIENT
    )
    if r.get("client_received") is not None:
        got = r["client_received"]
        print(f"  live client: {sum(got.values())} messages received ({json.dumps(got)})")
    skip = round(warmup_s * rate_hz)
    ticks = int(r["ticks"])
    r["measured_ticks"] = ticks - skip
    if log:
        r["late_causes"] = late_tick_causes(log_dir / "bench.mcap", round(1e9 / rate_hz), skip)
    # the timing arrays hold the last 65,536 ticks (the loop's rings): past that the
    # warm-up is not in them
    kept = len(r["latency_ns"])
    drop = max(0, skip - (ticks - kept))
    r["latency_ns"] = r["latency_ns"][drop:]
    r["compute_ns"] = r["compute_ns"][drop:]
    return r


def fmt_us(v: float) -> str:
    return f"{v / 1e3:9.1f}"


def print_proc(rows: dict[str, list[dict]]) -> None:
    print()
    print("loop process (hilrt run), per second of the measured span")
    heads = ("minor faults", "major faults", "vol. ctxsw", "invol. ctxsw")
    print(f"  {'row':<22} " + " ".join(f"{h:>14}" for h in heads))
    for label, rs in rows.items():
        got = [r["proc"] for r in rs if r.get("proc")]
        if not got:
            print(f"  {label:<22} not sampled (the run ended first)")
            continue
        print(
            f"  {label:<22} " + " ".join(f"{np.mean([g[k] for g in got]):14.1f}" for k in PROC_KEYS)
        )


def ten_khz_config(tmp: Path) -> tuple[Path, str]:
    """The 10 kHz run config: config/bench-10khz.yaml when shipped; otherwise a temporary
    copy of --config at 10 kHz whose controller is the 5 kHz one re-discretised by Tustin
    (d2c then c2d; a timing stand-in, not a design: its margins are not checked)."""
    if TEN_KHZ_CONFIG.is_file():
        return TEN_KHZ_CONFIG, TEN_KHZ_CONFIG.name
    import scipy.signal

    from hilrt.rt.formats.ssfile import load_controller, save_controller

    data = with_absolute_paths(load_yaml_mapping(CONFIG), CONFIG.parent)
    cf = load_controller(data["controller"])
    T, n = cf.sample_time_s, cf.n_states
    eye = np.eye(n)
    inv = np.linalg.inv(eye + cf.A)  # inverse Tustin at T
    Ac = (2.0 / T) * (cf.A - eye) @ inv
    Bc = (2.0 / T) * inv @ cf.B
    Cc = 2.0 * cf.C @ inv
    Dc = cf.D - cf.C @ inv @ cf.B
    A, B, C, D, _ = scipy.signal.cont2discrete((Ac, Bc, Cc, Dc), T / 2, method="bilinear")
    cf.A, cf.B, cf.C, cf.D, cf.sample_time_s = A, B, C, D, T / 2
    path = tmp / "controller_10khz_tustin.yaml"
    save_controller(cf, path)
    data["controller"] = str(path)
    data["loop"] = dict(data.get("loop") or {}, rate_hz=round(1.0 / cf.sample_time_s))
    out = tmp / "bench-10khz-tustin.yaml"
    out.write_text(yaml.safe_dump(data, sort_keys=False))
    return out, f"{CONFIG.name} at 10 kHz, 5 kHz controller re-discretised (Tustin; stand-in)"


def uptime() -> str:
    """The load averages now (1, 5, 15 min), for every measurement's header."""
    a, b, c = os.getloadavg()
    return f"load average {a:.2f}, {b:.2f}, {c:.2f}"


def _dropped(r: dict) -> int:
    """Tick records the logger dropped, from the run summary (0 when it says none)."""
    m = re.search(r"ticks written, (\d+) dropped", r["stdout"])
    return int(m.group(1)) if m else 0


def section(
    config: Path, label: str, seconds: float, args, *, short: bool, load: str = ""
) -> list[tuple]:
    """One rate's rows, measured in one run: cyclictest, the loop with logging (and, unless
    ``short``, with --no-log and free-running); printed, and the target rows returned
    (their names end with ``load``, e.g. ", CPU hog on CPU 0")."""
    global CONFIG
    CONFIG = config
    rate_hz = load_run_config(CONFIG).rate_hz
    period_ns = round(1e9 / rate_hz)
    prio = args.priority if fifo_permitted(args.priority) else None
    print()
    print(
        f"== {label}: {rate_hz:g} Hz (period {period_ns / 1e3:g} us), {seconds:g} s per row "
        f"(+{args.warmup:g} s warm-up dropped), "
        f"{'SCHED_FIFO ' + str(prio) if prio else 'SCHED_OTHER (FIFO not permitted)'}, "
        f"{os.cpu_count()} CPUs, kernel {os.uname().release}, {uptime()}"
        + ("" if CPU is None else f", loop and cyclictest on CPU {CPU}")
        + (f", loop spins the last {SPIN_US:g} us" if SPIN_US else "")
    )
    cyc, on, off = [], [], []
    with tempfile.TemporaryDirectory(prefix="hilrt-bench-logs-") as tmp:
        for _ in range(args.repeat):  # alternate so drifting load hits every row alike
            c = measure_cyclictest(period_ns, seconds, priority=prio, cpu=CPU, warmup_s=args.warmup)
            if c is not None:
                cyc.append(c)
            on.append(realtime_row(seconds, args.warmup, True, Path(tmp), rate_hz))
            if not short:
                off.append(realtime_row(seconds, args.warmup, False, Path(tmp), rate_hz))
    lat = {"cyclictest": np.concatenate(cyc) if cyc else None}
    lat["hilrt run, logging on"] = np.concatenate([r["latency_ns"] for r in on])
    if off:
        lat["hilrt run, --no-log"] = np.concatenate([r["latency_ns"] for r in off])
    comp_on = np.concatenate([r["compute_ns"] for r in on])
    comp_off = np.concatenate([r["compute_ns"] for r in off]) if off else None
    body_med = float(np.median(comp_on))
    floor_at = period_ns - body_med
    print(
        f"wake-up latency (us; hilrt rows: the last 65,536 ticks of each run at most); late = "
        f"ticks that ended after the next deadline, missed = deadlines missed, both per 100k "
        f"ticks over the whole measured run. cyclictest (the OS's floor): late = wake-ups "
        f"later than period - body median = {floor_at / 1e3:.1f} us; missed = the deadlines "
        f"each of those would cost a loop whose body is the median, ceil((latency + body - "
        f"period) / period) (cyclictest skips the deadlines a late wake-up passes, as the "
        f"loop does, so one 1 ms stall is one sample there but 5 missed deadlines at 5 kHz)"
    )
    head = f"{'row':<24} {'n':>7} " + " ".join(f"{k:>9}" for k in KEYS)
    head += f"  {'late':>6} {'/100k':>6}  {'missed':>6} {'/100k':>6}"
    print(head)
    print("-" * len(head))
    stats, per100k, late100k, counts = {}, {}, {}, {}
    late_per_run = {  # late ticks of each repeat (hilrt run's --timing-out overrun_cycles)
        label: [int(r["overrun_cycles"]) for r in rows_]
        for label, rows_ in (("hilrt run, logging on", on), ("hilrt run, --no-log", off))
    }
    for label, rows_ in (("hilrt run, logging on", on), ("hilrt run, --no-log", off)):
        counts[label] = (
            sum(late_per_run[label]),
            sum(int(r["overruns"]) for r in rows_),
            sum(r["measured_ticks"] for r in rows_),
        )
    for name, a in lat.items():
        if a is None:
            print(f"{name:<24} not available (apt-get install rt-tests)")
            continue
        st = stats[name] = summarize_ns(a)
        if name == "cyclictest":
            counts[name] = cyclictest_floor(a, body_med, period_ns)
        n_late, n_missed, n_ticks = counts[name]
        late100k[name] = 1e5 * n_late / n_ticks  # over every measured tick
        per100k[name] = 1e5 * n_missed / n_ticks
        print(
            f"{name:<24} {int(st['n']):>7} "
            + " ".join(fmt_us(st[k]) for k in KEYS)
            + f"  {n_late:>6} {late100k[name]:6.1f}  {n_missed:>6} {per100k[name]:6.1f}"
        )
    if len(cyc) > 1:  # per repeat: how much the same row moves between its own runs
        per = [int(np.count_nonzero(c > floor_at)) for c in cyc]
        print(f"  late wake-ups per cyclictest repeat (the noise floor of these counts): {per}")
        print(
            f"  late ticks per hilrt repeat: logging on {late_per_run['hilrt run, logging on']}"
            + (f", --no-log {late_per_run['hilrt run, --no-log']}" if off else "")
        )
    print("loop body (read -> controller -> write -> log hand-off), us")
    for name, a in (("logging on", comp_on), ("--no-log", comp_off)):
        if a is not None:
            print(
                f"  {name:<12} median {np.median(a) / 1e3:6.2f}  p99 "
                f"{np.percentile(a, 99) / 1e3:6.2f}  max {a.max() / 1e3:8.1f}"
            )
    for name, rows_ in (("logging on", on), ("--no-log", off)):
        if rows_ and all("fused_ticks" in r for r in rows_):
            fused = sum(int(r["fused_ticks"]) for r in rows_)
            ticks = sum(int(r["ticks"]) for r in rows_)
            print(
                f"  {name:<12} {fused / max(ticks, 1):.2%} of ticks fused (one C call, read to"
                " hand-off); the rest ran the Python tick"
            )
    causes: dict[str, int] = {}
    for r in on:
        for what, n in r.get("late_causes", {}).items():
            causes[what] = causes.get(what, 0) + n
    if causes:
        print(
            "late ticks (logging on) by what made them late, from the logs' tick records: "
            + ", ".join(f"{what} {n}" for what, n in causes.items())
        )
    dropped = sum(_dropped(r) for r in on)
    print(f"tick records dropped by the logger (logging-on rows): {dropped}")
    print_proc({"logging on": on, "--no-log": off} if off else {"logging on": on})
    tag = f"{rate_hz / 1e3:g} kHz{load}"
    rows = []
    c = stats.get("cyclictest")
    for name in ("logging on", "--no-log"):
        s = stats.get(f"hilrt run, {name}")
        if s is None:
            continue
        if c is not None:
            r99 = s["p99"] / c["p99"]
            rows.append(
                (f"{tag} wake p99 {name} / cyclictest p99", f"{r99:.2f}", "<= 1.5", r99 <= 1.5)
            )
            floor, mine = per100k["cyclictest"], per100k[f"hilrt run, {name}"]
            got = f"{mine / floor:.2f}" if floor > 0 else ("0 / 0" if mine == 0 else "> 0 / 0")
            rows.append((f"{tag} missed deadlines {name} / floor", got, "<= 2", mine <= 2 * floor))
            lf, lm = late100k["cyclictest"], late100k[f"hilrt run, {name}"]
            literal = per100k[f"hilrt run, {name}"]
            print(
                f"  {name}: late ticks / late wake-ups "
                + (f"{lm / lf:.2f}" if lf > 0 else "n/a (0 late wake-ups)")
                + "; missed deadlines / late wake-ups (the issue's wording, deadlines against "
                + "wake-ups) "
                + (f"{literal / lf:.2f}" if lf > 0 else "n/a")
                + f"; counts: hilrt {counts[f'hilrt run, {name}'][:2]}, cyclictest "
                + f"{counts['cyclictest'][:2]} (late, missed)"
            )
    med, p99 = body_med / 1e3, np.percentile(comp_on, 99) / 1e3
    rows.append((f"{tag} loop body median (logging on)", f"{med:.2f} us", "<= 8 us", med <= 8))
    rows.append((f"{tag} loop body p99 (logging on)", f"{p99:.2f} us", "<= 25 us", p99 <= 25))
    rows.append((f"{tag} dropped tick records (logging on)", f"{dropped}", "0", dropped == 0))
    return rows


@contextlib.contextmanager
def cpu_hog(cpu: int):
    """A CPU-bound process pinned to ``cpu`` (a busy neighbour on the helpers' core) for
    the duration of the block."""
    hog = subprocess.Popen(
        [sys.executable, "-c", f"import os; os.sched_setaffinity(0, {{{cpu}}})\nwhile True: pass"]
    )
    try:
        yield hog
    finally:
        hog.kill()
        hog.wait(timeout=10)


def helpers_cpu() -> int | None:
    """The CPU the logger and live server run on beside a pinned loop (the lowest CPU that
    is not the loop's), None with one CPU."""
    loop_cpu = CPU
    if loop_cpu is None:
        choice = choose_loop_cpu(os.sched_getaffinity(0), isolated_cpus())
        loop_cpu = None if choice is None else choice[0]
    others = sorted(set(os.sched_getaffinity(0)) - {loop_cpu})
    return others[0] if others else None


def cyclictest_floor(lat: np.ndarray, body_ns: float, period_ns: int) -> tuple[int, int, int]:
    """cyclictest's ``(late wake-ups, missed deadlines, samples)`` for a loop whose body
    takes ``body_ns``: wake-ups later than period - body, each costing
    ceil((latency + body - period) / period) deadlines (the module docstring)."""
    late = lat[lat > period_ns - body_ns]
    cost = np.ceil((late + body_ns - period_ns) / period_ns)
    return len(late), int(cost.sum()), len(lat)


def as_shipped_rows(seconds: float, args) -> list[tuple]:
    """`hilrt run config/bench-10khz.yaml` exactly as shipped (the run config untouched:
    no --cpu, no --spin-us; only --duration, --log and --timing-out to measure) beside
    cyclictest at the config's period and priority, on the CPU the loop chooses (none when
    it is not pinned), alternated ``--repeat`` times: missed deadlines against the floor, as
    in :func:`section`."""
    global CONFIG, CPU, SPIN_US
    if not TEN_KHZ_CONFIG.is_file():
        print(f"\n== {TEN_KHZ_CONFIG.name} as shipped: not shipped, skipped")
        return []
    cfg = load_run_config(TEN_KHZ_CONFIG)
    prio = cfg.priority if cfg.priority and fifo_permitted(cfg.priority) else None
    choice = choose_loop_cpu(os.sched_getaffinity(0), isolated_cpus()) if prio else None
    cpu = None if choice is None else choice[0]
    print()
    print(
        f"== hilrt run {TEN_KHZ_CONFIG.name} as shipped: {cfg.rate_hz:g} Hz, {seconds:g} s per "
        f"row (+{args.warmup:g} s warm-up dropped), "
        f"{'SCHED_FIFO ' + str(prio) if prio else 'SCHED_OTHER (FIFO not permitted)'}, "
        f"cyclictest on {'CPU ' + str(cpu) if cpu is not None else 'any CPU'}, {uptime()}"
    )
    saved = CONFIG, CPU, SPIN_US
    CONFIG, CPU, SPIN_US = TEN_KHZ_CONFIG, None, 0.0  # _config(): the file itself
    cyc, runs = [], []
    try:
        with tempfile.TemporaryDirectory(prefix="hilrt-bench-shipped-") as tmp:
            for _ in range(args.repeat):
                c = measure_cyclictest(
                    cfg.period_ns, seconds, priority=prio, cpu=cpu, warmup_s=args.warmup
                )
                if c is not None:
                    cyc.append(c)
                runs.append(realtime_row(seconds, args.warmup, True, Path(tmp), cfg.rate_hz))
    finally:
        CONFIG, CPU, SPIN_US = saved
    placed = re.search(r"loop (?:on|not pinned)[^\n]*", runs[0]["stderr"])
    print(f"  start-up: {placed.group(0) if placed else 'no placement line'}")
    body = float(np.median(np.concatenate([r["compute_ns"] for r in runs])))
    ticks = sum(r["measured_ticks"] for r in runs)
    missed = sum(int(r["overruns"]) for r in runs)
    late = sum(int(r["overrun_cycles"]) for r in runs)
    print(
        f"  hilrt run: {ticks} ticks, late {late}, missed {missed} "
        f"({1e5 * missed / ticks:.1f} /100k); body median {body / 1e3:.2f} us"
    )
    if not cyc:
        print("  cyclictest: not available (apt-get install rt-tests)")
        return []
    c_late, c_missed, n = cyclictest_floor(np.concatenate(cyc), body, cfg.period_ns)
    floor, mine = 1e5 * c_missed / n, 1e5 * missed / ticks
    print(f"  cyclictest: {n} wake-ups, late {c_late}, floor {c_missed} ({floor:.1f} /100k)")
    got = f"{mine / floor:.2f}" if floor > 0 else ("0 / 0" if mine == 0 else "> 0 / 0")
    name = f"10 kHz as shipped ({TEN_KHZ_CONFIG.name}, no --cpu) missed deadlines / floor"
    return [(name, got, "<= 2", mine <= 2 * floor)]


def free_run_rows(seconds: float) -> list[tuple]:
    """`hilrt run --free-run --no-log` on --config, the Python tick path (HILRT_KERNEL=0)
    and the default (the batch kernel where built), one after the other: ticks per
    wall-clock second of the ticking."""
    print()
    print(f"== free-running (--free-run --no-log, {CONFIG.name}, {seconds:g} s), {uptime()}")
    tps = {}
    for label, env in (("Python tick path", {"HILRT_KERNEL": "0"}), ("default", {})):
        r = hilrt_run(seconds, "--free-run", "--no-log", env_extra=env)
        tps[label] = int(r["ticks"]) / float(r["wall_s"])
        path = re.search(r"free run: ([^\n(]+)", r["stdout"] + r.get("stderr", ""))
        how = path.group(1).strip() if path else "?"
        print(f"  {label:<18} {tps[label]:>12,.0f} ticks/s  ({how})")
    best = tps["default"]
    ratio = best / tps["Python tick path"]
    print(f"  default / Python tick path: {ratio:.1f}x")
    slow = tps["Python tick path"]
    return [
        ("free-running ticks/s (default path)", f"{best:,.0f}", ">= 500,000", best >= 5e5),
        ("free-running ticks/s (Python tick path)", f"{slow:,.0f}", ">= 50,000", slow >= 5e4),
    ]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=10.0, help="measured seconds per 5 kHz row")
    p.add_argument(
        "--seconds-10khz", type=float, default=60.0, help="measured seconds per 10 kHz row"
    )
    p.add_argument("--warmup", type=float, default=0.6, help="seconds dropped at each start")
    p.add_argument("--priority", type=int, default=80)
    p.add_argument("--repeat", type=int, default=1, help="alternate the rows this many times")
    p.add_argument("--cpu", type=int, default=None, help="pin the loop and cyclictest here")
    p.add_argument("--spin-us", type=float, default=0.0, help="the loop's realtime.spin_us")
    p.add_argument("--config", type=Path, default=BENCH_CONFIG, help="the 5 kHz run config")
    p.add_argument(
        "--config-10khz",
        type=Path,
        default=BENCH_CONFIG.with_name("bench-10khz.yaml"),
        help="the 10 kHz run config (absent: a Tustin stand-in, see ten_khz_config)",
    )
    p.add_argument(
        "--rates", default="5000,10000", help="sections to run: 5000, 10000 or both (Hz)"
    )
    p.add_argument(
        "--live-client",
        action="store_true",
        help="one live client subscribed to every channel during each logging row",
    )
    p.add_argument(
        "--no-hog-section",
        action="store_true",
        help="skip the 10 kHz rows measured again beside a CPU-bound process on the helpers' core",
    )
    args = p.parse_args(argv)
    global CPU, SPIN_US, TEN_KHZ_CONFIG, LIVE_CLIENT
    CPU, SPIN_US, TEN_KHZ_CONFIG = args.cpu, args.spin_us, args.config_10khz.resolve()
    LIVE_CLIENT = args.live_client
    rates = {float(r) for r in args.rates.split(",")}
    base = args.config.resolve()
    print(f"bench_loop: {' '.join(sys.argv[1:]) or '(defaults)'}; {uptime()}")
    rows = []
    with tempfile.TemporaryDirectory(prefix="hilrt-bench-10k-") as tmp:
        if 5000.0 in rates:
            rows += section(base, base.name, args.seconds, args, short=False)
            rows += free_run_rows(args.seconds)
        if 10000.0 in rates:
            global CONFIG
            CONFIG = base
            cfg10, label = ten_khz_config(Path(tmp))
            rows += section(cfg10, label, args.seconds_10khz, args, short=True)
            rows += as_shipped_rows(args.seconds_10khz, args)
            hog_cpu = None if args.no_hog_section else helpers_cpu()
            if hog_cpu is not None:  # the same rows, the floor measured under the same load
                load = f", CPU hog on CPU {hog_cpu}"
                with cpu_hog(hog_cpu):
                    rows += section(
                        cfg10, label + load, args.seconds_10khz, args, short=True, load=load
                    )
    print()
    print(f"targets, {uptime()}")
    w = max(len(r[0]) for r in rows)
    for name, got, target, ok in rows:
        print(f"  {name:<{w}}  {got:>12}  target {target:<11} {'met' if ok else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
