"""The solver server of runtime_c/ around the fake solver of tests/c/fake_solver.c, for the
server's tests: how it is compiled (with the address and undefined-behaviour sanitizers when they
link), a launcher on free loopback ports, and the two wire formats by hand (OpEn-compatible JSON
over TCP, binary datagrams over UDP). The server program is compiled once per session (the
fixture ``server_bin`` of tests/conftest.py)."""
from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import struct
import subprocess
import time
from pathlib import Path

import pytest

from support import ROOT

RT = ROOT / "runtime_c"
TC = ROOT / "tests" / "c"
HOST = "127.0.0.1"
NET_SOURCES = [RT / "json.c", RT / "mpc_protocol.c", RT / "mpc_session.c", RT / "mpc_status.c",
               RT / "mpc_auth.c"]
SERVER_SOURCES = NET_SOURCES + [RT / "mpc_server.c", RT / "mpc_server_cli.c",
                                TC / "fake_solver.c", TC / "fake_server_main.c"]
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-g", "-O1"]
SANITIZE = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all"]
READ_TIMEOUT_MS = 1500
SAN_ENV = {"ASAN_OPTIONS": "detect_leaks=0:abort_on_error=0",
           "UBSAN_OPTIONS": "print_stacktrace=1:halt_on_error=1"}


def compiler():
    """Return the C compiler to use, or skip when there is none."""
    cc = os.environ.get("CC", "cc")
    if shutil.which(cc) is None:
        pytest.skip("no C compiler (%s) on PATH" % cc)
    return cc


def compile_program(out, sources, sanitize=True):
    """Compile sources into out; with sanitizers when they link. Returns True if sanitized."""
    cc = compiler()
    base = [cc] + STRICT + ["-I%s" % RT, "-I%s" % TC]
    srcs = [str(s) for s in sources]
    if sanitize:
        r = subprocess.run(base + SANITIZE + srcs + ["-lm", "-o", str(out)],
                           capture_output=True, text=True, timeout=180)
        if r.returncode == 0:
            return True
    r = subprocess.run(base + srcs + ["-lm", "-o", str(out)],
                       capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, "compile failed:\n" + r.stderr
    return False


def free_port_pair():
    """A port number free for both TCP and UDP on loopback, and the next one likewise."""
    for _ in range(50):
        t = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        t.bind((HOST, 0))
        port = t.getsockname()[1]
        t.close()
        if port >= 65534:
            continue
        ok = True
        for p, kind in ((port, socket.SOCK_STREAM), (port, socket.SOCK_DGRAM),
                        (port + 1, socket.SOCK_STREAM), (port + 1, socket.SOCK_DGRAM)):
            s = socket.socket(socket.AF_INET, kind)
            try:
                s.bind((HOST, p))
            except OSError:
                ok = False
            finally:
                s.close()
        if ok:
            return port, port + 1
    raise RuntimeError("no free port pair found")


class Server:
    """A running server process with its ports and output files."""

    def __init__(self, exe, workdir, extra_args=(), fd_limit=None):
        """Start exe on free loopback ports and wait for its listening lines."""
        self.tcp_port, self.udp_port = free_port_pair()
        self.out_path = Path(workdir) / ("server_%d.out" % self.tcp_port)
        self.err_path = Path(workdir) / ("server_%d.err" % self.tcp_port)
        args = [str(exe), "--bind", HOST, "--tcp", str(self.tcp_port), "--udp",
                str(self.udp_port), "--read-timeout-ms", str(READ_TIMEOUT_MS)] + list(extra_args)
        env = dict(os.environ)
        env.update(SAN_ENV)
        self.out = open(self.out_path, "w")
        self.err = open(self.err_path, "w")
        def limit():
            if fd_limit is not None:
                import resource
                resource.setrlimit(resource.RLIMIT_NOFILE, (fd_limit, fd_limit))

        self.proc = subprocess.Popen(args, stdout=self.out, stderr=self.err,
                                     stdin=subprocess.DEVNULL, env=env,
                                     preexec_fn=limit if fd_limit is not None else None)
        deadline = time.monotonic() + 15
        want = ["listening tcp %s:%d" % (HOST, self.tcp_port),
                "listening udp %s:%d" % (HOST, self.udp_port)]
        while time.monotonic() < deadline:
            text = self.out_path.read_text()
            if all(w in text for w in want):
                return
            if self.proc.poll() is not None:
                break
            time.sleep(0.02)
        self.stop()
        raise RuntimeError("server did not start: %s %s" % (self.out_path.read_text(),
                                                            self.err_path.read_text()))

    @property
    def pid(self):
        """Process id of the server."""
        return self.proc.pid

    def fd_count(self):
        """Number of open file descriptors of the server process."""
        return len(os.listdir("/proc/%d/fd" % self.pid))

    def stop(self, sig=signal.SIGTERM, timeout=10):
        """Send sig, wait for the exit and return the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        self.out.close()
        self.err.close()
        return self.proc.returncode

    def stderr_text(self):
        """What the server wrote to stderr so far."""
        if not self.err.closed:
            self.err.flush()
        return self.err_path.read_text()


def tcp_raw(port, data, timeout=10.0, half_close=True):
    """Send data on a new connection, half-close, return everything the server sends."""
    with socket.create_connection((HOST, port), timeout=timeout) as c:
        try:
            c.sendall(data)
            if half_close:
                c.shutdown(socket.SHUT_WR)
        except (BrokenPipeError, ConnectionResetError):
            pass
        chunks = []
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                b = c.recv(65536)
            except ConnectionResetError:
                break
            if not b:
                break
            chunks.append(b)
        return b"".join(chunks)


def tcp_json(port, obj_or_text, timeout=10.0):
    """Send one JSON request (object or raw text) and decode the JSON reply."""
    text = obj_or_text if isinstance(obj_or_text, (str, bytes)) else json.dumps(obj_or_text)
    data = text.encode() if isinstance(text, str) else text
    reply = tcp_raw(port, data, timeout)
    return json.loads(reply.decode())


def udp_header(kind, req_id, flags=0, version=1, magic=b"MPC1"):
    """The 16-byte datagram header."""
    return magic + struct.pack("<BBHII", version, kind, flags, req_id, 0)


def udp_solve_msg(req_id, p, z0=None, y0=None, q0=None):
    """A solve request datagram."""
    flags = (1 if z0 is not None else 0) | (2 if y0 is not None else 0) | \
        (4 if q0 is not None else 0)
    z0 = list(z0 or [])
    y0 = list(y0 or [])
    body = struct.pack("<IIIId", len(p), len(z0), len(y0), 0, q0 if q0 is not None else 0.0)
    vals = list(p) + z0 + y0
    return udp_header(1, req_id, flags) + body + struct.pack("<%dd" % len(vals), *vals)


def decode_reply(r):
    """Decode a reply datagram into a dict (kind: solve, pong or error)."""
    assert r[:4] == b"MPC1" and r[4] == 1, r[:16]
    kind, rid = r[5], struct.unpack_from("<I", r, 8)[0]
    if kind == 0x81:
        status, outer, inner, nz, ny, nu = struct.unpack_from("<6I", r, 16)
        fpr, dy, f2, cost, penalty, ms = struct.unpack_from("<6d", r, 40)
        t = 88 + 8 * (nz + ny)
        ng, flags = struct.unpack_from("<II", r, t)
        vmax, stat, compl = struct.unpack_from("<3d", r, t + 8)
        assert len(r) == t + 32 + 8 * ng and flags in (0, 1)
        vals = struct.unpack_from("<%dd" % (nz + ny), r, 88)
        return {"kind": "solve", "id": rid, "status": status, "outer": outer, "inner": inner,
                "nu": nu, "fpr": fpr, "f2": f2, "cost": cost, "penalty": penalty, "ms": ms,
                "z": list(vals[:nz]), "y": list(vals[nz:]), "constraints_met": bool(flags),
                "max_violation": vmax, "stationarity": stat, "complementarity": compl,
                "group_violations": list(struct.unpack_from("<%dd" % ng, r, t + 32))}
    if kind == 0x82:
        np_, nz, ny, nu, nlen = struct.unpack_from("<4IH", r, 16)
        return {"kind": "pong", "id": rid, "np": np_, "nz": nz, "ny": ny, "nu": nu,
                "name": r[36:36 + nlen].decode()}
    assert kind == 0x8F, hex(kind)
    code, n = struct.unpack_from("<IH", r, 16)
    assert len(r) == 24 + n
    return {"kind": "error", "id": rid, "code": code, "message": r[24:24 + n].decode()}


def udp_call(port, msg, timeout=5.0):
    """Send one datagram and decode the reply."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(timeout)
        s.sendto(msg, (HOST, port))
        r, _ = s.recvfrom(65536)
    return decode_reply(r)


def assert_healthy(srv):
    """A good request over each protocol still gets the right answer."""
    d = tcp_json(srv.tcp_port, {"Run": {"parameter": [1.0, 2.0, 3.0],
                                        "initial_guess": [0, 0, 0, 0]}})
    assert d.get("exit_status") == "Converged", d
    assert d["solution"] == [1.0, 2.0, 3.0, 3.0]
    assert d["cost"] == 23.0
    r = udp_call(srv.udp_port, udp_solve_msg(4242, [-1.0, 0.5, 20.0], z0=[0, 0, 0, 0]))
    assert r["kind"] == "solve" and r["id"] == 4242, r
    assert r["z"] == [-1.0, 0.5, 10.0, -0.5]
    assert r["cost"] == 1.0 + 0.25 + 100.0 + 0.25
