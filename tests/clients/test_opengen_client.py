"""OpEn's own Python client (opengen's OptimizerTcpManager) against our server.

The generated flagship server is started on free loopback ports and opengen
connects to it as to a remote OpEn TCP server
(``OptimizerTcpManager(optimizer_path=None, ip=..., port=...)``). Its
``.call(p, initial_guess=...)`` results (solution, cost, exit status,
f2_norm, iterations, ...) must equal the in-process solve bit for bit,
including a warm-started call after one with an initial guess; ``.ping()``
answers; a wrong parameter length comes back as opengen's SolverError with
code 3003 (and a wrong initial guess length with 1600).

opengen is pinned in requirements.txt (it installs alongside the pinned
casadi and numpy).
"""
from __future__ import annotations

import numpy as np
import pytest

import codegen
from support import flagship_instances, random_obstacle_instances
from support.flagship_server import HOST, OUT_OF_TIME, Server, takes_budget_option

opengen_tcp = pytest.importorskip("opengen.tcp.optimizer_tcp_manager",
                                  reason="opengen is not installed (pip install -r requirements.txt)")
from opengen.tcp.solver_error import SolverError as OpenSolverError  # noqa: E402
from opengen.tcp.solver_status import SolverStatus  # noqa: E402

FIELDS = ("exit_status", "num_outer_iterations", "num_inner_iterations", "last_problem_norm_fpr",
          "f2_norm", "penalty", "cost")


@pytest.fixture(scope="module")
def budget_lifted(flagship_folder) -> bool:
    return takes_budget_option(flagship_folder / "uav_nav_server")


@pytest.fixture(scope="module")
def server(flagship_folder, tmp_path_factory, budget_lifted):
    srv = Server(flagship_folder / "uav_nav_server", tmp_path_factory.mktemp("server_open"),
                 ["--time-budget-ms", "0"] if budget_lifted else [])
    yield srv
    srv.stop()
    assert srv.proc.returncode == 0, srv.log.read_text()


@pytest.fixture(scope="module")
def manager(server):
    return opengen_tcp.OptimizerTcpManager(optimizer_path=None, ip=HOST, port=server.tcp)


@pytest.fixture
def reference(flagship_folder, budget_lifted):
    s = codegen.load(flagship_folder)
    if budget_lifted:
        s.set_settings(time_budget_ms=0)
    return s


def _open_key(resp) -> dict:
    assert resp.is_ok(), resp
    st = resp.get()
    assert isinstance(st, SolverStatus)
    d = {k: getattr(st, k) for k in FIELDS}
    d["delta_y_norm_over_c"] = st.f1_infeasibility
    d["lagrange_multipliers"] = list(st.lagrange_multipliers)
    d["solution"] = np.asarray(st.solution, dtype=np.float64).tobytes()
    for k in ("last_problem_norm_fpr", "f2_norm", "penalty", "cost", "delta_y_norm_over_c"):
        d[k] = float(d[k]).hex()
    return d


def _ref_key(r) -> dict:
    d = {k: getattr(r, k) for k in FIELDS}
    d["delta_y_norm_over_c"] = r.delta_y_norm_over_c
    d["lagrange_multipliers"] = list(r.lagrange_multipliers)
    d["solution"] = np.asarray(r.solution, dtype=np.float64).tobytes()
    for k in ("last_problem_norm_fpr", "f2_norm", "penalty", "cost", "delta_y_norm_over_c"):
        d[k] = float(d[k]).hex()
    return d


def _instances():
    ps = [[float(v) for v in p] for p in flagship_instances() + random_obstacle_instances(2, seed=5)]
    rng = np.random.default_rng(1)
    hover = np.array([9.81, 0.0, 0.0] * 40)
    return [(p, [float(v) for v in (hover if i % 2 == 0 else hover + rng.normal(0, 0.2, hover.size))],
             ps[(i + 1) % len(ps)]) for i, p in enumerate(ps)]


def test_opengen_ping(manager):
    assert manager.ping() == {"Pong": 1}


@pytest.mark.parametrize("case", range(6))
def test_opengen_call_same_bits_as_in_process(manager, reference, case):
    p, z0, p2 = _instances()[case]
    for attempt in range(3):
        got = [_open_key(manager.call(p, initial_guess=z0)), _open_key(manager.call(p2))]  # 2nd: warm start
        want = [_ref_key(reference.solve(p, initial_guess=z0)), _ref_key(reference.solve(p2))]
        if any(d["exit_status"] == OUT_OF_TIME for d in got + want) and attempt < 2:
            continue  # only possible with a time budget: timing, not the protocol, decided
        for i, (g, w) in enumerate(zip(got, want)):
            assert g == w, f"call {i}: fields differ: {sorted(k for k in w if g[k] != w[k])}"
        return


def test_opengen_error_replies(manager, reference):
    p, z0, p2 = _instances()[1]
    first = _open_key(manager.call(p, initial_guess=z0))
    resp = manager.call(p[:-1])
    assert not resp.is_ok()
    err = resp.get()
    assert isinstance(err, OpenSolverError)
    assert err.code == 3003
    assert err.message == "wrong number of parameters: provided 76, expected 77"
    resp = manager.call(p, initial_guess=z0[:10])
    assert not resp.is_ok() and resp.get().code == 1600
    assert "initial guess has incompatible dimensions: provided 10, expected 120" in resp.get().message
    # the rejected calls changed nothing: the warm start is still the first call's solution
    second = _open_key(manager.call(p2))
    want = [_ref_key(reference.solve(p, initial_guess=z0)), _ref_key(reference.solve(p2))]
    if not any(d["exit_status"] == OUT_OF_TIME for d in [first, second] + want):
        assert [first, second] == want
