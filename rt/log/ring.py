"""Single-producer single-consumer ring of fixed-size records in POSIX shared memory.

Layout of the segment (all words little-endian uint64 unless noted)::

    header, 4 cache lines of 8 words (256 B):
      line 0  constants     magic, layout version, capacity, record_size, n_user
      line 1  producer      write_index, dropped, heartbeat, producer_done
      line 2  consumer      read_index, consumer_state, consumer_pid, max_fill
      line 3  control       stop_request (owner -> consumer),
                            loop_stop_request, loop_stop_reason (consumer -> loop)
    n_user int64 words      free counters (e.g. driver counters for the stats channel)
    padding to 64 B
    capacity slots of record_size bytes

The heartbeat the watchdog reads is ``beats + write_index + dropped``: every push, written
or dropped, advances it, so the loop needs no separate per-tick bump; a producer waiting
for room (:meth:`ShmRing.push_waiting`) beats while it waits, and ``producer_done`` says it
pushed its last record (nothing more to watch).

``write_index`` and ``read_index`` count records since creation (they never wrap;
the slot of record k is ``k % capacity``). The ring is full when
``write_index - read_index == capacity``: :meth:`ShmRing.push` then counts a drop
and returns False at once: the producer never blocks and never allocates arrays.

Memory ordering: the producer copies the record into its slot, *then* stores the
new write index (one aligned 8-byte store); the consumer loads the write index,
*then* copies the slots below it, *then* stores the new read index. This is
correct where stores become visible in program order and aligned 8-byte stores
are atomic: x86-64 (TSO), which is what this runs on. Python offers no memory
barriers, so on weakly ordered CPUs (aarch64) a consumer could in principle see
the index before the record bytes; there the GIL release/syscalls between a tick's
push and the logger's read make it very unlikely but not impossible. Only one
process may push and only one may read; the header words other than the
indices are advisory counters and flags (single writer each, torn reads impossible
for aligned words on x86-64).

:meth:`ShmRing.compiled_push` is the same push in C (rt/core/kernel.c ``hilrt_ring_push``, the
loop's per-tick hand-off where the kernel is built): there the index is published with a
release store and the consumer's index read with an acquire load, so the ordering holds
on weakly ordered CPUs too. It keeps the write index in the header alone; the Python push
re-reads it from there once a compiled push is bound, so both can push to one ring.
"""

from __future__ import annotations

import contextlib
import functools
import os
import time
from collections.abc import Callable
from multiprocessing import shared_memory

import numpy as np

from hilrt.rt.shmnames import segment_name

MAGIC = 0x48494C5254524E47  # "HILRTRNG"
LAYOUT_VERSION = 1
HEADER_WORDS = 32

# word indices
_MAGIC, _VERSION, _CAPACITY, _RECSIZE, _NUSER = 0, 1, 2, 3, 4
_WRITE, _DROPPED, _HEARTBEAT, _PRODUCER_DONE = 8, 9, 10, 11
_READ, _CSTATE, _CPID, _MAXFILL = 16, 17, 18, 19
_STOP, _LOOP_STOP, _LOOP_STOP_REASON = 24, 25, 26

# consumer_state values
CONSUMER_STARTING = 0
CONSUMER_RUNNING = 1
CONSUMER_FINISHED = 2
CONSUMER_FAILED = 3

LOOP_STOP_DISK_LOW = 1
"""loop_stop_reason: free disk space on the log filesystem fell below the threshold."""
LOOP_STOP_LOGGER_FAILED = 2
"""loop_stop_reason: the logger could not write (I/O error); the loop should stop."""


class ShmRing:
    """An SPSC ring of ``capacity`` records of ``record_size`` bytes in shared memory.

    Create in the producer's process with :meth:`create` (it owns and unlinks the
    segment), attach in the consumer with :meth:`attach` (by :attr:`name`).
    """

    def __init__(self, shm: shared_memory.SharedMemory, owner: bool) -> None:
        self._shm = shm
        self._owner = owner
        self.header = np.ndarray((HEADER_WORDS,), dtype="<u8", buffer=shm.buf)
        h = self.header
        if int(h[_MAGIC]) != MAGIC or int(h[_VERSION]) != LAYOUT_VERSION:
            raise ValueError(f"shared memory {shm.name!r} is not a hilrt ring v{LAYOUT_VERSION}")
        self.capacity = int(h[_CAPACITY])
        self.record_size = int(h[_RECSIZE])
        n_user = int(h[_NUSER])
        off = HEADER_WORDS * 8
        self.user = np.ndarray((n_user,), dtype="<i8", buffer=shm.buf, offset=off)
        """Free int64 words (counters) shared by both sides."""
        off = _slots_offset(n_user)
        self.slots = np.ndarray(
            (self.capacity, self.record_size), dtype=np.uint8, buffer=shm.buf, offset=off
        )
        self._w = int(h[_WRITE])  # producer's own copy of the write index
        self._r_seen = int(h[_READ])  # producer's last view of the read index
        self._compiled: tuple = ()
        """The compiled pushes' argument arrays (:meth:`compiled_push_args`), once bound."""

    # ------------------------------------------------------------------ lifecycle
    @classmethod
    def create(
        cls, capacity: int, record_size: int, n_user: int = 0, role: str = "ring"
    ) -> ShmRing:
        """A new zeroed ring (this process owns it: :meth:`unlink` when done), named
        ``hilrt-<pid>-<role>-<random>`` (hilrt.rt.shmnames)."""
        if capacity < 1 or record_size < 1 or n_user < 0:
            raise ValueError("capacity and record_size must be >= 1, n_user >= 0")
        size = _slots_offset(n_user) + capacity * record_size
        shm = shared_memory.SharedMemory(name=segment_name(role), create=True, size=size)
        h = np.ndarray((HEADER_WORDS,), dtype="<u8", buffer=shm.buf)
        h[:] = 0
        h[_CAPACITY] = capacity
        h[_RECSIZE] = record_size
        h[_NUSER] = n_user
        h[_VERSION] = LAYOUT_VERSION
        h[_MAGIC] = MAGIC
        ring = cls(shm, owner=True)
        # prefault: every slot page is backed and mapped now, not on the loop's first
        # pass through the ring (mlockall then keeps them; without it they stay resident
        # while in use)
        ring.slots.fill(0)
        return ring

    @classmethod
    def attach(cls, name: str) -> ShmRing:
        """Attach to an existing ring by its shared-memory name."""
        return cls(shared_memory.SharedMemory(name=name), owner=False)

    @property
    def name(self) -> str:
        """Shared-memory name to pass to :meth:`attach`."""
        return self._shm.name

    def close(self) -> None:
        """Drop this process's mapping (views into it become invalid)."""
        self.header = self.user = self.slots = None  # type: ignore[assignment]
        # BufferError: a caller still holds a view; the mapping then dies with the process
        with contextlib.suppress(BufferError):
            self._shm.close()

    def unlink(self) -> None:
        """Remove the segment's name (owner only; existing mappings stay valid)."""
        with contextlib.suppress(FileNotFoundError):
            self._shm.unlink()

    # ------------------------------------------------------------------ producer side
    def push(self, record: np.ndarray) -> bool:
        """Copy one record (uint8[record_size]) into the ring; False (drop counted) if full.

        Never blocks, allocates no array. Producer process only.
        """
        if self._compiled:  # pushes in C keep the write index in the header alone
            self._w = int(self.header[_WRITE])
        w = self._w
        if w - self._r_seen >= self.capacity:
            self._r_seen = int(self.header[_READ])
            if w - self._r_seen >= self.capacity:
                self.header[_DROPPED] += 1
                return False
        self.slots[w % self.capacity] = record
        w += 1
        self._w = w
        self.header[_WRITE] = w  # publish after the record is written
        return True

    def compiled_push(self, record: np.ndarray, ring_push) -> Callable[[], int]:
        """:meth:`push` of this one ``record`` buffer (uint8[record_size], contiguous) in
        C: ``ring_push`` is the compiled kernel's (hilrt.rt.core.kernel, ``Kernel.ring_push``),
        the same protocol, the write index kept in the header; returns the call, ``() ->
        1`` or 0 (full, a drop counted), one C call and no Python frame. Producer only;
        :meth:`push` stays usable beside it."""
        return functools.partial(ring_push, self.compiled_push_args(record))

    def compiled_push_args(self, record: np.ndarray) -> int:
        """The address of the argument array rt/core/kernel.c's ring push takes for this
        ``record`` buffer (``hilrt_ring_push``; the fused tick's ``P_RING``), kept alive
        with the ring. From then on :meth:`push` reads the write index from the header,
        so pushes in C and in Python mix on the ring. Producer only."""
        if record.dtype != np.uint8 or record.shape != (self.record_size,):
            raise ValueError(f"the record must be uint8[{self.record_size}]")
        if not record.flags.c_contiguous:
            raise ValueError("the record buffer must be contiguous")
        state = np.array(
            [self.capacity, self.record_size, self._r_seen, _WRITE, _DROPPED, _READ], np.int64
        )
        ptrs = np.array(
            [
                self.header.ctypes.data,
                self.slots.ctypes.data,
                record.ctypes.data,
                state.ctypes.data,
            ],
            dtype=np.uintp,
        )
        self._compiled = (*self._compiled, (ptrs, state, record))  # what the pointers name
        return int(ptrs.ctypes.data)

    def push_waiting(self, record: np.ndarray, timeout_s: float, poll_s: float = 1e-4) -> bool:
        """:meth:`push`, but when the ring is full first wait up to ``timeout_s`` for the
        consumer to make room (polling every ``poll_s``). For free runs, which have no
        deadline and so no reason to drop; False (drop counted) if still full after."""
        if self._compiled:
            self._w = int(self.header[_WRITE])
        w = self._w
        if w - self._r_seen >= self.capacity:
            deadline = time.monotonic() + timeout_s
            while True:
                self._r_seen = int(self.header[_READ])
                if w - self._r_seen < self.capacity or time.monotonic() >= deadline:
                    break
                self.header[_HEARTBEAT] += 1  # alive: waiting on the consumer, not stalled
                time.sleep(poll_s)
        return self.push(record)

    def beat(self) -> None:
        """Bump the heartbeat without a push (a push advances it by itself)."""
        self.header[_HEARTBEAT] += 1

    def request_stop(self) -> None:
        """Ask the consumer to drain and finish."""
        self.header[_STOP] = 1

    def producer_finished(self) -> None:
        """The producer pushed its last record: its heartbeat stops for good, not stalls."""
        self.header[_PRODUCER_DONE] = 1

    @property
    def producer_done(self) -> bool:
        """True once :meth:`producer_finished` was called."""
        return bool(self.header[_PRODUCER_DONE])

    @property
    def loop_stop_requested(self) -> bool:
        """The consumer asks the producer (loop) to stop safely (e.g. disk full)."""
        return bool(self.header[_LOOP_STOP])

    # ------------------------------------------------------------------ consumer side
    def pending(self) -> int:
        """Records waiting to be read."""
        return int(self.header[_WRITE]) - int(self.header[_READ])

    def peek(self, max_n: int | None = None) -> list[np.ndarray]:
        """Zero-copy views of up to ``max_n`` waiting records (1 or 2 segments, in order).

        The slots stay owned by the consumer until :meth:`advance` is called.
        """
        r = int(self.header[_READ])
        n = int(self.header[_WRITE]) - r
        if n > int(self.header[_MAXFILL]):  # all waiting, not just what this read takes
            self.header[_MAXFILL] = n
        if max_n is not None:
            n = min(n, max_n)
        if n <= 0:
            return []
        s = r % self.capacity
        first = min(n, self.capacity - s)
        segs = [self.slots[s : s + first]]
        if n > first:
            segs.append(self.slots[: n - first])
        return segs

    def advance(self, n: int) -> None:
        """Release ``n`` records read through :meth:`peek` to the producer."""
        self.header[_READ] = int(self.header[_READ]) + n

    def read_into(self, out: np.ndarray) -> int:
        """Copy up to ``len(out)`` waiting records into ``out`` (n, record_size); return n."""
        k = 0
        for seg in self.peek(len(out)):
            out[k : k + len(seg)] = seg
            k += len(seg)
        if k:
            self.advance(k)
        return k

    def read(self, max_n: int | None = None) -> np.ndarray:
        """A copy of up to ``max_n`` waiting records as an (n, record_size) array."""
        segs = self.peek(max_n)
        if not segs:
            return np.empty((0, self.record_size), dtype=np.uint8)
        out = np.concatenate(segs) if len(segs) > 1 else segs[0].copy()
        self.advance(len(out))
        return out

    def set_consumer_state(self, state: int) -> None:
        self.header[_CPID] = os.getpid()
        self.header[_CSTATE] = state

    def request_loop_stop(self, reason: int) -> None:
        """Consumer asks the loop to stop safely (checked by the loop once per tick)."""
        self.header[_LOOP_STOP_REASON] = reason
        self.header[_LOOP_STOP] = 1

    # ------------------------------------------------------------------ counters
    @property
    def write_index(self) -> int:
        return int(self.header[_WRITE])

    @property
    def read_index(self) -> int:
        return int(self.header[_READ])

    @property
    def dropped(self) -> int:
        """Records refused because the ring was full."""
        return int(self.header[_DROPPED])

    @property
    def heartbeat(self) -> int:
        """Advances with every push (written or dropped) and every :meth:`beat`."""
        h = self.header
        return int(h[_HEARTBEAT]) + int(h[_WRITE]) + int(h[_DROPPED])

    @property
    def stop_requested(self) -> bool:
        return bool(self.header[_STOP])

    @property
    def consumer_state(self) -> int:
        return int(self.header[_CSTATE])

    @property
    def max_fill(self) -> int:
        """Most records the consumer found waiting at once."""
        return int(self.header[_MAXFILL])

    @property
    def loop_stop_reason(self) -> int:
        return int(self.header[_LOOP_STOP_REASON])


def _slots_offset(n_user: int) -> int:
    off = HEADER_WORDS * 8 + 8 * n_user
    return (off + 63) // 64 * 64
