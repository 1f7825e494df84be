"""The Rust client (clients/rust) against its own tests and against the real flagship server.

* ``cargo test``: the crate's tests, which read the hex vectors of docs/PROTOCOL.md 3.7 from the
  document and run the client against fake servers on loopback;
* its ``mpcsolve`` command over UDP and TCP must get the same bits as the in-process solve doing
  the same sequence (a solve with an initial guess, then a warm-started one), with named
  parameters packed from the manifest as codegen packs them, and the server's error codes.

The crates (serde_json and what it needs) come from crates.io on the first build; the build is
kept in the system's temporary folder between runs (a cold one takes about 10 s).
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
from typing import Dict, List, Optional

import pytest

from codegen.binding import pack_parameters
from support import ROOT, run
from support.flagship_server import HOST, STATUS, free_port, ref_sequence, same_sequence

CLIENTS_RUST = ROOT / "clients" / "rust"


def _cargo() -> Optional[str]:
    return shutil.which("cargo") or next((c for c in (str(Path.home() / ".cargo" / "bin" / "cargo"),)
                                          if os.access(c, os.X_OK)), None)


@pytest.fixture(scope="module")
def cargo_env() -> Dict[str, str]:
    cargo = _cargo()
    if cargo is None:
        pytest.skip("the Rust toolchain (cargo) is not installed")
    env = dict(os.environ)
    env["PATH"] = str(Path(cargo).parent) + os.pathsep + env.get("PATH", "")
    env["CARGO_TARGET_DIR"] = os.environ.get("MPC_CARGO_TARGET", str(Path(tempfile.gettempdir()) / "mpcclient-rust-target"))
    env["CARGO"] = cargo
    return env


@pytest.fixture(scope="module")
def rust_cmd(cargo_env) -> Path:
    r = run([cargo_env["CARGO"], "build", "--locked", "--bin", "mpcsolve"], cwd=CLIENTS_RUST, env=cargo_env, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    exe = Path(cargo_env["CARGO_TARGET_DIR"]) / "debug" / "mpcsolve"
    assert exe.exists()
    return exe


def test_rust_unit_tests_against_doc_vectors(cargo_env):
    r = run([cargo_env["CARGO"], "test", "--locked"], cwd=CLIENTS_RUST, env=cargo_env, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    results = [line for line in r.stdout.splitlines() if line.startswith("test result:")]
    assert results and all(" 0 failed" in line for line in results), r.stdout
    assert "encoders_give_the_documents_bytes ... ok" in r.stdout and "decoders_read_the_documents_replies ... ok" in r.stdout


def _solve(exe: Path, args: List[str], request: Optional[Dict] = None, timeout: float = 60):
    return subprocess.run([str(exe), *args], input=json.dumps(request) if request is not None else "",
                          capture_output=True, text=True, timeout=timeout)


def _results(lines: List[Dict]) -> List[Dict]:
    """Result lines in the comparison's terms: the numeric status checked against the name, u_0 first."""
    for x in lines:
        assert STATUS[x.pop("status")] == x["exit_status"]
        assert x.pop("u0") == x["solution"][:3]
        assert x.pop("nu") == 3
        x.pop("solve_time_ms")
        # the default (augmented Lagrangian) hands back its multipliers: not compared
        assert len(x.pop("lagrange_multipliers")) == 600
    return lines


def test_rust_command_same_bits_as_in_process(server, reference, cases, rust_cmd, flagship_folder):
    manifest = str(flagship_folder / "manifest.json")
    for proto, addr in (("--udp", f"{HOST}:{server.udp}"), ("--tcp", f"{HOST}:{server.tcp}")):
        for c in cases[:4]:
            req = {"parameter": c["p"], "initial_guess": c["z0"]}
            if c is cases[1]:
                req["initial_penalty"] = 100.0

            def client():
                r = _solve(rust_cmd, [proto, addr, "--timeout-ms", "10000", "-n", "2", "--ping", "--manifest", manifest],
                           req)
                assert r.returncode == 0, r.stdout + r.stderr
                lines = [json.loads(x) for x in r.stdout.splitlines()]
                if proto == "--udp":
                    assert lines[0] == {"name": "uav_nav", "np": 77, "nz": 120, "ny": 600, "nu": 3}
                else:
                    assert lines[0] == {"Pong": 1}
                return _results(lines[1:])
            same_sequence(client, lambda: [reference.solve(c["p"], initial_guess=c["z0"],
                                                            initial_penalty=req.get("initial_penalty")),
                                            reference.solve(c["p"])])


def test_rust_named_parameters_same_bits_as_in_process(server, reference, cases, rust_cmd, flagship_folder):
    m = json.loads((flagship_folder / "manifest.json").read_text())
    blocks = {"x0": [0.0, 0.0, 1.0, 0.3, 0.0, 0.0, 0.0, 0.0], "xref": [6.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
              "circles": [[2.0, 0.1, 0.9], [3.5, -0.8, 0.6]], "segments": [[4.0, 1.0, 4.0, 2.5]]}
    p = pack_parameters(m, blocks)
    z0 = cases[0]["z0"]
    for proto, addr in (("--udp", f"{HOST}:{server.udp}"), ("--tcp", f"{HOST}:{server.tcp}")):
        def client():
            r = _solve(rust_cmd, [proto, addr, "--timeout-ms", "10000", "--manifest", str(flagship_folder / "manifest.json")],
                       {"blocks": blocks, "initial_guess": z0})
            assert r.returncode == 0, r.stdout + r.stderr
            return _results([json.loads(x) for x in r.stdout.splitlines()])
        same_sequence(client, lambda: ref_sequence(reference, [(p, z0)]))
    r = _solve(rust_cmd, ["--udp", f"{HOST}:{server.udp}", "--manifest", str(flagship_folder / "manifest.json")],
               {"blocks": {"x0": [0.0] * 8, "circles": [[1.0, 1.0, 1.0]] * 6}})
    assert r.returncode == 2 and "circles: 6 items but only 5 slots" in r.stderr, r.stderr
    r = _solve(rust_cmd, ["--udp", f"{HOST}:{server.udp}"], {"blocks": {"x0": [0.0] * 8}})
    assert r.returncode == 2 and "named blocks need --manifest FILE" in r.stderr, r.stderr


def test_rust_command_with_a_key_same_bits(keyed_server, reference, cases, rust_cmd, tmp_path, flagship_folder):
    """mpcsolve --key against a keyed server: the in-process bits over both protocols (it
    learns the server's epoch from a signed refusal); without the key, or with another one,
    nothing is solved and it fails."""
    c = cases[0]
    req = {"parameter": c["p"], "initial_guess": c["z0"]}
    for proto, addr in (("--udp", f"{HOST}:{keyed_server.udp}"), ("--tcp", f"{HOST}:{keyed_server.tcp}")):
        def client():
            r = _solve(rust_cmd, [proto, addr, "--timeout-ms", "10000", "-n", "2", "--key", str(keyed_server.key_file),
                                  "--manifest", str(flagship_folder / "manifest.json")], req)
            assert r.returncode == 0, r.stdout + r.stderr
            return _results([json.loads(x) for x in r.stdout.splitlines()])
        same_sequence(client, lambda: [reference.solve(c["p"], initial_guess=c["z0"]), reference.solve(c["p"])])
    other = tmp_path / "other.key"
    other.write_text(bytes(range(100, 132)).hex())
    other.chmod(0o600)
    for proto, addr, code in (("--udp", f"{HOST}:{keyed_server.udp}", 1), ("--tcp", f"{HOST}:{keyed_server.tcp}", 1)):
        r = _solve(rust_cmd, [proto, addr, "--timeout-ms", "1000", "--key", str(other)], req)
        assert r.returncode == code, r.stdout + r.stderr
    weak = tmp_path / "weak.key"
    weak.write_text("00" * 32)
    weak.chmod(0o600)
    r = _solve(rust_cmd, ["--udp", f"{HOST}:{keyed_server.udp}", "--key", str(weak)], req)
    assert r.returncode == 2 and "weak key" in r.stderr, r.stderr


def test_rust_command_error_replies(server, cases, rust_cmd):
    p = cases[0]["p"]
    for proto, addr in (("--udp", f"{HOST}:{server.udp}"), ("--tcp", f"{HOST}:{server.tcp}")):
        r = _solve(rust_cmd, [proto, addr, "--timeout-ms", "10000"], {"parameter": p[:-2]})
        assert r.returncode == 3, r.stdout + r.stderr
        assert json.loads(r.stdout) == {"type": "Error", "code": 3003,
                                        "message": "wrong number of parameters: provided 75, expected 77"}
        r = _solve(rust_cmd, [proto, addr, "--timeout-ms", "10000"], {"parameter": p, "initial_guess": [0.0] * 7})
        assert r.returncode == 3 and json.loads(r.stdout)["code"] == 1600, r.stdout + r.stderr
    # plain numbers on the command line (warm start)
    r = subprocess.run([str(rust_cmd), "--udp", f"{HOST}:{server.udp}", *map(repr, p)], capture_output=True,
                       text=True, timeout=30)
    assert r.returncode == 0 and len(json.loads(r.stdout)["solution"]) == 120, r.stdout + r.stderr
    r = subprocess.run([str(rust_cmd), "--udp", f"{HOST}:{server.udp}", "--tcp", f"{HOST}:{server.tcp}", "1"],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "exactly one of --udp ADDR and --tcp ADDR" in r.stderr


def test_rust_command_times_out_without_server(rust_cmd):
    # a bound socket that never answers: no reply, no ICMP refusal
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:
        silent.bind((HOST, 0))
        t0 = time.monotonic()
        r = subprocess.run([str(rust_cmd), "--udp", f"{HOST}:{silent.getsockname()[1]}", "--timeout-ms", "200", "1", "2"],
                           capture_output=True, text=True, timeout=30)
        assert r.returncode == 1 and "no reply within 200 ms" in r.stderr, r.stderr
        assert time.monotonic() - t0 < 5
    port = free_port(socket.SOCK_STREAM)  # nothing listens: refused
    r = subprocess.run([str(rust_cmd), "--tcp", f"{HOST}:{port}", "--timeout-ms", "200", "1"], capture_output=True,
                       text=True, timeout=30)
    assert r.returncode == 1 and "socket error" in r.stderr, r.stderr
