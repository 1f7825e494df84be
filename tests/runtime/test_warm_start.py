"""warm_start= of Solver.solve and the server's implicit warm start.

Without an initial guess a solve starts from the previous solution shifted by one stage
("shift", the default), from it as it is ("previous"), or cold from the fallback plan ("none",
as after reset()). Each mode is compared bit for bit with the solve it stands for; the server's
implicit warm start (over TCP) is the shifted one; and a closed loop on the crane shows what the
shift is for (inner iterations with "previous" and "shift").
"""
from __future__ import annotations

import statistics

import casadi as ca
import numpy as np
import pytest

import codegen
from codegen.client import TcpClient
from codegen.errors import SolverError

from support import import_example
from support.flagship_server import HOST, Server
from support.problems import dint_problem, planar_problem

P1 = {"dint": [0.2, -0.1, 1.0], "planar": [0.0, 0.0, 0.1, 0.0, 0.3, -0.2], "nlp": [0.4, 0.0, 1.0]}
P2 = {"dint": [0.25, 0.3, 1.0], "planar": [0.02, 0.0, 0.2, 0.05, 0.5, -0.4], "nlp": [0.5, 0.2, 1.0]}


def nlp_problem() -> codegen.Problem:
    """The double integrator with one stage: a plain NLP (z = u_0)."""
    return dint_problem("nlp1", horizon=1)


@pytest.fixture(scope="module")
def folders(tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("warm")
    return {"dint": codegen.build(dint_problem(), out), "planar": codegen.build(planar_problem(), out),
            "nlp": codegen.build(nlp_problem(), out)}


def shifted(z: np.ndarray, nu: int) -> np.ndarray:
    """(u_1, ..., u_{N-1}, u_{N-1}), stage-major."""
    return np.concatenate([z[nu:], z[len(z) - nu:]])


def _bits(r) -> tuple:
    return (r.solution.tobytes(), r.exit_status, r.num_inner_iterations, r.num_outer_iterations,
            float(r.cost).hex())


@pytest.mark.parametrize("name", ["dint", "planar", "nlp"])
def test_modes_equal_the_solves_they_stand_for(folders, name):
    a, b = codegen.load(folders[name]), codegen.load(folders[name])
    p1, p2 = P1[name], P2[name]
    first = a.solve(p1)
    assert _bits(b.solve(p1)) == _bits(first)
    # the default is the shift: the explicit shifted guess gives the same bits
    z_shift = shifted(first.solution, a.nu)
    want = b.solve(p2, initial_guess=z_shift)
    got = a.solve(p2)
    assert _bits(got) == _bits(want)
    # "shift" named, "previous", "none" (the fallback plan, as after reset())
    base = got.solution
    assert _bits(a.solve(p1, warm_start="shift")) == _bits(b.solve(p1, initial_guess=shifted(base, a.nu)))
    base = a.solve(p2, initial_guess=base).solution
    assert _bits(a.solve(p1, warm_start="previous")) == _bits(b.solve(p1, initial_guess=base))
    a.solve(p2)
    b.reset()
    assert _bits(a.solve(p1, warm_start="none")) == _bits(b.solve(p1))
    z = a.solve(p2, initial_guess=base).solution
    c = codegen.load(folders[name])
    c.solve(p2, initial_guess=base)  # c holds the same solution z as a
    if name == "nlp":
        # one stage shifts to itself: "shift" is "previous"
        assert _bits(a.solve(p1, warm_start="shift")) == _bits(b.solve(p1, initial_guess=z))
        assert _bits(c.solve(p1, warm_start="previous")) == _bits(b.solve(p1, initial_guess=z))
    else:
        # with several stages the two modes start elsewhere and end elsewhere
        assert _bits(a.solve(p1, warm_start="shift")) != _bits(c.solve(p1, warm_start="previous"))


def test_a_shifted_start_is_projected_onto_the_rate_chains(folders):
    """planar: |u_k - u_{k-1}| <= 0.5 with u_{-1} from p; the shifted plan of another uprev
    breaks the first rate limit, and the solve (projected start) still meets it."""
    s = codegen.load(folders["planar"])
    s.solve(P1["planar"])
    p = list(P1["planar"])
    p[4:6] = [-2.0, 2.0]  # u_{-1} far from the previous plan's u_1
    r = s.solve(p)
    u = r.solution.reshape(-1, 2)
    du = np.abs(np.diff(np.vstack([p[4:6], u]), axis=0))
    assert du.max() <= 0.5 + 1e-12, du.max()


def test_bad_warm_start_raises_and_changes_nothing(folders):
    s, ref = codegen.load(folders["dint"]), codegen.load(folders["dint"])
    s.solve(P1["dint"])
    ref.solve(P1["dint"])
    for bad in ("shifted", "", None, 1, "SHIFT"):
        with pytest.raises(SolverError) as e:
            s.solve(P2["dint"], warm_start=bad)
        assert "warm_start" in str(e.value) and "'shift', 'previous', 'none'" in str(e.value), str(e.value)
    assert _bits(s.solve(P2["dint"])) == _bits(ref.solve(P2["dint"]))


def test_server_warm_start_is_the_shifted_solution(folders, tmp_path):
    for name in ("planar", "nlp"):
        folder = folders[name]
        srv = Server(folder / f"{folder.name}_server", tmp_path, [])
        try:
            tcp = TcpClient(HOST, srv.tcp, timeout=10.0, manifest=folder / "manifest.json")
            got = [tcp.solve(P1[name]), tcp.solve(P2[name]), tcp.solve(P1[name])]
        finally:
            srv.stop()
        ref = codegen.load(folder)
        want = [ref.solve(P1[name])]
        want.append(ref.solve(P2[name], initial_guess=shifted(want[0].solution, ref.nu)))
        want.append(ref.solve(P1[name], initial_guess=shifted(want[1].solution, ref.nu)))
        for g, w in zip(got, want):
            assert np.asarray(g.solution, dtype=float).tobytes() == w.solution.tobytes(), name
            assert g.num_inner_iterations == w.num_inner_iterations
            assert float(g.cost).hex() == float(w.cost).hex()
        # and the same bits as the binding's own default
        ref2 = codegen.load(folder)
        assert [_bits(ref2.solve(p)) for p in (P1[name], P2[name], P1[name])] == [_bits(w) for w in want]


def test_closed_loop_inner_iterations_shift_vs_previous(tmp_path):
    """The crane moves its load for 2 s from three seeded starts (the plant is the model's RK4
    step, the time budget lifted); the median inner iterations per solve, each mode."""
    crane = import_example("crane")
    folder = codegen.build(crane.make_problem("crane_ws"), tmp_path)
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 1)
    h = crane.TS

    def f(x_, u_):
        return crane.dynamics(x_, u_, None)

    k1 = f(x, u); k2 = f(x + h / 2 * k1, u); k3 = f(x + h / 2 * k2, u); k4 = f(x + h * k3, u)
    step = ca.Function("step", [x, u], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    inner = {}
    for mode in ("previous", "shift"):
        s = codegen.load(folder)
        s.set_settings(time_budget_ms=0)
        its = []
        for p0 in crane.random_instances(3, seed=4):
            s.reset()
            xk, uprev = np.array(p0[:4]), 0.0
            for _ in range(40):
                r = s.solve([*xk, p0[4], uprev, p0[6]], warm_start=mode)
                its.append(r.num_inner_iterations)
                uprev = float(r.solution[0])
                xk = np.array(step(xk, uprev)).reshape(-1)
        inner[mode] = its
    med = {m: statistics.median(v) for m, v in inner.items()}
    print(f"crane closed loop, {len(inner['shift'])} solves per mode: median inner iterations "
          f"previous {med['previous']}, shift {med['shift']}; mean previous "
          f"{statistics.mean(inner['previous']):.1f}, shift {statistics.mean(inner['shift']):.1f}")
    assert med["shift"] <= med["previous"], med
