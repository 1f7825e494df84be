/*
 * mpc_server.c - single-threaded poll() server for one solver view, TCP
 * JSON (one request per connection, ended by the client's half-close) and
 * UDP datagrams on the same loop (see mpc_server.h, docs/PROTOCOL.md).
 */
#define _POSIX_C_SOURCE 200809L
#include "mpc_server.h"

#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <netdb.h>
#include <netinet/in.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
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

static long long now_ms(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (long long)ts.tv_sec * 1000 + ts.tv_nsec / 1000000;
}

void mpc_server_default_options(mpc_server_options *o)
{
    memset(o, 0, sizeof *o);
    o->bind_address = MPC_SERVER_DEFAULT_BIND;
    o->tcp_port = MPC_SERVER_DEFAULT_TCP_PORT;
    o->udp_port = MPC_SERVER_DEFAULT_UDP_PORT;
    o->read_timeout_ms = MPC_SERVER_DEFAULT_READ_TIMEOUT_MS;
    o->allow_kill = 1;
    o->max_request_bytes = MPC_SERVER_DEFAULT_MAX_REQUEST;
    o->max_connections = MPC_SERVER_DEFAULT_MAX_CONNECTIONS;
    o->quiet = 0;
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
    if (setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one) != 0 ||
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

int mpc_server_open(mpc_server *s, const mpc_solver_view *view, const mpc_server_options *opt)
{
    size_t nd, i;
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
    s->view = view;
    if (!opt->bind_address || opt->tcp_port < 0 || opt->tcp_port > 65535 || opt->udp_port < 0 ||
        opt->udp_port > 65535 || (opt->tcp_port == 0 && opt->udp_port == 0) ||
        opt->read_timeout_ms <= 0 || opt->max_request_bytes < 16 || opt->max_connections < 1 ||
        opt->max_connections > 1024) {
        fprintf(stderr, "mpc_server: invalid options (ports 0-65535, not both 0; timeout > 0; "
                        "max_request_bytes >= 16; max_connections 1-1024)\n");
        return MPC_ERR_SETTINGS;
    }
    nd = mpc_proto_work_doubles(view);
    s->work_mem = (double *)calloc(nd ? nd : 1, sizeof(double));
    if (!s->work_mem) {
        fprintf(stderr, "mpc_server: out of memory\n");
        return MPC_ERR_WORKSPACE;
    }
    rc = mpc_proto_work_init(&s->work, view, s->work_mem, nd);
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
    s->udp_out = (unsigned char *)malloc(s->udp_out_cap);
    if (!s->conns || !s->pollfds || !s->poll_slot || !s->udp_in || !s->udp_out) {
        fprintf(stderr, "mpc_server: out of memory\n");
        mpc_server_close(s);
        return MPC_ERR_WORKSPACE;
    }
    for (i = 0; i < (size_t)opt->max_connections; i++)
        s->conns[i].fd = -1;
    for (i = 0; i < (size_t)opt->max_connections; i++) {
        s->conns[i].in = (char *)malloc(opt->max_request_bytes);
        s->conns[i].out = (char *)malloc(s->reply_cap);
        if (!s->conns[i].in || !s->conns[i].out) {
            fprintf(stderr, "mpc_server: out of memory\n");
            mpc_server_close(s);
            return MPC_ERR_WORKSPACE;
        }
    }
    if (opt->udp_port > 0 && s->udp_out_cap > MPC_UDP_MAX_DATAGRAM) {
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
    }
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
    memset(s, 0, sizeof *s);
    s->tcp_fd = -1;
    s->udp_fd = -1;
}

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

/* The request is complete: handle it. */
static void conn_request(mpc_server *s, mpc_server_conn *c, long long now)
{
    size_t n = 0;
    mpc_action a = mpc_json_handle(&s->work, c->in, c->in_len, s->opt.allow_kill, c->out,
                                   s->reply_cap, &n);
    if (a == MPC_ACTION_KILL) {
        s->killed = 1;
        s->requests++;
        conn_close(c);
        return;
    }
    conn_reply(s, c, n, 1, now);
    conn_write(s, c, now); /* usually completes at once: no extra poll round */
}

static void conn_read(mpc_server *s, mpc_server_conn *c, long long now)
{
    int k;
    for (k = 0; k < READS_PER_ROUND && c->fd >= 0 && c->state == CONN_READ; k++) {
        ssize_t r;
        if (c->in_len < s->opt.max_request_bytes) {
            r = recv(c->fd, c->in + c->in_len, s->opt.max_request_bytes - c->in_len, 0);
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

static void conn_drain(mpc_server_conn *c)
{
    char tmp[4096];
    int k;
    for (k = 0; k < READS_PER_ROUND * 16; k++) {
        ssize_t r = recv(c->fd, tmp, sizeof tmp, 0);
        if (r > 0)
            continue;
        if (r < 0 && (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR))
            return;
        conn_close(c);
        return;
    }
}

static void serve_udp(mpc_server *s)
{
    int k;
    for (k = 0; k < MPC_SERVER_UDP_BURST; k++) {
        struct sockaddr_storage from;
        socklen_t fl = sizeof from;
        size_t n;
        ssize_t r = recvfrom(s->udp_fd, s->udp_in, 65536, 0, (struct sockaddr *)&from, &fl);
        if (r < 0) {
            if (errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR && !s->opt.quiet)
                fprintf(stderr, "mpc_server: udp receive: %s\n", strerror(errno));
            return;
        }
        n = mpc_udp_handle(&s->work, s->udp_in, (size_t)r, s->udp_out, s->udp_out_cap);
        s->requests++;
        if (n > 0)
            (void)sendto(s->udp_fd, s->udp_out, n, 0, (struct sockaddr *)&from, fl);
    }
}

static mpc_server_conn *free_slot(mpc_server *s)
{
    int i;
    for (i = 0; i < s->opt.max_connections; i++)
        if (s->conns[i].fd < 0)
            return &s->conns[i];
    return NULL;
}

static void serve_accept(mpc_server *s, long long now)
{
    for (;;) {
        mpc_server_conn *c = free_slot(s);
        int fd;
        if (!c)
            return;
        fd = accept(s->tcp_fd, NULL, NULL);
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
        c->fd = fd;
        c->state = CONN_READ;
        c->in_len = 0;
        c->out_len = 0;
        c->out_sent = 0;
        c->close_after = 0;
        c->deadline_ms = now + s->opt.read_timeout_ms;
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
        int nfds = 0, timeout = POLL_SLICE_MS, rc, tcp_idx = -1, udp_idx = -1;
        long long now = now_ms();
        if (s->tcp_fd >= 0 && now >= s->accept_resume_ms && free_slot(s)) {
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
        /* UDP first: a datagram never waits behind a slow TCP client. */
        if (udp_idx >= 0 && (pf[udp_idx].revents & (POLLIN | POLLERR)))
            serve_udp(s);
        for (i = 0; i < nfds; i++) {
            mpc_server_conn *c;
            short ev = pf[i].revents;
            if (i == tcp_idx || i == udp_idx || ev == 0)
                continue;
            c = &s->conns[s->poll_slot[i]];
            if (c->fd != pf[i].fd)
                continue;
            if (c->state == CONN_READ)
                conn_read(s, c, now);
            else if (c->state == CONN_WRITE)
                conn_write(s, c, now);
            else
                conn_drain(c);
            if (s->killed)
                break;
        }
        if (tcp_idx >= 0 && (pf[tcp_idx].revents & POLLIN))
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
        printf("stopped after %lu requests%s\n", s->requests, s->killed ? " (Kill request)" : "");
        fflush(stdout);
    }
    return MPC_OK;
}
