"""The compiled tick: rt/core/kernel.c built as the extension module hilrt.rt.core._kernel, and
the sim driver's plant in C (drivers/sim/plant_kernel.c, hilrt.drivers.sim._plant_kernel)
that it calls through the driver's compiled read and write.

Everything else about the package is declared in pyproject.toml. The extensions are optional:
where they cannot be built (no C compiler, no Python headers) the install still succeeds, says
so on stderr, and every run uses the Python tick (slower) and says so at start-up.
"""

from __future__ import annotations

import sys

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

KERNEL_CFLAGS = ["-O2", "-ffp-contract=off", "-fno-fast-math"]
"""IEEE arithmetic as numpy's: no fused multiply-add, no fast-math reordering."""


class OptionalBuildExt(build_ext):
    """build_ext that reports a failed kernel build loudly and installs without it."""

    def run(self) -> None:
        try:
            super().run()
        except Exception as exc:  # any failure: install the Python tick
            self._warn(exc)

    def build_extension(self, ext: Extension) -> None:
        try:
            super().build_extension(ext)
        except Exception as exc:
            self._warn(exc)
            self.extensions = [e for e in self.extensions if e is not ext]  # nothing to copy

    _warned = False

    def _warn(self, exc: BaseException) -> None:
        if self._warned:
            return
        self._warned = True
        bar = "*" * 78
        print(
            f"\n{bar}\nhilrt: WARNING: the compiled tick (rt/core/kernel.c,\n"
            "  drivers/sim/plant_kernel.c) was NOT built:\n"
            f"  {exc}\n  hilrt runs the Python tick instead (about 4x slower per tick).\n"
            "  Fix: install a C compiler and the Python headers (Debian: apt install gcc\n"
            f"  python3-dev), then reinstall hilrt.\n{bar}\n",
            file=sys.stderr,
        )


setup(
    ext_modules=[
        Extension(
            "hilrt.rt.core._kernel",
            sources=["rt/core/kernel.c", "rt/core/_kernel_module.c"],
            depends=["rt/core/kernel_args.h"],
            extra_compile_args=KERNEL_CFLAGS,
            libraries=["m"],
        ),
        Extension(
            "hilrt.drivers.sim._plant_kernel",
            sources=["drivers/sim/plant_kernel.c", "rt/core/_kernel_module.c"],
            include_dirs=["rt/core"],
            define_macros=[("HILRT_MODULE", "_plant_kernel")],
            depends=["drivers/sim/plant_args.h", "rt/core/kernel_args.h"],
            extra_compile_args=KERNEL_CFLAGS,
            libraries=["m"],
        ),
    ],
    cmdclass={"build_ext": OptionalBuildExt},
)
