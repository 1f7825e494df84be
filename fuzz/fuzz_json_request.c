/*
 * fuzz_json_request.c - libFuzzer harness: the tokenizer on arbitrary bytes,
 * then the full TCP JSON request handling (parse, check, solve with the
 * fake solver, encode). Checks that every reply is valid JSON that parses
 * back with the strict parser (so nothing non-finite was written).
 */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "fake_solver.h"
#include "json.h"
#include "mpc_protocol.h"
#include "mpc_session.h"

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
        if (e == MPCJ_ERROR || ++guard > 1000000)
            abort(); /* the server produced invalid JSON */
    }
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    fake_solver solver;
    mpc_solver_view view;
    double mem[64];
    mpc_proto_work w;
    char out[8192];
    size_t n = 0;
    mpc_action a;

    /* tokenizer alone, with a small string scratch */
    {
        mpcj_parser p;
        char sb[16];
        size_t steps = 0;
        mpcj_init(&p, (const char *)data, size, sb, sizeof sb);
        while (steps++ <= size + 2) {
            mpcj_event e = mpcj_next(&p);
            if (e == MPCJ_END || e == MPCJ_ERROR)
                break;
        }
        if (steps > size + 2)
            abort(); /* every event consumes input: no endless loop */
    }
    fake_solver_init(&solver, &view);
    if (mpc_proto_work_init(&w, &view, mem, 64) != MPC_OK)
        abort();
    a = mpc_json_handle(&w, (const char *)data, size, (size & 1) != 0, out, sizeof out, &n);
    if (a == MPC_ACTION_REPLY) {
        if (n == 0 || n >= sizeof out)
            abort();
        /* valid JSON cannot hold NaN/Inf: the strict parser rejects both,
         * and numbers beyond the double range */
        check_json(out, n);
    } else if (n != 0) {
        abort();
    }
    return 0;
}
