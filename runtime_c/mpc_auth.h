/*
 * mpc_auth.h - SHA-256 (FIPS 180-4) and HMAC-SHA256 (RFC 2104) for
 * authenticating requests and replies, and the server's authentication
 * policy over them: epochs, per-client counters and their window, the
 * binding of a client id to a source, and what forgetting a client does
 * (docs/PROTOCOL.md, section 6).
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

/* ------------------------------------------------------------ policy */

/* Authentication counters run from 1 to 2^53 (exact in a double, for JSON clients). */
#define MPC_AUTH_COUNTER_MAX 9007199254740992ULL
/* Counters below a client's largest that may still arrive (out of order), the largest included. */
#define MPC_AUTH_WINDOW 64
/* Bytes of a source (as the transport names it: protocol, family, port, address). */
#define MPC_AUTH_SOURCE_SIZE 20

/* Verdicts on an authenticated request whose tag is right. */
typedef enum {
    MPC_ADMIT_OK = 0,     /* admitted: serve it */
    MPC_ADMIT_EPOCH = 1,  /* signed for another epoch: a signed refusal carries the current one */
    MPC_ADMIT_REPLAY = 2, /* a counter already accepted, or below the window */
    MPC_ADMIT_SOURCE = 3, /* the client id is bound to another source */
    MPC_ADMIT_RANGE = 4   /* client id 0, or a counter outside 1 .. 2^53 */
} mpc_admit;

/* The epochs of one server run: the current one is base + generation. */
typedef struct {
    uint64_t base;            /* random at start-up */
    unsigned long generation; /* authenticated clients forgotten so far in this run */
} mpc_auth_epochs;

/* What the policy keeps of one client. */
typedef struct {
    int admitted;             /* 1 once a request of it was admitted */
    unsigned long admit_gen;  /* the generation it was admitted in */
    uint64_t counter;         /* its largest accepted counter */
    uint64_t window;          /* bit i: counter - i was accepted */
    unsigned char src[MPC_AUTH_SOURCE_SIZE]; /* the source its id is bound to */
} mpc_auth_client;

/* The epoch a new client must sign for now. */
uint64_t mpc_auth_epoch(const mpc_auth_epochs *e);

/*
 * The verdict on a request of client id `client` from source src, signed for `epoch` with
 * `counter`; c: what is kept of that client id (NULL: a client not known). Changes nothing. A
 * known client may sign for any epoch of this run since its admission, from its bound source
 * only, with a counter not accepted yet inside its window; a new one only for the current epoch.
 */
mpc_admit mpc_auth_check(const mpc_auth_epochs *e, const mpc_auth_client *c, uint64_t client,
                         uint64_t epoch, uint64_t counter,
                         const unsigned char src[MPC_AUTH_SOURCE_SIZE]);

/*
 * Record the admission (MPC_ADMIT_OK from mpc_auth_check) of counter from src: a client not
 * admitted before is bound to src in the current generation; its counter enters the window.
 */
void mpc_auth_accept(const mpc_auth_epochs *e, mpc_auth_client *c, uint64_t counter,
                     const unsigned char src[MPC_AUTH_SOURCE_SIZE]);

/*
 * A client is forgotten (its table slot goes to another): when it was admitted, a new epoch
 * begins, so its old requests (signed for an earlier generation) cannot come back as those of
 * a new client; clients still known keep going. c is cleared.
 */
void mpc_auth_forget(mpc_auth_epochs *e, mpc_auth_client *c);

#ifdef __cplusplus
}
#endif
#endif /* MPC_AUTH_H */
