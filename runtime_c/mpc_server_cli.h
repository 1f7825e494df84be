/*
 * mpc_server_cli.h - the command line of a generated solver's server.
 *
 * A generated <name>_server.c fills an mpc_solver_view and calls
 * mpc_server_main(argc, argv, &view) from main().
 */
#ifndef MPC_SERVER_CLI_H
#define MPC_SERVER_CLI_H

#include "mpc_namespace.h" /* first: the prefixed names of the runtime's symbols */

#include "mpc_types.h"

#ifdef __cplusplus
extern "C" {
#endif

/*
 * Parse the options (--help lists them: addresses, ports, key, limits),
 * serve view until SIGINT, SIGTERM or an accepted Kill (--allow-kill).
 * Returns the process exit code: 0 clean stop or --help, 1 start-up
 * failure, 2 bad arguments.
 */
int mpc_server_main(int argc, char **argv, const mpc_solver_view *view);

#ifdef __cplusplus
}
#endif
#endif /* MPC_SERVER_CLI_H */
