/* The sim driver's plant in C (hilrt.drivers.sim.plant_kernel, drivers/sim/driver.py): its read
 * and write with exactly the arithmetic of the driver's numpy calls (the BLAS dgemv numpy is
 * linked to, passed in as a function pointer; built with -ffp-contract=off), as the
 * hilrt_io_read / hilrt_io_write functions of rt/core/kernel_args.h that the compiled tick
 * (rt/core/kernel.c) calls, and as the driver's own read and write (one C call each).
 *
 * Context: the pointer array of plant_args.h's layout.
 */
#include <math.h>
#include <stdint.h>
#include <string.h>

#include "kernel_args.h"
#include "plant_args.h"

typedef void (*dgemv_fn)(int order, int trans, int64_t m, int64_t n, double alpha,
                         const double *a, int64_t lda, const double *x, int64_t incx,
                         double beta, double *y, int64_t incy);

enum { ROW_MAJOR = 101, NO_TRANS = 111 };
enum { N_READING = 12, N_LEGS = 6, EXCITATION_COLUMN = 2 };

#define ENUM_P(name) PLANT_P_##name,
#define ENUM_W(name) PLANT_W_##name,
#define ENUM_F(name) PLANT_F_##name,
enum { HILRT_PLANT_POINTERS(ENUM_P) PLANT_P_COUNT };
enum { HILRT_PLANT_WORDS(ENUM_W) PLANT_W_COUNT };
enum { HILRT_PLANT_DOUBLES(ENUM_F) PLANT_F_COUNT };

/* The layout this file was compiled with (hilrt.rt.core.kernel.parse_layout's form). */
#define LAYOUT_NAME(name) " " #name
static const char layout[] = "PLANT_POINTERS" HILRT_PLANT_POINTERS(LAYOUT_NAME) "\n"
                             "PLANT_WORDS" HILRT_PLANT_WORDS(LAYOUT_NAME) "\n"
                             "PLANT_DOUBLES" HILRT_PLANT_DOUBLES(LAYOUT_NAME) "\n";

const char *hilrt_plant_layout(void) { return layout; }

/* The read: w = row i of the exogenous block, out = M [x; w; u] (in ADC steps when
 * quantized), + noise row i, then rint(.) * q; all 12 channels valid; the excitation is
 * the row's vertical base acceleration. */
void hilrt_plant_read(void *ctx, int64_t i, double *out, uint8_t *valid, double *excitation) {
    void **p = ctx;
    const int64_t *w = p[PLANT_P_WORDS];
    const double *f = p[PLANT_P_DOUBLES];
    const int64_t ns = w[PLANT_W_NS], np_ = w[PLANT_W_NP], ne = w[PLANT_W_NE];
    const double *noise = p[PLANT_P_NOISE], *exo = p[PLANT_P_EXO];
    double *stacked = p[PLANT_P_STACKED];
    const double q = f[PLANT_F_Q];
    int c;
    memcpy(stacked + np_, exo + i * ne, (size_t)ne * sizeof(double));
    ((dgemv_fn)p[PLANT_P_DGEMV])(ROW_MAJOR, NO_TRANS, N_READING, ns, 1.0, p[PLANT_P_READM], ns,
                                 stacked, 1, 0.0, out, 1);
    if (w[PLANT_W_NOISY])
        for (c = 0; c < N_READING; c++) out[c] = out[c] + noise[i * N_READING + c];
    if (w[PLANT_W_QUANT])
        for (c = 0; c < N_READING; c++) out[c] = rint(out[c]) * q;
    memset(valid, 1, N_READING);
    *excitation = exo[i * ne + EXCITATION_COLUMN];
}

/* The write: u_held = k_M current (0 when NULL), x[k+1] = [Ad Bd] [x; w; u]. */
void hilrt_plant_write(void *ctx, const double *current) {
    void **p = ctx;
    const int64_t *w = p[PLANT_P_WORDS];
    const double *f = p[PLANT_P_DOUBLES];
    const int64_t ns = w[PLANT_W_NS], np_ = w[PLANT_W_NP], ne = w[PLANT_W_NE];
    double *stacked = p[PLANT_P_STACKED], *xnext = p[PLANT_P_XNEXT], *u_held = stacked + np_ + ne;
    const double km = f[PLANT_F_KM];
    int c;
    if (current)
        for (c = 0; c < N_LEGS; c++) u_held[c] = current[c] * km;
    else
        for (c = 0; c < N_LEGS; c++) u_held[c] = 0.0;
    ((dgemv_fn)p[PLANT_P_DGEMV])(ROW_MAJOR, NO_TRANS, np_, ns, 1.0, p[PLANT_P_STEPM], ns, stacked,
                                 1, 0.0, xnext, 1);
    memcpy(stacked, xnext, (size_t)np_ * sizeof(double));
}

/* The driver's own read of row i into its bound reading (PLANT_P_OUT, _VALID, _EXC). */
void hilrt_plant_read_bound(void *ctx, int64_t i) {
    void **p = ctx;
    hilrt_plant_read(ctx, i, p[PLANT_P_OUT], p[PLANT_P_VALID], p[PLANT_P_EXC]);
}

/* The driver's own write of its bound command's current (PLANT_P_CURRENT; 0 A unless enable). */
void hilrt_plant_write_bound(void *ctx, int64_t enable) {
    void **p = ctx;
    hilrt_plant_write(ctx, enable ? p[PLANT_P_CURRENT] : NULL);
}

/* The types the compiled tick calls them by (kernel_args.h): a mismatch does not compile. */
__attribute__((unused)) static const hilrt_io_read io_read_type_check = hilrt_plant_read;
__attribute__((unused)) static const hilrt_io_write io_write_type_check = hilrt_plant_write;
