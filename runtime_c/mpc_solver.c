/*
 * mpc_solver.c - a generated solver's entry points over its descriptor and
 * memory (mpc_solver.h): the checks before a solve, the warm start, the
 * fallback when the start is not finite, the safety guard, the assessment
 * of a plan and the evaluations the bindings ask for.
 */
#include "mpc_solver.h"

#include <float.h>
#include <math.h>
#include <string.h>

/* max(1, n): the length of an array that must exist even when n is 0 */
static int at_least_1(int n)
{
    return n > 0 ? n : 1;
}

/* Whether each group's violation is within its tolerance. */
static int met(const mpc_solver_mem *m, const double *gv)
{
    int g;
    for (g = 0; g < m->desc->ngroups; ++g) {
        double tol = m->state->use_group_settings ? m->group_tolerance[g] : m->settings->constraint_tolerance;
        if (!(gv[g] <= tol)) return 0;
    }
    return 1;
}

/* dst = z shifted by one stage: u_1 .. u_{N-1}, then u_{N-1} again (N = 1: z itself). */
static void shifted(const mpc_solver_desc *d, const double *z, double *dst)
{
    const size_t head = (size_t)(d->nz - d->nu);
    memcpy(dst, z + d->nu, sizeof(double) * head);
    memcpy(dst + head, z + head, sizeof(double) * (size_t)d->nu);
}

static int finite(const double *v, int n)
{
    int i;
    for (i = 0; i < n; ++i)
        if (!isfinite(v[i])) return 0;
    return 1;
}

/* dst = src with subnormal numbers flushed to zero. */
static void copy_flushed(double *dst, const double *src, int n)
{
    int i;
    for (i = 0; i < n; ++i) dst[i] = fabs(src[i]) < DBL_MIN ? 0.0 : src[i];
}

/* Check p: finite, and inside its blocks' declared ranges; error_index names the entry. */
static int check_parameter(const mpc_solver_desc *d, const double *p, mpc_info *info)
{
    int i;
    for (i = 0; i < d->np; ++i) {
        if (!isfinite(p[i])) {
            info->error_index = i;
            info->status = MPC_NOT_FINITE_INPUT;
            return MPC_ERR_NOT_FINITE;
        }
        if (d->p_lo && !(p[i] >= d->p_lo[i] && p[i] <= d->p_hi[i])) {
            info->error_index = i;
            return MPC_ERR_PARAMETER_RANGE;
        }
    }
    return MPC_OK;
}

int mpc_solver_init(const mpc_solver_mem *m)
{
    const mpc_solver_desc *d;
    int g;
    if (!m) return MPC_ERR_NULL_ARGUMENT;
    d = m->desc;
    if (mpc_workspace_doubles(d->nz, d->nh, m->settings->lbfgs_memory) > d->work_doubles) return MPC_ERR_WORKSPACE;
    for (g = 0; g < d->ngroups; ++g) {
        m->group_scale[g] = 1.0;
        m->group_factor[g] = m->settings->penalty_factor;
        m->group_tolerance[g] = m->settings->constraint_tolerance;
    }
    *m->problem = d->problem;
    m->problem->ctx = m->ctx;
    mpc_solver_reset(m);
    return MPC_OK;
}

void mpc_solver_reset(const mpc_solver_mem *m)
{
    if (!m) return;
    memcpy(m->z, m->desc->guess, sizeof(double) * (size_t)m->desc->nz);
    memset(m->y, 0, sizeof(double) * (size_t)at_least_1(m->desc->nh));
    m->state->has_solution = 0;
}

/*
 * Safety guard, for a plan that misses its constraints: when it violates the
 * guarded group by more than the tolerance (in the group's own units), the
 * previous plan shifted by one stage and the fallback plan are assessed too,
 * and the least violating of the three is returned (the solver's plan when
 * no alternative is better); the status says which, and the reported
 * violations are those of the plan returned.
 */
static void guard(const mpc_solver_mem *m, mpc_info *info)
{
    const mpc_solver_desc *d = m->desc;
    const int gg = d->guard_group;
    double *alt = m->work, *fb = m->work + d->nz;
    double *gv_prev = m->guard_gv, *gv_fb = m->guard_gv + d->ngroups;
    double v_plan, v_prev = HUGE_VAL, v_fb = HUGE_VAL, c_prev = 0.0, g_prev = 0.0, c_fb = 0.0, g_fb = 0.0;
    const double *gv = NULL;
    int g;
    if (gg < 0) return;
    v_plan = m->group_violations[gg];
    if (v_plan <= m->state->guard_tolerance) return;
    if (m->state->has_solution) {
        shifted(d, m->z, alt);
        if (m->problem->project) m->problem->project(m->ctx, alt);
        if (d->measure(m->ctx, alt, NULL, gv_prev, &c_prev, &g_prev) == MPC_EVAL_OK) v_prev = gv_prev[gg];
    }
    d->fallback_plan(m->ctx, fb);
    if (d->measure(m->ctx, fb, NULL, gv_fb, &c_fb, &g_fb) == MPC_EVAL_OK) v_fb = gv_fb[gg];
    if (v_prev < v_plan && v_prev <= v_fb) {
        memcpy(m->zwork, alt, sizeof(double) * (size_t)d->nz);
        info->status = MPC_GUARD_PREVIOUS_PLAN;
        info->cost = c_prev;
        info->f2_norm = g_prev;
        gv = gv_prev;
    } else if (v_fb < v_plan) {
        memcpy(m->zwork, fb, sizeof(double) * (size_t)d->nz);
        info->status = MPC_GUARD_FALLBACK;
        info->cost = c_fb;
        info->f2_norm = g_fb;
        gv = gv_fb;
    }
    if (gv) {
        info->max_violation = 0.0;
        for (g = 0; g < d->ngroups; ++g) {
            m->group_violations[g] = gv[g];
            if (gv[g] > info->max_violation) info->max_violation = gv[g];
        }
        info->constraints_met = met(m, gv);
    }
}

/* The start: the guess given, else the last solution (shifted by one stage: u_1 .. u_{N-1},
   u_{N-1}; or as it is), else the fallback plan; mpc_solve projects it onto Z. */
static void start(const mpc_solver_mem *m, const double *z0)
{
    const mpc_solver_desc *d = m->desc;
    const mpc_solver_state *st = m->state;
    if (z0) copy_flushed(m->zwork, z0, d->nz);
    else if (st->has_solution && st->warm_start == MPC_WARM_SHIFT) {
        shifted(d, m->z, m->zwork);
        copy_flushed(m->zwork, m->zwork, d->nz); /* as a guess given */
    }
    else if (st->has_solution && st->warm_start == MPC_WARM_PREVIOUS) memcpy(m->zwork, m->z, sizeof(double) * (size_t)d->nz);
    else d->fallback_plan(m->ctx, m->zwork);
}

static int run(const mpc_solver_mem *m, int use_y, const double *q0, mpc_info *info)
{
    return mpc_solve(m->problem, m->settings, m->zwork, use_y ? m->ywork : NULL, q0, m->work, m->desc->work_doubles,
                     info, m->group_norms, m->group_penalties, m->group_violations);
}

int mpc_solver_solve(const mpc_solver_mem *m, const double *p, const double *z0, const double *y0,
                     const double *q0, double *z_out, double *y_out, mpc_info *info)
{
    const mpc_solver_desc *d;
    mpc_solver_state *st;
    mpc_settings *set;
    size_t ny;
    int rc, use_y;
    if (!m || !p || !info) return MPC_ERR_NULL_ARGUMENT;
    d = m->desc;
    st = m->state;
    set = m->settings;
    ny = sizeof(double) * (size_t)at_least_1(d->nh);
    memset(info, 0, sizeof(*info));
    info->error_index = -1;
    /* check everything before touching any state */
    rc = check_parameter(d, p, info);
    if (rc != MPC_OK) return rc;
    if ((z0 && !finite(z0, d->nz)) || (y0 && !finite(y0, d->nh)) || (q0 && !(isfinite(*q0) && *q0 > 0.0))) {
        info->status = MPC_NOT_FINITE_INPUT;
        return MPC_ERR_NOT_FINITE;
    }
    use_y = set->use_multipliers;
    if (d->set_parameter(m->ctx, p) != MPC_EVAL_OK) {
        info->status = MPC_NOT_FINITE_INPUT;
        return MPC_ERR_NOT_FINITE;
    }
    start(m, z0);
    /* multipliers start from y0, else from 0 (as OpEn): stale ones from another
       instance can slow a solve by orders of magnitude */
    if (use_y) {
        if (y0) copy_flushed(m->ywork, y0, d->nh);
        else memset(m->ywork, 0, ny);
    }
    set->group_penalty_scale = st->use_group_settings ? m->group_scale : NULL;
    set->group_factor = st->use_group_settings ? m->group_factor : NULL;
    set->group_tolerance = st->use_group_settings ? m->group_tolerance : NULL;
    rc = run(m, use_y, q0, info);
    if (rc == MPC_OK && info->status == MPC_NOT_FINITE_COMPUTATION && info->num_inner_iterations == 0 &&
        (z0 || st->has_solution)) {
        /* the start itself is not finite (a warm start or guess across a singularity of the
           model): once more from the fallback plan, which the model can evaluate */
        d->fallback_plan(m->ctx, m->zwork);
        if (use_y) memset(m->ywork, 0, ny);
        rc = run(m, use_y, q0, info);
    }
    if (rc != MPC_OK) return rc;
    if (st->guard_enabled && !info->constraints_met) guard(m, info);
    memcpy(m->z, m->zwork, sizeof(double) * (size_t)d->nz);
    if (use_y) memcpy(m->y, m->ywork, ny);
    st->has_solution = 1;
    if (z_out) memcpy(z_out, m->z, sizeof(double) * (size_t)d->nz);
    if (y_out && use_y) memcpy(y_out, m->y, sizeof(double) * (size_t)d->nh);
    return MPC_OK;
}

int mpc_solver_set_warm_start(mpc_solver_state *st, int mode)
{
    if (!st) return MPC_ERR_NULL_ARGUMENT;
    if (mode < 0 || mode >= MPC_WARM_START_COUNT) return MPC_ERR_SETTINGS;
    st->warm_start = mode;
    return MPC_OK;
}

void mpc_solver_set_guard(mpc_solver_state *st, int enabled, double tolerance)
{
    st->guard_enabled = enabled ? 1 : 0;
    if (tolerance >= 0.0 && isfinite(tolerance)) st->guard_tolerance = tolerance;
}

int mpc_solver_assess(const mpc_solver_mem *m, const double *p, const double *z, double *group_violation,
                      double *cost, double *gnorm, int *met_out)
{
    const mpc_solver_desc *d;
    mpc_info info;
    int rc;
    if (!m || !p || !z || !group_violation || !cost || !gnorm || !met_out) return MPC_ERR_NULL_ARGUMENT;
    d = m->desc;
    info.error_index = -1;
    rc = check_parameter(d, p, &info);
    if (rc != MPC_OK) return rc;
    if (!finite(z, d->nz)) return MPC_ERR_NOT_FINITE;
    if (d->set_parameter(m->ctx, p) != MPC_EVAL_OK) return MPC_ERR_NOT_FINITE;
    if (d->measure(m->ctx, z, NULL, group_violation, cost, gnorm) != MPC_EVAL_OK) return MPC_ERR_NOT_FINITE;
    *met_out = met(m, group_violation);
    return MPC_OK;
}

int mpc_solver_evaluate(const mpc_solver_mem *m, const double *p, const double *z, double *cost, double *h)
{
    if (!m || !p || !z || !cost || !h) return MPC_ERR_NULL_ARGUMENT;
    if (m->desc->set_parameter(m->ctx, p) != MPC_EVAL_OK) return MPC_ERR_NOT_FINITE;
    return m->desc->evaluate(m->ctx, z, cost, h) == MPC_EVAL_OK ? MPC_OK : MPC_ERR_NOT_FINITE;
}

/* psi = J + q ||G||^2 (penalty q on every entry, no shifts) and its gradient at z; w, sh and h
   from the workspace (each max(1, nh) long). */
static int penalised(const mpc_solver_mem *m, const double *p, const double *z, double q, double *psi,
                     double *grad)
{
    const int nh = m->desc->nh, n1 = at_least_1(nh);
    double *w = m->work, *sh = m->work + n1, *h = m->work + 2 * n1;
    double cost = 0.0, pen = 0.0;
    int i;
    if (m->desc->set_parameter(m->ctx, p) != MPC_EVAL_OK) return MPC_ERR_NOT_FINITE;
    for (i = 0; i < nh; ++i) {
        w[i] = q;
        sh[i] = 0.0;
    }
    if (m->problem->value_grad(m->ctx, z, w, sh, &cost, &pen, h, grad) != MPC_EVAL_OK) return MPC_ERR_NOT_FINITE;
    *psi = cost + pen;
    return MPC_OK;
}

int mpc_solver_evaluate_grad(const mpc_solver_mem *m, const double *p, const double *z, double q, double *psi,
                             double *grad)
{
    if (!m || !p || !z || !psi || !grad) return MPC_ERR_NULL_ARGUMENT;
    return penalised(m, p, z, q, psi, grad);
}

/*
 * The direction at z for the inner problem with penalty q on every entry (no shifts) and
 * step gamma: d such that z - d is the step (panoc.h), zbar = Pi(z - gamma grad).
 */
int mpc_solver_direction_at(const mpc_solver_mem *m, const double *p, const double *z, double q, double gamma,
                            double *d)
{
    const mpc_problem *pr;
    int nz, n1, i, rc;
    double *w, *sh, *h, *g, *zb;
    double psi = 0.0;
    if (!m || !p || !z || !d) return MPC_ERR_NULL_ARGUMENT;
    pr = m->problem;
    nz = m->desc->nz;
    n1 = at_least_1(m->desc->nh);
    w = m->work;
    sh = w + n1;
    h = sh + n1;
    g = h + n1;
    zb = g + nz;
    if (!pr->direction) return MPC_ERR_SETTINGS;
    rc = penalised(m, p, z, q, &psi, g);
    if (rc != MPC_OK) return rc;
    for (i = 0; i < nz; ++i) zb[i] = z[i] - gamma * g[i];
    if (pr->project) pr->project(m->ctx, zb);
    else
        for (i = 0; i < nz; ++i) {
            if (zb[i] < pr->lower[i]) zb[i] = pr->lower[i];
            if (zb[i] > pr->upper[i]) zb[i] = pr->upper[i];
        }
    return pr->direction(m->ctx, z, w, sh, h, g, zb, gamma, 0.0, d) == MPC_EVAL_OK ? MPC_OK : MPC_ERR_NOT_FINITE;
}

const char *mpc_solver_parameter_name(const mpc_solver_desc *d, int i)
{
    return (i >= 0 && i < d->np) ? d->p_names[i] : "";
}
