/*
 * json.c - strict JSON pull parser and compact writer (see json.h).
 */
#define _POSIX_C_SOURCE 200809L
#include "json.h"

#include <errno.h>
#include <locale.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* Parser states: what the grammar allows next. */
enum {
    ST_VALUE = 0,          /* a value (document start, after ':' or after ',' in an array) */
    ST_VALUE_OR_END_ARRAY, /* right after '[' */
    ST_KEY_OR_END_OBJECT,  /* right after '{' */
    ST_KEY,                /* after ',' in an object */
    ST_COLON,              /* after a key */
    ST_AFTER_VALUE,        /* after a complete value */
    ST_DONE,               /* document complete */
    ST_FAILED              /* an error was reported */
};

void mpcj_init(mpcj_parser *p, const char *text, size_t len,
               char *strbuf, size_t strcap)
{
    memset(p, 0, sizeof *p);
    p->text = text;
    p->len = text ? len : 0;
    p->strbuf = strbuf;
    p->strcap = strbuf ? strcap : 0;
    p->str = strbuf;
    p->state = ST_VALUE;
}

void mpcj_fail(mpcj_parser *p, const char *message, size_t pos)
{
    if (p->state != ST_FAILED) {
        p->err = message;
        p->err_pos = pos;
        p->state = ST_FAILED;
    }
}

static mpcj_event fail(mpcj_parser *p, const char *message, size_t pos)
{
    mpcj_fail(p, message, pos);
    return MPCJ_ERROR;
}

static void skip_ws(mpcj_parser *p)
{
    while (p->pos < p->len) {
        char c = p->text[p->pos];
        if (c != ' ' && c != '\t' && c != '\n' && c != '\r')
            break;
        p->pos++;
    }
}

static int is_digit(char c) { return c >= '0' && c <= '9'; }

static int hex_value(char c)
{
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

/* Read 4 hex digits at p->pos; returns the value or -1. */
static long read_hex4(mpcj_parser *p)
{
    long v = 0;
    int i;
    if (p->len - p->pos < 4)
        return -1;
    for (i = 0; i < 4; i++) {
        int h = hex_value(p->text[p->pos + (size_t)i]);
        if (h < 0)
            return -1;
        v = v * 16 + h;
    }
    p->pos += 4;
    return v;
}

/* Append n bytes to the string scratch; 0 when it does not fit. */
static int put_bytes(mpcj_parser *p, size_t *n, const unsigned char *b, size_t k)
{
    if (p->strcap == 0 || *n + k > p->strcap - 1)
        return 0;
    memcpy(p->strbuf + *n, b, k);
    *n += k;
    return 1;
}

/* Length of a valid UTF-8 sequence at s (max avail bytes), or 0 if invalid. */
static size_t utf8_seq(const unsigned char *s, size_t avail)
{
    unsigned char c = s[0];
    unsigned char lo = 0x80, hi = 0xBF;
    size_t n, i;
    if (c < 0x80) return 1;
    if (c >= 0xC2 && c <= 0xDF) n = 2;
    else if (c == 0xE0) { n = 3; lo = 0xA0; }
    else if (c >= 0xE1 && c <= 0xEC) n = 3;
    else if (c == 0xED) { n = 3; hi = 0x9F; }
    else if (c >= 0xEE && c <= 0xEF) n = 3;
    else if (c == 0xF0) { n = 4; lo = 0x90; }
    else if (c >= 0xF1 && c <= 0xF3) n = 4;
    else if (c == 0xF4) { n = 4; hi = 0x8F; }
    else return 0;
    if (avail < n) return 0;
    if (s[1] < lo || s[1] > hi) return 0;
    for (i = 2; i < n; i++)
        if (s[i] < 0x80 || s[i] > 0xBF) return 0;
    return n;
}

/* Parse a string whose opening quote is at p->pos; decode into strbuf. */
static int read_string(mpcj_parser *p)
{
    const unsigned char *t = (const unsigned char *)p->text;
    size_t n = 0;
    p->pos++; /* opening quote */
    for (;;) {
        unsigned char c;
        if (p->pos >= p->len) {
            fail(p, "unterminated string", p->pos);
            return 0;
        }
        c = t[p->pos];
        if (c == '"') {
            p->pos++;
            break;
        }
        if (c < 0x20) {
            fail(p, "control character in string", p->pos);
            return 0;
        }
        if (c == '\\') {
            size_t esc = p->pos;
            unsigned char out[4];
            size_t k = 1;
            if (p->pos + 1 >= p->len) {
                fail(p, "unterminated string", p->len);
                return 0;
            }
            c = t[p->pos + 1];
            p->pos += 2;
            switch (c) {
            case '"': out[0] = '"'; break;
            case '\\': out[0] = '\\'; break;
            case '/': out[0] = '/'; break;
            case 'b': out[0] = '\b'; break;
            case 'f': out[0] = '\f'; break;
            case 'n': out[0] = '\n'; break;
            case 'r': out[0] = '\r'; break;
            case 't': out[0] = '\t'; break;
            case 'u': {
                long cp = read_hex4(p);
                if (cp < 0) {
                    fail(p, "invalid \\u escape", esc);
                    return 0;
                }
                if (cp >= 0xDC00 && cp <= 0xDFFF) {
                    fail(p, "unpaired low surrogate in \\u escape", esc);
                    return 0;
                }
                if (cp >= 0xD800 && cp <= 0xDBFF) {
                    long lo;
                    if (p->pos + 1 >= p->len || t[p->pos] != '\\' || t[p->pos + 1] != 'u') {
                        fail(p, "unpaired high surrogate in \\u escape", esc);
                        return 0;
                    }
                    p->pos += 2;
                    lo = read_hex4(p);
                    if (lo < 0xDC00 || lo > 0xDFFF) {
                        fail(p, "unpaired high surrogate in \\u escape", esc);
                        return 0;
                    }
                    cp = 0x10000 + ((cp - 0xD800) << 10) + (lo - 0xDC00);
                }
                if (cp < 0x80) {
                    out[0] = (unsigned char)cp;
                } else if (cp < 0x800) {
                    out[0] = (unsigned char)(0xC0 | (cp >> 6));
                    out[1] = (unsigned char)(0x80 | (cp & 0x3F));
                    k = 2;
                } else if (cp < 0x10000) {
                    out[0] = (unsigned char)(0xE0 | (cp >> 12));
                    out[1] = (unsigned char)(0x80 | ((cp >> 6) & 0x3F));
                    out[2] = (unsigned char)(0x80 | (cp & 0x3F));
                    k = 3;
                } else {
                    out[0] = (unsigned char)(0xF0 | (cp >> 18));
                    out[1] = (unsigned char)(0x80 | ((cp >> 12) & 0x3F));
                    out[2] = (unsigned char)(0x80 | ((cp >> 6) & 0x3F));
                    out[3] = (unsigned char)(0x80 | (cp & 0x3F));
                    k = 4;
                }
                break;
            }
            default:
                fail(p, "invalid escape in string", esc);
                return 0;
            }
            if (!put_bytes(p, &n, out, k)) {
                fail(p, "string too long for the parser's buffer", esc);
                return 0;
            }
            continue;
        }
        {
            size_t k = utf8_seq(t + p->pos, p->len - p->pos);
            if (k == 0) {
                fail(p, "invalid UTF-8 in string", p->pos);
                return 0;
            }
            if (!put_bytes(p, &n, t + p->pos, k)) {
                fail(p, "string too long for the parser's buffer", p->pos);
                return 0;
            }
            p->pos += k;
        }
    }
    if (p->strcap > 0)
        p->strbuf[n] = '\0';
    p->str = p->strbuf;
    p->str_len = n;
    return 1;
}

/* Parse a number starting at p->pos (a '-' or a digit). */
static int read_number(mpcj_parser *p)
{
    const char *t = p->text;
    size_t start = p->pos, i = p->pos, n;
    char buf[MPCJ_MAX_NUMBER_LEN + 1];
    char *end = NULL;
    double v;
    int integer = 1;
    const char *dp;

    if (i < p->len && t[i] == '-')
        i++;
    if (i >= p->len || !is_digit(t[i])) {
        fail(p, "invalid number", start);
        return 0;
    }
    if (t[i] == '0') {
        i++;
        if (i < p->len && is_digit(t[i])) {
            fail(p, "leading zeros are not allowed in numbers", start);
            return 0;
        }
    } else {
        while (i < p->len && is_digit(t[i]))
            i++;
    }
    if (i < p->len && t[i] == '.') {
        integer = 0;
        i++;
        if (i >= p->len || !is_digit(t[i])) {
            fail(p, "expected a digit after '.' in number", i);
            return 0;
        }
        while (i < p->len && is_digit(t[i]))
            i++;
    }
    if (i < p->len && (t[i] == 'e' || t[i] == 'E')) {
        integer = 0;
        i++;
        if (i < p->len && (t[i] == '+' || t[i] == '-'))
            i++;
        if (i >= p->len || !is_digit(t[i])) {
            fail(p, "expected a digit in the exponent of number", i);
            return 0;
        }
        while (i < p->len && is_digit(t[i]))
            i++;
    }
    if (i < p->len) {
        char c = t[i];
        if ((c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || is_digit(c) || c == '.' ||
            c == '+' || c == '-') {
            fail(p, "invalid number", start);
            return 0;
        }
    }
    n = i - start;
    if (n > MPCJ_MAX_NUMBER_LEN) {
        fail(p, "number longer than 320 characters", start);
        return 0;
    }
    memcpy(buf, t + start, n);
    buf[n] = '\0';
    /* strtod follows LC_NUMERIC: use the locale's decimal point. */
    dp = localeconv()->decimal_point;
    if (dp && dp[0] && dp[0] != '.' && dp[1] == '\0') {
        char *q = strchr(buf, '.');
        if (q)
            *q = dp[0];
    }
    errno = 0;
    v = strtod(buf, &end);
    if (end != buf + n) {
        fail(p, "invalid number", start);
        return 0;
    }
    if (!isfinite(v)) {
        fail(p, "number out of range", start);
        return 0;
    }
    p->number = v;
    p->number_is_integer = integer;
    p->pos = i;
    return 1;
}

/* Match a literal word at p->pos. */
static int match_word(mpcj_parser *p, const char *w)
{
    size_t n = strlen(w);
    if (p->len - p->pos < n || memcmp(p->text + p->pos, w, n) != 0)
        return 0;
    p->pos += n;
    return 1;
}

/* After a scalar value: a separator, a closer or the end comes next. */
static void value_done(mpcj_parser *p)
{
    p->state = ST_AFTER_VALUE;
}

static int in_object(const mpcj_parser *p)
{
    return p->depth > 0 && ((p->kinds >> (p->depth - 1)) & 1UL);
}

/* Parse a value starting at p->pos (whitespace skipped, not at end). */
static mpcj_event read_value(mpcj_parser *p)
{
    char c = p->text[p->pos];
    p->token_pos = p->pos;
    switch (c) {
    case '{':
    case '[':
        if (p->depth >= MPCJ_MAX_DEPTH)
            return fail(p, "nesting deeper than 32", p->pos);
        if (c == '{')
            p->kinds |= (1UL << p->depth);
        else
            p->kinds &= ~(1UL << p->depth);
        p->depth++;
        p->pos++;
        p->state = (c == '{') ? ST_KEY_OR_END_OBJECT : ST_VALUE_OR_END_ARRAY;
        return (c == '{') ? MPCJ_BEGIN_OBJECT : MPCJ_BEGIN_ARRAY;
    case '"':
        if (!read_string(p))
            return MPCJ_ERROR;
        value_done(p);
        return MPCJ_STRING;
    case 't':
        if (!match_word(p, "true"))
            return fail(p, "expected a value", p->pos);
        value_done(p);
        return MPCJ_TRUE;
    case 'f':
        if (!match_word(p, "false"))
            return fail(p, "expected a value", p->pos);
        value_done(p);
        return MPCJ_FALSE;
    case 'n':
        if (!match_word(p, "null"))
            return fail(p, "expected a value", p->pos);
        value_done(p);
        return MPCJ_NULL;
    case '+':
        return fail(p, "'+' is not allowed before a number", p->pos);
    case 'N':
    case 'I':
        return fail(p, "NaN and Infinity are not valid JSON", p->pos);
    case '.':
        return fail(p, "invalid number", p->pos);
    default:
        if (c == '-' || is_digit(c)) {
            if (c == '-' && p->pos + 1 < p->len && p->text[p->pos + 1] == 'I')
                return fail(p, "NaN and Infinity are not valid JSON", p->pos);
            if (!read_number(p))
                return MPCJ_ERROR;
            value_done(p);
            return MPCJ_NUMBER;
        }
        return fail(p, "expected a value", p->pos);
    }
}

static mpcj_event close_container(mpcj_parser *p, int object)
{
    p->token_pos = p->pos;
    p->pos++;
    p->depth--;
    p->state = ST_AFTER_VALUE;
    return object ? MPCJ_END_OBJECT : MPCJ_END_ARRAY;
}

mpcj_event mpcj_next(mpcj_parser *p)
{
    if (p->state == ST_FAILED)
        return MPCJ_ERROR;
    if (p->state == ST_DONE)
        return MPCJ_END;
    skip_ws(p);
    if (p->state == ST_AFTER_VALUE && p->depth == 0) {
        if (p->pos != p->len)
            return fail(p, "trailing characters after the JSON value", p->pos);
        p->state = ST_DONE;
        p->token_pos = p->pos;
        return MPCJ_END;
    }
    if (p->pos >= p->len)
        return fail(p, "unexpected end of input", p->pos);

    switch (p->state) {
    case ST_VALUE:
        return read_value(p);
    case ST_VALUE_OR_END_ARRAY:
        if (p->text[p->pos] == ']')
            return close_container(p, 0);
        return read_value(p);
    case ST_KEY_OR_END_OBJECT:
    case ST_KEY:
        if (p->text[p->pos] == '}' && p->state == ST_KEY_OR_END_OBJECT)
            return close_container(p, 1);
        if (p->text[p->pos] != '"')
            return fail(p, p->state == ST_KEY ? "expected a string key"
                                               : "expected a string key or '}'", p->pos);
        p->token_pos = p->pos;
        if (!read_string(p))
            return MPCJ_ERROR;
        p->state = ST_COLON;
        return MPCJ_KEY;
    case ST_COLON:
        if (p->text[p->pos] != ':')
            return fail(p, "expected ':'", p->pos);
        p->pos++;
        skip_ws(p);
        if (p->pos >= p->len)
            return fail(p, "unexpected end of input", p->pos);
        return read_value(p);
    case ST_AFTER_VALUE: {
        char c = p->text[p->pos];
        int obj = in_object(p);
        if (c == ',') {
            p->pos++;
            p->state = obj ? ST_KEY : ST_VALUE;
            skip_ws(p);
            if (p->pos >= p->len)
                return fail(p, "unexpected end of input", p->pos);
            if (!obj && p->text[p->pos] == ']')
                return fail(p, "trailing comma before ']'", p->pos);
            if (obj && p->text[p->pos] == '}')
                return fail(p, "trailing comma before '}'", p->pos);
            if (!obj)
                return read_value(p);
            if (p->text[p->pos] != '"')
                return fail(p, "expected a string key", p->pos);
            p->token_pos = p->pos;
            if (!read_string(p))
                return MPCJ_ERROR;
            p->state = ST_COLON;
            return MPCJ_KEY;
        }
        if (obj && c == '}')
            return close_container(p, 1);
        if (!obj && c == ']')
            return close_container(p, 0);
        return fail(p, obj ? "expected ',' or '}'" : "expected ',' or ']'", p->pos);
    }
    default:
        return fail(p, "internal parser state", p->pos);
    }
}

mpcj_event mpcj_skip(mpcj_parser *p, mpcj_event ev)
{
    unsigned target;
    if (ev != MPCJ_BEGIN_OBJECT && ev != MPCJ_BEGIN_ARRAY)
        return ev;
    target = p->depth - 1;
    for (;;) {
        mpcj_event e = mpcj_next(p);
        if (e == MPCJ_ERROR || e == MPCJ_END)
            return MPCJ_ERROR;
        if ((e == MPCJ_END_OBJECT || e == MPCJ_END_ARRAY) && p->depth == target)
            return e;
    }
}

char *mpcj_error_text(const mpcj_parser *p, char *buf, size_t cap)
{
    if (cap == 0)
        return buf;
    if (p->err)
        snprintf(buf, cap, "%s at byte %lu", p->err, (unsigned long)p->err_pos);
    else
        snprintf(buf, cap, "no error");
    return buf;
}

/* ------------------------------------------------------------------ writer */

void mpcj_writer_init(mpcj_writer *w, char *buf, size_t cap)
{
    memset(w, 0, sizeof *w);
    w->buf = buf;
    w->cap = buf ? cap : 0;
    if (w->cap > 0)
        w->buf[0] = '\0';
}

static void w_put(mpcj_writer *w, const char *s, size_t n)
{
    if (w->error)
        return;
    if (w->cap == 0 || w->len + n > w->cap - 1) {
        w->error |= MPCJ_W_OVERFLOW;
        return;
    }
    memcpy(w->buf + w->len, s, n);
    w->len += n;
    w->buf[w->len] = '\0';
}

/* Comma before an item when the enclosing container already has one. */
static void w_item(mpcj_writer *w)
{
    if (w->after_key) {
        w->after_key = 0;
        return;
    }
    if (w->depth > 0) {
        unsigned long bit = 1UL << (w->depth - 1);
        if (w->has_item & bit)
            w_put(w, ",", 1);
        w->has_item |= bit;
    }
}

static void w_open(mpcj_writer *w, char c)
{
    w_item(w);
    if (w->depth >= MPCJ_MAX_DEPTH) {
        w->error |= MPCJ_W_DEPTH;
        return;
    }
    w_put(w, &c, 1);
    w->depth++;
    w->has_item &= ~(1UL << (w->depth - 1));
}

static void w_close(mpcj_writer *w, char c)
{
    if (w->depth == 0 || w->after_key) {
        w->error |= MPCJ_W_DEPTH;
        return;
    }
    w->depth--;
    w_put(w, &c, 1);
}

void mpcj_w_begin_object(mpcj_writer *w) { w_open(w, '{'); }
void mpcj_w_end_object(mpcj_writer *w) { w_close(w, '}'); }
void mpcj_w_begin_array(mpcj_writer *w) { w_open(w, '['); }
void mpcj_w_end_array(mpcj_writer *w) { w_close(w, ']'); }

static void w_quoted(mpcj_writer *w, const char *s, size_t n)
{
    size_t i, run = 0;
    static const char hex[] = "0123456789abcdef";
    w_put(w, "\"", 1);
    for (i = 0; i < n; i++) {
        unsigned char c = (unsigned char)s[i];
        char esc[6];
        size_t k = 0;
        if (c >= 0x80) {
            /* Invalid UTF-8 becomes '?', so the output is always valid JSON. */
            size_t k8 = utf8_seq((const unsigned char *)s + i, n - i);
            if (k8 == 0) {
                w_put(w, s + i - run, run);
                run = 0;
                w_put(w, "?", 1);
            } else {
                run += k8;
                i += k8 - 1;
            }
            continue;
        }
        if (c == '"' || c == '\\') {
            esc[0] = '\\';
            esc[1] = (char)c;
            k = 2;
        } else if (c < 0x20) {
            esc[0] = '\\';
            switch (c) {
            case '\n': esc[1] = 'n'; k = 2; break;
            case '\r': esc[1] = 'r'; k = 2; break;
            case '\t': esc[1] = 't'; k = 2; break;
            case '\b': esc[1] = 'b'; k = 2; break;
            case '\f': esc[1] = 'f'; k = 2; break;
            default:
                esc[1] = 'u'; esc[2] = '0'; esc[3] = '0';
                esc[4] = hex[c >> 4]; esc[5] = hex[c & 15];
                k = 6;
            }
        }
        if (k) {
            w_put(w, s + i - run, run);
            run = 0;
            w_put(w, esc, k);
        } else {
            run++;
        }
    }
    w_put(w, s + n - run, run);
    w_put(w, "\"", 1);
}

void mpcj_w_key(mpcj_writer *w, const char *key)
{
    w_item(w);
    w_quoted(w, key, strlen(key));
    w_put(w, ":", 1);
    w->after_key = 1;
}

void mpcj_w_string_n(mpcj_writer *w, const char *s, size_t n)
{
    w_item(w);
    w_quoted(w, s, n);
}

void mpcj_w_string(mpcj_writer *w, const char *s) { mpcj_w_string_n(w, s, strlen(s)); }

void mpcj_w_number(mpcj_writer *w, double x)
{
    char buf[40];
    int n;
    w_item(w);
    if (!isfinite(x)) {
        w->error |= MPCJ_W_NOT_FINITE;
        return;
    }
    n = snprintf(buf, sizeof buf, "%.17g", x);
    if (n <= 0 || (size_t)n >= sizeof buf) {
        w->error |= MPCJ_W_OVERFLOW;
        return;
    }
    {
        /* A locale with ',' as decimal point must not leak into JSON. */
        int i;
        for (i = 0; i < n; i++)
            if (buf[i] == ',')
                buf[i] = '.';
    }
    w_put(w, buf, (size_t)n);
}

void mpcj_w_bool(mpcj_writer *w, int b)
{
    w_item(w);
    if (b) w_put(w, "true", 4);
    else w_put(w, "false", 5);
}

void mpcj_w_int(mpcj_writer *w, long x)
{
    char buf[32];
    int n;
    w_item(w);
    n = snprintf(buf, sizeof buf, "%ld", x);
    if (n <= 0 || (size_t)n >= sizeof buf) {
        w->error |= MPCJ_W_OVERFLOW;
        return;
    }
    w_put(w, buf, (size_t)n);
}

void mpcj_w_number_array(mpcj_writer *w, const double *x, size_t n)
{
    size_t i;
    mpcj_w_begin_array(w);
    for (i = 0; i < n; i++)
        mpcj_w_number(w, x[i]);
    mpcj_w_end_array(w);
}

int mpcj_w_finish(mpcj_writer *w)
{
    if (w->depth != 0 || w->after_key)
        w->error |= MPCJ_W_DEPTH;
    return w->error;
}
