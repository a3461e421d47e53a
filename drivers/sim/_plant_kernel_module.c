/* The Python module hilrt.drivers.sim._plant_kernel: the sim plant in C (plant_kernel.c) built
 * at install. The module itself exports nothing; hilrt.drivers.sim.plant_kernel binds
 * plant_kernel.c's functions from this module's file with ctypes. */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

static struct PyModuleDef plant_kernel_module = {
    PyModuleDef_HEAD_INIT, "_plant_kernel",
    "The sim plant's read and write in C (drivers/sim/plant_kernel.c), bound with ctypes.", -1,
    NULL,
};

PyMODINIT_FUNC PyInit__plant_kernel(void) { return PyModule_Create(&plant_kernel_module); }
