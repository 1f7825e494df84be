/*
 * mpc_auth.h - SHA-256 (FIPS 180-4) and HMAC-SHA256 (RFC 2104) for
 * authenticating requests and replies (docs/PROTOCOL.md, section 5).
 *
 * C99, no allocation, no global state: every context is the caller's.
 */
#ifndef MPC_AUTH_H
#define MPC_AUTH_H

#include "mpc_namespace.h" /* first: the prefixed names of the runtime's symbols */

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define MPC_SHA256_SIZE 32     /* bytes of a digest */
#define MPC_SHA256_BLOCK 64    /* bytes of one compression block */
#define MPC_AUTH_KEY_SIZE 32   /* bytes of a server key */
#define MPC_AUTH_TAG_SIZE 32   /* bytes of an HMAC-SHA256 tag */

/* Running SHA-256 state. */
typedef struct {
    uint32_t h[8];                         /* chaining value */
    uint64_t length;                       /* bytes hashed so far */
    unsigned char block[MPC_SHA256_BLOCK]; /* partial block */
    size_t used;                           /* bytes in block */
} mpc_sha256_ctx;

void mpc_sha256_init(mpc_sha256_ctx *c);
void mpc_sha256_update(mpc_sha256_ctx *c, const void *data, size_t n);
void mpc_sha256_final(mpc_sha256_ctx *c, unsigned char out[MPC_SHA256_SIZE]);
/* One-shot digest of n bytes. */
void mpc_sha256(const void *data, size_t n, unsigned char out[MPC_SHA256_SIZE]);

/* Running HMAC-SHA256 state. */
typedef struct {
    mpc_sha256_ctx inner;                        /* H((K ^ ipad) || message) */
    unsigned char opad[MPC_SHA256_BLOCK];    /* K ^ opad */
} mpc_hmac_ctx;

/* Start an HMAC with a key of any length (longer than 64 bytes: hashed first). */
void mpc_hmac_init(mpc_hmac_ctx *c, const unsigned char *key, size_t key_len);
void mpc_hmac_update(mpc_hmac_ctx *c, const void *data, size_t n);
void mpc_hmac_final(mpc_hmac_ctx *c, unsigned char out[MPC_AUTH_TAG_SIZE]);
/* One-shot tag of n bytes. */
void mpc_hmac_sha256(const unsigned char *key, size_t key_len, const void *data, size_t n,
                     unsigned char out[MPC_AUTH_TAG_SIZE]);

/* 1 if the n bytes at a and b are equal; the time taken does not depend on where they differ. */
int mpc_auth_equal(const unsigned char *a, const unsigned char *b, size_t n);

/*
 * Read 2 n hex digits (either case) into n bytes. Returns 0, or -1 (out
 * unchanged) if any character is not a hex digit.
 */
int mpc_auth_from_hex(const char *hex, unsigned char *out, size_t n);
/* Write n bytes as 2 n lowercase hex digits (no terminator). */
void mpc_auth_to_hex(const unsigned char *in, size_t n, char *hex);

/* A key with fewer different byte values than this is refused as weak (a random key has ~30). */
#define MPC_AUTH_MIN_DISTINCT 8
/* Longest key file read (64 digits and any whitespace around them). */
#define MPC_AUTH_KEY_FILE_MAX 4096

/* 1 if the key is trivially weak: fewer than MPC_AUTH_MIN_DISTINCT different byte values, or
 * its second half equal to its first (a short pattern repeated). */
int mpc_auth_weak_key(const unsigned char key[MPC_AUTH_KEY_SIZE]);

/*
 * Read a key file: 64 hex digits, optionally surrounded by whitespace
 * (a trailing newline included), nothing else. The file must not be
 * writable by its group or others, and the key must not be weak. Returns 0
 * with the key in key, or -1 with a sentence naming the file in why (cap
 * bytes, NUL-terminated).
 */
int mpc_auth_read_key_file(const char *path, unsigned char key[MPC_AUTH_KEY_SIZE], char *why,
                           size_t cap);

#ifdef __cplusplus
}
#endif
#endif /* MPC_AUTH_H */
