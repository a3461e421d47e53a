/* The Python module of a compiled part of hilrt, built at install (setup.py): the compiled tick
 * hilrt.rt.core._kernel (kernel.c) and the sim plant hilrt.drivers.sim._plant_kernel
 * (drivers/sim/plant_kernel.c), each compiled with HILRT_MODULE set to its short name. The
 * module itself exports nothing; hilrt.rt.core.kernel and hilrt.drivers.sim.plant_kernel bind
 * the C functions from the module's file with ctypes (the BLAS function pointers are numpy's,
 * found at run time, so the products stay numpy's to the bit). */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#ifndef HILRT_MODULE
#define HILRT_MODULE _kernel
#endif
#define HILRT_STR2(x) #x
#define HILRT_STR(x) HILRT_STR2(x)
#define HILRT_INIT2(x) PyInit_##x
#define HILRT_INIT(x) HILRT_INIT2(x)

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, HILRT_STR(HILRT_MODULE),
    "A compiled part of hilrt, bound with ctypes (see setup.py).", -1, NULL,
};

PyMODINIT_FUNC HILRT_INIT(HILRT_MODULE)(void) { return PyModule_Create(&module); }
