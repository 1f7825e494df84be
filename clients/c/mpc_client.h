/*
 * mpc_client.h - header-only C99 client of the solver server (docs/PROTOCOL.md).
 *
 *   UDP, binary (protocol version 1): solve and ping, one datagram each way,
 *   a poll() timeout and optional retries, replies matched by request_id.
 *   TCP, OpEn-compatible JSON: ping and solve (one request per connection).
 *
 * POSIX sockets, no malloc, no global state: every buffer is the caller's.
 * Integers and reals are encoded and decoded byte by byte (little-endian,
 * IEEE-754 binary64), never through a struct cast, so this works on any
 * host byte order and alignment.
 *
 * Include this header before any system header (it asks for POSIX.1-2008),
 * or define _POSIX_C_SOURCE 200809L yourself.
 *
 *     mpcc_udp c;
 *     uint8_t buf[MPCC_UDP_BUFFER_BYTES(77, 120, 0)];
 *     double z[120];
 *     mpcc_request req = {0};
 *     mpcc_result res;
 *     mpcc_error err;
 *     mpcc_udp_open(&c, "127.0.0.1", 8334, 100);
 *     req.parameter = p; req.np = 77;            (no initial_guess: warm start)
 *     mpcc_result_init(&res, z, 120, NULL, 0);
 *     rc = mpcc_udp_solve(&c, &req, &res, &err, buf, sizeof buf);
 *     rc == MPCC_OK: z[0 .. res.nu) is u_0; rc == MPCC_E_SERVER: err.code, err.message
 *     mpcc_udp_close(&c);
 *
 * Return codes: MPCC_OK (0), MPCC_E_SERVER (1: the server replied with an
 * error, see mpcc_error), or a negative client-side failure (MPCC_E_*).
 *
 * Replies are not trusted: the UDP socket is connected (the kernel drops
 * datagrams from any other address), a reply counts only with this
 * request's id (never 0), each attempt has one deadline however many
 * datagrams arrive, a reply is read into the caller's buffer and no
 * further (MPCC_E_BUFFER beyond it), and a reply holding a NaN or an Inf
 * (a NaN or Infinity token, or a number beyond the double range, in JSON)
 * is refused with MPCC_E_NOT_FINITE before any caller array is written.
 *
 * Against a server started with --key FILE: mpcc_udp_set_key(&c, key32)
 * after mpcc_udp_open(); every datagram then carries a random client id,
 * the server's epoch (learnt from its first signed reply), a counter and an
 * HMAC-SHA256 tag, replies without a valid tag for this request are
 * dropped (an unauthenticated error reply too: anyone can send one; with no
 * signed reply by the deadline the call returns MPCC_E_AUTH and c.refusal
 * holds what the unauthenticated reply claimed, e.g. 1003 "wrong tag":
 * check the key; over TCP an unsigned reply gives MPCC_E_AUTH, err holding
 * its claim), and the buffer must be MPCC_UDP_AUTH_BUFFER_BYTES(np, nz, ny)
 * (docs/PROTOCOL.md, section 6). Over TCP: mpcc_key_init(&k, key32), then
 * mpcc_tcp_ping_key() / mpcc_tcp_solve_key() with &k.
 */
#ifndef MPC_CLIENT_H
#define MPC_CLIENT_H

#ifndef _POSIX_C_SOURCE
#define _POSIX_C_SOURCE 200809L
#endif

#include <errno.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <fcntl.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/uio.h>
#include <sys/types.h>
#include <unistd.h>

#ifdef __cplusplus
extern "C" {
#endif

#define MPCC_API static inline

/* ------------------------------------------------------------ constants */
#define MPCC_VERSION 1u              /* UDP protocol version spoken */
#define MPCC_HEADER_BYTES 16u        /* common header */
#define MPCC_SOLVE_FIXED 40u         /* solve request before its arrays */
#define MPCC_REPLY_FIXED 88u         /* solve reply before its arrays */
#define MPCC_TRAILER_FIXED 32u       /* violation trailer before its array */
#define MPCC_MAX_GROUPS 16u          /* constraint groups a reply carries at most */
#define MPCC_PONG_FIXED 36u          /* pong before the solver name */
#define MPCC_ERROR_FIXED 24u         /* error reply before its message */
#define MPCC_NAME_MAX 64u            /* longest solver name in a pong */
#define MPCC_MESSAGE_MAX 200u        /* longest error message */
#define MPCC_MAX_DATAGRAM 65507u     /* largest UDP payload over IPv4 */

#define MPCC_T_SOLVE 0x01u
#define MPCC_T_PING 0x02u
#define MPCC_T_SOLVE_REPLY 0x81u
#define MPCC_T_PONG 0x82u
#define MPCC_T_ERROR 0x8Fu

#define MPCC_F_INITIAL_GUESS 0x0001u   /* clear: warm start from the previous solution */
#define MPCC_F_MULTIPLIERS 0x0002u
#define MPCC_F_INITIAL_PENALTY 0x0004u

/* Server error codes (docs/PROTOCOL.md section 1). */
#define MPCC_CODE_INVALID_REQUEST 1000u
#define MPCC_CODE_UNSUPPORTED_VERSION 1001u
#define MPCC_CODE_STALE 1002u           /* waited longer than its bound; not solved */
#define MPCC_CODE_AUTH 1003u            /* missing, wrong or replayed tag */
#define MPCC_CODE_EPOCH 1004u           /* signed for another server epoch: sign again for the reply's */
#define MPCC_CODE_INITIAL_GUESS 1600u
#define MPCC_CODE_MULTIPLIERS 1700u
#define MPCC_CODE_NOT_FINITE 1800u
#define MPCC_CODE_SOLVE_FAILED 2000u
#define MPCC_CODE_PARAMETERS 3003u
#define MPCC_CODE_PARAMETER_RANGE 3004u

/* Sizes of datagrams, and of a buffer that holds any of them for one solver. */
#define MPCC_SOLVE_REQUEST_BYTES(np, nz0, ny0) (MPCC_SOLVE_FIXED + 8u * ((np) + (nz0) + (ny0)))
#define MPCC_SOLVE_REPLY_BYTES(nz, ny) (MPCC_REPLY_FIXED + MPCC_TRAILER_FIXED + 8u * ((nz) + (ny) + MPCC_MAX_GROUPS))
#define MPCC_MAX2_(a, b) ((a) > (b) ? (a) : (b))
#define MPCC_UDP_BUFFER_BYTES(np, nz, ny)                                      \
    MPCC_MAX2_(MPCC_MAX2_(MPCC_SOLVE_REQUEST_BYTES(np, nz, ny),                \
                          MPCC_SOLVE_REPLY_BYTES(nz, ny)),                     \
               MPCC_ERROR_FIXED + MPCC_MESSAGE_MAX)

/* Authentication trailer (u64 client id, u64 epoch, u64 counter, 32-byte tag) and a buffer
 * for a signed exchange. */
#define MPCC_TRAILER_BYTES 56u
#define MPCC_COUNTER_MAX 9007199254740992ull /* counters run from 1 to 2^53 */
#define MPCC_KEY_BYTES 32u
#define MPCC_UDP_AUTH_BUFFER_BYTES(np, nz, ny)                                              \
    (MPCC_SOLVE_REQUEST_BYTES(np, nz, ny) + MPCC_TRAILER_BYTES +                            \
     MPCC_MAX2_(MPCC_SOLVE_REPLY_BYTES(nz, ny), MPCC_ERROR_FIXED + MPCC_MESSAGE_MAX) +     \
     MPCC_TRAILER_BYTES)

/* Return codes. */
#define MPCC_OK 0              /* success */
#define MPCC_E_SERVER 1        /* the server sent an error reply (mpcc_error filled) */
#define MPCC_E_TIMEOUT (-1)    /* no (matching) reply within the timeout */
#define MPCC_E_SYSTEM (-2)     /* a socket call failed (errno kept) */
#define MPCC_E_BUFFER (-3)     /* a caller buffer or array is too small */
#define MPCC_E_PROTOCOL (-4)   /* the reply is malformed or of an unexpected type */
#define MPCC_E_ARGUMENT (-5)   /* bad argument (address, lengths, NULL) */
#define MPCC_E_AUTH (-6)       /* with a key: no reply with a valid tag (an unauthenticated refusal, if any, kept) */
#define MPCC_E_NOT_FINITE (-7) /* the reply holds a NaN or an Inf: refused */

/* ------------------------------------------------------------ types */

/* A solve request. initial_guess NULL: warm start from the server's previous
 * solution. initial_multipliers NULL: none. has_penalty 0: the solver's own. */
typedef struct {
    const double *parameter;            /* np values */
    uint32_t np;
    const double *initial_guess;        /* nz0 values, or NULL */
    uint32_t nz0;
    const double *initial_multipliers;  /* ny0 values, or NULL */
    uint32_t ny0;
    int has_penalty;                    /* 1: send initial_penalty */
    double initial_penalty;             /* must be finite and > 0 when sent */
    uint32_t max_age_ms;                /* UDP: longest wait in the server before the solve (0: its own) */
} mpcc_request;

/* A decoded solve reply. Set solution/solution_cap (and multipliers/
 * multipliers_cap) to caller arrays before decoding: mpcc_result_init(). */
typedef struct {
    uint32_t request_id;
    uint32_t status;                    /* 0 Converged, 1 NotConvergedIterations, ... */
    uint32_t num_outer_iterations;
    uint32_t num_inner_iterations;
    uint32_t nz, ny, nu;                /* counts in the reply (u_0 = solution[0 .. nu)) */
    double last_problem_norm_fpr;
    double delta_y_norm_over_c;
    double f2_norm;                     /* ||G(z)|| */
    double cost;
    double penalty;
    double solve_time_ms;
    uint32_t ngroups;                   /* constraint groups carried */
    int constraints_met;                /* 1: every group within its tolerance */
    double max_violation;               /* largest violation, constraints' own units */
    double stationarity;                /* KKT stationarity residual (0: not measured) */
    double complementarity;             /* KKT complementarity residual (0: not measured) */
    double group_violations[MPCC_MAX_GROUPS]; /* per group, the manifest's order */
    double *solution;                   /* caller array: nz values are written */
    size_t solution_cap;
    double *multipliers;                /* caller array (may be NULL when ny = 0) */
    size_t multipliers_cap;
} mpcc_result;

/* An error reply: the server's code and message (NUL-terminated). */
typedef struct {
    uint32_t request_id;
    uint32_t code;
    char message[MPCC_MESSAGE_MAX + 1];
} mpcc_error;

/* A pong: the solver's dimensions and name (NUL-terminated). */
typedef struct {
    uint32_t request_id;
    uint32_t np, nz, ny, nu;
    char name[MPCC_NAME_MAX + 1];
} mpcc_pong;

/* A UDP client: one connected socket. */
typedef struct {
    int fd;
    int timeout_ms;     /* per attempt */
    int retries;        /* extra attempts after a timeout (0: one try) */
    uint32_t next_id;   /* request ids, from 1, wrapping (0 is never used) */
    int has_key;        /* 1 after mpcc_udp_set_key() */
    uint8_t key[32];    /* the server's key */
    uint64_t counter;   /* last counter sent (1, 2, 3, ...) */
    uint64_t client_id; /* this client's id (random, nonzero), signed in every request */
    uint64_t epoch;     /* the server's epoch, from its last signed reply (0: not known yet) */
    mpcc_error refusal; /* last unauthenticated error reply of a keyed exchange (code 0: none); not believed */
} mpcc_udp;

/* ------------------------------------------------------------ byte order */
MPCC_API void mpcc_put_u16(uint8_t *b, uint16_t v) {
    b[0] = (uint8_t)(v & 0xFFu);
    b[1] = (uint8_t)((v >> 8) & 0xFFu);
}
MPCC_API void mpcc_put_u32(uint8_t *b, uint32_t v) {
    int i;
    for (i = 0; i < 4; ++i) b[i] = (uint8_t)((v >> (8 * i)) & 0xFFu);
}
MPCC_API void mpcc_put_u64(uint8_t *b, uint64_t v) {
    int i;
    for (i = 0; i < 8; ++i) b[i] = (uint8_t)((v >> (8 * i)) & 0xFFu);
}
MPCC_API void mpcc_put_f64(uint8_t *b, double x) {
    uint64_t v;
    memcpy(&v, &x, sizeof v); /* the IEEE-754 bits, then byte by byte */
    mpcc_put_u64(b, v);
}
MPCC_API uint16_t mpcc_get_u16(const uint8_t *b) {
    return (uint16_t)((unsigned)b[0] | ((unsigned)b[1] << 8));
}
MPCC_API uint32_t mpcc_get_u32(const uint8_t *b) {
    return (uint32_t)b[0] | ((uint32_t)b[1] << 8) | ((uint32_t)b[2] << 16) | ((uint32_t)b[3] << 24);
}
MPCC_API uint64_t mpcc_get_u64(const uint8_t *b) {
    uint64_t v = 0;
    int i;
    for (i = 7; i >= 0; --i) v = (v << 8) | (uint64_t)b[i];
    return v;
}
MPCC_API double mpcc_get_f64(const uint8_t *b) {
    uint64_t v = mpcc_get_u64(b);
    double x;
    memcpy(&x, &v, sizeof x);
    return x;
}
/* 1 when the n f64 at b are all finite (the exponent bits not all ones), else 0. */
MPCC_API int mpcc_all_finite_(const uint8_t *b, size_t n) {
    size_t i;
    for (i = 0; i < n; ++i)
        if (((mpcc_get_u64(b + 8u * i) >> 52) & 0x7FFu) == 0x7FFu) return 0;
    return 1;
}

/* ------------------------------------------------------------ SHA-256, HMAC */

typedef struct {
    uint32_t h[8];
    uint64_t len;
    uint8_t blk[64];
    size_t used;
} mpcc_sha256_;

MPCC_API uint32_t mpcc_rotr_(uint32_t x, unsigned n) { return (x >> n) | (x << (32u - n)); }

MPCC_API void mpcc_sha256_block_(uint32_t h[8], const uint8_t *b) {
    static const uint32_t k[64] = {
        0x428a2f98u, 0x71374491u, 0xb5c0fbcfu, 0xe9b5dba5u, 0x3956c25bu, 0x59f111f1u, 0x923f82a4u, 0xab1c5ed5u,
        0xd807aa98u, 0x12835b01u, 0x243185beu, 0x550c7dc3u, 0x72be5d74u, 0x80deb1feu, 0x9bdc06a7u, 0xc19bf174u,
        0xe49b69c1u, 0xefbe4786u, 0x0fc19dc6u, 0x240ca1ccu, 0x2de92c6fu, 0x4a7484aau, 0x5cb0a9dcu, 0x76f988dau,
        0x983e5152u, 0xa831c66du, 0xb00327c8u, 0xbf597fc7u, 0xc6e00bf3u, 0xd5a79147u, 0x06ca6351u, 0x14292967u,
        0x27b70a85u, 0x2e1b2138u, 0x4d2c6dfcu, 0x53380d13u, 0x650a7354u, 0x766a0abbu, 0x81c2c92eu, 0x92722c85u,
        0xa2bfe8a1u, 0xa81a664bu, 0xc24b8b70u, 0xc76c51a3u, 0xd192e819u, 0xd6990624u, 0xf40e3585u, 0x106aa070u,
        0x19a4c116u, 0x1e376c08u, 0x2748774cu, 0x34b0bcb5u, 0x391c0cb3u, 0x4ed8aa4au, 0x5b9cca4fu, 0x682e6ff3u,
        0x748f82eeu, 0x78a5636fu, 0x84c87814u, 0x8cc70208u, 0x90befffau, 0xa4506cebu, 0xbef9a3f7u, 0xc67178f2u};
    uint32_t w[64], v[8], t1, t2;
    int i;
    for (i = 0; i < 16; ++i)
        w[i] = ((uint32_t)b[4 * i] << 24) | ((uint32_t)b[4 * i + 1] << 16) | ((uint32_t)b[4 * i + 2] << 8) | b[4 * i + 3];
    for (i = 16; i < 64; ++i)
        w[i] = w[i - 16] + (mpcc_rotr_(w[i - 15], 7) ^ mpcc_rotr_(w[i - 15], 18) ^ (w[i - 15] >> 3)) + w[i - 7] +
               (mpcc_rotr_(w[i - 2], 17) ^ mpcc_rotr_(w[i - 2], 19) ^ (w[i - 2] >> 10));
    memcpy(v, h, sizeof v);
    for (i = 0; i < 64; ++i) {
        t1 = v[7] + (mpcc_rotr_(v[4], 6) ^ mpcc_rotr_(v[4], 11) ^ mpcc_rotr_(v[4], 25)) +
             ((v[4] & v[5]) ^ (~v[4] & v[6])) + k[i] + w[i];
        t2 = (mpcc_rotr_(v[0], 2) ^ mpcc_rotr_(v[0], 13) ^ mpcc_rotr_(v[0], 22)) +
             ((v[0] & v[1]) ^ (v[0] & v[2]) ^ (v[1] & v[2]));
        memmove(v + 1, v, 7 * sizeof v[0]);
        v[4] += t1;
        v[0] = t1 + t2;
    }
    for (i = 0; i < 8; ++i) h[i] += v[i];
}

MPCC_API void mpcc_sha256_init_(mpcc_sha256_ *c) {
    static const uint32_t iv[8] = {0x6a09e667u, 0xbb67ae85u, 0x3c6ef372u, 0xa54ff53au,
                                   0x510e527fu, 0x9b05688cu, 0x1f83d9abu, 0x5be0cd19u};
    memcpy(c->h, iv, sizeof iv);
    c->len = 0;
    c->used = 0;
}

MPCC_API void mpcc_sha256_update_(mpcc_sha256_ *c, const uint8_t *p, size_t n) {
    c->len += n;
    while (n > 0) {
        size_t take = 64 - c->used < n ? 64 - c->used : n;
        memcpy(c->blk + c->used, p, take);
        c->used += take;
        p += take;
        n -= take;
        if (c->used == 64) {
            mpcc_sha256_block_(c->h, c->blk);
            c->used = 0;
        }
    }
}

MPCC_API void mpcc_sha256_final_(mpcc_sha256_ *c, uint8_t out[32]) {
    uint64_t bits = c->len * 8u;
    uint8_t pad = 0x80, zero = 0, lenb[8];
    int i;
    mpcc_sha256_update_(c, &pad, 1);
    while (c->used != 56) mpcc_sha256_update_(c, &zero, 1);
    for (i = 0; i < 8; ++i) lenb[i] = (uint8_t)(bits >> (56 - 8 * i));
    mpcc_sha256_update_(c, lenb, 8);
    for (i = 0; i < 8; ++i) {
        out[4 * i] = (uint8_t)(c->h[i] >> 24);
        out[4 * i + 1] = (uint8_t)(c->h[i] >> 16);
        out[4 * i + 2] = (uint8_t)(c->h[i] >> 8);
        out[4 * i + 3] = (uint8_t)c->h[i];
    }
}

/* HMAC-SHA256 with a 32-byte key over msg[0 .. n) into tag. */
MPCC_API void mpcc_hmac_sha256(const uint8_t key[32], const uint8_t *msg, size_t n, uint8_t tag[32]) {
    uint8_t pad[64], inner[32];
    mpcc_sha256_ c;
    int i;
    for (i = 0; i < 64; ++i) pad[i] = (uint8_t)((i < 32 ? key[i] : 0) ^ 0x36);
    mpcc_sha256_init_(&c);
    mpcc_sha256_update_(&c, pad, 64);
    mpcc_sha256_update_(&c, msg, n);
    mpcc_sha256_final_(&c, inner);
    for (i = 0; i < 64; ++i) pad[i] = (uint8_t)((i < 32 ? key[i] : 0) ^ 0x5c);
    mpcc_sha256_init_(&c);
    mpcc_sha256_update_(&c, pad, 64);
    mpcc_sha256_update_(&c, inner, 32);
    mpcc_sha256_final_(&c, tag);
}

MPCC_API int mpcc_hex_digit_(char c) {
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

/* 1 for a trivially weak key: fewer than 8 different byte values (all zeros, ...), or its
 * second half equal to its first (a short pattern repeated). */
MPCC_API int mpcc_weak_key(const uint8_t key[32]) {
    uint8_t seen[256];
    int i, distinct = 0;
    memset(seen, 0, sizeof seen);
    for (i = 0; i < 32; ++i) {
        if (!seen[key[i]]) ++distinct;
        seen[key[i]] = 1;
    }
    return distinct < 8 || memcmp(key, key + 16, 16) == 0;
}

/* Reads the server's key file: 64 hex digits, whitespace around them ignored, at most 4096
 * bytes. As the server, refuses a file writable by its group or others and a weak key.
 * Returns MPCC_OK, or MPCC_E_ARGUMENT with a sentence naming the file in why (cap bytes). */
MPCC_API int mpcc_read_key_file(const char *path, uint8_t key[32], char *why, size_t cap) {
    char text[4097];
    struct stat st;
    size_t n, a = 0, b, i;
    FILE *f = path != NULL ? fopen(path, "rb") : NULL;
    if (f == NULL) {
        snprintf(why, cap, "cannot open key file '%s': %s", path ? path : "", strerror(errno));
        return MPCC_E_ARGUMENT;
    }
    if (fstat(fileno(f), &st) != 0 || (st.st_mode & (S_IWGRP | S_IWOTH))) {
        snprintf(why, cap, "key file '%s' is writable by its group or others: chmod 600 it", path);
        fclose(f);
        return MPCC_E_ARGUMENT;
    }
    n = fread(text, 1, sizeof text, f);
    fclose(f);
    b = n;
    while (a < b && (text[a] == ' ' || text[a] == '\n' || text[a] == '\t' || text[a] == '\r')) ++a;
    while (b > a && (text[b - 1] == ' ' || text[b - 1] == '\n' || text[b - 1] == '\t' || text[b - 1] == '\r')) --b;
    if (n == sizeof text || b - a != 64) {
        snprintf(why, cap, "key file '%s': expected 64 hex digits (a 32-byte key)", path);
        return MPCC_E_ARGUMENT;
    }
    for (i = 0; i < 32; ++i) {
        int hi = mpcc_hex_digit_(text[a + 2 * i]), lo = mpcc_hex_digit_(text[a + 2 * i + 1]);
        if (hi < 0 || lo < 0) {
            snprintf(why, cap, "key file '%s' holds a character that is not a hex digit", path);
            return MPCC_E_ARGUMENT;
        }
        key[i] = (uint8_t)(hi * 16 + lo);
    }
    memset(text, 0, sizeof text);
    if (mpcc_weak_key(key)) {
        snprintf(why, cap, "key file '%s' holds a weak key (fewer than 8 different byte values, or one "
                 "half repeated)", path);
        memset(key, 0, 32);
        return MPCC_E_ARGUMENT;
    }
    return MPCC_OK;
}

/* Appends the authentication trailer to the datagram buf[0 .. len) (header
 * byte 12 set; client id, epoch, counter, tag). Returns the new length or MPCC_E_BUFFER. */
MPCC_API long mpcc_sign_datagram(const uint8_t key[32], uint8_t *buf, size_t len, size_t cap, uint64_t client,
                                 uint64_t epoch, uint64_t counter) {
    if (buf == NULL || len < MPCC_HEADER_BYTES || cap < len + MPCC_TRAILER_BYTES) return MPCC_E_BUFFER;
    buf[12] = 1;
    mpcc_put_u64(buf + len, client);
    mpcc_put_u64(buf + len + 8, epoch);
    mpcc_put_u64(buf + len + 16, counter);
    mpcc_hmac_sha256(key, buf, len + 24, buf + len + 24);
    return (long)(len + MPCC_TRAILER_BYTES);
}

/* Checks the trailer of buf[0 .. len): on a valid tag, clears header byte 12,
 * stores the client id, epoch and counter (each pointer may be NULL) and returns
 * the length without the trailer; else -1. */
MPCC_API long mpcc_verify_datagram(const uint8_t key[32], uint8_t *buf, size_t len, uint64_t *client,
                                   uint64_t *epoch, uint64_t *counter) {
    uint8_t tag[32];
    unsigned diff = 0;
    const uint8_t *t;
    int i;
    if (buf == NULL || len < MPCC_HEADER_BYTES + MPCC_TRAILER_BYTES || buf[12] != 1) return -1;
    mpcc_hmac_sha256(key, buf, len - 32, tag);
    for (i = 0; i < 32; ++i) diff |= (unsigned)(tag[i] ^ buf[len - 32 + (size_t)i]);
    if (diff != 0) return -1;
    t = buf + len - MPCC_TRAILER_BYTES;
    if (client != NULL) *client = mpcc_get_u64(t);
    if (epoch != NULL) *epoch = mpcc_get_u64(t + 8);
    if (counter != NULL) *counter = mpcc_get_u64(t + 16);
    buf[12] = 0;
    return (long)(len - MPCC_TRAILER_BYTES);
}

/* A random nonzero client id (/dev/urandom; without it, the clocks and the process id, hashed). */
MPCC_API uint64_t mpcc_random_client_id_(void) {
    uint8_t b[32];
    uint64_t id = 0;
    size_t got = 0;
    int i;
    FILE *f = fopen("/dev/urandom", "rb");
    if (f != NULL) {
        got = fread(b, 1, 8, f);
        fclose(f);
    }
    if (got != 8) {
        struct { struct timespec a, b; long pid; } seed;
        memset(&seed, 0, sizeof seed);
        clock_gettime(CLOCK_MONOTONIC, &seed.a);
        clock_gettime(CLOCK_REALTIME, &seed.b);
        seed.pid = (long)getpid();
        mpcc_hmac_sha256(b, (const uint8_t *)&seed, sizeof seed, b);
    }
    for (i = 0; i < 8; ++i) id = (id << 8) | b[i];
    return id ? id : 1u;
}

/* ------------------------------------------------------------ encoding */

/* The 16-byte common header. */
MPCC_API void mpcc_encode_header(uint8_t *b, unsigned type, unsigned flags, uint32_t request_id) {
    b[0] = 0x4D; b[1] = 0x50; b[2] = 0x43; b[3] = 0x31; /* "MPC1" */
    b[4] = (uint8_t)MPCC_VERSION;
    b[5] = (uint8_t)type;
    mpcc_put_u16(b + 6, (uint16_t)flags);
    mpcc_put_u32(b + 8, request_id);
    mpcc_put_u32(b + 12, 0u);
}

/* A ping datagram (16 bytes) into buf. Returns its length, or MPCC_E_BUFFER. */
MPCC_API long mpcc_encode_ping(uint8_t *buf, size_t cap, uint32_t request_id) {
    if (buf == NULL || cap < MPCC_HEADER_BYTES) return MPCC_E_BUFFER;
    mpcc_encode_header(buf, MPCC_T_PING, 0u, request_id);
    return (long)MPCC_HEADER_BYTES;
}

/* A solve-request datagram into buf. Returns its length, or MPCC_E_BUFFER /
 * MPCC_E_ARGUMENT. Values are sent as given (the server checks them). */
MPCC_API long mpcc_encode_solve(uint8_t *buf, size_t cap, uint32_t request_id, const mpcc_request *req) {
    uint32_t nz0, ny0, i;
    unsigned flags = 0;
    size_t need;
    uint8_t *q;
    if (buf == NULL || req == NULL || (req->np > 0 && req->parameter == NULL)) return MPCC_E_ARGUMENT;
    nz0 = req->initial_guess != NULL ? req->nz0 : 0u;
    ny0 = req->initial_multipliers != NULL ? req->ny0 : 0u;
    if ((size_t)req->np + nz0 + ny0 > (MPCC_MAX_DATAGRAM - MPCC_SOLVE_FIXED) / 8u) return MPCC_E_ARGUMENT;
    need = MPCC_SOLVE_FIXED + 8u * ((size_t)req->np + nz0 + ny0);
    if (cap < need) return MPCC_E_BUFFER;
    if (req->initial_guess != NULL) flags |= MPCC_F_INITIAL_GUESS;
    if (req->initial_multipliers != NULL) flags |= MPCC_F_MULTIPLIERS;
    if (req->has_penalty) flags |= MPCC_F_INITIAL_PENALTY;
    mpcc_encode_header(buf, MPCC_T_SOLVE, flags, request_id);
    mpcc_put_u32(buf + 16, req->np);
    mpcc_put_u32(buf + 20, nz0);
    mpcc_put_u32(buf + 24, ny0);
    mpcc_put_u32(buf + 28, req->max_age_ms);
    mpcc_put_f64(buf + 32, req->has_penalty ? req->initial_penalty : 0.0);
    q = buf + MPCC_SOLVE_FIXED;
    for (i = 0; i < req->np; ++i, q += 8) mpcc_put_f64(q, req->parameter[i]);
    for (i = 0; i < nz0; ++i, q += 8) mpcc_put_f64(q, req->initial_guess[i]);
    for (i = 0; i < ny0; ++i, q += 8) mpcc_put_f64(q, req->initial_multipliers[i]);
    return (long)need;
}

/* ------------------------------------------------------------ decoding */

/* Point a result at caller arrays (solution: nz values; multipliers: ny, may be NULL/0). */
MPCC_API void mpcc_result_init(mpcc_result *r, double *solution, size_t solution_cap,
                               double *multipliers, size_t multipliers_cap) {
    memset(r, 0, sizeof *r);
    r->solution = solution;
    r->solution_cap = solution_cap;
    r->multipliers = multipliers;
    r->multipliers_cap = multipliers_cap;
}

/* The header's magic and version; returns the message type or MPCC_E_PROTOCOL. */
MPCC_API int mpcc_check_header(const uint8_t *b, size_t len) {
    if (b == NULL || len < MPCC_HEADER_BYTES) return MPCC_E_PROTOCOL;
    if (b[0] != 0x4D || b[1] != 0x50 || b[2] != 0x43 || b[3] != 0x31) return MPCC_E_PROTOCOL;
    if (b[4] != MPCC_VERSION) return MPCC_E_PROTOCOL;
    return (int)b[5];
}

/* An error reply into err. Returns MPCC_E_SERVER when it is one, else MPCC_E_PROTOCOL. */
MPCC_API int mpcc_decode_error(const uint8_t *b, size_t len, mpcc_error *err) {
    size_t n;
    if (mpcc_check_header(b, len) != (int)MPCC_T_ERROR || len < MPCC_ERROR_FIXED) return MPCC_E_PROTOCOL;
    n = mpcc_get_u16(b + 20);
    if (n > MPCC_MESSAGE_MAX || len != MPCC_ERROR_FIXED + n) return MPCC_E_PROTOCOL;
    if (err != NULL) {
        err->request_id = mpcc_get_u32(b + 8);
        err->code = mpcc_get_u32(b + 16);
        memcpy(err->message, b + MPCC_ERROR_FIXED, n);
        err->message[n] = '\0';
    }
    return MPCC_E_SERVER;
}

/* A solve reply into res (arrays set by mpcc_result_init), or an error reply
 * into err. Returns MPCC_OK, MPCC_E_SERVER, MPCC_E_BUFFER (an array too
 * small; the statistics are filled), MPCC_E_NOT_FINITE (a NaN or an Inf
 * anywhere in the reply; the caller's arrays untouched) or MPCC_E_PROTOCOL. */
MPCC_API int mpcc_decode_solve_reply(const uint8_t *b, size_t len, mpcc_result *res, mpcc_error *err) {
    int type = mpcc_check_header(b, len);
    uint32_t i;
    if (type == (int)MPCC_T_ERROR) return mpcc_decode_error(b, len, err);
    if (type != (int)MPCC_T_SOLVE_REPLY || len < MPCC_REPLY_FIXED || res == NULL) return MPCC_E_PROTOCOL;
    res->request_id = mpcc_get_u32(b + 8);
    res->status = mpcc_get_u32(b + 16);
    res->num_outer_iterations = mpcc_get_u32(b + 20);
    res->num_inner_iterations = mpcc_get_u32(b + 24);
    res->nz = mpcc_get_u32(b + 28);
    res->ny = mpcc_get_u32(b + 32);
    res->nu = mpcc_get_u32(b + 36);
    res->last_problem_norm_fpr = mpcc_get_f64(b + 40);
    res->delta_y_norm_over_c = mpcc_get_f64(b + 48);
    res->f2_norm = mpcc_get_f64(b + 56);
    res->cost = mpcc_get_f64(b + 64);
    res->penalty = mpcc_get_f64(b + 72);
    res->solve_time_ms = mpcc_get_f64(b + 80);
    if (res->nz > MPCC_MAX_DATAGRAM / 8u || res->ny > MPCC_MAX_DATAGRAM / 8u || res->nu > res->nz ||
        len < MPCC_REPLY_FIXED + MPCC_TRAILER_FIXED + 8u * ((size_t)res->nz + res->ny))
        return MPCC_E_PROTOCOL;
    {
        const uint8_t *t = b + MPCC_REPLY_FIXED + 8u * ((size_t)res->nz + res->ny);
        uint32_t flags = mpcc_get_u32(t + 4);
        res->ngroups = mpcc_get_u32(t);
        res->max_violation = mpcc_get_f64(t + 8);
        res->stationarity = mpcc_get_f64(t + 16);
        res->complementarity = mpcc_get_f64(t + 24);
        if (res->ngroups > MPCC_MAX_GROUPS || flags > 1u ||
            len != MPCC_REPLY_FIXED + MPCC_TRAILER_FIXED + 8u * ((size_t)res->nz + res->ny + res->ngroups))
            return MPCC_E_PROTOCOL;
        /* every real of the reply finite, or nothing is written to the caller's arrays */
        if (!mpcc_all_finite_(b + 40, 6) || !mpcc_all_finite_(b + MPCC_REPLY_FIXED, (size_t)res->nz + res->ny) ||
            !mpcc_all_finite_(t + 8, (MPCC_TRAILER_FIXED - 8u) / 8u + (size_t)res->ngroups))
            return MPCC_E_NOT_FINITE;
        res->constraints_met = (int)flags;
        for (i = 0; i < res->ngroups; ++i) res->group_violations[i] = mpcc_get_f64(t + MPCC_TRAILER_FIXED + 8u * i);
    }
    if (res->nz > res->solution_cap || (res->nz > 0 && res->solution == NULL) ||
        res->ny > res->multipliers_cap || (res->ny > 0 && res->multipliers == NULL))
        return MPCC_E_BUFFER;
    for (i = 0; i < res->nz; ++i) res->solution[i] = mpcc_get_f64(b + MPCC_REPLY_FIXED + 8u * i);
    for (i = 0; i < res->ny; ++i)
        res->multipliers[i] = mpcc_get_f64(b + MPCC_REPLY_FIXED + 8u * ((size_t)res->nz + i));
    return MPCC_OK;
}

/* A pong into out, or an error reply into err. */
MPCC_API int mpcc_decode_pong(const uint8_t *b, size_t len, mpcc_pong *out, mpcc_error *err) {
    int type = mpcc_check_header(b, len);
    size_t n;
    if (type == (int)MPCC_T_ERROR) return mpcc_decode_error(b, len, err);
    if (type != (int)MPCC_T_PONG || len < MPCC_PONG_FIXED || out == NULL) return MPCC_E_PROTOCOL;
    n = mpcc_get_u16(b + 32);
    if (n > MPCC_NAME_MAX || len != MPCC_PONG_FIXED + n) return MPCC_E_PROTOCOL;
    out->request_id = mpcc_get_u32(b + 8);
    out->np = mpcc_get_u32(b + 16);
    out->nz = mpcc_get_u32(b + 20);
    out->ny = mpcc_get_u32(b + 24);
    out->nu = mpcc_get_u32(b + 28);
    memcpy(out->name, b + MPCC_PONG_FIXED, n);
    out->name[n] = '\0';
    return MPCC_OK;
}

/* BEGIN generated by codegen/abi.py (c client statuses): python -m codegen abi --write */
/* Name of an exit status (docs/PROTOCOL.md section 1). */
MPCC_API const char *mpcc_status_name(uint32_t status) {
    switch (status) {
    case 0: return "Converged";
    case 1: return "NotConvergedIterations";
    case 2: return "NotConvergedOutOfTime";
    case 3: return "NotFiniteInput";
    case 4: return "NotConvergedNotFiniteComputation";
    case 5: return "GuardPreviousPlan";
    case 6: return "GuardFallback";
    case 7: return "NotConvergedInfeasible";
    case 8: return "NotConvergedDiverged";
    default: return "Unknown";
    }
}
/* END generated by codegen/abi.py (c client statuses) */

/* Text of a return code. */
MPCC_API const char *mpcc_strerror(int rc) {
    switch (rc) {
    case MPCC_OK: return "ok";
    case MPCC_E_SERVER: return "server error reply";
    case MPCC_E_TIMEOUT: return "timeout";
    case MPCC_E_SYSTEM: return "socket error";
    case MPCC_E_BUFFER: return "buffer too small";
    case MPCC_E_PROTOCOL: return "malformed reply";
    case MPCC_E_ARGUMENT: return "bad argument";
    case MPCC_E_AUTH: return "no reply with a valid tag for this request";
    case MPCC_E_NOT_FINITE: return "reply holds a NaN or an Inf (refused)";
    default: return "unknown";
    }
}

/* ------------------------------------------------------------ sockets */

MPCC_API long mpcc_now_ms_(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (long)ts.tv_sec * 1000L + (long)(ts.tv_nsec / 1000000L);
}

/* Waits until fd is readable (events POLLIN) or writable (POLLOUT), at most
 * until the monotonic deadline. Returns 1 ready, 0 timeout, MPCC_E_SYSTEM. */
MPCC_API int mpcc_wait_(int fd, short events, long deadline_ms) {
    for (;;) {
        struct pollfd pfd;
        long left = deadline_ms - mpcc_now_ms_();
        int n;
        if (left < 0) left = 0;
        pfd.fd = fd;
        pfd.events = events;
        pfd.revents = 0;
        n = poll(&pfd, 1, (int)(left > 0x7FFFFFFFL ? 0x7FFFFFFFL : left));
        if (n > 0) return 1;
        if (n == 0) return 0;
        if (errno != EINTR) return MPCC_E_SYSTEM;
    }
}

MPCC_API int mpcc_addr_(struct sockaddr_in *sa, const char *host, uint16_t port) {
    memset(sa, 0, sizeof *sa);
    sa->sin_family = AF_INET;
    sa->sin_port = htons(port);
    if (host == NULL || inet_pton(AF_INET, host, &sa->sin_addr) != 1) return MPCC_E_ARGUMENT;
    return MPCC_OK;
}

/* Opens a UDP socket connected to host:port (dotted IPv4). timeout_ms per
 * attempt; c->retries may be raised afterwards (default 0). */
MPCC_API int mpcc_udp_open(mpcc_udp *c, const char *host, uint16_t port, int timeout_ms) {
    struct sockaddr_in sa;
    if (c == NULL) return MPCC_E_ARGUMENT;
    c->fd = -1;
    c->timeout_ms = timeout_ms > 0 ? timeout_ms : 1000;
    c->retries = 0;
    c->next_id = 1;
    c->has_key = 0;
    c->counter = 0;
    c->client_id = 0;
    c->epoch = 0;
    memset(&c->refusal, 0, sizeof c->refusal);
    if (mpcc_addr_(&sa, host, port) != MPCC_OK) return MPCC_E_ARGUMENT;
    c->fd = socket(AF_INET, SOCK_DGRAM, 0);
    if (c->fd < 0) return MPCC_E_SYSTEM;
    if (connect(c->fd, (const struct sockaddr *)&sa, sizeof sa) != 0) {
        int e = errno;
        close(c->fd);
        c->fd = -1;
        errno = e;
        return MPCC_E_SYSTEM;
    }
    return MPCC_OK;
}

/* Authenticate every request with the server's 32-byte key (docs/PROTOCOL.md 6).
 * The client draws a random client id and numbers its requests 1, 2, 3, ...;
 * it learns the server's epoch from the first signed reply. */
MPCC_API void mpcc_udp_set_key(mpcc_udp *c, const uint8_t key[32]) {
    if (c == NULL || key == NULL) return;
    memcpy(c->key, key, 32);
    c->has_key = 1;
    c->client_id = mpcc_random_client_id_();
    c->epoch = 0;
    c->counter = 0;
}

MPCC_API uint64_t mpcc_udp_next_counter_(mpcc_udp *c) {
    return ++c->counter;
}

MPCC_API void mpcc_udp_close(mpcc_udp *c) {
    if (c != NULL && c->fd >= 0) {
        close(c->fd);
        c->fd = -1;
    }
}

MPCC_API uint32_t mpcc_udp_next_id_(mpcc_udp *c) {
    uint32_t id = c->next_id++;
    if (c->next_id == 0) c->next_id = 1;
    return id;
}

/* Sends the datagram req[0 .. req_len) and waits for the reply carrying
 * request_id; any other datagram (another id, id 0, not this protocol)
 * is dropped unread. Each attempt waits timeout_ms in all. Retries c->retries times after a timeout. reply may be the same
 * buffer as req. Returns MPCC_OK with *reply_len set, MPCC_E_TIMEOUT,
 * MPCC_E_SYSTEM or MPCC_E_BUFFER. */
MPCC_API int mpcc_udp_exchange(mpcc_udp *c, const uint8_t *req, size_t req_len, uint32_t request_id,
                               uint8_t *reply, size_t reply_cap, size_t *reply_len) {
    int attempt, k;
    uint8_t junk[1];
    if (c == NULL || c->fd < 0 || req == NULL || reply == NULL || reply_len == NULL) return MPCC_E_ARGUMENT;
    /* drop replies left over from earlier timed-out requests (bounded) */
    for (k = 0; k < 256 && mpcc_wait_(c->fd, POLLIN, 0) == 1; ++k)
        if (recv(c->fd, junk, sizeof junk, 0) < 0 && errno != EINTR) break;
    for (attempt = 0; attempt <= c->retries; ++attempt) {
        long deadline = mpcc_now_ms_() + c->timeout_ms;
        ssize_t sent = send(c->fd, req, req_len, 0);
        if (sent < 0 || (size_t)sent != req_len) return MPCC_E_SYSTEM;
        for (;;) {
            uint8_t head[MPCC_HEADER_BYTES];
            struct iovec iov;
            struct msghdr msg;
            ssize_t n;
            uint32_t id;
            int w = mpcc_wait_(c->fd, POLLIN, deadline);
            if (w == 0) break;
            if (w < 0) return MPCC_E_SYSTEM;
            /* look at the header first, so that a stale reply never overwrites req (req may be reply) */
            n = recv(c->fd, head, sizeof head, MSG_PEEK);
            if (n < 0) {
                if (errno == EINTR || errno == EAGAIN || errno == EWOULDBLOCK) continue;
                return MPCC_E_SYSTEM; /* e.g. ECONNREFUSED: nothing listens there */
            }
            id = (size_t)n == sizeof head ? mpcc_get_u32(head + 8) : 0u;
            if ((size_t)n < sizeof head || head[0] != 0x4D || head[1] != 0x50 || head[2] != 0x43 ||
                head[3] != 0x31 || id != request_id || id == 0) {
                if (recv(c->fd, junk, sizeof junk, 0) < 0 && errno != EINTR && errno != EAGAIN) return MPCC_E_SYSTEM;
                continue; /* not ours: dropped */
            }
            memset(&msg, 0, sizeof msg);
            iov.iov_base = reply;
            iov.iov_len = reply_cap;
            msg.msg_iov = &iov;
            msg.msg_iovlen = 1;
            n = recvmsg(c->fd, &msg, 0);
            if (n < 0) {
                if (errno == EINTR || errno == EAGAIN || errno == EWOULDBLOCK) continue;
                return MPCC_E_SYSTEM;
            }
            if (msg.msg_flags & MSG_TRUNC) return MPCC_E_BUFFER;
            *reply_len = (size_t)n;
            return MPCC_OK;
        }
    }
    return MPCC_E_TIMEOUT;
}

/* A signed exchange: req[0 .. plain_len) is the plain request (req_cap >=
 * plain_len + 56), signed afresh with a new counter on every attempt; a
 * reply counts only with this request id and a valid tag, this client id
 * and this counter (its trailer is then stripped, its epoch kept). An
 * unauthenticated error reply is kept in c->refusal and dropped: at the
 * deadline the result is MPCC_E_AUTH when one came, else MPCC_E_TIMEOUT. A
 * signed 1004 (a new server epoch) makes the client sign again for the
 * reply's epoch, once. */
MPCC_API int mpcc_udp_exchange_signed_(mpcc_udp *c, uint8_t *req, size_t plain_len, size_t req_cap,
                                       uint32_t request_id, uint8_t *reply, size_t reply_cap,
                                       size_t *reply_len) {
    int attempt, resigned = 0;
    memset(&c->refusal, 0, sizeof c->refusal);
    for (attempt = 0; attempt <= c->retries; ++attempt) {
        uint64_t counter = mpcc_udp_next_counter_(c), got = 0, got_client = 0, got_epoch = 0;
        long n = mpcc_sign_datagram(c->key, req, plain_len, req_cap, c->client_id, c->epoch, counter);
        long deadline = mpcc_now_ms_() + c->timeout_ms;
        ssize_t sent;
        if (n < 0) return (int)n;
        sent = send(c->fd, req, (size_t)n, 0);
        if (sent < 0 || sent != (ssize_t)n) return MPCC_E_SYSTEM;
        for (;;) {
            struct iovec iov;
            struct msghdr msg;
            ssize_t r;
            long plain;
            uint32_t id;
            int w = mpcc_wait_(c->fd, POLLIN, deadline);
            if (w == 0) break;
            if (w < 0) return MPCC_E_SYSTEM;
            memset(&msg, 0, sizeof msg);
            iov.iov_base = reply;
            iov.iov_len = reply_cap;
            msg.msg_iov = &iov;
            msg.msg_iovlen = 1;
            r = recvmsg(c->fd, &msg, 0);
            if (r < 0) {
                if (errno == EINTR || errno == EAGAIN || errno == EWOULDBLOCK) continue;
                return MPCC_E_SYSTEM;
            }
            if ((msg.msg_flags & MSG_TRUNC) || (size_t)r < MPCC_HEADER_BYTES || reply[0] != 0x4D ||
                reply[1] != 0x50 || reply[2] != 0x43 || reply[3] != 0x31)
                continue; /* not a reply of the server: dropped */
            id = mpcc_get_u32(reply + 8);
            if (id != request_id || id == 0) continue;
            if (reply[12] == 0 && reply[5] == MPCC_T_ERROR) {
                mpcc_error e;
                if (mpcc_decode_error(reply, (size_t)r, &e) == MPCC_E_SERVER) c->refusal = e; /* not believed */
                continue;
            }
            plain = mpcc_verify_datagram(c->key, reply, (size_t)r, &got_client, &got_epoch, &got);
            if (plain >= 0 && got == counter && got_client == c->client_id) {
                c->epoch = got_epoch;
                if (!resigned && (size_t)plain >= MPCC_ERROR_FIXED && reply[5] == MPCC_T_ERROR &&
                    mpcc_get_u32(reply + 16) == MPCC_CODE_EPOCH) {
                    resigned = 1; /* a new server epoch: sign again for it */
                    --attempt;
                    break;
                }
                *reply_len = (size_t)plain;
                return MPCC_OK;
            }
            /* a reply without a valid tag for this request: not believed */
        }
    }
    return c->refusal.code != 0 ? MPCC_E_AUTH : MPCC_E_TIMEOUT;
}

/* Solves over UDP. buf: work memory for the request and the reply, at least
 * MPCC_UDP_BUFFER_BYTES(np, nz, ny) bytes (MPCC_UDP_AUTH_BUFFER_BYTES with a
 * key). res arrays set with mpcc_result_init. */
MPCC_API int mpcc_udp_solve(mpcc_udp *c, const mpcc_request *req, mpcc_result *res, mpcc_error *err,
                            uint8_t *buf, size_t cap) {
    uint32_t id;
    long len;
    size_t rlen = 0;
    int rc;
    if (c == NULL) return MPCC_E_ARGUMENT;
    id = mpcc_udp_next_id_(c);
    len = mpcc_encode_solve(buf, cap, id, req);
    if (len < 0) return (int)len;
    if (c->has_key) {
        size_t room = (size_t)len + MPCC_TRAILER_BYTES;
        if (cap <= room) return MPCC_E_BUFFER;
        rc = mpcc_udp_exchange_signed_(c, buf, (size_t)len, room, id, buf + room, cap - room, &rlen);
        if (rc != MPCC_OK) return rc;
        return mpcc_decode_solve_reply(buf + room, rlen, res, err);
    }
    rc = mpcc_udp_exchange(c, buf, (size_t)len, id, buf, cap, &rlen);
    if (rc != MPCC_OK) return rc;
    return mpcc_decode_solve_reply(buf, rlen, res, err);
}

/* Pings over UDP: the solver's name and dimensions into out. */
MPCC_API int mpcc_udp_ping(mpcc_udp *c, mpcc_pong *out, mpcc_error *err) {
    uint8_t req[MPCC_HEADER_BYTES + MPCC_TRAILER_BYTES];
    uint8_t reply[MPCC_ERROR_FIXED + MPCC_MESSAGE_MAX + MPCC_PONG_FIXED + MPCC_NAME_MAX + MPCC_TRAILER_BYTES];
    size_t rlen = 0;
    uint32_t id;
    int rc;
    if (c == NULL) return MPCC_E_ARGUMENT;
    id = mpcc_udp_next_id_(c);
    mpcc_encode_ping(req, sizeof req, id);
    if (c->has_key)
        rc = mpcc_udp_exchange_signed_(c, req, MPCC_HEADER_BYTES, sizeof req, id, reply, sizeof reply, &rlen);
    else
        rc = mpcc_udp_exchange(c, req, MPCC_HEADER_BYTES, id, reply, sizeof reply, &rlen);
    if (rc != MPCC_OK) return rc;
    return mpcc_decode_pong(reply, rlen, out, err);
}

/* ------------------------------------------------------------ TCP JSON */

/* One TCP exchange: connect, send req, half-close, read the reply until the
 * server closes, all within timeout_ms. The reply is NUL-terminated in
 * reply[0 .. *reply_len). */
MPCC_API int mpcc_tcp_exchange(const char *host, uint16_t port, int timeout_ms, const char *req, size_t req_len,
                               char *reply, size_t reply_cap, size_t *reply_len) {
    struct sockaddr_in sa;
    long deadline = mpcc_now_ms_() + (timeout_ms > 0 ? timeout_ms : 5000);
    size_t off = 0, got = 0;
    int fd, rc = MPCC_OK;
    if (req == NULL || reply == NULL || reply_cap < 1 || reply_len == NULL) return MPCC_E_ARGUMENT;
    if (mpcc_addr_(&sa, host, port) != MPCC_OK) return MPCC_E_ARGUMENT;
    fd = socket(AF_INET, SOCK_STREAM, 0);
    if (fd < 0) return MPCC_E_SYSTEM;
    if (fcntl(fd, F_SETFL, fcntl(fd, F_GETFL) | O_NONBLOCK) != 0) {
        rc = MPCC_E_SYSTEM;
        goto done;
    }
    if (connect(fd, (const struct sockaddr *)&sa, sizeof sa) != 0) {
        int w, e = 0;
        socklen_t el = sizeof e;
        if (errno != EINPROGRESS) { rc = MPCC_E_SYSTEM; goto done; }
        w = mpcc_wait_(fd, POLLOUT, deadline);
        if (w <= 0) { rc = w == 0 ? MPCC_E_TIMEOUT : MPCC_E_SYSTEM; goto done; }
        if (getsockopt(fd, SOL_SOCKET, SO_ERROR, &e, &el) != 0 || e != 0) {
            errno = e;
            rc = MPCC_E_SYSTEM;
            goto done;
        }
    }
    while (off < req_len) {
        ssize_t n;
        int w = mpcc_wait_(fd, POLLOUT, deadline);
        if (w <= 0) { rc = w == 0 ? MPCC_E_TIMEOUT : MPCC_E_SYSTEM; goto done; }
        n = send(fd, req + off, req_len - off, MSG_NOSIGNAL);
        if (n < 0) {
            if (errno == EINTR || errno == EAGAIN || errno == EWOULDBLOCK) continue;
            rc = MPCC_E_SYSTEM;
            goto done;
        }
        off += (size_t)n;
    }
    shutdown(fd, SHUT_WR);
    for (;;) {
        ssize_t n;
        int w = mpcc_wait_(fd, POLLIN, deadline);
        if (w <= 0) { rc = w == 0 ? MPCC_E_TIMEOUT : MPCC_E_SYSTEM; goto done; }
        if (got + 1 >= reply_cap) { rc = MPCC_E_BUFFER; goto done; }
        n = recv(fd, reply + got, reply_cap - 1 - got, 0);
        if (n == 0) break;
        if (n < 0) {
            if (errno == EINTR || errno == EAGAIN || errno == EWOULDBLOCK) continue;
            rc = MPCC_E_SYSTEM;
            goto done;
        }
        got += (size_t)n;
    }
done:
    reply[got < reply_cap ? got : reply_cap - 1] = '\0';
    *reply_len = got;
    close(fd);
    return rc;
}

/* Finds "key": in a compact JSON object text; returns a pointer to its value or NULL. */
MPCC_API const char *mpcc_json_field_(const char *json, const char *key) {
    size_t k = strlen(key);
    const char *p = json;
    while ((p = strchr(p, '"')) != NULL) {
        if (strncmp(p + 1, key, k) == 0 && p[1 + k] == '"') {
            const char *q = p + 2 + k;
            while (*q == ' ') ++q;
            if (*q == ':') {
                ++q;
                while (*q == ' ') ++q;
                return q;
            }
        }
        ++p;
    }
    return NULL;
}

/* A JSON number at s into *out (end: after it, may be NULL). Returns MPCC_OK,
 * MPCC_E_NOT_FINITE for a NaN or Infinity token or a number beyond the
 * double range, or MPCC_E_PROTOCOL when s holds no number. */
MPCC_API int mpcc_json_number_(const char *s, double *out, const char **end) {
    const char *d = s;
    char *e;
    uint64_t bits;
    if (s == NULL) return MPCC_E_PROTOCOL;
    if (*d == '-') ++d;
    if (strncmp(d, "Infinity", 8) == 0 || strncmp(d, "NaN", 3) == 0) return MPCC_E_NOT_FINITE;
    if (*d < '0' || *d > '9') return MPCC_E_PROTOCOL;
    *out = strtod(s, &e);
    if (e == s) return MPCC_E_PROTOCOL;
    memcpy(&bits, out, sizeof bits);
    if (((bits >> 52) & 0x7FFu) == 0x7FFu) return MPCC_E_NOT_FINITE; /* overflow: HUGE_VAL */
    if (end != NULL) *end = e;
    return MPCC_OK;
}

/* Parses a JSON array of numbers at s into out (at most cap). Returns the
 * count, or MPCC_E_PROTOCOL / MPCC_E_NOT_FINITE (see mpcc_json_number_). */
MPCC_API long mpcc_json_array_(const char *s, double *out, size_t cap) {
    size_t n = 0;
    if (s == NULL || *s != '[') return MPCC_E_PROTOCOL;
    ++s;
    while (*s == ' ') ++s;
    if (*s == ']') return 0;
    for (;;) {
        const char *end;
        double v;
        int rc = mpcc_json_number_(s, &v, &end);
        if (rc != MPCC_OK) return rc;
        if (n < cap && out != NULL) out[n] = v;
        ++n;
        s = end;
        while (*s == ' ') ++s;
        if (*s == ']') break;
        if (*s != ',') return MPCC_E_PROTOCOL;
        ++s;
    }
    return (long)n;
}

/* An error reply {"type":"Error","code":N,"message":"..."} into err (message
 * unescaped for \" and \\ only). Returns MPCC_E_SERVER, 0 if not an error,
 * MPCC_E_PROTOCOL for an error reply without a numeric code. */
MPCC_API int mpcc_json_error_(const char *json, mpcc_error *err) {
    const char *t = mpcc_json_field_(json, "type");
    const char *c, *m;
    size_t n = 0;
    if (t == NULL || strncmp(t, "\"Error\"", 7) != 0) return 0;
    c = mpcc_json_field_(json, "code");
    if (c == NULL || *c < '0' || *c > '9') return MPCC_E_PROTOCOL; /* not a well-formed error reply */
    if (err == NULL) return MPCC_E_SERVER;
    err->request_id = 0;
    err->code = (uint32_t)strtoul(c, NULL, 10);
    err->message[0] = '\0';
    m = mpcc_json_field_(json, "message");
    if (m != NULL && *m == '"') {
        for (++m; *m != '\0' && *m != '"' && n < MPCC_MESSAGE_MAX; ++m) {
            if (*m == '\\' && m[1] != '\0') ++m;
            err->message[n++] = *m;
        }
        err->message[n] = '\0';
    }
    return MPCC_E_SERVER;
}

/* A key for TCP requests: the client id, the server epoch learnt from its last signed
 * reply, and the counter of the last request (1, 2, 3, ...). */
typedef struct {
    uint8_t key[32];
    uint64_t counter;
    uint64_t client_id;  /* random, nonzero */
    uint64_t epoch;      /* 0: not known yet */
    int resign;          /* internal: 1 after a signed 1004 */
} mpcc_key;

MPCC_API void mpcc_key_init(mpcc_key *k, const uint8_t key[32]) {
    memcpy(k->key, key, 32);
    k->client_id = mpcc_random_client_id_();
    k->epoch = 0;
    k->resign = 0;
    k->counter = 0;
}

/* Sends the JSON object buf[0 .. len) signed with k (or plain when k is NULL)
 * and reads the reply into buf (cap bytes, NUL-terminated). With a key, the
 * reply must carry a valid tag for this request's client id and counter; its
 * epoch is kept, and its "client", "epoch", "counter" and "tag" members are
 * then removed. A signed 1004 sets k->resign (the caller signs again). Any
 * other reply (an unauthenticated error 1003 included: anyone can send one)
 * gives MPCC_E_AUTH, its text left in buf. */
MPCC_API int mpcc_tcp_exchange_key_(const char *host, uint16_t port, int timeout_ms, mpcc_key *k, char *buf,
                                    size_t len, size_t cap, size_t *reply_len) {
    static const char hexd[] = "0123456789abcdef";
    uint8_t tag[32];
    char got[64];
    size_t pos, n = 0, i, c0;
    uint64_t counter, rc_counter, rc_client = 0, rc_epoch = 0;
    unsigned diff = 0;
    int w, rc;
    if (k == NULL) return mpcc_tcp_exchange(host, port, timeout_ms, buf, len, buf, cap, reply_len);
    k->resign = 0;
    if (len < 2 || buf[len - 1] != '}') return MPCC_E_ARGUMENT;
    counter = ++k->counter;
    w = snprintf(buf + len - 1, cap - (len - 1),
                 ",\"client\":\"%016llx\",\"epoch\":\"%016llx\",\"counter\":%llu,\"tag\":\"",
                 (unsigned long long)k->client_id, (unsigned long long)k->epoch, (unsigned long long)counter);
    if (w < 0 || len - 1 + (size_t)w + 67 > cap) return MPCC_E_BUFFER;
    pos = len - 1 + (size_t)w;
    memset(buf + pos, '0', 64);
    buf[pos + 64] = '"';
    buf[pos + 65] = '}';
    len = pos + 66;
    buf[len] = '\0';
    mpcc_hmac_sha256(k->key, (const uint8_t *)buf, len, tag);
    for (i = 0; i < 32; ++i) {
        buf[pos + 2 * i] = hexd[tag[i] >> 4];
        buf[pos + 2 * i + 1] = hexd[tag[i] & 15];
    }
    rc = mpcc_tcp_exchange(host, port, timeout_ms, buf, len, buf, cap, &n);
    if (rc != MPCC_OK) return rc;
    *reply_len = n;
    /* the reply ends with ,"client":"<16>","epoch":"<16>","counter":N,"tag":"<64 hex digits>"} */
    if (n < 140 || buf[n - 1] != '}' || buf[n - 2] != '"' || strncmp(buf + n - 73, "\"tag\":\"", 7) != 0 ||
        buf[n - 74] != ',')
        goto unsigned_reply;
    c0 = n - 75;
    while (c0 > 0 && buf[c0] >= '0' && buf[c0] <= '9') --c0;
    if (c0 < 60 || strncmp(buf + c0 - 10, ",\"counter\":", 11) != 0) goto unsigned_reply;
    rc_counter = strtoull(buf + c0 + 1, NULL, 10);
    /* ,"client":"<16>","epoch":"<16>" before it: 11 + 16 + 11 + 16 + 1 = 55 bytes */
    if (strncmp(buf + c0 - 10 - 55, ",\"client\":\"", 11) != 0 ||
        strncmp(buf + c0 - 10 - 28, "\",\"epoch\":\"", 11) != 0 || buf[c0 - 11] != '"')
        goto unsigned_reply;
    {
        char hex[17];
        memcpy(hex, buf + c0 - 10 - 44, 16);
        hex[16] = '\0';
        rc_client = strtoull(hex, NULL, 16);
        memcpy(hex, buf + c0 - 10 - 17, 16);
        rc_epoch = strtoull(hex, NULL, 16);
    }
    memcpy(got, buf + n - 66, 64);
    memset(buf + n - 66, '0', 64);
    mpcc_hmac_sha256(k->key, (const uint8_t *)buf, n, tag);
    for (i = 0; i < 32; ++i)
        diff |= (unsigned)(got[2 * i] ^ hexd[tag[i] >> 4]) | (unsigned)(got[2 * i + 1] ^ hexd[tag[i] & 15]);
    if (diff != 0 || rc_counter != counter || rc_client != k->client_id) goto unsigned_reply;
    k->epoch = rc_epoch;
    buf[c0 - 10 - 55] = '}';
    buf[c0 - 10 - 54] = '\0';
    *reply_len = c0 - 10 - 54;
    {
        mpcc_error e;
        if (mpcc_json_error_(buf, &e) == MPCC_E_SERVER && e.code == MPCC_CODE_EPOCH) k->resign = 1;
    }
    return MPCC_OK;
unsigned_reply:
    return MPCC_E_AUTH; /* not a reply of the server for this request: not believed */
}

/* TCP ping {"Ping": value} signed with k (NULL: none); *pong receives the echoed value. */
MPCC_API int mpcc_tcp_ping_key(const char *host, uint16_t port, int timeout_ms, mpcc_key *k, int value,
                               int *pong) {
    char reply[512];
    size_t n = 0;
    const char *v;
    int rc;
    int attempt;
    for (attempt = 0; attempt < 2; ++attempt) {
        snprintf(reply, sizeof reply, "{\"Ping\":%d}", value);
        rc = mpcc_tcp_exchange_key_(host, port, timeout_ms, k, reply, strlen(reply), sizeof reply, &n);
        if (rc != MPCC_OK) return rc;
        if (k == NULL || !k->resign) break; /* else: signed again for the new epoch */
    }
    if (mpcc_json_error_(reply, NULL) == MPCC_E_SERVER) return MPCC_E_SERVER;
    v = mpcc_json_field_(reply, "Pong");
    if (v == NULL || !((*v >= '0' && *v <= '9') || *v == '-')) return MPCC_E_PROTOCOL;
    if (pong != NULL) *pong = (int)strtol(v, NULL, 10);
    return MPCC_OK;
}

/* TCP ping {"Ping": value}; *pong receives the echoed value. */
MPCC_API int mpcc_tcp_ping(const char *host, uint16_t port, int timeout_ms, int value, int *pong) {
    return mpcc_tcp_ping_key(host, port, timeout_ms, NULL, value, pong);
}

/* Appends ,"name":[v0,...] (%.17g, so the values parse back to the same doubles). */
MPCC_API int mpcc_json_put_array_(char *buf, size_t cap, size_t *off, const char *name, const double *v, uint32_t n) {
    uint32_t i;
    int w = snprintf(buf + *off, cap - *off, "%s\"%s\":[", *off > 8 ? "," : "", name);
    if (w < 0 || (size_t)w >= cap - *off) return MPCC_E_BUFFER;
    *off += (size_t)w;
    for (i = 0; i < n; ++i) {
        w = snprintf(buf + *off, cap - *off, "%s%.17g", i ? "," : "", v[i]);
        if (w < 0 || (size_t)w >= cap - *off) return MPCC_E_BUFFER;
        *off += (size_t)w;
    }
    if (*off + 1 >= cap) return MPCC_E_BUFFER;
    buf[(*off)++] = ']';
    buf[*off] = '\0';
    return MPCC_OK;
}

/* Solves over TCP JSON ({"Run": ...}), signed with k (NULL: no key). buf:
 * work memory for the request and the reply text (about 26 bytes per value:
 * 26 * (np + 2 nz + 2 ny) + 512 is ample, the tag included). Values must be
 * finite (JSON cannot carry NaN or Inf). */
MPCC_API int mpcc_tcp_solve_key(const char *host, uint16_t port, int timeout_ms, mpcc_key *key,
                                const mpcc_request *req, mpcc_result *res, mpcc_error *err, char *buf,
                                size_t cap) {
    size_t off, n = 0;
    long cnt, cnt2;
    int rc, w, attempt;
    uint32_t i;
    const char *v;
    if (req == NULL || res == NULL || buf == NULL || cap < 16) return MPCC_E_ARGUMENT;
    for (attempt = 0; attempt < 2; ++attempt) {
        off = (size_t)snprintf(buf, cap, "{\"Run\":{");
        if ((rc = mpcc_json_put_array_(buf, cap, &off, "parameter", req->parameter, req->np)) != MPCC_OK) return rc;
        if (req->initial_guess != NULL &&
            (rc = mpcc_json_put_array_(buf, cap, &off, "initial_guess", req->initial_guess, req->nz0)) != MPCC_OK)
            return rc;
        if (req->initial_multipliers != NULL &&
            (rc = mpcc_json_put_array_(buf, cap, &off, "initial_lagrange_multipliers", req->initial_multipliers,
                                       req->ny0)) != MPCC_OK)
            return rc;
        if (req->has_penalty) {
            w = snprintf(buf + off, cap - off, ",\"initial_penalty\":%.17g", req->initial_penalty);
            if (w < 0 || (size_t)w >= cap - off) return MPCC_E_BUFFER;
            off += (size_t)w;
        }
        if (off + 3 > cap) return MPCC_E_BUFFER;
        buf[off++] = '}';
        buf[off++] = '}';
        buf[off] = '\0';
        /* the reply may overwrite the request: it is sent before the reply is read */
        rc = mpcc_tcp_exchange_key_(host, port, timeout_ms, key, buf, off, cap, &n);
        if (rc == MPCC_E_AUTH && err != NULL && mpcc_json_error_(buf, err) != MPCC_E_SERVER)
            memset(err, 0, sizeof *err); /* err: what an unauthenticated error reply claimed (code 0: none) */
        if (rc != MPCC_OK) return rc;
        if (key == NULL || !key->resign) break; /* else: built and signed again for the new epoch */
    }
    if (mpcc_json_error_(buf, err) == MPCC_E_SERVER) return MPCC_E_SERVER;
    v = mpcc_json_field_(buf, "exit_status");
    if (v == NULL || *v != '"') return MPCC_E_PROTOCOL;
    res->status = 99;
    for (i = 0; i < 9; ++i) {
        const char *name = mpcc_status_name(i);
        size_t k = strlen(name);
        if (strncmp(v + 1, name, k) == 0 && v[1 + k] == '"') res->status = i;
    }
#define MPCC_JSON_COUNT_(field)                                                 \
    do {                                                                        \
        const char *f_ = mpcc_json_field_(buf, #field);                         \
        if (f_ == NULL || *f_ < '0' || *f_ > '9') return MPCC_E_PROTOCOL;       \
        res->field = (uint32_t)strtoul(f_, NULL, 10);                           \
    } while (0)
#define MPCC_JSON_REAL_(field)                                                  \
    do {                                                                        \
        int e_ = mpcc_json_number_(mpcc_json_field_(buf, #field), &res->field, NULL); \
        if (e_ != MPCC_OK) return e_;                                           \
    } while (0)
    MPCC_JSON_COUNT_(num_outer_iterations);
    MPCC_JSON_COUNT_(num_inner_iterations);
    MPCC_JSON_REAL_(last_problem_norm_fpr);
    MPCC_JSON_REAL_(delta_y_norm_over_c);
    MPCC_JSON_REAL_(f2_norm);
    MPCC_JSON_REAL_(solve_time_ms);
    MPCC_JSON_REAL_(penalty);
    MPCC_JSON_REAL_(cost);
#undef MPCC_JSON_COUNT_
#undef MPCC_JSON_REAL_
    /* stationarity, complementarity: 0 when absent (an older server), refused when not finite */
    res->stationarity = 0.0;
    res->complementarity = 0.0;
    if ((v = mpcc_json_field_(buf, "stationarity")) != NULL &&
        (rc = mpcc_json_number_(v, &res->stationarity, NULL)) != MPCC_OK)
        return rc;
    if ((v = mpcc_json_field_(buf, "complementarity")) != NULL &&
        (rc = mpcc_json_number_(v, &res->complementarity, NULL)) != MPCC_OK)
        return rc;
    res->request_id = 0;
    res->nu = 0; /* not carried by the JSON protocol */
    /* both arrays checked (all numbers, all finite) before either is written */
    cnt = mpcc_json_array_(mpcc_json_field_(buf, "solution"), NULL, 0);
    cnt2 = mpcc_json_array_(mpcc_json_field_(buf, "lagrange_multipliers"), NULL, 0);
    if (cnt < 0 || cnt2 < 0) return (int)(cnt < 0 ? cnt : cnt2);
    res->nz = (uint32_t)cnt;
    res->ny = (uint32_t)cnt2;
    if ((size_t)cnt > res->solution_cap || (size_t)cnt2 > res->multipliers_cap) return MPCC_E_BUFFER;
    mpcc_json_array_(mpcc_json_field_(buf, "solution"), res->solution, res->solution_cap);
    mpcc_json_array_(mpcc_json_field_(buf, "lagrange_multipliers"), res->multipliers, res->multipliers_cap);
    return MPCC_OK;
}

/* Solves over TCP JSON without a key (see mpcc_tcp_solve_key). */
MPCC_API int mpcc_tcp_solve(const char *host, uint16_t port, int timeout_ms, const mpcc_request *req,
                            mpcc_result *res, mpcc_error *err, char *buf, size_t cap) {
    return mpcc_tcp_solve_key(host, port, timeout_ms, NULL, req, res, err, buf, cap);
}

#ifdef __cplusplus
}
#endif

#endif /* MPC_CLIENT_H */
