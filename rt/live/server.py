"""The live server: Foxglove WebSocket protocol (``foxglove-sdk``) over the tick stream.

Runs in a non-real-time process (never the loop's): its host feeds it tick
batches (:meth:`LiveServer.feed_ticks`) and events, and calls :meth:`LiveServer.poll`
between batches. The SDK's own threads serve the sockets; a slow client loses its
oldest data messages (``LiveConfig.message_backlog`` per client) and nothing else.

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

Size: one class per protocol role would split the state the SDK callbacks share (the
client table, parameter registry, pending mailbox acks and the scope); the pure parts —
decimation, scope trigger, parameters, mailbox — are modules of their own.
"""

from __future__ import annotations

import json
import logging
import re
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from hilrt.rt.core import supervisor as sv
from hilrt.rt.formats import logschema as ls
from hilrt.rt.live import mailbox as mb
from hilrt.rt.live import params as pr
from hilrt.rt.live import scope as sc
from hilrt.rt.live.config import LiveConfig
from hilrt.rt.live.decimate import EnvelopeDecimator

TICK_TOPIC = "/hilrt/live/tick"
STATE_TOPIC = "/hilrt/live/state"
CLIENTS_TOPIC = "/hilrt/live/clients"
SCOPE_TOPIC = ls.SCOPE_TOPIC
SUBPROTOCOL = "foxglove.sdk.v1"
"""The only WebSocket subprotocol foxglove-sdk 0.30 accepts (``foxglove.websocket.v1``
under its new name; a client offering only the old name gets HTTP 400)."""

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
                "min": {"type": "object"},
                "max": {"type": "object"},
                "last": {"type": "object"},
                "mode": {"type": "integer"},
                "overruns": {"type": "integer"},
                "fault_code": {"type": "integer"},
                "saturated_mask": {"type": "integer"},
            },
        },
    ),
    STATE_TOPIC: ("hilrt.LiveState", {"type": "object"}),
    CLIENTS_TOPIC: ("hilrt.LiveClients", {"type": "object"}),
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
_LOSSY_LOGGER = "foxglove.websocket.connected_client.send_lossy"
_ADDR = re.compile(r"client (\S+)")


class Sink:
    """Where the host keeps what the server produces beyond the sockets (the MCAP log)."""

    def event(self, log_time_ns: int, level: int, text: str, name: str) -> None:
        """One event (foxglove.Log level) naming its origin."""

    def scope(self, log_time_ns: int, frame: dict) -> None:
        """One scope frame (``hilrt.ScopeFrame``) for ``/hilrt/scope``."""


class _DropCounter(logging.Handler):
    """Counts the SDK's 'outbox for client ADDR full' reports per client address.

    They are the only drop signal foxglove-sdk 0.30 gives: its per-client sink drops the
    oldest queued data message and discards the count (``connected_client.rs``,
    ``Sink::log`` ignores ``send_data_lossy``'s ``SendLossyResult::SentLossy(dropped)``),
    and ``send_lossy.rs`` logs the report through a process-wide throttler of 30 s, so a
    report means "this client lost messages", never how many (docs/live-view.md)."""

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.by_addr: dict[str, int] = {}
        self.pending: list[str] = []
        """addresses reported since :meth:`take` (the SDK's thread appends)"""

    def emit(self, record: logging.LogRecord) -> None:
        m = _ADDR.search(record.getMessage())
        if m:
            self.by_addr[m.group(1)] = self.by_addr.get(m.group(1), 0) + 1
            self.pending.append(m.group(1))

    def take(self) -> list[str]:
        out, self.pending = self.pending, []
        return out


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
        self._subs: dict[int, set[str]] = {}
        self._sent: dict[int, int] = {}
        self.seq = 0
        self.ticks_seen = 0
        self.last_mode: int | None = None
        self.armed_by: int | None = None
        self.last_heartbeat = 0.0
        self._next_clients = 0.0
        self.server = None
        self.channels: dict[str, Any] = {}
        self.drops = _DropCounter()

    # ------------------------------------------------------------ lifecycle
    def start(self) -> int:
        """Start listening; the bound port."""
        import foxglove
        from foxglove.websocket import Capability

        self.ctx = foxglove.Context()
        for topic, (name, schema) in SCHEMAS.items():
            self.channels[topic] = foxglove.Channel(
                topic,
                message_encoding="json",
                schema=foxglove.Schema(
                    name=name, encoding="jsonschema", data=json.dumps(schema).encode()
                ),
                context=self.ctx,
            )
        self.channels[ls.EVENTS_TOPIC] = foxglove.Channel(
            ls.EVENTS_TOPIC,
            message_encoding="json",
            schema=foxglove.Schema(
                name="foxglove.Log",
                encoding="jsonschema",
                data=ls.schema_bytes(ls.FOXGLOVE_LOG_SCHEMA),
            ),
            context=self.ctx,
        )
        services = [
            foxglove.Service(
                name,
                schema=foxglove.ServiceSchema(
                    name=f"hilrt.{name}",
                    request=foxglove.MessageSchema(
                        encoding="json",
                        schema=foxglove.Schema(
                            name=f"hilrt.{name}.Request",
                            encoding="jsonschema",
                            data=json.dumps(schema).encode(),
                        ),
                    ),
                ),
                handler=self._service_handler(name),
            )
            for name, schema in SERVICES.items()
        ]
        lossy = logging.getLogger(_LOSSY_LOGGER)
        lossy.setLevel(logging.INFO)  # its 'outbox full' reports are INFO
        lossy.addHandler(self.drops)
        self.server = foxglove.start_server(
            name=self.cfg.name,
            host=self.cfg.host,
            port=self.cfg.port,
            capabilities=[Capability.Parameters, Capability.Services],
            supported_encodings=["json"],
            services=services,
            server_listener=self,
            context=self.ctx,
            message_backlog_size=self.cfg.message_backlog,
            tls_cert=self.cfg.tls_cert,
            tls_key=self.cfg.tls_key,
        )
        return self.server.port

    def stop(self) -> None:
        if self.server is not None:
            self.server.stop()
            self.server = None
        logging.getLogger(_LOSSY_LOGGER).removeHandler(self.drops)

    # ------------------------------------------------------------ data path
    def _subscribed(self, topic: str) -> bool:
        """Some client is subscribed to ``topic`` (nothing to encode otherwise)."""
        ch = self.channels.get(topic)
        return ch is not None and ch.has_sinks()

    def _log(self, topic: str, obj: dict, log_time_ns: int) -> None:
        ch = self.channels.get(topic)
        if ch is None or not ch.has_sinks():
            return
        for cid, subs in list(self._subs.items()):
            if topic in subs:
                self._sent[cid] = self._sent.get(cid, 0) + 1
        ch.log(encode_json(obj), log_time=log_time_ns)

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
            names = sv.STATE_NAMES
            v["state"] = names[state] if 0 <= state < len(names) else str(state)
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
        from hilrt.rt.formats.ssfile import load_controller
        from hilrt.rt.run.session import controller_metadata

        path = self.cfg.controller_path
        if not path:
            return
        try:
            meta = controller_metadata(load_controller(path))
        except Exception as exc:  # the live view must outlive any file problem
            self.event(ls.LEVEL_WARNING, f"controller.margins not refreshed: {exc}", "hilrt.live")
            return
        self.registry.values["controller.margins"] = meta.get("controller_margins", "")

    def publish_state(self) -> None:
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
        self._log(STATE_TOPIC, obj, time.time_ns())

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
        for addr in self.drops.take():
            self.event(
                ls.LEVEL_WARNING,
                f"live client {addr}: outbox full, it loses its oldest live messages (the "
                f"SDK reports this at most once per 30 s and not how many; a client counts "
                f"its own losses from {TICK_TOPIC} seq)",
                "hilrt.live",
            )
        if now >= self._next_clients:
            self._next_clients = now + 1.0
            self.publish_clients()

    def client_report(self) -> dict:
        """Per client: subscriptions and the data messages offered to it (exact); per
        client address: the SDK's outbox-full reports (throttled, see _DropCounter)."""
        return {
            "clients": [
                {"id": cid, "subscriptions": sorted(s), "messages_offered": self._sent.get(cid, 0)}
                for cid, s in sorted(self._subs.items())
            ],
            "outbox_full_reports": dict(self.drops.by_addr),
            "live_messages": self.seq,
            "tap_lost": self.registry.values["counters.tap_lost"],
        }

    def publish_clients(self) -> None:
        v = self.registry.values
        v["counters.outbox_full_reports"] = sum(self.drops.by_addr.values())
        self._log(CLIENTS_TOPIC, self.client_report(), time.time_ns())

    # ------------------------------------------------------------ SDK listener
    def on_subscribe(self, client, channel) -> None:
        self._subs.setdefault(client.id, set()).add(channel.topic)
        if channel.topic == STATE_TOPIC:
            self.publish_state()

    def on_unsubscribe(self, client, channel) -> None:
        self._subs.get(client.id, set()).discard(channel.topic)

    def on_get_parameters(self, client, param_names, request_id=None):
        names = param_names or list(self.registry.specs)
        return [self._param(n) for n in names if n in self.registry.specs]

    def on_set_parameters(self, client, parameters, request_id=None):
        import foxglove

        out = []
        for p in parameters:
            try:
                self.set_parameter(client.id, p.name, p.get_value())
            except pr.RefusedError as exc:
                if self.server is not None:
                    self.server.publish_status(
                        f"refused: {exc}", foxglove.StatusLevel.Warning, f"refused-{p.name}"
                    )
            if p.name in self.registry.specs:
                out.append(self._param(p.name))
        if out and self.server is not None:
            self.server.publish_parameter_values(out)
        return out

    def _param(self, name: str):
        import foxglove

        spec = self.registry.specs[name]
        v = self.registry.values[name]
        if spec.kind == "float":
            return foxglove.Parameter(name, value=float(v), type=foxglove.ParameterType.Float64)
        return foxglove.Parameter(name, value=v)

    # ------------------------------------------------------------ commands
    def _rate_check(self, client: int, now: float) -> None:
        times = self._client_times.setdefault(client, [])
        times[:] = [t for t in times if now - t < 1.0]
        if len(times) >= self.cfg.client_rate_hz:
            raise pr.RefusedError(f"too fast: more than {self.cfg.client_rate_hz:g} commands/s")
        times.append(now)

    def _writable(self) -> None:
        if self.cfg.read_only:
            raise pr.RefusedError("read-only: remote control is off (live.remote_control)")

    def set_parameter(self, client: int, name: str, value: Any) -> Any:
        """Check and apply one set; the value applied. RefusedError (and logged) otherwise."""
        who = f"client {client}"
        try:
            with self._lock:
                self._writable()
                now = self.clock()
                self._rate_check(client, now)
                v = self.registry.check(name, value, now)
                spec = self.registry.specs[name]
                if spec.where == "loop":
                    target = pr.LOOP_TARGETS.index(name)
                    x = self._loop_command_locked(
                        mb.OP_SET, target, pr.loop_value(spec, v), client, ""
                    )
                    applied = pr.from_loop_value(spec, x)
                else:
                    applied = self._apply_server(name, v)
                self.registry.accepted(name, applied, self.clock())  # the interval runs from here
        except pr.RefusedError as exc:
            self.event(ls.LEVEL_WARNING, f"{who}: set {name} = {value!r} refused: {exc}", who)
            raise
        self.event(ls.LEVEL_INFO, f"{who}: set {name} = {applied!r} (applied)", who)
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

    def call(self, client: int, service: str, request: Any) -> dict:
        """One service call (already decoded JSON); the response object. RefusedError otherwise."""
        who = f"client {client}"
        try:
            resp = self._call(client, service, request)
        except pr.RefusedError as exc:
            self.event(ls.LEVEL_WARNING, f"{who}: {service} refused: {exc}", who)
            raise
        if service not in ("heartbeat", "set", "mark"):
            self.event(ls.LEVEL_INFO, f"{who}: {service} {json.dumps(resp)}", who)
        return resp

    def _call(self, client: int, service: str, req: Any) -> dict:
        if not isinstance(req, dict):
            raise pr.RefusedError(f"{service}: the request must be a JSON object")
        known = SERVICES.get(service, {}).get("properties", {})
        extra = sorted(set(req) - set(known))
        if extra:
            raise pr.RefusedError(f"{service}: unknown field(s) {', '.join(extra)}")
        if service == "set":
            if not isinstance(req.get("name"), str) or "value" not in req:
                raise pr.RefusedError("set: needs {name: string, value}")
            applied = self.set_parameter(client, req["name"], req["value"])
            return {"name": req["name"], "applied": applied}
        self._writable()
        now = self.clock()
        if service == "heartbeat":
            self.last_heartbeat = now
            return {"ok": True}
        with self._lock:
            self._rate_check(client, now)
        if service == "mark":
            text = req.get("text")
            if not isinstance(text, str) or not text.strip() or len(text) > 1000:
                raise pr.RefusedError("mark: text must be a non-empty string of at most 1000 chars")
            self.event(ls.LEVEL_INFO, f"mark: {text}", f"client {client}")
            return {"ok": True, "text": text}
        if service == "capture":
            return self._capture(req)
        if service in _OPS:
            text = ""
            if service == "reload_controller":
                text = req.get("path")
                if not isinstance(text, str) or not text:
                    raise pr.RefusedError("reload_controller: path must be a non-empty string")
            if service == "arm" and self.cfg.hold_to_run:
                self.last_heartbeat = now
            applied = self._loop_command(_OPS[service], 0, 0.0, client, text)
            if service == "arm":
                self.armed_by = client
            elif service == "disarm":
                self.armed_by = None
            return {"ok": True, "service": service, "applied": applied}
        raise pr.RefusedError(f"unknown service {service!r}")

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

    def _service_handler(self, name: str):
        def handler(request) -> bytes:
            try:
                req = json.loads(request.payload or b"{}")
            except (ValueError, UnicodeDecodeError):
                self.event(
                    ls.LEVEL_WARNING,
                    f"client {request.client_id}: {name} refused: request is not JSON",
                    f"client {request.client_id}",
                )
                raise ValueError(f"{name}: the request is not JSON") from None
            try:
                return json.dumps(self.call(request.client_id, name, req)).encode()
            except pr.RefusedError as exc:
                raise ValueError(str(exc)) from None

        return handler
