"""rt/live pieces against independent computations: the envelope against a per-interval
Python loop, the scope trigger against a scalar scan, the mailbox and the ring tap
against their contracts, the output ramp against its closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest
from logproducer import make_records

from hilrt.rt.formats import logschema as ls
from hilrt.rt.live import mailbox as mb
from hilrt.rt.live import params as pr
from hilrt.rt.live import scope as sc
from hilrt.rt.live.decimate import EnvelopeDecimator
from hilrt.rt.live.loopside import LoopCommands, LoopRefusedError, OutputScale
from hilrt.rt.live.tap import RingTap
from hilrt.rt.log.ring import ShmRing

PERIOD_NS = 200_000


def _reference_envelope(rec, rate_hz, field, col):
    """min/max per interval by a plain loop over ticks (NaN ignored)."""
    groups: dict[int, list[float]] = {}
    for r in rec:
        j = math.floor(int(r["tick"]) * PERIOD_NS * rate_hz / 1e9)
        v = r[field] if rec[field].ndim == 1 else r[field][col]
        groups.setdefault(j, []).append(float(v))
    out = []
    for j in sorted(groups):
        vals = [v for v in groups[j] if v == v]
        out.append((min(vals) if vals else math.nan, max(vals) if vals else math.nan))
    return out[:-1]  # the last interval is still open


@pytest.mark.parametrize("rate_hz", [50, 300, 500, 1000])
def test_envelope_matches_per_interval_loop(rate_hz):
    rec = make_records(7003, seed=5)
    rec["excitation_mps2"][100:140] = np.nan  # an all-NaN stretch inside some intervals
    dec = EnvelopeDecimator(PERIOD_NS, rate_hz)
    parts = []
    rng = np.random.default_rng(1)
    k = 0
    while k < len(rec):  # uneven ring batches
        n = int(rng.integers(1, 700))
        env = dec.feed(rec[k : k + n])
        if env is not None:
            parts.append(env)
        k += n
    lo = np.concatenate([e.lo for e in parts])
    hi = np.concatenate([e.hi for e in parts])
    c = 0
    for field, count in dec.columns:
        for i in range(count):
            ref = _reference_envelope(rec, rate_hz, field, i)
            assert len(ref) == len(lo)
            np.testing.assert_array_equal(lo[:, c], [a for a, _ in ref])
            np.testing.assert_array_equal(hi[:, c], [b for _, b in ref])
            c += 1
    # per interval: its last tick and value, tick count, largest fault, OR of the masks
    # (grouped here with np.unique over the grid index, independently of the batches)
    j = rec["tick"].astype(np.int64) * PERIOD_NS * rate_hz // 1_000_000_000
    groups = np.split(np.arange(len(rec)), np.flatnonzero(np.diff(j)) + 1)[:-1]
    ends = np.array([g[-1] for g in groups])
    np.testing.assert_array_equal(np.concatenate([e.tick for e in parts]), rec["tick"][ends])
    np.testing.assert_array_equal(np.concatenate([e.n for e in parts]), [len(g) for g in groups])
    np.testing.assert_array_equal(
        np.concatenate([e.fault_code for e in parts]),
        [rec["fault_code"][g].max() for g in groups],
    )
    np.testing.assert_array_equal(
        np.concatenate([e.saturated_mask for e in parts]),
        [np.bitwise_or.reduce(rec["saturated_mask"][g]) for g in groups],
    )
    last = np.concatenate([e.last for e in parts])
    np.testing.assert_array_equal(last[:, 0], rec["leg_accel_mps2"][ends, 0])
    rows = dec.split(last)
    k = dec.columns.index(("excitation_mps2", 1))
    col = sum(c for _, c in dec.columns[:k])
    want = [None if np.isnan(x) else x for x in last[:, col]]
    assert [r["excitation_mps2"][0] for r in rows] == want and None in want
    # the mean rate: intervals per second of ticks, exactly rate_hz on the grid
    n_int = len(lo)
    assert abs(n_int - (len(rec) - 1) * PERIOD_NS * 1e-9 * rate_hz) <= 1


def test_envelope_json_the_same_with_either_encoder():
    """The tick channel's payload: numpy views through orjson (when installed) decode to
    exactly the lists (NaN as None) that the stdlib json path sends."""
    import json

    from hilrt.rt.live import server

    rec = make_records(3000, seed=4)
    dec = EnvelopeDecimator(PERIOD_NS, 500)
    env = dec.feed(rec)
    lists = dec.split(env.last)
    assert any(None in r["excitation_mps2"] for r in lists)
    std = [json.loads(json.dumps(r)) for r in lists]
    if server.NUMPY_JSON:
        fast = [json.loads(server.encode_json(r)) for r in dec.views(env.last)]
        assert fast == std
    assert [json.loads(server.encode_json(r)) for r in lists] == std


def test_envelope_keeps_a_one_tick_spike():
    rec = make_records(5000, seed=2)
    rec["current_cmd_a"][:, 2] = 0.0
    rec["current_cmd_a"][2345, 2] = 0.42
    dec = EnvelopeDecimator(PERIOD_NS, 50)
    env = dec.feed(rec)
    col = dict((f, c) for f, c in dec.columns)
    start = sum(c for f, c in dec.columns[: [f for f, _ in dec.columns].index("current_cmd_a")])
    assert col["current_cmd_a"] == 6
    hits = np.flatnonzero(env.hi[:, start + 2] > 0)
    assert len(hits) == 1
    j = hits[0]
    assert env.tick[j] - env.n[j] < 2345 <= env.tick[j]


def test_envelope_rate_bounds_refused():
    dec = EnvelopeDecimator(PERIOD_NS, 500)
    for bad in (49, 1001, 500.5, True, "500"):
        with pytest.raises(ValueError):
            dec.set_rate(bad)
    assert dec.rate_hz == 500


def _scan(x, level, edge):
    for k in range(1, len(x)):
        a, b = x[k - 1], x[k]
        if edge in ("rising", "either") and a < level <= b:
            return k
        if edge in ("falling", "either") and a > level >= b:
            return k
    return None


@pytest.mark.parametrize("edge", sc.EDGES)
@pytest.mark.parametrize("pre", [0.0, 0.25, 1.0])
def test_scope_level_trigger_matches_scan(edge, pre):
    rec = make_records(20000, seed=9)
    x = rec["leg_accel_mps2"][:, 1]
    level = 3.0
    s = sc.Scope(
        PERIOD_NS,
        sc.TriggerSettings(
            "level", "leg_accel_mps2[1]", level, edge, pre_fraction=pre, length_s=0.1
        ),
    )
    s.arm()
    caps = []
    for k in range(0, len(rec), 333):
        caps += s.feed(rec[k : k + 333])
    assert len(caps) == 1 and not s.armed
    k0 = _scan(x, level, edge)
    c = caps[0]
    assert c.trigger_tick == k0
    length = 500
    npre = round(pre * length)
    start = max(0, k0 - npre)  # fewer ticks before the trigger than asked: those there are
    assert c.ticks.tobytes() == rec[start : start + length].tobytes()


def test_scope_normal_mode_rearms_and_events():
    rec = make_records(30000, seed=4)
    rec["fault_code"] = 0
    rec["fault_code"][[5000, 5001, 17000]] = 3
    s = sc.Scope(
        PERIOD_NS,
        sc.TriggerSettings("event", event="fault", pre_fraction=0.5, length_s=0.2, mode="normal"),
    )
    s.arm()
    caps = []
    for k in range(0, len(rec), 1000):
        caps += s.feed(rec[k : k + 1000])
    assert [c.trigger_tick for c in caps] == [5000, 17000]
    for c in caps:
        np.testing.assert_array_equal(
            c.ticks["tick"], np.arange(c.trigger_tick - 500, c.trigger_tick + 500)
        )
    assert s.armed


def test_scope_auto_forces_and_manual():
    rec = make_records(3000, seed=4)
    s = sc.Scope(
        PERIOD_NS,
        sc.TriggerSettings(
            "level",
            "excitation_mps2",
            1e9,
            "rising",
            length_s=0.01,
            mode="auto",
            auto_timeout_s=0.5,
        ),
    )
    s.arm(now_ns=0)
    assert s.feed(rec[:100], now_ns=100_000_000) == []
    caps = s.feed(rec[100:200], now_ns=600_000_000)
    assert len(caps) == 1 and caps[0].reason == "manual" and caps[0].trigger_tick == 100


@pytest.mark.parametrize(
    "kw",
    [
        {"source": "x"},
        {"edge": "up"},
        {"event": "boom"},
        {"mode": "once"},
        {"field": "nope"},
        {"field": "current_cmd_a"},
        {"field": "current_cmd_a[6]"},
        {"field": "mode[0]"},
        {"pre_fraction": 1.5},
        {"length_s": 6.0},
        {"length_s": 0.0},
        {"level": math.inf},
    ],
)
def test_scope_bad_settings_refused(kw):
    with pytest.raises(ValueError):
        sc.check_settings(sc.TriggerSettings(**kw), PERIOD_NS)


def test_mailbox_roundtrip_full_and_empty_poll():
    box = mb.Mailbox.create(4)
    try:
        loop = mb.Mailbox.attach(box.name)
        assert loop.poll() == -1
        seqs = [box.submit(mb.OP_SET, 2, 0.25 * i, client=7) for i in range(4)]
        with pytest.raises(mb.MailboxFullError):
            box.submit(mb.OP_ARM)
        for i, seq in enumerate(seqs):
            slot = loop.poll()
            assert slot >= 0
            r = loop.requests[slot]
            assert (int(r["seq"]), int(r["target"]), float(r["value"])) == (seq, 2, 0.25 * i)
            loop.ack(slot, mb.ACK_APPLIED, 0, float(r["value"]) * 2)
        assert loop.poll() == -1
        acks = box.take_acks()
        assert [(a[0], a[3]) for a in acks] == [(s, 0.5 * i) for i, s in enumerate(seqs)]
        assert box.take_acks() == []
        loop.close()
    finally:
        box.unlink()


def test_loop_commands_dispatch_and_refuse():
    box = mb.Mailbox.create(8)
    try:
        scale = OutputScale(1e-3)
        state = {"armed": False}

        def arm(v, t, c):
            if state["armed"]:
                raise LoopRefusedError(mb.REASON_NOT_IN_THIS_STATE)
            state["armed"] = True
            return 1.0

        def boom(v, t, c):
            raise RuntimeError("handler bug")

        lc = LoopCommands(box, {mb.OP_ARM: arm, mb.OP_RESET_FAULT: boom}, {0: scale.set})
        assert lc.service() is False
        for args in [
            (mb.OP_SET, 0, 0.3),
            (mb.OP_SET, 0, 3.0),
            (mb.OP_SET, 9, 0.1),
            (mb.OP_ARM, 0, 0),
            (mb.OP_ARM, 0, 0),
            (mb.OP_RESET_FAULT, 0, 0),
            (mb.OP_RELOAD, 0, 0),
        ]:
            box.submit(*args)
            assert lc.service() is True
        acks = box.take_acks()
        got = [(a[1], a[2]) for a in acks]
        assert got == [
            (mb.ACK_APPLIED, 0),
            (mb.ACK_REFUSED, mb.REASON_OUT_OF_BOUNDS),
            (mb.ACK_REFUSED, mb.REASON_UNKNOWN_TARGET),
            (mb.ACK_APPLIED, 0),
            (mb.ACK_REFUSED, mb.REASON_NOT_IN_THIS_STATE),
            (mb.ACK_REFUSED, mb.REASON_FAILED),
            (mb.ACK_REFUSED, mb.REASON_NOT_SUPPORTED),
        ]
        assert scale.target == 0.3
    finally:
        box.unlink()


def test_output_scale_ramp_closed_form():
    period = 2e-4
    s = OutputScale(period, rate_per_s=1.0, initial=1.0)
    s.set(0.0)
    vals = np.array([s.step() for _ in range(6000)])
    k = np.arange(1, 6001)
    np.testing.assert_allclose(vals, np.maximum(0.0, 1.0 - k * period), atol=1e-9)
    with pytest.raises(LoopRefusedError):
        s.set(1.01)


def test_tap_reads_without_consuming_and_counts_losses():
    ring = ShmRing.create(64, ls.RECORD_SIZE)
    try:
        rec = make_records(300, seed=1)
        raw = rec.view(np.uint8).reshape(len(rec), ls.RECORD_SIZE)
        tap = RingTap(ring)
        for k in range(40):
            assert ring.push(raw[k])
        got = ls.records_to_struct(tap.read().copy())
        assert got.tobytes() == rec[:40].tobytes()
        assert ring.read_index == 0  # the consumer's index is untouched
        ring.advance(40)
        for k in range(40, 300):  # a consumer keeps up; the tap does not read
            ring.push(raw[k])
            ring.advance(1)
        got = ls.records_to_struct(tap.read().copy())
        assert tap.lost == 300 - 40 - len(got)
        assert len(got) == 63
        assert got.tobytes() == rec[300 - 63 :].tobytes()
    finally:
        ring.unlink()


def test_registry_refusals_change_nothing():
    reg = pr.Registry()
    before = dict(reg.values)
    bad = [
        ("nope", 1.0, "unknown"),
        ("state", "active", "read-only"),
        ("output_scale", "half", "finite number"),
        ("output_scale", True, "finite number"),
        ("output_scale", math.nan, "finite number"),
        ("output_scale", -0.1, "below"),
        ("output_scale", 1.5, "above"),
        ("excitation.amplitude_mps2", 1.0, "would exceed"),
        ("excitation.kind", "square", "one of"),
        ("excitation.on", 1, "true or false"),
        ("live.rate_hz", 500.5, "integer"),
        ("live.rate_hz", 20, "below"),
        ("scope.field", "nope[1]", "unknown tick field"),
        ("scope.pre_fraction", 2.0, "above"),
        ("scope.mode", 3, "one of"),
    ]
    for name, value, why in bad:
        with pytest.raises(pr.RefusedError, match=why):
            reg.check(name, value, now_s=10.0)
    assert reg.values == before
    reg.accepted("output_scale", reg.check("output_scale", 0.5, 10.0), 10.0)
    with pytest.raises(pr.RefusedError, match="too fast"):
        reg.check("output_scale", 0.6, 10.01)
    assert reg.check("output_scale", 0.6, 10.1) == 0.6
