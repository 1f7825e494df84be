/*
 * mpc_status.c - names of mpc_status values and messages for mpc_error codes.
 */
#include "mpc_types.h"

/* Wire name of a solve status, as OpEn spells it ("Converged", ...). */
const char *mpc_status_name(mpc_status status)
{
    switch (status) {
    case MPC_CONVERGED:
        return "Converged";
    case MPC_NOT_CONVERGED_ITERATIONS:
        return "NotConvergedIterations";
    case MPC_NOT_CONVERGED_OUT_OF_TIME:
        return "NotConvergedOutOfTime";
    case MPC_NOT_FINITE_INPUT:
        return "NotFiniteInput";
    case MPC_NOT_FINITE_COMPUTATION:
        return "NotConvergedNotFiniteComputation";
    case MPC_GUARD_PREVIOUS_PLAN:
        return "GuardPreviousPlan";
    case MPC_GUARD_FALLBACK:
        return "GuardFallback";
    case MPC_NOT_CONVERGED_INFEASIBLE:
        return "NotConvergedInfeasible";
    case MPC_NOT_CONVERGED_DIVERGED:
        return "NotConvergedDiverged";
    }
    return "UnknownStatus";
}

/* A plain sentence for an mpc_error code. */
const char *mpc_error_message(mpc_error err)
{
    switch (err) {
    case MPC_OK:
        return "no error";
    case MPC_ERR_NULL_ARGUMENT:
        return "a required pointer was NULL";
    case MPC_ERR_WORKSPACE:
        return "the workspace is too small or not initialised";
    case MPC_ERR_DIMENSION:
        return "a length does not match the solver's dimension";
    case MPC_ERR_NOT_FINITE:
        return "an input holds NaN or Inf";
    case MPC_ERR_SETTINGS:
        return "a setting is out of its valid range";
    case MPC_ERR_PARAMETER_RANGE:
        return "a parameter is outside the range its block declares";
    }
    return "unknown error code";
}
