/*
 * panoc.h - PANOC with L-BFGS directions inside a quadratic-penalty (or
 * augmented-Lagrangian-shifted) outer loop, over caller memory.
 *
 * The problem is   minimise  J(z) + sum_i w_i * pen_i(h_i(z) + s_i)   over z in a box,
 * with pen_i(v) = [v]+^2 for inequality entries (h_i <= 0) and v^2 for equality
 * entries (h_i = 0). The penalty loop sets the weights w (q per entry) and the
 * shifts s (zero for the pure penalty method). G_i = [h_i]+ or h_i is the
 * infeasibility whose Euclidean norm is reported as ||G||.
 *
 * No allocation: mpc_workspace_doubles() tells how many doubles a problem
 * needs, and the caller hands that memory to mpc_solve().
 */
#ifndef MPC_PANOC_H
#define MPC_PANOC_H

#include "mpc_namespace.h" /* first: the prefixed names of the runtime's symbols */

#include "mpc_types.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Status codes the problem oracle returns. */
#define MPC_EVAL_OK 0
#define MPC_EVAL_FAILED 1

/* The oracle a generated solver provides. */
typedef struct {
    void *ctx;                 /* generated context: parameter pointer, scratch */
    int nz;                    /* number of decision variables */
    int nh;                    /* number of constraint entries h */
    const double *lower;       /* box lower bounds (nz) */
    const double *upper;       /* box upper bounds (nz) */
    const unsigned char *is_eq;/* per entry: 1 equality (h = 0), 0 inequality (h <= 0) */
    const int *group;          /* per entry: penalty group index in [0, ngroups) */
    int ngroups;               /* number of constraint groups (at least 1 when nh > 0) */
    /*
     * J(z) (cost without penalty), the penalty term sum_i w_i pen_i(h_i + s_i)
     * and the raw constraint vector h(z). w == NULL: no penalty (pen = 0).
     */
    int (*value)(void *ctx, const double *z, const double *w, const double *s,
                 double *cost, double *pen, double *h);
    /*
     * The same and the gradient of J + sum_i w_i pen_i(h_i + s_i), in one
     * forward rollout and one backward sweep.
     */
    int (*value_grad)(void *ctx, const double *z, const double *w, const double *s,
                      double *cost, double *pen, double *h, double *grad);
    /*
     * Euclidean projection onto the feasible set Z of z, in place (NULL:
     * Z is the box lower/upper). Must be exact: PANOC relies on it.
     */
    void (*project)(void *ctx, double *z);
    /*
     * The largest violation per group at z, in the constraints' own units
     * (metres of penetration for obstacles, input units for rate limits,
     * the units of h for user constraints; 0 where met), ngroups values,
     * given h(z) already computed. NULL: max_i G_i per group. Returns
     * MPC_EVAL_OK or MPC_EVAL_FAILED.
     */
    int (*violation)(void *ctx, const double *z, const double *h, double *group_violation);
    /*
     * A second-order direction (NULL: none; used when settings.direction is
     * MPC_DIRECTION_GAUSS_NEWTON). At z, with h = h(z) and grad = grad psi(z)
     * as value_grad gave them and zbar = Pi(z - gamma grad), write d so that
     * z - d is the step: d_i = z_i - zbar_i where the projection moved entry i
     * (zbar_i != z_i - gamma grad_i), and for the other entries the minimiser
     * of a positive definite model of psi with those held, its Hessian
     * regularised by reg >= 0 times its scale (PANOC raises reg where the
     * steps fall short, Levenberg-Marquardt's way, and lowers it where they
     * are taken whole). Returns MPC_EVAL_OK, or MPC_EVAL_FAILED when there is
     * none (PANOC then takes its L-BFGS direction).
     */
    int (*direction)(void *ctx, const double *z, const double *w, const double *s, const double *h,
                     const double *grad, const double *zbar, double gamma, double reg, double *d);
} mpc_problem;

/* settings.direction */
#define MPC_DIRECTION_LBFGS 0
#define MPC_DIRECTION_GAUSS_NEWTON 1

/* Settings of one solve; defaults come from the generated header. */
typedef struct {
    double tolerance;              /* inner stop: ||R|| = ||z - Pi(z - gamma grad)|| / gamma below this
                                      (gamma ||R|| with scaled_residual) */
    double constraint_tolerance;   /* outer stop: every group's largest violation (own units) below this */
    double initial_penalty;        /* q of the first outer iteration */
    double penalty_factor;         /* q <- factor * q between outer iterations (> 1) */
    double sufficient_decrease;    /* keep a group's q when its violation fell below this fraction of the last (0: always grow) */
    int max_outer_iterations;      /* outer (penalty) iterations at most */
    int max_inner_iterations;      /* PANOC iterations per outer iteration at most */
    int lbfgs_memory;              /* L-BFGS pairs kept (workspace sized for the generated value) */
    double time_budget_ms;         /* wall-time budget of a solve (0 or less: none) */
    int use_multipliers;           /* 1: augmented Lagrangian shifts s = y/(2q); 0: pure penalty */
    const double *group_penalty_scale;   /* per group: initial penalty multiplier (NULL: all 1) */
    const double *group_factor;    /* per group: update factor (NULL: penalty_factor for all) */
    const double *group_tolerance; /* per group: violation tolerance in its units (NULL: constraint_tolerance) */
    int scaled_residual;           /* what the inner stop tests: 1 gamma ||R|| (as OpEn and the paper);
                                      0 ||R||, the fixed-point residual itself (gradient units, whatever
                                      gamma); 2 ||R|| / max(1, |psi|) (relative to the cost's scale) */
    int grow_all_groups;           /* 1: every q grows while any group is violated (one schedule, as the
                                      paper; ignored when group_tolerance is given); 0: only the violated
                                      groups' q grow */
    int auto_penalty;              /* 1: each group's first q from the start (Birgin-Martinez):
                                      clamp(5 max(1, |J(z0)|) / max(1, 0.5 ||G_g(z0)||^2), 1e-8, 1e8), times
                                      group_penalty_scale; a q0 given to the solve wins. 0: initial_penalty */
    int scale_constraints;         /* 1: each constraint entry scaled to a unit gradient at the start
                                      (c_i = 1 / ||grad h_i(z0)||_inf in [1e-6, 1e6]; nh more evaluations),
                                      its weight q c_i^2; results stay in the user's units. 0: none.
                                      | 2: the variables scaled, z = d z~ with d_i = max(1, |z0_i|), when
                                      Z is a box (project == NULL); the answer in the user's units */
    int direction;                 /* MPC_DIRECTION_LBFGS, or MPC_DIRECTION_GAUSS_NEWTON: the problem's
                                      direction callback first, L-BFGS where it fails */
} mpc_settings;

/* Doubles of workspace a problem with nz variables, nh entries, memory m needs. */
long mpc_workspace_doubles(int nz, int nh, int lbfgs_memory);

/*
 * Solve. z: in, the initial guess (projected onto Z first); out, the
 * solution, always finite when the return value is MPC_OK. y: multipliers
 * (nh, may be NULL; used and updated when use_multipliers is 1). q0: initial
 * penalty, overriding the setting when not NULL. group_norms: out, ||G|| per
 * group (ngroups, may be NULL). group_penalties: out, the penalty q each group
 * reached (ngroups, may be NULL). group_violations: out, each group's largest
 * violation in its own units (ngroups, may be NULL). work:
 * mpc_workspace_doubles(...) doubles. Returns an mpc_error; the way the
 * solve ended is info->status, and info->constraints_met says whether
 * every group is within its tolerance.
 */
int mpc_solve(const mpc_problem *prob, const mpc_settings *settings,
              double *z, double *y, const double *q0,
              double *work, long work_len, mpc_info *info, double *group_norms,
              double *group_penalties, double *group_violations);

/* Monotonic clock in milliseconds (for budgets and statistics). */
double mpc_now_ms(void);

#ifdef __cplusplus
}
#endif
#endif /* MPC_PANOC_H */
