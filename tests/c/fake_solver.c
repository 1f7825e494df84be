/*
 * fake_solver.c - see fake_solver.h.
 */
#include "fake_solver.h"

#include <math.h>
#include <string.h>

static double clamp(double x)
{
    return x < -10.0 ? -10.0 : (x > 10.0 ? 10.0 : x);
}

static const char *const fake_group_names[1] = {"box"};

static const char *fake_parameter_name(int i)
{
    static const char *const names[FAKE_NP] = {"a[0]", "a[1]", "a[2]"};
    return (i >= 0 && i < FAKE_NP) ? names[i] : "";
}

void fake_solver_init(fake_solver *s, mpc_solver_view *view)
{
    memset(s, 0, sizeof *s);
    memset(view, 0, sizeof *view);
    view->name = "fake";
    view->nz = FAKE_NZ;
    view->np = FAKE_NP;
    view->ny = FAKE_NY;
    view->nu = FAKE_NU;
    view->solver = s;
    view->solve = fake_solver_solve;
    view->ngroups = 1;
    view->group_names = fake_group_names;
    view->group_violations = s->violation;
    view->parameter_name = fake_parameter_name;
    view->reset = fake_solver_reset;
}

void fake_solver_reset(void *solver)
{
    fake_solver *s = (fake_solver *)solver;
    memset(s->last, 0, sizeof s->last);
}

int fake_solver_solve(void *solver, const double *p, const double *z0, const double *y0,
                      const double *q0, double *z_out, double *y_out, mpc_info *info)
{
    fake_solver *s = (fake_solver *)solver;
    const double *start;
    double z[FAKE_NZ], cost = 0.0;
    int i;
    if (!s || !p || !z_out || !y_out || !info)
        return MPC_ERR_NULL_ARGUMENT;
    for (i = 0; i < FAKE_NP; i++)
        if (!isfinite(p[i]))
            return MPC_ERR_NOT_FINITE;
    if (p[0] == 999.0)
        return MPC_ERR_SETTINGS;
    if (p[2] == 555.0) { /* a parameter outside its declared range */
        info->error_index = 2;
        return MPC_ERR_PARAMETER_RANGE;
    }
    start = z0 ? z0 : s->last;
    z[0] = clamp(p[0]);
    z[1] = clamp(p[1]);
    z[2] = clamp(p[2]);
    z[3] = clamp(p[0] + p[1]);
    if (p[0] == 777.0)
        z[2] = NAN;
    for (i = 0; i < FAKE_NZ; i++)
        cost += (z[i] - start[i]) * (z[i] - start[i]);
    memset(info, 0, sizeof *info);
    info->status = p[1] > 100.0 ? MPC_NOT_CONVERGED_ITERATIONS : MPC_CONVERGED;
    info->num_outer_iterations = 1;
    info->num_inner_iterations = z0 ? 3 : 2;
    info->last_problem_norm_fpr = 1e-6;
    info->delta_y_norm_over_c = 0.0;
    info->f2_norm = 0.0;
    info->cost = cost;
    info->psi = cost;
    info->penalty = q0 ? *q0 : 10.0;
    info->solve_time_ms = 0.25;
    s->violation[0] = 0.0;
    for (i = 0; i < 3; i++)
        if (fabs(p[i]) - 10.0 > s->violation[0]) s->violation[0] = fabs(p[i]) - 10.0;
    info->max_violation = s->violation[0];
    info->constraints_met = s->violation[0] <= 1e-3;
    info->stationarity = 0.0625;
    info->complementarity = 0.125;
    y_out[0] = y0 ? y0[0] + 1.0 : 0.5;
    memcpy(z_out, z, sizeof z);
    if (p[0] != 777.0) {
        memcpy(s->last, z, sizeof z);
        s->solves++;
    }
    return MPC_OK;
}
