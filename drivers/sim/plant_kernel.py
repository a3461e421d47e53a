"""The sim plant in C (drivers/sim/plant_kernel.c, built at install as :data:`MODULE`): found,
validated and loaded once per process as the compiled tick is
(:func:`hilrt.rt.core.kernel.open_extension`), its argument layout read from plant_args.h.

The sim driver's compiled I/O (:meth:`hilrt.drivers.sim.driver.SimDriver.compiled_io`) hands
its ``hilrt_plant_read`` / ``hilrt_plant_write`` to the compiled tick, and runs its own read
and write through ``hilrt_plant_read_bound`` / ``hilrt_plant_write_bound`` (one C call each).
Their products are numpy's BLAS calls, so it is used only beside a loaded compiled tick
(:func:`hilrt.rt.core.kernel.load`: the same BLAS, ``HILRT_KERNEL=0`` and a refused kernel
turn it off alike).
"""

from __future__ import annotations

import ctypes
from pathlib import Path

from hilrt.rt.core import kernel as kn

MODULE = "hilrt.drivers.sim._plant_kernel"
"""The sim plant's extension module (setup.py builds it from plant_kernel.c at install)."""
ARGS_HEADER = Path(__file__).with_name("plant_args.h")
"""Its argument layout, declared once (plant_kernel.c includes it; shipped beside this)."""
SYMBOLS = (
    "hilrt_plant_layout",
    "hilrt_plant_read",
    "hilrt_plant_write",
    "hilrt_plant_read_bound",
    "hilrt_plant_write_bound",
)
LAYOUT = kn.read_layout(ARGS_HEADER)
P = kn.slots("P", "PLANT_POINTERS", layout=LAYOUT)
"""Pointer slots of the context (``p[P.STACKED]``; plant_kernel.c's ``PLANT_P_STACKED``)."""
W = kn.slots("W", "PLANT_WORDS", layout=LAYOUT)
"""int64 word slots (``PLANT_W_``)."""
F = kn.slots("F", "PLANT_DOUBLES", layout=LAYOUT)
"""Double slots (``PLANT_F_``)."""


class PlantKernel:
    """The bound plant module: the two ``hilrt_io_*`` addresses, the driver's own calls."""

    def __init__(self, lib: ctypes.CDLL, dgemv: int):
        self.dgemv = dgemv
        self.io_read = kn.address(lib, "hilrt_plant_read")
        self.io_write = kn.address(lib, "hilrt_plant_write")
        self.read = lib.hilrt_plant_read_bound
        """``read(ctx, row)``: the bound reading (``P.OUT``, ``P.VALID``, ``P.EXC``)."""
        self.read.argtypes, self.read.restype = (ctypes.c_void_p, ctypes.c_int64), None
        self.write = lib.hilrt_plant_write_bound
        """``write(ctx, enable)``: the bound current (``P.CURRENT``) held, the plant stepped."""
        self.write.argtypes, self.write.restype = (ctypes.c_void_p, ctypes.c_int64), None


unavailable_reason = ""
"""Why :func:`load` returned None."""
_loaded: PlantKernel | None = None
_tried = False


def load() -> PlantKernel | None:
    """The plant module, loaded once per process beside the compiled tick; None when either
    is not available (:data:`unavailable_reason`)."""
    global _loaded, _tried, unavailable_reason
    k = kn.load()
    if k is None:
        unavailable_reason = f"the compiled tick is {kn.unavailable_reason}"
        return None
    if _tried:
        return _loaded
    _tried = True
    path = kn.module_path(MODULE)
    if path is None:
        unavailable_reason = f"not built at install; fix: {kn.FIX}"
        return None
    try:
        lib = kn.open_extension(path, SYMBOLS, "hilrt_plant_layout", ARGS_HEADER, "hilrt sim plant")
    except OSError as exc:
        unavailable_reason = f"unusable: {exc}"
        return None
    _loaded = PlantKernel(lib, k.dgemv)
    return _loaded
