/*
 * sets_driver.c - runs the set projections of runtime_c/mpc_sets.h on
 * cases read from stdin, one a line, numbers as C99 hexadecimal floats
 * (exact), and prints "rc v_0 .. v_{n-1}" with %a:
 *
 *     box n lo_0 .. hi_0 .. v_0 ..       ball2 n c_0 .. r v_0 ..
 *     ball2o n r v_0 ..                  ballinf n c_0 .. r v_0 ..
 *     ballinfo n r v_0 ..                half n w_0 .. b v_0 ..
 *     soc n a v_0 ..                     nullv 1   (every function with v NULL)
 *     ball2box n c_0 .. r lo_0 .. hi_0 .. v_0 ..    ball2boxo n r lo_0 .. hi_0 .. v_0 ..
 *     halfbox n w_0 .. b lo_0 .. hi_0 .. v_0 ..
 *
 * ("o": center NULL, the origin). n may be 0 or negative, to check the
 * argument tests; then no numbers of v are read.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "mpc_sets.h"

#define MAXN 256

static int read_vec(double *x, int n)
{
    char tok[128];
    int i;
    for (i = 0; i < n; ++i) {
        if (scanf("%127s", tok) != 1) return -1;
        x[i] = strtod(tok, NULL);
    }
    return 0;
}

int main(void)
{
    static double v[MAXN], a[MAXN], b[MAXN], c[MAXN];
    char kind[32];
    int n;
    while (scanf("%31s %d", kind, &n) == 2) {
        int m = n > 0 ? n : 0, rc, i;
        double s;
        if (n > MAXN) return 2;
        if (!strcmp(kind, "box")) {
            if (read_vec(a, m) || read_vec(b, m) || read_vec(v, m)) return 3;
            rc = mpc_project_box(v, n, a, b);
        } else if (!strcmp(kind, "ball2") || !strcmp(kind, "ballinf")) {
            if (read_vec(a, m) || read_vec(&s, 1) || read_vec(v, m)) return 3;
            rc = kind[4] == '2' ? mpc_project_ball2(v, n, a, s) : mpc_project_ballinf(v, n, a, s);
        } else if (!strcmp(kind, "ball2o") || !strcmp(kind, "ballinfo")) {
            if (read_vec(&s, 1) || read_vec(v, m)) return 3;
            rc = kind[4] == '2' ? mpc_project_ball2(v, n, NULL, s) : mpc_project_ballinf(v, n, NULL, s);
        } else if (!strcmp(kind, "half")) {
            if (read_vec(a, m) || read_vec(&s, 1) || read_vec(v, m)) return 3;
            rc = mpc_project_halfspace(v, n, a, s);
        } else if (!strcmp(kind, "ball2box") || !strcmp(kind, "halfbox")) {
            if (read_vec(c, m) || read_vec(&s, 1) || read_vec(a, m) || read_vec(b, m) || read_vec(v, m)) return 3;
            rc = kind[0] == 'b' ? mpc_project_ball2_box(v, n, c, s, a, b) : mpc_project_halfspace_box(v, n, c, s, a, b);
        } else if (!strcmp(kind, "ball2boxo")) {
            if (read_vec(&s, 1) || read_vec(a, m) || read_vec(b, m) || read_vec(v, m)) return 3;
            rc = mpc_project_ball2_box(v, n, NULL, s, a, b);
        } else if (!strcmp(kind, "soc")) {
            if (read_vec(&s, 1) || read_vec(v, m)) return 3;
            rc = mpc_project_soc(v, n, s);
        } else if (!strcmp(kind, "nullv")) {
            a[0] = 0.0;
            b[0] = 1.0;
            printf("%d %d %d %d %d %d %d\n", mpc_project_box(NULL, 1, a, b), mpc_project_ball2(NULL, 1, NULL, 1.0),
                   mpc_project_ballinf(NULL, 1, NULL, 1.0), mpc_project_halfspace(NULL, 1, b, 0.0),
                   mpc_project_soc(NULL, 2, 1.0), mpc_project_ball2_box(NULL, 1, NULL, 1.0, a, b),
                   mpc_project_halfspace_box(NULL, 1, b, 0.0, a, b));
            continue;
        } else {
            return 4;
        }
        printf("%d", rc);
        for (i = 0; i < m; ++i) printf(" %a", v[i]);
        printf("\n");
    }
    return 0;
}
