/*
 * mpc_protocol.c - the codec: request decoding and checking, reply encoding
 * for the TCP JSON and UDP binary protocols (see mpc_protocol.h,
 * docs/PROTOCOL.md). The UDP fields are read and written at the offsets of
 * the layout table MPC_UDP_LAYOUT only.
 */
#define _POSIX_C_SOURCE 200809L
#include "mpc_protocol.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#include "json.h"

/* The binary protocol stores IEEE-754 binary64 values. */
typedef char mpc_check_double_size[(sizeof(double) == 8) ? 1 : -1];

/* ------------------------------------------------------------ work memory */

static size_t dim(int n) { return n > 0 ? (size_t)n : 0; }

size_t mpc_proto_work_doubles(const mpc_solver_view *view)
{
    if (!view)
        return 0;
    return dim(view->np) + 2 * dim(view->nz) + dim(view->ny) + (view->ny > 0 ? dim(view->ny) : 1);
}

int mpc_proto_work_init(mpc_proto_work *w, const mpc_solver_view *view,
                        double *mem, size_t n)
{
    double *q;
    if (!w || !view || !mem || !view->solve)
        return MPC_ERR_NULL_ARGUMENT;
    if (view->nz <= 0 || view->np < 0 || view->ny < 0 || view->nu < 0 || view->nu > view->nz)
        return MPC_ERR_DIMENSION;
    if (n < mpc_proto_work_doubles(view))
        return MPC_ERR_WORKSPACE;
    memset(w, 0, sizeof *w);
    w->view = view;
    q = mem;
    w->p = q;  q += dim(view->np);
    w->z0 = q; q += dim(view->nz);
    w->y0 = q; q += dim(view->ny);
    w->z = q;  q += dim(view->nz);
    w->y = q;
    return MPC_OK;
}

/* Length of s[0..n) without a UTF-8 sequence cut off at its end. */
static size_t utf8_clip(const char *s, size_t n)
{
    size_t k = n, lead;
    unsigned char c;
    while (k > 0 && ((unsigned char)s[k - 1] & 0xC0) == 0x80 && n - k < 3)
        k--;
    if (k == 0)
        return n;
    c = (unsigned char)s[k - 1];
    if (c < 0x80)
        return n;
    lead = c >= 0xF0 ? 4 : c >= 0xE0 ? 3 : c >= 0xC0 ? 2 : 1;
    return (n - (k - 1) >= lead) ? n : k - 1;
}

/* Set w->err (code and message from a va_list); returns -1. */
static int vset_error(mpc_proto_work *w, int code, const char *fmt, va_list ap)
{
    size_t n;
    w->err.code = code;
    vsnprintf(w->err.message, sizeof w->err.message, fmt, ap);
    n = strlen(w->err.message);
    w->err.message[utf8_clip(w->err.message, n)] = '\0';
    w->req.kind = MPC_REQ_NONE;
    return -1;
}

/* Set w->err (code and printf-style message); returns -1. */
static int set_error(mpc_proto_work *w, int code, const char *fmt, ...)
{
    va_list ap;
    int rc;
    va_start(ap, fmt);
    rc = vset_error(w, code, fmt, ap);
    va_end(ap);
    return rc;
}

int mpc_proto_fail(mpc_proto_work *w, int code, const char *fmt, ...)
{
    va_list ap;
    int rc;
    va_start(ap, fmt);
    rc = vset_error(w, code, fmt, ap);
    va_end(ap);
    return rc;
}

/* ------------------------------------------------------------ TCP JSON */

size_t mpc_json_reply_capacity(const mpc_solver_view *view)
{
    /* 26 bytes per number covers "%.17g" (at most 24 characters) and a comma;
       a group adds its quoted name, a colon and a number. */
    size_t groups = 0;
    int g;
    for (g = 0; g < view->ngroups && view->group_names; ++g)
        groups += 2 * strlen(view->group_names[g]) + 32;
    return 1024 + 6 * MPC_MESSAGE_MAX + 26 * (dim(view->nz) + dim(view->ny)) + groups;
}

/* Request fields of Run, in the order checks are reported. */
enum { F_PARAMETER = 0, F_GUESS, F_MULT, F_PENALTY, F_COUNT };
static const char *const run_fields[F_COUNT] = {
    "parameter", "initial_guess", "initial_lagrange_multipliers", "initial_penalty"
};

static int key_is(const mpcj_parser *p, const char *name)
{
    size_t n = strlen(name);
    return p->str_len == n && memcmp(p->str, name, n) == 0;
}

/* Printable copy of the current key for messages (cut short on a UTF-8
 * boundary, control characters replaced). */
static void key_copy(const mpcj_parser *p, char *buf, size_t cap)
{
    size_t i, n = p->str_len < cap - 1 ? p->str_len : cap - 1;
    n = utf8_clip(p->str, n);
    for (i = 0; i < n; i++) {
        unsigned char c = (unsigned char)p->str[i];
        buf[i] = (c < 0x20 || c == 0x7F) ? '?' : (char)c;
    }
    buf[n] = '\0';
}

/* A parse error from the tokenizer, with optional context. */
static int syntax_error(mpc_proto_work *w, const mpcj_parser *p, const char *field, size_t index)
{
    char text[120];
    mpcj_error_text(p, text, sizeof text);
    if (field)
        return set_error(w, MPC_CODE_INVALID_REQUEST, "invalid request: %s (in %s[%lu])", text,
                         field, (unsigned long)index);
    return set_error(w, MPC_CODE_INVALID_REQUEST, "invalid request: %s", text);
}

/*
 * Read the value of an array-of-numbers field (the event of its first
 * token is ev). Stores up to cap values in dst, counts all into *count.
 * null_ok: null is accepted and *present set to 0.
 */
static int read_number_array(mpc_proto_work *w, mpcj_parser *p, mpcj_event ev, const char *field,
                             int null_ok, double *dst, size_t cap, size_t *count, int *present)
{
    size_t n = 0;
    *present = 0;
    *count = 0;
    if (ev == MPCJ_ERROR)
        return syntax_error(w, p, NULL, 0);
    if (ev == MPCJ_NULL && null_ok)
        return 0;
    if (ev != MPCJ_BEGIN_ARRAY)
        return set_error(w, MPC_CODE_INVALID_REQUEST,
                         "invalid request: %s must be an array of numbers%s", field,
                         null_ok ? " or null" : "");
    for (;;) {
        ev = mpcj_next(p);
        if (ev == MPCJ_END_ARRAY)
            break;
        if (ev == MPCJ_ERROR)
            return syntax_error(w, p, field, n);
        if (ev != MPCJ_NUMBER)
            return set_error(w, MPC_CODE_INVALID_REQUEST,
                             "invalid request: %s[%lu] must be a number", field, (unsigned long)n);
        if (n < cap)
            dst[n] = p->number;
        n++;
        if (w->yield && n % MPC_PROTO_YIELD_VALUES == 0)
            w->yield(w->yield_ctx);
    }
    *count = n;
    *present = 1;
    return 0;
}

static int read_i32(mpc_proto_work *w, mpcj_parser *p, const char *variant)
{
    mpcj_event ev = mpcj_next(p);
    if (ev == MPCJ_ERROR)
        return syntax_error(w, p, NULL, 0);
    if (ev != MPCJ_NUMBER || !p->number_is_integer || p->number < -2147483648.0 ||
        p->number > 2147483647.0)
        return set_error(w, MPC_CODE_INVALID_REQUEST,
                         "invalid request: %s expects a 32-bit integer, as in {\"%s\": 1}",
                         variant, variant);
    w->req.value = (long)p->number;
    return 0;
}

static int parse_run(mpc_proto_work *w, mpcj_parser *p)
{
    const mpc_solver_view *v = w->view;
    size_t count[F_COUNT] = {0, 0, 0, 0};
    int present[F_COUNT] = {0, 0, 0, 0};
    int seen[F_COUNT] = {0, 0, 0, 0};
    mpcj_event ev = mpcj_next(p);

    if (ev == MPCJ_ERROR)
        return syntax_error(w, p, NULL, 0);
    if (ev != MPCJ_BEGIN_OBJECT)
        return set_error(w, MPC_CODE_INVALID_REQUEST,
                         "invalid request: Run expects an object, as in {\"Run\": {\"parameter\": [...]}}");
    for (;;) {
        int f;
        ev = mpcj_next(p);
        if (ev == MPCJ_END_OBJECT)
            break;
        if (ev == MPCJ_ERROR)
            return syntax_error(w, p, NULL, 0);
        /* ev is MPCJ_KEY here: the tokenizer allows nothing else in an object. */
        for (f = 0; f < F_COUNT; f++)
            if (key_is(p, run_fields[f]))
                break;
        if (f == F_COUNT) {
            char name[40];
            key_copy(p, name, sizeof name);
            return set_error(w, MPC_CODE_INVALID_REQUEST,
                             "invalid request: unknown field '%s' in Run, expected parameter, "
                             "initial_guess, initial_lagrange_multipliers or initial_penalty", name);
        }
        if (seen[f])
            return set_error(w, MPC_CODE_INVALID_REQUEST, "invalid request: duplicate field '%s'",
                             run_fields[f]);
        seen[f] = 1;
        ev = mpcj_next(p);
        switch (f) {
        case F_PARAMETER:
            if (read_number_array(w, p, ev, "parameter", 0, w->p, dim(v->np), &count[f], &present[f]))
                return -1;
            break;
        case F_GUESS:
            if (read_number_array(w, p, ev, "initial_guess", 1, w->z0, dim(v->nz), &count[f],
                                  &present[f]))
                return -1;
            break;
        case F_MULT:
            if (read_number_array(w, p, ev, "initial_lagrange_multipliers", 1, w->y0, dim(v->ny),
                                  &count[f], &present[f]))
                return -1;
            break;
        default:
            if (ev == MPCJ_ERROR)
                return syntax_error(w, p, NULL, 0);
            if (ev == MPCJ_NULL)
                break;
            if (ev != MPCJ_NUMBER)
                return set_error(w, MPC_CODE_INVALID_REQUEST,
                                 "invalid request: initial_penalty must be a number or null");
            present[f] = 1;
            w->req.q0 = p->number;
            break;
        }
    }
    if (!seen[F_PARAMETER])
        return set_error(w, MPC_CODE_INVALID_REQUEST, "invalid request: missing field 'parameter'");
    /* OpEn's order of dimension checks: guess, multipliers, parameter. */
    if (present[F_GUESS] && count[F_GUESS] != dim(v->nz))
        return set_error(w, MPC_CODE_INITIAL_GUESS,
                         "initial guess has incompatible dimensions: provided %lu, expected %d",
                         (unsigned long)count[F_GUESS], v->nz);
    if (present[F_MULT] && count[F_MULT] != dim(v->ny))
        return set_error(w, MPC_CODE_MULTIPLIERS,
                         "wrong dimension of Lagrange multipliers: provided %lu, expected %d",
                         (unsigned long)count[F_MULT], v->ny);
    if (count[F_PARAMETER] != dim(v->np))
        return set_error(w, MPC_CODE_PARAMETERS,
                         "wrong number of parameters: provided %lu, expected %d",
                         (unsigned long)count[F_PARAMETER], v->np);
    if (present[F_PENALTY] && !(w->req.q0 > 0.0))
        return set_error(w, MPC_CODE_INVALID_REQUEST,
                         "invalid request: initial_penalty must be positive, got %.17g", w->req.q0);
    w->req.has_z0 = present[F_GUESS];
    /* With ny == 0 an empty multiplier array is the same as none. */
    w->req.has_y0 = present[F_MULT] && v->ny > 0;
    w->req.has_q0 = present[F_PENALTY];
    w->req.kind = MPC_REQ_RUN;
    return 0;
}

/* Authentication members of a request's top-level object (docs/PROTOCOL.md, section 6). */
enum { A_CLIENT = 0, A_EPOCH, A_COUNTER, A_TAG, A_COUNT };
static const char *const auth_fields[A_COUNT] = {"client", "epoch", "counter", "tag"};

/* Index of the current key among auth_fields, or -1. */
static int auth_field(const mpcj_parser *p)
{
    int a;
    for (a = 0; a < A_COUNT; a++)
        if (key_is(p, auth_fields[a]))
            return a;
    return -1;
}

/* n lowercase hex digits at s into *v (n <= 16); 0, or -1 if one is not a lowercase hex digit. */
static int read_hex_u64(const char *s, size_t n, uint64_t *v)
{
    size_t i;
    *v = 0;
    for (i = 0; i < n; i++) {
        char c = s[i];
        int d = (c >= '0' && c <= '9') ? c - '0' : (c >= 'a' && c <= 'f') ? c - 'a' + 10 : -1;
        if (d < 0)
            return -1;
        *v = (*v << 4) | (uint64_t)d;
    }
    return 0;
}

/*
 * One of the top-level members "client" and "epoch" (16 lowercase hex digits), "counter" (an
 * integer from 1 to 2^53, read from its digits, never through a double) and "tag" (64 lowercase
 * hex digits). seen: which were given.
 */
static int parse_auth_field(mpc_proto_work *w, mpcj_parser *p, const char *text, int a, int *seen)
{
    mpcj_event ev;
    const char *tok;
    size_t n;
    if (seen[a])
        return set_error(w, MPC_CODE_INVALID_REQUEST, "invalid request: duplicate field '%s'",
                         auth_fields[a]);
    ev = mpcj_next(p);
    if (ev == MPCJ_ERROR)
        return syntax_error(w, p, NULL, 0);
    tok = text + p->token_pos;
    n = p->pos - p->token_pos;
    seen[a] = 1;
    if (a == A_COUNTER) {
        uint64_t v = 0;
        size_t i;
        int ok = ev == MPCJ_NUMBER && n >= 1 && n <= 16;
        for (i = 0; ok && i < n; i++) {
            if (tok[i] < '0' || tok[i] > '9')
                ok = 0;
            else
                v = v * 10 + (uint64_t)(tok[i] - '0');
        }
        if (!ok || v < 1 || v > MPC_AUTH_COUNTER_MAX)
            return set_error(w, MPC_CODE_INVALID_REQUEST,
                             "invalid request: counter must be an integer from 1 to 2^53");
        w->req.counter = v;
        return 0;
    }
    /* The token is the quoted string: hex digits need no escapes, so they are the raw bytes. */
    if (a == A_TAG) {
        if (ev != MPCJ_STRING || n != MPC_JSON_TAG_DIGITS + 2 ||
            strspn(tok + 1, "0123456789abcdef") < MPC_JSON_TAG_DIGITS)
            return set_error(w, MPC_CODE_INVALID_REQUEST,
                             "invalid request: tag must be a string of 64 lowercase hex digits");
        w->req.tag_pos = p->token_pos + 1;
        return 0;
    }
    if (ev != MPCJ_STRING || n != 18 ||
        read_hex_u64(tok + 1, 16, a == A_CLIENT ? &w->req.client : &w->req.epoch) != 0)
        return set_error(w, MPC_CODE_INVALID_REQUEST,
                         "invalid request: %s must be a string of 16 lowercase hex digits",
                         auth_fields[a]);
    return 0;
}

int mpc_json_parse_request(mpc_proto_work *w, const char *text, size_t len)
{
    mpcj_parser p;
    mpcj_event ev;
    mpc_request_kind kind;
    int seen[A_COUNT] = {0, 0, 0, 0};
    int a, given = 0;

    memset(&w->req, 0, sizeof w->req);
    memset(&w->err, 0, sizeof w->err);
    mpcj_init(&p, text, len, w->strbuf, sizeof w->strbuf);
    ev = mpcj_next(&p);
    if (ev == MPCJ_ERROR)
        return syntax_error(w, &p, NULL, 0);
    if (ev != MPCJ_BEGIN_OBJECT)
        return set_error(w, MPC_CODE_INVALID_REQUEST,
                         "invalid request: expected an object: {\"Run\": {...}}, {\"Ping\": n} "
                         "or {\"Kill\": n}");
    kind = MPC_REQ_NONE;
    for (;;) {
        ev = mpcj_next(&p);
        if (ev == MPCJ_ERROR)
            return syntax_error(w, &p, NULL, 0);
        if (ev == MPCJ_END_OBJECT)
            break;
        /* ev is MPCJ_KEY here: the tokenizer allows nothing else in an object. */
        a = auth_field(&p);
        if (a >= 0) {
            if (parse_auth_field(w, &p, text, a, seen))
                return -1;
            continue;
        }
        if (kind != MPC_REQ_NONE)
            return set_error(w, MPC_CODE_INVALID_REQUEST,
                             "invalid request: expected exactly one of Run, Ping or Kill");
        if (key_is(&p, "Run")) {
            kind = MPC_REQ_RUN;
            if (parse_run(w, &p))
                return -1;
        } else if (key_is(&p, "Ping") || key_is(&p, "Kill")) {
            kind = key_is(&p, "Ping") ? MPC_REQ_PING : MPC_REQ_KILL;
            if (read_i32(w, &p, kind == MPC_REQ_PING ? "Ping" : "Kill"))
                return -1;
        } else {
            char name[40];
            key_copy(&p, name, sizeof name);
            return set_error(w, MPC_CODE_INVALID_REQUEST,
                             "invalid request: unknown variant '%s', expected Run, Ping or Kill",
                             name);
        }
    }
    if (kind == MPC_REQ_NONE)
        return set_error(w, MPC_CODE_INVALID_REQUEST,
                         "invalid request: empty object, expected Run, Ping or Kill");
    for (a = 0; a < A_COUNT; a++)
        given += seen[a];
    if (given != 0 && given != A_COUNT)
        return set_error(w, MPC_CODE_INVALID_REQUEST,
                         "invalid request: \"client\", \"epoch\", \"counter\" and \"tag\" go "
                         "together");
    ev = mpcj_next(&p);
    if (ev != MPCJ_END)
        return syntax_error(w, &p, NULL, 0);
    w->req.has_tag = given == A_COUNT;
    w->req.kind = kind;
    return 0;
}

size_t mpc_json_write_error(char *out, size_t cap, int code, const char *message)
{
    mpcj_writer jw;
    mpcj_writer_init(&jw, out, cap);
    mpcj_w_begin_object(&jw);
    mpcj_w_key(&jw, "type");
    mpcj_w_string(&jw, "Error");
    mpcj_w_key(&jw, "code");
    mpcj_w_int(&jw, code);
    mpcj_w_key(&jw, "message");
    mpcj_w_string(&jw, message);
    mpcj_w_end_object(&jw);
    return mpcj_w_finish(&jw) ? 0 : jw.len;
}

size_t mpc_json_write_pong(char *out, size_t cap, long n)
{
    mpcj_writer jw;
    mpcj_writer_init(&jw, out, cap);
    mpcj_w_begin_object(&jw);
    mpcj_w_key(&jw, "Pong");
    mpcj_w_int(&jw, n);
    mpcj_w_end_object(&jw);
    return mpcj_w_finish(&jw) ? 0 : jw.len;
}

size_t mpc_json_write_solution(const mpc_proto_work *w, char *out, size_t cap)
{
    const mpc_info *in = &w->info;
    mpcj_writer jw;
    mpcj_writer_init(&jw, out, cap);
    mpcj_w_begin_object(&jw);
    mpcj_w_key(&jw, "exit_status");
    mpcj_w_string(&jw, mpc_status_name(in->status));
    mpcj_w_key(&jw, "num_outer_iterations");
    mpcj_w_int(&jw, in->num_outer_iterations);
    mpcj_w_key(&jw, "num_inner_iterations");
    mpcj_w_int(&jw, in->num_inner_iterations);
    mpcj_w_key(&jw, "last_problem_norm_fpr");
    mpcj_w_number(&jw, in->last_problem_norm_fpr);
    mpcj_w_key(&jw, "delta_y_norm_over_c");
    mpcj_w_number(&jw, in->delta_y_norm_over_c);
    mpcj_w_key(&jw, "f2_norm");
    mpcj_w_number(&jw, in->f2_norm);
    mpcj_w_key(&jw, "solve_time_ms");
    mpcj_w_number(&jw, in->solve_time_ms);
    mpcj_w_key(&jw, "penalty");
    mpcj_w_number(&jw, in->penalty);
    mpcj_w_key(&jw, "solution");
    mpcj_w_number_array(&jw, w->z, dim(w->view->nz));
    mpcj_w_key(&jw, "lagrange_multipliers");
    mpcj_w_number_array(&jw, w->y, dim(w->view->ny));
    mpcj_w_key(&jw, "cost");
    mpcj_w_number(&jw, in->cost);
    mpcj_w_key(&jw, "max_violation");
    mpcj_w_number(&jw, in->max_violation);
    mpcj_w_key(&jw, "group_violations");
    mpcj_w_begin_object(&jw);
    {
        int g;
        for (g = 0; g < w->view->ngroups; ++g) {
            mpcj_w_key(&jw, w->view->group_names[g]);
            mpcj_w_number(&jw, w->view->group_violations[g]);
        }
    }
    mpcj_w_end_object(&jw);
    mpcj_w_key(&jw, "constraints_met");
    mpcj_w_bool(&jw, in->constraints_met);
    mpcj_w_key(&jw, "stationarity");
    mpcj_w_number(&jw, in->stationarity);
    mpcj_w_key(&jw, "complementarity");
    mpcj_w_number(&jw, in->complementarity);
    mpcj_w_end_object(&jw);
    return mpcj_w_finish(&jw) ? 0 : jw.len;
}

mpc_action mpc_json_encode_result(mpc_proto_work *w, int rc, int allow_kill, char *out,
                                  size_t cap, size_t *out_len)
{
    size_t n = 0;
    switch (rc != 0 ? MPC_REQ_NONE : w->req.kind) {
    case MPC_REQ_PING:
        n = mpc_json_write_pong(out, cap, w->req.value);
        break;
    case MPC_REQ_KILL:
        if (allow_kill) {
            *out_len = 0;
            return MPC_ACTION_KILL;
        }
        set_error(w, MPC_CODE_INVALID_REQUEST, "invalid request: Kill is disabled on this server");
        break;
    case MPC_REQ_RUN:
        n = mpc_json_write_solution(w, out, cap);
        if (n == 0)
            set_error(w, MPC_CODE_SOLVE_FAILED, "problem solution failed: reply too large");
        break;
    default:
        if (w->err.code == 0)
            set_error(w, MPC_CODE_INVALID_REQUEST, "invalid request");
        break;
    }
    if (n == 0)
        n = mpc_json_write_error(out, cap, w->err.code, w->err.message);
    *out_len = n;
    return MPC_ACTION_REPLY;
}

static int json_space(char ch) { return ch == ' ' || ch == '\t' || ch == '\n' || ch == '\r'; }

int mpc_json_find_tag(const char *t, size_t n, size_t *pos)
{
    size_t i = n, k;
    while (i > 0 && json_space(t[i - 1]))
        i--;
    if (i == 0 || t[--i] != '}')
        return -1;
    while (i > 0 && json_space(t[i - 1]))
        i--;
    if (i < MPC_JSON_TAG_DIGITS + 2 || t[--i] != '"')
        return -1;
    i -= MPC_JSON_TAG_DIGITS;
    for (k = 0; k < MPC_JSON_TAG_DIGITS; k++)
        if (!((t[i + k] >= '0' && t[i + k] <= '9') || (t[i + k] >= 'a' && t[i + k] <= 'f')))
            return -1;
    *pos = i;
    if (i == 0 || t[--i] != '"')
        return -1;
    while (i > 0 && json_space(t[i - 1]))
        i--;
    if (i == 0 || t[--i] != ':')
        return -1;
    while (i > 0 && json_space(t[i - 1]))
        i--;
    if (i < 5 || memcmp(t + i - 5, "\"tag\"", 5) != 0)
        return -1;
    return 0;
}

/* ------------------------------------------------------------ UDP binary */

/* Field offsets of the layout table (mpc_protocol.h), short. */
#define AT(name) MPC_UDP_AT_##name

static void put_u16(unsigned char *b, uint16_t v)
{
    b[0] = (unsigned char)(v & 0xFF);
    b[1] = (unsigned char)(v >> 8);
}

static void put_u32(unsigned char *b, uint32_t v)
{
    b[0] = (unsigned char)(v & 0xFF);
    b[1] = (unsigned char)((v >> 8) & 0xFF);
    b[2] = (unsigned char)((v >> 16) & 0xFF);
    b[3] = (unsigned char)(v >> 24);
}

static void put_u64(unsigned char *b, uint64_t v)
{
    int i;
    for (i = 0; i < 8; i++)
        b[i] = (unsigned char)((v >> (8 * i)) & 0xFF);
}

static void put_f64(unsigned char *b, double x)
{
    uint64_t u;
    memcpy(&u, &x, sizeof u);
    put_u64(b, u);
}

static uint16_t get_u16(const unsigned char *b)
{
    return (uint16_t)(b[0] | (b[1] << 8));
}

static uint32_t get_u32(const unsigned char *b)
{
    return (uint32_t)b[0] | ((uint32_t)b[1] << 8) | ((uint32_t)b[2] << 16) | ((uint32_t)b[3] << 24);
}

static uint64_t get_u64(const unsigned char *b)
{
    uint64_t u = 0;
    int i;
    for (i = 7; i >= 0; i--)
        u = (u << 8) | b[i];
    return u;
}

static double get_f64(const unsigned char *b)
{
    uint64_t u = get_u64(b);
    double x;
    memcpy(&x, &u, sizeof x);
    return x;
}

/* The common header; its auth byte and the reserved bytes 0. */
static void put_header(unsigned char *b, uint8_t type, uint16_t flags, uint32_t id)
{
    b[AT(MAGIC)] = MPC_UDP_MAGIC0;
    b[AT(MAGIC) + 1] = MPC_UDP_MAGIC1;
    b[AT(MAGIC) + 2] = MPC_UDP_MAGIC2;
    b[AT(MAGIC) + 3] = MPC_UDP_MAGIC3;
    b[AT(VERSION)] = MPC_UDP_VERSION;
    b[AT(TYPE)] = type;
    put_u16(b + AT(FLAGS), flags);
    put_u32(b + AT(ID), id);
    b[AT(AUTH)] = 0;
    memset(b + AT(RESERVED), 0, MPC_UDP_HEADER_SIZE - AT(RESERVED));
}

static int magic_ok(const unsigned char *b, size_t len)
{
    return len >= AT(MAGIC) + 4 && b[AT(MAGIC)] == MPC_UDP_MAGIC0 &&
           b[AT(MAGIC) + 1] == MPC_UDP_MAGIC1 && b[AT(MAGIC) + 2] == MPC_UDP_MAGIC2 &&
           b[AT(MAGIC) + 3] == MPC_UDP_MAGIC3;
}

/* 1 if the reserved header bytes (and the auth byte, unless auth_ok) are 0. */
static int header_clear(const unsigned char *b, int auth_ok)
{
    size_t i;
    if (!auth_ok && b[AT(AUTH)] != 0)
        return 0;
    for (i = AT(RESERVED); i < MPC_UDP_HEADER_SIZE; i++)
        if (b[i] != 0)
            return 0;
    return 1;
}

size_t mpc_udp_reply_capacity(const mpc_solver_view *view)
{
    size_t a = MPC_UDP_REPLY_FIXED + MPC_UDP_TRAILER_FIXED +
               8 * (dim(view->nz) + dim(view->ny) + dim(view->ngroups));
    size_t b = MPC_UDP_ERROR_FIXED + MPC_MESSAGE_MAX;
    size_t c = MPC_UDP_PONG_FIXED + MPC_UDP_NAME_MAX;
    size_t m = a > b ? a : b;
    return m > c ? m : c;
}

int mpc_udp_read_header(const unsigned char *buf, size_t len, mpc_udp_header *h)
{
    if (!buf || len < MPC_UDP_HEADER_SIZE || !magic_ok(buf, len))
        return -1;
    h->version = buf[AT(VERSION)];
    h->type = buf[AT(TYPE)];
    h->flags = get_u16(buf + AT(FLAGS));
    h->id = get_u32(buf + AT(ID));
    return 0;
}

void mpc_udp_read_frame(const unsigned char *buf, size_t len, mpc_udp_frame *f)
{
    f->data = buf;
    f->len = len;
    f->body_len = len;
    f->id = len >= AT(ID) + 4 ? get_u32(buf + AT(ID)) : 0;
    f->magic = len > AT(TYPE) && magic_ok(buf, len);
    f->reply = f->magic && (buf[AT(TYPE)] & MPC_UDP_REPLY_BIT) != 0;
    f->auth = f->magic && len > AT(AUTH) && buf[AT(AUTH)] == 1;
    f->has_trailer = 0;
    f->client = f->epoch = f->counter = 0;
    f->signed_len = 0;
    f->tag = NULL;
    if (f->auth && len >= MPC_UDP_HEADER_SIZE + MPC_UDP_TRAILER_SIZE) {
        const unsigned char *t = buf + len - MPC_UDP_TRAILER_SIZE;
        f->has_trailer = 1;
        f->client = get_u64(t + AT(AUTH_CLIENT));
        f->epoch = get_u64(t + AT(AUTH_EPOCH));
        f->counter = get_u64(t + AT(AUTH_COUNTER));
        f->tag = t + AT(AUTH_TAG);
        f->signed_len = len - MPC_UDP_TRAILER_SIZE + AT(AUTH_TAG);
        f->body_len = len - MPC_UDP_TRAILER_SIZE;
    }
}

size_t mpc_udp_sign(unsigned char *out, size_t n, size_t cap, const unsigned char *key,
                    uint64_t client, uint64_t epoch, uint64_t counter)
{
    unsigned char *t = out + n;
    if (n < MPC_UDP_HEADER_SIZE || cap < n || cap - n < MPC_UDP_TRAILER_SIZE)
        return 0;
    out[AT(AUTH)] = 1;
    put_u64(t + AT(AUTH_CLIENT), client);
    put_u64(t + AT(AUTH_EPOCH), epoch);
    put_u64(t + AT(AUTH_COUNTER), counter);
    mpc_hmac_sha256(key, MPC_AUTH_KEY_SIZE, out, n + AT(AUTH_TAG), t + AT(AUTH_TAG));
    return n + MPC_UDP_TRAILER_SIZE;
}

size_t mpc_udp_encode_ping(unsigned char *out, size_t cap, uint32_t id)
{
    if (cap < MPC_UDP_HEADER_SIZE)
        return 0;
    put_header(out, MPC_UDP_PING, 0, id);
    return MPC_UDP_HEADER_SIZE;
}

size_t mpc_udp_encode_solve_request(unsigned char *out, size_t cap, uint32_t id,
                                    const double *p, uint32_t np,
                                    const double *z0, uint32_t nz0,
                                    const double *y0, uint32_t ny0,
                                    const double *q0)
{
    uint64_t need = MPC_UDP_SOLVE_FIXED + 8 * ((uint64_t)np + nz0 + ny0);
    uint16_t flags = 0;
    unsigned char *b;
    uint32_t i;
    if (need > cap || need > MPC_UDP_MAX_DATAGRAM || (np && !p) || (nz0 && !z0) || (ny0 && !y0))
        return 0;
    if (z0) flags |= MPC_UDP_FLAG_INITIAL_GUESS;
    if (y0) flags |= MPC_UDP_FLAG_MULTIPLIERS;
    if (q0) flags |= MPC_UDP_FLAG_INITIAL_PENALTY;
    put_header(out, MPC_UDP_SOLVE, flags, id);
    put_u32(out + AT(REQ_NP), np);
    put_u32(out + AT(REQ_NZ0), z0 ? nz0 : 0);
    put_u32(out + AT(REQ_NY0), y0 ? ny0 : 0);
    put_u32(out + AT(REQ_MAX_AGE), 0);
    put_f64(out + AT(REQ_PENALTY), q0 ? *q0 : 0.0);
    b = out + AT(REQ_PARAMETER);
    for (i = 0; i < np; i++, b += 8) put_f64(b, p[i]);
    for (i = 0; z0 && i < nz0; i++, b += 8) put_f64(b, z0[i]);
    for (i = 0; y0 && i < ny0; i++, b += 8) put_f64(b, y0[i]);
    return (size_t)need;
}

size_t mpc_udp_encode_pong(unsigned char *out, size_t cap, uint32_t id,
                           const mpc_solver_view *view)
{
    size_t n = view->name ? strlen(view->name) : 0;
    if (n > MPC_UDP_NAME_MAX)
        n = MPC_UDP_NAME_MAX;
    if (cap < MPC_UDP_PONG_FIXED + n)
        return 0;
    put_header(out, MPC_UDP_PONG, 0, id);
    put_u32(out + AT(PONG_NP), (uint32_t)dim(view->np));
    put_u32(out + AT(PONG_NZ), (uint32_t)dim(view->nz));
    put_u32(out + AT(PONG_NY), (uint32_t)dim(view->ny));
    put_u32(out + AT(PONG_NU), (uint32_t)dim(view->nu));
    put_u16(out + AT(PONG_NAME_LEN), (uint16_t)n);
    put_u16(out + AT(PONG_RESERVED), 0);
    if (n)
        memcpy(out + AT(PONG_NAME), view->name, n);
    return MPC_UDP_PONG_FIXED + n;
}

size_t mpc_udp_encode_solve_reply(unsigned char *out, size_t cap, uint32_t id,
                                  const mpc_info *info, const double *z, uint32_t nz,
                                  const double *y, uint32_t ny, uint32_t nu,
                                  const double *gv, uint32_t ngroups)
{
    uint64_t need = MPC_UDP_REPLY_FIXED + MPC_UDP_TRAILER_FIXED + 8 * ((uint64_t)nz + ny + ngroups);
    unsigned char *b;
    uint32_t i;
    if (need > cap || need > MPC_UDP_MAX_DATAGRAM || (nz && !z) || (ny && !y) || (ngroups && !gv) ||
        ngroups > MPC_UDP_MAX_GROUPS)
        return 0;
    put_header(out, MPC_UDP_SOLVE_REPLY, 0, id);
    put_u32(out + AT(REP_STATUS), (uint32_t)info->status);
    put_u32(out + AT(REP_OUTER),
            (uint32_t)(info->num_outer_iterations > 0 ? info->num_outer_iterations : 0));
    put_u32(out + AT(REP_INNER),
            (uint32_t)(info->num_inner_iterations > 0 ? info->num_inner_iterations : 0));
    put_u32(out + AT(REP_NZ), nz);
    put_u32(out + AT(REP_NY), ny);
    put_u32(out + AT(REP_NU), nu);
    put_f64(out + AT(REP_FPR), info->last_problem_norm_fpr);
    put_f64(out + AT(REP_DELTA_Y), info->delta_y_norm_over_c);
    put_f64(out + AT(REP_F2), info->f2_norm);
    put_f64(out + AT(REP_COST), info->cost);
    put_f64(out + AT(REP_PENALTY), info->penalty);
    put_f64(out + AT(REP_TIME), info->solve_time_ms);
    b = out + AT(REP_SOLUTION);
    for (i = 0; i < nz; i++, b += 8) put_f64(b, z[i]);
    for (i = 0; i < ny; i++, b += 8) put_f64(b, y[i]);
    /* the violation trailer */
    put_u32(b + AT(TR_NGROUPS), ngroups);
    put_u32(b + AT(TR_FLAGS), info->constraints_met ? 1u : 0u);
    put_f64(b + AT(TR_MAX_VIOLATION), info->max_violation);
    put_f64(b + AT(TR_STATIONARITY), info->stationarity);
    put_f64(b + AT(TR_COMPLEMENTARITY), info->complementarity);
    b += AT(TR_GROUPS);
    for (i = 0; i < ngroups; i++, b += 8) put_f64(b, gv[i]);
    return (size_t)need;
}

size_t mpc_udp_encode_error(unsigned char *out, size_t cap, uint32_t id,
                            int code, const char *message)
{
    size_t n = message ? strlen(message) : 0;
    if (n > MPC_MESSAGE_MAX)
        n = utf8_clip(message, MPC_MESSAGE_MAX);
    if (cap < MPC_UDP_ERROR_FIXED + n)
        return 0;
    put_header(out, MPC_UDP_ERROR, 0, id);
    put_u32(out + AT(ERR_CODE), (uint32_t)code);
    put_u16(out + AT(ERR_LEN), (uint16_t)n);
    put_u16(out + AT(ERR_RESERVED), 0);
    if (n)
        memcpy(out + AT(ERR_MESSAGE), message, n);
    return MPC_UDP_ERROR_FIXED + n;
}

/* Copy n doubles from b into dst, checking each is finite. */
static int copy_finite(mpc_proto_work *w, const unsigned char *b, double *dst, size_t n,
                       const char *field)
{
    size_t i;
    for (i = 0; i < n; i++) {
        double x = get_f64(b + 8 * i);
        if (!isfinite(x))
            return set_error(w, MPC_CODE_NOT_FINITE, "non-finite value in %s[%lu] (%s)", field,
                             (unsigned long)i, isnan(x) ? "NaN" : "Inf");
        dst[i] = x;
    }
    return 0;
}

int mpc_udp_decode_request(mpc_proto_work *w, const mpc_udp_frame *f, int signed_body)
{
    const mpc_solver_view *v = w->view;
    const unsigned char *buf = f->data;
    size_t len = signed_body ? f->body_len : f->len;
    uint8_t version, type;
    uint16_t flags;
    uint32_t np, nz0, ny0, max_age;
    uint64_t expect;
    double q0;

    memset(&w->req, 0, sizeof w->req);
    memset(&w->err, 0, sizeof w->err);
    if (!magic_ok(buf, len)) {
        if (len < 4)
            return set_error(w, MPC_CODE_INVALID_REQUEST,
                             "datagram of %lu bytes is shorter than the %d-byte header",
                             (unsigned long)len, MPC_UDP_HEADER_SIZE);
        return set_error(w, MPC_CODE_INVALID_REQUEST,
                         "bad magic: expected \"MPC1\" (4d 50 43 31), got %02x %02x %02x %02x",
                         buf[0], buf[1], buf[2], buf[3]);
    }
    if (len >= AT(ID) + 4)
        w->err.id = f->id;
    if (len < MPC_UDP_HEADER_SIZE)
        return set_error(w, MPC_CODE_INVALID_REQUEST,
                         "datagram of %lu bytes is shorter than the %d-byte header",
                         (unsigned long)len, MPC_UDP_HEADER_SIZE);
    version = buf[AT(VERSION)];
    type = buf[AT(TYPE)];
    flags = get_u16(buf + AT(FLAGS));
    w->req.id = w->err.id;
    if (version != MPC_UDP_VERSION)
        return set_error(w, MPC_CODE_UNSUPPORTED_VERSION,
                         "unsupported protocol version %u (this server speaks %d)", version,
                         MPC_UDP_VERSION);
    if (!header_clear(buf, signed_body))
        return set_error(w, MPC_CODE_INVALID_REQUEST, "header bytes 12-15 must be zero");
    if (type == MPC_UDP_PING) {
        if (flags != 0)
            return set_error(w, MPC_CODE_INVALID_REQUEST, "ping takes no flags, got 0x%04x", flags);
        if (len != MPC_UDP_HEADER_SIZE)
            return set_error(w, MPC_CODE_INVALID_REQUEST,
                             "ping datagram has %lu bytes, expected %d", (unsigned long)len,
                             MPC_UDP_HEADER_SIZE);
        w->req.kind = MPC_REQ_PING;
        return 0;
    }
    if (type != MPC_UDP_SOLVE)
        return set_error(w, MPC_CODE_INVALID_REQUEST, "unknown message type 0x%02x", type);
    if (len < MPC_UDP_SOLVE_FIXED)
        return set_error(w, MPC_CODE_INVALID_REQUEST,
                         "solve datagram of %lu bytes is shorter than its %d-byte fixed part",
                         (unsigned long)len, MPC_UDP_SOLVE_FIXED);
    if (flags & ~MPC_UDP_FLAGS_KNOWN)
        return set_error(w, MPC_CODE_INVALID_REQUEST, "unknown flag bits 0x%04x",
                         (unsigned)(flags & ~MPC_UDP_FLAGS_KNOWN));
    np = get_u32(buf + AT(REQ_NP));
    nz0 = get_u32(buf + AT(REQ_NZ0));
    ny0 = get_u32(buf + AT(REQ_NY0));
    max_age = get_u32(buf + AT(REQ_MAX_AGE));
    q0 = get_f64(buf + AT(REQ_PENALTY));
    expect = MPC_UDP_SOLVE_FIXED + 8 * ((uint64_t)np + nz0 + ny0);
    if (expect != len)
        return set_error(w, MPC_CODE_INVALID_REQUEST,
                         "datagram has %lu bytes but its counts (np %lu, nz %lu, ny %lu) need %llu",
                         (unsigned long)len, (unsigned long)np, (unsigned long)nz0,
                         (unsigned long)ny0, (unsigned long long)expect);
    if (!(flags & MPC_UDP_FLAG_INITIAL_GUESS) && nz0 != 0)
        return set_error(w, MPC_CODE_INVALID_REQUEST,
                         "initial guess count %lu without the initial-guess flag",
                         (unsigned long)nz0);
    if (!(flags & MPC_UDP_FLAG_MULTIPLIERS) && ny0 != 0)
        return set_error(w, MPC_CODE_INVALID_REQUEST,
                         "multiplier count %lu without the multipliers flag", (unsigned long)ny0);
    if ((flags & MPC_UDP_FLAG_INITIAL_GUESS) && nz0 != dim(v->nz))
        return set_error(w, MPC_CODE_INITIAL_GUESS,
                         "initial guess has incompatible dimensions: provided %lu, expected %d",
                         (unsigned long)nz0, v->nz);
    if ((flags & MPC_UDP_FLAG_MULTIPLIERS) && ny0 != dim(v->ny))
        return set_error(w, MPC_CODE_MULTIPLIERS,
                         "wrong dimension of Lagrange multipliers: provided %lu, expected %d",
                         (unsigned long)ny0, v->ny);
    if (np != dim(v->np))
        return set_error(w, MPC_CODE_PARAMETERS,
                         "wrong number of parameters: provided %lu, expected %d",
                         (unsigned long)np, v->np);
    if (flags & MPC_UDP_FLAG_INITIAL_PENALTY) {
        if (!isfinite(q0))
            return set_error(w, MPC_CODE_NOT_FINITE, "non-finite value in initial_penalty (%s)",
                             isnan(q0) ? "NaN" : "Inf");
        if (!(q0 > 0.0))
            return set_error(w, MPC_CODE_INVALID_REQUEST,
                             "initial_penalty must be positive, got %.17g", q0);
    }
    if (copy_finite(w, buf + AT(REQ_PARAMETER), w->p, np, "parameter"))
        return -1;
    if (copy_finite(w, buf + AT(REQ_PARAMETER) + 8 * (size_t)np, w->z0, nz0, "initial_guess"))
        return -1;
    if (copy_finite(w, buf + AT(REQ_PARAMETER) + 8 * ((size_t)np + nz0), w->y0, ny0,
                    "initial_lagrange_multipliers"))
        return -1;
    w->req.has_z0 = (flags & MPC_UDP_FLAG_INITIAL_GUESS) != 0;
    w->req.has_y0 = (flags & MPC_UDP_FLAG_MULTIPLIERS) != 0 && ny0 > 0;
    w->req.has_q0 = (flags & MPC_UDP_FLAG_INITIAL_PENALTY) != 0;
    w->req.q0 = q0;
    w->req.max_age_ms = max_age;
    w->req.kind = MPC_REQ_RUN;
    return 0;
}

size_t mpc_udp_encode_result(mpc_proto_work *w, int rc, unsigned char *out, size_t cap)
{
    const mpc_solver_view *v = w->view;
    size_t n = 0;
    if (rc == 0) {
        if (w->req.kind == MPC_REQ_PING) {
            n = mpc_udp_encode_pong(out, cap, w->req.id, v);
        } else if (w->req.kind == MPC_REQ_RUN) {
            n = mpc_udp_encode_solve_reply(out, cap, w->req.id, &w->info, w->z,
                                           (uint32_t)dim(v->nz), w->y, (uint32_t)dim(v->ny),
                                           (uint32_t)dim(v->nu), v->group_violations,
                                           (uint32_t)dim(v->ngroups));
            if (n == 0)
                set_error(w, MPC_CODE_SOLVE_FAILED, "solution too large for one datagram");
        }
        w->err.id = w->req.id;
    }
    if (n == 0)
        n = mpc_udp_encode_error(out, cap, w->err.id, w->err.code, w->err.message);
    return n;
}

static int reply_header(const unsigned char *buf, size_t len, uint8_t type, mpc_udp_header *h)
{
    if (mpc_udp_read_header(buf, len, h) != 0 || h->version != MPC_UDP_VERSION || h->type != type ||
        h->flags != 0 || !header_clear(buf, 0))
        return -1;
    return 0;
}

int mpc_udp_decode_solve_reply(const unsigned char *buf, size_t len, mpc_udp_solve_reply *r,
                               double *z, size_t zcap, double *y, size_t ycap)
{
    size_t i;
    if (reply_header(buf, len, MPC_UDP_SOLVE_REPLY, &r->header) || len < MPC_UDP_REPLY_FIXED)
        return -1;
    r->status = get_u32(buf + AT(REP_STATUS));
    r->num_outer_iterations = get_u32(buf + AT(REP_OUTER));
    r->num_inner_iterations = get_u32(buf + AT(REP_INNER));
    r->nz = get_u32(buf + AT(REP_NZ));
    r->ny = get_u32(buf + AT(REP_NY));
    r->nu = get_u32(buf + AT(REP_NU));
    {
        uint64_t t = MPC_UDP_REPLY_FIXED + 8 * ((uint64_t)r->nz + r->ny);
        if ((uint64_t)len < t + MPC_UDP_TRAILER_FIXED)
            return -1;
        r->ngroups = get_u32(buf + t + AT(TR_NGROUPS));
        r->constraints_met = get_u32(buf + t + AT(TR_FLAGS));
        r->max_violation = get_f64(buf + t + AT(TR_MAX_VIOLATION));
        r->stationarity = get_f64(buf + t + AT(TR_STATIONARITY));
        r->complementarity = get_f64(buf + t + AT(TR_COMPLEMENTARITY));
        if (r->ngroups > MPC_UDP_MAX_GROUPS || r->constraints_met > 1 ||
            (uint64_t)len != t + MPC_UDP_TRAILER_FIXED + 8 * (uint64_t)r->ngroups)
            return -1;
        for (i = 0; i < r->ngroups; i++)
            r->group_violations[i] = get_f64(buf + t + AT(TR_GROUPS) + 8 * i);
    }
    r->last_problem_norm_fpr = get_f64(buf + AT(REP_FPR));
    r->delta_y_norm_over_c = get_f64(buf + AT(REP_DELTA_Y));
    r->f2_norm = get_f64(buf + AT(REP_F2));
    r->cost = get_f64(buf + AT(REP_COST));
    r->penalty = get_f64(buf + AT(REP_PENALTY));
    r->solve_time_ms = get_f64(buf + AT(REP_TIME));
    for (i = 0; z && i < r->nz && i < zcap; i++)
        z[i] = get_f64(buf + AT(REP_SOLUTION) + 8 * i);
    for (i = 0; y && i < r->ny && i < ycap; i++)
        y[i] = get_f64(buf + AT(REP_SOLUTION) + 8 * ((size_t)r->nz + i));
    return 0;
}

int mpc_udp_decode_error(const unsigned char *buf, size_t len, mpc_proto_error *e)
{
    mpc_udp_header h;
    size_t n;
    if (reply_header(buf, len, MPC_UDP_ERROR, &h) || len < MPC_UDP_ERROR_FIXED)
        return -1;
    n = get_u16(buf + AT(ERR_LEN));
    if (n > MPC_MESSAGE_MAX || len != MPC_UDP_ERROR_FIXED + n ||
        get_u16(buf + AT(ERR_RESERVED)) != 0)
        return -1;
    e->id = h.id;
    e->code = (int)get_u32(buf + AT(ERR_CODE));
    memcpy(e->message, buf + AT(ERR_MESSAGE), n);
    e->message[n] = '\0';
    return 0;
}

int mpc_udp_decode_pong(const unsigned char *buf, size_t len, mpc_udp_pong *pong)
{
    size_t n;
    if (reply_header(buf, len, MPC_UDP_PONG, &pong->header) || len < MPC_UDP_PONG_FIXED)
        return -1;
    n = get_u16(buf + AT(PONG_NAME_LEN));
    if (n > MPC_UDP_NAME_MAX || len != MPC_UDP_PONG_FIXED + n ||
        get_u16(buf + AT(PONG_RESERVED)) != 0)
        return -1;
    pong->np = get_u32(buf + AT(PONG_NP));
    pong->nz = get_u32(buf + AT(PONG_NZ));
    pong->ny = get_u32(buf + AT(PONG_NY));
    pong->nu = get_u32(buf + AT(PONG_NU));
    memcpy(pong->name, buf + AT(PONG_NAME), n);
    pong->name[n] = '\0';
    return 0;
}
