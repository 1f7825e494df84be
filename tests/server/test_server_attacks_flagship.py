"""Two attacks measured on the real flagship server (uav_nav_server, built once per session):

* a burst of 300 hard solves sent at once delays a fresh ping by seconds unless stale work is
  dropped: with the default --max-queue-ms (50 ms) the ping is answered within 100 ms;
* one datagram from another client (another loopback address) between two solves of a
  controller: with per-client warm starts the controller's next solve is bit for bit the
  solve it would have been without the stranger.

Bounded in count and time, loopback only.
"""
from __future__ import annotations

import socket
import subprocess
import struct
import threading
import time

import numpy as np
import pytest

from codegen.client import UdpClient
from support import import_example, random_obstacle_instances
from support.flagship_server import Server, result_bits

import codegen

HOST = "127.0.0.1"


@pytest.fixture(scope="module")
def server(flagship_folder, tmp_path_factory):
    """The flagship server with its generated time budget and the default queueing bound."""
    srv = Server(flagship_folder / "uav_nav_server", tmp_path_factory.mktemp("attacks"), [])
    yield srv
    srv.stop()
    assert srv.proc.returncode == 0, srv.log.read_text()


def test_burst_of_300_hard_solves_then_ping_within_100ms(server):
    """300 cold solves with obstacles at once, then a ping from another socket: answered
    within 100 ms; every solve is answered, solved or refused as stale (1002)."""
    ps = random_obstacle_instances(30, seed=21)
    tool = UdpClient(HOST, server.udp)
    burst = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    burst.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 1024 * 1024)
    burst.settimeout(2.0)
    msgs = [tool.encode_solve(ps[i % len(ps)], initial_guess=[0.0] * 120, request_id=i + 1)
            for i in range(300)]
    replies = []

    def read():
        try:
            while len(replies) < 300:
                replies.append(burst.recv(65536))
        except socket.timeout:
            pass

    reader = threading.Thread(target=read)
    reader.start()
    for m in msgs:
        burst.sendto(m, (HOST, server.udp))
    t0 = time.monotonic()
    pong = tool.ping()
    ping_ms = (time.monotonic() - t0) * 1000
    reader.join(timeout=30)
    tool.close()
    burst.close()
    kinds = [r[5] for r in replies]
    solved = kinds.count(0x81)
    stale = sum(1 for r in replies if r[5] == 0x8F and struct.unpack_from("<I", r, 16)[0] == 1002)
    print(f"ping after the burst: {ping_ms:.1f} ms; {solved} solved, {stale} stale of {len(replies)} replies")
    assert pong["name"] == "uav_nav"
    assert ping_ms < 100.0, f"ping took {ping_ms:.1f} ms"
    assert solved + stale == len(replies) >= 290
    assert stale > 0 and solved > 0


def test_stranger_between_two_solves_changes_nothing(flagship_folder, tmp_path):
    """A controller flies an instance with a wall; a datagram from 127.0.0.2 without obstacles
    comes between its two solves; the controller's second (warm) solve is the in-process one.
    Server and in-process solver have no time budget: the bits must not depend on the load."""
    uav = import_example()
    ps = random_obstacle_instances(6, seed=5)
    walls = [ps[1], ps[4], ps[2]]  # segments (walls), and walls with circles
    ref = codegen.load(flagship_folder)
    ref.set_settings(time_budget_ms=0)
    srv = Server(flagship_folder / "uav_nav_server", tmp_path, ["--time-budget-ms", "0"])
    try:
        for p in walls:
            x0 = list(p[:8])
            empty = uav.parameter(x0, [6.0, 0.0, 1.0, 0, 0, 0, 0, 0])  # the same UAV, no obstacles
            with UdpClient(HOST, srv.udp, timeout=30.0) as ctl, \
                    UdpClient(HOST, srv.udp, timeout=30.0, source="127.0.0.2") as stranger:
                got = [ctl.solve(p, initial_guess=[9.81, 0.0, 0.0] * 40)]
                stranger.solve(empty)
                got.append(ctl.solve(p))
            ref.reset()
            want = [ref.solve(p, initial_guess=[9.81, 0.0, 0.0] * 40)]
            ref.reset()
            # the server's warm start: the controller's last solution shifted by one stage
            z = want[0].solution
            want.append(ref.solve(p, initial_guess=np.concatenate([z[ref.nu:], z[-ref.nu:]])))
            g, w = [result_bits(r) for r in got], [result_bits(r) for r in want]
            for k in ("solution", "cost", "f2_norm", "num_inner_iterations", "exit_status"):
                assert g[1][k] == w[1][k], k
    finally:
        srv.stop()
    assert srv.proc.returncode == 0, srv.log.read_text()


def test_selftest_and_server_arguments_checked(flagship_folder):
    """The self-test's REPEATS and the server's options are checked for range (exit code 2 with
    a message naming the problem) instead of overflowing."""
    exe = flagship_folder / "uav_nav_selftest"
    for arg in ("536870912", "0", "-3", "abc", "1e3", "99999999999999999999"):
        r = subprocess.run([str(exe), arg], capture_output=True, text=True, timeout=30)
        assert r.returncode == 2 and "REPEATS must be an integer from 1 to" in r.stderr, (arg, r.stderr)
    r = subprocess.run([str(exe), "1"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "solves=" in r.stdout, r.stdout + r.stderr
    server = flagship_folder / "uav_nav_server"
    for args in (["--max-request-bytes", str(1 << 30), "--max-connections", "1024"], ["--max-queue-ms", "-1"],
                 ["--max-clients", "0"], ["--bind", "0.0.0.0"], ["--tcp", "65536"]):
        r = subprocess.run([str(server), *args], capture_output=True, text=True, timeout=30)
        assert r.returncode == 2 and "error" in r.stderr, (args, r.stderr)
