/*
 * fake_server_main.c - a server program around the fake solver, for the
 * end-to-end tests (tests/server/test_server_fake.py).
 */
#include "fake_solver.h"
#include "mpc_server_cli.h"

int main(int argc, char **argv)
{
    fake_solver solver;
    mpc_solver_view view;
    fake_solver_init(&solver, &view);
    return mpc_server_main(argc, argv, &view);
}
