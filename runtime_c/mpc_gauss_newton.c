/*
 * mpc_gauss_newton.c - the Gauss-Newton direction over per-stage kernel calls
 * (mpc_gauss_newton.h): the stage models, the chain rule through the dynamics,
 * the Riccati recursion and its clamped rounds.
 */
#include "mpc_gauss_newton.h"

#include "panoc.h"

#include <math.h>

#include <string.h>

/* The workspace, carved in this order. */
typedef struct {
    double *xs;       /* the rollout at the iterate, (N + 1) nx */
    double *A, *B;    /* per stage: the recursion's A_k (nxi x nxi), B_k (nxi x nu) */
    double *Q, *S, *R; /* Q_k (nxi x nxi), S_k (nu x nxi), R_k (nu x nu) */
    double *q, *r;    /* q_k (nxi), r_k (nu) */
    double *QN, *qN;  /* terminal Q_N, q_N */
    double *ufix;     /* the held inputs' steps (N nu) */
    double *du, *dw;  /* the step; the step of a clamped round */
    double *Ad, *Bd;  /* per stage: dF/dx (nx x nx), dF/du (nx x nu) */
    double *gv, *Hv;  /* the model's gradient and Hessian of one stage in (x, u, u_prev, x_next) */
    double *Hc;       /* one constraint set's mu' h Hessian */
    double *gv0, *Hv0; /* per stage: l_k's gradient and Hessian in v */
    double *Jh;       /* per stage: each constraint set's Jacobian (count x nv), stage-major as h */
    double *hx;       /* h at the iterate, exact also where a bounding box skipped a set */
    double *act;      /* per entry: 1 where the model holds its penalty term (inequalities) */
    double *dx;       /* the step's rollout through the linearised dynamics, (N + 1) nx */
    double *Dw, *mu;  /* one set's entries' Gauss-Newton weights 2 w and penalty slopes mu (held) */
    double *HT;       /* H12 M above H22 M (the chain rule's products) */
    double *Hs, *gs;  /* T' Hv T, T' gv */
    double *Kc, *kc;  /* the kept step's feedback and feedforward gains (N nu nxi, N nu) */
    double *rwork;    /* the recursion's workspace */
    long rwork_len;
} gn_mem;

long mpc_gn_work_doubles(const mpc_gn_model *m)
{
    return MPC_GN_WORK_DOUBLES(m->N, m->nx, m->nu, m->nxi, m->nv, m->max_set, m->nh_stage);
}

static double *take(double **at, long n)
{
    double *p = *at;
    *at += n;
    return p;
}

static void carve(const mpc_gn_model *m, double *work, gn_mem *G)
{
    const long N = m->N, nx = m->nx, nu = m->nu, nxi = m->nxi, nv = m->nv, ns = m->nx + 2 * m->nu;
    double *at = work;
    G->xs = take(&at, (N + 1) * nx);
    G->A = take(&at, N * nxi * nxi);
    G->B = take(&at, N * nxi * nu);
    G->Q = take(&at, N * nxi * nxi);
    G->S = take(&at, N * nu * nxi);
    G->R = take(&at, N * nu * nu);
    G->q = take(&at, N * nxi);
    G->r = take(&at, N * nu);
    G->QN = take(&at, nxi * nxi);
    G->qN = take(&at, nxi);
    G->ufix = take(&at, N * nu);
    G->du = take(&at, N * nu);
    G->dw = take(&at, N * nu);
    G->Ad = take(&at, N * nx * nx);
    G->Bd = take(&at, N * nx * nu);
    G->gv = take(&at, nv);
    G->Hv = take(&at, nv * nv);
    G->Hc = take(&at, nv * nv);
    G->gv0 = take(&at, N * nv);
    G->Hv0 = take(&at, N * nv * nv);
    G->Jh = take(&at, N * m->nh_stage * nv);
    G->hx = take(&at, N * m->nh_stage);
    G->act = take(&at, N * m->nh_stage);
    G->dx = take(&at, (N + 1) * nx);
    G->Dw = take(&at, m->max_set);
    G->mu = take(&at, m->max_set);
    G->HT = take(&at, nv * ns);
    G->Hs = take(&at, ns * ns);
    G->gs = take(&at, ns);
    G->Kc = take(&at, N * nu * nxi);
    G->kc = take(&at, N * nu);
    G->rwork_len = MPC_RICCATI_WORK_DOUBLES(N, nxi, nu);
    G->rwork = take(&at, G->rwork_len);
}

/*
 * Constraint set j's entries the model holds at stage k (equalities always; inequalities where
 * act): mu = 2 w (h + s), D = 2 w; the penalty adds J' mu to the stage's gradient and J' D J to
 * its Hessian (plus mu' h's Hessian when exact), J the set's stored Jacobian.
 */
static int add_set(const mpc_gn_model *m, void *ctx, gn_mem *G, int j, int k, const double *x, const double *z,
                   const double *wk, const double *sk)
{
    const double *hk = G->hx + (long)k * m->nh_stage;
    const mpc_gn_set *c = &m->sets[j];
    const int nv = m->nv, n = c->count;
    const double *J = G->Jh + ((long)k * m->nh_stage + c->offset) * nv;
    const double *ak = G->act + (long)k * m->nh_stage + c->offset;
    int active = 0, a, b, i;
    for (i = 0; i < n; ++i) {
        const double v = hk[c->offset + i] + sk[c->offset + i];
        if (!c->eq && !(ak[i] > 0.0)) {
            G->mu[i] = G->Dw[i] = 0.0;
            continue;
        }
        G->mu[i] = 2.0 * wk[c->offset + i] * v;
        G->Dw[i] = 2.0 * wk[c->offset + i];
        active = 1;
    }
    if (!active) return MPC_EVAL_OK;
    for (a = 0; a < nv; ++a) {
        const double *Ja = J + a * n;
        double t = 0.0;
        for (i = 0; i < n; ++i) t += Ja[i] * G->mu[i];
        G->gv[a] += t;
        for (b = 0; b <= a; ++b) {
            const double *Jb = J + b * n;
            double hab = 0.0;
            for (i = 0; i < n; ++i) hab += Ja[i] * G->Dw[i] * Jb[i];
            G->Hv[a + b * nv] += hab;
            if (b != a) G->Hv[b + a * nv] += hab;
        }
    }
    if (m->exact) {
        if (m->hess(ctx, j, k, x, z, G->xs + (k + 1) * m->nx, G->mu, G->Hc)) return MPC_EVAL_FAILED;
        for (i = 0; i < nv * nv; ++i) G->Hv[i] += G->Hc[i];
    }
    return MPC_EVAL_OK;
}

/* Column j of M = [A B 0] (x_next = M (x, u, u_prev)); NULL past x and u. */
static const double *m_column(const mpc_gn_model *m, const double *Ad, const double *Bd, int j)
{
    if (j < m->nx) return Ad + j * m->nx;
    return j < m->nx + m->nu ? Bd + (j - m->nx) * m->nx : NULL;
}

/*
 * Hs = T' Hv T, gs = T' gv with T = [I; M], M = [A B 0] (x_next = M (x, u, u_prev)):
 * Hs = H11 + H12 M + (H12 M)' + M' H22 M, gs = g1 + M' g2; M's columns past x and u are zero.
 */
static void chain_rule(const mpc_gn_model *m, gn_mem *G, const double *Ad, const double *Bd)
{
    const int nx = m->nx, nu = m->nu, nv = m->nv, ns = nx + 2 * nu;
    int i, j, a;
    if (nx) {
        for (j = 0; j < nx + nu; ++j) {
            const double *Mj = j < nx ? Ad + j * nx : Bd + (j - nx) * nx;
            for (i = 0; i < ns; ++i) { /* HT = H12 M (column j) */
                double t = 0.0;
                for (a = 0; a < nx; ++a) t += G->Hv[i + (ns + a) * nv] * Mj[a];
                G->HT[i + j * nv] = t;
            }
            for (i = 0; i < nx; ++i) { /* W = H22 M (column j), below HT's rows */
                double t = 0.0;
                for (a = 0; a < nx; ++a) t += G->Hv[ns + i + (ns + a) * nv] * Mj[a];
                G->HT[ns + i + j * nv] = t;
            }
        }
    }
    for (j = 0; j < ns; ++j) {
        if (nx) {
            const double *Mj = m_column(m, Ad, Bd, j);
            double t = G->gv[j];
            if (Mj)
                for (a = 0; a < nx; ++a) t += Mj[a] * G->gv[ns + a];
            G->gs[j] = t;
            for (i = 0; i <= j; ++i) {
                const double *Mi = m_column(m, Ad, Bd, i);
                double v = G->Hv[i + j * nv];
                if (Mj) v += G->HT[i + j * nv];
                if (Mi) v += G->HT[j + i * nv];
                if (Mi && Mj)
                    for (a = 0; a < nx; ++a) v += Mi[a] * G->HT[ns + a + j * nv];
                G->Hs[i + j * ns] = v;
                G->Hs[j + i * ns] = v;
            }
        } else {
            G->gs[j] = G->gv[j];
            for (i = 0; i < ns; ++i) G->Hs[i + j * ns] = G->Hv[i + j * nv];
        }
    }
}

/* The recursion's stage k: state (x_k, u_{k-1} when nxi > nx), input u_k; returns |R_k|'s largest diagonal. */
static double stage_blocks(const mpc_gn_model *m, gn_mem *G, int k, double dmax)
{
    const int nx = m->nx, nu = m->nu, nxi = m->nxi, ns = nx + 2 * nu, ldx = nx > 0 ? nx : 1;
    const double *Ad = G->Ad + (long)k * nx * nx, *Bd = G->Bd + (long)k * nx * nu;
    double *Ak = G->A + k * nxi * nxi, *Bk = G->B + k * nxi * nu;
    double *Qk = G->Q + k * nxi * nxi, *Sk = G->S + k * nu * nxi;
    double *Rk = G->R + k * nu * nu, *qk = G->q + k * nxi, *rk = G->r + k * nu;
    int i, j;
    for (j = 0; j < nxi; ++j) {
        const int cj = j < nx ? j : nx + nu + j - nx;
        for (i = 0; i < nxi; ++i) {
            const int ci = i < nx ? i : nx + nu + i - nx;
            Qk[i + j * nxi] = G->Hs[ci + cj * ns];
            Ak[i + j * nxi] = (i < nx && j < nx) ? Ad[i + j * ldx] : 0.0;
        }
        for (i = 0; i < nu; ++i) Sk[i + j * nu] = G->Hs[nx + i + cj * ns];
        qk[j] = G->gs[cj];
    }
    for (j = 0; j < nu; ++j)
        for (i = 0; i < nxi; ++i)
            Bk[i + j * nxi] = i < nx ? Bd[i + j * ldx] : (i - nx == j ? 1.0 : 0.0);
    for (j = 0; j < nu; ++j) {
        for (i = 0; i < nu; ++i) Rk[i + j * nu] = G->Hs[nx + i + (nx + j) * ns];
        rk[j] = G->gs[nx + j];
        if (fabs(Rk[j + j * nu]) > dmax) dmax = fabs(Rk[j + j * nu]);
    }
    return dmax;
}

/* Stage k's kernels at the iterate, kept for the rounds: the dynamics and their Jacobians, l_k's
   gradient and Hessian, every constraint set's Jacobian and (boxed sets) exact values. */
static int stage_eval(const mpc_gn_model *m, void *ctx, gn_mem *G, int k, const double *z, const double *h)
{
    const long nh = m->nh_stage, nv = m->nv;
    const double *x = G->xs + k * m->nx, *xn = G->xs + (k + 1) * m->nx;
    int j;
    if (m->nx && m->dyn(ctx, k, x, z, G->xs + (k + 1) * m->nx, G->Ad + (long)k * m->nx * m->nx,
                        G->Bd + (long)k * m->nx * m->nu))
        return MPC_EVAL_FAILED;
    if (m->cost(ctx, k, x, z, xn, G->gv0 + k * nv, G->Hv0 + k * nv * nv)) return MPC_EVAL_FAILED;
    for (j = 0; j < m->nsets; ++j) {
        const mpc_gn_set *c = &m->sets[j];
        double *hx = G->hx + k * nh + c->offset;
        if (m->jac(ctx, j, k, x, z, xn, G->Jh + (k * nh + c->offset) * nv)) return MPC_EVAL_FAILED;
        if (c->boxed) {
            if (m->value(ctx, j, k, x, z, xn, hx)) return MPC_EVAL_FAILED;
        } else {
            memcpy(hx, h + k * nh + c->offset, sizeof(double) * (size_t)c->count);
        }
    }
    return MPC_EVAL_OK;
}

/* Stage k's model over the entries held (G->act), taken to the recursion's blocks. */
static int stage_model(const mpc_gn_model *m, void *ctx, gn_mem *G, int k, const double *z, const double *w,
                       const double *s)
{
    const long nh = m->nh_stage, nv = m->nv;
    const double *wk = w + k * nh, *sk = s + k * nh;
    const double *x = G->xs + k * m->nx;
    int j;
    memcpy(G->gv, G->gv0 + k * nv, sizeof(double) * (size_t)nv);
    memcpy(G->Hv, G->Hv0 + k * nv * nv, sizeof(double) * (size_t)(nv * nv));
    for (j = 0; j < m->nsets; ++j)
        if (add_set(m, ctx, G, j, k, x, z, wk, sk) != MPC_EVAL_OK) return MPC_EVAL_FAILED;
    chain_rule(m, G, G->Ad + (long)k * m->nx * m->nx, G->Bd + (long)k * m->nx * m->nu);
    return MPC_EVAL_OK;
}

/*
 * Which inequality entries the step du holds: those active at z, and those whose linearisation
 * h + s + J dv along the step's linearised rollout (dx_{k+1} = A dx_k + B du_k, dx_0 = 0) is
 * past zero. Updates G->act; returns how many entries changed.
 */
static int predict(const mpc_gn_model *m, gn_mem *G, const double *s, double *dv)
{
    const int N = m->N, nx = m->nx, nu = m->nu, nv = m->nv;
    const long nh = m->nh_stage;
    int k, i, j, a, changed = 0;
    if (nx) memset(G->dx, 0, sizeof(double) * (size_t)nx);
    for (k = 0; k < N; ++k) {
        const double *Ad = G->Ad + (long)k * nx * nx, *Bd = G->Bd + (long)k * nx * nu;
        double *xn = G->dx + (k + 1) * nx;
        memset(dv, 0, sizeof(double) * (size_t)nv);
        for (i = 0; i < nx; ++i) {
            double t = 0.0;
            for (a = 0; a < nx; ++a) t += Ad[i + a * nx] * G->dx[k * nx + a];
            for (a = 0; a < nu; ++a) t += Bd[i + a * nx] * G->du[k * nu + a];
            xn[i] = t;
        }
        memcpy(dv, G->dx + k * nx, sizeof(double) * (size_t)nx);
        memcpy(dv + nx, G->du + k * nu, sizeof(double) * (size_t)nu);
        if (k > 0) memcpy(dv + nx + nu, G->du + (k - 1) * nu, sizeof(double) * (size_t)nu);
        memcpy(dv + nx + 2 * nu, xn, sizeof(double) * (size_t)nx);
        for (j = 0; j < m->nsets; ++j) {
            const mpc_gn_set *c = &m->sets[j];
            const double *J = G->Jh + (k * nh + c->offset) * nv;
            if (c->eq) continue;
            for (i = 0; i < c->count; ++i) {
                const long at = k * nh + c->offset + i;
                const double v0 = G->hx[at] + s[at];
                double v = v0, on;
                for (a = 0; a < nv; ++a) v += J[i + a * c->count] * dv[a];
                on = (v0 > 0.0 || v > 0.0) ? 1.0 : 0.0;
                if (on != G->act[at]) {
                    G->act[at] = on;
                    ++changed;
                }
            }
        }
    }
    return changed;
}

/* The gains of the last successful recursion kept as those of the step in dout. */
static void keep_gains(const mpc_gn_model *m, gn_mem *G)
{
    const double *K, *kk;
    mpc_riccati_gains(G->rwork, m->N, m->nxi, m->nu, &K, &kk);
    memcpy(G->Kc, K, sizeof(double) * (size_t)m->N * m->nu * m->nxi);
    memcpy(G->kc, kk, sizeof(double) * (size_t)m->N * m->nu);
}

/*
 * The step through the dynamics themselves, as differential dynamic programming takes it:
 * u+_k = u_k + k_k + K_k (xi+_k - xi_k) clamped to the box, x+_{k+1} = F(x+_k, u+_k), so
 * that the step's inputs answer the states the nonlinear rollout reaches rather than those the
 * linearisation predicts (an open-loop step on an unstable system drifts off the model). It
 * equals the open-loop step where the dynamics are linear. dout <- z - u+; left unchanged
 * (the open-loop step) when a kernel fails or the rollout is not finite.
 */
static void feedback_step(const mpc_gn_model *m, void *ctx, gn_mem *G, const double *x0, const double *z,
                          double *dout)
{
    const int N = m->N, nx = m->nx, nu = m->nu, nxi = m->nxi;
    double *xr = G->dx, *ur = G->dw, *dxi = G->gv;
    int k, i, j;
    memcpy(xr, x0, sizeof(double) * (size_t)nx);
    for (k = 0; k < N; ++k) {
        const double *K = G->Kc + (long)k * nu * nxi, *kk = G->kc + (long)k * nu;
        for (i = 0; i < nx; ++i) dxi[i] = xr[k * nx + i] - G->xs[k * nx + i];
        for (i = nx; i < nxi; ++i) dxi[i] = k > 0 ? ur[(k - 1) * nu + i - nx] - z[(k - 1) * nu + i - nx] : 0.0;
        for (i = 0; i < nu; ++i) {
            const int at = k * nu + i;
            double v = z[at] + kk[i];
            for (j = 0; j < nxi; ++j) v += K[i + j * nu] * dxi[j];
            if (v < m->lower[at]) v = m->lower[at];
            if (v > m->upper[at]) v = m->upper[at];
            ur[at] = v;
        }
        /* (the Jacobians land in stage k's blocks, not read again) */
        if (m->dyn(ctx, k, xr + k * nx, ur, xr + (k + 1) * nx, G->Ad + (long)k * nx * nx, G->Bd + (long)k * nx * nu))
            return;
        for (i = 0; i < nx; ++i)
            if (!isfinite(xr[(k + 1) * nx + i])) return;
    }
    for (i = 0; i < N * nu; ++i) dout[i] = z[i] - ur[i];
}

int mpc_gn_direction(const mpc_gn_model *m, void *ctx, const double *x0, const double *z, const double *w,
                     const double *s, const double *h, const double *grad, const double *zbar, double gamma,
                     double lm, double *dout, double *work, long work_len, unsigned char *fixed)
{
    const int N = m->N, nx = m->nx, nu = m->nu, nxi = m->nxi, nz = m->N * m->nu;
    mpc_riccati_data rd;
    gn_mem G;
    double reg = 0.0, dmax = 0.0;
    int k, i, j, a, tries, round, changed, gains = 0, solved, feedback;
    if (work_len < mpc_gn_work_doubles(m)) return MPC_EVAL_FAILED;
    carve(m, work, &G);
    for (i = 0; i < nz; ++i) {
        const double v = z[i] - gamma * grad[i];
        fixed[i] = zbar[i] != v;
        G.ufix[i] = zbar[i] - z[i];
    }
    for (i = 0; i < N * m->nh_stage; ++i) G.act[i] = h[i] + s[i] > 0.0 ? 1.0 : 0.0;
    if (nx) memcpy(G.xs, x0, sizeof(double) * (size_t)nx);
    for (k = 0; k < N; ++k)
        if (stage_eval(m, ctx, &G, k, z, h) != MPC_EVAL_OK) return MPC_EVAL_FAILED;
    feedback = nx > 0 && m->rollout == MPC_GN_ROLLOUT_FEEDBACK;
    rd.N = N;
    rd.nx = nxi;
    rd.nu = nu;
    rd.A = G.A;
    rd.B = G.B;
    rd.Q = G.Q;
    rd.S = G.S;
    rd.R = G.R;
    rd.q = G.q;
    rd.r = G.r;
    rd.QN = G.QN;
    rd.qN = G.qN;
    rd.fixed = fixed;
    rd.ufix = G.ufix;
    /*
     * Rounds of the model's entries: the step of the entries active at z; then, where the
     * step's linearisation takes entries past their surface that the model did not hold (or
     * no longer reaches entries it held beyond those active at z), the model with those
     * entries solved again. The step kept is the first whose own prediction is the set it was
     * solved with, else the first round's: without the rounds an entry inactive at z has no
     * curvature in the model, and a full step can cross it deep.
     */
    for (round = 0; round < MPC_GN_ROUNDS; ++round) {
        dmax = 0.0;
        for (k = 0; k < N; ++k) {
            if (stage_model(m, ctx, &G, k, z, w, s) != MPC_EVAL_OK) return MPC_EVAL_FAILED;
            dmax = stage_blocks(m, &G, k, dmax);
        }
        memset(G.QN, 0, sizeof(double) * (size_t)(nxi * nxi));
        memset(G.qN, 0, sizeof(double) * (size_t)nxi);
        if (nx) {
            if (m->term(ctx, G.xs + N * nx, G.gs, G.Hs)) return MPC_EVAL_FAILED;
            for (j = 0; j < nx; ++j) {
                for (i = 0; i < nx; ++i) G.QN[i + j * nxi] = G.Hs[i + j * nx];
                G.qN[j] = G.gs[j];
            }
        }
        /* PANOC's regularisation first (relative to 1 + the largest diagonal of R); where a block is
           not positive definite, 1e-8 .. 1 times that scale, or 100 times more each time */
        reg = lm * (1.0 + dmax);
        for (tries = 0; tries < 6; ++tries) {
            if (mpc_riccati_solve(&rd, reg, G.du, NULL, G.rwork, G.rwork_len) == MPC_RICCATI_OK) break;
            reg = reg < 1e-8 * (1.0 + dmax) ? 1e-8 * (1.0 + dmax) : reg * 100.0;
        }
        if (tries == 6) break; /* (the first round's step, or none) */
        solved = 1;
        /*
         * A free input the step takes past one of its bounds is held at that bound and
         * the others solved again (a few rounds, as a clamped Riccati pass): the model
         * then sees the bounds the step meets, not only those the gradient step met.
         */
        for (a = 0; a < 3; ++a) {
            int clamped = 0;
            for (i = 0; i < nz; ++i) {
                const double t = z[i] + G.du[i];
                if (fixed[i]) continue;
                if (t < m->lower[i]) {
                    fixed[i] = 1;
                    G.ufix[i] = m->lower[i] - z[i];
                    clamped = 1;
                } else if (t > m->upper[i]) {
                    fixed[i] = 1;
                    G.ufix[i] = m->upper[i] - z[i];
                    clamped = 1;
                }
            }
            if (!clamped) break;
            if (mpc_riccati_solve(&rd, reg, G.dw, NULL, G.rwork, G.rwork_len) != MPC_RICCATI_OK) {
                solved = 0; /* keep the last step (its gains are lost) */
                break;
            }
            memcpy(G.du, G.dw, sizeof(double) * (size_t)nz);
        }
        changed = predict(m, &G, s, G.gv); /* (gv: scratch for one stage's dv) */
        if (round == 0 || !changed) {
            for (i = 0; i < nz; ++i) dout[i] = -G.du[i];
            gains = solved;
            if (gains && feedback) keep_gains(m, &G);
        }
        if (!changed) break;
    }
    if (round == 0 && tries == 6) return MPC_EVAL_FAILED;
    if (gains && feedback) feedback_step(m, ctx, &G, x0, z, dout);
    return MPC_EVAL_OK;
}
