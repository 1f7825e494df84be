/*
 * mpc_session.c - the client table, admission of authenticated requests
 * and the solve of one request for one client (see mpc_session.h).
 */
#define _POSIX_C_SOURCE 200809L
#include "mpc_session.h"

#include <math.h>
#include <string.h>

static size_t dim(int n) { return n > 0 ? (size_t)n : 0; }

/* ------------------------------------------------------------ the table */

size_t mpc_sessions_doubles(const mpc_solver_view *view, int max_clients)
{
    size_t nz;
    if (!view || max_clients < 0)
        return 0;
    nz = dim(view->nz);
    if (nz != 0 && (size_t)max_clients > ((size_t)-1) / nz)
        return 0;
    return (size_t)max_clients * nz;
}

int mpc_sessions_init(mpc_sessions *s, const mpc_solver_view *view,
                      mpc_session_client *clients, int max_clients, double *z_mem, size_t n,
                      int max_queue_ms, uint64_t epoch_base)
{
    int i;
    if (!s || !view || !clients || !z_mem)
        return MPC_ERR_NULL_ARGUMENT;
    if (view->nz <= 0 || max_clients < 1 || max_queue_ms < 0)
        return MPC_ERR_DIMENSION;
    if (n < mpc_sessions_doubles(view, max_clients))
        return MPC_ERR_WORKSPACE;
    memset(s, 0, sizeof *s);
    memset(clients, 0, sizeof *clients * (size_t)max_clients);
    s->view = view;
    s->clients = clients;
    s->max_clients = max_clients;
    s->max_queue_ms = max_queue_ms;
    s->epochs.base = epoch_base;
    for (i = 0; i < max_clients; i++)
        clients[i].z = z_mem + (size_t)i * (size_t)view->nz;
    return MPC_OK;
}

mpc_session_client *mpc_session_find(mpc_sessions *s, const unsigned char *id)
{
    int i;
    for (i = 0; i < s->max_clients; i++)
        if (s->clients[i].used && memcmp(s->clients[i].id, id, MPC_SESSION_ID_SIZE) == 0)
            return &s->clients[i];
    return NULL;
}

mpc_session_client *mpc_session_get(mpc_sessions *s, const unsigned char *id, int create)
{
    int i, victim = 0;
    mpc_session_client *c = mpc_session_find(s, id);
    if (c) {
        c->last_use = ++s->clock;
        return c;
    }
    if (!create)
        return NULL;
    for (i = 0; i < s->max_clients; i++) {
        c = &s->clients[i];
        if (!c->used) {
            victim = i;
            break;
        }
        if (c->last_use < s->clients[victim].last_use)
            victim = i;
    }
    c = &s->clients[victim];
    /* the client forgotten: with a key, a new epoch (mpc_auth_forget) */
    mpc_auth_forget(&s->epochs, &c->auth);
    memcpy(c->id, id, MPC_SESSION_ID_SIZE);
    c->used = 1;
    c->serial = ++s->serials;
    c->last_use = ++s->clock;
    c->has_z = 0;
    return c;
}

void mpc_session_keyed_id(unsigned char id[MPC_SESSION_ID_SIZE], int proto, uint64_t client)
{
    int i;
    memset(id, 0, MPC_SESSION_ID_SIZE);
    id[0] = (unsigned char)(MPC_SESSION_KEYED | proto);
    for (i = 0; i < 8; i++)
        id[4 + i] = (unsigned char)(client >> (8 * i));
}

mpc_admit mpc_session_admit(mpc_sessions *s, int proto, uint64_t client, uint64_t epoch,
                            uint64_t counter, const unsigned char src[MPC_AUTH_SOURCE_SIZE],
                            mpc_session_client **out)
{
    unsigned char id[MPC_SESSION_ID_SIZE];
    mpc_session_client *c;
    mpc_admit verdict;
    mpc_session_keyed_id(id, proto, client);
    c = mpc_session_find(s, id);
    verdict = mpc_auth_check(&s->epochs, c ? &c->auth : NULL, client, epoch, counter, src);
    if (verdict != MPC_ADMIT_OK)
        return verdict;
    if (c) {
        c->last_use = ++s->clock;
        mpc_auth_accept(&s->epochs, &c->auth, counter, src);
    } else {
        /* admitted in the generation it signed for, before a slot is freed for it (which
         * may forget another client and so start a new epoch) */
        mpc_auth_client fresh;
        memset(&fresh, 0, sizeof fresh);
        mpc_auth_accept(&s->epochs, &fresh, counter, src);
        c = mpc_session_get(s, id, 1);
        c->auth = fresh;
    }
    *out = c;
    return MPC_ADMIT_OK;
}

/* ------------------------------------------------------------ solves */

int mpc_session_solve(mpc_sessions *s, mpc_session_client *c, const unsigned char *id,
                      double age_ms, mpc_proto_work *w)
{
    const mpc_solver_view *v = s->view;
    int bound = s->max_queue_ms;
    if (w->req.max_age_ms > 0 && (bound == 0 || w->req.max_age_ms < (uint32_t)bound))
        bound = (int)w->req.max_age_ms;
    if (bound > 0 && age_ms > (double)bound) {
        s->stale++;
        return mpc_proto_fail(w, MPC_CODE_STALE,
                              "stale request: waited %.1f ms before its solve, longer than its "
                              "bound of %d ms; not solved", age_ms, bound);
    }
    if (!c)
        c = mpc_session_get(s, id, 1);
    /* The solver's own warm start (and the guard's previous plan) belong to the client that
     * solved last: anyone else starts from its own solution, or from a reset solver. */
    if (!c->has_z || c->serial != s->last_solved) {
        if (v->reset)
            v->reset(v->solver);
        s->last_solved = 0;
    }
    /* without a guess: the client's last solution shifted by one stage (u_1 .. u_{N-1},
     * u_{N-1}), as the solver's own warm start; the solver projects it onto its set */
    if (!w->req.has_z0 && c->has_z) {
        size_t nz = (size_t)v->nz, nu = (size_t)v->nu;
        if (nu == 0 || nu > nz)
            nu = 0; /* no stages known: the solution as it is */
        memcpy(w->z0, c->z + nu, sizeof(double) * (nz - nu));
        memcpy(w->z0 + (nz - nu), c->z + (nz - nu), sizeof(double) * nu);
        w->req.has_z0 = 1;
    }
    if (mpc_proto_solve(w) != 0)
        return -1;
    memcpy(c->z, w->z, sizeof(double) * (size_t)v->nz);
    c->has_z = 1;
    s->last_solved = c->serial;
    return 0;
}

/* ------------------------------------------------------------ without sessions */

static int all_finite(const double *x, size_t n, size_t *bad)
{
    size_t i;
    for (i = 0; i < n; i++) {
        if (!isfinite(x[i])) {
            *bad = i;
            return 0;
        }
    }
    return 1;
}

int mpc_proto_solve(mpc_proto_work *w)
{
    const mpc_solver_view *v = w->view;
    mpc_info *info = &w->info;
    int rc;
    size_t bad = 0;
    const char *field = NULL;

    memset(info, 0, sizeof *info);
    rc = v->solve(v->solver, w->p, w->req.has_z0 ? w->z0 : NULL,
                  w->req.has_y0 ? w->y0 : NULL, w->req.has_q0 ? &w->req.q0 : NULL,
                  w->z, w->y, info);
    if (rc == MPC_ERR_PARAMETER_RANGE && info->error_index >= 0 && info->error_index < v->np)
        return mpc_proto_fail(w, MPC_CODE_PARAMETER_RANGE,
                              "parameter[%d] (%s) = %.6g is outside the range its block declares",
                              info->error_index,
                              v->parameter_name ? v->parameter_name(info->error_index) : "?",
                              w->p[info->error_index]);
    if (rc != MPC_OK)
        return mpc_proto_fail(w, MPC_CODE_SOLVE_FAILED, "problem solution failed: %s (error %d)",
                              mpc_error_message((mpc_error)rc), rc);
    if (!all_finite(w->z, dim(v->nz), &bad))
        return mpc_proto_fail(w, MPC_CODE_SOLVE_FAILED,
                              "problem solution failed: non-finite solution[%lu] (status %s)",
                              (unsigned long)bad, mpc_status_name(info->status));
    if (!all_finite(w->y, dim(v->ny), &bad))
        return mpc_proto_fail(w, MPC_CODE_SOLVE_FAILED,
                              "problem solution failed: non-finite lagrange_multipliers[%lu] "
                              "(status %s)",
                              (unsigned long)bad, mpc_status_name(info->status));
    if (!isfinite(info->last_problem_norm_fpr)) field = "last_problem_norm_fpr";
    else if (!isfinite(info->delta_y_norm_over_c)) field = "delta_y_norm_over_c";
    else if (!isfinite(info->f2_norm)) field = "f2_norm";
    else if (!isfinite(info->cost)) field = "cost";
    else if (!isfinite(info->penalty)) field = "penalty";
    else if (!isfinite(info->solve_time_ms)) field = "solve_time_ms";
    else if (!isfinite(info->max_violation)) field = "max_violation";
    else if (!isfinite(info->stationarity)) field = "stationarity";
    else if (!isfinite(info->complementarity)) field = "complementarity";
    else if (v->ngroups > MPC_UDP_MAX_GROUPS || (v->ngroups > 0 && !v->group_violations))
        field = "group_violations";
    else {
        int g;
        for (g = 0; g < v->ngroups; ++g)
            if (!isfinite(v->group_violations[g])) field = "group_violations";
    }
    if (field)
        return mpc_proto_fail(w, MPC_CODE_SOLVE_FAILED,
                              "problem solution failed: non-finite %s (status %s)", field,
                              mpc_status_name(info->status));
    if (info->num_outer_iterations < 0 || info->num_inner_iterations < 0)
        return mpc_proto_fail(w, MPC_CODE_SOLVE_FAILED,
                              "problem solution failed: negative iteration count");
    return 0;
}

mpc_action mpc_json_respond(mpc_proto_work *w, int allow_kill, char *out, size_t cap,
                            size_t *out_len)
{
    int rc = w->req.kind == MPC_REQ_RUN ? mpc_proto_solve(w) : 0;
    return mpc_json_encode_result(w, rc, allow_kill, out, cap, out_len);
}

mpc_action mpc_json_handle(mpc_proto_work *w, const char *text, size_t len,
                           int allow_kill, char *out, size_t cap, size_t *out_len)
{
    int rc = mpc_json_parse_request(w, text, len);
    if (rc == 0)
        return mpc_json_respond(w, allow_kill, out, cap, out_len);
    return mpc_json_encode_result(w, rc, allow_kill, out, cap, out_len);
}

size_t mpc_udp_handle(mpc_proto_work *w, const unsigned char *in, size_t len,
                      unsigned char *out, size_t cap)
{
    mpc_udp_frame f;
    int rc;
    mpc_udp_read_frame(in, len, &f);
    rc = mpc_udp_decode_request(w, &f, 0);
    if (rc == 0 && w->req.kind == MPC_REQ_RUN)
        rc = mpc_proto_solve(w);
    return mpc_udp_encode_result(w, rc, out, cap);
}
