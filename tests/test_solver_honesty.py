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
