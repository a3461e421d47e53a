"""What the logger process is told: :class:`LogConfig`, validated before anything starts."""

from __future__ import annotations

import os
import socket
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hilrt.rt.errors import InputError
from hilrt.rt.formats import logschema as ls
from hilrt.rt.log.mcapfile import require_codec
from hilrt.rt.paths import hilrt_version

DISK_POLICIES = ("stop_logging", "stop_loop")


@dataclass
class LogConfig:
    """What the logger needs; everything must be picklable (it crosses to the spawned process).

    ``output``: a ``.mcap`` file path, or a directory (existing, or given with a
    trailing ``/``) in which files are named by their UTC start time,
    ``hilrt-YYYYmmddTHHMMSSZ.mcap``. Rotation needs a directory.
    """

    output: str
    period_ns: int
    run_config_yaml: str = ""
    controller_yaml: str = ""
    plant_yaml: str | None = None
    run_config_path: str = ""
    controller_path: str = ""
    plant_path: str = ""
    driver: dict[str, Any] = field(default_factory=dict)
    hilrt_version: str = field(default_factory=hilrt_version)
    host: str = field(default_factory=socket.gethostname)
    extra_metadata: dict[str, str] = field(default_factory=dict)
    counter_names: tuple[str, ...] = ()
    """Names of the int64 counters in :attr:`LogHandle.counters` (reported in stats)."""
    extra_event_types: dict[int, ls.EventType] = field(default_factory=dict)
    fault_names: dict[int, str] = field(default_factory=dict)
    """Names of loop fault codes (> LOOP_FAULT_BASE) for event messages."""
    rotate_s: float | None = None
    rotate_bytes: int | None = None
    flush_interval_s: float = 1.0
    stats_interval_s: float = 1.0
    min_free_bytes: int = 0
    """Disk guard threshold on the log filesystem, bytes (0: off)."""
    disk_policy: str = "stop_loop"
    compression: str = "zstd"
    """Chunk compression, one of ``mcapfile.COMPRESSIONS``; its codec package must be importable."""
    chunk_bytes: int = 8 * 1024 * 1024
    """Upper bound of an uncompressed chunk; chunks are normally closed by the flush timer."""
    overwrite: bool = False
    poll_interval_s: float = 0.005
    heartbeat_timeout_s: float = 1.0
    status_line: bool = False
    """Write the live one-line status (rate, worst latency, overruns, saturations, drops) to
    stderr once per stats interval — from this process, never from the loop's."""
    node_name: str = "hilrt"
    systemd_watchdog: bool = True
    """Pet systemd's watchdog from the logger while the loop's heartbeat advances
    (``hilrt.rt.core.sdnotify.HeartbeatWatchdog``; a no-op outside systemd)."""

    def validate(self) -> None:
        """InputError for settings that cannot work (before anything starts)."""
        src = "log config"
        if self.period_ns <= 0:
            raise InputError(src, "period_ns", f"must be > 0, got {self.period_ns}")
        if self.disk_policy not in DISK_POLICIES:
            raise InputError(src, "disk_policy", f"must be one of {DISK_POLICIES}")
        require_codec(self.compression)
        for name in ("rotate_s", "rotate_bytes"):
            v = getattr(self, name)
            if v is not None and v <= 0:
                raise InputError(src, name, f"must be > 0, got {v}")
        for name in ("flush_interval_s", "stats_interval_s", "poll_interval_s"):
            if not getattr(self, name) > 0:
                raise InputError(src, name, "must be > 0")
        if (self.rotate_s or self.rotate_bytes) and not self.directory_mode:
            raise InputError(self.output, "output", "log rotation needs a directory")

    @property
    def directory_mode(self) -> bool:
        """True when files are created (and rotated) inside the ``output`` directory."""
        return self.output.endswith(("/", os.sep)) or Path(self.output).is_dir()
