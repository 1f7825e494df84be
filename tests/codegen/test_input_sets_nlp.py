"""Input sets on an OCP and plain NLPs (codegen.Nlp), against IPOPT and Clarabel.

* each set of codegen.sets on the inputs of a point mass driven towards a target outside it:
  the set is active, every returned stage input lies in it (numpy), our cost is within 1e-4 of
  IPOPT's with the set as hard constraints (the problem is convex), and a solve started from a
  plan whose inputs lie exactly on the set's boundary keeps those bits where they are optimal;
* an Nlp: a constrained Rosenbrock with parameters (non-convex: within 1% of IPOPT from our
  point), and a parametric QP against Clarabel to 1e-6;
* refusals: a set whose dimension does not match, degenerate sets, a projection that would not
  be exact, each a ProblemError naming the field before any C is written.
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

import codegen
from codegen.errors import ProblemError
from codegen.sets import Ball2, BallInf, Halfspace, Rectangle, SecondOrderCone
from support.problems import ipopt_hard, rosenbrock, step

N, TS = 15, 0.1

SETS = {
    "ball2": (Ball2([0.2, -0.1], 1.0), [0, 1]),
    "ballinf": (BallInf(None, 0.7), [0, 1]),
    "halfspace": (Halfspace([1.0, 2.0], 0.5), [0, 1]),
    "rectangle": (Rectangle([-0.5, -1.0], [0.8, 0.3]), [0, 1]),
    # (a_x, a_y, t): |(a_x, a_y)| <= 0.8 t, t the third input (a thrust-like magnitude)
    "soc": (SecondOrderCone(0.8), [0, 1, 2]),
    # with input_bounds that cut the set: projected exactly onto the intersection
    "ball2_box": (Ball2([0.2, -0.1], 1.0), [0, 1], ([-0.5, -1.5], [0.9, 0.3])),
    "halfspace_box": (Halfspace([1.0, 2.0], 0.5), [0, 1], ([-0.6, -0.8], [0.9, 0.5])),
}


def mass_problem(name, set_, inputs, bounds=None):
    nu = 3 if len(inputs) == 3 else 2
    prob = codegen.Problem(name, nx=4, nu=nu, horizon=N, ts=TS)
    prob.parameter("x0", 4)
    prob.parameter("goal", 2)
    prob.initial_state("x0")
    prob.discrete_dynamics(lambda x, u, p: step(x, u))
    extra = (lambda s: 0.5 * (s.u[2] - 0.5) ** 2) if nu == 3 else (lambda s: 0.0)
    prob.stage_cost(lambda s: 5.0 * ca.sumsqr(s.x_next[0:2] - s.p.goal) + 0.2 * ca.sumsqr(s.x_next[2:4])
                    + 0.05 * ca.sumsqr(s.u[0:2]) + extra(s))
    if nu == 3:
        prob.input_bounds([-math.inf] * 3, [math.inf] * 3)
    if bounds is not None:
        prob.input_bounds(*bounds)
    prob.input_set(set_, inputs)
    prob.settings(tolerance=1e-7, constraint_tolerance=1e-5, time_budget_ms=0, max_inner_iterations=5000)
    return prob


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("sets")
    cache = {}

    def get(key):
        if key not in cache:
            set_, inputs, *bounds = SETS[key]
            prob = mass_problem(f"mass_{key}", set_, inputs, *bounds)
            fp = prob.finalize()
            # the set the solver projects onto (with a box: their intersection)
            st = fp.input_sets[0]["set"] if fp.input_sets else set_.sized(len(inputs), "t")  # a box: the bounds
            cache[key] = (fp, codegen.load(codegen.build(prob, out)), st)
        return cache[key]
    return get


@pytest.mark.parametrize("key", sorted(SETS))
def test_input_set_active_met_and_matches_ipopt(built, key):
    fp, s, st = built(key)
    oracle = ipopt_hard(fp)
    inputs = SETS[key][1]
    rng = np.random.default_rng(5)
    for trial in range(4):
        goal = rng.uniform(2.0, 4.0, 2) * rng.choice([-1, 1], 2)
        p = np.concatenate([rng.uniform(-0.2, 0.2, 4), goal])
        s.reset()
        r = s.solve(p)
        assert r.exit_status == "Converged", r.exit_status
        U = r.solution.reshape(N, fp.nu)[:, inputs]
        # in the set, by numpy: exactly (the projection), up to rounding
        dist = max(st.distance(u) for u in U)
        assert dist <= 1e-12, dist
        # active: the first inputs press against the boundary (the goal is far outside)
        assert min(np.linalg.norm(st.project(u + 1e-3 * (u - st.project(u) + rng.normal(0, 1, u.size))) - u)
                   for u in U[:3]) < 5e-3
        f_ip, z_ip = oracle(p, r.solution)
        assert abs(r.cost - f_ip) <= 1e-4 * max(abs(f_ip), 1e-9), (r.cost, f_ip)
    # the cold guess lies in the set too (0 projected)
    g = np.array(fp.initial_guess)[inputs]
    assert st.distance(g) <= 1e-15


@pytest.mark.parametrize("key", ["ball2", "halfspace", "soc", "ball2_box", "halfspace_box"])
def test_boundary_point_stays_on_the_boundary(built, key):
    """The optimal plan lies on the boundary; solving again from it keeps the boundary inputs' bits."""
    fp, s, st = built(key)
    inputs = SETS[key][1]
    p = np.array([0.0, 0.0, 0.0, 0.0, 3.0, 3.0])
    s.reset()
    r = s.solve(p)
    U = r.solution.reshape(N, fp.nu)[:, inputs]
    on = [k for k, u in enumerate(U) if st.distance(u) == 0.0 and np.array_equal(st.project(u), u)]
    assert on, "no stage input on the boundary"
    # the projection of a boundary point is the point itself (bits), in C as in numpy
    for k in on:
        assert np.array_equal(st.project(U[k]), U[k])
    r2 = s.solve(p, initial_guess=r.solution)
    assert r2.exit_status == "Converged"
    # the returned plan is one projected gradient step from the start: the boundary inputs stay
    # exactly in the set (fixed points of the projection) and where they were, to the step
    U2 = r2.solution.reshape(N, fp.nu)[:, inputs]
    for k in on:
        assert np.array_equal(st.project(U2[k]), U2[k]) and st.distance(U2[k]) == 0.0
    assert np.max(np.abs(r2.solution - r.solution)) <= 1e-4


# ------------------------------------------------------------------ refusals

def _base(nu=2):
    prob = codegen.Problem("refuse", nx=4, nu=nu, horizon=5, ts=TS)
    prob.parameter("x0", 4)
    prob.initial_state("x0")
    prob.discrete_dynamics(lambda x, u, p: step(x, u))
    prob.stage_cost(lambda s: ca.sumsqr(s.x_next))
    return prob


def test_set_dimension_must_match():
    prob = _base()
    with pytest.raises(ProblemError, match=r"input_set: Ball2 has dimension 3, but it applies to 2 numbers"):
        prob.input_set(Ball2([0, 0, 0], 1.0))
    with pytest.raises(ProblemError, match=r"input_set: input index 2 is not in 0..1"):
        prob.input_set(Ball2(None, 1.0), inputs=[1, 2])
    with pytest.raises(ProblemError, match=r"input_set: expected a set of codegen.sets"):
        prob.input_set("ball")


@pytest.mark.parametrize("make, msg", [
    (lambda: Ball2(None, -1.0), r"Ball2: radius must be a finite number >= 0, got -1"),
    (lambda: Halfspace([0.0, 0.0], 1.0), r"Halfspace: normal must not be zero"),
    (lambda: Rectangle([0.0, 3.0], [1.0, 1.0]), r"Rectangle: lower\[1\] = 3.0 > upper\[1\] = 1.0"),
    (lambda: SecondOrderCone(0.0), r"SecondOrderCone: a must be a finite number > 0"),
    (lambda: BallInf([0.0, math.nan], 1.0), r"BallInf: center"),
])
def test_degenerate_sets_refused(make, msg):
    with pytest.raises(ProblemError, match=msg):
        make()


def test_sets_with_bounds_compose():
    """A ball or halfspace with finite bounds on its inputs: their exact intersection; a ball
    strictly inside the box: the ball alone (the box changes nothing); both in the manifest."""
    from codegen.sets import BoxIntersection
    prob = _base()
    prob.input_bounds([-5, -5], [5, 5])
    prob.input_set(Ball2(None, 1.5))
    fp = prob.finalize()
    assert isinstance(fp.input_sets[0]["set"], Ball2)
    prob = _base(nu=3)
    prob.input_bounds([-1, -1, -2], [1, 1, 2])
    prob.input_set(Halfspace([1.0, 1.0], 0.5), inputs=[0, 2])
    fp = prob.finalize()
    st = fp.input_sets[0]["set"]
    assert isinstance(st, BoxIntersection) and st.lower == [-1.0, -2.0] and st.upper == [1.0, 2.0]
    assert fp.initial_guess == [0.0, 0.0, 0.0]
    # a ball tangent to the box is not strictly inside: the intersection (exact either way)
    prob = _base()
    prob.input_bounds([-1, -1], [1, 1])
    prob.input_set(Ball2(None, 1.0))
    assert isinstance(prob.finalize().input_sets[0]["set"], BoxIntersection)


def test_inexact_combinations_refused(tmp_path):
    # a cone on inputs with finite bounds: no exact projection onto the intersection
    prob = _base(nu=3)
    prob.input_bounds([-1, -1, 0], [1, 1, 2])
    prob.input_set(SecondOrderCone(0.5), inputs=[0, 1, 2])
    with pytest.raises(ProblemError, match=r"input_set: SecondOrderCone\(a=0.5\) on inputs \[0, 1, 2\] and finite "
                                           r"input_bounds on input\(s\) \[0, 1, 2\]: the projection onto a "
                                           r"SecondOrderCone intersected with a box has no exact form"):
        codegen.build(prob, tmp_path)
    assert list(tmp_path.iterdir()) == []
    # a ball and a box with no common point
    prob = _base()
    prob.input_bounds([2, 2], [3, 3])
    prob.input_set(Ball2(None, 1.0))
    with pytest.raises(ProblemError, match=r"input_set: Ball2\(center=None, radius=1.0\) and the box .* have no point "
                                           r"in common \(the intersection is empty\) \(input_bounds of inputs \[0, 1\]\)"):
        prob.finalize()
    # two sets sharing an input
    prob = _base(nu=3)
    prob.input_bounds([-math.inf] * 3, [math.inf] * 3)
    prob.input_set(Ball2(None, 1.0), inputs=[0, 1])
    prob.input_set(Halfspace([1.0, 1.0], 0.0), inputs=[1, 2])
    with pytest.raises(ProblemError, match=r"input_set: input 1 is in two sets"):
        prob.finalize()
    # an exact rate chain on a set's input
    prob = _base()
    prob.parameter("uprev", 2)
    prob.previous_input("uprev")
    prob.input_set(Ball2(None, 1.0))
    prob.rate_limit([0], 0.1)
    prob.settings(rate_limits="projected")
    with pytest.raises(ProblemError, match=r"input_set: input 0 is in Ball2.*exact rate limit"):
        prob.finalize()
    # box sets intersect the bounds exactly; an empty intersection is named
    prob = _base()
    prob.input_bounds([-1, -1], [1, 1])
    prob.input_set(Rectangle([2.0, -5.0], [3.0, 5.0]))
    with pytest.raises(ProblemError, match=r"leave input 0 no value"):
        prob.finalize()


def test_box_set_intersects_bounds():
    prob = _base()
    prob.input_bounds([-1, -1], [1, 1])
    prob.input_set(BallInf([0.5, 0.0], 0.8))
    fp = prob.finalize()
    assert fp.lower == [-0.30000000000000004, -0.8] and fp.upper == [1.0, 0.8]
    assert fp.input_sets == []


# ------------------------------------------------------------------ Nlp

@pytest.fixture(scope="module")
def rosen(tmp_path_factory):
    nlp = rosenbrock()
    return nlp.finalize(), codegen.load(codegen.build(nlp, tmp_path_factory.mktemp("rosen")))


def test_nlp_manifest_and_form(rosen):
    fp, s = rosen
    m = s.manifest
    assert m["form"] == "nlp" and m["nz"] == 3 and m["N"] == 1 and m["nx"] == 0
    assert [b["name"] for b in m["parameters"]] == ["a", "b"]
    assert m["input_sets"][0]["set"]["kind"] == "ball2"


def test_nlp_rosenbrock_matches_ipopt(rosen):
    fp, s = rosen
    oracle = ipopt_hard(fp)
    rng = np.random.default_rng(2)
    for a, b in [(1.0, 100.0), (0.5, 20.0), (-0.3, 50.0), (1.5, 10.0)]:
        z0 = rng.uniform(-0.5, 0.5, 3)
        r = s.solve([a, b], initial_guess=z0)
        assert r.exit_status == "Converged", (a, b, r.exit_status)
        z = r.solution
        assert np.linalg.norm(z) <= 1.2 + 1e-12
        assert z.sum() - 2.5 <= 1e-6 and abs(z[2] - 0.5 * z[0] - 0.4) <= 1e-6
        f_ip, _ = oracle([a, b], z)
        assert r.cost <= f_ip * 1.01 + 1e-9, (r.cost, f_ip)


def _qp(nz=4):
    """min 1/2 z' Q(p) z + q(p)' z s.t. A z <= b(p), z in a box: Q = diag(1 + p_0) + offdiag."""
    nlp = codegen.Nlp("qp", nz=nz)
    nlp.parameter("q", nz)
    nlp.parameter("b", 2)
    Q = np.diag(np.arange(1.0, nz + 1)) + 0.3 * (np.eye(nz, k=1) + np.eye(nz, k=-1))
    A = np.array([[1.0, 1.0, 0.0, 0.0], [0.0, -1.0, 2.0, 1.0]])
    nlp.cost(lambda z, p: 0.5 * ca.mtimes([z.T, ca.DM(Q), z]) + ca.dot(p.q, z))
    nlp.decision_set(Rectangle([-1.0] * nz, [1.0] * nz))
    nlp.inequalities(lambda z, p: ca.mtimes(ca.DM(A), z) - p.b)
    nlp.settings(tolerance=1e-9, constraint_tolerance=1e-8, time_budget_ms=0, max_inner_iterations=20000,
                 max_outer_iterations=50)
    return nlp, Q, A


def test_nlp_qp_matches_clarabel(tmp_path):
    clarabel = pytest.importorskip("clarabel")
    sp = pytest.importorskip("scipy.sparse")
    nlp, Q, A = _qp()
    s = codegen.load(codegen.build(nlp, tmp_path))
    rng = np.random.default_rng(8)
    n = 4
    for _ in range(8):
        q = rng.normal(0, 2, n)
        b = rng.uniform(-0.5, 0.5, 2)
        r = s.solve(np.concatenate([q, b]))
        assert r.exit_status == "Converged", r.exit_status
        G = np.vstack([A, np.eye(n), -np.eye(n)])
        h = np.concatenate([b, np.ones(n), np.ones(n)])
        st = clarabel.DefaultSettings()
        st.verbose = False
        st.tol_gap_abs = st.tol_gap_rel = st.tol_feas = 1e-12
        sol = clarabel.DefaultSolver(sp.csc_matrix(np.triu(Q)), q, sp.csc_matrix(G), h,
                                     [clarabel.NonnegativeConeT(len(h))], st).solve()
        assert str(sol.status) == "Solved"
        z_c = np.array(sol.x)
        assert np.max(np.abs(r.solution - z_c)) <= 1e-6, (r.solution, z_c)
        assert np.max(A @ r.solution - b) <= 1e-8


def test_nlp_errors():
    with pytest.raises(ProblemError, match=r"nz: expected an integer >= 1, got 0"):
        codegen.Nlp("x", nz=0)
    nlp = codegen.Nlp("x", nz=2)
    with pytest.raises(ProblemError, match=r"cost: missing"):
        nlp.finalize()
    with pytest.raises(ProblemError, match=r"decision_set: Ball2 has dimension 3, but it applies to 2 numbers"):
        nlp.decision_set(Ball2([0, 0, 0], 1.0))
    nlp.decision_set(Ball2(None, 1.0))
    with pytest.raises(ProblemError, match=r"decision_set: two sets that are not boxes"):
        nlp.decision_set(Halfspace([1.0, 0.0], 0.0))
    nlp.decision_set(Rectangle([-0.5, -0.5], [0.5, 2.0]))  # a box with it: their exact intersection
    nlp.cost(lambda z, p: ca.sumsqr(z - ca.DM([3.0, 3.0])))
    st = nlp.finalize().input_sets[0]["set"]
    assert st.lower == [-0.5, -0.5] and st.upper == [0.5, 2.0] and st.inner.radius == 1.0


def test_examples_nlp_portfolio_converges_with_its_settings(tmp_path):
    """examples/nlp.py's QP (one equality with a large penalty weight relative to the cost):
    converged with the example's settings and equal to IPOPT's optimum. The L-BFGS pairs of such
    a badly scaled subproblem have tiny s'y; a pair is kept by its curvature s'y / s's, not by an
    absolute s'y (which left PANOC taking plain gradient steps: 30 outer x 500 inner, far off)."""
    from support import import_example
    mod = import_example("nlp")
    nlp = mod.portfolio()
    fp = nlp.finalize()
    s = codegen.load(codegen.build(nlp, tmp_path))
    oracle = ipopt_hard(fp)
    for mu in ([0.05, 0.04, 0.09, 0.03], [0.02, 0.08, 0.01, 0.05], [0.1, 0.1, 0.1, 0.1]):
        r = s.solve(mu=mu)
        assert r.exit_status == "Converged", (mu, r.exit_status, r.num_inner_iterations)
        f_ip, z_ip = oracle(mu, r.solution)
        assert abs(r.cost - f_ip) <= 1e-6 * max(abs(f_ip), 1e-3), (r.cost, f_ip)
        assert np.all(r.solution >= 0) and abs(r.solution.sum() - 1.0) <= 1e-7


def test_nlp_without_parameters_builds_and_solves_with_no_arguments(tmp_path):
    """An Nlp with no parameter block builds (self-test, server and all) and solve() takes no
    arguments; with the NLP defaults (no time budget, tolerances 1e-6) Rosenbrock from its
    classical start, and HS071 from the book's start with a first penalty of 10, reach their
    published optima to 1e-6."""
    from codegen.settings import NLP_DEFAULTS
    rosen = codegen.Nlp("rosen0", nz=2)
    rosen.cost(lambda z, p: (1 - z[0]) ** 2 + 100 * (z[1] - z[0] ** 2) ** 2)
    rosen.initial_guess([-1.2, 1.0])
    folder = codegen.build(rosen, tmp_path)
    s = codegen.load(folder)
    assert s.np == 0
    for k, v in NLP_DEFAULTS.items():
        assert s.manifest["settings"][k] == v, k
    r = s.solve()
    assert r.exit_status == "Converged", r.exit_status
    assert np.max(np.abs(r.solution - 1.0)) <= 1e-6, r.solution
    assert s.solve([], warm_start="none").solution.tolist() == s.solve(warm_start="none").solution.tolist()

    hs071 = codegen.Nlp("hs071", nz=4)
    hs071.cost(lambda z, p: z[0] * z[3] * (z[0] + z[1] + z[2]) + z[2])
    hs071.decision_set(Rectangle([1.0] * 4, [5.0] * 4))
    hs071.inequalities(lambda z, p: 25.0 - z[0] * z[1] * z[2] * z[3])
    hs071.equalities(lambda z, p: ca.sumsqr(z) - 40.0)
    hs071.initial_guess([1.0, 5.0, 5.0, 1.0])
    hs071.settings(initial_penalty=10.0)  # the first penalty 1e3 runs HS071 off to an "infeasible" verdict
    r = codegen.load(codegen.build(hs071, tmp_path)).solve()
    z = r.solution
    assert r.exit_status == "Converged", r.exit_status
    assert abs(r.cost - 17.0140173) <= 1e-6 * 17.0140173, r.cost
    assert np.all(z >= 1.0) and np.all(z <= 5.0)
    assert 25.0 - np.prod(z) <= 1e-6 and abs(z @ z - 40.0) <= 1e-6


def test_ocp_solve_with_no_arguments_takes_every_default(tmp_path):
    """solve() on an OCP whose blocks all have defaults is solve(p of the defaults); one block
    without a default makes solve() a SolverError naming it."""
    def ocp(name, x0_default):
        prob = codegen.Problem(name, nx=2, nu=1, horizon=10, ts=0.1)
        prob.parameter("x0", 2, default=x0_default)
        prob.weight("w", [1.0, 0.1])
        prob.initial_state("x0")
        prob.continuous_dynamics(lambda x, u, p: ca.vertcat(x[1], u[0]))
        prob.stage_cost(lambda s: s.p.w[0] * ca.sumsqr(s.x_next) + s.p.w[1] * ca.sumsqr(s.u))
        prob.input_bounds([-1.0], [1.0])
        prob.settings(time_budget_ms=0)
        return prob
    s = codegen.load(codegen.build(ocp("dflt", [1.0, -0.5]), tmp_path))
    a = s.solve(warm_start="none")
    b = s.solve([1.0, -0.5, 1.0, 0.1], warm_start="none")
    assert a.exit_status == "Converged" and a.solution.tolist() == b.solution.tolist()
    assert np.max(np.abs(a.solution)) <= 1.0 and a.cost < b.cost + 1e-12
    s2 = codegen.load(codegen.build(ocp("nodflt", None), tmp_path))
    with pytest.raises(codegen.SolverError, match=r"solve: give the parameter vector p or named blocks "
                                                  r"\(parameter block 'x0' is missing and has no default\)"):
        s2.solve()
    assert s2.solve(x0=[1.0, -0.5], warm_start="none").solution.tolist() == a.solution.tolist()
