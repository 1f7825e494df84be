/*
 * test_panoc_solver.c - unit tests of a generated solver's generic entry points
 * (runtime_c/mpc_solver.c) over a hand-written descriptor, without a generated folder.
 *
 * The problem: z = (u_0, u_1) with two inputs per stage, J = sum_i (z_i - p_i)^2,
 * one inequality per stage h_k = u_k,0 + u_k,1 - p_4 <= 0, z in [-10, 10]^4 and
 * p in [-5, 5]^5; its fallback plan is z = 0. The answer has a closed form: where
 * p_{2k} + p_{2k+1} > p_4, stage k's inputs are p's moved by the same amount to
 * h_k = 0. Every test prints "ok: NAME" or "FAIL: NAME" lines; the last line is
 * "N passed, M failed". Exit code 0 when nothing failed.
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "mpc_solver.h"

#include "cases.h"

#define NZ 4
#define NH 2
#define NP 5
#define NG 1
#define MEM 5
#define WORK_LEN (15 * NZ + 2 * MEM * NZ + 2 * MEM + 8 * NH)

/* ------------------------------------------------------------ the problem */

typedef struct {
    double p[NP];     /* the parameter of the current solve */
    int fallbacks;    /* calls of the fallback plan */
} toy_eval;

static void toy_h(const toy_eval *e, const double *z, double *h)
{
    int k;
    for (k = 0; k < NH; ++k) h[k] = z[2 * k] + z[2 * k + 1] - e->p[4];
}

static double toy_cost(const toy_eval *e, const double *z)
{
    double J = 0.0;
    int i;
    for (i = 0; i < NZ; ++i) J += (z[i] - e->p[i]) * (z[i] - e->p[i]);
    return J;
}

static double toy_penalty(const double *h, const double *w, const double *s)
{
    double P = 0.0;
    int k;
    if (!w) return 0.0;
    for (k = 0; k < NH; ++k) {
        double v = h[k] + s[k];
        v = v < 0.0 ? 0.0 : v;
        P += w[k] * v * v;
    }
    return P;
}

static int toy_value(void *ctx, const double *z, const double *w, const double *s, double *cost, double *pen,
                     double *h)
{
    toy_eval *e = (toy_eval *)ctx;
    toy_h(e, z, h);
    *cost = toy_cost(e, z);
    *pen = toy_penalty(h, w, s);
    return MPC_EVAL_OK;
}

static int toy_value_grad(void *ctx, const double *z, const double *w, const double *s, double *cost, double *pen,
                          double *h, double *grad)
{
    toy_eval *e = (toy_eval *)ctx;
    int i, k;
    toy_value(ctx, z, w, s, cost, pen, h);
    for (i = 0; i < NZ; ++i) grad[i] = 2.0 * (z[i] - e->p[i]);
    for (k = 0; k < NH; ++k) {
        double v = h[k] + s[k];
        if (v > 0.0) {
            grad[2 * k] += 2.0 * w[k] * v;
            grad[2 * k + 1] += 2.0 * w[k] * v;
        }
    }
    return MPC_EVAL_OK;
}

static int toy_measure(void *ctx, const double *z, const double *h, double *gv, double *cost, double *gnorm)
{
    toy_eval *e = (toy_eval *)ctx;
    double hh[NH], n2 = 0.0;
    int k;
    if (!h) {
        toy_h(e, z, hh);
        *cost = toy_cost(e, z);
        h = hh;
    }
    gv[0] = 0.0;
    for (k = 0; k < NH; ++k) {
        const double v = h[k] > 0.0 ? h[k] : 0.0;
        if (h[k] != h[k]) return MPC_EVAL_FAILED;
        n2 += v * v;
        if (v > gv[0]) gv[0] = v;
    }
    *gnorm = sqrt(n2);
    return MPC_EVAL_OK;
}

static int toy_violation(void *ctx, const double *z, const double *h, double *gv)
{
    double cost = 0.0, gnorm = 0.0;
    return toy_measure(ctx, z, h, gv, &cost, &gnorm);
}

static int toy_set_parameter(void *ctx, const double *p)
{
    memcpy(((toy_eval *)ctx)->p, p, sizeof(double) * NP);
    return MPC_EVAL_OK;
}

static void toy_fallback(void *ctx, double *z)
{
    ((toy_eval *)ctx)->fallbacks++;
    memset(z, 0, sizeof(double) * NZ);
}

static int toy_evaluate(void *ctx, const double *z, double *cost, double *h)
{
    double pen = 0.0;
    return toy_value(ctx, z, NULL, NULL, cost, &pen, h);
}

static const double LO[NZ] = { -10, -10, -10, -10 }, UP[NZ] = { 10, 10, 10, 10 };
static const double GUESS[NZ] = { 1, 1, 1, 1 };
static const double P_LO[NP] = { -5, -5, -5, -5, -5 }, P_HI[NP] = { 5, 5, 5, 5, 5 };
static const char *const P_NAMES[NP] = { "c[0]", "c[1]", "c[2]", "c[3]", "b" };
static const unsigned char IS_EQ[NH] = { 0, 0 };
static const int GROUP[NH] = { 0, 0 };

static const mpc_solver_desc DESC = {
    .nz = NZ, .nh = NH, .np = NP, .nu = 2, .ngroups = NG, .guard_group = 0, .work_doubles = WORK_LEN,
    .guess = GUESS, .p_lo = P_LO, .p_hi = P_HI, .p_names = P_NAMES,
    .problem = { .ctx = NULL, .nz = NZ, .nh = NH, .lower = LO, .upper = UP, .is_eq = IS_EQ, .group = GROUP,
                 .ngroups = NG, .value = toy_value, .value_grad = toy_value_grad, .project = NULL,
                 .violation = toy_violation, .direction = NULL },
    .set_parameter = toy_set_parameter, .fallback_plan = toy_fallback, .measure = toy_measure,
    .evaluate = toy_evaluate
};

/* A solver's memory, as a generated <name>_solver holds it. */
typedef struct {
    double work[WORK_LEN], z[NZ], zwork[NZ], y[NH], ywork[NH];
    double norms[NG], penalties[NG], violations[NG], scale[NG], factor[NG], tolerance[NG], guard_gv[2 * NG];
    mpc_solver_state state;
    mpc_settings settings;
    mpc_problem problem;
    toy_eval eval;
} toy_solver;

static toy_solver solver;

static mpc_solver_mem mem_of(toy_solver *s)
{
    mpc_solver_mem m = { .desc = &DESC, .ctx = &s->eval, .state = &s->state, .settings = &s->settings,
                         .problem = &s->problem, .work = s->work, .z = s->z, .zwork = s->zwork, .y = s->y,
                         .ywork = s->ywork, .group_norms = s->norms, .group_penalties = s->penalties,
                         .group_violations = s->violations, .group_scale = s->scale, .group_factor = s->factor,
                         .group_tolerance = s->tolerance, .guard_gv = s->guard_gv };
    return m;
}

/* A fresh solver: settings as a generated init would set them, then mpc_solver_init. */
static mpc_solver_mem fresh(void)
{
    mpc_solver_mem m;
    memset(&solver, 0, sizeof solver);
    solver.settings.tolerance = 1e-10;
    solver.settings.constraint_tolerance = 1e-6;
    solver.settings.initial_penalty = 10.0;
    solver.settings.penalty_factor = 10.0;
    solver.settings.max_outer_iterations = 20;
    solver.settings.max_inner_iterations = 2000;
    solver.settings.lbfgs_memory = MEM;
    solver.settings.use_multipliers = 1;
    solver.state.guard_enabled = 1;
    solver.state.guard_tolerance = 1e-3;
    m = mem_of(&solver);
    return m;
}

/* ------------------------------------------------------------------ tests */

static void test_init_and_reset(void)
{
    mpc_solver_mem m = fresh();
    int rc;
    begin("init_and_reset");
    rc = mpc_solver_init(&m);
    CHECK(rc == MPC_OK, "init: %d", rc);
    CHECK(solver.problem.ctx == &solver.eval && solver.problem.value == toy_value, "the oracle is the descriptor's");
    CHECK(solver.scale[0] == 1.0 && solver.factor[0] == 10.0 && solver.tolerance[0] == 1e-6,
          "group arrays %g %g %g", solver.scale[0], solver.factor[0], solver.tolerance[0]);
    CHECK(memcmp(solver.z, GUESS, sizeof GUESS) == 0 && !solver.state.has_solution, "cold start");
    solver.settings.lbfgs_memory = MEM + 1; /* the workspace is too short for it */
    CHECK(mpc_solver_init(&m) == MPC_ERR_WORKSPACE, "a short workspace is refused");
    CHECK(mpc_solver_init(NULL) == MPC_ERR_NULL_ARGUMENT, "NULL memory");
    mpc_solver_reset(NULL); /* does nothing */
    end();
}

static void test_solves_to_the_closed_form(void)
{
    const double p[NP] = { 2.0, 1.0, -1.0, 0.5, 1.0 };
    /* stage 0: 2 + 1 > 1, both moved by -1 to (1, 0); stage 1: -0.5 <= 1, p's own */
    const double want[NZ] = { 1.0, 0.0, -1.0, 0.5 };
    mpc_solver_mem m = fresh();
    double z[NZ], y[NH];
    mpc_info info;
    int rc, i;
    begin("solves_to_the_closed_form");
    mpc_solver_init(&m);
    rc = mpc_solver_solve(&m, p, NULL, NULL, NULL, z, y, &info);
    CHECK(rc == MPC_OK && info.status == MPC_CONVERGED, "rc %d status %d", rc, info.status);
    for (i = 0; i < NZ; ++i) CHECK(fabs(z[i] - want[i]) < 1e-5, "z[%d] = %.9g, want %g", i, z[i], want[i]);
    /* y_0 = 2 (the multiplier of h_0 = 0: d/du (z - p)^2 = -2 (u - p) = 2), y_1 = 0 */
    CHECK(fabs(y[0] - 2.0) < 1e-3 && fabs(y[1]) < 1e-9, "y = (%g, %g)", y[0], y[1]);
    CHECK(solver.state.has_solution && memcmp(solver.z, z, sizeof z) == 0, "the warm start is the solution");
    CHECK(solver.eval.fallbacks == 1, "a cold start from the fallback plan (%d calls)", solver.eval.fallbacks);
    end();
}

static void test_bad_input_changes_nothing(void)
{
    double p[NP] = { 2.0, 1.0, -1.0, 0.5, 1.0 }, z[NZ], keep[NZ], z0[NZ] = { 0, 0, 0, 0 };
    mpc_solver_mem m = fresh();
    mpc_info info;
    int rc;
    begin("bad_input_changes_nothing");
    mpc_solver_init(&m);
    mpc_solver_solve(&m, p, NULL, NULL, NULL, z, NULL, &info);
    memcpy(keep, solver.z, sizeof keep);
    p[3] = NAN;
    rc = mpc_solver_solve(&m, p, NULL, NULL, NULL, z, NULL, &info);
    CHECK(rc == MPC_ERR_NOT_FINITE && info.status == MPC_NOT_FINITE_INPUT && info.error_index == 3,
          "NaN in p: rc %d status %d index %d", rc, info.status, info.error_index);
    p[3] = 7.0; /* outside [-5, 5] */
    rc = mpc_solver_solve(&m, p, NULL, NULL, NULL, z, NULL, &info);
    CHECK(rc == MPC_ERR_PARAMETER_RANGE && info.error_index == 3, "out of range: rc %d index %d", rc,
          info.error_index);
    p[3] = 0.5;
    z0[1] = INFINITY;
    rc = mpc_solver_solve(&m, p, z0, NULL, NULL, z, NULL, &info);
    CHECK(rc == MPC_ERR_NOT_FINITE && info.status == MPC_NOT_FINITE_INPUT, "Inf in z0: rc %d", rc);
    CHECK(memcmp(keep, solver.z, sizeof keep) == 0 && solver.state.has_solution, "the warm start is kept");
    CHECK(mpc_solver_solve(NULL, p, NULL, NULL, NULL, z, NULL, &info) == MPC_ERR_NULL_ARGUMENT, "NULL memory");
    CHECK(strcmp(mpc_solver_parameter_name(&DESC, 4), "b") == 0 && mpc_solver_parameter_name(&DESC, 5)[0] == 0,
          "parameter names");
    end();
}

static void test_warm_start_modes(void)
{
    const double p[NP] = { 2.0, 1.0, -1.0, 0.5, 1.0 };
    mpc_solver_mem m = fresh();
    double z[NZ];
    mpc_info info;
    begin("warm_start_modes");
    mpc_solver_init(&m);
    CHECK(mpc_solver_set_warm_start(&solver.state, MPC_WARM_START_COUNT) == MPC_ERR_SETTINGS &&
          solver.state.warm_start == MPC_WARM_SHIFT, "an unknown mode is refused, the mode kept");
    mpc_solver_solve(&m, p, NULL, NULL, NULL, z, NULL, &info);
    mpc_solver_solve(&m, p, NULL, NULL, NULL, z, NULL, &info); /* shifted warm start: no fallback */
    CHECK(solver.eval.fallbacks == 1, "%d fallback plans", solver.eval.fallbacks);
    CHECK(mpc_solver_set_warm_start(&solver.state, MPC_WARM_NONE) == MPC_OK, "cold mode");
    mpc_solver_solve(&m, p, NULL, NULL, NULL, z, NULL, &info);
    CHECK(solver.eval.fallbacks == 2, "cold again: %d fallback plans", solver.eval.fallbacks);
    end();
}

static void test_guard_falls_back(void)
{
    /* one inner iteration and no penalty growth: the plan misses h <= 0 by far; the
       fallback plan (z = 0) meets it, so the guard returns it */
    const double p[NP] = { 5.0, 5.0, 5.0, 5.0, -0.5 };
    mpc_solver_mem m = fresh();
    double z[NZ];
    mpc_info info;
    int rc, i;
    begin("guard_falls_back");
    mpc_solver_init(&m);
    solver.settings.max_inner_iterations = 1;
    solver.settings.max_outer_iterations = 1;
    solver.settings.initial_penalty = 1e-3;
    rc = mpc_solver_solve(&m, p, NULL, NULL, NULL, z, NULL, &info);
    CHECK(rc == MPC_OK, "rc %d", rc);
    CHECK(info.status == MPC_GUARD_FALLBACK, "status %s", mpc_status_name(info.status));
    for (i = 0; i < NZ; ++i) CHECK(z[i] == 0.0, "z[%d] = %g: the fallback plan", i, z[i]);
    CHECK(fabs(solver.violations[0] - 0.5) < 1e-15 && fabs(info.max_violation - 0.5) < 1e-15 && !info.constraints_met,
          "the violations reported are the fallback plan's: %g", solver.violations[0]);
    mpc_solver_set_guard(&solver.state, 0, -1.0);
    CHECK(!solver.state.guard_enabled && solver.state.guard_tolerance == 1e-3, "guard off, tolerance kept");
    rc = mpc_solver_solve(&m, p, NULL, NULL, NULL, z, NULL, &info);
    CHECK(rc == MPC_OK && info.status != MPC_GUARD_FALLBACK && info.status != MPC_GUARD_PREVIOUS_PLAN,
          "without the guard: %s", mpc_status_name(info.status));
    end();
}

static void test_assess_and_evaluate(void)
{
    const double p[NP] = { 2.0, 1.0, -1.0, 0.5, 1.0 }, z[NZ] = { 1.0, 1.0, 0.0, 0.0 };
    mpc_solver_mem m = fresh();
    double gv[NG], cost = 0.0, gnorm = 0.0, h[NH], psi = 0.0, grad[NZ];
    int met = -1, rc;
    begin("assess_and_evaluate");
    mpc_solver_init(&m);
    rc = mpc_solver_assess(&m, p, z, gv, &cost, &gnorm, &met);
    /* h = (1, -1): violation 1, J = 1 + 0 + 1 + 0.25 */
    CHECK(rc == MPC_OK && gv[0] == 1.0 && cost == 2.25 && gnorm == 1.0 && met == 0,
          "assess: rc %d gv %g cost %g gnorm %g met %d", rc, gv[0], cost, gnorm, met);
    rc = mpc_solver_evaluate(&m, p, z, &cost, h);
    CHECK(rc == MPC_OK && cost == 2.25 && h[0] == 1.0 && h[1] == -1.0, "evaluate: %g %g %g", cost, h[0], h[1]);
    rc = mpc_solver_evaluate_grad(&m, p, z, 3.0, &psi, grad);
    /* psi = 2.25 + 3 * 1^2; grad_0 = 2 (1 - 2) + 2 * 3 * 1 */
    CHECK(rc == MPC_OK && psi == 5.25 && grad[0] == 4.0 && grad[1] == 6.0 && grad[2] == 2.0 && grad[3] == -1.0,
          "evaluate_grad: psi %g grad %g %g %g %g", psi, grad[0], grad[1], grad[2], grad[3]);
    CHECK(mpc_solver_direction_at(&m, p, z, 3.0, 0.1, grad) == MPC_ERR_SETTINGS, "no direction: refused");
    CHECK(mpc_solver_assess(&m, p, NULL, gv, &cost, &gnorm, &met) == MPC_ERR_NULL_ARGUMENT, "NULL z");
    end();
}

int main(void)
{
    test_init_and_reset();
    test_solves_to_the_closed_form();
    test_bad_input_changes_nothing();
    test_warm_start_modes();
    test_guard_falls_back();
    test_assess_and_evaluate();
    printf("%d passed, %d failed\n", passed, failed);
    return failed ? 1 : 0;
}
