"""A web page cannot command the rig: headless Chromium (Debian's ``chromium``) loads a page
from another origin (``http://evil.example:PORT``, the name mapped to 127.0.0.1 with
--host-resolver-rules, served by this test) whose script opens a WebSocket to a real
``hilrt run``'s live port and, were it let in, would subscribe and arm. The handshake is
refused (the run's event names the page's origin; the browser sees the connection fail)
and the log shows nothing commanded. Skipped when chromium is not installed."""

from __future__ import annotations

import http.server
import json
import queue
import shutil
import subprocess
import threading

import numpy as np
import pytest
from test_live_runs import _start, _stop

from hilrt.rt.core import supervisor as sv
from hilrt.rt.formats.logread import read_log

pytestmark = pytest.mark.realtime

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
PAGE = """<!doctype html><title>not the rig's</title><script>
const report = (o) => fetch("/result", {method: "POST", body: JSON.stringify(o)});
let opened = false;
const ws = new WebSocket("ws://127.0.0.1:LIVE_PORT/", ["foxglove.sdk.v1"]);
ws.binaryType = "arraybuffer";
ws.onopen = () => { opened = true; report({event: "open"}); };
ws.onmessage = (m) => {
  if (typeof m.data !== "string") return;
  const msg = JSON.parse(m.data);
  if (msg.op === "advertise")
    ws.send(JSON.stringify({op: "subscribe",
      subscriptions: msg.channels.map((c, i) => ({id: i + 1, channelId: c.id}))}));
  if (msg.op === "advertiseServices") {
    const arm = msg.services.find((s) => s.name === "arm");
    const enc = new TextEncoder().encode("json"), body = new TextEncoder().encode("{}");
    const b = new DataView(new ArrayBuffer(13 + enc.length + body.length));
    b.setUint8(0, 2); b.setUint32(1, arm.id, true); b.setUint32(5, 1, true);
    b.setUint32(9, enc.length, true);
    new Uint8Array(b.buffer).set(enc, 13); new Uint8Array(b.buffer).set(body, 13 + enc.length);
    ws.send(b.buffer);
    report({event: "arm sent"});
  }
};
ws.onclose = (e) => report({event: "close", code: e.code, opened: opened});
</script>"""


def _page_server(live_port: int):
    """An HTTP server on loopback serving PAGE at / and collecting POST /result reports."""
    reports: queue.Queue = queue.Queue()
    page = PAGE.replace("LIVE_PORT", str(live_port)).encode()

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.send_header("Content-Length", str(len(page)))
            self.end_headers()
            self.wfile.write(page)

        def do_POST(self):
            n = int(self.headers.get("Content-Length", "0"))
            reports.put(json.loads(self.rfile.read(n)))
            self.send_response(204)
            self.end_headers()

        def log_message(self, *args):
            pass

    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    return srv, reports


@pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed (apt-get install chromium)")
def test_a_page_from_another_origin_is_refused_and_commands_nothing(tmp_path):
    xdg = tmp_path / "xdg"
    xdg.mkdir(mode=0o700)
    run, log, port = _start(tmp_path / "run", xdg, "auto")
    srv, reports = _page_server(port)
    origin = f"http://evil.example:{srv.server_address[1]}"
    profile = tmp_path / "profile"
    browser = subprocess.Popen(
        [
            CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync",
            f"--user-data-dir={profile}", "--host-resolver-rules=MAP evil.example 127.0.0.1",
            f"{origin}/",
        ],
        stdout=subprocess.DEVNULL,
        stderr=open(tmp_path / "chromium.txt", "w"),  # noqa: SIM115 - closed with the process
    )  # fmt: skip
    try:
        got = reports.get(timeout=90)  # the page's first report: its connection's fate
    except queue.Empty:
        got = None
    finally:
        browser.kill()
        browser.wait(timeout=30)
        srv.shutdown()
        rc = _stop(run)
    assert got == {"event": "close", "code": 1006, "opened": False}, (
        got,
        (tmp_path / "chromium.txt").read_text()[-2000:],
    )
    assert rc == 0
    data = read_log(log)
    texts = [e["message"] for e in data.events if e.get("name") == "hilrt.live"]
    refused = [t for t in texts if "refused: origin not allowed" in t]
    assert len(refused) >= 1 and all(t.endswith(f"origin {origin}") for t in refused), texts
    assert not any(t.endswith(": connected") for t in texts), texts  # no client ever got in
    (summary,) = (t for t in texts if t.startswith("live view summary: "))
    assert json.loads(summary.removeprefix("live view summary: "))["clients"] == []
    # no command reached the loop: no client's event, the supervisor never left DISARMED
    assert not any(e.get("name", "").startswith("client ") for e in data.events)
    assert np.all(data.ticks["supervisor_state"] == sv.DISARMED)
