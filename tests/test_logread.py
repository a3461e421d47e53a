"""The fast log reader and `hilrt recover`, checked against mcap's own reader."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from logproducer import make_records
from mcap.reader import make_reader
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer
from mcap_ros2.decoder import DecoderFactory

from hilrt.rt.errors import InputError
from hilrt.rt.formats import logschema as ls
from hilrt.rt.formats.logread import TICK_MSG_LEN, read_base_accel, read_log, read_logs
from hilrt.tools.analysis.recover import recover
from hilrt.tools.cli import main as cli

PRODUCER = Path(__file__).with_name("logproducer.py")


def write_mixed_log(path: Path, n: int, *, compression, chunking=True, chunk_size=50_000):
    """A log written directly with mcap's Writer: ticks interleaved with other messages,
    including a non-tick channel whose messages have exactly a tick message's length."""
    rng = np.random.default_rng(5)
    recs = make_records(n, 9)
    raw = recs.view(np.uint8).reshape(n, ls.RECORD_SIZE)
    others = []
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size, compression=compression, use_chunking=chunking)
        w.start()
        s_tick = w.register_schema(ls.SCHEMA_NAME, "ros2msg", ls.ros2msg_text().encode())
        s_log = w.register_schema("foxglove.Log", "jsonschema", b"{}")
        c_log = w.register_channel(ls.EVENTS_TOPIC, "json", s_log)
        c_tick = w.register_channel(
            ls.TICK_TOPIC, "cdr", s_tick, {"hilrt_schema_version": str(ls.SCHEMA_VERSION)}
        )
        c_same = w.register_channel("/same_size", "cdr", s_tick)
        for k in range(n):
            lt = 10**18 + k * 200_000
            w.add_message(c_tick, lt, ls.CDR_HEADER + raw[k].tobytes(), lt, k)
            if rng.random() < 0.02:
                data = json.dumps({"k": k, "message": "x" * int(rng.integers(0, 40))}).encode()
                w.add_message(c_log, lt + 1, data, lt + 1, 0)
                others.append((ls.EVENTS_TOPIC, lt + 1, data))
            if rng.random() < 0.01:
                data = ls.CDR_HEADER + bytes(rng.integers(0, 256, ls.RECORD_SIZE, dtype=np.uint8))
                w.add_message(c_same, lt + 2, data, lt + 2, 0)
                others.append(("/same_size", lt + 2, data))
        w.add_attachment(1, 2, "run_config.yaml", "application/yaml", b"a: 1\n")
        w.add_metadata(ls.RUN_METADATA_NAME, {"schema_version": "1"})
        w.finish()
    return recs, others


@pytest.mark.parametrize(
    ("compression", "chunking"),
    [(CompressionType.LZ4, True), (CompressionType.ZSTD, True), (CompressionType.NONE, False)],
)
def test_matches_mcap_reader(tmp_path, compression, chunking):
    path = tmp_path / "mixed.mcap"
    recs, others = write_mixed_log(path, 4000, compression=compression, chunking=chunking)
    with open(path, "rb") as f:
        reader = make_reader(f)
        ref = [
            (c.topic, m.log_time, m.data) for _s, c, m in reader.iter_messages(log_time_order=False)
        ]
    ref_ticks = [r for r in ref if r[0] == ls.TICK_TOPIC]
    data = read_log(path)
    assert data.complete and not data.problems
    assert data.chunks == (0 if not chunking else data.chunks) and (data.chunks > 3) == chunking
    payloads = np.frombuffer(b"".join(r[2][4:] for r in ref_ticks), dtype=ls.TICK_DTYPE)
    assert np.array_equal(data.ticks.view(np.uint8), payloads.view(np.uint8))
    assert np.array_equal(data.ticks.view(np.uint8), recs.view(np.uint8))
    assert data.log_time_ns.tolist() == [r[1] for r in ref_ticks]
    assert data.sequence.tolist() == list(range(4000))
    assert [(m.topic, m.log_time, m.data) for m in data.messages] == others
    assert [r for r in ref if r[0] != ls.TICK_TOPIC] == others
    assert data.attachment("run_config.yaml") == b"a: 1\n"
    assert data.run == {"schema_version": "1"}
    assert all(e["log_time_ns"] % 200_000 == 1 for e in data.events)


def test_rejects_bad_input_and_other_schema_version(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_log(tmp_path / "missing.mcap")
    (tmp_path / "text.mcap").write_text("hello, not mcap")
    with pytest.raises(InputError, match="not an MCAP"):
        read_log(tmp_path / "text.mcap")
    path = tmp_path / "v2.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        s = w.register_schema(ls.SCHEMA_NAME, "ros2msg", b"")
        c = w.register_channel(ls.TICK_TOPIC, "cdr", s, {"hilrt_schema_version": "99"})
        w.add_message(c, 1, ls.CDR_HEADER + bytes(ls.RECORD_SIZE), 1)
        w.finish()
    with pytest.raises(InputError, match="version 99"):
        read_log(path)


@pytest.fixture(scope="module")
def logger_file(tmp_path_factory):
    """A log written by the real logger: many chunks (flush every 0.1 s)."""
    out = tmp_path_factory.mktemp("lr") / "run.mcap"
    n = 30000
    proc = subprocess.run(
        [sys.executable, str(PRODUCER), "--out", str(out), "--n", str(n), "--rate-hz", "20000",
         "--flush-s", "0.1"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return out, n


def chunk_tick_counts(raw: bytes) -> list[tuple[int, int]]:
    """(end offset of each chunk record, its tick messages), with mcap's own classes."""
    summary = make_reader(io.BytesIO(raw)).get_summary()
    tick_ids = {c.id for c in summary.channels.values() if c.topic == ls.TICK_TOPIC}
    out = []
    for ci in summary.chunk_indexes:
        body = raw[ci.chunk_start_offset : ci.chunk_start_offset + ci.chunk_length]
        chunk = next(
            iter(StreamReader(io.BytesIO(body), skip_magic=True, emit_chunks=True).records)
        )
        n = sum(
            isinstance(r, McapMessage) and r.channel_id in tick_ids for r in breakup_chunk(chunk)
        )
        out.append((ci.chunk_start_offset + ci.chunk_length, n))
    return out


def test_cut_file_reads_up_to_last_complete_chunk(logger_file, tmp_path):
    path, n = logger_file
    raw = path.read_bytes()
    full = read_log(path)
    assert full.complete and len(full.ticks) == n
    chunks = chunk_tick_counts(raw)
    assert len(chunks) >= 5
    rng = np.random.default_rng(11)
    cuts = [*rng.integers(8, len(raw), 12).tolist(), chunks[2][0], chunks[2][0] - 1]
    for cut in cuts:
        cut_path = tmp_path / "cut.mcap"
        cut_path.write_bytes(raw[:cut])
        data = read_log(cut_path)  # never raises
        expected = sum(k for end, k in chunks if end <= cut)
        assert len(data.ticks) == expected, cut
        assert not data.complete and data.bytes_used <= cut
        assert np.array_equal(data.ticks.view(np.uint8), full.ticks[:expected].view(np.uint8))
        assert str(len(data.ticks)) in data.report()


def test_recover_cut_file_gives_finished_file(logger_file, tmp_path, capsys):
    path, _n = logger_file
    raw = path.read_bytes()
    chunks = chunk_tick_counts(raw)
    cut = (chunks[3][0] + chunks[4][0]) // 2  # in the middle of the 5th chunk
    src = tmp_path / "crashed.mcap"
    src.write_bytes(raw[:cut])
    out = tmp_path / "recovered.mcap"
    assert cli.main(["recover", str(src), "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    expected = sum(k for end, k in chunks[:4])
    assert f"recovered {expected} ticks" in printed and "lost:" in printed
    with open(out, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None
        ticks = [m.tick for _s, _c, _m, m in reader.iter_decoded_messages(topics=[ls.TICK_TOPIC])]
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        attach = {a.name for a in reader.iter_attachments()}
    assert ticks == list(range(expected))
    assert meta["hilrt.recovery"]["lost_bytes"] == str(cut - read_log(src).bytes_used)
    assert ls.RUN_METADATA_NAME in meta and "run_config.yaml" in attach
    again = read_log(out)
    assert again.complete
    assert np.array_equal(again.ticks.view(np.uint8), read_log(src).ticks.view(np.uint8))
    report = recover(src, tmp_path / "r2.mcap")
    assert report.lost_ticks_max >= chunks[4][1] and report.lost_seconds > 0


def test_recover_bad_input_exit_2_and_no_output(tmp_path, capsys):
    out = tmp_path / "out.mcap"
    assert cli.main(["recover", str(tmp_path / "missing.mcap"), "-o", str(out)]) == 2
    (tmp_path / "junk.mcap").write_bytes(b"\x00" * 100)
    assert cli.main(["recover", str(tmp_path / "junk.mcap"), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "file not found" in err and "not an MCAP file" in err
    assert list(tmp_path.iterdir()) == [tmp_path / "junk.mcap"]  # nothing written


def test_read_logs_and_base_accel(tmp_path):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    recs, _ = write_mixed_log(a, 300, compression=CompressionType.ZSTD)
    write_mixed_log(b, 200, compression=CompressionType.LZ4)
    ticks, times = read_logs([a, b])
    assert len(ticks) == len(times) == 500
    t_s, base = read_base_accel(a)
    assert np.allclose(t_s, np.arange(300) * 200e-6)
    assert np.array_equal(base, recs["base_accel_mps2"])
    assert TICK_MSG_LEN == 1 + 8 + 22 + 4 + ls.RECORD_SIZE
