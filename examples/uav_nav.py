"""The flagship: reactive UAV navigation NMPC (Lindqvist et al., IEEE TCST 2021).

Every number as stated in docs/FLAGSHIP.md. Build with

    python -m codegen build examples/uav_nav.py

Parameter vector (77 numbers): x0 (8), xref (8), uref (3), uprev (3),
circles (5 x (cx, cy, r), r including the safety distance), segments
(10 x (x1, y1, x2, y2)).

The variant ``make_problem(moving_circles=True)`` (87 numbers) has moving
circles instead: 5 x (cx, cy, r, vx, vy), the centre at stage k predicted at
(cx, cy) + (k + 1) Ts (vx, vy); segments at offset 47.
"""
from __future__ import annotations

from typing import Any, Dict, List, Optional, Sequence

import casadi as ca
import numpy as np

import codegen

G = 9.81
AX, AY, AZ = 0.1, 0.1, 0.2
TAU_PHI, TAU_THETA = 0.23, 0.25
K_PHI, K_THETA = 1.0, 1.0

#: the paper's weights (diagonals) and limits
WEIGHTS: Dict[str, List[float]] = {
    "Qx": [2.0, 2.0, 40.0, 5.0, 5.0, 5.0, 8.0, 8.0],
    "Qu": [5.0, 10.0, 10.0],
    "Qdu": [10.0, 20.0, 20.0],
}
U_MIN = [5.0, -0.2, -0.2]
U_MAX = [13.5, 0.2, 0.2]
RATE = 0.08
SAFETY = 0.4


def dynamics(x: ca.SX, u: ca.SX, p: Any) -> ca.SX:
    """Yaw-compensated UAV model: state (p, v, phi, theta), input (T, phi_ref, theta_ref)."""
    vx, vy, vz, phi, theta = x[3], x[4], x[5], x[6], x[7]
    T, phi_ref, theta_ref = u[0], u[1], u[2]
    return ca.vertcat(
        vx, vy, vz,
        ca.cos(phi) * ca.sin(theta) * T - AX * vx,
        -ca.sin(phi) * T - AY * vy,
        ca.cos(phi) * ca.cos(theta) * T - G - AZ * vz,
        (K_PHI * phi_ref - phi) / TAU_PHI,
        (K_THETA * theta_ref - theta) / TAU_THETA,
    )


#: the two formulations: the toolchain's defaults (constraints met to 1 mm / 1 mrad) and the paper's
FORMULATIONS: Dict[str, Dict[str, Any]] = {
    "default": dict(outer_method="alm", rate_limits="projected", penalty_update="violated", stop_on="scaled_residual",
                    max_outer_iterations=30, sufficient_decrease=0.25, safety_guard=True,
                    guard_tolerance=5e-3, obstacle_backoff=0.03),
    "paper": dict(outer_method="penalty", rate_limits="penalty", penalty_update="all", stop_on="scaled_residual",
                  max_outer_iterations=4, sufficient_decrease=0.0, safety_guard=False,
                  guard_tolerance=5e-3, obstacle_backoff=0.0),
}


#: extra back-off of moving circles in the default formulation (m), on top of obstacle_backoff
MOVING_BACKOFF = 0.03


def make_problem(name: str = "uav_nav", n_circles: int = 5, n_segments: int = 10,
                 tuning: Optional[Dict[str, Any]] = None, tunable: bool = False,
                 segment_shape: str = "rectangle", outer_method: Optional[str] = None,
                 safety_guard: Optional[bool] = None, formulation: str = "default",
                 moving_circles: bool = False) -> codegen.Problem:
    """The flagship problem; ``n_circles = n_segments = 0`` gives the tracking-only NMPC.

    ``moving_circles``: the circle slots are (cx, cy, r, vx, vy) and each centre is predicted at
    constant velocity over the horizon (docs/FLAGSHIP.md, "Moving circles"); the parameter
    vector then has 87 numbers, segments at offset 47.

    ``formulation``: "default" (augmented Lagrangian, rate limits exact by projection, the
    safety guard on, at most 30 outer iterations within the time budget, obstacles planned with a
    3 cm back-off so that the plant's drift from the Euler prediction stays outside the margin:
    the constraints are met to 1 mm and 1 mrad) or "paper" (the paper's quadratic penalty, q = 1e3 x 4^i for four
    outer iterations, rate limits penalised, no guard).
    ``segment_shape``: "rectangle" (the paper's product of four line terms) or
    "capsule" (points within d_s of the segment). ``outer_method``: "penalty"
    or "alm" (augmented Lagrangian shifts), overriding the formulation's. ``safety_guard``:
    check plans that miss their constraints against the obstacles and fall back (previous
    plan shifted, else braking), overriding the formulation's.
    ``tuning``: weights {"Qx": [...], "Qu": [...], "Qdu": [...]} replacing the
    paper's; ``tunable``: the weights become runtime parameter blocks (with
    these values as defaults) appended after the paper's 77 numbers.
    """
    if formulation not in FORMULATIONS:
        raise codegen.ProblemError(f"formulation: expected one of {', '.join(FORMULATIONS)}, got {formulation!r}")
    form = dict(FORMULATIONS[formulation])
    if outer_method is not None:
        form["outer_method"] = outer_method
    if safety_guard is not None:
        form["safety_guard"] = bool(safety_guard)
    if n_circles + n_segments == 0:
        form["safety_guard"] = False  # nothing to guard: the tracking-only NMPC
    backoff = form.pop("obstacle_backoff")
    w = {k: list(v) for k, v in WEIGHTS.items()}
    for k, v in (tuning or {}).items():
        if k not in w:
            raise codegen.ProblemError(f"tuning: unknown weight {k!r}; known: {', '.join(w)}")
        if len(v) != len(w[k]):
            raise codegen.ProblemError(f"tuning.{k}: expected {len(w[k])} numbers, got {len(v)}")
        w[k] = [float(x) for x in v]

    prob = codegen.Problem(name, nx=8, nu=3, horizon=40, ts=0.05)
    prob.parameter("x0", 8)
    prob.parameter("xref", 8, default=[0.0] * 8)
    prob.parameter("uref", 3, default=[G, 0.0, 0.0])
    prob.parameter("uprev", 3, default=[G, 0.0, 0.0])
    prob.initial_state("x0")
    prob.previous_input("uprev")
    # a moving circle is planned with a larger back-off: the plant's drift from the prediction
    # adds to the obstacle's own motion (relative speeds up to twice the UAV's)
    prob.circles(n_circles, backoff=backoff + (MOVING_BACKOFF if moving_circles and backoff > 0 else 0.0),
                 moving=bool(moving_circles))
    prob.segments(n_segments, safety=SAFETY, shape=segment_shape, backoff=backoff)
    if tunable:
        Qx = ca.diag(prob.weight("qx", w["Qx"]))
        Qu = ca.diag(prob.weight("qu", w["Qu"]))
        Qdu = ca.diag(prob.weight("qdu", w["Qdu"]))
    else:
        Qx, Qu, Qdu = (ca.diag(ca.DM(w[k])) for k in ("Qx", "Qu", "Qdu"))
    prob.continuous_dynamics(dynamics, integrator="euler")

    def stage_cost(s: codegen.Stage) -> ca.SX:
        ex = s.p.xref - s.x_next
        eu = s.p.uref - s.u
        du = s.u - s.u_prev
        return ca.bilin(Qx, ex, ex) + ca.bilin(Qu, eu, eu) + ca.bilin(Qdu, du, du)

    prob.stage_cost(stage_cost)
    prob.input_bounds(U_MIN, U_MAX)
    prob.rate_limit([1, 2], RATE)
    prob.initial_guess([G, 0.0, 0.0])

    def braking(x: ca.SX, p: Any) -> ca.SX:
        # tilt against the horizontal velocity (the box clips the angles), hold altitude
        return ca.vertcat(G, 0.5 * x[4], -0.5 * x[3])

    prob.fallback_input(braking)
    prob.settings(initial_penalty=1e3, penalty_factor=4.0, tolerance=1e-4, constraint_tolerance=1e-3,
                  lbfgs_memory=10, direction="lbfgs", max_inner_iterations=500, time_budget_ms=40.0, **form)
    return prob


problem = make_problem()


def parameter(x0, xref=None, uprev=None, circles=(), segments=(), n_circles: int = 5,
              n_segments: int = 10, moving: bool = False) -> List[float]:
    """A flagship parameter vector, obstacle slots padded as docs/FLAGSHIP.md says.

    ``moving``: for the ``moving_circles=True`` build, circles are (cx, cy, r, vx, vy)."""
    xref = list(xref) if xref is not None else [0.0] * 8
    uprev = list(uprev) if uprev is not None else [G, 0.0, 0.0]
    p = list(map(float, x0)) + list(map(float, xref)) + [G, 0.0, 0.0] + list(map(float, uprev))
    circles = [list(map(float, c)) for c in circles]
    segments = [list(map(float, s)) for s in segments]
    width = 5 if moving else 3
    for i, c in enumerate(circles):
        if len(c) != width:
            raise ValueError(f"circles[{i}]: expected {width} numbers, got {len(c)}")
    circles += [[0.0] * width] * (n_circles - len(circles))
    segments += [[1000.0, 1000.0, 1000.001, 1000.0]] * (n_segments - len(segments))
    for c in circles:
        p += c
    for s in segments:
        p += s
    return p


def instances() -> List[List[float]]:
    """Fixed flagship instances for the self-test: obstacles in front of the UAV."""
    hover = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    goal = [6.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    return [
        parameter(hover, goal),
        parameter(hover, goal, circles=[[1.5, 0.1, 0.7]]),
        parameter(hover, goal, segments=[[1.5, -1.5, 1.5, -0.1]]),
        parameter([1.0, 0.5, 1.0, 1.0, 0.0, 0.0, 0.0, 0.05], goal,
                  circles=[[2.2, 0.4, 0.7], [2.5, -0.8, 0.6]], segments=[[3.0, -3.0, 3.0, -0.6], [3.0, 0.6, 3.0, 3.0]]),
    ]


def rollout(p: Sequence[float], z: Sequence[float]) -> np.ndarray:
    """States x_1 .. x_N (N x 8) of inputs z from p's x0, by numpy (forward Euler, as the model)."""
    p = np.asarray(p, float)
    z = np.asarray(z, float).reshape(-1, 3)
    x = p[0:8].copy()
    out = []
    for u in z:
        vx, vy, vz, phi, th = x[3], x[4], x[5], x[6], x[7]
        T = u[0]
        dx = np.array([vx, vy, vz,
                       np.cos(phi) * np.sin(th) * T - AX * vx,
                       -np.sin(phi) * T - AY * vy,
                       np.cos(phi) * np.cos(th) * T - G - AZ * vz,
                       (K_PHI * u[1] - phi) / TAU_PHI,
                       (K_THETA * u[2] - th) / TAU_THETA])
        x = x + 0.05 * dx
        out.append(x)
    return np.array(out)


def moving_centres(circle: Sequence[float], n: int = 40, ts: float = 0.05) -> np.ndarray:
    """Centres (n x 2) of a moving circle (cx, cy, r, vx, vy) at the times of x_1 .. x_n:
    (cx, cy) + (k + 1) Ts (vx, vy) for stage k (numpy)."""
    c = np.asarray(circle, float)
    t = ts * np.arange(1, n + 1)
    return c[None, 0:2] + t[:, None] * c[None, 3:5]


def violations(p: Sequence[float], z: Sequence[float], n_circles: int = 5, n_segments: int = 10,
               moving: bool = False) -> Dict[str, float]:
    """The plan's constraint violations computed from the inputs alone, outside the solver (numpy).

    Returns {"obstacles": metres (largest penetration into a circle's radius or a segment's
    grown rectangle), "rate": radians (largest |du| beyond the rate limit), "box": input units}.
    ``moving``: the ``moving_circles=True`` layout, each circle's centre moved to its predicted
    position at every stage.
    """
    p = np.asarray(p, float)
    zz = np.asarray(z, float).reshape(-1, 3)
    xs = rollout(p, z)
    pos = xs[:, :2]
    obst = 0.0
    c0 = 22
    width = 5 if moving else 3
    for c in p[c0:c0 + width * n_circles].reshape(-1, width):
        if c[2] <= 0:
            continue
        centre = moving_centres(c, len(pos)) if moving else c[None, 0:2]
        d = np.hypot(pos[:, 0] - centre[:, 0], pos[:, 1] - centre[:, 1])
        obst = max(obst, float(np.max(c[2] - d)))
    s0 = c0 + width * n_circles
    for sg in p[s0:s0 + 4 * n_segments].reshape(-1, 4):
        a1, a2 = sg[:2], sg[2:]
        L = float(np.hypot(*(a2 - a1)))
        t = (a2 - a1) / L if L > 1e-9 else np.array([1.0, 0.0])
        n = np.array([-t[1], t[0]])
        m = 0.5 * (a1 + a2)
        a = (pos - m) @ t
        b = (pos - m) @ n
        depth = np.minimum(np.minimum(L / 2 + SAFETY - a, L / 2 + SAFETY + a), np.minimum(SAFETY - b, SAFETY + b))
        obst = max(obst, float(np.max(depth)))
    uprev = p[19:22]
    du = np.diff(np.vstack([uprev, zz]), axis=0)[:, 1:]
    rate = float(np.max(np.abs(du) - RATE))
    box = float(np.max(np.maximum(zz - np.array(U_MAX), np.array(U_MIN) - zz)))
    return {"obstacles": max(obst, 0.0), "rate": max(rate, 0.0), "box": max(box, 0.0)}
