"""Soft constraints: a cart that may not be able to stop before a wall.

State x = (position, speed), input u = the acceleration, |u| <= 1 m/s^2, Euler over Ts = 0.1 s,
N = 30. The wall at ``wall`` (a parameter) is a soft constraint: position - wall <= 0 at every
predicted state, violated at a price of l1 [h]+ + l2 [h]+^2 (an exact L1 plus L2 penalty, as
acados' zl / Zl): when the cart can stop in time the plan keeps to the wall exactly; when it
cannot (too fast: v^2 / 2 > the distance left), the hard constraint would have no solution and
the soft one gives the plan that overshoots least, at the price it says.

    python -m codegen build examples/soft.py
    python examples/soft.py

Parameter vector (3 numbers): x0 (2: position, speed), wall (1).
"""
from __future__ import annotations

import casadi as ca
import numpy as np

import codegen

TS, N = 0.1, 30
L1, L2 = 50.0, 500.0


def make_problem(name: str = "soft_cart") -> codegen.Problem:
    """The cart with a soft wall."""
    prob = codegen.Problem(name, nx=2, nu=1, horizon=N, ts=TS)
    prob.parameter("x0", 2, default=[0.0, 1.0])
    prob.parameter("wall", 1, default=[1.0])
    prob.initial_state("x0")
    prob.discrete_dynamics(lambda x, u, p: ca.vertcat(x[0] + TS * x[1], x[1] + TS * u[0]))
    # drive on towards 3 m, slowly at the end
    prob.stage_cost(lambda s: 0.5 * (s.x_next[0] - 3.0) ** 2 + 0.1 * s.x_next[1] ** 2 + 0.1 * s.u[0] ** 2)
    prob.input_bounds([-1.0], [1.0])
    prob.soft_constraints(lambda s: s.x_next[0] - s.p.wall[0], l1=L1, l2=L2, group="wall")
    prob.settings(time_budget_ms=0, tolerance=1e-6, constraint_tolerance=1e-6, max_inner_iterations=2000)
    return prob


problem = make_problem()


def rollout(x0, z) -> np.ndarray:
    """x_1 .. x_N from x0 and the inputs, by numpy."""
    x = np.array(x0, float)
    out = []
    for u in np.asarray(z, float):
        x = np.array([x[0] + TS * x[1], x[1] + TS * u])
        out.append(x)
    return np.array(out)


if __name__ == "__main__":
    solver = codegen.load(codegen.build(problem))
    for v0 in (1.0, 1.6):
        r = solver.solve(x0=[0.0, v0], wall=[1.0])
        over = rollout([0.0, v0], r.solution)[:, 0] - 1.0
        print(f"v0 = {v0} m/s: {r.exit_status}, overshoot {max(over.max(), 0.0):.4f} m "
              f"(stopping needs {v0 ** 2 / 2:.2f} m of the 1 m), price "
              f"{(L1 * np.maximum(over, 0) + L2 * np.maximum(over, 0) ** 2).sum():.4f}, "
              f"group 'wall' residual {r.group_violations['wall']:.1e}")
