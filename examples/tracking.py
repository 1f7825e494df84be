"""Tracking a time-varying reference: a point mass in the plane follows a path given per stage.

State x = (px, py, vx, vy), input u = (ax, ay), exact discretisation of the double integrator over
Ts = 0.1 s, N = 30 (3 s). The reference is a stage parameter: ``ref`` holds N rows (px, py), row k
the position wanted for x_{k+1}, so the path can be any curve a planner hands over. The speed of
each axis is bounded on every predicted state (state bounds), the input by a Euclidean ball
(``codegen.sets.Ball2``: |a| <= A_MAX whatever the direction), and the last state must be at rest
within the terminal box around the reference's last point (a terminal equality and a terminal
inequality). The problem is convex, so IPOPT's optimum is the reference of the tests.

    python -m codegen build examples/tracking.py
    python examples/tracking.py              # builds, solves one instance, prints the plan's errors

Parameter vector (4 + 2 N numbers): x0 (4), then ref (N rows of 2, stage 0 first).
"""
from __future__ import annotations

from typing import Dict, List, Sequence

import casadi as ca
import numpy as np

import codegen
from codegen.sets import Ball2

TS, N = 0.1, 30
A_MAX = 2.0  #: largest acceleration, any direction [m/s^2]
V_MAX = 1.5  #: largest speed per axis [m/s]
TERMINAL_BOX = 0.05  #: |p_N - ref_N| per axis [m]


def step(x, u):
    """x_{k+1} of the double integrator (exact for a constant input over Ts)."""
    return ca.vertcat(x[0] + TS * x[2] + 0.5 * TS ** 2 * u[0], x[1] + TS * x[3] + 0.5 * TS ** 2 * u[1],
                      x[2] + TS * u[0], x[3] + TS * u[1])


def make_problem(name: str = "tracking") -> codegen.Problem:
    """The tracking problem: stage-wise reference, state bounds, an input ball, terminal constraints."""
    prob = codegen.Problem(name, nx=4, nu=2, horizon=N, ts=TS)
    prob.parameter("x0", 4)
    prob.initial_state("x0")
    prob.stage_parameter("ref", 2, default=[0.0, 0.0])
    prob.discrete_dynamics(lambda x, u, p: step(x, u))
    prob.stage_cost(lambda s: 10.0 * ca.sumsqr(s.x_next[0:2] - s.p.ref) + 0.1 * ca.sumsqr(s.u))
    prob.input_set(Ball2(None, A_MAX))
    prob.state_bounds([-np.inf, -np.inf, -V_MAX, -V_MAX], [np.inf, np.inf, V_MAX, V_MAX])
    prob.terminal_equalities(lambda x, p: x[2:4])
    prob.terminal_constraints(lambda x, p: ca.vertcat(x[0:2] - p.ref - TERMINAL_BOX,
                                                      p.ref - x[0:2] - TERMINAL_BOX))
    prob.settings(tolerance=1e-6, constraint_tolerance=1e-4, max_inner_iterations=2000, time_budget_ms=0)
    return prob


problem = make_problem()


def reference(t0: float, kind: str = "circle") -> np.ndarray:
    """N rows (px, py): a circle of radius 1 m at 0.5 rad/s from time t0, or a figure eight."""
    t = t0 + TS * np.arange(1, N + 1)
    if kind == "eight":
        return np.stack([np.sin(0.5 * t), 0.5 * np.sin(t)], axis=1)
    return np.stack([np.cos(0.5 * t), np.sin(0.5 * t)], axis=1)


def random_instances(n: int, seed: int) -> List[Dict[str, np.ndarray]]:
    """Seeded starts near the path, at rest or moving, on either reference."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        t0 = rng.uniform(0, 12)
        ref = reference(t0, "eight" if i % 2 else "circle")
        x0 = np.concatenate([ref[0] + rng.uniform(-0.4, 0.4, 2), rng.uniform(-0.6, 0.6, 2)])
        out.append({"x0": x0, "ref": ref})
    return out


def rollout(x0: Sequence[float], z: Sequence[float]) -> np.ndarray:
    """x_0 .. x_N by numpy from the inputs alone."""
    xs = [np.asarray(x0, float)]
    u = np.asarray(z, float).reshape(N, 2)
    for k in range(N):
        x = xs[-1]
        xs.append(np.array([x[0] + TS * x[2] + 0.5 * TS ** 2 * u[k, 0], x[1] + TS * x[3] + 0.5 * TS ** 2 * u[k, 1],
                            x[2] + TS * u[k, 0], x[3] + TS * u[k, 1]]))
    return np.array(xs)


def violations(x0: Sequence[float], ref: np.ndarray, z: Sequence[float]) -> Dict[str, float]:
    """Each constraint's largest violation, computed by numpy from the inputs alone."""
    xs = rollout(x0, z)
    u = np.asarray(z, float).reshape(N, 2)
    return {"input_ball": float(max(0.0, np.max(np.linalg.norm(u, axis=1)) - A_MAX)),
            "speed": float(max(0.0, np.max(np.abs(xs[1:, 2:4])) - V_MAX)),
            "terminal_rest": float(np.max(np.abs(xs[-1, 2:4]))),
            "terminal_box": float(max(0.0, np.max(np.abs(xs[-1, 0:2] - ref[-1])) - TERMINAL_BOX))}


if __name__ == "__main__":
    solver = codegen.load(codegen.build(problem))
    inst = random_instances(1, seed=3)[0]
    r = solver.solve(x0=inst["x0"], ref=inst["ref"])
    xs = rollout(inst["x0"], r.solution)
    print(f"{r.exit_status}: cost {r.cost:.6g}, {r.num_inner_iterations} inner iterations, "
          f"{r.solve_time_ms:.3f} ms; largest tracking error {np.max(np.linalg.norm(xs[1:, :2] - inst['ref'], axis=1)):.3f} m")
    print("violations (numpy):", {k: f"{v:.2e}" for k, v in violations(inst["x0"], inst["ref"], r.solution).items()})
