"""Fast reader of hilrt MCAP logs into numpy, tolerant of unfinished files.

:func:`read_log` walks the file's top-level records itself (opcode + length
framing, the ``mcap`` package's record classes for schemas, channels,
attachments and metadata), decompresses each chunk once and parses the tick
messages of a chunk *vectorised*: tick message records have one fixed length, so
a run of consecutive tick records is an (n, record_length) uint8 matrix whose
columns are the log times and the Tick payloads. Other messages (events, stats,
anything else) are parsed one by one (they are few).

A file that was never finished (crash, power cut, copy of a file being written)
is read up to its last complete chunk, without an exception: :class:`LogData`
says whether the file was complete, how many bytes were used and what the cut
chunk (if its header survived) covered. The format is in docs/log-format.md.

Size: one reader of one format (record framing, chunk decoding, vectorised tick parsing,
the partial-file walk and the summary) — split, each part would need the others' private
state; it is kept whole on purpose.
"""

from __future__ import annotations

import json
import os
import struct
import zlib
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Metadata, Schema, Statistics

from hilrt.rt.errors import InputError
from hilrt.rt.formats import logschema as ls

MAGIC = b"\x89MCAP0\r\n"
_MSG_HEAD = 2 + 4 + 8 + 8  # channel_id, sequence, log_time, publish_time
TICK_MSG_LEN = 1 + 8 + _MSG_HEAD + 4 + ls.RECORD_SIZE
"""Bytes of one tick Message record (opcode, length, header, CDR header, record)."""
_KNOWN_OPCODES = {int(o) for o in Opcode}


@dataclass
class Message:
    """A non-tick message: channel topic, times (ns), sequence and raw payload."""

    topic: str
    log_time: int
    publish_time: int
    sequence: int
    data: bytes


@dataclass
class PartialChunk:
    """Header of a chunk cut off by the end of the file (what was lost, roughly)."""

    offset: int
    message_start_time: int
    message_end_time: int
    uncompressed_size: int

    @property
    def seconds(self) -> float:
        return max(0, self.message_end_time - self.message_start_time) / 1e9

    @property
    def max_ticks(self) -> int:
        """Upper bound of the ticks it held (its other messages are counted as ticks)."""
        return self.uncompressed_size // TICK_MSG_LEN


@dataclass
class LogData:
    """Everything read from one log file.

    ``ticks`` is a TICK_DTYPE structured array (one element per tick message, file
    order), ``log_time_ns`` their MCAP log times (UTC ns). ``complete`` is True
    when the footer was reached; otherwise ``bytes_used`` of ``file_size`` bytes
    were read (up to the end of the last complete record) and ``partial_chunk``
    describes a cut chunk when its header survived.
    """

    path: str
    ticks: np.ndarray
    log_time_ns: np.ndarray
    publish_time_ns: np.ndarray
    sequence: np.ndarray
    messages: list[Message]
    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    attachments: list[Attachment]
    metadata: list[Metadata]
    complete: bool
    file_size: int
    bytes_used: int
    chunks: int
    partial_chunk: PartialChunk | None = None
    problems: list[str] = field(default_factory=list)

    # --------------------------------------------------------------- convenience
    def topic_messages(self, topic: str) -> list[Message]:
        return [m for m in self.messages if m.topic == topic]

    def json_messages(self, topic: str) -> list[dict[str, Any]]:
        """Decoded JSON messages of ``topic``; each dict gets a ``log_time_ns`` key."""
        out = []
        for m in self.topic_messages(topic):
            try:
                obj = json.loads(m.data)
            except ValueError:
                obj = {"undecodable": m.data.hex()}
            if isinstance(obj, dict):
                obj["log_time_ns"] = m.log_time
            out.append(obj)
        return out

    @property
    def events(self) -> list[dict[str, Any]]:
        """``/hilrt/events`` as dicts (foxglove.Log fields plus code/iarg/farg)."""
        return self.json_messages(ls.EVENTS_TOPIC)

    @property
    def stats(self) -> list[dict[str, Any]]:
        """``/hilrt/stats`` as dicts."""
        return self.json_messages(ls.STATS_TOPIC)

    def metadata_named(self, name: str) -> dict[str, str] | None:
        """The first metadata record called ``name`` (e.g. ``hilrt.run``), or None."""
        for m in self.metadata:
            if m.name == name:
                return dict(m.metadata)
        return None

    @property
    def run(self) -> dict[str, str] | None:
        return self.metadata_named(ls.RUN_METADATA_NAME)

    def attachment(self, name: str) -> bytes | None:
        for a in self.attachments:
            if a.name == name:
                return a.data
        return None

    @property
    def seconds(self) -> float:
        """Time covered by the ticks read (first to last sample), s."""
        if len(self.ticks) < 2:
            return 0.0
        return (int(self.ticks["t_ns"][-1]) - int(self.ticks["t_ns"][0])) / 1e9

    def report(self) -> str:
        """One line: how much was read."""
        state = "complete" if self.complete else "UNFINISHED"
        text = (
            f"{self.path}: {state}, {len(self.ticks)} ticks ({self.seconds:.3f} s), "
            f"{len(self.messages)} other messages, {self.chunks} chunks, "
            f"{self.bytes_used} of {self.file_size} bytes used"
        )
        if self.partial_chunk is not None:
            p = self.partial_chunk
            text += f"; cut chunk at byte {p.offset} covering {p.seconds:.3f} s"
        return text


class _Reader:
    """One pass over a log file: top-level records read one at a time into a reused
    buffer, each chunk decompressed once and its tick runs copied straight into the
    (preallocated, when the summary tells the count) output arrays."""

    def __init__(self, path: Path, f, size: int) -> None:
        self.path = path
        self.f = f
        self.size = size
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.tick_ids: set[int] = set()
        self.attachments: list[Attachment] = []
        self.metadata: list[Metadata] = []
        self.messages: list[Message] = []
        self.problems: list[str] = []
        self.chunks = 0
        self.partial: PartialChunk | None = None
        self._prefixes: dict[int, np.ndarray] = {}
        self._rbuf = bytearray(1 << 20)
        self.n = 0
        self.bad_cdr = 0
        self.msg_len = TICK_MSG_LEN
        """Bytes of one tick Message record of this file's schema version."""
        self.version = ls.SCHEMA_VERSION
        self._alloc(self._summary_tick_count() or 4096)

    # --------------------------------------------------------------- output
    def _alloc(self, cap: int) -> None:
        old = getattr(self, "ticks", None)
        ticks = np.empty(cap, dtype=ls.TICK_DTYPE)
        lt = np.empty(cap, dtype="<u8")
        pt = np.empty(cap, dtype="<u8")
        seq = np.empty(cap, dtype="<u4")
        if old is not None:
            k = self.n
            ticks[:k] = old[:k]
            lt[:k], pt[:k], seq[:k] = self.lt[:k], self.pt[:k], self.seq[:k]
        self.ticks, self.lt, self.pt, self.seq = ticks, lt, pt, seq
        self.raw = ticks.view(np.uint8).reshape(cap, ls.RECORD_SIZE)

    def _take(self, data, p: int, m: int) -> None:
        """Copy m consecutive tick message records at byte p of ``data``."""
        if self.n + m > len(self.ticks):
            self._alloc(max(2 * len(self.ticks), self.n + m))
        k, L = self.n, self.msg_len
        rows = np.frombuffer(data, dtype=np.uint8, count=m * L, offset=p).reshape(m, L)
        self.raw[k : k + m, : L - (9 + _MSG_HEAD + 4)] = rows[:, 9 + _MSG_HEAD + 4 :]
        if self.version < ls.SCHEMA_VERSION:
            ls.complete_old(self.ticks[k : k + m], self.version)

        def col(dtype: str, off: int) -> np.ndarray:
            return np.ndarray((m,), dtype=dtype, buffer=data, offset=p + off, strides=(L,))

        self.seq[k : k + m] = col("<u4", 11)
        self.lt[k : k + m] = col("<u8", 15)
        self.pt[k : k + m] = col("<u8", 23)
        self.bad_cdr += int(np.count_nonzero(col("<u4", 31) != _CDR_WORD))
        self.n = k + m

    def _summary_tick_count(self) -> int | None:
        """Tick message count from a finished file's Statistics record (None if unknown)."""
        f, size = self.f, self.size
        tail = 9 + 20 + len(MAGIC)
        if size < len(MAGIC) + tail:
            return None
        try:
            f.seek(size - tail)
            foot = f.read(tail)
            if foot[-8:] != MAGIC or foot[0] != Opcode.FOOTER:
                return None
            (summary_start,) = struct.unpack_from("<Q", foot, 9)
            if not 0 < summary_start < size - tail:
                return None
            f.seek(summary_start)
            summary = f.read(size - tail - summary_start)
            p, ids, counts = 0, set(), None
            while p + 9 <= len(summary):
                op = summary[p]
                (length,) = struct.unpack_from("<Q", summary, p + 1)
                body = BytesIO(summary[p + 9 : p + 9 + length])
                if op == Opcode.CHANNEL:
                    c = Channel.read(ReadDataStream(body))
                    if c.topic == ls.TICK_TOPIC:
                        ids.add(c.id)
                elif op == Opcode.STATISTICS:
                    counts = Statistics.read(ReadDataStream(body)).channel_message_counts
                p += 9 + length
            if counts is None:
                return None
            return sum(int(counts.get(i, 0)) for i in ids)
        except Exception:  # a damaged summary only costs speed
            return None

    # --------------------------------------------------------------- records
    def add_schema(self, s: Schema) -> None:
        self.schemas[s.id] = s

    def add_channel(self, c: Channel) -> None:
        self.channels[c.id] = c
        if c.topic != ls.TICK_TOPIC:
            return
        schema = self.schemas.get(c.schema_id)
        if schema is not None and schema.name != ls.SCHEMA_NAME:
            self.problems.append(f"channel {c.topic} has schema {schema.name!r}; not read as ticks")
            return
        version = c.metadata.get("hilrt_schema_version", str(ls.SCHEMA_VERSION))
        known = [str(v) for v in ls.READABLE_VERSIONS]
        if version not in known:
            raise InputError(
                self.path,
                "hilrt_schema_version",
                f"tick schema version {version} not supported (reader knows {', '.join(known)})",
            )
        self.version = int(version)
        self.msg_len = TICK_MSG_LEN - ls.RECORD_SIZE + ls.record_size(self.version)
        self.tick_ids.add(c.id)
        prefix = struct.pack("<BQH", Opcode.MESSAGE, self.msg_len - 9, c.id)
        self._prefixes[c.id] = np.frombuffer(prefix, dtype=np.uint8)

    def add_message(self, body) -> None:
        channel_id, sequence, log_time, publish_time = struct.unpack_from("<HIQQ", body, 0)
        ch = self.channels.get(channel_id)
        topic = ch.topic if ch is not None else f"#{channel_id}"
        if channel_id in self.tick_ids:  # unchunked file: one tick record at a time
            if len(body) != self.msg_len - 9:
                self.problems.append(f"tick message of {len(body)} bytes skipped")
                return
            self._take(bytes(self._prefixes[channel_id][:9]) + bytes(body), 0, 1)
            return
        self.messages.append(
            Message(topic, log_time, publish_time, sequence, bytes(body[_MSG_HEAD:]))
        )

    # --------------------------------------------------------------- chunks
    def _tick_run(self, arr: np.ndarray, p: int, n_bytes: int, prefix: np.ndarray) -> int:
        """Number of consecutive tick records of this channel starting at byte p."""
        total = 0
        block = 256
        while True:
            L = self.msg_len
            start = p + total * L
            m = min(block, (n_bytes - start) // L)
            if m <= 0:
                return total
            rows = arr[start : start + m * L].reshape(m, L)
            ok = (rows[:, :11] == prefix).all(axis=1)
            if ok.all():
                total += m
                block = min(block * 4, 1 << 16)
                continue
            return total + int(np.argmin(ok))

    def parse_chunk_records(self, data: bytes) -> None:
        arr = np.frombuffer(data, dtype=np.uint8)
        n_bytes = len(data)
        mv = memoryview(data)
        p = 0
        while p + 9 <= n_bytes:
            op = data[p]
            length = int.from_bytes(data[p + 1 : p + 9], "little")
            if op == Opcode.MESSAGE and length == self.msg_len - 9 and p + 11 <= n_bytes:
                cid = data[p + 9] | (data[p + 10] << 8)
                prefix = self._prefixes.get(cid)
                if prefix is not None:
                    run = self._tick_run(arr, p, n_bytes, prefix)
                    if run:
                        self._take(data, p, run)
                        p += run * self.msg_len
                        continue
            end = p + 9 + length
            if end > n_bytes:
                self.problems.append("chunk record overruns its chunk; rest of chunk skipped")
                return
            body = mv[p + 9 : end]
            if op == Opcode.MESSAGE:
                self.add_message(body)
            elif op == Opcode.SCHEMA:
                self.add_schema(Schema.read(ReadDataStream(BytesIO(body))))
            elif op == Opcode.CHANNEL:
                self.add_channel(Channel.read(ReadDataStream(BytesIO(body))))
            p = end

    def read_chunk(self, body: memoryview, offset: int) -> bool:
        usize, crc = struct.unpack_from("<QI", body, 16)
        (clen,) = struct.unpack_from("<I", body, 28)
        compression = bytes(body[32 : 32 + clen]).decode()
        (dlen,) = struct.unpack_from("<Q", body, 32 + clen)
        cdata = body[40 + clen : 40 + clen + dlen]
        if len(cdata) != dlen:
            self.problems.append(f"chunk at byte {offset}: data shorter than declared")
            return False
        try:
            if compression == "zstd":
                data = _zstd().decompress(cdata, max_output_size=usize)
            elif compression == "lz4":
                import lz4.frame

                data = lz4.frame.decompress(cdata)
            elif compression == "":
                data = bytes(cdata)
            else:
                self.problems.append(f"chunk at byte {offset}: unknown compression {compression}")
                return True
        except Exception as exc:  # corrupt compressed data: stop here
            self.problems.append(f"chunk at byte {offset}: cannot decompress ({exc})")
            return False
        if len(data) != usize or (crc != 0 and zlib.crc32(data) != crc):
            self.problems.append(f"chunk at byte {offset}: size/CRC mismatch")
            return False
        self.parse_chunk_records(data)
        self.chunks += 1
        return True

    # --------------------------------------------------------------- file
    def _read_body(self, length: int) -> memoryview:
        if length > len(self._rbuf):
            self._rbuf = bytearray(max(length, 2 * len(self._rbuf)))
        view = memoryview(self._rbuf)[:length]
        got = self.f.readinto(view)
        if got != length:
            raise EOFError
        return view

    def run(self) -> tuple[bool, int]:
        """Walk the top-level records; (reached the footer, bytes used)."""
        f, size = self.f, self.size
        p = len(MAGIC)
        f.seek(p)
        used = p
        skip = _SKIP_OPCODES
        while True:
            if p + 9 > size:
                return False, used
            head = f.read(9)
            op = head[0]
            (length,) = struct.unpack_from("<Q", head, 1)
            end = p + 9 + length
            if op not in _KNOWN_OPCODES and op < 0x80:
                self.problems.append(f"invalid opcode {op:#x} at byte {p}: stopped")
                return False, used
            if end > size:
                if op == Opcode.CHUNK and size - (p + 9) >= 24:
                    s, e, u = struct.unpack("<QQQ", f.read(24))
                    self.partial = PartialChunk(p, s, e, u)
                return False, used
            if op in skip or op >= 0x80:  # indexes, summary, data end, header, custom
                f.seek(length, os.SEEK_CUR)
            else:
                try:
                    body = self._read_body(length)
                except EOFError:  # the file shrank under us
                    return False, used
                try:
                    done = self._record(op, body, p, end)
                except InputError:  # e.g. an unknown schema version: refused, not skipped
                    raise
                except Exception as exc:  # a crafted or corrupt record: the data stops here
                    self.problems.append(
                        f"malformed record (opcode {op:#x}) at byte {p}: "
                        f"{type(exc).__name__}; stopped"
                    )
                    return False, used
                if done is not None:
                    return done
            p = end
            used = end

    def _record(self, op: int, body: memoryview, p: int, end: int) -> tuple[bool, int] | None:
        """Take one top-level record; the result of :meth:`run` when it ends the walk."""
        f = self.f
        if op == Opcode.CHUNK:
            if not self.read_chunk(body, p):
                return False, p
        elif op == Opcode.MESSAGE:
            self.add_message(body)
        elif op == Opcode.SCHEMA:
            self.add_schema(Schema.read(ReadDataStream(BytesIO(body))))
        elif op == Opcode.CHANNEL:
            self.add_channel(Channel.read(ReadDataStream(BytesIO(body))))
        elif op == Opcode.ATTACHMENT:
            self.attachments.append(Attachment.read(ReadDataStream(BytesIO(body))))
        elif op == Opcode.METADATA:
            self.metadata.append(Metadata.read(ReadDataStream(BytesIO(body))))
        elif op == Opcode.FOOTER:
            return f.read(len(MAGIC)) == MAGIC, end
        return None

    def tick_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        if self.bad_cdr:
            self.problems.append(f"{self.bad_cdr} tick messages without the CDR LE header")
        k = self.n
        if k < len(self.ticks) // 2:  # do not keep a much larger buffer alive
            return (
                self.ticks[:k].copy(),
                self.lt[:k].copy(),
                self.pt[:k].copy(),
                self.seq[:k].copy(),
            )
        return self.ticks[:k], self.lt[:k], self.pt[:k], self.seq[:k]


_CDR_WORD = np.uint32(int.from_bytes(ls.CDR_HEADER, "little"))
_SKIP_OPCODES = {
    Opcode.HEADER,
    Opcode.MESSAGE_INDEX,
    Opcode.CHUNK_INDEX,
    Opcode.ATTACHMENT_INDEX,
    Opcode.METADATA_INDEX,
    Opcode.STATISTICS,
    Opcode.SUMMARY_OFFSET,
    Opcode.DATA_END,
}
_ZSTD = None


def _zstd():
    global _ZSTD
    if _ZSTD is None:
        import zstandard

        _ZSTD = zstandard.ZstdDecompressor()
    return _ZSTD


def read_log(path: str | os.PathLike[str]) -> LogData:
    """Read a hilrt MCAP log (finished or not). InputError: missing file, not MCAP."""
    path = Path(path)
    try:
        f = open(path, "rb")  # noqa: SIM115
    except FileNotFoundError:
        raise InputError(path, None, "file not found") from None
    except OSError as exc:
        raise InputError(path, None, f"cannot read: {exc.strerror}") from None
    with f:
        size = os.fstat(f.fileno()).st_size  # a log being written may grow: use what is there
        if size < len(MAGIC) or f.read(len(MAGIC)) != MAGIC:
            raise InputError(path, None, "not an MCAP file (bad magic)")
        reader = _Reader(path, f, size)
        complete, used = reader.run()
        ticks, lt, pt, seq = reader.tick_arrays()
    return LogData(
        path=str(path),
        ticks=ticks,
        log_time_ns=lt,
        publish_time_ns=pt,
        sequence=seq,
        messages=reader.messages,
        schemas=reader.schemas,
        channels=reader.channels,
        attachments=reader.attachments,
        metadata=reader.metadata,
        complete=complete,
        file_size=size,
        bytes_used=used,
        chunks=reader.chunks,
        partial_chunk=reader.partial,
        problems=reader.problems,
    )


def read_ticks(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray]:
    """(ticks TICK_DTYPE array, log times ns) of one log file."""
    data = read_log(path)
    return data.ticks, data.log_time_ns


def read_logs(paths: list[str | os.PathLike[str]]) -> tuple[np.ndarray, np.ndarray]:
    """Ticks and log times of several files (e.g. a rotated run) concatenated in order."""
    parts = [read_log(p) for p in paths]
    if not parts:
        return np.empty(0, dtype=ls.TICK_DTYPE), np.empty(0, dtype="<u8")
    return (
        np.concatenate([d.ticks for d in parts]),
        np.concatenate([d.log_time_ns for d in parts]),
    )


def read_base_accel(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray]:
    """(t_s (n,), base acceleration (n, 3) m/s^2) of a log, t_s from its first tick.

    For replaying a recorded base motion (drivers.sim excitation ``replay``).
    InputError when the log has fewer than 2 ticks or non-increasing sample times.
    """
    data = read_log(path)
    ticks = data.ticks
    if len(ticks) < 2:
        raise InputError(path, ls.TICK_TOPIC, f"{len(ticks)} ticks: need at least 2")
    t_ns = ticks["t_ns"].astype(np.int64)
    if np.any(np.diff(t_ns) <= 0):
        raise InputError(path, "t_ns", "sample times must be strictly increasing")
    return (t_ns - t_ns[0]) / 1e9, ticks["base_accel_mps2"].astype(float)
