"""A Foxglove WebSocket protocol client (from the protocol spec, on ``websockets``).

Used by ``hilrt ctl`` and by the tests. Speaks subprotocol ``foxglove.sdk.v1``
(offers ``foxglove.websocket.v1`` too; the same protocol under its old name).
One reader thread dispatches what the server sends: JSON ``serverInfo``,
``advertise``, ``unadvertise``, ``advertiseServices``, ``parameterValues``,
``status``, ``serviceCallFailure``; binary ``messageData`` (opcode 1: u8, u32
subscription id, u64 log time ns, payload) and ``serviceCallResponse`` (opcode 3:
u8, u32 service id, u32 call id, u32 encoding length, encoding, payload).
Requests: ``subscribe``, ``unsubscribe``, ``getParameters``, ``setParameters``,
and binary service calls (opcode 2, same layout as the response).
"""

from __future__ import annotations

import json
import queue
import socket
import struct
import sys
import threading
import time
import urllib.parse
from typing import Any

from hilrt.rt.live.runtime import RunEntry, running

SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
DEFAULT_URL = "ws://127.0.0.1:8765"
"""The live server's default bind (rt/live/config.py), literal: ``hilrt --help`` loads no numpy."""


def _headers(token: str | None, origin: str | None) -> dict[str, str]:
    h = {}
    if token:
        h["Authorization"] = f"Bearer {token}"
    if origin:
        h["Origin"] = origin
    return h


class CallFailedError(Exception):
    """The server refused a service call; ``str()`` is its reason."""


class LiveClient:
    """A connection to a live server (``ws://HOST:PORT``)."""

    def __init__(
        self,
        url: str,
        timeout_s: float = 5.0,
        read: bool = True,
        keep: bool = True,
        recv_buffer_bytes: int | None = None,
        token: str | None = None,
        origin: str | None = None,
    ) -> None:
        """``keep`` False: data messages are counted (:attr:`received`), not queued.
        ``recv_buffer_bytes``: a fixed socket receive buffer (SO_RCVBUF, set before the
        connection, so the kernel does not grow it); None: the kernel's autotuned one."""
        from websockets.sync.client import connect

        self.url = url
        self.timeout_s = timeout_s
        sock = None
        if recv_buffer_bytes is not None:
            host, _, port = url.split("://", 1)[-1].split("/", 1)[0].rpartition(":")
            sock = socket.socket(socket.AF_INET6 if host.startswith("[") else socket.AF_INET)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, recv_buffer_bytes)
            sock.settimeout(timeout_s)
            sock.connect((host.strip("[]"), int(port)))
        self.ws = connect(
            url,
            sock=sock,
            subprotocols=list(SUBPROTOCOLS),
            open_timeout=timeout_s,
            max_size=None,
            ping_interval=None,  # a busy host must not end a connection the protocol keeps
            additional_headers=_headers(token, origin),
        )
        self.server_info: dict = {}
        self.channels: dict[str, dict] = {}  # topic -> channel
        self.services: dict[str, dict] = {}  # name -> service
        self.params: dict[str, Any] = {}
        self.statuses: list[dict] = []
        self._subs: dict[int, str] = {}
        self.queues: dict[str, queue.Queue] = {}
        self._calls: dict[int, queue.Queue] = {}
        self._param_waits: dict[str, queue.Queue] = {}
        self._next_id = 1
        self._lock = threading.Lock()
        self.paused = threading.Event()  # set: stop reading the socket (a stalled client)
        self.closed = False
        self.received: dict[str, int] = {}
        self.lost: dict[str, int] = {}
        """messages of a ``seq``-carrying topic (the tick channel) this client never got:
        the gaps in ``seq`` (the server numbers them; the SDK drops silently)"""
        self._seq: dict[str, int] = {}
        self.keep = keep
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._reader, daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise TimeoutError(f"{url}: no serverInfo within {timeout_s:g} s")

    # ------------------------------------------------------------ reading
    def _reader(self) -> None:
        try:
            while True:
                while self.paused.is_set() and not self.closed:
                    time.sleep(0.01)
                msg = self.ws.recv()
                if isinstance(msg, bytes):
                    self._binary(msg)
                else:
                    self._json(json.loads(msg))
        except Exception:
            self.closed = True
            for q in self._calls.values():
                q.put(CallFailedError("connection closed"))

    def _json(self, m: dict) -> None:
        op = m.get("op")
        if op == "serverInfo":
            self.server_info = m
            self._ready.set()
        elif op == "advertise":
            for ch in m["channels"]:
                self.channels[ch["topic"]] = ch
        elif op == "unadvertise":
            ids = set(m["channelIds"])
            self.channels = {t: c for t, c in self.channels.items() if c["id"] not in ids}
        elif op == "advertiseServices":
            for s in m["services"]:
                self.services[s["name"]] = s
        elif op == "parameterValues":
            for p in m["parameters"]:
                self.params[p["name"]] = p.get("value")
            q = self._param_waits.pop(m.get("id") or "", None)
            if q is not None:
                q.put(m["parameters"])
        elif op == "status":
            self.statuses.append(m)
        elif op == "serviceCallFailure":
            q = self._calls.get(m["callId"])
            if q is not None:
                msg = m.get("message", "failed")
                q.put(CallFailedError(msg))

    def _binary(self, b: bytes) -> None:
        if b[0] == 1:
            sub, ts = struct.unpack_from("<IQ", b, 1)
            topic = self._subs.get(sub)
            if topic is not None:
                self.received[topic] = self.received.get(topic, 0) + 1
                self._count_gap(topic, b)
                if self.keep:
                    self.queues[topic].put((ts, b[13:]))
        elif b[0] == 3:
            _sid, call, n = struct.unpack_from("<III", b, 1)
            q = self._calls.get(call)
            if q is not None:
                q.put(b[13 + n :])

    def _count_gap(self, topic: str, b: bytes) -> None:
        """Add the gap before this message's ``"seq":N`` (read without parsing the JSON)."""
        i = b.find(b'"seq":', 13, 120)
        if i < 0:
            return
        j = i + 6
        k = j
        while k < len(b) and 48 <= b[k] <= 57:
            k += 1
        seq = int(b[j:k])
        last = self._seq.get(topic)
        if last is not None and seq > last + 1:
            self.lost[topic] = self.lost.get(topic, 0) + seq - last - 1
        self._seq[topic] = seq

    def last_seq(self, topic: str) -> int:
        """The ``seq`` of the newest message of ``topic`` read so far (0: none yet)."""
        return self._seq.get(topic, 0)

    # ------------------------------------------------------------ requests
    def _id(self) -> int:
        with self._lock:
            self._next_id += 1
            return self._next_id

    def wait_for(self, what: str, name: str, timeout_s: float | None = None) -> dict:
        """Wait until channel or service ``name`` is advertised."""
        table = self.channels if what == "channel" else self.services
        deadline = time.monotonic() + (timeout_s or self.timeout_s)
        while name not in table:
            if time.monotonic() > deadline:
                raise TimeoutError(f"{what} {name} not advertised")
            time.sleep(0.01)
        return table[name]

    def subscribe(self, topic: str) -> queue.Queue:
        """Subscribe; a queue of (log_time_ns, payload bytes)."""
        ch = self.wait_for("channel", topic)
        sid = self._id()
        self._subs[sid] = topic
        self.queues.setdefault(topic, queue.Queue())
        self.ws.send(
            json.dumps({"op": "subscribe", "subscriptions": [{"id": sid, "channelId": ch["id"]}]})
        )
        return self.queues[topic]

    def next_json(self, topic: str, timeout_s: float | None = None) -> dict:
        """The next message on a subscribed JSON topic."""
        _ts, payload = self.queues[topic].get(timeout=timeout_s or self.timeout_s)
        return json.loads(payload)

    def call(self, service: str, request: Any = None, timeout_s: float | None = None) -> dict:
        """Call a service with a JSON request; its JSON response. CallFailedError if refused."""
        raw = request if isinstance(request, bytes) else json.dumps(request or {}).encode()
        svc = self.wait_for("service", service)
        cid = self._id()
        q: queue.Queue = queue.Queue()
        self._calls[cid] = q
        enc = b"json"
        try:
            self.ws.send(struct.pack("<BIII", 2, svc["id"], cid, len(enc)) + enc + raw)
            r = q.get(timeout=timeout_s or self.timeout_s)
        finally:
            self._calls.pop(cid, None)
        if isinstance(r, Exception):
            raise r
        return json.loads(r)

    def get_parameters(self, names: list[str] | None = None) -> dict[str, Any]:
        rid = f"get{self._id()}"
        q: queue.Queue = queue.Queue()
        self._param_waits[rid] = q
        self.ws.send(json.dumps({"op": "getParameters", "parameterNames": names or [], "id": rid}))
        return {p["name"]: p.get("value") for p in q.get(timeout=self.timeout_s)}

    def set_parameters(self, values: dict[str, Any]) -> dict[str, Any]:
        """The Parameters panel's way: ``setParameters``; the values the server reports back."""
        rid = f"set{self._id()}"
        q: queue.Queue = queue.Queue()
        self._param_waits[rid] = q
        params = [{"name": k, "value": v} for k, v in values.items()]
        self.ws.send(json.dumps({"op": "setParameters", "parameters": params, "id": rid}))
        return {p["name"]: p.get("value") for p in q.get(timeout=self.timeout_s)}

    def set(self, name: str, value: Any) -> Any:
        """Set one parameter through the ``set`` service: the value applied (or CallFailedError
        with the reason)."""
        return self.call("set", {"name": name, "value": value})["applied"]

    @property
    def address(self) -> str:
        """This client's HOST:PORT, as the server sees it (the SDK's reports name it)."""
        host, port = self.ws.local_address[:2]
        return f"{host}:{port}"

    def close(self) -> None:
        self.closed = True
        self.paused.clear()
        self.ws.close()
        self._thread.join(2.0)


# ------------------------------------------------------------------ hilrt ctl
EXIT_REFUSED = 1
EXIT_USAGE = 2
EXIT_NO_SERVER = 4
CLIENTS_TOPIC = "/hilrt/live/clients"


def _value(text: str) -> Any:
    try:
        return json.loads(text)
    except ValueError:
        return text


def _field(name: str) -> tuple[str, int | None]:
    base, _, rest = name.partition("[")
    return base, int(rest.rstrip("]")) if rest else None


class TargetError(Exception):
    """``hilrt ctl`` cannot tell which run to address."""


def target(url: str | None) -> tuple[str, RunEntry | None]:
    """The URL to address and its registered run (whose token ctl presents)."""
    runs = running()
    if url is None:
        if len(runs) > 1:
            listing = "; ".join(f"pid {e.pid} {e.url}" for e in runs)
            raise TargetError(f"{len(runs)} runs are live ({listing}): name one with --url")
        if not runs:
            return DEFAULT_URL, None
        return runs[0].url, runs[0]
    key = _host_port(url)
    return url, next((e for e in runs if _host_port(e.url) == key), None)


def _host_port(url: str) -> tuple[str, int]:
    p = urllib.parse.urlsplit(url)
    return (p.hostname or "", p.port or 0)


def run_command(url: str | None, command: str, a: dict, timeout_s: float = 5.0, out=None) -> int:
    """One ``hilrt ctl`` command; its exit status. Prints to ``out`` (stdout)."""
    out = out or sys.stdout
    if command == "list":
        for e in running():
            print(f"pid {e.pid}  {e.url}  config {e.config or '-'}  log {e.log}", file=out)
        return 0
    try:
        url, entry = target(url)
    except TargetError as exc:
        print(f"hilrt ctl: {exc}", file=sys.stderr)
        return EXIT_USAGE
    token = None
    if entry is not None:
        try:
            token = entry.token()
        except OSError as exc:
            print(f"hilrt ctl: cannot read the run's token: {exc}", file=sys.stderr)
    try:
        c = LiveClient(url, timeout_s=timeout_s, token=token)
    except (OSError, TimeoutError) as exc:
        print(f"hilrt ctl: no live server at {url}: {exc}", file=sys.stderr)
        return EXIT_NO_SERVER
    except Exception as exc:  # websockets' handshake errors (e.g. HTTP 403)
        print(f"hilrt ctl: cannot talk to {url}: {exc}", file=sys.stderr)
        return EXIT_NO_SERVER
    try:
        return _command(c, command, a, out, entry)
    except CallFailedError as exc:
        print(f"hilrt ctl: refused: {exc}", file=sys.stderr)
        return EXIT_REFUSED
    finally:
        c.close()


def _status(c: LiveClient, entry: RunEntry | None, out) -> None:
    """A short summary: state, controller, driver, pid, log, clients, faults."""
    v = c.get_parameters(["state", "controller.name", "driver", "counters.ticks"])
    q = c.subscribe(CLIENTS_TOPIC)
    try:
        clients = json.loads(q.get(timeout=c.timeout_s)[1])["clients"]
        n = str(sum(1 for r in clients if r["connected"]))
    except queue.Empty:
        n = "?"
    print(f"state       {v['state']}", file=out)
    print(f"controller  {v['controller.name']}", file=out)
    print(f"driver      {v['driver']}", file=out)
    print(f"url         {c.url}", file=out)
    if entry is not None:
        print(f"pid         {entry.pid}", file=out)
        print(f"config      {entry.config or '-'}", file=out)
        print(f"log         {entry.log}", file=out)
    print(f"clients     {n}", file=out)
    print(f"ticks       {v['counters.ticks']}", file=out)
    fault = v["state"] == "FAULT"
    print(f"faults      {'latched (hilrt ctl reset)' if fault else 'none'}", file=out)


def _command(c: LiveClient, command: str, a: dict, out, entry: RunEntry | None = None) -> int:
    if command == "status":
        _status(c, entry, out)
    elif command == "arm" and c.server_info.get("metadata", {}).get("hold_to_run") == "true":
        print(
            "hilrt ctl: refused: this run is hold_to_run (live.hold_to_run): arm from a "
            "client that keeps sending heartbeats; ctl would be disarmed within "
            f"{c.server_info['metadata'].get('heartbeat_timeout_s', '?')} s",
            file=sys.stderr,
        )
        return EXIT_REFUSED
    elif command in ("arm", "disarm", "reset"):
        r = c.call("reset_fault" if command == "reset" else command)
        print(f"{command}: {r.get('note') or r.get('state')}", file=out)
    elif command == "get":
        vals = c.get_parameters(a.get("names") or None)
        for name in a.get("names") or sorted(vals):
            if name not in vals:
                print(f"hilrt ctl: unknown parameter {name}", file=sys.stderr)
                return EXIT_REFUSED
            print(f"{name} = {json.dumps(vals[name])}", file=out)
    elif command == "set":
        applied = c.set(a["name"], _value(a["value"]))
        print(f"{a['name']} = {json.dumps(applied)}", file=out)
    elif command == "mark":
        c.call("mark", {"text": a["text"]})
        print("marked", file=out)
    elif command == "capture":
        keys = ("field", "level", "edge", "event", "pre_fraction", "length_s", "mode")
        req: dict[str, Any] = {k: a[k] for k in keys if a.get(k) is not None}
        if a.get("field") or a.get("level") is not None:
            req.setdefault("source", "level")
        if a.get("event"):
            req["source"] = "event"
        if a.get("now"):
            req["force"] = True
        q = c.subscribe("/hilrt/scope")
        time.sleep(0.1)
        r = c.call("capture", req)
        print(f"capture armed: {json.dumps(r['settings'])}", file=out)
        _ts, payload = q.get(timeout=a.get("wait") or 30.0)
        frame = json.loads(payload)
        if a.get("out"):
            with open(a["out"], "w") as f:
                f.write(payload.decode())
        print(
            f"frame: {frame['n']} ticks from {frame['first_tick']}, trigger tick "
            f"{frame['trigger_tick']} ({frame['reason']})",
            file=out,
        )
    elif command == "watch":
        base, idx = _field(a["field"])
        c.subscribe("/hilrt/live/tick")
        n = 0
        while not a.get("count") or n < a["count"]:
            m = c.next_json("/hilrt/live/tick", 10.0)
            if base not in m["last"]:
                print(f"hilrt ctl: {base} is not on the live channel", file=sys.stderr)
                return EXIT_REFUSED
            i = idx or 0
            lost = c.lost.get("/hilrt/live/tick", 0)
            print(
                f"{m['tick']} {m['last'][base][i]!r} min {m['min'][base][i]!r} "
                f"max {m['max'][base][i]!r}" + (f" (lost {lost})" if lost else ""),
                file=out,
                flush=True,
            )
            n += 1
    return 0
