"""The shared-memory ring: order, wrap-around, drops, zero-copy reads, a real
second process, and no allocation on the producer's path."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import tracemalloc

import numpy as np
import pytest

from hilrt.rt.log.ring import ShmRing


def record(k: int, size: int) -> np.ndarray:
    return ((np.arange(size) + k * 7) % 251).astype(np.uint8)


@pytest.fixture
def ring():
    r = ShmRing.create(capacity=7, record_size=16, n_user=2)
    yield r
    r.close()
    r.unlink()


def test_order_and_wraparound(ring):
    rng = np.random.default_rng(0)
    k_push = k_read = 0
    for _ in range(200):
        for _ in range(int(rng.integers(0, 8))):
            if ring.push(record(k_push, 16)):
                k_push += 1
        batch = ring.read(int(rng.integers(1, 9)))
        for row in batch:
            assert np.array_equal(row, record(k_read, 16))
            k_read += 1
    rest = ring.read()
    for row in rest:
        assert np.array_equal(row, record(k_read, 16))
        k_read += 1
    assert k_read == k_push > 300
    assert ring.write_index == ring.read_index == k_push


def test_full_ring_drops_without_overwriting(ring):
    for k in range(7):
        assert ring.push(record(k, 16))
    assert not ring.push(record(99, 16))
    assert not ring.push(record(100, 16))
    assert ring.dropped == 2 and ring.pending() == 7
    got = ring.read()
    assert [int(r[0]) for r in got] == [int(record(k, 16)[0]) for k in range(7)]
    assert ring.push(record(7, 16))  # room again


def test_peek_is_zero_copy_and_advance_releases(ring):
    for k in range(5):
        ring.push(record(k, 16))
    ring.read(4)
    for k in range(5, 11):  # wraps: slots 5, 6, 0, 1, 2, 3
        ring.push(record(k, 16))
    segs = ring.peek()
    assert len(segs) == 2 and sum(len(s) for s in segs) == 7
    assert all(np.shares_memory(s, ring.slots) for s in segs)
    assert ring.max_fill == 7
    ring.advance(7)
    assert ring.pending() == 0
    out = np.zeros((4, 16), dtype=np.uint8)
    assert ring.read_into(out) == 0


def test_flags_counters_and_attach(ring):
    other = ShmRing.attach(ring.name)
    try:
        assert (other.capacity, other.record_size) == (7, 16)
        ring.user[1] = -5
        assert other.user[1] == -5
        ring.beat()
        ring.beat()
        assert other.heartbeat == 2
        assert not other.stop_requested
        ring.request_stop()
        assert other.stop_requested
        other.request_loop_stop(3)
        assert ring.loop_stop_requested and ring.loop_stop_reason == 3
    finally:
        other.close()


def test_attach_rejects_foreign_memory():
    from multiprocessing import shared_memory

    shm = shared_memory.SharedMemory(create=True, size=4096)
    try:
        with pytest.raises(ValueError, match="not a hilrt ring"):
            ShmRing.attach(shm.name)
    finally:
        shm.close()
        shm.unlink()


def test_push_allocates_nothing(ring):
    big = ShmRing.create(capacity=4096, record_size=272)
    rec = np.zeros(272, dtype=np.uint8)
    try:
        big.push(rec)  # warm up
        tracemalloc.start()
        base, _ = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        for _ in range(2000):
            big.push(rec)
            big.beat()
        cur, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        assert cur - base < 256  # nothing retained
        assert peak - base < 256  # and no temporary array (a copy would be > 272 B)
    finally:
        big.close()
        big.unlink()


def test_real_second_process_producer():
    """A separate Python process pushes 50000 numbered records as fast as it can;
    every record arrives intact and in order, or is counted as dropped."""
    n, size = 50000, 272
    cons = ShmRing.create(capacity=1024, record_size=size)
    code = textwrap.dedent(
        f"""
        import numpy as np
        from hilrt.rt.log.ring import ShmRing
        r = ShmRing.attach({cons.name!r})
        rec = np.zeros({size}, dtype=np.uint8)
        words = rec.view("<u8")
        for k in range({n}):
            words[:] = k
            r.push(rec)
        r.request_stop()
        r.close()
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", code])
    try:
        got = []
        out = np.empty((512, size), dtype=np.uint8)
        while True:
            stop = cons.stop_requested
            k = cons.read_into(out)
            if k:
                words = out[:k].view("<u8")
                assert np.all(words == words[:, :1])  # no torn record
                got.append(words[:, 0].copy())
            elif stop:
                break
        assert proc.wait(60) == 0
        seq = np.concatenate(got)
        assert np.all(np.diff(seq.astype(np.int64)) > 0)
        assert len(seq) + cons.dropped == n
    finally:
        cons.close()
        cons.unlink()


def test_push_waiting_waits_for_room_and_drops_only_after_the_timeout():
    """Free runs wait for the consumer instead of dropping; a consumer that never reads
    costs one counted drop after the timeout, never a hang."""
    import threading
    import time

    r = ShmRing.create(capacity=2, record_size=8)
    try:
        rec = np.arange(8, dtype=np.uint8)
        assert r.push(rec) and r.push(rec)  # full now
        t0 = time.monotonic()
        reader = threading.Timer(0.2, lambda: r.read(1))
        reader.start()
        assert r.push_waiting(rec, timeout_s=10.0)  # waited for the read, then written
        assert time.monotonic() - t0 >= 0.15 and r.dropped == 0 and r.pending() == 2
        reader.join()
        t0 = time.monotonic()
        assert not r.push_waiting(rec, timeout_s=0.1)  # nobody reads: dropped after 0.1 s
        assert 0.09 <= time.monotonic() - t0 < 5.0 and r.dropped == 1
    finally:
        r.close()
        r.unlink()


def test_compiled_push_is_the_same_protocol_and_mixes_with_the_python_push(ring, compiled_kernel):
    """The C push (rt/core/kernel.c) beside the Python one on one ring: order, wrap-around,
    a full ring drops without overwriting, counters and heartbeat, read back by the
    consumer's own read."""
    k = compiled_kernel
    buf = np.zeros(16, dtype=np.uint8)
    c_push = ring.compiled_push(buf, k.ring_push)
    rng = np.random.default_rng(3)
    k_push = k_read = 0
    beats = ring.heartbeat
    for _ in range(300):
        for _ in range(int(rng.integers(0, 9))):
            buf[:] = record(k_push, 16)
            ok = c_push() if rng.random() < 0.7 else ring.push(buf)
            k_push += bool(ok)
        for row in ring.read(int(rng.integers(1, 9))):
            assert np.array_equal(row, record(k_read, 16))
            k_read += 1
    for row in ring.read():
        assert np.array_equal(row, record(k_read, 16))
        k_read += 1
    assert k_read == k_push > 300 and ring.write_index == ring.read_index == k_push
    assert ring.heartbeat - beats == k_push + ring.dropped  # every push, kept or dropped
    dropped = ring.dropped
    for j in range(7):
        buf[:] = record(1000 + j, 16)
        assert c_push() == 1
    buf[:] = record(99, 16)
    assert c_push() == 0 and not ring.push(buf)
    assert ring.dropped == dropped + 2 and ring.pending() == 7
    assert [int(r[0]) for r in ring.read()] == [int(record(1000 + j, 16)[0]) for j in range(7)]


def test_compiled_push_to_a_real_second_process_consumer(compiled_kernel):
    """The loop's side in C, the logger's side in another process (attach, read): every
    record arrives intact and in order, or is counted as dropped."""
    k = compiled_kernel
    n, size = 50000, 272
    prod = ShmRing.create(capacity=1024, record_size=size)
    code = textwrap.dedent(
        f"""
        import numpy as np, sys
        from hilrt.rt.log.ring import ShmRing
        r = ShmRing.attach({prod.name!r})
        out = np.empty((512, {size}), dtype=np.uint8)
        seq = []
        while True:
            stop = r.stop_requested
            k = r.read_into(out)
            if k:
                words = out[:k].view("<u8")
                assert np.all(words == words[:, :1]), "torn record"
                seq.extend(int(v) for v in words[:, 0])
            elif stop:
                break
        assert all(b > a for a, b in zip(seq, seq[1:])), "out of order"
        print(len(seq))
        r.close()
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        rec = np.zeros(size, dtype=np.uint8)
        words = rec.view("<u8")
        push = prod.compiled_push(rec, k.ring_push)
        for j in range(n):
            words[:] = j
            push()
        prod.request_stop()
        out, _ = proc.communicate(timeout=60)
        assert proc.returncode == 0
        assert int(out) + prod.dropped == n and int(out) > 0
    finally:
        prod.close()
        prod.unlink()


def test_compiled_push_refuses_a_buffer_of_another_shape(ring, compiled_kernel):
    k = compiled_kernel
    with pytest.raises(ValueError):
        ring.compiled_push(np.zeros(15, dtype=np.uint8), k.ring_push)
    with pytest.raises(ValueError):
        ring.compiled_push(np.zeros(32, dtype=np.uint8)[::2], k.ring_push)
