/* The Python module hilrt.rt.core._kernel: the compiled tick (kernel.c) built at install.
 * The module itself exports nothing; hilrt.rt.core.kernel binds kernel.c's functions from
 * this module's file with ctypes (the BLAS function pointers are numpy's, found at run
 * time, so the products stay numpy's to the bit). */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

static struct PyModuleDef kernel_module = {
    PyModuleDef_HEAD_INIT, "_kernel",
    "The compiled tick (rt/core/kernel.c), bound with ctypes by hilrt.rt.core.kernel.", -1,
    NULL,
};

PyMODINIT_FUNC PyInit__kernel(void) { return PyModule_Create(&kernel_module); }
