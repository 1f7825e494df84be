"""A kinematic bicycle among circular obstacles: the first problem a new user writes.

State x = (px, py, heading, speed), input u = (acceleration, steering angle). RK4 over
Ts = 0.1 s, N = 30 stages, box and rate limits on both inputs, two circular obstacles
(radius including the safety distance). Default settings: the rate limits are penalised
entries [du - r]+ (``rate_limits="penalty"``, as the manifest says; ``"projected"`` makes them
exact), the obstacles handled by the augmented Lagrangian, violations measured in metres and
input units.

    python -m codegen build examples/bicycle.py

Parameter vector (17 numbers): x0 (4), goal (4: px, py, heading, speed), uprev (2),
circles (2 x (cx, cy, r)), r = 0 for an unused slot.
"""
from __future__ import annotations

from typing import Any, List, Sequence

import casadi as ca
import numpy as np

import codegen

WHEELBASE = 0.5
TS, N = 0.1, 30
U_MIN = [-3.0, -0.5]
U_MAX = [2.0, 0.5]
RATE = [0.5, 0.1]  # per step: 5 m/s^3 jerk, 1 rad/s steering rate


def dynamics(x: ca.SX, u: ca.SX, p: Any) -> ca.SX:
    """Kinematic bicycle, rear-axle reference."""
    return ca.vertcat(x[3] * ca.cos(x[2]), x[3] * ca.sin(x[2]), x[3] * ca.tan(u[1]) / WHEELBASE, u[0])


def make_problem(name: str = "bicycle") -> codegen.Problem:
    """The bicycle problem with default settings."""
    prob = codegen.Problem(name, nx=4, nu=2, horizon=N, ts=TS)
    prob.parameter("x0", 4)
    prob.parameter("goal", 4, default=[5.0, 0.0, 0.0, 0.0])
    prob.parameter("uprev", 2, default=[0.0, 0.0])
    prob.initial_state("x0")
    prob.previous_input("uprev")
    prob.circles(2)
    prob.continuous_dynamics(dynamics, integrator="rk4")

    def stage_cost(s: codegen.Stage) -> ca.SX:
        e = s.x_next - s.p.goal
        return (ca.sumsqr(e[0:2]) + 0.5 * e[2] ** 2 + 0.5 * e[3] ** 2
                + 0.1 * s.u[0] ** 2 + 1.0 * s.u[1] ** 2 + 2.0 * ca.sumsqr(s.u - s.u_prev))

    prob.stage_cost(stage_cost)
    prob.input_bounds(U_MIN, U_MAX)
    prob.rate_limit([0, 1], RATE)
    prob.fallback_input(lambda x, p: ca.vertcat(-2.0 * x[3], 0.0))  # brake to a stop
    return prob


problem = make_problem()


def random_instances(n: int, seed: int) -> List[List[float]]:
    """Seeded instances: start near the origin, goal 4-6 m ahead, two circles near the line between."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        x0 = [rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(0.0, 1.5)]
        goal = [rng.uniform(4.0, 6.0), rng.uniform(-1.0, 1.0), 0.0, 0.0]
        uprev = [rng.uniform(-0.5, 0.5), rng.uniform(-0.1, 0.1)]
        circles = []
        for _ in range(2):
            t = rng.uniform(0.3, 0.7)
            cx = x0[0] + t * (goal[0] - x0[0])
            cy = x0[1] + t * (goal[1] - x0[1]) + rng.uniform(-0.6, 0.6)
            circles += [cx, cy, rng.uniform(0.4, 0.8)]
        out.append(x0 + goal + uprev + circles)
    return out


def violations(p: Sequence[float], z: Sequence[float]) -> dict:
    """Violations of a plan computed by numpy from the inputs alone (RK4 rollout, as the model)."""
    p = np.asarray(p, float)
    u = np.asarray(z, float).reshape(N, 2)

    def f(x, uu):
        return np.array([x[3] * np.cos(x[2]), x[3] * np.sin(x[2]), x[3] * np.tan(uu[1]) / WHEELBASE, uu[0]])

    x = p[0:4].copy()
    obst = 0.0
    for k in range(N):
        k1 = f(x, u[k]); k2 = f(x + TS / 2 * k1, u[k]); k3 = f(x + TS / 2 * k2, u[k]); k4 = f(x + TS * k3, u[k])
        x = x + TS / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        for cx, cy, r in p[10:16].reshape(2, 3):
            if r > 0:
                obst = max(obst, r - float(np.hypot(x[0] - cx, x[1] - cy)))
    du = np.diff(np.vstack([p[8:10], u]), axis=0)
    rate = float(np.max((np.abs(du) - np.array(RATE)) / 1.0))
    box = float(np.max(np.maximum(u - np.array(U_MAX), np.array(U_MIN) - u)))
    return {"obstacles": max(obst, 0.0), "rate": max(rate, 0.0), "box": max(box, 0.0)}
