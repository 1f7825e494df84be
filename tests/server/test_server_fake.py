"""End-to-end tests of the solver server (runtime_c/mpc_server.c) over real
loopback sockets, with the fake solver of tests/c/fake_solver.c.

The server program is compiled here with cc (address and undefined-behaviour
sanitizers when the compiler supports them), started on free loopback ports
and exercised over TCP (OpEn-compatible JSON) and UDP (binary datagrams).
Every test bounds its loops and sockets with timeouts.
"""

import json
import math
import os
import re
import signal
import socket
import struct
import subprocess
import threading
import time
from pathlib import Path

import pytest

from support import ROOT
from support.fake_server import (HOST, NET_SOURCES, READ_TIMEOUT_MS, RT, SAN_ENV, TC, Server, assert_healthy,
                                 compile_program, decode_reply, free_port_pair, tcp_json, tcp_raw, udp_call,
                                 udp_header, udp_solve_msg)

FIELD_ORDER = ["exit_status", "num_outer_iterations", "num_inner_iterations",
               "last_problem_norm_fpr", "delta_y_norm_over_c", "f2_norm", "solve_time_ms",
               "penalty", "solution", "lagrange_multipliers", "cost",
               "max_violation", "group_violations", "constraints_met", "stationarity",
               "complementarity"]


@pytest.fixture(scope="module")
def build_dir(tmp_path_factory):
    """A temporary directory holding the compiled programs."""
    return tmp_path_factory.mktemp("server_fake")


@pytest.fixture(scope="module")
def server(server_bin, build_dir):
    """A fake-solver server shared by the tests of this module."""
    s = Server(server_bin, build_dir)
    yield s
    code = s.stop()
    err = s.stderr_text()
    assert "Sanitizer" not in err and "runtime error" not in err, err
    assert code == 0, "exit code %r, stderr: %s" % (code, err)


# ---------------------------------------------------------------- tests

def test_c_unit_tests(build_dir):
    """The C unit tests (JSON parser, SHA-256 and HMAC vectors, datagram codec, document
    vectors) pass."""
    exe_json = build_dir / "test_json"
    exe_proto = build_dir / "test_protocol"
    compile_program(exe_json, [TC / "test_json.c", RT / "json.c"])
    compile_program(exe_proto, [TC / "test_protocol.c", TC / "fake_solver.c"] + NET_SOURCES)
    env = dict(os.environ)
    env.update(SAN_ENV)
    r = subprocess.run([str(exe_json)], capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 0, r.stdout + r.stderr
    exe_auth = build_dir / "test_auth"
    compile_program(exe_auth, [TC / "test_auth.c", RT / "mpc_auth.c"])
    r = subprocess.run([str(exe_auth)], capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 0 and "0 failures" in r.stdout, r.stdout + r.stderr
    r = subprocess.run([str(exe_proto), str(ROOT / "docs" / "PROTOCOL.md")],
                       capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "0 failures" in r.stdout


#: the server's layers, bottom first (docs/DESIGN.md): a file includes only its own layer's and
#: lower layers' headers
SERVER_LAYERS = [["json", "mpc_auth", "mpc_types", "mpc_namespace", "mpc_prefix"],
                 ["mpc_protocol"], ["mpc_session"], ["mpc_server", "mpc_server_cli"]]


def test_server_layers_depend_one_way():
    """Codec and authentication, sessions, transport: no runtime file includes a header of a
    layer above its own, and the codec and the sessions touch no socket."""
    rank = {name: i for i, layer in enumerate(SERVER_LAYERS) for name in layer}
    seen = 0
    for path in sorted(RT.glob("*.[ch]")):
        if path.stem not in rank:
            continue
        text = path.read_text()
        for inc in re.findall(r'^#include "([a-z_]+)\.h"', text, flags=re.M):
            assert inc in rank, (path.name, inc)
            assert rank[inc] <= rank[path.stem], f"{path.name} includes {inc}.h, a layer above"
            seen += 1
        if path.stem in ("json", "mpc_auth", "mpc_protocol", "mpc_session"):
            for word in ("<sys/socket.h>", "<poll.h>", "recvmsg(", "sendto(", "socket("):
                assert word not in text, (path.name, word)
    assert seen >= 12


def test_c_session_tests(build_dir):
    """The C tests of the authentication policy (epochs, counter window, source binding,
    forgetting) and of the sessions (admission, queueing bound, per-client warm starts, the
    client table), called as the transport calls them, without sockets, under the sanitizers."""
    exe = build_dir / "test_session"
    compile_program(exe, [TC / "test_session.c", TC / "fake_solver.c"] + NET_SOURCES)
    env = dict(os.environ)
    env.update(SAN_ENV)
    r = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "0 failures" in r.stdout and "runtime error" not in r.stderr, r.stdout + r.stderr
    checks = int(re.search(r"test_session: (\d+) checks", r.stdout).group(1))
    assert checks >= 90, r.stdout


def test_ping_both_protocols(server):
    """Ping gets Pong over TCP (same integer) and a pong with the dimensions over UDP."""
    assert tcp_json(server.tcp_port, '{"Ping": 1}') == {"Pong": 1}
    assert tcp_json(server.tcp_port, {"Ping": -2147483648}) == {"Pong": -2147483648}
    r = udp_call(server.udp_port, udp_header(2, 99))
    assert r == {"kind": "pong", "id": 99, "np": 3, "nz": 4, "ny": 1, "nu": 2, "name": "fake"}


def test_run_fields_in_open_order(server):
    """A Run reply carries OpEn's fields in OpEn's order, with the right values."""
    raw = tcp_raw(server.tcp_port, json.dumps(
        {"Run": {"parameter": [1.5, -2, 0.25], "initial_guess": [0, 0, 0, 0],
                 "initial_lagrange_multipliers": [2.0], "initial_penalty": 50}}).encode())
    d = json.loads(raw)
    assert list(d.keys()) == FIELD_ORDER
    assert d["solution"] == [1.5, -2.0, 0.25, -0.5]
    assert d["lagrange_multipliers"] == [3.0]
    assert d["penalty"] == 50.0
    assert d["num_inner_iterations"] == 3 and d["num_outer_iterations"] == 1
    assert d["cost"] == 1.5 ** 2 + 4 + 0.0625 + 0.25
    assert b"NaN" not in raw and b"Infinity" not in raw


def test_warm_start_and_rejected_request_changes_nothing(server):
    """Without a guess the previous solution shifted by one stage is the start; a rejected
    request leaves it alone."""
    d = tcp_json(server.tcp_port, {"Run": {"parameter": [1, 2, 3]}})
    d = tcp_json(server.tcp_port, {"Run": {"parameter": [1, 2, 3]}})
    assert d["cost"] == 4.0 + 1.0  # started from the last solution (1, 2, 3, 3) shifted: (3, 3, 3, 3)
    bad = tcp_json(server.tcp_port, {"Run": {"parameter": [5, 5],
                                             "initial_guess": [9, 9, 9, 9]}})
    assert bad["code"] == 3003
    bad = udp_call(server.udp_port, udp_solve_msg(5, [1, 2, float("nan")], z0=[9, 9, 9, 9]))
    assert bad["code"] == 1800
    d = tcp_json(server.tcp_port, {"Run": {"parameter": [1, 2, 3], "initial_guess": None}})
    assert d["cost"] == 5.0
    # the warm start is the client's own: a new UDP client starts from the reset solver
    # (zeros), without an explicit guess (2 inner iterations in the fake solver)
    r = udp_call(server.udp_port, udp_solve_msg(6, [1, 2, 3]))
    assert r["cost"] == 23.0 and r["inner"] == 2


@pytest.mark.parametrize("text, code, fragment", [
    ('{"Run": {"parameter": [1, 2 3]}}', 1000, "expected ',' or ']' at byte 28"),
    ('{"Run": {"parameter": [1, 2, 3]', 1000, "unexpected end of input at byte 31"),
    ('{"Run" {"parameter": [1, 2, 3]}}', 1000, "expected ':' at byte 7"),
    ('{"Run": {"parameter": [1, 2, 3],}}', 1000, "trailing comma"),
    ('{"Run": {"parameter": [1, 2, NaN]}}', 1000, "NaN and Infinity"),
    ('{"Run": {"parameter": [1, 2, -Infinity]}}', 1000, "NaN and Infinity"),
    ('{"Run": {"parameter": [1, 2, 1e999]}}', 1000, "number out of range"),
    ('{"Run": {"parameter": [1, 2, 01]}}', 1000, "leading zeros"),
    ('{"Run": {"parameter": [1, 2, 0x1]}}', 1000, "invalid number"),
    ('{"Run": {"parameter": [1, 2, +1]}}', 1000, "'+' is not allowed"),
    ('{"Run": {"parameter": [1, 2, "3"]}}', 1000, "parameter[2] must be a number"),
    ('{"Run": {"parameter": [1, 2, 3], "initial_y": [1]}}', 1000, "unknown field 'initial_y'"),
    ('{"run": {"parameter": [1, 2, 3]}}', 1000, "unknown variant 'run'"),
    ('{"Run": {}}', 1000, "missing field 'parameter'"),
    ('{"Ping": "x"}', 1000, "Ping expects a 32-bit integer"),
    ('', 1000, "unexpected end of input at byte 0"),
    ('\xff', 1000, "invalid request"),
    ('{"Run": {"parameter": [1, 2]}}', 3003, "wrong number of parameters: provided 2, expected 3"),
    ('{"Run": {"parameter": [1, 2, 3], "initial_guess": [1, 2, 3]}}', 1600,
     "initial guess has incompatible dimensions: provided 3, expected 4"),
    ('{"Run": {"parameter": [1, 2, 3], "initial_lagrange_multipliers": [1, 2]}}', 1700,
     "provided 2, expected 1"),
    ('{"Run": {"parameter": [1, 2, 3], "initial_penalty": -1}}', 1000, "must be positive"),
    ('{"Run": {"parameter": [999, 0, 0]}}', 2000, "problem solution failed"),
    ('{"Run": {"parameter": [777, 0, 0]}}', 2000, "non-finite solution[2]"),
])
def test_bad_json_requests(server, text, code, fragment):
    """Each malformed or wrong request gets its error code and a precise message."""
    data = text.encode("latin-1") if text == "\xff" else text.encode()
    d = json.loads(tcp_raw(server.tcp_port, data))
    assert d["type"] == "Error" and d["code"] == code, d
    assert fragment in d["message"], d
    assert_healthy(server)


def test_deeply_nested_json(server):
    """Deep nesting is refused without recursion or crash."""
    for text in ["[" * 100000, '{"Run": {"parameter": ' + "[" * 50000 + "]" * 50000 + "}}",
                 '{"Run": {"parameter": [1, 2, 3], "initial_guess": ' + "[" * 40 + "]" * 40 + "}}",
                 '{"a":' * 20000 + "1" + "}" * 20000]:
        d = tcp_json(server.tcp_port, text)
        assert d["type"] == "Error" and d["code"] == 1000, d
    assert_healthy(server)


def test_request_larger_than_limit(server):
    """A 10 MB request gets 'request larger than N bytes' and the connection is closed."""
    big = b'{"Run": {"parameter": [' + b"1.0, " * (2 * 1024 * 1024) + b"1.0]}}"
    assert len(big) > 10_000_000
    reply = tcp_raw(server.tcp_port, big, timeout=20)
    d = json.loads(reply)
    assert d["code"] == 1000
    assert d["message"] == "invalid request: request larger than 1048576 bytes"
    # a request just under the limit is parsed (and rejected for its length, 3003)
    n = (1024 * 1024 - 40) // 5
    near = b'{"Run": {"parameter": [' + b"1.0, " * n + b"1.0]}}"
    assert len(near) <= 1024 * 1024
    d = json.loads(tcp_raw(server.tcp_port, near, timeout=20))
    assert d["code"] == 3003 and ("provided %d," % (n + 1)) in d["message"]
    assert_healthy(server)


def test_udp_nan_inf_rejected(server):
    """NaN or Inf anywhere in a solve request gets error 1800 naming the field and index."""
    cases = [
        (udp_solve_msg(1, [1, float("nan"), 3]), "parameter[1] (NaN)"),
        (udp_solve_msg(2, [1, 2, float("-inf")]), "parameter[2] (Inf)"),
        (udp_solve_msg(3, [1, 2, 3], z0=[0, 0, 0, float("inf")]), "initial_guess[3]"),
        (udp_solve_msg(4, [1, 2, 3], y0=[float("nan")]), "initial_lagrange_multipliers[0]"),
        (udp_solve_msg(5, [1, 2, 3], q0=float("nan")), "initial_penalty"),
    ]
    for msg, fragment in cases:
        r = udp_call(server.udp_port, msg)
        assert r["kind"] == "error" and r["code"] == 1800, r
        assert fragment in r["message"], r
        assert r["id"] == struct.unpack_from("<I", msg, 8)[0]
    r = udp_call(server.udp_port, udp_solve_msg(6, [777, 0, 0]))
    assert r["code"] == 2000 and "non-finite" in r["message"]
    assert_healthy(server)


def test_udp_malformed_datagrams(server):
    """Truncated, oversized, wrong-magic, wrong-version, wrong-length datagrams all get an error."""
    good = udp_solve_msg(77, [1, 2, 3])
    cases = [
        (good[:3], 1000, 0, "shorter than the 16-byte header"),
        (good[:10], 1000, 0, "shorter than the 16-byte header"),
        (good[:14], 1000, 77, "shorter than the 16-byte header"),
        (good[:39], 1000, 77, "fixed part"),
        (good[:-1], 1000, 77, "need 64"),
        (good + b"\0" * 8, 1000, 77, "need 64"),
        (good + b"\0" * 60000, 1000, 77, "need 64"),
        (b"XPC1" + good[4:], 1000, 0, "bad magic"),
        (good[:4] + b"\x02" + good[5:], 1001, 77, "unsupported protocol version 2"),
        (good[:5] + b"\x07" + good[6:], 1000, 77, "unknown message type 0x07"),
        (good[:6] + b"\x00\x80" + good[8:], 1000, 77, "unknown flag bits"),
        (udp_header(2, 78) + b"x", 1000, 78, "ping datagram has 17 bytes"),
        (udp_solve_msg(79, [1, 2]), 3003, 79, "provided 2, expected 3"),
        (udp_solve_msg(80, [1, 2, 3], z0=[1, 2]), 1600, 80, "provided 2, expected 4"),
        (udp_solve_msg(81, [1, 2, 3], y0=[1, 2]), 1700, 81, "provided 2, expected 1"),
        (udp_solve_msg(82, [1, 2, 3], q0=0.0), 1000, 82, "must be positive"),
        (b"\0", 1000, 0, "shorter"),
    ]
    for msg, code, rid, fragment in cases:
        r = udp_call(server.udp_port, msg)
        assert r["kind"] == "error", (msg[:20], r)
        assert (r["code"], r["id"]) == (code, rid), (msg[:20], r)
        assert fragment in r["message"], (fragment, r)
    # an empty datagram gets an answer too
    r = udp_call(server.udp_port, b"")
    assert r["kind"] == "error" and r["id"] == 0
    assert_healthy(server)


def test_stalled_tcp_client_does_not_block_udp(server):
    """A client that sends half a request and stalls: UDP and other TCP clients are served,
    and the stalled client gets an error reply after the read timeout."""
    stalled = socket.create_connection((HOST, server.tcp_port), timeout=10)
    try:
        stalled.sendall(b'{"Run": {"parameter": [1, 2,')
        t0 = time.monotonic()
        answered = 0
        while time.monotonic() - t0 < READ_TIMEOUT_MS / 1000.0 * 0.6:
            r = udp_call(server.udp_port, udp_solve_msg(1000 + answered, [1, 2, 3]), timeout=0.5)
            assert r["kind"] == "solve" and r["z"] == [1, 2, 3, 3]
            answered += 1
        assert answered >= 10
        assert tcp_json(server.tcp_port, '{"Ping": 7}') == {"Pong": 7}
        stalled.settimeout(READ_TIMEOUT_MS / 1000.0 + 5)
        chunks = []
        while True:
            b = stalled.recv(4096)
            if not b:
                break
            chunks.append(b)
        elapsed = time.monotonic() - t0
        d = json.loads(b"".join(chunks))
        assert d["code"] == 1000 and "not complete within %d ms" % READ_TIMEOUT_MS in d["message"]
        assert READ_TIMEOUT_MS / 1000.0 * 0.9 <= elapsed <= READ_TIMEOUT_MS / 1000.0 + 3
    finally:
        stalled.close()
    assert_healthy(server)


def test_udp_burst_of_1000(server):
    """1000 datagrams sent back to back are all answered correctly (lost ones retried)."""
    n = 1000
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 1024 * 1024)
        s.settimeout(2.0)
        expected = {}
        msgs = {}
        for i in range(n):
            p = [float(i % 7), float(i % 5) - 2.0, float(i) / 100.0]
            expected[10000 + i] = [max(-10.0, min(10.0, v)) for v in
                                   (p[0], p[1], p[2], p[0] + p[1])]
            msgs[10000 + i] = udp_solve_msg(10000 + i, p, z0=[0, 0, 0, 0])
        got = {}
        first_pass = None
        for attempt in range(5):
            missing = [k for k in msgs if k not in got]
            if not missing:
                break
            for k in missing:
                s.sendto(msgs[k], (HOST, server.udp_port))
            deadline = time.monotonic() + 3.0
            while len(got) < n and time.monotonic() < deadline:
                try:
                    r, _ = s.recvfrom(65536)
                except socket.timeout:
                    break
                d = decode_reply(r)
                assert d["kind"] == "solve", d
                got[d["id"]] = d["z"]
            if first_pass is None:
                first_pass = len(got)
        assert len(got) == n, "answered %d of %d" % (len(got), n)
        for k, z in got.items():
            assert z == expected[k]
        # With room in the socket buffers (rmem_max >= 2 MiB) loopback loses nothing.
        try:
            rmem_max = int(Path("/proc/sys/net/core/rmem_max").read_text())
        except (OSError, ValueError):
            rmem_max = 0
        if rmem_max >= 2 * 1024 * 1024:
            assert first_pass >= 0.9 * n, "first pass answered only %d" % first_pass
    assert_healthy(server)


def test_sequential_and_parallel_connections_leak_no_fd(server):
    """200 sequential connections leak no fd; of 40 idle connections opened at once from one
    address (more than its 8 slots), the newest 8 are served and the older ones are shed
    (closed without a reply), also without a leak."""
    before = server.fd_count()
    for i in range(200):
        kind = i % 4
        if kind == 0:
            assert tcp_json(server.tcp_port, {"Ping": i}) == {"Pong": i}
        elif kind == 1:
            d = tcp_json(server.tcp_port, {"Run": {"parameter": [1, 2, 3]}})
            assert d["solution"] == [1, 2, 3, 3]
        elif kind == 2:
            assert tcp_json(server.tcp_port, "{bad")["code"] == 1000
        else:
            # connect and close without sending anything
            socket.create_connection((HOST, server.tcp_port), timeout=5).close()
    results = [None] * 40
    socks = [socket.create_connection((HOST, server.tcp_port), timeout=10) for _ in range(40)]

    time.sleep(0.3)  # the server accepts them all (shedding the oldest) before they send

    def finish(i, c):
        try:
            try:
                c.sendall(json.dumps({"Ping": i}).encode())
                c.shutdown(socket.SHUT_WR)
            except OSError:
                pass  # shed: already closed by the server
            data = b""
            while True:
                try:
                    b = c.recv(4096)
                except OSError:
                    break
                if not b:
                    break
                data += b
            results[i] = json.loads(data) if data else None
        finally:
            c.close()

    threads = [threading.Thread(target=finish, args=(i, c)) for i, c in enumerate(socks)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=20)
    assert results == [None] * 32 + [{"Pong": i} for i in range(32, 40)]
    deadline = time.monotonic() + 5
    while server.fd_count() != before and time.monotonic() < deadline:
        time.sleep(0.05)
    assert server.fd_count() == before
    assert_healthy(server)


def test_out_of_file_descriptors(server_bin, build_dir):
    """With too few fds for its 16 slots the server pauses accepting, then serves everyone."""
    s = Server(server_bin, build_dir, ["--max-per-address", "16"], fd_limit=14)
    try:
        socks = [socket.create_connection((HOST, s.tcp_port), timeout=10) for _ in range(24)]
        time.sleep(0.3)
        for i, c in enumerate(socks):
            c.sendall(json.dumps({"Ping": i}).encode())
            c.shutdown(socket.SHUT_WR)
        for i, c in enumerate(socks):
            data = b""
            while True:
                b = c.recv(4096)
                if not b:
                    break
                data += b
            c.close()
            assert json.loads(data) == {"Pong": i}
        assert udp_call(s.udp_port, udp_header(2, 1))["kind"] == "pong"
    finally:
        assert s.stop() == 0
    assert "Sanitizer" not in s.stderr_text()


def test_client_disconnects_mid_request(server):
    """A client that disconnects (reset) mid-request does not disturb the server."""
    for _ in range(20):
        c = socket.create_connection((HOST, server.tcp_port), timeout=5)
        c.sendall(b'{"Run": {"param')
        c.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        c.close()
    assert_healthy(server)


def test_protocol_doc_client_example(server):
    """The minimal Python client printed in docs/PROTOCOL.md works as written."""
    doc = (ROOT / "docs" / "PROTOCOL.md").read_text()
    m = re.search(r"### 3\.8.*?```python\n(.*?)```", doc, re.S)
    assert m, "client example missing"
    ns = {}
    exec(compile(m.group(1), "PROTOCOL.md", "exec"), ns)
    status, u0, z = ns["solve"]([1.0, 2.0, 3.0], port=server.udp_port, timeout=5.0)
    assert status == 0 and list(u0) == [1.0, 2.0] and list(z) == [1.0, 2.0, 3.0, 3.0]
    with pytest.raises(RuntimeError, match="3003"):
        ns["solve"]([1.0], port=server.udp_port, timeout=5.0)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_clean_exit(server_bin, build_dir, sig):
    """SIGTERM and SIGINT stop the server cleanly with exit code 0, even mid-connection."""
    s = Server(server_bin, build_dir)
    c = socket.create_connection((HOST, s.tcp_port), timeout=5)
    c.sendall(b'{"Ping"')
    assert tcp_json(s.tcp_port, {"Ping": 3}) == {"Pong": 3}
    t0 = time.monotonic()
    code = s.stop(sig)
    c.close()
    assert code == 0, s.stderr_text()
    assert time.monotonic() - t0 < 3
    assert "stopped after" in s.out_path.read_text()
    err = s.stderr_text()
    assert "Sanitizer" not in err and "runtime error" not in err, err


def test_kill_request(server_bin, build_dir):
    """Kill is refused by default (and with --no-kill); with --allow-kill it stops the server
    (no reply, as OpEn)."""
    for flags in ([], ["--no-kill"]):
        s = Server(server_bin, build_dir, flags)
        try:
            d = tcp_json(s.tcp_port, {"Kill": 1})
            assert d["code"] == 1000 and "Kill is disabled" in d["message"]
            d = tcp_json(s.tcp_port, {"Kill": 0})
            assert d["code"] == 1000
            assert tcp_json(s.tcp_port, {"Ping": 2}) == {"Pong": 2}
            assert s.proc.poll() is None
        finally:
            assert s.stop() == 0
    s = Server(server_bin, build_dir, ["--allow-kill"])
    try:
        assert tcp_raw(s.tcp_port, b'{"Kill": 1}') == b""
        s.proc.wait(timeout=5)
        assert s.proc.returncode == 0
        assert "Kill request" in s.out_path.read_text()
    finally:
        s.stop()


def test_cli_arguments(server_bin, build_dir):
    """Bad arguments exit 2 with a usage message; --help exits 0; a busy port exits 1."""
    for args in (["--tcp", "abc"], ["--tcp"], ["--udp", "70000"], ["--bogus"],
                 ["--read-timeout-ms", "0"], ["--tcp", "0", "--udp", "0"]):
        r = subprocess.run([str(server_bin)] + args, capture_output=True, text=True, timeout=20)
        assert r.returncode == 2, (args, r.stdout, r.stderr)
        assert "error" in r.stderr, (args, r.stderr)
    r = subprocess.run([str(server_bin), "--help"], capture_output=True, text=True, timeout=20)
    assert r.returncode == 0 and "usage:" in r.stdout
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as busy:
        busy.bind((HOST, 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        r = subprocess.run([str(server_bin), "--bind", HOST, "--tcp", str(port), "--udp", "0"],
                           capture_output=True, text=True, timeout=20)
        assert r.returncode == 1 and "cannot bind tcp" in r.stderr, r.stderr
    r = subprocess.run([str(server_bin), "--bind", "localhost", "--udp", "0"],
                       capture_output=True, text=True, timeout=20)
    assert r.returncode == 2 and "numeric IPv4 or IPv6 address" in r.stderr, r.stderr


def test_single_protocol_modes(server_bin, build_dir):
    """--udp 0 serves TCP only and --tcp 0 serves UDP only."""
    tcp_port, udp_port = free_port_pair()
    out = build_dir / "single.out"
    env = dict(os.environ)
    env.update(SAN_ENV)
    with open(out, "w") as f:
        p = subprocess.Popen([str(server_bin), "--bind", HOST, "--tcp", "0", "--udp",
                              str(udp_port)], stdout=f, stderr=subprocess.STDOUT, env=env)
    try:
        deadline = time.monotonic() + 10
        while "listening udp" not in out.read_text() and time.monotonic() < deadline:
            time.sleep(0.02)
        assert "listening tcp" not in out.read_text()
        assert udp_call(udp_port, udp_header(2, 1))["kind"] == "pong"
    finally:
        p.send_signal(signal.SIGTERM)
        assert p.wait(timeout=10) == 0
