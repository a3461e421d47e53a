"""The live server: Foxglove WebSocket protocol (:mod:`~hilrt.rt.live.wsserver`) over the ticks.

Runs in a non-real-time process (never the loop's): its host feeds it tick
batches (:meth:`LiveServer.feed_ticks`) and events, and calls :meth:`LiveServer.poll`
between batches. The protocol server's thread serves the sockets; a slow client loses its
oldest data messages (``LiveConfig.message_backlog`` per client, counted) and nothing else.
Who may connect and command: a handshake with an ``Origin`` not in
``LiveConfig.allowed_origins`` is refused (HTTP 403, an event); a client that did not
present the run's token may watch everything but each set or call is refused (an event).

Channels (JSON; the schemas are :data:`SCHEMAS`): ``/hilrt/live/tick`` (min/max/last
envelope per interval, ``seq`` counts messages so a client sees its own drops),
``/hilrt/events`` (``foxglove.Log``, as in the MCAP file), ``/hilrt/stats`` (as in
the file, when the host has them), ``/hilrt/live/state`` (loop state, counters),
``/hilrt/scope`` (one full-rate frame per capture), ``/hilrt/live/clients``
(per-client subscriptions and messages sent, once per second).

Parameters (the Parameters panel) and services (JSON) are in docs/live-view.md.
Loop parameters and arm/disarm/reset/reload go to the loop through the command
mailbox and wait for its acknowledgement; the value returned is the one applied.
Every accepted or refused set or call is an event naming the client.

Size: one class per protocol role would split the state the listener callbacks share (the
client table, parameter registry, pending mailbox acks and the scope); the pure parts —
decimation, scope trigger, parameters, mailbox — are modules of their own.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from hilrt.rt.core import supervisor as sv
from hilrt.rt.formats import logschema as ls
from hilrt.rt.live import decimate
from hilrt.rt.live import mailbox as mb
from hilrt.rt.live import params as pr
from hilrt.rt.live import scope as sc
from hilrt.rt.live.config import LiveConfig
from hilrt.rt.live.decimate import EnvelopeDecimator
from hilrt.rt.live.wsserver import (
    STATUS_WARNING,
    ChannelSpec,
    Client,
    FoxgloveServer,
    Policy,
    ServiceError,
    ServiceSpec,
)

TICK_TOPIC = "/hilrt/live/tick"
STATE_TOPIC = "/hilrt/live/state"
CLIENTS_TOPIC = "/hilrt/live/clients"
SCOPE_TOPIC = ls.SCOPE_TOPIC

SCHEMAS: dict[str, tuple[str, dict]] = {
    TICK_TOPIC: (
        "hilrt.LiveTick",
        {
            "type": "object",
            "title": "min/max/last of each signal over one decimation interval",
            "properties": {
                "timestamp": {"type": "object"},
                "seq": {"type": "integer"},
                "tick": {"type": "integer"},
                "n": {"type": "integer"},
                "min": decimate.envelope_schema(),
                "max": decimate.envelope_schema(),
                "last": decimate.envelope_schema(),
                "mode": {"type": "integer"},
                "overruns": {"type": "integer"},
                "fault_code": {"type": "integer"},
                "saturated_mask": {"type": "integer"},
            },
        },
    ),
    STATE_TOPIC: (
        "hilrt.LiveState",
        {
            "type": "object",
            "properties": {
                "state": {"type": "string"},
                "armed_by": {"type": ["integer", "null"]},
                "ticks": {"type": "integer"},
                "overruns": {"type": "integer"},
                "scope": {"type": "string"},
                "captures": {"type": "integer"},
                "read_only": {"type": "boolean"},
                "params": {
                    "type": "object",
                    "properties": {k: {} for k in pr.LOOP_TARGETS},
                },
            },
        },
    ),
    CLIENTS_TOPIC: (
        "hilrt.LiveClients",
        {
            "type": "object",
            "properties": {
                "clients": {
                    "type": "array",
                    "items": {
                        "type": "object",
                        "properties": {
                            "id": {"type": "integer"},
                            "address": {"type": "string"},
                            "origin": {"type": ["string", "null"]},
                            "token": {"type": "boolean"},
                            "connected": {"type": "boolean"},
                            "subscriptions": {"type": "array", "items": {"type": "string"}},
                            "messages_offered": {"type": "integer"},
                            "messages_dropped": {"type": "integer"},
                        },
                    },
                },
                "messages_dropped": {"type": "integer"},
                "live_messages": {"type": "integer"},
                "tap_lost": {"type": "integer"},
            },
        },
    ),
    SCOPE_TOPIC: (ls.SCOPE_SCHEMA_NAME, ls.SCOPE_SCHEMA),
    ls.STATS_TOPIC: ("hilrt.Stats", ls.STATS_SCHEMA),
}

SERVICES: dict[str, dict] = {
    "arm": {"type": "object", "properties": {}},
    "disarm": {"type": "object", "properties": {}},
    "reset_fault": {"type": "object", "properties": {}},
    "reload_controller": {
        "type": "object",
        "properties": {"path": {"type": "string"}},
        "required": ["path"],
    },
    "capture": {
        "type": "object",
        "properties": {
            "arm": {"type": "boolean"},
            "force": {"type": "boolean"},
            **{k: {} for k in sc.TriggerSettings().as_dict()},
        },
    },
    "mark": {"type": "object", "properties": {"text": {"type": "string"}}, "required": ["text"]},
    "set": {"type": "object", "properties": {"name": {"type": "string"}, "value": {}}},
    "heartbeat": {"type": "object", "properties": {}},
}
_COMMAND_RESPONSE = {
    "type": "object",
    "properties": {
        "ok": {"type": "boolean"},
        "service": {"type": "string"},
        "state": {"type": "string"},
        "note": {"type": "string"},
        "path": {"type": "string"},
    },
}
RESPONSES: dict[str, dict] = {
    **{k: _COMMAND_RESPONSE for k in ("arm", "disarm", "reset_fault", "reload_controller")},
    "capture": {
        "type": "object",
        "properties": {
            "ok": {"type": "boolean"},
            "state": {"type": "string"},
            "settings": {"type": "object"},
        },
    },
    "mark": {
        "type": "object",
        "properties": {"ok": {"type": "boolean"}, "text": {"type": "string"}},
    },
    "set": {"type": "object", "properties": {"name": {"type": "string"}, "applied": {}}},
    "heartbeat": {"type": "object", "properties": {"ok": {"type": "boolean"}}},
}
"""Response schema of each service (JSON)."""
_OPS = {
    "arm": mb.OP_ARM,
    "disarm": mb.OP_DISARM,
    "reset_fault": mb.OP_RESET_FAULT,
    "reload_controller": mb.OP_RELOAD,
}
try:  # 10-15x faster than json for the tick channel's ~80 floats a message (same values)
    import orjson

    def encode_json(obj: Any) -> bytes:
        """Compact JSON; NaN as null; numpy float arrays as lists (exact shortest repr)."""
        return orjson.dumps(obj, option=orjson.OPT_SERIALIZE_NUMPY)

    NUMPY_JSON = True
except ImportError:  # pragma: no cover - orjson is optional

    def encode_json(obj: Any) -> bytes:
        """Compact JSON (the caller has turned NaN into None and arrays into lists)."""
        return json.dumps(obj, separators=(",", ":")).encode()

    NUMPY_JSON = False
NO_TOKEN = (
    "this client holds no token: it may watch but not command (connect with ?token=TOKEN, "
    "the run's token file in its runtime folder; docs/live-view.md)"
)
MARK_MAX_CHARS = 1000
"""Longest ``mark`` text accepted (after escaping control characters)."""


class _LoggedRefusal(pr.RefusedError):
    """A refusal already written as an event (a set: not logged again by its call)."""


def state_name(code: int) -> str:
    """The supervisor state's name (the code as text when unknown)."""
    names = sv.STATE_NAMES
    return names[code] if 0 <= code < len(names) else str(code)


def mark_text(text: Any) -> str:
    """A bookmark text as logged: control characters (NUL, ESC, newlines) escaped as
    ``\\xNN``/``\\uNNNN``; RefusedError when not a non-empty string or too long."""
    if not isinstance(text, str) or not text.strip():
        raise pr.RefusedError("mark: text must be a non-empty string")
    out = "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)
    if len(out) > MARK_MAX_CHARS:
        raise pr.RefusedError(f"mark: text longer than {MARK_MAX_CHARS} characters")
    return out


class Sink:
    """Where the host keeps what the server produces beyond the sockets (the MCAP log)."""

    def event(self, log_time_ns: int, level: int, text: str, name: str) -> None:
        """One event (foxglove.Log level) naming its origin."""

    def scope(self, log_time_ns: int, frame: dict) -> None:
        """One scope frame (``hilrt.ScopeFrame``) for ``/hilrt/scope``."""


class LiveServer:
    """The Foxglove server, the decimator, the scope and the parameter table."""

    def __init__(
        self,
        cfg: LiveConfig,
        mailbox: mb.Mailbox | None = None,
        sink: Sink | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.cfg = cfg
        self.mailbox = mailbox
        self.sink = sink or Sink()
        self.clock = clock
        self.registry = pr.Registry()
        self.registry.values["live.rate_hz"] = cfg.rate_hz
        for k, v in cfg.info.items():
            if k in self.registry.values:
                self.registry.values[k] = v
        self.decimator = EnvelopeDecimator(cfg.period_ns, cfg.rate_hz, cfg.signals)
        self.scope = sc.Scope(cfg.period_ns)
        self.offset_ns = time.time_ns() - time.monotonic_ns()
        self._lock = threading.Lock()  # mailbox and registry: SDK callbacks come on its threads
        self._client_times: dict[int, list[float]] = {}
        self._gone: list[dict] = []
        """report rows of clients that disconnected"""
        self.seq = 0
        self.ticks_seen = 0
        self.last_mode: int | None = None
        self.armed_by: int | None = None
        self.last_heartbeat = 0.0
        self._next_clients = 0.0
        self.server: FoxgloveServer | None = None

    # ------------------------------------------------------------ lifecycle
    def start(self) -> int:
        """Start listening; the bound port (OSError when the port cannot be bound)."""
        channels = [
            ChannelSpec(t, name, json.dumps(schema)) for t, (name, schema) in SCHEMAS.items()
        ]
        channels.append(
            ChannelSpec(
                ls.EVENTS_TOPIC, "foxglove.Log", ls.schema_bytes(ls.FOXGLOVE_LOG_SCHEMA).decode()
            )
        )
        services = [
            ServiceSpec(name, json.dumps(req), json.dumps(RESPONSES[name]))
            for name, req in SERVICES.items()
        ]
        self.server = FoxgloveServer(
            name=self.cfg.name,
            host=self.cfg.host,
            port=self.cfg.port,
            channels=channels,
            services=services,
            listener=self,
            policy=Policy(tuple(self.cfg.allowed_origins), self.cfg.token),
            backlog=self.cfg.message_backlog,
            tls_cert=self.cfg.tls_cert,
            tls_key=self.cfg.tls_key,
            metadata={
                "hold_to_run": "true" if self.cfg.hold_to_run else "false",
                "heartbeat_timeout_s": f"{self.cfg.heartbeat_timeout_s:g}",
            },
        )
        return self.server.start()

    def stop(self) -> None:
        if self.server is not None:
            self.server.stop()
            self.server = None

    # ------------------------------------------------------------ data path
    def _subscribed(self, topic: str) -> bool:
        """Some client is subscribed to ``topic`` (nothing to encode otherwise)."""
        return self.server is not None and self.server.has_subscribers(topic)

    def _log(self, topic: str, obj: dict, log_time_ns: int, only: Client | None = None) -> None:
        if self._subscribed(topic):
            assert self.server is not None
            self.server.log(topic, encode_json(obj), log_time_ns, only)

    def feed_ticks(self, st: np.ndarray) -> int:
        """Add a batch of tick records (TICK_DTYPE, tick order); messages published."""
        if len(st) == 0:
            return 0
        self.ticks_seen += len(st)
        sent = 0
        env = None
        if self._subscribed(TICK_TOPIC):
            env = self.decimator.feed(st)
        else:  # nobody watches: no envelope (a new subscriber starts a fresh interval)
            self.decimator.reset()
        if env is not None:
            split = self.decimator.views if NUMPY_JSON else self.decimator.split
            lo, hi, last = (split(a) for a in (env.lo, env.hi, env.last))
            for j in range(len(env)):
                self.seq += 1
                t = int(env.t_ns[j]) + self.offset_ns
                obj = {
                    "timestamp": {"sec": t // 1_000_000_000, "nsec": t % 1_000_000_000},
                    "seq": self.seq,
                    "tick": int(env.tick[j]),
                    "n": int(env.n[j]),
                    "min": lo[j],
                    "max": hi[j],
                    "last": last[j],
                    "mode": int(env.mode[j]),
                    "overruns": int(env.overruns[j]),
                    "fault_code": int(env.fault_code[j]),
                    "saturated_mask": int(env.saturated_mask[j]),
                }
                self._log(TICK_TOPIC, obj, t)
                sent += 1
        state = int(st["supervisor_state"][-1])
        v = self.registry.values
        v["counters.ticks"] = self.ticks_seen
        v["counters.overruns"] = int(st["overruns"][-1])
        if state != self.last_mode:
            self.last_mode = state
            v["state"] = state_name(state)
            self.publish_state()
        with self._lock:
            caps = self.scope.feed(st, time.monotonic_ns())
        for c in caps:
            frame = sc.frame_message(c, self.cfg.period_ns, self.offset_ns)
            lt = int(c.ticks["t_ns"][0]) + self.offset_ns
            self._log(SCOPE_TOPIC, frame, lt)
            self.sink.scope(lt, frame)
            self.event(
                ls.LEVEL_INFO,
                f"scope capture: {len(c.ticks)} ticks from {int(c.ticks['tick'][0])}, "
                f"trigger at tick {c.trigger_tick} ({c.reason})",
                "hilrt.live",
            )
            sent += 1
        v["scope.state"] = self.scope.state
        v["scope.captures"] = self.scope.captures
        return sent

    def feed_event(self, log_time_ns: int, obj: dict) -> None:
        """Republish one ``/hilrt/events`` message (foxglove.Log) from the host."""
        self._log(ls.EVENTS_TOPIC, obj, log_time_ns)

    def feed_stats(self, obj: dict) -> None:
        self._log(ls.STATS_TOPIC, obj, time.time_ns())

    def event(self, level: int, text: str, name: str) -> None:
        """An event of the live server itself: to the sink (the log) and to clients."""
        now = time.time_ns()
        self.sink.event(now, level, text, name)
        obj = {
            "timestamp": {"sec": now // 1_000_000_000, "nsec": now % 1_000_000_000},
            "level": level,
            "message": text,
            "name": name,
            "file": "",
            "line": 0,
        }
        self._log(ls.EVENTS_TOPIC, obj, now)

    def controller_reloaded(self) -> None:
        """The loop reloaded the controller file: publish that file's margins (read again
        here; unchanged, with a warning, when it no longer reads)."""
        from hilrt.rt.formats.controller_meta import controller_metadata
        from hilrt.rt.formats.ssfile import load_controller

        path = self.cfg.controller_path
        if not path:
            return
        try:
            meta = controller_metadata(load_controller(path))
        except Exception as exc:  # the live view must outlive any file problem
            self.event(ls.LEVEL_WARNING, f"controller.margins not refreshed: {exc}", "hilrt.live")
            return
        self.registry.values["controller.margins"] = meta.get("controller_margins", "")

    def publish_state(self, only: Client | None = None) -> None:
        """The state message to every subscriber (or only to ``only``, a new one)."""
        v = self.registry.values
        obj = {
            "state": v["state"],
            "armed_by": self.armed_by,
            "ticks": self.ticks_seen,
            "overruns": v["counters.overruns"],
            "scope": self.scope.state,
            "captures": self.scope.captures,
            "read_only": self.cfg.read_only,
            "params": {k: v[k] for k in pr.LOOP_TARGETS},
        }
        self._log(STATE_TOPIC, obj, time.time_ns(), only)

    def poll(self) -> None:
        """Periodic work (from the host's loop): hold-to-run, client statistics."""
        now = self.clock()
        if (
            self.cfg.hold_to_run
            and self.armed_by is not None
            and now - self.last_heartbeat > self.cfg.heartbeat_timeout_s
        ):
            who = self.armed_by
            self.armed_by = None
            try:
                self._loop_command(mb.OP_DISARM, 0, 0.0, who, "")
                self.event(
                    ls.LEVEL_WARNING,
                    f"client {who}: heartbeat lost > {self.cfg.heartbeat_timeout_s:g} s: disarmed",
                    "hilrt.live",
                )
            except pr.RefusedError as exc:
                self.event(ls.LEVEL_ERROR, f"hold-to-run disarm failed: {exc}", "hilrt.live")
        if now >= self._next_clients:
            self._next_clients = now + 1.0
            self.publish_clients()

    def client_report(self) -> dict:
        """Per client (connected or gone): address, origin, token held, subscriptions, data
        messages offered and dropped from its full queue (both exact); the totals."""
        live = [] if self.server is None else list(self.server.clients.values())
        rows = sorted(self._gone + [_client_row(c, True) for c in live], key=lambda r: r["id"])
        return {
            "clients": rows,
            "messages_dropped": sum(r["messages_dropped"] for r in rows),
            "live_messages": self.seq,
            "tap_lost": self.registry.values["counters.tap_lost"],
        }

    def publish_clients(self) -> None:
        report = self.client_report()
        self.registry.values["counters.messages_dropped"] = report["messages_dropped"]
        self._log(CLIENTS_TOPIC, report, time.time_ns())

    # ------------------------------------------------------------ protocol listener
    def on_handshake_refused(self, address: str, origin: str, reason: str) -> None:
        self.event(
            ls.LEVEL_WARNING,
            f"connection from {address} refused: {reason}: origin {origin}",
            "hilrt.live",
        )

    def on_connect(self, client: Client) -> None:
        self.event(ls.LEVEL_INFO, f"{client.describe()}: connected", "hilrt.live")

    def on_disconnect(self, client: Client) -> None:
        self._gone.append(_client_row(client, False))
        self.event(
            ls.LEVEL_INFO,
            f"{client.describe()}: disconnected ({client.offered} messages offered, "
            f"{client.dropped} dropped from its full queue)",
            "hilrt.live",
        )

    def on_subscribe(self, client: Client, topic: str) -> None:
        if topic == STATE_TOPIC:
            self.publish_state(only=client)

    def on_unsubscribe(self, client: Client, topic: str) -> None:
        pass

    def on_get_parameters(self, client: Client, names: list[str]) -> list[dict]:
        names = names or list(self.registry.specs)
        return [self._param(n) for n in names if n in self.registry.specs]

    def on_set_parameters(self, client: Client, params: list[dict]) -> list[dict]:
        out = []
        for p in params:
            name = p.get("name") if isinstance(p, dict) else None
            if not isinstance(name, str):
                continue
            try:
                self.set_parameter(client, name, p.get("value"))
            except pr.RefusedError as exc:
                if self.server is not None:
                    self.server.send_status(
                        client, STATUS_WARNING, f"refused: {exc}", f"refused-{name}"
                    )
            if name in self.registry.specs:
                out.append(self._param(name))
        return out

    def on_service_call(self, client: Client, service: str, payload: bytes) -> bytes:
        try:
            req = json.loads(payload or b"{}")
        except (ValueError, UnicodeDecodeError):
            self.event(
                ls.LEVEL_WARNING,
                f"{client.describe()}: {service} refused: request is not JSON",
                f"client {client.id}",
            )
            raise ServiceError(f"{service}: the request is not JSON") from None
        try:
            return json.dumps(self.call(client, service, req)).encode()
        except pr.RefusedError as exc:
            raise ServiceError(str(exc)) from None

    def _param(self, name: str) -> dict:
        spec = self.registry.specs[name]
        v = self.registry.values[name]
        if spec.kind == "float":
            return {"name": name, "value": float(v), "type": "float64"}
        return {"name": name, "value": v}

    # ------------------------------------------------------------ commands
    def _rate_check(self, client: int, now: float) -> None:
        times = self._client_times.setdefault(client, [])
        times[:] = [t for t in times if now - t < 1.0]
        if len(times) >= self.cfg.client_rate_hz:
            raise pr.RefusedError(f"too fast: more than {self.cfg.client_rate_hz:g} commands/s")
        times.append(now)

    def _writable(self, client: Client) -> None:
        if self.cfg.read_only:
            raise pr.RefusedError("read-only: remote control is off (live.remote_control)")
        if not client.authorized:
            raise pr.RefusedError(NO_TOKEN)

    def set_parameter(self, client: Client, name: str, value: Any) -> Any:
        """Check and apply one set; the value applied. RefusedError (logged once) otherwise."""
        who = f"client {client.id}"
        try:
            with self._lock:
                self._writable(client)
                now = self.clock()
                self._rate_check(client.id, now)
                v = self.registry.check(name, value, now)
                spec = self.registry.specs[name]
                if spec.where == "loop":
                    target = pr.LOOP_TARGETS.index(name)
                    x = self._loop_command_locked(
                        mb.OP_SET, target, pr.loop_value(spec, v), client.id, ""
                    )
                    applied = pr.from_loop_value(spec, x)
                else:
                    applied = self._apply_server(name, v)
                self.registry.accepted(name, applied, self.clock())  # the interval runs from here
        except pr.RefusedError as exc:
            self.event(
                ls.LEVEL_WARNING,
                f"{client.describe()}: set {name} = {value!r} refused: {exc}",
                who,
            )
            raise _LoggedRefusal(str(exc)) from None
        self.event(ls.LEVEL_INFO, f"{client.describe()}: set {name} = {applied!r} (applied)", who)
        if spec.where == "loop":
            self.publish_state()
        return applied

    def _apply_server(self, name: str, v: Any) -> Any:
        if name == "live.rate_hz":
            try:
                self.decimator.set_rate(v)
            except ValueError as exc:
                raise pr.RefusedError(f"{name}: {exc}") from None
            return v
        key = name.split(".", 1)[1]
        new = replace(self.scope.settings, **{key: v})
        try:
            self.scope.configure(new)
        except ValueError as exc:
            raise pr.RefusedError(f"{name}: {exc}") from None
        return v

    def _loop_command(self, op: int, target: int, value: float, client: int, text: str) -> float:
        with self._lock:
            return self._loop_command_locked(op, target, value, client, text)

    def _loop_command_locked(
        self, op: int, target: int, value: float, client: int, text: str
    ) -> float:
        if self.mailbox is None:
            raise pr.RefusedError("no loop attached (nothing to command)")
        try:
            seq = self.mailbox.submit(op, target, value, client, text)
        except mb.MailboxFullError as exc:
            raise pr.RefusedError(str(exc)) from None
        except ValueError as exc:
            raise pr.RefusedError(str(exc)) from None
        deadline = time.monotonic() + self.cfg.ack_timeout_s
        while time.monotonic() < deadline:
            for s, status, reason, applied in self.mailbox.take_acks():
                if s == seq:
                    if status != mb.ACK_APPLIED:
                        raise pr.RefusedError(f"loop refused: {mb.REASON_TEXT.get(reason, reason)}")
                    return applied
            time.sleep(0.0005)
        raise pr.RefusedError(f"no answer from the loop within {self.cfg.ack_timeout_s:g} s")

    def call(self, client: Client, service: str, request: Any) -> dict:
        """One service call (already decoded JSON); the response object. RefusedError otherwise
        (each refusal is one event naming the client, its address, origin and token)."""
        who = f"client {client.id}"
        try:
            resp = self._call(client, service, request)
        except _LoggedRefusal:
            raise
        except pr.RefusedError as exc:
            self.event(ls.LEVEL_WARNING, f"{client.describe()}: {service} refused: {exc}", who)
            raise
        if service not in ("heartbeat", "set", "mark"):
            self.event(ls.LEVEL_INFO, f"{client.describe()}: {service} {json.dumps(resp)}", who)
        return resp

    def _call(self, client: Client, service: str, req: Any) -> dict:
        if not isinstance(req, dict):
            raise pr.RefusedError(f"{service}: the request must be a JSON object")
        if service not in SERVICES:
            raise pr.RefusedError(f"unknown service {service!r}")
        extra = sorted(set(req) - set(SERVICES[service]["properties"]))
        if extra:
            raise pr.RefusedError(f"{service}: unknown field(s) {', '.join(extra)}")
        self._writable(client)
        if service == "set":
            if not isinstance(req.get("name"), str) or "value" not in req:
                raise pr.RefusedError("set: needs {name: string, value}")
            applied = self.set_parameter(client, req["name"], req["value"])
            return {"name": req["name"], "applied": applied}
        now = self.clock()
        if service == "heartbeat":
            self.last_heartbeat = now
            return {"ok": True}
        with self._lock:
            self._rate_check(client.id, now)
        if service == "mark":
            text = mark_text(req.get("text"))
            self.event(ls.LEVEL_INFO, f"mark: {text}", f"client {client.id}")
            return {"ok": True, "text": text}
        if service == "capture":
            return self._capture(req)
        state = self.registry.values["state"]
        if service == "arm" and state == "ACTIVE":
            return {"ok": True, "service": service, "state": state, "note": "already ACTIVE"}
        if service == "reset_fault" and state != "FAULT":
            return {"ok": True, "service": service, "state": state, "note": "nothing to reset"}
        text = ""
        if service == "reload_controller":
            text = req.get("path")
            if not isinstance(text, str) or not text:
                raise pr.RefusedError("reload_controller: path must be a non-empty string")
            if not self.cfg.controller_path:
                raise pr.RefusedError("reload_controller: this run has no controller file")
            if Path(text).resolve() != Path(self.cfg.controller_path).resolve():
                raise pr.RefusedError(
                    f"reload_controller: {text} is not this run's controller file "
                    f"({self.cfg.controller_path}); only that file can be reloaded"
                )
        if service == "arm" and self.cfg.hold_to_run:
            self.last_heartbeat = now
        applied = self._loop_command(_OPS[service], 0, 0.0, client.id, text)
        if service == "arm":
            self.armed_by = client.id
        elif service == "disarm":
            self.armed_by = None
        resp: dict[str, Any] = {"ok": True, "service": service}
        if service == "reload_controller":
            resp["path"] = text
        else:
            resp["state"] = state_name(int(applied))
        return resp

    def _capture(self, req: dict) -> dict:
        fields = {k: req[k] for k in req if k not in ("arm", "force")}
        for k, val in fields.items():
            spec = self.registry.specs[f"scope.{k}"]
            fields[k] = pr.typed(spec, val)
            if (
                spec.kind == "float"
                and spec.minimum is not None
                and not (spec.minimum <= fields[k] <= spec.maximum)
            ):
                raise pr.RefusedError(
                    f"scope.{k}: {fields[k]!r} outside {spec.minimum:g}..{spec.maximum:g}"
                )
        for k in ("arm", "force"):
            if k in req and not isinstance(req[k], bool):
                raise pr.RefusedError(f"capture: {k} must be true or false")
        with self._lock:
            new = replace(self.scope.settings, **fields)
            try:
                if fields:
                    self.scope.configure(new)
            except ValueError as exc:
                raise pr.RefusedError(f"capture: {exc}") from None
            for k, val in fields.items():
                self.registry.values[f"scope.{k}"] = val
            if req.get("arm", True):
                self.scope.arm(time.monotonic_ns())
            if req.get("force", False):
                if not self.scope.armed:
                    self.scope.arm(time.monotonic_ns())
                self.scope.force()
        return {"ok": True, "state": self.scope.state, "settings": self.scope.settings.as_dict()}


def _client_row(c: Client, connected: bool) -> dict:
    return {
        "id": c.id,
        "address": c.address,
        "origin": c.origin,
        "token": c.authorized,
        "connected": connected,
        "subscriptions": sorted(set(c.subscriptions.values())),
        "messages_offered": c.offered,
        "messages_dropped": c.dropped,
    }
