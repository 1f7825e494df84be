"""Controllers of the navigation loop: the NMPC and two artificial-potential-field methods.

* `NmpcController` wraps a generated solver (the flagship ``uav_nav``, its moving-obstacle build
  ``uav_nav_moving`` or, for the APFs, the tracking-only ``uav_track``). It packs the parameter
  vector by the blocks of the solver's manifest (circles with their velocities when the block
  has 5 numbers per slot), warm-starts each solve with the previous solution shifted by one stage, and keeps
  uprev = the input applied last.
* `ApfController` shapes the position reference given to a tracking NMPC with a potential field,
  in a baseline and an enhanced variant (see its docstring for the exact formulas).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .model import NU, NX, U_HOVER
from .perception import Obstacles, ParameterLayout, select_obstacles
from .scene import closest_point_on_segments



@dataclass
class ControlOutput:
    """What a controller decided at one step, with the solver's report."""

    u: np.ndarray
    reference: np.ndarray
    solve_time_ms: float = float("nan")
    exit_status: str = ""
    fpr: float = float("nan")
    f2_norm: float = float("nan")
    cost: float = float("nan")
    outer_iterations: int = 0
    inner_iterations: int = 0
    penalty: float = float("nan")
    group_norms: dict[str, float] = field(default_factory=dict)
    #: per constraint group, the plan's largest violation in the constraints' own units (metres, radians)
    group_violations: dict[str, float] = field(default_factory=dict)
    mode: str = "goal"
    circles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    segments: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))


class NmpcController:
    """Closed-loop wrapper of a generated MPC solver.

    Args:
        solver: an object of `codegen.load` (``manifest`` and ``solve(p, initial_guess)``).
        goal: goal position (x, y, z); xref is the goal with zero velocity and angles.
        uref: input reference, hover (9.81, 0, 0) by default.
        weights: values of the solver's runtime weight blocks (manifest kind "weight", e.g. "qx",
            "qu", "qdu" of a tunable build), by block name; blocks left out take their defaults.
        multipliers: warm start of the Lagrange multipliers of an augmented-Lagrangian build
            (manifest ny > 0): "solver" (the solver keeps its own from the last solve), "shift"
            (the last multipliers shifted by one stage, like the inputs) or "zero" (every solve
            starts from y = 0). Ignored when the solver has no multipliers.
    """

    MULTIPLIER_MODES = ("solver", "shift", "zero")

    name = "nmpc"

    def __init__(self, solver: Any, goal: np.ndarray, uref: np.ndarray = U_HOVER,
                 weights: dict[str, Any] | None = None, multipliers: str = "solver") -> None:
        if multipliers not in self.MULTIPLIER_MODES:
            raise ValueError(f"multipliers: expected one of {', '.join(self.MULTIPLIER_MODES)}, got {multipliers!r}")
        self.solver = solver
        man = solver.manifest
        self.multipliers = multipliers
        self.ny = int(man.get("ny", 0) or 0)
        self.nh_stage = int(man.get("nh_stage", 0) or 0)
        self.layout = ParameterLayout.from_manifest(man)
        self.weight_defaults = {b["name"]: np.asarray(b["default"], dtype=float).reshape(-1)
                                for b in man["parameters"] if b.get("kind") == "weight"}
        self.weights: dict[str, np.ndarray] = {}
        self.set_weights(**(weights or {}))
        self.nu = int(man.get("nu", NU))
        self.N = int(man["N"])
        self.nz = int(man.get("nz", self.N * self.nu))
        if self.nu != NU or int(man.get("nx", NX)) != NX:
            raise ValueError(f"the solver has nx={man.get('nx')}, nu={self.nu}; the UAV model needs nx={NX}, nu={NU}")
        #: circles of 5 numbers (cx, cy, r, vx, vy): the build predicts moving circles
        self.circle_width = self.layout.item("circles", 3)
        if self.circle_width not in (3, 5):
            raise ValueError(f"the solver's circles block has {self.circle_width} numbers per slot; "
                             "expected 3 (cx, cy, r) or 5 (cx, cy, r, vx, vy)")
        self.moving = self.circle_width == 5
        self.n_circles = self.layout.count("circles", self.circle_width)
        self.n_segments = self.layout.count("segments", 4)
        self.goal = np.asarray(goal, dtype=float).reshape(3)
        self.uref = np.asarray(uref, dtype=float).reshape(NU)
        self.reset()

    def set_weights(self, **blocks: Any) -> None:
        """Set runtime weight blocks (full vectors); the others keep their manifest defaults.

        Raises ValueError for a block the solver does not have as a weight, or a wrong length.
        """
        new = {k: v.copy() for k, v in self.weight_defaults.items()}
        new.update(self.weights)
        for name, value in blocks.items():
            if name not in self.weight_defaults:
                known = ", ".join(self.weight_defaults) or "none"
                raise ValueError(f"the solver has no runtime weight block {name!r} (weight blocks: {known})")
            v = np.asarray(value, dtype=float).reshape(-1)
            if v.size != self.weight_defaults[name].size:
                raise ValueError(f"weight block {name!r} needs {self.weight_defaults[name].size} numbers, got {v.size}")
            new[name] = v.copy()
        self.weights = new

    def reset(self, u_prev: np.ndarray = U_HOVER) -> None:
        """Forget the warm start; the next solve starts from u_prev on every stage."""
        self.u_prev = np.asarray(u_prev, dtype=float).reshape(NU).copy()
        self.guess = np.tile(self.u_prev, self.N)
        self.y_guess = np.zeros(self.ny)

    def goal_reference(self) -> np.ndarray:
        """xref: the goal position with zero velocity and angles."""
        return np.concatenate([self.goal, np.zeros(NX - 3)])

    def solve(self, x_est: np.ndarray, xref: np.ndarray, obstacles: Obstacles | None) -> ControlOutput:
        """One solve from state x_est towards xref, avoiding `obstacles` (selected and packed)."""
        x_est = np.asarray(x_est, dtype=float).reshape(NX)
        if obstacles is None:
            obstacles = Obstacles()
        circ, seg = select_obstacles(x_est[:2], obstacles, self.n_circles, self.n_segments, moving=self.moving,
                                     horizon_s=self.N * float(self.solver.manifest.get("Ts", 0.05)))
        p = self.layout.pack(x0=x_est, xref=xref, uref=self.uref, uprev=self.u_prev,
                             circles=circ, segments=seg, **self.weights)
        if self.ny and self.multipliers != "solver":
            res = self.solver.solve(p, initial_guess=self.guess, initial_lagrange_multipliers=self.y_guess)
            y = getattr(res, "lagrange_multipliers", None)
            y = np.asarray([] if y is None else y, dtype=float).reshape(-1)
            if self.multipliers == "shift" and y.size == self.ny and np.all(np.isfinite(y)) and self.nh_stage:
                self.y_guess = np.concatenate([y[self.nh_stage:], y[-self.nh_stage:]])
        else:
            res = self.solver.solve(p, initial_guess=self.guess)
        z = np.asarray(res.solution, dtype=float).reshape(-1)
        if z.size != self.nz or not np.all(np.isfinite(z)):
            # keep flying the previous plan: shifted warm start
            z = self.guess.copy()
        u0 = z[:self.nu].copy()
        self.guess = np.concatenate([z[self.nu:], z[-self.nu:]])
        self.u_prev = u0
        return ControlOutput(
            u=u0, reference=np.asarray(xref[:3], dtype=float).copy(),
            solve_time_ms=float(res.solve_time_ms), exit_status=str(res.exit_status),
            fpr=float(res.last_problem_norm_fpr), f2_norm=float(res.f2_norm), cost=float(res.cost),
            outer_iterations=int(res.num_outer_iterations), inner_iterations=int(res.num_inner_iterations),
            penalty=float(getattr(res, "penalty", float("nan"))),
            group_norms={str(k): float(v) for k, v in (getattr(res, "group_norms", None) or {}).items()},
            group_violations={str(k): float(v) for k, v in (getattr(res, "group_violations", None) or {}).items()},
            circles=circ, segments=seg)

    def compute(self, x_est: np.ndarray, obstacles: Obstacles) -> ControlOutput:
        """Input to apply now: the first stage of the NMPC solution."""
        return self.solve(x_est, self.goal_reference(), obstacles)


@dataclass(frozen=True)
class ApfGains:
    """Gains of the potential fields (the values the paper reports).

    L_a: attractive gain; L_r: repulsive gains of the (baseline, enhanced) method; L_offset: offset
    in the repulsive denominator; L_s: longest reference step (m); r_F: influence distance (m);
    r_s: safety distance (m); F_max: saturation of the repulsive force; dF_max: largest change of
    the repulsive force per control step; swirl: weight of the tangential part of the enhanced
    method's repulsion (1: at 45 degrees to the radial direction).
    """

    L_a: float = 1.0
    L_r: tuple[float, float] = (0.08, 0.16)
    L_offset: float = 0.04
    L_s: float = 1.5
    r_F: float = 0.75
    r_s: float = 0.4
    F_max: float = 6.0
    dF_max: float = 0.5
    swirl: float = 1.0


class ApfController:
    """Artificial potential field shaping the reference of a tracking NMPC.

    With p the estimated (x, y) position, g the goal, and o_i the nearest point of each perceived
    obstacle i (on a circle's real surface, or on a segment), rho_i = ||p - o_i||,
    e_i = (p - o_i) / rho_i:

    * attraction:  F_a = L_a (g - p), scaled down to norm L_s when longer;
    * repulsion:   F_r = sum over rho_i < r_F of
      L_r (1 / max(rho_i - r_s + L_offset, eps) - 1 / (r_F - r_s + L_offset)) e_i,
      with eps = 1e-3; the force grows steeply as the UAV nears the safety distance r_s and
      vanishes at r_F.

    Baseline (the paper's eq. 14, classical reference shaping): L_r = L_r[0] and
    p_ref = p + F_a + F_r.

    Enhanced (eq. 15 with Algorithm 1): L_r = L_r[1], and each obstacle's repulsion gets a
    tangential part that steers round the obstacle on the goal's side, e_i <- e_i + swirl s_i t_i
    with t_i = e_i turned by +90 degrees and s_i = sign(t_i . (g - p)) (swirl = 1: 45 degrees);
    this is what lets the field leave the local minima in front of walls. Then
      1. saturation: F_r <- F_r * min(1, F_max / ||F_r||);
      2. rate limit: F_r <- F_r_prev + D * min(1, dF_max / ||D||), D = F_r - F_r_prev;
      3. normalisation: F = F_a + F_r, F <- F * min(1, L_s / ||F||);
      p_ref = p + F.

    In both, the reference handed to the tracking NMPC is x_ref = (p_ref, z_goal, 0, ..., 0); the
    NMPC itself has no obstacle constraints (Nc = Nr = 0).
    """

    def __init__(self, tracker: NmpcController, goal: np.ndarray, method: str = "enhanced",
                 gains: ApfGains | None = None) -> None:
        if method not in ("baseline", "enhanced"):
            raise ValueError(f"unknown APF method {method!r}; expected 'baseline' or 'enhanced'")
        self.tracker = tracker
        self.goal = np.asarray(goal, dtype=float).reshape(3)
        self.method = method
        self.name = f"apf-{method}"
        self.gains = gains or ApfGains()
        self.reset()

    def reset(self) -> None:
        """Forget the filter state and the tracker's warm start."""
        self.F_r_prev = np.zeros(2)
        self.tracker.reset()

    def obstacle_points(self, p: np.ndarray, obstacles: Obstacles) -> np.ndarray:
        """Nearest point (k, 2) of every perceived obstacle to p."""
        pts = []
        if len(obstacles.circles):
            c = obstacles.circles[:, :2]
            d = p[None, :] - c
            n = np.maximum(np.linalg.norm(d, axis=1), 1e-9)
            pts.append(c + d / n[:, None] * obstacles.circles[:, 2:3])
        if len(obstacles.segments):
            pts.append(closest_point_on_segments(p, obstacles.segments))
        return np.vstack(pts) if pts else np.zeros((0, 2))

    def repulsive_force(self, p: np.ndarray, obstacles: Obstacles) -> np.ndarray:
        """Raw repulsive force F_r at p (before saturation and rate limit)."""
        g = self.gains
        L_r = g.L_r[0] if self.method == "baseline" else g.L_r[1]
        pts = self.obstacle_points(p, obstacles)
        if not len(pts):
            return np.zeros(2)
        d = p[None, :] - pts
        rho = np.linalg.norm(d, axis=1)
        near = rho < g.r_F
        if not near.any():
            return np.zeros(2)
        rho_n = np.maximum(rho[near], 1e-9)
        e = d[near] / rho_n[:, None]
        mag = L_r * (1.0 / np.maximum(rho_n - g.r_s + g.L_offset, 1e-3) - 1.0 / (g.r_F - g.r_s + g.L_offset))
        direction = e
        if self.method == "enhanced" and g.swirl > 0:
            tang = np.column_stack([-e[:, 1], e[:, 0]])  # e turned +90 degrees
            to_goal = self.goal[:2] - p
            side = np.where(tang @ to_goal >= 0.0, 1.0, -1.0)
            direction = e + g.swirl * side[:, None] * tang
        return (mag[:, None] * direction).sum(axis=0)

    def reference(self, position: np.ndarray, obstacles: Obstacles) -> np.ndarray:
        """Shaped position reference (x, y, z) for the tracking NMPC; updates the filter state."""
        g = self.gains
        p = np.asarray(position, dtype=float)[:2]
        F_a = g.L_a * (self.goal[:2] - p)
        na = np.linalg.norm(F_a)
        if na > g.L_s:
            F_a *= g.L_s / na
        F_r = self.repulsive_force(p, obstacles)
        if self.method == "enhanced":
            nr = np.linalg.norm(F_r)
            if nr > g.F_max:
                F_r *= g.F_max / nr
            D = F_r - self.F_r_prev
            nd = np.linalg.norm(D)
            if nd > g.dF_max:
                F_r = self.F_r_prev + D * (g.dF_max / nd)
            self.F_r_prev = F_r.copy()
            F = F_a + F_r
            nf = np.linalg.norm(F)
            if nf > g.L_s:
                F *= g.L_s / nf
        else:
            F = F_a + F_r
        return np.array([p[0] + F[0], p[1] + F[1], self.goal[2]])

    def compute(self, x_est: np.ndarray, obstacles: Obstacles) -> ControlOutput:
        """Input to apply now: the tracking NMPC's first stage towards the shaped reference."""
        ref = self.reference(np.asarray(x_est)[:2], obstacles)
        xref = np.concatenate([ref, np.zeros(NX - 3)])
        return self.tracker.solve(x_est, xref, None)
