/*
 * eval_bench.c - times one penalised cost+gradient evaluation, one cost-only
 * evaluation and whole solves of a generated solver, in C (no Python in the
 * loop). Compile inside a generated folder with -DSOLVER=<name>:
 *   cc -O2 -DSOLVER=uav_nav -I generated/uav_nav bench/eval_bench.c \
 *      generated/uav_nav/build/native/libuav_nav.a -lm -o eval_bench
 *   echo P1 P2 ... | ./eval_bench REPS
 * Reads the parameter vector on stdin; prints one JSON object.
 */
#define _POSIX_C_SOURCE 200809L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define CAT2(a, b) a##b
#define CAT(a, b) CAT2(a, b)
#define STR2(a) #a
#define STR(a) STR2(a)
#define HDR(s) STR(CAT(s, _solver.h))
#include HDR(SOLVER)

#define S_(x) CAT(SOLVER, x)
typedef S_(_solver) solver_t;
static solver_t solver;

static int cmp(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

int main(int argc, char **argv)
{
    int reps = argc > 1 ? atoi(argv[1]) : 2000, i;
    static double p[1024], z[4096], g[4096], h[65536], t[100000];
    double psi = 0.0, cost = 0.0, t0, sink = 0.0;
    mpc_info info;
    if (reps < 1 || reps > 100000) reps = 2000;
    S_(_init)(&solver);
    /* the parameter vector, np numbers on stdin */
    for (i = 0; i < (int)(sizeof(solver.eval.p) / sizeof(double)); ++i)
        if (scanf("%lf", &p[i]) != 1) {
            fprintf(stderr, "eval_bench: expected %d parameters on stdin\n",
                    (int)(sizeof(solver.eval.p) / sizeof(double)));
            return 2;
        }
    if (S_(_solve)(&solver, p, NULL, NULL, NULL, z, NULL, &info) != MPC_OK) return 1;
    for (i = 0; i < reps; ++i) {
        t0 = mpc_now_ms();
        S_(_evaluate_grad)(&solver, p, z, 6.4e4, &psi, g);
        t[i] = mpc_now_ms() - t0;
        sink += psi;
    }
    qsort(t, (size_t)reps, sizeof(double), cmp);
    printf("{\"psi_grad_us_median\": %.3f, \"psi_grad_us_min\": %.3f", t[reps / 2] * 1e3, t[0] * 1e3);
    for (i = 0; i < reps; ++i) {
        t0 = mpc_now_ms();
        S_(_evaluate)(&solver, p, z, &cost, h);
        t[i] = mpc_now_ms() - t0;
        sink += cost;
    }
    qsort(t, (size_t)reps, sizeof(double), cmp);
    printf(", \"cost_us_median\": %.3f, \"cost_us_min\": %.3f, \"sink\": %g}\n", t[reps / 2] * 1e3, t[0] * 1e3,
           sink > 0 ? 1.0 : 0.0);
    return 0;
}
