"""The shipped Foxglove layout names only topics and fields the live server publishes."""

from __future__ import annotations

import json
import re
from pathlib import Path

from hilrt.rt.formats import logschema as ls
from hilrt.rt.live import decimate, server

LAYOUT = Path(__file__).resolve().parents[1] / "config/foxglove/hilrt-layout.json"


def _leaves(node):
    if isinstance(node, str):
        yield node
    elif isinstance(node, dict):
        for k in ("first", "second"):
            if k in node:
                yield from _leaves(node[k])


def test_layout_panels_and_paths_exist():
    lay = json.loads(LAYOUT.read_text())
    panels = set(_leaves(lay["layout"]))
    assert panels == set(lay["configById"])
    topics = {*server.SCHEMAS, ls.EVENTS_TOPIC}
    for cfg in lay["configById"].values():
        for p in cfg.get("paths", []):
            topic, _, path = p["value"].partition(".")
            assert topic in topics, p
            if topic == server.TICK_TOPIC:
                m = re.match(r"(min|max|last)\.(\w+)\[(\d+)\]$", path)
                if m:
                    assert m.group(2) in decimate.DEFAULT_SIGNALS, path
        if "serviceName" in cfg:
            assert cfg["serviceName"] in server.SERVICES
    lines = [r["value"] for c in lay["configById"].values() for r in c.get("referenceLines", [])]
    assert sorted(lines) == [-0.42, 0.42]
