/*
 * test_auth.c - SHA-256 against the NIST examples (FIPS 180-4 / CSRC
 * "SHA256.pdf") and HMAC-SHA256 against all RFC 4231 test cases, the
 * streaming interface in uneven pieces, the constant-time comparison, hex
 * and key files.
 */
#define _POSIX_C_SOURCE 200809L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>

#include "mpc_auth.h"

#include "check.h"

static void hex_of(const unsigned char *b, size_t n, char *out)
{
    mpc_auth_to_hex(b, n, out);
    out[2 * n] = '\0';
}

static void check_sha(const char *msg, size_t n, const char *expect)
{
    unsigned char d[32];
    char hex[65];
    mpc_sha256(msg, n, d);
    hex_of(d, 32, hex);
    CHECK(strcmp(hex, expect) == 0, "sha256 of %lu bytes: %s, expected %s", (unsigned long)n, hex,
          expect);
}

static void check_hmac(const unsigned char *key, size_t kl, const unsigned char *data, size_t dl,
                       const char *expect, size_t tag_bytes)
{
    unsigned char t[32];
    char hex[65];
    mpc_hmac_sha256(key, kl, data, dl, t);
    hex_of(t, tag_bytes, hex);
    CHECK(strcmp(hex, expect) == 0, "hmac (key %lu bytes, data %lu bytes): %s, expected %s",
          (unsigned long)kl, (unsigned long)dl, hex, expect);
}

int main(void)
{
    static unsigned char million[1000000];
    unsigned char key[131], data[200], d1[32], d2[32];
    char path[64];
    size_t i;
    mpc_sha256_ctx c;
    FILE *f;
    char why[200];

    /* NIST SHA-256 examples */
    check_sha("", 0, "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855");
    check_sha("abc", 3, "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
    check_sha("abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq", 56,
              "248d6a61d20638b8e5c026930c3e6039a33ce45964ff2167f6ecedd419db06c1");
    check_sha("abcdefghbcdefghicdefghijdefghijkefghijklfghijklmghijklmnhijklmnoijklmnopjklmnopqklmnopqr"
              "lmnopqrsmnopqrstnopqrstu", 112,
              "cf5b16a778af8380036ce59e7b0492370b249b11e8f07a51afac45037afee9d1");
    memset(million, 'a', sizeof million);
    check_sha((const char *)million, sizeof million,
              "cdc76e5c9914fb9281a1c7e284d73e67f1809a48a497200e046d39ccc7112cd0");
    /* streaming in uneven pieces gives the one-shot digest */
    mpc_sha256(million, 1000, d1);
    mpc_sha256_init(&c);
    for (i = 0; i < 1000; i += (i % 7) + 1) {
        size_t n = (i % 7) + 1;
        if (i + n > 1000)
            n = 1000 - i;
        mpc_sha256_update(&c, million + i, n);
    }
    mpc_sha256_final(&c, d2);
    CHECK(memcmp(d1, d2, 32) == 0, "streamed digest differs");

    /* RFC 4231 test cases 1-7 */
    memset(key, 0x0b, 20);
    check_hmac(key, 20, (const unsigned char *)"Hi There", 8,
               "b0344c61d8db38535ca8afceaf0bf12b881dc200c9833da726e9376c2e32cff7", 32);
    check_hmac((const unsigned char *)"Jefe", 4,
               (const unsigned char *)"what do ya want for nothing?", 28,
               "5bdcc146bf60754e6a042426089575c75a003f089d2739839dec58b964ec3843", 32);
    memset(key, 0xaa, 20);
    memset(data, 0xdd, 50);
    check_hmac(key, 20, data, 50,
               "773ea91e36800e46854db8ebd09181a72959098b3ef8c122d9635514ced565fe", 32);
    for (i = 0; i < 25; i++)
        key[i] = (unsigned char)(i + 1);
    memset(data, 0xcd, 50);
    check_hmac(key, 25, data, 50,
               "82558a389a443c0ea4cc819899f2083a85f0faa3e578f8077a2e3ff46729665b", 32);
    memset(key, 0x0c, 20);
    check_hmac(key, 20, (const unsigned char *)"Test With Truncation", 20,
               "a3b6167473100ee06e0c796c2955552b", 16);
    memset(key, 0xaa, 131);
    check_hmac(key, 131,
               (const unsigned char *)"Test Using Larger Than Block-Size Key - Hash Key First", 54,
               "60e431591ee0b67f0d8a26aacbf5b77f8e0bc6213728c5140546040f0ee37f54", 32);
    {
        const char *m = "This is a test using a larger than block-size key and a larger than "
                        "block-size data. The key needs to be hashed before being used by the HMAC "
                        "algorithm.";
        check_hmac(key, 131, (const unsigned char *)m, strlen(m),
                   "9b09ffa71b942fcb27635fbcd5b0e944bfdc63644f0713938a7f51535c3a35e2", 32);
    }

    /* comparison and hex */
    memset(d1, 7, 32);
    memcpy(d2, d1, 32);
    CHECK(mpc_auth_equal(d1, d2, 32) == 1, "equal tags");
    for (i = 0; i < 32; i++) {
        d2[i] ^= 0x80;
        CHECK(mpc_auth_equal(d1, d2, 32) == 0, "tags differing at byte %lu", (unsigned long)i);
        d2[i] ^= 0x80;
    }
    CHECK(mpc_auth_from_hex("00ffA0", d1, 3) == 0 && d1[0] == 0 && d1[1] == 0xff && d1[2] == 0xa0,
          "hex");
    CHECK(mpc_auth_from_hex("0g", d1, 1) == -1, "bad hex digit");

    /* key files */
    snprintf(path, sizeof path, "/tmp/mpc_test_key_%ld", (long)time(NULL));
    f = fopen(path, "w");
    CHECK(f != NULL, "temp file");
    if (f) {
        fputs("  000102030405060708090a0b0c0d0e0f101112131415161718191a1b1c1d1e1F\n", f);
        fclose(f);
        CHECK(mpc_auth_read_key_file(path, key, why, sizeof why) == 0, "key file: %s", why);
        CHECK(key[0] == 0 && key[31] == 0x1f, "key bytes");
        f = fopen(path, "w");
        fputs("0001", f);
        fclose(f);
        CHECK(mpc_auth_read_key_file(path, key, why, sizeof why) == -1 &&
                  strstr(why, "64 hex digits") != NULL, "short key file: %s", why);
        f = fopen(path, "w");
        fputs("zz0102030405060708090a0b0c0d0e0f101112131415161718191a1b1c1d1e1f", f);
        fclose(f);
        CHECK(mpc_auth_read_key_file(path, key, why, sizeof why) == -1 &&
                  strstr(why, "not a hex digit") != NULL, "bad key file: %s", why);
        /* whitespace around the digits, however much, is ignored */
        f = fopen(path, "w");
        for (i = 0; i < 200; i++)
            fputc(i % 2 ? ' ' : '\t', f);
        fputs("000102030405060708090a0b0c0d0e0f101112131415161718191a1b1c1d1e1f", f);
        for (i = 0; i < 200; i++)
            fputs(" \n", f);
        fclose(f);
        chmod(path, 0600);
        CHECK(mpc_auth_read_key_file(path, key, why, sizeof why) == 0, "padded key file: %s", why);
        /* writable by others or the group: refused, naming the file */
        chmod(path, 0666);
        CHECK(mpc_auth_read_key_file(path, key, why, sizeof why) == -1 &&
                  strstr(why, "writable by others") != NULL && strstr(why, path) != NULL,
              "mode 0666: %s", why);
        chmod(path, 0660);
        CHECK(mpc_auth_read_key_file(path, key, why, sizeof why) == -1 &&
                  strstr(why, "writable by its group") != NULL, "mode 0660: %s", why);
        chmod(path, 0600);
        /* weak keys: all zeros, one byte repeated, a pattern repeated */
        {
            static const char *const weak[3] = {
                "0000000000000000000000000000000000000000000000000000000000000000",
                "abababababababababababababababababababababababababababababababab",
                "0123456789abcdeffedcba98765432100123456789abcdeffedcba9876543210"};
            int w;
            for (w = 0; w < 3; w++) {
                f = fopen(path, "w");
                fputs(weak[w], f);
                fclose(f);
                CHECK(mpc_auth_read_key_file(path, key, why, sizeof why) == -1 &&
                          strstr(why, "weak key") != NULL && strstr(why, path) != NULL,
                      "weak key %d: %s", w, why);
            }
        }
        remove(path);
    }
    memset(d1, 0, 32);
    CHECK(mpc_auth_weak_key(d1) == 1, "all-zero key is weak");
    for (i = 0; i < 32; i++)
        d1[i] = (unsigned char)(i * 37 + 11);
    CHECK(mpc_auth_weak_key(d1) == 0, "a key of 32 different bytes is not weak");
    memcpy(d1 + 16, d1, 16);
    CHECK(mpc_auth_weak_key(d1) == 1, "a key whose halves repeat is weak");
    CHECK(mpc_auth_read_key_file("/nonexistent/key", key, why, sizeof why) == -1 &&
              strstr(why, "cannot open") != NULL, "missing key file: %s", why);

    printf("test_auth: %d checks, %d failures\n", checks, failures);
    return failures ? 1 : 0;
}
