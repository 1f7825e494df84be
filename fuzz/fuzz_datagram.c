/*
 * fuzz_datagram.c - libFuzzer harness: the UDP datagram decoder and
 * handler on arbitrary bytes. Every input must get a well-formed reply
 * (solve reply, pong or error) that decodes with the client decoders and
 * carries only finite numbers; the reply decoders themselves are also run
 * on the raw input.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "fake_solver.h"
#include "mpc_protocol.h"
#include "mpc_session.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    fake_solver solver;
    mpc_solver_view view;
    double mem[64];
    mpc_proto_work w;
    unsigned char out[1024];
    size_t n, i;
    mpc_udp_header h;
    mpc_udp_solve_reply r;
    mpc_udp_pong pong;
    mpc_proto_error e;
    double z[8], y[8];

    /* client-side decoders on raw bytes must not crash */
    (void)mpc_udp_decode_solve_reply(data, size, &r, z, 8, y, 8);
    (void)mpc_udp_decode_pong(data, size, &pong);
    (void)mpc_udp_decode_error(data, size, &e);

    fake_solver_init(&solver, &view);
    if (mpc_proto_work_init(&w, &view, mem, 64) != MPC_OK)
        abort();
    n = mpc_udp_handle(&w, data, size, out, sizeof out);
    if (n == 0 || n > mpc_udp_reply_capacity(&view) || mpc_udp_read_header(out, n, &h) != 0)
        abort();
    switch (h.type) {
    case MPC_UDP_SOLVE_REPLY:
        if (mpc_udp_decode_solve_reply(out, n, &r, z, 8, y, 8) != 0 || r.nz != 4 || r.ny != 1)
            abort();
        for (i = 0; i < 4; i++)
            if (!isfinite(z[i]))
                abort();
        if (!isfinite(r.cost) || !isfinite(r.penalty) || !isfinite(r.last_problem_norm_fpr))
            abort();
        break;
    case MPC_UDP_PONG:
        if (mpc_udp_decode_pong(out, n, &pong) != 0)
            abort();
        break;
    case MPC_UDP_ERROR:
        if (mpc_udp_decode_error(out, n, &e) != 0 || e.code < 1000)
            abort();
        break;
    default:
        abort();
    }
    return 0;
}
