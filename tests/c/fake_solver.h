/*
 * fake_solver.h - a closed-form stand-in for a generated solver, to test
 * the protocols and the server without the real solver.
 *
 * nz = 4, np = 3, ny = 1, nu = 2. The "solution" is
 *   z = clamp((p0, p1, p2, p0 + p1), -10, 10)
 * and cost = ||z - z_start||^2, where z_start is the initial guess when
 * given and the previous solution otherwise (the warm start), so a client
 * can tell which start was used. Special parameters:
 *   p0 == 999  -> the solve returns MPC_ERR_SETTINGS
 *   p0 == 777  -> the solve "succeeds" with a NaN in z (must become error 2000)
 *   p1 > 100   -> status MPC_NOT_CONVERGED_ITERATIONS
 */
#ifndef FAKE_SOLVER_H
#define FAKE_SOLVER_H

#include "mpc_types.h"

#define FAKE_NZ 4  /* decision variables */
#define FAKE_NP 3  /* parameters */
#define FAKE_NY 1  /* multipliers */
#define FAKE_NU 2  /* inputs per stage */

/* State of the fake solver. */
typedef struct {
    double last[FAKE_NZ];  /* previous solution (the warm start) */
    long solves;           /* successful solves so far */
    double violation[1];   /* group "box": how far p0 .. p2 lie outside [-10, 10] */
} fake_solver;

/* Reset s and fill view so that it serves s. */
void fake_solver_init(fake_solver *s, mpc_solver_view *view);
/* The view's reset: the warm start goes back to zeros. */
void fake_solver_reset(void *solver);

/* The solve function of the view. */
int fake_solver_solve(void *solver, const double *p, const double *z0, const double *y0,
                      const double *q0, double *z_out, double *y_out, mpc_info *info);

#endif
