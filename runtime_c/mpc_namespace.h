/*
 * mpc_namespace.h - the names of the runtime's external symbols.
 *
 * Every generated solver folder compiles its own copy of the runtime. So
 * that the objects of several solvers link into one program, each copy
 * gives its external functions the solver's name as a prefix: with
 * MPC_PREFIX defined (a generated folder's runtime/mpc_prefix.h defines it
 * to the solver's name), mpc_solve is compiled as <prefix>_mpc_solve,
 * mpcj_next as <prefix>_mpcj_next, and so on for every function below.
 * Code that includes a runtime header (directly or through a generated
 * <name>_solver.h) keeps writing the plain names; the macros map them.
 * Without MPC_PREFIX (the runtime compiled on its own, as the tests do)
 * the plain names are the symbols.
 *
 * Every runtime header includes this one first. A new external function
 * of the runtime must be added here; a test checks with nm that every
 * external symbol of a generated folder's objects carries the prefix.
 */
#ifndef MPC_NAMESPACE_H
#define MPC_NAMESPACE_H

#include "mpc_prefix.h"

#ifdef MPC_PREFIX
#define MPC_NS_CAT_(a, b) a##_##b
#define MPC_NS_CAT(a, b) MPC_NS_CAT_(a, b)
/* the prefixed name of runtime symbol sym */
#define MPC_NS(sym) MPC_NS_CAT(MPC_PREFIX, sym)

/* mpc_types.h */
#define mpc_error_message MPC_NS(mpc_error_message)
#define mpc_status_name   MPC_NS(mpc_status_name)

/* panoc.h */
#define mpc_now_ms            MPC_NS(mpc_now_ms)
#define mpc_settings_check    MPC_NS(mpc_settings_check)
#define mpc_solve             MPC_NS(mpc_solve)
#define mpc_workspace_doubles MPC_NS(mpc_workspace_doubles)

/* mpc_riccati.h */
#define mpc_riccati_work_doubles MPC_NS(mpc_riccati_work_doubles)
#define mpc_riccati_solve MPC_NS(mpc_riccati_solve)
#define mpc_riccati_gains MPC_NS(mpc_riccati_gains)
#define mpc_cholesky MPC_NS(mpc_cholesky)
#define mpc_cholesky_solve MPC_NS(mpc_cholesky_solve)

/* mpc_gauss_newton.h */
#define mpc_gn_work_doubles MPC_NS(mpc_gn_work_doubles)
#define mpc_gn_direction MPC_NS(mpc_gn_direction)

/* mpc_solver.h */
#define mpc_solver_init MPC_NS(mpc_solver_init)
#define mpc_solver_reset MPC_NS(mpc_solver_reset)
#define mpc_solver_solve MPC_NS(mpc_solver_solve)
#define mpc_solver_assess MPC_NS(mpc_solver_assess)
#define mpc_solver_evaluate MPC_NS(mpc_solver_evaluate)
#define mpc_solver_evaluate_grad MPC_NS(mpc_solver_evaluate_grad)
#define mpc_solver_direction_at MPC_NS(mpc_solver_direction_at)
#define mpc_solver_set_warm_start MPC_NS(mpc_solver_set_warm_start)
#define mpc_solver_set_guard MPC_NS(mpc_solver_set_guard)
#define mpc_solver_parameter_name MPC_NS(mpc_solver_parameter_name)

/* mpc_sets.h */
#define mpc_project_rate_chain MPC_NS(mpc_project_rate_chain)
#define mpc_project_box MPC_NS(mpc_project_box)
#define mpc_project_ball2 MPC_NS(mpc_project_ball2)
#define mpc_project_ballinf MPC_NS(mpc_project_ballinf)
#define mpc_project_halfspace MPC_NS(mpc_project_halfspace)
#define mpc_project_soc MPC_NS(mpc_project_soc)
#define mpc_project_ball2_box MPC_NS(mpc_project_ball2_box)
#define mpc_project_halfspace_box MPC_NS(mpc_project_halfspace_box)
#define mpc_rate_chain_scratch MPC_NS(mpc_rate_chain_scratch)

/* json.h */
#define mpcj_error_text     MPC_NS(mpcj_error_text)
#define mpcj_fail           MPC_NS(mpcj_fail)
#define mpcj_init           MPC_NS(mpcj_init)
#define mpcj_next           MPC_NS(mpcj_next)
#define mpcj_skip           MPC_NS(mpcj_skip)
#define mpcj_w_begin_array  MPC_NS(mpcj_w_begin_array)
#define mpcj_w_begin_object MPC_NS(mpcj_w_begin_object)
#define mpcj_w_bool         MPC_NS(mpcj_w_bool)
#define mpcj_w_end_array    MPC_NS(mpcj_w_end_array)
#define mpcj_w_end_object   MPC_NS(mpcj_w_end_object)
#define mpcj_w_finish       MPC_NS(mpcj_w_finish)
#define mpcj_w_int          MPC_NS(mpcj_w_int)
#define mpcj_w_key          MPC_NS(mpcj_w_key)
#define mpcj_w_number       MPC_NS(mpcj_w_number)
#define mpcj_w_number_array MPC_NS(mpcj_w_number_array)
#define mpcj_w_string       MPC_NS(mpcj_w_string)
#define mpcj_w_string_n     MPC_NS(mpcj_w_string_n)
#define mpcj_writer_init    MPC_NS(mpcj_writer_init)

/* mpc_protocol.h */
#define mpc_json_encode_result       MPC_NS(mpc_json_encode_result)
#define mpc_json_find_tag            MPC_NS(mpc_json_find_tag)
#define mpc_json_parse_request       MPC_NS(mpc_json_parse_request)
#define mpc_json_reply_capacity      MPC_NS(mpc_json_reply_capacity)
#define mpc_json_write_error         MPC_NS(mpc_json_write_error)
#define mpc_json_write_pong          MPC_NS(mpc_json_write_pong)
#define mpc_json_write_solution      MPC_NS(mpc_json_write_solution)
#define mpc_proto_fail               MPC_NS(mpc_proto_fail)
#define mpc_proto_work_doubles       MPC_NS(mpc_proto_work_doubles)
#define mpc_proto_work_init          MPC_NS(mpc_proto_work_init)
#define mpc_udp_decode_error         MPC_NS(mpc_udp_decode_error)
#define mpc_udp_decode_pong          MPC_NS(mpc_udp_decode_pong)
#define mpc_udp_decode_request       MPC_NS(mpc_udp_decode_request)
#define mpc_udp_decode_solve_reply   MPC_NS(mpc_udp_decode_solve_reply)
#define mpc_udp_encode_error         MPC_NS(mpc_udp_encode_error)
#define mpc_udp_encode_ping          MPC_NS(mpc_udp_encode_ping)
#define mpc_udp_encode_pong          MPC_NS(mpc_udp_encode_pong)
#define mpc_udp_encode_solve_reply   MPC_NS(mpc_udp_encode_solve_reply)
#define mpc_udp_encode_solve_request MPC_NS(mpc_udp_encode_solve_request)
#define mpc_udp_encode_result        MPC_NS(mpc_udp_encode_result)
#define mpc_udp_read_frame           MPC_NS(mpc_udp_read_frame)
#define mpc_udp_read_header          MPC_NS(mpc_udp_read_header)
#define mpc_udp_sign                 MPC_NS(mpc_udp_sign)
#define mpc_udp_reply_capacity       MPC_NS(mpc_udp_reply_capacity)

/* mpc_auth.h */
#define mpc_auth_accept        MPC_NS(mpc_auth_accept)
#define mpc_auth_check         MPC_NS(mpc_auth_check)
#define mpc_auth_epoch         MPC_NS(mpc_auth_epoch)
#define mpc_auth_equal         MPC_NS(mpc_auth_equal)
#define mpc_auth_forget        MPC_NS(mpc_auth_forget)
#define mpc_auth_from_hex      MPC_NS(mpc_auth_from_hex)
#define mpc_auth_read_key_file MPC_NS(mpc_auth_read_key_file)
#define mpc_auth_to_hex        MPC_NS(mpc_auth_to_hex)
#define mpc_auth_weak_key      MPC_NS(mpc_auth_weak_key)
#define mpc_hmac_final         MPC_NS(mpc_hmac_final)
#define mpc_hmac_init          MPC_NS(mpc_hmac_init)
#define mpc_hmac_sha256        MPC_NS(mpc_hmac_sha256)
#define mpc_hmac_update        MPC_NS(mpc_hmac_update)
#define mpc_sha256             MPC_NS(mpc_sha256)
#define mpc_sha256_final       MPC_NS(mpc_sha256_final)
#define mpc_sha256_init        MPC_NS(mpc_sha256_init)
#define mpc_sha256_update      MPC_NS(mpc_sha256_update)

/* mpc_session.h */
#define mpc_json_handle          MPC_NS(mpc_json_handle)
#define mpc_json_respond         MPC_NS(mpc_json_respond)
#define mpc_proto_solve          MPC_NS(mpc_proto_solve)
#define mpc_session_admit        MPC_NS(mpc_session_admit)
#define mpc_session_find         MPC_NS(mpc_session_find)
#define mpc_session_get          MPC_NS(mpc_session_get)
#define mpc_session_keyed_id     MPC_NS(mpc_session_keyed_id)
#define mpc_session_solve        MPC_NS(mpc_session_solve)
#define mpc_sessions_doubles     MPC_NS(mpc_sessions_doubles)
#define mpc_sessions_init        MPC_NS(mpc_sessions_init)
#define mpc_udp_handle           MPC_NS(mpc_udp_handle)

/* mpc_server.h */
#define mpc_server_close           MPC_NS(mpc_server_close)
#define mpc_server_default_options MPC_NS(mpc_server_default_options)
#define mpc_server_memory_needed   MPC_NS(mpc_server_memory_needed)
#define mpc_server_open            MPC_NS(mpc_server_open)
#define mpc_server_run             MPC_NS(mpc_server_run)

/* mpc_server_cli.h */
#define mpc_server_main MPC_NS(mpc_server_main)
#endif /* MPC_PREFIX */
#endif /* MPC_NAMESPACE_H */
