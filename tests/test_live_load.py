"""The viewer never costs the log a record: a real 5 kHz ``hilrt run`` of 60 s of loop time
with 8 clients subscribed to every channel, one stalled client (small receive buffer, not
reading) and one flooding subscribe/unsubscribe, beside a CPU-bound process. The log holds
every tick; what the clients lost, the live server's own counters (its per-client drop
counts in the log, its ring tap's count) account for. Counts only, never timings."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import threading

import numpy as np
import pytest
from test_live_runs import _start

from hilrt.rt.formats import logschema as ls
from hilrt.rt.formats.logread import read_log
from hilrt.tools.ops.ctl import LiveClient

pytestmark = [pytest.mark.realtime, pytest.mark.slow]

TICK = "/hilrt/live/tick"
RATE_HZ = 5000
DURATION_S = 60.0
WATCHERS = 8
DISCONNECTED = re.compile(
    r"\((?P<addr>[\d.:]+), .*\): disconnected \((?P<o>\d+) messages offered, (?P<d>\d+) dropped"
)
FLOOD_ROUNDS = 200_000
"""The flooding client's subscribe/unsubscribe pairs at most (it stops with the run)."""


def _subscribe_all(c: LiveClient) -> None:
    for topic in (TICK, ls.EVENTS_TOPIC, ls.SCOPE_TOPIC, ls.STATS_TOPIC):
        c.wait_for("channel", topic)
    for topic in list(c.channels):
        c.subscribe(topic)


def _flood(c: LiveClient, stop: threading.Event, done: list) -> None:
    """Subscribe to every channel and unsubscribe again, as fast as the socket takes it."""
    ids = [ch["id"] for ch in c.channels.values()]
    try:
        for i in range(FLOOD_ROUNDS):
            if stop.is_set():
                break
            subs = [{"id": 10_000 + i * len(ids) + k, "channelId": ch} for k, ch in enumerate(ids)]
            c.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            c.ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": [s["id"] for s in subs]}))
            done[0] = i + 1
    except Exception:  # the run ended under it
        pass


def test_busy_clients_cost_the_log_no_tick(tmp_path):
    xdg = tmp_path / "xdg"
    xdg.mkdir(mode=0o700)
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    stop = threading.Event()
    flooded = [0]
    clients: dict[str, LiveClient] = {}
    addr: dict[str, str] = {}  # as the server names them (read while connected)
    try:
        run, log, port = _start(tmp_path / "run", xdg, "auto", {"loop": {"duration_s": DURATION_S}})
        url = f"ws://127.0.0.1:{port}"
        for k in range(WATCHERS):
            clients[f"w{k}"] = c = LiveClient(url, keep=False, timeout_s=30)
            _subscribe_all(c)
        clients["stalled"] = c = LiveClient(url, recv_buffer_bytes=16 * 1024, timeout_s=30)
        _subscribe_all(c)
        c.paused.set()
        clients["flood"] = c = LiveClient(url, keep=False, timeout_s=30)
        _subscribe_all(c)
        addr.update((k, c.address) for k, c in clients.items())
        flood = threading.Thread(target=_flood, args=(c, stop, flooded), daemon=True)
        flood.start()
        rc = run.wait(timeout=DURATION_S * 10 + 120)
    finally:
        stop.set()
        hog.kill()
        hog.wait(timeout=30)
        for c in clients.values():
            c.closed = True  # the run is over: their sockets close under them
    assert rc == 0, (tmp_path / "run" / "stderr.txt").read_text()
    data = read_log(log)

    # every tick in the log: none dropped by the logger, whatever the viewers did
    n = round(DURATION_S * RATE_HZ) + 1
    np.testing.assert_array_equal(data.ticks["tick"], np.arange(n))
    assert data.stats[-1]["drops_total"] == 0
    assert flooded[0] > 100  # the flood ran

    # the live server's own account, logged at its end
    texts = [e["message"] for e in data.events if e.get("name") == "hilrt.live"]
    (summary,) = (t for t in texts if t.startswith("live view summary: "))
    report = json.loads(summary.removeprefix("live view summary: "))
    assert len(report["clients"]) == WATCHERS + 2
    # per client: its final counts from the event of its disconnect (nothing is offered
    # after it); for one still connected when the server stopped, the summary's counts,
    # taken before the server's last events (the summary too) were offered to it
    late = len(texts) - texts.index(summary)
    rows = {r["address"]: {**r, "late": late} for r in report["clients"]}
    for t in texts:
        m = DISCONNECTED.search(t)
        if m:
            rows[m["addr"]].update(messages_offered=int(m["o"]), messages_dropped=int(m["d"]))
            rows[m["addr"]]["late"] = 0
    assert sorted(rows) == sorted(addr.values())
    for name, c in clients.items():
        row = rows[addr[name]]
        got = sum(c.received.values())
        # offered = received + dropped + what was still on its way when the run ended; the
        # ticks it found missing (seq gaps) are among those the server dropped
        assert got + row["messages_dropped"] <= row["messages_offered"] + row["late"], (name, row)
        assert c.lost.get(TICK, 0) <= row["messages_dropped"], (name, row, c.lost)
    stalled = rows[addr["stalled"]]
    assert stalled["messages_dropped"] > stalled["messages_offered"] // 2, stalled
    # the ticks the live view itself missed while short of CPU are counted, not hidden:
    # every tick of the run was either seen by it or counted as lost
    assert report["ticks_seen"] + report["tap_lost"] >= n - RATE_HZ, report
    print(
        "live load:",
        json.dumps(
            {
                "ticks_logged": len(data.ticks),
                "tap_lost": report["tap_lost"],
                "flood_rounds": flooded[0],
                "dropped": {k: rows[a]["messages_dropped"] for k, a in addr.items()},
                "offered": {k: rows[a]["messages_offered"] for k, a in addr.items()},
                "lost_ticks": {k: c.lost.get(TICK, 0) for k, c in clients.items()},
            }
        ),
    )
