/*
 * test_protocol.c - unit tests of the UDP datagram codec and the JSON
 * request handling, against the fake solver, including the hex test
 * vectors of docs/PROTOCOL.md (read from the document itself).
 *
 * usage: test_protocol PATH/TO/PROTOCOL.md      run the tests
 *        test_protocol --print-vectors          print the vectors as markdown
 */
#define _POSIX_C_SOURCE 200809L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fake_solver.h"
#include "json.h"
#include "mpc_auth.h"
#include "mpc_protocol.h"
#include "mpc_session.h"

#include "check.h"

/* Everything a test needs: the fake solver, its view, protocol work memory. */
typedef struct {
    fake_solver solver;       /* the fake solver */
    mpc_solver_view view;     /* its view */
    double mem[64];           /* work memory */
    mpc_proto_work w;         /* protocol work */
} fixture;

static void fixture_init(fixture *f)
{
    fake_solver_init(&f->solver, &f->view);
    CHECK(mpc_proto_work_doubles(&f->view) <= 64, "work size");
    CHECK(mpc_proto_work_init(&f->w, &f->view, f->mem, 64) == MPC_OK, "work init");
}

/* ------------------------------------------------------------ vectors */

/* A named datagram built by the code under test. */
typedef struct {
    const char *name;         /* vector name in PROTOCOL.md */
    unsigned char bytes[512]; /* datagram */
    size_t len;               /* its length */
} vector;

#define N_VECTORS 7

/*
 * Build the vectors: requests with the encoders, replies by handling the
 * requests with a fresh fake solver (as the server would).
 */
static void build_vectors(vector *v)
{
    fixture f;
    const double p[3] = {1.0, -2.0, 0.5};
    const double z0[4] = {0.0, 0.0, 0.0, 0.0};
    const double q0 = 100.0;
    const double p_short[2] = {1.0, 2.0};
    unsigned char bad[16];

    fixture_init(&f);
    v[0].name = "ping";
    v[0].len = mpc_udp_encode_ping(v[0].bytes, sizeof v[0].bytes, 42);
    v[1].name = "pong";
    v[1].len = mpc_udp_handle(&f.w, v[0].bytes, v[0].len, v[1].bytes, sizeof v[1].bytes);
    v[2].name = "solve-request";
    v[2].len = mpc_udp_encode_solve_request(v[2].bytes, sizeof v[2].bytes, 7, p, 3, z0, 4, NULL,
                                            0, &q0);
    v[3].name = "solve-reply";
    v[3].len = mpc_udp_handle(&f.w, v[2].bytes, v[2].len, v[3].bytes, sizeof v[3].bytes);
    v[4].name = "solve-request-wrong-count";
    v[4].len = mpc_udp_encode_solve_request(v[4].bytes, sizeof v[4].bytes, 9, p_short, 2, NULL, 0,
                                            NULL, 0, NULL);
    v[5].name = "error-reply";
    v[5].len = mpc_udp_handle(&f.w, v[4].bytes, v[4].len, v[5].bytes, sizeof v[5].bytes);
    /* a ping with version 2 */
    memcpy(bad, v[0].bytes, 16);
    bad[4] = 2;
    bad[8] = 5;
    v[6].name = "error-reply-version";
    v[6].len = mpc_udp_handle(&f.w, bad, 16, v[6].bytes, sizeof v[6].bytes);
}

static void print_hex(const vector *v)
{
    size_t i;
    printf("<!-- vector: %s -->\n```text\n", v->name);
    for (i = 0; i < v->len; i++) {
        if (i % 16 == 0)
            printf("%04zx:", i);
        printf(" %02x", v->bytes[i]);
        if (i % 16 == 15 || i + 1 == v->len)
            printf("\n");
    }
    printf("```\n\n");
}

/* Find "<!-- vector: NAME -->" in doc and parse the hex of the fenced block after it. */
static int doc_vector(const char *doc, const char *name, unsigned char *out, size_t cap,
                      size_t *len)
{
    char tag[128];
    const char *s, *end;
    size_t n = 0;
    snprintf(tag, sizeof tag, "<!-- vector: %s -->", name);
    s = strstr(doc, tag);
    if (!s)
        return -1;
    s = strstr(s, "```");
    if (!s)
        return -1;
    s = strchr(s, '\n');
    if (!s)
        return -1;
    s++;
    end = strstr(s, "```");
    if (!end)
        return -1;
    while (s < end) {
        const char *eol = memchr(s, '\n', (size_t)(end - s));
        const char *colon;
        if (!eol)
            eol = end;
        colon = memchr(s, ':', (size_t)(eol - s));
        if (colon)
            s = colon + 1;
        while (s < eol) {
            unsigned int b;
            int used = 0;
            if (*s == ' ') {
                s++;
                continue;
            }
            if (sscanf(s, "%2x%n", &b, &used) != 1 || used != 2 || n >= cap)
                return -1;
            out[n++] = (unsigned char)b;
            s += 2;
        }
        s = eol + 1;
    }
    *len = n;
    return 0;
}

static char *read_file(const char *path)
{
    FILE *fp = fopen(path, "rb");
    long n;
    char *buf;
    if (!fp)
        return NULL;
    fseek(fp, 0, SEEK_END);
    n = ftell(fp);
    fseek(fp, 0, SEEK_SET);
    buf = (char *)malloc((size_t)n + 1);
    if (buf && fread(buf, 1, (size_t)n, fp) != (size_t)n) {
        free(buf);
        buf = NULL;
    }
    if (buf)
        buf[n] = '\0';
    fclose(fp);
    return buf;
}

/*
 * The authentication vectors of section 6: the trailer holds the documented client id, epoch
 * and counter, the plain part of the pong is the encoder's, and every tag is the one
 * mpc_hmac_sha256 computes (the vectors themselves are computed with Python's hmac).
 */
static void test_doc_auth_vectors(const char *doc)
{
    static const char *const names[2] = {"auth-ping", "auth-pong"};
    static const char *const json_names[2] = {"auth-json-ping", "auth-json-pong"};
    static const unsigned char trailer[24] = {8, 7, 6, 5, 4, 3, 2, 1, 0x88, 0x77, 0x66, 0x55,
                                              0x44, 0x33, 0x22, 0x11, 1, 0, 0, 0, 0, 0, 0, 0};
    unsigned char key[32], tag[32];
    int i;
    for (i = 0; i < 32; i++)
        key[i] = (unsigned char)i;
    for (i = 0; i < 2; i++) {
        unsigned char b[256], plain[256];
        size_t n = 0, m;
        fixture f;
        CHECK(doc_vector(doc, names[i], b, sizeof b, &n) == 0 && n >= 16 + MPC_UDP_TRAILER_SIZE,
              "vector %s missing", names[i]);
        if (n < 16 + MPC_UDP_TRAILER_SIZE)
            continue;
        CHECK(b[MPC_UDP_AUTH_BYTE] == 1, "%s: byte 12", names[i]);
        CHECK(memcmp(b + n - MPC_UDP_TRAILER_SIZE, trailer, sizeof trailer) == 0,
              "%s: client id, epoch, counter", names[i]);
        mpc_hmac_sha256(key, sizeof key, b, n - 32, tag);
        CHECK(memcmp(tag, b + n - 32, 32) == 0, "%s: the tag is HMAC-SHA256 of the rest", names[i]);
        fixture_init(&f);
        memcpy(plain, b, n - MPC_UDP_TRAILER_SIZE);
        plain[MPC_UDP_AUTH_BYTE] = 0;
        m = i == 0 ? mpc_udp_encode_ping(b, sizeof b, 42)
                   : mpc_udp_encode_pong(b, sizeof b, 42, &f.view);
        CHECK(m == n - MPC_UDP_TRAILER_SIZE && memcmp(b, plain, m) == 0, "%s: plain part",
              names[i]);
    }
    for (i = 0; i < 2; i++) {
        char tagname[64], text[512];
        const char *s, *e, *t;
        size_t n;
        unsigned char got[32];
        snprintf(tagname, sizeof tagname, "<!-- json-vector: %s -->", json_names[i]);
        s = strstr(doc, tagname);
        CHECK(s != NULL, "json vector %s missing", json_names[i]);
        if (!s || !(s = strstr(s, "```text\n")))
            continue;
        s += 8;
        e = strchr(s, '\n');
        n = e ? (size_t)(e - s) : 0;
        CHECK(n > 80 && n < sizeof text, "json vector %s length", json_names[i]);
        if (n <= 80 || n >= sizeof text)
            continue;
        memcpy(text, s, n);
        text[n] = '\0';
        t = strstr(text, "\"tag\":\"");
        CHECK(t != NULL && (size_t)(t - text) + 7 + 64 + 2 == n, "%s: tag last", json_names[i]);
        if (!t)
            continue;
        t += 7;
        CHECK(mpc_auth_from_hex(t, got, 32) == 0, "%s: tag digits", json_names[i]);
        memset(text + (t - text), '0', 64);
        mpc_hmac_sha256(key, sizeof key, text, n, tag);
        CHECK(memcmp(tag, got, 32) == 0, "%s: the tag is HMAC-SHA256 of the document",
              json_names[i]);
    }
}

/* ------------------------------------------------------------ layout */

/* One field of the codec's layout table (mpc_protocol.h). */
typedef struct {
    const char *name;     /* the table's name */
    const char *section;  /* section of PROTOCOL.md */
    const char *doc;      /* the field's first word there */
    int offset;           /* offset (reply trailer: from t; authentication trailer: from n) */
    int size;             /* size in bytes, 0: an array */
} layout_field;

#define LAYOUT_ENTRY(name, section, doc, offset, size) {#name, section, doc, offset, size},
static const layout_field layout[] = {MPC_UDP_LAYOUT(LAYOUT_ENTRY)};
#undef LAYOUT_ENTRY
#define N_LAYOUT (sizeof layout / sizeof layout[0])

/* The text of section sec ("3.2", "6") of the document: from its heading to the next one. */
static const char *doc_section(const char *doc, const char *sec, const char **end)
{
    char h[32];
    const char *s;
    snprintf(h, sizeof h, "\n### %s ", sec);
    s = strstr(doc, h);
    if (!s) {
        snprintf(h, sizeof h, "\n## %s. ", sec);
        s = strstr(doc, h);
    }
    if (!s)
        return NULL;
    s += strlen(h);
    *end = strstr(s, "\n#");
    if (!*end)
        *end = s + strlen(s);
    return s;
}

/* A layout table row of the document: its offset (plain, or from t) and size cells, the first
 * word of its field. 0, or -1 when the line is not such a row. */
typedef struct {
    int offset;       /* -1: not a number, nor t + a number */
    int size;         /* -1: not a plain number (an array) */
    char type[16];    /* the type cell */
    char word[40];    /* the field's first word */
} doc_row;

static int parse_row(const char *line, size_t n, doc_row *r)
{
    char cell[4][128];
    size_t c = 0, k = 0, i;
    if (n < 2 || line[0] != '|')
        return -1;
    memset(cell, 0, sizeof cell);
    for (i = 1; i < n && c < 4; i++) {
        if (line[i] == '|') {
            cell[c][k] = '\0';
            c++;
            k = 0;
        } else if (k + 1 < sizeof cell[0] && !(k == 0 && line[i] == ' ')) {
            cell[c][k++] = line[i];
        }
    }
    if (c < 4)
        return -1;
    for (c = 0; c < 4; c++) /* trailing spaces */
        for (k = strlen(cell[c]); k > 0 && cell[c][k - 1] == ' '; k--)
            cell[c][k - 1] = '\0';
    {
        int used = 0, v = 0;
        r->offset = -1;
        if (sscanf(cell[0], "%d%n", &v, &used) == 1 && cell[0][used] == '\0')
            r->offset = v;
        else if (strncmp(cell[0], "t = ", 4) == 0)
            r->offset = 0;
        else if (sscanf(cell[0], "t + %d%n", &v, &used) == 1 && cell[0][used] == '\0')
            r->offset = v;
        r->size = -1;
        if (sscanf(cell[1], "%d%n", &v, &used) == 1 && cell[1][used] == '\0')
            r->size = v;
    }
    for (k = 0; cell[2][k] && k + 1 < sizeof r->type; k++)
        r->type[k] = cell[2][k];
    r->type[k] = '\0';
    for (k = 0; cell[3][k] && cell[3][k] != ' ' && cell[3][k] != ':' && cell[3][k] != ',' &&
                cell[3][k] != '(' && k + 1 < sizeof r->word; k++)
        r->word[k] = cell[3][k];
    r->word[k] = '\0';
    return 0;
}

/*
 * The codec's one layout table against the layout tables of docs/PROTOCOL.md: every field of
 * the table is a row of its section at its offset with its size (an array: a size that the
 * counts give), and every row of those sections at a fixed offset is a field of the table.
 */
static void test_doc_layout(const char *doc)
{
    static const char *const sections[] = {"3.1", "3.2", "3.4", "3.5", "3.6", "6"};
    size_t i, q, found;
    for (i = 0; i < N_LAYOUT; i++) {
        const layout_field *f = &layout[i];
        const char *s, *end;
        found = 0;
        s = doc_section(doc, f->section, &end);
        CHECK(s != NULL, "%s: no section %s", f->name, f->section);
        while (s && s < end) {
            const char *eol = strchr(s, '\n');
            doc_row r;
            if (!eol || eol > end)
                eol = end;
            if (parse_row(s, (size_t)(eol - s), &r) == 0 && strcmp(r.word, f->doc) == 0 &&
                strcmp(r.type, "header") != 0) {
                found++;
                CHECK(r.offset == f->offset, "%s: offset %d in the code, %d in section %s",
                      f->name, f->offset, r.offset, f->section);
                CHECK(f->size == 0 ? r.size < 0 : r.size == f->size,
                      "%s: size %d in the code, %d in section %s", f->name, f->size, r.size,
                      f->section);
            }
            s = eol + 1;
        }
        CHECK(found == 1, "%s: %lu rows '%s' in section %s", f->name, (unsigned long)found,
              f->doc, f->section);
    }
    for (q = 0; q < sizeof sections / sizeof sections[0]; q++) {
        const char *end, *s = doc_section(doc, sections[q], &end);
        size_t rows = 0;
        while (s && s < end) {
            const char *eol = strchr(s, '\n');
            doc_row r;
            if (!eol || eol > end)
                eol = end;
            if (parse_row(s, (size_t)(eol - s), &r) == 0 && r.offset >= 0 &&
                strcmp(r.type, "header") != 0 && strcmp(r.type, "type") != 0) {
                rows++;
                found = 0;
                for (i = 0; i < N_LAYOUT; i++)
                    if (strcmp(layout[i].section, sections[q]) == 0 &&
                        strcmp(layout[i].doc, r.word) == 0 && layout[i].offset == r.offset)
                        found = 1;
                CHECK(found, "section %s: the row '%s' at %d is not in the codec's table",
                      sections[q], r.word, r.offset);
            }
            s = eol + 1;
        }
        CHECK(rows >= 4, "section %s: %lu layout rows", sections[q], (unsigned long)rows);
    }
    /* the fixed sizes are the table's */
    CHECK(MPC_UDP_SOLVE_FIXED == 40 && MPC_UDP_REPLY_FIXED == 88 && MPC_UDP_TRAILER_FIXED == 32 &&
              MPC_UDP_PONG_FIXED == 36 && MPC_UDP_ERROR_FIXED == 24 && MPC_UDP_TRAILER_SIZE == 56,
          "fixed sizes");
}

static void test_doc_vectors(const char *doc_path)
{
    vector v[N_VECTORS];
    char *doc = read_file(doc_path);
    int i;
    CHECK(doc != NULL, "cannot read %s", doc_path);
    if (!doc)
        return;
    build_vectors(v);
    for (i = 0; i < N_VECTORS; i++) {
        unsigned char b[512];
        size_t n = 0;
        int rc = doc_vector(doc, v[i].name, b, sizeof b, &n);
        CHECK(rc == 0, "vector %s missing or malformed in %s", v[i].name, doc_path);
        if (rc == 0) {
            CHECK(n == v[i].len && memcmp(b, v[i].bytes, n) == 0,
                  "vector %s in the document (%zu bytes) differs from the code (%zu bytes)",
                  v[i].name, n, v[i].len);
        }
    }
    test_doc_auth_vectors(doc);
    test_doc_layout(doc);
    free(doc);
}

/* ------------------------------------------------------------ codec */

static void test_vectors_decode(void)
{
    vector v[N_VECTORS];
    mpc_udp_header h;
    mpc_udp_pong pong;
    mpc_udp_solve_reply r;
    mpc_proto_error e;
    double z[4] = {0, 0, 0, 0}, y[1] = {0};
    build_vectors(v);

    CHECK(v[0].len == 16, "ping is 16 bytes");
    CHECK(mpc_udp_read_header(v[0].bytes, v[0].len, &h) == 0 && h.type == MPC_UDP_PING &&
              h.id == 42 && h.version == 1 && h.flags == 0, "ping header");
    CHECK(mpc_udp_decode_pong(v[1].bytes, v[1].len, &pong) == 0, "pong decodes");
    CHECK(pong.header.id == 42 && pong.np == 3 && pong.nz == 4 && pong.ny == 1 && pong.nu == 2 &&
              strcmp(pong.name, "fake") == 0, "pong fields");
    CHECK(v[2].len == 40 + 8 * 7, "solve request length");
    CHECK(mpc_udp_decode_solve_reply(v[3].bytes, v[3].len, &r, z, 4, y, 1) == 0, "reply decodes");
    CHECK(r.header.id == 7 && r.status == MPC_CONVERGED && r.num_outer_iterations == 1 &&
              r.num_inner_iterations == 3 && r.nz == 4 && r.ny == 1 && r.nu == 2, "reply ints");
    CHECK(z[0] == 1.0 && z[1] == -2.0 && z[2] == 0.5 && z[3] == -1.0, "reply solution");
    CHECK(r.stationarity == 0.0625 && r.complementarity == 0.125, "stationarity, complementarity");
    CHECK(r.ngroups == 1 && r.constraints_met == 1 && r.max_violation == 0.0 && r.group_violations[0] == 0.0,
          "reply trailer: %u groups, met %u", r.ngroups, r.constraints_met);
    CHECK(y[0] == 0.5 && r.cost == 6.25 && r.penalty == 100.0 && r.solve_time_ms == 0.25 &&
              r.last_problem_norm_fpr == 1e-6, "reply doubles");
    CHECK(mpc_udp_decode_error(v[5].bytes, v[5].len, &e) == 0, "error decodes");
    CHECK(e.id == 9 && e.code == MPC_CODE_PARAMETERS &&
              strcmp(e.message, "wrong number of parameters: provided 2, expected 3") == 0,
          "error fields: %d %s", e.code, e.message);
    CHECK(mpc_udp_decode_error(v[6].bytes, v[6].len, &e) == 0 && e.id == 5 &&
              e.code == MPC_CODE_UNSUPPORTED_VERSION, "version error");
    /* decoders refuse the wrong type or a wrong length */
    CHECK(mpc_udp_decode_error(v[3].bytes, v[3].len, &e) != 0, "reply is not an error");
    CHECK(mpc_udp_decode_solve_reply(v[3].bytes, v[3].len - 1, &r, z, 4, y, 1) != 0,
          "short reply refused");
}

/* Handle a datagram; expect an error reply with code and message fragment. */
static void expect_udp_error(fixture *f, const unsigned char *in, size_t len, int code,
                             uint32_t id, const char *fragment)
{
    unsigned char out[512];
    mpc_proto_error e;
    size_t n = mpc_udp_handle(&f->w, in, len, out, sizeof out);
    CHECK(n > 0, "reply produced");
    CHECK(mpc_udp_decode_error(out, n, &e) == 0, "error reply expected (fragment %s)", fragment);
    CHECK(e.code == code, "code %d expected, got %d (%s)", code, e.code, e.message);
    CHECK(e.id == id, "id %u expected, got %u", (unsigned)id, (unsigned)e.id);
    CHECK(strstr(e.message, fragment) != NULL, "message '%s' lacks '%s'", e.message, fragment);
}

static void put_f64_le(unsigned char *b, double x)
{
    unsigned char tmp[8];
    int i;
    memcpy(tmp, &x, 8);
    /* the test host may be either endianness: detect */
    {
        const unsigned int one = 1;
        unsigned char first;
        memcpy(&first, &one, 1);
        for (i = 0; i < 8; i++)
            b[i] = first ? tmp[i] : tmp[7 - i];
    }
}

static void test_udp_malformed(void)
{
    fixture f;
    unsigned char good[256], b[256];
    const double p[3] = {1, 2, 3};
    size_t n;
    unsigned char out[512];
    mpc_udp_solve_reply r;
    double z[4];
    long solves_before;

    fixture_init(&f);
    n = mpc_udp_encode_solve_request(good, sizeof good, 77, p, 3, NULL, 0, NULL, 0, NULL);
    CHECK(n == 64, "good request");

    expect_udp_error(&f, good, 0, 1000, 0, "shorter than the 16-byte header");
    expect_udp_error(&f, good, 3, 1000, 0, "shorter than the 16-byte header");
    expect_udp_error(&f, good, 11, 1000, 0, "shorter than the 16-byte header");
    expect_udp_error(&f, good, 12, 1000, 77, "shorter than the 16-byte header");
    memcpy(b, good, n);
    b[0] = 'X';
    expect_udp_error(&f, b, n, 1000, 0, "bad magic");
    memcpy(b, good, n);
    b[4] = 9;
    expect_udp_error(&f, b, n, 1001, 77, "unsupported protocol version 9");
    memcpy(b, good, n);
    b[5] = 0x33;
    expect_udp_error(&f, b, n, 1000, 77, "unknown message type 0x33");
    memcpy(b, good, n);
    b[6] = 0x10;
    expect_udp_error(&f, b, n, 1000, 77, "unknown flag bits");
    expect_udp_error(&f, good, n - 1, 1000, 77, "need 64");
    memcpy(b, good, n);
    b[n] = 0;
    expect_udp_error(&f, b, n + 1, 1000, 77, "need 64");
    expect_udp_error(&f, good, 39, 1000, 77, "shorter than its 40-byte fixed part");
    memcpy(b, good, n);
    b[16] = 0xff; b[17] = 0xff; b[18] = 0xff; b[19] = 0xff; /* np = 2^32-1: no overflow */
    expect_udp_error(&f, b, n, 1000, 77, "need");
    /* NaN / Inf, each field */
    memcpy(b, good, n);
    put_f64_le(b + 40 + 8, NAN);
    expect_udp_error(&f, b, n, 1800, 77, "parameter[1] (NaN)");
    memcpy(b, good, n);
    put_f64_le(b + 40 + 16, -INFINITY);
    expect_udp_error(&f, b, n, 1800, 77, "parameter[2] (Inf)");
    {
        const double z0[4] = {0, 0, INFINITY, 0}, y0[1] = {NAN}, q0 = 1.0, qnan = NAN, qneg = -1.0;
        const double z0ok[4] = {0, 0, 0, 0};
        n = mpc_udp_encode_solve_request(b, sizeof b, 78, p, 3, z0, 4, NULL, 0, NULL);
        expect_udp_error(&f, b, n, 1800, 78, "initial_guess[2]");
        n = mpc_udp_encode_solve_request(b, sizeof b, 79, p, 3, z0ok, 4, y0, 1, &q0);
        expect_udp_error(&f, b, n, 1800, 79, "initial_lagrange_multipliers[0]");
        n = mpc_udp_encode_solve_request(b, sizeof b, 80, p, 3, NULL, 0, NULL, 0, &qnan);
        expect_udp_error(&f, b, n, 1800, 80, "initial_penalty");
        n = mpc_udp_encode_solve_request(b, sizeof b, 81, p, 3, NULL, 0, NULL, 0, &qneg);
        expect_udp_error(&f, b, n, 1000, 81, "must be positive");
        n = mpc_udp_encode_solve_request(b, sizeof b, 82, p, 3, z0ok, 3, NULL, 0, NULL);
        expect_udp_error(&f, b, n, 1600, 82, "provided 3, expected 4");
        n = mpc_udp_encode_solve_request(b, sizeof b, 83, p, 3, NULL, 0, z0ok, 2, NULL);
        expect_udp_error(&f, b, n, 1700, 83, "provided 2, expected 1");
        n = mpc_udp_encode_solve_request(b, sizeof b, 84, z0ok, 4, NULL, 0, NULL, 0, NULL);
        expect_udp_error(&f, b, n, 3003, 84, "provided 4, expected 3");
    }
    /* counts without flags */
    n = mpc_udp_encode_solve_request(b, sizeof b, 85, p, 3, p, 3, NULL, 0, NULL);
    b[6] = 0;
    expect_udp_error(&f, b, n, 1000, 85, "without the initial-guess flag");
    /* solver failure and non-finite solution become 2000 */
    {
        const double pf[3] = {999, 0, 0}, pn[3] = {777, 0, 0};
        n = mpc_udp_encode_solve_request(b, sizeof b, 86, pf, 3, NULL, 0, NULL, 0, NULL);
        expect_udp_error(&f, b, n, 2000, 86, "problem solution failed");
        n = mpc_udp_encode_solve_request(b, sizeof b, 87, pn, 3, NULL, 0, NULL, 0, NULL);
        expect_udp_error(&f, b, n, 2000, 87, "non-finite solution[2]");
    }
    /* none of the rejected requests reached the solver */
    CHECK(f.solver.solves == 0, "rejected requests solved: %ld", f.solver.solves);
    /* a good request still works and uses the warm start (zeros) */
    solves_before = f.solver.solves;
    n = mpc_udp_handle(&f.w, good, 64, out, sizeof out);
    CHECK(mpc_udp_decode_solve_reply(out, n, &r, z, 4, NULL, 0) == 0 && r.header.id == 77,
          "good request after bad ones");
    CHECK(z[0] == 1 && z[1] == 2 && z[2] == 3 && z[3] == 3 && r.cost == 23.0, "good solution");
    CHECK(f.solver.solves == solves_before + 1, "one solve");
    /* warm start: the same request again costs 0 */
    n = mpc_udp_handle(&f.w, good, 64, out, sizeof out);
    CHECK(mpc_udp_decode_solve_reply(out, n, &r, z, 4, NULL, 0) == 0 && r.cost == 0.0,
          "warm start from the previous solution");
}

static void test_encoders_limits(void)
{
    unsigned char b[64];
    const double p[3] = {1, 2, 3};
    CHECK(mpc_udp_encode_ping(b, 15, 1) == 0, "ping cap");
    CHECK(mpc_udp_encode_solve_request(b, 63, 1, p, 3, NULL, 0, NULL, 0, NULL) == 0, "solve cap");
    CHECK(mpc_udp_encode_solve_request(b, 64, 1, p, 3, NULL, 0, NULL, 0, NULL) == 64, "solve fits");
    CHECK(mpc_udp_encode_error(b, 23, 1, 1000, "") == 0, "error cap");
    CHECK(mpc_udp_encode_error(b, 64, 1, 1000, "0123456789012345678901234567890123456789xx") == 0,
          "error text cap");
}

/* ------------------------------------------------------------ JSON requests */

static void json_expect(fixture *f, const char *req, int code, const char *fragment)
{
    char out[4096];
    size_t n = 0;
    mpc_action a = mpc_json_handle(&f->w, req, strlen(req), 1, out, sizeof out, &n);
    char want[64];
    CHECK(a == MPC_ACTION_REPLY && n > 0 && n < sizeof out, "reply for %s", req);
    out[n < sizeof out ? n : sizeof out - 1] = '\0';
    if (code) {
        snprintf(want, sizeof want, "{\"type\":\"Error\",\"code\":%d,", code);
        CHECK(strncmp(out, want, strlen(want)) == 0, "for %s expected code %d, got %s", req, code,
              out);
    }
    CHECK(strstr(out, fragment) != NULL, "for %s expected '%s', got %s", req, fragment, out);
}

static void test_json_requests(void)
{
    fixture f;
    char out[4096];
    size_t n;
    fixture_init(&f);

    json_expect(&f, "{\"Ping\": 17}", 0, "{\"Pong\":17}");
    json_expect(&f, " {\"Ping\":-3} ", 0, "{\"Pong\":-3}");
    json_expect(&f, "{\"Ping\": 1.5}", 1000, "Ping expects a 32-bit integer");
    json_expect(&f, "{\"Ping\": 4294967296}", 1000, "Ping expects a 32-bit integer");
    json_expect(&f, "{\"Run\": {\"parameter\": [1, 2, 3]}}", 0,
                "{\"exit_status\":\"Converged\",\"num_outer_iterations\":1,"
                "\"num_inner_iterations\":2,\"last_problem_norm_fpr\":9.9999999999999995e-07,"
                "\"delta_y_norm_over_c\":0,\"f2_norm\":0,\"solve_time_ms\":0.25,\"penalty\":10,"
                "\"solution\":[1,2,3,3],\"lagrange_multipliers\":[0.5],\"cost\":23,"
                "\"max_violation\":0,\"group_violations\":{\"box\":0},\"constraints_met\":true,"
                "\"stationarity\":0.0625,\"complementarity\":0.125}");
    json_expect(&f, "{\"Run\": {\"parameter\": [1, 200, 3], \"initial_guess\": [1, 2, 3, 3],"
                    " \"initial_lagrange_multipliers\": [2], \"initial_penalty\": 50}}",
                0, "\"exit_status\":\"NotConvergedIterations\"");
    json_expect(&f, "{\"Run\": {\"parameter\": [1, 2, 3], \"initial_guess\": null,"
                    " \"initial_lagrange_multipliers\": null, \"initial_penalty\": null}}",
                0, "\"penalty\":10");
    /* errors, each with its code */
    json_expect(&f, "{\"Run\": {\"parameter\": [1, 2]}}", 3003,
                "wrong number of parameters: provided 2, expected 3");
    json_expect(&f, "{\"Run\": {\"parameter\": [1, 2, 3], \"initial_guess\": [1, 2, 3]}}", 1600,
                "initial guess has incompatible dimensions: provided 3, expected 4");
    json_expect(&f, "{\"Run\": {\"parameter\": [1, 2, 3], \"initial_lagrange_multipliers\": []}}",
                1700, "provided 0, expected 1");
    json_expect(&f, "{\"Run\": {\"parameter\": [1, 2], \"initial_guess\": [1]}}", 1600,
                "provided 1, expected 4");
    json_expect(&f, "{\"Run\": {\"parameter\": [1, 2, 3]", 1000, "unexpected end of input at byte 31");
    json_expect(&f, "{\"Run\": {\"parameter\": [1, 2, 3]} x", 1000,
                "invalid request: expected ',' or '}' at byte 33");
    json_expect(&f, "{\"Run\": {\"parameter\": [1, \"2\", 3]}}", 1000, "parameter[1] must be a number");
    json_expect(&f, "{\"Run\": {\"parameter\": [1, 2, 1e400]}}", 1000,
                "number out of range at byte 29 (in parameter[2])");
    json_expect(&f, "{\"Run\": {\"parameter\": [1, 2, NaN]}}", 1000, "NaN and Infinity");
    json_expect(&f, "{\"Run\": {\"parameter\": null}}", 1000, "parameter must be an array of numbers");
    json_expect(&f, "{\"Run\": {}}", 1000, "missing field 'parameter'");
    json_expect(&f, "{\"Run\": {\"parameter\": [1,2,3], \"parameter\": [1,2,3]}}", 1000,
                "duplicate field 'parameter'");
    json_expect(&f, "{\"Run\": {\"parameter\": [1,2,3], \"initial_y\": [1]}}", 1000,
                "unknown field 'initial_y'");
    json_expect(&f, "{\"Run\": {\"parameter\": [1,2,3], \"initial_penalty\": 0}}", 1000,
                "initial_penalty must be positive");
    json_expect(&f, "{\"Run\": {\"parameter\": [1,2,3], \"initial_penalty\": \"x\"}}", 1000,
                "initial_penalty must be a number or null");
    json_expect(&f, "{\"Walk\": 1}", 1000, "unknown variant 'Walk'");
    json_expect(&f, "{\"Ping\": 1, \"Ping\": 2}", 1000, "exactly one of Run, Ping or Kill");
    json_expect(&f, "{}", 1000, "empty object");
    json_expect(&f, "[1]", 1000, "expected an object");
    json_expect(&f, "", 1000, "unexpected end of input at byte 0");
    json_expect(&f, "{\"Run\": {\"parameter\": [999, 0, 0]}}", 2000, "problem solution failed");
    json_expect(&f, "{\"Run\": {\"parameter\": [777, 0, 0]}}", 2000, "non-finite solution[2]");
    /* a rejected request does not touch the warm start: the last good solution was [1,2,3,3] */
    json_expect(&f, "{\"Run\": {\"parameter\": [5, 5], \"initial_guess\": [9, 9, 9, 9]}}", 3003,
                "wrong number of parameters");
    json_expect(&f, "{\"Run\": {\"parameter\": [1, 2, 3]}}", 0, "\"cost\":0,");
    /* a parameter outside its block's range: error 3004 naming the entry, nothing solved */
    json_expect(&f, "{\"Run\": {\"parameter\": [1, 2, 555]}}", 3004,
                "parameter[2] (a[2]) = 555 is outside the range its block declares");
    /* long multi-byte names are cut on a character boundary: the reply stays valid UTF-8 */
    {
        int d;
        for (d = 30; d < 40; d++) {
            char req[160];
            mpcj_parser jp;
            char sb[256];
            mpcj_event e;
            int guard = 0;
            snprintf(req, sizeof req, "{\"Run\": {\"%.*s\\ud83d\\ude00\xc3\xa9\": 1}}", d,
                     "DDDDDDDDDDDDDDDDDDDDDDDDDDDDDDDDDDDDDDDDDDDDDD");
            mpc_json_handle(&f.w, req, strlen(req), 1, out, sizeof out, &n);
            mpcj_init(&jp, out, n, sb, sizeof sb);
            do {
                e = mpcj_next(&jp);
            } while (e != MPCJ_END && e != MPCJ_ERROR && ++guard < 1000);
            CHECK(e == MPCJ_END, "reply is not valid JSON/UTF-8: %.*s", (int)n, out);
            CHECK(strstr(out, "unknown field 'DDDD") != NULL, "unknown field reply: %.*s", (int)n,
                  out);
        }
    }
    /* Kill */
    {
        mpc_action a = mpc_json_handle(&f.w, "{\"Kill\": 1}", 11, 1, out, sizeof out, &n);
        CHECK(a == MPC_ACTION_KILL && n == 0, "kill allowed");
        a = mpc_json_handle(&f.w, "{\"Kill\": 1}", 11, 0, out, sizeof out, &n);
        CHECK(a == MPC_ACTION_REPLY && n > 0, "kill refused");
        out[n] = '\0';
        CHECK(strstr(out, "Kill is disabled") != NULL, "kill refused message: %s", out);
    }
    /* a too-small output buffer gives 0 bytes, never a partial reply */
    CHECK(mpc_json_write_error(out, 10, 1000, "x") == 0, "error cap");
    CHECK(mpc_json_reply_capacity(&f.view) >= 1024, "reply capacity");
}

/* Parse {"Ping":1,...auth members...} with this counter token; 0 or the error code. */
static int auth_parse(fixture *f, const char *counter, uint64_t *got)
{
    char req[256];
    snprintf(req, sizeof req, "{\"Ping\":1,\"client\":\"0102030405060708\",\"epoch\":"
             "\"00000000000000ff\",\"counter\":%s,\"tag\":\"%064d\"}", counter, 0);
    if (mpc_json_parse_request(&f->w, req, strlen(req)) != 0)
        return f->w.err.code;
    *got = f->w.req.counter;
    return 0;
}

/* The yield of a parse: counts its calls in the int its context points to. */
static void count_yield(void *ctx)
{
    (*(int *)ctx)++;
}

/* A long request hands the loop back every MPC_PROTO_YIELD_VALUES numbers while it is parsed. */
static void test_json_yield(void)
{
    static char req[32768];
    fixture f;
    size_t n = 0;
    int i, yields = 0;
    fixture_init(&f);
    n += (size_t)snprintf(req + n, sizeof req - n, "{\"Run\":{\"parameter\":[");
    for (i = 0; i < 5000; i++)
        n += (size_t)snprintf(req + n, sizeof req - n, "%s1", i ? "," : "");
    n += (size_t)snprintf(req + n, sizeof req - n, "]}}");
    f.w.yield = count_yield;
    f.w.yield_ctx = &yields;
    CHECK(mpc_json_parse_request(&f.w, req, n) == -1 && f.w.err.code == MPC_CODE_PARAMETERS,
          "5000 parameters: %s", f.w.err.message);
    CHECK(yields == 5000 / MPC_PROTO_YIELD_VALUES, "%d yields for 5000 numbers", yields);
    f.w.yield = NULL;
}

/* JSON counters are integers read from their digits, 1 to 2^53; client id and epoch in hex. */
static void test_json_auth_fields(void)
{
    fixture f;
    uint64_t c = 0;
    fixture_init(&f);
    CHECK(auth_parse(&f, "9007199254740992", &c) == 0 && c == 9007199254740992ULL, "2^53");
    CHECK(f.w.req.has_tag && f.w.req.client == 0x0102030405060708ULL && f.w.req.epoch == 0xff,
          "client id and epoch");
    CHECK(auth_parse(&f, "9007199254740991", &c) == 0 && c == 9007199254740991ULL, "2^53 - 1");
    CHECK(auth_parse(&f, "9007199254740993", &c) == MPC_CODE_INVALID_REQUEST, "2^53 + 1 refused");
    CHECK(strstr(f.w.err.message, "from 1 to 2^53") != NULL, "message: %s", f.w.err.message);
    CHECK(auth_parse(&f, "18446744073709551615", &c) == MPC_CODE_INVALID_REQUEST, "2^64 - 1");
    CHECK(auth_parse(&f, "0", &c) == MPC_CODE_INVALID_REQUEST, "0 refused");
    CHECK(auth_parse(&f, "1.0", &c) == MPC_CODE_INVALID_REQUEST, "1.0 refused");
    CHECK(auth_parse(&f, "1e3", &c) == MPC_CODE_INVALID_REQUEST, "1e3 refused");
    CHECK(auth_parse(&f, "-1", &c) == MPC_CODE_INVALID_REQUEST, "-1 refused");
    CHECK(auth_parse(&f, "1", &c) == 0 && c == 1, "1");
    json_expect(&f, "{\"Ping\":1,\"counter\":1,\"tag\":\"" "0000000000000000000000000000000000"
                "000000000000000000000000000000\"}", 1000, "go together");
    json_expect(&f, "{\"Ping\":1,\"client\":\"01\",\"epoch\":\"00000000000000ff\",\"counter\":1,"
                "\"tag\":\"0000000000000000000000000000000000000000000000000000000000000000\"}", 1000,
                "client must be a string of 16 lowercase hex digits");
}

int main(int argc, char **argv)
{
    if (argc > 1 && strcmp(argv[1], "--print-vectors") == 0) {
        vector v[N_VECTORS];
        int i;
        build_vectors(v);
        for (i = 0; i < N_VECTORS; i++)
            print_hex(&v[i]);
        return 0;
    }
    test_vectors_decode();
    test_udp_malformed();
    test_encoders_limits();
    test_json_requests();
    test_json_auth_fields();
    test_json_yield();
    if (argc > 1)
        test_doc_vectors(argv[1]);
    else
        fprintf(stderr, "test_protocol: no PROTOCOL.md given, document vectors not checked\n");
    printf("test_protocol: %d checks, %d failures\n", checks, failures);
    return (failures || argc < 2) ? 1 : 0;
}
