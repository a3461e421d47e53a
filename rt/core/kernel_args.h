/* The compiled tick's argument layout (rt/core/kernel.c), declared once for both sides.
 *
 * Every kernel.c entry point takes three arrays, indexed by the slots listed here: pointers
 * (void *), int64 words and doubles. kernel.c makes its enums from these lists (P_name,
 * W_name, F_name, each list closed by its _COUNT) and exports the compiled layout
 * (hilrt_kernel_layout); hilrt.rt.core.kernel reads this file (package data beside it) for
 * its slot indices and refuses a kernel whose compiled layout differs from it in any slot.
 * The other lists are the values the kernel returns or keeps: why a batch ended (R_name,
 * w[W_REASON]), the driver's counters (C_name, p[P_COUNTS]) and hilrt_tick_fused's
 * results besides a compute time (FUSED_name = -1, -2, ...).
 *
 * A driver with compiled I/O (hilrt.rt.driver.interface.CompiledIO) hands the kernel two C
 * functions of the types below and their context (P_IOREAD, P_IOWRITE, P_IOCTX): the
 * kernel reads and steps the plant only through them, knowing nothing of how it computes.
 *
 * Format (hilrt.rt.core.kernel parses it): one "#define HILRT_<LIST>(X)" per list, its
 * entries X(NAME) in slot order, nothing else on those lines.
 */
#ifndef HILRT_KERNEL_ARGS_H
#define HILRT_KERNEL_ARGS_H

#include <stdint.h>

/* A driver's compiled read of its block row `row`: the 12 reading values, their valid flags
 * (1: valid) and the excitation (m/s^2, NaN when unknown). It may be repeated for the same
 * row (the kernel reads a tick it then hands back to the Python tick, which reads again). */
typedef void (*hilrt_io_read)(void *ctx, int64_t row, double *values, uint8_t *valid,
                              double *excitation);
/* A driver's compiled write: current_a (A, 6 legs) held over the period, the plant stepped;
 * current_a NULL: 0 A (outputs off). */
typedef void (*hilrt_io_write)(void *ctx, const double *current_a);

/* pointers (P_) */
#define HILRT_POINTERS(X) \
    X(DGEMV) X(DDOT) X(IOREAD) X(IOWRITE) X(IOCTX) X(CM) X(CV) X(CW) X(PHASE) X(REC) \
    X(SATCOUNT) X(RECOUT) X(VTMP) X(LEG) X(VALID) X(WORDS) X(DOUBLES) X(COUNTS) X(OFFSETS) \
    X(COMP) X(RING)

/* int64 words (W_) */
#define HILRT_WORDS(X) \
    X(NC) X(I0) X(K0) X(T0) X(PERIOD) X(RECSIZE) X(NEXTNORM) X(RUNNING) X(ENABLE) X(NORMON) \
    X(DONE) X(LASTSAT) X(REASON) X(OFF_TICK) X(OFF_T) X(OFF_READ) X(OFF_EXC) X(OFF_FORCE) \
    X(OFF_CUR) X(OFF_SAT) X(OFF_LAT) X(OFF_COMP) X(COMPMASK) X(RINGWAIT) X(FUSED) X(WOKE)

/* doubles (F_) */
#define HILRT_DOUBLES(X) \
    X(INVKM) X(LIMIT) X(LIMIT2) X(GATE) X(NORM2MAX) X(NORM2)

/* why a batch ended, w[W_REASON] (R_) */
#define HILRT_REASONS(X) \
    X(ALL) X(SENSOR) X(OUTPUT) X(NORM) X(SATURATED)

/* the driver's counters, p[P_COUNTS] (C_): its next block row, the row where the block
 * being read ends, its next tick */
#define HILRT_COUNTERS(X) \
    X(ROW) X(EDGE) X(TICK)

/* hilrt_tick_fused's results besides a compute time (FUSED_: -1, -2, ...) */
#define HILRT_FUSED(X) \
    X(NOT_RUN) X(NOT_PUSHED) X(NOT_SLEPT)

#endif
