"""The clients of the solver server against the real generated flagship server.

The flagship's ``uav_nav_server`` (built once per session, tests/conftest.py)
is started on free loopback ports. For the same request (parameter and
initial guess, then a warm-started solve) every client must get the same
bits as the in-process solve doing the same sequence:

* Python's UdpClient and TcpClient (codegen/client.py), and a client between
  two solves of another (warm starts are per client);
* the C client (clients/c/mpc_client.h) through clients/c/example.c over UDP,
  and through a small probe program over TCP; the probe also checks the C
  encoder and decoders against the hex vectors of docs/PROTOCOL.md 3.7;
* the Go client (clients/go) through its mpcsolve command over UDP and TCP,
  and its own ``go test`` (which reads the same vectors from the doc).

Error replies (wrong parameter count: 3003, wrong initial guess length: 1600)
must reach each client with the server's code. The server's time budget is
lifted when the server accepts --time-budget-ms (and in-process likewise), so
that the comparison cannot depend on timing; otherwise a sequence that ran
out of time on either side is repeated (a few times at most).
"""
from __future__ import annotations

import json
import re
import shutil
import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from codegen.client import ServerError, TcpClient, UdpClient
from support import cc_compile, run
from support.flagship_server import (ATTEMPTS, CLIENTS_C, CLIENTS_GO, HOST, KEY, OUT_OF_TIME, PROTOCOL_MD, STATUS,
                                     c_values, doc_vectors, free_port, go_solve, need_cc, parse_example,
                                     ref_sequence, same_sequence)

import codegen


# ---------------------------------------------------------------- Python clients

def test_python_clients_same_bits_as_in_process(server, reference, cases, flagship_folder):
    manifest = flagship_folder / "manifest.json"
    with UdpClient(HOST, server.udp, timeout=5.0, manifest=manifest) as udp:
        tcp = TcpClient(HOST, server.tcp, timeout=10.0, manifest=manifest)
        for c in cases:
            steps = [(c["p"], c["z0"]), (c["p2"], None)]
            for client in (udp, tcp):
                same_sequence(lambda: [client.solve(p, initial_guess=z) for p, z in steps],
                               lambda: ref_sequence(reference, steps))
                # an initial penalty, then a warm start
                same_sequence(lambda: [client.solve(c["p"], initial_guess=c["z0"], initial_penalty=100.0),
                                        client.solve(c["p2"])],
                               lambda: [reference.solve(c["p"], initial_guess=c["z0"], initial_penalty=100.0),
                                        reference.solve(c["p2"])])
    # the warm start is the client's own: another client (TCP from another address) between
    # two solves of a UDP client starts from a reset solver and leaves the UDP client's alone
    sources = iter(range(20, 250))
    for c in cases:
        def client_sequence():
            with UdpClient(HOST, server.udp, timeout=5.0) as a:
                b = TcpClient(HOST, server.tcp, timeout=10.0, source="127.0.0.%d" % next(sources))
                return [a.solve(c["p"], initial_guess=c["z0"]), b.solve(c["p2"]), a.solve(c["p"])]

        def reference_sequence():
            reference.reset()
            r1 = reference.solve(c["p"], initial_guess=c["z0"])
            reference.reset()
            r2 = reference.solve(c["p2"])
            reference.reset()
            # the server's warm start: the client's own last solution shifted by one stage
            z = np.concatenate([r1.solution[reference.nu:], r1.solution[-reference.nu:]])
            return [r1, r2, reference.solve(c["p"], initial_guess=z)]

        same_sequence(client_sequence, reference_sequence)


def test_python_clients_error_codes_keep_warm_start(server, reference, cases):
    c = cases[1]
    with UdpClient(HOST, server.udp, timeout=5.0) as udp:
        tcp = TcpClient(HOST, server.tcp, timeout=10.0)
        for client in (udp, tcp):
            def sequence():
                out = [client.solve(c["p"], initial_guess=c["z0"])]
                with pytest.raises(ServerError) as e:
                    client.solve(c["p"][:-1])
                assert e.value.code == 3003
                assert e.value.message == "wrong number of parameters: provided 76, expected 77"
                with pytest.raises(ServerError) as e:
                    client.solve(c["p"], initial_guess=c["z0"][:3])
                assert e.value.code == 1600
                out.append(client.solve(c["p2"]))  # rejected requests changed nothing
                return out
            same_sequence(sequence, lambda: ref_sequence(reference, [(c["p"], c["z0"]), (c["p2"], None)]))
        assert udp.ping() == {"name": "uav_nav", "np": 77, "nz": 120, "ny": 600, "nu": 3}
        assert tcp.ping(5) == 5


def test_violation_fields_and_range_errors_over_both_protocols(server, reference, cases, uav):
    """max_violation, group_violations and constraints_met arrive over UDP and TCP as in process;
    a parameter outside its block's range is refused with error 3004 naming the slot, and the
    next solve is unaffected."""
    man = json.loads((Path(reference.folder) / "manifest.json").read_text())
    bad = list(uav.parameter([0.0] * 8, [6.0, 0, 1, 0, 0, 0, 0, 0], circles=[[1.5, 0.0, 1e200]]))
    with UdpClient(HOST, server.udp, timeout=5.0, manifest=man) as udp:
        tcp = TcpClient(HOST, server.tcp, timeout=10.0, manifest=man)
        for client in (udp, tcp):
            for c in cases[:3]:
                reference.reset()
                want = reference.solve(c["p"], initial_guess=c["z0"])
                got = client.solve(c["p"], initial_guess=c["z0"])
                assert got.solution.tobytes() == want.solution.tobytes()
                assert got.max_violation == want.max_violation
                assert got.group_violations == want.group_violations
                assert got.constraints_met == want.constraints_met
            with pytest.raises(ServerError) as e:
                client.solve(bad)
            assert e.value.code == 3004
            assert "parameter[24] (circles slot 0 (r))" in e.value.message and "1e+200" in e.value.message
            reference.reset()
            c = cases[0]
            assert client.solve(c["p"], initial_guess=c["z0"]).solution.tobytes() == \
                reference.solve(c["p"], initial_guess=c["z0"]).solution.tobytes()


def test_python_clients_u0(server, reference, cases, flagship_folder):
    """result.u0 is the first nu solution values over both protocols, as in process."""
    c = cases[2]
    want = reference.solve(c["p"], initial_guess=c["z0"]).u0
    assert want.shape == (3,)
    manifest = flagship_folder / "manifest.json"
    with UdpClient(HOST, server.udp, timeout=5.0) as udp:
        clients = [udp, TcpClient(HOST, server.tcp, timeout=10.0, manifest=manifest),
                   TcpClient(HOST, server.tcp, timeout=10.0, nu=3)]
        for client in clients:
            for attempt in range(ATTEMPTS):
                r = client.solve(c["p"], initial_guess=c["z0"])
                if r.exit_status != OUT_OF_TIME:
                    break
            assert r.u0.tobytes() == want.tobytes() == r.solution[:3].tobytes(), type(client).__name__
    bare = TcpClient(HOST, server.tcp, timeout=10.0).solve(c["p"], initial_guess=c["z0"])
    with pytest.raises(codegen.SolverError, match="u0 needs the number of inputs per stage"):
        bare.u0


# ---------------------------------------------------------------- C client



def test_c_example_same_bits_as_in_process(server, reference, cases, c_example):
    for c in cases[:4]:
        def client():
            r = subprocess.run([str(c_example), "-p", str(server.udp), "-t", "5000", "-g", "-z", "-n", "2"],
                               input=c_values(c["p"], c["z0"]), capture_output=True, text=True, timeout=30)
            assert r.returncode == 0, r.stdout + r.stderr
            assert r.stdout.splitlines()[0] == "pong uav_nav np 77 nz 120 ny 600 nu 3"
            res = parse_example(r.stdout)
            for x in res:
                assert x.pop("u0") == x["solution"][:3]  # u_0 first
            return res
        same_sequence(client, lambda: ref_sequence(reference, [(c["p"], c["z0"]), (c["p"], None)]))
    # the parameter on the command line, warm start
    r = run([c_example, "-p", server.udp, "-t", "5000", *[repr(v) for v in cases[0]["p"]]], timeout=30)
    assert r.returncode == 0 and re.search(r"^u0( \S+){3}$", r.stdout, re.M), r.stdout + r.stderr


def test_c_example_error_reply(server, c_example, cases):
    r = run([c_example, "-p", server.udp, "-t", "5000", *[repr(v) for v in cases[0]["p"][:70]]], timeout=30)
    assert r.returncode == 3, r.stdout + r.stderr
    assert "error 3003: wrong number of parameters: provided 70, expected 77" in r.stdout
    r = subprocess.run([str(c_example), "-p", str(server.udp), "-t", "5000", "-g"],
                       input=c_values(cases[0]["p"][:76], cases[0]["z0"]), capture_output=True, text=True, timeout=30)
    assert r.returncode == 3 and "error 3003: wrong number of parameters: provided 76" in r.stdout, r.stdout


def test_c_example_timeout_without_server(c_example):
    port = free_port(socket.SOCK_DGRAM)  # nothing listens: no reply (or a refused port)
    t0 = time.monotonic()
    r = run([c_example, "-p", port, "-t", "200", "1", "2"], timeout=30)
    assert r.returncode == 1 and ("timeout" in r.stderr or "socket error" in r.stderr), r.stderr
    assert time.monotonic() - t0 < 5




PROBE_C = r"""
#include "mpc_client.h"
%(vectors)s
static int fails = 0;
#define CHECK(c) do { if (!(c)) { printf("FAIL line %%d: %%s\n", __LINE__, #c); ++fails; } } while (0)

static int vectors(void) {
    uint8_t b[256];
    double p[3] = {1.0, -2.0, 0.5}, z0[4] = {0, 0, 0, 0}, p2[2] = {1.0, 2.0}, z[4], y[1];
    mpcc_request req;
    mpcc_result res;
    mpcc_error err;
    mpcc_pong pong;
    long n = mpcc_encode_ping(b, sizeof b, 42);
    CHECK(n == (long)sizeof v_ping && memcmp(b, v_ping, sizeof v_ping) == 0);
    memset(&req, 0, sizeof req);
    req.parameter = p; req.np = 3; req.initial_guess = z0; req.nz0 = 4;
    req.has_penalty = 1; req.initial_penalty = 100.0;
    n = mpcc_encode_solve(b, sizeof b, 7, &req);
    CHECK(n == (long)sizeof v_solve_request && memcmp(b, v_solve_request, sizeof v_solve_request) == 0);
    CHECK(mpcc_encode_solve(b, 40, 7, &req) == MPCC_E_BUFFER);
    memset(&req, 0, sizeof req);
    req.parameter = p2; req.np = 2;
    n = mpcc_encode_solve(b, sizeof b, 9, &req);
    CHECK(n == (long)sizeof v_solve_request_wrong_count &&
          memcmp(b, v_solve_request_wrong_count, sizeof v_solve_request_wrong_count) == 0);
    CHECK(mpcc_decode_pong(v_pong, sizeof v_pong, &pong, &err) == MPCC_OK);
    CHECK(pong.request_id == 42 && pong.np == 3 && pong.nz == 4 && pong.ny == 1 && pong.nu == 2 &&
          strcmp(pong.name, "fake") == 0);
    mpcc_result_init(&res, z, 4, y, 1);
    CHECK(mpcc_decode_solve_reply(v_solve_reply, sizeof v_solve_reply, &res, &err) == MPCC_OK);
    CHECK(res.request_id == 7 && res.status == 0 && res.num_outer_iterations == 1 &&
          res.num_inner_iterations == 3 && res.nz == 4 && res.ny == 1 && res.nu == 2);
    CHECK(res.last_problem_norm_fpr == 1e-6 && res.delta_y_norm_over_c == 0 && res.f2_norm == 0 &&
          res.cost == 6.25 && res.penalty == 100 && res.solve_time_ms == 0.25);
    CHECK(z[0] == 1.0 && z[1] == -2.0 && z[2] == 0.5 && z[3] == -1.0 && y[0] == 0.5);
    CHECK(res.ngroups == 1 && res.constraints_met == 1 && res.max_violation == 0.0 && res.group_violations[0] == 0.0);
    CHECK(res.stationarity == 0.0625 && res.complementarity == 0.125);
    mpcc_result_init(&res, z, 3, y, 1);
    CHECK(mpcc_decode_solve_reply(v_solve_reply, sizeof v_solve_reply, &res, &err) == MPCC_E_BUFFER);
    mpcc_result_init(&res, z, 4, y, 1);
    CHECK(mpcc_decode_solve_reply(v_solve_reply, sizeof v_solve_reply - 1, &res, &err) == MPCC_E_PROTOCOL);
    CHECK(mpcc_decode_solve_reply(v_error_reply, sizeof v_error_reply, &res, &err) == MPCC_E_SERVER);
    CHECK(err.request_id == 9 && err.code == 3003 &&
          strcmp(err.message, "wrong number of parameters: provided 2, expected 3") == 0);
    CHECK(mpcc_decode_pong(v_error_reply_version, sizeof v_error_reply_version, &pong, &err) == MPCC_E_SERVER);
    CHECK(err.request_id == 5 && err.code == 1001 &&
          strcmp(err.message, "unsupported protocol version 2 (this server speaks 1)") == 0);
    CHECK(mpcc_decode_pong(v_solve_reply, sizeof v_solve_reply, &pong, &err) == MPCC_E_PROTOCOL);
    {   /* authentication (section 6): key 00 01 .. 1f, client id 0x0102030405060708,
           epoch 0x1122334455667788, counter 1 */
        uint8_t key[32], a[128];
        uint64_t counter = 0, client = 0, epoch = 0;
        int i;
        for (i = 0; i < 32; ++i) key[i] = (uint8_t)i;
        n = mpcc_encode_ping(a, sizeof a, 42);
        n = mpcc_sign_datagram(key, a, (size_t)n, sizeof a, 0x0102030405060708ull, 0x1122334455667788ull, 1);
        CHECK(n == (long)sizeof v_auth_ping && memcmp(a, v_auth_ping, sizeof v_auth_ping) == 0);
        memcpy(a, v_auth_pong, sizeof v_auth_pong);
        n = mpcc_verify_datagram(key, a, sizeof v_auth_pong, &client, &epoch, &counter);
        CHECK(n == (long)sizeof v_pong && counter == 1 && memcmp(a, v_pong, sizeof v_pong) == 0);
        CHECK(client == 0x0102030405060708ull && epoch == 0x1122334455667788ull);
        memcpy(a, v_auth_pong, sizeof v_auth_pong);
        a[20] ^= 1;
        CHECK(mpcc_verify_datagram(key, a, sizeof v_auth_pong, NULL, NULL, &counter) == -1);
        key[0] = 1;
        memcpy(a, v_auth_pong, sizeof v_auth_pong);
        CHECK(mpcc_verify_datagram(key, a, sizeof v_auth_pong, NULL, NULL, &counter) == -1);
        CHECK(mpcc_weak_key(key) == 0);           /* 32 different bytes (key[0] = 1 repeats one) */
        memset(key, 0, 32);
        CHECK(mpcc_weak_key(key) == 1);           /* all zeros */
        for (i = 0; i < 32; ++i) key[i] = (uint8_t)((i & 15) * 17);
        CHECK(mpcc_weak_key(key) == 1);           /* one half repeated */
    }
    printf("vectors %%s\n", fails ? "FAILED" : "ok");
    return fails ? 1 : 0;
}

static double vals[1024], sol[1024], mult[1024];
static char work[200000];

/* probe tcp|tcpkey PORT NP [values...]: TCP ping, then solve with the first NP values as the
   parameter and the rest (if any) as the initial guess, then a warm solve with the same parameter;
   tcpkey signs with the key 00 01 .. 1f. */
static int tcp(int argc, char **argv) {
    mpcc_key key, *kp = NULL;
    uint16_t port = (uint16_t)atoi(argv[2]);
    uint32_t np = (uint32_t)atoi(argv[3]), i, k;
    int n = argc - 4, pong = 0, rc;
    mpcc_request req;
    mpcc_result res;
    mpcc_error err;
    for (i = 0; i < (uint32_t)n; ++i) vals[i] = strtod(argv[4 + i], NULL);
    if (strcmp(argv[1], "tcpkey") == 0) {
        uint8_t raw[32];
        for (i = 0; i < 32; ++i) raw[i] = (uint8_t)i;
        mpcc_key_init(&key, raw);
        kp = &key;
    }
    rc = mpcc_tcp_ping_key("127.0.0.1", port, 5000, kp, 17, &pong);
    printf("ping %%d %%d\n", rc, pong);
    memset(&req, 0, sizeof req);
    req.parameter = vals; req.np = np;
    if ((uint32_t)n > np) { req.initial_guess = vals + np; req.nz0 = (uint32_t)n - np; }
    for (k = 0; k < 2; ++k) {
        mpcc_result_init(&res, sol, 1024, mult, 1024);
        rc = mpcc_tcp_solve_key("127.0.0.1", port, 10000, kp, &req, &res, &err, work, sizeof work);
        if (rc == MPCC_E_SERVER) { printf("error %%u: %%s\n", (unsigned)err.code, err.message); return 3; }
        if (rc != MPCC_OK) { printf("failed %%s\n", mpcc_strerror(rc)); return 1; }
        printf("status %%u %%s outer %%u inner %%u fpr %%.17g f2_norm %%.17g cost %%.17g penalty %%.17g\n",
               (unsigned)res.status, mpcc_status_name(res.status), (unsigned)res.num_outer_iterations,
               (unsigned)res.num_inner_iterations, res.last_problem_norm_fpr, res.f2_norm, res.cost, res.penalty);
        printf("z");
        for (i = 0; i < res.nz; ++i) printf(" %%.17g", sol[i]);
        printf("\n");
        req.initial_guess = NULL; req.nz0 = 0;
    }
    return 0;
}

int main(int argc, char **argv) {
    if (argc > 3 && (strcmp(argv[1], "tcp") == 0 || strcmp(argv[1], "tcpkey") == 0)) return tcp(argc, argv);
    return vectors();
}
"""


@pytest.fixture(scope="module")
def c_probe(tmp_path_factory) -> Path:
    need_cc()
    vecs = doc_vectors()
    arrays = "\n".join("static const uint8_t v_%s[] = {%s};" % (name.replace("-", "_"),
                                                                 ", ".join(str(b) for b in data))
                       for name, data in vecs.items())
    d = tmp_path_factory.mktemp("c_probe")
    src = d / "probe.c"
    src.write_text(PROBE_C % {"vectors": arrays})
    return cc_compile([src], d / "probe", extra=["-O1"], include=[CLIENTS_C], libs=())


def test_c_client_against_doc_vectors(c_probe):
    r = run([c_probe], timeout=30)
    assert r.returncode == 0 and "vectors ok" in r.stdout, r.stdout + r.stderr


def test_c_client_header_compiles_cleanly(tmp_path):
    """Strict C99 with gcc and clang, and C++11 with g++, when present (the header must not depend on one)."""
    body = '#include "mpc_client.h"\nint main(void) { return mpcc_get_u16((const uint8_t *)"\\1\\0") == 1 ? 0 : 1; }\n'
    done = 0
    for cc, std, ext in (("gcc", "-std=c99", "c"), ("clang", "-std=c99", "c"), ("g++", "-std=c++11", "cpp")):
        if shutil.which(cc) is None:
            continue
        src = tmp_path / f"inc.{ext}"
        src.write_text(body)
        extra = ["-Wstrict-prototypes"] if ext == "c" else []
        r = run([cc, std, "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wshadow", *extra,
                 f"-I{CLIENTS_C}", src, "-o", tmp_path / f"inc_{cc}"], timeout=60)
        assert r.returncode == 0, r.stderr
        assert run([tmp_path / f"inc_{cc}"]).returncode == 0
        done += 1
    if not done:
        pytest.skip("neither gcc nor clang")


def test_c_tcp_helper_same_bits_as_in_process(server, reference, cases, c_probe):
    c = cases[3]

    def client():
        r = run([c_probe, "tcp", server.tcp, len(c["p"]), *[repr(v) for v in c["p"] + c["z0"]]], timeout=60)
        assert r.returncode == 0, r.stdout + r.stderr
        assert r.stdout.splitlines()[0] == "ping 0 17"
        return parse_example(r.stdout)
    same_sequence(client, lambda: ref_sequence(reference, [(c["p"], c["z0"]), (c["p"], None)]))
    r = run([c_probe, "tcp", server.tcp, 3, 1, 2, 3], timeout=60)
    assert r.returncode == 3 and "error 3003: wrong number of parameters: provided 3, expected 77" in r.stdout


# ---------------------------------------------------------------- Go client


def test_go_unit_tests_against_doc_vectors(go_env):
    r = run([go_env["GO"], "test", "-count=1", "./..."], cwd=CLIENTS_GO, env=go_env, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert re.search(r"^ok\s+mpcclient\s", r.stdout, re.M), r.stdout



def test_go_command_same_bits_as_in_process(server, reference, cases, go_cmd):
    for proto, addr in (("-udp", f"{HOST}:{server.udp}"), ("-tcp", f"{HOST}:{server.tcp}")):
        for c in cases[:4]:
            req = {"parameter": c["p"], "initial_guess": c["z0"]}
            if c is cases[1]:
                req["initial_penalty"] = 100.0

            def client():
                r = go_solve(go_cmd, [proto, addr, "-timeout", "10s", "-n", "2", "-ping"], req)
                assert r.returncode == 0, r.stdout + r.stderr
                lines = [json.loads(x) for x in r.stdout.splitlines()]
                if proto == "-udp":
                    assert lines[0] == {"name": "uav_nav", "np": 77, "nz": 120, "ny": 600, "nu": 3}
                    assert all(x["nu"] == 3 for x in lines[1:])
                else:
                    assert lines[0] == {"Pong": 1}
                for x in lines[1:]:
                    assert STATUS[x.pop("status")] == x["exit_status"]
                    x.pop("solve_time_ms"), x.pop("nu", None)
                    # the default (augmented Lagrangian) hands back its multipliers, which start
                    # from 0 on every solve: not part of the in-process comparison
                    assert len(x.pop("lagrange_multipliers")) == 600
                return lines[1:]
            same_sequence(client, lambda: [reference.solve(c["p"], initial_guess=c["z0"],
                                                            initial_penalty=req.get("initial_penalty")),
                                            reference.solve(c["p"])])


def test_go_command_error_replies(server, cases, go_cmd):
    p = cases[0]["p"]
    for proto, addr in (("-udp", f"{HOST}:{server.udp}"), ("-tcp", f"{HOST}:{server.tcp}")):
        r = go_solve(go_cmd, [proto, addr, "-timeout", "10s"], {"parameter": p[:-2]})
        assert r.returncode == 3, r.stdout + r.stderr
        assert json.loads(r.stdout) == {"type": "Error", "code": 3003,
                                        "message": "wrong number of parameters: provided 75, expected 77"}
        r = go_solve(go_cmd, [proto, addr, "-timeout", "10s"], {"parameter": p, "initial_guess": [0.0] * 7})
        assert r.returncode == 3 and json.loads(r.stdout)["code"] == 1600, r.stdout + r.stderr
    # plain numbers on the command line
    r = subprocess.run([str(go_cmd), "-udp", f"{HOST}:{server.udp}", *map(repr, p)], capture_output=True,
                       text=True, timeout=30)
    assert r.returncode == 0 and len(json.loads(r.stdout)["solution"]) == 120, r.stdout + r.stderr



def test_all_clients_with_a_key_same_bits(keyed_server, reference, cases, c_example, c_probe, go_cmd):
    """Python, C and Go clients given the key, over UDP and TCP, get the in-process bits from a
    keyed server; without the key or with another one they get nothing solved."""
    c = cases[0]
    ref = lambda: ref_sequence(reference, [(c["p"], c["z0"]), (c["p"], None)])  # noqa: E731
    for make in (lambda: UdpClient(HOST, keyed_server.udp, timeout=5.0, key=KEY),
                 lambda: TcpClient(HOST, keyed_server.tcp, timeout=10.0, key=KEY)):
        def client():
            k = make()
            return [k.solve(c["p"], initial_guess=c["z0"]), k.solve(c["p"])]
        same_sequence(client, ref)

    def c_client():
        r = subprocess.run([str(c_example), "-p", str(keyed_server.udp), "-k", str(keyed_server.key_file),
                            "-t", "5000", "-g", "-z", "-n", "2"], input=c_values(c["p"], c["z0"]),
                           capture_output=True, text=True, timeout=30)
        assert r.returncode == 0, r.stdout + r.stderr
        res = parse_example(r.stdout)
        for x in res:
            x.pop("u0")
        return res
    same_sequence(c_client, ref)

    def c_tcp_client():
        r = run([c_probe, "tcpkey", keyed_server.tcp, len(c["p"]), *[repr(v) for v in c["p"] + c["z0"]]],
                timeout=60)
        assert r.returncode == 0, r.stdout + r.stderr
        assert r.stdout.splitlines()[0] == "ping 0 17"
        return parse_example(r.stdout)
    same_sequence(c_tcp_client, ref)
    r = run([c_probe, "tcp", keyed_server.tcp, 3, 1, 2, 3], timeout=60)  # no key
    assert r.returncode == 3 and "error 1003: authentication required" in r.stdout, r.stdout
    for proto, addr in (("-udp", f"{HOST}:{keyed_server.udp}"), ("-tcp", f"{HOST}:{keyed_server.tcp}")):
        def go_client():
            r = go_solve(go_cmd, [proto, addr, "-key", str(keyed_server.key_file), "-timeout", "10s", "-n", "2"],
                          {"parameter": c["p"], "initial_guess": c["z0"]})
            assert r.returncode == 0, r.stdout + r.stderr
            lines = [json.loads(x) for x in r.stdout.splitlines()]
            for x in lines:
                x.pop("status"), x.pop("solve_time_ms"), x.pop("nu", None), x.pop("lagrange_multipliers")
            return lines
        same_sequence(go_client, ref)
    # without the key: refused (TCP 1003; UDP solve 1003 "tag required"); with another key: wrong tag
    with pytest.raises(ServerError) as e:
        TcpClient(HOST, keyed_server.tcp).solve(c["p"])
    assert e.value.code == 1003
    with pytest.raises(ServerError) as e:
        UdpClient(HOST, keyed_server.udp, timeout=2.0).solve(c["p"])
    assert e.value.code == 1003 and e.value.message == "tag required"
    other = keyed_server.key_file.parent / "other.key"
    other.write_text(bytes(range(100, 132)).hex())
    r = subprocess.run([str(c_example), "-p", str(keyed_server.udp), "-k", str(other), "-t", "2000",
                        *[repr(v) for v in c["p"]]], capture_output=True, text=True, timeout=30)
    # the server's refusal cannot be signed with the client's key: reported, not believed
    assert r.returncode == 1 and "not believed: 1003 wrong tag" in r.stderr, r.stdout + r.stderr
    r = go_solve(go_cmd, ["-tcp", f"{HOST}:{keyed_server.tcp}", "-key", str(other)], {"parameter": c["p"]})
    assert r.returncode == 1 and "not believed: 1003" in r.stderr, r.stdout + r.stderr
