/*
 * example.c - ping the solver server over UDP, solve, print u_0.
 *
 *   cc -std=c99 -Wall -Wextra -Werror -pedantic -O2 example.c -o mpc_example
 *   ./mpc_example [-h HOST] [-p UDP_PORT] [-k KEY_FILE] [-g] [-n SOLVES] [-z] [-t TIMEOUT_MS] [p0 p1 ...]
 *
 * The values come from the command line or, when there are none, from
 * stdin (separated by spaces, commas or newlines). With -g the last nz of
 * them are the initial guess (nz learnt from the ping), the rest the
 * parameter; without -g they are all parameter and the server warm-starts.
 * -n K solves K times: the first with the guess (if any), the others warm.
 * -k KEY_FILE authenticates with the server's key (64 hex digits, as the
 * server's --key file). -z also prints the whole solution. Reals are printed with %.17g, so they
 * parse back to the same doubles.
 *
 * Exit code: 0 solved, 3 the server replied with an error (printed as
 * "error CODE: MESSAGE"), 1 no reply or another failure (a refused reply,
 * or with -k no reply with a valid tag: an unauthenticated refusal such as
 * "1003 wrong tag" is printed as not believed), 2 bad usage.
 */
#include "mpc_client.h"

#define MAX_VALUES 8192

static double values[MAX_VALUES];
static double solution[MAX_VALUES];
static double multipliers[MAX_VALUES];
static uint8_t buffer[MPCC_UDP_AUTH_BUFFER_BYTES(MAX_VALUES, MAX_VALUES, MAX_VALUES)];

static int read_values(FILE *in, double *out, size_t cap, size_t *count) {
    char tok[64];
    size_t n = 0, k = 0;
    int ch;
    for (;;) {
        ch = fgetc(in);
        if (ch == EOF || ch == ' ' || ch == '\t' || ch == '\n' || ch == '\r' || ch == ',' || ch == '[' ||
            ch == ']') {
            if (k > 0) {
                char *end;
                tok[k] = '\0';
                if (n >= cap) return -1;
                out[n] = strtod(tok, &end);
                if (*end != '\0') return -1;
                ++n;
                k = 0;
            }
            if (ch == EOF) break;
        } else {
            if (k + 1 >= sizeof tok) return -1;
            tok[k++] = (char)ch;
        }
    }
    *count = n;
    return 0;
}

static void print_failure(const char *what, int rc, const mpcc_udp *c) {
    fprintf(stderr, "%s: %s", what, mpcc_strerror(rc));
    if (rc == MPCC_E_AUTH)
        fprintf(stderr, "; an unauthenticated error reply came, not believed: %u %s (is the key the server's?)",
                (unsigned)c->refusal.code, c->refusal.message);
    fprintf(stderr, "\n");
}

static void print_result(const mpcc_result *r, int all) {
    uint32_t i;
    printf("status %u %s outer %u inner %u fpr %.17g f2_norm %.17g cost %.17g penalty %.17g solve_time_ms %.17g"
           " constraints_met %d max_violation %.17g\n",
           (unsigned)r->status, mpcc_status_name(r->status), (unsigned)r->num_outer_iterations,
           (unsigned)r->num_inner_iterations, r->last_problem_norm_fpr, r->f2_norm, r->cost, r->penalty,
           r->solve_time_ms, r->constraints_met, r->max_violation);
    printf("u0");
    for (i = 0; i < r->nu; ++i) printf(" %.17g", r->solution[i]);
    printf("\n");
    if (all) {
        printf("z");
        for (i = 0; i < r->nz; ++i) printf(" %.17g", r->solution[i]);
        printf("\n");
    }
}

int main(int argc, char **argv) {
    const char *host = "127.0.0.1", *key_file = NULL;
    uint8_t key[32];
    char why[256];
    long port = 8334, timeout_ms = 1000, solves = 1;
    int with_guess = 0, all = 0, i, rc;
    size_t count = 0;
    mpcc_udp c;
    mpcc_pong pong;
    mpcc_error err;
    mpcc_request req;
    mpcc_result res;

    for (i = 1; i < argc; ++i) {
        if (strcmp(argv[i], "-h") == 0 && i + 1 < argc) host = argv[++i];
        else if (strcmp(argv[i], "-p") == 0 && i + 1 < argc) port = strtol(argv[++i], NULL, 10);
        else if (strcmp(argv[i], "-t") == 0 && i + 1 < argc) timeout_ms = strtol(argv[++i], NULL, 10);
        else if (strcmp(argv[i], "-n") == 0 && i + 1 < argc) solves = strtol(argv[++i], NULL, 10);
        else if (strcmp(argv[i], "-k") == 0 && i + 1 < argc) key_file = argv[++i];
        else if (strcmp(argv[i], "-g") == 0) with_guess = 1;
        else if (strcmp(argv[i], "-z") == 0) all = 1;
        else if (strcmp(argv[i], "--help") == 0) {
            printf("usage: %s [-h HOST] [-p UDP_PORT] [-k KEY_FILE] [-g] [-n SOLVES] [-z] [-t TIMEOUT_MS] [values...]\n",
                   argv[0]);
            return 0;
        } else break;
    }
    if (port <= 0 || port > 65535 || timeout_ms <= 0 || solves < 1 || solves > 1000000) {
        fprintf(stderr, "bad option value\n");
        return 2;
    }
    if (i < argc) {
        for (; i < argc; ++i) {
            char *end;
            if (count >= MAX_VALUES) return 2;
            values[count++] = strtod(argv[i], &end);
            if (*end != '\0') {
                fprintf(stderr, "not a number: %s\n", argv[i]);
                return 2;
            }
        }
    } else if (read_values(stdin, values, MAX_VALUES, &count) != 0) {
        fprintf(stderr, "could not read the values from stdin\n");
        return 2;
    }

    if (key_file != NULL && mpcc_read_key_file(key_file, key, why, sizeof why) != MPCC_OK) {
        fprintf(stderr, "%s\n", why);
        return 2;
    }
    if ((rc = mpcc_udp_open(&c, host, (uint16_t)port, (int)timeout_ms)) != MPCC_OK) {
        fprintf(stderr, "open %s:%ld: %s\n", host, port, mpcc_strerror(rc));
        return 1;
    }
    if (key_file != NULL) mpcc_udp_set_key(&c, key);
    rc = mpcc_udp_ping(&c, &pong, &err);
    if (rc != MPCC_OK) {
        if (rc == MPCC_E_SERVER) printf("error %u: %s\n", (unsigned)err.code, err.message);
        else print_failure("ping", rc, &c);
        mpcc_udp_close(&c);
        return rc == MPCC_E_SERVER ? 3 : 1;
    }
    printf("pong %s np %u nz %u ny %u nu %u\n", pong.name, (unsigned)pong.np, (unsigned)pong.nz,
           (unsigned)pong.ny, (unsigned)pong.nu);
    if (pong.nz > MAX_VALUES || pong.ny > MAX_VALUES || (with_guess && count < pong.nz)) {
        fprintf(stderr, "unsupported dimensions or too few values for an initial guess\n");
        mpcc_udp_close(&c);
        return 2;
    }

    memset(&req, 0, sizeof req);
    req.parameter = values;
    req.np = (uint32_t)(with_guess ? count - pong.nz : count);
    if (with_guess) {
        req.initial_guess = values + req.np;
        req.nz0 = pong.nz;
    }
    for (i = 0; i < solves; ++i) {
        mpcc_result_init(&res, solution, MAX_VALUES, multipliers, MAX_VALUES);
        rc = mpcc_udp_solve(&c, &req, &res, &err, buffer, sizeof buffer);
        if (rc == MPCC_E_SERVER) {
            printf("error %u: %s\n", (unsigned)err.code, err.message);
            mpcc_udp_close(&c);
            return 3;
        }
        if (rc != MPCC_OK) {
            print_failure("solve", rc, &c);
            mpcc_udp_close(&c);
            return 1;
        }
        print_result(&res, all);
        req.initial_guess = NULL; /* the next solves warm-start */
        req.nz0 = 0;
    }
    mpcc_udp_close(&c);
    return 0;
}
