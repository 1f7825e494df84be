/*
 * client_driver.c - one ping and one solve of p = (1, -2, 0.5) through clients/c/mpc_client.h,
 * for tests/clients/test_clients_distrust.py.
 *
 *   client_driver udp|tcp PORT TIMEOUT_MS [KEY_HEX]
 *
 * Prints "ok cost C z Z0 Z1 ..." and exits 0 after a solve; otherwise prints
 * "rc N TEXT" (N the mpcc return code), then "error CODE: MESSAGE" when the
 * server's error reply (rc 1) or an unauthenticated refusal (rc -6) came with
 * it, and "untouched" when the caller's solution array kept its sentinel;
 * exits 3 for a server error, 1 otherwise.
 */
#include "mpc_client.h"

#define CAP 16

static uint8_t buffer[MPCC_UDP_AUTH_BUFFER_BYTES(8, CAP, CAP)];
static char text[4096];

static int hexkey(const char *h, uint8_t key[32]) {
    int i;
    if (strlen(h) != 64) return -1;
    for (i = 0; i < 32; ++i) {
        unsigned v;
        if (sscanf(h + 2 * i, "%2x", &v) != 1) return -1;
        key[i] = (uint8_t)v;
    }
    return 0;
}

int main(int argc, char **argv) {
    static const double p[3] = {1.0, -2.0, 0.5};
    double z[CAP], y[CAP];
    uint8_t key[32];
    mpcc_request req;
    mpcc_result res;
    mpcc_error err;
    mpcc_key k;
    int rc, i, udp, has_key = argc > 4, timeout;
    uint16_t port;
    if (argc < 4 || (strcmp(argv[1], "udp") != 0 && strcmp(argv[1], "tcp") != 0)) {
        fprintf(stderr, "usage: client_driver udp|tcp PORT TIMEOUT_MS [KEY_HEX]\n");
        return 2;
    }
    udp = strcmp(argv[1], "udp") == 0;
    port = (uint16_t)strtol(argv[2], NULL, 10);
    timeout = (int)strtol(argv[3], NULL, 10);
    if (has_key && hexkey(argv[4], key) != 0) return 2;
    for (i = 0; i < CAP; ++i) z[i] = 12345.0;
    memset(&req, 0, sizeof req);
    memset(&err, 0, sizeof err);
    req.parameter = p;
    req.np = 3;
    mpcc_result_init(&res, z, CAP, y, CAP);
    if (udp) {
        mpcc_udp c;
        mpcc_pong pong;
        if ((rc = mpcc_udp_open(&c, "127.0.0.1", port, timeout)) != MPCC_OK) return 1;
        if (has_key) mpcc_udp_set_key(&c, key);
        rc = mpcc_udp_ping(&c, &pong, &err);
        if (rc == MPCC_OK) rc = mpcc_udp_solve(&c, &req, &res, &err, buffer, sizeof buffer);
        if (rc == MPCC_E_AUTH) err = c.refusal;
        mpcc_udp_close(&c);
    } else {
        int pong = 0;
        if (has_key) mpcc_key_init(&k, key);
        rc = mpcc_tcp_ping_key("127.0.0.1", port, timeout, has_key ? &k : NULL, 5, &pong);
        if (rc == MPCC_OK && pong != 5) rc = MPCC_E_PROTOCOL;
        if (rc == MPCC_OK)
            rc = mpcc_tcp_solve_key("127.0.0.1", port, timeout, has_key ? &k : NULL, &req, &res, &err, text,
                                    sizeof text);
    }
    if (rc == MPCC_OK) {
        printf("ok cost %.17g z", res.cost);
        for (i = 0; i < (int)res.nz; ++i) printf(" %.17g", z[i]);
        printf("\n");
        return 0;
    }
    printf("rc %d %s\n", rc, mpcc_strerror(rc));
    if ((rc == MPCC_E_SERVER || rc == MPCC_E_AUTH) && err.code != 0) printf("error %u: %s\n", (unsigned)err.code, err.message);
    for (i = 0; i < CAP && z[i] == 12345.0; ++i) {
    }
    if (i == CAP) printf("untouched\n");
    return rc == MPCC_E_SERVER ? 3 : 1;
}
