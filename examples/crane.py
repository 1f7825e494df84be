"""An overhead crane moving a hanging load: a state constraint on the load's sway.

State x = (trolley position, sway angle of the load from the downward vertical, trolley speed,
sway rate), input u = the force on the trolley. RK4 over Ts = 0.05 s, N = 40 (2 s). The load
must reach the target position while it sways by at most 0.12 rad at every predicted state
(a state inequality on x_{k+1}, violations in radians) and the trolley stays on its 1.5 m of
track; a force rate limit keeps the drive smooth. Default settings.

    python -m codegen build examples/crane.py

Parameter vector (7 numbers): x0 (4), target position (1), uprev (1), sway limit (1).
"""
from __future__ import annotations

from typing import Any, List, Sequence

import casadi as ca
import numpy as np

import codegen

M_TROLLEY, M_LOAD, L_ROPE, G, DAMPING = 1.0, 0.5, 0.6, 9.81, 0.05
TS, N = 0.05, 40
F_MAX = 8.0
F_RATE = 1.0
TRACK = 1.5


def dynamics(x: ca.SX, u: ca.SX, p: Any) -> ca.SX:
    """Trolley and a point load on a rope of length L_ROPE, angle from the downward vertical."""
    th, v, w = x[1], x[2], x[3]
    s, c = ca.sin(th), ca.cos(th)
    den = M_TROLLEY + M_LOAD * s * s
    acc = (u[0] + M_LOAD * s * (L_ROPE * w * w + G * c)) / den
    alpha = (-u[0] * c - M_LOAD * L_ROPE * w * w * c * s - (M_TROLLEY + M_LOAD) * G * s) / (L_ROPE * den) \
        - DAMPING * w
    return ca.vertcat(v, w, acc, alpha)


def make_problem(name: str = "crane") -> codegen.Problem:
    """The crane problem with default settings."""
    prob = codegen.Problem(name, nx=4, nu=1, horizon=N, ts=TS)
    prob.parameter("x0", 4)
    prob.parameter("target", 1, default=[1.0])
    prob.parameter("uprev", 1, default=[0.0])
    prob.parameter("sway", 1, default=[0.12], bounds=(0.0, 1.0))
    prob.initial_state("x0")
    prob.previous_input("uprev")
    prob.continuous_dynamics(dynamics, integrator="rk4")
    prob.stage_cost(lambda s: 10.0 * (s.x_next[0] - s.p.target[0]) ** 2 + 1.0 * s.x_next[2] ** 2
                    + 0.5 * s.x_next[1] ** 2 + 0.01 * s.u[0] ** 2)
    prob.input_bounds([-F_MAX], [F_MAX])
    prob.rate_limit([0], F_RATE)
    prob.inequality_constraints(lambda s: ca.vertcat(s.x_next[1] - s.p.sway[0], -s.x_next[1] - s.p.sway[0]),
                                group="sway")
    prob.inequality_constraints(lambda s: ca.vertcat(s.x_next[0] - TRACK, -s.x_next[0] - TRACK), group="track")
    prob.fallback_input(lambda x, p: ca.vertcat(-4.0 * x[2]))  # brake the trolley
    return prob


problem = make_problem()


def random_instances(n: int, seed: int) -> List[List[float]]:
    """Seeded moves: the trolley at rest or moving, the load swaying a little, targets 0.5-1.2 m away."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        x = rng.uniform(-0.6, 0.0)
        out.append([x, rng.uniform(-0.05, 0.05), rng.uniform(-0.2, 0.4), rng.uniform(-0.2, 0.2),
                    x + rng.uniform(0.5, 1.2), 0.0, 0.12])
    return out


def violations(p: Sequence[float], z: Sequence[float]) -> dict:
    """Violations of a plan computed by numpy from the inputs alone (RK4 rollout, as the model)."""
    def f(x, F):
        th, v, w = x[1], x[2], x[3]
        s, c = np.sin(th), np.cos(th)
        den = M_TROLLEY + M_LOAD * s * s
        acc = (F + M_LOAD * s * (L_ROPE * w * w + G * c)) / den
        alpha = (-F * c - M_LOAD * L_ROPE * w * w * c * s - (M_TROLLEY + M_LOAD) * G * s) / (L_ROPE * den) \
            - DAMPING * w
        return np.array([v, w, acc, alpha])

    p = np.asarray(p, float)
    x = p[0:4].copy()
    u = np.asarray(z, float).reshape(N)
    sway = track = 0.0
    for F in u:
        k1 = f(x, F); k2 = f(x + TS / 2 * k1, F); k3 = f(x + TS / 2 * k2, F); k4 = f(x + TS * k3, F)
        x = x + TS / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        sway = max(sway, abs(x[1]) - p[6])
        track = max(track, abs(x[0]) - TRACK)
    rate = float(np.max(np.abs(np.diff(np.r_[p[5], u])) - F_RATE))
    box = float(np.max(np.abs(u) - F_MAX))
    return {"sway": max(sway, 0.0), "track": max(track, 0.0), "rate": max(rate, 0.0), "box": max(box, 0.0)}
