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
