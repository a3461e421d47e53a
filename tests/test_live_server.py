"""The live server end to end: a real loop stand-in process (tests/liveproducer.py) with the
real logger and live processes, real protocol clients: hilrt's own (tools/ops/ctl.py, written
from the Foxglove WebSocket spec on ``websockets``) and the npm ``@foxglove/ws-protocol``
client under Node (skipped when node/npm or the package cannot be had). The MCAP file is
read back with hilrt's reader and compared with what the clients received."""

from __future__ import annotations

import contextlib
import json
import queue
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from liveproducer import PERIOD_NS

from hilrt.rt.core import supervisor as sv
from hilrt.rt.formats import logschema as ls
from hilrt.rt.formats.logread import read_log
from hilrt.tools.ops.ctl import CallFailedError, LiveClient

PRODUCER = Path(__file__).with_name("liveproducer.py")
TICK = "/hilrt/live/tick"


@contextlib.contextmanager
def producer(tmp_path, seconds=30.0, rate_hz=500, token=""):
    out = tmp_path / "run.mcap"
    stop = tmp_path / "STOP"
    p = subprocess.Popen(
        [
            sys.executable,
            str(PRODUCER),
            "--out",
            str(out),
            "--seconds",
            str(seconds),
            "--rate-hz",
            str(rate_hz),
            "--stop-file",
            str(stop),
            "--token",
            token,
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        line = p.stdout.readline()
        assert line.startswith("PORT "), line
        res = {"port": int(line.split()[1]), "out": out, "proc": p}
        yield res
        stop.touch()
        text = p.communicate(timeout=120)[0]
        res["summary"] = json.loads(text.split("SUMMARY ", 1)[1])
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()


def _rate(client, topic, seconds):
    """Messages per second of *tick time* received over ``seconds`` of wall time.

    The decimator's grid is the ticks' clock, so this is what the server guarantees
    whatever the machine's load; a stand-in loop slowed by a busy machine produces fewer
    ticks per wall second, not fewer messages per tick second."""
    q = client.queues[topic]
    with contextlib.suppress(queue.Empty):
        while True:  # what arrived before the window
            q.get_nowait()
    ticks = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        with contextlib.suppress(queue.Empty):
            ticks.append(json.loads(q.get(timeout=0.2)[1])["tick"])
    assert len(ticks) > 10, f"{len(ticks)} messages in {seconds} s"
    return (len(ticks) - 1) / ((ticks[-1] - ticks[0]) * PERIOD_NS * 1e-9)


def test_two_clients_rate_commands_capture_and_log(tmp_path):
    with producer(tmp_path) as run:
        url = f"ws://127.0.0.1:{run['port']}"
        a, b = LiveClient(url), LiveClient(url)
        for c in (a, b):
            c.subscribe(TICK)
            c.subscribe(ls.EVENTS_TOPIC)
            c.subscribe("/hilrt/scope")
        a.next_json(TICK, 10)
        # the decimated channel at the configured rate (+-5 %), both clients at once
        ra = _rate(a, TICK, 3.0)
        assert abs(ra - 500) <= 25, ra
        assert b.received[TICK] > 0
        m = a.next_json(TICK)
        assert set(m["min"]) == set(m["max"]) and "current_cmd_a" in m["max"]
        assert all(
            lo <= hi
            for lo, hi in zip(m["min"]["current_cmd_a"], m["max"]["current_cmd_a"], strict=True)
        )
        # the decimation rate is a parameter: 100 Hz now
        assert a.set("live.rate_hz", 100) == 100
        time.sleep(0.5)
        r100 = _rate(b, TICK, 3.0)
        assert abs(r100 - 100) <= 5, r100
        # arm / disarm, output scale: the loop's applied values come back
        assert a.call("arm")["state"] == sv.STATE_NAMES[1]  # the stand-in acks mode 1
        assert a.set("output_scale", 0.25) == 0.25
        assert b.get_parameters(["output_scale"])["output_scale"] == 0.25
        assert b.get_parameters(["state"])["state"] == "ACTIVE"
        # a capture triggered by hand: one full-rate frame
        resp = a.call(
            "capture",
            {
                "source": "event",
                "event": "manual",
                "force": True,
                "length_s": 0.2,
                "pre_fraction": 0.0,
            },
        )
        assert resp["ok"]
        fa = a.next_json("/hilrt/scope", 10)
        fb = b.next_json("/hilrt/scope", 10)
        assert fa == fb and fa["n"] == 1000
        assert a.call("disarm")["state"] == "DISARMED"
        assert a.call("mark", {"text": "bookmark one"})["ok"]
        time.sleep(0.3)
        events = []
        with contextlib.suppress(Exception):
            while True:
                events.append(a.next_json(ls.EVENTS_TOPIC, 0.5))
        texts = [e["message"] for e in events]
        assert any("set output_scale = 0.25 (applied)" in t for t in texts), texts
        assert any("mark: bookmark one" in t for t in texts)
        a.close()
        b.close()
    s = run["summary"]
    assert s["ticks_dropped"] == 0 and s["tick_gaps"] == 0
    data = read_log(run["out"])
    ticks = data.ticks
    # the frame is the same ticks as the file, field by field
    first = fa["first_tick"]
    k = int(np.flatnonzero(ticks["tick"] == first)[0])
    seg = ticks[k : k + fa["n"]]
    np.testing.assert_array_equal(seg["tick"], fa["data"]["tick"])
    np.testing.assert_array_equal(seg["t_ns"], fa["data"]["t_ns"])
    for i in range(6):
        np.testing.assert_array_equal(seg["current_cmd_a"][:, i], fa["data"]["current_cmd_a"][i])
        np.testing.assert_array_equal(seg["leg_accel_mps2"][:, i], fa["data"]["leg_accel_mps2"][i])
    # the loop applied the ramped scale: after the set the ticks' mode went to 1 and back to 0
    modes = ticks["mode"]
    assert modes.max() == 1 and modes[-1] == 0
    # applied commands are events in the MCAP log (pushed by the loop: EV_INFO; iarg 100 is
    # target 0, output_scale; farg the value the loop applied)
    evs = [json.loads(m.data) for m in data.messages if m.topic == ls.EVENTS_TOPIC]
    infos = [(e["iarg"], e["farg"]) for e in evs if e.get("code") == ls.EV_INFO]
    assert (100, 0.25) in infos, infos


def _collect_refusals(c):
    cases = [
        ("set", {"name": "nope", "value": 1}, "unknown parameter"),
        ("set", {"name": "state", "value": "active"}, "read-only"),
        ("set", {"name": "output_scale", "value": "half"}, "finite number"),
        ("set", {"name": "output_scale", "value": True}, "finite number"),
        ("set", {"name": "output_scale", "value": -0.5}, "below the minimum"),
        ("set", {"name": "output_scale", "value": 1.5}, "above the maximum"),
        ("set", {"name": "excitation.amplitude_mps2", "value": 1.5}, "would exceed"),
        ("set", {"name": "excitation.kind", "value": "square"}, "one of"),
        ("set", {"name": "excitation.on", "value": 1}, "true or false"),
        ("set", {"name": "live.rate_hz", "value": 2000}, "above the maximum"),
        ("set", {"name": "live.rate_hz", "value": 99.5}, "integer"),
        ("set", {"name": "scope.field", "value": "current_cmd_a[9]"}, "elements"),
        ("set", {"name": "scope.pre_fraction", "value": 1.2}, "above the maximum"),
        ("set", {"value": 1}, "needs"),
        ("capture", {"length_s": 60.0}, "outside"),
        ("capture", {"edge": "up"}, "one of"),
        ("capture", {"force": "yes"}, "true or false"),
        ("capture", {"bogus": 1}, "unknown field"),
        ("mark", {"text": ""}, "non-empty"),
        ("mark", {"text": 5}, "non-empty"),
        ("reload_controller", {}, "path"),
        ("reload_controller", {"path": "/nonexistent.yaml"}, "no controller file"),
        ("arm", [1, 2], "JSON object"),
        ("arm", b"{not json", "not JSON"),
    ]
    out = []
    for service, req, why in cases:
        with pytest.raises(CallFailedError) as exc:
            c.call(service, req)
        out.append((service, req, why, str(exc.value)))
    return out


def test_invalid_sets_and_calls_are_refused_with_a_reason_and_change_nothing(tmp_path):
    with producer(tmp_path) as run:
        c = LiveClient(f"ws://127.0.0.1:{run['port']}")
        c.subscribe(TICK)
        c.next_json(TICK, 10)  # the loop is running (its state is known)
        names = [
            "output_scale",
            "excitation.amplitude_mps2",
            "excitation.kind",
            "excitation.on",
            "live.rate_hz",
            "scope.field",
            "scope.pre_fraction",
            "scope.length_s",
            "scope.edge",
            "state",
        ]
        before = c.get_parameters(names)
        for _ in range(600):  # the state arrives on its own ring, after the first ticks
            if before["state"] != "unknown":
                break
            c.next_json(TICK, 10)
            before = c.get_parameters(names)
        assert before["state"] != "unknown", "the live server never heard the loop's state"
        refusals = _collect_refusals(c)
        assert len(refusals) >= 15
        for service, req, why, reason in refusals:
            assert why in reason, (service, req, reason)
        # too fast: two sets of one parameter closer than its min interval (sent at once:
        # whichever the server takes second comes right after the first one's ack)
        outcome = {}

        def set_(v):
            try:
                outcome[v] = c.set("output_scale", v)
            except CallFailedError as exc:
                outcome[v] = exc

        other = threading.Thread(target=set_, args=(0.9,))
        other.start()
        set_(0.8)
        other.join(10)
        refused = [v for v, r in outcome.items() if isinstance(r, CallFailedError)]
        assert len(refused) == 1 and "too fast" in str(outcome[refused[0]]), outcome
        applied = ({0.9, 0.8} - set(refused)).pop()
        assert outcome[applied] == applied
        before["output_scale"] = applied
        assert c.get_parameters(names) == before
        # the Parameters panel's path (setParameters): refused values are not applied
        time.sleep(0.1)
        back = c.set_parameters({"output_scale": 7.0, "live.rate_hz": "fast"})
        assert back == {"output_scale": applied, "live.rate_hz": before["live.rate_hz"]}
        assert any("refused" in s["message"] for s in c.statuses)
        c.close()
    assert run["summary"]["ticks_dropped"] == 0


def test_stalled_client_costs_the_log_nothing(tmp_path):
    with producer(tmp_path, seconds=40.0, rate_hz=1000) as run:
        url = f"ws://127.0.0.1:{run['port']}"
        slow, ok = LiveClient(url), LiveClient(url)
        for c in (slow, ok):
            c.subscribe(TICK)
        addr = {"slow": slow.address, "ok": ok.address}
        slow.next_json(TICK, 10)
        slow.paused.set()  # stops reading its socket
        time.sleep(10.0)
        r = _rate(ok, TICK, 2.0)
        slow.paused.clear()
        time.sleep(1.0)
        seqs = []
        with contextlib.suppress(Exception):
            while True:
                seqs.append(slow.next_json(TICK, 0.3)["seq"])
        ok.close()
        slow.close()
    s = run["summary"]
    assert abs(r - 1000) <= 50, r  # the other client was served at full rate meanwhile
    assert s["ticks_dropped"] == 0 and s["tick_gaps"] == 0
    assert s["ticks_written"] == s["pushed"]
    assert len(read_log(run["out"]).ticks) == s["pushed"]
    # the slow client lost messages (gaps in seq, counted by the client), the other none;
    # the server counts what it dropped from each client's full queue, per address
    assert np.any(np.diff(seqs) > 1)
    assert slow.lost[TICK] >= np.sum(np.diff(seqs)[np.diff(seqs) > 1] - 1) > 0
    assert slow.lost[TICK] > ok.lost.get(TICK, 0) and ok.received[TICK] > 0
    dropped = {c["address"]: c["messages_dropped"] for c in s["live"]["clients"]}
    assert dropped[addr["slow"]] >= slow.lost[TICK] > 0, (dropped, addr)
    assert dropped[addr["ok"]] <= ok.lost.get(TICK, 0), (dropped, addr)
    assert s["live"]["messages_dropped"] == sum(dropped.values())


NODE_SCRIPT = r"""
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");
const url = process.argv[2];
const proto = process.argv[3];
const ws = new WebSocket(url, [proto]);
const client = new FoxgloveClient({ ws });
let n = 0, t0 = 0, services = {}, result = { proto };
const done = () => { console.log(JSON.stringify(result)); process.exit(0); };
client.on("error", (e) => { result.error = String(e.message || e); done(); });
client.on("close", () => { result.closed = true; done(); });
client.on("advertiseServices", (s) => { for (const x of s) services[x.name] = x; });
client.on("advertise", (chs) => {
  for (const ch of chs) if (ch.topic === "/hilrt/live/tick") client.subscribe(ch.id);
});
let tick0 = 0, tick = 0;
client.on("message", ({ data }) => {
  n += 1;
  const m = JSON.parse(new TextDecoder().decode(data));
  tick = m.tick;
  if (n === 1) {
    t0 = Date.now();
    tick0 = tick;
    setTimeout(() => {
      result.rate = (n - 1) / ((Date.now() - t0) / 1000);
      result.n = n - 1;
      result.ticks = tick - tick0;
      result.wall_s = (Date.now() - t0) / 1000;
      const payload = new TextEncoder().encode("{}");
      client.sendServiceCallRequest({ serviceId: services["arm"].id, callId: 1,
        encoding: "json", data: new DataView(payload.buffer) });
    }, 2000);
  }
});
client.on("serviceCallResponse", (r) => {
  result.arm = JSON.parse(new TextDecoder().decode(r.data));
  done();
});
setTimeout(() => { result.timeout = true; done(); }, 15000);
"""


NODE_DIR = Path(__file__).with_name("node")
"""package.json + package-lock.json: the npm client, pinned by the project's own files."""


@pytest.fixture(scope="module")
def node_client(tmp_path_factory):
    if not shutil.which("node") or not shutil.which("npm"):
        pytest.skip("node/npm not installed")
    d = tmp_path_factory.mktemp("node")
    for name in ("package.json", "package-lock.json"):
        shutil.copy(NODE_DIR / name, d / name)
    try:
        subprocess.run(
            ["npm", "ci", "--no-audit", "--no-fund", "--silent"],
            cwd=d,
            check=True,
            timeout=300,
            capture_output=True,
        )
    except (subprocess.SubprocessError, OSError) as exc:
        pytest.skip(f"npm ci could not install tests/node (@foxglove/ws-protocol): {exc}")
    script = d / "client.js"
    script.write_text(NODE_SCRIPT)
    return script


def test_node_ws_protocol_client(tmp_path, node_client):
    with producer(tmp_path) as run:
        url = f"ws://127.0.0.1:{run['port']}"

        def node(proto):
            out = subprocess.run(
                ["node", str(node_client), url, proto],
                capture_output=True,
                text=True,
                timeout=60,
                cwd=node_client.parent,
            )
            return json.loads(out.stdout.strip().splitlines()[-1])

        old = node("foxglove.websocket.v1")  # the package's default name: accepted too
        assert "error" not in old and old["n"] > 0, old
        r = node("foxglove.sdk.v1")
        # in loop time the rate is exact (+-5 %: the window's ends); in wall time it keeps
        # pace with the loop's progress (the producer and the live process share a loaded
        # machine: fewer ticks a second, never fewer messages per tick)
        loop_rate = r["n"] / (r["ticks"] * PERIOD_NS * 1e-9)
        assert abs(loop_rate - 500) <= 25, r
        progress = r["ticks"] * PERIOD_NS * 1e-9 / r["wall_s"]
        assert progress > 0.5 and abs(r["rate"] - 500 * progress) <= 25 * progress, r
        assert old["arm"]["state"] == sv.STATE_NAMES[1]  # the stand-in acks mode 1
        assert r["arm"]["ok"] and "error" not in r  # armed already by the first client
