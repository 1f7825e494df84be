/*
 * mpc_protocol.h - the codec of the two wire protocols of the solver
 * server: byte buffers in, decoded and checked requests out; results in,
 * byte buffers out. No sockets, no solver calls, no state between calls
 * (the server's layers: this codec and the authentication of mpc_auth.h at
 * the bottom, the sessions of mpc_session.h above them, the transport of
 * mpc_server.h on top).
 *
 *  - TCP: OpEn-compatible JSON ({"Run": {...}}, {"Ping": n}, {"Kill": n}).
 *  - UDP: a compact little-endian binary protocol, one datagram per
 *    request and per reply (layout in docs/PROTOCOL.md).
 *
 * All memory is the caller's: an mpc_proto_work over a double array sized
 * with mpc_proto_work_doubles(). Nothing here allocates or keeps global
 * state. A request is checked completely before the solver is called, so
 * a rejected request changes no solver state.
 */
#ifndef MPC_PROTOCOL_H
#define MPC_PROTOCOL_H

#include "mpc_namespace.h" /* first: the prefixed names of the runtime's symbols */

#include <stddef.h>
#include <stdint.h>

#include "mpc_auth.h"
#include "mpc_types.h"

#ifdef __cplusplus
extern "C" {
#endif

/* ------------------------------------------------------------ error codes */
#define MPC_CODE_INVALID_REQUEST 1000     /* malformed request (OpEn's code) */
#define MPC_CODE_UNSUPPORTED_VERSION 1001 /* UDP: protocol version not spoken here */
#define MPC_CODE_STALE 1002               /* the request waited longer than its bound; not solved */
#define MPC_CODE_AUTH 1003                /* missing, wrong or replayed authentication; not served */
#define MPC_CODE_EPOCH 1004               /* signed for another server epoch: sign again for the
                                             epoch of this (signed) reply; not served */
#define MPC_CODE_INITIAL_GUESS 1600       /* initial guess length != nz (OpEn's code) */
#define MPC_CODE_MULTIPLIERS 1700         /* multipliers length != ny (OpEn's code) */
#define MPC_CODE_NOT_FINITE 1800          /* UDP: a NaN or Inf in the request */
#define MPC_CODE_SOLVE_FAILED 2000        /* the solver failed or gave non-finite output (OpEn's code) */
#define MPC_CODE_PARAMETERS 3003          /* parameter length != np (OpEn's code) */
#define MPC_CODE_PARAMETER_RANGE 3004     /* a parameter outside the range its block declares */

/* Longest error message, in bytes (without terminator). */
#define MPC_MESSAGE_MAX 200

/* ------------------------------------------------------------ UDP layout */
#define MPC_UDP_MAGIC0 0x4D               /* 'M' */
#define MPC_UDP_MAGIC1 0x50               /* 'P' */
#define MPC_UDP_MAGIC2 0x43               /* 'C' */
#define MPC_UDP_MAGIC3 0x31               /* '1' */
#define MPC_UDP_VERSION 1                 /* protocol version spoken */

/*
 * The byte layout of every UDP message: the one table the codec reads and writes by (no other
 * offset is written as a number), and that tests/c/test_protocol.c holds to the layout tables of
 * docs/PROTOCOL.md. X(name, section of PROTOCOL.md, the field's first word there, offset, size):
 * offsets of the reply trailer (TR_) count from its start t = 88 + 8 (nz + ny), those of the
 * authentication trailer (AUTH_) from the end of the plain message; size 0: an array whose
 * length the counts give.
 */
#define MPC_UDP_LAYOUT(X)                                                    \
    X(MAGIC, "3.1", "magic", 0, 4)                                           \
    X(VERSION, "3.1", "version", 4, 1)                                       \
    X(TYPE, "3.1", "message", 5, 1)                                          \
    X(FLAGS, "3.1", "flags", 6, 2)                                           \
    X(ID, "3.1", "request_id", 8, 4)                                         \
    X(AUTH, "3.1", "auth", 12, 1)                                            \
    X(RESERVED, "3.1", "reserved", 13, 3)                                    \
    X(REQ_NP, "3.2", "np", 16, 4)                                            \
    X(REQ_NZ0, "3.2", "nz0", 20, 4)                                          \
    X(REQ_NY0, "3.2", "ny0", 24, 4)                                          \
    X(REQ_MAX_AGE, "3.2", "max_age_ms", 28, 4)                               \
    X(REQ_PENALTY, "3.2", "initial_penalty", 32, 8)                          \
    X(REQ_PARAMETER, "3.2", "parameter", 40, 0)                              \
    X(REP_STATUS, "3.4", "status", 16, 4)                                    \
    X(REP_OUTER, "3.4", "num_outer_iterations", 20, 4)                       \
    X(REP_INNER, "3.4", "num_inner_iterations", 24, 4)                       \
    X(REP_NZ, "3.4", "nz", 28, 4)                                            \
    X(REP_NY, "3.4", "ny", 32, 4)                                            \
    X(REP_NU, "3.4", "nu", 36, 4)                                            \
    X(REP_FPR, "3.4", "last_problem_norm_fpr", 40, 8)                        \
    X(REP_DELTA_Y, "3.4", "delta_y_norm_over_c", 48, 8)                      \
    X(REP_F2, "3.4", "f2_norm", 56, 8)                                       \
    X(REP_COST, "3.4", "cost", 64, 8)                                        \
    X(REP_PENALTY, "3.4", "penalty", 72, 8)                                  \
    X(REP_TIME, "3.4", "solve_time_ms", 80, 8)                               \
    X(REP_SOLUTION, "3.4", "solution", 88, 0)                                \
    X(TR_NGROUPS, "3.4", "ngroups", 0, 4)                                    \
    X(TR_FLAGS, "3.4", "flags", 4, 4)                                        \
    X(TR_MAX_VIOLATION, "3.4", "max_violation", 8, 8)                        \
    X(TR_STATIONARITY, "3.4", "stationarity", 16, 8)                         \
    X(TR_COMPLEMENTARITY, "3.4", "complementarity", 24, 8)                   \
    X(TR_GROUPS, "3.4", "group_violations", 32, 0)                           \
    X(PONG_NP, "3.5", "np", 16, 4)                                           \
    X(PONG_NZ, "3.5", "nz", 20, 4)                                           \
    X(PONG_NY, "3.5", "ny", 24, 4)                                           \
    X(PONG_NU, "3.5", "nu", 28, 4)                                           \
    X(PONG_NAME_LEN, "3.5", "name_len", 32, 2)                               \
    X(PONG_RESERVED, "3.5", "reserved", 34, 2)                               \
    X(PONG_NAME, "3.5", "solver", 36, 0)                                     \
    X(ERR_CODE, "3.6", "error", 16, 4)                                       \
    X(ERR_LEN, "3.6", "message_len", 20, 2)                                  \
    X(ERR_RESERVED, "3.6", "reserved", 22, 2)                                \
    X(ERR_MESSAGE, "3.6", "message", 24, 0)                                  \
    X(AUTH_CLIENT, "6", "client", 0, 8)                                      \
    X(AUTH_EPOCH, "6", "epoch", 8, 8)                                        \
    X(AUTH_COUNTER, "6", "counter", 16, 8)                                   \
    X(AUTH_TAG, "6", "tag", 24, 32)

/* MPC_UDP_AT_<name>: the offset of each field of the table above. */
#define MPC_UDP_AT_(name, section, doc, offset, size) MPC_UDP_AT_##name = (offset),
enum { MPC_UDP_LAYOUT(MPC_UDP_AT_) MPC_UDP_AT_END_ };
#undef MPC_UDP_AT_

#define MPC_UDP_HEADER_SIZE 16            /* bytes of the common header */
#define MPC_UDP_SOLVE_FIXED MPC_UDP_AT_REQ_PARAMETER  /* bytes of a solve request before its arrays */
#define MPC_UDP_REPLY_FIXED MPC_UDP_AT_REP_SOLUTION   /* bytes of a solve reply before its arrays */
#define MPC_UDP_TRAILER_FIXED MPC_UDP_AT_TR_GROUPS    /* bytes of the violation trailer before its array */
#define MPC_UDP_MAX_GROUPS 16             /* constraint groups a reply carries at most */
#define MPC_UDP_ERROR_FIXED MPC_UDP_AT_ERR_MESSAGE    /* bytes of an error reply before its text */
#define MPC_UDP_PONG_FIXED MPC_UDP_AT_PONG_NAME       /* bytes of a pong before the solver name */
#define MPC_UDP_NAME_MAX 64               /* longest solver name carried by a pong */
#define MPC_UDP_MAX_DATAGRAM 65507        /* largest UDP payload over IPv4 */

/* Message types (header byte 5). */
#define MPC_UDP_SOLVE 0x01                /* request: solve */
#define MPC_UDP_PING 0x02                 /* request: ping */
#define MPC_UDP_SOLVE_REPLY 0x81          /* reply: solution and statistics */
#define MPC_UDP_PONG 0x82                 /* reply: pong with the solver's dimensions */
#define MPC_UDP_ERROR 0x8F                /* reply: error code and text */
#define MPC_UDP_REPLY_BIT 0x80            /* set in every reply's type: a reply is never answered */

/* Solve request flags (header bytes 6-7). */
#define MPC_UDP_FLAG_INITIAL_GUESS 0x0001   /* z0 present; clear: warm start from the previous solution */
#define MPC_UDP_FLAG_MULTIPLIERS 0x0002     /* y0 present */
#define MPC_UDP_FLAG_INITIAL_PENALTY 0x0004 /* the initial_penalty field is used */
#define MPC_UDP_FLAGS_KNOWN 0x0007          /* all defined flag bits */

/* Header byte 12: 1 when the datagram ends with an authentication trailer. */
#define MPC_UDP_AUTH_BYTE MPC_UDP_AT_AUTH
/* u64 client, u64 epoch, u64 counter, 32-byte tag */
#define MPC_UDP_TRAILER_SIZE (MPC_UDP_AT_AUTH_TAG + MPC_AUTH_TAG_SIZE)
/* JSON request tags: "tag" holds 64 hex digits. */
#define MPC_JSON_TAG_DIGITS 64

/* ------------------------------------------------------------ requests */

/* Kind of a decoded request. */
typedef enum {
    MPC_REQ_NONE = 0,   /* nothing decoded (error) */
    MPC_REQ_RUN = 1,    /* solve */
    MPC_REQ_PING = 2,   /* ping */
    MPC_REQ_KILL = 3    /* stop the server (TCP only) */
} mpc_request_kind;

/* A decoded, fully validated request; arrays point into the work memory. */
typedef struct {
    mpc_request_kind kind;  /* what is asked */
    long value;             /* Ping/Kill integer (JSON) */
    uint32_t id;            /* request id (UDP), echoed in the reply */
    int has_z0;             /* 1 if an initial guess was given */
    int has_y0;             /* 1 if multipliers were given */
    int has_q0;             /* 1 if an initial penalty was given */
    double q0;              /* initial penalty, when has_q0 */
    uint32_t max_age_ms;    /* UDP: the request's own queueing bound in ms (0: the server's) */
    int has_tag;            /* JSON: 1 if "client", "epoch", "counter" and "tag" were given */
    uint64_t client;        /* JSON: the client id, when has_tag */
    uint64_t epoch;         /* JSON: the server epoch the request was signed for, when has_tag */
    uint64_t counter;       /* JSON: the request's counter, when has_tag */
    size_t tag_pos;         /* JSON: byte offset of the tag's 64 hex digits, when has_tag */
} mpc_request;

/* An error to report to the client. */
typedef struct {
    int code;                           /* one of MPC_CODE_* */
    uint32_t id;                        /* UDP request id to echo (0 if unreadable) */
    char message[MPC_MESSAGE_MAX + 1];  /* NUL-terminated text */
} mpc_proto_error;

/* Work memory for decoding, solving and encoding one request at a time. */
typedef struct mpc_proto_work_ {
    const mpc_solver_view *view;  /* the solver served */
    double *p;                    /* parameter staging (np) */
    double *z0;                   /* initial guess staging (nz) */
    double *y0;                   /* multiplier staging (ny) */
    double *z;                    /* solution output (nz) */
    double *y;                    /* multiplier output (max(ny, 1)) */
    mpc_request req;              /* the last decoded request */
    mpc_proto_error err;          /* the last error */
    mpc_info info;                /* statistics of the last solve */
    char strbuf[80];              /* JSON key and tag scratch */
    /*
     * Optional (NULL: none): called with yield_ctx every
     * MPC_PROTO_YIELD_VALUES array values while a JSON request is parsed,
     * so a server can serve other work during a long parse. It must not
     * use this work memory.
     */
    void (*yield)(void *yield_ctx);
    void *yield_ctx;              /* argument of yield */
} mpc_proto_work;

/* Array values parsed between two calls of yield. */
#define MPC_PROTO_YIELD_VALUES 2048

/* Doubles of memory mpc_proto_work_init() needs for this view. */
size_t mpc_proto_work_doubles(const mpc_solver_view *view);

/*
 * Set up w over mem (n doubles). Returns MPC_OK, MPC_ERR_NULL_ARGUMENT,
 * MPC_ERR_DIMENSION (negative or zero dimensions, nu > nz) or MPC_ERR_WORKSPACE.
 */
int mpc_proto_work_init(mpc_proto_work *w, const mpc_solver_view *view,
                        double *mem, size_t n);

/* ------------------------------------------------------------ TCP JSON */

/* What the server does after mpc_json_handle(). */
typedef enum {
    MPC_ACTION_REPLY = 0,  /* send out[0..out_len) and close */
    MPC_ACTION_KILL = 1    /* send nothing, close, stop the server (as OpEn) */
} mpc_action;

/* Bytes of output buffer that are always enough for any JSON reply. */
size_t mpc_json_reply_capacity(const mpc_solver_view *view);

/*
 * Parse and check a JSON request (text need not be NUL-terminated).
 * Returns 0 with w->req filled (arrays in w->p, w->z0, w->y0), or -1 with
 * w->err set (1000, 1600, 1700 or 3003).
 */
int mpc_json_parse_request(mpc_proto_work *w, const char *text, size_t len);

/* Set w->err (code and a printf-style message, clipped to MPC_MESSAGE_MAX); returns -1. */
int mpc_proto_fail(mpc_proto_work *w, int code, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 3, 4)))
#endif
    ;

/* Write {"type":"Error","code":C,"message":"..."}; returns bytes, 0 if cap too small. */
size_t mpc_json_write_error(char *out, size_t cap, int code, const char *message);

/* Write {"Pong":n}; returns bytes, 0 if cap too small. */
size_t mpc_json_write_pong(char *out, size_t cap, long n);

/* Write the success reply of the last solve in w (OpEn's fields and order). */
size_t mpc_json_write_solution(const mpc_proto_work *w, char *out, size_t cap);

/*
 * The reply to the request decoded into w: rc is 0 when it was served (for
 * a Run, solved into w->z, w->y, w->info), -1 with w->err set when it was
 * refused at any step. Writes the reply (success or error) into out and its
 * length into *out_len. allow_kill: 0 answers Kill with error 1000.
 */
mpc_action mpc_json_encode_result(mpc_proto_work *w, int rc, int allow_kill, char *out,
                                  size_t cap, size_t *out_len);

/*
 * Where the tag's 64 digits start, when the document ends with its "tag" member:
 * ..."tag":"<64 lowercase hex digits>"} (JSON whitespace allowed between the tokens).
 * Returns 0 with *pos set, or -1. Nothing else of the document is read.
 */
int mpc_json_find_tag(const char *text, size_t len, size_t *pos);

/* ------------------------------------------------------------ UDP binary */

/* The common 16-byte header. */
typedef struct {
    uint8_t version;   /* protocol version */
    uint8_t type;      /* MPC_UDP_* message type */
    uint16_t flags;    /* MPC_UDP_FLAG_* bits (requests), 0 in replies */
    uint32_t id;       /* request id, echoed in the reply */
} mpc_udp_header;

/* A decoded solve reply (arrays are copied by the decoder). */
typedef struct {
    mpc_udp_header header;          /* header of the reply */
    uint32_t status;                /* mpc_status value */
    uint32_t num_outer_iterations;  /* outer (penalty) iterations */
    uint32_t num_inner_iterations;  /* inner iterations, total */
    uint32_t nz;                    /* solution values carried */
    uint32_t ny;                    /* multipliers carried */
    uint32_t nu;                    /* inputs per stage (u_0 = first nu values) */
    double last_problem_norm_fpr;   /* fixed-point residual of the last inner problem */
    double delta_y_norm_over_c;     /* ||y+ - y|| / c */
    double f2_norm;                 /* ||G(z)|| */
    double cost;                    /* J(z) */
    double penalty;                 /* penalty parameter reached */
    double solve_time_ms;           /* solve wall time, ms */
    uint32_t ngroups;               /* constraint groups carried */
    uint32_t constraints_met;       /* 1: every group within its tolerance */
    double max_violation;           /* largest violation, constraints' own units */
    double stationarity;            /* KKT stationarity residual (0: not measured) */
    double complementarity;         /* KKT complementarity residual (0: not measured) */
    double group_violations[MPC_UDP_MAX_GROUPS]; /* per group, in the manifest's order */
} mpc_udp_solve_reply;

/* A decoded pong. */
typedef struct {
    mpc_udp_header header;            /* header of the reply */
    uint32_t np;                      /* parameters */
    uint32_t nz;                      /* decision variables */
    uint32_t ny;                      /* multipliers */
    uint32_t nu;                      /* inputs per stage */
    char name[MPC_UDP_NAME_MAX + 1];  /* solver name, NUL-terminated */
} mpc_udp_pong;

/* Bytes of output buffer always enough for any UDP reply to this view. */
size_t mpc_udp_reply_capacity(const mpc_solver_view *view);

/* Read the header; 0 if len >= 16 and the magic matches, else -1. */
int mpc_udp_read_header(const unsigned char *buf, size_t len, mpc_udp_header *h);

/* Encoders: each returns the datagram length, or 0 if cap is too small or a count too large. */
size_t mpc_udp_encode_ping(unsigned char *out, size_t cap, uint32_t id);
size_t mpc_udp_encode_solve_request(unsigned char *out, size_t cap, uint32_t id,
                                    const double *p, uint32_t np,
                                    const double *z0, uint32_t nz0,
                                    const double *y0, uint32_t ny0,
                                    const double *q0);
size_t mpc_udp_encode_pong(unsigned char *out, size_t cap, uint32_t id,
                           const mpc_solver_view *view);
size_t mpc_udp_encode_solve_reply(unsigned char *out, size_t cap, uint32_t id,
                                  const mpc_info *info, const double *z, uint32_t nz,
                                  const double *y, uint32_t ny, uint32_t nu,
                                  const double *group_violations, uint32_t ngroups);
size_t mpc_udp_encode_error(unsigned char *out, size_t cap, uint32_t id,
                            int code, const char *message);

/*
 * What a datagram says before it is served, read once: its header and, when
 * header byte 12 says so, its authentication trailer. Every field is read
 * only when the datagram is long enough for it (else 0).
 */
typedef struct {
    const unsigned char *data;  /* the datagram */
    size_t len;                 /* its length */
    int magic;                  /* 1: at least 6 bytes, starting with "MPC1" */
    int reply;                  /* 1: magic and a reply's type (never answered) */
    int auth;                   /* 1: magic and header byte 12 is 1 (a trailer follows) */
    int has_trailer;            /* 1: auth and long enough for header and trailer */
    uint32_t id;                /* request id: bytes 8-11 when at least 12 bytes, else 0 */
    uint64_t client;            /* trailer: client id */
    uint64_t epoch;             /* trailer: the epoch it was signed for */
    uint64_t counter;           /* trailer: its counter */
    size_t signed_len;          /* trailer: bytes its tag covers (all before the tag) */
    const unsigned char *tag;   /* trailer: its tag (MPC_AUTH_TAG_SIZE bytes) */
    size_t body_len;            /* the plain request: len without the trailer when it has one */
} mpc_udp_frame;

/* Read the frame of a datagram of len bytes (any bytes, any length). */
void mpc_udp_read_frame(const unsigned char *buf, size_t len, mpc_udp_frame *f);

/*
 * Decode and check the request of frame f against w->view. signed_body: 1
 * when the trailer was verified and the request is the frame's body (header
 * byte 12 is then 1), 0 for a plain datagram (the whole of it; byte 12 must
 * be 0). Returns 0 with w->req filled, or -1 with w->err set (w->err.id is
 * the id to echo).
 */
int mpc_udp_decode_request(mpc_proto_work *w, const mpc_udp_frame *f, int signed_body);

/*
 * The reply to the request decoded into w (rc as for mpc_json_encode_result):
 * a pong, a solve reply, or an error reply. Returns its length (0 only if
 * cap < mpc_udp_reply_capacity()).
 */
size_t mpc_udp_encode_result(mpc_proto_work *w, int rc, unsigned char *out, size_t cap);

/* Append the authentication trailer (client, epoch, counter, and the tag under key over all
 * before it) to the n-byte message in out and set its byte 12; returns the new length, or 0
 * if cap is too small. */
size_t mpc_udp_sign(unsigned char *out, size_t n, size_t cap, const unsigned char *key,
                    uint64_t client, uint64_t epoch, uint64_t counter);

/* Decode a solve reply; z/y receive up to zcap/ycap values. 0 or -1. */
int mpc_udp_decode_solve_reply(const unsigned char *buf, size_t len, mpc_udp_solve_reply *r,
                               double *z, size_t zcap, double *y, size_t ycap);
/* Decode an error reply; 0 or -1. */
int mpc_udp_decode_error(const unsigned char *buf, size_t len, mpc_proto_error *e);
/* Decode a pong; 0 or -1. */
int mpc_udp_decode_pong(const unsigned char *buf, size_t len, mpc_udp_pong *pong);

#ifdef __cplusplus
}
#endif
#endif /* MPC_PROTOCOL_H */
