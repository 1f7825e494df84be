/*
 * mpc_sets.c - exact projections onto the sets of the decision variable.
 *
 * Rate-limited chain (see mpc_sets.h). With V_k(u) the least value of
 * sum_{j <= k} (u_j - v_j)^2 over feasible u_0 .. u_{k-1} given u_k = u,
 *     V_k(u) = (u - v_k)^2 + W_{k-1}(u),
 *     W_{k-1}(u) = min { V_{k-1}(w) : |u - w| <= r, w in D_{k-1} },
 * on the domain D_k of values reachable at stage k. V_k is convex; with m
 * its minimiser on D_k, the window minimum W_k is V_k(u + r) left of
 * m - r, V_k(m) on [m - r, m + r] and V_k(u - r) right of m + r. So the
 * derivative of W_k is that of V_k with its left part shifted by -r, its
 * right part by +r and a zero piece in between: a nondecreasing piecewise
 * linear function (with upward jumps where a domain bound was active),
 * kept as a list of pieces. Backward, u_{N-1} = m_{N-1} and u_k is m_k
 * clipped to [u_{k+1} - r, u_{k+1} + r]: the minimiser of the convex V_k
 * on that interval.
 */
#include "mpc_sets.h"

#include <float.h>
#include <math.h>

/* A piece of the derivative: g(u) = a u + b on [x0, x1]. */
#define PIECE 4

long mpc_rate_chain_scratch(int n)
{
    /* two piece buffers of 2n + 4 pieces, and m, L, U per stage */
    return n > 0 ? 2L * (2L * n + 4) * PIECE + 3L * n : 0;
}

/* Clip the pieces in src (count ns) to [L, U] into dst; returns the count. */
static int clip_pieces(const double *src, int ns, double L, double U, double *dst)
{
    int i, nd = 0;
    for (i = 0; i < ns; ++i) {
        double x0 = src[PIECE * i], x1 = src[PIECE * i + 1];
        if (x0 < L) x0 = L;
        if (x1 > U) x1 = U;
        if (!(x1 > x0)) continue;
        dst[PIECE * nd] = x0;
        dst[PIECE * nd + 1] = x1;
        dst[PIECE * nd + 2] = src[PIECE * i + 2];
        dst[PIECE * nd + 3] = src[PIECE * i + 3];
        ++nd;
    }
    return nd;
}

int mpc_project_rate_chain(const double *v, double *out, int n, int stride,
                           const double *lo, const double *hi, double r, double c,
                           double *scratch, long scratch_len)
{
    double *A, *B, *m, *Ls, *Us, prevL, prevU;
    int k, i, na;
    long cap;
    if (!v || !out || !lo || !hi || !scratch || n < 1 || stride < 1 || !(r >= 0.0) ||
        scratch_len < mpc_rate_chain_scratch(n))
        return -1;
    /*
     * Fast path: when the box projection already meets every rate limit, it
     * is the projection onto the (smaller) chain set. (Only then may v be
     * overwritten: the chain projection of the box projection is not, in
     * general, the chain projection of v.)
     */
    {
        double prev = c;
        int ok = 1;
        for (k = 0; k < n && ok; ++k) {
            double u = v[(long)k * stride], lk = lo[(long)k * stride], hk = hi[(long)k * stride];
            if (u < lk) u = lk;
            if (u > hk) u = hk;
            /* (a chain on the boundary, up to rounding, is in the set: it stays where it is) */
            ok = fabs(u - prev) <= r + 4.0 * DBL_EPSILON * (fabs(u) + fabs(prev) + r);
            prev = u;
        }
        if (ok) {
            for (k = 0; k < n; ++k) {
                double u = v[(long)k * stride], lk = lo[(long)k * stride], hk = hi[(long)k * stride];
                out[(long)k * stride] = u < lk ? lk : (u > hk ? hk : u);
            }
            return 0;
        }
    }
    cap = 2L * n + 4;
    A = scratch;
    B = A + cap * PIECE;
    m = B + cap * PIECE;
    Ls = m + n;
    Us = Ls + n;

    /* W_{-1} = 0 on [c - r, c + r] */
    prevL = c;
    prevU = c;
    A[0] = c - r;
    A[1] = c + r;
    A[2] = 0.0;
    A[3] = 0.0;
    na = 1;
    for (k = 0; k < n; ++k) {
        double L = lo[(long)k * stride], U = hi[(long)k * stride], vk = v[(long)k * stride];
        double mk;
        int j, nb;
        /* reachable values at stage k: the previous domain grown by r, within the box */
        if (prevL - r > L) L = prevL - r;
        if (prevU + r < U) U = prevU + r;
        if (L > U) {
            /* nothing reachable meets the limit: the nearest reachable point */
            double t = U < lo[(long)k * stride] ? lo[(long)k * stride] : hi[(long)k * stride];
            L = U = t;
            for (i = 0; i < na; ++i) {
                A[PIECE * i + 2] = 0.0;
                A[PIECE * i + 3] = 0.0;
            }
            A[0] = L;
            A[1] = U;
            na = 1;
        }
        Ls[k] = L;
        Us[k] = U;
        nb = clip_pieces(A, na, L, U, B);
        /* add the stage's own term: d/du (u - v_k)^2 = 2u - 2v_k */
        for (i = 0; i < nb; ++i) {
            B[PIECE * i + 2] += 2.0;
            B[PIECE * i + 3] -= 2.0 * vk;
        }
        /* minimiser of V_k on [L, U]: the first point where the derivative reaches 0 */
        mk = U;
        for (j = 0; j < nb; ++j) {
            double x0 = B[PIECE * j], x1 = B[PIECE * j + 1], a = B[PIECE * j + 2], b = B[PIECE * j + 3];
            if (a * x1 + b >= 0.0) {
                if (a * x0 + b >= 0.0) mk = x0;
                else {
                    mk = -b / a;
                    if (mk < x0) mk = x0;
                    if (mk > x1) mk = x1;
                }
                break;
            }
        }
        if (nb == 0) mk = L; /* a single reachable point */
        m[k] = mk;
        if (k == n - 1) break;
        /* derivative of W_k: left part shifted by -r, a zero piece, right part shifted by +r */
        na = 0;
        for (j = 0; j < nb; ++j) {
            double x0 = B[PIECE * j], x1 = B[PIECE * j + 1], a = B[PIECE * j + 2], b = B[PIECE * j + 3];
            if (x0 >= mk) break;
            A[PIECE * na] = x0 - r;
            A[PIECE * na + 1] = (x1 > mk ? mk : x1) - r;
            A[PIECE * na + 2] = a;
            A[PIECE * na + 3] = b + a * r;
            ++na;
            if (x1 > mk) break; /* the piece holding m: its right part follows below */
        }
        A[PIECE * na] = mk - r;
        A[PIECE * na + 1] = mk + r;
        A[PIECE * na + 2] = 0.0;
        A[PIECE * na + 3] = 0.0;
        ++na;
        for (; j < nb; ++j) {
            double x0 = B[PIECE * j], x1 = B[PIECE * j + 1], a = B[PIECE * j + 2], b = B[PIECE * j + 3];
            if (x1 <= mk) continue;
            if (x0 < mk) x0 = mk;
            A[PIECE * na] = x0 + r;
            A[PIECE * na + 1] = x1 + r;
            A[PIECE * na + 2] = a;
            A[PIECE * na + 3] = b - a * r;
            ++na;
        }
        prevL = L;
        prevU = U;
    }
    /* backward: u_{n-1} = m_{n-1}; u_k = m_k clipped to the window around u_{k+1} */
    {
        double u = m[n - 1];
        out[(long)(n - 1) * stride] = u;
        for (k = n - 2; k >= 0; --k) {
            double a = u - r, b = u + r, w = m[k];
            if (a < Ls[k]) a = Ls[k];
            if (b > Us[k]) b = Us[k];
            if (w < a) w = a;
            if (w > b) w = b;
            out[(long)k * stride] = w;
            u = w;
        }
    }
    return 0;
}
