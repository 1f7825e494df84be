/*
 * mpc_riccati.h - the Gauss-Newton step of a single-shooting OCP by a Riccati
 * recursion over the stages, with some inputs held at given values.
 *
 * The problem (all matrices dense, column-major, as CasADi writes them):
 *
 *   minimise  sum_{k<N} [ 1/2 x_k' Q_k x_k + u_k' S_k x_k + 1/2 u_k' R_k u_k + q_k' x_k + r_k' u_k ]
 *             + 1/2 x_N' Q_N x_N + q_N' x_N
 *   subject to x_0 = 0,  x_{k+1} = A_k x_k + B_k u_k,
 *              u_{k,i} = ufix_{k,i} where fixed_{k,i} is 1.
 *
 * x_k has nx entries (nx may be 0: one stage, a dense Newton step), u_k nu.
 * The other inputs are free; for them R_k + B_k' P_{k+1} B_k restricted to the
 * free entries (plus reg times the identity) must be positive definite: it is
 * factored by Cholesky, and a pivot that is not positive, not finite, or whose
 * square is below 1e-13 times the largest diagonal entry of the matrix fails the
 * step (MPC_RICCATI_NOT_PD), so that the caller falls back to another direction.
 *
 * No allocation: the caller hands mpc_riccati_work_doubles(N, nx, nu) doubles.
 */
#ifndef MPC_RICCATI_H
#define MPC_RICCATI_H

#include "mpc_namespace.h" /* first: the prefixed names of the runtime's symbols */

#ifdef __cplusplus
extern "C" {
#endif

#define MPC_RICCATI_OK 0
#define MPC_RICCATI_NOT_PD 1        /* a free block was not positive definite (or not finite) */
#define MPC_RICCATI_BAD_ARGUMENT 2  /* a dimension or pointer is wrong, or the workspace too short */

/* The stage data of one recursion (pointers to N blocks laid end to end). */
typedef struct {
    int N, nx, nu;
    const double *A;      /* N blocks of nx x nx */
    const double *B;      /* N blocks of nx x nu */
    const double *Q;      /* N blocks of nx x nx, symmetric */
    const double *S;      /* N blocks of nu x nx */
    const double *R;      /* N blocks of nu x nu, symmetric */
    const double *q;      /* N blocks of nx */
    const double *r;      /* N blocks of nu */
    const double *QN;     /* nx x nx, symmetric */
    const double *qN;     /* nx */
    const unsigned char *fixed; /* N x nu: 1 where u_{k,i} is held at ufix (NULL: all free) */
    const double *ufix;   /* N x nu: the held values (read where fixed) */
} mpc_riccati_data;

/* Doubles of workspace the recursion needs (a constant expression for constant arguments). */
#define MPC_RICCATI_WORK_DOUBLES(N, nx, nu) \
    (4L * (nx) * (nx) + 3L * (nx) * (nu) + 2L * (nu) * (nu) + (nu) * ((nx) + 1L) + 4L * (nx) + 3L * (nu) + \
     (long)(N) * (nu) * (nx) + (long)(N) * (nu) + 1L)
long mpc_riccati_work_doubles(int N, int nx, int nu);

/*
 * Solve; u (N x nu) receives the inputs, x (may be NULL, (N + 1) x nx) the
 * states. reg >= 0 is added to R_k's diagonal on the free inputs (the dense
 * problem's Hessian plus reg times the identity there). Returns MPC_RICCATI_OK or a failure code (u then undefined).
 */
int mpc_riccati_solve(const mpc_riccati_data *d, double reg, double *u, double *x,
                      double *work, long work_len);

/*
 * After mpc_riccati_solve returned MPC_RICCATI_OK with this workspace: each stage's
 * feedback K_k (nu x nx, column-major) and feedforward k_k (nu), u_k = k_k + K_k x_k
 * (held inputs: K_k's row 0, k_k the held value). *K: N blocks of nu x nx; *k: N blocks of nu.
 */
void mpc_riccati_gains(const double *work, int N, int nx, int nu, const double **K, const double **k);

/*
 * Cholesky factorisation in place of the n x n symmetric matrix M (lower
 * triangle, column-major, leading dimension ld), with the pivot test above.
 * Returns 1 when it succeeded.
 */
int mpc_cholesky(double *M, int n, int ld);

/* Solve L L' X = B in place for nrhs columns of B (leading dimension ldb). */
void mpc_cholesky_solve(const double *L, int n, int ld, double *B, int nrhs, int ldb);

#ifdef __cplusplus
}
#endif
#endif /* MPC_RICCATI_H */
