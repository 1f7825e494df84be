/*
 * mpc_solver.h - the generic part of a generated solver: its entry points
 * (init, solve, assess, evaluate ...) over a descriptor of the problem's
 * static tables and functions and the solver's caller-owned memory.
 *
 * A generated <name>_solver.c keeps what depends on the problem (the tables
 * of z's box and guess, the forward and adjoint sweeps over its kernels, the
 * projection, the violation measure, the fallback plan) and hands them over
 * as an mpc_solver_desc; its <name>_solve and the others call the functions
 * below with an mpc_solver_mem of pointers into its <name>_solver struct.
 * No allocation and no state of its own: everything lives in that memory.
 */
#ifndef MPC_SOLVER_H
#define MPC_SOLVER_H

#include "mpc_namespace.h" /* first: the prefixed names of the runtime's symbols */

#include "mpc_types.h"
#include "panoc.h"

#ifdef __cplusplus
extern "C" {
#endif

/* What a generated solver's problem is: sizes, static tables and functions (one per solver, const). */
typedef struct {
    int nz;                      /* decision variables */
    int nh;                      /* constraint entries */
    int np;                      /* parameters */
    int nu;                      /* inputs per stage (the warm start shifts z by nu) */
    int ngroups;                 /* constraint groups (at least 1) */
    int guard_group;             /* the group the safety guard checks (-1: none) */
    long work_doubles;           /* doubles of the PANOC workspace */
    const double *guess;         /* the cold-start z (nz) */
    const double *p_lo, *p_hi;   /* the range each entry of p must lie in (np; NULL: any finite value) */
    const char *const *p_names;  /* how messages name each entry of p (np) */
    /* the problem's oracle for mpc_solve (its ctx is set by mpc_solver_init) */
    mpc_problem problem;
    /* p into the evaluation scratch (subnormals flushed) and the quantities of p alone */
    int (*set_parameter)(void *ctx, const double *p);
    /* the fallback plan at the current p (always finite, in Z) */
    void (*fallback_plan)(void *ctx, double *z);
    /* each group's largest violation at z (h: h(z), or NULL to compute it with J(z) into *cost), ||G(z)|| */
    int (*measure)(void *ctx, const double *z, const double *h, double *gv, double *cost, double *gnorm);
    /* J(z) and h(z) with every constraint set evaluated */
    int (*evaluate)(void *ctx, const double *z, double *cost, double *h);
} mpc_solver_desc;

/* The scalar state of a solver (inside the generated struct). */
typedef struct {
    int use_group_settings;  /* 1: the per-group arrays apply */
    int has_solution;        /* z holds a solution */
    int warm_start;          /* start without z0: an mpc_warm_start (0: shift) */
    int guard_enabled;       /* 1: the safety guard checks unconverged plans */
    double guard_tolerance;  /* largest violation of the guarded group tolerated */
} mpc_solver_state;

/* A solver's memory: pointers into a generated <name>_solver (its sizes are the descriptor's). */
typedef struct {
    const mpc_solver_desc *desc;
    void *ctx;                    /* the evaluation scratch the descriptor's functions take */
    mpc_solver_state *state;
    mpc_settings *settings;
    mpc_problem *problem;         /* the oracle handed to mpc_solve (desc->problem with ctx) */
    double *work;                 /* PANOC workspace (desc->work_doubles) */
    double *z, *zwork;            /* the last solution (the warm start); the solve in progress (nz) */
    double *y, *ywork;            /* multipliers of the last solve; in progress (max(1, nh)) */
    double *group_norms, *group_penalties, *group_violations; /* per group, of the last solve */
    double *group_scale, *group_factor, *group_tolerance;     /* per group, the schedules */
    double *guard_gv;             /* 2 ngroups: the guard's scratch */
} mpc_solver_mem;

/* m NULL (a NULL solver): the functions below return MPC_ERR_NULL_ARGUMENT (reset does nothing). */

/* After the generated init set the settings and the guard's defaults: per-group arrays, the oracle,
   the cold start. Returns MPC_OK, or MPC_ERR_WORKSPACE when the workspace is too short. */
int mpc_solver_init(const mpc_solver_mem *m);
/* Forget the warm start and the multipliers. */
void mpc_solver_reset(const mpc_solver_mem *m);
/* <name>_solve (see the generated header). */
int mpc_solver_solve(const mpc_solver_mem *m, const double *p, const double *z0, const double *y0,
                     const double *q0, double *z_out, double *y_out, mpc_info *info);
/* <name>_assess: each group's largest violation of plan z at p, J(z), ||G(z)||, whether all are met. */
int mpc_solver_assess(const mpc_solver_mem *m, const double *p, const double *z, double *group_violation,
                      double *cost, double *gnorm, int *met);
/* <name>_evaluate: J(z) and h(z) at p. */
int mpc_solver_evaluate(const mpc_solver_mem *m, const double *p, const double *z, double *cost, double *h);
/* <name>_evaluate_grad: J(z) + q ||G(z)||^2 and its gradient at p. */
int mpc_solver_evaluate_grad(const mpc_solver_mem *m, const double *p, const double *z, double q, double *psi,
                             double *grad);
/* <name>_direction_at: the problem's direction at z for penalty q and step gamma (z - d the step). */
int mpc_solver_direction_at(const mpc_solver_mem *m, const double *p, const double *z, double q, double gamma,
                            double *d);
/* <name>_set_warm_start: MPC_OK, or MPC_ERR_SETTINGS for a mode that is not an mpc_warm_start. */
int mpc_solver_set_warm_start(mpc_solver_state *st, int mode);
/* <name>_set_guard: on (1) or off (0); a tolerance that is not finite and >= 0 is ignored. */
void mpc_solver_set_guard(mpc_solver_state *st, int enabled, double tolerance);
/* How messages name entry i of p; "" out of range. */
const char *mpc_solver_parameter_name(const mpc_solver_desc *d, int i);

#ifdef __cplusplus
}
#endif
#endif /* MPC_SOLVER_H */
