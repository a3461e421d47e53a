"""``hilrt recover``: a finished copy of an unfinished log (:func:`recover`).

Reads IN up to its last complete chunk (:func:`hilrt.rt.formats.logread.read_log`),
writes every message, schema, channel, attachment and metadata record that
survived into OUT with the ``mcap`` Writer (chunked, indexed, with a summary),
adds a ``hilrt.recovery`` metadata record, and prints what was lost (bytes, and
from the header of a cut chunk, seconds and at most how many ticks). OUT is
written to a temporary file and renamed when complete: bad input (missing file,
not MCAP, OUT exists without ``--force``) leaves no output (exit 2).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hilrt.rt.errors import InputError
from hilrt.rt.formats.yamlio import atomic_path


@dataclass
class RecoveryReport:
    """What :func:`recover` did (counts; seconds; bytes)."""

    source: str
    output: str
    source_complete: bool
    ticks: int
    seconds: float
    messages: int
    attachments: int
    metadata: int
    lost_bytes: int
    lost_seconds: float | None
    lost_ticks_max: int | None
    tick_gaps: int

    def lines(self) -> list[str]:
        out = [
            f"recovered {self.ticks} ticks ({self.seconds:.3f} s), {self.messages} other "
            f"messages, {self.attachments} attachments, {self.metadata} metadata records "
            f"into {self.output}"
        ]
        if self.source_complete:
            out.append(f"{self.source} was complete: nothing lost")
        else:
            lost = f"lost: {self.lost_bytes} bytes at the end of {self.source}"
            if self.lost_seconds is not None:
                lost += (
                    f" (a cut chunk covering {self.lost_seconds:.3f} s,"
                    f" at most {self.lost_ticks_max} ticks)"
                )
            out.append(lost)
            out.append("plus whatever had not been flushed at the crash (at most 1 flush interval)")
        if self.tick_gaps:
            out.append(f"note: {self.tick_gaps} ticks missing inside the recovered range (drops)")
        return out


def recover(source: str | os.PathLike[str], output: str | os.PathLike[str], *, force=False):
    """Write a finished copy of ``source`` to ``output``; return a :class:`RecoveryReport`."""
    from mcap.writer import CompressionType, Writer

    from hilrt.rt.formats import logschema as ls
    from hilrt.rt.formats.logread import read_log

    source, output = Path(source), Path(output)
    if output.exists() and not force:
        raise InputError(output, None, "output exists (use --force to replace it)")
    if output.exists() and output.resolve() == source.resolve():
        raise InputError(output, None, "output must differ from the input")
    data = read_log(source)
    if data.run is None:
        what = "no hilrt.run metadata" if data.metadata or data.messages else "nothing readable"
        detail = f" ({data.problems[0]})" if data.problems else ""
        raise InputError(source, None, f"not a hilrt log: {what}{detail}; nothing written")
    if not output.parent.is_dir():
        raise InputError(output, None, "output folder does not exist")
    with atomic_path(output) as tmp, open(tmp, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="hilrt recover")
        schema_ids: dict[int, int] = {}
        for sid, s in data.schemas.items():
            schema_ids[sid] = w.register_schema(s.name, s.encoding, s.data)
        chan_ids: dict[int, int] = {}
        topic_ids: dict[str, int] = {}
        for cid, c in data.channels.items():
            new = w.register_channel(
                c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0), dict(c.metadata)
            )
            chan_ids[cid] = new
            topic_ids.setdefault(c.topic, new)
        for a in data.attachments:
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        for m in data.metadata:
            w.add_metadata(m.name, dict(m.metadata))
        p = data.partial_chunk
        lost = data.file_size - data.bytes_used if not data.complete else 0
        w.add_metadata(
            "hilrt.recovery",
            {
                "source": str(source),
                "source_complete": str(data.complete).lower(),
                "source_bytes": str(data.file_size),
                "bytes_used": str(data.bytes_used),
                "lost_bytes": str(lost),
                "ticks_recovered": str(len(data.ticks)),
                "cut_chunk_seconds": "" if p is None else f"{p.seconds:.6f}",
                "cut_chunk_max_ticks": "" if p is None else str(p.max_ticks),
            },
        )
        _write_messages(w, data, topic_ids, ls)
        w.finish()
    ticks = data.ticks["tick"].astype(np.int64)
    gaps = int(np.clip(np.diff(ticks) - 1, 0, None).sum()) if len(ticks) > 1 else 0
    return RecoveryReport(
        source=str(source),
        output=str(output),
        source_complete=data.complete,
        ticks=len(data.ticks),
        seconds=data.seconds,
        messages=len(data.messages),
        attachments=len(data.attachments),
        metadata=len(data.metadata),
        lost_bytes=lost,
        lost_seconds=None if p is None else p.seconds,
        lost_ticks_max=None if p is None else p.max_ticks,
        tick_gaps=gaps,
    )


def _write_messages(w, data, topic_ids: dict[str, int], ls) -> None:
    """All messages in log-time order (ticks stay in file order, others merged in)."""
    tick_ch = topic_ids.get(ls.TICK_TOPIC)
    lt = data.log_time_ns
    others = sorted(data.messages, key=lambda m: m.log_time)
    pos = np.searchsorted(lt, np.array([m.log_time for m in others], dtype=np.uint64), "right")
    raw = data.ticks.view(np.uint8).reshape(len(data.ticks), ls.RECORD_SIZE).tobytes()
    size, hdr = ls.RECORD_SIZE, ls.CDR_HEADER
    lts, pts, seqs = lt.tolist(), data.publish_time_ns.tolist(), data.sequence.tolist()
    k = 0
    for m, until in [*zip(others, pos.tolist(), strict=True), (None, len(lts))]:
        for i in range(k, until):
            w.add_message(tick_ch, lts[i], hdr + raw[i * size : (i + 1) * size], pts[i], seqs[i])
        k = max(k, until)
        if m is not None:
            ch = topic_ids.get(m.topic)
            if ch is not None:
                w.add_message(ch, m.log_time, m.data, m.publish_time, m.sequence)
