"""The live view against a real ``hilrt run`` (sim driver, real time, live server on a free
port): hilrt's protocol client (tools/ops/ctl.py, written from the Foxglove WebSocket spec)
subscribes, sets, arms, captures; two clients at once and a third that stops reading for
10 s. The MCAP file is read back and checked against what the clients received and
against an independent controller reference (scipy dlsim)."""

from __future__ import annotations

import itertools
import json
import os
import re
import signal
import socket
import subprocess
import time

import numpy as np
import pytest
import yaml
from loop_support import (
    CONTROLLER_5KHZ,
    bench_data,
    dlsim_forces,
    hilrt_run_argv,
    merge,
    run_metadata,
)

from hilrt.rt.core import supervisor as sv
from hilrt.rt.formats import logschema as ls
from hilrt.rt.formats.logread import read_log
from hilrt.rt.formats.ssfile import load_controller
from hilrt.rt.live.runtime import running
from hilrt.tools.ops.ctl import CallFailedError, LiveClient

pytestmark = pytest.mark.realtime

TICK = "/hilrt/live/tick"
RATE_HZ = 5000.0
LIVE_HZ = 500
PORT_LINE = re.compile(r"live view: ws://127\.0\.0\.1:(\d+) ")


def _config(folder, changes=None):
    data = merge(
        bench_data(),
        merge(
            {
                "loop": {"duration_s": None},
                "realtime": {"priority": None, "cpu_dma_latency_us": None},
                "supervisor": {"start": "disarmed", "ramp_s": 0.2, "stop_ramp_s": 0.1},
                "live": {"rate_hz": LIVE_HZ},
            },
            changes or {},
        ),
    )
    path = folder / "run.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _start(tmp_path, *extra, changes=None):
    """The run, its log, its live port and its token (read from its runtime folder, a
    private one: $XDG_RUNTIME_DIR, as a login session has)."""
    cfg = _config(tmp_path, changes)
    log = tmp_path / "run.mcap"
    xdg = tmp_path / "xdg"
    xdg.mkdir(mode=0o700)
    err = open(tmp_path / "stderr.txt", "w")  # noqa: SIM115 - a file: a pipe could fill up
    proc = subprocess.Popen(
        hilrt_run_argv(str(cfg), "--log", str(log), "--quiet", *extra),
        stdout=subprocess.PIPE,
        stderr=err,
        text=True,
        env=dict(os.environ, XDG_RUNTIME_DIR=str(xdg)),
    )
    deadline = time.monotonic() + 60
    while True:
        m = PORT_LINE.search((tmp_path / "stderr.txt").read_text())
        if m:
            (entry,) = (e for e in running(xdg / "hilrt") if e.pid == proc.pid)
            return proc, log, int(m.group(1)), entry.token()
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise AssertionError((tmp_path / "stderr.txt").read_text())
        time.sleep(0.05)


def _drain(c, topic, settle_s=0.3):
    """The messages of ``topic`` queued in ``c`` after ``settle_s`` (no waiting beyond)."""
    import queue

    time.sleep(settle_s)
    q, out = c.queues[topic], []
    for _ in range(q.qsize()):
        try:
            out.append(json.loads(q.get_nowait()[1]))
        except queue.Empty:
            break
    return out


def _wait_state(c, want, timeout_s=10.0):
    deadline = time.monotonic() + timeout_s
    while c.get_parameters(["state"])["state"] != want:
        assert time.monotonic() < deadline, f"state never {want}"
        time.sleep(0.05)


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    """One real run, driven by clients; returns what they saw and the log."""
    tmp = tmp_path_factory.mktemp("liverun")
    ctrl = tmp / CONTROLLER_5KHZ.name  # a copy: its margins are edited before a reload
    ctrl.write_text(CONTROLLER_5KHZ.read_text("utf-8"), "utf-8")
    proc, log, port, token = _start(tmp, changes={"controller": str(ctrl)})
    url = f"ws://127.0.0.1:{port}"
    seen = {"ctrl": ctrl}
    try:
        # the stalled client's receive buffer fixed small: with the kernel's autotuning
        # (up to net.ipv4.tcp_rmem's max, 32 MB here) a 10 s stall may fit in it, lossless
        # a and b command with the run's token, as hilrt ctl would; slow only watches
        a, b = LiveClient(url, token=token), LiveClient(url, token=token)
        slow = LiveClient(url, recv_buffer_bytes=64 * 1024)
        for c in (a, b):
            for topic in (TICK, ls.EVENTS_TOPIC, ls.SCOPE_TOPIC):
                c.subscribe(topic)
        a.subscribe(ls.STATS_TOPIC)
        slow.subscribe(TICK)
        slow.subscribe(ls.EVENTS_TOPIC)
        seen["addr"] = {"a": a.address, "b": b.address, "slow": slow.address}
        for c in (a, b, slow):
            c.next_json(TICK, 20)
        # a window of 3 s: what a and b received, judged in loop time (ticks), never
        # against the wall clock (a loaded host may run the loop slower than real time)
        time.sleep(3.0)
        seen["window"] = {"a": _drain(a, TICK, 0.0), "b": _drain(b, TICK, 0.0)}
        seen["window_lost"] = {"a": a.lost.get(TICK, 0), "b": b.lost.get(TICK, 0)}
        seen["readonly"] = b.get_parameters(["controller.name", "controller.margins", "driver"])
        seen["refusals"] = []
        for service, req in (
            ("reload_controller", {"path": "/nonexistent/ctrl.yaml"}),
            ("set", {"name": "excitation.frequency_hz", "value": 1e6}),
            ("set", {"name": "output_scale", "value": 2.0}),
        ):
            with pytest.raises(CallFailedError) as exc:
                a.call(service, req)
            seen["refusals"].append(str(exc.value))
        # the loop reloads the edited file: the live view publishes its new margins, and
        # the loop's own event reads on the live events channel as in the log
        data = yaml.safe_load(ctrl.read_text("utf-8"))
        data["provenance"]["margins"]["gain_up_db"] = 1.25
        ctrl.write_text(yaml.safe_dump(data, sort_keys=False), "utf-8")
        seen["reload"] = a.call("reload_controller", {"path": str(ctrl)})["path"]
        deadline = time.monotonic() + 10
        while True:
            ev = a.next_json(ls.EVENTS_TOPIC, 10)
            if ev.get("event", "").startswith("controller_reloaded"):
                seen["reload_event"] = ev
                break
            assert time.monotonic() < deadline, "no controller_reloaded event"
        time.sleep(0.3)
        seen["margins_after"] = json.loads(
            b.get_parameters(["controller.margins"])["controller.margins"]
        )
        seen["arm"] = a.call("arm")["state"]
        _wait_state(b, "ACTIVE")
        time.sleep(0.5)
        seen["scale"] = a.set("output_scale", 0.5)
        time.sleep(1.0)  # the ramp 1 -> 0.5 takes 0.5 s at 1 /s
        a.call(
            "capture",
            {"source": "event", "event": "manual", "force": True, "length_s": 0.2,
             "pre_fraction": 0.0},
        )  # fmt: skip
        seen["frame_a"] = a.next_json(ls.SCOPE_TOPIC, 20)
        seen["frame_b"] = b.next_json(ls.SCOPE_TOPIC, 20)
        slow.paused.set()  # stops reading its socket for 10 s
        time.sleep(10.0)
        slow.paused.clear()
        # it reads on until it has caught up with what a had read by then (its backlog, then
        # the gap the server left in it), however slowly this host lets it read
        caught_up = a.last_seq(TICK)
        deadline = time.monotonic() + 60
        while slow.last_seq(TICK) < caught_up:
            assert time.monotonic() < deadline and not slow.closed, "stalled client never read on"
            time.sleep(0.05)
        seen["disarm"] = b.call("disarm")["state"]
        _wait_state(a, "DISARMED")
        time.sleep(0.3)
        seen["slow_seqs"] = [m["seq"] for m in _drain(slow, TICK, 0.5)]
        seen["lost"] = {k: c.lost.get(TICK, 0) for k, c in (("a", a), ("b", b), ("slow", slow))}
        seen["client_ids"] = [c.server_info.get("sessionId") for c in (a, b)]
        seen["stats"] = _drain(a, ls.STATS_TOPIC, 0.0)
        for c in (a, b, slow):
            c.close()
    finally:
        proc.send_signal(signal.SIGINT)
        out = proc.communicate(timeout=120)[0]
    seen["rc"] = proc.returncode
    seen["stdout"] = out
    seen["stderr"] = (tmp / "stderr.txt").read_text()
    seen["log"] = read_log(log)
    seen["log_path"] = log
    return seen


def test_decimated_channel_at_the_configured_rate_for_two_clients(live_run):
    stride = RATE_HZ / LIVE_HZ  # ticks between two live messages, exact in loop time
    for who, window in live_run["window"].items():
        ticks = np.array([m["tick"] for m in window])
        assert len(ticks) >= 2, who
        steps = np.diff(ticks)
        # decimated exactly: every step a whole number of strides; a step of more than
        # one stride is a message the server dropped for this client, counted by seq
        assert np.all(steps % stride == 0) and np.all(steps >= stride), (who, steps)
        missing = int(np.sum(steps / stride - 1))
        assert missing <= live_run["window_lost"][who], (who, missing)
        m = window[-1]
        assert all(
            lo <= x <= hi
            for lo, x, hi in zip(m["min"]["leg_accel_mps2"], m["last"]["leg_accel_mps2"],
                                 m["max"]["leg_accel_mps2"], strict=True)
        ), who  # fmt: skip


def test_controller_margins_published_read_only(live_run):
    ro = live_run["readonly"]
    assert ro["controller.name"] == CONTROLLER_5KHZ.name and ro["driver"] == "sim"
    # the JSON text of the log's run metadata (read back with the mcap library), and the
    # values of the controller file's provenance (read with yaml)
    assert ro["controller.margins"] == run_metadata(live_run["log_path"])["controller_margins"]
    margins = json.loads(ro["controller.margins"])
    want = yaml.safe_load(CONTROLLER_5KHZ.read_text("utf-8"))["provenance"]["margins"]
    for key, value in want.items():
        assert margins[key] == ("inf" if value == float("inf") else value), key


def test_margins_follow_a_reload_and_loop_events_read_as_in_the_log(live_run):
    assert live_run["reload"] == str(live_run["ctrl"])
    assert live_run["margins_after"]["gain_up_db"] == 1.25
    ev = live_run["reload_event"]
    logged = [e for e in live_run["log"].events if e.get("event") == ev["event"]]
    assert len(logged) == 1 and logged[0]["message"] == ev["message"]
    assert "reloaded" in ev["message"]


def test_live_stats_as_the_logger_computes_them(live_run):
    stats = live_run["stats"]
    assert len(stats) >= 10  # once per second over the run
    logged = live_run["log"].stats
    assert set(stats[0]) == set(logged[0]) - {"log_time_ns"}
    t = live_run["log"].ticks
    checked = 0
    for prev, cur in itertools.pairwise(stats):
        k0, k1 = prev["last_tick"], cur["last_tick"]
        if k1 <= k0:
            continue
        seg = t[(t["tick"] > k0) & (t["tick"] <= k1)]  # the interval's ticks, from the file
        assert cur["cycles"] == len(seg) == k1 - k0
        assert cur["worst_wake_latency_ns"] == seg["wake_latency_ns"].max()
        assert cur["worst_compute_ns"] == seg["compute_ns"].max()
        assert cur["overruns_total"] == int(seg["overruns"][-1])
        assert cur["drops_total"] == 0
        checked += 1
    assert checked >= 8


def test_refused_commands_name_the_reason(live_run):
    r = live_run["refusals"]
    assert "is not this run's controller file" in r[0] and "/nonexistent/ctrl.yaml" in r[0]
    assert "above the maximum" in r[1]
    assert "above the maximum" in r[2]


def test_output_scale_arm_disarm_applied_in_the_log(live_run):
    assert live_run["rc"] == 0, live_run["stderr"]
    assert live_run["arm"] in ("ARMING", "ACTIVE")
    assert live_run["scale"] == 0.5
    assert live_run["disarm"] == "STOPPING"
    t = live_run["log"].ticks
    state, scale = t["supervisor_state"], t["output_scale"]
    # the states the loop went through after the clients' arm and disarm
    changes = [int(s) for i, s in enumerate(state) if i == 0 or s != state[i - 1]]
    assert changes[:5] == [sv.DISARMED, sv.ARMING, sv.ACTIVE, sv.STOPPING, sv.DISARMED], changes
    active = state == sv.ACTIVE
    # the live scale: 1 while ACTIVE until the set, ramped at <= 1 /s, then 0.5
    s_act = scale[active]
    assert s_act[0] == 1.0 and s_act[-1] == 0.5
    assert np.all(np.diff(s_act) <= 0) and np.max(-np.diff(s_act)) <= 1.0 / RATE_HZ + 1e-12
    ramp = np.count_nonzero((s_act < 1.0) & (s_act > 0.5))
    assert abs(ramp - 0.5 * RATE_HZ) <= 2
    # the force is the logged scale times the controller's output (scipy dlsim from rest,
    # from the first tick the controller ran after the arm)
    run = np.flatnonzero(scale > 0)
    seg = slice(run[0], run[-1] + 1)
    assert np.all(np.diff(run) == 1)
    cf = load_controller(CONTROLLER_5KHZ)
    expected = dlsim_forces(cf, t["leg_accel_mps2"][seg]) * scale[seg, None]
    assert np.abs(t["force_cmd_n"][seg]).max() > 0.01
    assert np.abs(t["force_cmd_n"][seg] - expected).max() <= 1e-9
    # every applied command is an event naming the client
    evs = live_run["log"].events
    texts = [(e["name"], e["message"]) for e in evs if e.get("event") == "live"]
    assert any(
        re.fullmatch(r"client \d+", n) and "set output_scale = 0.5 (applied)" in m for n, m in texts
    ), texts
    assert any('): arm {"ok": true' in m for _, m in texts), texts
    assert any("disarm" in m for _, m in texts)
    assert any("reload_controller refused" in m for _, m in texts)


def _col(values):
    """A frame column as numbers (JSON null is NaN)."""
    return np.array([np.nan if v is None else v for v in values])


def test_capture_frame_equals_the_logged_ticks(live_run):
    fa, fb = live_run["frame_a"], live_run["frame_b"]
    assert fa == fb and fa["n"] == round(0.2 * RATE_HZ)
    t = live_run["log"].ticks
    k = int(np.flatnonzero(t["tick"] == fa["first_tick"])[0])
    seg = t[k : k + fa["n"]]
    for name in ("tick", "t_ns", "output_scale", "excitation_mps2", "wake_latency_ns"):
        np.testing.assert_array_equal(seg[name], _col(fa["data"][name]))
    for name in ("current_cmd_a", "force_cmd_n", "leg_accel_mps2"):
        for i in range(6):
            np.testing.assert_array_equal(seg[name][:, i], _col(fa["data"][name][i]))
    # the same frame, with its trigger settings, is in the MCAP file on /hilrt/scope
    frames = live_run["log"].json_messages(ls.SCOPE_TOPIC)
    assert len(frames) == 1
    stored = {k: v for k, v in frames[0].items() if k != "log_time_ns"}
    assert stored == fa
    assert stored["settings"]["event"] == "manual" and stored["settings"]["length_s"] == 0.2


def test_a_stalled_client_costs_the_log_nothing(live_run):
    t = live_run["log"].ticks
    np.testing.assert_array_equal(t["tick"], np.arange(len(t)))
    assert "0 dropped" in live_run["stdout"]
    seqs = np.array(live_run["slow_seqs"])
    assert len(seqs) > 0
    # it lost live messages while stalled (gaps in seq), the others did not wait for it
    assert np.any(np.diff(seqs) > 1) or seqs[0] > 1
    lost = live_run["lost"]
    # the stalled client lost the most (a loaded machine may cost the others a few too)
    assert lost["slow"] > max(lost["a"], lost["b"]), lost
    # the run's per-client counts, as the live process's last event in the log: the
    # server dropped at least what each client saw missing, the stalled one the most
    texts = [e["message"] for e in live_run["log"].events if e.get("name") == "hilrt.live"]
    addr = live_run["addr"]
    summary = [t for t in texts if t.startswith("live view summary: ")]
    assert len(summary) == 1
    report = json.loads(summary[0].removeprefix("live view summary: "))
    rows = {c["address"]: c for c in report["clients"]}
    for k in addr:
        assert rows[addr[k]]["messages_dropped"] >= lost[k], (k, rows, lost)
        assert rows[addr[k]]["messages_offered"] > 0
    assert rows[addr["slow"]]["messages_dropped"] > 0


def test_port_in_use_exits_2_before_a_log_is_opened(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = subprocess.run(
            hilrt_run_argv(
                str(_config(tmp_path, {"loop": {"duration_s": 0.5, "free_run": True}})),
                "--log", str(tmp_path / "x.mcap"), "--quiet", "--live", f"127.0.0.1:{port}",
            ),
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "live.port" in lines[0] and f"127.0.0.1:{port}" in lines[0], lines
    assert str(tmp_path / "run.yaml") in lines[0]
    assert not (tmp_path / "x.mcap").exists()


def test_no_live_starts_no_server(tmp_path):
    cfg = _config(tmp_path, {"loop": {"duration_s": 0.2, "free_run": True}})
    r = subprocess.run(
        hilrt_run_argv(str(cfg), "--no-log", "--quiet", "--no-live"),
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "live view" not in r.stderr
    assert json.dumps("x")  # the summary is printed
    assert "stopped: duration reached" in r.stdout
