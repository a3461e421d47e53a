"""The logging pipeline end to end: a real producer process, the real logger process,
the files read back with mcap's own reader and mcap_ros2's CDR decoder (independent
of hilrt's code), and with hilrt's fast reader."""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from logproducer import make_records
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from hilrt.rt.errors import InputError
from hilrt.rt.formats import logschema as ls
from hilrt.rt.formats.logread import read_log
from hilrt.rt.log.config import LogConfig
from hilrt.rt.log.handle import LogHandle
from hilrt.rt.log.mcapfile import McapLogFile
from hilrt.rt.log.stats import StatsWindow

PRODUCER = Path(__file__).with_name("logproducer.py")


def start_producer(*args: str, new_session: bool = False, env=None) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, str(PRODUCER), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=new_session,
        env=env,
    )


def finish_producer(proc: subprocess.Popen, timeout: float = 120) -> dict:
    out, err = proc.communicate(timeout=timeout)
    lines = {}
    for line in out.splitlines():
        key, _, rest = line.partition(" ")
        lines[key] = rest
    lines["_rc"] = proc.returncode
    lines["_stderr"] = err
    return lines


def run_producer(*args: str) -> dict:
    res = finish_producer(start_producer(*args))
    assert res["_rc"] == 0, res["_stderr"]
    res["summary"] = json.loads(res["SUMMARY"])
    return res


def wait_gone(pid: int, timeout: float = 30) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.02)
    raise AssertionError(f"process {pid} still running")


def independent_ticks(path: str) -> tuple[np.ndarray, list[int], object]:
    """Ticks via mcap's reader + mcap_ros2's decoder, one message at a time."""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        rows, times = [], []
        for _schema, _channel, message, msg in reader.iter_decoded_messages(
            topics=[ls.TICK_TOPIC], log_time_order=False
        ):
            row = np.zeros((), dtype=ls.TICK_DTYPE)
            for fld in ls.TICK_FIELDS:
                row[fld.name] = getattr(msg, fld.name)
            rows.append(row)
            times.append(message.log_time)
    return np.array(rows, dtype=ls.TICK_DTYPE), times, summary


def assert_same_records(a: np.ndarray, b: np.ndarray) -> None:
    """Equal field by field, NaN == NaN (byte-identical records)."""
    assert a.shape == b.shape
    assert np.array_equal(a.view(np.uint8), b.view(np.uint8))


@pytest.fixture(scope="module")
def roundtrip(tmp_path_factory):
    out = tmp_path_factory.mktemp("rt") / "run.mcap"
    n, seed = 12000, 3
    res = run_producer("--out", str(out), "--n", str(n), "--seed", str(seed), "--signal-logger")
    return out, n, seed, res


def test_round_trip_independent_reader(roundtrip):
    out, n, seed, res = roundtrip
    expected = make_records(n, seed)
    got, times, summary = independent_ticks(str(out))
    assert summary is not None  # finished file: summary present
    assert len(got) == n  # one message per pushed tick
    assert_same_records(got, expected)
    assert np.all(np.diff(np.array(times, dtype=np.int64)) > 0)
    s = res["summary"]
    assert s["finished"] and s["ticks_written"] == n and s["ticks_dropped"] == 0
    assert s["messages"][ls.TICK_TOPIC] == n
    assert summary.statistics.channel_message_counts[1] == n


def test_round_trip_fast_reader_identical(roundtrip):
    out, _n, _seed, _res = roundtrip
    ref, times, _ = independent_ticks(str(out))
    data = read_log(out)
    assert data.complete and not data.problems
    assert_same_records(data.ticks, ref)
    assert data.log_time_ns.tolist() == times


def test_log_describes_itself(roundtrip):
    out, n, seed, _res = roundtrip
    with open(out, "rb") as f:
        reader = make_reader(f)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        attach = {a.name: a.data for a in reader.iter_attachments()}
        summary = reader.get_summary()
    run = meta[ls.RUN_METADATA_NAME]
    assert run["schema_version"] == str(ls.SCHEMA_VERSION)
    assert run["period_ns"] == "200000"
    assert json.loads(run["driver"]) == {"driver": "sim", "seed": seed}
    assert attach["run_config.yaml"].startswith(b"driver:")
    assert attach["controller.yaml"] == b"format: hilrt.controller/1\n"
    assert "plant.yaml" not in attach
    tick_ch = next(c for c in summary.channels.values() if c.topic == ls.TICK_TOPIC)
    assert tick_ch.metadata["hilrt_schema_version"] == str(ls.SCHEMA_VERSION)
    assert summary.schemas[tick_ch.schema_id].encoding == "ros2msg"
    # log_time = t_ns + the stored monotonic->realtime offset
    offset = int(run["mono_to_realtime_offset_ns"])
    data = read_log(out)
    assert np.array_equal(data.log_time_ns.astype(np.int64), data.ticks["t_ns"] + offset)
    assert meta["hilrt.file_summary"]["ticks"] == str(n)


def test_events_and_stats(roundtrip):
    out, n, seed, _res = roundtrip
    data = read_log(out)
    events = data.events
    names = [e["event"] for e in events]
    assert "run_start" in names and "mode" in names and "logger_stop" in names
    fault = next(e for e in events if e["event"] == "fault")
    assert "bus_off" in fault["message"] and fault["level"] == ls.LEVEL_ERROR
    for e in events:  # foxglove.Log fields
        assert set(e) >= {"timestamp", "level", "message", "name"}
        assert e["timestamp"]["sec"] * 10**9 + e["timestamp"]["nsec"] == e["log_time_ns"]
    stats = data.stats
    assert stats and sum(s["cycles"] for s in stats) == n
    last = stats[-1]
    expected = make_records(n, seed)
    bits = (expected["saturated_mask"][:, None] >> np.arange(6, dtype=np.uint64)) & np.uint64(1)
    assert last["saturations_total_per_leg"] == bits.sum(axis=0).tolist()
    assert last["overruns_total"] == int(expected["overruns"][-1])
    assert last["cycles_total"] == n and last["last_tick"] == n - 1
    assert last["worst_wake_latency_ns"] <= int(expected["wake_latency_ns"].max())
    assert max(s["worst_compute_ns"] for s in stats) == int(expected["compute_ns"].max())
    assert sum(s["fault_ticks"] for s in stats) == int(np.count_nonzero(expected["fault_code"]))
    assert last["counters"] == {"rx_frames": 1234, "bus_errors": 7}
    assert last["drops_total"] == 0


def test_drops_are_counted_and_reported(tmp_path):
    out = tmp_path / "drops.mcap"
    n = 20000
    res = run_producer("--out", str(out), "--n", str(n), "--capacity", "64")
    s = res["summary"]
    drops = s["producer_dropped"]
    assert drops > 0  # 64 slots cannot hold a burst of 20000 pushes
    assert s["ticks_dropped"] == drops and s["ticks_written"] + drops == n
    assert int(res["PUSHED"]) == s["ticks_written"]
    data = read_log(out)
    assert len(data.ticks) == n - drops
    ticks = data.ticks["tick"].astype(np.int64)
    assert np.all(np.diff(ticks) >= 1)
    inner_gaps = int(np.sum(np.diff(ticks) - 1))
    assert s["tick_gaps"] == inner_gaps  # gaps between logged ticks, seen by the logger
    assert inner_gaps + int(ticks[0]) + (n - 1 - int(ticks[-1])) == drops
    ev = [e for e in data.events if e["event"] == "ticks_dropped"]
    assert ev and sum(e["iarg"] for e in ev) == drops
    assert data.stats[-1]["drops_total"] == drops
    assert sum(st["drops"] for st in data.stats) == drops
    assert data.metadata_named("hilrt.file_summary")["ticks_dropped_total"] == str(drops)


def test_parent_death_leaves_finished_file(tmp_path):
    out = tmp_path / "killed.mcap"
    n = 8000
    proc = start_producer("--out", str(out), "--n", str(n), "--kill-self")
    res = finish_producer(proc)
    assert res["_rc"] == -signal.SIGKILL
    wait_gone(int(res["LOGGER"]))
    got, _times, summary = independent_ticks(str(out))
    assert summary is not None  # the logger finished the file after its parent died
    assert_same_records(got, make_records(n, 1))
    data = read_log(out)
    assert data.complete
    assert any(e["event"] == "parent_died" for e in data.events)
    assert data.metadata_named("hilrt.file_summary")["reason"] == "parent died"


def test_ctrl_c_to_the_process_group(tmp_path):
    """SIGINT to the whole group (as Ctrl-C does): the loop process dies of
    KeyboardInterrupt, the logger ignores it and finishes the file."""
    out = tmp_path / "ctrlc.mcap"
    proc = start_producer(
        "--out", str(out), "--n", "50000", "--rate-hz", "5000", new_session=True
    )  # fmt: skip
    logger_pid = int(proc.stdout.readline().split()[1])
    time.sleep(0.5)
    os.killpg(proc.pid, signal.SIGINT)
    res = finish_producer(proc)
    assert res["_rc"] != 0 and "KeyboardInterrupt" in res["_stderr"]
    wait_gone(logger_pid)
    got, _times, summary = independent_ticks(str(out))
    assert summary is not None and 0 < len(got) < 50000
    assert_same_records(got, make_records(50000, 1)[: len(got)])


def test_loop_exit_without_stop_finishes_file(tmp_path):
    out = tmp_path / "atexit.mcap"
    res = finish_producer(start_producer("--out", str(out), "--n", "3000", "--no-stop"))
    assert res["_rc"] == 0, res["_stderr"]
    assert "SUMMARY" not in res
    wait_gone(int(res["LOGGER"]))
    got, _times, summary = independent_ticks(str(out))
    assert summary is not None and len(got) == 3000
    assert read_log(out).metadata_named("hilrt.file_summary")["reason"] == "stop requested"


def test_file_readable_while_written(tmp_path):
    """Chunks are closed and fsync-ed every flush interval: a copy of the growing
    file reads up to its last chunk, which is recent."""
    out = tmp_path / "live.mcap"
    flush_s = 0.5
    proc = start_producer(
        "--out", str(out), "--n", "25000", "--rate-hz", "5000", "--real-times",
        "--flush-s", str(flush_s),
    )  # fmt: skip
    try:
        assert proc.stdout.readline().startswith("LOGGER")
        time.sleep(2.5)
        snap = tmp_path / "snap.mcap"
        shutil.copyfile(out, snap)
        now_ns = time.monotonic_ns()
        data = read_log(snap)
        assert not data.complete
        assert len(data.ticks) > 0 and data.chunks >= 2
        assert np.array_equal(data.ticks["tick"], np.arange(len(data.ticks), dtype=np.uint64))
        age_s = (now_ns - int(data.ticks["t_ns"][-1])) / 1e9
        assert age_s < flush_s + 1.5, age_s  # the chunk size alone would hold ~40 s
    finally:
        res = finish_producer(proc)
    assert res["_rc"] == 0, res["_stderr"]
    data = read_log(out)
    assert data.complete and len(data.ticks) == 25000
    times = np.load(str(out) + ".times.npy")
    assert np.array_equal(data.ticks["t_ns"], times)


@pytest.mark.parametrize("mode", ["time", "bytes"])
def test_rotation_loses_no_tick(tmp_path, mode):
    folder = tmp_path / "logs"
    folder.mkdir()
    n = 10000
    rot = ["--rotate-s", "0.3"] if mode == "time" else ["--rotate-bytes", "150000"]
    res = run_producer(
        "--out", str(folder) + "/", "--n", str(n), "--rate-hz", "5000", "--flush-s", "0.1", *rot
    )
    files = res["summary"]["files"]
    assert len(files) >= 3
    assert sorted(files) == files == sorted(str(p) for p in folder.glob("hilrt-*.mcap"))
    for f in files:
        assert Path(f).name.startswith("hilrt-") and Path(f).name[6:14].isdigit()
    parts = []
    for f in files:
        got, _times, summary = independent_ticks(f)
        assert summary is not None
        with open(f, "rb") as fh:
            reader = make_reader(fh)
            assert ls.RUN_METADATA_NAME in [m.name for m in reader.iter_metadata()]
            assert "run_config.yaml" in [a.name for a in reader.iter_attachments()]
        parts.append(got)
    ticks = np.concatenate(parts)
    assert_same_records(ticks, make_records(n, 1))  # contiguous, nothing lost or repeated


def test_disk_guard_stop_loop(tmp_path):
    out = tmp_path / "disk.mcap"
    res = run_producer(
        "--out", str(out), "--n", "2000", "--flush-s", "0.1",
        "--min-free-bytes", str(1 << 62), "--disk-policy", "stop_loop", "--wait-loop-stop",
    )  # fmt: skip
    assert res["LOOPSTOP"] == "1 1"  # flag set, reason LOOP_STOP_DISK_LOW
    data = read_log(out)
    assert data.complete and len(data.ticks) == 2000  # logging went on
    assert any(e["event"] == "disk_low" for e in data.events)


def test_disk_guard_stop_logging(tmp_path):
    out = tmp_path / "disk.mcap"
    n = 10000
    res = run_producer(
        "--out", str(out), "--n", str(n), "--rate-hz", "5000", "--flush-s", "0.2",
        "--min-free-bytes", str(1 << 62), "--disk-policy", "stop_logging",
    )  # fmt: skip
    s = res["summary"]
    assert s["disk_low"] and s["discarded_disk_full"] > 0
    assert s["ticks_written"] + s["discarded_disk_full"] == n
    data = read_log(out)
    assert data.complete and len(data.ticks) == s["ticks_written"]
    assert any(e["event"] == "disk_low" and e["level"] == ls.LEVEL_FATAL for e in data.events)


def test_bad_config_and_existing_output(tmp_path):
    with pytest.raises(InputError, match="disk_policy"):
        LogConfig(output=str(tmp_path / "a.mcap"), period_ns=200_000, disk_policy="x").validate()
    with pytest.raises(InputError, match="directory"):
        LogConfig(output=str(tmp_path / "a.mcap"), period_ns=200_000, rotate_s=1).validate()
    existing = tmp_path / "exists.mcap"
    existing.write_bytes(b"precious")
    with pytest.raises(InputError, match="exists"):
        LogHandle(LogConfig(output=str(existing), period_ns=200_000))
    assert existing.read_bytes() == b"precious"


def test_missing_codec_is_loud(tmp_path, monkeypatch):
    """A compression whose codec cannot be imported is an InputError before anything starts
    (no silent fallback to another codec), from the config and from the file writer."""
    monkeypatch.setitem(sys.modules, "zstandard", None)  # "import zstandard" now fails
    out = tmp_path / "z.mcap"
    cfg = LogConfig(output=str(out), period_ns=200_000, compression="zstd")
    with pytest.raises(InputError, match=r"compression: zstd needs .*'zstandard'"):
        LogHandle(cfg)
    with pytest.raises(InputError, match="compression"):
        McapLogFile(out, cfg, {}, [], time.time_ns())
    assert not out.exists()
    # lz4 needs only lz4: the file says so in every chunk (mcap's own reader)
    cfg.compression = "lz4"
    f = McapLogFile(out, cfg, {}, [], time.time_ns())
    rec = make_records(10, seed=1)
    f.write_ticks(rec.view(np.uint8).reshape(10, -1), rec["t_ns"].astype(np.uint64), rec["tick"])
    f.close({})
    with open(out, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary.chunk_indexes
    assert {c.compression for c in summary.chunk_indexes} == {"lz4"}


def test_one_stats_value_feeds_every_sink():
    """StatsWindow against plain-Python counts of the same records; the MCAP message, the
    console line and systemd's STATUS show the figures of that one value."""
    rec = make_records(400, seed=5)
    rec["tick"][150:] += 3  # a gap of 3 inside the first batch
    rec["tick"][300:] += 2  # and one of 2 between the batches
    a, b = rec[:300], rec[300:]
    w = StatsWindow()
    w.observe(a)
    w.observe(b)
    s = w.take(drops_total=7, cycles_total=400, event_drops_total=1, ring_fill_max=9, counters={})
    ticks = [int(t) for t in rec["tick"]]
    masks = [int(m) for m in rec["saturated_mask"]]
    sat = [sum((m >> leg) & 1 for m in masks) for leg in range(6)]
    msg = json.loads(json.dumps(s.message()))
    assert list(msg) == list(ls.STATS_SCHEMA["properties"])
    assert msg["tick_gaps_total"] == (ticks[-1] - ticks[0] + 1) - len(ticks) == 5
    assert msg["last_tick"] == ticks[-1] and msg["cycles"] == 400
    assert msg["saturations_per_leg"] == sat == msg["saturations_total_per_leg"]
    assert msg["overruns"] == msg["overruns_total"] == int(rec["overruns"][-1])
    assert msg["worst_wake_latency_ns"] == max(int(x) for x in rec["wake_latency_ns"])
    assert msg["fault_ticks"] == sum(1 for x in rec["fault_code"] if x)
    assert msg["invalid_channel_ticks"] == sum(1 for x in rec["valid_mask"] if x != 0xFFF)
    assert msg["mode"] == int(rec["mode"][-1]) and msg["drops"] == 7

    def figure(text: str, label: str) -> int:
        return int(re.search(rf"{label} (\d+)", text).group(1))

    line, status = s.status_line(200_000), s.systemd_status()
    for text in (line, status):
        assert figure(text, "overruns") == msg["overruns_total"]
        assert figure(text, "saturations") == sum(sat)
        assert figure(text, "log drops") == 7
    assert figure(line, "faults") == msg["fault_ticks"]
    t_s = float(re.search(r"t=\s*([-\d.]+) s", line).group(1))
    assert t_s == pytest.approx(ticks[-1] * 200e-6, abs=0.005)  # last tick's time, 0.01 s shown
    # the next interval starts empty; totals carry over
    s2 = w.take(drops_total=10, cycles_total=400, event_drops_total=1, ring_fill_max=9, counters={})
    assert (s2.cycles, s2.overruns, s2.drops, s2.drops_total) == (0, 0, 3, 10)
    assert s2.saturations_per_leg == [0] * 6 and s2.saturations_total_per_leg == sat
    assert s2.tick_gaps_total == 5 and s2.overruns_total == msg["overruns_total"]


def test_logger_pets_systemd_watchdog_while_heartbeat_advances(tmp_path):
    """A fake NOTIFY_SOCKET: the logger process sends WATCHDOG=1 while the loop ticks."""
    sock_path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(sock_path)
    sock.settimeout(0.1)
    env = {**os.environ, "NOTIFY_SOCKET": sock_path, "WATCHDOG_USEC": "200000"}
    env.pop("WATCHDOG_PID", None)
    out = tmp_path / "wd.mcap"
    proc = start_producer("--out", str(out), "--n", "7500", "--rate-hz", "5000", env=env)
    msgs = []
    try:
        while proc.poll() is None:
            with contextlib.suppress(TimeoutError):
                msgs.append(sock.recv(256))
        res = finish_producer(proc)
    finally:
        sock.close()
    assert res["_rc"] == 0, res["_stderr"]
    pings = json.loads(res["SUMMARY"])["watchdog_pings"]
    assert msgs.count(b"WATCHDOG=1") == pings >= 3  # 1.5 s of ticks, a ping due every 0.1 s


def test_concurrent_creators_of_one_time_name_each_take_a_distinct_file(tmp_path):
    """Eight writers at once on one second's name: each gets its own file (O_EXCL), none is
    refused or shares one; a file already there is kept as it was."""
    import threading

    from hilrt.rt.log.process import create_first_free

    base = "hilrt-20250101T000000Z"
    (tmp_path / f"{base}.mcap").write_bytes(b"earlier run")
    barrier = threading.Barrier(8)
    got: list[Path] = []
    errors: list[BaseException] = []

    def writer(i: int) -> None:
        def create(p: Path):
            f = open(p, "xb")  # noqa: SIM115
            f.write(f"writer {i}".encode())
            f.close()
            return i

        barrier.wait(timeout=30)
        try:
            path, who = create_first_free(tmp_path, base, create)
            assert who == i
            got.append(path)
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=writer, args=(i,)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert errors == []
    assert sorted(p.name for p in got) == [f"{base}_{k:02d}.mcap" for k in range(1, 9)]
    assert (tmp_path / f"{base}.mcap").read_bytes() == b"earlier run"
    assert sorted(p.read_text() for p in got) == sorted(f"writer {i}" for i in range(8))


def test_two_runs_started_together_into_one_log_dir_both_log(tmp_path):
    """Two `hilrt run --log-dir D` started at the same moment: both exit 0, each with its
    own finished file (the same second's name taken by one, the next free one by the other)."""
    from loop_support import popen_hilrt, read_mcap

    from hilrt.rt.paths import BENCH_CONFIG

    out = tmp_path / "logs"
    procs = [
        popen_hilrt(
            str(BENCH_CONFIG), "--free-run", "--duration", "0.2", "--log-dir", str(out), "--quiet"
        )
        for _ in range(2)
    ]
    results = [p.communicate(timeout=180) for p in procs]
    for p, (_, err) in zip(procs, results, strict=True):
        assert p.returncode == 0, err
    files = sorted(out.glob("hilrt-*.mcap"))
    assert len(files) == 2
    for f in files:
        assert len(read_mcap(f)["ticks"]["tick"]) == round(0.2 * 5000) + 1
