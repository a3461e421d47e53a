"""The optional compiled kernel (rt/core/kernel.c): build, cache, bind, self-check.

One library, one copy of the arithmetic, three users: the free-running batch path
(hilrt.rt.core.batch, ``run``), the tick loop (rt/core/loop.py, :class:`TickStep`: ``check`` and
``tick``) and the sim driver's read and write (drivers/sim/driver.py: ``read``, ``write``).
The real-time loop also hands its tick records to the logger's ring through it
(``ring_push``) and sleeps through it (``sleep_until``: the wake-up time is read in C
right after the sleep, as cyclictest reads it; :class:`hilrt.rt.core.realtime.CompiledSleeper`).
With the sim driver a quiet tick is one call, read to push (``fused``,
:meth:`TickStep.bind_fused`).

:func:`load` compiles ``kernel.c`` with the system C compiler (``cc -O2
-ffp-contract=off``, no fused multiply-add), caches the shared object by the hash of the
source and the compiler's version (``$XDG_CACHE_HOME/hilrt`` or ``~/.cache/hilrt``), and
binds it with ctypes. The kernel's products must be numpy's to the last bit, so it calls
the very BLAS numpy is linked to: the ILP64 ``scipy_cblas_dgemv64_`` / ``scipy_cblas_ddot64_``
of numpy's bundled OpenBLAS, found among the libraries this process has loaded. Before it
is used, :func:`load` checks that these calls reproduce ``ndarray.dot`` bit for bit on
random products of the shapes the loop uses; any failure (no compiler, another BLAS, a
mismatch) makes :func:`load` return None with the reason in :data:`unavailable_reason`,
and the loop keeps its pure-Python path (the default wherever the kernel is not built).

``HILRT_KERNEL=0`` in the environment disables the kernel (the Python path only).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from hilrt.rt.formats import logschema as ls

SOURCE = Path(__file__).with_name("kernel.c")
CFLAGS = ("-O2", "-ffp-contract=off", "-fno-fast-math", "-fPIC", "-shared")
DGEMV, DDOT = "scipy_cblas_dgemv64_", "scipy_cblas_ddot64_"
"""The CBLAS entry points of numpy's bundled OpenBLAS (64-bit integers)."""

# Argument slots, mirrored from rt/core/kernel.c (checked against hilrt_kernel_abi()).
(P_DGEMV, P_DDOT, P_STACKED, P_READM, P_STEPM, P_XNEXT, P_EXO, P_NOISE, P_CM, P_CV, P_CW) = range(
    11
)
(P_PHASE, P_REC, P_SATCOUNT, P_RECOUT, P_VTMP, P_LEG, P_VALID, P_WORDS, P_DOUBLES) = range(11, 20)
(P_CURRENT, P_COUNTS, P_OFFSETS, P_COMP, P_RING, P_COUNT) = range(20, 26)
(I_NS, I_NP, I_NE, I_NC, I_I0, I_K0, I_T0, I_PERIOD, I_RECSIZE, I_NEXTNORM) = range(10)
(I_RUNNING, I_QUANT, I_NOISY, I_ENABLE, I_NORMON, I_DONE, I_LASTSAT, I_REASON) = range(10, 18)
(I_OFF_TICK, I_OFF_T, I_OFF_READ, I_OFF_EXC, I_OFF_FORCE, I_OFF_CUR, I_OFF_SAT) = range(18, 25)
(I_OFF_LAT, I_OFF_COMP, I_COMPMASK, I_RINGWAIT, I_FUSED, I_COUNT) = range(25, 31)
(F_Q, F_KM, F_INVKM, F_LIMIT, F_LIMIT2, F_GATE, F_NORM2MAX, F_NORM2, F_COUNT) = range(9)
R_ALL, R_SENSOR, R_OUTPUT, R_NORM, R_SATURATED = range(5)
"""Why a batch ended: all ticks run; a non-finite leg reading or controller output (that
tick left to Python); the state-norm watchdog tripped or a leg saturated (that tick done)."""

FUSED_NOT_RUN, FUSED_NOT_PUSHED = -1, -2
"""``hilrt_tick_fused``'s results besides a compute time: nothing done (the Python tick
runs it); done but not pushed (a free run's full ring: push and wait)."""
C_ROW, C_EDGE, C_TICK = range(3)
"""The sim driver's counters (``P_COUNTS``, int64): next block row, the block's edge row,
the driver's tick."""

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
        self.read = lib.hilrt_kernel_read
        """``read(p, i)``: the sim driver's reading from block row ``i`` (see kernel.c)."""
        self.read.argtypes, self.read.restype = (ctypes.c_void_p, ctypes.c_int64), None
        self.write = lib.hilrt_kernel_write
        """``write(p, enable)``: the sim driver's held force and plant step."""
        self.write.argtypes, self.write.restype = (ctypes.c_void_p, ctypes.c_int64), None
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
        """``fused(p, k, t_start_ns, lat_ns)`` -> the compute time (ns), FUSED_NOT_RUN or
        FUSED_NOT_PUSHED: one whole quiet tick (see kernel.c, :meth:`TickStep.bind_fused`)."""
        self.fused.argtypes = (ctypes.c_void_p, ctypes.c_int64, ctypes.c_int64, ctypes.c_int64)
        self.fused.restype = ctypes.c_int64

    def args(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Fresh argument arrays (pointers as uintp, int64 words, doubles), the BLAS set."""
        p = np.zeros(P_COUNT, dtype=np.uintp)
        w, f = np.zeros(I_COUNT, dtype=np.int64), np.zeros(F_COUNT)
        p[P_DGEMV], p[P_DDOT] = self.dgemv, self.ddot
        p[P_WORDS], p[P_DOUBLES] = w.ctypes.data, f.ctypes.data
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
        p[P_LEG], p[P_VALID], p[P_REC] = leg.ctypes.data, valid.ctypes.data, rec_buf.ctypes.data
        p[P_SATCOUNT] = saturations.ctypes.data
        w[I_OFF_FORCE], w[I_OFF_CUR] = force_offset, current_offset
        f[F_INVKM], f[F_LIMIT] = inv_km, limit_a
        f[F_LIMIT2] = limit_a * limit_a  # the Amplifier's own fast-path bound
        self.ptr = int(p.ctypes.data)
        self.check, self.tick = kernel.check, kernel.tick
        self._kernel = kernel
        self.fused = None
        """``fused(ptr, k, t_start_ns, lat_ns)`` once :meth:`bind_fused` ran (else None)."""
        self._ctrl: tuple = ()

    def bind_fused(
        self,
        view,
        compute_record: np.ndarray,
        ring_args: int,
        ring_wait: bool,
    ) -> None:
        """Set up :attr:`fused` (``hilrt_tick_fused``) on a driver's view
        (:class:`hilrt.rt.core.batch.PlantBatch` with ``counters``), the record's field offsets,
        the compute-time ring (int64, a power of two long) and the log ring's push arguments
        (:meth:`hilrt.rt.log.handle.LogHandle.tick_ring_args`; 0: no log). ``ring_wait``
        (free runs): a full ring returns FUSED_NOT_PUSHED instead of dropping."""
        n = len(compute_record)
        if compute_record.dtype != np.int64 or n & (n - 1) or view.counters is None:
            raise ValueError("the fused tick needs int64 counters and a 2**n compute ring")
        p, w, f = self.p, self.w, self.f
        self._fused_keep = (view, compute_record)
        set_plant_view(p, w, f, view)
        p[P_COUNTS], p[P_COMP] = view.counters.ctypes.data, compute_record.ctypes.data
        p[P_RING] = ring_args
        w[I_T0], w[I_COMPMASK] = view.t0_ns, n - 1
        w[I_RINGWAIT] = int(ring_wait)
        set_record_offsets(w)
        self.fused = self._kernel.fused

    def set_fused_mode(self, enable: bool, gate: float, offsets: np.ndarray | None) -> None:
        """What the fused tick applies until the next call: the output on (``enable``) at
        scale ``gate``, and the leg offsets subtracted (float64[6], m/s^2; None: none)."""
        if offsets is not None and (offsets.dtype != np.float64 or not offsets.flags.c_contiguous):
            raise ValueError("the offsets must be contiguous float64")
        self._offsets_keep = offsets
        self.w[I_ENABLE], self.f[F_GATE] = int(enable), gate
        self.p[P_OFFSETS] = 0 if offsets is None else offsets.ctypes.data

    @property
    def fused_ticks(self) -> int:
        """Ticks the fused call ran to the end (counted in C; those it handed back are not)."""
        return int(self.w[I_FUSED])

    def bind_controller(
        self, m: np.ndarray, v: np.ndarray, w: np.ndarray, phase: list[int], n_states: int
    ) -> None:
        """Step from x[k] in the phase's buffer (``v`` at phase 0) into the other one."""
        src, dst = (v, w) if phase[0] == 0 else (w, v)
        self._ctrl = (m, src, dst)
        p = self.p
        p[P_CM], p[P_CV], p[P_CW] = m.ctypes.data, src.ctypes.data, dst.ctypes.data
        self.w[I_NC] = n_states


def set_plant_view(p: np.ndarray, w: np.ndarray, f: np.ndarray, view) -> None:
    """A driver's plant buffers and shapes (hilrt.rt.core.batch.PlantBatch) into the arguments:
    what the batch kernel and the fused tick read and step the plant with."""
    p[P_STACKED], p[P_READM] = view.stacked.ctypes.data, view.read_matrix.ctypes.data
    p[P_STEPM], p[P_XNEXT] = view.step_matrix.ctypes.data, view.next_state.ctypes.data
    p[P_EXO] = view.exogenous_rows.ctypes.data
    p[P_NOISE] = 0 if view.noise_rows is None else view.noise_rows.ctypes.data
    w[I_NS], w[I_NP], w[I_NE] = len(view.stacked), view.n_states, view.n_exogenous
    w[I_PERIOD], w[I_QUANT] = view.period_ns, int(view.quantization_step > 0)
    w[I_NOISY] = int(view.noise_rows is not None)
    f[F_Q], f[F_KM] = view.quantization_step, view.force_constant_n_per_a


def set_record_offsets(w: np.ndarray) -> None:
    """The tick record's field offsets (hilrt.rt.formats.logschema) into the words."""
    offsets = ls.FIELD_OFFSETS
    for slot, name in (
        (I_OFF_TICK, "tick"),
        (I_OFF_T, "t_ns"),
        (I_OFF_READ, "leg_accel_mps2"),
        (I_OFF_EXC, "excitation_mps2"),
        (I_OFF_FORCE, "force_cmd_n"),
        (I_OFF_CUR, "current_cmd_a"),
        (I_OFF_SAT, "saturated_mask"),
        (I_OFF_LAT, "wake_latency_ns"),
        (I_OFF_COMP, "compute_ns"),
    ):
        w[slot] = offsets[name]
    w[I_RECSIZE] = ls.RECORD_SIZE


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "hilrt"


def _build(cc: str) -> Path:
    """The cached shared object for this source and compiler (compiled when missing)."""
    version = subprocess.run([cc, "--version"], capture_output=True, text=True, check=True)
    key = hashlib.sha256(SOURCE.read_bytes() + version.stdout.encode() + " ".join(CFLAGS).encode())
    out = _cache_dir() / f"kernel-{key.hexdigest()[:16]}.so"
    if out.is_file():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out.parent) as tmp:
        so = Path(tmp) / out.name
        subprocess.run(
            [cc, *CFLAGS, "-o", str(so), str(SOURCE), "-lm"],
            check=True,
            capture_output=True,
            text=True,
        )
        os.replace(so, out)  # atomic: a concurrent build leaves one good file
    return out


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


def load() -> Kernel | None:
    """The kernel, built and checked once per process; None when not available (see
    :data:`unavailable_reason`)."""
    global _loaded, _tried, unavailable_reason
    if _tried:
        return _loaded
    _tried = True
    if os.environ.get("HILRT_KERNEL", "1") == "0":
        unavailable_reason = "disabled (HILRT_KERNEL=0)"
        return None
    cc = shutil.which(os.environ.get("CC", "cc"))
    if cc is None:
        unavailable_reason = "no C compiler (cc)"
        return None
    try:
        blas = _numpy_blas()
        path = _build(cc)
        lib = ctypes.CDLL(str(path))
        lib.hilrt_kernel_abi.restype = ctypes.c_int64
        if lib.hilrt_kernel_abi() != (P_COUNT << 16) | (I_COUNT << 8) | F_COUNT:
            raise OSError("kernel.c and kernel.py disagree on the argument slots")
        addr = ctypes.cast(getattr(blas, DGEMV), ctypes.c_void_p).value
        daddr = ctypes.cast(getattr(blas, DDOT), ctypes.c_void_p).value
        kernel = Kernel(lib, addr, daddr, path)
        _self_check(kernel, blas)
    except (OSError, subprocess.CalledProcessError, ArithmeticError) as exc:
        detail = getattr(exc, "stderr", "") or str(exc)
        unavailable_reason = f"not built: {detail.strip().splitlines()[-1] if detail else exc}"
        return None
    _loaded = kernel
    return kernel
