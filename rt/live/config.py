"""What the live server needs (picklable: it crosses to the live process)."""

from __future__ import annotations

from dataclasses import dataclass, field

from hilrt.rt.formats.runconfig import LIVE_DEFAULT_HOST as DEFAULT_HOST
from hilrt.rt.formats.runconfig import LIVE_DEFAULT_ORIGINS, is_loopback
from hilrt.rt.formats.runconfig import LIVE_DEFAULT_PORT as DEFAULT_PORT
from hilrt.rt.live import decimate

__all__ = ["DEFAULT_HOST", "DEFAULT_PORT", "LiveConfig", "is_loopback"]


@dataclass
class LiveConfig:
    """Live server settings. ``port`` 0 picks a free port (tests)."""

    period_ns: int
    host: str = DEFAULT_HOST
    port: int = DEFAULT_PORT
    rate_hz: int = decimate.RATE_DEFAULT_HZ
    allow_remote: bool = False
    """binding to a non-loopback address must be asked for explicitly"""
    remote_control: bool = False
    """on a non-loopback bind: clients may set parameters and call services"""
    hold_to_run: bool = False
    """arming from a client needs its ``heartbeat`` calls; > heartbeat_timeout_s without: disarm"""
    heartbeat_timeout_s: float = 0.5
    signals: tuple[str, ...] = decimate.DEFAULT_SIGNALS
    name: str = "hilrt"
    message_backlog: int = 1024
    """outgoing messages buffered per client; the oldest data message is dropped past it"""
    ack_timeout_s: float = 1.0
    """how long a set or call waits for the loop's acknowledgement"""
    client_rate_hz: float = 50.0
    """sets + calls per second one client may make (more are refused as too fast)"""
    allowed_origins: tuple[str, ...] = LIVE_DEFAULT_ORIGINS
    """browser ``Origin`` values whose handshake is accepted (none carried: accepted)"""
    token: str = ""
    """the run's credential: only a client presenting it may command ("" : every client)"""
    tls_cert: bytes | None = None
    tls_key: bytes | None = None
    info: dict[str, str] = field(default_factory=dict)
    """read-only facts to publish: controller.name, controller.margins, driver"""
    controller_path: str = ""
    """the run's controller file: its margins are re-read after the loop reloads it"""
    event_types: dict = field(default_factory=dict)
    """the loop's own event codes (code -> logschema.EventType), as the logger gets them"""
    fault_names: dict[int, str] = field(default_factory=dict)
    counter_names: tuple[str, ...] = ()
    """the tick ring's user counters, by index (the ``counters`` of ``/hilrt/stats``)"""
    stats_interval_s: float = 1.0

    @property
    def read_only(self) -> bool:
        """Clients may only watch (a non-loopback bind without remote_control)."""
        return not is_loopback(self.host) and not self.remote_control
