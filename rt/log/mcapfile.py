"""One hilrt MCAP log file: encodes records into it, one job (like mcap's ``Writer``).

:class:`McapLogFile` opens the file, writes the header, the three schemas and channels
(``/hilrt/tick``, ``/hilrt/events``, ``/hilrt/stats``), the attachments and the
``hilrt.run`` metadata, then takes tick batches and JSON messages; the ``mcap`` Writer
chunks and compresses them into memory (:class:`_Spool`). :meth:`McapLogFile.flush` closes
the current chunk, writes what is in memory to the file and ``fsync``-s (durable up to
there); :meth:`McapLogFile.close` writes the ``hilrt.file_summary`` metadata, the summary
section and the footer.

A full disk cannot leave the file unfinished: before each write the file's blocks are
reserved beyond its end (``fallocate`` with ``FALLOC_FL_KEEP_SIZE``: the size is
unchanged) for everything finishing it needs: what is in memory (counted uncompressed), the
summary, and :data:`RESERVE_STEP_BYTES` more. :meth:`McapLogFile.keep_room` extends the
reservation as data comes in; when that fails with ENOSPC, nothing is lost: what is in
memory fits the room already reserved, and :meth:`McapLogFile.close` writes it and the
summary there. The room left beyond the end is released at close.

No policy lives here: when to flush, rotate or stop (disk guard), naming files, and the
process, console and systemd side are :mod:`hilrt.rt.log.process`'s. A compression whose
codec package cannot be imported is an :class:`~hilrt.rt.errors.InputError`, never a
silent fallback to another codec. The format is described in docs/log-format.md.
"""

from __future__ import annotations

import ctypes
import errno
import importlib
import json
import os
import sys
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hilrt.rt.errors import InputError
from hilrt.rt.formats import logschema as ls

if TYPE_CHECKING:
    from hilrt.rt.log.config import LogConfig

CODEC_PACKAGES: dict[str, str | None] = {"zstd": "zstandard", "lz4": "lz4", "none": None}
"""Chunk compression name (``LogConfig.compression``) -> the Python package its codec needs."""
COMPRESSIONS = tuple(CODEC_PACKAGES)
RESERVE_STEP_BYTES = 1 << 20
"""Room reserved beyond what finishing the file needs now: more than one slice of ticks
(:data:`TICK_SLICE`) and the events and stats beside it, so the next check finds the
file still finishable."""
TICK_SLICE = 1024
"""Ticks added to the writer between two checks of the reserved room (<= 0.4 MB)."""
MESSAGE_OVERHEAD_BYTES = 64
"""Upper bound of a message's bytes besides its data (record header, message index)."""
SUMMARY_BASE_BYTES = 64 * 1024
SUMMARY_BYTES_PER_CHUNK = 256
"""Upper bound of one chunk's share of the summary section (its chunk index), bytes."""
_FALLOC_FL_KEEP_SIZE = 1
_libc = ctypes.CDLL(None, use_errno=True)
_libc.fallocate.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int64, ctypes.c_int64]


def _fallocate(fd: int, mode: int, offset: int, length: int) -> None:
    if _libc.fallocate(fd, mode, offset, length) != 0:
        err = ctypes.get_errno()
        raise OSError(err, os.strerror(err))


def require_codec(compression: str) -> None:
    """InputError when ``compression`` is unknown or its codec package cannot be imported."""
    if compression not in CODEC_PACKAGES:
        raise InputError("log config", "compression", f"must be one of {COMPRESSIONS}")
    package = CODEC_PACKAGES[compression]
    if package is None:
        return
    try:
        importlib.import_module(package)
    except ImportError:
        raise InputError(
            "log config",
            "compression",
            f"{compression} needs the Python package {package!r}, which cannot be imported "
            f"(pip install {package}, or choose another compression)",
        ) from None


class _Spool:
    """The mcap Writer's output stream: what it writes is kept in memory until
    :meth:`McapLogFile.flush` writes it to the file; :meth:`tell` is the file offset."""

    def __init__(self) -> None:
        self.pending = bytearray()
        self.start = 0
        """File offset of ``pending[0]`` (bytes before it are in the file)."""

    def write(self, data: bytes) -> int:
        self.pending += data
        return len(data)

    def tell(self) -> int:
        return self.start + len(self.pending)

    def flush(self) -> None:
        """Nothing: :meth:`McapLogFile.flush` writes the file."""


def file_attachments(cfg: LogConfig) -> list[tuple[str, str, bytes]]:
    """The YAML texts the run used, as ``(name, media_type, data)`` attachments."""
    out = []
    for name, text in (
        ("run_config.yaml", cfg.run_config_yaml),
        ("controller.yaml", cfg.controller_yaml),
        ("plant.yaml", cfg.plant_yaml),
    ):
        if text:
            out.append((name, "application/yaml", text.encode("utf-8")))
    return out


def run_metadata(
    cfg: LogConfig,
    *,
    wall_ns: int,
    offset_ns: int,
    offset_unc_ns: int,
    file_index: int,
    previous_file: str,
) -> dict[str, str]:
    """The ``hilrt.run`` metadata record of one file (docs/log-format.md): ``wall_ns`` its
    CLOCK_REALTIME start, ``offset_ns``/``offset_unc_ns`` CLOCK_REALTIME - CLOCK_MONOTONIC
    and its uncertainty, ``previous_file`` the previous file's name ("" for the first)."""
    meta = {
        "hilrt_version": cfg.hilrt_version,
        "host": cfg.host,
        "period_ns": str(cfg.period_ns),
        "rate_hz": f"{1e9 / cfg.period_ns:.6g}",
        "schema_name": ls.SCHEMA_NAME,
        "schema_version": str(ls.SCHEMA_VERSION),
        "record_size": str(ls.RECORD_SIZE),
        "mono_to_realtime_offset_ns": str(offset_ns),
        "offset_uncertainty_ns": str(offset_unc_ns),
        "file_index": str(file_index),
        "file_start_utc": datetime.fromtimestamp(wall_ns / 1e9, tz=UTC).isoformat(),
        "previous_file": previous_file,
        "driver": json.dumps(cfg.driver, sort_keys=True, default=str),
        "counter_names": json.dumps(list(cfg.counter_names)),
        "run_config_path": cfg.run_config_path,
        "controller_path": cfg.controller_path,
        "plant_path": cfg.plant_path,
        "logger_pid": str(os.getpid()),
        "python": sys.version.split()[0],
    }
    meta.update({str(k): str(v) for k, v in cfg.extra_metadata.items()})
    return meta


class McapLogFile:
    """One open MCAP log file with the three channels, attachments and run metadata.

    ``cfg`` gives the encoding only (``period_ns``, ``compression``, ``chunk_bytes``,
    ``overwrite``, ``hilrt_version``); ``run_meta`` is the ``hilrt.run`` record,
    ``attachments`` ``(name, media_type, data)`` triples, ``wall_ns`` their CLOCK_REALTIME
    time. The file exists and is fsync-ed (directory too) when the constructor returns.
    What it is given is kept in memory until :meth:`flush` writes it; :meth:`keep_room`
    keeps the room to finish the file reserved, so a full disk never leaves it unfinished.
    """

    def __init__(
        self,
        path: Path,
        cfg: LogConfig,
        run_meta: dict[str, str],
        attachments: list[tuple[str, str, bytes]],
        wall_ns: int,
    ) -> None:
        from mcap.writer import CompressionType

        require_codec(cfg.compression)
        comp = CompressionType[cfg.compression.upper()]
        self.compression = cfg.compression
        self.path = path
        # a time-named file is always new (O_EXCL): a concurrent run's name is never reused
        replace = cfg.overwrite and not cfg.directory_mode
        self.file = open(path, "wb" if replace else "xb", buffering=0)  # noqa: SIM115
        try:
            self._start(path, cfg, comp, run_meta, attachments, wall_ns)
        except BaseException:  # e.g. ENOSPC: no half-written file left behind
            self.file.close()
            path.unlink(missing_ok=True)
            raise

    def _start(self, path, cfg, comp, run_meta, attachments, wall_ns) -> None:
        from mcap.writer import Writer

        self.spool = _Spool()
        self.reserved_to = 0
        """File offset up to which blocks are reserved (0: none yet)."""
        self.can_reserve = True
        self.unsized = 0
        """Bytes given to the writer since its last flush, uncompressed (an upper bound)."""
        self.chunks = 0
        """Flushes so far: each adds at most one chunk index to the summary."""
        self.writer = Writer(self.spool, chunk_size=cfg.chunk_bytes, compression=comp)
        w = self.writer
        w.start(profile="", library=f"hilrt/{cfg.hilrt_version}")
        tick_schema = w.register_schema(ls.SCHEMA_NAME, "ros2msg", ls.ros2msg_text().encode())
        log_schema = w.register_schema(
            "foxglove.Log", "jsonschema", ls.schema_bytes(ls.FOXGLOVE_LOG_SCHEMA)
        )
        stats_schema = w.register_schema(
            ls.STATS_SCHEMA_NAME,
            "jsonschema",
            ls.schema_bytes(ls.stats_schema(cfg.counter_names)),
        )
        version = str(ls.SCHEMA_VERSION)
        self.tick_ch = w.register_channel(
            ls.TICK_TOPIC,
            "cdr",
            tick_schema,
            {
                "hilrt_schema_version": version,
                "record_size": str(ls.RECORD_SIZE),
                "period_ns": str(cfg.period_ns),
            },
        )
        self.event_ch = w.register_channel(
            ls.EVENTS_TOPIC, "json", log_schema, {"hilrt_schema_version": version}
        )
        self.stats_ch = w.register_channel(
            ls.STATS_TOPIC, "json", stats_schema, {"hilrt_schema_version": version}
        )
        for name, media, data in attachments:
            w.add_attachment(
                create_time=wall_ns, log_time=wall_ns, name=name, media_type=media, data=data
            )
        w.add_metadata(ls.RUN_METADATA_NAME, run_meta)
        self._write_out()
        self.keep_room()
        os.fsync(self.file.fileno())
        _fsync_dir(path.parent)
        self.scope_ch: int | None = None
        """``/hilrt/scope``, registered with its first capture (:meth:`write_scope`)."""
        self.ticks = 0
        """Tick messages written to this file."""
        self.first_tick: int | None = None
        self.last_tick: int | None = None

    def write_ticks(self, raw: np.ndarray, log_times: np.ndarray, ticks: np.ndarray) -> None:
        """One message per record: ``raw`` (n, RECORD_SIZE) uint8, ``log_times`` (n,) uint64
        UTC ns (log and publish time), ``ticks`` (n,) uint64 (sequence = tick mod 2^32).
        The room to finish the file is checked every :data:`TICK_SLICE` ticks
        (:meth:`keep_room`): on its ENOSPC the ticks added so far (:attr:`ticks`) are in."""
        add = self.writer.add_message
        ch = self.tick_ch
        data = raw.tobytes()
        size = ls.RECORD_SIZE
        hdr = ls.CDR_HEADER
        seqs = (ticks & np.uint64(0xFFFFFFFF)).tolist()
        per_tick = len(hdr) + size + MESSAGE_OVERHEAD_BYTES
        for i0 in range(0, len(ticks), TICK_SLICE):
            i1 = min(len(ticks), i0 + TICK_SLICE)
            for i, lt in enumerate(log_times[i0:i1].tolist(), i0):
                add(ch, lt, hdr + data[i * size : (i + 1) * size], lt, seqs[i])
            if self.first_tick is None:
                self.first_tick = int(ticks[0])
            self.last_tick = int(ticks[i1 - 1])
            self.ticks += i1 - i0
            self.unsized += (i1 - i0) * per_tick
            self.keep_room()

    def write_json(self, channel: int, log_time: int, obj: dict) -> None:
        """One JSON message on ``channel`` (``event_ch`` or ``stats_ch``), times UTC ns."""
        data = json.dumps(obj).encode()
        self.writer.add_message(channel, log_time, data, log_time)
        self.unsized += len(data) + MESSAGE_OVERHEAD_BYTES

    def write_scope(self, log_time: int, frame: dict) -> None:
        """One ``hilrt.ScopeFrame`` (JSON) on ``/hilrt/scope``; the channel is registered
        with the file's first capture, so files without captures have none."""
        if self.scope_ch is None:
            sid = self.writer.register_schema(
                ls.SCOPE_SCHEMA_NAME, "jsonschema", ls.schema_bytes(ls.SCOPE_SCHEMA)
            )
            self.scope_ch = self.writer.register_channel(
                ls.SCOPE_TOPIC, "json", sid, {"hilrt_schema_version": str(ls.SCHEMA_VERSION)}
            )
        self.write_json(self.scope_ch, log_time, frame)

    def write_event(
        self,
        log_time: int,
        *,
        level: int,
        message: str,
        name: str,
        event: str,
        code: int,
        iarg: int,
        farg: float,
    ) -> None:
        """One ``foxglove.Log`` message on ``/hilrt/events`` (``log_time`` UTC ns) carrying
        the raw event record (``farg`` null when not finite)."""
        obj = {
            "timestamp": {"sec": log_time // 1_000_000_000, "nsec": log_time % 1_000_000_000},
            "level": level,
            "message": message,
            "name": name,
            "file": "",
            "line": 0,
            "event": event,
            "code": int(code),
            "iarg": int(iarg),
            "farg": float(farg) if np.isfinite(farg) else None,
        }
        self.write_json(self.event_ch, log_time, obj)

    def flush(self) -> None:
        """Close the current chunk, write it out and fsync: durable up to here. OSError
        ENOSPC when the disk is full: what was not written stays in memory (:meth:`close`)."""
        self.writer.flush()
        self.unsized = 0
        self.chunks += 1
        self._write_out()
        os.fsync(self.file.fileno())
        self.keep_room()

    def size(self) -> int:
        """Bytes of the file so far (written, or in memory to be written)."""
        return self.spool.tell()

    def keep_room(self) -> None:
        """Reserve the blocks finishing the file needs, and :data:`RESERVE_STEP_BYTES` more.
        OSError ENOSPC when they cannot be had: the room reserved before still holds what
        is in memory and the summary (stop adding and :meth:`close`)."""
        if not self.can_reserve:
            return
        sp = self.spool
        need = (
            sp.tell()
            + self.unsized
            + SUMMARY_BASE_BYTES
            + SUMMARY_BYTES_PER_CHUNK * (self.chunks + 1)
        )
        if need <= self.reserved_to:
            return
        target = need + RESERVE_STEP_BYTES
        start = max(self.reserved_to, sp.start)
        try:
            _fallocate(self.file.fileno(), _FALLOC_FL_KEEP_SIZE, start, target - start)
        except OSError as exc:
            if exc.errno not in (errno.EOPNOTSUPP, errno.ENOSYS):
                raise
            self.can_reserve = False  # this filesystem cannot reserve: writes only
        else:
            self.reserved_to = target

    def close(self, summary_meta: dict[str, str]) -> None:
        """Write the ``hilrt.file_summary`` metadata, summary and footer (into the reserved
        room: no new reservation); fsync; release the room left beyond the end; close."""
        try:
            self.writer.add_metadata("hilrt.file_summary", summary_meta)
            self.writer.finish()
            self._write_out()
            os.fsync(self.file.fileno())
            if self.reserved_to > self.spool.start:
                os.ftruncate(self.file.fileno(), self.spool.start)  # frees blocks beyond it
        finally:
            self.file.close()

    def _write_out(self) -> None:
        """Write the spooled bytes to the file; OSError (ENOSPC) leaves the rest spooled."""
        sp = self.spool
        view = memoryview(sp.pending)
        done = 0
        try:
            while done < len(view):
                done += self.file.write(view[done:])
        finally:
            view.release()
            del sp.pending[:done]
            sp.start += done


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
