"""DSL errors name the field and write nothing; a small non-UAV problem builds
and solves to IPOPT's answer."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import codegen


def base(name="dint", dynamics=True, cost=True, bounds=True, **settings):
    """A double integrator (x = (position, velocity), u = acceleration), RK4."""
    prob = codegen.Problem(name, nx=2, nu=1, horizon=20, ts=0.1)
    prob.parameter("x0", 2)
    prob.parameter("target", 1, default=[1.0])
    prob.initial_state("x0")
    if dynamics:
        prob.continuous_dynamics(lambda x, u, p: ca.vertcat(x[1], u[0]), integrator="rk4")
    if cost:
        prob.stage_cost(lambda s: 10 * (s.x_next[0] - s.p.target) ** 2 + s.x_next[1] ** 2 + 0.1 * s.u[0] ** 2)
    if bounds:
        prob.input_bounds([-1.0], [1.0])
    if settings:
        prob.settings(**settings)
    return prob


def _mutations():
    def wrong_size_dynamics(p):
        p.continuous_dynamics(lambda x, u, q: ca.vertcat(x[1], u[0], x[0]))

    def wrong_size_discrete(p):
        p.discrete_dynamics(lambda x, u, q: x[0] + u[0])

    def nonscalar_cost(p):
        p.stage_cost(lambda s: s.x_next)

    def nonscalar_terminal(p):
        p.terminal_cost(lambda x, q: x)

    def bad_penalty_factor(p):
        p.settings(penalty_factor=1.0)

    def shrinking_penalty(p):
        p.settings(penalty_factor=0.5)

    def negative_circles(p):
        p.circles(-1)

    def negative_segments(p):
        p.segments(-2, safety=0.4)

    def no_dynamics(p):
        p._dyn = None

    def bounds_length(p):
        p.input_bounds([-1.0, -1.0], [1.0, 1.0])

    def bounds_order(p):
        p.input_bounds([1.0], [-1.0])

    def unknown_setting(p):
        p.settings(warp_speed=9)

    def bad_tolerance(p):
        p.settings(tolerance=-1.0)

    def bad_x0_block(p):
        p.initial_state("nowhere")

    def foreign_symbol(p):
        y = ca.SX.sym("y")
        p.stage_cost(lambda s: s.u[0] ** 2 + y)

    return [
        ("dynamics", wrong_size_dynamics, None), ("dynamics", wrong_size_discrete, None),
        ("stage_cost", nonscalar_cost, None), ("terminal_cost", nonscalar_terminal, None),
        ("penalty_factor", bad_penalty_factor, None), ("penalty_factor", shrinking_penalty, None),
        ("circles", negative_circles, "now"), ("segments", negative_segments, "now"),
        ("dynamics", no_dynamics, None), ("input_bounds", bounds_length, None),
        ("input_bounds", bounds_order, None), ("warp_speed", unknown_setting, "now"),
        ("tolerance", bad_tolerance, None), ("initial_state", bad_x0_block, None),
        ("stage_cost", foreign_symbol, None),
    ]


MUTATIONS = _mutations()


@pytest.mark.parametrize("field,mutate,when", MUTATIONS, ids=[m.__name__ for _, m, _ in MUTATIONS])
def test_problem_error_names_the_field_and_writes_nothing(tmp_path, field, mutate, when):
    out = tmp_path / "out"
    out.mkdir()
    prob = base()
    if when == "now":  # rejected at the call itself
        with pytest.raises(codegen.ProblemError, match=field):
            mutate(prob)
        return
    mutate(prob)
    with pytest.raises(codegen.ProblemError, match=field):
        codegen.build(prob, out=out)
    assert list(out.iterdir()) == [], "files were written for a wrong problem"


def test_missing_stage_cost(tmp_path):
    with pytest.raises(codegen.ProblemError, match="stage_cost"):
        codegen.build(base(cost=False), out=tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_missing_input_bounds(tmp_path):
    with pytest.raises(codegen.ProblemError, match="input_bounds"):
        codegen.build(base(bounds=False), out=tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_bad_constructor_arguments():
    with pytest.raises(codegen.ProblemError, match="horizon"):
        codegen.Problem("x", nx=2, nu=1, horizon=0, ts=0.1)
    with pytest.raises(codegen.ProblemError, match="ts"):
        codegen.Problem("x", nx=2, nu=1, horizon=5, ts=-0.1)
    with pytest.raises(codegen.ProblemError, match="name"):
        codegen.Problem("Bad Name", nx=2, nu=1, horizon=5, ts=0.1)
    with pytest.raises(codegen.ProblemError, match="nx"):
        codegen.Problem("x", nx=-1, nu=1, horizon=5, ts=0.1)


def test_rate_limit_errors():
    p = base()
    with pytest.raises(codegen.ProblemError, match="rate_limit"):
        p.rate_limit([3], 0.1)
    with pytest.raises(codegen.ProblemError, match="rate_limit"):
        p.rate_limit([0], -0.1)


def test_wrong_instance_length(tmp_path):
    with pytest.raises(codegen.ProblemError, match="instances"):
        codegen.build(base(), out=tmp_path, instances=[[0.0, 0.0]])
    assert list(tmp_path.iterdir()) == []


@pytest.fixture(scope="module")
def dint(tmp_path_factory):
    prob = base(tolerance=1e-8, max_inner_iterations=5000, time_budget_ms=0.0)
    folder = codegen.build(prob, out=tmp_path_factory.mktemp("dint"))
    return prob.finalize(), codegen.load(folder)


def test_double_integrator_matches_ipopt(dint):
    """Move from rest at 0 to position 1 with |u| <= 1: the box is active at first."""
    fp, solver = dint
    H = fp.horizon_functions()
    assert fp.nh == 0
    for x0, target in (([0.0, 0.0], 1.0), ([0.5, -1.0], -0.5), ([0.0, 2.0], 0.0)):
        p = np.r_[x0, target]
        r = solver.solve(p, initial_guess=np.zeros(20))
        z = ca.SX.sym("z", 20)
        ip = ca.nlpsol("ip", "ipopt", {"x": z, "f": H["J"](z, p)},
                       {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-12, "ipopt.sb": "yes"})
        sol = ip(x0=np.zeros(20), lbx=-1.0, ubx=1.0)
        zi = np.array(sol["x"]).ravel()
        Ji = float(sol["f"])
        print(f"x0={x0} target={target}: |z - z_ipopt| = {np.abs(r.solution - zi).max():.2e}, "
              f"J = {r.cost:.10g} vs {Ji:.10g}, {r.exit_status}")
        assert r.exit_status == "Converged"
        assert r.cost == pytest.approx(Ji, rel=1e-7, abs=1e-9)
        assert np.abs(r.solution - zi).max() <= 1e-4
        assert np.all(np.abs(r.solution) <= 1.0)
    # the box is active in the first instance: full acceleration at the start
    r = solver.solve(np.r_[0.0, 0.0, 1.0], initial_guess=np.zeros(20))
    assert r.solution[0] == pytest.approx(1.0)


def test_generated_names_are_prefixed(dint):
    """Several generated solvers can link into one program: every symbol is prefixed."""
    import subprocess
    fp, solver = dint
    lib = solver.folder / "build" / "native" / "libdint.a"
    out = subprocess.run(["nm", "--defined-only", "-g", str(lib)], capture_output=True, text=True).stdout
    names = [l.split()[-1] for l in out.splitlines() if len(l.split()) == 3]
    own = [n for n in names if not n.startswith("mpc_")]
    assert own and all(n.startswith("dint_") for n in own), own
