/*
 * mpc_sets.h - exact Euclidean projections onto the sets of the decision
 * variable. C99, no allocation: scratch comes from the caller.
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

#ifdef __cplusplus
}
#endif
#endif /* MPC_SETS_H */
