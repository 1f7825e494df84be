"""Stall detection and escape around the reactive NMPC.

A reactive NMPC with a 2 s horizon can come to rest in front of a wall square across its path:
every plan that goes round the wall is longer than the horizon can see, so the optimum is to wait
at the safety distance. `EscapeSupervisor` watches the distance to the goal; when it has not
improved by `EscapeConfig.stall_progress_m` for `EscapeConfig.stall_time_s` while the UAV is not at
the goal, it plans a path over the obstacles seen so far (`ObstacleMemory`, everything the NMPC was
given within the selection radius) with A* on a grid (`plan_path`): cells closer than the safety
distance to an obstacle are blocked, cells closer than safety distance + margin cost extra. The
NMPC then tracks an intermediate set-point, the farthest point of that path in line of sight
(with the grown obstacles) and at most `lookahead_m` along it, re-planned every
`replan_period_s`. As soon as the goal itself is in line of sight, the supervisor returns to the
goal. The NMPC keeps its obstacle constraints throughout; the set-point only replaces xref.

Events (``events``: dicts with ``t``, ``kind`` = "stall" | "escape_start" | "escape_end" |
"escape_failed", ``position`` and, for starts, ``waypoint``) are counted in the run summary.
"""
from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .controllers import ControlOutput, NmpcController
from .model import NX, TS
from .perception import SELECTION_RADIUS, Obstacles
from .scene import SAFETY_DISTANCE, point_segment_distance


@dataclass(frozen=True)
class EscapeConfig:
    """Settings of the stall detector and the escape planner (metres, seconds).

    stall_time_s, stall_progress_m: a stall is no improvement of the distance to the goal by
        stall_progress_m during stall_time_s, farther than at_goal_m from the goal.
    safety_m: blocked distance around an obstacle (the NMPC's safety distance).
    margin_m: extra clearance the planned path prefers (soft) and line-of-sight checks demand
        (half of it).
    resolution_m: grid cell size of the planner.
    lookahead_m: farthest the set-point is taken along the path.
    replan_period_s: re-planning period while escaping.
    max_escape_s: an escape longer than this is abandoned (back to the goal).
    memory_radius_m: obstacles are remembered when they come within this distance.
    """

    stall_time_s: float = 2.0
    stall_progress_m: float = 0.05
    at_goal_m: float = 0.3
    safety_m: float = SAFETY_DISTANCE
    margin_m: float = 0.3
    resolution_m: float = 0.1
    lookahead_m: float = 2.5
    replan_period_s: float = 0.5
    max_escape_s: float = 20.0
    memory_radius_m: float = SELECTION_RADIUS


class ObstacleMemory:
    """Obstacles seen so far (circles with their real radius, segments), without duplicates."""

    def __init__(self, radius: float = SELECTION_RADIUS, decimals: int = 2) -> None:
        self.radius = radius
        self.decimals = decimals
        self._circles: dict[tuple, np.ndarray] = {}
        self._segments: dict[tuple, np.ndarray] = {}

    def clear(self) -> None:
        """Forget everything."""
        self._circles.clear()
        self._segments.clear()

    def add(self, position: np.ndarray, obstacles: Obstacles) -> None:
        """Remember the obstacles within `radius` of position (rounded keys remove repeats)."""
        p = np.asarray(position, dtype=float)[:2]
        for c in obstacles.circles:
            if np.linalg.norm(c[:2] - p) - c[2] <= self.radius:
                self._circles.setdefault(tuple(np.round(c, self.decimals)), c.copy())
        if len(obstacles.segments):
            d = point_segment_distance(p, obstacles.segments)[0]
            for s, ds in zip(obstacles.segments, d):
                if ds <= self.radius:
                    self._segments.setdefault(tuple(np.round(s, self.decimals)), s.copy())

    @property
    def circles(self) -> np.ndarray:
        return np.array(list(self._circles.values())).reshape(-1, 3)

    @property
    def segments(self) -> np.ndarray:
        return np.array(list(self._segments.values())).reshape(-1, 4)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Distance from each (x, y) point to the nearest remembered obstacle surface (inf: none)."""
        pts = np.atleast_2d(np.asarray(points, dtype=float))[:, :2]
        best = np.full(len(pts), np.inf)
        circ, segs = self.circles, self.segments
        if len(circ):
            d = np.linalg.norm(pts[:, None, :] - circ[None, :, :2], axis=2) - circ[None, :, 2]
            best = np.minimum(best, d.min(axis=1))
        if len(segs):
            best = np.minimum(best, point_segment_distance(pts, segs).min(axis=1))
        return best


def line_of_sight(memory: ObstacleMemory, a: np.ndarray, b: np.ndarray, clearance: float,
                  step: float = 0.05) -> bool:
    """True when every point of the segment a-b is at least `clearance` from the remembered obstacles.

    From a start already nearer than `clearance` (a UAV waiting at the safety distance), the line
    may keep the start's distance less 2 cm instead, so it can leave along or away from the obstacle.
    """
    a, b = np.asarray(a, dtype=float)[:2], np.asarray(b, dtype=float)[:2]
    n = max(2, int(math.ceil(np.linalg.norm(b - a) / step)) + 1)
    pts = a[None, :] + np.linspace(0.0, 1.0, n)[:, None] * (b - a)[None, :]
    d = memory.distance(pts)
    need = min(clearance, float(d[0]) - 0.02)
    return bool(np.all(d >= need))


def plan_path(memory: ObstacleMemory, start: np.ndarray, goal: np.ndarray, cfg: EscapeConfig,
              pad_m: float = 3.0) -> np.ndarray | None:
    """A* over an 8-connected grid from start to goal (x, y); returns the path (k, 2) or None.

    Cells nearer than cfg.safety_m to a remembered obstacle are blocked (except the start cell, so a
    UAV at the safety distance can leave), cells between safety_m and safety_m + margin_m cost up to
    10 times their length, rising towards the obstacle.
    """
    start, goal = np.asarray(start, dtype=float)[:2], np.asarray(goal, dtype=float)[:2]
    pts = [start, goal]
    if len(memory.circles):
        pts.append(memory.circles[:, :2])
    if len(memory.segments):
        pts += [memory.segments[:, :2], memory.segments[:, 2:]]
    allp = np.vstack([np.atleast_2d(p) for p in pts])
    lo = allp.min(axis=0) - pad_m
    hi = allp.max(axis=0) + pad_m
    h = cfg.resolution_m
    nx, ny = int(math.ceil((hi[0] - lo[0]) / h)) + 1, int(math.ceil((hi[1] - lo[1]) / h)) + 1
    xs, ys = lo[0] + h * np.arange(nx), lo[1] + h * np.arange(ny)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    dist = memory.distance(np.column_stack([gx.ravel(), gy.ravel()])).reshape(nx, ny)
    blocked = dist < cfg.safety_m
    soft = np.clip((cfg.safety_m + cfg.margin_m - dist) / max(cfg.margin_m, 1e-9), 0.0, 1.0)
    extra = 9.0 * soft  # cost multiplier 1 .. 10

    def cell(p: np.ndarray) -> tuple[int, int]:
        i = int(round((p[0] - lo[0]) / h))
        j = int(round((p[1] - lo[1]) / h))
        return min(max(i, 0), nx - 1), min(max(j, 0), ny - 1)

    s, g = cell(start), cell(goal)
    blocked[s] = False
    if blocked[g]:
        return None
    moves = [(di, dj, math.hypot(di, dj)) for di in (-1, 0, 1) for dj in (-1, 0, 1) if di or dj]
    best = {s: 0.0}
    parent: dict[tuple[int, int], tuple[int, int]] = {}
    heap = [(math.hypot(g[0] - s[0], g[1] - s[1]), 0.0, s)]
    while heap:
        _, cost, c = heapq.heappop(heap)
        if c == g:
            break
        if cost > best.get(c, math.inf):
            continue
        for di, dj, L in moves:
            n = (c[0] + di, c[1] + dj)
            if not (0 <= n[0] < nx and 0 <= n[1] < ny) or blocked[n]:
                continue
            nc = cost + L * (1.0 + 0.5 * (extra[c] + extra[n]))
            if nc < best.get(n, math.inf):
                best[n] = nc
                parent[n] = c
                heapq.heappush(heap, (nc + math.hypot(g[0] - n[0], g[1] - n[1]), nc, n))
    if g not in best:
        return None
    cells = [g]
    while cells[-1] != s:
        cells.append(parent[cells[-1]])
    cells.reverse()
    path = np.array([[xs[i], ys[j]] for i, j in cells])
    path[0], path[-1] = start, goal
    return path


def pick_waypoint(memory: ObstacleMemory, position: np.ndarray, path: np.ndarray, clearance: float,
                  lookahead: float) -> np.ndarray:
    """Farthest path point within `lookahead` (along the path) in line of sight from position."""
    p = np.asarray(position, dtype=float)[:2]
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    along = np.concatenate([[0.0], np.cumsum(seg)])
    # start from the path point nearest to the UAV
    k0 = int(np.argmin(np.linalg.norm(path - p[None, :], axis=1)))
    best = path[min(k0 + 1, len(path) - 1)]
    for k in range(k0 + 1, len(path)):
        if along[k] - along[k0] > lookahead:
            break
        if line_of_sight(memory, p, path[k], clearance):
            best = path[k]
    return best.copy()


class EscapeSupervisor:
    """Stall detection and escape around an `NmpcController` (see the module docstring).

    Attributes:
        target: the position (x, y, z) tracked now: the goal, or the escape set-point.
        mode: "goal" or "escape".
        events: the stall and escape events of the run so far.
    """

    def __init__(self, nmpc: NmpcController, goal: np.ndarray, config: EscapeConfig | None = None) -> None:
        self.nmpc = nmpc
        self.goal = np.asarray(goal, dtype=float).reshape(3)
        self.cfg = config or EscapeConfig()
        self.name = f"{nmpc.name}+escape"
        self.memory = ObstacleMemory(self.cfg.memory_radius_m)
        self.reset()

    def reset(self) -> None:
        """Forget the run: memory, events, mode, and the NMPC's warm start."""
        self.nmpc.reset()
        self.memory.clear()
        self.k = 0
        self.mode = "goal"
        self.target = self.goal.copy()
        self.events: list[dict[str, Any]] = []
        self.path: np.ndarray | None = None
        self.paths: list[np.ndarray] = []  # every plan made, for the figures
        self._best = math.inf
        self._best_t = 0.0
        self._escape_t0 = 0.0
        self._plan_t = -math.inf

    def _event(self, t: float, kind: str, position: np.ndarray, **extra: Any) -> None:
        e = {"t": round(t, 10), "kind": kind, "position": [float(v) for v in position[:2]]}
        e.update({k: ([float(x) for x in v] if isinstance(v, np.ndarray) else v) for k, v in extra.items()})
        self.events.append(e)

    def _set_target(self, xy: np.ndarray) -> None:
        self.target = np.array([xy[0], xy[1], self.goal[2]])

    def _back_to_goal(self, t: float, p: np.ndarray, kind: str = "escape_end") -> None:
        self._event(t, kind, p)
        self.mode = "goal"
        self.target = self.goal.copy()
        self._best = float(np.linalg.norm(p - self.goal))
        self._best_t = t
        self.path = None

    def _plan(self, t: float, p: np.ndarray) -> bool:
        path = plan_path(self.memory, p[:2], self.goal[:2], self.cfg)
        self._plan_t = t
        if path is None:
            return False
        self.path = path
        self.paths.append(path)
        wp = pick_waypoint(self.memory, p[:2], path, self.cfg.safety_m + 0.5 * self.cfg.margin_m,
                           self.cfg.lookahead_m)
        self._set_target(wp)
        return True

    def compute(self, x_est: np.ndarray, obstacles: Obstacles) -> ControlOutput:
        """Input to apply now; tracks the goal or, after a stall, the escape set-point."""
        cfg = self.cfg
        t = self.k * TS
        self.k += 1
        x_est = np.asarray(x_est, dtype=float).reshape(NX)
        p = x_est[:3]
        self.memory.add(p[:2], obstacles)
        dist = float(np.linalg.norm(p - self.goal))
        if self.mode == "goal":
            if dist < self._best - cfg.stall_progress_m:
                self._best, self._best_t = dist, t
            elif t - self._best_t >= cfg.stall_time_s and dist > cfg.at_goal_m:
                self._event(t, "stall", p)
                if self._plan(t, p):
                    self.mode = "escape"
                    self._escape_t0 = t
                    self._event(t, "escape_start", p, waypoint=self.target[:2].copy())
                else:
                    self._best, self._best_t = dist, t  # nothing to do; look again later
        elif self.mode == "escape":
            clear = cfg.safety_m + 0.5 * cfg.margin_m
            if line_of_sight(self.memory, p[:2], self.goal[:2], clear):
                self._back_to_goal(t, p)
            elif t - self._escape_t0 > cfg.max_escape_s:
                self._back_to_goal(t, p, "escape_failed")
            elif t - self._plan_t >= cfg.replan_period_s - 1e-9:
                if not self._plan(t, p):
                    self._back_to_goal(t, p, "escape_failed")
        xref = np.concatenate([self.target, np.zeros(NX - 3)])
        out = self.nmpc.solve(x_est, xref, obstacles)
        out.mode = self.mode
        return out
