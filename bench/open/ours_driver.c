/*
 * Solve instances with our generated flagship solver, in process.
 *
 *     ours_driver INSTANCES.bin OUT.txt [REPEATS]
 *
 * Same file formats as bench/open/driver (the OpEn driver): INSTANCES.bin holds
 * little-endian int32 count, np, nz, then per instance np doubles (parameter) and
 * nz doubles (initial guess). The time budget is lifted (time_budget_ms = 0).
 * OUT.txt: one line per instance: index, exit status, outer and inner iterations,
 * median wall time of the call (ms), the solver's own solve_time_ms (median),
 * ||G||, cost, final penalty, psi, gradient evaluations, cost evaluations, then
 * the solution.
 *
 * Build: cc -O2 -I generated/uav_nav bench/open/ours_driver.c \
 *           generated/uav_nav/build/native/libuav_nav.a -lm
 */
#define _POSIX_C_SOURCE 199309L
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "uav_nav_solver.h"

static double now_ms(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec * 1e3 + t.tv_nsec * 1e-6;
}

static int cmp(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static uav_nav_solver solver;

int main(int argc, char **argv) {
    if (argc < 3) {
        fprintf(stderr, "usage: %s INSTANCES.bin OUT.txt [REPEATS]\n", argv[0]);
        return 2;
    }
    int reps = argc > 3 ? atoi(argv[3]) : 1;
    if (reps < 1) reps = 1;
    FILE *f = fopen(argv[1], "rb");
    if (!f) { perror(argv[1]); return 1; }
    int32_t hdr[3];
    if (fread(hdr, sizeof hdr, 1, f) != 1) { fprintf(stderr, "short header\n"); return 1; }
    int count = hdr[0], np = hdr[1], nz = hdr[2];
    if (np != UAV_NAV_NP || nz != UAV_NAV_NZ) { fprintf(stderr, "np/nz mismatch\n"); return 1; }
    FILE *o = fopen(argv[2], "w");
    if (!o) { perror(argv[2]); return 1; }
    if (uav_nav_init(&solver) != 0) { fprintf(stderr, "init failed\n"); return 1; }
    uav_nav_settings(&solver)->time_budget_ms = 0.0;
    double p[UAV_NAV_NP], z0[UAV_NAV_NZ], z[UAV_NAV_NZ];
    double *walls = malloc(sizeof(double) * reps), *own = malloc(sizeof(double) * reps);
    for (int i = 0; i < count; i++) {
        if (fread(p, sizeof(double), np, f) != (size_t)np || fread(z0, sizeof(double), nz, f) != (size_t)nz) {
            fprintf(stderr, "short instance %d\n", i);
            return 1;
        }
        mpc_info info;
        int rc = 0;
        for (int r = 0; r < reps; r++) {
            double t0 = now_ms();
            rc = uav_nav_solve(&solver, p, z0, NULL, NULL, z, NULL, &info);
            walls[r] = now_ms() - t0;
            own[r] = info.solve_time_ms;
        }
        qsort(walls, reps, sizeof(double), cmp);
        qsort(own, reps, sizeof(double), cmp);
        fprintf(o, "%d %s %d %d %.6e %.6e %.17g %.17g %.17g %.17g %d %d", i,
                rc ? "Error" : mpc_status_name(info.status), info.num_outer_iterations,
                info.num_inner_iterations, walls[reps / 2], own[reps / 2], info.f2_norm, info.cost,
                info.penalty, info.psi, info.num_gradient_evaluations, info.num_cost_evaluations);
        for (int j = 0; j < nz; j++) fprintf(o, " %.17g", z[j]);
        fputc('\n', o);
    }
    fclose(o);
    fclose(f);
    free(walls);
    free(own);
    return 0;
}
