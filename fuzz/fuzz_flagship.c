/*
 * fuzz_flagship.c - libFuzzer harness of the real generated flagship
 * (uav_nav): arbitrary bytes go through the protocol decoders and, when
 * they make a valid request, into the generated solver and the reply
 * encoders, under ASan and UBSan. The first byte chooses the protocol
 * (even: a UDP datagram, odd: a TCP JSON request) and, in bit 1, whether
 * the warm start is reset first; the rest is the request. Every reply must
 * decode and carry only finite numbers; a solution must lie within the
 * input bounds (the solver projects onto them).
 *
 * Built by fuzz/run.sh with the folder of a generated flagship
 * (FLAGSHIP_DIR, default generated/uav_nav).
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "json.h"
#include "mpc_protocol.h"
#include "mpc_session.h"
#include "uav_nav_solver.h"

/* input bounds per stage, from the manifest (fuzz/run.sh passes them) */
#ifndef FUZZ_U_MIN
#error "build with -DFUZZ_U_MIN={...} -DFUZZ_U_MAX={...} (fuzz/run.sh does)"
#endif
static const double u_min[UAV_NAV_NU] = FUZZ_U_MIN;
static const double u_max[UAV_NAV_NU] = FUZZ_U_MAX;

static uav_nav_solver solver;
static mpc_solver_view view;
static double mem[2 * UAV_NAV_NZ + UAV_NAV_NP + 2 * UAV_NAV_NH + 64];
static mpc_proto_work work;
static unsigned char out[MPC_UDP_MAX_DATAGRAM + 1];
static double z[UAV_NAV_NZ], y[UAV_NAV_NH + 1];

int LLVMFuzzerInitialize(int *argc, char ***argv)
{
    (void)argc;
    (void)argv;
    if (uav_nav_init(&solver) != MPC_OK)
        abort();
    /* a short budget and few iterations: each input is solved in milliseconds */
    uav_nav_settings(&solver)->time_budget_ms = 5.0;
    uav_nav_settings(&solver)->max_inner_iterations = 60;
    view = uav_nav_view(&solver);
    if (mpc_proto_work_doubles(&view) > sizeof mem / sizeof mem[0] ||
        mpc_proto_work_init(&work, &view, mem, sizeof mem / sizeof mem[0]) != MPC_OK)
        abort();
    return 0;
}

static void check_json(const char *text, size_t len)
{
    mpcj_parser p;
    char sb[4096];
    int guard = 0;
    mpcj_init(&p, text, len, sb, sizeof sb);
    for (;;) {
        mpcj_event e = mpcj_next(&p);
        if (e == MPCJ_END)
            return;
        if (e == MPCJ_ERROR || ++guard > 10000000)
            abort(); /* the server produced invalid JSON (a NaN or Inf included) */
    }
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    size_t n = 0, i;
    if (size < 1)
        return 0;
    if (data[0] & 2)
        view.reset(view.solver);
    if ((data[0] & 1) == 0) {
        mpc_udp_header h;
        mpc_udp_solve_reply r;
        mpc_proto_error e;
        mpc_udp_pong pong;
        n = mpc_udp_handle(&work, data + 1, size - 1, out, sizeof out);
        if (n == 0 || n > mpc_udp_reply_capacity(&view) || mpc_udp_read_header(out, n, &h) != 0)
            abort();
        if (h.type == MPC_UDP_SOLVE_REPLY) {
            if (mpc_udp_decode_solve_reply(out, n, &r, z, UAV_NAV_NZ, y, UAV_NAV_NH + 1) != 0 || r.nz != UAV_NAV_NZ)
                abort();
            for (i = 0; i < UAV_NAV_NZ; i++)
                if (!isfinite(z[i]) || z[i] < u_min[i % UAV_NAV_NU] - 1e-9 || z[i] > u_max[i % UAV_NAV_NU] + 1e-9)
                    abort();
            if (!isfinite(r.cost) || !isfinite(r.f2_norm) || !isfinite(r.penalty))
                abort();
        } else if (h.type == MPC_UDP_PONG) {
            if (mpc_udp_decode_pong(out, n, &pong) != 0 || pong.nz != UAV_NAV_NZ)
                abort();
        } else if (h.type != MPC_UDP_ERROR || mpc_udp_decode_error(out, n, &e) != 0 || e.code < 1000) {
            abort();
        }
    } else {
        mpc_action a = mpc_json_handle(&work, (const char *)data + 1, size - 1, 0, (char *)out,
                                       sizeof out, &n);
        if (a != MPC_ACTION_REPLY || n == 0 || n >= sizeof out)
            abort();
        check_json((const char *)out, n);
    }
    return 0;
}
