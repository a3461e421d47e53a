"""Crafted MCAP inputs for hilrt recover / the reader: a short chunk,
MCAP magic followed by garbage, a valid MCAP that is not a hilrt log -> exit 2, one line,
nothing written; never a traceback or an empty "recovered" file."""

from __future__ import annotations

import struct

import pytest
from loop_support import run_hilrt, write_config
from mcap.writer import Writer

from hilrt.rt.formats.logread import read_log
from hilrt.tools.cli import main as cli

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_CHUNK = 0x01, 0x06


def _record(op: int, body: bytes) -> bytes:
    return bytes([op]) + struct.pack("<Q", len(body)) + body


def _header() -> bytes:
    return _record(OP_HEADER, struct.pack("<I", 0) + struct.pack("<I", 0))


@pytest.fixture(scope="module")
def real_log(tmp_path_factory):
    folder = tmp_path_factory.mktemp("real")
    log = folder / "run.mcap"
    done = run_hilrt(
        str(write_config(folder)), "--duration", "0.3", "--free-run", "--log", str(log), "--quiet"
    )
    assert done.returncode == 0, done.stderr
    return log


def _recover_fails(tmp_path, src, capsys, *words):
    out = tmp_path / "out.mcap"
    assert cli.main(["recover", str(src), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    for w in words:
        assert w in err[0], err[0]
    assert not out.exists()


def test_short_chunk_is_a_problem_not_a_traceback(tmp_path, capsys):
    src = tmp_path / "short.mcap"
    src.write_bytes(MAGIC + _header() + _record(OP_CHUNK, b"\x00" * 10))
    data = read_log(src)
    assert not data.complete and any("malformed record" in p for p in data.problems)
    _recover_fails(tmp_path, src, capsys, "not a hilrt log")


def test_short_chunk_after_real_data_keeps_what_was_before(tmp_path, real_log, capsys):
    raw = real_log.read_bytes()
    good = read_log(real_log)
    # cut the file just after its first complete chunk, then append a crafted short chunk
    first_chunk = raw.index(bytes([OP_CHUNK]), 8)
    while raw[first_chunk] != OP_CHUNK or struct.unpack_from("<Q", raw, first_chunk + 1)[0] > len(
        raw
    ):
        first_chunk = raw.index(bytes([OP_CHUNK]), first_chunk + 1)
    (length,) = struct.unpack_from("<Q", raw, first_chunk + 1)
    end = first_chunk + 9 + length
    src = tmp_path / "crafted.mcap"
    src.write_bytes(raw[:end] + _record(OP_CHUNK, b"\x01" * 20))
    data = read_log(src)
    assert 0 < len(data.ticks) <= len(good.ticks) and data.run is not None
    out = tmp_path / "rec.mcap"
    assert cli.main(["recover", str(src), "-o", str(out)]) == 0
    assert len(read_log(out).ticks) == len(data.ticks)


def test_magic_then_garbage_writes_nothing(tmp_path, capsys):
    src = tmp_path / "garbage.mcap"
    src.write_bytes(MAGIC + bytes(range(256)) * 4)
    _recover_fails(tmp_path, src, capsys, "not a hilrt log")


def test_valid_mcap_that_is_not_hilrt_is_refused(tmp_path, capsys):
    src = tmp_path / "other.mcap"
    with open(src, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="someone else")
        sid = w.register_schema("x", "jsonschema", b"{}")
        cid = w.register_channel("/other", "json", sid)
        w.add_message(cid, log_time=1, publish_time=1, data=b"{}")
        w.finish()
    _recover_fails(tmp_path, src, capsys, "not a hilrt log", "no hilrt.run metadata")
