/* The compiled tick of hilrt (hilrt.rt.core.kernel, hilrt.rt.core.batch).
 *
 * hilrt_kernel_run runs up to n quiet ticks of the closed loop "driver read -> controller ->
 * amplifier clip -> driver write" with exactly the arithmetic of the Python tick
 * (rt/core/loop.py, rt/core/controller.py): every matrix-vector product and every dot product
 * is the same BLAS
 * call numpy makes (the cblas_dgemv / cblas_ddot numpy itself is linked to, passed in as
 * function pointers), every elementwise step one IEEE operation in the same order (built
 * with -ffp-contract=off: no fused multiply-add). A tick the kernel cannot finish the way
 * Python would (a non-finite leg reading or controller output) is left undone, with no
 * persistent state changed, for the Python tick to run; a tick that saturates or trips the
 * state-norm watchdog is finished and ends the batch (the supervisor reacts next tick).
 *
 * The driver's read and write are the driver's own C functions (kernel_args.h's
 * hilrt_io_read / hilrt_io_write, P_IOREAD / P_IOWRITE with their context P_IOCTX;
 * hilrt.rt.driver.interface.CompiledIO): this file knows no plant.
 *
 * The real-time tick (rt/core/loop.py, hilrt.rt.core.kernel.TickStep) calls the same
 * controller and amplifier steps one tick at a time: hilrt_kernel_check (the leg readings'
 * NaN/inf and valid flags) before the supervisor, hilrt_kernel_tick (controller, output
 * guard, scale, amplifier) after it. A quiet real-time tick is the driver's read, these and
 * the driver's write in one call, hilrt_tick_fused, with the record's fields and the log
 * ring's push.
 *
 * Arguments: three arrays (pointers, int64 words, doubles) indexed by the slots declared
 * once in kernel_args.h (hilrt.rt.core.kernel reads the same file).
 */
#include <errno.h>
#include <math.h>
#include <stdint.h>
#include <string.h>
#include <time.h>

#include "kernel_args.h"

typedef void (*dgemv_fn)(int order, int trans, int64_t m, int64_t n, double alpha,
                         const double *a, int64_t lda, const double *x, int64_t incx,
                         double beta, double *y, int64_t incy);
typedef double (*ddot_fn)(int64_t n, const double *x, int64_t incx, const double *y,
                          int64_t incy);

enum { ROW_MAJOR = 101, NO_TRANS = 111 };
enum { N_READING = 12, N_LEGS = 6 };

/* The argument slots and returned values, from their one declaration (kernel_args.h). */
#define ENUM_P(name) P_##name,
#define ENUM_W(name) W_##name,
#define ENUM_F(name) F_##name,
#define ENUM_R(name) R_##name,
#define ENUM_C(name) C_##name,
#define ENUM_FUSED_INDEX(name) FUSED_INDEX_##name,
#define ENUM_FUSED(name) FUSED_##name = -1 - FUSED_INDEX_##name,
enum { HILRT_POINTERS(ENUM_P) P_COUNT };
enum { HILRT_WORDS(ENUM_W) W_COUNT };
enum { HILRT_DOUBLES(ENUM_F) F_COUNT };
enum { HILRT_REASONS(ENUM_R) R_COUNT };
enum { HILRT_COUNTERS(ENUM_C) C_COUNT };
enum { HILRT_FUSED(ENUM_FUSED_INDEX) FUSED_INDEX_COUNT };
enum { HILRT_FUSED(ENUM_FUSED) };

/* The layout this file was compiled with, for hilrt.rt.core.kernel to compare with the
 * kernel_args.h it reads: one line per list, its name then its entries in slot order. */
#define LAYOUT_NAME(name) " " #name
static const char layout[] = "POINTERS" HILRT_POINTERS(LAYOUT_NAME) "\n"
                             "WORDS" HILRT_WORDS(LAYOUT_NAME) "\n"
                             "DOUBLES" HILRT_DOUBLES(LAYOUT_NAME) "\n"
                             "REASONS" HILRT_REASONS(LAYOUT_NAME) "\n"
                             "COUNTERS" HILRT_COUNTERS(LAYOUT_NAME) "\n"
                             "FUSED" HILRT_FUSED(LAYOUT_NAME) "\n";

const char *hilrt_kernel_layout(void) { return layout; }

/* The controller: [x'; u] = M [x; y] from src into dst; 0 when u is not finite. */
static int controller_step(dgemv_fn dgemv, const double *cm, int64_t nc, double *src,
                           double *dst, const double *y) {
    const int64_t nm = nc + N_LEGS;
    int c;
    memcpy(src + nc, y, N_LEGS * sizeof(double));
    dgemv(ROW_MAJOR, NO_TRANS, nm, nm, 1.0, cm, nm, src, 1, 0.0, dst, 1);
    for (c = 0; c < N_LEGS; c++)
        if (!isfinite(dst[nc + c])) return 0;
    return 1;
}

/* force *= gate (unless 1); the amplifier: current = force / k_M clipped at +-limit, with
 * rt/core/controller.py Amplifier's fast-path test; returns the clipped legs' bit mask. */
static int64_t amplifier(ddot_fn ddot, double *force, double *current, double gate,
                         double inv_km, double limit, double limit2, int64_t *satcount) {
    int64_t sat = 0;
    int c;
    if (gate != 1.0)
        for (c = 0; c < N_LEGS; c++) force[c] = force[c] * gate;
    for (c = 0; c < N_LEGS; c++) current[c] = force[c] * inv_km;
    if (!(ddot(N_LEGS, current, 1, current, 1) <= limit2)) {
        double mx = 0.0;
        for (c = 0; c < N_LEGS; c++) {
            double a = fabs(current[c]);
            if (a > mx || c == 0) mx = a;
        }
        if (!(mx <= limit))
            for (c = 0; c < N_LEGS; c++) {
                if (fabs(current[c]) > limit) {
                    sat |= (int64_t)1 << c;
                    satcount[c] += 1;
                }
                current[c] = current[c] < -limit ? -limit
                             : (current[c] > limit ? limit : current[c]);
            }
    }
    return sat;
}

static void put_u64(uint8_t *rec, int64_t off, uint64_t v) { memcpy(rec + off, &v, 8); }
static void put_i64(uint8_t *rec, int64_t off, int64_t v) { memcpy(rec + off, &v, 8); }
static void put_f64(uint8_t *rec, int64_t off, double v) { memcpy(rec + off, &v, 8); }

int64_t hilrt_kernel_run(void **p, int64_t *w, double *f, int64_t n) {
    dgemv_fn dgemv = (dgemv_fn)p[P_DGEMV];
    ddot_fn ddot = (ddot_fn)p[P_DDOT];
    const hilrt_io_read io_read = (hilrt_io_read)p[P_IOREAD];
    const hilrt_io_write io_write = (hilrt_io_write)p[P_IOWRITE];
    void *ctx = p[P_IOCTX];
    const double *cm = p[P_CM];
    double *cv = p[P_CV], *cw = p[P_CW], *vtmp = p[P_VTMP];
    uint8_t *valid = p[P_VALID];
    int64_t *phase = p[P_PHASE], *satcount = p[P_SATCOUNT];
    uint8_t *rec = p[P_REC], *recout = p[P_RECOUT];
    const double *off = p[P_OFFSETS];
    const int64_t nc = w[W_NC];
    const int64_t i0 = w[W_I0], k0 = w[W_K0], t0 = w[W_T0], period = w[W_PERIOD];
    const int enable = (int)w[W_ENABLE];
    const int normon = (int)w[W_NORMON], running = (int)w[W_RUNNING];
    const double inv_km = f[F_INVKM], limit = f[F_LIMIT];
    const double limit2 = f[F_LIMIT2], gate = f[F_GATE], norm2max = f[F_NORM2MAX];
    double *v = (double *)(rec + w[W_OFF_READ]);
    double *force = (double *)(rec + w[W_OFF_FORCE]), *current = (double *)(rec + w[W_OFF_CUR]);
    int64_t next_norm = w[W_NEXTNORM];
    int64_t j, sat = 0, reason = R_ALL;
    for (j = 0; j < n; j++) {
        const int64_t i = i0 + j, k = k0 + j;
        int64_t c;
        double exc;
        io_read(ctx, i, vtmp, valid, &exc);  /* the driver's read of block row i */
        for (c = 0; c < N_READING; c++)
            if (valid[c] != 1 || (c < N_LEGS && !isfinite(vtmp[c]))) { reason = R_SENSOR; goto out; }
        memcpy(v, vtmp, N_READING * sizeof(double));
        if (off)  /* the offsets measured in the calibration window, as the Python tick */
            for (c = 0; c < N_LEGS; c++) v[c] = v[c] - off[c];
        sat = 0;
        if (enable) {
            /* controller: [x'; u] = M [x; y] into the other buffer */
            double *src = phase[0] ? cw : cv, *dst = phase[0] ? cv : cw;
            if (!controller_step(dgemv, cm, nc, src, dst, v)) { reason = R_OUTPUT; goto out; }
            memcpy(force, dst + nc, N_LEGS * sizeof(double));
            phase[0] ^= 1;
            sat = amplifier(ddot, force, current, gate, inv_km, limit, limit2, satcount);
        }
        io_write(ctx, enable ? current : NULL);  /* the driver's write (NULL: 0 A) */
        if (!enable)
            for (c = 0; c < N_LEGS; c++) force[c] = current[c] = 0.0;
        /* the record of tick k */
        put_u64(rec, w[W_OFF_TICK], (uint64_t)k);
        put_i64(rec, w[W_OFF_T], t0 + k * period);
        put_f64(rec, w[W_OFF_EXC], exc);
        put_u64(rec, w[W_OFF_SAT], (uint64_t)sat);
        put_i64(rec, w[W_OFF_LAT], 0);
        put_i64(rec, w[W_OFF_COMP], 0);
        if (recout) memcpy(recout + j * w[W_RECSIZE], rec, (size_t)w[W_RECSIZE]);
        if (normon && k + 1 == next_norm) {
            next_norm = k + 1 + 16;
            if (running) {
                const double *xs = phase[0] ? cw : cv;
                double d = ddot(nc, xs, 1, xs, 1);
                if (d > norm2max) { f[F_NORM2] = d; reason = R_NORM; j++; goto out; }
            }
        }
        if (sat) { reason = R_SATURATED; j++; goto out; }
    }
out:
    w[W_DONE] = j;
    w[W_LASTSAT] = sat;
    w[W_REASON] = reason;
    w[W_NEXTNORM] = next_norm;
    return j;
}

/* Before the supervisor: bit 0 when a leg reading is NaN or inf or a leg channel invalid
 * (the loop's sensor fault), bit 1 when any of the 12 channels is invalid. */
int64_t hilrt_kernel_check(void **p) {
    const double *leg = p[P_LEG];
    const uint8_t *valid = p[P_VALID];
    int64_t r = 0;
    int c;
    for (c = 0; c < N_READING; c++)
        if (valid[c] != 1) r = 2;
    for (c = 0; c < N_LEGS; c++)
        if (!isfinite(leg[c]) || valid[c] != 1) r |= 1;
    return r;
}

/* One real-time tick's output with the output on (no fault, supervisor scale > 0): the
 * controller steps from the P_CV buffer (state x[k] and input y) into P_CW, x[k+1] copied
 * back (so the controller's phase never changes); u to the record's force; -1 when u is
 * not finite (the state advanced, as in Python; the loop writes 0 A); else u * scale
 * through the amplifier into the record's current, the clipped legs' mask returned. */
int64_t hilrt_kernel_tick(void **p, double scale) {
    const int64_t *w = p[P_WORDS];
    const double *f = p[P_DOUBLES];
    uint8_t *rec = p[P_REC];
    const int64_t nc = w[W_NC];
    double *src = p[P_CV], *dst = p[P_CW];
    double *force = (double *)(rec + w[W_OFF_FORCE]), *current = (double *)(rec + w[W_OFF_CUR]);
    int ok = controller_step((dgemv_fn)p[P_DGEMV], p[P_CM], nc, src, dst, p[P_LEG]);
    memcpy(src, dst, (size_t)nc * sizeof(double));
    memcpy(force, dst + nc, N_LEGS * sizeof(double));
    if (!ok) return -1;
    return amplifier((ddot_fn)p[P_DDOT], force, current, scale, f[F_INVKM], f[F_LIMIT],
                     f[F_LIMIT2], p[P_SATCOUNT]);
}

/* A replay of rows (hilrt_io_read, for the known-answer check: no driver): ctx the rows,
 * 12 doubles each; the reading of row `row` is that row, all valid, its excitation column 2. */
void hilrt_rows_read(void *ctx, int64_t row, double *values, uint8_t *valid, double *exc) {
    const double *r = (const double *)ctx + row * N_READING;
    memcpy(values, r, N_READING * sizeof(double));
    memset(valid, 1, N_READING);
    *exc = r[2];
}

/* The replay's write (hilrt_io_write): nothing to step. */
void hilrt_rows_write(void *ctx, const double *current_a) {
    (void)ctx;
    (void)current_a;
}

/* CLOCK_MONOTONIC now, ns. */
static int64_t now_ns(void) {
    struct timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    return (int64_t)now.tv_sec * 1000000000 + (int64_t)now.tv_nsec;
}

/* The loop's sleep: clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME) to deadline_ns, then
 * the wake-up time read at once, as cyclictest reads it (CLOCK_MONOTONIC, ns); a
 * negative error number when the sleep fails (-EINTR: interrupted, for the caller to run
 * its signal handlers and sleep on; -EINVAL: a bad deadline). */
static int64_t sleep_to(int64_t deadline_ns) {
    struct timespec ts;
    int rc;
    ts.tv_sec = (time_t)(deadline_ns / 1000000000);
    ts.tv_nsec = (long)(deadline_ns % 1000000000);
    rc = clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL);
    if (rc != 0) return -(int64_t)rc;
    return now_ns();
}

int64_t hilrt_sleep_until(int64_t deadline_ns) { return sleep_to(deadline_ns); }

/* The logger ring's push (hilrt.rt.log.ring.ShmRing.push, the same protocol): p = [header
 * (uint64 words), slots, record, state]; state = [capacity, record_size, producer's last
 * view of the read index, word index of write_index, of dropped, of read_index]. Copies
 * the record into slot write_index % capacity, then publishes write_index + 1 (a release
 * store: the record's bytes are visible first); a full ring returns 0, counting a drop when
 * count_drop (else the caller waits for room and pushes again). */
static int64_t ring_put(void **p, int count_drop) {
    uint64_t *h = p[0];
    uint8_t *slots = p[1];
    const uint8_t *record = p[2];
    int64_t *st = p[3];
    const uint64_t cap = (uint64_t)st[0], size = (uint64_t)st[1];
    const uint64_t w = h[st[3]];
    if (w - (uint64_t)st[2] >= cap) {
        st[2] = (int64_t)__atomic_load_n(&h[st[5]], __ATOMIC_ACQUIRE);
        if (w - (uint64_t)st[2] >= cap) {
            if (count_drop) h[st[4]] += 1;
            return 0;
        }
    }
    memcpy(slots + (w % cap) * size, record, (size_t)size);
    __atomic_store_n(&h[st[3]], w + 1, __ATOMIC_RELEASE);
    return 1;
}

/* The ring push as a call of its own: 1, or 0 (full, a drop counted). */
int64_t hilrt_ring_push(void **p) { return ring_put(p, 1); }

/* One whole quiet real-time tick k in one call, from the wake-up on, for a driver with compiled I/O
 * (rt/core/loop.py runs it while nothing in the tick needs Python: the supervisor quiet and
 * its scale steady, no fault, no saturation, no limit, no test force;
 * hilrt.rt.core.kernel.TickStep.bind_fused). With deadline_ns >= 0 it first sleeps to it
 * (hilrt_sleep_until's clock_nanosleep, the wake-up time read right after it into W_WOKE,
 * then t_start_ns = that time and lat_ns = it - deadline_ns), so a quiet tick is one call
 * from the sleep to the push; -1: no sleep (a free run, or the caller slept). The same
 * arithmetic as the tick's own calls, in their order: the driver's read (P_IOREAD) of row P_COUNTS[C_ROW] into the record, the leg
 * check (hilrt_kernel_check), the measured offsets subtracted (P_OFFSETS, or NULL), then with
 * W_ENABLE the controller, output guard, scale F_GATE and amplifier (hilrt_kernel_tick), else
 * 0 N and 0 A; the driver's write (P_IOWRITE) and its counters advanced; the record's tick, sample
 * time (W_T0 + driver tick * W_PERIOD), excitation, wake-up latency lat_ns and compute
 * time (now - t_start_ns, also into P_COMP[k & W_COMPMASK]); the record to the log ring
 * (P_RING, or NULL: no log). Returns the compute time (ns), or
 *   FUSED_NOT_RUN: nothing changed (no state, no counter; the record's fields are
 *     rewritten by the tick that runs instead): the block's edge (the driver refills), a
 *     channel invalid, a leg reading not finite, a controller output not finite, a leg
 *     clipped - the
 *     Python tick runs this tick, with its faults, events and counts;
 *   FUSED_NOT_PUSHED: the tick done but the ring full with W_RINGWAIT (a free run: the
 *     caller waits for room and pushes);
 *   FUSED_NOT_SLEPT: the sleep failed, -errno in W_WOKE (-EINTR: a signal; the caller
 *     runs its handlers and sleeps on), nothing else done.
 * After a sleep every result but FUSED_NOT_SLEPT leaves the wake-up time in W_WOKE (the
 * Python tick runs a FUSED_NOT_RUN tick from it). */
int64_t hilrt_tick_fused(void **p, int64_t k, int64_t deadline_ns, int64_t t_start_ns,
                         int64_t lat_ns) {
    int64_t *w = p[P_WORDS], *cnt = p[P_COUNTS];
    const double *f = p[P_DOUBLES];
    dgemv_fn dgemv = (dgemv_fn)p[P_DGEMV];
    uint8_t *rec = p[P_REC];
    const int64_t i = cnt[C_ROW], nc = w[W_NC];
    double *v = (double *)(rec + w[W_OFF_READ]);
    double *force = (double *)(rec + w[W_OFF_FORCE]), *current = (double *)(rec + w[W_OFF_CUR]);
    const double *off = p[P_OFFSETS];
    const uint8_t *valid = p[P_VALID];
    void *ctx = p[P_IOCTX];
    double exc;
    int64_t c, dt;
    if (deadline_ns >= 0) {
        const int64_t woke = sleep_to(deadline_ns);
        w[W_WOKE] = woke;
        if (woke < 0) return FUSED_NOT_SLEPT;
        t_start_ns = woke;
        lat_ns = woke - deadline_ns;
    }
    if (i == cnt[C_EDGE]) return FUSED_NOT_RUN;
    ((hilrt_io_read)p[P_IOREAD])(ctx, i, v, p[P_VALID], &exc);
    for (c = 0; c < N_READING; c++)
        if (valid[c] != 1 || (c < N_LEGS && !isfinite(v[c]))) return FUSED_NOT_RUN;
    if (off)
        for (c = 0; c < N_LEGS; c++) v[c] = v[c] - off[c];
    if (w[W_ENABLE]) {
        double *src = p[P_CV], *dst = p[P_CW];
        int64_t scratch[N_LEGS] = {0};
        if (!controller_step(dgemv, p[P_CM], nc, src, dst, v)) return FUSED_NOT_RUN;
        memcpy(force, dst + nc, N_LEGS * sizeof(double));
        if (amplifier((ddot_fn)p[P_DDOT], force, current, f[F_GATE], f[F_INVKM], f[F_LIMIT],
                      f[F_LIMIT2], scratch))
            return FUSED_NOT_RUN;
        memcpy(src, dst, (size_t)nc * sizeof(double));  /* x[k+1]: committed */
        ((hilrt_io_write)p[P_IOWRITE])(ctx, current);
    } else {
        memset(force, 0, N_LEGS * sizeof(double));
        memset(current, 0, N_LEGS * sizeof(double));
        ((hilrt_io_write)p[P_IOWRITE])(ctx, NULL);
    }
    put_u64(rec, w[W_OFF_TICK], (uint64_t)k);
    put_i64(rec, w[W_OFF_T], w[W_T0] + cnt[C_TICK] * w[W_PERIOD]);
    put_f64(rec, w[W_OFF_EXC], exc);
    put_i64(rec, w[W_OFF_LAT], lat_ns);
    cnt[C_ROW] = i + 1;
    cnt[C_TICK] += 1;
    w[W_FUSED] += 1;
    dt = now_ns() - t_start_ns;
    put_i64(rec, w[W_OFF_COMP], dt);
    ((int64_t *)p[P_COMP])[k & w[W_COMPMASK]] = dt;
    if (p[P_RING] && !ring_put(p[P_RING], !w[W_RINGWAIT]) && w[W_RINGWAIT])
        return FUSED_NOT_PUSHED;  /* else pushed, or dropped and counted */
    return dt;
}
