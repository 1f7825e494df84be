/*
 * mpc_auth.c - SHA-256, HMAC-SHA256, constant-time comparison and key
 * files (see mpc_auth.h). Tested against the NIST SHA-256 examples and the
 * RFC 4231 HMAC vectors in tests/c/test_auth.c.
 */
#define _POSIX_C_SOURCE 200809L
#include "mpc_auth.h"

#include <errno.h>
#include <stdio.h>
#include <string.h>
#include <sys/stat.h>

static const uint32_t K256[64] = {
    0x428a2f98u, 0x71374491u, 0xb5c0fbcfu, 0xe9b5dba5u, 0x3956c25bu, 0x59f111f1u, 0x923f82a4u,
    0xab1c5ed5u, 0xd807aa98u, 0x12835b01u, 0x243185beu, 0x550c7dc3u, 0x72be5d74u, 0x80deb1feu,
    0x9bdc06a7u, 0xc19bf174u, 0xe49b69c1u, 0xefbe4786u, 0x0fc19dc6u, 0x240ca1ccu, 0x2de92c6fu,
    0x4a7484aau, 0x5cb0a9dcu, 0x76f988dau, 0x983e5152u, 0xa831c66du, 0xb00327c8u, 0xbf597fc7u,
    0xc6e00bf3u, 0xd5a79147u, 0x06ca6351u, 0x14292967u, 0x27b70a85u, 0x2e1b2138u, 0x4d2c6dfcu,
    0x53380d13u, 0x650a7354u, 0x766a0abbu, 0x81c2c92eu, 0x92722c85u, 0xa2bfe8a1u, 0xa81a664bu,
    0xc24b8b70u, 0xc76c51a3u, 0xd192e819u, 0xd6990624u, 0xf40e3585u, 0x106aa070u, 0x19a4c116u,
    0x1e376c08u, 0x2748774cu, 0x34b0bcb5u, 0x391c0cb3u, 0x4ed8aa4au, 0x5b9cca4fu, 0x682e6ff3u,
    0x748f82eeu, 0x78a5636fu, 0x84c87814u, 0x8cc70208u, 0x90befffau, 0xa4506cebu, 0xbef9a3f7u,
    0xc67178f2u};

static uint32_t rotr(uint32_t x, unsigned n) { return (x >> n) | (x << (32u - n)); }

static void compress(uint32_t h[8], const unsigned char *b)
{
    uint32_t w[64], a, bb, c, d, e, f, g, hh;
    int i;
    for (i = 0; i < 16; i++)
        w[i] = ((uint32_t)b[4 * i] << 24) | ((uint32_t)b[4 * i + 1] << 16) |
               ((uint32_t)b[4 * i + 2] << 8) | (uint32_t)b[4 * i + 3];
    for (i = 16; i < 64; i++) {
        uint32_t s0 = rotr(w[i - 15], 7) ^ rotr(w[i - 15], 18) ^ (w[i - 15] >> 3);
        uint32_t s1 = rotr(w[i - 2], 17) ^ rotr(w[i - 2], 19) ^ (w[i - 2] >> 10);
        w[i] = w[i - 16] + s0 + w[i - 7] + s1;
    }
    a = h[0]; bb = h[1]; c = h[2]; d = h[3]; e = h[4]; f = h[5]; g = h[6]; hh = h[7];
    for (i = 0; i < 64; i++) {
        uint32_t t1 = hh + (rotr(e, 6) ^ rotr(e, 11) ^ rotr(e, 25)) + ((e & f) ^ (~e & g)) +
                      K256[i] + w[i];
        uint32_t t2 = (rotr(a, 2) ^ rotr(a, 13) ^ rotr(a, 22)) + ((a & bb) ^ (a & c) ^ (bb & c));
        hh = g; g = f; f = e; e = d + t1; d = c; c = bb; bb = a; a = t1 + t2;
    }
    h[0] += a; h[1] += bb; h[2] += c; h[3] += d; h[4] += e; h[5] += f; h[6] += g; h[7] += hh;
}

void mpc_sha256_init(mpc_sha256_ctx *c)
{
    static const uint32_t iv[8] = {0x6a09e667u, 0xbb67ae85u, 0x3c6ef372u, 0xa54ff53au,
                                   0x510e527fu, 0x9b05688cu, 0x1f83d9abu, 0x5be0cd19u};
    memcpy(c->h, iv, sizeof iv);
    c->length = 0;
    c->used = 0;
}

void mpc_sha256_update(mpc_sha256_ctx *c, const void *data, size_t n)
{
    const unsigned char *p = (const unsigned char *)data;
    c->length += n;
    if (c->used > 0) {
        size_t take = MPC_SHA256_BLOCK - c->used;
        if (take > n)
            take = n;
        memcpy(c->block + c->used, p, take);
        c->used += take;
        p += take;
        n -= take;
        if (c->used < MPC_SHA256_BLOCK)
            return;
        compress(c->h, c->block);
        c->used = 0;
    }
    while (n >= MPC_SHA256_BLOCK) {
        compress(c->h, p);
        p += MPC_SHA256_BLOCK;
        n -= MPC_SHA256_BLOCK;
    }
    if (n > 0) {
        memcpy(c->block, p, n);
        c->used = n;
    }
}

void mpc_sha256_final(mpc_sha256_ctx *c, unsigned char out[MPC_SHA256_SIZE])
{
    uint64_t bits = c->length * 8u;
    int i;
    c->block[c->used++] = 0x80;
    if (c->used > MPC_SHA256_BLOCK - 8) {
        memset(c->block + c->used, 0, MPC_SHA256_BLOCK - c->used);
        compress(c->h, c->block);
        c->used = 0;
    }
    memset(c->block + c->used, 0, MPC_SHA256_BLOCK - 8 - c->used);
    for (i = 0; i < 8; i++)
        c->block[MPC_SHA256_BLOCK - 1 - i] = (unsigned char)(bits >> (8 * i));
    compress(c->h, c->block);
    for (i = 0; i < 8; i++) {
        out[4 * i] = (unsigned char)(c->h[i] >> 24);
        out[4 * i + 1] = (unsigned char)(c->h[i] >> 16);
        out[4 * i + 2] = (unsigned char)(c->h[i] >> 8);
        out[4 * i + 3] = (unsigned char)c->h[i];
    }
    memset(c, 0, sizeof *c);
}

void mpc_sha256(const void *data, size_t n, unsigned char out[MPC_SHA256_SIZE])
{
    mpc_sha256_ctx c;
    mpc_sha256_init(&c);
    mpc_sha256_update(&c, data, n);
    mpc_sha256_final(&c, out);
}

void mpc_hmac_init(mpc_hmac_ctx *c, const unsigned char *key, size_t key_len)
{
    unsigned char k[MPC_SHA256_BLOCK], ipad[MPC_SHA256_BLOCK];
    int i;
    memset(k, 0, sizeof k);
    if (key_len > MPC_SHA256_BLOCK)
        mpc_sha256(key, key_len, k);
    else if (key_len > 0)
        memcpy(k, key, key_len);
    for (i = 0; i < MPC_SHA256_BLOCK; i++) {
        ipad[i] = (unsigned char)(k[i] ^ 0x36);
        c->opad[i] = (unsigned char)(k[i] ^ 0x5c);
    }
    mpc_sha256_init(&c->inner);
    mpc_sha256_update(&c->inner, ipad, sizeof ipad);
    memset(k, 0, sizeof k);
    memset(ipad, 0, sizeof ipad);
}

void mpc_hmac_update(mpc_hmac_ctx *c, const void *data, size_t n)
{
    mpc_sha256_update(&c->inner, data, n);
}

void mpc_hmac_final(mpc_hmac_ctx *c, unsigned char out[MPC_AUTH_TAG_SIZE])
{
    unsigned char ih[MPC_SHA256_SIZE];
    mpc_sha256_ctx outer;
    mpc_sha256_final(&c->inner, ih);
    mpc_sha256_init(&outer);
    mpc_sha256_update(&outer, c->opad, sizeof c->opad);
    mpc_sha256_update(&outer, ih, sizeof ih);
    mpc_sha256_final(&outer, out);
    memset(c, 0, sizeof *c);
}

void mpc_hmac_sha256(const unsigned char *key, size_t key_len, const void *data, size_t n,
                     unsigned char out[MPC_AUTH_TAG_SIZE])
{
    mpc_hmac_ctx c;
    mpc_hmac_init(&c, key, key_len);
    mpc_hmac_update(&c, data, n);
    mpc_hmac_final(&c, out);
}

int mpc_auth_equal(const unsigned char *a, const unsigned char *b, size_t n)
{
    volatile unsigned char diff = 0;
    size_t i;
    for (i = 0; i < n; i++)
        diff = (unsigned char)(diff | (a[i] ^ b[i]));
    return diff == 0;
}

static int hex_value(char ch)
{
    if (ch >= '0' && ch <= '9')
        return ch - '0';
    if (ch >= 'a' && ch <= 'f')
        return ch - 'a' + 10;
    if (ch >= 'A' && ch <= 'F')
        return ch - 'A' + 10;
    return -1;
}

int mpc_auth_from_hex(const char *hex, unsigned char *out, size_t n)
{
    size_t i;
    for (i = 0; i < 2 * n; i++)
        if (hex_value(hex[i]) < 0)
            return -1;
    for (i = 0; i < n; i++)
        out[i] = (unsigned char)(hex_value(hex[2 * i]) * 16 + hex_value(hex[2 * i + 1]));
    return 0;
}

void mpc_auth_to_hex(const unsigned char *in, size_t n, char *hex)
{
    static const char digits[] = "0123456789abcdef";
    size_t i;
    for (i = 0; i < n; i++) {
        hex[2 * i] = digits[in[i] >> 4];
        hex[2 * i + 1] = digits[in[i] & 15];
    }
}

static int is_space(int ch)
{
    return ch == ' ' || ch == '\t' || ch == '\n' || ch == '\r' || ch == '\v' || ch == '\f';
}

int mpc_auth_weak_key(const unsigned char key[MPC_AUTH_KEY_SIZE])
{
    unsigned char seen[256];
    int i, distinct = 0;
    memset(seen, 0, sizeof seen);
    for (i = 0; i < MPC_AUTH_KEY_SIZE; i++) {
        if (!seen[key[i]])
            distinct++;
        seen[key[i]] = 1;
    }
    /* or a pattern repeated: its two halves equal */
    return distinct < MPC_AUTH_MIN_DISTINCT ||
           memcmp(key, key + MPC_AUTH_KEY_SIZE / 2, MPC_AUTH_KEY_SIZE / 2) == 0;
}

int mpc_auth_read_key_file(const char *path, unsigned char key[MPC_AUTH_KEY_SIZE], char *why,
                           size_t cap)
{
    char text[MPC_AUTH_KEY_FILE_MAX];
    unsigned char k[MPC_AUTH_KEY_SIZE];
    size_t n, a = 0, b;
    struct stat st;
    FILE *f;
    if (!path || !*path) {
        snprintf(why, cap, "no key file given");
        return -1;
    }
    f = fopen(path, "rb");
    if (!f) {
        snprintf(why, cap, "cannot open key file '%s': %s", path, strerror(errno));
        return -1;
    }
    if (fstat(fileno(f), &st) != 0) {
        snprintf(why, cap, "cannot read key file '%s': %s", path, strerror(errno));
        fclose(f);
        return -1;
    }
    if (st.st_mode & (S_IWGRP | S_IWOTH)) {
        snprintf(why, cap, "key file '%s' is writable by %s (mode %03o): anyone who can change "
                 "it can replace the key; make it the owner's only (chmod 600)", path,
                 (st.st_mode & S_IWOTH) ? "others" : "its group",
                 (unsigned)(st.st_mode & 0777));
        fclose(f);
        return -1;
    }
    n = fread(text, 1, sizeof text, f);
    fclose(f);
    if (n == sizeof text) {
        snprintf(why, cap, "key file '%s' is too long: it must hold 64 hex digits", path);
        memset(text, 0, sizeof text);
        return -1;
    }
    b = n;
    while (a < b && is_space((unsigned char)text[a]))
        a++;
    while (b > a && is_space((unsigned char)text[b - 1]))
        b--;
    if (b - a != 2 * MPC_AUTH_KEY_SIZE) {
        snprintf(why, cap, "key file '%s' holds %lu characters, expected 64 hex digits (a 32-byte "
                 "key)", path, (unsigned long)(b - a));
        memset(text, 0, sizeof text);
        return -1;
    }
    if (mpc_auth_from_hex(text + a, k, MPC_AUTH_KEY_SIZE) != 0) {
        snprintf(why, cap, "key file '%s' holds a character that is not a hex digit", path);
        memset(text, 0, sizeof text);
        return -1;
    }
    memset(text, 0, sizeof text);
    if (mpc_auth_weak_key(k)) {
        snprintf(why, cap, "key file '%s' holds a weak key (fewer than %d different byte values, "
                 "such as all zeros, or one half repeated): make one from random bytes, e.g. head -c 32 /dev/urandom | "
                 "od -An -tx1 | tr -d ' \\n'", path, MPC_AUTH_MIN_DISTINCT);
        memset(k, 0, sizeof k);
        return -1;
    }
    memcpy(key, k, sizeof k);
    memset(k, 0, sizeof k);
    return 0;
}

/* ------------------------------------------------------------ policy */

uint64_t mpc_auth_epoch(const mpc_auth_epochs *e)
{
    return e->base + e->generation;
}

/* 1 if counter k was not accepted from c yet and lies inside its window. */
static int window_fresh(const mpc_auth_client *c, uint64_t k)
{
    if (k > c->counter)
        return 1;
    if (c->counter - k >= MPC_AUTH_WINDOW)
        return 0;
    return !((c->window >> (c->counter - k)) & 1u);
}

mpc_admit mpc_auth_check(const mpc_auth_epochs *e, const mpc_auth_client *c, uint64_t client,
                         uint64_t epoch, uint64_t counter,
                         const unsigned char src[MPC_AUTH_SOURCE_SIZE])
{
    /* the epoch's generation in this run (wraps to a huge number for another run's epoch) */
    uint64_t d = epoch - e->base, gen = e->generation;
    if (client == 0 || counter < 1 || counter > MPC_AUTH_COUNTER_MAX)
        return MPC_ADMIT_RANGE;
    if (c && c->admitted) {
        if (memcmp(c->src, src, MPC_AUTH_SOURCE_SIZE) != 0)
            return MPC_ADMIT_SOURCE;
        if (epoch == 0 || d > gen || d < c->admit_gen)
            return MPC_ADMIT_EPOCH;
        return window_fresh(c, counter) ? MPC_ADMIT_OK : MPC_ADMIT_REPLAY;
    }
    return (epoch == 0 || d != gen) ? MPC_ADMIT_EPOCH : MPC_ADMIT_OK;
}

void mpc_auth_accept(const mpc_auth_epochs *e, mpc_auth_client *c, uint64_t counter,
                     const unsigned char src[MPC_AUTH_SOURCE_SIZE])
{
    if (!c->admitted) {
        memset(c, 0, sizeof *c);
        memcpy(c->src, src, MPC_AUTH_SOURCE_SIZE);
        c->admit_gen = e->generation;
        c->admitted = 1;
    }
    if (counter > c->counter) {
        uint64_t shift = counter - c->counter;
        c->window = shift >= MPC_AUTH_WINDOW ? 0 : c->window << shift;
        c->window |= 1u;
        c->counter = counter;
    } else {
        c->window |= (uint64_t)1 << (c->counter - counter);
    }
}

void mpc_auth_forget(mpc_auth_epochs *e, mpc_auth_client *c)
{
    if (c->admitted)
        e->generation++;
    memset(c, 0, sizeof *c);
}
