"""The general problem forms served over TCP and UDP, called through the Python, C and Go clients.

Two generated servers on loopback: the tracking OCP of examples/tracking.py (a stage-wise reference,
an input ball, state bounds, terminal constraints) and a plain NLP (codegen.Nlp, a constrained
Rosenbrock over a ball). For the same request sequence (a solve with an initial guess, then a
warm-started one) every client must get the bits of the in-process solve.
"""
from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

import codegen
from codegen.client import TcpClient, UdpClient
from support import import_example
from support.flagship_server import (HOST, STATUS, Server, c_values, go_solve, parse_example, ref_sequence,
                                     same_sequence)
from support.problems import rosenbrock


@pytest.fixture(scope="module", params=["tracking", "nlp"])
def form(request, tmp_path_factory):
    """(folder, server, cases): a built form, its server running without a time budget."""
    out = tmp_path_factory.mktemp(f"served_{request.param}")
    if request.param == "tracking":
        mod = import_example("tracking")
        folder = codegen.build(mod.make_problem(), out)
        s = codegen.load(folder)
        cases = []
        rng = np.random.default_rng(6)
        for b in mod.random_instances(3, seed=9):
            p = s.parameter_vector(**b)
            cases.append({"p": list(map(float, p)), "z0": list(rng.uniform(-1.0, 1.0, s.nz)),
                          "p2": list(map(float, s.parameter_vector(x0=b["x0"] * 0.9, ref=b["ref"])))})
    else:
        folder = codegen.build(rosenbrock(), out)
        cases = [{"p": [1.0, 100.0], "z0": [0.1, -0.2, 0.3], "p2": [0.5, 20.0]},
                 {"p": [-0.3, 50.0], "z0": [0.0, 0.0, 0.0], "p2": [1.5, 10.0]}]
    srv = Server(folder / f"{folder.name}_server", out, ["--time-budget-ms", "0"])
    yield folder, srv, cases
    srv.stop()
    assert srv.proc.returncode == 0, srv.log.read_text()


def _reference(folder):
    s = codegen.load(folder)
    s.set_settings(time_budget_ms=0)
    return s


def test_python_clients_same_bits(form):
    folder, srv, cases = form
    ref = _reference(folder)
    manifest = folder / "manifest.json"
    with UdpClient(HOST, srv.udp, timeout=10.0, manifest=manifest) as udp:
        tcp = TcpClient(HOST, srv.tcp, timeout=20.0, manifest=manifest)
        for c in cases:
            steps = [(c["p"], c["z0"]), (c["p2"], None)]
            for client in (udp, tcp):
                ref.reset()
                same_sequence(lambda: [client.solve(p, initial_guess=z) for p, z in steps],
                               lambda: ref_sequence(ref, steps))


def test_c_client_same_bits(form, c_example):
    folder, srv, cases = form
    ref = _reference(folder)
    m = json.loads((folder / "manifest.json").read_text())
    for c in cases:
        def client():
            r = subprocess.run([str(c_example), "-p", str(srv.udp), "-t", "20000", "-g", "-z", "-n", "2"],
                               input=c_values(c["p"], c["z0"]), capture_output=True, text=True, timeout=60)
            assert r.returncode == 0, r.stdout + r.stderr
            assert r.stdout.splitlines()[0] == (f"pong {m['name']} np {m['np']} nz {m['nz']} ny {m['ny']} "
                                                f"nu {m['nu']}")
            res = parse_example(r.stdout)
            for x in res:
                assert x.pop("u0") == x["solution"][:m["nu"]]
            return res
        same_sequence(client, lambda: ref_sequence(ref, [(c["p"], c["z0"]), (c["p"], None)]))


def test_go_client_same_bits(form, go_cmd):
    folder, srv, cases = form
    ref = _reference(folder)
    m = json.loads((folder / "manifest.json").read_text())
    for proto, addr in (("-udp", f"{HOST}:{srv.udp}"), ("-tcp", f"{HOST}:{srv.tcp}")):
        for c in cases:
            req = {"parameter": c["p"], "initial_guess": c["z0"]}

            def client():
                r = go_solve(go_cmd, [proto, addr, "-timeout", "30s", "-n", "2"], req, timeout=90)
                assert r.returncode == 0, r.stdout + r.stderr
                lines = [json.loads(x) for x in r.stdout.splitlines()]
                for x in lines:
                    assert STATUS[x.pop("status")] == x["exit_status"]
                    x.pop("solve_time_ms"), x.pop("nu", None)
                    assert len(x.pop("lagrange_multipliers")) == m["ny"]
                return lines
            ref.reset()
            same_sequence(client, lambda: [ref.solve(c["p"], initial_guess=c["z0"]), ref.solve(c["p"])])
