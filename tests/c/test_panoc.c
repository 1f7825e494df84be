/*
 * test_panoc.c - unit tests of the PANOC + penalty runtime (runtime_c/panoc.c)
 * on hand-written mpc_problem oracles with known answers.
 *
 * Every test prints "ok: NAME" or "FAIL: NAME: ..." lines; the last line is
 * "N passed, M failed". Exit code 0 when nothing failed.
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "panoc.h"

#include "cases.h"

#define NZ_MAX 4
#define NH_MAX 4
#define MEM 5
#define WORK_LEN (15 * NZ_MAX + 2 * MEM * NZ_MAX + 2 * MEM + 8 * NH_MAX)

static double work[WORK_LEN];

/* ------------------------------------------------------------------ oracles */

enum { F_ROSENBROCK, F_ROSENBROCK_NAN, F_QUAD, F_HUBER_NAN, F_HUBER_GRAD_NAN, F_HS005, F_CONCAVE };

/*
 * A small test problem: cost f(z) of a kind, linear constraints
 * h_i = a_i . z - b_i (inequality or equality per is_eq).
 */
typedef struct {
    int kind;
    int nz, nh;
    double c[NZ_MAX];          /* centre of the quadratic / Huber costs */
    double a[NH_MAX][NZ_MAX];  /* constraint rows */
    double b[NH_MAX];          /* constraint offsets */
    int nan_evals;             /* evaluations that returned a non-finite cost */
    int evals;                 /* all evaluations */
} ctx_t;

/* The cost and (when g is not NULL) its gradient; NaN outside the domain. */
static double cost_fn(ctx_t *c, const double *z, double *g)
{
    int i;
    double f = 0.0;
    c->evals++;
    switch (c->kind) {
    case F_ROSENBROCK:
    case F_ROSENBROCK_NAN: {
        double x = z[0], y = z[1];
        f = (1.0 - x) * (1.0 - x) + 100.0 * (y - x * x) * (y - x * x);
        if (g) {
            g[0] = -2.0 * (1.0 - x) - 400.0 * x * (y - x * x);
            g[1] = 200.0 * (y - x * x);
        }
        if (c->kind == F_ROSENBROCK_NAN && x > 1.1) {
            f = NAN;
            if (g) g[0] = g[1] = NAN;
        }
        break;
    }
    case F_HS005: {
        /* Hock-Schittkowski 5: sin(x + y) + (x - y)^2 - 1.5 x + 2.5 y + 1 */
        double x = z[0], y = z[1];
        f = sin(x + y) + (x - y) * (x - y) - 1.5 * x + 2.5 * y + 1.0;
        if (g) {
            g[0] = cos(x + y) + 2.0 * (x - y) - 1.5;
            g[1] = cos(x + y) - 2.0 * (x - y) + 2.5;
        }
        break;
    }
    case F_CONCAVE:
        /* -|z|^2: unbounded below, the iterates run off geometrically */
        for (i = 0; i < c->nz; ++i) {
            f -= z[i] * z[i];
            if (g) g[i] = -2.0 * z[i];
        }
        break;
    case F_QUAD:
        for (i = 0; i < c->nz; ++i) {
            double e = z[i] - c->c[i];
            f += e * e;
            if (g) g[i] = 2.0 * e;
        }
        break;
    case F_HUBER_NAN:
    case F_HUBER_GRAD_NAN: {
        /* Huber in each coordinate (quadratic within 0.05 of the centre, linear
         * beyond): the finite-difference curvature at a far start is zero */
        const double delta = 0.05;
        for (i = 0; i < c->nz; ++i) {
            double e = z[i] - c->c[i], ae = fabs(e);
            if (ae <= delta) {
                f += 0.5 * e * e / delta;
                if (g) g[i] = e / delta;
            } else {
                f += ae - 0.5 * delta;
                if (g) g[i] = e > 0 ? 1.0 : -1.0;
            }
        }
        if (z[0] > 3.0) {
            /* F_HUBER_GRAD_NAN: the value stays finite, only the gradient is not (a kink
             * of a table, a square root at zero) */
            if (c->kind == F_HUBER_NAN) f = NAN;
            if (g) {
                for (i = 0; i < c->nz; ++i) g[i] = NAN;
                if (c->kind == F_HUBER_GRAD_NAN) c->nan_evals++;
            }
        }
        break;
    }
    }
    if (!isfinite(f)) c->nan_evals++;
    return f;
}

static void h_fn(const ctx_t *c, const double *z, double *h)
{
    int i, j;
    for (i = 0; i < c->nh; ++i) {
        h[i] = -c->b[i];
        for (j = 0; j < c->nz; ++j) h[i] += c->a[i][j] * z[j];
    }
}

static unsigned char IS_EQ[NH_MAX];
static int GROUP[NH_MAX];

/* sum_i w_i pen_i(h_i + s_i), 0 without weights */
static double o_penalty(const ctx_t *c, const double *w, const double *s, const double *h)
{
    double r = 0.0;
    int i;
    if (!w) return 0.0;
    for (i = 0; i < c->nh; ++i) {
        double v = h[i] + s[i];
        if (!IS_EQ[i] && v < 0.0) v = 0.0;
        r += w[i] * v * v;
    }
    return r;
}

static int o_value(void *vctx, const double *z, const double *w, const double *s,
                   double *cost, double *pen, double *h)
{
    ctx_t *c = (ctx_t *)vctx;
    *cost = cost_fn(c, z, NULL);
    h_fn(c, z, h);
    *pen = o_penalty(c, w, s, h);
    return MPC_EVAL_OK;
}

static int o_value_grad(void *vctx, const double *z, const double *w, const double *s,
                        double *cost, double *pen, double *h, double *grad)
{
    ctx_t *c = (ctx_t *)vctx;
    int i, j;
    *cost = cost_fn(c, z, grad);
    h_fn(c, z, h);
    for (i = 0; i < c->nh; ++i) {
        double v = h[i] + s[i];
        if (!IS_EQ[i] && v < 0.0) v = 0.0;
        for (j = 0; j < c->nz; ++j) grad[j] += 2.0 * w[i] * v * c->a[i][j];
    }
    *pen = o_penalty(c, w, s, h);
    return MPC_EVAL_OK;
}

static double LO[NZ_MAX], UP[NZ_MAX];

static mpc_problem make_problem(ctx_t *c, double lo, double up)
{
    mpc_problem p;
    int i;
    memset(&p, 0, sizeof p);
    for (i = 0; i < NZ_MAX; ++i) {
        LO[i] = lo;
        UP[i] = up;
    }
    for (i = 0; i < NH_MAX; ++i) {
        IS_EQ[i] = 0;
        GROUP[i] = 0;
    }
    p.ctx = c;
    p.nz = c->nz;
    p.nh = c->nh;
    p.lower = LO;
    p.upper = UP;
    p.is_eq = IS_EQ;
    p.group = GROUP;
    p.ngroups = c->nh > 0 ? 1 : 0;
    p.value = o_value;
    p.value_grad = o_value_grad;
    return p;
}

static mpc_settings default_settings(void)
{
    mpc_settings s;
    memset(&s, 0, sizeof s);
    s.tolerance = 1e-10;
    s.constraint_tolerance = 1e-3;
    s.initial_penalty = 10.0;
    s.penalty_factor = 10.0;
    s.sufficient_decrease = 0.0;
    s.max_outer_iterations = 10;
    s.max_inner_iterations = 2000;
    s.lbfgs_memory = MEM;
    s.time_budget_ms = 0.0;
    s.use_multipliers = 0;
    s.group_penalty_scale = NULL;
    s.group_factor = NULL;
    s.group_tolerance = NULL;
    return s;
}

static int finite_vec(const double *v, int n)
{
    int i;
    for (i = 0; i < n; ++i)
        if (!isfinite(v[i])) return 0;
    return 1;
}

static long wlen(const mpc_problem *p, const mpc_settings *s)
{
    return mpc_workspace_doubles(p->nz, p->nh, s->lbfgs_memory);
}

/* -------------------------------------------------------------------- tests */

/* (a) Rosenbrock on the box x <= 0.5: the answer is (0.5, 0.25) */
static void test_rosenbrock_box(void)
{
    ctx_t c;
    mpc_problem p;
    mpc_settings s = default_settings();
    mpc_info info;
    double z[2] = {-1.2, 1.0};
    int rc;
    begin("rosenbrock_box");
    memset(&c, 0, sizeof c);
    c.kind = F_ROSENBROCK;
    c.nz = 2;
    p = make_problem(&c, -2.0, 2.0);
    UP[0] = 0.5;
    rc = mpc_solve(&p, &s, z, NULL, NULL, work, wlen(&p, &s), &info, NULL, NULL, NULL);
    CHECK(rc == MPC_OK, "rc = %d", rc);
    CHECK(info.status == MPC_CONVERGED, "status %s", mpc_status_name(info.status));
    CHECK(fabs(z[0] - 0.5) < 1e-8 && fabs(z[1] - 0.25) < 1e-7, "z = (%.12g, %.12g)", z[0], z[1]);
    CHECK(fabs(info.cost - 0.25) < 1e-8, "cost %.12g, expected 0.25", info.cost);
    CHECK(info.f2_norm == 0.0, "||G|| = %g with no constraints", info.f2_norm);
    CHECK(info.last_problem_norm_fpr < 1e-10, "fpr %g", info.last_problem_norm_fpr);
    CHECK(info.num_inner_iterations > 0 && info.num_gradient_evaluations > 0, "no work counted");
    /* the unconstrained minimum (1, 1) when the box allows it */
    z[0] = -1.2;
    z[1] = 1.0;
    UP[0] = 2.0;
    rc = mpc_solve(&p, &s, z, NULL, NULL, work, wlen(&p, &s), &info, NULL, NULL, NULL);
    CHECK(rc == MPC_OK && info.status == MPC_CONVERGED, "rc %d status %d", rc, info.status);
    CHECK(fabs(z[0] - 1.0) < 1e-6 && fabs(z[1] - 1.0) < 1e-6, "z = (%.12g, %.12g)", z[0], z[1]);
    end();
}

static void setup_halfplane(ctx_t *c)
{
    memset(c, 0, sizeof *c);
    c->kind = F_QUAD;
    c->nz = 2;
    c->nh = 1;
    c->c[0] = 2.0;
    c->c[1] = 1.0;
    c->a[0][0] = 1.0;
    c->a[0][1] = 1.0;
    c->b[0] = 2.0;
}

/*
 * (b) min (x-2)^2 + (y-1)^2 s.t. x + y - 2 <= 0 by the pure penalty: at
 * penalty q the minimiser has t = x + y - 2 = 1/(1 + 2q), x = 2 - q t, y = 1 - q t.
 */
static void test_penalty_closed_form(void)
{
    ctx_t c;
    mpc_problem p;
    mpc_settings s = default_settings();
    mpc_info info;
    double z[2] = {0.0, 0.0}, gn[1] = {-1.0};
    double q, t, x, y;
    int rc;
    begin("penalty_closed_form");
    setup_halfplane(&c);
    p = make_problem(&c, -10.0, 10.0);
    rc = mpc_solve(&p, &s, z, NULL, NULL, work, wlen(&p, &s), &info, gn, NULL, NULL);
    CHECK(rc == MPC_OK, "rc = %d", rc);
    CHECK(info.status == MPC_CONVERGED, "status %s", mpc_status_name(info.status));
    q = info.penalty;
    /* 10, 100, 1000: the first penalty with 1/(1 + 2q) <= 1e-3 */
    CHECK(fabs(q - 1000.0) < 1e-9, "penalty %g, expected 1000", q);
    CHECK(info.num_outer_iterations == 3, "outer %d, expected 3", info.num_outer_iterations);
    t = 1.0 / (1.0 + 2.0 * q);
    x = 2.0 - q * t;
    y = 1.0 - q * t;
    CHECK(fabs(z[0] - x) < 1e-8 && fabs(z[1] - y) < 1e-8,
          "z = (%.12g, %.12g), expected (%.12g, %.12g)", z[0], z[1], x, y);
    CHECK(fabs(info.f2_norm - t) < 1e-9, "||G|| = %.12g, expected %.12g", info.f2_norm, t);
    CHECK(fabs(gn[0] - t) < 1e-9, "group norm %.12g, expected %.12g", gn[0], t);
    CHECK(fabs(info.cost - ((x - 2) * (x - 2) + (y - 1) * (y - 1))) < 1e-8, "cost %.12g", info.cost);
    CHECK(fabs(info.psi - (info.cost + q * t * t)) < 1e-8, "psi %.12g, expected %.12g",
          info.psi, info.cost + q * t * t);
    /* the same with an initial penalty passed by pointer (overrides the setting) */
    {
        double q0 = 250.0;
        z[0] = z[1] = 0.0;
        rc = mpc_solve(&p, &s, z, NULL, &q0, work, wlen(&p, &s), &info, NULL, NULL, NULL);
        CHECK(rc == MPC_OK && info.status == MPC_CONVERGED, "rc %d status %d", rc, info.status);
        CHECK(fabs(info.penalty - 2500.0) < 1e-9, "penalty %g, expected 250 -> 2500", info.penalty);
        q = info.penalty;
        t = 1.0 / (1.0 + 2.0 * q);
        CHECK(fabs(z[0] - (2.0 - q * t)) < 1e-8 && fabs(z[1] - (1.0 - q * t)) < 1e-8,
              "z = (%.12g, %.12g) at q = %g", z[0], z[1], q);
    }
    /* an equality constraint x + y = 2: the same closed form, from the other side too */
    {
        IS_EQ[0] = 1;
        c.b[0] = 4.0; /* x + y = 4: the unconstrained minimum (2, 1) is on the feasible side */
        z[0] = z[1] = 0.0;
        rc = mpc_solve(&p, &s, z, NULL, NULL, work, wlen(&p, &s), &info, NULL, NULL, NULL);
        CHECK(rc == MPC_OK && info.status == MPC_CONVERGED, "rc %d status %d", rc, info.status);
        q = info.penalty;
        t = -1.0 / (1.0 + 2.0 * q); /* t = x + y - 4 = (3 - 4) / (1 + 2q) */
        CHECK(fabs(z[0] - (2.0 - q * t)) < 1e-8 && fabs(z[1] - (1.0 - q * t)) < 1e-8,
              "equality: z = (%.12g, %.12g) at q = %g, expected (%.12g, %.12g)", z[0], z[1], q,
              2.0 - q * t, 1.0 - q * t);
        CHECK(fabs(info.f2_norm - fabs(t)) < 1e-9, "equality: ||G|| %.12g expected %.12g",
              info.f2_norm, fabs(t));
        IS_EQ[0] = 0;
    }
    end();
}

/* (c) the same with augmented-Lagrangian shifts: (1.5, 0.5) and multiplier 1 */
static void test_multipliers(void)
{
    ctx_t c;
    mpc_problem p;
    mpc_settings s = default_settings();
    mpc_info info;
    double z[2] = {0.0, 0.0}, y[1] = {0.0};
    int rc;
    begin("augmented_lagrangian");
    setup_halfplane(&c);
    p = make_problem(&c, -10.0, 10.0);
    s.use_multipliers = 1;
    s.constraint_tolerance = 1e-9;
    s.initial_penalty = 10.0;
    s.penalty_factor = 2.0;
    s.max_outer_iterations = 40;
    rc = mpc_solve(&p, &s, z, y, NULL, work, wlen(&p, &s), &info, NULL, NULL, NULL);
    CHECK(rc == MPC_OK, "rc = %d", rc);
    CHECK(info.status == MPC_CONVERGED, "status %s", mpc_status_name(info.status));
    CHECK(fabs(z[0] - 1.5) < 1e-8 && fabs(z[1] - 0.5) < 1e-8, "z = (%.12g, %.12g)", z[0], z[1]);
    CHECK(fabs(y[0] - 1.0) < 1e-6, "multiplier %.12g, expected 1", y[0]);
    CHECK(info.f2_norm <= 1e-9, "||G|| = %g", info.f2_norm);
    /* a pure penalty would need q ~ 1e9 for this accuracy: the shifts did the work */
    CHECK(info.penalty < 1e7, "penalty %g: the multipliers did not help", info.penalty);
    end();
}

/* (d) a trial point where the cost is NaN (x > 3) must not fail the solve; the minimum is x = 2.5 */
static void test_nan_trial(void)
{
    ctx_t c;
    mpc_problem p;
    mpc_settings s = default_settings();
    mpc_info info;
    double z[2];
    int rc;
    begin("nan_trial_point");
    /* d1: Rosenbrock, NaN for x > 1.1, minimum (1, 1): L-BFGS trials overshooting
     * into the NaN region are rejected by the line search */
    memset(&c, 0, sizeof c);
    c.kind = F_ROSENBROCK_NAN;
    c.nz = 2;
    p = make_problem(&c, -3.0, 3.0);
    z[0] = 0.0;
    z[1] = 0.0;
    rc = mpc_solve(&p, &s, z, NULL, NULL, work, wlen(&p, &s), &info, NULL, NULL, NULL);
    CHECK(rc == MPC_OK, "rosenbrock: rc = %d", rc);
    CHECK(c.nan_evals > 0, "rosenbrock: the test never reached the NaN region");
    CHECK(info.status == MPC_CONVERGED, "rosenbrock: status %s (NaN evaluations %d)",
          mpc_status_name(info.status), c.nan_evals);
    CHECK(fabs(z[0] - 1.0) < 1e-6 && fabs(z[1] - 1.0) < 1e-6, "rosenbrock: z = (%.12g, %.12g)", z[0], z[1]);
    printf("    (rosenbrock: %d of %d evaluations were NaN)\n", c.nan_evals, c.evals);

    /* d2: cost NaN for x > 3, minimum at x = 2.5 inside, Huber-like (linear
     * beyond 0.05 of the minimum): at the start the finite-difference curvature
     * is zero, so the first forward-backward step (L at its floor) lands deep in
     * the NaN region; the step must shrink until it is finite again */
    memset(&c, 0, sizeof c);
    c.kind = F_HUBER_NAN;
    c.nz = 1;
    c.c[0] = 2.5;
    p = make_problem(&c, -10.0, 10.0);
    z[0] = -5.0;
    rc = mpc_solve(&p, &s, z, NULL, NULL, work, wlen(&p, &s), &info, NULL, NULL, NULL);
    CHECK(rc == MPC_OK, "huber: rc = %d", rc);
    CHECK(c.nan_evals > 0, "huber: the test never reached the NaN region");
    CHECK(info.status != MPC_NOT_FINITE_COMPUTATION, "huber: status %s after %d NaN evaluations",
          mpc_status_name(info.status), c.nan_evals);
    CHECK(finite_vec(z, 1), "huber: non-finite solution");
    CHECK(fabs(z[0] - 2.5) < 1e-6, "huber: z = %.12g, expected 2.5 (status %s)", z[0],
          mpc_status_name(info.status));
    printf("    (huber: %d of %d evaluations were NaN)\n", c.nan_evals, c.evals);

    /* d3: the same, but beyond x = 3 only the gradient is NaN: the first safe step
     * (to the box's upper bound, L at its floor) has a finite value and a NaN
     * gradient; it must shrink until the gradient is finite, not end the solve */
    memset(&c, 0, sizeof c);
    c.kind = F_HUBER_GRAD_NAN;
    c.nz = 1;
    c.c[0] = 2.5;
    p = make_problem(&c, -10.0, 10.0);
    z[0] = -5.0;
    rc = mpc_solve(&p, &s, z, NULL, NULL, work, wlen(&p, &s), &info, NULL, NULL, NULL);
    CHECK(rc == MPC_OK, "huber gradient: rc = %d", rc);
    CHECK(c.nan_evals > 0, "huber gradient: the test never reached the NaN region");
    CHECK(info.status == MPC_CONVERGED, "huber gradient: status %s after %d NaN gradients",
          mpc_status_name(info.status), c.nan_evals);
    CHECK(fabs(z[0] - 2.5) < 1e-6, "huber gradient: z = %.12g, expected 2.5", z[0]);
    printf("    (huber gradient: %d of %d evaluations had a NaN gradient)\n", c.nan_evals, c.evals);
    end();
}

/* (e) NaN in the initial guess: MPC_ERR_NOT_FINITE, status MPC_NOT_FINITE_INPUT, no evaluation */
static void test_nan_input(void)
{
    ctx_t c;
    mpc_problem p;
    mpc_settings s = default_settings();
    mpc_info info;
    double z[2] = {NAN, 0.0}, y[1] = {INFINITY}, q0 = NAN;
    int rc;
    begin("nan_input");
    setup_halfplane(&c);
    p = make_problem(&c, -10.0, 10.0);
    rc = mpc_solve(&p, &s, z, NULL, NULL, work, wlen(&p, &s), &info, NULL, NULL, NULL);
    CHECK(rc == MPC_ERR_NOT_FINITE, "NaN guess: rc = %d", rc);
    CHECK(info.status == MPC_NOT_FINITE_INPUT, "NaN guess: status %d", info.status);
    CHECK(c.evals == 0, "NaN guess: %d evaluations", c.evals);
    z[0] = INFINITY;
    rc = mpc_solve(&p, &s, z, NULL, NULL, work, wlen(&p, &s), &info, NULL, NULL, NULL);
    CHECK(rc == MPC_ERR_NOT_FINITE && info.status == MPC_NOT_FINITE_INPUT, "Inf guess: rc %d", rc);
    z[0] = 0.0;
    s.use_multipliers = 1;
    rc = mpc_solve(&p, &s, z, y, NULL, work, wlen(&p, &s), &info, NULL, NULL, NULL);
    CHECK(rc == MPC_ERR_NOT_FINITE && info.status == MPC_NOT_FINITE_INPUT, "Inf multiplier: rc %d", rc);
    s.use_multipliers = 0;
    rc = mpc_solve(&p, &s, z, NULL, &q0, work, wlen(&p, &s), &info, NULL, NULL, NULL);
    CHECK(rc == MPC_ERR_NOT_FINITE && info.status == MPC_NOT_FINITE_INPUT, "NaN q0: rc %d", rc);
    CHECK(c.evals == 0, "%d evaluations on rejected input", c.evals);
    end();
}

/* (f) a workspace one double short, and other argument errors */
static void test_workspace(void)
{
    ctx_t c;
    mpc_problem p;
    mpc_settings s = default_settings();
    mpc_info info;
    double z[2] = {0.0, 0.0};
    long need;
    int rc;
    begin("workspace_and_arguments");
    setup_halfplane(&c);
    p = make_problem(&c, -10.0, 10.0);
    need = mpc_workspace_doubles(2, 1, MEM);
    CHECK(need == 15 * 2 + 2 * MEM * 2 + 2 * MEM + 8 * 1, "workspace formula gives %ld", need);
    rc = mpc_solve(&p, &s, z, NULL, NULL, work, need - 1, &info, NULL, NULL, NULL);
    CHECK(rc == MPC_ERR_WORKSPACE, "short workspace: rc = %d", rc);
    CHECK(c.evals == 0, "short workspace: %d evaluations", c.evals);
    rc = mpc_solve(&p, &s, z, NULL, NULL, work, need, &info, NULL, NULL, NULL);
    CHECK(rc == MPC_OK, "exact workspace: rc = %d", rc);
    rc = mpc_solve(&p, &s, z, NULL, NULL, NULL, need, &info, NULL, NULL, NULL);
    CHECK(rc == MPC_ERR_NULL_ARGUMENT, "NULL workspace: rc = %d", rc);
    rc = mpc_solve(&p, &s, z, NULL, NULL, work, need, NULL, NULL, NULL, NULL);
    CHECK(rc == MPC_ERR_NULL_ARGUMENT, "NULL info: rc = %d", rc);
    s.penalty_factor = 0.5;
    rc = mpc_solve(&p, &s, z, NULL, NULL, work, need, &info, NULL, NULL, NULL);
    CHECK(rc == MPC_ERR_SETTINGS, "penalty_factor 0.5: rc = %d", rc);
    s = default_settings();
    s.tolerance = 0.0;
    rc = mpc_solve(&p, &s, z, NULL, NULL, work, need, &info, NULL, NULL, NULL);
    CHECK(rc == MPC_ERR_SETTINGS, "tolerance 0: rc = %d", rc);
    end();
}

/* (g) a tiny time budget: NotConvergedOutOfTime with a finite answer in the box */
static void test_time_budget(void)
{
    ctx_t c;
    mpc_problem p;
    mpc_settings s = default_settings();
    mpc_info info;
    double z[2] = {-1.2, 1.0};
    int rc;
    begin("time_budget");
    memset(&c, 0, sizeof c);
    c.kind = F_ROSENBROCK;
    c.nz = 2;
    p = make_problem(&c, -2.0, 2.0);
    s.tolerance = 1e-14;
    s.time_budget_ms = 1e-6;
    rc = mpc_solve(&p, &s, z, NULL, NULL, work, wlen(&p, &s), &info, NULL, NULL, NULL);
    CHECK(rc == MPC_OK, "rc = %d", rc);
    CHECK(info.status == MPC_NOT_CONVERGED_OUT_OF_TIME, "status %s", mpc_status_name(info.status));
    CHECK(finite_vec(z, 2), "non-finite solution (%g, %g)", z[0], z[1]);
    CHECK(z[0] >= -2.0 && z[0] <= 2.0 && z[1] >= -2.0 && z[1] <= 2.0, "outside the box");
    CHECK(isfinite(info.cost) && isfinite(info.psi), "cost %g psi %g", info.cost, info.psi);
    /* the returned point is no worse than the start */
    CHECK(info.cost <= 24.2 + 1e-12, "cost %g above the start's 24.2", info.cost);
    /* with constraints and the penalty loop too */
    setup_halfplane(&c);
    p = make_problem(&c, -10.0, 10.0);
    z[0] = z[1] = 0.0;
    rc = mpc_solve(&p, &s, z, NULL, NULL, work, wlen(&p, &s), &info, NULL, NULL, NULL);
    CHECK(rc == MPC_OK && info.status == MPC_NOT_CONVERGED_OUT_OF_TIME, "penalty: rc %d status %s",
          rc, mpc_status_name(info.status));
    CHECK(finite_vec(z, 2) && isfinite(info.f2_norm), "penalty: non-finite result");
    CHECK(info.num_outer_iterations == 1, "penalty: %d outer iterations past the budget",
          info.num_outer_iterations);
    end();
}

/*
 * (h) per-group schedules: min (x-2)^2 + (y-2)^2 s.t. x <= 1 (group 0), y <= 1
 * (group 1). At penalty q_g the violation of group g is 1/(1 + q_g), so the
 * solution tells each group's penalty.
 */
static void setup_two_groups(ctx_t *c)
{
    memset(c, 0, sizeof *c);
    c->kind = F_QUAD;
    c->nz = 2;
    c->nh = 2;
    c->c[0] = 2.0;
    c->c[1] = 2.0;
    c->a[0][0] = 1.0;
    c->b[0] = 1.0;
    c->a[1][1] = 1.0;
    c->b[1] = 1.0;
}

static double implied_penalty(double zi)
{
    return 1.0 / (zi - 1.0) - 1.0;
}

static void test_group_settings(void)
{
    ctx_t c;
    mpc_problem p;
    mpc_settings s = default_settings();
    mpc_info info;
    double z[2] = {0.0, 0.0}, gn[2];
    double scale[2] = {1.0, 1.0}, factor[2] = {10.0, 10.0}, tol[2] = {1e-3, 1e-1};
    int rc;
    begin("group_settings");
    setup_two_groups(&c);
    p = make_problem(&c, -10.0, 10.0);
    p.ngroups = 2;
    GROUP[0] = 0;
    GROUP[1] = 1;
    s.initial_penalty = 1.0;

    /* one schedule for both: equal penalties, 1 -> 10 -> ... -> 1e3 (largest violation
       1/(1 + q) <= 1e-3 in each group) */
    s.grow_all_groups = 1;
    rc = mpc_solve(&p, &s, z, NULL, NULL, work, wlen(&p, &s), &info, gn, NULL, NULL);
    CHECK(rc == MPC_OK && info.status == MPC_CONVERGED, "shared: rc %d status %s", rc,
          mpc_status_name(info.status));
    CHECK(fabs(implied_penalty(z[0]) / 1e3 - 1.0) < 1e-4 && fabs(implied_penalty(z[1]) / 1e3 - 1.0) < 1e-4,
          "shared: implied penalties %.9g %.9g, expected 1e3 both", implied_penalty(z[0]),
          implied_penalty(z[1]));
    CHECK(fabs(info.penalty - 1e3) < 1e-6, "shared: reported penalty %g", info.penalty);
    CHECK(info.constraints_met == 1 && fabs(info.max_violation - 1.0 / 1001.0) < 1e-9,
          "shared: constraints_met %d, max violation %.12g", info.constraints_met, info.max_violation);

    /* per-group tolerances: group 1 stops growing at q = 10 (violation 1/11 <= 0.1) */
    s.grow_all_groups = 0;
    s.constraint_tolerance = 1.0; /* the global test does not decide */
    s.group_tolerance = tol;
    s.group_factor = factor;
    s.group_penalty_scale = scale;
    z[0] = z[1] = 0.0;
    rc = mpc_solve(&p, &s, z, NULL, NULL, work, wlen(&p, &s), &info, gn, NULL, NULL);
    CHECK(rc == MPC_OK && info.status == MPC_CONVERGED, "tolerance: rc %d status %s", rc,
          mpc_status_name(info.status));
    CHECK(fabs(implied_penalty(z[0]) - 1000.0) < 1e-4, "tolerance: group 0 penalty %.9g, expected 1000",
          implied_penalty(z[0]));
    CHECK(fabs(implied_penalty(z[1]) - 10.0) < 1e-6, "tolerance: group 1 penalty %.9g, expected 10",
          implied_penalty(z[1]));
    CHECK(fabs(info.penalty - 1000.0) < 1e-9, "tolerance: reported penalty %g (the largest)", info.penalty);
    CHECK(fabs(gn[0] - 1.0 / 1001.0) < 1e-9 && fabs(gn[1] - 1.0 / 11.0) < 1e-9,
          "tolerance: group norms %.12g %.12g", gn[0], gn[1]);

    /* per-group factors: group 0 x10, group 1 x2, both to the same tolerance */
    tol[0] = tol[1] = 1e-2;
    factor[0] = 10.0;
    factor[1] = 2.0;
    s.max_outer_iterations = 20;
    z[0] = z[1] = 0.0;
    rc = mpc_solve(&p, &s, z, NULL, NULL, work, wlen(&p, &s), &info, gn, NULL, NULL);
    CHECK(rc == MPC_OK && info.status == MPC_CONVERGED, "factor: rc %d status %s", rc,
          mpc_status_name(info.status));
    /* group 0: 1, 10, 100 (1/101 <= 1e-2); group 1: 1, 2, 4, ..., 128 (1/129 <= 1e-2) */
    CHECK(fabs(implied_penalty(z[0]) - 100.0) < 1e-5, "factor: group 0 penalty %.9g, expected 100",
          implied_penalty(z[0]));
    CHECK(fabs(implied_penalty(z[1]) - 128.0) < 1e-5, "factor: group 1 penalty %.9g, expected 128",
          implied_penalty(z[1]));
    CHECK(info.num_outer_iterations == 8, "factor: %d outer iterations, expected 8", info.num_outer_iterations);

    /* per-group initial scale: group 1 starts 100 times higher (one schedule for both) */
    s.grow_all_groups = 1;
    s.group_factor = NULL;
    s.group_tolerance = NULL;
    s.constraint_tolerance = 1e-3;
    scale[1] = 100.0;
    z[0] = z[1] = 0.0;
    rc = mpc_solve(&p, &s, z, NULL, NULL, work, wlen(&p, &s), &info, gn, NULL, NULL);
    CHECK(rc == MPC_OK && info.status == MPC_CONVERGED, "scale: rc %d status %s", rc,
          mpc_status_name(info.status));
    /* outer 1: (1, 100), 2: (10, 1000), 3: (100, 1e4), 4: (1000, 1e5): ||G|| <= 1e-3 */
    CHECK(fabs(implied_penalty(z[0]) / 1000.0 - 1.0) < 1e-4, "scale: group 0 penalty %.9g, expected 1000",
          implied_penalty(z[0]));
    CHECK(fabs(implied_penalty(z[1]) / 1e5 - 1.0) < 1e-4, "scale: group 1 penalty %.9g, expected 1e5",
          implied_penalty(z[1]));

    /* only the violated groups grow: group 1 keeps 1000 once it is met */
    s.grow_all_groups = 0;
    z[0] = z[1] = 0.0;
    rc = mpc_solve(&p, &s, z, NULL, NULL, work, wlen(&p, &s), &info, gn, NULL, NULL);
    CHECK(rc == MPC_OK && info.status == MPC_CONVERGED, "violated: rc %d status %s", rc,
          mpc_status_name(info.status));
    CHECK(fabs(implied_penalty(z[0]) / 1000.0 - 1.0) < 1e-4 && fabs(implied_penalty(z[1]) / 1000.0 - 1.0) < 1e-4,
          "violated: penalties %.9g %.9g, expected 1000 both", implied_penalty(z[0]), implied_penalty(z[1]));
    end();
}

/* a warm start at the solution converges at once and keeps it */
static void test_warm_start(void)
{
    ctx_t c;
    mpc_problem p;
    mpc_settings s = default_settings();
    mpc_info info;
    double z[2] = {0.0, 0.0}, z1[2];
    int rc;
    begin("warm_start_and_repeatability");
    setup_halfplane(&c);
    p = make_problem(&c, -10.0, 10.0);
    s.initial_penalty = 1000.0;
    rc = mpc_solve(&p, &s, z, NULL, NULL, work, wlen(&p, &s), &info, NULL, NULL, NULL);
    CHECK(rc == MPC_OK && info.status == MPC_CONVERGED, "cold: rc %d", rc);
    z1[0] = z[0];
    z1[1] = z[1];
    rc = mpc_solve(&p, &s, z, NULL, NULL, work, wlen(&p, &s), &info, NULL, NULL, NULL);
    CHECK(rc == MPC_OK && info.status == MPC_CONVERGED, "warm: rc %d", rc);
    CHECK(info.num_inner_iterations <= 2, "warm: %d inner iterations from the solution",
          info.num_inner_iterations);
    CHECK(fabs(z[0] - z1[0]) < 1e-10 && fabs(z[1] - z1[1]) < 1e-10, "warm: moved to (%.12g, %.12g)",
          z[0], z[1]);
    /* the same cold solve twice: the same bits (the workspace holds no state) */
    {
        double za[2] = {0.0, 0.0}, zb[2] = {0.0, 0.0};
        mpc_solve(&p, &s, za, NULL, NULL, work, wlen(&p, &s), &info, NULL, NULL, NULL);
        for (rc = 0; rc < WORK_LEN; ++rc) work[rc] = 12345.0; /* garbage in the workspace */
        mpc_solve(&p, &s, zb, NULL, NULL, work, wlen(&p, &s), &info, NULL, NULL, NULL);
        CHECK(memcmp(za, zb, sizeof za) == 0, "repeat: (%.17g, %.17g) vs (%.17g, %.17g)", za[0], za[1],
              zb[0], zb[1]);
    }
    end();
}

/*
 * (j) Converged is an approximate KKT point: HS005 from (0, 0) with the relative
 * stop at 1e-3 used to end Converged after 0 iterations at the box corner (4, -3),
 * the residual divided by a step that had not passed the quadratic upper bound;
 * the answer is (-pi/3 + 1/2, -pi/3 - 1/2), f* = -sqrt(3)/2 - pi/3, and the
 * reported stationarity is the projected gradient recomputed here
 */
static void test_kkt_converged(void)
{
    ctx_t c;
    mpc_problem p;
    mpc_settings s = default_settings();
    mpc_info info;
    double z[2], g[2], r = 0.0, f;
    int rc, i;
    begin("kkt_converged");
    memset(&c, 0, sizeof c);
    c.kind = F_HS005;
    c.nz = 2;
    p = make_problem(&c, -3.0, 4.0);
    LO[0] = -1.5;
    UP[1] = 3.0;
    s.tolerance = 1e-3;
    s.scaled_residual = 2;
    z[0] = z[1] = 0.0;
    rc = mpc_solve(&p, &s, z, NULL, NULL, work, wlen(&p, &s), &info, NULL, NULL, NULL);
    CHECK(rc == MPC_OK, "rc = %d", rc);
    f = cost_fn(&c, z, g);
    for (i = 0; i < 2; ++i) {
        double t = z[i] - g[i];
        t = t < LO[i] ? LO[i] : (t > UP[i] ? UP[i] : t);
        if (fabs(z[i] - t) > r) r = fabs(z[i] - t);
    }
    CHECK(info.status == MPC_CONVERGED, "status %s after %d iterations", mpc_status_name(info.status),
          info.num_inner_iterations);
    CHECK(fabs(f - (-sqrt(3.0) / 2.0 - acos(-1.0) / 3.0)) < 1e-5, "f = %.10g at (%g, %g)", f, z[0], z[1]);
    CHECK(fabs(info.stationarity - r) <= 1e-12 * (1.0 + r), "stationarity %g, recomputed %g",
          info.stationarity, r);
    CHECK(r <= 1e-3, "projected gradient %g above the tolerance", r);
    CHECK(info.complementarity == 0.0, "complementarity %g without constraints", info.complementarity);
    end();
}

/* (k) a cost unbounded below: the run-off is NotConvergedDiverged, never an iteration limit */
static void test_diverged(void)
{
    ctx_t c;
    mpc_problem p;
    mpc_settings s = default_settings();
    mpc_info info;
    double z[2];
    int rc;
    begin("diverged");
    memset(&c, 0, sizeof c);
    c.kind = F_CONCAVE;
    c.nz = 2;
    p = make_problem(&c, -INFINITY, INFINITY);
    z[0] = 1.0;
    z[1] = -0.5;
    rc = mpc_solve(&p, &s, z, NULL, NULL, work, wlen(&p, &s), &info, NULL, NULL, NULL);
    CHECK(rc == MPC_OK, "rc = %d", rc);
    CHECK(info.status == MPC_NOT_CONVERGED_DIVERGED, "status %s after %d iterations, |z| %g",
          mpc_status_name(info.status), info.num_inner_iterations, fabs(z[0]));
    CHECK(strcmp(mpc_status_name(MPC_NOT_CONVERGED_DIVERGED), "NotConvergedDiverged") == 0, "name %s",
          mpc_status_name(MPC_NOT_CONVERGED_DIVERGED));
    CHECK(finite_vec(z, 2), "a non-finite answer");
    CHECK(info.num_inner_iterations < s.max_inner_iterations, "%d iterations: the limit, not the run-off",
          info.num_inner_iterations);
    end();
}

int main(void)
{
    test_rosenbrock_box();
    test_penalty_closed_form();
    test_multipliers();
    test_nan_trial();
    test_nan_input();
    test_workspace();
    test_time_budget();
    test_group_settings();
    test_warm_start();
    test_kkt_converged();
    test_diverged();
    printf("%d passed, %d failed\n", passed, failed);
    return failed ? 1 : 0;
}
