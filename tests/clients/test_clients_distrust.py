"""Clients that distrust replies: every client of the project against a server that lies.

tests/support/hostile_server.py listens on loopback and answers solves with forged replies from another
port, replies with another request id or id 0, NaN in a solution, Inf in the cost, replies of the
wrong type or length, a stream of datagrams that never answer, and over TCP NaN/Infinity tokens,
a number beyond the double range, a 60 MB reply, a reply trickled at one byte per 100 ms and
malformed JSON. Each client must return the true answer when one comes (forged ones are
dropped), refuse a bad reply with its typed error and a message that says why, and give up at its
deadline. With a key, an unauthenticated error reply is not the server's answer.

The clients: Python's UdpClient and TcpClient (codegen/client.py), C (clients/c/mpc_client.h
through tests/c/client_driver.c), Go (clients/go, its mpcsolve command) and Rust (clients/rust,
its mpcsolve command).
"""
from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import tempfile
import time
from pathlib import Path
from typing import List, Optional

import numpy as np
import pytest

from codegen import CodegenError
from codegen.client import (AuthenticationError, ReplyError, ServerError, ServerTimeout, TcpClient,
                            UdpClient)
from support import ROOT, SANITIZE, cc_compile, run
from support.hostile_server import HOST, HUGE_BYTES, TRUE, TRUE_COST, HostileServer

KEY = bytes(range(32))
P = [1.0, -2.0, 0.5]
#: a bound on how long a client may take past its own timeout (it is not a speed figure: a
#: client that waits per datagram or per byte takes the trickle's whole 10 s)
GRACE_S = 3.0

NON_FINITE_UDP = {"nan_solution": "solution[1] (nan)", "inf_cost": "cost (inf)",
                  "nan_multiplier": "lagrange_multipliers[0] (nan)", "inf_violation": "max_violation (-inf)",
                  "nan_stationarity": "stationarity (nan)"}
MALFORMED_UDP = ("short", "wrong_length", "wrong_type", "bad_error")
NON_FINITE_TCP = {"nan_token": "NaN", "inf_token": "Infinity", "minus_inf_token": "-Infinity",
                  "big_number": "1e999", "big_in_solution": "-1e999", "huge_int_solution": "10^400"}
#: what the Python client says of each (a number beyond the double range parses as an infinity)
NON_FINITE_TCP_PY = {"nan_token": "holding NaN", "inf_token": "holding Infinity",
                     "minus_inf_token": "holding -Infinity", "big_number": "'cost' is beyond the double range",
                     "big_in_solution": "solution[1] is beyond the double range",
                     "huge_int_solution": "solution[1] is beyond the double range"}
MALFORMED_TCP = {"truncated": "not JSON", "not_object": "JSON object", "missing_key": "'cost'",
                 "wrong_type": "'solution'", "deep": "nested too deeply", "not_utf8": "UTF-8",
                 "bad_error": "malformed error reply", "empty": "without a reply",
                 "nan_string_solution": "'solution'", "bool_iterations": "'num_outer_iterations'"}


@pytest.fixture(scope="module")
def hostile():
    with HostileServer() as s:
        yield s


@pytest.fixture(scope="module")
def hostile_keyed():
    with HostileServer(key=KEY) as s:
        yield s


def _true(r) -> None:
    assert list(r.solution) == TRUE and r.cost == TRUE_COST, (list(r.solution), r.cost)


# ---------------------------------------------------------------- Python, UDP

def test_python_udp_takes_only_the_true_reply(hostile):
    """A forged reply from another port and replies with another id or id 0 (a solve reply and
    an error reply) arrive first; the client returns the true reply that follows."""
    for mode in ("honest", "forged_source", "other_id"):
        hostile.mode = mode
        with UdpClient(HOST, hostile.udp_port, timeout=5.0) as c:
            assert c.ping()["name"] == "fake"
            _true(c.solve(P))
    hostile.mode = "honest"


def test_python_udp_refuses_non_finite_and_malformed_replies(hostile):
    with UdpClient(HOST, hostile.udp_port, timeout=5.0) as c:
        for mode, what in NON_FINITE_UDP.items():
            hostile.mode = mode
            with pytest.raises(ReplyError, match="non-finite") as e:
                c.solve(P)
            assert what in str(e.value), (mode, str(e.value))
        for mode in MALFORMED_UDP:
            hostile.mode = mode
            with pytest.raises(ReplyError):
                c.solve(P)
        hostile.mode = "honest"
        _true(c.solve(P))  # the client still works


def test_python_udp_one_deadline_per_request(hostile):
    """Datagrams every 20 ms, none an answer: the client gives up at its timeout."""
    hostile.mode = "trickle"
    with UdpClient(HOST, hostile.udp_port, timeout=0.5) as c:
        t0 = time.monotonic()
        with pytest.raises(ServerTimeout):
            c.solve(P)
        assert time.monotonic() - t0 < 0.5 + GRACE_S
    hostile.mode = "honest"


def test_python_udp_without_a_server_times_out():
    with UdpClient(HOST, _closed_udp_port(), timeout=0.3) as c:
        with pytest.raises(ServerTimeout):
            c.ping()


def test_python_udp_with_a_key(hostile_keyed):
    """With a key: a forged (even signed) reply from another port, an unauthenticated 1003
    before the signed reply, an unsigned reply and one signed over another counter are all
    dropped; a signed NaN is refused; an unauthenticated 1003 alone is reported at the deadline
    as what it is, not as the server's error."""
    srv = hostile_keyed
    with UdpClient(HOST, srv.udp_port, timeout=2.0, key=KEY) as c:
        for mode in ("honest", "forged_source", "other_id", "unauth_then_signed"):
            srv.mode = mode
            _true(c.solve(P))
        srv.mode = "nan_solution"
        with pytest.raises(ReplyError, match=r"non-finite solution\[1\]"):
            c.solve(P)
        c.timeout = 0.5
        for mode in ("unsigned", "replayed_counter", "other_client"):
            srv.mode = mode
            with pytest.raises(ServerTimeout):
                c.solve(P)
        srv.mode = "unauth_only"
        t0 = time.monotonic()
        with pytest.raises(AuthenticationError) as e:
            c.solve(P)
        assert time.monotonic() - t0 >= 0.5
        assert not isinstance(e.value, ServerError)
        assert e.value.code == 1003 and e.value.message == "wrong tag" and "not believed" in str(e.value)
    srv.mode = "honest"


# ---------------------------------------------------------------- Python, TCP

def test_python_tcp_refuses_non_finite_numbers(hostile):
    c = TcpClient(HOST, hostile.tcp_port, timeout=5.0)
    for mode, words in NON_FINITE_TCP_PY.items():
        hostile.mode = mode
        with pytest.raises(ReplyError) as e:
            c.solve(P)
        assert words in str(e.value), str(e.value)
    hostile.mode = "honest"
    _true(c.solve(P))


@pytest.mark.parametrize("mode", sorted(MALFORMED_TCP))
def test_python_tcp_malformed_replies_are_reply_errors(hostile, mode):
    """No JSONDecodeError, KeyError, IndexError, TypeError or RecursionError: a ReplyError that
    says what is wrong."""
    hostile.mode = mode
    try:
        with pytest.raises(ReplyError) as e:
            TcpClient(HOST, hostile.tcp_port, timeout=5.0).solve(P)
        assert MALFORMED_TCP[mode] in str(e.value), str(e.value)
        assert isinstance(e.value, CodegenError)
    finally:
        hostile.mode = "honest"


def test_python_tcp_reply_size_cap(hostile):
    """A 60 MB reply is refused once it passes the cap, without being read to its end."""
    hostile.mode = "huge"
    try:
        for cap, c in ((16 << 20, TcpClient(HOST, hostile.tcp_port, timeout=30.0)),
                       (1 << 20, TcpClient(HOST, hostile.tcp_port, timeout=30.0, max_reply_bytes=1 << 20))):
            with pytest.raises(ReplyError, match=f"longer than {cap} bytes"):
                c.solve(P)
        time.sleep(0.2)
        assert 0 < hostile.tcp_sent < HUGE_BYTES  # the server could not send it all
    finally:
        hostile.mode = "honest"


def test_python_tcp_one_deadline_per_request(hostile):
    """A reply trickled at one byte per 100 ms: the client gives up at its timeout."""
    hostile.mode = "trickle"
    try:
        t0 = time.monotonic()
        with pytest.raises(ServerTimeout):
            TcpClient(HOST, hostile.tcp_port, timeout=1.0).solve(P)
        assert time.monotonic() - t0 < 1.0 + GRACE_S
    finally:
        hostile.mode = "honest"


def test_python_tcp_ping_echo_checked(hostile):
    hostile.mode = "pong_other"
    try:
        with pytest.raises(ReplyError, match=r'expected \{"Pong": 7\}'):
            TcpClient(HOST, hostile.tcp_port, timeout=5.0).ping(7)
    finally:
        hostile.mode = "honest"
    assert TcpClient(HOST, hostile.tcp_port, timeout=5.0).ping(7) == 7


def test_python_tcp_without_a_server():
    with pytest.raises(CodegenError):
        TcpClient(HOST, _closed_tcp_port(), timeout=1.0).ping()


def test_python_tcp_with_a_key(hostile_keyed):
    """Signed replies are believed and still checked (a signed NaN is refused); an unsigned reply
    or an unauthenticated error 1003 raises AuthenticationError, not the server's error."""
    srv = hostile_keyed
    c = TcpClient(HOST, srv.tcp_port, timeout=5.0, key=KEY)
    srv.mode = "honest"
    assert c.ping(7) == 7
    _true(c.solve(P))
    srv.mode = "nan_token"
    with pytest.raises(ReplyError, match="NaN"):
        c.solve(P)
    srv.mode = "unauth_error"
    with pytest.raises(AuthenticationError) as e:
        c.solve(P)
    assert not isinstance(e.value, ServerError) and e.value.code == 1003
    srv.mode = "unsigned"
    with pytest.raises(AuthenticationError) as e:
        c.solve(P)
    assert e.value.code is None and "666" not in str(e.value)
    srv.mode = "honest"


def test_python_replies_checked_against_the_manifest(hostile):
    """A reply whose dimensions are not the solver's (the manifest's nz, ny) is refused."""
    man = {"name": "fake", "np": 3, "nz": 5, "ny": 1, "nu": 2, "groups": ["box"], "parameters": []}
    hostile.mode = "honest"
    with UdpClient(HOST, hostile.udp_port, timeout=5.0, manifest=man) as c:
        with pytest.raises(ReplyError, match="nz = 5"):
            c.solve(P)
    with pytest.raises(ReplyError, match="nz = 5"):
        TcpClient(HOST, hostile.tcp_port, timeout=5.0, manifest=man).solve(P)


# ---------------------------------------------------------------- ports nothing listens on

def _closed_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


def _closed_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


# ---------------------------------------------------------------- C

@pytest.fixture(scope="module")
def c_driver(tmp_path_factory) -> Path:
    if shutil.which(os.environ.get("CC", "cc")) is None:
        pytest.skip("no C compiler on PATH")
    out = tmp_path_factory.mktemp("c_distrust") / "client_driver"
    return cc_compile([ROOT / "tests" / "c" / "client_driver.c"], out,
                      extra=["-O1", "-g", *SANITIZE], include=[ROOT / "clients" / "c"], libs=())


def _c(drv: Path, proto: str, srv: HostileServer, mode: str, timeout_ms: int = 3000, key: bool = False):
    srv.mode = mode
    try:
        r = run([drv, proto, srv.udp_port if proto == "udp" else srv.tcp_port, timeout_ms,
                 *([KEY.hex()] if key else [])], timeout=60)
    finally:
        srv.mode = "honest"
    assert "runtime error" not in r.stderr and "AddressSanitizer" not in r.stderr, r.stderr
    return r


def _c_true(r) -> None:
    assert r.returncode == 0, r.stdout + r.stderr
    f = r.stdout.split()
    assert f[:3] == ["ok", "cost", "6.25"] and [float(v) for v in f[4:]] == TRUE, r.stdout


def _c_refused(r, rc: int) -> None:
    assert r.returncode == 1 and r.stdout.startswith(f"rc {rc} "), r.stdout + r.stderr
    assert "untouched" in r.stdout, r.stdout  # the caller's solution array was not written


def test_c_client_udp(c_driver, hostile):
    for mode in ("honest", "forged_source", "other_id"):
        _c_true(_c(c_driver, "udp", hostile, mode))
    for mode in NON_FINITE_UDP:
        _c_refused(_c(c_driver, "udp", hostile, mode), -7)
    for mode in MALFORMED_UDP:
        _c_refused(_c(c_driver, "udp", hostile, mode), -4)
    t0 = time.monotonic()
    _c_refused(_c(c_driver, "udp", hostile, "trickle", timeout_ms=500), -1)
    assert time.monotonic() - t0 < 0.5 + GRACE_S


def test_c_client_udp_with_a_key(c_driver, hostile_keyed):
    srv = hostile_keyed
    for mode in ("honest", "forged_source", "other_id", "unauth_then_signed"):
        _c_true(_c(c_driver, "udp", srv, mode, key=True))
    _c_refused(_c(c_driver, "udp", srv, "nan_solution", key=True), -7)
    for mode in ("unsigned", "replayed_counter", "other_client"):
        _c_refused(_c(c_driver, "udp", srv, mode, timeout_ms=500, key=True), -1)
    r = _c(c_driver, "udp", srv, "unauth_only", timeout_ms=500, key=True)
    _c_refused(r, -6)
    assert "error 1003: wrong tag" in r.stdout


def test_c_client_tcp(c_driver, hostile):
    _c_true(_c(c_driver, "tcp", hostile, "honest"))
    for mode in NON_FINITE_TCP:
        _c_refused(_c(c_driver, "tcp", hostile, mode), -7)
    for mode in MALFORMED_TCP:
        r = _c(c_driver, "tcp", hostile, mode)
        _c_refused(r, -3 if mode == "deep" else -4)  # the deep one is larger than the driver's buffer
    _c_refused(_c(c_driver, "tcp", hostile, "huge"), -3)  # larger than the caller's buffer
    _c_refused(_c(c_driver, "tcp", hostile, "pong_other"), -4)  # the ping's number not echoed
    t0 = time.monotonic()
    _c_refused(_c(c_driver, "tcp", hostile, "trickle", timeout_ms=1000), -1)
    assert time.monotonic() - t0 < 1.0 + GRACE_S


def test_c_client_tcp_with_a_key(c_driver, hostile_keyed):
    srv = hostile_keyed
    _c_true(_c(c_driver, "tcp", srv, "honest", key=True))
    _c_refused(_c(c_driver, "tcp", srv, "nan_token", key=True), -7)
    r = _c(c_driver, "tcp", srv, "unauth_error", key=True)
    _c_refused(r, -6)
    assert "error 1003: authentication failed: wrong tag" in r.stdout
    r = _c(c_driver, "tcp", srv, "unsigned", key=True)
    _c_refused(r, -6)
    assert "error" not in r.stdout.replace("rc -6", "")


# ---------------------------------------------------------------- Go

@pytest.fixture(scope="module")
def go_cmd(tmp_path_factory) -> Path:
    go = shutil.which("go") or next((g for g in ("/usr/local/go/bin/go",) if os.access(g, os.X_OK)), None)
    if go is None:
        pytest.skip("the Go toolchain (go) is not installed")
    env = dict(os.environ, GOPATH=str(tmp_path_factory.mktemp("gopath")), GOFLAGS="-mod=mod", GOPROXY="off",
               GOTOOLCHAIN="local", CGO_ENABLED="0",
               GOCACHE=os.environ.get("MPC_GOCACHE", str(Path(tempfile.gettempdir()) / "mpcclient-gocache")))
    out = tmp_path_factory.mktemp("go_distrust") / "mpcsolve"
    r = run([go, "build", "-o", out, "./cmd/mpcsolve"], cwd=ROOT / "clients" / "go", env=env, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    return out


@pytest.fixture(scope="module")
def key_file(tmp_path_factory) -> Path:
    f = tmp_path_factory.mktemp("key") / "fake.key"
    f.write_text(KEY.hex() + "\n")
    f.chmod(0o600)
    return f


def _cmd(argv: List[str], srv: HostileServer, mode: str):
    srv.mode = mode
    try:
        return subprocess.run([str(a) for a in argv], capture_output=True, text=True, timeout=60)
    finally:
        srv.mode = "honest"


def _cmd_true(r) -> None:
    assert r.returncode == 0, r.stdout + r.stderr
    d = json.loads(r.stdout.splitlines()[-1])
    assert d["solution"] == TRUE and d["cost"] == TRUE_COST, d


def _cmd_refused(r, *words: str) -> None:
    assert r.returncode == 1 and r.stdout == "", r.stdout + r.stderr
    for w in words:
        assert w in r.stderr, (w, r.stderr)


def _go(go_cmd, proto: str, srv: HostileServer, timeout: str = "3s", key: Optional[Path] = None) -> List[str]:
    addr = f"{HOST}:{srv.udp_port if proto == 'udp' else srv.tcp_port}"
    return [go_cmd, f"-{proto}", addr, "-timeout", timeout, *(["-key", key] if key else []), *P]


def test_go_client_udp(go_cmd, hostile, hostile_keyed, key_file):
    for mode in ("honest", "forged_source", "other_id"):
        _cmd_true(_cmd(_go(go_cmd, "udp", hostile), hostile, mode))
    for mode, what in NON_FINITE_UDP.items():
        name = what.split(" ")[0]
        _cmd_refused(_cmd(_go(go_cmd, "udp", hostile), hostile, mode), "non-finite number, refused", name)
    for mode in MALFORMED_UDP:
        _cmd_refused(_cmd(_go(go_cmd, "udp", hostile), hostile, mode), "malformed reply")
    t0 = time.monotonic()
    _cmd_refused(_cmd(_go(go_cmd, "udp", hostile, "500ms"), hostile, "trickle"), "no reply within the timeout")
    assert time.monotonic() - t0 < 0.5 + GRACE_S
    srv = hostile_keyed
    for mode in ("honest", "forged_source", "other_id", "unauth_then_signed"):
        _cmd_true(_cmd(_go(go_cmd, "udp", srv, key=key_file), srv, mode))
    _cmd_refused(_cmd(_go(go_cmd, "udp", srv, key=key_file), srv, "nan_solution"), "non-finite", "solution[1]")
    for mode in ("unsigned", "replayed_counter", "other_client"):
        _cmd_refused(_cmd(_go(go_cmd, "udp", srv, "500ms", key_file), srv, mode), "no reply within the timeout")
    _cmd_refused(_cmd(_go(go_cmd, "udp", srv, "500ms", key_file), srv, "unauth_only"),
                 "not believed: 1003 wrong tag")


def test_go_client_tcp(go_cmd, hostile, hostile_keyed, key_file):
    _cmd_true(_cmd(_go(go_cmd, "tcp", hostile), hostile, "honest"))
    for mode in NON_FINITE_TCP:
        _cmd_refused(_cmd(_go(go_cmd, "tcp", hostile), hostile, mode), "non-finite number, refused")
    for mode in MALFORMED_TCP:
        _cmd_refused(_cmd(_go(go_cmd, "tcp", hostile), hostile, mode), "malformed reply")
    _cmd_refused(_cmd(_go(go_cmd, "tcp", hostile, "30s"), hostile, "huge"), "reply larger than")
    _cmd_refused(_cmd(_go(go_cmd, "tcp", hostile)[:3] + ["-ping", *_go(go_cmd, "tcp", hostile)[3:]], hostile,
                      "pong_other"), "malformed reply", "to a ping of 1")
    t0 = time.monotonic()
    _cmd_refused(_cmd(_go(go_cmd, "tcp", hostile, "1s"), hostile, "trickle"), "no reply within the timeout")
    assert time.monotonic() - t0 < 1.0 + GRACE_S
    srv = hostile_keyed
    _cmd_true(_cmd(_go(go_cmd, "tcp", srv, key=key_file), srv, "honest"))
    _cmd_refused(_cmd(_go(go_cmd, "tcp", srv, key=key_file), srv, "nan_token"), "non-finite", "NaN")
    _cmd_refused(_cmd(_go(go_cmd, "tcp", srv, key=key_file), srv, "unauth_error"),
                 "not believed: 1003 authentication failed: wrong tag")
    _cmd_refused(_cmd(_go(go_cmd, "tcp", srv, key=key_file), srv, "unsigned"), "without a valid tag")


# ---------------------------------------------------------------- Rust

@pytest.fixture(scope="module")
def rust_cmd() -> Path:
    cargo = shutil.which("cargo") or next((c for c in (str(Path.home() / ".cargo" / "bin" / "cargo"),)
                                           if os.access(c, os.X_OK)), None)
    if cargo is None:
        pytest.skip("the Rust toolchain (cargo) is not installed")
    target = os.environ.get("MPC_CARGO_TARGET", str(Path(tempfile.gettempdir()) / "mpcclient-rust-target"))
    env = dict(os.environ, CARGO_TARGET_DIR=target, PATH=str(Path(cargo).parent) + os.pathsep + os.environ["PATH"])
    r = run([cargo, "build", "--locked", "--bin", "mpcsolve"], cwd=ROOT / "clients" / "rust", env=env, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    return Path(target) / "debug" / "mpcsolve"


def _rust(rust_cmd, proto: str, srv: HostileServer, timeout_ms: int = 3000) -> List:
    addr = f"{HOST}:{srv.udp_port if proto == 'udp' else srv.tcp_port}"
    return [rust_cmd, f"--{proto}", addr, "--timeout-ms", timeout_ms, *P]


def test_rust_client_udp(rust_cmd, hostile):
    for mode in ("honest", "forged_source", "other_id"):
        _cmd_true(_cmd(_rust(rust_cmd, "udp", hostile), hostile, mode))
    for mode, what in NON_FINITE_UDP.items():
        _cmd_refused(_cmd(_rust(rust_cmd, "udp", hostile), hostile, mode), "non-finite number", what.split(" ")[0])
    for mode in MALFORMED_UDP:
        _cmd_refused(_cmd(_rust(rust_cmd, "udp", hostile), hostile, mode), "malformed reply")
    t0 = time.monotonic()
    _cmd_refused(_cmd(_rust(rust_cmd, "udp", hostile, 500), hostile, "trickle"), "no reply within 500 ms")
    assert time.monotonic() - t0 < 0.5 + GRACE_S


def test_rust_client_tcp(rust_cmd, hostile):
    _cmd_true(_cmd(_rust(rust_cmd, "tcp", hostile), hostile, "honest"))
    for mode in NON_FINITE_TCP:
        _cmd_refused(_cmd(_rust(rust_cmd, "tcp", hostile), hostile, mode), "non-finite number")
    for mode in MALFORMED_TCP:
        _cmd_refused(_cmd(_rust(rust_cmd, "tcp", hostile), hostile, mode), "malformed reply")
    _cmd_refused(_cmd(_rust(rust_cmd, "tcp", hostile, 30000), hostile, "huge"), "reply longer than 16777216 bytes")
    _cmd_refused(_cmd(_rust(rust_cmd, "tcp", hostile)[:3] + ["--ping", *_rust(rust_cmd, "tcp", hostile)[3:]],
                      hostile, "pong_other"), "malformed reply", "expected {\"Pong\": 1}")
    t0 = time.monotonic()
    _cmd_refused(_cmd(_rust(rust_cmd, "tcp", hostile, 1000), hostile, "trickle"), "no reply within 1000 ms")
    assert time.monotonic() - t0 < 1.0 + GRACE_S


def test_python_bad_requests_are_codegen_errors(hostile):
    """The request side too: junk values, a NaN for JSON, a datagram too large, no server."""
    with UdpClient(HOST, hostile.udp_port, timeout=2.0) as c:
        for bad in (["a", 1, 2], [object()]):
            with pytest.raises(CodegenError):
                c.solve(bad)
        with pytest.raises(CodegenError, match="does not fit one datagram"):
            c.solve(np.zeros(9000))
    t = TcpClient(HOST, hostile.tcp_port, timeout=2.0)
    with pytest.raises(CodegenError, match=r"non-finite initial_guess\[1\]"):
        t.solve(P, initial_guess=[0.0, float("nan"), 0.0, 0.0])
    with pytest.raises(CodegenError, match="non-finite initial_penalty"):
        t.solve(P, initial_penalty=float("inf"))
    with pytest.raises(CodegenError):
        t.solve(["x"])


def test_rust_client_with_a_key(rust_cmd, hostile_keyed, key_file):
    """With a key: forged, unsigned, other-client and replayed-counter replies are dropped, an
    unauthenticated 1003 before the signed reply is not taken for the answer, a signed NaN is
    refused; over TCP an unsigned reply or an unauthenticated error is not believed."""
    srv = hostile_keyed

    def rust(proto, timeout_ms=3000):
        return _rust(rust_cmd, proto, srv, timeout_ms)[:-len(P)] + ["--key", key_file, *P]
    for mode in ("honest", "forged_source", "other_id", "unauth_then_signed"):
        _cmd_true(_cmd(rust("udp"), srv, mode))
    _cmd_refused(_cmd(rust("udp"), srv, "nan_solution"), "non-finite number", "solution[1]")
    for mode in ("unsigned", "replayed_counter", "other_client"):
        _cmd_refused(_cmd(rust("udp", 500), srv, mode), "no reply within 500 ms")
    _cmd_refused(_cmd(rust("udp", 500), srv, "unauth_only"), "no reply with a valid tag for this request",
                 "not believed: 1003 wrong tag")
    _cmd_true(_cmd(rust("tcp"), srv, "honest"))
    _cmd_refused(_cmd(rust("tcp"), srv, "nan_token"), "non-finite number")
    _cmd_refused(_cmd(rust("tcp"), srv, "unauth_error"), "not believed: 1003 authentication failed: wrong tag")
    r = _cmd(rust("tcp"), srv, "unsigned")
    _cmd_refused(r, "no reply with a valid tag for this request")
    assert "not believed" not in r.stderr


def test_python_bad_manifest_is_a_codegen_error(tmp_path):
    for text in ("{not json", "[1, 2]", "\xff"):
        f = tmp_path / "manifest.json"
        f.write_bytes(text.encode("latin-1"))
        with pytest.raises(CodegenError, match="manifest"):
            TcpClient(HOST, 1, manifest=f)
    with pytest.raises(CodegenError, match="manifest"):
        UdpClient(HOST, 1, manifest=tmp_path / "missing.json")
