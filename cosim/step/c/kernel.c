/* kernel.c: the co-simulation steps between two controller ticks, in C.
 *
 * icpwb.cosim.step.ckernel fills a `state` (below; ctypes mirrors the layout and checks
 * it against kernel_layout() before the first call) with the FMUs' raw FMI entry points,
 * the bus and the trace block, and calls run_steps(s, k0, k1). It does exactly what the
 * Python stepper of icpwb.cosim.step.stepper does for steps k0..k1-1, in the
 * same order and with the same float operations (built with -ffp-contract=off: x*a+b is
 * two roundings, as in numpy), so both give bit-identical traces:
 *
 *   heartbeat time; input signals into the bus; per FMU: heartbeat what, gather the
 *   inputs from bus indices, scale/shift, rounding, range checks, set* (64-bit integer
 *   entries with an exact cell copied from xbus), doStep, get* into the bus (64-bit
 *   ones into their xbus cells); heartbeat what = other; a trace row every `every`
 *   steps (recorded channels, converted columns, 64-bit channels' 8 bytes); heartbeat
 *   steps.
 *
 * It stops early, after the step that fills the trace block (Python writes it) or at a
 * failure: the return code says which, `err_*` say where (FMU, call, FMI status, the
 * log sequence number before the call), so that Python raises the same message as its
 * own path. The heartbeat is written through a volatile pointer: a supervisor in another
 * process watches it (icpwb.cosim.run.supervisor). A unit of kind CALLBACK (an instance
 * whose step the kernel does not do itself: Model Exchange with CVode or with events) is
 * stepped by a Python callback between the kernel's set and get calls.
 */
#include <math.h>
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

/* Every enum the Python side mirrors; kernel_layout() exports their values. */
#define STATUS_ENUM(X) X(K_OK, 0) X(K_BLOCK_FULL, 1) X(K_SET, -1) X(K_STEP, -2) X(K_GET, -3) \
    X(K_RANGE, -4) X(K_TERMINATE, -5) X(K_ME, -6) X(K_CALLBACK, -7) X(K_INEXACT, -8) \
    X(K_CONVERT, -9)
#define KIND_ENUM(X) X(FMI2_CS, 0) X(FMI3_CS, 1) X(ME_FIXED, 2) X(CALLBACK, 3)
#define TYPE_ENUM(X) X(T_F8, 0) X(T_F4, 1) X(T_I1, 2) X(T_U1, 3) X(T_I2, 4) X(T_U2, 5) X(T_I4, 6) \
    X(T_U4, 7) X(T_I8, 8) X(T_U8, 9) X(T_BOOL, 10)
#define ROUND_ENUM(X) X(R_NEAREST, 0) X(R_FLOOR, 1) X(R_CEIL, 2) X(R_TRUNC, 3)
#define HB_ENUM(X) X(HB_TIME, 0) X(HB_WHAT, 1) X(HB_STEPS, 2) X(HB_PHASE, 3) X(HB_OTHER, -2)
#define ENUM_ITEM(name, value) name = value,
enum { STATUS_ENUM(ENUM_ITEM) };
enum { KIND_ENUM(ENUM_ITEM) };
enum { TYPE_ENUM(ENUM_ITEM) };
enum { ROUND_ENUM(ENUM_ITEM) };
enum { HB_ENUM(ENUM_ITEM) };

typedef int (*arr_fn)(void *, const unsigned *, size_t, void *);
typedef int (*arr3_fn)(void *, const unsigned *, size_t, void *, size_t);
typedef int (*step2_fn)(void *, double, double, int);
typedef int (*step3_fn)(void *, double, double, bool, bool *, bool *, bool *, double *);
typedef int (*time_fn)(void *, double);
typedef int (*vec_fn)(void *, double *, size_t);
typedef int (*callback_fn)(int64_t, double, double);
typedef double *(*nv_data_fn)(void *);

/* The structs are written once, as X-macro field lists: the declarations and the layout
 * table that kernel_layout() exports come from the same list, so no field can be added
 * to one and not the other. */
#define PORT_FIELDS(X) \
    X(void *, fn)              /* fmi2Get/Set<T> or fmi3Get/Set<T> */ \
    X(void *, comp) \
    X(const unsigned *, vrs) \
    X(int64_t, n) \
    X(int32_t, n_values)       /* FMI 3: nValues after the buffer */ \
    X(int32_t, type)           /* T_*: the FMI buffer's element type */ \
    X(void *, typed)           /* that buffer (== values for T_F8) */ \
    X(double *, values)        /* float64 values: a bus slice or the unit's staging inputs */ \
    X(const int64_t *, exact)  /* T_I8/T_U8 (NULL: none): per entry an xbus cell or -1; inputs \
                                * copy that cell's 8 bytes, outputs with one are not checked */

#define UNIT_FIELDS(X) \
    X(int32_t, kind)           /* FMI2_CS, FMI3_CS, ME_FIXED, CALLBACK */ \
    X(int32_t, rk4)            /* ME_FIXED: rk4 (1) or euler (0) */ \
    X(void *, comp) \
    X(void *, do_step)         /* CS: fmi2DoStep / fmi3DoStep; CALLBACK: callback_fn */ \
    X(bool *, event)           /* fmi3DoStep out-arguments */ \
    X(bool *, terminate) \
    X(bool *, early) \
    X(double *, last) \
    X(int64_t, n_in) \
    X(const int64_t *, in_index) \
    X(double *, in_values) \
    X(const double *, scale)   /* NULL: no unit conversion */ \
    X(const double *, shift) \
    X(int64_t, n_round) \
    X(const int64_t *, round_idx) \
    X(const int32_t *, round_mode) \
    X(int64_t, n_check)        /* range checks, flattened in Python's order */ \
    X(const int64_t *, check_idx) \
    X(const double *, check_lo) \
    X(const double *, check_hi) \
    X(int64_t, n_in_ports) \
    X(int64_t, n_out_ports) \
    X(port *, in_ports) \
    X(port *, out_ports) \
    /* ME_FIXED (no event indicators, no time events, no completed steps) */ \
    X(void *, set_time) \
    X(void *, set_x) \
    X(void *, get_dx) \
    X(int64_t, nx) \
    X(double, sub)             /* sub-step (the communication step if none given) */ \
    X(double *, x) \
    X(double *, xt) \
    X(double *, dx) \
    X(double *, k1) \
    X(double *, k2) \
    X(double *, k3) \
    X(double *, k4) \
    X(double *, xn) \
    X(double *, me_time)       /* the instance's clock, shared with Python */

#define STATE_FIELDS(X) \
    X(double, h) \
    X(int64_t, n_units) \
    X(unit *, units) \
    X(int64_t, n_sig) \
    X(const int64_t *, sig_index) \
    X(const double *const *, sig_samples) \
    X(double *, bus) \
    X(volatile double *, hb) \
    X(const volatile int64_t *, log_seq)  /* MessageLog.seq, mirrored by icpwb.cosim.fmi.fmu */ \
    X(int64_t, every) \
    X(int64_t, n_rec) \
    X(const int64_t *, rec_index) \
    X(int64_t, n_conv) \
    X(const int64_t *, conv_cols) \
    X(const double *, conv_scale) \
    X(const double *, conv_shift) \
    X(uint64_t *, xbus)        /* the 64-bit integers' exact cells, one per bus slot */ \
    X(int64_t, n_xrec)         /* recorded 64-bit channels: their 8 bytes into the row */ \
    X(const int64_t *, xrec_cols) \
    X(const int64_t *, xrec_index) \
    X(double *, block)         /* the trace stream's row block (C order) */ \
    X(int64_t, block_rows) \
    X(int64_t, rows)           /* in/out: rows filled */ \
    X(int64_t, k_done)         /* out: the next step to run */ \
    X(int32_t, err_unit) \
    X(int32_t, err_port) \
    X(int32_t, err_status) \
    X(int32_t, err_pad) \
    X(int64_t, err_seq)

/* The user data of the CVode right-hand side and root functions below. */
#define RHS_FIELDS(X) \
    X(void *, comp) \
    X(void *, set_time) \
    X(void *, set_x) \
    X(void *, get_dx) \
    X(void *, get_z) \
    X(void *, nv_data)         /* N_VGetArrayPointer_Serial */ \
    X(int64_t, nx) \
    X(int64_t, nz)

#define FIELD_DECL(type, name) type name;
typedef struct { PORT_FIELDS(FIELD_DECL) } port;
typedef struct { UNIT_FIELDS(FIELD_DECL) } unit;
typedef struct { STATE_FIELDS(FIELD_DECL) } state;
typedef struct { RHS_FIELDS(FIELD_DECL) } rhs_data;

/* The layout, as (what, name, value) rows: what is 0 a struct's size, 1 a field's offset,
 * 2 an enum value; name is "struct" or "struct.field" or the enum's name. */
typedef struct { int32_t what; const char *name; int64_t value; } layout_row;
#define SIZE_ROW(S) {0, #S, (int64_t)sizeof(S)},
#define PORT_ROW(type, f) {1, "port." #f, (int64_t)offsetof(port, f)},
#define UNIT_ROW(type, f) {1, "unit." #f, (int64_t)offsetof(unit, f)},
#define STATE_ROW(type, f) {1, "state." #f, (int64_t)offsetof(state, f)},
#define RHS_ROW(type, f) {1, "rhs_data." #f, (int64_t)offsetof(rhs_data, f)},
#define ENUM_ROW(name, value) {2, #name, (int64_t)(name)},
static const layout_row LAYOUT[] = {
    SIZE_ROW(port) PORT_FIELDS(PORT_ROW)
    SIZE_ROW(unit) UNIT_FIELDS(UNIT_ROW)
    SIZE_ROW(state) STATE_FIELDS(STATE_ROW)
    SIZE_ROW(rhs_data) RHS_FIELDS(RHS_ROW)
    STATUS_ENUM(ENUM_ROW) KIND_ENUM(ENUM_ROW) TYPE_ENUM(ENUM_ROW) ROUND_ENUM(ENUM_ROW)
    HB_ENUM(ENUM_ROW)
};

/* The number of layout rows; *rows points at them (static storage). */
int64_t kernel_layout(const layout_row **rows) {
    *rows = LAYOUT;
    return (int64_t)(sizeof LAYOUT / sizeof LAYOUT[0]);
}

/* The port's float64 values into its typed buffer; a 64-bit entry with an exact cell
 * copies that cell's 8 bytes instead (TypedPort.stage). */
static void to_typed(const port *p, const uint64_t *xbus) {
    int64_t i, n = p->n;
    const double *v = p->values;
    if (p->exact && (p->type == T_I8 || p->type == T_U8)) {
        for (i = 0; i < n; i++) {
            int64_t c = p->exact[i];
            if (c >= 0)
                ((uint64_t *)p->typed)[i] = xbus[c];
            else if (p->type == T_I8)
                ((int64_t *)p->typed)[i] = (int64_t)v[i];
            else
                ((uint64_t *)p->typed)[i] = (uint64_t)v[i];
        }
        return;
    }
    switch (p->type) {
    case T_F4: for (i = 0; i < n; i++) ((float *)p->typed)[i] = (float)v[i]; break;
    case T_I1: for (i = 0; i < n; i++) ((int8_t *)p->typed)[i] = (int8_t)v[i]; break;
    case T_U1: for (i = 0; i < n; i++) ((uint8_t *)p->typed)[i] = (uint8_t)v[i]; break;
    case T_I2: for (i = 0; i < n; i++) ((int16_t *)p->typed)[i] = (int16_t)v[i]; break;
    case T_U2: for (i = 0; i < n; i++) ((uint16_t *)p->typed)[i] = (uint16_t)v[i]; break;
    case T_I4: for (i = 0; i < n; i++) ((int32_t *)p->typed)[i] = (int32_t)v[i]; break;
    case T_U4: for (i = 0; i < n; i++) ((uint32_t *)p->typed)[i] = (uint32_t)v[i]; break;
    case T_I8: for (i = 0; i < n; i++) ((int64_t *)p->typed)[i] = (int64_t)v[i]; break;
    case T_U8: for (i = 0; i < n; i++) ((uint64_t *)p->typed)[i] = (uint64_t)v[i]; break;
    case T_BOOL: for (i = 0; i < n; i++) ((bool *)p->typed)[i] = v[i] != 0.0; break;
    default: break;
    }
}

/* A float64 holds every integer of magnitude up to 2**53 and not all beyond. */
#define EXACT_INT ((int64_t)1 << 53)

/* The port's typed buffer into its float64 values; 0, or 1 + the index of an Int64 /
 * UInt64 value beyond 2**53 that something reads as a float (an entry without an exact
 * cell; refused as TypedPort.inexact: never rounded). */
static int64_t from_typed(const port *p) {
    int64_t i, n = p->n;
    double *v = p->values;
    if (p->type == T_I8)
        for (i = 0; i < n; i++) {
            int64_t x = ((int64_t *)p->typed)[i];
            if ((x > EXACT_INT || x < -EXACT_INT) && !(p->exact && p->exact[i] >= 0)) return i + 1;
        }
    if (p->type == T_U8)
        for (i = 0; i < n; i++)
            if (((uint64_t *)p->typed)[i] > (uint64_t)EXACT_INT && !(p->exact && p->exact[i] >= 0))
                return i + 1;
    switch (p->type) {
    case T_F4: for (i = 0; i < n; i++) v[i] = ((float *)p->typed)[i]; break;
    case T_I1: for (i = 0; i < n; i++) v[i] = ((int8_t *)p->typed)[i]; break;
    case T_U1: for (i = 0; i < n; i++) v[i] = ((uint8_t *)p->typed)[i]; break;
    case T_I2: for (i = 0; i < n; i++) v[i] = ((int16_t *)p->typed)[i]; break;
    case T_U2: for (i = 0; i < n; i++) v[i] = ((uint16_t *)p->typed)[i]; break;
    case T_I4: for (i = 0; i < n; i++) v[i] = ((int32_t *)p->typed)[i]; break;
    case T_U4: for (i = 0; i < n; i++) v[i] = ((uint32_t *)p->typed)[i]; break;
    case T_I8: for (i = 0; i < n; i++) v[i] = (double)((int64_t *)p->typed)[i]; break;
    case T_U8: for (i = 0; i < n; i++) v[i] = (double)((uint64_t *)p->typed)[i]; break;
    case T_BOOL: for (i = 0; i < n; i++) v[i] = ((bool *)p->typed)[i] ? 1.0 : 0.0; break;
    default: break;
    }
    return 0;
}

static int call_port(const port *p) {
    if (p->n_values)
        return ((arr3_fn)p->fn)(p->comp, p->vrs, (size_t)p->n, p->typed, (size_t)p->n);
    return ((arr_fn)p->fn)(p->comp, p->vrs, (size_t)p->n, p->typed);
}

/* The fixed-step sub-steps of an ME FMU from t to t + h, as MEInstance._step_fixed. */
static int me_deriv(state *s, const unit *u, double t, const double *x, double *k) {
    int64_t i, nx = u->nx;
    for (i = 0; i < nx; i++) u->xt[i] = x[i];
    *u->me_time = t;
    s->err_seq = *s->log_seq;  /* MEInstance._set_state quotes messages from here on */
    if (((time_fn)u->set_time)(u->comp, t) > 1) return 1;
    if (nx && ((vec_fn)u->set_x)(u->comp, u->xt, (size_t)nx) > 1) return 2;
    if (nx && ((vec_fn)u->get_dx)(u->comp, u->dx, (size_t)nx) > 1) return 3;
    for (i = 0; i < nx; i++) k[i] = u->dx[i];
    return 0;
}

/* 0, or the failing call (1 setTime, 2 setContinuousStates, 3 getDerivatives,
 * 4 non-finite state) with *t_fail the time it was at. */
static int me_step(state *s, const unit *u, double t, double h, double *t_fail) {
    double t_end = t + h, tol = 1e-12 * fmax(1.0, fabs(t_end)), sub = u->sub ? u->sub : h;
    int64_t i, nx = u->nx;
    double *x = u->x, *xn = u->xn;
    int rc;
    *u->me_time = t;
    while (*u->me_time < t_end - tol) {
        double t0 = *u->me_time, dt = fmin(sub, t_end - t0), t1;
        if (t0 + dt > t_end - tol) dt = t_end - t0;
        if ((rc = me_deriv(s, u, t0, x, u->k1))) goto fail;
        if (u->rk4) {
            double half = dt / 2, sixth = dt / 6.0;
            for (i = 0; i < nx; i++) xn[i] = x[i] + half * u->k1[i];
            if ((rc = me_deriv(s, u, t0 + dt / 2, xn, u->k2))) goto fail;
            for (i = 0; i < nx; i++) xn[i] = x[i] + half * u->k2[i];
            if ((rc = me_deriv(s, u, t0 + dt / 2, xn, u->k3))) goto fail;
            for (i = 0; i < nx; i++) xn[i] = x[i] + dt * u->k3[i];
            if ((rc = me_deriv(s, u, t0 + dt, xn, u->k4))) goto fail;
            for (i = 0; i < nx; i++)
                xn[i] = x[i] + sixth * (((u->k1[i] + 2 * u->k2[i]) + 2 * u->k3[i]) + u->k4[i]);
        } else {
            for (i = 0; i < nx; i++) xn[i] = x[i] + dt * u->k1[i];
        }
        t1 = (t_end - (t0 + dt) <= tol) ? t_end : t0 + dt;
        for (i = 0; i < nx; i++)
            if (!isfinite(xn[i])) { *t_fail = t1; return 4; }
        for (i = 0; i < nx; i++) x[i] = xn[i];
        *u->me_time = t1;
        s->err_seq = *s->log_seq;
        if (((time_fn)u->set_time)(u->comp, t1) > 1) { rc = 1; goto fail; }
        if (nx && ((vec_fn)u->set_x)(u->comp, x, (size_t)nx) > 1) { rc = 2; goto fail; }
    }
    if (*u->me_time != t_end) {
        *u->me_time = t_end;
        s->err_seq = *s->log_seq;
        if (((time_fn)u->set_time)(u->comp, t_end) > 1) { rc = 1; goto fail; }
        if (nx && ((vec_fn)u->set_x)(u->comp, x, (size_t)nx) > 1) { rc = 2; goto fail; }
    }
    return 0;
fail:
    *t_fail = *u->me_time;
    return rc;
}

/* One communication step of an ME_FIXED unit alone: me_step for the tests that check it
 * against the Python reference (icpwb.cosim.fmi.me.fixed_step). */
int kernel_me_step(state *s, unit *u, double t, double h) {
    double t_fail = t;
    return me_step(s, u, t, h, &t_fail);
}

static int fail(state *s, int code, int64_t k, int32_t unit_i, int32_t port_i, int status,
                int64_t seq) {
    s->k_done = k;
    s->err_unit = unit_i;
    s->err_port = port_i;
    s->err_status = status;
    s->err_seq = seq;
    return code;
}

int run_steps(state *s, int64_t k0, int64_t k1) {
    const double h = s->h;
    double *bus = s->bus;
    volatile double *hb = s->hb;
    int64_t k, i, j, p;
    for (k = k0; k < k1; k++) {
        const double t = (double)k * h;
        hb[HB_TIME] = t;
        for (j = 0; j < s->n_sig; j++) bus[s->sig_index[j]] = s->sig_samples[j][k];
        for (i = 0; i < s->n_units; i++) {
            const unit *u = &s->units[i];
            double *v = u->in_values;
            int64_t seq;
            int st;
            hb[HB_WHAT] = (double)i;
            for (j = 0; j < u->n_in; j++) v[j] = bus[u->in_index[j]];
            if (u->scale)  /* a finite value the conversion overflows: refused as types.converted */
                for (j = 0; j < u->n_in; j++) {
                    double y = v[j] * u->scale[j];
                    y = y + u->shift[j];
                    if (isfinite(v[j]) && !isfinite(y)) return fail(s, K_CONVERT, k, (int32_t)i, 0, 0, 0);
                    v[j] = y;
                }
            for (j = 0; j < u->n_round; j++) {
                double *x = &v[u->round_idx[j]];
                switch (u->round_mode[j]) {
                case R_NEAREST: *x = rint(*x); break;
                case R_FLOOR: *x = floor(*x); break;
                case R_CEIL: *x = ceil(*x); break;
                default: *x = trunc(*x); break;
                }
            }
            for (j = 0; j < u->n_check; j++) {
                double x = v[u->check_idx[j]];
                if (!(x >= u->check_lo[j] && x <= u->check_hi[j]))
                    return fail(s, K_RANGE, k, (int32_t)i, 0, 0, 0);
            }
            for (p = 0; p < u->n_in_ports; p++) {
                const port *q = &u->in_ports[p];
                if (!q->n) continue;
                if (q->type != T_F8) to_typed(q, s->xbus);
                seq = *s->log_seq;
                if ((st = call_port(q)) > 1) return fail(s, K_SET, k, (int32_t)i, (int32_t)p, st, seq);
            }
            seq = *s->log_seq;
            if (u->kind == FMI2_CS) {
                st = ((step2_fn)u->do_step)(u->comp, t, h, 1);
                if (st > 1) return fail(s, K_STEP, k, (int32_t)i, 0, st, seq);
            } else if (u->kind == FMI3_CS) {
                st = ((step3_fn)u->do_step)(u->comp, t, h, true, u->event, u->terminate, u->early,
                                            u->last);
                if (st > 1) return fail(s, K_STEP, k, (int32_t)i, 0, st, seq);
                if (*u->terminate) return fail(s, K_TERMINATE, k, (int32_t)i, 0, st, seq);
            } else if (u->kind == CALLBACK) {  /* the instance's own do_step, in Python */
                if (((callback_fn)u->do_step)((int64_t)i, t, h))
                    return fail(s, K_CALLBACK, k, (int32_t)i, 0, 0, seq);
            } else {
                double t_fail = t;
                st = me_step(s, u, t, h, &t_fail);
                if (st) {
                    *u->me_time = t_fail;
                    return fail(s, K_ME, k, (int32_t)i, st, 0, s->err_seq);
                }
            }
            for (p = 0; p < u->n_out_ports; p++) {
                const port *q = &u->out_ports[p];
                if (!q->n) continue;
                seq = *s->log_seq;
                if ((st = call_port(q)) > 1) return fail(s, K_GET, k, (int32_t)i, (int32_t)p, st, seq);
                if (q->type != T_F8 && (st = (int)from_typed(q)))
                    return fail(s, K_INEXACT, k, (int32_t)i, (int32_t)p, st, seq);
            }
        }
        hb[HB_WHAT] = HB_OTHER;
        if ((k + 1) % s->every == 0) {
            double *row = s->block + s->rows * (s->n_rec + 1), *vals = row + 1;
            row[0] = (double)(k + 1) * h;
            for (j = 0; j < s->n_rec; j++) vals[j] = bus[s->rec_index[j]];
            for (j = 0; j < s->n_conv; j++) {
                double *x = &vals[s->conv_cols[j]], y = *x * s->conv_scale[j] + s->conv_shift[j];
                if (isfinite(*x) && !isfinite(y)) return fail(s, K_CONVERT, k, -1, 0, 0, 0);
                *x = y;
            }
            for (j = 0; j < s->n_xrec; j++) ((uint64_t *)vals)[s->xrec_cols[j]] = s->xbus[s->xrec_index[j]];
            s->rows++;
            if (s->rows == s->block_rows) {
                hb[HB_STEPS] = (double)(k + 1);
                s->k_done = k + 1;
                return K_BLOCK_FULL;
            }
        }
        hb[HB_STEPS] = (double)(k + 1);
    }
    s->k_done = k1;
    return K_OK;
}

/* CVode's right-hand side and root functions over an ME FMU's raw calls (user data: an
 * rhs_data), as the Python ones of icpwb.cosim.fmi.me._CVode: the same calls in the same
 * order, so CVode sees the same numbers from either. */
int cvode_rhs(double t, void *y, void *ydot, void *user_data) {
    const rhs_data *d = user_data;
    double *dy = ((nv_data_fn)d->nv_data)(ydot);
    if (((time_fn)d->set_time)(d->comp, t) > 1) return -1;
    if (d->nx) {
        if (((vec_fn)d->set_x)(d->comp, ((nv_data_fn)d->nv_data)(y), (size_t)d->nx) > 1) return -1;
        return ((vec_fn)d->get_dx)(d->comp, dy, (size_t)d->nx) > 1 ? -1 : 0;
    }
    dy[0] = 0.0;
    return 0;
}

int cvode_roots(double t, void *y, double *gout, void *user_data) {
    const rhs_data *d = user_data;
    if (((time_fn)d->set_time)(d->comp, t) > 1) return -1;
    if (d->nx && ((vec_fn)d->set_x)(d->comp, ((nv_data_fn)d->nv_data)(y), (size_t)d->nx) > 1) return -1;
    return ((vec_fn)d->get_z)(d->comp, gout, (size_t)d->nz) > 1 ? -1 : 0;
}

/* A no-op, for measuring the cost of one ctypes call into the kernel. */
int kernel_nop(state *s) { (void)s; return 0; }
