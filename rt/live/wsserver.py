"""A Foxglove WebSocket protocol server on ``websockets``, with a handshake policy.

The protocol (``foxglove.websocket.v1``, also offered as ``foxglove.sdk.v1``) as the
spec documents it: JSON ``serverInfo``, ``advertise``, ``advertiseServices``,
``status``, ``parameterValues``, ``serviceCallFailure``; binary ``messageData``
(opcode 1: u8, u32 subscription id, u64 log time ns, payload) and
``serviceCallResponse`` (opcode 3: u8, u32 service id, u32 call id, u32 encoding
length, encoding, payload). Client requests: ``subscribe``, ``unsubscribe``,
``getParameters``, ``setParameters`` and binary service calls (opcode 2).

Handshake (:class:`Policy`), before any protocol byte: a request carrying ``Origin``
is answered HTTP 403 unless that origin is allowed (a browser page cannot lie about
its origin; native clients send none). The credential (``?token=`` in the URL, or an
``Authorization: Bearer`` / ``X-Hilrt-Token`` header) does not decide the handshake:
it marks the client as one that may command (:attr:`Client.authorized`).

Per client, data messages wait in a bounded queue (``backlog``); past it the oldest is
dropped and counted exactly (:attr:`Client.dropped`). Control replies have their own
queue; a client that lets more than ``backlog`` of them pile up is disconnected.
One thread runs the asyncio loop; :meth:`FoxgloveServer.log` may be called from any
thread. Listener calls that may wait (parameter sets, service calls) run in worker
threads, so a command waiting for the loop never stalls another client's data.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import hmac
import json
import socket
import ssl
import struct
import tempfile
import threading
import time
import urllib.parse
from dataclasses import dataclass, field
from http import HTTPStatus
from typing import Any, Protocol

SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
"""Accepted WebSocket subprotocols: the protocol's current and original names."""
TOKEN_HEADERS = ("x-hilrt-token",)
"""Headers that may carry the token besides ``Authorization: Bearer``."""
OP_MESSAGE_DATA = 1
OP_SERVICE_CALL = 2
OP_SERVICE_RESPONSE = 3
STATUS_INFO, STATUS_WARNING, STATUS_ERROR = 0, 1, 2
CLOSE_TIMEOUT_S = 2.0
"""How long a closing handshake may take before the socket is dropped."""
SEND_BUFFER_BYTES = 128 * 1024
"""Each client socket's kernel send buffer (SO_SNDBUF; the kernel doubles it). Fixed, not
autotuned (up to tcp_wmem's max, megabytes): what a slow client cannot take waits in its
counted queue, where the oldest is dropped, not unseen in the kernel for seconds."""


@dataclass(frozen=True)
class Policy:
    """Who may connect and who may command."""

    allowed_origins: tuple[str, ...] = ()
    """``Origin`` values accepted (exact match); a handshake without Origin is accepted"""
    token: str = ""
    """the run's credential; "" means every client may command"""

    def origin_allowed(self, origin: str | None) -> bool:
        return origin is None or origin in self.allowed_origins

    def authorized(self, presented: str | None) -> bool:
        if not self.token:
            return True
        return presented is not None and hmac.compare_digest(presented, self.token)


@dataclass
class Client:
    """One connected client (ids count from 1 per server)."""

    id: int
    address: str
    origin: str | None
    authorized: bool
    subscriptions: dict[int, str] = field(default_factory=dict)
    """subscription id -> topic"""
    offered: int = 0
    """data messages queued for it"""
    dropped: int = 0
    """data messages dropped from its full queue (never sent)"""
    _data: collections.deque = field(default_factory=collections.deque)
    _control: collections.deque = field(default_factory=collections.deque)
    _wake: asyncio.Event | None = None
    _woken: bool = False

    def describe(self) -> str:
        """``client N (ADDR, origin O, token|no token)`` for events."""
        origin = self.origin if self.origin is not None else "none"
        held = "token" if self.authorized else "no token"
        return f"client {self.id} ({self.address}, origin {origin}, {held})"


@dataclass(frozen=True)
class ChannelSpec:
    topic: str
    schema_name: str
    schema: str
    """JSON schema text"""


@dataclass(frozen=True)
class ServiceSpec:
    name: str
    request_schema: str
    response_schema: str


class Listener(Protocol):
    def on_handshake_refused(self, address: str, origin: str, reason: str) -> None: ...
    def on_connect(self, client: Client) -> None: ...
    def on_disconnect(self, client: Client) -> None: ...
    def on_subscribe(self, client: Client, topic: str) -> None: ...
    def on_unsubscribe(self, client: Client, topic: str) -> None: ...
    def on_get_parameters(self, client: Client, names: list[str]) -> list[dict]: ...
    def on_set_parameters(self, client: Client, params: list[dict]) -> list[dict]: ...
    def on_service_call(self, client: Client, service: str, payload: bytes) -> bytes: ...


class ServiceError(Exception):
    """A refused service call; ``str()`` is the reason sent to the client."""


def _ssl_context(cert: bytes, key: bytes) -> ssl.SSLContext:
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    with tempfile.NamedTemporaryFile() as c, tempfile.NamedTemporaryFile() as k:
        c.write(cert)
        c.flush()
        k.write(key)
        k.flush()
        ctx.load_cert_chain(c.name, k.name)
    return ctx


def presented_token(path: str, headers) -> str | None:
    """The token a handshake presents: ``?token=`` or a header; None without one."""
    query = urllib.parse.parse_qs(urllib.parse.urlsplit(path).query)
    if query.get("token"):
        return query["token"][0]
    auth = headers.get("Authorization", "")
    if auth.lower().startswith("bearer "):
        return auth[7:].strip()
    for h in TOKEN_HEADERS:
        if headers.get(h):
            return headers.get(h)
    return None


class FoxgloveServer:
    """Serves channels, parameters and services to Foxglove protocol clients."""

    def __init__(
        self,
        *,
        name: str,
        host: str,
        port: int,
        channels: list[ChannelSpec],
        services: list[ServiceSpec],
        listener: Listener,
        policy: Policy,
        backlog: int = 1024,
        tls_cert: bytes | None = None,
        tls_key: bytes | None = None,
        metadata: dict[str, str] | None = None,
    ) -> None:
        """``metadata``: the ``serverInfo`` metadata (text values)."""
        self.name = name
        self.metadata = dict(metadata or {})
        self.host = host
        self.port = port
        self.listener = listener
        self.policy = policy
        self.backlog = backlog
        self.ssl = _ssl_context(tls_cert, tls_key) if tls_cert and tls_key else None
        self.channels = {i + 1: c for i, c in enumerate(channels)}
        self.channel_ids = {c.topic: i for i, c in self.channels.items()}
        self.services = {i + 1: s for i, s in enumerate(services)}
        self.clients: dict[int, Client] = {}
        self._subscribers: dict[str, int] = {c.topic: 0 for c in channels}
        self._lock = threading.Lock()
        self._next_client = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._stop: asyncio.Event | None = None
        self._session = str(time.time_ns())

    # ------------------------------------------------------------ lifecycle
    def start(self, timeout_s: float = 10.0) -> int:
        """Bind and serve in a thread; the bound port. OSError when it cannot bind."""
        ready: dict[str, Any] = {}
        started = threading.Event()

        def run() -> None:
            loop = asyncio.new_event_loop()
            self._loop = loop
            try:
                loop.run_until_complete(self._serve(ready, started))
            except BaseException as exc:
                ready.setdefault("error", exc)
                started.set()
            finally:
                loop.close()

        self._thread = threading.Thread(target=run, name="hilrt-live-ws", daemon=True)
        self._thread.start()
        if not started.wait(timeout_s):
            raise OSError(f"live server did not start within {timeout_s:g} s")
        if "error" in ready:
            raise ready["error"]
        return self.port

    async def _serve(self, ready: dict, started: threading.Event) -> None:
        from websockets.asyncio.server import serve

        self._stop = asyncio.Event()
        async with serve(
            self._handler,
            self.host,
            self.port,
            process_request=self._process_request,
            subprotocols=list(SUBPROTOCOLS),
            ssl=self.ssl,
            max_size=1 << 20,
            close_timeout=CLOSE_TIMEOUT_S,
            ping_interval=None,
            compression=None,
        ) as srv:
            self.port = next(iter(srv.sockets)).getsockname()[1]
            started.set()
            await self._stop.wait()

    def stop(self, timeout_s: float = 5.0) -> None:
        loop, stop = self._loop, self._stop
        if loop is not None and stop is not None and self._thread is not None:
            with contextlib.suppress(RuntimeError):  # the loop already ended
                loop.call_soon_threadsafe(stop.set)
            self._thread.join(timeout_s)
        self._thread = None

    # ------------------------------------------------------------ handshake
    def _process_request(self, connection, request):
        origin = request.headers.get("Origin")
        if not self.policy.origin_allowed(origin):
            addr = _address(connection)
            self.listener.on_handshake_refused(addr, origin, "origin not allowed")
            return connection.respond(
                HTTPStatus.FORBIDDEN,
                f"origin {origin} is not allowed (live.allowed_origins)\n",
            )
        return None

    async def _handler(self, ws) -> None:
        sock = ws.transport.get_extra_info("socket")
        if sock is not None:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
        req = ws.request
        token = presented_token(req.path, req.headers)
        with self._lock:
            self._next_client += 1
            client = Client(
                self._next_client,
                _address(ws),
                req.headers.get("Origin"),
                self.policy.authorized(token),
            )
            client._wake = asyncio.Event()
            self.clients[client.id] = client
        self.listener.on_connect(client)
        sender = asyncio.create_task(self._sender(ws, client))
        try:
            self._control(client, self._hello())
            async for msg in ws:
                if isinstance(msg, str):
                    await self._text(client, msg)
                else:
                    await self._binary(client, msg)
        except Exception:
            pass
        finally:
            with self._lock:
                self.clients.pop(client.id, None)
                for topic in client.subscriptions.values():
                    self._subscribers[topic] -= 1
            sender.cancel()
            self.listener.on_disconnect(client)

    def _hello(self) -> list[str]:
        info = {
            "op": "serverInfo",
            "name": self.name,
            "capabilities": ["parameters", "services"],
            "supportedEncodings": ["json"],
            "metadata": self.metadata,
            "sessionId": self._session,
        }
        adv = {
            "op": "advertise",
            "channels": [
                {
                    "id": i,
                    "topic": c.topic,
                    "encoding": "json",
                    "schemaName": c.schema_name,
                    "schema": c.schema,
                    "schemaEncoding": "jsonschema",
                }
                for i, c in self.channels.items()
            ],
        }
        svcs = {
            "op": "advertiseServices",
            "services": [
                {
                    "id": i,
                    "name": s.name,
                    "type": f"hilrt.{s.name}",
                    "request": _schema_part(f"hilrt.{s.name}.Request", s.request_schema),
                    "response": _schema_part(f"hilrt.{s.name}.Response", s.response_schema),
                    "requestSchema": s.request_schema,
                    "responseSchema": s.response_schema,
                }
                for i, s in self.services.items()
            ],
        }
        return [json.dumps(m) for m in (info, adv, svcs)]

    # ------------------------------------------------------------ requests
    async def _text(self, client: Client, text: str) -> None:
        try:
            m = json.loads(text)
            op = m["op"]
        except (ValueError, KeyError, TypeError):
            self.send_status(client, STATUS_ERROR, "request is not a protocol JSON message")
            return
        if op == "subscribe":
            for s in m.get("subscriptions", []):
                ch = self.channels.get(s.get("channelId"))
                sid = s.get("id")
                if ch is None or not isinstance(sid, int) or sid in client.subscriptions:
                    self.send_status(client, STATUS_WARNING, f"subscribe: bad subscription {s}")
                    continue
                with self._lock:
                    client.subscriptions[sid] = ch.topic
                    self._subscribers[ch.topic] += 1
                self.listener.on_subscribe(client, ch.topic)
        elif op == "unsubscribe":
            for sid in m.get("subscriptionIds", []):
                with self._lock:
                    topic = client.subscriptions.pop(sid, None)
                    if topic is not None:
                        self._subscribers[topic] -= 1
                if topic is not None:
                    self.listener.on_unsubscribe(client, topic)
        elif op == "getParameters":
            params = self.listener.on_get_parameters(client, list(m.get("parameterNames") or []))
            self._param_values(client, params, m.get("id"))
        elif op == "setParameters":
            params = await asyncio.to_thread(
                self.listener.on_set_parameters, client, list(m.get("parameters") or [])
            )
            if params:
                self.broadcast_parameters(params, m.get("id"), client)
        else:
            self.send_status(client, STATUS_WARNING, f"unsupported operation {op!r}")

    async def _binary(self, client: Client, b: bytes) -> None:
        if len(b) < 13 or b[0] != OP_SERVICE_CALL:
            self.send_status(client, STATUS_WARNING, "unsupported binary message")
            return
        sid, call, n = struct.unpack_from("<III", b, 1)
        enc = b[13 : 13 + n].decode(errors="replace")
        payload = bytes(b[13 + n :])
        svc = self.services.get(sid)
        if svc is None:
            self._service_failure(client, sid, call, f"unknown service id {sid}")
            return
        try:
            resp = await asyncio.to_thread(self.listener.on_service_call, client, svc.name, payload)
        except ServiceError as exc:
            self._service_failure(client, sid, call, str(exc))
            return
        head = struct.pack("<BIII", OP_SERVICE_RESPONSE, sid, call, len(enc)) + enc.encode()
        self._control(client, [head + resp])

    def _service_failure(self, client: Client, sid: int, call: int, msg: str) -> None:
        m = {"op": "serviceCallFailure", "serviceId": sid, "callId": call, "message": msg}
        self._control(client, [json.dumps(m)])

    # ------------------------------------------------------------ sending
    def has_subscribers(self, topic: str) -> bool:
        return self._subscribers.get(topic, 0) > 0

    def subscribed_clients(self, topic: str) -> list[Client]:
        with self._lock:
            return [c for c in self.clients.values() if topic in c.subscriptions.values()]

    def log(self, topic: str, payload: bytes, log_time_ns: int, only: Client | None = None) -> int:
        """Queue one data message for every subscriber of ``topic`` (or only ``only``);
        the number of clients offered it. Thread-safe."""
        if not self.has_subscribers(topic):
            return 0
        n = 0
        with self._lock:
            targets = [only] if only is not None else list(self.clients.values())
            for c in targets:
                for sid, t in c.subscriptions.items():
                    if t != topic:
                        continue
                    head = struct.pack("<BIQ", OP_MESSAGE_DATA, sid, log_time_ns)
                    if len(c._data) >= self.backlog:
                        c._data.popleft()
                        c.dropped += 1
                    c._data.append(head + payload)
                    c.offered += 1
                    n += 1
                    self._wake(c)
        return n

    def _wake(self, c: Client) -> None:
        """Wake the client's sender (once until it runs); callers hold the lock."""
        if not c._woken and c._wake is not None and self._loop is not None:
            c._woken = True
            with contextlib.suppress(RuntimeError):
                self._loop.call_soon_threadsafe(c._wake.set)

    def _control(self, client: Client, msgs: list) -> None:
        with self._lock:
            client._control.extend(msgs)
            self._wake(client)

    def send_status(self, client: Client | None, level: int, message: str, sid: str = "") -> None:
        """A ``status`` message to one client (all when None)."""
        m = {"op": "status", "level": level, "message": message}
        if sid:
            m["id"] = sid
        text = json.dumps(m)
        for c in [client] if client is not None else list(self.clients.values()):
            self._control(c, [text])

    def _param_values(self, client: Client, params: list[dict], rid: Any) -> None:
        m: dict[str, Any] = {"op": "parameterValues", "parameters": params}
        if rid is not None:
            m["id"] = rid
        self._control(client, [json.dumps(m)])

    def broadcast_parameters(
        self, params: list[dict], rid: Any = None, requester: Client | None = None
    ) -> None:
        """New parameter values to every client (the request id only to the requester)."""
        for c in list(self.clients.values()):
            self._param_values(c, params, rid if c is requester else None)

    async def _sender(self, ws, c: Client) -> None:
        assert c._wake is not None
        while True:
            await c._wake.wait()
            with self._lock:
                c._wake.clear()
                c._woken = False
                if len(c._control) > self.backlog:
                    overflow = True
                else:
                    overflow = False
                    batch = list(c._control) + list(c._data)
                    c._control.clear()
                    c._data.clear()
            if overflow:
                await ws.close(1008, "too many unread replies")
                return
            for msg in batch:
                await ws.send(msg)


def _schema_part(name: str, schema: str) -> dict:
    return {
        "encoding": "json",
        "schemaName": name,
        "schemaEncoding": "jsonschema",
        "schema": schema,
    }


def _address(conn) -> str:
    addr = conn.remote_address
    if isinstance(addr, tuple) and len(addr) >= 2:
        return f"{addr[0]}:{addr[1]}"
    return str(addr)
