/*
 * mpc_server.h - serve one mpc_solver_view over TCP (OpEn-compatible JSON)
 * and UDP (binary datagrams) at once, single-threaded, with poll(): the
 * transport layer of the server (sockets, poll rounds, fairness between
 * the protocols and the connections, rate limits, no reflection). It reads
 * each request once through the codec (mpc_protocol.h), checks its tag and
 * asks the authentication policy (mpc_auth.h), and calls the sessions
 * (mpc_session.h) directly to solve it.
 *
 * All buffers are allocated by mpc_server_open(); serving a request
 * allocates nothing. The library keeps no global state: a program that
 * wants signals to stop the server passes a flag or a callback.
 */
#ifndef MPC_SERVER_H
#define MPC_SERVER_H

#include "mpc_namespace.h" /* first: the prefixed names of the runtime's symbols */

#include <signal.h>
#include <stddef.h>

#include "mpc_auth.h"
#include "mpc_protocol.h"
#include "mpc_session.h"
#include "mpc_types.h"

#ifdef __cplusplus
extern "C" {
#endif

#define MPC_SERVER_DEFAULT_BIND "127.0.0.1"        /* loopback only by default */
#define MPC_SERVER_DEFAULT_TCP_PORT 8333            /* OpEn's default port */
#define MPC_SERVER_DEFAULT_UDP_PORT 8334            /* the port after it */
#define MPC_SERVER_DEFAULT_READ_TIMEOUT_MS 2000     /* whole request must arrive within this */
#define MPC_SERVER_DEFAULT_MAX_REQUEST (1024 * 1024)/* bytes of one TCP request */
#define MPC_SERVER_DEFAULT_MAX_CONNECTIONS 16       /* TCP connections served at once */
#define MPC_SERVER_UDP_BURST 64                     /* datagrams handled per poll() round */
#define MPC_SERVER_DEFAULT_MAX_QUEUE_MS 50          /* a request older than this is not solved */
#define MPC_SERVER_DEFAULT_MAX_PER_ADDRESS 8        /* TCP connections per source address */
#define MPC_SERVER_DEFAULT_MAX_CLIENTS 64           /* clients remembered (warm start, counter) */
#define MPC_SERVER_DEFAULT_MEMORY_BUDGET (64UL * 1024 * 1024) /* bytes of all request buffers */
#define MPC_SERVER_LIMIT_SLOTS 16                   /* sources whose error replies are rate-limited */
#define MPC_SERVER_LIMIT_BURST 32.0                 /* error replies a source may get at once */
#define MPC_SERVER_LIMIT_RATE 100.0                 /* ... and per second after that */
#define MPC_SERVER_LIMIT_ALL_BURST 256.0            /* error replies to all sources at once */
#define MPC_SERVER_LIMIT_ALL_RATE 1000.0            /* ... and per second after that */
#define MPC_SERVER_ROUND_BYTES (1024 * 1024)        /* TCP bytes read per poll round, at most */
#define MPC_SERVER_ROUND_CONN_BYTES (256 * 1024)    /* TCP bytes read per connection per round */
#define MPC_SERVER_ROUND_MS 5.0                     /* TCP work per round before polling again */

/* Server settings; mpc_server_default_options() fills the defaults. */
typedef struct {
    const char *bind_address;   /* numeric IPv4/IPv6 address to bind ("127.0.0.1") */
    int tcp_port;               /* TCP port, 0 disables TCP */
    int udp_port;               /* UDP port, 0 disables UDP */
    int read_timeout_ms;        /* a TCP request (and its reply) must complete within this */
    int allow_kill;             /* 1: {"Kill": n} stops the server; 0 (default): it is refused */
    size_t max_request_bytes;   /* largest TCP request accepted */
    int max_connections;        /* TCP connections served at once (more wait in the backlog) */
    int quiet;                  /* 1: print nothing but the "listening" lines and errors */
    int max_queue_ms;           /* requests that waited longer get error 1002, unsolved (0: no bound) */
    int max_per_address;        /* TCP connections per source address (the oldest is shed) */
    int max_clients;            /* size of the client table (warm starts, counters), LRU */
    size_t memory_budget;       /* bytes all buffers may take together, checked at open */
    const unsigned char *key;   /* 32-byte authentication key (NULL: none), copied at open */
    int insecure;               /* 1: allow a non-loopback bind address without a key */
    /* Stop when *stop_flag becomes nonzero (may be NULL); set it from a signal handler. */
    const volatile sig_atomic_t *stop_flag;
    /* Stop when stop_requested(stop_ctx) returns nonzero (may be NULL); checked every round. */
    int (*stop_requested)(void *stop_ctx);
    void *stop_ctx;             /* argument of stop_requested */
} mpc_server_options;

/* One TCP connection slot. */
typedef struct {
    int fd;                     /* socket, -1 when the slot is free */
    int state;                  /* internal: reading, writing, draining */
    char *in;                   /* request buffer (max_request_bytes) */
    size_t in_len;              /* request bytes received */
    char *out;                  /* reply buffer */
    size_t out_len;             /* reply bytes to send */
    size_t out_sent;            /* reply bytes sent */
    long long deadline_ms;      /* monotonic time when the slot is given up */
    int close_after;            /* 1: close once the reply is sent (client already half-closed) */
    unsigned long accepted;     /* accept sequence number (the oldest reading one is shed) */
    double accepted_ms;         /* monotonic time of accept */
    unsigned char addr[17];     /* source address: family byte, then 16 address bytes */
} mpc_server_conn;

/* Error replies left for one source (a token bucket). */
typedef struct {
    unsigned char addr[17];     /* family byte, then 16 address bytes (0: slot free) */
    double tokens;              /* replies it may get now */
    double last_ms;             /* monotonic time of the last refill */
} mpc_server_limit;

/* A server; fields are internal, use the functions below. */
typedef struct {
    mpc_server_options opt;     /* settings in force */
    const mpc_solver_view *view;/* the solver served */
    mpc_proto_work work;        /* protocol work memory */
    double *work_mem;           /* backing store of work */
    int tcp_fd;                 /* listening TCP socket, -1 if disabled */
    int udp_fd;                 /* UDP socket, -1 if disabled */
    int tcp_port;               /* TCP port actually bound */
    int udp_port;               /* UDP port actually bound */
    mpc_server_conn *conns;     /* max_connections slots */
    size_t reply_cap;           /* size of each conn's out buffer */
    unsigned char *udp_in;      /* datagram receive buffer (64 KiB) */
    unsigned char *udp_out;     /* datagram reply buffer */
    size_t udp_out_cap;         /* its size */
    void *pollfds;              /* struct pollfd array (2 + max_connections) */
    int *poll_slot;             /* connection slot of each pollfd entry */
    long long accept_resume_ms; /* accept() paused until then after running out of fds */
    int killed;                 /* 1 once a Kill request was accepted */
    unsigned long requests;     /* requests answered (both protocols) */
    mpc_sessions sessions;      /* the clients: warm starts, authentication state */
    mpc_session_client *clients;/* the sessions' table (max_clients entries) */
    double *client_z;           /* their solutions, nz each */
    mpc_proto_work tcp_work;    /* work memory of TCP requests (UDP is served during a parse) */
    double *tcp_work_mem;       /* its backing store */
    mpc_server_limit limits[MPC_SERVER_LIMIT_SLOTS]; /* error replies per source */
    double limit_all_tokens;    /* error replies left for all sources */
    double limit_all_ms;        /* its last refill */
    unsigned char self_id[MPC_SESSION_ID_SIZE]; /* the UDP socket's own address and port */
    int self_wildcard;          /* 1: bound to any address, so the port alone says "self" */
    size_t round_bytes;         /* TCP bytes read in this poll round */
    int rr;                     /* connection slot served first in the next round */
    unsigned long dropped;      /* datagrams not answered (replies, own address, rate limit) */
    int have_key;               /* 1 with a key */
    unsigned char key[32];      /* the key */
    double round_ms;            /* monotonic time the current poll round began */
    unsigned long auth_failures;/* requests refused for authentication */
    unsigned long shed;         /* TCP connections shed */
    unsigned long accepts;      /* connections accepted */
} mpc_server;

/*
 * Bytes of memory a server with these options would allocate for this
 * view (buffers, client table), or 0 if that overflows.
 */
size_t mpc_server_memory_needed(const mpc_solver_view *view, const mpc_server_options *opt);

/* Fill o with the defaults above. */
void mpc_server_default_options(mpc_server_options *o);

/*
 * Check the options (the memory budget, a key for a non-loopback address),
 * allocate buffers, create, bind and listen on the sockets, and print
 * "listening tcp ADDR:PORT" / "listening udp ADDR:PORT" on stdout (flushed).
 * Returns MPC_OK, or a negative mpc_error with a message on stderr; on
 * failure everything opened so far is closed again.
 */
int mpc_server_open(mpc_server *s, const mpc_solver_view *view, const mpc_server_options *opt);

/*
 * Serve until a stop condition: the stop flag or callback, or an accepted
 * Kill request. Returns MPC_OK on a clean stop.
 */
int mpc_server_run(mpc_server *s);

/* Close all sockets and free all buffers (safe after a failed open). */
void mpc_server_close(mpc_server *s);

#ifdef __cplusplus
}
#endif
#endif /* MPC_SERVER_H */
