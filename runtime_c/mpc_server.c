/*
 * mpc_server.c - the transport: a single-threaded poll() server for one
 * solver view, TCP JSON (one request per connection, ended by the client's
 * half-close) and UDP datagrams on the same loop (see mpc_server.h,
 * docs/PROTOCOL.md). Requests are decoded by the codec (mpc_protocol.c),
 * admitted by the authentication policy (mpc_auth.c) and solved by the
 * sessions (mpc_session.c); this file owns the sockets, the poll rounds,
 * the fairness between them, the rate limits and the reflection checks.
 */
#define _POSIX_C_SOURCE 200809L
#include "mpc_server.h"

#include <arpa/inet.h>
#include <limits.h>
#include <errno.h>
#include <fcntl.h>
#include <netdb.h>
#include <netinet/in.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/types.h>
#include <time.h>
#include <unistd.h>

/* Connection states. */
enum {
    CONN_READ = 0,   /* receiving the request until the client half-closes */
    CONN_WRITE = 1,  /* sending the reply */
    CONN_DRAIN = 2   /* reply sent early: discarding input until EOF, then close */
};

/* Longest poll() wait, so stop conditions are seen promptly. */
#define POLL_SLICE_MS 100
/* Reads per connection per round, so one fast client cannot starve UDP. */
#define READS_PER_ROUND 16
/* Connections accepted per round (each may shed an older one). */
#define ACCEPTS_PER_ROUND 32
/* Room the reply buffers keep for an authentication trailer or tag. */
#define AUTH_ROOM 256

/* The control-message type of a receive timestamp is its option's value (Linux, BSDs). */
#if defined(SO_TIMESTAMPNS) && !defined(SCM_TIMESTAMPNS)
#define SCM_TIMESTAMPNS SO_TIMESTAMPNS
#endif
#if defined(SO_TIMESTAMP) && !defined(SCM_TIMESTAMP)
#define SCM_TIMESTAMP SO_TIMESTAMP
#endif

/* Client ids and sources (mpc_session.h): protocol, family, port, address. */
enum { ID_UDP = MPC_SESSION_UDP, ID_TCP = MPC_SESSION_TCP, ID_SIZE = MPC_SESSION_ID_SIZE };

static long long now_ms(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (long long)ts.tv_sec * 1000 + ts.tv_nsec / 1000000;
}

/* Monotonic time in ms with sub-millisecond resolution. */
static double now_ms_f(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1000.0 + (double)ts.tv_nsec / 1e6;
}

/* Wall-clock time in ms (the clock of the kernel's receive timestamps). */
static double real_ms_f(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    return (double)ts.tv_sec * 1000.0 + (double)ts.tv_nsec / 1e6;
}

/* Fill id (ID_SIZE bytes) from a socket address; port 0 for TCP clients. */
static void make_id(unsigned char *id, int proto, const struct sockaddr_storage *ss)
{
    memset(id, 0, ID_SIZE);
    id[0] = (unsigned char)proto;
    if (ss->ss_family == AF_INET) {
        struct sockaddr_in a;
        memcpy(&a, ss, sizeof a);
        id[1] = 4;
        if (proto == ID_UDP)
            memcpy(id + 2, &a.sin_port, 2);
        memcpy(id + 4, &a.sin_addr, 4);
    } else if (ss->ss_family == AF_INET6) {
        struct sockaddr_in6 a6;
        memcpy(&a6, ss, sizeof a6);
        id[1] = 6;
        if (proto == ID_UDP)
            memcpy(id + 2, &a6.sin6_port, 2);
        memcpy(id + 4, &a6.sin6_addr, 16);
    }
}

void mpc_server_default_options(mpc_server_options *o)
{
    memset(o, 0, sizeof *o);
    o->bind_address = MPC_SERVER_DEFAULT_BIND;
    o->tcp_port = MPC_SERVER_DEFAULT_TCP_PORT;
    o->udp_port = MPC_SERVER_DEFAULT_UDP_PORT;
    o->read_timeout_ms = MPC_SERVER_DEFAULT_READ_TIMEOUT_MS;
    o->allow_kill = 0;
    o->max_request_bytes = MPC_SERVER_DEFAULT_MAX_REQUEST;
    o->max_connections = MPC_SERVER_DEFAULT_MAX_CONNECTIONS;
    o->quiet = 0;
    o->max_queue_ms = MPC_SERVER_DEFAULT_MAX_QUEUE_MS;
    o->max_per_address = MPC_SERVER_DEFAULT_MAX_PER_ADDRESS;
    o->max_clients = MPC_SERVER_DEFAULT_MAX_CLIENTS;
    o->memory_budget = MPC_SERVER_DEFAULT_MEMORY_BUDGET;
    o->key = NULL;
    o->insecure = 0;
    o->stop_flag = NULL;
    o->stop_requested = NULL;
    o->stop_ctx = NULL;
}

static int set_nonblock_cloexec(int fd)
{
    int fl = fcntl(fd, F_GETFL, 0);
    if (fl < 0 || fcntl(fd, F_SETFL, fl | O_NONBLOCK) < 0)
        return -1;
    fl = fcntl(fd, F_GETFD, 0);
    if (fl < 0 || fcntl(fd, F_SETFD, fl | FD_CLOEXEC) < 0)
        return -1;
    return 0;
}

/* Printable "addr:port" ("[addr]:port" for IPv6) of a bound socket. */
static void sock_name(int fd, char *buf, size_t cap)
{
    struct sockaddr_storage ss;
    socklen_t sl = sizeof ss;
    char host[INET6_ADDRSTRLEN] = "?";
    int port = 0;
    if (getsockname(fd, (struct sockaddr *)&ss, &sl) == 0) {
        if (ss.ss_family == AF_INET) {
            struct sockaddr_in *a = (struct sockaddr_in *)&ss;
            inet_ntop(AF_INET, &a->sin_addr, host, sizeof host);
            port = ntohs(a->sin_port);
            snprintf(buf, cap, "%s:%d", host, port);
            return;
        }
        if (ss.ss_family == AF_INET6) {
            struct sockaddr_in6 a6;
            memcpy(&a6, &ss, sizeof a6);
            inet_ntop(AF_INET6, &a6.sin6_addr, host, sizeof host);
            port = ntohs(a6.sin6_port);
            snprintf(buf, cap, "[%s]:%d", host, port);
            return;
        }
    }
    snprintf(buf, cap, "?");
}

/* 1 if the numeric address is a loopback address (127.0.0.0/8 or ::1). */
static int is_loopback(const char *addr)
{
    unsigned char a[16];
    static const unsigned char v6_loop[16] = {0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1};
    if (inet_pton(AF_INET, addr, a) == 1)
        return a[0] == 127;
    if (inet_pton(AF_INET6, addr, a) == 1)
        return memcmp(a, v6_loop, 16) == 0;
    return 0;
}

/* Create, configure and bind one socket; returns the fd or -1 (message printed). */
static int open_socket(const char *addr, int port, int socktype)
{
    struct addrinfo hints, *res = NULL;
    char port_s[16];
    int fd, one = 1, rc;
    const char *what = socktype == SOCK_STREAM ? "tcp" : "udp";

    memset(&hints, 0, sizeof hints);
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = socktype;
    hints.ai_flags = AI_NUMERICHOST | AI_NUMERICSERV | AI_PASSIVE;
    snprintf(port_s, sizeof port_s, "%d", port);
    rc = getaddrinfo(addr, port_s, &hints, &res);
    if (rc != 0 || !res) {
        fprintf(stderr, "mpc_server: bad %s bind address '%s': %s\n", what, addr,
                rc ? gai_strerror(rc) : "no address");
        return -1;
    }
    fd = socket(res->ai_family, res->ai_socktype, res->ai_protocol);
    if (fd < 0) {
        fprintf(stderr, "mpc_server: %s socket: %s\n", what, strerror(errno));
        freeaddrinfo(res);
        return -1;
    }
    /* TCP: a restarted server may bind while old connections linger in TIME_WAIT (a second
     * listener is still refused). UDP: no SO_REUSEADDR, so no other process can bind the port
     * beside the server and receive its clients' datagrams. */
    if ((socktype == SOCK_STREAM &&
         setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one) != 0) ||
        set_nonblock_cloexec(fd) != 0) {
        fprintf(stderr, "mpc_server: %s socket options: %s\n", what, strerror(errno));
        close(fd);
        freeaddrinfo(res);
        return -1;
    }
    if (socktype == SOCK_DGRAM) {
        /* Room for bursts of datagrams (the kernel caps these at its limits). */
        int rcv = 4 * 1024 * 1024, snd = 1024 * 1024;
        (void)setsockopt(fd, SOL_SOCKET, SO_RCVBUF, &rcv, sizeof rcv);
        (void)setsockopt(fd, SOL_SOCKET, SO_SNDBUF, &snd, sizeof snd);
#if defined(SO_TIMESTAMPNS)
        /* Kernel receive times: how long a datagram waited before it is solved. */
        (void)setsockopt(fd, SOL_SOCKET, SO_TIMESTAMPNS, &one, sizeof one);
#elif defined(SO_TIMESTAMP)
        (void)setsockopt(fd, SOL_SOCKET, SO_TIMESTAMP, &one, sizeof one);
#endif
    }
    if (bind(fd, res->ai_addr, res->ai_addrlen) != 0) {
        fprintf(stderr, "mpc_server: cannot bind %s %s:%d: %s\n", what, addr, port,
                strerror(errno));
        close(fd);
        freeaddrinfo(res);
        return -1;
    }
    freeaddrinfo(res);
    if (socktype == SOCK_STREAM && listen(fd, 64) != 0) {
        fprintf(stderr, "mpc_server: listen tcp %s:%d: %s\n", addr, port, strerror(errno));
        close(fd);
        return -1;
    }
    return fd;
}

/*
 * A random epoch base for this run (/dev/urandom; without it, a hash of the clocks, the process
 * and this server's address), so requests signed for an earlier run are refused in this one.
 */
static unsigned long long random_epoch(const mpc_server *s)
{
    unsigned char b[MPC_SHA256_SIZE];
    unsigned long long e = 0;
    size_t got = 0;
    int i;
    FILE *f = fopen("/dev/urandom", "rb");
    if (f) {
        got = fread(b, 1, 8, f);
        fclose(f);
    }
    if (got != 8) {
        struct {
            struct timespec mono, real;
            long pid;
            const void *self;
        } seed;
        memset(&seed, 0, sizeof seed);
        clock_gettime(CLOCK_MONOTONIC, &seed.mono);
        clock_gettime(CLOCK_REALTIME, &seed.real);
        seed.pid = (long)getpid();
        seed.self = (const void *)s;
        mpc_sha256(&seed, sizeof seed, b);
    }
    for (i = 0; i < 8; i++)
        e = (e << 8) | b[i];
    return e;
}

/* Remember the UDP socket's own address and port: datagrams from it are never answered. */
static void self_address(mpc_server *s)
{
    struct sockaddr_storage ss;
    socklen_t sl = sizeof ss;
    static const unsigned char any[16] = {0};
    memset(&ss, 0, sizeof ss);
    if (getsockname(s->udp_fd, (struct sockaddr *)&ss, &sl) != 0)
        return;
    make_id(s->self_id, ID_UDP, &ss);
    s->self_wildcard = memcmp(s->self_id + 4, any, 16) == 0;
}

/* a * b + c, or SIZE_MAX on overflow */
static size_t mul_add(size_t a, size_t b, size_t c)
{
    if (b != 0 && a > (SIZE_MAX - c) / b)
        return SIZE_MAX;
    return a * b + c;
}

size_t mpc_server_memory_needed(const mpc_solver_view *view, const mpc_server_options *opt)
{
    size_t per_conn, total, nz;
    if (!view || !opt || opt->max_connections < 0 || opt->max_clients < 0 || view->nz < 0)
        return 0;
    nz = (size_t)view->nz;
    per_conn = mul_add(1, opt->max_request_bytes, mpc_json_reply_capacity(view) + AUTH_ROOM);
    if (per_conn == SIZE_MAX)
        return 0;
    total = mul_add((size_t)opt->max_connections, per_conn + sizeof(mpc_server_conn), 0);
    if (total == SIZE_MAX)
        return 0;
    total = mul_add((size_t)opt->max_clients, nz * sizeof(double) + sizeof(mpc_session_client),
                    total);
    if (total == SIZE_MAX)
        return 0;
    total = mul_add(2 * mpc_proto_work_doubles(view), sizeof(double), total);
    if (total == SIZE_MAX)
        return 0;
    total = mul_add((size_t)opt->max_connections + 2, sizeof(struct pollfd) + sizeof(int), total);
    if (total == SIZE_MAX)
        return 0;
    total = mul_add(1, 65536 + mpc_udp_reply_capacity(view) + AUTH_ROOM, total);
    return total == SIZE_MAX ? 0 : total;
}

int mpc_server_open(mpc_server *s, const mpc_solver_view *view, const mpc_server_options *opt)
{
    size_t nd, i, need;
    int rc;
    char name[80];

    if (!s)
        return MPC_ERR_NULL_ARGUMENT;
    memset(s, 0, sizeof *s);
    s->tcp_fd = -1;
    s->udp_fd = -1;
    if (!view || !opt)
        return MPC_ERR_NULL_ARGUMENT;
    s->opt = *opt;
    s->opt.key = NULL;
    s->view = view;
    if (!opt->bind_address || opt->tcp_port < 0 || opt->tcp_port > 65535 || opt->udp_port < 0 ||
        opt->udp_port > 65535 || (opt->tcp_port == 0 && opt->udp_port == 0) ||
        opt->read_timeout_ms <= 0 || opt->max_request_bytes < 16 || opt->max_connections < 1 ||
        opt->max_connections > 1024 || opt->max_queue_ms < 0 || opt->max_per_address < 1 ||
        opt->max_clients < 1 || opt->max_clients > 65536) {
        fprintf(stderr, "mpc_server: invalid options (ports 0-65535, not both 0; timeout > 0; "
                        "max_request_bytes >= 16; max_connections 1-1024; max_queue_ms >= 0; "
                        "max_per_address >= 1; max_clients 1-65536)\n");
        return MPC_ERR_SETTINGS;
    }
    if (!opt->key && !opt->insecure && !is_loopback(opt->bind_address)) {
        fprintf(stderr, "mpc_server: refusing to serve on %s without a key: anyone who can reach "
                        "it could steer the solver (give a key, or accept this explicitly with "
                        "insecure / --insecure)\n", opt->bind_address);
        return MPC_ERR_SETTINGS;
    }
    if (opt->key) {
        memcpy(s->key, opt->key, sizeof s->key);
        s->have_key = 1;
    }
    need = mpc_server_memory_needed(view, opt);
    if (need == 0 || need > opt->memory_budget) {
        fprintf(stderr, "mpc_server: the buffers need %lu bytes (%d connections of %lu request "
                        "bytes and %lu reply bytes, %d clients), more than the memory budget of "
                        "%lu bytes: lower max_connections or max_request_bytes, or raise the "
                        "budget\n",
                (unsigned long)(need ? need : SIZE_MAX), opt->max_connections,
                (unsigned long)opt->max_request_bytes,
                (unsigned long)mpc_json_reply_capacity(view), opt->max_clients,
                (unsigned long)opt->memory_budget);
        return MPC_ERR_SETTINGS;
    }
    nd = mpc_proto_work_doubles(view);
    s->work_mem = (double *)calloc(nd ? nd : 1, sizeof(double));
    if (!s->work_mem) {
        fprintf(stderr, "mpc_server: out of memory\n");
        return MPC_ERR_WORKSPACE;
    }
    s->tcp_work_mem = (double *)calloc(nd ? nd : 1, sizeof(double));
    if (!s->tcp_work_mem) {
        fprintf(stderr, "mpc_server: out of memory\n");
        mpc_server_close(s);
        return MPC_ERR_WORKSPACE;
    }
    rc = mpc_proto_work_init(&s->work, view, s->work_mem, nd);
    if (rc == MPC_OK)
        rc = mpc_proto_work_init(&s->tcp_work, view, s->tcp_work_mem, nd);
    if (rc != MPC_OK) {
        fprintf(stderr, "mpc_server: solver view rejected: %s\n", mpc_error_message((mpc_error)rc));
        mpc_server_close(s);
        return rc;
    }
    s->reply_cap = mpc_json_reply_capacity(view);
    s->conns = (mpc_server_conn *)calloc((size_t)opt->max_connections, sizeof *s->conns);
    s->pollfds = calloc((size_t)opt->max_connections + 2, sizeof(struct pollfd));
    s->poll_slot = (int *)calloc((size_t)opt->max_connections + 2, sizeof(int));
    s->udp_in = (unsigned char *)malloc(65536);
    s->udp_out_cap = mpc_udp_reply_capacity(view);
    s->udp_out = (unsigned char *)malloc(s->udp_out_cap + AUTH_ROOM);
    s->clients = (mpc_session_client *)calloc((size_t)opt->max_clients, sizeof *s->clients);
    s->client_z = (double *)calloc((size_t)opt->max_clients * (size_t)view->nz, sizeof(double));
    if (!s->conns || !s->pollfds || !s->poll_slot || !s->udp_in || !s->udp_out || !s->clients ||
        !s->client_z) {
        fprintf(stderr, "mpc_server: out of memory\n");
        mpc_server_close(s);
        return MPC_ERR_WORKSPACE;
    }
    for (i = 0; i < (size_t)opt->max_connections; i++)
        s->conns[i].fd = -1;
    for (i = 0; i < (size_t)opt->max_connections; i++) {
        s->conns[i].in = (char *)malloc(opt->max_request_bytes);
        s->conns[i].out = (char *)malloc(s->reply_cap + AUTH_ROOM);
        if (!s->conns[i].in || !s->conns[i].out) {
            fprintf(stderr, "mpc_server: out of memory\n");
            mpc_server_close(s);
            return MPC_ERR_WORKSPACE;
        }
    }
    if (opt->udp_port > 0 &&
        s->udp_out_cap + (s->have_key ? MPC_UDP_TRAILER_SIZE : 0) > MPC_UDP_MAX_DATAGRAM) {
        fprintf(stderr, "mpc_server: a solution of %d values does not fit one datagram\n",
                view->nz + view->ny);
        mpc_server_close(s);
        return MPC_ERR_DIMENSION;
    }
    if (opt->tcp_port > 0) {
        s->tcp_fd = open_socket(opt->bind_address, opt->tcp_port, SOCK_STREAM);
        if (s->tcp_fd < 0) {
            mpc_server_close(s);
            return MPC_ERR_SETTINGS;
        }
        s->tcp_port = opt->tcp_port;
    }
    if (opt->udp_port > 0) {
        s->udp_fd = open_socket(opt->bind_address, opt->udp_port, SOCK_DGRAM);
        if (s->udp_fd < 0) {
            mpc_server_close(s);
            return MPC_ERR_SETTINGS;
        }
        s->udp_port = opt->udp_port;
        self_address(s);
    }
    rc = mpc_sessions_init(&s->sessions, view, s->clients, opt->max_clients, s->client_z,
                           (size_t)opt->max_clients * (size_t)view->nz, opt->max_queue_ms,
                           random_epoch(s));
    if (rc != MPC_OK) {
        fprintf(stderr, "mpc_server: client table: %s\n", mpc_error_message((mpc_error)rc));
        mpc_server_close(s);
        return rc;
    }
    s->limit_all_tokens = MPC_SERVER_LIMIT_ALL_BURST;
    s->limit_all_ms = now_ms_f();
    if (s->tcp_fd >= 0) {
        sock_name(s->tcp_fd, name, sizeof name);
        printf("listening tcp %s\n", name);
    }
    if (s->udp_fd >= 0) {
        sock_name(s->udp_fd, name, sizeof name);
        printf("listening udp %s\n", name);
    }
    fflush(stdout);
    return MPC_OK;
}

void mpc_server_close(mpc_server *s)
{
    int i;
    if (!s)
        return;
    if (s->conns) {
        for (i = 0; i < s->opt.max_connections; i++) {
            if (s->conns[i].fd >= 0)
                close(s->conns[i].fd);
            free(s->conns[i].in);
            free(s->conns[i].out);
        }
        free(s->conns);
    }
    if (s->tcp_fd >= 0)
        close(s->tcp_fd);
    if (s->udp_fd >= 0)
        close(s->udp_fd);
    free(s->pollfds);
    free(s->poll_slot);
    free(s->udp_in);
    free(s->udp_out);
    free(s->work_mem);
    free(s->tcp_work_mem);
    free(s->clients);
    free(s->client_z);
    memset(s, 0, sizeof *s);
    s->tcp_fd = -1;
    s->udp_fd = -1;
}

/* ------------------------------------------------------------ rate limits */

/*
 * May an error reply go to the source src now? A token bucket per source address (a small
 * table, the least recently refilled slot reused) and one for all sources together.
 */
static int limit_allow(mpc_server *s, const unsigned char *src)
{
    unsigned char addr[17];
    double now = now_ms_f();
    mpc_server_limit *l = NULL, *oldest = &s->limits[0];
    int i;
    addr[0] = src[1];
    memcpy(addr + 1, src + 4, 16);
    s->limit_all_tokens += (now - s->limit_all_ms) * MPC_SERVER_LIMIT_ALL_RATE / 1000.0;
    if (s->limit_all_tokens > MPC_SERVER_LIMIT_ALL_BURST)
        s->limit_all_tokens = MPC_SERVER_LIMIT_ALL_BURST;
    s->limit_all_ms = now;
    for (i = 0; i < MPC_SERVER_LIMIT_SLOTS; i++) {
        if (memcmp(s->limits[i].addr, addr, sizeof addr) == 0) {
            l = &s->limits[i];
            break;
        }
        if (s->limits[i].last_ms < oldest->last_ms)
            oldest = &s->limits[i];
    }
    if (!l) {
        l = oldest;
        memcpy(l->addr, addr, sizeof addr);
        l->tokens = MPC_SERVER_LIMIT_BURST;
        l->last_ms = now;
    }
    l->tokens += (now - l->last_ms) * MPC_SERVER_LIMIT_RATE / 1000.0;
    if (l->tokens > MPC_SERVER_LIMIT_BURST)
        l->tokens = MPC_SERVER_LIMIT_BURST;
    l->last_ms = now;
    if (l->tokens < 1.0 || s->limit_all_tokens < 1.0) {
        s->dropped++;
        return 0;
    }
    l->tokens -= 1.0;
    s->limit_all_tokens -= 1.0;
    return 1;
}

static void serve_udp(mpc_server *s);

/* Yield of TCP parses (the codec calls it every few thousand values): datagrams wait for no
 * long request. */
static void tcp_yield(void *server)
{
    serve_udp((mpc_server *)server);
}

/* The queueing age of a request that arrived at arrival_ms (monotonic), now. */
static double age_since(double arrival_ms)
{
    double age = now_ms_f() - arrival_ms;
    return age > 0.0 ? age : 0.0;
}

/* This run's current epoch. */
static unsigned long long server_epoch(const mpc_server *s)
{
    return mpc_auth_epoch(&s->sessions.epochs);
}

/* ------------------------------------------------------------ TCP */

static void conn_close(mpc_server_conn *c)
{
    if (c->fd >= 0)
        close(c->fd);
    c->fd = -1;
    c->state = CONN_READ;
    c->in_len = 0;
    c->out_len = 0;
    c->out_sent = 0;
    c->close_after = 0;
}

static void conn_write(mpc_server *s, mpc_server_conn *c, long long now);

/* Queue a reply; close_after: the client already half-closed. */
static void conn_reply(mpc_server *s, mpc_server_conn *c, size_t n, int close_after, long long now)
{
    c->out_len = n;
    c->out_sent = 0;
    c->state = CONN_WRITE;
    c->close_after = close_after;
    c->deadline_ms = now + s->opt.read_timeout_ms;
    s->requests++;
}

/* Error reply before the request ended: send it, then drain and close. */
static void conn_error(mpc_server *s, mpc_server_conn *c, const char *message, long long now)
{
    size_t n = mpc_json_write_error(c->out, s->reply_cap, MPC_CODE_INVALID_REQUEST, message);
    conn_reply(s, c, n, 0, now);
}

/* Bytes hashed between two looks at the UDP socket while a long request is hashed. */
#define HASH_SLICE (64 * 1024)

/* HMAC over n bytes, serving UDP between slices when yield is set. */
static void hmac_sliced(mpc_server *s, mpc_hmac_ctx *h, const char *p, size_t n, int yield)
{
    while (n > 0) {
        size_t k = n < HASH_SLICE ? n : HASH_SLICE;
        mpc_hmac_update(h, p, k);
        p += k;
        n -= k;
        if (yield && n > 0)
            serve_udp(s);
    }
}

/* HMAC of a JSON document whose 64 tag digits at tag_pos count as '0'. */
static void json_tag(mpc_server *s, const char *text, size_t len, size_t tag_pos,
                     unsigned char tag[MPC_AUTH_TAG_SIZE], int yield)
{
    static const char zeros[MPC_JSON_TAG_DIGITS + 1] =
        "0000000000000000000000000000000000000000000000000000000000000000";
    mpc_hmac_ctx h;
    mpc_hmac_init(&h, s->key, sizeof s->key);
    hmac_sliced(s, &h, text, tag_pos, yield);
    mpc_hmac_update(&h, zeros, MPC_JSON_TAG_DIGITS);
    hmac_sliced(s, &h, text + tag_pos + MPC_JSON_TAG_DIGITS, len - tag_pos - MPC_JSON_TAG_DIGITS,
                yield);
    mpc_hmac_final(&h, tag);
}

/* A refusal: error 1003 with this message, unauthenticated. */
static int conn_refuse(mpc_server *s, mpc_server_conn *c, const char *why, size_t *n)
{
    s->auth_failures++;
    *n = mpc_json_write_error(c->out, s->reply_cap, MPC_CODE_AUTH, why);
    return -1;
}

/*
 * Check a TCP request: with a key, its tag first (a hash, no parse), then its parse (the only
 * one), then its client id, epoch and counter; without one, its parse. Returns 0 (parsed into
 * s->tcp_work, and with a key admitted as client *cl), 1 (authenticated, but signed for another
 * epoch: the caller answers with a signed refusal), or -1 with an error reply of n bytes in
 * c->out.
 */
static int conn_auth(mpc_server *s, mpc_server_conn *c, size_t *n, mpc_session_client **cl)
{
    mpc_proto_work *w = &s->tcp_work;
    unsigned char tag[MPC_AUTH_TAG_SIZE], got[MPC_AUTH_TAG_SIZE], src[ID_SIZE];
    size_t tag_pos = 0;
    char msg[MPC_MESSAGE_MAX + 1];
    int rc;
    *cl = NULL;
    w->yield_ctx = s;
    w->yield = tcp_yield;
    if (!s->have_key) {
        rc = mpc_json_parse_request(w, c->in, c->in_len);
        w->yield = NULL;
        if (rc != 0) {
            *n = mpc_json_write_error(c->out, s->reply_cap, w->err.code, w->err.message);
            return -1;
        }
        if (w->req.has_tag)
            return conn_refuse(s, c, "authentication: this server has no key; send requests "
                                     "without client, epoch, counter and tag", n);
        return 0;
    }
    if (mpc_json_find_tag(c->in, c->in_len, &tag_pos) != 0) {
        w->yield = NULL;
        return conn_refuse(s, c, "authentication required: this server has a key; sign the "
                                 "request and end it with its \"tag\" member", n);
    }
    json_tag(s, c->in, c->in_len, tag_pos, tag, 1);
    (void)mpc_auth_from_hex(c->in + tag_pos, got, sizeof got);
    if (!mpc_auth_equal(tag, got, sizeof tag)) {
        w->yield = NULL;
        return conn_refuse(s, c, "authentication failed: wrong tag", n);
    }
    rc = mpc_json_parse_request(w, c->in, c->in_len);
    w->yield = NULL;
    if (rc != 0 || !w->req.has_tag || w->req.tag_pos != tag_pos) {
        /* signed, but unreadable: refused with the reason */
        static const char prefix[] = "authentication: request not verified: ";
        const char *reason = rc != 0 ? w->err.message : "the tag must be the last member";
        size_t m = strlen(reason), k = sizeof prefix - 1;
        memcpy(msg, prefix, k);
        if (m > MPC_MESSAGE_MAX - k) { /* clipped, but not inside a UTF-8 sequence */
            m = MPC_MESSAGE_MAX - k;
            while (m > 0 && ((unsigned char)reason[m] & 0xC0) == 0x80)
                m--;
        }
        memcpy(msg + k, reason, m);
        msg[k + m] = '\0';
        return conn_refuse(s, c, msg, n);
    }
    memset(src, 0, sizeof src);
    src[0] = ID_TCP;
    src[1] = c->addr[0];
    memcpy(src + 4, c->addr + 1, 16);
    switch (mpc_session_admit(&s->sessions, ID_TCP, w->req.client, w->req.epoch, w->req.counter,
                              src, cl)) {
    case MPC_ADMIT_OK:
        return 0;
    case MPC_ADMIT_EPOCH:
        s->auth_failures++;
        return 1;
    case MPC_ADMIT_SOURCE:
        return conn_refuse(s, c, "authentication failed: this client id is in use from another "
                                 "address", n);
    case MPC_ADMIT_RANGE:
        return conn_refuse(s, c, "authentication failed: client id 0", n);
    default:
        return conn_refuse(s, c, "authentication failed: replayed counter (use a counter above "
                                 "the last one)", n);
    }
}

/*
 * Add ,"client":"..","epoch":"..","counter":N,"tag":"..." to the JSON reply of n bytes in out
 * (room: AUTH_ROOM): the request's client id and counter, this run's epoch.
 */
static size_t json_sign_reply(mpc_server *s, char *out, size_t n, unsigned long long client,
                              unsigned long long counter)
{
    unsigned char tag[MPC_AUTH_TAG_SIZE];
    int k;
    size_t pos;
    if (n < 2 || out[n - 1] != '}')
        return n;
    k = snprintf(out + n - 1, AUTH_ROOM,
                 ",\"client\":\"%016llx\",\"epoch\":\"%016llx\",\"counter\":%llu,\"tag\":\"",
                 client, server_epoch(s), counter);
    if (k <= 0 || k + MPC_JSON_TAG_DIGITS + 3 > AUTH_ROOM)
        return n;
    pos = n - 1 + (size_t)k;
    memset(out + pos, '0', MPC_JSON_TAG_DIGITS);
    out[pos + MPC_JSON_TAG_DIGITS] = '"';
    out[pos + MPC_JSON_TAG_DIGITS + 1] = '}';
    n = pos + MPC_JSON_TAG_DIGITS + 2;
    json_tag(s, out, n, pos, tag, 0);
    mpc_auth_to_hex(tag, sizeof tag, out + pos);
    return n;
}

/* The request is complete: handle it. */
static void conn_request(mpc_server *s, mpc_server_conn *c, long long now)
{
    size_t n = 0;
    unsigned char id[ID_SIZE];
    mpc_proto_work *w = &s->tcp_work;
    mpc_session_client *cl = NULL;
    double arrival;
    int rc;
    mpc_action a;
    /* Datagrams first: between any two TCP parses, UDP is served. */
    serve_udp(s);
    memset(id, 0, sizeof id);
    id[0] = ID_TCP;
    id[1] = c->addr[0];
    memcpy(id + 4, c->addr + 1, 16);
    /* A request waits from the start of the round that found it complete (or from its accept,
     * when that came later in the round) until it is handled. */
    arrival = c->accepted_ms > s->round_ms ? c->accepted_ms : s->round_ms;
    rc = conn_auth(s, c, &n, &cl);
    if (rc == 1) {
        /* signed for another epoch (an earlier run, or a client not known any more): a signed
         * refusal that tells the client the epoch to sign for */
        n = mpc_json_write_error(c->out, s->reply_cap, MPC_CODE_EPOCH,
                                 "authentication: new epoch; sign again for the epoch of this "
                                 "reply");
        n = json_sign_reply(s, c->out, n, w->req.client, w->req.counter);
    }
    if (rc != 0) {
        conn_reply(s, c, n, 1, now);
        conn_write(s, c, now);
        return;
    }
    /* the request, decoded once above, served: a Run solved for its client */
    if (w->req.kind == MPC_REQ_RUN)
        rc = mpc_session_solve(&s->sessions, cl, id, age_since(arrival), w);
    a = mpc_json_encode_result(w, rc, s->opt.allow_kill, c->out, s->reply_cap, &n);
    if (a == MPC_ACTION_KILL) {
        s->killed = 1;
        s->requests++;
        conn_close(c);
        return;
    }
    if (s->have_key)
        n = json_sign_reply(s, c->out, n, w->req.client, w->req.counter);
    conn_reply(s, c, n, 1, now);
    conn_write(s, c, now); /* usually completes at once: no extra poll round */
}

/* 1 when this poll round's TCP work is done: its bytes or its time are used up. */
static int round_spent(const mpc_server *s)
{
    return s->round_bytes >= MPC_SERVER_ROUND_BYTES ||
           now_ms_f() - s->round_ms >= MPC_SERVER_ROUND_MS;
}

static void conn_read(mpc_server *s, mpc_server_conn *c, long long now)
{
    int k;
    size_t got = 0;
    for (k = 0; k < READS_PER_ROUND && c->fd >= 0 && c->state == CONN_READ; k++) {
        ssize_t r;
        if (got >= MPC_SERVER_ROUND_CONN_BYTES || s->round_bytes >= MPC_SERVER_ROUND_BYTES)
            return; /* the rest in a later round: the poll finds it again at once */
        if (c->in_len < s->opt.max_request_bytes) {
            size_t room = s->opt.max_request_bytes - c->in_len;
            if (room > MPC_SERVER_ROUND_CONN_BYTES - got)
                room = MPC_SERVER_ROUND_CONN_BYTES - got;
            r = recv(c->fd, c->in + c->in_len, room, 0);
        } else {
            char probe[1];
            r = recv(c->fd, probe, sizeof probe, 0);
            if (r > 0) {
                char msg[96];
                snprintf(msg, sizeof msg, "invalid request: request larger than %lu bytes",
                         (unsigned long)s->opt.max_request_bytes);
                conn_error(s, c, msg, now);
                conn_write(s, c, now);
                return;
            }
        }
        if (r > 0) {
            c->in_len += (size_t)r;
            got += (size_t)r;
            s->round_bytes += (size_t)r;
            continue;
        }
        if (r == 0) {
            conn_request(s, c, now);
            return;
        }
        if (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR)
            return;
        conn_close(c);
        return;
    }
}

static void conn_write(mpc_server *s, mpc_server_conn *c, long long now)
{
    while (c->out_sent < c->out_len) {
        ssize_t r = send(c->fd, c->out + c->out_sent, c->out_len - c->out_sent, MSG_NOSIGNAL);
        if (r > 0) {
            c->out_sent += (size_t)r;
            continue;
        }
        if (r < 0 && (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR))
            return;
        conn_close(c);
        return;
    }
    if (c->close_after) {
        conn_close(c);
        return;
    }
    /* The client is still sending: half-close, read what is left, then close,
     * so the reply is not lost to a reset. */
    shutdown(c->fd, SHUT_WR);
    c->state = CONN_DRAIN;
    c->deadline_ms = now + s->opt.read_timeout_ms;
}

static void conn_drain(mpc_server *s, mpc_server_conn *c)
{
    char tmp[4096];
    int k;
    for (k = 0; k < READS_PER_ROUND * 16; k++) {
        ssize_t r = recv(c->fd, tmp, sizeof tmp, 0);
        if (r > 0) {
            s->round_bytes += (size_t)r;
            continue;
        }
        if (r < 0 && (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR))
            return;
        conn_close(c);
        return;
    }
}

/* ------------------------------------------------------------ UDP */

/* A UDP peer: the source's id (mpc_session.h) and its socket address. */
typedef struct {
    unsigned char src[ID_SIZE];    /* protocol, family, port, address */
    struct sockaddr_storage from;  /* where replies go */
    socklen_t fl;                  /* its length */
} udp_peer;

static void udp_send(mpc_server *s, size_t n, const udp_peer *to)
{
    (void)sendto(s->udp_fd, s->udp_out, n, 0, (const struct sockaddr *)&to->from, to->fl);
}

/*
 * Refuse an unauthenticated datagram: error 1003, sent only when it is shorter than the
 * datagram (no amplification) and the source's rate allows it, else nothing.
 */
static void udp_refuse(mpc_server *s, const mpc_udp_frame *f, const char *why, const udp_peer *to)
{
    size_t n;
    s->auth_failures++;
    if (MPC_UDP_ERROR_FIXED + strlen(why) >= f->len) {
        s->dropped++;
        return;
    }
    if (!limit_allow(s, to->src))
        return;
    n = mpc_udp_encode_error(s->udp_out, s->udp_out_cap, f->id, MPC_CODE_AUTH, why);
    if (n > 0 && n < f->len)
        udp_send(s, n, to);
}

/* Sign the n-byte reply in s->udp_out for the frame's client and counter, this run's epoch. */
static size_t udp_sign_reply(mpc_server *s, size_t n, const mpc_udp_frame *f)
{
    return mpc_udp_sign(s->udp_out, n, s->udp_out_cap + AUTH_ROOM, s->key, f->client,
                        server_epoch(s), f->counter);
}

/* A signed refusal of an authenticated datagram (rate-limited per source). */
static void udp_refuse_signed(mpc_server *s, const mpc_udp_frame *f, int code, const char *why,
                              const udp_peer *to)
{
    size_t n;
    s->auth_failures++;
    if (!limit_allow(s, to->src))
        return;
    n = mpc_udp_encode_error(s->udp_out, s->udp_out_cap, f->id, code, why);
    if (n == 0)
        return;
    n = udp_sign_reply(s, n, f);
    if (n > 0)
        udp_send(s, n, to);
}

/*
 * 1 if an unauthenticated error reply is rate-limited: an error to a datagram that is not a
 * well-formed request of this protocol (1000, 1001: it may come from another protocol's
 * server, which could answer it in turn). Replies about a well-formed request (a solution, a
 * pong, a stale request, a wrong dimension) are not: only a client of this protocol sends one.
 */
static int udp_limited(int code)
{
    return code == MPC_CODE_INVALID_REQUEST || code == MPC_CODE_UNSUPPORTED_VERSION;
}

/* 1 if src is the server's own UDP address and port (or its port, bound to any address). */
static int udp_from_self(const mpc_server *s, const unsigned char *src)
{
    if (src[2] == 0 && src[3] == 0)
        return 1; /* port 0: no one can receive a reply there */
    if (src[1] != s->self_id[1] || memcmp(src + 2, s->self_id + 2, 2) != 0)
        return 0;
    return s->self_wildcard || memcmp(src + 4, s->self_id + 4, 16) == 0;
}

/* Monotonic arrival time of a datagram from its kernel timestamp (if any). */
static double udp_arrival(struct msghdr *mh, double mono_now, double real_now)
{
    struct cmsghdr *cm;
    for (cm = CMSG_FIRSTHDR(mh); cm; cm = CMSG_NXTHDR(mh, cm)) {
        double t = -1.0;
#if defined(SO_TIMESTAMPNS)
        if (cm->cmsg_level == SOL_SOCKET && cm->cmsg_type == SCM_TIMESTAMPNS) {
            struct timespec ts;
            memcpy(&ts, CMSG_DATA(cm), sizeof ts);
            t = (double)ts.tv_sec * 1000.0 + (double)ts.tv_nsec / 1e6;
        }
#elif defined(SO_TIMESTAMP)
        if (cm->cmsg_level == SOL_SOCKET && cm->cmsg_type == SCM_TIMESTAMP) {
            struct timeval tv;
            memcpy(&tv, CMSG_DATA(cm), sizeof tv);
            t = (double)tv.tv_sec * 1000.0 + (double)tv.tv_usec / 1e3;
        }
#endif
        if (t > 0.0) {
            double waited = real_now - t;
            if (waited < 0.0)
                waited = 0.0; /* the wall clock stepped back */
            return mono_now - waited;
        }
    }
    return mono_now;
}

/*
 * Check the frame of an authenticated datagram: its tag, then the policy (mpc_session_admit).
 * Returns 1 with *cl the admitted client, or 0 when it was refused here (the refusal, if any,
 * already sent).
 */
static int udp_admit(mpc_server *s, const mpc_udp_frame *f, const udp_peer *to,
                     mpc_session_client **cl)
{
    unsigned char tag[MPC_AUTH_TAG_SIZE];
    if (!f->has_trailer) {
        udp_refuse(s, f, "tag required", to);
        return 0;
    }
    mpc_hmac_sha256(s->key, sizeof s->key, f->data, f->signed_len, tag);
    if (!mpc_auth_equal(tag, f->tag, sizeof tag)) {
        udp_refuse(s, f, "wrong tag", to);
        return 0;
    }
    switch (mpc_session_admit(&s->sessions, ID_UDP, f->client, f->epoch, f->counter, to->src,
                              cl)) {
    case MPC_ADMIT_OK:
        return 1;
    case MPC_ADMIT_EPOCH:
        udp_refuse_signed(s, f, MPC_CODE_EPOCH, "new epoch", to);
        return 0;
    case MPC_ADMIT_RANGE:
        udp_refuse_signed(s, f, MPC_CODE_AUTH, "counter out of range (1 to 2^53) or client id 0",
                          to);
        return 0;
    default:
        /* a replay, or another source's client id: the client itself never sends these, so
         * they get no reply at all */
        s->auth_failures++;
        s->dropped++;
        return 0;
    }
}

static void serve_udp(mpc_server *s)
{
    int k;
    if (s->udp_fd < 0)
        return;
    for (k = 0; k < MPC_SERVER_UDP_BURST; k++) {
        struct iovec iov;
        struct msghdr mh;
        union {
            struct cmsghdr align;
            unsigned char buf[256];
        } control;
        udp_peer peer;
        mpc_udp_frame f;
        mpc_proto_work *w = &s->work;
        mpc_session_client *cl = NULL;
        size_t n;
        ssize_t r;
        int rc;
        double age;

        memset(&mh, 0, sizeof mh);
        memset(&peer, 0, sizeof peer);
        iov.iov_base = s->udp_in;
        iov.iov_len = 65536;
        mh.msg_name = &peer.from;
        mh.msg_namelen = sizeof peer.from;
        mh.msg_iov = &iov;
        mh.msg_iovlen = 1;
        mh.msg_control = control.buf;
        mh.msg_controllen = sizeof control.buf;
        r = recvmsg(s->udp_fd, &mh, 0);
        if (r < 0) {
            if (errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR && !s->opt.quiet)
                fprintf(stderr, "mpc_server: udp receive: %s\n", strerror(errno));
            return;
        }
        peer.fl = mh.msg_namelen;
        make_id(peer.src, ID_UDP, &peer.from);
        /* the datagram's header and trailer, read once */
        mpc_udp_read_frame(s->udp_in, (size_t)r, &f);
        /* No reflection: never answer our own address, nor a reply of this protocol. */
        if (udp_from_self(s, peer.src) || f.reply) {
            s->dropped++;
            continue;
        }
        if (s->have_key) {
            if (!udp_admit(s, &f, &peer, &cl))
                continue;
        } else if (f.auth) {
            udp_refuse(s, &f, "server has no key", &peer);
            continue;
        }
        /* its age: the time it waited before it was read, its own decoding and solve excluded */
        age = age_since(udp_arrival(&mh, now_ms_f(), real_ms_f()));
        rc = mpc_udp_decode_request(w, &f, cl != NULL);
        if (rc == 0 && w->req.kind == MPC_REQ_RUN)
            rc = mpc_session_solve(&s->sessions, cl, peer.src, age, w);
        n = mpc_udp_encode_result(w, rc, s->udp_out, s->udp_out_cap);
        s->requests++;
        if (n == 0)
            continue;
        if (cl)
            n = udp_sign_reply(s, n, &f);
        else if (rc != 0 && udp_limited(w->err.code) && !limit_allow(s, peer.src))
            continue;
        if (n > 0)
            udp_send(s, n, &peer);
    }
}

/* ------------------------------------------------------------ accept */

/* Shed connection c to make room (it gets no reply: it is too slow or one too many). */
static void conn_shed(mpc_server *s, mpc_server_conn *c)
{
    s->shed++;
    conn_close(c);
}

/* The oldest connection still reading, among those from addr (NULL: any). */
static mpc_server_conn *oldest_reading(mpc_server *s, const unsigned char *addr)
{
    mpc_server_conn *best = NULL;
    int i;
    for (i = 0; i < s->opt.max_connections; i++) {
        mpc_server_conn *c = &s->conns[i];
        if (c->fd < 0 || c->state != CONN_READ)
            continue;
        if (addr && memcmp(c->addr, addr, sizeof c->addr) != 0)
            continue;
        if (!best || c->accepted < best->accepted)
            best = c;
    }
    return best;
}

/* A slot for a new connection from addr: free, or made by shedding. NULL: none. */
static mpc_server_conn *make_room(mpc_server *s, const unsigned char *addr)
{
    int i, same = 0;
    mpc_server_conn *c;
    for (i = 0; i < s->opt.max_connections; i++)
        if (s->conns[i].fd >= 0 && memcmp(s->conns[i].addr, addr, sizeof s->conns[i].addr) == 0)
            same++;
    if (same >= s->opt.max_per_address) {
        c = oldest_reading(s, addr);
        if (!c)
            return NULL;
        conn_shed(s, c);
        return c;
    }
    for (i = 0; i < s->opt.max_connections; i++)
        if (s->conns[i].fd < 0)
            return &s->conns[i];
    c = oldest_reading(s, NULL);
    if (!c)
        return NULL;
    conn_shed(s, c);
    return c;
}

static void serve_accept(mpc_server *s, long long now)
{
    int k;
    for (k = 0; k < ACCEPTS_PER_ROUND; k++) {
        mpc_server_conn *c;
        struct sockaddr_storage ss;
        socklen_t sl = sizeof ss;
        unsigned char addr[17];
        unsigned char id[ID_SIZE];
        int fd = accept(s->tcp_fd, (struct sockaddr *)&ss, &sl);
        if (fd < 0) {
            if (errno == EMFILE || errno == ENFILE || errno == ENOBUFS || errno == ENOMEM) {
                /* Out of descriptors: leave the backlog alone for a while instead of spinning. */
                s->accept_resume_ms = now + POLL_SLICE_MS;
                if (!s->opt.quiet)
                    fprintf(stderr, "mpc_server: accept: %s (pausing)\n", strerror(errno));
                return;
            }
            if (errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR &&
                errno != ECONNABORTED && !s->opt.quiet)
                fprintf(stderr, "mpc_server: accept: %s\n", strerror(errno));
            return;
        }
        if (set_nonblock_cloexec(fd) != 0) {
            close(fd);
            continue;
        }
        make_id(id, ID_TCP, &ss);
        addr[0] = id[1];
        memcpy(addr + 1, id + 4, 16);
        c = make_room(s, addr);
        if (!c) {
            close(fd); /* every slot is busy sending a reply */
            continue;
        }
        c->fd = fd;
        c->state = CONN_READ;
        c->in_len = 0;
        c->out_len = 0;
        c->out_sent = 0;
        c->close_after = 0;
        c->deadline_ms = now + s->opt.read_timeout_ms;
        c->accepted = ++s->accepts;
        c->accepted_ms = now_ms_f();
        memcpy(c->addr, addr, sizeof c->addr);
        /* A client that sent its request with the connect is served at once. */
        conn_read(s, c, now);
        if (s->killed || round_spent(s))
            return;
    }
}

static int should_stop(const mpc_server *s)
{
    if (s->killed)
        return 1;
    if (s->opt.stop_flag && *s->opt.stop_flag)
        return 1;
    if (s->opt.stop_requested && s->opt.stop_requested(s->opt.stop_ctx))
        return 1;
    return 0;
}

int mpc_server_run(mpc_server *s)
{
    struct pollfd *pf;
    int i;
    if (!s || !s->conns || !s->pollfds)
        return MPC_ERR_NULL_ARGUMENT;
    pf = (struct pollfd *)s->pollfds;
    while (!should_stop(s)) {
        int j, first, served = 0, nfds = 0, timeout = POLL_SLICE_MS, rc, tcp_idx = -1, udp_idx = -1;
        long long now = now_ms();
        if (s->tcp_fd >= 0 && now >= s->accept_resume_ms) {
            pf[nfds].fd = s->tcp_fd;
            pf[nfds].events = POLLIN;
            pf[nfds].revents = 0;
            tcp_idx = nfds++;
        }
        if (s->udp_fd >= 0) {
            pf[nfds].fd = s->udp_fd;
            pf[nfds].events = POLLIN;
            pf[nfds].revents = 0;
            udp_idx = nfds++;
        }
        for (i = 0; i < s->opt.max_connections; i++) {
            mpc_server_conn *c = &s->conns[i];
            long long left;
            if (c->fd < 0)
                continue;
            pf[nfds].fd = c->fd;
            pf[nfds].events = (short)(c->state == CONN_WRITE ? POLLOUT : POLLIN);
            pf[nfds].revents = 0;
            s->poll_slot[nfds++] = i;
            left = c->deadline_ms - now;
            if (left < 0)
                left = 0;
            if (left < timeout)
                timeout = (int)left;
        }
        rc = poll(pf, (nfds_t)nfds, timeout);
        if (rc < 0) {
            if (errno == EINTR)
                continue;
            fprintf(stderr, "mpc_server: poll: %s\n", strerror(errno));
            return MPC_ERR_WORKSPACE;
        }
        now = now_ms();
        s->round_ms = now_ms_f();
        s->round_bytes = 0;
        /* UDP first: a datagram never waits behind a slow TCP client. */
        if (udp_idx >= 0 && (pf[udp_idx].revents & (POLLIN | POLLERR)))
            serve_udp(s);
        /* Connections in turn, starting one further each round, until the round's bytes or
         * time are used up (the others are found again by the next poll, at once). */
        first = nfds > 0 ? s->rr % nfds : 0;
        s->rr++;
        for (j = 0; j < nfds; j++) {
            mpc_server_conn *c;
            short ev;
            i = (first + j) % nfds;
            ev = pf[i].revents;
            if (i == tcp_idx || i == udp_idx || ev == 0)
                continue;
            if (served > 0 && round_spent(s))
                break;
            served++;
            c = &s->conns[s->poll_slot[i]];
            if (c->fd != pf[i].fd)
                continue;
            if (c->state == CONN_READ)
                conn_read(s, c, now);
            else if (c->state == CONN_WRITE)
                conn_write(s, c, now);
            else
                conn_drain(s, c);
            if (s->killed)
                break;
        }
        if (!s->killed && tcp_idx >= 0 && (pf[tcp_idx].revents & POLLIN) &&
            (served == 0 || !round_spent(s)))
            serve_accept(s, now);
        /* Deadlines. */
        now = now_ms();
        for (i = 0; i < s->opt.max_connections; i++) {
            mpc_server_conn *c = &s->conns[i];
            if (c->fd < 0 || now < c->deadline_ms)
                continue;
            if (c->state == CONN_READ) {
                char msg[128];
                snprintf(msg, sizeof msg,
                         "invalid request: request not complete within %d ms (end it by "
                         "closing the sending side)", s->opt.read_timeout_ms);
                conn_error(s, c, msg, now);
                conn_write(s, c, now);
            } else {
                conn_close(c);
            }
        }
    }
    if (!s->opt.quiet) {
        printf("stopped after %lu requests%s (%lu stale, %lu refused by authentication, %lu "
               "connections shed, %lu datagrams not answered)\n", s->requests,
               s->killed ? " (Kill request)" : "", s->sessions.stale, s->auth_failures, s->shed,
               s->dropped);
        fflush(stdout);
    }
    return MPC_OK;
}
