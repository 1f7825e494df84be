/*
 * mpc_session.h - the server's sessions: what it remembers of each client
 * (its warm start, its authentication state) and the solve of a decoded
 * request for one client, called directly by the transport with everything
 * it needs as arguments (no hooks, no "current request").
 *
 * Layers of the server, each using only those below it: the codec
 * (mpc_protocol.h) and the authentication primitives and policy
 * (mpc_auth.h); these sessions; the transport (mpc_server.h: sockets, poll
 * rounds, fairness, rate limits).
 *
 * All memory is the caller's (a client table and nz doubles per client);
 * nothing here allocates, keeps global state or touches a socket.
 */
#ifndef MPC_SESSION_H
#define MPC_SESSION_H

#include "mpc_namespace.h" /* first: the prefixed names of the runtime's symbols */

#include <stddef.h>
#include <stdint.h>

#include "mpc_auth.h"
#include "mpc_protocol.h"
#include "mpc_types.h"

#ifdef __cplusplus
extern "C" {
#endif

/*
 * Client ids (MPC_SESSION_ID_SIZE bytes). Without a key a client is its source, as the
 * transport names it: protocol, family (4 or 6), port (2 bytes; 0 for TCP), 16 address bytes.
 * With a key it is the client id it signs (MPC_SESSION_KEYED | protocol, then the 8 id bytes
 * at byte 4), bound to the source of its first admitted request.
 */
#define MPC_SESSION_ID_SIZE MPC_AUTH_SOURCE_SIZE
#define MPC_SESSION_UDP 1       /* protocol byte of a UDP client */
#define MPC_SESSION_TCP 2       /* protocol byte of a TCP client */
#define MPC_SESSION_KEYED 0x10  /* with a protocol: a signed client id */

/* A client remembered: its warm start and its authentication state. */
typedef struct {
    unsigned char id[MPC_SESSION_ID_SIZE]; /* its id (above) */
    int used;                   /* 1 when the slot holds a client */
    unsigned long serial;       /* unique per client ever seen (0: none) */
    unsigned long last_use;     /* LRU clock */
    mpc_auth_client auth;       /* counters, window, bound source (with a key) */
    int has_z;                  /* 1 once a solve for this client finished */
    double *z;                  /* its last solution (nz) */
} mpc_session_client;

/* The client table of one server and the state its solves share. */
typedef struct {
    const mpc_solver_view *view;  /* the solver served */
    mpc_session_client *clients;  /* max_clients entries */
    int max_clients;              /* size of the table, LRU */
    int max_queue_ms;             /* the server's queueing bound (0: none) */
    unsigned long clock;          /* LRU clock */
    unsigned long serials;        /* serials handed out */
    unsigned long last_solved;    /* serial of the client whose solve the solver holds (0: none) */
    mpc_auth_epochs epochs;       /* this run's epochs */
    unsigned long stale;          /* requests refused as stale */
} mpc_sessions;

/* Doubles of memory mpc_sessions_init() needs for max_clients clients (0 on overflow). */
size_t mpc_sessions_doubles(const mpc_solver_view *view, int max_clients);

/*
 * Set up s over caller memory: clients (max_clients entries) and z_mem (n doubles, at least
 * mpc_sessions_doubles()). epoch_base: this run's random epoch base. Returns MPC_OK,
 * MPC_ERR_NULL_ARGUMENT, MPC_ERR_DIMENSION or MPC_ERR_WORKSPACE.
 */
int mpc_sessions_init(mpc_sessions *s, const mpc_solver_view *view,
                      mpc_session_client *clients, int max_clients, double *z_mem, size_t n,
                      int max_queue_ms, uint64_t epoch_base);

/* The entry of id without marking it used, or NULL. */
mpc_session_client *mpc_session_find(mpc_sessions *s, const unsigned char *id);

/*
 * The entry of id (marked used), or NULL; create: take a free slot, or forget the least
 * recently used client (mpc_auth_forget: a new epoch when it was authenticated).
 */
mpc_session_client *mpc_session_get(mpc_sessions *s, const unsigned char *id, int create);

/* Fill id with the keyed id of signed client id `client` over protocol proto. */
void mpc_session_keyed_id(unsigned char id[MPC_SESSION_ID_SIZE], int proto, uint64_t client);

/*
 * Admit an authenticated request (its tag already checked) of client id `client` over
 * protocol proto from source src, signed for `epoch` with `counter` (mpc_auth_check). On
 * MPC_ADMIT_OK the client's entry (created if new, the counter recorded) is in *out; any other
 * verdict changes nothing.
 */
mpc_admit mpc_session_admit(mpc_sessions *s, int proto, uint64_t client, uint64_t epoch,
                            uint64_t counter, const unsigned char src[MPC_AUTH_SOURCE_SIZE],
                            mpc_session_client **out);

/*
 * Solve the Run request decoded into w for client c (NULL: the entry of id, created if new),
 * a request that waited age_ms before it was read. Refused with error 1002 (w->err) when
 * age_ms exceeds its bound (the request's own max_age_ms when smaller than the server's).
 * Without an initial guess the client's last solution shifted by one stage is the start; when
 * another client solved last the solver is reset first, so neither its warm start nor the
 * guard's previous plan leaks between clients. A finished solve is remembered as the client's.
 * Returns 0 (w->z, w->y, w->info filled and finite) or -1 with w->err set.
 */
int mpc_session_solve(mpc_sessions *s, mpc_session_client *c, const unsigned char *id,
                      double age_ms, mpc_proto_work *w);

/* ------------------------------------------------------------ without sessions */

/*
 * Solve w->req (kind MPC_REQ_RUN) with the view as it asks, no client table. Returns 0 with
 * w->z, w->y, w->info filled and all finite, or -1 with w->err set (code 2000 or 3004).
 */
int mpc_proto_solve(mpc_proto_work *w);

/* One JSON request read into w (0 from mpc_json_parse_request) answered without sessions. */
mpc_action mpc_json_respond(mpc_proto_work *w, int allow_kill, char *out, size_t cap,
                            size_t *out_len);

/*
 * Handle one complete JSON request without sessions: parse, check, solve, encode. Writes the
 * reply (success or error) into out and its length into *out_len. allow_kill: 0 answers Kill
 * with error 1000.
 */
mpc_action mpc_json_handle(mpc_proto_work *w, const char *text, size_t len,
                           int allow_kill, char *out, size_t cap, size_t *out_len);

/*
 * Handle one request datagram without sessions: decode, check, solve, encode. Every input
 * gets a reply (error replies included). Returns the reply length (0 only if
 * cap < mpc_udp_reply_capacity()).
 */
size_t mpc_udp_handle(mpc_proto_work *w, const unsigned char *in, size_t len,
                      unsigned char *out, size_t cap);

#ifdef __cplusplus
}
#endif
#endif /* MPC_SESSION_H */
