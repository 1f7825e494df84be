"""The general problem forms against independent oracles.

Stage-indexed OCPs (``stage_parameter``, ``s.k``), state bounds, terminal constraints and
equalities: each problem is solved by the generated C solver and by IPOPT (casadi.nlpsol) with
the constraints hard; our cost must be within 1e-4 (relative) of IPOPT's where the problem is
convex and within 1% otherwise, and the constraints, recomputed by numpy from the returned inputs,
within the constraint tolerance. Bad input is refused before any C is written.
"""
from __future__ import annotations

import json
import math

import casadi as ca
import numpy as np
import pytest

import codegen
from codegen.errors import ProblemError, SolverError
from support.problems import ipopt_hard, step

TS, N = 0.1, 20
TOL = 1e-4  # the problems' constraint tolerance


def rollout(x0, z):
    xs = [np.asarray(x0, float)]
    u = np.asarray(z, float).reshape(-1, 2)
    for uk in u:
        x = xs[-1]
        xs.append(np.array([x[0] + TS * x[2] + 0.5 * TS ** 2 * uk[0], x[1] + TS * x[3] + 0.5 * TS ** 2 * uk[1],
                            x[2] + TS * uk[0], x[3] + TS * uk[1]]))
    return np.array(xs)


def point_mass(name, *, vmax=None, terminal=False, stage_weight=False, a_max=2.0):
    """A point mass tracking a stage-wise reference: convex (linear dynamics, quadratic cost)."""
    prob = codegen.Problem(name, nx=4, nu=2, horizon=N, ts=TS)
    prob.stage_parameter("ref", 2)  # declared first: still laid out after the plain blocks
    prob.parameter("x0", 4)
    prob.initial_state("x0")
    prob.discrete_dynamics(lambda x, u, p: step(x, u))
    if stage_weight:
        # a weight growing along the horizon, written with the stage index
        prob.stage_cost(lambda s: (1.0 + 0.5 * s.k) * ca.sumsqr(s.x_next[0:2] - s.p.ref) + 0.1 * ca.sumsqr(s.u))
    else:
        prob.stage_cost(lambda s: 10.0 * ca.sumsqr(s.x_next[0:2] - s.p.ref) + 0.1 * ca.sumsqr(s.u))
    prob.input_bounds([-a_max, -a_max], [a_max, a_max])
    if vmax is not None:
        prob.state_bounds([-np.inf, -np.inf, -vmax, -vmax], [np.inf, np.inf, vmax, vmax])
    if terminal:
        prob.parameter("goal", 2, default=[0.0, 0.0])
        prob.terminal_equalities(lambda x, p: x[2:4])  # at rest
        prob.terminal_constraints(lambda x, p: ca.vertcat(x[0] - p.goal[0], x[1] - p.goal[1]))  # short of it
    prob.settings(tolerance=1e-6, constraint_tolerance=TOL, max_inner_iterations=5000, max_outer_iterations=40,
                  time_budget_ms=0)
    return prob


def circle_ref(t0):
    t = t0 + TS * np.arange(1, N + 1)
    return np.stack([2.0 * np.cos(0.8 * t), 2.0 * np.sin(0.8 * t)], axis=1)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("forms")
    cache = {}

    def get(name, **kw):
        if name not in cache:
            prob = point_mass(name, **kw)
            cache[name] = (prob.finalize(), codegen.load(codegen.build(prob, out)))
        return cache[name]
    return get


def _compare(fp, solver, instances, rel, check):
    oracle = ipopt_hard(fp)
    gaps = []
    for blocks in instances:
        p = solver.parameter_vector(**blocks)
        solver.reset()
        r = solver.solve(p)
        assert r.exit_status == "Converged", (r.exit_status, r.max_violation)
        f_ip, _ = oracle(p, r.solution)
        gap = abs(r.cost - f_ip) / max(abs(f_ip), 1e-9)
        gaps.append(gap)
        check(blocks, r)
        assert gap <= rel, (gap, r.cost, f_ip)
    return gaps


def test_stage_parameter_layout_and_packing(built):
    fp, s = built("track_plain")
    blocks = {b["name"]: b for b in s.manifest["parameters"]}
    assert blocks["x0"]["offset"] == 0 and blocks["ref"]["offset"] == 4
    assert blocks["ref"]["per_stage"] is True and blocks["ref"]["stage_size"] == 2
    assert blocks["ref"]["size"] == 2 * N
    ref = circle_ref(0.0)
    p = s.parameter_vector(x0=[0, 0, 0, 0], ref=ref)
    assert np.array_equal(p[4:], ref.reshape(-1))  # stage 0 first
    assert s.parameter_name(4 + 2 * 7 + 1) == "ref stage 7 [1]"
    with pytest.raises(SolverError, match=r"ref: expected an array of shape \(N, n\) = \(20, 2\).*\(19, 2\)"):
        s.parameter_vector(x0=[0, 0, 0, 0], ref=ref[:-1])
    with pytest.raises(SolverError, match=r"ref: expected an array of shape"):
        s.parameter_vector(x0=[0, 0, 0, 0], ref=ref.reshape(-1))
    assert fp.stage_classes == 1  # nothing reads s.k: one kernel set for every stage


def test_tracking_a_time_varying_reference_matches_ipopt(built):
    """Each stage's cost sees its own row of the reference: IPOPT on the same data agrees to 1e-4."""
    fp, s = built("track_plain")
    rng = np.random.default_rng(4)
    inst = [{"x0": np.concatenate([circle_ref(t0)[0] + rng.uniform(-0.3, 0.3, 2), rng.uniform(-1, 1, 2)]),
             "ref": circle_ref(t0)} for t0 in rng.uniform(0, 8, 6)]

    def check(blocks, r):
        xs = rollout(blocks["x0"], r.solution)
        # the plan follows the curve: stage k's position near row k, not near any single row
        own = np.linalg.norm(xs[1:, :2] - blocks["ref"], axis=1).mean()
        other = np.linalg.norm(xs[1:, :2] - blocks["ref"][::-1], axis=1).mean()
        assert own < 0.5 * other, (own, other)
    _compare(fp, s, inst, 1e-4, check)
    # the same numbers with a constant reference would give another plan: the rows are used
    s.reset()
    r1 = s.solve(s.parameter_vector(**inst[0]))
    const = dict(inst[0], ref=np.tile(inst[0]["ref"][0], (N, 1)))
    s.reset()
    r2 = s.solve(s.parameter_vector(**const))
    assert np.max(np.abs(r1.solution - r2.solution)) > 0.1


def test_state_bounds_active_match_ipopt(built):
    """A far reference wants more speed than the bound: the bound is active, met, and IPOPT agrees."""
    fp, s = built("track_vmax", vmax=0.8)
    inst = [{"x0": [0, 0, 0, 0], "ref": np.tile([3.0, 1.0], (N, 1))},
            {"x0": [0, 0, 0.5, -0.5], "ref": circle_ref(1.0) * 2.0}]

    def check(blocks, r):
        xs = rollout(blocks["x0"], r.solution)
        vmax = np.max(np.abs(xs[1:, 2:4]))
        assert vmax <= 0.8 + TOL, vmax  # met, by numpy
        assert vmax >= 0.8 - 1e-3, vmax  # active
        assert r.group_violations["states"] <= TOL
    _compare(fp, s, inst, 1e-4, check)


def test_terminal_constraint_and_equality_active_match_ipopt(built):
    """x_N at rest (equality) and short of a goal the reference runs past (inequality)."""
    fp, s = built("track_term", terminal=True)
    inst = [{"x0": [0, 0, 0, 0], "ref": np.tile([3.0, 2.0], (N, 1)), "goal": [1.0, 0.5]},
            {"x0": [0.5, -0.5, 1.0, 0.0], "ref": np.tile([4.0, 0.0], (N, 1)), "goal": [2.0, 0.0]}]

    def check(blocks, r):
        xs = rollout(blocks["x0"], r.solution)
        assert np.max(np.abs(xs[-1, 2:4])) <= TOL  # at rest
        gap = xs[-1, 0:2] - np.asarray(blocks["goal"])
        assert np.max(gap) <= TOL and np.max(gap) >= -1e-3  # active: at the goal, not beyond it
        # the terminal constraint binds x_N only: earlier states may pass the goal
        assert r.group_violations["terminal"] <= TOL
    _compare(fp, s, inst, 1e-4, check)
    # the terminal entries are only those of x_N: the layout has them at every stage, inactive before
    h = s.evaluate(s.parameter_vector(**inst[0]), np.zeros(fp.nz))[1]
    c = [c for c in fp.constraint_layout if c.label == "terminal_constraints"][0]
    for k in range(N - 1):
        assert np.all(h[k * fp.nh_stage + c.offset:k * fp.nh_stage + c.offset + c.count] == -1.0)


def test_stage_index_gives_kernels_per_stage_and_matches_ipopt(built):
    fp, s = built("track_k", stage_weight=True)
    assert fp.stage_classes == N  # a different weight at every stage
    inst = [{"x0": [0.2, -0.1, 0, 0], "ref": circle_ref(t0)} for t0 in (0.0, 2.5)]
    _compare(fp, s, inst, 1e-4, lambda b, r: None)
    # one kernel set when the weight is written with the symbol instead
    prob = point_mass("track_ksym")
    prob.stage_cost(lambda s: (1.0 + 0.5 * s.k_symbol) * ca.sumsqr(s.x_next[0:2] - s.p.ref) + 0.1 * ca.sumsqr(s.u))
    fp2 = prob.finalize()
    assert fp2.stage_classes == 1
    z = np.random.default_rng(1).uniform(-1, 1, fp.nz)
    pv = s.parameter_vector(**inst[0])
    J1 = float(fp.horizon_functions()["J"](z, pv))
    J2 = float(fp2.horizon_functions()["J"](z, pv))
    assert abs(J1 - J2) <= 1e-12 * abs(J1)


def test_stage_dependent_set_with_different_sizes_is_refused():
    prob = point_mass("bad_sizes")
    prob.inequality_constraints(lambda s: s.x_next[0] - 1.0 if s.k < 5 else ca.vertcat(s.x_next[0], s.x_next[1]))
    with pytest.raises(ProblemError, match=r"inequality_constraints: stage 5 gives 2 entries, stage 0 gives 1"):
        prob.finalize()


@pytest.mark.parametrize("default, msg", [
    ([1.0, 2.0, 3.0], r"stage_parameter 'r': default must be 2 numbers or an array of shape \(N, n\) = \(20, 2\)"),
    (np.zeros((19, 2)), r"got shape \(19, 2\)"),
    ("ab", r"default must"),
])
def test_stage_parameter_bad_default(default, msg):
    prob = codegen.Problem("sp", nx=1, nu=1, horizon=N, ts=TS)
    with pytest.raises(ProblemError, match=msg):
        prob.stage_parameter("r", 2, default=default)


def test_stage_parameter_bad_size():
    prob = codegen.Problem("sp", nx=1, nu=1, horizon=N, ts=TS)
    with pytest.raises(ProblemError, match=r"stage_parameter 'r': n must be an integer >= 1, got 0"):
        prob.stage_parameter("r", 0)


@pytest.mark.parametrize("lo, up, msg", [
    ([0, 0, 0], [1, 1, 1, 1], r"state_bounds: lower: expected 4 numbers, got 3"),
    ([0, 0, 2, 0], [1, 1, 1, 1], r"state_bounds: entry 2 needs lower <= upper"),
    ([0, 0, math.nan, 0], [1, 1, 1, 1], r"state_bounds: lower: expected numbers, got nan"),
    ([0, 0, 0, 0], [1, 1, "a", 1], r"state_bounds: upper: expected numbers, got 'a'"),
])
def test_state_bounds_bad_input(lo, up, msg):
    prob = codegen.Problem("sb", nx=4, nu=1, horizon=N, ts=TS)
    with pytest.raises(ProblemError, match=msg):
        prob.state_bounds(lo, up)


def test_terminal_constraints_need_a_function():
    prob = codegen.Problem("tc", nx=2, nu=1, horizon=N, ts=TS)
    with pytest.raises(ProblemError, match=r"terminal_constraints: expected a function fn\(x, p\)"):
        prob.terminal_constraints([1.0])


def test_manifest_of_stage_parameter_is_json(built):
    fp, s = built("track_plain")
    m = json.loads((s.folder / "manifest.json").read_text()) if hasattr(s, "folder") else s.manifest
    assert any(b.get("per_stage") for b in m["parameters"])


def test_tracking_example_builds_from_the_command_line_and_matches_ipopt(tmp_path):
    """examples/tracking.py uses only the issue's names (stage_parameter, state_bounds, input_set,
    terminal_equalities, terminal_constraints): built by `python -m codegen build`, solved on seeded
    instances, constraints met by numpy and the cost within 1e-4 of IPOPT's (a convex problem)."""
    import subprocess
    import sys
    from support import ROOT, import_example
    r = subprocess.run([sys.executable, "-m", "codegen", "build", str(ROOT / "examples" / "tracking.py"),
                        "--out", str(tmp_path)], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    mod = import_example("tracking")
    _tracking_solves(mod, codegen.load(tmp_path / "tracking"))


def _tracking_solves(mod, s) -> list:
    """examples/tracking.py's 8 seeded instances solved by s: each Converged, its constraints met
    by numpy, its cost within 1e-4 of IPOPT's; the inner iterations of each."""
    fp = mod.make_problem().finalize()
    oracle = ipopt_hard(fp)
    tol = s.manifest["settings"]["constraint_tolerance"]
    inner = []
    for inst in mod.random_instances(8, seed=2):
        s.reset()
        res = s.solve(**inst)
        assert res.exit_status == "Converged", res.exit_status
        v = mod.violations(inst["x0"], inst["ref"], res.solution)
        assert max(v.values()) <= tol, v
        f_ip, _ = oracle(s.parameter_vector(**inst), res.solution)
        assert abs(res.cost - f_ip) <= 1e-4 * abs(f_ip), (res.cost, f_ip)
        inner.append(res.num_inner_iterations)
    return inner


# ------------------------------------------------------------------ casadi.Functions in callbacks

def _track_problem(name, curvature, speed_cap, vref=lambda s_: 2.0):
    """A point on a curved track (arc length s, lateral offset d, speeds): the curvature along s
    in the dynamics, a speed cap over (s, d) in a constraint, a reference speed along s and an
    SX and an MX casadi.Function in the cost."""
    xs = ca.SX.sym("e", 2)
    sx_fn = ca.Function("lateral_cost", [xs], [4.0 * xs[0] ** 2 + 0.5 * xs[1] ** 2])
    xm = ca.MX.sym("u", 2)
    mx_fn = ca.Function("effort", [xm], [ca.sumsqr(xm)])
    prob = codegen.Problem(name, nx=4, nu=2, horizon=N, ts=TS)
    prob.parameter("x0", 4, default=[0.0, 0.3, 1.0, 0.0])
    prob.initial_state("x0")

    def f(x, u, p):  # x = (s, d, v_s, v_d): along and across the track
        k = curvature(x[0])
        return ca.vertcat(x[2] * (1 - k * x[1]), x[3], u[0] + k * x[2] * x[3], u[1] - k * x[2] ** 2)
    prob.continuous_dynamics(f, integrator="rk4")
    prob.stage_cost(lambda s: (s.x_next[2] - vref(s.x_next[0])) ** 2 + sx_fn(s.x_next[1:3] - ca.DM([0.0, 2.0]))
                    + 0.1 * mx_fn(s.u))
    prob.inequality_constraints(lambda s: s.x_next[2] - speed_cap(ca.vertcat(s.x_next[0], s.x_next[1])),
                                group="speed")
    prob.input_bounds([-3.0, -3.0], [3.0, 3.0])
    prob.settings(tolerance=1e-7, constraint_tolerance=TOL, time_budget_ms=0, max_inner_iterations=5000)
    return prob


def test_interpolants_and_functions_in_callbacks_match_ipopt(tmp_path):
    """casadi.Functions called inside callbacks (B-spline interpolants in 1-D and 2-D, a linear
    interpolant, SX and MX Functions) build: the kernels call the generated interpolants (and
    their derivatives), the glue gives them the argument pointers they need. The plan matches
    IPOPT on the same functions with the constraints hard (1e-4), and numpy (the interpolants
    evaluated by CasADi, the rollout by hand) finds the speed cap met."""
    grid = np.linspace(-1.0, 12.0, 27)
    curvature = ca.interpolant("curvature", "bspline", [grid], list(0.15 * np.sin(0.6 * grid)))
    sg, dg = np.linspace(-1.0, 12.0, 14), np.linspace(-2.0, 2.0, 5)
    cap = 1.6 + 0.3 * np.cos(0.5 * sg)[:, None] - 0.1 * dg[None, :] ** 2
    speed_cap = ca.interpolant("speed_cap", "bspline", [sg, dg], list(cap.ravel(order="F")))
    vref = ca.interpolant("vref", "linear", [sg], list(2.0 + 0.02 * sg))  # linear data: no kinks
    prob = _track_problem("track_interp", curvature, speed_cap, vref)
    assert any("vref" in f.get_function() for f in prob.finalize().functions().values())
    fp = prob.finalize()
    s = codegen.load(codegen.build(prob, tmp_path))
    oracle = ipopt_hard(fp)
    for x0 in ([0.0, 0.3, 1.0, 0.0], [2.0, -0.4, 1.8, 0.2], [5.0, 0.0, 0.5, -0.1]):
        r = s.solve(x0=x0, warm_start="none")
        assert r.exit_status == "Converged", r.exit_status
        f_ip, _ = oracle(x0, r.solution)
        assert abs(r.cost - f_ip) <= 1e-4 * abs(f_ip), (r.cost, f_ip)
        # numpy rollout (RK4) with the interpolants evaluated numerically
        x = np.array(x0, float)
        worst = -np.inf
        for u in r.solution.reshape(N, 2):
            def fx(x):
                k = float(curvature(x[0]))
                return np.array([x[2] * (1 - k * x[1]), x[3], u[0] + k * x[2] * x[3], u[1] - k * x[2] ** 2])
            k1 = fx(x); k2 = fx(x + TS / 2 * k1); k3 = fx(x + TS / 2 * k2); k4 = fx(x + TS * k3)
            x = x + TS / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            worst = max(worst, x[2] - float(speed_cap(ca.DM([x[0], x[1]]))))
        assert worst <= TOL, worst


def test_function_without_c_code_is_refused_by_name(tmp_path):
    """A casadi.Callback (Python code) inside a callback: a ProblemError naming the call and why,
    before anything is written."""
    class Bump(ca.Callback):
        def __init__(self):
            ca.Callback.__init__(self)
            self.construct("bump", {})

        def get_n_in(self):
            return 1

        def get_n_out(self):
            return 1

        def eval(self, a):
            return [ca.sin(a[0])]

    bump = Bump()
    grid = np.linspace(-1.0, 12.0, 14)
    cap = ca.interpolant("cap", "linear", [grid, np.array([-2.0, 2.0])], [2.0] * 28)
    prob = _track_problem("track_cb", lambda s_: 0.1 * bump(s_), cap)
    with pytest.raises(ProblemError, match=r"dynamics: calls casadi.Function 'bump' \(a Python casadi.Callback\), "
                                           r"which CasADi cannot turn into C code"):
        codegen.build(prob, tmp_path)
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------ soft constraints

def test_soft_constraints_match_ipopt_with_explicit_slacks(tmp_path):
    """examples/soft.py: a soft wall (l1 [h]+ + l2 [h]+^2). IPOPT solves the slack form with the
    slacks as variables (h <= sigma, sigma >= 0, cost J + l1 sigma + l2 sigma^2); our cost plus
    the price numpy computes from the returned inputs equals IPOPT's optimum. Where the cart can
    stop, the exact L1 part keeps the plan at the wall (no overshoot); where it cannot, the
    overshoot is IPOPT's. The wall is reported as its own group, met by its own rule."""
    from support import import_example
    mod = import_example("soft")
    prob = mod.make_problem()
    fp = prob.finalize()
    assert fp.group_names == ("wall",) and fp.constraint_layout[0].soft.l1 == (mod.L1,) * 1
    s = codegen.load(codegen.build(prob, tmp_path))
    H = fp.horizon_functions()
    z, sg, p = ca.SX.sym("z", fp.nz), ca.SX.sym("sigma", fp.N), ca.SX.sym("p", fp.np)
    h = H["h"](z, p)
    nlp = {"x": ca.vertcat(z, sg), "p": p, "f": H["J"](z, p) + ca.sum1(mod.L1 * sg + mod.L2 * sg ** 2),
           "g": h - sg}
    ip = ca.nlpsol("slack", "ipopt", nlp, {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                                           "ipopt.tol": 1e-12})
    for v0, overshoots in ((1.0, False), (1.6, True), (1.3, False), (1.45, True)):
        pv = [0.0, v0, 1.0]
        r = s.solve(pv, warm_start="none")
        assert r.exit_status == "Converged", r.exit_status
        over = np.maximum(mod.rollout(pv[:2], r.solution)[:, 0] - 1.0, 0.0)
        price = float(np.sum(mod.L1 * over + mod.L2 * over ** 2))
        sol = ip(x0=np.zeros(fp.nz + fp.N), p=pv, lbx=[-1.0] * fp.nz + [0.0] * fp.N,
                 ubx=[1.0] * fp.nz + [np.inf] * fp.N, ubg=0.0)
        assert ip.stats()["success"]
        f_ip = float(sol["f"])
        assert abs(r.cost + price - f_ip) <= 1e-6 * abs(f_ip), (v0, r.cost + price, f_ip)
        over_ip = max(float(np.max(np.array(sol["x"])[fp.nz:])), 0.0)
        if overshoots:
            assert over.max() > 0.05 and abs(over.max() - over_ip) <= 1e-4, (over.max(), over_ip)
        else:
            assert over.max() <= 1e-6 and over_ip <= 1e-6
        assert r.constraints_met and r.group_violations["wall"] <= 1e-6


def test_soft_constraints_errors():
    prob = codegen.Problem("softbad", nx=1, nu=1, horizon=3, ts=0.1)
    with pytest.raises(ProblemError, match=r"soft_constraints: l1 must hold finite numbers >= 0, got -1"):
        prob.soft_constraints(lambda s: s.x_next, l1=-1)
    with pytest.raises(ProblemError, match=r"soft_constraints: expected a function"):
        prob.soft_constraints(3.0, l1=1.0)
    prob.parameter("x0", 1)
    prob.initial_state("x0")
    prob.discrete_dynamics(lambda x, u, p: x + u)
    prob.stage_cost(lambda s: ca.sumsqr(s.u))
    prob.input_bounds([-1.0], [1.0])
    prob.soft_constraints(lambda s: ca.vertcat(s.x_next[0] - 1, -s.x_next[0] - 1), l1=[1.0, 2.0, 3.0])
    with pytest.raises(ProblemError, match=r"soft_constraints: l1 has 3 numbers but the function gives 2 entries"):
        prob.finalize()
    prob = codegen.Problem("softbad2", nx=1, nu=1, horizon=3, ts=0.1)
    prob.parameter("x0", 1)
    prob.initial_state("x0")
    prob.discrete_dynamics(lambda x, u, p: x + u)
    prob.stage_cost(lambda s: ca.sumsqr(s.u))
    prob.input_bounds([-1.0], [1.0])
    prob.soft_constraints(lambda s: s.x_next[0] - 1, l1=1.0, group="g")
    prob.inequality_constraints(lambda s: -s.x_next[0] - 1, group="g")
    with pytest.raises(ProblemError, match=r"group 'g' holds soft and hard constraints"):
        prob.finalize()


def test_tracking_example_with_both_directions(tmp_path):
    """examples/tracking.py (inputs in a ball, terminal equalities) with Gauss-Newton, an OCP's
    default: the step is free along the ball's surface where the projection put the inputs on it,
    so the cold starts converge in a few tens of inner iterations (held at the surface's points,
    14,000 to 15,000 and the iteration limit); L-BFGS on the same solver too, with many more."""
    from support import import_example
    mod = import_example("tracking")
    s = codegen.load(codegen.build(mod.make_problem(), out=tmp_path))
    assert s.manifest["settings"]["direction"] == "gauss-newton"
    inner = _tracking_solves(mod, s)
    s.set_settings(direction="lbfgs")
    inner_lb = _tracking_solves(mod, s)
    print(f"\ntracking: inner iterations Gauss-Newton {inner}, L-BFGS {inner_lb}")
    assert np.median(inner) <= 30, inner
    assert 5 * np.median(inner) <= np.median(inner_lb), (inner, inner_lb)
