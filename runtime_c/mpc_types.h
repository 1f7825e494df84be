/*
 * mpc_types.h - public types shared by the runtime, the generated solvers,
 * the server and the clients. C99, no allocation, no global state.
 */
#ifndef MPC_TYPES_H
#define MPC_TYPES_H

#include "mpc_namespace.h" /* first: the prefixed names of the runtime's symbols */

#ifdef __cplusplus
extern "C" {
#endif

/* Error code returned by every runtime call (0 means fine). */
typedef enum {
    MPC_OK = 0,                  /* the call did what was asked */
    MPC_ERR_NULL_ARGUMENT = -1,  /* a required pointer was NULL */
    MPC_ERR_WORKSPACE = -2,      /* the workspace is too small or not initialised */
    MPC_ERR_DIMENSION = -3,      /* a length does not match the solver's dimension */
    MPC_ERR_NOT_FINITE = -4,     /* an input holds NaN or Inf */
    MPC_ERR_SETTINGS = -5,       /* a setting is out of its valid range */
    MPC_ERR_PARAMETER_RANGE = -6 /* a parameter is outside the range its block declares */
} mpc_error;

/* How a solve ended (reported in mpc_info.status). */
typedef enum {
    MPC_CONVERGED = 0,               /* an approximate KKT point: stationarity, complementarity and every group met */
    MPC_NOT_CONVERGED_ITERATIONS = 1,/* inner or outer iteration limit reached */
    MPC_NOT_CONVERGED_OUT_OF_TIME = 2,/* time budget used up; best iterate returned */
    MPC_NOT_FINITE_INPUT = 3,        /* parameter or initial guess held NaN/Inf; nothing solved */
    MPC_NOT_FINITE_COMPUTATION = 4,  /* cost or gradient not finite even at the safe step */
    MPC_GUARD_PREVIOUS_PLAN = 5,     /* safety guard: solve unsafe, previous plan shifted returned */
    MPC_GUARD_FALLBACK = 6,          /* safety guard: no safe plan, the fallback input returned */
    MPC_NOT_CONVERGED_INFEASIBLE = 7,/* stationary for the violation itself: a constraint cannot be met from this start */
    MPC_NOT_CONVERGED_DIVERGED = 8   /* the iterates or the cost ran off (|z| > 1e15, J < -1e20): the problem looks
                                        unbounded from this start, or the penalty too weak; best finite iterate returned */
} mpc_status;

/*
 * Where a solve given no initial guess starts, once a previous solution
 * exists (before that, and after a reset, it starts from the fallback plan).
 */
typedef enum {
    MPC_WARM_SHIFT = 0,    /* the previous solution shifted by one stage: (u_1, ..., u_{N-1}, u_{N-1});
                              the default (a solver of one stage shifts to itself) */
    MPC_WARM_PREVIOUS = 1, /* the previous solution as it is */
    MPC_WARM_NONE = 2      /* the fallback plan, as after a reset (cold) */
} mpc_warm_start;

/* Statistics of one solve; field names follow OpEn's so its users feel at home. */
typedef struct {
    mpc_status status;              /* how the solve ended */
    int num_outer_iterations;       /* penalty (outer) iterations done */
    int num_inner_iterations;       /* PANOC iterations, summed over outer iterations */
    double last_problem_norm_fpr;   /* ||z - T(z)|| of the last inner problem (gamma-scaled, as OpEn) */
    double delta_y_norm_over_c;     /* ||y+ - y|| / c of the last outer iteration (0 without multipliers) */
    double f2_norm;                 /* ||G(z)||, Euclidean, at the solution */
    double cost;                    /* J(z): the cost without penalty terms, at the solution */
    double psi;                     /* J(z) + penalty terms at the final penalty */
    double penalty;                 /* penalty parameter q reached */
    double solve_time_ms;           /* wall time of the solve, monotonic clock */
    int num_gradient_evaluations;   /* cost+gradient evaluations */
    int num_cost_evaluations;       /* cost-only evaluations */
    double max_violation;           /* largest constraint violation, in the constraints' own units */
    int constraints_met;            /* 1: every group within its tolerance at the solution */
    int error_index;                /* on MPC_ERR_NOT_FINITE / _PARAMETER_RANGE: the offending index of p (-1: none) */
    double stationarity;            /* ||z - Pi_Z(z - grad_z L(z, y))||_inf at the solution, L = J + y'h with the
                                       returned multipliers (the penalty's own without them), in the cost's units */
    double complementarity;         /* max over inequalities of |min(y_i / (2 w_i), -h_i)| at the solution, in the
                                       constraints' units (w_i the entry's penalty weight; 0 without any) */
} mpc_info;

/* Short names of mpc_status, as they appear on the wire ("Converged", ...). */
const char *mpc_status_name(mpc_status status);
/* A plain sentence for an mpc_error. */
const char *mpc_error_message(mpc_error err);

/*
 * Solver-agnostic view of one generated solver, so the server and tools
 * need no generated types. The generated glue fills it in.
 */
typedef struct {
    const char *name;      /* solver name, e.g. "uav_nav" */
    int nz;                /* decision variables (stacked inputs) */
    int np;                /* parameters */
    int ny;                /* Lagrange multipliers accepted (0: pure penalty) */
    int nu;                /* inputs per stage (u_0 is the first nu entries of z) */
    void *solver;          /* the generated solver object */
    /*
     * Solve for parameter p. z0: initial guess (NULL: the solver's warm
     * start, the previous solution shifted by one stage unless set otherwise). y0: multipliers (NULL: default). q0: initial penalty
     * (NULL: the setting). On MPC_OK, z_out (nz) holds a finite solution and
     * info is filled; on an error nothing, including the warm start, changes.
     */
    int (*solve)(void *solver, const double *p, const double *z0,
                 const double *y0, const double *q0,
                 double *z_out, double *y_out, mpc_info *info);
    double *time_budget_ms; /* the solver's time budget setting (NULL: not adjustable) */
    int ngroups;                     /* constraint groups */
    const char *const *group_names;  /* their names (ngroups) */
    const double *group_violations;  /* after a solve: each group's largest violation, own units */
    const char *(*parameter_name)(int index); /* how messages name entry index of p (may be NULL) */
    /*
     * Forget the warm start (NULL: not available): the next solve without
     * an initial guess starts as the very first one did, and no earlier
     * plan is kept for the safety guard.
     */
    void (*reset)(void *solver);
} mpc_solver_view;

#ifdef __cplusplus
}
#endif
#endif /* MPC_TYPES_H */
