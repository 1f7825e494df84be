/*
 * mpc_prefix.h - the prefix of the runtime's external symbols (see
 * mpc_namespace.h). This copy defines none: the runtime compiled on its
 * own keeps the plain names. The generator writes each solver folder's
 * runtime/mpc_prefix.h with MPC_PREFIX set to the solver's name.
 */
#ifndef MPC_PREFIX_H
#define MPC_PREFIX_H
#endif /* MPC_PREFIX_H */
