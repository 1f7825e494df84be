/*
 * test_json.c - unit tests of the strict JSON pull parser and the writer.
 * Exit code 0 when every check passes.
 */
#define _POSIX_C_SOURCE 200809L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "json.h"

#include "check.h"

/* Parse text to the end; returns 1 if valid. Error text into err. */
static int parse_all(const char *text, size_t len, char *err, size_t errcap)
{
    mpcj_parser p;
    char sb[256];
    int guard = 0;
    mpcj_init(&p, text, len, sb, sizeof sb);
    for (;;) {
        mpcj_event e = mpcj_next(&p);
        if (e == MPCJ_END) {
            if (err && errcap)
                err[0] = '\0';
            return 1;
        }
        if (e == MPCJ_ERROR) {
            if (err)
                mpcj_error_text(&p, err, errcap);
            return 0;
        }
        if (++guard > 100000)
            return 0;
    }
}

static void expect_valid(const char *text)
{
    char err[160];
    int ok = parse_all(text, strlen(text), err, sizeof err);
    CHECK(ok, "expected valid: %s (got: %s)", text, err);
}

static void expect_error(const char *text, const char *message)
{
    char err[160];
    int ok = parse_all(text, strlen(text), err, sizeof err);
    CHECK(!ok, "expected invalid: %s", text);
    if (!ok && message)
        CHECK(strstr(err, message) != NULL, "for %s expected '%s', got '%s'", text, message, err);
}

static void test_grammar(void)
{
    expect_valid("0");
    expect_valid("-0");
    expect_valid("  [1, 2.5, -3e2, 4E+1, 5e-1, 0.0]  ");
    expect_valid("{\"a\": [true, false, null], \"b\": {\"c\": \"d\"}}");
    expect_valid("\"\"");
    expect_valid("[]");
    expect_valid("{}");
    expect_valid("\"\\u00e9\\ud83d\\ude00 \\\" \\\\ \\/ \\b\\f\\n\\r\\t\"");
    expect_valid("\"caf\xc3\xa9 \xe2\x82\xac \xf0\x9f\x98\x80\"");
    expect_valid("1e-400"); /* underflow to 0 is fine */

    expect_error("", "unexpected end of input at byte 0");
    expect_error("   ", "unexpected end of input");
    expect_error("[1, 2", "unexpected end of input");
    expect_error("{\"a\" 1}", "expected ':' at byte 5");
    expect_error("{\"a\": 1 \"b\": 2}", "expected ',' or '}' at byte 8");
    expect_error("[1 2]", "expected ',' or ']' at byte 3");
    expect_error("[1,]", "trailing comma before ']'");
    expect_error("{\"a\":1,}", "trailing comma before '}'");
    expect_error("{1: 2}", "expected a string key");
    expect_error("[1] x", "trailing characters after the JSON value at byte 4");
    expect_error("01", "leading zeros");
    expect_error("-01", "leading zeros");
    expect_error("+1", "'+' is not allowed");
    expect_error("NaN", "NaN and Infinity");
    expect_error("Infinity", "NaN and Infinity");
    expect_error("-Infinity", "NaN and Infinity");
    expect_error("0x10", "invalid number");
    expect_error("1.", "expected a digit after '.'");
    expect_error(".5", "invalid number");
    expect_error("1e", "exponent");
    expect_error("1e+", "exponent");
    expect_error("-", "invalid number");
    expect_error("1e999", "number out of range at byte 0");
    expect_error("[0, -1e400]", "number out of range at byte 4");
    expect_error("tru", "expected a value");
    expect_error("nul", "expected a value");
    expect_error("True", "expected a value");
    expect_error("'a'", "expected a value");
    expect_error("\"abc", "unterminated string");
    expect_error("\"a\tb\"", "control character");
    expect_error("\"\\x\"", "invalid escape");
    expect_error("\"\\u12\"", "invalid \\u escape");
    expect_error("\"\\ud800\"", "unpaired high surrogate");
    expect_error("\"\\ud800\\u0041\"", "unpaired high surrogate");
    expect_error("\"\\udc00\"", "unpaired low surrogate");
    expect_error("\"\xc3\"", "invalid UTF-8");
    expect_error("\"\xc0\xaf\"", "invalid UTF-8");         /* overlong */
    expect_error("\"\xed\xa0\x80\"", "invalid UTF-8");     /* encoded surrogate */
    expect_error("\"\xf4\x90\x80\x80\"", "invalid UTF-8"); /* > U+10FFFF */
    expect_error("\"\xff\"", "invalid UTF-8");
    expect_error("\xef\xbb\xbf{}", "expected a value");    /* BOM */
}

static void test_embedded_nul(void)
{
    /* A NUL inside the input, outside a string, is an error, not an end. */
    char err[160];
    static const char text[] = {'[', '1', '\0', ']'};
    static const char tail[] = {'[', '1', ']', '\0'};
    CHECK(!parse_all(text, sizeof text, err, sizeof err), "NUL inside input accepted");
    CHECK(!parse_all(tail, sizeof tail, err, sizeof err), "NUL after the value accepted");
    CHECK(strstr(err, "trailing characters") != NULL, "NUL tail message: %s", err);
}

static void test_depth(void)
{
    char buf[200];
    char err[160];
    int i;
    for (i = 0; i < 32; i++) buf[i] = '[';
    for (i = 0; i < 32; i++) buf[32 + i] = ']';
    CHECK(parse_all(buf, 64, err, sizeof err), "depth 32 rejected: %s", err);
    for (i = 0; i < 33; i++) buf[i] = '[';
    for (i = 0; i < 33; i++) buf[33 + i] = ']';
    CHECK(!parse_all(buf, 66, err, sizeof err), "depth 33 accepted");
    CHECK(strcmp(err, "nesting deeper than 32 at byte 32") == 0, "depth message: %s", err);
    /* very deep input must not recurse or crash */
    {
        size_t n = 1000000, k;
        char *deep = (char *)malloc(n);
        for (k = 0; k < n; k++) deep[k] = (k % 2) ? '[' : '{';
        CHECK(!parse_all(deep, n, err, sizeof err), "deep accepted");
        free(deep);
    }
}

static void test_values(void)
{
    mpcj_parser p;
    char sb[64];
    const char *t = "{\"k\\u00e9y\": [1.5, -2, 3e-3, 0.1, 1.7976931348623157e308], \"s\": \"a\\u0000b\"}";
    mpcj_event e;
    mpcj_init(&p, t, strlen(t), sb, sizeof sb);
    CHECK(mpcj_next(&p) == MPCJ_BEGIN_OBJECT, "begin object");
    CHECK(mpcj_next(&p) == MPCJ_KEY && p.str_len == 4 && memcmp(p.str, "k\xc3\xa9y", 4) == 0,
          "key decoded");
    CHECK(mpcj_next(&p) == MPCJ_BEGIN_ARRAY, "begin array");
    CHECK(mpcj_next(&p) == MPCJ_NUMBER && p.number == 1.5 && !p.number_is_integer, "1.5");
    CHECK(mpcj_next(&p) == MPCJ_NUMBER && p.number == -2.0 && p.number_is_integer, "-2");
    CHECK(mpcj_next(&p) == MPCJ_NUMBER && p.number == 3e-3, "3e-3");
    CHECK(mpcj_next(&p) == MPCJ_NUMBER && p.number == 0.1, "0.1 exact");
    CHECK(mpcj_next(&p) == MPCJ_NUMBER && p.number == 1.7976931348623157e308, "DBL_MAX");
    CHECK(mpcj_next(&p) == MPCJ_END_ARRAY, "end array");
    CHECK(mpcj_next(&p) == MPCJ_KEY && p.str_len == 1, "key s");
    e = mpcj_next(&p);
    CHECK(e == MPCJ_STRING && p.str_len == 3 && p.str[1] == '\0' && p.str[2] == 'b', "embedded NUL");
    CHECK(mpcj_next(&p) == MPCJ_END_OBJECT, "end object");
    CHECK(mpcj_next(&p) == MPCJ_END, "end");
    CHECK(mpcj_next(&p) == MPCJ_END, "end sticky");

    /* skip */
    t = "[{\"a\": [1, {\"b\": []}]}, 7]";
    mpcj_init(&p, t, strlen(t), sb, sizeof sb);
    CHECK(mpcj_next(&p) == MPCJ_BEGIN_ARRAY, "skip: begin");
    e = mpcj_next(&p);
    CHECK(mpcj_skip(&p, e) == MPCJ_END_OBJECT, "skip object");
    CHECK(mpcj_next(&p) == MPCJ_NUMBER && p.number == 7.0, "after skip");

    /* string longer than the scratch */
    {
        char small[4];
        t = "\"abcdef\"";
        mpcj_init(&p, t, strlen(t), small, sizeof small);
        CHECK(mpcj_next(&p) == MPCJ_ERROR, "long string rejected");
    }
}

static void test_writer(void)
{
    char buf[256];
    mpcj_writer w;
    double xs[3] = {0.1, -2.0, 1e300};
    mpcj_writer_init(&w, buf, sizeof buf);
    mpcj_w_begin_object(&w);
    mpcj_w_key(&w, "a");
    mpcj_w_number_array(&w, xs, 3);
    mpcj_w_key(&w, "s");
    mpcj_w_string(&w, "q\"\\\n\x01");
    mpcj_w_key(&w, "i");
    mpcj_w_int(&w, -42);
    mpcj_w_key(&w, "e");
    mpcj_w_begin_array(&w);
    mpcj_w_end_array(&w);
    mpcj_w_end_object(&w);
    CHECK(mpcj_w_finish(&w) == 0, "writer ok");
    CHECK(strcmp(buf, "{\"a\":[0.10000000000000001,-2,1.0000000000000001e+300],"
                      "\"s\":\"q\\\"\\\\\\n\\u0001\",\"i\":-42,\"e\":[]}") == 0,
          "writer output: %s", buf);
    /* the output parses back */
    {
        char err[160];
        CHECK(parse_all(buf, strlen(buf), err, sizeof err), "writer output parses: %s", err);
    }
    /* invalid UTF-8 is replaced, valid multi-byte text kept */
    mpcj_writer_init(&w, buf, sizeof buf);
    mpcj_w_string(&w, "a\xc3\xa9\xff\xf0\x9f\x98");
    CHECK(mpcj_w_finish(&w) == 0 && strcmp(buf, "\"a\xc3\xa9??\"") != 0, "utf8 writer");
    CHECK(strcmp(buf, "\"a\xc3\xa9????\"") == 0, "invalid UTF-8 replaced: %s", buf);
    /* non-finite refused */
    mpcj_writer_init(&w, buf, sizeof buf);
    mpcj_w_begin_array(&w);
    mpcj_w_number(&w, NAN);
    mpcj_w_end_array(&w);
    CHECK(mpcj_w_finish(&w) & MPCJ_W_NOT_FINITE, "NaN refused");
    CHECK(strstr(buf, "nan") == NULL && strstr(buf, "NaN") == NULL, "no NaN written: %s", buf);
    mpcj_writer_init(&w, buf, sizeof buf);
    mpcj_w_number(&w, -INFINITY);
    CHECK(mpcj_w_finish(&w) & MPCJ_W_NOT_FINITE, "Inf refused");
    /* overflow */
    mpcj_writer_init(&w, buf, 5);
    mpcj_w_string(&w, "abcdef");
    CHECK(mpcj_w_finish(&w) & MPCJ_W_OVERFLOW, "overflow flagged");
    CHECK(strlen(buf) < 5, "no write past cap");
    /* round trip of %.17g */
    {
        double v = 0.1 + 0.2, back;
        mpcj_parser p;
        char sb[8];
        mpcj_writer_init(&w, buf, sizeof buf);
        mpcj_w_number(&w, v);
        mpcj_init(&p, buf, w.len, sb, sizeof sb);
        CHECK(mpcj_next(&p) == MPCJ_NUMBER, "round trip parse");
        back = p.number;
        CHECK(back == v, "round trip exact: %s", buf);
    }
}

int main(void)
{
    test_grammar();
    test_embedded_nul();
    test_depth();
    test_values();
    test_writer();
    printf("test_json: %d checks, %d failures\n", checks, failures);
    return failures ? 1 : 0;
}
