"""Instructions the server spends per request, counted by valgrind (prints figures; not a test).

    python bench/bench_server_instructions.py [--requests 400] [--root DIR]

The server of tests/c (runtime_c/mpc_server.c and the layers under it, around the fake solver
of tests/c/fake_solver.c, whose solve costs a few hundred instructions) is compiled with -O2
from the checkout at DIR (default: this one) and run under callgrind on free loopback ports.
Each mode is one run of the server: a client sends REQUESTS requests of one kind, one at a
time, then stops the server with a Kill request; a run with no requests before the Kill is
subtracted (the medians of --repeat runs each), so the figure is the transport, codec, authentication and session work of one
request (poll rounds, receive, decode, admit, solve bookkeeping, encode, send), counted in
instructions, which the load of the machine does not change. Modes: UDP ping, UDP solve, UDP
solve signed with a key (docs/PROTOCOL.md section 6), TCP JSON Run.
"""
from __future__ import annotations

import argparse
import hashlib
import hmac
import os
import re
import shutil
import socket
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
HOST = "127.0.0.1"
KEY = bytes(range(7, 39))  # 32 bytes, 32 different values
SOURCES = ["tests/c/fake_server_main.c", "tests/c/fake_solver.c", "runtime_c/json.c",
           "runtime_c/mpc_protocol.c", "runtime_c/mpc_session.c", "runtime_c/mpc_status.c",
           "runtime_c/mpc_auth.c", "runtime_c/mpc_server.c", "runtime_c/mpc_server_cli.c"]


def build(root: Path, out: Path) -> Path:
    """Compile the fake server of the checkout at root into out."""
    srcs = [str(root / s) for s in SOURCES if (root / s).exists()]
    exe = out / "fake_server"
    cmd = [os.environ.get("CC", "cc"), "-std=c99", "-O2", "-g", f"-I{root / 'runtime_c'}",
           f"-I{root / 'tests' / 'c'}", *srcs, "-lm", "-o", str(exe)]
    subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=300)
    return exe


def free_port() -> int:
    """A free loopback port (TCP and UDP are taken one after the other)."""
    with socket.socket() as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


def solve_dgram(rid: int, p) -> bytes:
    """A UDP solve request of parameters p, no guess."""
    return (b"MPC1" + struct.pack("<BBHII", 1, 1, 0, rid, 0) + struct.pack("<IIIId", len(p), 0, 0, 0, 0.0)
            + struct.pack("<%dd" % len(p), *p))


def sign(dgram: bytes, client: int, epoch: int, counter: int) -> bytes:
    """dgram with header byte 12 set and its authentication trailer."""
    body = dgram[:12] + b"\x01" + dgram[13:] + struct.pack("<QQQ", client, epoch, counter)
    return body + hmac.new(KEY, body, hashlib.sha256).digest()


def tcp(port: int, text: bytes) -> bytes:
    """One TCP request (ended by the half-close) and its whole reply."""
    with socket.create_connection((HOST, port), timeout=30) as c:
        c.sendall(text)
        c.shutdown(socket.SHUT_WR)
        out = b""
        while True:
            b = c.recv(65536)
            if not b:
                return out
            out += b


def run(exe: Path, tmp: Path, mode: str, n: int) -> int:
    """Total instructions of one server run serving n requests of the mode, then a Kill."""
    tp, up = free_port(), free_port()
    cg = tmp / f"cg.{mode}.{n}"
    args = [str(exe), "--tcp", str(tp), "--udp", str(up), "--allow-kill", "--quiet",
            "--max-queue-ms", "0"]
    if mode == "udp-key":
        (tmp / "key").write_text(KEY.hex() + "\n")
        os.chmod(tmp / "key", 0o600)
        args += ["--key", str(tmp / "key")]
    proc = subprocess.Popen(["valgrind", "--tool=callgrind", f"--callgrind-out-file={cg}", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        for _ in range(2):  # "listening tcp ..." and "listening udp ..."
            if "listening" not in proc.stdout.readline():
                raise RuntimeError("the server did not start")
        u = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        u.settimeout(30)
        p = [0.5, -0.25, 1.0]
        epoch = 0
        if mode == "udp-key":  # learn the epoch from the signed refusal of epoch 0 (not counted)
            u.sendto(sign(solve_dgram(1, p), 9, 0, 1), (HOST, up))
            r = u.recv(65536)
            epoch = struct.unpack("<Q", r[-48:-40])[0]
        for i in range(n):
            if mode == "udp-ping":
                u.sendto(b"MPC1" + struct.pack("<BBHII", 1, 2, 0, i, 0), (HOST, up))
                u.recv(65536)
            elif mode == "udp-solve":
                u.sendto(solve_dgram(i, p), (HOST, up))
                u.recv(65536)
            elif mode == "udp-key":
                u.sendto(sign(solve_dgram(i, p), 9, epoch, 2 + i), (HOST, up))
                r = u.recv(65536)
                if r[5] != 0x81:
                    raise RuntimeError("signed solve refused")
            else:
                r = tcp(tp, b'{"Run": {"parameter": [0.5, -0.25, 1.0]}}')
                if b"exit_status" not in r:
                    raise RuntimeError("TCP Run refused: %r" % r[:200])
        u.close()
        if mode == "udp-key":
            proc.terminate()  # a Kill would have to be signed: the server stops on SIGTERM too
        else:
            tcp(tp, b'{"Kill": 1}')
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    m = re.search(r"^(?:summary|totals): (\d+)", cg.read_text(), flags=re.M)
    return int(m.group(1))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--requests", type=int, default=400)
    ap.add_argument("--modes", default="udp-ping,udp-solve,udp-key,tcp-run",
                    help="comma-separated modes to count")
    ap.add_argument("--repeat", type=int, default=3, help="runs per mode and count (medians)")
    ap.add_argument("--root", type=Path, default=ROOT, help="the checkout whose server is counted")
    a = ap.parse_args()
    if shutil.which("valgrind") is None:
        print("valgrind is not installed")
        return 1
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        exe = build(a.root.resolve(), tmp)
        print(f"server of {a.root.resolve()}; {a.requests} requests per mode, one at a time; "
              f"medians of {a.repeat} runs\n")
        print("| mode | instructions per request |")
        print("|---|---|")
        for mode in a.modes.split(","):
            base = statistics.median(run(exe, tmp, mode, 0) for _ in range(a.repeat))
            total = statistics.median(run(exe, tmp, mode, a.requests) for _ in range(a.repeat))
            print(f"| {mode} | {(total - base) / a.requests:.0f} |")
            sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
