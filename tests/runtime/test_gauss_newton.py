"""The Gauss-Newton (OCP) and Newton (NLP) directions of ``settings(direction="gauss-newton")``.

Each generated step is checked against the same step computed densely from CasADi's whole-horizon
functions (numpy): the Hessian of J, plus 2 q grad h grad h' over the entries the model holds (those
active at z, then those the step's linearisation reaches, in rounds; for an NLP, their curvature too),
restricted to the inputs the projection leaves free, the others held at their projected-gradient step. Then the solves: a linear-quadratic problem in one step, the same
answers as L-BFGS, the time budget and the run-time switch.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import codegen
from codegen.errors import SolverError
from support import SANITIZE, run

N_OCP = 10


def _ocp(direction: str = "gauss-newton") -> codegen.Problem:
    """A point mass in the plane (linear dynamics), a cost on x_{k+1}, u and u - u_prev (so the
    recursion's state carries u_{k-1}), a circle to keep out of, boxed inputs."""
    prob = codegen.Problem("gn_mass", nx=4, nu=2, horizon=N_OCP, ts=0.2)
    prob.parameter("x0", 4, default=[0.0, 0.0, 0.0, 0.0])
    prob.parameter("u_prev", 2, default=[0.0, 0.0])
    prob.parameter("c", 2, default=[1.0, 0.0])
    prob.initial_state("x0")
    prob.previous_input("u_prev")
    h = 0.2
    prob.discrete_dynamics(lambda x, u, p: ca.vertcat(x[0] + h * x[2], x[1] + h * x[3], x[2] + h * u[0],
                                                      x[3] + h * u[1]))
    prob.stage_cost(lambda s: (s.x_next[0] - 2.0) ** 2 + 3.0 * s.x_next[1] ** 2 + 0.1 * ca.sumsqr(s.u)
                    + 0.5 * ca.sumsqr(s.u - s.u_prev))
    prob.terminal_cost(lambda x, p: 5.0 * ((x[0] - 2.0) ** 2 + x[1] ** 2))
    prob.inequality_constraints(lambda s: 0.3 ** 2 - (s.x_next[0] - s.p.c[0]) ** 2 - (s.x_next[1] - s.p.c[1]) ** 2,
                                group="obstacle")
    prob.input_bounds([-1.0, -1.0], [1.0, 1.0])
    prob.settings(direction=direction, time_budget_ms=0, tolerance=1e-8, constraint_tolerance=1e-6)
    return prob


def _nlp() -> codegen.Nlp:
    """HS071: a quartic cost, a product inequality and a sphere equality, boxed variables."""
    nlp = codegen.Nlp("gn_hs071", nz=4)
    nlp.cost(lambda z, p: z[0] * z[3] * (z[0] + z[1] + z[2]) + z[2])
    nlp.inequalities(lambda z, p: 25.0 - z[0] * z[1] * z[2] * z[3])
    nlp.equalities(lambda z, p: z[0] ** 2 + z[1] ** 2 + z[2] ** 2 + z[3] ** 2 - 40.0)
    nlp.decision_set(codegen.sets.Rectangle([1.0] * 4, [5.0] * 4))
    nlp.initial_guess([1.0, 5.0, 5.0, 1.0])
    nlp.settings(direction="gauss-newton")
    return nlp


@pytest.fixture(scope="module")
def ocp(tmp_path_factory):
    prob = _ocp()
    fp = prob.finalize()
    s = codegen.load(codegen.build(prob, out=tmp_path_factory.mktemp("gn")))
    return s, fp.horizon_functions(), fp


@pytest.fixture(scope="module")
def nlp(tmp_path_factory):
    n = _nlp()
    fp = n.finalize()
    s = codegen.load(codegen.build(n, out=tmp_path_factory.mktemp("gn_nlp")))
    return s, fp.horizon_functions(), fp


def _dense_step(model, g, z, zbar, gamma, lo=None, up=None, rounds=4):
    """d with z - d the minimiser of the model (``model(act) -> (g, H)``) over the free inputs, the
    held ones s = zbar - z; then (with bounds) up to three rounds in which a free input the step takes
    past a bound is held at that bound and the rest solved again. The model's entries: those active at
    z, then those the step's linearisation h + J s takes past zero, solved again until the entries the
    step predicts are those it was solved with (at most ``rounds``; else the first round's step)."""
    held = zbar != z - gamma * g
    s = np.where(held, zbar - z, 0.0)

    def solve(H, g, held, s):
        s = s.copy()
        F = ~held
        s[F] = np.linalg.solve(H[np.ix_(F, F)], -(g[F] + H[np.ix_(F, held)] @ s[held]))
        return s

    first = held.copy()
    act = None
    d = None
    for r in range(rounds):
        gm, H, act, predict = model(act)
        s = solve(H, gm, held, s)
        for _ in range(3 if lo is not None else 0):
            t = z + s
            below, above = ~held & (t < lo), ~held & (t > up)
            if not (below.any() or above.any()):
                break
            held = held | below | above
            s = np.where(below, lo - z, np.where(above, up - z, s))
            s = solve(H, gm, held, s)
        new = predict(s)
        if r == 0 or new == act:
            d = -s
        if new == act:
            break
        act = new
    return d, first, r + 1


def _model(hf, z, p, q, exact):
    """``model(act) -> (gradient, Gauss-Newton or exact Hessian, act, predict)`` of psi = J + q sum
    pen(h) at z over the entries ``act`` (None: those active at z; equalities always);
    ``predict(s)``: the entries active at z or where h + J s > 0."""
    zs = ca.SX.sym("z", z.size)
    J = hf["J"](zs, p)
    h = hf["h"](zs, p)
    hv = np.array(hf["h"](z, p)).ravel()
    eq = hf["is_eq"]
    f = ca.Function("f", [zs], [ca.gradient(J, zs), ca.hessian(J, zs)[0], ca.jacobian(h, zs)])
    gJ, HJ, Jh = (np.array(v) for v in f(z))
    base = [i for i in range(hv.size) if eq[i] or hv[i] > 0]

    def model(act):
        act = base if act is None else act
        g = gJ.ravel() + 2 * q * Jh[act].T @ hv[act]
        H = HJ + 2 * q * Jh[act].T @ Jh[act]
        if exact and act:
            lam = ca.DM(np.array([2 * q * hv[i] if i in act else 0.0 for i in range(hv.size)]))
            H = H + np.array(ca.Function("c", [zs], [ca.hessian(ca.dot(lam, h), zs)[0]])(z))
        return g, H, act, lambda s: [i for i in range(hv.size) if eq[i] or hv[i] > 0 or hv[i] + Jh[i] @ s > 0]
    return model


def _project_box(v, lo, up):
    return np.minimum(np.maximum(v, lo), up)


def test_the_ocp_step_is_the_dense_gauss_newton_step(ocp):
    s, hf, fp = ocp
    rng = np.random.default_rng(5)
    # a plan whose path crosses the circle (placed on it at stage 4), some inputs at their bounds
    z = rng.uniform(-0.8, 0.8, fp.nz)
    z[[1, 6, 11]] = [1.0, -1.0, 1.0]
    xs = np.zeros(4)
    for k in range(5):
        u = z[2 * k:2 * k + 2]
        xs = np.array([xs[0] + 0.2 * xs[2], xs[1] + 0.2 * xs[3], xs[2] + 0.2 * u[0], xs[3] + 0.2 * u[1]])
    p = np.array([0, 0, 0, 0, 0.3, -0.2, xs[0] + 0.05, xs[1]])
    lo, up = np.array(fp.lower * fp.N), np.array(fp.upper * fp.N)
    checked = resolved = 0
    for q, gamma in ((10.0, 1e-9), (10.0, 0.05), (1e3, 0.02)):
        model = _model(hf, z, p, q, exact=False)
        g, H, act, _ = model(None)
        assert act, "the test point must have active obstacle entries"
        _, g_c = s.evaluate_psi_grad(p, z, q)
        assert np.allclose(g_c, g, rtol=1e-9, atol=1e-9)
        zbar = _project_box(z - gamma * g_c, lo, up)
        d_ref, held, rounds = _dense_step(model, g_c, z, zbar, gamma, lo, up)
        resolved += rounds > 1
        d = s.gauss_newton_step(p, z, q, gamma)
        assert np.max(np.abs(d - d_ref)) <= 1e-8 * max(1.0, np.max(np.abs(d_ref))), (q, gamma)
        checked += int(held.sum())
    assert checked > 0, "some inputs must be held at their bound"
    assert resolved > 0, "some step must reach entries inactive at z (a second round of the model)"


def test_the_nlp_step_is_the_exact_newton_step(nlp):
    s, hf, fp = nlp
    rng = np.random.default_rng(11)
    lo, up = np.array(fp.lower), np.array(fp.upper)
    done = 0
    for _ in range(200):
        z = rng.uniform(1.0, 5.0, 4)
        q = 10.0
        model = _model(hf, z, np.zeros(0), q, exact=True)
        g, H, act, _ = model(None)
        if min(np.linalg.eigvalsh(H)) < 1e-3 * max(1.0, np.max(np.abs(np.diag(H)))):
            continue  # the generated step regularises an indefinite model; compare where it need not
        _, g_c = s.evaluate_psi_grad([], z, q)
        assert np.allclose(g_c, g, rtol=1e-9, atol=1e-9)
        zbar = _project_box(z - 1e-9 * g_c, lo, up)
        d_ref, _, _ = _dense_step(model, g_c, z, zbar, 1e-9, lo, up)
        d = s.gauss_newton_step([], z, q, 1e-9)
        assert np.max(np.abs(d - d_ref)) <= 1e-8 * max(1.0, np.max(np.abs(d_ref)))
        done += 1
        if done == 5:
            break
    assert done == 5


def test_the_feedback_rollout_is_the_open_loop_step_on_linear_dynamics(ocp, tmp_path):
    """gn_rollout="feedback" takes the step's inputs through the dynamics with the recursion's
    gains (u_{k-1} in its state here): where the dynamics are linear that is the open-loop step."""
    s, hf, fp = ocp
    prob = _ocp()
    prob.settings(gn_rollout="feedback")
    sf = codegen.load(codegen.build(prob, out=tmp_path))
    assert sf.manifest["settings"]["gn_rollout"] == "feedback"
    rng = np.random.default_rng(11)
    p = np.array([0, 0, 0, 0, 0.3, -0.2, 0.6, 0.1])
    compared = 0
    for q, gamma in ((10.0, 1e-9), (10.0, 0.05), (1e3, 0.02)):
        z = rng.uniform(-0.8, 0.8, fp.nz)
        z[[1, 6, 11]] = [1.0, -1.0, 1.0]
        d, df = s.gauss_newton_step(p, z, q, gamma), sf.gauss_newton_step(p, z, q, gamma)
        assert np.max(np.abs(d)) > 1e-3
        assert np.max(np.abs(df - d)) <= 1e-10 * max(1.0, np.max(np.abs(d))), (q, gamma)
        compared += 1
    assert compared == 3


def _pendulum(rollout: str) -> codegen.Problem:
    """A pendulum on a cart near upright (nonlinear and unstable there), its force boxed."""
    prob = codegen.Problem("gn_pend", nx=4, nu=1, horizon=12, ts=0.05)
    prob.parameter("x0", 4, default=[0.0, 0.3, 0.0, 0.0])
    prob.initial_state("x0")

    def f(x, u, p):
        s, c = ca.sin(x[1]), ca.cos(x[1])
        den = 1.1 - 0.1 * c * c
        return ca.vertcat(x[2], x[3], (-0.08 * s * x[3] ** 2 + 0.981 * c * s + u[0]) / den,
                          (-0.08 * c * s * x[3] ** 2 + u[0] * c + 1.1 * 9.81 * s) / (0.8 * den))
    prob.continuous_dynamics(f, integrator="rk4")
    prob.stage_cost(lambda s: 0.05 * (10.0 * (s.x_next[0] ** 2 + s.x_next[1] ** 2) + 0.01 * s.u[0] ** 2))
    prob.terminal_cost(lambda x, p: 10.0 * (x[0] ** 2 + x[1] ** 2) + x[2] ** 2 + x[3] ** 2)
    prob.input_bounds([-80.0], [80.0])
    prob.settings(direction="gauss-newton", gn_rollout=rollout, time_budget_ms=0)
    return prob


def test_the_feedback_rollout_answers_the_nonlinear_states(tmp_path):
    """On nonlinear dynamics the feedback step's first input is the open-loop step's (the states
    start equal), and its later inputs differ: they answer the rollout's states, not the model's."""
    s = codegen.load(codegen.build(_pendulum("linear"), out=tmp_path / "lin"))
    sf = codegen.load(codegen.build(_pendulum("feedback"), out=tmp_path / "fb"))
    p = np.array([0.1, 0.4, 0.0, 0.2])
    r, rf = s.solve(p, initial_guess=[0.0] * 12), sf.solve(p, initial_guess=[0.0] * 12)
    assert r.exit_status == "Converged" and rf.exit_status == "Converged"
    rng = np.random.default_rng(3)
    z0 = np.asarray(r.solution)
    assert np.max(np.abs(z0)) < 70.0  # (off its bounds: every input free)
    differ = 0
    for gamma, spread in ((1e-6, 1.0), (1e-4, 3.0)):
        z = z0 + rng.uniform(-spread, spread, 12)
        d, df = s.gauss_newton_step(p, z, 10.0, gamma), sf.gauss_newton_step(p, z, 10.0, gamma)
        assert abs(df[0] - d[0]) <= 1e-9 * max(1.0, abs(d[0])), (df[0], d[0])
        differ += np.max(np.abs(df[1:] - d[1:])) > 1e-4 * np.max(np.abs(d))
    assert differ == 2
    assert np.all(np.abs(rf.solution) <= 80.0 + 1e-9)


def test_a_linear_quadratic_problem_is_solved_in_one_step(tmp_path):
    """Linear dynamics, a quadratic cost, no bound active: the Gauss-Newton step is the Newton step."""
    prob = codegen.Problem("gn_lq", nx=2, nu=1, horizon=15, ts=0.1)
    prob.parameter("x0", 2, default=[1.0, 0.0])
    prob.initial_state("x0")
    prob.discrete_dynamics(lambda x, u, p: ca.vertcat(x[0] + 0.1 * x[1], x[1] + 0.1 * u[0]))
    prob.stage_cost(lambda s: s.x_next[0] ** 2 + s.x_next[1] ** 2 + 0.1 * s.u[0] ** 2)
    prob.terminal_cost(lambda x, p: 10 * (x[0] ** 2 + x[1] ** 2))
    prob.input_bounds([-100.0], [100.0])
    prob.settings(direction="gauss-newton", time_budget_ms=0, tolerance=1e-9)
    s = codegen.load(codegen.build(prob, out=tmp_path))
    r = s.solve([1.0, 0.0], initial_guess=[0.0] * 15)
    s.set_settings(direction="lbfgs")
    r_lb = s.solve([1.0, 0.0], initial_guess=[0.0] * 15)
    assert r.exit_status == "Converged" and r_lb.exit_status == "Converged"
    assert r.num_inner_iterations <= 2, r.num_inner_iterations
    assert r_lb.num_inner_iterations > 2 * r.num_inner_iterations
    # the minimiser by numpy: the cost is a quadratic in z
    fp = prob.finalize()
    hf = fp.horizon_functions()
    zs = ca.SX.sym("z", 15)
    J = hf["J"](zs, [1.0, 0.0])
    Hq, gq = (np.array(v) for v in ca.Function("q", [zs], list(ca.hessian(J, zs)))(np.zeros(15)))
    z_star = np.linalg.solve(Hq, -gq.ravel())
    assert np.max(np.abs(np.asarray(r.solution) - z_star)) <= 1e-6
    assert np.max(np.abs(np.asarray(r_lb.solution) - z_star)) <= 1e-4


def test_both_directions_reach_the_same_point_and_meet_the_constraints(ocp):
    s, hf, fp = ocp
    p = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.02])  # the circle on the straight path
    out = {}
    for d in ("lbfgs", "gauss-newton"):
        s.set_settings(direction=d)
        r = s.solve(p, initial_guess=np.zeros(fp.nz))
        z = np.asarray(r.solution)
        viol = float(np.max(np.maximum(np.array(hf["h"](z, p)).ravel(), 0.0)))
        assert r.exit_status == "Converged", (d, r.exit_status)
        assert viol <= 1e-6 * (1 + 1e-6), (d, viol)
        out[d] = (z, float(hf["J"](z, p)), r.num_inner_iterations)
    s.set_settings(direction="gauss-newton")
    (z_lb, J_lb, it_lb), (z_gn, J_gn, it_gn) = out["lbfgs"], out["gauss-newton"]
    assert abs(J_gn - J_lb) <= 1e-5 * max(1.0, abs(J_lb))
    assert np.max(np.abs(z_gn - z_lb)) <= 1e-3
    assert it_gn * 3 <= it_lb, (it_gn, it_lb)


def test_the_time_budget_holds_with_the_new_direction(ocp):
    """A budget far below what the solve needs: out of time, overshoot bounded, a finite plan."""
    s, hf, fp = ocp
    p = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.02])
    s.set_settings(time_budget_ms=0.02, max_inner_iterations=100000)
    try:
        r = s.solve(p, initial_guess=np.zeros(fp.nz))
    finally:
        s.set_settings(time_budget_ms=0, max_inner_iterations=fp.settings.max_inner_iterations)
    assert r.exit_status in ("NotConvergedOutOfTime", "Converged")
    assert np.all(np.isfinite(r.solution))
    if r.exit_status == "NotConvergedOutOfTime":
        # one Gauss-Newton iteration past the deadline at most (its cost, measured on this problem)
        assert r.num_inner_iterations <= 3


def test_the_direction_is_a_run_time_switch_only_where_it_was_built(ocp, tmp_path):
    s, _, _ = ocp
    assert s.settings["direction"] == "gauss-newton"
    with pytest.raises(SolverError, match="'lbfgs' or 'gauss-newton'"):
        s.set_settings(direction="newton")
    lb = codegen.load(codegen.build(_ocp("lbfgs"), out=tmp_path))
    assert lb.settings["direction"] == "lbfgs"
    with pytest.raises(SolverError, match="built without the Gauss-Newton kernels"):
        lb.set_settings(direction="gauss-newton")
    with pytest.raises(SolverError, match="built without"):
        lb.gauss_newton_step(np.zeros(8), np.zeros(20), 1.0, 0.1)
    with pytest.raises(codegen.ProblemError, match="settings.direction"):
        _ocp("newton").finalize()


def _sanitized_selftest(folder: Path, name: str) -> None:
    """The folder's self-test built with AddressSanitizer and UBSan runs clean."""
    san = [f"EXTRA_CFLAGS={' '.join(SANITIZE)}", "LDLIBS=-lm -fsanitize=address,undefined"]
    r = run(["make", "-s", "-j2", "BUILD=build/asan", *san], cwd=folder)
    assert r.returncode == 0, r.stdout + r.stderr
    r = run([folder / "build" / "asan" / f"{name}_selftest", "3"], timeout=120,
            env={**os.environ, "ASAN_OPTIONS": "detect_leaks=1", "UBSAN_OPTIONS": "print_stacktrace=1"})
    assert r.returncode == 0, r.stdout + r.stderr
    assert "runtime error" not in r.stderr and "Sanitizer" not in r.stderr, r.stderr
    assert "FAILED" not in r.stdout


def test_the_feedback_rollout_under_asan_ubsan(tmp_path):
    """The pendulum's self-test with gn_rollout="feedback" (the rollout through the dynamics and
    the recursion's gains) under AddressSanitizer and UBSan."""
    folder = codegen.build(_pendulum("feedback"), out=tmp_path)
    _sanitized_selftest(Path(folder), "gn_pend")


def test_the_direction_under_asan_ubsan_and_without_an_allocator(ocp):
    """The generated folder's self-test (it solves with the Gauss-Newton direction, its build
    default) under AddressSanitizer and UBSan; its objects reference no allocator."""
    s, _, _ = ocp
    folder = Path(s.folder)
    _sanitized_selftest(folder, "gn_mass")
    if shutil.which("nm"):
        objs = sorted((folder / "build" / "native").glob("*.o"))
        objs = [o for o in objs if "server" not in o.name and "selftest" not in o.name and
                not any(k in o.name for k in ("json", "protocol", "auth", "session"))]
        assert any("riccati" in o.name for o in objs) and any("gn_kernels" in o.name for o in objs)
        und = set()
        for o in objs:
            und |= {ln.split()[-1].split("@")[0] for ln in run(["nm", "-u", o]).stdout.splitlines() if ln.strip()}
        assert not und & {"malloc", "calloc", "realloc", "free", "aligned_alloc", "posix_memalign"}, und
