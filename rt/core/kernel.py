"""The compiled tick (rt/core/kernel.c, built at install): find, validate, bind, self-check.

One library, one copy of the arithmetic, two users: the free-running batch path
(hilrt.rt.core.batch, ``run``) and the tick loop (rt/core/loop.py, :class:`TickStep`: ``check``
and ``tick``). The real-time loop also hands its tick records to the logger's ring through it
(``ring_push``) and sleeps through it (``sleep_until``: the wake-up time is read in C
right after the sleep, as cyclictest reads it; :class:`hilrt.rt.core.realtime.CompiledSleeper`).
With a driver that offers compiled I/O (:class:`hilrt.rt.driver.interface.CompiledIO`: its
read and write as C functions) a quiet tick is one call from the sleep (or the wake-up) to
the push (``fused``, :meth:`TickStep.bind_fused`) and the batch path runs on it; the kernel
knows no plant.
:func:`open_extension` finds, validates and loads such a compiled module (this one, or a
driver's own) the same way.

The package's build (setup.py) compiles ``kernel.c`` into the extension module
:data:`MODULE` (``-O2 -ffp-contract=off -fno-fast-math``: no fused multiply-add), installed
with the package; nothing is compiled or cached at run time. :func:`load` finds the module's
file without importing it, checks that it is a whole ELF shared object, loads it first in a
child process (a bad file kills the child, never the loop), then binds it with ctypes. The
kernel's products must be numpy's to the last bit, so it calls the very BLAS numpy is linked
to: the ILP64 ``scipy_cblas_dgemv64_`` / ``scipy_cblas_ddot64_`` of numpy's bundled OpenBLAS,
found among the libraries this process has loaded, checked against ``ndarray.dot`` on random
products of the shapes the loop uses. Any failure makes :func:`load` return None with the
reason in :data:`unavailable_reason`, and the loop runs the Python tick (slower). Before a
run drives anything, :func:`hilrt.rt.core.kernel_check.verify` compares the kernel's own
arithmetic with the Python tick's on the run's controller and limits (:func:`refuse` on a
mismatch).

``HILRT_KERNEL=0`` in the environment disables the kernel (the Python tick only).
"""

from __future__ import annotations

import ctypes
import functools
import importlib.util
import os
import re
import struct
import subprocess
import sys
from enum import IntEnum
from pathlib import Path

import numpy as np

from hilrt.rt.driver.interface import CompiledIO
from hilrt.rt.formats import logschema as ls

MODULE = "hilrt.rt.core._kernel"
"""The compiled tick's extension module (setup.py builds it from kernel.c at install)."""
FIX = (
    "install a C compiler and the Python headers (Debian: apt install gcc python3-dev), "
    "then reinstall hilrt"
)
"""What makes the compiled tick available where it was not built."""
SYMBOLS = (
    "hilrt_kernel_layout",
    "hilrt_kernel_run",
    "hilrt_kernel_check",
    "hilrt_kernel_tick",
    "hilrt_rows_read",
    "hilrt_rows_write",
    "hilrt_ring_push",
    "hilrt_sleep_until",
    "hilrt_tick_fused",
)
"""The functions the kernel file must export."""
PROBE_TIMEOUT_S = 60.0
"""Bound on the child process that loads the kernel file first (a loaded 2-core machine)."""
DGEMV, DDOT = "scipy_cblas_dgemv64_", "scipy_cblas_ddot64_"
"""The CBLAS entry points of numpy's bundled OpenBLAS (64-bit integers)."""

ARGS_HEADER = Path(__file__).with_name("kernel_args.h")
"""The argument layout, declared once (kernel.c includes it; shipped beside this module)."""


def read_layout(header: Path = ARGS_HEADER) -> dict[str, tuple[str, ...]]:
    """The lists of ``header`` (``#define HILRT_<LIST>(X)`` with entries ``X(NAME)``): list
    name -> its entries in slot order (kernel.c's ``hilrt_kernel_layout`` in the same form)."""
    lists: dict[str, tuple[str, ...]] = {}
    for block in re.findall(r"^#define HILRT_(\w+)\(X\)((?:.*\\\n)*.*)$", header.read_text(), re.M):
        lists[block[0]] = tuple(re.findall(r"X\((\w+)\)", block[1]))
    return lists


def parse_layout(text: str) -> dict[str, tuple[str, ...]]:
    """``hilrt_kernel_layout()``'s text (a line per list: its name, then its entries)."""
    return {name: tuple(entries) for name, *entries in (ln.split() for ln in text.splitlines())}


LAYOUT = read_layout()
"""This side's argument layout, from :data:`ARGS_HEADER`."""


def slots(
    name: str, of: str, first: int = 0, step: int = 1, layout: dict | None = None
) -> type[IntEnum]:
    """The entries of ``layout``'s (default :data:`LAYOUT`) list ``of`` as ints: ``first``,
    ``first + step``, ..."""
    entries = (LAYOUT if layout is None else layout)[of]
    return IntEnum(name, [(n, first + step * i) for i, n in enumerate(entries)])


P = slots("P", "POINTERS")
"""Pointer slots (``p[P.CM]``; kernel.c's ``P_CM``)."""
W = slots("W", "WORDS")
"""int64 word slots (``w[W.NC]``; kernel.c's ``W_NC``)."""
F = slots("F", "DOUBLES")
"""Double slots (``f[F.LIMIT]``; kernel.c's ``F_LIMIT``)."""
R = slots("R", "REASONS")
"""Why a batch ended (``w[W.REASON]``): all ticks run; a non-finite leg reading or controller
output (that tick left to Python); the state-norm watchdog tripped or a leg saturated (that
tick done)."""
C = slots("C", "COUNTERS")
"""The driver's counters (``p[P.COUNTS]``, int64; :attr:`CompiledIO.counters`): next block
row, the block's edge row, the driver's tick."""
FUSED = slots("FUSED", "FUSED", -1, -1)
"""``hilrt_tick_fused``'s results besides a compute time: NOT_RUN, nothing done but the
sleep (the Python tick runs it); NOT_PUSHED, done but not pushed (a free run's full ring:
push and wait); NOT_SLEPT, its sleep failed (``-errno`` in ``w[W.WOKE]``), nothing done."""

unavailable_reason = ""
"""Why :func:`load` returned None (empty once it has loaded)."""
_loaded: Kernel | None = None
_tried = False


class Kernel:
    """The bound kernel: ``run(ptrs, words, doubles, n)`` -> ticks done (see kernel.c)."""

    def __init__(self, lib: ctypes.CDLL, dgemv: int, ddot: int, path: Path):
        self.path = path
        self._run = lib.hilrt_kernel_run
        self._run.argtypes = (
            ctypes.POINTER(ctypes.c_void_p),
            ctypes.POINTER(ctypes.c_int64),
            ctypes.POINTER(ctypes.c_double),
            ctypes.c_int64,
        )
        self._run.restype = ctypes.c_int64
        self.dgemv, self.ddot = dgemv, ddot
        self.check = lib.hilrt_kernel_check
        """``check(p)`` (p: the pointer array's address, an int) -> bit 0: a leg reading
        NaN/inf or a leg channel invalid; bit 1: any channel invalid."""
        self.check.argtypes, self.check.restype = (ctypes.c_void_p,), ctypes.c_int64
        self.tick = lib.hilrt_kernel_tick
        """``tick(p, scale)`` -> the clipped legs' mask, or -1: the controller's output is
        not finite (see kernel.c)."""
        self.tick.argtypes = (ctypes.c_void_p, ctypes.c_double)
        self.tick.restype = ctypes.c_int64
        self.rows_read, self.rows_write = (
            address(lib, "hilrt_rows_read"),
            address(lib, "hilrt_rows_write"),
        )
        """A replay of rows as compiled I/O (no driver: the known-answer check's readings)."""
        self.ring_push = lib.hilrt_ring_push
        """``ring_push(p)`` -> 1, or 0 (full: a drop counted): the log ring's push in C
        (:meth:`hilrt.rt.log.ring.ShmRing.compiled_push` builds ``p``)."""
        self.ring_push.argtypes, self.ring_push.restype = (ctypes.c_void_p,), ctypes.c_int64
        self.sleep_until = lib.hilrt_sleep_until
        """``sleep_until(deadline_ns)`` -> the wake-up time (ns, CLOCK_MONOTONIC, read right
        after ``clock_nanosleep`` returns), or -errno (see kernel.c and
        :class:`hilrt.rt.core.realtime.CompiledSleeper`)."""
        self.sleep_until.argtypes, self.sleep_until.restype = (ctypes.c_int64,), ctypes.c_int64
        self.fused = lib.hilrt_tick_fused
        """``fused(p, k, deadline_ns, t_start_ns, lat_ns)`` -> the compute time (ns) or a
        :data:`FUSED` result: one whole quiet tick, after a sleep to ``deadline_ns`` unless it
        is -1 (see kernel.c, :meth:`TickStep.bind_fused`)."""
        i64 = ctypes.c_int64
        self.fused.argtypes = (ctypes.c_void_p, i64, i64, i64, i64)
        self.fused.restype = ctypes.c_int64

    def args(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Fresh argument arrays (pointers as uintp, int64 words, doubles), the BLAS set."""
        p = np.zeros(len(P), dtype=np.uintp)
        w, f = np.zeros(len(W), dtype=np.int64), np.zeros(len(F))
        p[P.DGEMV], p[P.DDOT] = self.dgemv, self.ddot
        p[P.WORDS], p[P.DOUBLES] = w.ctypes.data, f.ctypes.data
        return p, w, f

    def bind(self, p: np.ndarray, w: np.ndarray, f: np.ndarray):
        """``run(n)`` on these argument arrays (their pointers converted once) -> ticks done."""
        run = self._run
        pp = p.ctypes.data_as(ctypes.POINTER(ctypes.c_void_p))
        wp = w.ctypes.data_as(ctypes.POINTER(ctypes.c_int64))
        fp = f.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        return lambda n: run(pp, wp, fp, n)


class TickStep:
    """The compiled step of one real-time tick, bound to a loop's buffers once before the
    first tick: ``check(ptr)`` and ``tick(ptr, scale)`` (ctypes functions, argtypes set)
    with ``ptr`` the pointer array's address (an int), so a tick allocates nothing and
    looks nothing up. :meth:`bind_controller` points it at a controller's state (again
    after a reload, and at the start of every stretch of ticks: the batch path flips the
    controller's phase)."""

    def __init__(
        self,
        kernel: Kernel,
        leg: np.ndarray,
        valid: np.ndarray,
        rec_buf: np.ndarray,
        force_offset: int,
        current_offset: int,
        saturations: np.ndarray,
        inv_km: float,
        limit_a: float,
    ):
        for a, dt in ((leg, np.float64), (valid, np.bool_), (saturations, np.int64)):
            if a.dtype != dt or not a.flags.c_contiguous:
                raise ValueError("the tick kernel needs contiguous buffers of its types")
        self.p, self.w, self.f = kernel.args()
        p, w, f = self.p, self.w, self.f
        self._keep = (leg, valid, rec_buf, saturations)  # the buffers the pointers name
        p[P.LEG], p[P.VALID], p[P.REC] = leg.ctypes.data, valid.ctypes.data, rec_buf.ctypes.data
        p[P.SATCOUNT] = saturations.ctypes.data
        w[W.OFF_FORCE], w[W.OFF_CUR] = force_offset, current_offset
        f[F.INVKM], f[F.LIMIT] = inv_km, limit_a
        f[F.LIMIT2] = limit_a * limit_a  # the Amplifier's own fast-path bound
        self.ptr = int(p.ctypes.data)
        self.check, self.tick = kernel.check, kernel.tick
        self._kernel = kernel
        self.fused = None
        """``fused(ptr, k, deadline_ns, t_start_ns, lat_ns)`` once :meth:`bind_fused` ran
        (else None)."""
        self.woke_ns = functools.partial(self.w.item, int(W.WOKE))
        """``woke_ns()``: the wake-up time of the fused call's sleep (ns), as a Python int."""
        self._ctrl: tuple = ()

    def bind_fused(
        self,
        io: CompiledIO,
        compute_record: np.ndarray,
        ring_args: int,
        ring_wait: bool,
    ) -> None:
        """Set up :attr:`fused` (``hilrt_tick_fused``) on a driver's compiled I/O, the record's
        field offsets, the compute-time ring (int64, a power of two long) and the log ring's
        push arguments (:meth:`hilrt.rt.log.handle.LogHandle.tick_ring_args`; 0: no log).
        ``ring_wait`` (free runs): a full ring returns FUSED.NOT_PUSHED instead of dropping."""
        n = len(compute_record)
        counters = io.counters
        if compute_record.dtype != np.int64 or n & (n - 1) or counters.dtype != np.int64:
            raise ValueError("the fused tick needs int64 counters and a 2**n compute ring")
        p, w = self.p, self.w
        self._fused_keep = (io, compute_record)
        set_driver_io(p, w, io)
        p[P.COUNTS], p[P.COMP] = counters.ctypes.data, compute_record.ctypes.data
        p[P.RING] = ring_args
        w[W.T0], w[W.COMPMASK] = io.t0_ns, n - 1
        w[W.RINGWAIT] = int(ring_wait)
        set_record_offsets(w)
        self.fused = self._kernel.fused

    def set_fused_mode(self, enable: bool, gate: float, offsets: np.ndarray | None) -> None:
        """What the fused tick applies until the next call: the output on (``enable``) at
        scale ``gate``, and the leg offsets subtracted (float64[6], m/s^2; None: none)."""
        if offsets is not None and (offsets.dtype != np.float64 or not offsets.flags.c_contiguous):
            raise ValueError("the offsets must be contiguous float64")
        self._offsets_keep = offsets
        self.w[W.ENABLE], self.f[F.GATE] = int(enable), gate
        self.p[P.OFFSETS] = 0 if offsets is None else offsets.ctypes.data

    @property
    def fused_ticks(self) -> int:
        """Ticks the fused call ran to the end (counted in C; those it handed back are not)."""
        return int(self.w[W.FUSED])

    def bind_controller(
        self, m: np.ndarray, v: np.ndarray, w: np.ndarray, phase: list[int], n_states: int
    ) -> None:
        """Step from x[k] in the phase's buffer (``v`` at phase 0) into the other one."""
        src, dst = (v, w) if phase[0] == 0 else (w, v)
        self._ctrl = (m, src, dst)
        p = self.p
        p[P.CM], p[P.CV], p[P.CW] = m.ctypes.data, src.ctypes.data, dst.ctypes.data
        self.w[W.NC] = n_states


def set_driver_io(p: np.ndarray, w: np.ndarray, io: CompiledIO) -> None:
    """A driver's compiled read and write, their context and its period into the arguments:
    what the batch kernel and the fused tick read and step the plant with."""
    p[P.IOREAD], p[P.IOWRITE], p[P.IOCTX] = io.read, io.write, io.context
    w[W.PERIOD] = io.period_ns


def address(lib: ctypes.CDLL, name: str) -> int:
    """The address of ``lib``'s function ``name`` (for a pointer slot)."""
    return int(ctypes.cast(lib[name], ctypes.c_void_p).value)


def set_record_offsets(w: np.ndarray) -> None:
    """The tick record's field offsets (hilrt.rt.formats.logschema) into the words."""
    offsets = ls.FIELD_OFFSETS
    for slot, name in (
        (W.OFF_TICK, "tick"),
        (W.OFF_T, "t_ns"),
        (W.OFF_READ, "leg_accel_mps2"),
        (W.OFF_EXC, "excitation_mps2"),
        (W.OFF_FORCE, "force_cmd_n"),
        (W.OFF_CUR, "current_cmd_a"),
        (W.OFF_SAT, "saturated_mask"),
        (W.OFF_LAT, "wake_latency_ns"),
        (W.OFF_COMP, "compute_ns"),
    ):
        w[slot] = offsets[name]
    w[W.RECSIZE] = ls.RECORD_SIZE


def module_path(module: str = MODULE) -> Path | None:
    """The installed compiled module's file (found without importing it), or None: not built."""
    spec = importlib.util.find_spec(module)
    return None if spec is None or spec.origin is None else Path(spec.origin)


def check_file(path: Path) -> None:
    """OSError unless ``path`` is a whole 64-bit little-endian ELF shared object: its
    program and section header tables and every segment lie inside the file (a truncated
    file mapped by the dynamic loader faults with SIGBUS when a missing page is touched)."""
    data = path.read_bytes()
    if len(data) < 64 or data[:4] != b"\x7fELF" or data[4] != 2 or data[5] != 1:
        raise OSError(f"{path}: not a 64-bit little-endian ELF file")
    if struct.unpack_from("<H", data, 16)[0] != 3:  # ET_DYN
        raise OSError(f"{path}: not a shared object")
    phoff, shoff = struct.unpack_from("<QQ", data, 32)
    phentsize, phnum, shentsize, shnum = struct.unpack_from("<HHHH", data, 54)
    size = len(data)
    if phoff + phnum * phentsize > size or shoff + shnum * shentsize > size:
        raise OSError(f"{path}: truncated ({size} bytes; its header tables reach further)")
    for i in range(phnum):
        offset, _, _, filesz = struct.unpack_from("<QQQQ", data, phoff + i * phentsize + 8)
        if offset + filesz > size:
            raise OSError(f"{path}: truncated ({size} bytes; a segment ends at {offset + filesz})")


_PROBE = """import ctypes, sys
lib = ctypes.CDLL(sys.argv[1])
missing = [s for s in sys.argv[3:] if not hasattr(lib, s)]
if missing:
    sys.exit("not the " + sys.argv[2] + ": no " + ", ".join(missing))
"""


def check_layout(
    compiled: dict[str, tuple[str, ...]],
    layout: dict[str, tuple[str, ...]] = LAYOUT,
    header: Path = ARGS_HEADER,
) -> None:
    """OSError unless the module was compiled with ``layout`` (read from ``header``): every
    list, every slot's name at its index (two swapped slots would hand the kernel each
    other's values)."""
    for name in sorted(layout.keys() | compiled.keys()):
        ours, theirs = layout.get(name, ()), compiled.get(name, ())
        for i in range(max(len(ours), len(theirs))):
            want = ours[i] if i < len(ours) else "nothing"
            got = theirs[i] if i < len(theirs) else "nothing"
            if want != got:
                raise OSError(
                    f"compiled with another argument layout: {name} slot {i} is {got}, "
                    f"{header.name} says {want}"
                )


def probe(path: Path, symbols: tuple[str, ...] = SYMBOLS, what: str = "hilrt kernel") -> None:
    """Load ``path`` in a child process first and look up ``symbols``: OSError when the
    child fails or dies (a bad file kills the child, not this process)."""
    try:
        done = subprocess.run(
            [sys.executable, "-I", "-S", "-c", _PROBE, str(path), what, *symbols],
            capture_output=True,
            text=True,
            timeout=PROBE_TIMEOUT_S,
            check=False,
        )
    except subprocess.TimeoutExpired as exc:
        raise OSError(f"{path}: loading it did not finish in {PROBE_TIMEOUT_S:g} s") from exc
    if done.returncode < 0:
        raise OSError(f"{path}: loading it killed a test process (signal {-done.returncode})")
    if done.returncode != 0:
        lines = done.stderr.strip().splitlines() or ["no output"]
        raise OSError(f"{path}: cannot be loaded: {lines[-1]}")


def open_extension(
    path: Path,
    symbols: tuple[str, ...],
    layout_symbol: str,
    header: Path,
    what: str,
) -> ctypes.CDLL:
    """A compiled module's file, checked whole (:func:`check_file`), loaded first in a child
    process (:func:`probe`: ``symbols``, ``what`` it should be), then here, and its compiled
    layout (``layout_symbol()``'s text) compared with ``header``'s lists: OSError on any
    failure. This kernel's :func:`load` and a driver's compiled I/O use it alike."""
    check_file(path)
    probe(path, symbols, what)
    lib = ctypes.CDLL(str(path))
    layout_fn = lib[layout_symbol]
    layout_fn.restype = ctypes.c_char_p
    check_layout(parse_layout(layout_fn().decode()), read_layout(header), header)
    return lib


def _numpy_blas() -> ctypes.CDLL:
    """numpy's BLAS library, as loaded in this process (its path from /proc/self/maps)."""
    np.ones(2).dot(np.ones(2))  # make sure it is loaded
    with open("/proc/self/maps") as maps:
        paths = {line.split()[-1] for line in maps if "openblas" in line and ".so" in line}
    for path in sorted(paths):
        lib = ctypes.CDLL(path)
        if hasattr(lib, DGEMV) and hasattr(lib, DDOT):
            return lib
    raise OSError(f"numpy's BLAS with {DGEMV} not found among the loaded libraries")


def _self_check(kernel: Kernel, lib: ctypes.CDLL) -> None:
    """The kernel's BLAS calls reproduce ``ndarray.dot`` bit for bit (random products)."""
    i64, dbl, ptr = ctypes.c_int64, ctypes.c_double, ctypes.c_void_p
    gemv = ctypes.CFUNCTYPE(
        None, ctypes.c_int, ctypes.c_int, i64, i64, dbl, ptr, i64, ptr, i64, dbl, ptr, i64
    )(kernel.dgemv)
    dot = ctypes.CFUNCTYPE(dbl, i64, ptr, i64, ptr, i64)(kernel.ddot)
    rng = np.random.default_rng(1)
    for m, n in ((12, 33), (6, 6), (30, 30), (40, 52), (12, 80), (90, 96), (3, 200)):
        a = rng.standard_normal((m, n)) * 10.0 ** rng.integers(-6, 6, (m, n))
        x = rng.standard_normal(n)
        want = a.dot(x)
        got = np.empty(m)
        gemv(101, 111, m, n, 1.0, a.ctypes.data, n, x.ctypes.data, 1, 0.0, got.ctypes.data, 1)
        if want.tobytes() != got.tobytes():
            raise ArithmeticError(f"BLAS dgemv {m}x{n} differs from numpy's dot")
        if dot(n, x.ctypes.data, 1, x.ctypes.data, 1) != x.dot(x):
            raise ArithmeticError(f"BLAS ddot of {n} differs from numpy's dot")


def load(path: Path | None = None) -> Kernel | None:
    """The kernel, found, validated, bound and checked once per process; None when not
    available (see :data:`unavailable_reason`). ``path``: load that file instead of the
    installed module (a fresh attempt; for tests and ``hilrt doctor``)."""
    global _loaded, _tried, unavailable_reason
    if _tried and path is None:
        return _loaded
    _tried, _loaded, unavailable_reason = True, None, ""
    if path is None and os.environ.get("HILRT_KERNEL", "1") == "0":
        unavailable_reason = "disabled (HILRT_KERNEL=0)"
        return None
    path = module_path() if path is None else path
    if path is None:
        unavailable_reason = f"not built at install; fix: {FIX}"
        return None
    try:
        lib = open_extension(path, SYMBOLS, "hilrt_kernel_layout", ARGS_HEADER, "hilrt kernel")
        blas = _numpy_blas()
        kernel = Kernel(lib, address(blas, DGEMV), address(blas, DDOT), path)
        _self_check(kernel, blas)
    except (OSError, ArithmeticError) as exc:
        unavailable_reason = f"unusable: {exc}"
        return None
    _loaded = kernel
    return kernel


def refuse(reason: str) -> None:
    """No kernel for the rest of this process (:func:`load` returns None), ``reason`` why."""
    global _loaded, _tried, unavailable_reason
    _loaded, _tried, unavailable_reason = None, True, reason
