/*
 * mpc_gauss_newton.h - the Gauss-Newton direction of a single-shooting OCP
 * (mpc_problem.direction, panoc.h) over a descriptor of per-stage kernel calls.
 *
 * At z, inputs the projection moved are held at their projected-gradient step;
 * for the others, the step minimises the model of psi whose stages are l_k and
 * the penalty's entries the model holds (those active at z, then those the step's
 * linearisation takes past their surface: up to MPC_GN_ROUNDS rounds), in
 * v = (x_k, u_k, u_{k-1}, x_{k+1}): gradient g_v + J' mu, Hessian H_v + J' D J
 * (D = 2 w on those entries, plus mu' h's
 * exact Hessian when the model asks for it: an NLP), taken to (x_k, u_k, u_{k-1})
 * by x_{k+1} = A x_k + B u_k; the Riccati recursion over the stages solves it
 * (mpc_riccati.h), with a regularisation that grows when a block is not
 * positive definite. The kernels come from codegen/directions.py; the
 * generated solver hands them over as the callbacks of an mpc_gn_model.
 *
 * The step's inputs (rollout): MPC_GN_ROLLOUT_LINEAR takes the recursion's open-loop
 * inputs u_k + du_k. MPC_GN_ROLLOUT_FEEDBACK takes them through the dynamics, as
 * differential dynamic programming does: u+_k = u_k + k_k + K_k (xi+_k - xi_k) with the
 * recursion's gains, clamped to the box, along x+_{k+1} = F(x+_k, u+_k), so that the step
 * answers the states the nonlinear rollout reaches (an open-loop step on unstable dynamics
 * drifts off its linearisation). Both agree where the dynamics are linear.
 *
 * No allocation: the caller hands MPC_GN_WORK_DOUBLES(...) doubles and nz bytes.
 */
#ifndef MPC_GAUSS_NEWTON_H
#define MPC_GAUSS_NEWTON_H

#include "mpc_namespace.h" /* first: the prefixed names of the runtime's symbols */

#include "mpc_riccati.h"

#ifdef __cplusplus
extern "C" {
#endif

/* One constraint set of a stage: entries offset .. offset + count - 1 of the stage's h. */
typedef struct {
    int offset;  /* first entry in the stage's h */
    int count;   /* entries */
    int eq;      /* 1 equalities (always active), 0 inequalities (active where h + s > 0) */
    int boxed;   /* 1: h may hold a placeholder where a bounding box skipped the set (the value callback gives it exactly) */
} mpc_gn_set;

/*
 * The stage models' kernels and dimensions. Each callback evaluates stage k's
 * kernel at x_k = x, u_k = z + k nu, u_{k-1} = z + (k - 1) nu (u_{-1} from the
 * parameters when k = 0) and returns 0, or nonzero when the kernel failed.
 * Matrices are dense and column-major, as CasADi writes them.
 */
#define MPC_GN_ROLLOUT_LINEAR 0   /* the step's inputs: the recursion's open-loop inputs */
#define MPC_GN_ROLLOUT_FEEDBACK 1 /* the step's inputs: through the dynamics with the recursion's gains */

typedef struct {
    int N;          /* stages */
    int nx;         /* states (0: an NLP, one stage) */
    int nu;         /* inputs per stage */
    int nxi;        /* the recursion's state: nx, plus nu when the stages read u_{k-1} */
    int nv;         /* 2 nx + 2 nu: v = (x, u, u_prev, x_next) */
    int exact;      /* 1: the constraint sets' mu' h Hessians too (the hess callback) */
    int rollout;    /* MPC_GN_ROLLOUT_LINEAR or MPC_GN_ROLLOUT_FEEDBACK (ignored when nx = 0) */
    int nh_stage;   /* constraint entries per stage */
    int nsets;      /* constraint sets */
    int max_set;    /* entries of the largest set (at least 1) */
    const mpc_gn_set *sets; /* nsets sets */
    const double *lower, *upper; /* the box of z (N nu) */
    /* x_next = F(x, u), A = dF/dx (nx x nx), B = dF/du (nx x nu); not called (may be NULL) when nx = 0
       (with MPC_GN_ROLLOUT_FEEDBACK, also along the step's rollout, x and z then the step's) */
    int (*dyn)(void *ctx, int k, const double *x, const double *z, double *x_next, double *A, double *B);
    /* gradient (nv) and Hessian (nv x nv) of l_k in v */
    int (*cost)(void *ctx, int k, const double *x, const double *z, const double *x_next, double *g, double *H);
    /* Jacobian of constraint set j in v (count x nv), where one of its entries is active (NULL: no sets) */
    int (*jac)(void *ctx, int j, int k, const double *x, const double *z, const double *x_next, double *J);
    /* Hessian of mu' h_j in v (nv x nv); called only when exact (else may be NULL) */
    int (*hess)(void *ctx, int j, int k, const double *x, const double *z, const double *x_next,
                const double *mu, double *H);
    /* gradient (nx) and Hessian (nx x nx) of the terminal cost; not called (may be NULL) when nx = 0 */
    int (*term)(void *ctx, const double *xN, double *g, double *H);
    /* the values h of constraint set j (count); called only for a boxed set */
    int (*value)(void *ctx, int j, int k, const double *x, const double *z, const double *x_next, double *h);
} mpc_gn_model;

/* Rounds of the model's entries at most: those active at z, then those the step's linearisation reaches */
#define MPC_GN_ROUNDS 4

/* Doubles of workspace mpc_gn_direction needs (a constant expression for constant arguments). */
#define MPC_GN_WORK_DOUBLES(N, nx, nu, nxi, nv, max_set, nh_stage) \
    (2L * ((N) + 1) * (nx) + 2L * (N) * (nxi) * (nxi) + 2L * (N) * (nxi) * (nu) + (long)(N) * (nu) * (nu) + \
     (long)(N) * (nxi) + (long)(N) * (nu) + (nxi) * (nxi) + (nxi) + 3L * (N) * (nu) + (long)(N) * (nx) * (nx) + \
     (long)(N) * (nx) * (nu) + (nv) + 2L * (nv) * (nv) + (long)(N) * (nv) * (1L + (nv)) + \
     (long)(N) * (nh_stage) * ((nv) + 2L) + 2L * (max_set) + (nv) * ((nx) + 2L * (nu)) + \
     ((nx) + 2L * (nu)) * ((nx) + 2L * (nu)) + (nx) + 2L * (nu) + (long)(N) * (nu) * ((nxi) + 1L) + \
     MPC_RICCATI_WORK_DOUBLES(N, nxi, nu))
long mpc_gn_work_doubles(const mpc_gn_model *m);

/*
 * The direction at z (mpc_problem.direction's contract, panoc.h): with h = h(z), the
 * weights w and shifts s of the penalty, grad = grad psi(z), zbar = Pi(z - gamma grad)
 * and PANOC's regularisation reg, write d (N nu) so that z - d is the step. x0: the
 * initial state (nx). work: mpc_gn_work_doubles(m) doubles; fixed: N nu bytes.
 * Returns 0 (MPC_EVAL_OK), or 1 (MPC_EVAL_FAILED) when a kernel failed or no
 * regularisation made the model positive definite.
 */
int mpc_gn_direction(const mpc_gn_model *m, void *ctx, const double *x0, const double *z, const double *w,
                     const double *s, const double *h, const double *grad, const double *zbar, double gamma,
                     double reg, double *d, double *work, long work_len, unsigned char *fixed);

#ifdef __cplusplus
}
#endif
#endif /* MPC_GAUSS_NEWTON_H */
