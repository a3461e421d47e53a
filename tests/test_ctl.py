"""``hilrt ctl`` as a shell user runs it, against a live server fed by a loop stand-in."""

from __future__ import annotations

import json
import subprocess
import sys

from test_live_server import producer


def _ctl(url, *args):
    p = subprocess.run(
        [sys.executable, "-m", "hilrt.tools.cli.main", "ctl", "--url", url, *args],
        capture_output=True,
        text=True,
        timeout=60,
    )
    return p.returncode, p.stdout, p.stderr


def test_default_url_is_the_servers_default_bind():
    from hilrt.rt.live.config import DEFAULT_HOST, DEFAULT_PORT
    from hilrt.tools.ops.ctl import DEFAULT_URL

    assert f"ws://{DEFAULT_HOST}:{DEFAULT_PORT}" == DEFAULT_URL


def test_ctl_commands(tmp_path):
    with producer(tmp_path) as run:
        url = f"ws://127.0.0.1:{run['port']}"
        assert _ctl(url, "arm")[0] == 0
        rc, out, _ = _ctl(url, "set", "output_scale", "0.4")
        assert (rc, out.strip()) == (0, "output_scale = 0.4")
        rc, out, _ = _ctl(url, "get", "output_scale", "state")
        assert rc == 0 and out.splitlines() == ["output_scale = 0.4", 'state = "ACTIVE"']
        rc, _, err = _ctl(url, "set", "output_scale", "3")
        assert rc == 1 and "above the maximum" in err
        rc, _, err = _ctl(url, "set", "excitation.kind", "square")
        assert rc == 1 and "one of" in err
        frame = tmp_path / "frame.json"
        rc, out, _ = _ctl(url, "capture", "--now", "--length", "0.05", "--out", str(frame))
        assert rc == 0 and "frame: 250 ticks" in out
        f = json.loads(frame.read_text())
        assert f["n"] == 250 and f["data"]["tick"] == list(
            range(f["first_tick"], f["first_tick"] + 250)
        )
        rc, out, _ = _ctl(url, "watch", "current_cmd_a[2]", "--count", "3")
        lines = out.splitlines()
        assert rc == 0 and len(lines) == 3
        for line in lines:
            parts = line.split()
            last, lo, hi = float(parts[1]), float(parts[3]), float(parts[5])
            assert lo <= last <= hi
        assert _ctl(url, "mark", "from the shell")[0] == 0
        assert _ctl(url, "disarm")[0] == 0
        rc, out, _ = _ctl(url, "status")
        assert rc == 0 and out.splitlines()[0].split() == ["state", "DISARMED"]
    assert _ctl("ws://127.0.0.1:1", "status")[0] == 4
