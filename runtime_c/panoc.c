/*
 * panoc.c - PANOC (forward-backward envelope line search with L-BFGS
 * directions) inside a penalty / augmented-Lagrangian outer loop.
 *
 * Notation: z the iterate, gamma the step, zbar = Pi(z - gamma grad psi(z))
 * the forward-backward step, fpr = z - zbar (gamma times the fixed-point
 * residual, as OpEn reports it), FBE the forward-backward envelope.
 *
 * Differences from OpEn, on purpose: the finite-difference Lipschitz
 * estimate leaves z unchanged and uses |z_i|; a non-finite trial point in
 * the line search is a rejected trial, not a failed solve; when the line
 * search fails, the safe step zbar is taken (it always lowers the FBE);
 * the penalty loop reuses nothing stale and stops as soon as ||G|| is
 * below its tolerance.
 */
#define _POSIX_C_SOURCE 200809L
#include "panoc.h"

#include <float.h>
#include <math.h>
#include <string.h>
#include <time.h>

/* Constants of the method (see the reference notes on OpEn's PANOC). */
#define PANOC_ALPHA 0.95            /* gamma = alpha / L */
#define PANOC_L_MIN 1e-6            /* floor of the Lipschitz estimate */
#define PANOC_L_MAX 1e300           /* ceiling of the Lipschitz estimate (no practical cap) */
#define PANOC_FD_REL 1e-6           /* finite-difference step, relative to max(|z_i|, 1) */
#define PANOC_QUB_SLACK 1e-6        /* relative slack in the quadratic upper bound test */
#define PANOC_MAX_L_UPDATES 10      /* L doublings per iteration at most */
#define PANOC_MAX_LS 10             /* tau halvings at most before the safe step */
#define PANOC_MAX_SAFE_SHRINKS 60   /* halvings of gamma while the safe step's gradient is not finite */
#define PANOC_RUNOFF_Z 1e15         /* |z|_inf beyond this: the iterates ran off (MPC_NOT_CONVERGED_DIVERGED) */
#define PANOC_RUNOFF_COST -1e20     /* J below this: the cost ran off */
#define MPC_SCALE_GRAD_MAX 100.0    /* gradient-based scaling: factor min(1, this / ||grad||_inf) (IPOPT's) */
#define MPC_SCALE_SPAN 1e4          /* scaling "auto": entries scaled when their gradient norms span more than this */
#define MPC_AUTO_PENALTY_MAX 10.0   /* initial_penalty_rule "auto": the first q at most this */
#define MPC_KKT_LOOSE 10.0          /* the gamma-scaled stop: complementarity within 10 sqrt(ctol) */
#define MPC_MULTIPLIER_MAX 1e20     /* multipliers are clipped to [-this, this] (ALGENCAN's safeguard) */
#define LBFGS_SY_EPS 1e-10          /* reject a pair when s'y <= eps s's (its curvature, scale-free) */
#define LBFGS_CBFGS_EPS 1e-8        /* C-BFGS: reject unless s'y/s's > eps * ||fpr|| */

double mpc_now_ms(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e3 + (double)ts.tv_nsec * 1e-6;
}

long mpc_workspace_doubles(int nz, int nh, int lbfgs_memory)
{
    return MPC_WORKSPACE_DOUBLES((long)nz, (long)nh, (long)lbfgs_memory); /* codegen/abi.py's layout */
}

/* Inner-solver state: pointers into the caller's workspace. */
typedef struct {
    const mpc_problem *prob;  /* the oracle */
    const double *w;          /* penalty weight per entry */
    const double *s;          /* shift per entry */
    int nz;                   /* decision variables */
    int nh;                   /* constraint entries */
    int mem;                  /* L-BFGS memory */
    double *z;                /* current iterate */
    double *grad;             /* gradient of psi at z */
    double *zbar;             /* forward-backward step at z */
    double *fpr;              /* z - zbar */
    double *d;                /* L-BFGS direction */
    double *zt;               /* trial point */
    double *gradt;            /* gradient at the trial point */
    double *zbart;            /* forward-backward step at the trial point */
    double *best;             /* best forward-backward step seen */
    double *zold;             /* z of the last accepted L-BFGS pair */
    double *fprold;           /* fpr of the last accepted L-BFGS pair */
    double *S;                /* L-BFGS s vectors, ring of mem x nz */
    double *Y;                /* L-BFGS y vectors, ring of mem x nz */
    double *rho;              /* 1 / s'y per pair */
    double *alpha;            /* two-loop scratch */
    double *h;                /* h at z */
    double *ht;               /* h at the trial point */
    double *hbar;             /* h at zbar */
    double *hbest;            /* h at best */
    double psi;               /* psi at z */
    double cost;              /* J at z */
    double cost_bar;          /* J at zbar */
    double cost_best;         /* J at best */
    double gamma;             /* step size */
    double L;                 /* Lipschitz estimate, alpha / gamma */
    double nfpr;              /* ||fpr|| */
    double best_nfpr;         /* ||fpr|| belonging to best */
    int lb_count;             /* stored pairs */
    int lb_head;              /* index of the newest pair */
    int lb_has_old;           /* zold/fprold hold a point */
    double lb_h0;             /* initial Hessian scale s'y / y'y of the newest pair */
    int n_grad;               /* cost+gradient evaluations */
    int n_cost;               /* cost-only evaluations */
    double deadline;          /* absolute deadline in ms (<= 0: none) */
    int scaled;               /* 1: the stop tests gamma ||R||; 0: ||R|| */
    int start_seen;           /* the first inner problem's start was evaluated */
    double start_cost;        /* J there (z0) */
    double start_gmax;        /* ||grad psi||_inf there */
    int use_direction;        /* 1: the problem's direction callback before L-BFGS */
    int direction_rest;       /* 1: the last line search with the direction failed: L-BFGS's step next */
    double lm;                /* the direction's regularisation, relative to its model's scale (Levenberg-Marquardt) */
} panoc_state;

static double dot(const double *a, const double *b, int n)
{
    double r = 0.0;
    int i;
    for (i = 0; i < n; ++i) r += a[i] * b[i];
    return r;
}

static int all_finite(const double *a, int n)
{
    int i;
    for (i = 0; i < n; ++i)
        if (!isfinite(a[i])) return 0;
    return 1;
}

/* The iterate or the cost ran off: |z|_inf > 1e15 or J < -1e20. */
static int ran_off(const double *z, int n, double cost)
{
    int i;
    if (cost < PANOC_RUNOFF_COST) return 1;
    for (i = 0; i < n; ++i)
        if (fabs(z[i]) > PANOC_RUNOFF_Z) return 1;
    return 0;
}

/* Penalty term sum_i w_i pen_i(h_i + s_i); pen = [v]+^2 or v^2 (branch-free). */
static double penalty_term(const mpc_problem *p, const double *w, const double *s,
                           const double *h)
{
    double r = 0.0;
    int i;
    for (i = 0; i < p->nh; ++i) {
        double v = h[i] + s[i];
        double lo = p->is_eq[i] ? v : 0.0;
        v = v > lo ? v : lo;
        r += w[i] * v * v;
    }
    return r;
}

/* zbar = Pi(z - gamma g); fpr = z - zbar; returns ||fpr||. */
static double fb_step(const panoc_state *st, const double *z, const double *g,
                      double *zbar, double *fpr)
{
    const double *lo = st->prob->lower, *up = st->prob->upper;
    double n2 = 0.0;
    int i;
    if (st->prob->project) {
        for (i = 0; i < st->nz; ++i) zbar[i] = z[i] - st->gamma * g[i];
        st->prob->project(st->prob->ctx, zbar);
        for (i = 0; i < st->nz; ++i) {
            double e = z[i] - zbar[i];
            if (fpr) fpr[i] = e;
            n2 += e * e;
        }
        return sqrt(n2);
    }
    for (i = 0; i < st->nz; ++i) {
        double v = z[i] - st->gamma * g[i];
        if (v < lo[i]) v = lo[i];
        if (v > up[i]) v = up[i];
        zbar[i] = v;
        if (fpr) {
            fpr[i] = z[i] - v;
            n2 += fpr[i] * fpr[i];
        } else {
            double e = z[i] - v;
            n2 += e * e;
        }
    }
    return sqrt(n2);
}

/* The direction's regularisation raised: floor below it, else factor times lm, at most 1e6. */
static double lm_raise(double lm, double factor, double floor)
{
    return lm < floor ? floor : (lm * factor > 1e6 ? 1e6 : lm * factor);
}

/* x <- Pi_Z(x): the problem's projection, or the box. */
static void project_onto_z(const panoc_state *st, double *x)
{
    int i;
    if (st->prob->project) {
        st->prob->project(st->prob->ctx, x);
        return;
    }
    for (i = 0; i < st->nz; ++i) {
        if (x[i] < st->prob->lower[i]) x[i] = st->prob->lower[i];
        if (x[i] > st->prob->upper[i]) x[i] = st->prob->upper[i];
    }
}

/* psi and gradient at x; returns 1 when everything is finite. */
static int eval_grad(panoc_state *st, const double *x, double *psi, double *cost,
                     double *h, double *g)
{
    const mpc_problem *p = st->prob;
    double pen = 0.0;
    st->n_grad++;
    if (p->value_grad(p->ctx, x, st->w, st->s, cost, &pen, h, g) != MPC_EVAL_OK) return 0;
    *psi = *cost + pen;
    return isfinite(*psi) && all_finite(g, st->nz);
}

/* psi only at x; returns 1 when finite. */
static int eval_value(panoc_state *st, const double *x, double *psi, double *cost, double *h)
{
    const mpc_problem *p = st->prob;
    double pen = 0.0;
    st->n_cost++;
    if (p->value(p->ctx, x, st->w, st->s, cost, &pen, h) != MPC_EVAL_OK) return 0;
    *psi = *cost + pen;
    return isfinite(*psi);
}

static void lbfgs_reset(panoc_state *st)
{
    st->lb_count = 0;
    st->lb_head = -1;
    st->lb_has_old = 0;
}

/*
 * Offer the pair (z, fpr): s = z - zold, y = fpr - fprold. A pair is kept
 * when s'y > 1e-10 s's and s'y / s's > 1e-8 ||fpr|| (C-BFGS); on rejection the
 * old point stays, so the next s spans two steps. (OpEn rejects s'y <= 1e-10
 * absolutely; with a small gamma, y = gamma (grad' - grad) makes every pair of
 * a badly scaled problem fall below that, and PANOC degrades to projected
 * gradient steps. The curvature s'y / s's does not depend on the scale.)
 */
static void lbfgs_update(panoc_state *st)
{
    int n = st->nz, i;
    double *snew, *ynew, sy, ss, yy;
    if (!st->lb_has_old) {
        memcpy(st->zold, st->z, sizeof(double) * (size_t)n);
        memcpy(st->fprold, st->fpr, sizeof(double) * (size_t)n);
        st->lb_has_old = 1;
        return;
    }
    {
        int slot = (st->lb_head + 1) % st->mem;
        snew = st->S + (long)slot * n;
        ynew = st->Y + (long)slot * n;
        sy = ss = yy = 0.0;
        for (i = 0; i < n; ++i) {
            double si = st->z[i] - st->zold[i];
            double yi = st->fpr[i] - st->fprold[i];
            snew[i] = si;
            ynew[i] = yi;
            sy += si * yi;
            ss += si * si;
            yy += yi * yi;
        }
        if (!(ss > DBL_MIN) || !(sy > LBFGS_SY_EPS * ss) || !(sy / ss > LBFGS_CBFGS_EPS * st->nfpr))
            return; /* rejected: slot content is scratch, zold kept */
        st->rho[slot] = 1.0 / sy;
        st->lb_h0 = sy / yy;
        st->lb_head = slot;
        if (st->lb_count < st->mem) st->lb_count++;
        memcpy(st->zold, st->z, sizeof(double) * (size_t)n);
        memcpy(st->fprold, st->fpr, sizeof(double) * (size_t)n);
    }
}

/* d = H fpr by the two-loop recursion (d = fpr without stored pairs). */
static void lbfgs_apply(panoc_state *st)
{
    int n = st->nz, k, j, i;
    double *d = st->d;
    memcpy(d, st->fpr, sizeof(double) * (size_t)n);
    if (st->lb_count == 0) return;
    for (k = 0, j = st->lb_head; k < st->lb_count; ++k, j = (j - 1 + st->mem) % st->mem) {
        const double *s = st->S + (long)j * n, *y = st->Y + (long)j * n;
        double a = st->rho[j] * dot(s, d, n);
        st->alpha[j] = a;
        for (i = 0; i < n; ++i) d[i] -= a * y[i];
    }
    for (i = 0; i < n; ++i) d[i] *= st->lb_h0;
    j = (st->lb_head - st->lb_count + 1 + st->mem) % st->mem;
    for (k = 0; k < st->lb_count; ++k, j = (j + 1) % st->mem) {
        const double *s = st->S + (long)j * n, *y = st->Y + (long)j * n;
        double b = st->rho[j] * dot(y, d, n);
        double c = st->alpha[j] - b;
        for (i = 0; i < n; ++i) d[i] += c * s[i];
    }
}

static int out_of_time(const panoc_state *st)
{
    return st->deadline > 0.0 && mpc_now_ms() >= st->deadline;
}

static void swap_ptr(double **a, double **b)
{
    double *t = *a;
    *a = *b;
    *b = t;
}

/* Copy zbar and its h into best when its residual is the smallest so far. */
static void keep_best(panoc_state *st)
{
    if (st->nfpr < st->best_nfpr) {
        st->best_nfpr = st->nfpr;
        memcpy(st->best, st->zbar, sizeof(double) * (size_t)st->nz);
        memcpy(st->hbest, st->hbar, sizeof(double) * (size_t)st->nh);
        st->cost_best = st->cost_bar;
    }
}

/* The residual the inner stop tests (see mpc_settings.scaled_residual). */
static double inner_residual(const panoc_state *st)
{
    switch (st->scaled) {
    case 1: return st->nfpr;                 /* gamma ||R|| */
    case 2: {                                /* ||R|| / max(1, |psi|) */
        double a = fabs(st->psi);
        return st->nfpr / st->gamma / (a > 1.0 ? a : 1.0);
    }
    default: return st->nfpr / st->gamma;    /* ||R|| */
    }
}

/*
 * One PANOC solve of min psi(z) over the box, from st->z (already in the
 * box). On return st->best holds the best forward-backward step (finite),
 * st->hbest and st->cost_best belong to it. Returns an mpc_status;
 * *iters receives the iterations taken.
 */
static mpc_status panoc_inner(panoc_state *st, double tol, int max_iter, double L_init, int *iters)
{
    int n = st->nz, i, k;
    double psi_bar = 0.0, psi_bar_next = 0.0;
    int carried = 0;
    *iters = 0;
    st->best_nfpr = INFINITY;
    lbfgs_reset(st);

    /* psi(z), grad psi(z) */
    if (!eval_grad(st, st->z, &st->psi, &st->cost, st->h, st->grad)) {
        /* keep a finite answer: the starting point itself */
        memcpy(st->best, st->z, sizeof(double) * (size_t)n);
        if (eval_value(st, st->z, &psi_bar, &st->cost_best, st->hbest) == 0) st->cost_best = NAN;
        return MPC_NOT_FINITE_COMPUTATION;
    }
    if (!st->start_seen) {
        st->start_seen = 1;
        st->start_cost = st->cost;
        st->start_gmax = 0.0;
        for (i = 0; i < n; ++i)
            if (fabs(st->grad[i]) > st->start_gmax) st->start_gmax = fabs(st->grad[i]);
    }
    /* the start is the fallback answer until a finite forward-backward step exists */
    memcpy(st->best, st->z, sizeof(double) * (size_t)n);
    memcpy(st->hbest, st->h, sizeof(double) * (size_t)st->nh);
    st->cost_best = st->cost;

    /* L0 = ||grad(z + delta) - grad(z)|| / ||delta||, delta_i = 1e-6 max(|z_i|, 1),
       unless the caller carries an estimate over from the previous outer iteration */
    if (L_init > 0.0) {
        st->L = L_init < PANOC_L_MIN ? PANOC_L_MIN : (L_init > PANOC_L_MAX ? PANOC_L_MAX : L_init);
        st->gamma = PANOC_ALPHA / st->L;
    } else {
        double dn2 = 0.0, gn2 = 0.0, psit, costt, L;
        for (i = 0; i < n; ++i) {
            double di = PANOC_FD_REL * (fabs(st->z[i]) > 1.0 ? fabs(st->z[i]) : 1.0);
            st->zt[i] = st->z[i] + di;
            dn2 += di * di;
        }
        if (eval_grad(st, st->zt, &psit, &costt, st->ht, st->gradt)) {
            for (i = 0; i < n; ++i) {
                double e = st->gradt[i] - st->grad[i];
                gn2 += e * e;
            }
            L = sqrt(gn2 / dn2);
        } else {
            L = PANOC_L_MIN;
        }
        if (!(L > PANOC_L_MIN)) L = PANOC_L_MIN;
        if (L > PANOC_L_MAX) L = PANOC_L_MAX;
        st->L = L;
        st->gamma = PANOC_ALPHA / L;
    }
    st->nfpr = fb_step(st, st->z, st->grad, st->zbar, st->fpr);

    for (k = 0;; ++k) {
        double sigma, fbe, rhs, fpr_dot_grad, nfpr2;
        int j, accepted = 0, finite_bar, slack_used = 0, searched = 0;
        *iters = k;

        /* psi(zbar): needed for the quadratic upper bound and for the answer (the line
           search already evaluated it at an accepted trial) */
        if (carried) {
            psi_bar = psi_bar_next;
            finite_bar = 1;
            carried = 0;
        } else {
            finite_bar = eval_value(st, st->zbar, &psi_bar, &st->cost_bar, st->hbar);
        }

        /*
         * Quadratic upper bound: psi(zbar) <= psi(z) - <grad, fpr>
         *   + alpha/(2 gamma) ||fpr||^2 + 1e-6 |psi(z)|; else L <- 2L, gamma <- gamma/2.
         */
        /* (a non-finite psi(zbar) keeps halving gamma past the 10-update limit, up to L_max, and
           so does a psi(zbar) above psi(z): a step that raises psi is no step (HS066's first
           step from a feasible start, gamma from the cost's zero curvature, reached exp(100)
           in its constraints, psi 3.6e87, and a multiplier of 1e20 the loop never unwound) */
        fpr_dot_grad = dot(st->grad, st->fpr, n);
        for (j = 0; st->L < PANOC_L_MAX; ++j) {
            double bound = st->psi - fpr_dot_grad
                + PANOC_ALPHA / (2.0 * st->gamma) * st->nfpr * st->nfpr
                + PANOC_QUB_SLACK * fabs(st->psi);
            if (finite_bar && (psi_bar <= bound || (j >= PANOC_MAX_L_UPDATES && psi_bar <= st->psi))) {
                slack_used = psi_bar > bound - PANOC_QUB_SLACK * fabs(st->psi);
                break;
            }
            st->L *= 2.0;
            st->gamma *= 0.5;
            lbfgs_reset(st);
            st->nfpr = fb_step(st, st->z, st->grad, st->zbar, st->fpr);
            fpr_dot_grad = dot(st->grad, st->fpr, n);
            finite_bar = eval_value(st, st->zbar, &psi_bar, &st->cost_bar, st->hbar);
        }
        /* the stop test after the step size passed the bound: a gamma too long (L at
           its floor) makes ||R|| = ||fpr|| / gamma look small at any point */
        if (inner_residual(st) < tol && finite_bar) {
            st->best_nfpr = INFINITY; /* the converged point is the answer */
            keep_best(st);
            return MPC_CONVERGED;
        }
        if (finite_bar) keep_best(st);

        if (k >= max_iter) return MPC_NOT_CONVERGED_ITERATIONS;
        if (out_of_time(st)) return MPC_NOT_CONVERGED_OUT_OF_TIME;

        /* sigma = (1 - alpha) / (4 gamma) */
        sigma = (1.0 - PANOC_ALPHA) / (4.0 * st->gamma);
        nfpr2 = st->nfpr * st->nfpr;
        /* FBE(z) = psi(z) - <grad, fpr> + ||fpr||^2 / (2 gamma) */
        fbe = st->psi - fpr_dot_grad + nfpr2 / (2.0 * st->gamma);
        rhs = fbe - sigma * nfpr2 + 10.0 * DBL_EPSILON * (1.0 + fabs(fbe));

        {
            double tau = 1.0;
            int m, have_d = 0, dir_used = 0;
            if (k > 0) lbfgs_update(st);
            if (st->use_direction && !st->direction_rest) {
                /* the problem's second-order step; L-BFGS where it has none */
                have_d = st->prob->direction(st->prob->ctx, st->z, st->w, st->s, st->h, st->grad, st->zbar,
                                             st->gamma, st->lm, st->d) == MPC_EVAL_OK && all_finite(st->d, n);
                dir_used = have_d;
                if (have_d) {
                    /*
                     * The step's point projected onto Z: the model knows nothing of the
                     * bounds of the inputs it leaves free, and a point outside Z costs the
                     * envelope dist^2 / (2 gamma), which a small gamma makes prohibitive. The
                     * trial points (1 - tau) zbar + tau Pi(z - d) then all lie in Z.
                     */
                    for (i = 0; i < n; ++i) st->zt[i] = st->z[i] - st->d[i];
                    project_onto_z(st, st->zt);
                    for (i = 0; i < n; ++i) st->d[i] = st->z[i] - st->zt[i];
                }
            }
            if (!have_d && k > 0) {
                lbfgs_apply(st);
                have_d = 1;
            }
            searched = have_d;
            for (m = 0; have_d && m <= PANOC_MAX_LS; ++m, tau *= 0.5) {
                double psit, costt, fbet, nt2 = 0.0, dg = 0.0;
                /* z+ = z - (1 - tau) fpr - tau d */
                for (i = 0; i < n; ++i)
                    st->zt[i] = st->z[i] - (1.0 - tau) * st->fpr[i] - tau * st->d[i];
                if (!eval_grad(st, st->zt, &psit, &costt, st->ht, st->gradt)) {
                    if (out_of_time(st)) break;
                    continue;
                }
                /* zbar+ = Pi(z+ - gamma grad+), FBE(z+) */
                if (st->prob->project) {
                    for (i = 0; i < n; ++i) st->zbart[i] = st->zt[i] - st->gamma * st->gradt[i];
                    st->prob->project(st->prob->ctx, st->zbart);
                    for (i = 0; i < n; ++i) {
                        double e = st->zt[i] - st->zbart[i];
                        nt2 += e * e;
                        dg += st->gradt[i] * e;
                    }
                } else {
                    for (i = 0; i < n; ++i) {
                        double v = st->zt[i] - st->gamma * st->gradt[i], e;
                        if (v < st->prob->lower[i]) v = st->prob->lower[i];
                        if (v > st->prob->upper[i]) v = st->prob->upper[i];
                        st->zbart[i] = v;
                        e = st->zt[i] - v;
                        nt2 += e * e;
                        dg += st->gradt[i] * e;
                    }
                }
                fbet = psit - dg + nt2 / (2.0 * st->gamma);
                if (fbet <= rhs) {
                    /*
                     * The quadratic upper bound at the trial too (as alpaqa): the FBE
                     * of a trial where gamma is too long for the local curvature
                     * underestimates psi without limit, and accepting it lets the
                     * iterates run off. Checked where the residual grew a hundredfold (one
                     * evaluation, psi(zbar+), the next iteration's anyway).
                     */
                    /* (and after a second-order step that raised psi: it jumps far) */
                    if (nt2 > 1e4 * nfpr2 || (dir_used && psit > st->psi)) {
                        double pb, cb;
                        if (!eval_value(st, st->zbart, &pb, &cb, st->hbar) ||
                            pb > psit - dg + PANOC_ALPHA / (2.0 * st->gamma) * nt2 + PANOC_QUB_SLACK * fabs(psit)) {
                            if (out_of_time(st)) break;
                            continue;
                        }
                        psi_bar_next = pb;
                        st->cost_bar = cb;
                        carried = 1;
                    }
                    /* accept: the trial's data become the iterate's */
                    swap_ptr(&st->z, &st->zt);
                    swap_ptr(&st->grad, &st->gradt);
                    swap_ptr(&st->zbar, &st->zbart);
                    swap_ptr(&st->h, &st->ht);
                    st->psi = psit;
                    st->cost = costt;
                    for (i = 0; i < n; ++i) st->fpr[i] = st->z[i] - st->zbar[i];
                    st->nfpr = sqrt(nt2);
                    accepted = 1;
                    if (dir_used) {
                        /* the model's trust: a full step accepted loosens it, a short one tightens */
                        if (m == 0) st->lm = st->lm < 1e-10 ? 0.0 : st->lm * 0.1;
                        else if (m > 2) st->lm = lm_raise(st->lm, 10.0, 1e-8);
                    }
                    break;
                }
                if (out_of_time(st)) break;
            }
            st->direction_rest = dir_used && !accepted;
        }
        if (!accepted) {
            /* a failed line search with the second-order step: its model trusted less, and
               L-BFGS's step at the next iteration (then the second-order step again) */
            if (st->use_direction && st->direction_rest) st->lm = lm_raise(st->lm, 100.0, 1e-6);
            /*
             * A line search that failed where gamma passed the quadratic upper bound only by
             * its slack (1e-6 |psi|): near a solution psi's changes are far below that slack,
             * the envelope's descent property does not hold for that gamma, and every line
             * search would fail (the safe steps alone converge slowly): gamma halved.
             */
            if (searched && slack_used) {
                st->L *= 2.0;
                st->gamma *= 0.5;
                lbfgs_reset(st);
            }
            /*
             * The safe step: z <- zbar (the first iteration, or a failed line
             * search). Where the gradient at zbar is not finite, the step is
             * shortened (gamma halved, L doubled) until it is: the solve ends
             * only when no finite step can be found.
             */
            double psit, costt;
            int r;
            for (r = 0;; ++r) {
                memcpy(st->zt, st->zbar, sizeof(double) * (size_t)n);
                if (eval_grad(st, st->zt, &psit, &costt, st->ht, st->gradt)) break;
                if (r >= PANOC_MAX_SAFE_SHRINKS || st->L >= PANOC_L_MAX || out_of_time(st)) {
                    *iters = k + 1;
                    return MPC_NOT_FINITE_COMPUTATION;
                }
                st->L *= 2.0;
                st->gamma *= 0.5;
                lbfgs_reset(st);
                st->nfpr = fb_step(st, st->z, st->grad, st->zbar, st->fpr);
            }
            swap_ptr(&st->z, &st->zt);
            swap_ptr(&st->grad, &st->gradt);
            swap_ptr(&st->h, &st->ht);
            st->psi = psit;
            st->cost = costt;
            st->nfpr = fb_step(st, st->z, st->grad, st->zbar, st->fpr);
        }
        if (ran_off(st->z, n, st->cost)) {
            *iters = k + 1;
            return MPC_NOT_CONVERGED_DIVERGED;
        }
    }
}

/* ||G|| with G_i = [h_i]+ (inequality) or h_i (equality); per group too. */
static double g_norm(const mpc_problem *p, const double *h, double *group_norms)
{
    double tot = 0.0;
    int i, g;
    if (group_norms)
        for (g = 0; g < p->ngroups; ++g) group_norms[g] = 0.0;
    for (i = 0; i < p->nh; ++i) {
        double v = h[i];
        if (!p->is_eq[i] && v < 0.0) v = 0.0;
        tot += v * v;
        if (group_norms) group_norms[p->group[i]] += v * v;
    }
    if (group_norms)
        for (g = 0; g < p->ngroups; ++g) group_norms[g] = sqrt(group_norms[g]);
    return sqrt(tot);
}

#define MPC_MAX_GROUPS 16

/* Largest violation per group at z (own units from the oracle, else max G_i). */
static int group_violation(const mpc_problem *p, const double *z, const double *h, double *viol)
{
    int i, g;
    if (p->violation) {
        if (p->violation(p->ctx, z, h, viol) != MPC_EVAL_OK) return 0;
        for (g = 0; g < p->ngroups; ++g)
            if (!(viol[g] >= 0.0)) return 0; /* NaN is a failed evaluation, never "met" */
        return 1;
    }
    for (g = 0; g < p->ngroups; ++g) viol[g] = 0.0;
    for (i = 0; i < p->nh; ++i) {
        double v = p->is_eq[i] ? fabs(h[i]) : h[i];
        if (v != v) return 0;
        if (v > viol[p->group[i]]) viol[p->group[i]] = v;
    }
    return 1;
}

/*
 * KKT measures at st->best, the answer of the last inner problem, with the
 * weights w and shifts s it was solved at. The gradient of psi there is the
 * gradient of the Lagrangian J + y'h with y_i = 2 w_i [h_i + s_i]+ (or
 * 2 w_i (h_i + s_i) for equalities), the multipliers the update returns:
 *   stationarity    = ||z - Pi_Z(z - grad L)||_inf (a unit projected-gradient step)
 *   complementarity = max over inequalities |min(y_i / (2 w_i), -h_i)|, in the
 *                     constraints' units (the multiplier as the update sees it:
 *                     (y+ - y) / (2 w) is its change)
 *   gain            = <grad L, z - Pi_Z(z - gamma grad L)> (one step of the solver's length)
 *   gmax            = ||grad L||_inf (the gradient's own scale at the answer)
 *   fcost           = sum_i |y_i| viol_i, the first-order cost of the violation left
 *                     (what the cost would rise by, to first order, to meet the
 *                     constraints exactly: an answer that is below the optimum by
 *                     more than the tolerance because it violates is not a KKT point)
 *   fcost_eq        = the same over the equalities alone (their h is their own measure;
 *                     an inequality's h may be a surrogate of its set's measure, see kkt_miss)
 *   slack_cost      = sum over inequalities with slack of y_i (-h_i): complementarity in the
 *                     cost's units, what a multiplier left on an entry with slack holds the
 *                     answer above the optimum by, to first order (y_i / (2 w_i), the
 *                     constraint's units, is small under a large penalty whatever the gap)
 * Returns 0 when the gradient is not finite there. Uses zt, gradt, zbart, ht.
 */
static void project_step(const panoc_state *st, const double *z, const double *g, double t, double *out)
{
    const mpc_problem *p = st->prob;
    int i;
    for (i = 0; i < st->nz; ++i) out[i] = z[i] - t * g[i];
    if (p->project) {
        p->project(p->ctx, out);
        return;
    }
    for (i = 0; i < st->nz; ++i) {
        if (out[i] < p->lower[i]) out[i] = p->lower[i];
        if (out[i] > p->upper[i]) out[i] = p->upper[i];
    }
}

static int kkt_measures(panoc_state *st, double *stat, double *comp, double *gain, double *gmax,
                        double *fcost, double *fcost_eq, double *slack_cost)
{
    const mpc_problem *p = st->prob;
    double psi, cost, r = 0.0, c = 0.0, dg = 0.0, gm = 0.0, fc = 0.0, fe = 0.0, sc = 0.0;
    int i;
    memcpy(st->zt, st->best, sizeof(double) * (size_t)st->nz);
    if (!eval_grad(st, st->zt, &psi, &cost, st->ht, st->gradt)) return 0;
    project_step(st, st->zt, st->gradt, 1.0, st->zbart);
    for (i = 0; i < st->nz; ++i) {
        double e = fabs(st->zt[i] - st->zbart[i]);
        if (e > r) r = e;
        if (fabs(st->gradt[i]) > gm) gm = fabs(st->gradt[i]);
    }
    *gmax = gm;
    /* the first-order gain of one projected-gradient step of the solver's own length gamma */
    project_step(st, st->zt, st->gradt, st->gamma, st->zbart);
    for (i = 0; i < st->nz; ++i) dg += st->gradt[i] * (st->zt[i] - st->zbart[i]);
    *gain = dg;
    for (i = 0; i < st->nh; ++i) {
        double v = st->ht[i] + st->s[i], y, m;
        if (p->is_eq[i]) {
            fe += fabs(2.0 * st->w[i] * v * st->ht[i]);
            continue;
        }
        y = v > 0.0 ? v : 0.0; /* y_i / (2 w_i): the multiplier in the constraint's units */
        m = y < -st->ht[i] ? y : -st->ht[i];
        if (fabs(m) > c) c = fabs(m);
        if (st->ht[i] > 0.0) fc += 2.0 * st->w[i] * y * st->ht[i];
        else sc -= 2.0 * st->w[i] * y * st->ht[i];
    }
    *stat = r;
    *comp = c;
    *fcost = fc + fe;
    *fcost_eq = fe;
    *slack_cost = sc;
    return isfinite(r) && isfinite(c) && isfinite(fc) && isfinite(fe) && isfinite(sc);
}

/*
 * Whether st->best is stationary for the violation V = 0.5 ||G||^2 itself: its
 * projected gradient ||z - Pi_Z(z - t grad V)||_inf / t <= 1e-3 ||grad V||_inf (the
 * gradient is held by Z) or grad V = 0 (the violation depends on nothing the
 * solver can change). The step t = 1e-6 max(1, ||z||_inf) / ||grad V||_inf is short
 * enough that only what holds z at its place in Z holds the step, whatever the
 * gradient's scale: a unit step is cut at Z's border, and a box of width 1 made
 * any gradient above 1e3 look held (HS116 with scaling "all" was declared
 * infeasible after 2 outer iterations, violation 49, at a point where V's
 * gradient is 2e4 on an entry strictly inside its bounds).
 * grad V = grad(J + sum 0.5 pen(h)) - grad J, two evaluations; wtmp and
 * zeros are nh scratch vectors. Only asked before an infeasibility verdict.
 */
static int violation_stationary(panoc_state *st, double *wtmp, double *zeros)
{
    const double *w = st->w, *s = st->s;
    double psi, cost, r = 0.0, gmax = 0.0, zmax = 1.0, t;
    int i, ok;
    for (i = 0; i < st->nh; ++i) {
        wtmp[i] = 0.0;
        zeros[i] = 0.0;
    }
    st->w = wtmp;
    st->s = zeros;
    ok = eval_grad(st, st->best, &psi, &cost, st->ht, st->grad);
    for (i = 0; i < st->nh; ++i) wtmp[i] = 0.5;
    ok = ok && eval_grad(st, st->best, &psi, &cost, st->ht, st->gradt);
    st->w = w;
    st->s = s;
    if (!ok) return 0;
    for (i = 0; i < st->nz; ++i) {
        st->gradt[i] -= st->grad[i];
        if (fabs(st->gradt[i]) > gmax) gmax = fabs(st->gradt[i]);
        if (fabs(st->best[i]) > zmax) zmax = fabs(st->best[i]);
    }
    if (!(gmax > 0.0)) return gmax == 0.0;
    t = 1e-6 * zmax / gmax;
    project_step(st, st->best, st->gradt, t, st->zbart);
    for (i = 0; i < st->nz; ++i) {
        double e = fabs(st->best[i] - st->zbart[i]);
        if (e > r) r = e;
    }
    return r <= 1e-3 * t * gmax;
}

/*
 * Variable scaling (settings.scale_constraints & 2, box decision sets only): the solver works
 * on z~ = z / d with d_i = max(1, |z0_i|) (the start's magnitude), over the box [lo / d, up / d].
 * The oracle sees the user's z = d z~; values, h, violations and multipliers are the user's; the
 * gradient is d grad. Exact: the same problem in other coordinates, and the box's projection
 * is still a box's. The answer is returned in the user's units.
 */
typedef struct {
    const mpc_problem *p; /* the user's problem */
    const double *d;      /* the diagonal */
    double *x;            /* the user's point d z~ (scratch) */
} vscale_ctx;

static const double *vs_user(vscale_ctx *c, const double *zs)
{
    int i;
    for (i = 0; i < c->p->nz; ++i) c->x[i] = c->d[i] * zs[i];
    return c->x;
}

static int vs_value(void *ctx, const double *z, const double *w, const double *s,
                    double *cost, double *pen, double *h)
{
    vscale_ctx *c = (vscale_ctx *)ctx;
    return c->p->value(c->p->ctx, vs_user(c, z), w, s, cost, pen, h);
}

static int vs_value_grad(void *ctx, const double *z, const double *w, const double *s,
                         double *cost, double *pen, double *h, double *grad)
{
    vscale_ctx *c = (vscale_ctx *)ctx;
    int i, r = c->p->value_grad(c->p->ctx, vs_user(c, z), w, s, cost, pen, h, grad);
    for (i = 0; i < c->p->nz; ++i) grad[i] *= c->d[i];
    return r;
}

static int vs_violation(void *ctx, const double *z, const double *h, double *group_violation)
{
    vscale_ctx *c = (vscale_ctx *)ctx;
    return c->p->violation(c->p->ctx, vs_user(c, z), h, group_violation);
}

/*
 * How far the KKT measures of an answer are from the test, as a ratio (<= 1: passed). sf is the
 * cost's scale fixed at the start, min(1, 100 / ||grad J(z0)||_inf), raised to the same factor at
 * the answer, min(1, 100 / ||grad L||_inf), where that is larger: a start far off (a huge gradient
 * there, as a car's cold start off its track, or a penalised gradient at an infeasible start) does
 * not loosen the test at an answer whose own gradient is small.
 *  - residual stops: sf stat <= tol, complementarity <= ctol, and (with multipliers) the
 *    violation's first-order cost sum |y_i| viol_i <= tol max(1, |J|) (HS014 ended 1.1e-6 below f* with a violation of
 *    7.9e-7 inside a tolerance of 1e-6: the next outer iteration, its multipliers updated, meets
 *    the constraints closer);
 *  - the gamma-scaled stop (OpEn's): the gain of one more step of the solver's length,
 *    sf gain <= tol cs with cs = max(1, sf min(|J(z0)|, |J|)) (the smaller of the start's and the
 *    answer's cost); and, since a short step makes that gain small anywhere, the unit-step
 *    stationarity sf stat <= sqrt(tol) cs and complementarity <= 10 sqrt(ctol). (The flagship's
 *    answers have stat / max(1, |J|) <= 1.8e-3 at tol 1e-4 over 60 seeded instances, inside
 *    sqrt(tol) = 1e-2; ten times that, as before, let most of the Hock-Schittkowski set's false
 *    convergence verdicts at the flagship's tolerances through: HS053 at f = 4.12, f* = 4.09,
 *    stat / |J| = 0.075.) And, with multipliers, complementarity in the cost's units,
 *    sf slack_cost <= sqrt(tol) cs (HS010 was declared converged at f = -0.973, f* = -1, with a slack
 *    of 0.052 held by y = 0.51: y / (2 q) = 6e-5 at q = 4000 passed the constraint-units test).
 *    And the equalities' violation cost, fcost_eq <= tol max(1, |J|), as the residual stops ask
 *    of every entry (HS042 was declared converged 1.1e-4 above f* with an equality violated by
 *    7.1e-4, inside a constraint tolerance of 1e-3: fcost_eq / (tol |J|) = 1.12). Not the
 *    inequalities': a set with its own measure (the flagship's obstacles) is penalised through a
 *    surrogate h (a product of line terms, with a back-off) that is positive where the measure
 *    finds the set met, and sum y_i [h_i]+ reached 1.7e7 tol |J| at flagship answers that meet
 *    every constraint (143 of its 636 converged solves on bench/data/instances.npz).
 */
static double kkt_miss(int gamma_stop, double sf, double J0, double J, double tol, double ctol,
                       double stat, double comp, double gain, double gmax, double fcost, double sgap)
{
    double sa = gmax > MPC_SCALE_GRAD_MAX ? MPC_SCALE_GRAD_MAX / gmax : 1.0, m, b, c;
    if (sa > sf) sf = sa;
    if (gamma_stop) {
        double cs = sf * (fabs(J0) < fabs(J) ? fabs(J0) : fabs(J)), a;
        if (!(cs > 1.0)) cs = 1.0;
        a = sf * gain / (tol * cs);
        b = sf * stat / (sqrt(tol) * cs);
        c = comp > 0.0 ? comp / (MPC_KKT_LOOSE * sqrt(ctol)) : 0.0;
        m = a > b ? a : b;
        m = m > c ? m : c;
        c = sf * sgap / (sqrt(tol) * cs);
        m = m > c ? m : c;
        c = fcost / (tol * (fabs(J) > 1.0 ? fabs(J) : 1.0));
        return m > c ? m : c;
    }
    b = sf * stat / tol;
    c = comp > 0.0 ? comp / ctol : 0.0;
    m = b > c ? b : c;
    c = fcost / (tol * (fabs(J) > 1.0 ? fabs(J) : 1.0));
    return m > c ? m : c;
}

int mpc_solve(const mpc_problem *prob, const mpc_settings *set,
              double *z, double *y, const double *q0,
              double *work, long work_len, mpc_info *info, double *group_norms,
              double *group_penalties, double *group_violations)
{
    panoc_state st;
    mpc_problem scaled_prob;
    vscale_ctx vs;
    double *vsd = NULL;
    double t0 = mpc_now_ms();
    double q[MPC_MAX_GROUPS], gn[MPC_MAX_GROUPS], q_init;
    double viol[MPC_MAX_GROUPS], viol_prev[MPC_MAX_GROUPS], tol[MPC_MAX_GROUPS];
    double *w, *s, *ynew, *c2, *base = work, L_carry = 0.0;
    double q_used[MPC_MAX_GROUPS];
    int has_entries[MPC_MAX_GROUPS];
    int nz, nh, mem, outer, i, g, total_inner = 0, viol_ok = 0, kkt_ok = 0, kkt_taken = 0;
    double cost_scale = 1.0, kkt_tol, comp_tol, inner_tol, stat = HUGE_VAL, comp = HUGE_VAL, gain = HUGE_VAL, cost0 = 0.0;
    double gmax = HUGE_VAL, miss = HUGE_VAL, fcost = HUGE_VAL, fcost_eq = HUGE_VAL, sgap = HUGE_VAL;
    mpc_status status = MPC_NOT_CONVERGED_ITERATIONS;

    if (!prob || !set || !z || !work || !info) return MPC_ERR_NULL_ARGUMENT;
    memset(info, 0, sizeof(*info));
    info->error_index = -1;
    nz = prob->nz;
    nh = prob->nh;
    mem = set->lbfgs_memory;
    if (nz <= 0 || nh < 0 || mem < 1 || prob->ngroups > MPC_MAX_GROUPS || prob->ngroups < 0 ||
        (nh > 0 && prob->ngroups < 1))
        return MPC_ERR_SETTINGS;
    if (work_len < mpc_workspace_doubles(nz, nh, mem)) return MPC_ERR_WORKSPACE;
    if (mpc_settings_check(set) != MPC_OK) return MPC_ERR_SETTINGS; /* the ranges of codegen/abi.py */
    q_init = q0 ? *q0 : set->initial_penalty;
    if (!isfinite(q_init) || !(q_init > 0.0) || !all_finite(z, nz) ||
        (y && set->use_multipliers && !all_finite(y, nh))) {
        info->status = MPC_NOT_FINITE_INPUT;
        return MPC_ERR_NOT_FINITE;
    }

    st.prob = prob;
    st.nz = nz;
    st.nh = nh;
    st.mem = mem;
    st.z = base; base += nz;
    st.grad = base; base += nz;
    st.zbar = base; base += nz;
    st.fpr = base; base += nz;
    st.d = base; base += nz;
    st.zt = base; base += nz;
    st.gradt = base; base += nz;
    st.zbart = base; base += nz;
    st.best = base; base += nz;
    st.zold = base; base += nz;
    st.fprold = base; base += nz;
    st.S = base; base += (long)mem * nz;
    st.Y = base; base += (long)mem * nz;
    st.rho = base; base += mem;
    st.alpha = base; base += mem;
    st.h = base; base += nh;
    st.ht = base; base += nh;
    st.hbar = base; base += nh;
    st.hbest = base; base += nh;
    w = base; base += nh;
    s = base; base += nh;
    ynew = base; base += nh;
    c2 = base; base += nh;
    vs.p = prob;
    vsd = base; base += nz;
    vs.d = vsd;
    vs.x = base; base += nz;
    st.w = w;
    st.s = s;
    st.n_grad = st.n_cost = 0;
    st.deadline = set->time_budget_ms > 0.0 ? t0 + set->time_budget_ms : 0.0;
    st.scaled = set->scaled_residual;
    st.cost_best = NAN;
    st.start_seen = 0;
    st.start_cost = st.start_gmax = 0.0;
    st.use_direction = set->direction == MPC_DIRECTION_GAUSS_NEWTON && prob->direction != NULL;
    st.lm = 0.0;
    st.direction_rest = 0;

    /* project the initial guess onto Z */
    for (i = 0; i < nz; ++i) {
        double v = z[i];
        if (v < prob->lower[i]) v = prob->lower[i];
        if (v > prob->upper[i]) v = prob->upper[i];
        st.z[i] = v;
    }
    if (prob->project) prob->project(prob->ctx, st.z);
    for (i = 0; i < nz; ++i) vsd[i] = 1.0;
    if ((set->scale_constraints & 2) && !prob->project) {
        /* the variables scaled by the start's magnitude (see vscale_ctx); prob is the scaled one from here */
        double *lo = base, *up = base + nz;
        for (i = 0; i < nz; ++i) {
            double a = fabs(st.z[i]);
            vsd[i] = a > 1.0 ? a : 1.0;
            lo[i] = prob->lower[i] / vsd[i];
            up[i] = prob->upper[i] / vsd[i];
            st.z[i] /= vsd[i];
        }
        scaled_prob = *prob;
        scaled_prob.ctx = &vs;
        scaled_prob.lower = lo;
        scaled_prob.upper = up;
        scaled_prob.value = vs_value;
        scaled_prob.value_grad = vs_value_grad;
        scaled_prob.violation = prob->violation ? vs_violation : NULL;
        /* the direction's held-input test and model are the user's variables': none here (a
           Newton-type step does not need the scaling) */
        scaled_prob.direction = NULL;
        st.use_direction = 0;
        prob = &scaled_prob;
        st.prob = prob;
    }
    for (g = 0; g < MPC_MAX_GROUPS; ++g) {
        q[g] = q_init * ((set->group_penalty_scale && g < prob->ngroups) ? set->group_penalty_scale[g] : 1.0);
        tol[g] = (set->group_tolerance && g < prob->ngroups) ? set->group_tolerance[g] : set->constraint_tolerance;
        viol[g] = viol_prev[g] = gn[g] = q_used[g] = 0.0;
        has_entries[g] = 0;
    }
    for (i = 0; i < nh; ++i) has_entries[prob->group[i]] = 1;

    /*
     * The scale of the stationarity test, fixed at the start: the cost's
     * gradient there, as IPOPT's gradient-based scaling, sf = min(1, 100 /
     * ||grad J(z0)||_inf) (one evaluation without penalty terms).
     */
    for (i = 0; i < nh; ++i) {
        w[i] = s[i] = 0.0;
        c2[i] = 1.0;
    }
    /* (with scaled_residual, and neither the first penalty rule nor the constraint
       scaling, the first inner problem's own evaluation of psi at z0 gives the scale:
       no extra evaluation on the fast path) */
    if (set->auto_penalty || set->scale_constraints || set->scaled_residual != 1) {
        double psi0, gmax = 0.0;
        if (eval_grad(&st, st.z, &psi0, &cost0, st.ht, st.gradt)) {
            for (i = 0; i < nz; ++i)
                if (fabs(st.gradt[i]) > gmax) gmax = fabs(st.gradt[i]);
            cost_scale = gmax > MPC_SCALE_GRAD_MAX ? MPC_SCALE_GRAD_MAX / gmax : 1.0;
            if (set->scale_constraints & 5) {
                /*
                 * Each entry scaled to a unit gradient at the start: c_i = 1 / ||grad h_i(z0)||_inf
                 * (clamped to [1e-6, 1e6]), one evaluation per entry: with w = e_i and
                 * s_i = 1/2 - h_i the penalty's gradient is grad h_i. The scaled problem's
                 * pen(c_i h_i + s~_i) = c_i^2 pen(h_i + s~_i / c_i): its weight is q c_i^2 and
                 * everything else (h, y, the violations) stays in the user's units.
                 * scaling "auto" (4) scales only when the entries' gradient norms span more than
                 * MPC_SCALE_SPAN (HS106: 2e6, HS116: 4e5; at most 54 on the other HS problems,
                 * which unit scaling does not help and on some hurts).
                 */
                double nmin = HUGE_VAL, nmax = 0.0;
                memcpy(st.grad, st.gradt, sizeof(double) * (size_t)nz);
                memcpy(st.hbar, st.ht, sizeof(double) * (size_t)nh);
                for (i = 0; i < nh; ++i) {
                    double nrm = 0.0, pj, cj;
                    int j;
                    w[i] = 1.0;
                    s[i] = 0.5 - st.hbar[i];
                    if (eval_grad(&st, st.z, &pj, &cj, st.h, st.gradt))
                        for (j = 0; j < nz; ++j)
                            if (fabs(st.gradt[j] - st.grad[j]) > nrm) nrm = fabs(st.gradt[j] - st.grad[j]);
                    c2[i] = nrm; /* the norm for now (0: no gradient, or a failed evaluation) */
                    if (nrm > 0.0 && nrm < nmin) nmin = nrm;
                    if (nrm > nmax) nmax = nrm;
                    w[i] = s[i] = 0.0;
                }
                for (i = 0; i < nh; ++i) {
                    double c = c2[i] > 0.0 ? 1.0 / c2[i] : 1.0;
                    if (!(set->scale_constraints & 1) && !(nmax > MPC_SCALE_SPAN * nmin)) c = 1.0;
                    if (c < 1e-6) c = 1e-6;
                    if (c > 1e6) c = 1e6;
                    c2[i] = c * c;
                }
                memcpy(st.ht, st.hbar, sizeof(double) * (size_t)nh);
            }
        } else {
            cost0 = 0.0;
        }
    }
    /* The test: see kkt_miss. */
    if (set->auto_penalty && !q0 && nh > 0) {
        /* q_g = clamp(5 max(1, |J(z0)|) / max(1, 0.5 ||G_g(z0)||^2), 1e-8, 10): the rule of
           ALGENCAN and alpaqa (rho0 = 2 q_g, their penalty carrying a factor 1/2), capped at 10: a
           first penalty far above the cost's own curvature pins the first inner problem to the
           feasible point nearest the start, another KKT point than the one the cost leads to
           (HS015, HS016 from the book's starts: q = 909 and 292 without the cap) */
        double num = 5.0 * (fabs(cost0) > 1.0 ? fabs(cost0) : 1.0);
        for (g = 0; g < prob->ngroups; ++g) gn[g] = 0.0;
        for (i = 0; i < nh; ++i) {
            /* the scaled violation c_i G_i */
            double v = st.ht[i];
            if (!prob->is_eq[i] && v < 0.0) v = 0.0;
            if (v == v) gn[prob->group[i]] += c2[i] * v * v;
        }
        for (g = 0; g < prob->ngroups; ++g) {
            double den = 0.5 * gn[g], qg;
            qg = num / (den > 1.0 ? den : 1.0);
            if (!(qg >= 1e-8)) qg = 1e-8;
            if (qg > MPC_AUTO_PENALTY_MAX) qg = MPC_AUTO_PENALTY_MAX;
            q[g] = qg * (set->group_penalty_scale ? set->group_penalty_scale[g] : 1.0);
            gn[g] = 0.0;
        }
    }
    kkt_tol = comp_tol = 0.0; /* set after the first inner problem */
    inner_tol = set->tolerance;

    for (outer = 1; outer <= set->max_outer_iterations; ++outer) {
        int iters = 0, met = 1;
        mpc_status inner;
        double gnorm, dy2 = 0.0, qmax = 0.0;
        /* w_i = q_group(i) c_i^2; s_i = y_i / (2 w_i) with multipliers, else 0 */
        for (i = 0; i < nh; ++i) {
            w[i] = q[prob->group[i]] * c2[i];
            s[i] = (set->use_multipliers && y) ? y[i] / (2.0 * w[i]) : 0.0;
        }
        inner = panoc_inner(&st, inner_tol, set->max_inner_iterations, L_carry, &iters);
        total_inner += iters;
        if (outer == 1) {
            if (!(set->auto_penalty || set->scale_constraints || set->scaled_residual != 1) && st.start_seen) {
                cost0 = st.start_cost;
                cost_scale = st.start_gmax > MPC_SCALE_GRAD_MAX ? MPC_SCALE_GRAD_MAX / st.start_gmax : 1.0;
            }
            kkt_tol = set->tolerance;
            for (g = 0; g < prob->ngroups; ++g)
                if (tol[g] > comp_tol) comp_tol = tol[g];
        }
        kkt_ok = 0; /* the measures, when taken, belong to this outer iteration's answer */
        memcpy(st.z, st.best, sizeof(double) * (size_t)nz); /* warm start of the next one */
        gnorm = g_norm(prob, st.hbest, gn);
        viol_ok = group_violation(prob, st.best, st.hbest, viol);
        for (g = 0; g < prob->ngroups; ++g) {
            q_used[g] = q[g];
            if (q[g] > qmax) qmax = q[g];
        }
        info->num_outer_iterations = outer;
        info->last_problem_norm_fpr = st.best_nfpr;
        info->f2_norm = gnorm;
        info->penalty = nh > 0 ? qmax : q_init;
        info->cost = st.cost_best;
        info->psi = st.cost_best + penalty_term(prob, w, s, st.hbest);
        /* a run-off is its own verdict, whatever the inner stop said (huge numbers overflow next) */
        if (inner != MPC_NOT_FINITE_COMPUTATION && ran_off(st.best, nz, st.cost_best))
            inner = MPC_NOT_CONVERGED_DIVERGED;
        if (!viol_ok && inner != MPC_NOT_FINITE_COMPUTATION && inner != MPC_NOT_CONVERGED_DIVERGED)
            inner = MPC_NOT_FINITE_COMPUTATION;
        /* the groups the penalties can act on decide the loop */
        for (g = 0; g < prob->ngroups; ++g)
            if (has_entries[g] && viol[g] > tol[g]) met = 0;
        /*
         * MPC_CONVERGED needs an approximate KKT point, not only a small inner
         * residual: the projected gradient of the Lagrangian (with the
         * multipliers the update below returns), in the scale fixed at the
         * start, and complementarity, both below the tolerance. Taken only
         * when everything else holds (one gradient evaluation).
         */
        if (met && inner == MPC_CONVERGED) {
            kkt_taken = kkt_measures(&st, &stat, &comp, &gain, &gmax, &fcost, &fcost_eq, &sgap);
            miss = kkt_taken ? kkt_miss(set->scaled_residual == 1, cost_scale, cost0, st.cost_best, kkt_tol, comp_tol,
                                        stat, comp, gain, gmax,
                                        /* (the pure penalty's violation shrinks only as q grows:
                                           its answer is the penalty's by design; the gamma stop
                                           asks it of the equalities, see kkt_miss) */
                                        (set->use_multipliers && y) ? (set->scaled_residual == 1 ? fcost_eq : fcost) : 0.0,
                                        (set->use_multipliers && y) ? sgap : 0.0) : HUGE_VAL;
            kkt_ok = kkt_taken && miss <= 1.0;
        } else {
            kkt_taken = 0;
        }
        if (set->use_multipliers && y) {
            /* y+ = 2 w [h + s]+ (inequality) or 2 w (h + s) (equality), clipped to +-1e20 */
            for (i = 0; i < nh; ++i) {
                double v = st.hbest[i] + s[i];
                if (!prob->is_eq[i] && v < 0.0) v = 0.0;
                v *= 2.0 * w[i];
                if (v > MPC_MULTIPLIER_MAX) v = MPC_MULTIPLIER_MAX;
                if (v < -MPC_MULTIPLIER_MAX) v = -MPC_MULTIPLIER_MAX;
                ynew[i] = v;
                dy2 += (ynew[i] - y[i]) * (ynew[i] - y[i]);
            }
            memcpy(y, ynew, sizeof(double) * (size_t)nh);
            info->delta_y_norm_over_c = sqrt(dy2) / (2.0 * qmax);
        }
        if (inner == MPC_NOT_FINITE_COMPUTATION || inner == MPC_NOT_CONVERGED_OUT_OF_TIME ||
            inner == MPC_NOT_CONVERGED_DIVERGED) {
            status = inner;
            break;
        }
        if (met) {
            if (kkt_ok) {
                status = MPC_CONVERGED;
                break;
            }
            status = inner == MPC_CONVERGED ? MPC_NOT_CONVERGED_ITERATIONS : inner;
            if (inner == MPC_CONVERGED) {
                /* the inner stop passed where the Lagrangian is not stationary (a long
                   step, a large psi): the next inner problem goes further, by the ratio missed */
                double ratio = kkt_taken && miss > 0.0 ? 1.0 / miss : 0.1;
                if (ratio > 0.1) ratio = 0.1;
                if (ratio < 1e-3) ratio = 1e-3;
                inner_tol *= ratio;
            }
            if (outer == set->max_outer_iterations) break;
            /* the same penalty again: a fresh Lipschitz estimate at this point (the carried one
               only grows, and one grown in a region left behind makes gamma too short to move) */
            L_carry = 0.0;
            if (out_of_time(&st)) {
                status = MPC_NOT_CONVERGED_OUT_OF_TIME;
                break;
            }
            continue; /* feasible but not stationary: go on at the same penalty */
        }
        status = MPC_NOT_CONVERGED_ITERATIONS;
        if (outer > 1 && inner == MPC_CONVERGED) {
            /* a violation that did not move at all while its penalty grew depends on
               nothing the solver can change (a state fixed by x_0): locally infeasible */
            int stuck = 1;
            for (g = 0; g < prob->ngroups; ++g)
                if (has_entries[g] && viol[g] > tol[g] &&
                    fabs(viol[g] - viol_prev[g]) > 1e-9 * (viol[g] + tol[g]))
                    stuck = 0;
            /* and only at a point stationary for the violation itself: more iterations
               never turn a problem the solver can still move towards feasibility infeasible */
            if (stuck && violation_stationary(&st, ynew, st.hbar)) {
                status = MPC_NOT_CONVERGED_INFEASIBLE;
                break;
            }
        }
        if (outer == set->max_outer_iterations) break;
        for (g = 0; g < prob->ngroups; ++g) {
            double fac = set->group_factor ? set->group_factor[g] : set->penalty_factor;
            int violated = viol[g] > tol[g];
            /* a group whose violation fell enough keeps its penalty (the multipliers do the work) */
            int decreased = set->sufficient_decrease > 0.0 && outer > 1 &&
                            viol[g] <= set->sufficient_decrease * viol_prev[g];
            /* one schedule for all (the paper's), unless per-group tolerances are given */
            if (((set->grow_all_groups && !set->group_tolerance) || violated) && !decreased) q[g] *= fac;
            viol_prev[g] = viol[g];
        }
        /*
         * The next inner problem starts from this one's Lipschitz estimate
         * (the quadratic-upper-bound test raises it as the penalty grows):
         * no finite-difference estimate, no extra gradient evaluation.
         */
        L_carry = st.L;
        if (out_of_time(&st)) {
            status = MPC_NOT_CONVERGED_OUT_OF_TIME;
            break;
        }
    }
    for (i = 0; i < nz; ++i) z[i] = vsd[i] * st.best[i]; /* in the user's units */
    if (!all_finite(z, nz)) {
        /* cannot happen for a finite start; keep the promise anyway */
        for (i = 0; i < nz; ++i) z[i] = vsd[i] * st.z[i];
        status = MPC_NOT_FINITE_COMPUTATION;
    }
    /* the measures of the answer returned (taken now when the loop ended without them) */
    if (!kkt_taken && !kkt_measures(&st, &stat, &comp, &gain, &gmax, &fcost, &fcost_eq, &sgap))
        stat = comp = gain = HUGE_VAL;
    info->stationarity = stat;
    info->complementarity = comp;
    info->max_violation = 0.0;
    info->constraints_met = viol_ok;
    for (g = 0; g < prob->ngroups; ++g) {
        if (group_norms) group_norms[g] = gn[g];
        if (group_penalties) group_penalties[g] = q_used[g];
        if (group_violations) group_violations[g] = viol_ok ? viol[g] : HUGE_VAL;
        if (viol[g] > info->max_violation) info->max_violation = viol[g];
        if (!(viol[g] <= tol[g])) info->constraints_met = 0;
    }
    if (!viol_ok) info->max_violation = HUGE_VAL;
    /* MPC_CONVERGED means the constraints are met, always */
    if (status == MPC_CONVERGED && !info->constraints_met) status = MPC_NOT_CONVERGED_INFEASIBLE;
    info->status = status;
    info->num_inner_iterations = total_inner;
    info->num_gradient_evaluations = st.n_grad;
    info->num_cost_evaluations = st.n_cost;
    info->solve_time_ms = mpc_now_ms() - t0;
    return MPC_OK;
}
