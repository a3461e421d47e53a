"""A bounded command mailbox in POSIX shared memory: live server -> loop, and acks back.

Layout (little-endian)::

    header, 8 uint64 words: magic, layout version, capacity,
                            req_write, req_read, ack_write, ack_read, closed
    capacity request slots of REQ_DTYPE
    capacity ack slots of ACK_DTYPE

Both directions are single-producer single-consumer rings of fixed-size slots
(the server process writes requests and reads acks; the loop reads requests and
writes acks), with the same memory-ordering argument as :mod:`hilrt.rt.log.ring`:
the slot is written first, then the index (one aligned 8-byte store, x86-64 TSO).
Every request carries a sequence number (> 0, increasing); its ack carries the
same number, a status, a reason code and the value actually applied.

The loop's side (:meth:`Mailbox.poll`, :meth:`Mailbox.ack`) allocates no array,
takes no lock and never blocks; :meth:`Mailbox.poll` is one index comparison
when the mailbox is empty. The mailbox is bounded: a server that submits faster
than the loop takes gets "mailbox full" at once; nothing in the loop changes.
"""

from __future__ import annotations

import contextlib
from multiprocessing import shared_memory

import numpy as np

from hilrt.rt.shmnames import segment_name

MAGIC = 0x48494C52544D4258  # "HILRTMBX"
LAYOUT_VERSION = 1
HEADER_WORDS = 8
TEXT_BYTES = 240
_MAGIC, _VERSION, _CAP, _REQ_W, _REQ_R, _ACK_W, _ACK_R, _CLOSED = range(8)

REQ_DTYPE = np.dtype(
    [
        ("seq", "<u8"),
        ("op", "<u4"),
        ("target", "<u4"),
        ("client", "<u4"),
        ("pad", "<u4"),
        ("value", "<f8"),
        ("text", f"S{TEXT_BYTES}"),
    ]
)
"""A request: ``op`` (OP_*), ``target`` (parameter index for OP_SET), ``value`` (SI),
``text`` (UTF-8, NUL-padded: a path or a mark), ``client`` (server's client id)."""
ACK_DTYPE = np.dtype([("seq", "<u8"), ("status", "<u4"), ("reason", "<u4"), ("value", "<f8")])
"""An ack: ``status`` (ACK_*), ``reason`` (REASON_* when refused), ``value`` applied."""

OP_SET = 1
OP_ARM = 2
OP_DISARM = 3
OP_RESET_FAULT = 4
OP_RELOAD = 5
OP_HEARTBEAT = 6
OP_NAMES = {
    OP_SET: "set",
    OP_ARM: "arm",
    OP_DISARM: "disarm",
    OP_RESET_FAULT: "reset_fault",
    OP_RELOAD: "reload_controller",
    OP_HEARTBEAT: "heartbeat",
}

ACK_APPLIED = 1
ACK_REFUSED = 2

REASON_NONE = 0
REASON_UNKNOWN_OP = 1
REASON_UNKNOWN_TARGET = 2
REASON_OUT_OF_BOUNDS = 3
REASON_NOT_IN_THIS_STATE = 4
REASON_NOT_SUPPORTED = 5
REASON_FAILED = 6
REASON_TEXT = {
    REASON_NONE: "",
    REASON_UNKNOWN_OP: "unknown command",
    REASON_UNKNOWN_TARGET: "unknown parameter",
    REASON_OUT_OF_BOUNDS: "out of bounds (loop check)",
    REASON_NOT_IN_THIS_STATE: "not possible in the loop's current state",
    REASON_NOT_SUPPORTED: "not supported by this loop or driver",
    REASON_FAILED: "the loop could not apply it",
}


class MailboxFullError(Exception):
    """No free request slot: the loop has not taken the earlier commands yet."""


class Mailbox:
    """The shared-memory command mailbox (create in the loop's process, attach in the server's)."""

    def __init__(self, shm: shared_memory.SharedMemory, owner: bool) -> None:
        self._shm = shm
        self._owner = owner
        h = np.ndarray((HEADER_WORDS,), dtype="<u8", buffer=shm.buf)
        if int(h[_MAGIC]) != MAGIC or int(h[_VERSION]) != LAYOUT_VERSION:
            raise ValueError(f"shared memory {shm.name!r} is not a hilrt mailbox")
        self.header = h
        self.capacity = cap = int(h[_CAP])
        off = HEADER_WORDS * 8
        self.requests = np.ndarray((cap,), dtype=REQ_DTYPE, buffer=shm.buf, offset=off)
        off += cap * REQ_DTYPE.itemsize
        self.acks = np.ndarray((cap,), dtype=ACK_DTYPE, buffer=shm.buf, offset=off)
        # the loop's own copies of its indices (one reader of requests, one writer of acks)
        self._req_r = int(h[_REQ_R])
        self._ack_w = int(h[_ACK_W])
        # the server's copies
        self._req_w = int(h[_REQ_W])
        self._ack_r = int(h[_ACK_R])
        self._seq = 0

    @classmethod
    def create(cls, capacity: int = 16) -> Mailbox:
        """A new empty mailbox with ``capacity`` request and ack slots (owner: unlink it)."""
        if capacity < 1:
            raise ValueError("capacity must be >= 1")
        size = HEADER_WORDS * 8 + capacity * (REQ_DTYPE.itemsize + ACK_DTYPE.itemsize)
        shm = shared_memory.SharedMemory(name=segment_name("mailbox"), create=True, size=size)
        h = np.ndarray((HEADER_WORDS,), dtype="<u8", buffer=shm.buf)
        h[:] = 0
        h[_CAP] = capacity
        h[_VERSION] = LAYOUT_VERSION
        h[_MAGIC] = MAGIC
        return cls(shm, owner=True)

    @classmethod
    def attach(cls, name: str) -> Mailbox:
        return cls(shared_memory.SharedMemory(name=name), owner=False)

    @property
    def name(self) -> str:
        return self._shm.name

    def close(self) -> None:
        self.header = self.requests = self.acks = None  # type: ignore[assignment]
        with contextlib.suppress(BufferError):
            self._shm.close()

    def unlink(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            self._shm.unlink()

    # ------------------------------------------------------------ server side
    def submit(
        self, op: int, target: int = 0, value: float = 0.0, client: int = 0, text: str = ""
    ) -> int:
        """Queue one request; its sequence number. MailboxFullError when no slot is free.

        Server process only, one thread at a time (the caller holds its own lock).
        """
        w = self._req_w
        if w - int(self.header[_REQ_R]) >= self.capacity:
            raise MailboxFullError("command mailbox full (the loop has not taken earlier commands)")
        raw = text.encode()
        if len(raw) > TEXT_BYTES:
            raise ValueError(f"text longer than {TEXT_BYTES} bytes")
        self._seq += 1
        slot = self.requests[w % self.capacity]
        slot["seq"] = self._seq
        slot["op"] = op
        slot["target"] = target
        slot["client"] = client
        slot["value"] = value
        slot["text"] = raw
        self._req_w = w + 1
        self.header[_REQ_W] = w + 1  # publish after the slot is written
        return self._seq

    def take_acks(self) -> list[tuple[int, int, int, float]]:
        """Acks written by the loop since the last call: (seq, status, reason, value)."""
        out = []
        w = int(self.header[_ACK_W])
        self._ack_r = max(self._ack_r, w - self.capacity)  # overwritten ones are gone
        while self._ack_r < w:
            a = self.acks[self._ack_r % self.capacity]
            out.append((int(a["seq"]), int(a["status"]), int(a["reason"]), float(a["value"])))
            self._ack_r += 1
        self.header[_ACK_R] = self._ack_r
        return out

    # ------------------------------------------------------------ loop side
    def poll(self) -> int:
        """Slot index of the oldest unanswered request, or -1 when there is none.

        O(1), no array allocation. Answer it with :meth:`ack` (which frees the slot).
        """
        if self.header[_REQ_W] == self._req_r:
            return -1
        return self._req_r % self.capacity

    def ack(self, slot: int, status: int, reason: int, value: float) -> None:
        """Answer the request in ``slot`` (from :meth:`poll`) and free it.

        The ack ring has as many slots as the request ring and an ack is written only
        for a taken request, so it can only be full when the server stopped reading
        acks; the ack then overwrites the oldest unread one (the loop never waits).
        """
        a = self.acks[self._ack_w % self.capacity]
        a["seq"] = self.requests[slot]["seq"]
        a["status"] = status
        a["reason"] = reason
        a["value"] = value
        self._ack_w += 1
        self.header[_ACK_W] = self._ack_w
        self._req_r += 1
        self.header[_REQ_R] = self._req_r
