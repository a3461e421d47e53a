"""The shipped Foxglove layouts (live view, MCAP log): Foxglove's own keys, and every
message path resolves in the schema of the topic it names: the live server's channel
schemas, the log's ros2msg tick record, scope frame, stats and events."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from hilrt.rt.formats import logschema as ls
from hilrt.rt.live import server

LAYOUTS = Path(__file__).resolve().parents[1] / "config/foxglove"
LIVE = LAYOUTS / "hilrt-layout.json"
LOG = LAYOUTS / "hilrt-log-layout.json"
STEP = re.compile(r"\.(\w+)|\[(\d+)\]|\[(:)\]")
NUMERIC = {"number", "integer"}


def _leaves(node):
    if isinstance(node, str):
        yield node
    elif isinstance(node, dict):
        for k in ("first", "second"):
            if k in node:
                yield from _leaves(node[k])


def _types(schema: dict) -> set[str]:
    t = schema.get("type", ())
    return {t} if isinstance(t, str) else set(t)


def _resolve_json(schema: dict, steps: str) -> dict:
    """The schema of what ``steps`` (``.a.b[0][:]``) selects; AssertionError where a step
    names nothing the schema declares."""
    pos = 0
    while pos < len(steps):
        m = STEP.match(steps, pos)
        assert m, f"bad path syntax at {steps[pos:]!r}"
        name, index, _slice = m.groups()
        if name is not None:
            assert "object" in _types(schema), (steps, schema)
            assert name in schema.get("properties", {}), f"{name} not declared in {steps}"
            schema = schema["properties"][name]
        else:
            assert "array" in _types(schema) and "items" in schema, (steps, schema)
            if index is not None and "maxItems" in schema:
                assert int(index) < schema["maxItems"], steps
            schema = schema["items"] if index is not None else {"type": "array", **schema}
            if _slice:  # a slice plots the items: what they are
                schema = schema["items"]
        pos = m.end()
    return schema


def _resolve_tick(steps: str) -> dict:
    """``.field`` or ``.field[i]`` of the log's tick record (ros2msg hilrt_msgs/msg/Tick)."""
    m = re.fullmatch(r"\.(\w+)(?:\[(\d+)\])?", steps)
    assert m, steps
    fields = {f.name: f for f in ls.TICK_FIELDS}
    assert m.group(1) in fields, steps
    f = fields[m.group(1)]
    if f.count > 1:
        assert m.group(2) is not None and int(m.group(2)) < f.count, steps
    else:
        assert m.group(2) is None, steps
    return ls.json_value_schema(f)


LIVE_TOPICS = {t: schema for t, (_name, schema) in server.SCHEMAS.items()}
LOG_TOPICS = {
    ls.SCOPE_TOPIC: ls.SCOPE_SCHEMA,
    ls.STATS_TOPIC: ls.stats_schema(()),
    ls.TICK_TOPIC: None,  # ros2msg: resolved against TICK_FIELDS
}


def _paths(lay: dict):
    for key, cfg in lay["configById"].items():
        for p in cfg.get("paths", []):
            yield key, p["value"]


@pytest.mark.parametrize(("layout", "topics"), [(LIVE, LIVE_TOPICS), (LOG, LOG_TOPICS)])
def test_every_path_resolves_in_its_topics_schema(layout, topics):
    lay = json.loads(layout.read_text())
    assert set(_leaves(lay["layout"])) == set(lay["configById"])
    assert lay["globalVariables"] == {} and lay["userNodes"] == {}
    checked = 0
    for key, value in _paths(lay):
        topic = next((t for t in sorted(topics, key=len, reverse=True) if value.startswith(t)), "")
        assert topic, f"{key}: {value} names no topic of this layout"
        steps = value[len(topic) :]
        leaf = (
            _resolve_tick(steps) if topics[topic] is None else _resolve_json(topics[topic], steps)
        )
        if key.startswith("Plot!"):
            assert _types(leaf) & NUMERIC, (key, value, leaf)
        checked += 1
    assert checked >= 15
    for key, cfg in lay["configById"].items():
        assert "title" not in cfg, key  # Foxglove's key is foxglovePanelTitle
        if key.startswith("RosOut!"):
            assert cfg["topicToRender"] == ls.EVENTS_TOPIC
        if "serviceName" in cfg:
            assert cfg["serviceName"] in server.SERVICES
    lines = [r["value"] for c in lay["configById"].values() for r in c.get("referenceLines", [])]
    assert sorted(lines) == [-0.42, 0.42]


def test_the_log_layout_plots_the_live_layouts_signals():
    """Each signal the live layout plots (envelopes, scope) is plotted from the log too."""

    def signals(layout, prefix):
        out = set()
        for key, value in _paths(json.loads(layout.read_text())):
            if key.startswith("Plot!") and value.startswith(prefix):
                out.add(re.sub(r"^\.(min|max|last)\.", ".", value[len(prefix) :]))
        return {s.replace("wake_latency_ns[0]", "wake_latency_ns") for s in out}

    assert signals(LIVE, server.TICK_TOPIC) == signals(LOG, ls.TICK_TOPIC)
    assert signals(LIVE, ls.SCOPE_TOPIC) == signals(LOG, ls.SCOPE_TOPIC)


def test_a_path_the_schema_does_not_declare_is_caught():
    tick = LIVE_TOPICS[server.TICK_TOPIC]
    assert _types(_resolve_json(tick, ".max.current_cmd_a[5]")) & NUMERIC
    for bad in (".max.current_cmd_a[6]", ".max.no_such_field[0]", ".maximum.current_cmd_a[0]"):
        with pytest.raises(AssertionError):
            _resolve_json(tick, bad)
    scope = ls.SCOPE_SCHEMA
    assert _types(_resolve_json(scope, ".data.current_cmd_a[0][:]")) & NUMERIC
    with pytest.raises(AssertionError):
        _resolve_json(scope, ".data.current_cmd_a[6][:]")
    with pytest.raises(AssertionError):
        _resolve_tick(".current_cmd_a")  # a vector needs its element
