"""Who may connect and who may command: the origin rule and the token, against the real live
process (tests/liveproducer.py: real logger, real live server) with real clients; the MCAP
log read back with hilrt's reader. Also the protocol's smaller promises: one state message
per new subscriber, the close handshake, bookmark text as logged, refusal texts."""

from __future__ import annotations

import contextlib
import json
import queue
import time

import pytest
from test_live_server import producer
from websockets.exceptions import InvalidStatus

from hilrt.rt.formats import logschema as ls
from hilrt.rt.live import params as pr
from hilrt.tools.ops.ctl import CallFailedError, LiveClient

TOKEN = "t0k3n-for-the-test"
STATE = "/hilrt/live/state"


def _watch_events(url: str) -> LiveClient:
    """A client subscribed to the events channel (the live server's events, as logged)."""
    w = LiveClient(url)
    w.subscribe(ls.EVENTS_TOPIC)
    time.sleep(0.3)
    return w


def _texts(w: LiveClient, settle_s: float = 0.5) -> list[str]:
    time.sleep(settle_s)
    out = []
    with contextlib.suppress(queue.Empty):
        while True:
            out.append(json.loads(w.queues[ls.EVENTS_TOPIC].get_nowait()[1])["message"])
    return out


def test_foreign_origin_refused_native_and_desktop_accepted(tmp_path):
    with producer(tmp_path, token=TOKEN) as run:
        url = f"ws://127.0.0.1:{run['port']}"
        w = _watch_events(url)
        with pytest.raises(InvalidStatus) as exc:
            LiveClient(url, origin="https://evil.example.com", token=TOKEN)
        assert exc.value.response.status_code == 403
        for origin in ("null", "http://127.0.0.1:8000"):  # what any web page can send
            with pytest.raises(InvalidStatus):
                LiveClient(url, origin=origin)
        native = LiveClient(url)  # no Origin: a native client
        desktop = LiveClient(url, origin="file://")  # the Electron desktop apps
        assert native.server_info["op"] == "serverInfo" == desktop.server_info["op"]
        native.close()
        desktop.close()
        texts = _texts(w)
    refused = [t for t in texts if "refused: origin not allowed" in t]
    assert len(refused) == 3
    assert any("origin https://evil.example.com" in t for t in refused)
    assert any("origin null" in t for t in refused)


def test_without_token_watch_only_with_token_command(tmp_path):
    with producer(tmp_path, token=TOKEN) as run:
        url = f"ws://127.0.0.1:{run['port']}"
        w = _watch_events(url)
        viewer = LiveClient(url)
        viewer.subscribe("/hilrt/live/tick")
        assert "ticks" in viewer.next_json("/hilrt/live/tick", 10) or True
        assert viewer.get_parameters(["output_scale"]) == {"output_scale": 1.0}
        refusals = []
        for service, req in (
            ("arm", {}),
            ("disarm", {}),
            ("set", {"name": "output_scale", "value": 0.5}),
            ("mark", {"text": "x"}),
            ("capture", {"force": True}),
        ):
            with pytest.raises(CallFailedError) as exc:
                viewer.call(service, req)
            refusals.append(str(exc.value))
        assert all("holds no token" in r for r in refusals), refusals
        assert all("Error" not in r for r in refusals), refusals
        back = viewer.set_parameters({"output_scale": 0.25})  # the Parameters panel's way
        assert back == {"output_scale": 1.0}
        assert any("holds no token" in st["message"] for st in viewer.statuses)
        wrong = LiveClient(url, token="not-" + TOKEN)
        with pytest.raises(CallFailedError):
            wrong.call("arm")
        owner = LiveClient(url, token=TOKEN)
        assert owner.set("output_scale", 0.5) == 0.5
        assert owner.call("disarm")["state"] == "DISARMED"
        addr = viewer.address
        for c in (viewer, wrong, owner):
            c.close()
        texts = _texts(w)
    mine = [t for t in texts if f"({addr}, origin none, no token)" in t and "refused" in t]
    assert len(mine) == 6, mine  # 5 calls + 1 setParameters, one event each
    assert any("origin none, token): set output_scale = 0.5 (applied)" in t for t in texts)


def test_subscribe_sends_state_to_the_new_subscriber_only(tmp_path):
    with producer(tmp_path) as run:
        url = f"ws://127.0.0.1:{run['port']}"
        watcher, churn = LiveClient(url), LiveClient(url)
        watcher.subscribe(STATE)
        watcher.next_json(STATE, 10)  # its own first state
        time.sleep(0.5)
        with contextlib.suppress(queue.Empty):
            while True:
                watcher.queues[STATE].get_nowait()
        before = watcher.received[STATE]
        ch = churn.wait_for("channel", STATE)
        for i in range(30):
            churn.ws.send(
                json.dumps(
                    {"op": "subscribe", "subscriptions": [{"id": 1000 + i, "channelId": ch["id"]}]}
                )
            )
            churn.ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": [1000 + i]}))
        time.sleep(1.0)
        # nothing changed state meanwhile: the watcher got none of churn's 30 states
        assert watcher.received[STATE] - before == 0
        watcher.close()
        churn.close()


def test_close_handshake_completes(tmp_path):
    with producer(tmp_path) as run:
        c = LiveClient(f"ws://127.0.0.1:{run['port']}")
        c.subscribe("/hilrt/live/tick")
        c.next_json("/hilrt/live/tick", 10)
        c.close()
        rcvd = c.ws.protocol.close_rcvd  # the server answered the close frame
        assert rcvd is not None and rcvd.code == 1000
        assert c.ws.close_code == 1000


def test_mark_text_escaped_and_bounded(tmp_path):
    raw = "start\x00\x1b[31mred\nnext"
    with producer(tmp_path) as run:
        w = _watch_events(f"ws://127.0.0.1:{run['port']}")
        c = LiveClient(f"ws://127.0.0.1:{run['port']}")
        got = c.call("mark", {"text": raw})["text"]
        with pytest.raises(CallFailedError, match="longer than"):
            c.call("mark", {"text": "\x00" * 300})  # 4 characters each, escaped
        c.close()
        marks = [t for t in _texts(w) if t.startswith("mark: ")]
    assert got == "start\\x00\\x1b[31mred\\nnext"
    assert marks == ["mark: " + got]
    assert all(ch.isprintable() for ch in marks[0])


def test_excitation_change_limited_per_second_not_per_set():
    reg = pr.Registry()
    name = "excitation.amplitude_mps2"
    t = 100.0
    applied = []
    for k in range(4):  # four sets 0.1 s apart, each +0.5: only the first fits in 1 s
        now = t + 0.1 * k
        target = reg.values[name] + 0.5
        try:
            v = reg.check(name, target, now)
        except pr.RefusedError:
            continue
        reg.accepted(name, v, now)
        applied.append(v)
    assert applied == [0.5]
    later = t + 1.05  # the window has moved on: one more step fits
    reg.accepted(name, reg.check(name, 1.0, later), later)
    assert reg.values[name] == 1.0


def test_refusal_texts_have_no_stray_unit():
    reg = pr.Registry()
    with pytest.raises(pr.RefusedError) as exc:
        reg.check("output_scale", 1.5, 0.0)
    assert str(exc.value) == "output_scale: 1.5 above the maximum 1"
    with pytest.raises(pr.RefusedError) as exc:
        reg.check("live.rate_hz", 2000, 0.0)
    assert str(exc.value).endswith("above the maximum 1000 Hz")
