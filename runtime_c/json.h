/*
 * json.h - a small strict JSON (RFC 8259) pull parser and writer.
 *
 * Parser: the caller owns all memory (the parser struct, the input, a
 * scratch buffer for decoded strings); nothing is allocated and nothing is
 * recursive. Each call of mpcj_next() returns the next event of the
 * document. Nesting is limited to MPCJ_MAX_DEPTH containers, numbers are
 * converted with strtod on a NUL-terminated copy of the validated token,
 * strings are checked for valid UTF-8 and valid escapes (\uXXXX surrogate
 * pairs included) and decoded into the scratch buffer.
 *
 * Writer: appends compact JSON to a caller buffer, inserting commas
 * itself; numbers are printed with "%.17g" and a non-finite number is an
 * error, never output.
 */
#ifndef MPC_JSON_H
#define MPC_JSON_H

#include "mpc_namespace.h" /* first: the prefixed names of the runtime's symbols */

#include <stddef.h>

#ifdef __cplusplus
extern "C" {
#endif

/* Deepest nesting of arrays and objects accepted (reader and writer). */
#define MPCJ_MAX_DEPTH 32
/* Longest number token accepted, in characters. */
#define MPCJ_MAX_NUMBER_LEN 320

/* What mpcj_next() found. */
typedef enum {
    MPCJ_ERROR = -1,        /* malformed input; see mpcj_error_text() */
    MPCJ_END = 0,           /* the document is complete (only whitespace followed) */
    MPCJ_NULL = 1,          /* the literal null */
    MPCJ_TRUE = 2,          /* the literal true */
    MPCJ_FALSE = 3,         /* the literal false */
    MPCJ_NUMBER = 4,        /* a number: value in parser.number */
    MPCJ_STRING = 5,        /* a string value: parser.str, parser.str_len */
    MPCJ_KEY = 6,           /* an object member name: parser.str, parser.str_len */
    MPCJ_BEGIN_OBJECT = 7,  /* '{' */
    MPCJ_END_OBJECT = 8,    /* '}' */
    MPCJ_BEGIN_ARRAY = 9,   /* '[' */
    MPCJ_END_ARRAY = 10     /* ']' */
} mpcj_event;

/* Parser state; fill with mpcj_init(), then call mpcj_next() repeatedly. */
typedef struct {
    const char *text;       /* the input (need not be NUL-terminated) */
    size_t len;             /* input length in bytes */
    size_t pos;             /* next byte to read */
    char *strbuf;           /* caller scratch for decoded strings (NUL-terminated) */
    size_t strcap;          /* size of strbuf in bytes, terminator included */
    const char *str;        /* last string or key, decoded (points into strbuf) */
    size_t str_len;         /* its length in bytes (may contain NUL from \u0000) */
    double number;          /* last number, always finite */
    int number_is_integer;  /* 1 if the last number had no fraction and no exponent */
    size_t token_pos;       /* byte offset where the last event's token starts */
    unsigned depth;         /* containers currently open */
    unsigned long kinds;    /* bit d set: container at depth d+1 is an object */
    int state;              /* internal: what may come next */
    const char *err;        /* static description of the first error, or NULL */
    size_t err_pos;         /* byte offset of the first error */
} mpcj_parser;

/* Prepare p to read text[0..len); strbuf/strcap hold decoded strings. */
void mpcj_init(mpcj_parser *p, const char *text, size_t len,
               char *strbuf, size_t strcap);

/* Read the next event. After MPCJ_ERROR or MPCJ_END it keeps returning that. */
mpcj_event mpcj_next(mpcj_parser *p);

/*
 * Skip the rest of a value whose first event was ev (a BEGIN_* skips to the
 * matching END_*; a scalar needs nothing). Returns MPCJ_ERROR on bad input.
 */
mpcj_event mpcj_skip(mpcj_parser *p, mpcj_event ev);

/* Mark the parse as failed at byte pos with a static message (for callers' own checks). */
void mpcj_fail(mpcj_parser *p, const char *message, size_t pos);

/* Write "<message> at byte <pos>" into buf (always NUL-terminated); returns buf. */
char *mpcj_error_text(const mpcj_parser *p, char *buf, size_t cap);

/* Writer state: compact JSON appended to buf. */
typedef struct {
    char *buf;              /* caller buffer */
    size_t cap;             /* its size in bytes */
    size_t len;             /* bytes written so far (kept NUL-terminated when room) */
    unsigned depth;         /* containers open */
    unsigned long has_item; /* bit d set: container at depth d already has an item */
    int after_key;          /* 1 right after a key: the value needs no comma */
    int error;              /* 0, or MPCJ_W_OVERFLOW / MPCJ_W_NOT_FINITE / MPCJ_W_DEPTH */
} mpcj_writer;

/* Writer error flags (sticky; the output is unusable once set). */
#define MPCJ_W_OVERFLOW 1   /* buffer too small */
#define MPCJ_W_NOT_FINITE 2 /* a NaN or Inf was offered */
#define MPCJ_W_DEPTH 4      /* nesting deeper than MPCJ_MAX_DEPTH or unbalanced */

/* Start writing into buf[0..cap). */
void mpcj_writer_init(mpcj_writer *w, char *buf, size_t cap);
/* '{' and '}' */
void mpcj_w_begin_object(mpcj_writer *w);
void mpcj_w_end_object(mpcj_writer *w);
/* '[' and ']' */
void mpcj_w_begin_array(mpcj_writer *w);
void mpcj_w_end_array(mpcj_writer *w);
/* A member name (NUL-terminated, escaped as needed) followed by ':'. */
void mpcj_w_key(mpcj_writer *w, const char *key);
/* A string value of n bytes (escaped as needed). */
void mpcj_w_string_n(mpcj_writer *w, const char *s, size_t n);
/* A NUL-terminated string value. */
void mpcj_w_string(mpcj_writer *w, const char *s);
/* A number printed with "%.17g"; NaN/Inf sets MPCJ_W_NOT_FINITE. */
void mpcj_w_number(mpcj_writer *w, double x);
/* An integer. */
void mpcj_w_int(mpcj_writer *w, long x);
/* Write true or false. */
void mpcj_w_bool(mpcj_writer *w, int b);
/* An array of n numbers. */
void mpcj_w_number_array(mpcj_writer *w, const double *x, size_t n);
/* Returns 0 when the output is complete and valid, else the error flags. */
int mpcj_w_finish(mpcj_writer *w);

#ifdef __cplusplus
}
#endif
#endif /* MPC_JSON_H */
