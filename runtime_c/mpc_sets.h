/*
 * mpc_sets.h - exact Euclidean projections onto the sets of the decision
 * variable. C99, no allocation: scratch comes from the caller.
 *
 * Simple sets (box, Euclidean and infinity-norm balls, halfspace,
 * second-order cone): projections in place, declared below.
 *
 * Rate-limited input chain: one input channel over N stages,
 *     lo_k <= u_k <= hi_k,   |u_k - u_{k-1}| <= r   (k = 0 .. N-1, u_{-1} = c given).
 * The set is convex (an intersection of slabs), and its projection is the
 * solution of a chain-structured QP, computed exactly by dynamic
 * programming over the piecewise-linear derivative of the stage value
 * function (forward), then clipping (backward). Cost O(N S), S the number
 * of linear pieces alive (bounded by about 2 (hi - lo) / r + 3).
 */
#ifndef MPC_SETS_H
#define MPC_SETS_H

#include "mpc_namespace.h" /* first: the prefixed names of the runtime's symbols */
#include <stddef.h> /* NULL, for the center of a ball at the origin */

#ifdef __cplusplus
extern "C" {
#endif

/* Doubles of scratch mpc_project_rate_chain() needs for a chain of n stages. */
long mpc_rate_chain_scratch(int n);

/*
 * out = projection of v onto the chain set above. v, lo, hi and out are
 * read and written with a stride (the channel's position in stage-major
 * z: stride nu). out may equal v. When c lies farther than r outside
 * [lo_0, hi_0] (or a stage's box is farther than r from the previous
 * one), no point meets every rate limit: the chain then starts from the
 * nearest reachable value, and the rate limit at that stage is violated
 * by the least possible amount. Returns 0, or -1 for bad arguments.
 */
int mpc_project_rate_chain(const double *v, double *out, int n, int stride,
                           const double *lo, const double *hi, double r, double c,
                           double *scratch, long scratch_len);

/*
 * Projections onto simple convex sets, in place on the n contiguous doubles
 * at v. Each returns 0, or -1 for bad arguments (v NULL, n < 1, a NULL
 * array the set needs, a radius < 0, a zero normal, a <= 0, ...), leaving v
 * as it was.
 *
 * Rounding: a point within a few units of rounding of the set (the slack
 * is 4 DBL_EPSILON times the size of the quantities compared, given with
 * each function) is taken as inside and left bit-for-bit as it is, so
 * points on the boundary stay exactly where they are and projecting a
 * projected point changes nothing.
 *
 * Non-finite input: a NaN entry never comes out as a finite point. The box
 * and ball-inf projections clip entry by entry (a NaN entry stays NaN, an
 * infinite one goes to its bound); the others make every entry NaN when the
 * point holds a NaN, or an infinity whose projection they do not define.
 * Norms are computed scaled by the largest entry: no overflow for entries
 * of 1e200, no underflow for entries of 1e-200.
 */

/* The box lo <= v <= hi, entry by entry (lo, hi may hold -HUGE_VAL, HUGE_VAL; lo <= hi). */
int mpc_project_box(double *v, int n, const double *lo, const double *hi);

/*
 * The ball ||v - center||_2 <= radius (center NULL: the origin). Inside
 * when the computed distance is at most radius + 4 eps (radius + ||center||);
 * else v = center + (v - center) radius / ||v - center||.
 */
int mpc_project_ball2(double *v, int n, const double *center, double radius);

/*
 * The ball ||v - center||_inf <= radius (center NULL: the origin): the box
 * [center_i - radius, center_i + radius], those bounds rounded as computed.
 */
int mpc_project_ballinf(double *v, int n, const double *center, double radius);

/*
 * The halfspace normal' v <= offset (normal not zero). With normal and
 * offset scaled by the largest |normal_i| (no overflow), s = normal' v -
 * offset; inside when s <= 4 eps (sum |normal_i v_i| + |offset|), else
 * v = v - s normal / ||normal||^2.
 */
int mpc_project_halfspace(double *v, int n, const double *normal, double offset);

/*
 * The second-order cone ||x||_2 <= a t of v = (x, t), t = v[n - 1], n >= 2,
 * a > 0. Inside when ||x|| <= a t (1 + 4 eps): unchanged; in the polar cone
 * (a ||x|| <= -t): 0; else onto the boundary ray of direction (a x/||x||, 1):
 * with h = sqrt(1 + a^2), L = (a ||x|| + t) / h, the point
 * (x L a / (h ||x||), L / h).
 */
int mpc_project_soc(double *v, int n, double a);

/*
 * A ball or a halfspace intersected with the box lo <= v <= hi (lo, hi may
 * hold -HUGE_VAL, HUGE_VAL), exactly. The projection of v is the box
 * projection of a point on a line, parametrised by the multiplier of the
 * ball or halfspace constraint:
 *     ball:      x(t) = clip(c + t (v - c)),  t in [0, 1]  (t = 1 / (1 + lambda)),
 *     halfspace: x(m) = clip(v - m w),        m >= 0,
 * where ||x(t) - c|| grows with t and w'x(m) falls with m, each piecewise
 * (smooth between the values where an entry meets a bound). The search
 * brackets the root between those breakpoints (O(n^2) evaluations, no
 * scratch), then solves the one piece in closed form: exact to rounding.
 * clip(v) inside the other set (ball: the Ball2 test, halfspace: the
 * Halfspace test, both on clip(v)): v = clip(v), so points of the
 * intersection stay bit for bit. An empty intersection (the box farther
 * than radius from c, or w'x > offset on the whole box) gives the box
 * point nearest to the ball's center / with the least w'x. A NaN or an
 * infinite entry of v makes every entry NaN. Returns 0, or -1 for bad
 * arguments (as the sets alone, and lo or hi NULL).
 */
int mpc_project_ball2_box(double *v, int n, const double *center, double radius, const double *lo,
                          const double *hi);
int mpc_project_halfspace_box(double *v, int n, const double *normal, double offset, const double *lo,
                              const double *hi);

#ifdef __cplusplus
}
#endif
#endif /* MPC_SETS_H */
