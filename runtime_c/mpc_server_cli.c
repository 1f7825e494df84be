/*
 * mpc_server_cli.c - argument parsing and signal handling for a solver
 * server program (see mpc_server_cli.h).
 *
 * SIGINT and SIGTERM are blocked and polled with sigpending() from the
 * server loop, so no handler and no global flag are needed; the server
 * notices a pending signal within its 100 ms poll slice.
 */
#define _POSIX_C_SOURCE 200809L
#include "mpc_server_cli.h"

#include <arpa/inet.h>
#include <errno.h>
#include <limits.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "mpc_auth.h"
#include "mpc_server.h"

static void usage(FILE *f, const char *prog)
{
    fprintf(f,
            "usage: %s [--bind ADDR] [--tcp PORT] [--udp PORT] [--key FILE] [--insecure]\n"
            "          [--read-timeout-ms MS] [--max-request-bytes N] [--max-connections N]\n"
            "          [--max-per-address N] [--max-queue-ms MS] [--max-clients N]\n"
            "          [--memory-budget-bytes N] [--time-budget-ms MS] [--allow-kill]\n"
            "          [--quiet] [--help]\n"
            "  --bind ADDR             numeric address to listen on (default %s)\n"
            "  --tcp PORT              TCP JSON port, 0 disables (default %d)\n"
            "  --udp PORT              UDP binary port, 0 disables (default %d)\n"
            "  --key FILE              authenticate every request and reply with the 32-byte key\n"
            "                          in FILE (64 hex digits)\n"
            "  --insecure              allow a non-loopback --bind without --key\n"
            "  --read-timeout-ms MS    a whole TCP request must arrive within MS ms (default %d)\n"
            "  --max-request-bytes N   largest TCP request (default %d)\n"
            "  --max-connections N     TCP connections served at once, 1-1024; when all are busy\n"
            "                          the oldest still reading is shed (default %d)\n"
            "  --max-per-address N     TCP connections per source address (default %d)\n"
            "  --max-queue-ms MS       requests that waited longer are refused, not solved\n"
            "                          (error 1002); 0: no bound (default %d)\n"
            "  --max-clients N         clients whose warm start is kept, LRU (default %d)\n"
            "  --memory-budget-bytes N all buffers together must fit (default %lu)\n"
            "  --time-budget-ms MS     solver time budget per solve, 0 for none (default: as generated)\n"
            "  --allow-kill            let {\"Kill\": n} stop the server (refused by default)\n"
            "  --no-kill               refuse {\"Kill\": n} requests (the default)\n"
            "  --quiet                 print only the listening lines and errors\n"
            "Stops on SIGINT or SIGTERM (exit code 0).\n",
            prog, MPC_SERVER_DEFAULT_BIND, MPC_SERVER_DEFAULT_TCP_PORT,
            MPC_SERVER_DEFAULT_UDP_PORT, MPC_SERVER_DEFAULT_READ_TIMEOUT_MS,
            MPC_SERVER_DEFAULT_MAX_REQUEST, MPC_SERVER_DEFAULT_MAX_CONNECTIONS,
            MPC_SERVER_DEFAULT_MAX_PER_ADDRESS, MPC_SERVER_DEFAULT_MAX_QUEUE_MS,
            MPC_SERVER_DEFAULT_MAX_CLIENTS, (unsigned long)MPC_SERVER_DEFAULT_MEMORY_BUDGET);
}

/* Parse a decimal integer in [lo, hi]; 0 on success. */
static int parse_long(const char *s, long lo, long hi, long *out)
{
    char *end = NULL;
    long v;
    if (!s || !*s)
        return -1;
    errno = 0;
    v = strtol(s, &end, 10);
    if (errno != 0 || !end || *end != '\0' || v < lo || v > hi)
        return -1;
    *out = v;
    return 0;
}

/* Stop callback: a blocked SIGINT or SIGTERM is pending. */
static int signal_pending(void *ctx)
{
    sigset_t pending;
    (void)ctx;
    if (sigpending(&pending) != 0)
        return 0;
    return sigismember(&pending, SIGINT) == 1 || sigismember(&pending, SIGTERM) == 1;
}

int mpc_server_main(int argc, char **argv, const mpc_solver_view *view)
{
    mpc_server_options opt;
    mpc_server server;
    sigset_t set;
    const char *prog = (argc > 0 && argv[0]) ? argv[0] : "mpc_server";
    int i, rc;
    double time_budget = -1.0;
    const char *key_file = NULL;
    unsigned char key[MPC_AUTH_KEY_SIZE];
    size_t need;

    mpc_server_default_options(&opt);
    for (i = 1; i < argc; i++) {
        const char *a = argv[i];
        long v = 0;
        if (strcmp(a, "--help") == 0 || strcmp(a, "-h") == 0) {
            usage(stdout, prog);
            return 0;
        }
        if (strcmp(a, "--no-kill") == 0) {
            opt.allow_kill = 0;
            continue;
        }
        if (strcmp(a, "--allow-kill") == 0) {
            opt.allow_kill = 1;
            continue;
        }
        if (strcmp(a, "--insecure") == 0) {
            opt.insecure = 1;
            continue;
        }
        if (strcmp(a, "--quiet") == 0) {
            opt.quiet = 1;
            continue;
        }
        if (strcmp(a, "--bind") == 0 || strcmp(a, "--tcp") == 0 || strcmp(a, "--udp") == 0 ||
            strcmp(a, "--read-timeout-ms") == 0 || strcmp(a, "--max-request-bytes") == 0 ||
            strcmp(a, "--max-connections") == 0 || strcmp(a, "--time-budget-ms") == 0 ||
            strcmp(a, "--key") == 0 || strcmp(a, "--max-per-address") == 0 ||
            strcmp(a, "--max-queue-ms") == 0 || strcmp(a, "--max-clients") == 0 ||
            strcmp(a, "--memory-budget-bytes") == 0) {
            const char *val = (i + 1 < argc) ? argv[i + 1] : NULL;
            if (!val) {
                fprintf(stderr, "%s: error: %s needs a value\n", prog, a);
                usage(stderr, prog);
                return 2;
            }
            i++;
            if (strcmp(a, "--bind") == 0) {
                unsigned char addr[16];
                if (inet_pton(AF_INET, val, addr) != 1 && inet_pton(AF_INET6, val, addr) != 1) {
                    fprintf(stderr, "%s: error: --bind needs a numeric IPv4 or IPv6 address, "
                                    "got '%s'\n", prog, val);
                    usage(stderr, prog);
                    return 2;
                }
                opt.bind_address = val;
                continue;
            }
            if (strcmp(a, "--key") == 0) {
                key_file = val;
                continue;
            }
            if (strcmp(a, "--max-per-address") == 0 && parse_long(val, 1, 1024, &v) == 0) {
                opt.max_per_address = (int)v;
                continue;
            }
            if (strcmp(a, "--max-queue-ms") == 0 && parse_long(val, 0, 3600000, &v) == 0) {
                opt.max_queue_ms = (int)v;
                continue;
            }
            if (strcmp(a, "--max-clients") == 0 && parse_long(val, 1, 65536, &v) == 0) {
                opt.max_clients = (int)v;
                continue;
            }
            if (strcmp(a, "--memory-budget-bytes") == 0 &&
                parse_long(val, 1, LONG_MAX, &v) == 0) {
                opt.memory_budget = (size_t)v;
                continue;
            }
            if ((strcmp(a, "--tcp") == 0 || strcmp(a, "--udp") == 0) &&
                parse_long(val, 0, 65535, &v) == 0) {
                if (a[2] == 't')
                    opt.tcp_port = (int)v;
                else
                    opt.udp_port = (int)v;
                continue;
            }
            if (strcmp(a, "--read-timeout-ms") == 0 && parse_long(val, 1, 3600000, &v) == 0) {
                opt.read_timeout_ms = (int)v;
                continue;
            }
            if (strcmp(a, "--max-request-bytes") == 0 &&
                parse_long(val, 16, 1024L * 1024 * 1024, &v) == 0) {
                opt.max_request_bytes = (size_t)v;
                continue;
            }
            if (strcmp(a, "--time-budget-ms") == 0 && parse_long(val, 0, 3600000, &v) == 0) {
                time_budget = (double)v;
                continue;
            }
            if (strcmp(a, "--max-connections") == 0 && parse_long(val, 1, 1024, &v) == 0) {
                opt.max_connections = (int)v;
                continue;
            }
            fprintf(stderr, "%s: error: invalid value '%s' for %s\n", prog, val, a);
            usage(stderr, prog);
            return 2;
        }
        fprintf(stderr, "%s: error: unknown argument '%s'\n", prog, a);
        usage(stderr, prog);
        return 2;
    }
    if (opt.tcp_port == 0 && opt.udp_port == 0) {
        fprintf(stderr, "%s: error: --tcp 0 and --udp 0 leave nothing to serve\n", prog);
        return 2;
    }
    if (!view) {
        fprintf(stderr, "%s: error: no solver\n", prog);
        return 1;
    }
    if (key_file) {
        char why[300];
        if (mpc_auth_read_key_file(key_file, key, why, sizeof why) != 0) {
            fprintf(stderr, "%s: error: --key: %s\n", prog, why);
            return 2;
        }
        opt.key = key;
    }
    if (!opt.key && !opt.insecure) {
        unsigned char a4[16];
        int loop = 0;
        if (inet_pton(AF_INET, opt.bind_address, a4) == 1)
            loop = a4[0] == 127;
        else if (inet_pton(AF_INET6, opt.bind_address, a4) == 1)
            loop = memcmp(a4, "\0\0\0\0\0\0\0\0\0\0\0\0\0\0\0\1", 16) == 0;
        if (!loop) {
            fprintf(stderr, "%s: error: --bind %s is not a loopback address: give --key FILE so "
                            "that only key holders can steer the solver, or --insecure to serve "
                            "it unauthenticated\n", prog, opt.bind_address);
            return 2;
        }
    }
    need = mpc_server_memory_needed(view, &opt);
    if (need == 0 || need > opt.memory_budget) {
        fprintf(stderr, "%s: error: --max-connections %d x --max-request-bytes %lu (and the "
                        "other buffers) need %lu bytes, more than --memory-budget-bytes %lu\n",
                prog, opt.max_connections, (unsigned long)opt.max_request_bytes,
                need ? (unsigned long)need : (unsigned long)-1, (unsigned long)opt.memory_budget);
        return 2;
    }
    if (time_budget >= 0.0) {
        if (!view->time_budget_ms) {
            fprintf(stderr, "%s: error: this solver's time budget cannot be changed\n", prog);
            return 2;
        }
        *view->time_budget_ms = time_budget;
    }
    sigemptyset(&set);
    sigaddset(&set, SIGINT);
    sigaddset(&set, SIGTERM);
    if (sigprocmask(SIG_BLOCK, &set, NULL) != 0) {
        fprintf(stderr, "%s: cannot block SIGINT/SIGTERM\n", prog);
        return 1;
    }
    opt.stop_requested = signal_pending;
    opt.stop_ctx = NULL;
    rc = mpc_server_open(&server, view, &opt);
    if (rc != MPC_OK) {
        mpc_server_close(&server);
        return 1;
    }
    if (!opt.quiet) {
        printf("serving %s (nz %d, np %d, ny %d)\n", view->name ? view->name : "solver", view->nz,
               view->np, view->ny);
        fflush(stdout);
    }
    rc = mpc_server_run(&server);
    mpc_server_close(&server);
    memset(key, 0, sizeof key);
    return rc == MPC_OK ? 0 : 1;
}
