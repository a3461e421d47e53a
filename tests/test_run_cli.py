"""`hilrt run` as a real process: its log read back with mcap's reader and mcap_ros2's
decoder, the controller outputs against scipy.signal.dlsim, real signals, bad input."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from loop_support import (
    BENCH,
    CONTROLLER_5KHZ,
    dlsim_forces,
    event_names,
    popen_hilrt,
    read_mcap,
    run_hilrt,
    wait_for_file,
    write_config,
)

from hilrt.rt.formats.ssfile import load_controller
from hilrt.tools.cli.main import main

LIMIT_A = 0.42
RATE_HZ = 5000


# ---------------------------------------------------------------- free-running 10 s


@pytest.fixture(scope="module")
def free_run_log(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    folder = tmp_path_factory.mktemp("free")
    out = folder / "x.mcap"
    done = run_hilrt(str(write_config(folder)), "--free-run", "--duration", "10", "--log", str(out))
    assert done.returncode == 0, done.stderr
    return out, done


def test_free_run_logs_one_record_per_tick_and_a_stop_record(free_run_log):
    path, done = free_run_log
    n = 10 * RATE_HZ
    log = read_mcap(path)
    t = log["ticks"]
    # one message per computed tick, then the stop record (tick n, after deactivate)
    assert len(t["tick"]) == n + 1
    assert np.array_equal(t["tick"], np.arange(n + 1))
    assert np.all(np.diff(log["tick_log_time_ns"]) > 0)
    counts = log["summary"].statistics.channel_message_counts
    by_topic = {c.topic: counts.get(cid, 0) for cid, c in log["summary"].channels.items()}
    assert by_topic["/hilrt/tick"] == n + 1
    assert f"after {n} ticks" in done.stdout and f"{n + 1} ticks written, 0 dropped" in done.stdout
    assert np.all(np.abs(t["current_cmd_a"]) <= LIMIT_A)
    computed = slice(0, n)
    assert np.all(t["mode"][computed] == 1) and np.all(t["fault_code"] == 0)
    assert t["mode"][n] == 0 and not t["current_cmd_a"][n].any() and not t["force_cmd_n"][n].any()
    assert t["valid_mask"][n] == 0 and np.isnan(t["leg_accel_mps2"][n]).all()
    names = event_names(log["events"])
    names = [n for n in names if n != "supervisor"]  # stamped with the sample times
    # run_start and the start's mode (off), with the first tick's arming (a sample time)
    assert sorted(names[:3]) == ["mode", "mode", "run_start"] and "run_stop" in names


def test_free_run_forces_equal_dlsim_of_the_controller_file(free_run_log):
    path, _ = free_run_log
    t = read_mcap(path)["ticks"]
    n = 10 * RATE_HZ
    cf = load_controller(CONTROLLER_5KHZ)
    leg = t["leg_accel_mps2"][:n]
    force = t["force_cmd_n"][:n]
    sat = t["saturated_mask"][:n]
    # the controller is linear in its input and fed the logged samples: saturation only
    # clips the current; a saturated tick would still be compared (none expected here)
    expected = dlsim_forces(cf, leg)
    assert np.abs(force).max() > 0.05, "the comparison must see the controller act"
    assert np.abs(force - expected).max() <= 1e-9
    k_m = cf.saturation.force_constant_n_per_a
    clipped = np.clip(expected / k_m, -LIMIT_A, LIMIT_A)
    assert np.abs(t["current_cmd_a"][:n] - clipped).max() <= 1e-12
    over = np.abs(expected / k_m) > LIMIT_A
    bits = (over * (1 << np.arange(6))).sum(axis=1)
    assert np.array_equal(sat, bits)


# ---------------------------------------------------------------- signals (real time)


def _rt_run(tmp_path: Path, *extra: str, new_session: bool = False):
    out = tmp_path / "rt.mcap"
    cfg = str(write_config(tmp_path))  # armed from tick 0
    proc = popen_hilrt(cfg, "--log", str(out), "--quiet", *extra, new_session=new_session)
    try:
        wait_for_file(out)
    except AssertionError:
        proc.kill()
        raise
    time.sleep(1.5)
    return proc, out


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_stops_cleanly_with_zero_amps_last(tmp_path, sig):
    proc, out = _rt_run(tmp_path)
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr
    assert "stopped: signal" in stdout
    log = read_mcap(out)  # needs the summary section: a finished file
    assert log["summary"] is not None and log["summary"].statistics is not None
    t = log["ticks"]
    n = len(t["tick"])
    assert n > 1000  # 1.5 s at 5 kHz, minus start-up
    assert np.array_equal(t["tick"], np.arange(n))
    assert t["mode"][-1] == 0 and not t["current_cmd_a"][-1].any()
    assert np.all(t["mode"][:-1] == 1)
    stop = [e for e in log["events"] if e["event"] == "run_stop"]
    assert len(stop) == 1 and stop[0]["iarg"] == n - 1  # ticks computed = stop record's tick
    # timing is recorded (not judged): wake-up latency and body time of every computed tick
    lat, comp = t["wake_latency_ns"][:-1], t["compute_ns"][:-1]
    assert np.all(lat >= 0) and np.all(comp > 0)
    assert lat.max() > 0  # a real clock, not the free-running virtual one


def _children(pid: int) -> list[int]:
    with open(f"/proc/{pid}/task/{pid}/children") as f:
        return [int(p) for p in f.read().split()]


def _gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] in ("Z", "X")
    except FileNotFoundError:
        return True


def test_sigkill_of_the_loop_the_logger_finishes_the_file(tmp_path):
    proc, out = _rt_run(tmp_path, new_session=True)
    children = []  # the logger and the live view process
    for pid in _children(proc.pid):
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            cmd = f.read()
        if b"multiprocessing" in cmd and b"resource_tracker" not in cmd:
            children.append(pid)
    assert len(children) == 2, "expected a logger and a live view child"
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=30)
    deadline = time.monotonic() + 30
    while not all(_gone(pid) for pid in children):
        assert time.monotonic() < deadline, "logger or live view still there after the loop died"
        time.sleep(0.05)
    log = read_mcap(out)
    assert log["summary"] is not None
    t = log["ticks"]
    assert len(t["tick"]) > 1000
    assert np.array_equal(t["tick"], np.arange(len(t["tick"])))
    assert "parent_died" in event_names(log["events"])


def test_sigkill_of_the_process_group_every_complete_chunk_reads_back(tmp_path):
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader
    from mcap_ros2.decoder import DecoderFactory

    from hilrt.rt.formats.logread import read_log

    proc, out = _rt_run(tmp_path, new_session=True)
    time.sleep(1.0)  # > 2 flushes (1 s each) since the file appeared
    os.killpg(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=30)
    data = read_log(out)
    assert not data.complete
    n = len(data.ticks)
    assert n > 2000
    assert np.array_equal(data.ticks["tick"], np.arange(n))
    # independently: mcap's stream reader up to the cut, ticks decoded by mcap_ros2
    tick_ch, ticks, cut = None, [], False
    decoders = {}
    with open(out, "rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False, emit_chunks=False).records:
                if isinstance(rec, Channel) and rec.topic == "/hilrt/tick":
                    tick_ch = rec
                elif isinstance(rec, Message) and tick_ch and rec.channel_id == tick_ch.id:
                    ticks.append(rec)
                elif type(rec).__name__ == "Schema" and rec.name == "hilrt_msgs/msg/Tick":
                    decoders["tick"] = DecoderFactory().decoder_for("cdr", rec)
        except Exception:  # the cut: the last, unfinished chunk or record
            cut = True
    assert cut or len(ticks) == n
    assert len(ticks) == n, "every complete chunk is read by both readers"
    decode = decoders["tick"]
    idx = [0, n // 2, n - 1]
    for i in idx:
        m = decode(ticks[i].data)
        assert m.tick == i
        assert np.array_equal(np.asarray(m.current_cmd_a), data.ticks["current_cmd_a"][i])


# ---------------------------------------------------------------- overrun stop (real process)


def test_unmeetable_rate_stops_on_overruns_exit_3(tmp_path):
    """100 kHz in real time with policy stop: a Python loop cannot keep a 10 us period, so
    3 missed deadlines in a row stop it: exit 3, summary says why."""
    cfg = write_config(
        tmp_path,
        {
            "controller": None,
            "loop": {
                "rate_hz": 100000,
                "overrun": {"policy": "stop", "stop_after": 3, "grace_s": 0},
            },
        },
    )
    done = run_hilrt(str(cfg), "--no-log", "--duration", "5", "--quiet")
    assert done.returncode == 3, done.stdout + done.stderr
    assert "stopped: consecutive overruns" in done.stdout


# ---------------------------------------------------------------- bad input


def _controller_text(mutate) -> str:
    data = yaml.safe_load(CONTROLLER_5KHZ.read_text())
    mutate(data)
    return yaml.safe_dump(data, sort_keys=False)


def _unstable(d):
    d["A"] = (np.asarray(d["A"]) * 1.01).tolist()


def _drop_b_column(d):
    d["B"] = [row[:-1] for row in d["B"]]


def _nan_d(d):
    d["D"][0][0] = float("nan")


def _limit_10(d):
    d["saturation"]["current_limit_a"] = 10


_N = len(yaml.safe_load(CONTROLLER_5KHZ.read_text())["A"])  # the shipped controller's order
CONTROLLER_CASES = [
    ("wrong_dims", _drop_b_column, f"ctrl.yaml: B: is {_N}x5, expected {_N}x6"),
    ("unstable", _unstable, "ctrl.yaml: A: controller is not stable"),
    ("non_finite", _nan_d, "ctrl.yaml: D[0][0]: non-finite value nan"),
    (
        "limit_10",
        _limit_10,
        "ctrl.yaml: saturation.current_limit_a: must be positive and at most 5, got 10",
    ),
]

RUN_CASES = [
    ("unknown_driver", {"driver": {"name": "nosuch"}}, "run.yaml: driver.name: unknown driver"),
    ("missing_controller", {"controller": "nope.yaml"}, "run.yaml: controller: controller file"),
    ("missing_plant", {"driver": {"plant": "nope.yaml"}}, "run.yaml: driver.plant: plant file"),
    ("rate_negative", {"loop": {"rate_hz": -5}}, "loop.rate_hz: must be in [1, 100000], got -5"),
    (
        "rate_tiny",
        {"loop": {"rate_hz": 1e-300}},
        "loop.rate_hz: must be in [1, 100000], got 1e-300",
    ),
    ("rate_inf", {"loop": {"rate_hz": float("inf")}}, "run.yaml: loop.rate_hz: must be a finite"),
    ("loop_typo", {"loop": {"rate": 5000}}, "run.yaml: loop.rate: unknown key"),
    ("policy", {"loop": {"overrun": {"policy": "hope"}}}, "run.yaml: loop.overrun.policy: must"),
    ("stop_after_0", {"loop": {"overrun": {"stop_after": 0}}}, "loop.overrun.stop_after: must"),
    ("grace_neg", {"loop": {"overrun": {"grace_s": -1}}}, "run.yaml: loop.overrun.grace_s: must"),
    ("sensor_stop", {"loop": {"sensor_stop_after": 2.5}}, "loop.sensor_stop_after: must be an"),
    ("free_run_str", {"loop": {"free_run": "no"}}, "run.yaml: loop.free_run: must be true or"),
    (
        "priority_100",
        {"realtime": {"priority": 100}},
        "run.yaml: realtime.priority: must be in [1, 99]",
    ),
    ("cpus", {"realtime": {"cpus": "1"}}, "run.yaml: realtime.cpus: must be a list"),
    ("lock_str", {"realtime": {"lock_memory": "yes"}}, "run.yaml: realtime.lock_memory: must be"),
    ("mode", {"mode": "active"}, "run.yaml: mode: not a run-config key: supervisor.start"),
    ("top_typo", {"controler": "x.yaml"}, "run.yaml: controler: unknown key"),
    ("sim_key", {"driver": {"sede": 1}}, "run.yaml: driver.sede: unknown key"),
    ("disk_policy", {"log": {"disk_policy": "x"}}, "run.yaml: log.disk_policy: must be one of"),
]


def _check_bad(tmp_path, capsys, argv, expected: str, logdir: Path) -> None:
    rc = main(argv)
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert rc == 2
    assert len(lines) == 1, cap.err
    assert lines[0].startswith("hilrt run: error: ") and expected in lines[0], lines[0]
    assert "stopped:" not in cap.out  # the loop never ran
    assert list(logdir.iterdir()) == []  # no log left behind


@pytest.fixture
def logdir(tmp_path) -> Path:
    d = tmp_path / "logs"
    d.mkdir()
    return d


@pytest.mark.parametrize(("name", "changes", "expected"), RUN_CASES, ids=[c[0] for c in RUN_CASES])
def test_bad_run_config(tmp_path, capsys, logdir, name, changes, expected):
    cfg = write_config(tmp_path, changes)
    _check_bad(tmp_path, capsys, ["run", str(cfg), "--log", f"{logdir}/x.mcap"], expected, logdir)


@pytest.mark.parametrize(
    ("name", "mutate", "expected"), CONTROLLER_CASES, ids=[c[0] for c in CONTROLLER_CASES]
)
def test_bad_controller_file(tmp_path, capsys, logdir, name, mutate, expected):
    (tmp_path / "ctrl.yaml").write_text(_controller_text(mutate))
    cfg = write_config(tmp_path, {"controller": "ctrl.yaml"})
    _check_bad(tmp_path, capsys, ["run", str(cfg), "--log", f"{logdir}/x.mcap"], expected, logdir)


def test_malformed_yaml_run_config_and_controller(tmp_path, capsys, logdir):
    bad = tmp_path / "bad.yaml"
    bad.write_text("format: hilrt.run/1\nloop: [unclosed\n")
    _check_bad(tmp_path, capsys, ["run", str(bad), "--log", f"{logdir}/x.mcap"], "bad.yaml", logdir)
    (tmp_path / "ctrl.yaml").write_text("A: {\n")
    cfg = write_config(tmp_path, {"controller": "ctrl.yaml"})
    argv = ["run", str(cfg), "--log", f"{logdir}/x.mcap"]
    _check_bad(tmp_path, capsys, argv, "ctrl.yaml: line 2: malformed YAML", logdir)


def test_missing_run_config(tmp_path, capsys, logdir):
    argv = ["run", str(tmp_path / "none.yaml"), "--log", f"{logdir}/x.mcap"]
    _check_bad(tmp_path, capsys, argv, "none.yaml: file not found", logdir)


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--rate", "4000"], "hinf_5khz.yaml: sample_time_s: controller sample time 0.0002 s"),
        (["--rate", "200000"], "--rate: must be in [1, 100000], got 200000"),
        (["--rate", "1e-300"], "--rate: must be in [1, 100000], got 1e-300"),
        (["--duration", "-1"], "--duration: must be positive"),
        (["--duration", "inf"], "--duration: must be a finite number, got inf"),
        (["--duration", "1e308"], "--duration: must be at most 4.612e+09 in magnitude"),
    ],
)
def test_bad_command_line(tmp_path, capsys, logdir, args, expected):
    argv = ["run", str(BENCH), "--log", f"{logdir}/x.mcap", *args]
    _check_bad(tmp_path, capsys, argv, expected, logdir)


def test_rate_override_rechecks_spin_us(tmp_path, capsys, logdir):
    """spin_us 60 us fits the file's 5 kHz (half period 100 us), not --rate 10000 (50 us)."""
    cfg = write_config(tmp_path, {"controller": None, "realtime": {"spin_us": 60}})
    argv = ["run", str(cfg), "--log", f"{logdir}/x.mcap", "--rate", "10000"]
    _check_bad(tmp_path, capsys, argv, "run.yaml: realtime.spin_us: must be in [0, half", logdir)


def test_bad_input_real_process_one_line_exit_2(tmp_path, logdir):
    done = run_hilrt(str(BENCH), "--rate", "4000", "--log", f"{logdir}/x.mcap")
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        f"hilrt run: error: {CONTROLLER_5KHZ}: sample_time_s: controller sample time 0.0002 s "
        "does not match the loop period 0.00025 s"
    ]
    assert done.stdout == "" and list(logdir.iterdir()) == []


def test_bad_input_never_activates_the_daq(tmp_path, capsys, logdir):
    """A CAN driver whose bus was opened (configured) when the log cannot be created: a
    listener on the same virtual bus sees no frame - no SYNC, no current command."""
    import can

    channel = f"hilrt-loop-badinput-{os.getpid()}"
    listener = can.Bus(interface="virtual", channel=channel)
    try:
        cfg = write_config(
            tmp_path,
            {
                "driver": {
                    "name": "can",
                    "plant": "<delete>",
                    "seed": "<delete>",
                    "excitation": "<delete>",
                    "bus": {"interface": "virtual", "channel": channel, "bitrate": 1000000},
                    "dbc": str(BENCH.parent / "can" / "stewart.dbc"),
                },
                "loop": {"rate_hz": 1000},
                "controller": None,
            },
        )
        blocker = tmp_path / "file"
        blocker.write_text("")
        rc = main(["run", str(cfg), "--log", f"{blocker}/x.mcap"])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and "log.path" in err[0], err
        assert listener.recv(timeout=0.2) is None
    finally:
        listener.shutdown()


def test_timing_out_saves_the_loop_result_arrays(tmp_path, capsys):
    out = tmp_path / "t.npz"
    argv = ["run", str(BENCH), "--free-run", "--duration", "0.2", "--no-log", "--quiet"]
    assert main([*argv, "--timing-out", str(out)]) == 0
    assert "after 1000 ticks" in capsys.readouterr().out
    d = np.load(out)
    assert int(d["ticks"]) == 1000 and len(d["compute_ns"]) == 1000 and len(d["latency_ns"]) == 1000
    assert np.all(d["compute_ns"] > 0) and not d["latency_ns"].any()  # free-running: no waits
    assert float(d["wall_s"]) > 0 and int(d["overruns"]) == 0 == int(d["overrun_cycles"])


def test_a_run_shorter_than_the_grace_reports_a_max_not_below_its_p99(tmp_path):
    """A 0.2 s real-time run lies inside the overrun grace (0.5 s): the summary's max
    wake-up latency is still at least its p99, and matches the saved latency array's max."""
    timing = tmp_path / "t.npz"
    done = run_hilrt(
        str(BENCH), "--duration", "0.2", "--no-log", "--quiet", "--timing-out", str(timing)
    )
    assert done.returncode == 0, done.stderr
    line = next(x for x in done.stdout.splitlines() if x.startswith("wake-up latency:"))
    p99, mx = (float(v) for v in re.findall(r"(?:p99|max) ([0-9.]+) us", line))
    assert mx >= p99 > 0.0, line
    lat = np.load(timing)["latency_ns"]
    assert mx == pytest.approx(lat.max() / 1e3, abs=0.051)  # all inside the grace
