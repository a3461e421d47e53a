/* The sim plant kernel's argument layout (drivers/sim/plant_kernel.c), declared once for both
 * sides, in the format of rt/core/kernel_args.h (hilrt.rt.core.kernel.read_layout parses it;
 * hilrt.drivers.sim.plant_kernel refuses a module compiled with another layout).
 *
 * The context of the sim driver's compiled read and write is one array of pointers (PLANT_P_),
 * two of them to its int64 words (PLANT_W_) and doubles (PLANT_F_).
 */
#ifndef HILRT_PLANT_ARGS_H
#define HILRT_PLANT_ARGS_H

/* pointers (PLANT_P_) */
#define HILRT_PLANT_POINTERS(X) \
    X(DGEMV) X(STACKED) X(READM) X(STEPM) X(XNEXT) X(EXO) X(NOISE) X(WORDS) X(DOUBLES) \
    X(OUT) X(VALID) X(EXC) X(CURRENT)

/* int64 words (PLANT_W_) */
#define HILRT_PLANT_WORDS(X) \
    X(NS) X(NP) X(NE) X(QUANT) X(NOISY)

/* doubles (PLANT_F_) */
#define HILRT_PLANT_DOUBLES(X) \
    X(Q) X(KM)

#endif
