"""Shared fixtures of the tests (their helpers are in tests/support/).

* ``uav``: the flagship example module (examples/uav_nav.py), imported by path.
* ``flagship_folder``: the flagship generated and compiled once per session
  into a temporary folder (never into generated/).
* ``flagship``: a freshly loaded :class:`codegen.Solver` of that folder for
  each test (its own memory, default settings, cold warm start);
* ``server``, ``keyed_server``, ``reference``, ``cases``: the flagship's generated server on free
  loopback ports (plain and with a key), an in-process solver with its settings, and the request
  sequences the clients are compared on; ``c_example``, ``go_env``, ``go_cmd``: the C and Go clients;
* ``server_bin``: the server program around the fake solver, compiled once per session.
"""
from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from typing import Dict, List

import numpy as np
import pytest

from support import cc_compile, flagship_instances, import_example, random_obstacle_instances, run
from support.fake_server import SERVER_SOURCES, compile_program
from support.flagship_server import CLIENTS_C, CLIENTS_GO, KEY, Server, go_toolchain, need_cc, takes_budget_option

import codegen  # noqa: E402  (support puts the repository on sys.path)


@pytest.fixture(scope="session")
def uav():
    """The flagship example module."""
    return import_example()


@pytest.fixture(scope="session")
def flagship_folder(tmp_path_factory, uav) -> Path:
    """The flagship generated and compiled once, in a temporary folder."""
    out = tmp_path_factory.mktemp("flagship")
    return codegen.build(uav.make_problem(), out=out, instances=uav.instances())


@pytest.fixture(scope="session")
def flagship_final(uav):
    """The flagship's FinalProblem (for whole-horizon CasADi functions)."""
    return uav.make_problem().finalize()


@pytest.fixture
def flagship(flagship_folder) -> codegen.Solver:
    """A freshly loaded flagship solver (own memory and settings), default formulation."""
    return codegen.load(flagship_folder)


@pytest.fixture(scope="session")
def flagship_paper_folder(tmp_path_factory, uav) -> Path:
    """The flagship in the paper's formulation (quadratic penalty, q = 1e3 x 4^i, four outer
    iterations, rate limits penalised), generated and compiled once."""
    out = tmp_path_factory.mktemp("flagship_paper")
    return codegen.build(uav.make_problem(formulation="paper"), out=out, instances=uav.instances())


@pytest.fixture(scope="session")
def flagship_paper_final(uav):
    """The paper formulation's FinalProblem."""
    return uav.make_problem(formulation="paper").finalize()


@pytest.fixture
def flagship_paper(flagship_paper_folder) -> codegen.Solver:
    """A freshly loaded flagship solver in the paper's formulation."""
    return codegen.load(flagship_paper_folder)


@pytest.fixture(scope="session")
def have_valgrind() -> bool:
    return shutil.which("valgrind") is not None


# ---------------------------------------------------------------- the flagship's server and its clients

@pytest.fixture(scope="module")
def budget_lifted(flagship_folder) -> bool:
    """True when the server's time budget can be lifted (then both sides solve without one)."""
    return takes_budget_option(flagship_folder / "uav_nav_server")


@pytest.fixture(scope="module")
def server(flagship_folder, tmp_path_factory, budget_lifted):
    exe = flagship_folder / "uav_nav_server"
    # no stale bound: on a loaded machine a request may wait in the queue longer than 50 ms
    srv = Server(exe, tmp_path_factory.mktemp("server"),
                 (["--time-budget-ms", "0"] if budget_lifted else []) + ["--max-queue-ms", "0"])
    yield srv
    srv.stop()
    assert srv.proc.returncode == 0, srv.log.read_text()


@pytest.fixture
def reference(flagship_folder, budget_lifted):
    """A fresh in-process solver with the server's settings."""
    s = codegen.load(flagship_folder)
    if budget_lifted:
        s.set_settings(time_budget_ms=0)
    return s


@pytest.fixture(scope="module")
def cases() -> List[Dict]:
    """(parameter, initial guess, second parameter for the warm-started solve)."""
    ps = flagship_instances() + random_obstacle_instances(2, seed=11)
    rng = np.random.default_rng(3)
    hover = [9.81, 0.0, 0.0] * 40
    out = []
    for i, p in enumerate(ps):
        guess = hover if i % 2 == 0 else list(np.array(hover) + rng.normal(0, 0.2, 120))
        out.append({"p": [float(v) for v in p], "z0": [float(v) for v in guess],
                    "p2": [float(v) for v in ps[(i + 1) % len(ps)]]})
    return out


@pytest.fixture(scope="module")
def c_example(tmp_path_factory) -> Path:
    need_cc()
    out = tmp_path_factory.mktemp("c_client") / "mpc_example"
    return cc_compile([CLIENTS_C / "example.c"], out, extra=["-O2"], include=[CLIENTS_C], libs=())


@pytest.fixture(scope="module")
def go_env(tmp_path_factory) -> Dict[str, str]:
    go = go_toolchain()
    if go is None:
        pytest.skip("the Go toolchain (go) is not installed")
    gopath = tmp_path_factory.mktemp("gopath")
    env = dict(os.environ)
    # the build cache is kept in the system's temporary folder between runs (a cold one takes tens of seconds)
    env.update(GOPATH=str(gopath), GOCACHE=os.environ.get("MPC_GOCACHE", str(Path(tempfile.gettempdir()) / "mpcclient-gocache")),
               GOFLAGS="-mod=mod", GOPROXY="off", GOTOOLCHAIN="local", CGO_ENABLED="0", GO=go)
    return env


@pytest.fixture(scope="module")
def go_cmd(go_env, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("go_bin") / "mpcsolve"
    r = run([go_env["GO"], "build", "-o", out, "./cmd/mpcsolve"], cwd=CLIENTS_GO, env=go_env, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    return out


@pytest.fixture(scope="module")
def keyed_server(flagship_folder, tmp_path_factory, budget_lifted):
    """The flagship server started with --key (the key 00 01 .. 1f)."""
    d = tmp_path_factory.mktemp("keyed")
    key_file = d / "uav.key"
    key_file.write_text(KEY.hex() + "\n")
    srv = Server(flagship_folder / "uav_nav_server", d,
                 ["--key", str(key_file)] + (["--time-budget-ms", "0"] if budget_lifted else []) + ["--max-queue-ms", "0"])
    srv.key_file = key_file
    yield srv
    srv.stop()
    assert srv.proc.returncode == 0, srv.log.read_text()


# ---------------------------------------------------------------- the fake server


@pytest.fixture(scope="session")
def server_bin(tmp_path_factory) -> Path:
    """The server program around the fake solver (tests/c/fake_solver.c), with sanitizers when
    they link, compiled once for every server test."""
    exe = tmp_path_factory.mktemp("fake_server") / "fake_server"
    compile_program(exe, SERVER_SOURCES)
    return exe
