"""The tick record carries the commanded excitation, and events and stats are stamped on
the ticks' time base: a 3 s sim run, read back."""

from __future__ import annotations

import json
import math

import numpy as np
from loop_support import run_hilrt, write_config

from hilrt.rt.formats import logschema as ls
from hilrt.rt.formats.logread import read_log
from hilrt.rt.signals.excitation import DEFAULT_RAMP_S

SWEEP = {
    "type": "sweep",
    "f0_hz": 5.0,
    "f1_hz": 100.0,
    "law": "log",
    "duration_s": 60.0,
    "amplitude_mps2": 0.5,
    "axis": "z",
}


def _sweep_closed_form(t: np.ndarray) -> np.ndarray:
    """0.5 sin(2 pi f0 (exp(k t) - 1) / k), k = ln(f1/f0)/T, times the cosine start ramp."""
    k = math.log(SWEEP["f1_hz"] / SWEEP["f0_hz"]) / SWEEP["duration_s"]
    a = SWEEP["amplitude_mps2"] * np.sin(2 * np.pi * SWEEP["f0_hz"] * np.expm1(k * t) / k)
    ramp = 0.5 * (1 - np.cos(np.pi * np.minimum(t, DEFAULT_RAMP_S) / DEFAULT_RAMP_S))
    return a * ramp


def test_excitation_in_ticks_and_messages_within_the_ticks_time_range(tmp_path):
    log = tmp_path / "run.mcap"
    cfg = write_config(tmp_path, {"driver": {"excitation": SWEEP}})
    for mode in ("--free-run", None):
        if log.exists():
            log.unlink()
        args = [str(cfg), "--duration", "3", "--log", str(log), "--quiet"]
        done = run_hilrt(*args, *([mode] if mode else []))
        assert done.returncode == 0, done.stderr
        data = read_log(log)
        ticks = data.ticks
        computed = ticks["valid_mask"] != 0  # the stop record has no sample
        exc = ticks["excitation_mps2"][computed]
        assert len(exc) == 15000 and np.all(np.isfinite(exc))
        t = ticks["tick"][computed] * 2e-4
        np.testing.assert_allclose(exc, _sweep_closed_form(t), rtol=0, atol=1e-9)
        lo, hi = int(data.log_time_ns[0]), int(data.log_time_ns[-1])
        for topic in (ls.EVENTS_TOPIC, ls.STATS_TOPIC):
            msgs = data.json_messages(topic)
            assert msgs, topic
            for m in msgs:
                assert lo <= m["log_time_ns"] <= hi, (mode, topic, m, lo, hi)
        stop = [m for m in data.json_messages(ls.EVENTS_TOPIC) if m.get("event") == "run_stop"]
        assert stop[0]["log_time_ns"] == hi  # the stop record's time


def _undeclared(obj: dict, schema: dict, path: str = "") -> list[str]:
    """Keys of ``obj`` (recursively into objects) that ``schema`` does not declare."""
    props = schema.get("properties", {})
    out = []
    for key, value in obj.items():
        if key == "log_time_ns":  # added by the reader
            continue
        if key not in props:
            out.append(path + key)
        elif isinstance(value, dict):
            out += _undeclared(value, props[key], f"{path}{key}.")
    return out


def test_every_stats_and_event_field_is_declared_in_its_schema(tmp_path):
    log = tmp_path / "run.mcap"
    done = run_hilrt(
        str(write_config(tmp_path)), "--duration", "1.2", "--free-run", "--log", str(log), "--quiet"
    )
    assert done.returncode == 0, done.stderr
    data = read_log(log)
    by_topic = {
        c.topic: json.loads(data.schemas[c.schema_id].data)
        for c in data.channels.values()
        if c.topic in (ls.EVENTS_TOPIC, ls.STATS_TOPIC)
    }
    for topic in (ls.EVENTS_TOPIC, ls.STATS_TOPIC):
        msgs = data.json_messages(topic)
        assert msgs
        for m in msgs:
            assert _undeclared(m, by_topic[topic]) == [], (topic, m)
    stats = data.json_messages(ls.STATS_TOPIC)[-1]
    assert stats["counters"] and set(stats["counters"]) == set(
        by_topic[ls.STATS_TOPIC]["properties"]["counters"]["properties"]
    )
