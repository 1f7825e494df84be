"""What a solve's status promises, on small NLPs with known answers.

* A start where the model cannot be evaluated (a guess across a singularity) is
  not the end: the solve starts again from the fallback plan.
"""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import codegen
from codegen.sets import Rectangle


def _nlp(name, nz, cost, lo, hi, guess, ineq=None, eq=None, **settings):
    nlp = codegen.Nlp(name, nz=nz)
    nlp.parameter("unused", 1, default=[0.0])
    nlp.cost(lambda z, p: cost(z))
    nlp.decision_set(Rectangle(lo, hi))
    if ineq is not None:
        nlp.inequalities(lambda z, p: ineq(z))
    if eq is not None:
        nlp.equalities(lambda z, p: eq(z))
    nlp.initial_guess(guess)
    nlp.settings(**{"tolerance": 1e-6, "constraint_tolerance": 1e-6, "time_budget_ms": 0, **settings})
    return nlp


def test_a_start_the_model_cannot_evaluate_starts_again_from_the_fallback(tmp_path):
    """f = (z - 2)^2 + sqrt(z) is NaN for z < 0: a guess at z = -1 used to end the solve
    NotConvergedNotFiniteComputation after 0 iterations; the minimum solves 2 (z - 2) + 1/(2 sqrt z) = 0."""
    nlp = _nlp("sqrtnan", 1, lambda z: (z[0] - 2) ** 2 + ca.sqrt(z[0]), [-5.0], [5.0], [1.0])
    s = codegen.load(codegen.build(nlp, tmp_path))
    r = s.solve([0.0], initial_guess=[-1.0])
    z = r.solution[0]
    assert r.exit_status == "Converged", r
    assert abs(2 * (z - 2) + 0.5 / np.sqrt(z)) < 1e-5, z


def _hs044(name="hs044", **settings):
    """Hock-Schittkowski 44: an indefinite bilinear cost, six linear inequalities, z >= 0; f* = -15."""
    A = np.array([[1, 2, 0, 0], [4, 1, 0, 0], [3, 4, 0, 0], [0, 0, 2, 1], [0, 0, 1, 2], [0, 0, 1, 1]], float)
    b = np.array([8, 12, 12, 8, 8, 5], float)
    cost = lambda x: x[0] - x[1] - x[2] - x[0] * x[2] + x[0] * x[3] + x[1] * x[2] - x[1] * x[3]
    nlp = _nlp(name, 4, cost, [0.0] * 4, [float("inf")] * 4, [0.0] * 4,
               ineq=lambda x: ca.mtimes(ca.DM(A), x) - ca.DM(b), **settings)
    return nlp, A, b


def _grad44(x):
    return np.array([1 - x[2] + x[3], -1 + x[2] - x[3], -1 - x[0] + x[1], x[0] - x[1]])


@pytest.mark.parametrize("stop_on", ["relative_residual", "residual"])
def test_converged_is_a_kkt_point_checked_by_numpy(tmp_path, stop_on):
    """HS044 from z = 0 used to end Converged at z = 0 after one iteration (f = 0, f* = -15) under every
    setting. Converged now means: the projected gradient of the Lagrangian with the returned multipliers,
    recomputed here by numpy, is the reported stationarity and below the tolerance, complementarity and
    feasibility hold, and the cost is the optimum."""
    nlp, A, b = _hs044(tolerance=1e-3, constraint_tolerance=1e-3, stop_on=stop_on)
    s = codegen.load(codegen.build(nlp, tmp_path))
    r = s.solve([0.0], initial_guess=[0.0] * 4)
    x = r.solution
    y = np.asarray(r.lagrange_multipliers)
    h = A @ x - b
    gL = _grad44(x) + A.T @ y
    stat = np.max(np.abs(x - np.maximum(x - gL, 0.0)))
    assert r.exit_status == "Converged", (r.exit_status, x, r.stationarity)
    assert abs(stat - r.stationarity) <= 1e-9 * (1 + stat), (stat, r.stationarity)
    assert stat <= 1e-3, stat
    assert np.all(y >= 0) and np.max(h) <= 1e-3 and np.min(x) >= 0
    cost = float(x[0] - x[1] - x[2] - x[0] * x[2] + x[0] * x[3] + x[1] * x[2] - x[1] * x[3])
    assert abs(cost + 15.0) < 1e-2, (cost, x)


def test_the_gamma_scaled_stop_no_longer_stops_at_the_start(tmp_path):
    """With stop_on="scaled_residual" (OpEn's gamma ||R||) HS044 used to end Converged at z = 0 after one
    iteration, where one more projected-gradient step gains ~1312 x the tolerance: now the gain of one
    more step of the solver's own length is bounded, and the reported stationarity is numpy's."""
    nlp, A, b = _hs044("hs044s", tolerance=1e-3, constraint_tolerance=1e-3, stop_on="scaled_residual")
    s = codegen.load(codegen.build(nlp, tmp_path))
    r = s.solve([0.0], initial_guess=[0.0] * 4)
    x = r.solution
    gL = _grad44(x) + A.T @ np.asarray(r.lagrange_multipliers)
    stat = np.max(np.abs(x - np.maximum(x - gL, 0.0)))
    assert abs(stat - r.stationarity) <= 1e-9 * (1 + stat)
    cost = float(x[0] - x[1] - x[2] - x[0] * x[2] + x[0] * x[3] + x[1] * x[2] - x[1] * x[3])
    assert cost < -1.0 and r.num_inner_iterations > 1, (cost, r.num_inner_iterations, r.exit_status)


def test_box_only_nlp_converges_at_the_minimum_not_the_corner(tmp_path):
    """HS005 with the defaults used to end Converged after 0 iterations at the corner (4, -3), f = 37.3."""
    nlp = _nlp("hs005", 2, lambda x: ca.sin(x[0] + x[1]) + (x[0] - x[1]) ** 2 - 1.5 * x[0] + 2.5 * x[1] + 1,
               [-1.5, -3.0], [4.0, 3.0], [0.0, 0.0], tolerance=1e-3, constraint_tolerance=1e-3)
    s = codegen.load(codegen.build(nlp, tmp_path))
    r = s.solve([0.0], initial_guess=[0.0, 0.0])
    x = r.solution
    assert r.exit_status == "Converged", r.exit_status
    assert np.allclose(x, [-np.pi / 3 + 0.5, -np.pi / 3 - 0.5], atol=2e-3), x
    assert r.stationarity <= 1e-3


def test_a_cost_unbounded_below_is_reported_as_a_run_off(tmp_path):
    """min -|z|^2 - z0 without bounds: NotConvergedDiverged with a finite answer, not an iteration limit."""
    nlp = _nlp("runoff", 2, lambda x: -(x[0] ** 2 + x[1] ** 2) - x[0], [-np.inf] * 2, [np.inf] * 2, [1.0, 0.5])
    s = codegen.load(codegen.build(nlp, tmp_path))
    r = s.solve([0.0], initial_guess=[1.0, 0.5])
    assert r.exit_status == "NotConvergedDiverged", r.exit_status
    assert np.all(np.isfinite(r.solution))


def _hs071(name, **settings):
    """Hock-Schittkowski 71: x1 x4 (x1 + x2 + x3) + x3, x1 x2 x3 x4 >= 25, |x|^2 = 40, 1 <= x <= 5; f* = 17.0140173."""
    return _nlp(name, 4, lambda x: x[0] * x[3] * (x[0] + x[1] + x[2]) + x[2], [1.0] * 4, [5.0] * 4, [1.0, 5.0, 5.0, 1.0],
                ineq=lambda x: 25 - x[0] * x[1] * x[2] * x[3], eq=lambda x: ca.sumsqr(x) - 40, **settings)


def _hs100(name, **settings):
    """Hock-Schittkowski 100: a polynomial cost up to degree 6, four polynomial inequalities; f* = 680.6300573."""
    def ineq(x):
        return -ca.vertcat(127 - 2 * x[0] ** 2 - 3 * x[1] ** 4 - x[2] - 4 * x[3] ** 2 - 5 * x[4],
                           282 - 7 * x[0] - 3 * x[1] - 10 * x[2] ** 2 - x[3] + x[4],
                           196 - 23 * x[0] - x[1] ** 2 - 6 * x[5] ** 2 + 8 * x[6],
                           -4 * x[0] ** 2 - x[1] ** 2 + 3 * x[0] * x[1] - 2 * x[2] ** 2 - 5 * x[5] + 11 * x[6])
    cost = lambda x: ((x[0] - 10) ** 2 + 5 * (x[1] - 12) ** 2 + x[2] ** 4 + 3 * (x[3] - 11) ** 2 + 10 * x[4] ** 6
                      + 7 * x[5] ** 2 + x[6] ** 4 - 4 * x[5] * x[6] - 10 * x[5] - 8 * x[6])
    return _nlp(name, 7, cost, [-np.inf] * 7, [np.inf] * 7, [1, 2, 0, 4, 0, 1, 1], ineq=ineq, **settings), ineq, cost


@pytest.mark.parametrize("inner", [500, 2000, 10000])
def test_more_iterations_never_turn_a_feasible_problem_infeasible(tmp_path, inner):
    """HS071 at the fixed first penalty 1e3 was Converged with 500 inner iterations and
    NotConvergedInfeasible (equality violation 36) with 2000 or 10000."""
    s = codegen.load(codegen.build(_hs071("hs071", max_inner_iterations=inner, tolerance=1e-3,
                                          constraint_tolerance=1e-3), tmp_path))
    r = s.solve([0.0], initial_guess=[1.0, 5.0, 5.0, 1.0])
    x = r.solution
    assert r.exit_status == "Converged", (r.exit_status, x)
    assert abs(np.sum(x ** 2) - 40) <= 1e-3 and np.prod(x) >= 25 - 1e-3 and np.all((x >= 1) & (x <= 5))
    assert abs(x[0] * x[3] * (x[0] + x[1] + x[2]) + x[2] - 17.0140173) <= 1e-4 * 17.0140173


@pytest.mark.parametrize("rule,expect", [("auto", "Converged"), ("fixed", None)])
def test_the_first_penalty_from_the_start_solves_what_1e3_ran_off_on(tmp_path, rule, expect):
    """HS100 with the first penalty 1e3 ran to |z| ~ 1e37, f ~ 1e70 and ended NotConvergedIterations.
    With initial_penalty_rule="auto" it solves to f*; with the fixed 1e3 it either solves or says it ran
    off - never an iteration limit at a huge point."""
    nlp, ineq, cost = _hs100(f"hs100{rule}", tolerance=1e-3, constraint_tolerance=1e-3, initial_penalty_rule=rule)
    s = codegen.load(codegen.build(nlp, tmp_path))
    r = s.solve([0.0], initial_guess=[1, 2, 0, 4, 0, 1, 1])
    x = ca.DM(r.solution)
    f, h = float(cost(x)), np.array(ca.evalf(ineq(x))).ravel()
    if expect == "Converged" or r.exit_status == "Converged":
        assert r.exit_status == "Converged", r.exit_status
        assert abs(f - 680.6300573) <= 1e-4 * 680.63 and np.max(h) <= 1e-3, (f, h)
    else:
        assert r.exit_status == "NotConvergedDiverged", (r.exit_status, f)


def test_gradient_scaling_reports_in_the_users_units(tmp_path):
    """scaling="gradient" on HS071 (constraint gradients of order 100 and 10 at the start): Converged at f*,
    the violation and the multipliers in the user's units (numpy's KKT check with them holds)."""
    s = codegen.load(codegen.build(_hs071("hs071s", tolerance=1e-4, constraint_tolerance=1e-5, scaling="gradient",
                                          initial_penalty_rule="auto"), tmp_path))
    r = s.solve([0.0], initial_guess=[1.0, 5.0, 5.0, 1.0])
    x = r.solution
    assert r.exit_status == "Converged", r.exit_status
    assert abs(x[0] * x[3] * (x[0] + x[1] + x[2]) + x[2] - 17.0140173) <= 1e-5 * 17.0140173
    y_ineq, y_eq = r.lagrange_multipliers
    g = np.array([x[3] * (2 * x[0] + x[1] + x[2]), x[0] * x[3], x[0] * x[3] + 1, x[0] * (x[0] + x[1] + x[2])])
    gL = g + y_ineq * -np.prod(x) / x + y_eq * 2 * x
    stat = np.max(np.abs(x - np.clip(x - gL, 1.0, 5.0)))
    assert abs(stat - r.stationarity) <= 1e-9 * (1 + stat) and stat <= 1e-4, (stat, r.stationarity)
    assert abs(np.sum(x ** 2) - 40) <= 1e-5 and r.max_violation <= 1e-5


def test_variable_scaling_solves_hs106_in_the_users_units(tmp_path):
    """HS106 (variables of order 1e3, constraints of order 1e-3 and 1e6): with scaling="all" (the
    variables by the start's magnitude, the constraints by their gradients) Converged at the book's
    f* = 7049.248 in a few hundred inner iterations, the answer in the user's units: feasible by
    CasADi from the returned z, and IPOPT started there does not lower the cost."""
    from bench.problems import hs

    p = hs.BY_NAME["hs106"]
    s = codegen.load(codegen.build(p.nlp("hs106v", scaling="all"), tmp_path))
    r = s.solve([0.0], initial_guess=list(p.x0))
    f, viol = p.evaluate(r.solution)
    assert r.exit_status == "Converged", r.exit_status
    assert abs(f - p.f_star) <= 1e-6 * p.f_star and viol <= 1e-6, (f, viol)
    assert r.cost == pytest.approx(f, rel=1e-12) and r.max_violation <= 1e-6
    assert hs.kkt_drop(p, r.solution) <= 1e-6
    assert r.num_inner_iterations <= 5000, r.num_inner_iterations


def test_variable_scaling_keeps_bounds_and_answers_in_the_users_units(tmp_path):
    """min 1e-6 (z0 - 3000)^2 + (z1 + 5)^2 over [0, 2500] x [-1e4, 0] from (1000, -1000): the
    scaled box is the user's box (z0 ends on its bound 2500, z1 at -5), with or without scaling."""
    cost = lambda z: 1e-6 * (z[0] - 3000) ** 2 + (z[1] + 5) ** 2  # noqa: E731
    for sc in ("none", "variables"):
        nlp = _nlp(f"vbox_{sc}", 2, cost, [0.0, -1e4], [2500.0, 0.0], [1000.0, -1000.0], scaling=sc)
        s = codegen.load(codegen.build(nlp, tmp_path))
        r = s.solve([0.0])
        assert r.exit_status == "Converged", (sc, r.exit_status)
        assert r.solution[0] == 2500.0 and abs(r.solution[1] + 5) <= 1e-6, (sc, r.solution)
        assert r.cost == pytest.approx(0.25, rel=1e-9)
