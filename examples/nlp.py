"""Plain parametric NLPs with codegen.Nlp: no state, no horizon, just z, p and constraints.

``problem``: a constrained Rosenbrock in three variables: minimise
sum_i (a - z_i)^2 + b (z_{i+1} - z_i^2)^2 over the ball |z| <= 1.2, with z_0 + z_1 + z_2 <= 2.5 and
z_2 = 0.5 z_0 + 0.4. The parameters a and b reshape the valley at run time.

``portfolio()``: a parametric QP: minimise 1/2 z' S z - mu' z over the simplex-like set
{z >= 0 (a box), sum z = 1 (an equality)}, with the expected returns mu as parameters.

    python -m codegen build examples/nlp.py     # builds generated/rosen
    python examples/nlp.py                      # builds both, solves, prints

Parameter vectors: rosen (2 numbers): a, b; portfolio (4): mu.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

import codegen
from codegen.sets import Ball2, Rectangle


def make_problem(name: str = "rosen") -> codegen.Nlp:
    """The constrained Rosenbrock NLP."""
    nlp = codegen.Nlp(name, nz=3)
    nlp.parameter("a", 1, default=[1.0])
    nlp.parameter("b", 1, default=[100.0])
    nlp.cost(lambda z, p: sum((p.a[0] - z[i]) ** 2 + p.b[0] * (z[i + 1] - z[i] ** 2) ** 2 for i in range(2)))
    nlp.decision_set(Ball2(None, 1.2))
    nlp.inequalities(lambda z, p: z[0] + z[1] + z[2] - 2.5)
    nlp.equalities(lambda z, p: z[2] - 0.5 * z[0] - 0.4)
    nlp.settings(tolerance=1e-6, constraint_tolerance=1e-6, time_budget_ms=0)
    return nlp


def portfolio(name: str = "portfolio") -> codegen.Nlp:
    """A four-asset mean-variance QP, the expected returns as parameters."""
    S = np.array([[0.10, 0.02, 0.01, 0.00], [0.02, 0.08, 0.02, 0.01],
                  [0.01, 0.02, 0.12, 0.03], [0.00, 0.01, 0.03, 0.09]])
    nlp = codegen.Nlp(name, nz=4)
    nlp.parameter("mu", 4, default=[0.05, 0.04, 0.06, 0.03])
    nlp.cost(lambda z, p: 0.5 * ca.mtimes([z.T, ca.DM(S), z]) - ca.dot(p.mu, z))
    nlp.decision_set(Rectangle([0.0] * 4, [1.0] * 4))
    nlp.equalities(lambda z, p: ca.sum1(z) - 1.0)
    nlp.settings(tolerance=1e-7, constraint_tolerance=1e-7, time_budget_ms=0)
    return nlp


problem = make_problem()


if __name__ == "__main__":
    rosen = codegen.load(codegen.build(problem))
    for a, b in [(1.0, 100.0), (0.5, 20.0)]:
        r = rosen.solve([a, b], initial_guess=[0.0, 0.0, 0.0])
        z = r.solution
        print(f"rosen a={a} b={b}: {r.exit_status}, z = {np.round(z, 6)}, cost {r.cost:.6g}; |z| = "
              f"{np.linalg.norm(z):.6f}, sum z - 2.5 = {z.sum() - 2.5:.2e}, z2 - 0.5 z0 - 0.4 = "
              f"{z[2] - 0.5 * z[0] - 0.4:.2e}")
    port = codegen.load(codegen.build(portfolio()))
    r = port.solve(mu=[0.05, 0.04, 0.09, 0.03])
    print(f"portfolio: {r.exit_status}, weights {np.round(r.solution, 4)}, sum {r.solution.sum():.8f}")
