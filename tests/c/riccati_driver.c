/*
 * riccati_driver.c - runs mpc_riccati_solve on problems read from stdin, for
 * tests/test_riccati.py (which checks the answers against a dense solve).
 *
 * Input, repeated until end of file, all little-endian binary:
 *   int32 N, nx, nu; double reg; the blocks A, B, Q, S, R, q, r (N each),
 *   QN, qN; N * nu bytes of the fixed mask; N * nu doubles of held values.
 * Output per problem: int32 return code, then N * nu doubles u and
 *   (N + 1) * nx doubles x.
 * The arrays live on the heap of this driver only; the recursion itself
 * allocates nothing.
 */
#include "mpc_riccati.h"

#include <stdio.h>
#include <stdlib.h>

static int get(void *dst, size_t size, size_t n)
{
    return fread(dst, size, n, stdin) == n;
}

int main(void)
{
    for (;;) {
        int dims[3], N, nx, nu, rc;
        double reg;
        size_t nn, nm, mm, total;
        double *buf, *A, *B, *Q, *S, *R, *q, *r, *QN, *qN, *ufix, *u, *x, *work;
        unsigned char *fixed;
        mpc_riccati_data d;
        long wl;
        if (!get(dims, sizeof(int), 3)) return 0;
        N = dims[0];
        nx = dims[1];
        nu = dims[2];
        if (!get(&reg, sizeof(double), 1)) return 1;
        nn = (size_t)nx * nx;
        nm = (size_t)nx * nu;
        mm = (size_t)nu * nu;
        wl = mpc_riccati_work_doubles(N, nx, nu);
        total = N * (nn + nm + nn + nm + mm + nx + nu) + nn + nx + (size_t)N * nu * 2 + (N + 1) * (size_t)nx
              + (size_t)wl + 1;
        buf = malloc(sizeof(double) * total);
        fixed = malloc((size_t)N * nu + 1);
        if (!buf || !fixed) return 2;
        A = buf;
        B = A + N * nn;
        Q = B + N * nm;
        S = Q + N * nn;
        R = S + N * nm;
        q = R + N * mm;
        r = q + (size_t)N * nx;
        QN = r + (size_t)N * nu;
        qN = QN + nn;
        ufix = qN + nx;
        u = ufix + (size_t)N * nu;
        x = u + (size_t)N * nu;
        work = x + (size_t)(N + 1) * nx;
        if (!get(A, sizeof(double), N * nn) || !get(B, sizeof(double), N * nm) || !get(Q, sizeof(double), N * nn) ||
            !get(S, sizeof(double), N * nm) || !get(R, sizeof(double), N * mm) || !get(q, sizeof(double), (size_t)N * nx) ||
            !get(r, sizeof(double), (size_t)N * nu) || !get(QN, sizeof(double), nn) || !get(qN, sizeof(double), nx) ||
            !get(fixed, 1, (size_t)N * nu) || !get(ufix, sizeof(double), (size_t)N * nu))
            return 1;
        d.N = N;
        d.nx = nx;
        d.nu = nu;
        d.A = A;
        d.B = B;
        d.Q = Q;
        d.S = S;
        d.R = R;
        d.q = q;
        d.r = r;
        d.QN = QN;
        d.qN = qN;
        d.fixed = fixed;
        d.ufix = ufix;
        rc = mpc_riccati_solve(&d, reg, u, x, work, wl);
        fwrite(&rc, sizeof(int), 1, stdout);
        fwrite(u, sizeof(double), (size_t)N * nu, stdout);
        fwrite(x, sizeof(double), (size_t)(N + 1) * nx, stdout);
        fflush(stdout);
        free(buf);
        free(fixed);
    }
}
