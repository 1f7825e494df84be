"""Cross-compiled solvers under real emulation (qemu-user): the Atom x5 build
under an Atom CPU without AVX (Denverton), and the aarch64 build.

The emulated servers answer UDP and TCP solve requests on loopback, and
their solutions match the native in-process solve to 1e-6.
"""
from __future__ import annotations

import re
import shutil
import socket
import subprocess
import tarfile
import time
from pathlib import Path

import numpy as np
import pytest

import codegen
from codegen import cross
from codegen.client import TcpClient, UdpClient

from support import run

QEMU_X86 = shutil.which("qemu-x86_64")
QEMU_ARM = shutil.which("qemu-aarch64")
AARCH64_CC = shutil.which("aarch64-linux-gnu-gcc")


def host_has_avx() -> bool:
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return re.search(r"^flags\s*:.*\bavx\b", flags, re.M) is not None


def free_port(kind=socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """A server process (optionally under an emulator) on free loopback ports."""

    def __init__(self, cmd_prefix, exe: Path, extra=()):
        self.tcp, self.udp = free_port(), free_port(socket.SOCK_DGRAM)
        cmd = [*cmd_prefix, str(exe), "--bind", "127.0.0.1", "--tcp", str(self.tcp), "--udp", str(self.udp),
               "--time-budget-ms", "0", *extra]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.time() + 60
        lines = []
        while time.time() < deadline:
            line = self.proc.stdout.readline()
            if not line:
                break
            lines.append(line)
            if "listening udp" in line:
                return
        self.stop()
        raise AssertionError(f"server did not start: {cmd}\n{''.join(lines)}{self.proc.stderr.read()}")

    def stop(self):
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()


@pytest.fixture(scope="module")
def requests(uav):
    """Flagship requests: parameter and initial guess (cold), easy to hard."""
    hover = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    goal = [6.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    g = [9.81, 0.0, 0.0] * 40
    return [
        (uav.parameter(hover, goal), g),
        (uav.parameter(hover, goal, circles=[[1.5, 0.1, 0.7]]), g),
        (uav.parameter([0.5, 0.2, 1.0, 0.8, 0.0, 0.0, 0.0, 0.05], goal, segments=[[1.8, -1.5, 1.8, -0.1]]), g),
    ]


@pytest.fixture(scope="module")
def reference(flagship_folder, requests):
    """The native in-process solutions with the time budget lifted."""
    s = codegen.load(flagship_folder)
    s.set_settings(time_budget_ms=0)
    return [s.solve(p, initial_guess=z).solution for p, z in requests]


def check_server(srv: Server, requests, reference, manifest):
    udp = UdpClient("127.0.0.1", srv.udp, timeout=60.0, manifest=manifest)
    tcp = TcpClient("127.0.0.1", srv.tcp, timeout=60.0)
    try:
        assert udp.ping()["nz"] == 120
        for (p, z), ref in zip(requests, reference):
            ru = udp.solve(p, initial_guess=z)
            rt = tcp.solve(p, initial_guess=z)
            assert np.all(np.isfinite(ru.solution)) and np.all(np.isfinite(rt.solution))
            np.testing.assert_allclose(ru.solution, ref, rtol=0, atol=1e-6)
            np.testing.assert_allclose(rt.solution, ref, rtol=0, atol=1e-6)
    finally:
        udp.close()


@pytest.fixture(scope="module")
def atom_build(flagship_folder):
    return cross.build_target(flagship_folder, cross.get_target("atom-x5"))


@pytest.mark.skipif(QEMU_X86 is None, reason="qemu-x86_64 not installed (make deps installs qemu-user)")
def test_atom_server_under_denverton(flagship_folder, atom_build, requests, reference):
    srv = Server([QEMU_X86, "-cpu", "Denverton"], atom_build / "uav_nav_server")
    try:
        check_server(srv, requests, reference, flagship_folder / "manifest.json")
    finally:
        srv.stop()


@pytest.mark.skipif(QEMU_X86 is None, reason="qemu-x86_64 not installed")
def test_atom_selftest_prints_statistics(atom_build):
    r = run([QEMU_X86, "-cpu", "Denverton", atom_build / "uav_nav_selftest", "2"], timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    m = re.search(r"solves=(\d+) converged=(\d+) mean=([\d.]+) ms median=([\d.]+) ms p95=([\d.]+) ms "
                  r"max=([\d.]+) ms", r.stdout)
    assert m, r.stdout
    assert int(m.group(1)) == 2 * 4  # the example's 4 instances, twice
    assert "solver memory" in r.stdout


@pytest.mark.skipif(QEMU_X86 is None, reason="qemu-x86_64 not installed")
def test_native_avx_build_is_killed_under_denverton(flagship_folder, tmp_path):
    """Control: the emulated check can fail. A -march=native build on an AVX host uses
    VEX-encoded instructions that the Atom lacks, and dies with SIGILL."""
    if not host_has_avx():
        pytest.skip("this host has no AVX, so -march=native code runs on the Atom core too")
    out = tmp_path / "nat"
    r = run(["make", "-s", "-C", flagship_folder, f"BUILD={out}", "TARGET_FLAGS=-march=native", "STATIC=1",
             str(out / "uav_nav_selftest")])
    assert r.returncode == 0, r.stdout + r.stderr
    r = run([QEMU_X86, "-cpu", "Denverton", out / "uav_nav_selftest", "1"], timeout=120)
    assert r.returncode == -4, f"expected SIGILL (-4), got {r.returncode}: {r.stdout[-500:]}{r.stderr[-500:]}"


@pytest.mark.skipif(QEMU_ARM is None or AARCH64_CC is None,
                    reason="qemu-aarch64 or aarch64-linux-gnu-gcc not installed (make deps installs them)")
def test_aarch64_server_under_qemu(flagship_folder, requests, reference):
    bdir = cross.build_target(flagship_folder, cross.get_target("aarch64"))
    r = run(["file", bdir / "uav_nav_server"]) if shutil.which("file") else None
    if r is not None:
        assert "aarch64" in r.stdout or "ARM" in r.stdout, r.stdout
    srv = Server([QEMU_ARM], bdir / "uav_nav_server")
    try:
        check_server(srv, requests, reference, flagship_folder / "manifest.json")
    finally:
        srv.stop()


@pytest.mark.skipif(QEMU_X86 is None, reason="qemu-x86_64 not installed")
def test_bundle_serves_under_denverton(flagship_folder, tmp_path):
    tar = cross.bundle(flagship_folder, cross.get_target("atom-x5"), tmp_path / "b.tar.gz")
    with tarfile.open(tar) as tf:
        names = tf.getnames()
        tf.extractall(tmp_path / "x")
    root = tmp_path / "x" / "uav_nav-atom-x5"
    for f in ("uav_nav_server", "uav_nav_selftest", "manifest.json", "README.md", "uav_nav.service"):
        assert f"uav_nav-atom-x5/{f}" in names
    assert "ExecStart=/usr/local/bin/uav_nav_server" in (root / "uav_nav.service").read_text()
    srv = Server([QEMU_X86, "-cpu", "Denverton"], root / "uav_nav_server")
    try:
        assert TcpClient("127.0.0.1", srv.tcp, timeout=30).ping(3) == 3
    finally:
        srv.stop()


def test_unknown_target_is_a_clear_error():
    with pytest.raises(codegen.BuildError, match="unknown target 'sparc'.*known: native, atom-x5, aarch64"):
        cross.get_target("sparc")
