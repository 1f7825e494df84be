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

/* ---------------------------------------------------------------- simple sets */

/* Relative slack of the inside tests: a few units of rounding. */
#define SET_SLACK (4.0 * DBL_EPSILON)

/*
 * ||x - c||_2 (c NULL: ||x||_2), scaled by the largest |x_i - c_i|: no
 * overflow or underflow of the squares. NaN when an entry is NaN, HUGE_VAL
 * when one is infinite.
 */
static double norm2(const double *x, const double *c, int n)
{
    double m = 0.0, s = 0.0;
    int i;
    for (i = 0; i < n; ++i) {
        double d = fabs(c ? x[i] - c[i] : x[i]);
        if (d > m || d != d) m = d; /* a NaN sticks */
    }
    if (m != m || m == 0.0 || m == HUGE_VAL) return m;
    for (i = 0; i < n; ++i) {
        double q = (c ? x[i] - c[i] : x[i]) / m;
        s += q * q;
    }
    return m * sqrt(s);
}

static void fill_nan(double *v, int n)
{
    int i;
    for (i = 0; i < n; ++i) v[i] = NAN;
}

int mpc_project_box(double *v, int n, const double *lo, const double *hi)
{
    int i;
    if (!v || n < 1 || !lo || !hi) return -1;
    /* v_i = min(max(v_i, lo_i), hi_i); a NaN fails both tests and stays */
    for (i = 0; i < n; ++i) {
        if (v[i] < lo[i]) v[i] = lo[i];
        else if (v[i] > hi[i]) v[i] = hi[i];
    }
    return 0;
}

int mpc_project_ball2(double *v, int n, const double *center, double radius)
{
    double d, slack;
    int i;
    if (!v || n < 1 || !(radius >= 0.0 && radius < HUGE_VAL)) return -1;
    /* d = ||v - c||; inside (up to rounding of v and c): unchanged */
    d = norm2(v, center, n);
    slack = SET_SLACK * (radius + (center ? norm2(center, NULL, n) : 0.0));
    if (d <= radius + slack) return 0;
    if (!(d < HUGE_VAL)) {
        fill_nan(v, n);
        return 0;
    }
    /* v = c + r (v - c) / d; the unit vector first, so that r / d cannot underflow */
    for (i = 0; i < n; ++i) {
        double c = center ? center[i] : 0.0;
        v[i] = c + ((v[i] - c) / d) * radius;
    }
    return 0;
}

int mpc_project_ballinf(double *v, int n, const double *center, double radius)
{
    int i;
    if (!v || n < 1 || !(radius >= 0.0 && radius < HUGE_VAL)) return -1;
    /* the box [c_i - r, c_i + r] */
    for (i = 0; i < n; ++i) {
        double c = center ? center[i] : 0.0, lo = c - radius, hi = c + radius;
        if (v[i] < lo) v[i] = lo;
        else if (v[i] > hi) v[i] = hi;
    }
    return 0;
}

int mpc_project_halfspace(double *v, int n, const double *normal, double offset)
{
    double m = 0.0, b, s = 0.0, mag = 0.0, nn = 0.0, f;
    int i;
    if (!v || n < 1 || !normal || !(fabs(offset) < HUGE_VAL)) return -1;
    for (i = 0; i < n; ++i) {
        double a = fabs(normal[i]);
        if (a > m || a != a) m = a;
    }
    if (!(m > 0.0 && m < HUGE_VAL)) return -1; /* zero, NaN or infinite normal */
    /* w = normal / m, b = offset / m: the same set; s = w'v - b */
    b = offset / m;
    for (i = 0; i < n; ++i) {
        double w = normal[i] / m, p = w * v[i];
        s += p;
        mag += fabs(p);
        nn += w * w;
    }
    s -= b;
    if (s <= SET_SLACK * (mag + fabs(b)) && s < HUGE_VAL) return 0;
    if (!(s < HUGE_VAL)) {
        fill_nan(v, n);
        return 0;
    }
    /* v = v - s w / ||w||^2, with ||w||^2 in [1, n] */
    f = s / nn;
    for (i = 0; i < n; ++i) v[i] -= f * (normal[i] / m);
    return 0;
}

int mpc_project_soc(double *v, int n, double a)
{
    double t, nx, at, h, ca, sa, L, g;
    int i;
    if (!v || n < 2 || !(a > 0.0 && a < HUGE_VAL)) return -1;
    t = v[n - 1];
    nx = norm2(v, NULL, n - 1);
    /* inside: ||x|| <= a t, up to rounding */
    at = a * t;
    if (nx <= at + SET_SLACK * fabs(at)) return 0;
    /* the unit direction (a, 1) / h of the boundary ray in the (||x||, t) plane, h = sqrt(1 + a^2) */
    if (a <= 1.0) {
        h = sqrt(1.0 + a * a);
    } else {
        double q = 1.0 / a;
        h = a * sqrt(1.0 + q * q);
    }
    ca = a / h;
    sa = 1.0 / h;
    /* L = (a ||x|| + t) / h, the length of the projection onto the ray; L <= 0: the polar cone */
    L = ca * nx + sa * t;
    if (L <= 0.0) {
        for (i = 0; i < n; ++i) v[i] = 0.0;
        return 0;
    }
    if (!(L < HUGE_VAL && nx < HUGE_VAL)) {
        fill_nan(v, n);
        return 0;
    }
    /* (x, t) -> L (ca x / ||x||, sa); here ||x|| > 0 */
    g = L * ca;
    for (i = 0; i < n - 1; ++i) v[i] = (v[i] / nx) * g;
    v[n - 1] = L * sa;
    return 0;
}

/* ------------------------------------------------- a ball or a halfspace with a box */

static double clip1(double y, double lo, double hi)
{
    return y < lo ? lo : (y > hi ? hi : y);
}

/* Entry i of x(t) = clip(c + t (v - c)): clip(v_i) itself at t = 1. */
static double ball_box_x(double vi, double c, double lo, double hi, double t)
{
    return clip1(t == 1.0 ? vi : c + t * (vi - c), lo, hi);
}

/* ||x(t) - c||, scaled by its largest entry as norm2(). */
static double ball_box_dist(const double *v, int n, const double *center, const double *lo, const double *hi,
                            double t)
{
    double m = 0.0, s = 0.0;
    int i;
    for (i = 0; i < n; ++i) {
        double c = center ? center[i] : 0.0, e = fabs(ball_box_x(v[i], c, lo[i], hi[i], t) - c);
        if (e > m) m = e;
    }
    if (m == 0.0 || !(m < HUGE_VAL)) return m;
    for (i = 0; i < n; ++i) {
        double c = center ? center[i] : 0.0, q = (ball_box_x(v[i], c, lo[i], hi[i], t) - c) / m;
        s += q * q;
    }
    return m * sqrt(s);
}

static int finite_point(double *v, int n)
{
    int i;
    for (i = 0; i < n; ++i)
        if (!(fabs(v[i]) < HUGE_VAL)) {
            fill_nan(v, n);
            return 0;
        }
    return 1;
}

int mpc_project_ball2_box(double *v, int n, const double *center, double radius, const double *lo,
                          const double *hi)
{
    double slack, m = 0.0, a = 0.0, b = 1.0, tm, A = 0.0, D = 0.0, rho, num, t;
    int i, side;
    if (!v || n < 1 || !lo || !hi || !(radius >= 0.0 && radius < HUGE_VAL)) return -1;
    if (!finite_point(v, n)) return 0;
    /* clip(v) in the ball (the Ball2 test): the projection */
    slack = SET_SLACK * (radius + (center ? norm2(center, NULL, n) : 0.0));
    if (ball_box_dist(v, n, center, lo, hi, 1.0) <= radius + slack) {
        for (i = 0; i < n; ++i) v[i] = clip1(v[i], lo[i], hi[i]);
        return 0;
    }
    for (i = 0; i < n; ++i) {
        double e = fabs(v[i] - (center ? center[i] : 0.0));
        if (e > m) m = e;
    }
    if (m == 0.0) { /* v = c outside the box, farther than radius: empty; the box point nearest c */
        for (i = 0; i < n; ++i) v[i] = clip1(v[i], lo[i], hi[i]);
        return 0;
    }
    /* bracket the t with ||x(t) - c|| = radius between consecutive breakpoints */
    for (i = 0; i < n; ++i) {
        double c = center ? center[i] : 0.0, d = v[i] - c;
        if (d == 0.0) continue;
        for (side = 0; side < 2; ++side) {
            double tb = ((side ? hi[i] : lo[i]) - c) / d;
            if (tb > a && tb < b) {
                if (ball_box_dist(v, n, center, lo, hi, tb) <= radius) a = tb;
                else b = tb;
            }
        }
    }
    /* on (a, b) each entry is free or at one bound: ||x(t) - c||^2 = A + t^2 D (units of m) */
    tm = a + 0.5 * (b - a);
    for (i = 0; i < n; ++i) {
        double c = center ? center[i] : 0.0, y = c + tm * (v[i] - c);
        if (lo[i] < y && y < hi[i]) {
            double q = (v[i] - c) / m;
            D += q * q;
        } else {
            double q = (clip1(y, lo[i], hi[i]) - c) / m;
            A += q * q;
        }
    }
    rho = radius / m;
    num = rho * rho - A;
    t = (D > 0.0 && num > 0.0) ? sqrt(num / D) : a;
    if (t < a) t = a;
    if (t > b) t = b;
    for (i = 0; i < n; ++i) {
        double c = center ? center[i] : 0.0;
        v[i] = ball_box_x(v[i], c, lo[i], hi[i], t);
    }
    return 0;
}

/* w'x(mu) - b with x(mu) = clip(v - mu w) (clip(v) at mu = 0), w = normal / mx, b = offset / mx. */
static double half_box_g(const double *v, int n, const double *normal, double mx, double b, const double *lo,
                         const double *hi, double mu, double *mag)
{
    double s = 0.0, g = 0.0;
    int i;
    for (i = 0; i < n; ++i) {
        double w = normal[i] / mx, p = w * clip1(mu == 0.0 ? v[i] : v[i] - mu * w, lo[i], hi[i]);
        s += p;
        g += fabs(p);
    }
    if (mag) *mag = g;
    return s - b;
}

int mpc_project_halfspace_box(double *v, int n, const double *normal, double offset, const double *lo,
                              const double *hi)
{
    double mx = 0.0, b, s, mag, a = 0.0, e = HUGE_VAL, mm, A = 0.0, F = 0.0, D = 0.0, mu;
    int i, side;
    if (!v || n < 1 || !normal || !lo || !hi || !(fabs(offset) < HUGE_VAL)) return -1;
    for (i = 0; i < n; ++i) {
        double q = fabs(normal[i]);
        if (q > mx || q != q) mx = q;
    }
    if (!(mx > 0.0 && mx < HUGE_VAL)) return -1;
    if (!finite_point(v, n)) return 0;
    b = offset / mx;
    /* clip(v) in the halfspace (the Halfspace test): the projection */
    s = half_box_g(v, n, normal, mx, b, lo, hi, 0.0, &mag);
    if (s <= SET_SLACK * (mag + fabs(b))) {
        for (i = 0; i < n; ++i) v[i] = clip1(v[i], lo[i], hi[i]);
        return 0;
    }
    /* bracket the mu with w'x(mu) = b between consecutive breakpoints (a, e) */
    for (i = 0; i < n; ++i) {
        double w = normal[i] / mx;
        if (w == 0.0) continue;
        for (side = 0; side < 2; ++side) {
            double mb = (v[i] - (side ? hi[i] : lo[i])) / w;
            if (mb > a && mb < e) {
                if (half_box_g(v, n, normal, mx, b, lo, hi, mb, NULL) > 0.0) a = mb;
                else e = mb;
            }
        }
    }
    /* on (a, e) each entry is free or at one bound: w'x(mu) - b = A + F - mu D - b */
    mm = e < HUGE_VAL ? a + 0.5 * (e - a) : 2.0 * a + 1.0;
    for (i = 0; i < n; ++i) {
        double w = normal[i] / mx, y = v[i] - mm * w;
        if (lo[i] < y && y < hi[i]) {
            F += w * v[i];
            D += w * w;
        } else {
            A += w * clip1(y, lo[i], hi[i]);
        }
    }
    mu = D > 0.0 ? (A + F - b) / D : a;
    if (mu < a) mu = a;
    if (mu > e) mu = e;
    for (i = 0; i < n; ++i) {
        double w = normal[i] / mx;
        v[i] = clip1(v[i] - mu * w, lo[i], hi[i]);
    }
    /* v - mu w cancels (a far v, a point near 0): one more step from the point itself, along
       the entries strictly inside the box, takes w'x - b from a unit of rounding of v to one
       of the point */
    s = half_box_g(v, n, normal, mx, b, lo, hi, 0.0, &mag);
    if (s > SET_SLACK * (mag + fabs(b))) {
        D = 0.0;
        for (i = 0; i < n; ++i) {
            double w = normal[i] / mx;
            if (lo[i] < v[i] && v[i] < hi[i]) D += w * w;
        }
        if (D > 0.0) {
            double f = s / D;
            for (i = 0; i < n; ++i) {
                double w = normal[i] / mx;
                if (lo[i] < v[i] && v[i] < hi[i]) v[i] = clip1(v[i] - f * w, lo[i], hi[i]);
            }
        }
    }
    return 0;
}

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
