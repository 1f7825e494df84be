/*
 * mpc_riccati.c - the Riccati recursion of mpc_riccati.h.
 *
 * Backward, from P_N = Q_N, p_N = q_N: at stage k the model of the cost-to-go
 * in (x_k, u_k) has
 *   Qxx = Q + A'PA,  Qux = S + B'PA,  Quu = R + B'PB,  qx = q + A'p,  qu = r + B'p;
 * the free inputs F minimise it with the held ones C at their values:
 *   u_F = K_F x + k_F,  K_F = -Quu_FF^-1 Qux_F,  k_F = -Quu_FF^-1 (qu_F + Quu_FC u_C),
 * and u_C = u_C (K_C = 0). The cost-to-go of that policy u = K x + k is
 *   P = Qxx + K'Qux + Qux'K + K'Quu K,  p = qx + K'qu + Qux'k + K'Quu k
 * (the general form, exact for any K and k, so the held inputs need no
 * special case). Forward: x_0 = 0, u_k = K_k x_k + k_k, x_{k+1} = A x_k + B u_k.
 *
 * Matrices are column-major: M[i + j * rows].
 */
#include "mpc_riccati.h"

#include <math.h>
#include <stddef.h>
#include <string.h>

#define RICCATI_PIVOT_REL 1e-13 /* a pivot^2 below this times the largest diagonal entry fails */

long mpc_riccati_work_doubles(int N, int nx, int nu)
{
    if (N < 1 || nx < 0 || nu < 0) return 0;
    /* P, PA, Qxx, Pn (n^2); PB, Qux, Z (n m); Quu, L (m^2); X (m (n + 1));
       p, qx, pn, xi (n); qu, zk, idx (m); K (N m n), k (N m) */
    return MPC_RICCATI_WORK_DOUBLES(N, nx, nu);
}

/* C = X Y: X m x k, Y k x n, C m x n (column-major, leading dimensions the row counts). */
static void mul(double *C, const double *X, const double *Y, int m, int k, int n)
{
    int i, j, a;
    for (j = 0; j < n; ++j)
        for (i = 0; i < m; ++i) {
            double v = 0.0;
            for (a = 0; a < k; ++a) v += X[i + (size_t)a * m] * Y[a + (size_t)j * k];
            C[i + (size_t)j * m] = v;
        }
}

/* C = C0 + X' Y: X k x m, Y k x n, C and C0 m x n. */
static void add_tmul(double *C, const double *C0, const double *X, const double *Y, int m, int k, int n)
{
    int i, j, a;
    for (j = 0; j < n; ++j)
        for (i = 0; i < m; ++i) {
            double v = C0[i + (size_t)j * m];
            for (a = 0; a < k; ++a) v += X[a + (size_t)i * k] * Y[a + (size_t)j * k];
            C[i + (size_t)j * m] = v;
        }
}

int mpc_cholesky(double *M, int n, int ld)
{
    int i, j, l;
    double dmax = 0.0;
    for (i = 0; i < n; ++i) {
        double a = fabs(M[i + (size_t)i * ld]);
        if (!(a <= 1e300)) return 0; /* not finite */
        if (a > dmax) dmax = a;
    }
    for (j = 0; j < n; ++j) {
        double djj = M[j + (size_t)j * ld];
        for (l = 0; l < j; ++l) djj -= M[j + (size_t)l * ld] * M[j + (size_t)l * ld];
        if (!(djj > RICCATI_PIVOT_REL * dmax) || !(djj > 0.0) || !isfinite(djj)) return 0;
        djj = sqrt(djj);
        M[j + (size_t)j * ld] = djj;
        for (i = j + 1; i < n; ++i) {
            double v = M[i + (size_t)j * ld];
            for (l = 0; l < j; ++l) v -= M[i + (size_t)l * ld] * M[j + (size_t)l * ld];
            M[i + (size_t)j * ld] = v / djj;
        }
    }
    return 1;
}

void mpc_cholesky_solve(const double *L, int n, int ld, double *B, int nrhs, int ldb)
{
    int i, l, c;
    for (c = 0; c < nrhs; ++c) {
        double *b = B + (size_t)c * ldb;
        for (i = 0; i < n; ++i) { /* L y = b */
            double v = b[i];
            for (l = 0; l < i; ++l) v -= L[i + (size_t)l * ld] * b[l];
            b[i] = v / L[i + (size_t)i * ld];
        }
        for (i = n - 1; i >= 0; --i) { /* L' x = y */
            double v = b[i];
            for (l = i + 1; l < n; ++l) v -= L[l + (size_t)i * ld] * b[l];
            b[i] = v / L[i + (size_t)i * ld];
        }
    }
}

void mpc_riccati_gains(const double *work, int N, int nx, int nu, const double **K, const double **k)
{
    /* the solve's carving: K and k follow the per-stage scratch */
    const double *at = work + 4L * nx * nx + 3L * nx * nu + 2L * nu * nu + (long)nu * (nx + 1) + 4L * nx + 3L * nu;
    *K = at;
    *k = at + (long)N * nu * nx;
}

int mpc_riccati_solve(const mpc_riccati_data *d, double reg, double *u, double *x,
                      double *work, long work_len)
{
    int N, nx, nu, k, i, j, a;
    double *P, *PA, *Qxx, *Pn, *PB, *Qux, *Z, *Quu, *L, *X, *p, *qx, *pn, *xi, *qu, *zk, *idx, *Kall, *kall;
    if (!d || !u || !work) return MPC_RICCATI_BAD_ARGUMENT;
    N = d->N;
    nx = d->nx;
    nu = d->nu;
    if (N < 1 || nx < 0 || nu < 0 || work_len < mpc_riccati_work_doubles(N, nx, nu) || !(reg >= 0.0))
        return MPC_RICCATI_BAD_ARGUMENT;
    if (nx > 0 && (!d->A || !d->B || !d->Q || !d->S || !d->q || !d->QN || !d->qN)) return MPC_RICCATI_BAD_ARGUMENT;
    if (nu > 0 && (!d->R || !d->r)) return MPC_RICCATI_BAD_ARGUMENT;
    if (d->fixed && !d->ufix) return MPC_RICCATI_BAD_ARGUMENT;
    {
        double *w = work;
        size_t n2 = (size_t)nx * nx, nm = (size_t)nx * nu, m2 = (size_t)nu * nu;
        P = w; w += n2;
        PA = w; w += n2;
        Qxx = w; w += n2;
        Pn = w; w += n2;
        PB = w; w += nm;
        Qux = w; w += nm;
        Z = w; w += nm;
        Quu = w; w += m2;
        L = w; w += m2;
        X = w; w += (size_t)nu * (nx + 1);
        p = w; w += nx;
        qx = w; w += nx;
        pn = w; w += nx;
        xi = w; w += nx;
        qu = w; w += nu;
        zk = w; w += nu;
        idx = w; w += nu;
        Kall = w; w += (size_t)N * nm;
        kall = w;
    }
    if (nx > 0) {
        memcpy(P, d->QN, sizeof(double) * (size_t)nx * nx);
        memcpy(p, d->qN, sizeof(double) * (size_t)nx);
    }
    for (k = N - 1; k >= 0; --k) {
        const double *A = d->A ? d->A + (size_t)k * nx * nx : NULL;
        const double *B = d->B ? d->B + (size_t)k * nx * nu : NULL;
        const double *Q = d->Q ? d->Q + (size_t)k * nx * nx : NULL;
        const double *S = d->S ? d->S + (size_t)k * nu * nx : NULL;
        const double *R = d->R + (size_t)k * nu * nu;
        const double *q = d->q ? d->q + (size_t)k * nx : NULL;
        const double *r = d->r + (size_t)k * nu;
        const unsigned char *fx = d->fixed ? d->fixed + (size_t)k * nu : NULL;
        const double *uf = d->ufix ? d->ufix + (size_t)k * nu : NULL;
        double *K = Kall + (size_t)k * nu * nx, *kk = kall + (size_t)k * nu;
        int nf = 0;
        /* PA = P A, PB = P B; Qxx = Q + A'PA, Qux = S + B'PA, Quu = R + B'PB, qx = q + A'p, qu = r + B'p */
        mul(PA, P, A, nx, nx, nx);
        mul(PB, P, B, nx, nx, nu);
        add_tmul(Qxx, Q, A, PA, nx, nx, nx);
        add_tmul(Qux, S, B, PA, nu, nx, nx);
        add_tmul(Quu, R, B, PB, nu, nx, nu);
        add_tmul(qx, q, A, p, nx, nx, 1);
        add_tmul(qu, r, B, p, nu, nx, 1);
        /* the free inputs: Quu_FF + reg I factored; X = [Qux_F, qu_F + Quu_FC u_C] */
        for (i = 0; i < nu; ++i)
            if (!fx || !fx[i]) {
                idx[nf++] = (double)i;
                Quu[i + (size_t)i * nu] += reg; /* as reg added to R_k on the free inputs */
            }
        for (j = 0; j < nf; ++j) {
            int cj = (int)idx[j];
            for (i = 0; i < nf; ++i) L[i + (size_t)j * nu] = Quu[(int)idx[i] + (size_t)cj * nu];
        }
        if (nf > 0 && !mpc_cholesky(L, nf, nu)) return MPC_RICCATI_NOT_PD;
        for (i = 0; i < nf; ++i) {
            int ri = (int)idx[i];
            double v = qu[ri];
            for (j = 0; j < nx; ++j) X[i + (size_t)j * nu] = Qux[ri + (size_t)j * nu];
            if (fx)
                for (a = 0; a < nu; ++a)
                    if (fx[a]) v += Quu[ri + (size_t)a * nu] * uf[a];
            X[i + (size_t)nx * nu] = v;
        }
        if (nf > 0) mpc_cholesky_solve(L, nf, nu, X, nx + 1, nu);
        /* K, k: free rows from X, held rows K = 0, k = u_C */
        for (i = 0; i < nu; ++i) {
            if (fx && fx[i]) {
                for (j = 0; j < nx; ++j) K[i + (size_t)j * nu] = 0.0;
                kk[i] = uf[i];
            }
        }
        for (i = 0; i < nf; ++i) {
            int ri = (int)idx[i];
            for (j = 0; j < nx; ++j) K[ri + (size_t)j * nu] = -X[i + (size_t)j * nu];
            kk[ri] = -X[i + (size_t)nx * nu];
        }
        for (i = 0; i < nu; ++i)
            if (!isfinite(kk[i])) return MPC_RICCATI_NOT_PD;
        if (nx == 0) continue;
        /* Z = Quu K, zk = Quu k */
        mul(Z, Quu, K, nu, nu, nx);
        mul(zk, Quu, kk, nu, nu, 1);
        /* P = Qxx + K'Qux + Qux'K + K'Z (symmetrised), p = qx + K'qu + Qux'k + K'zk */
        for (j = 0; j < nx; ++j)
            for (i = 0; i < nx; ++i) {
                double v = Qxx[i + (size_t)j * nx];
                for (a = 0; a < nu; ++a)
                    v += K[a + (size_t)i * nu] * (Qux[a + (size_t)j * nu] + Z[a + (size_t)j * nu])
                       + Qux[a + (size_t)i * nu] * K[a + (size_t)j * nu];
                Pn[i + (size_t)j * nx] = v;
            }
        for (j = 0; j < nx; ++j)
            for (i = 0; i < nx; ++i)
                P[i + (size_t)j * nx] = 0.5 * (Pn[i + (size_t)j * nx] + Pn[j + (size_t)i * nx]);
        for (i = 0; i < nx; ++i) {
            double v = qx[i];
            for (a = 0; a < nu; ++a)
                v += K[a + (size_t)i * nu] * (qu[a] + zk[a]) + Qux[a + (size_t)i * nu] * kk[a];
            pn[i] = v;
        }
        for (i = 0; i < nx; ++i) {
            if (!isfinite(pn[i])) return MPC_RICCATI_NOT_PD;
            p[i] = pn[i];
        }
    }
    /* forward */
    for (i = 0; i < nx; ++i) xi[i] = 0.0;
    if (x)
        for (i = 0; i < nx; ++i) x[i] = 0.0;
    for (k = 0; k < N; ++k) {
        const double *A = d->A ? d->A + (size_t)k * nx * nx : NULL;
        const double *B = d->B ? d->B + (size_t)k * nx * nu : NULL;
        const double *K = Kall + (size_t)k * nu * nx, *kk = kall + (size_t)k * nu;
        double *uk = u + (size_t)k * nu;
        for (i = 0; i < nu; ++i) {
            double v = kk[i];
            for (j = 0; j < nx; ++j) v += K[i + (size_t)j * nu] * xi[j];
            uk[i] = v;
        }
        for (i = 0; i < nx; ++i) {
            double v = 0.0;
            for (j = 0; j < nx; ++j) v += A[i + (size_t)j * nx] * xi[j];
            for (j = 0; j < nu; ++j) v += B[i + (size_t)j * nx] * uk[j];
            pn[i] = v;
        }
        for (i = 0; i < nx; ++i) xi[i] = pn[i];
        if (x)
            for (i = 0; i < nx; ++i) x[(size_t)(k + 1) * nx + i] = xi[i];
    }
    for (i = 0; i < N * nu; ++i)
        if (!isfinite(u[i])) return MPC_RICCATI_NOT_PD;
    return MPC_RICCATI_OK;
}
