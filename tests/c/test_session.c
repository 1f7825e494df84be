/*
 * test_session.c - the server's authentication policy (mpc_auth.h: epochs,
 * counters and their window, the binding of a client id to its source,
 * what forgetting a client does) and its sessions (mpc_session.h: the client
 * table, admission, the queueing bound, per-client warm starts and the reset
 * between clients), without any socket: the calls the transport makes, made
 * directly, against the fake solver.
 */
#define _POSIX_C_SOURCE 200809L
#include <stdio.h>
#include <string.h>

#include "fake_solver.h"
#include "mpc_auth.h"
#include "mpc_protocol.h"
#include "mpc_session.h"

#include "check.h"

#define BASE 0x1122334455667788ULL /* an epoch base */
#define MAX_CLIENTS 3

/* A source named by the transport: protocol, family, port, address (the last byte varies). */
static void source(unsigned char src[MPC_AUTH_SOURCE_SIZE], int proto, int port, int host)
{
    memset(src, 0, MPC_AUTH_SOURCE_SIZE);
    src[0] = (unsigned char)proto;
    src[1] = 4;
    src[2] = (unsigned char)(port & 0xFF);
    src[3] = (unsigned char)(port >> 8);
    src[4] = 127;
    src[7] = (unsigned char)host;
}

/* ------------------------------------------------------------ policy */

static void test_policy_new_client(void)
{
    mpc_auth_epochs e = {BASE, 0};
    unsigned char src[MPC_AUTH_SOURCE_SIZE];
    source(src, 1, 5000, 1);
    CHECK(mpc_auth_epoch(&e) == BASE, "epoch of generation 0");
    CHECK(mpc_auth_check(&e, NULL, 7, BASE, 1, src) == MPC_ADMIT_OK, "new client, current epoch");
    CHECK(mpc_auth_check(&e, NULL, 7, 0, 1, src) == MPC_ADMIT_EPOCH, "epoch 0 (not learnt yet)");
    CHECK(mpc_auth_check(&e, NULL, 7, BASE + 1, 1, src) == MPC_ADMIT_EPOCH, "a future epoch");
    CHECK(mpc_auth_check(&e, NULL, 7, BASE - 1, 1, src) == MPC_ADMIT_EPOCH, "an earlier run's");
    CHECK(mpc_auth_check(&e, NULL, 0, BASE, 1, src) == MPC_ADMIT_RANGE, "client id 0");
    CHECK(mpc_auth_check(&e, NULL, 7, BASE, 0, src) == MPC_ADMIT_RANGE, "counter 0");
    CHECK(mpc_auth_check(&e, NULL, 7, BASE, MPC_AUTH_COUNTER_MAX, src) == MPC_ADMIT_OK, "2^53");
    CHECK(mpc_auth_check(&e, NULL, 7, BASE, MPC_AUTH_COUNTER_MAX + 1, src) == MPC_ADMIT_RANGE,
          "2^53 + 1");
    /* the range comes first: a counter out of range is refused whatever the epoch */
    CHECK(mpc_auth_check(&e, NULL, 7, 0, 0, src) == MPC_ADMIT_RANGE, "range before epoch");
}

static void test_policy_window(void)
{
    mpc_auth_epochs e = {BASE, 0};
    mpc_auth_client c;
    unsigned char src[MPC_AUTH_SOURCE_SIZE];
    source(src, 1, 5000, 1);
    memset(&c, 0, sizeof c);
    mpc_auth_accept(&e, &c, 100, src);
    CHECK(c.admitted && c.admit_gen == 0 && c.counter == 100 && c.window == 1, "admitted");
    CHECK(memcmp(c.src, src, sizeof src) == 0, "bound to its source");
    CHECK(mpc_auth_check(&e, &c, 7, BASE, 100, src) == MPC_ADMIT_REPLAY, "100 again");
    CHECK(mpc_auth_check(&e, &c, 7, BASE, 101, src) == MPC_ADMIT_OK, "101");
    CHECK(mpc_auth_check(&e, &c, 7, BASE, 99, src) == MPC_ADMIT_OK, "99: inside the window");
    CHECK(mpc_auth_check(&e, &c, 7, BASE, 100 - (MPC_AUTH_WINDOW - 1), src) == MPC_ADMIT_OK,
          "the window's oldest");
    CHECK(mpc_auth_check(&e, &c, 7, BASE, 100 - MPC_AUTH_WINDOW, src) == MPC_ADMIT_REPLAY,
          "below the window");
    mpc_auth_accept(&e, &c, 99, src);
    CHECK(c.counter == 100 && c.window == 3, "99 recorded below the largest: window %llx",
          (unsigned long long)c.window);
    CHECK(mpc_auth_check(&e, &c, 7, BASE, 99, src) == MPC_ADMIT_REPLAY, "99 again");
    mpc_auth_accept(&e, &c, 150, src);
    CHECK(c.counter == 150 && c.window == ((3ULL << 50) | 1), "shifted by 50");
    CHECK(mpc_auth_check(&e, &c, 7, BASE, 100, src) == MPC_ADMIT_REPLAY, "100 still seen");
    CHECK(mpc_auth_check(&e, &c, 7, BASE, 98, src) == MPC_ADMIT_OK, "98 never seen");
    mpc_auth_accept(&e, &c, 150 + MPC_AUTH_WINDOW, src);
    CHECK(c.window == 1, "a jump of a whole window clears it");
    CHECK(mpc_auth_check(&e, &c, 7, BASE, 150, src) == MPC_ADMIT_REPLAY, "150 below the window");
}

static void test_policy_source_and_epochs(void)
{
    mpc_auth_epochs e = {BASE, 0};
    mpc_auth_client a, other;
    unsigned char src[MPC_AUTH_SOURCE_SIZE], port2[MPC_AUTH_SOURCE_SIZE];
    unsigned char host2[MPC_AUTH_SOURCE_SIZE];
    source(src, 1, 5000, 1);
    source(port2, 1, 5001, 1);
    source(host2, 1, 5000, 2);
    memset(&a, 0, sizeof a);
    memset(&other, 0, sizeof other);
    mpc_auth_accept(&e, &a, 1, src);
    CHECK(mpc_auth_check(&e, &a, 7, BASE, 2, port2) == MPC_ADMIT_SOURCE, "another port");
    CHECK(mpc_auth_check(&e, &a, 7, BASE, 2, host2) == MPC_ADMIT_SOURCE, "another address");
    CHECK(mpc_auth_check(&e, &a, 7, 0, 2, host2) == MPC_ADMIT_SOURCE, "source before epoch");
    /* forgetting a client never admitted starts no epoch; forgetting one admitted does */
    mpc_auth_forget(&e, &other);
    CHECK(e.generation == 0, "an unauthenticated client forgotten: same epoch");
    mpc_auth_accept(&e, &other, 5, host2);
    mpc_auth_forget(&e, &other);
    CHECK(e.generation == 1 && mpc_auth_epoch(&e) == BASE + 1, "a new epoch");
    CHECK(!other.admitted && other.counter == 0, "forgotten: cleared");
    /* a known client may sign for any epoch since its admission; a new one for the current */
    CHECK(mpc_auth_check(&e, &a, 7, BASE, 2, src) == MPC_ADMIT_OK, "known: its own epoch");
    CHECK(mpc_auth_check(&e, &a, 7, BASE + 1, 2, src) == MPC_ADMIT_OK, "known: the current");
    CHECK(mpc_auth_check(&e, &a, 7, BASE + 2, 2, src) == MPC_ADMIT_EPOCH, "known: a future");
    CHECK(mpc_auth_check(&e, NULL, 9, BASE, 1, host2) == MPC_ADMIT_EPOCH, "new: an old epoch");
    CHECK(mpc_auth_check(&e, NULL, 9, BASE + 1, 1, host2) == MPC_ADMIT_OK, "new: the current");
    memset(&other, 0, sizeof other);
    mpc_auth_accept(&e, &other, 1, host2);
    CHECK(other.admit_gen == 1, "admitted in generation 1");
    CHECK(mpc_auth_check(&e, &other, 9, BASE, 2, host2) == MPC_ADMIT_EPOCH,
          "an epoch before its admission");
}

/* ------------------------------------------------------------ sessions */

/* The fake solver (first: the view's solver pointer is the fixture's), its view, protocol work
 * memory and a session table. */
typedef struct {
    fake_solver solver;
    int resets;                /* calls of the view's reset */
    mpc_solver_view view;
    double mem[64];
    mpc_proto_work w;
    mpc_session_client clients[MAX_CLIENTS];
    double z[MAX_CLIENTS * FAKE_NZ];
    mpc_sessions s;
} fixture;

/* The view's reset, counted. */
static void count_reset(void *solver)
{
    fixture *f = (fixture *)solver;
    f->resets++;
    fake_solver_reset(&f->solver);
}

static void fixture_init(fixture *f, int max_queue_ms)
{
    fake_solver_init(&f->solver, &f->view);
    f->resets = 0;
    f->view.solver = f;
    f->view.reset = count_reset;
    CHECK(mpc_proto_work_init(&f->w, &f->view, f->mem, 64) == MPC_OK, "work init");
    CHECK(mpc_sessions_doubles(&f->view, MAX_CLIENTS) == MAX_CLIENTS * FAKE_NZ, "table size");
    CHECK(mpc_sessions_init(&f->s, &f->view, f->clients, MAX_CLIENTS, f->z,
                            sizeof f->z / sizeof f->z[0], max_queue_ms, BASE) == MPC_OK,
          "sessions init");
}

/* Decode a UDP solve request of parameters p (and a guess z0, or NULL) into f->w. */
static void decode_run(fixture *f, const double *p, const double *z0, uint32_t max_age_ms)
{
    unsigned char b[256];
    mpc_udp_frame fr;
    size_t n = mpc_udp_encode_solve_request(b, sizeof b, 1, p, 3, z0, z0 ? 4 : 0, NULL, 0, NULL);
    b[MPC_UDP_AT_REQ_MAX_AGE] = (unsigned char)max_age_ms;
    mpc_udp_read_frame(b, n, &fr);
    CHECK(mpc_udp_decode_request(&f->w, &fr, 0) == 0 && f->w.req.max_age_ms == max_age_ms,
          "decode: %s", f->w.err.message);
}

/* Solve p for client id (looked up by id) after age_ms of queueing; returns the cost or -1. */
static double solve(fixture *f, const unsigned char *id, const double *p, const double *z0,
                    uint32_t max_age_ms, double age_ms)
{
    decode_run(f, p, z0, max_age_ms);
    if (mpc_session_solve(&f->s, NULL, id, age_ms, &f->w) != 0)
        return -1.0;
    return f->w.info.cost;
}

static void test_session_warm_starts(void)
{
    fixture f;
    unsigned char a[MPC_SESSION_ID_SIZE], b[MPC_SESSION_ID_SIZE];
    const double p[3] = {1, 2, 3}, bad[3] = {999, 0, 0}, z0[4] = {1, 2, 3, 4};
    mpc_session_client *ca;
    fixture_init(&f, 50);
    source(a, MPC_SESSION_UDP, 4000, 1);
    source(b, MPC_SESSION_UDP, 4001, 1);
    /* a first solve starts from a reset solver: z = (1, 2, 3, 3) from zeros */
    CHECK(solve(&f, a, p, NULL, 0, 0.0) == 23.0 && f.resets == 1, "cold start");
    ca = mpc_session_find(&f.s, a);
    CHECK(ca && ca->has_z && ca->z[3] == 3.0, "its solution remembered");
    /* again: from its own solution shifted by one stage, (3, 3, 3, 3) */
    CHECK(solve(&f, a, p, NULL, 0, 0.0) == 5.0 && f.resets == 1, "warm start shifted, no reset");
    /* another client starts from a reset solver, not from a's solution */
    CHECK(solve(&f, b, p, NULL, 0, 0.0) == 23.0 && f.resets == 2, "b: no warm start of a's");
    /* and a from its own again (the solver reset first: b solved last) */
    CHECK(solve(&f, a, p, NULL, 0, 0.0) == 5.0 && f.resets == 3,
          "a: the solver reset (b solved last), then its own warm start");
    /* a guess of its own is used as given */
    CHECK(solve(&f, a, p, z0, 0, 0.0) == 1.0 && f.resets == 3, "explicit guess");
    /* a failed solve changes nothing of the client's */
    CHECK(solve(&f, a, bad, NULL, 0, 0.0) == -1.0 && f.w.err.code == MPC_CODE_SOLVE_FAILED,
          "solver failure: %d", f.w.err.code);
    CHECK(ca->z[0] == 1.0 && ca->z[3] == 3.0, "the failed solve left the solution");
    CHECK(f.solver.solves == 5, "%ld solves", f.solver.solves);
}

static void test_session_stale(void)
{
    fixture f;
    unsigned char a[MPC_SESSION_ID_SIZE];
    const double p[3] = {1, 2, 3};
    fixture_init(&f, 50);
    source(a, MPC_SESSION_UDP, 4000, 1);
    CHECK(solve(&f, a, p, NULL, 0, 60.0) == -1.0 && f.w.err.code == MPC_CODE_STALE,
          "60 ms over a bound of 50: %s", f.w.err.message);
    CHECK(strstr(f.w.err.message, "waited 60.0 ms") && strstr(f.w.err.message, "bound of 50 ms"),
          "message: %s", f.w.err.message);
    CHECK(f.s.stale == 1 && f.solver.solves == 0, "not solved");
    CHECK(mpc_session_find(&f.s, a) == NULL, "a stale request makes no client");
    /* the request's own bound, when smaller, wins; a larger one does not */
    CHECK(solve(&f, a, p, NULL, 10, 20.0) == -1.0 && f.w.err.code == MPC_CODE_STALE, "own 10 ms");
    CHECK(solve(&f, a, p, NULL, 100, 60.0) == -1.0 && f.w.err.code == MPC_CODE_STALE,
          "own 100 ms: the server's 50 stand");
    CHECK(solve(&f, a, p, NULL, 100, 40.0) == 23.0, "within both bounds");
    CHECK(f.s.stale == 3 && f.solver.solves == 1, "%lu stale", f.s.stale);
    /* without a server bound the request's own is the only one */
    fixture_init(&f, 0);
    CHECK(solve(&f, a, p, NULL, 0, 1e6) == 23.0, "no bound at all");
    CHECK(solve(&f, a, p, NULL, 10, 11.0) == -1.0 && f.w.err.code == MPC_CODE_STALE,
          "own bound alone");
}

static void test_session_table(void)
{
    fixture f;
    unsigned char id[4][MPC_SESSION_ID_SIZE];
    const double p[3] = {1, 2, 3};
    int i;
    fixture_init(&f, 0);
    for (i = 0; i < 4; i++)
        source(id[i], MPC_SESSION_UDP, 4000 + i, 1);
    for (i = 0; i < 3; i++)
        CHECK(solve(&f, id[i], p, NULL, 0, 0.0) == 23.0, "client %d", i);
    /* client 0 used again: client 1 is the least recently used, and goes for client 3 */
    CHECK(solve(&f, id[0], p, NULL, 0, 0.0) == 5.0, "client 0 warm");
    CHECK(solve(&f, id[3], p, NULL, 0, 0.0) == 23.0, "client 3");
    CHECK(mpc_session_find(&f.s, id[1]) == NULL, "client 1 forgotten");
    CHECK(mpc_session_find(&f.s, id[0]) && mpc_session_find(&f.s, id[2]), "0 and 2 kept");
    CHECK(f.s.epochs.generation == 0, "no authenticated client forgotten: same epoch");
    /* client 1 comes back as new: cold */
    CHECK(solve(&f, id[1], p, NULL, 0, 0.0) == 23.0, "client 1 cold again");
}

static void test_session_admission(void)
{
    fixture f;
    unsigned char src[3][MPC_AUTH_SOURCE_SIZE], kid[MPC_SESSION_ID_SIZE];
    mpc_session_client *c = NULL, *x = NULL;
    const double p[3] = {1, 2, 3};
    int i;
    fixture_init(&f, 0);
    for (i = 0; i < 3; i++)
        source(src[i], MPC_SESSION_UDP, 6000 + i, 1);
    /* refusals change nothing */
    CHECK(mpc_session_admit(&f.s, MPC_SESSION_UDP, 11, 0, 1, src[0], &c) == MPC_ADMIT_EPOCH,
          "epoch 0");
    CHECK(mpc_session_admit(&f.s, MPC_SESSION_UDP, 0, BASE, 1, src[0], &c) == MPC_ADMIT_RANGE,
          "client 0");
    mpc_session_keyed_id(kid, MPC_SESSION_UDP, 11);
    CHECK(mpc_session_find(&f.s, kid) == NULL && c == NULL, "no entry for refused requests");
    /* admitted: the entry is the signed id's, with its counter */
    CHECK(mpc_session_admit(&f.s, MPC_SESSION_UDP, 11, BASE, 5, src[0], &x) == MPC_ADMIT_OK &&
              x == mpc_session_find(&f.s, kid), "client 11 admitted");
    CHECK(x->auth.counter == 5 && memcmp(x->auth.src, src[0], MPC_AUTH_SOURCE_SIZE) == 0,
          "counter and source kept");
    CHECK(mpc_session_admit(&f.s, MPC_SESSION_UDP, 11, BASE, 5, src[0], &c) == MPC_ADMIT_REPLAY,
          "replay");
    CHECK(mpc_session_admit(&f.s, MPC_SESSION_UDP, 11, BASE, 6, src[1], &c) == MPC_ADMIT_SOURCE,
          "the id from another source");
    CHECK(x->auth.counter == 5, "refusals left the counter at %llu",
          (unsigned long long)x->auth.counter);
    /* the same id over TCP is another client */
    CHECK(mpc_session_admit(&f.s, MPC_SESSION_TCP, 11, BASE, 5, src[1], &c) == MPC_ADMIT_OK &&
              c != x, "protocols apart");
    /* a session solve for the admitted client uses its entry */
    decode_run(&f, p, NULL, 0);
    CHECK(mpc_session_solve(&f.s, x, NULL, 0.0, &f.w) == 0 && x->has_z, "solved for 11");
    /* a third client fills the table, a fourth forgets the least recently used (11, UDP):
     * a new epoch, in which 11's old requests are refused; the clients kept keep going */
    CHECK(mpc_session_admit(&f.s, MPC_SESSION_UDP, 12, BASE, 1, src[2], &c) == MPC_ADMIT_OK, "12");
    CHECK(mpc_session_admit(&f.s, MPC_SESSION_UDP, 13, BASE, 1, src[2], &c) == MPC_ADMIT_OK, "13");
    CHECK(f.s.epochs.generation == 1 && mpc_session_find(&f.s, kid) == NULL,
          "11 forgotten, generation %lu", f.s.epochs.generation);
    CHECK(c->auth.admit_gen == 0, "13 admitted in the generation it signed for");
    CHECK(mpc_session_admit(&f.s, MPC_SESSION_UDP, 11, BASE, 6, src[0], &x) == MPC_ADMIT_EPOCH,
          "11's old epoch refused");
    CHECK(mpc_session_admit(&f.s, MPC_SESSION_UDP, 12, BASE, 2, src[2], &c) == MPC_ADMIT_OK,
          "12 keeps its epoch");
    CHECK(mpc_session_admit(&f.s, MPC_SESSION_UDP, 13, BASE + 1, 2, src[2], &c) == MPC_ADMIT_OK,
          "13 may sign for the new epoch");
    CHECK(mpc_session_admit(&f.s, MPC_SESSION_UDP, 11, BASE + 1, 6, src[0], &x) == MPC_ADMIT_OK &&
              !x->has_z, "11 admitted again as a new client, without a warm start");
}

int main(void)
{
    test_policy_new_client();
    test_policy_window();
    test_policy_source_and_epochs();
    test_session_warm_starts();
    test_session_stale();
    test_session_table();
    test_session_admission();
    printf("test_session: %d checks, %d failures\n", checks, failures);
    return failures ? 1 : 0;
}
