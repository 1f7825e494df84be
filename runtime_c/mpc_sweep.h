/*
 * mpc_sweep.h - the per-set and per-input steps of a generated solver's sweeps
 * (the forward pass, the adjoint sweep, the penalty, the violation measure,
 * the projection and the fallback plan), as static inline functions.
 *
 * The generated glue calls them with its sizes and offsets as constants, so
 * the compiler inlines each into the sweep it belongs to with the same loops
 * it would write by hand (the same operations in the same order: the same
 * bits, and no call on the hot path). Each states the formula it computes.
 */
#ifndef MPC_SWEEP_H
#define MPC_SWEEP_H

#include <float.h>
#include <math.h>
#include <string.h>

/* dst_i = src_i, i < n */
static inline void mpc_sweep_copy(double *dst, const double *src, int n)
{
    int i;
    for (i = 0; i < n; ++i) dst[i] = src[i];
}

/* dst_i = 0, i < n */
static inline void mpc_sweep_zero(double *dst, int n)
{
    int i;
    for (i = 0; i < n; ++i) dst[i] = 0.0;
}

/* dst = src with subnormal numbers flushed to zero (they would slow every operation they enter). */
static inline void mpc_sweep_flushed(double *dst, const double *src, int n)
{
    int i;
    for (i = 0; i < n; ++i) dst[i] = fabs(src[i]) < DBL_MIN ? 0.0 : src[i];
}

/* 1 when some s_i != 0 (an entry the augmented Lagrangian shifts), i < n. */
static inline int mpc_sweep_shifted(const double *s, int n)
{
    int i, shifted = 0;
    for (i = 0; i < n; ++i) shifted |= s[i] != 0.0;
    return shifted;
}

/* 1 when the point (px, py) lies outside the box bb = (x_lo, x_hi, y_lo, y_hi). */
static inline int mpc_sweep_outside(const double *bb, double px, double py)
{
    return px < bb[0] || px > bb[1] || py < bb[2] || py > bb[3];
}

/* r + sum_i w_i pen(h_i + s_i), pen(v) = v^2 (eq) or [v]+^2 ([v]+ keeps a NaN: a failed evaluation). */
static inline double mpc_sweep_penalty(double r, const double *h, const double *w, const double *s, int n, int eq)
{
    int i;
    for (i = 0; i < n; ++i) {
        double v = h[i] + s[i];
        if (!eq) v = v < 0.0 ? 0.0 : v;
        r += w[i] * v * v;
    }
    return r;
}

/*
 * A soft set's entries j0 .. j0 + n - 1 of h (h <= sigma, sigma >= 0, at cost l1 sigma + l2 sigma^2):
 * with v = h + s > 0, sigma = max(0, (2 w v - l1) / (2 (l2 + w))), h <- h - sigma, and the slacks'
 * cost is added to extra. w NULL (no penalty): sigma = [h]+, the entry reads 0 (NaN kept).
 */
static inline double mpc_sweep_soften(double *h, const double *w, const double *s, int j0, const double *l1,
                                      const double *l2, int n, double extra)
{
    int i;
    for (i = 0; i < n; ++i) {
        const int j = j0 + i;
        double v, sg = 0.0;
        if (!w) {
            if (h[j] > 0.0) h[j] = 0.0;
            continue;
        }
        v = h[j] + (s ? s[j] : 0.0);
        if (v > 0.0) {
            sg = (2.0 * w[j] * v - l1[i]) / (2.0 * (l2[i] + w[j]));
            if (!(sg > 0.0)) sg = 0.0;
        }
        h[j] -= sg;
        extra += (l1[i] + l2[i] * sg) * sg;
    }
    return extra;
}

/*
 * The adjoint sweep's weights of one set: mu_i = 2 w_i v_i with v_i = h_i + s_i ([v]+ for
 * inequalities), and P += w_i v_i^2. Returns 1 when some mu_i is not 0 (a NaN too, which
 * then fails the evaluation): the set's kernel is called only then.
 */
static inline int mpc_sweep_mu(const double *h, const double *w, const double *s, int n, int eq, double *mu,
                               double *P)
{
    int active = 0, i;
    if (n == 1 && !eq) {
        const double v = h[0] + s[0];
        if (!(v <= 0.0)) { /* active, or NaN */
            mu[0] = 2.0 * w[0] * v;
            *P += w[0] * v * v;
            active = mu[0] != 0.0;
        }
        return active;
    }
    for (i = 0; i < n; ++i) {
        double v = h[i] + s[i];
        if (!eq) v = v < 0.0 ? 0.0 : v;
        mu[i] = 2.0 * w[i] * v;
        *P += w[i] * v * v;
        active |= mu[i] != 0.0;
    }
    return active;
}

/* The products of a set's adjoint kernel at stage k: the adjoint of x_{k+1} (lam) and the stage's sums. */
typedef struct {
    double *lam;          /* lambda_{k+1} (nx), gets d/dx_{k+1} */
    double *acc_x;        /* sum of the sets' d/dx_k (nx) */
    double *acc_u;        /* sum of their d/du_k (nu) */
    double *acc_up;       /* sum of their d/du_{k-1} (nu) */
    const double *gx, *gu, *gup, *gxn; /* one set's d/dx_k, d/du_k, d/du_{k-1}, d/dx_{k+1} */
} mpc_sweep_adjoint;

/* lam += d/dx_{k+1}, acc += the set's other products (acc zeroed by the stage's first set: *any). */
static inline void mpc_sweep_add_set(const mpc_sweep_adjoint *a, int nx, int nu, int *any)
{
    int i;
    if (!*any) {
        mpc_sweep_zero(a->acc_x, nx);
        mpc_sweep_zero(a->acc_u, nu);
        mpc_sweep_zero(a->acc_up, nu);
        *any = 1;
    }
    for (i = 0; i < nx; ++i) {
        a->lam[i] += a->gxn[i];
        a->acc_x[i] += a->gx[i];
    }
    for (i = 0; i < nu; ++i) {
        a->acc_u[i] += a->gu[i];
        a->acc_up[i] += a->gup[i];
    }
}

/*
 * Stage k's end of the adjoint sweep: the sets' sums added to lambda_k (lam_next) and to the
 * cost-and-dynamics kernel's d/du_k (gu) and d/du_{k-1} (gup); then grad_k (+)= gu (= at the
 * last stage) and grad_{k-1} = gup, which stage k - 1 adds to.
 */
static inline void mpc_sweep_close_stage(const mpc_sweep_adjoint *a, double *lam_next, double *gu, double *gup,
                                         int any, double *grad, int k, int last, int nx, int nu)
{
    int i;
    if (any) {
        for (i = 0; i < nx; ++i) lam_next[i] += a->acc_x[i];
        for (i = 0; i < nu; ++i) {
            gu[i] += a->acc_u[i];
            gup[i] += a->acc_up[i];
        }
    }
    if (k == last) {
        for (i = 0; i < nu; ++i) grad[k * nu + i] = gu[i];
    } else {
        for (i = 0; i < nu; ++i) grad[k * nu + i] += gu[i];
    }
    if (k > 0)
        for (i = 0; i < nu; ++i) grad[(k - 1) * nu + i] = gup[i];
}

/*
 * One set's share of the violation measure at a stage: v = |h_i| (eq) or [h_i]+, n2 += v^2, and
 * (unless the set is measured by a kernel of its own) gv = max(gv, v). Returns -1 on a NaN,
 * else 1 when some h_i > 0 (the measured set's kernel is called only then).
 */
static inline int mpc_sweep_measure(const double *h, int n, int eq, int measured, double *n2, double *gv)
{
    int act = 0, i;
    for (i = 0; i < n; ++i) {
        double v = h[i];
        if (v != v) return -1;
        if (eq) {
            v = fabs(v);
        } else {
            act |= v > 0.0;
            v = v < 0.0 ? 0.0 : v;
        }
        *n2 += v * v;
        if (!measured && v > *gv) *gv = v;
    }
    return act;
}

/* gv = max(gv, m_i) over the entries with h_i > 0; -1 on a NaN measure, else 0. */
static inline int mpc_sweep_measured(const double *m, const double *h, int n, double *gv)
{
    int i;
    for (i = 0; i < n; ++i) {
        const double v = m[i];
        if (v != v) return -1;
        if (h[i] > 0.0 && v > *gv) *gv = v;
    }
    return 0;
}

/* An exact rate chain's violation: gv = max(gv, |u_k - u_{k-1}| - rate) over the N stages of input
   u_k = z[k nu] (u_{-1} = up); -1 on a NaN, else 0. */
static inline int mpc_sweep_rate_violation(const double *z, int N, int nu, double up, double rate, double *gv)
{
    int k;
    for (k = 0; k < N; ++k) {
        const double du = z[k * nu] - (k > 0 ? z[(k - 1) * nu] : up);
        const double v = fabs(du) - rate;
        if (v != v) return -1;
        if (v > *gv) *gv = v;
    }
    return 0;
}

/* z[k nu] clamped to [lo, hi], k < N (one input of every stage onto its box). */
static inline void mpc_sweep_box(double *z, int N, int nu, double lo, double hi)
{
    int k;
    for (k = 0; k < N; ++k) {
        double *v = z + k * nu;
        if (*v < lo) *v = lo;
        if (*v > hi) *v = hi;
    }
}

/* The fallback plan's inputs u (nu) kept finite (a NaN becomes the guess) and in the box. */
static inline void mpc_sweep_fallback_box(double *u, const double *guess, const double *lower, const double *upper,
                                          int nu)
{
    int i;
    for (i = 0; i < nu; ++i) {
        double v = u[i];
        if (v != v) v = guess[i];
        if (v < lower[i]) v = lower[i];
        if (v > upper[i]) v = upper[i];
        u[i] = v;
    }
}

/* *u kept within rate of up and in [lo, hi] (where both can hold: else within the box alone). */
static inline void mpc_sweep_fallback_rate(double *u, double up, double rate, double lo, double hi)
{
    double a = up - rate, b = up + rate, v = *u;
    if (a < lo) a = lo;
    if (b > hi) b = hi;
    if (a <= b) {
        if (v < a) v = a;
        if (v > b) v = b;
    }
    *u = v;
}

#endif /* MPC_SWEEP_H */
