"""A read-only second reader of a :class:`~hilrt.rt.log.ring.ShmRing` (the live view's feed).

The tap copies records the producer has published without touching the ring's
read index: the logger stays the only consumer, the producer's back-pressure and
drop accounting are unchanged, and a tap that falls behind changes nothing for
either; it only loses records, which it counts. A record ``k`` lives in slot
``k % capacity`` until the producer writes record ``k + capacity``; the producer
may be writing record ``w`` (the published write index) at any moment, which
overwrites record ``w - capacity``. So after copying, the tap reloads the write
index ``w2`` and keeps only records ``k > w2 - capacity`` (same x86-64 ordering
argument as the ring itself).
"""

from __future__ import annotations

import numpy as np

from hilrt.rt.log.ring import ShmRing


class RingTap:
    """Copies new records of ``ring`` into a preallocated buffer (never consumes them)."""

    def __init__(self, ring: ShmRing, max_batch: int = 16384, from_start: bool = False) -> None:
        self.ring = ring
        self.max_batch = min(max_batch, ring.capacity)
        self._buf = np.empty((self.max_batch, ring.record_size), dtype=np.uint8)
        self.pos = 0 if from_start else ring.write_index
        self.lost = 0
        """records overwritten before the tap copied them"""

    def read(self) -> np.ndarray:
        """The next records (a view into the tap's buffer, valid until the next call)."""
        ring = self.ring
        cap = ring.capacity
        w = ring.write_index
        if w - self.pos > cap - 1:  # already overwritten (or being overwritten)
            skip = w - (cap - 1) - self.pos
            self.lost += skip
            self.pos += skip
        n = min(w - self.pos, self.max_batch)
        if n <= 0:
            return self._buf[:0]
        s = self.pos % cap
        first = min(n, cap - s)
        self._buf[:first] = ring.slots[s : s + first]
        if n > first:
            self._buf[first:n] = ring.slots[: n - first]
        w2 = ring.write_index
        bad = w2 - (cap - 1) - self.pos  # records below pos+bad may have been overwritten
        start = 0
        if bad > 0:
            start = min(bad, n)
            self.lost += start
        self.pos += n
        return self._buf[start:n]
