"""A coarse global guide for the reactive NMPC: a map of what has been seen and a shortest path over it.

The flagship NMPC is reactive: it sees the obstacles within 3 m and plans 2 s ahead, so a pocket
(a U-shaped wall across the straight line, walls of a cluttered field that close up) traps it at
the safety distance. `GuideSupervisor` gives it a memory and a route:

1. `ObstacleMap`: the circles and segments the perception reported within `GuideConfig.map_radius_m`
   of the UAV, accumulated over the run. A segment is added only where it is not already covered
   (its uncovered runs, sampled every `merge_m`, become new segments), a circle only when no mapped
   circle has nearly its centre and radius, so repeated LiDAR scans of the same wall do not grow the
   map. Circles reported with a velocity (moving obstacles) are not mapped. At most `max_circles`
   and `max_segments`; beyond that the farthest from the UAV are forgotten.
2. `plan_guide`: A* over an 8-connected grid (`resolution_m`) in a window around the UAV and the
   goal. The margins are the NMPC's: a circle is grown by the safety distance plus the back-off
   (`clearance_m` = 0.4 + 0.03 m), a segment by the same distance into the rectangle the flagship's
   segment constraint keeps the UAV out of (the capsule build's region lies inside it). A cell is
   blocked when it is nearer than `clearance_m` plus half a cell diagonal, so every straight piece
   between two free neighbouring cells clears by `clearance_m` (the distance is 1-Lipschitz);
   cells within `soft_m` beyond that cost up to 1 + `soft_weight` times their length, so the path
   keeps off the margins where it can. The grid path is then shortened by taking, from each vertex,
   the farthest later vertex whose straight piece clears every mapped obstacle by `clearance_m`
   (an exact test: `piece_clearance`). Why a grid and not a visibility graph: the map is a changing
   union of hundreds of overlapping LiDAR segments and circles; a grid's cost does not grow with
   their overlaps, the narrow passages are handled by the same distance test as the margins, and
   the window bounds the work per plan (`max_cells`). A visibility graph would give exact shortest
   paths, but its tangent graph over grown rectangles and circles grows with the square of the
   map's size and must be rebuilt as the map grows.
3. The carrot: when the goal is in line of sight (every point of the straight line to it clears the
   map by `clearance_m`), the NMPC tracks the goal itself, as the reactive NMPC does. Otherwise it
   tracks a point in the direction of the farthest point of the path in line of sight, at the
   distance that is left along the path (at most `carrot_m`), so it flies as fast as towards the
   goal. Only xref changes: the solver, its problem and its obstacle constraints stay as they are.
4. Replanning: when the map changes and the path no longer clears it, when the UAV is more than
   `off_path_m` from the path, and when the UAV stalls (the length left along the path has not
   shrunk by `stall_progress_m` in `stall_time_s`). When no path exists, the stall escape
   (`sim.supervisor.EscapeSupervisor`) flies instead, and the guide plans again when the map
   changes or every `retry_period_s`.

The time of every plan is kept (`plan_times_ms`): the run summary reports their median and maximum
next to the solver's.
"""
from __future__ import annotations

import heapq
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from .controllers import ControlOutput, NmpcController
from .model import NX, TS
from .perception import Obstacles
from .scene import SAFETY_DISTANCE, point_segment_distance
from .supervisor import EscapeSupervisor

#: the default formulation's back-off (examples/uav_nav.py, obstacle_backoff)
BACKOFF = 0.03


@dataclass(frozen=True)
class GuideConfig:
    """Settings of the map, the planner and the carrot (metres, seconds).

    clearance_m: how far the path keeps from every mapped obstacle (safety distance + back-off).
    soft_m, soft_weight: the band beyond the clearance where a cell costs up to 1 + soft_weight times
        its length.
    resolution_m: grid cell size.
    pad_m: the grid window reaches this far beyond the UAV and the goal.
    max_cells: the window's cell count is kept below this by a coarser cell when needed.
    map_radius_m: obstacles are mapped when they come within this distance of the UAV.
    merge_m: a reported segment point within this distance of a mapped segment is already mapped
        (three times the LiDAR's range noise);
        a circle whose centre and radius are within 2 merge_m of a mapped one is the same.
    max_circles, max_segments: size bound of the map.
    still_speed_mps: circles reported faster than this are moving and not mapped.
    carrot_m: longest distance of the tracked point from the UAV.
    off_path_m: a UAV this far from the path gets a new plan.
    stall_time_s, stall_progress_m: a stall is no shortening of the length left along the path by
        stall_progress_m during stall_time_s; it gets a new plan.
    retry_period_s: while no path exists, a plan is tried again this often (and on a map change).
    lead_s: a plan starts where the UAV will be after this long at its present velocity (when the
        straight way there is clear), so that a new plan does not turn it back for a path round the
        other side of an obstacle that costs about the same.
    """

    clearance_m: float = SAFETY_DISTANCE + BACKOFF
    soft_m: float = 0.2
    soft_weight: float = 1.0
    resolution_m: float = 0.1
    pad_m: float = 3.0
    max_cells: int = 60_000
    map_radius_m: float = 8.0
    merge_m: float = 0.03
    max_circles: int = 100
    max_segments: int = 400
    still_speed_mps: float = 0.1
    carrot_m: float = 4.0
    off_path_m: float = 1.0
    stall_time_s: float = 2.0
    stall_progress_m: float = 0.05
    retry_period_s: float = 1.0
    lead_s: float = 0.5


def _frames(segments: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per segment: its middle (m, 2), unit direction t (m, 2), normal n (m, 2) and length L (m,)
    (a zero-length segment gets t = (1, 0))."""
    d = segments[:, 2:4] - segments[:, 0:2]
    L = np.linalg.norm(d, axis=1)
    t = np.where(L[:, None] > 1e-9, d / np.maximum(L, 1e-9)[:, None], np.array([1.0, 0.0]))
    n = np.column_stack([-t[:, 1], t[:, 0]])
    return 0.5 * (segments[:, 0:2] + segments[:, 2:4]), t, n, L


def rectangle_distance(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """(k, m): for k points and m segments, max(|u| - L/2, |v|) with (u, v) the point in the
    segment's frame (origin at its middle, u along it, L its length). A point lies outside the
    segment's rectangle grown by c exactly when this is at least c."""
    pts = np.atleast_2d(np.asarray(points, dtype=float))[:, :2]
    m, t, n, L = _frames(np.asarray(segments, dtype=float).reshape(-1, 4))
    u = np.abs(pts @ t.T - np.sum(m * t, axis=1)[None, :])
    v = np.abs(pts @ n.T - np.sum(m * n, axis=1)[None, :])
    return np.maximum(u - 0.5 * L[None, :], v)


class ObstacleMap:
    """Circles (cx, cy, r_real) and segments seen so far, without repeats, bounded in size."""

    def __init__(self, config: GuideConfig | None = None) -> None:
        self.cfg = config or GuideConfig()
        self.circles = np.zeros((0, 3))
        self.segments = np.zeros((0, 4))

    def clear(self) -> None:
        """Forget everything."""
        self.circles = np.zeros((0, 3))
        self.segments = np.zeros((0, 4))

    def _new_circles(self, p: np.ndarray, circles: np.ndarray, velocities: np.ndarray | None) -> np.ndarray:
        cfg = self.cfg
        keep = np.linalg.norm(circles[:, :2] - p, axis=1) - circles[:, 2] <= cfg.map_radius_m
        if velocities is not None and len(velocities):
            keep &= np.linalg.norm(velocities, axis=1) <= cfg.still_speed_mps
        new = []
        for c in circles[keep]:
            known = np.vstack([self.circles] + new) if new else self.circles
            if len(known):
                same = (np.linalg.norm(known[:, :2] - c[:2], axis=1) <= 2 * cfg.merge_m) & \
                       (np.abs(known[:, 2] - c[2]) <= 2 * cfg.merge_m)
                if same.any():
                    continue
            new.append(c[None, :])
        return np.vstack(new) if new else np.zeros((0, 3))

    def _uncovered(self, seg: np.ndarray, known: np.ndarray) -> list[np.ndarray]:
        """The pieces of `seg` not within merge_m of a known segment (each reaching the covered
        samples on both sides, so that the union still covers `seg`)."""
        a, b = seg[:2], seg[2:]
        n = max(1, int(math.ceil(np.linalg.norm(b - a) / self.cfg.merge_m))) + 1
        s = a[None, :] + np.linspace(0.0, 1.0, n)[:, None] * (b - a)[None, :]
        if not len(known):
            return [seg.copy()]
        free = point_segment_distance(s, known).min(axis=1) > self.cfg.merge_m
        out, k = [], 0
        while k < n:
            if not free[k]:
                k += 1
                continue
            j = k
            while j + 1 < n and free[j + 1]:
                j += 1
            lo, hi = max(k - 1, 0), min(j + 1, n - 1)
            out.append(np.concatenate([s[lo], s[hi]]))
            k = j + 1
        return out

    def add(self, position: np.ndarray, obstacles: Obstacles) -> bool:
        """Map what is reported within map_radius_m of position; True when the map changed."""
        p = np.asarray(position, dtype=float)[:2]
        changed = False
        if len(obstacles.circles):
            new = self._new_circles(p, obstacles.circles, obstacles.velocities)
            if len(new):
                self.circles = np.vstack([self.circles, new])
                changed = True
        if len(obstacles.segments):
            near = point_segment_distance(p, obstacles.segments)[0] <= self.cfg.map_radius_m
            pieces: list[np.ndarray] = []
            for seg in obstacles.segments[near]:
                known = np.vstack([self.segments] + [q[None, :] for q in pieces]) if pieces else self.segments
                pieces += self._uncovered(seg, known)
            if pieces:
                self.segments = np.vstack([self.segments, np.array(pieces)])
                changed = True
        if changed:
            self._bound(p)
        return changed

    def _bound(self, p: np.ndarray) -> None:
        cfg = self.cfg
        if len(self.circles) > cfg.max_circles:
            d = np.linalg.norm(self.circles[:, :2] - p, axis=1) - self.circles[:, 2]
            self.circles = self.circles[np.sort(np.argsort(d, kind="stable")[:cfg.max_circles])]
        if len(self.segments) > cfg.max_segments:
            d = point_segment_distance(p, self.segments)[0]
            self.segments = self.segments[np.sort(np.argsort(d, kind="stable")[:cfg.max_segments])]

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Per point, the smallest margin distance to the map: to a circle's real surface, and the
        rectangle distance (`rectangle_distance`) to a segment; inf for an empty map."""
        pts = np.atleast_2d(np.asarray(points, dtype=float))[:, :2]
        best = np.full(len(pts), np.inf)
        for k in range(0, len(pts), 4096):  # chunks bound the (points x obstacles) arrays
            q = pts[k:k + 4096]
            if len(self.circles):
                d = np.linalg.norm(q[:, None, :] - self.circles[None, :, :2], axis=2) - self.circles[None, :, 2]
                best[k:k + 4096] = np.minimum(best[k:k + 4096], d.min(axis=1))
            if len(self.segments):
                best[k:k + 4096] = np.minimum(best[k:k + 4096], rectangle_distance(q, self.segments).min(axis=1))
        return best

    def piece_clearance(self, a: np.ndarray, b: np.ndarray, clearance: float) -> np.ndarray:
        """For pieces a[i] -> b[i] ((k, 2) each): True where every point of the straight piece is at
        least `clearance` from every mapped obstacle (exact: distance of a segment to a circle's
        centre; clipping of the piece against each grown rectangle)."""
        a = np.atleast_2d(np.asarray(a, dtype=float))[:, :2]
        b = np.atleast_2d(np.asarray(b, dtype=float))[:, :2]
        a, b = np.broadcast_arrays(a, b)
        ok = np.ones(len(a), dtype=bool)
        if len(self.circles):
            c = self.circles[None, :, :2]
            ab = (b - a)[:, None, :]
            den = np.maximum(np.sum(ab * ab, axis=2), 1e-18)
            s = np.clip(np.sum((c - a[:, None, :]) * ab, axis=2) / den, 0.0, 1.0)
            d = np.linalg.norm(a[:, None, :] + s[..., None] * ab - c, axis=2) - self.circles[None, :, 2]
            ok &= np.all(d >= clearance, axis=1)
        if len(self.segments):
            m, t, n, L = _frames(self.segments)

            def frame(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
                return p @ t.T - np.sum(m * t, axis=1)[None, :], p @ n.T - np.sum(m * n, axis=1)[None, :]

            ua, va = frame(a)
            ub, vb = frame(b)
            hu, hv = (0.5 * L + clearance)[None, :], np.full((1, len(L)), clearance)
            # Liang-Barsky: the parameter interval of the piece inside the open rectangle |u| < hu, |v| < hv
            lo, hi = np.zeros_like(ua), np.ones_like(ua)
            for p0, dp, h in ((ua, ub - ua, hu), (va, vb - va, hv)):
                moving = np.abs(dp) > 1e-15
                with np.errstate(divide="ignore", invalid="ignore"):
                    s1 = np.where(moving, (-h - p0) / dp, -np.inf)
                    s2 = np.where(moving, (h - p0) / dp, np.inf)
                lo = np.maximum(lo, np.minimum(s1, s2))
                hi = np.minimum(hi, np.maximum(s1, s2))
                outside = ~moving & (np.abs(p0) >= h)
                hi = np.where(outside, -np.inf, hi)
            inside = hi - lo > 1e-12
            ok &= ~np.any(inside, axis=1)
        return ok


def _grid_window(start: np.ndarray, goal: np.ndarray, cfg: GuideConfig) -> tuple[np.ndarray, float, int, int]:
    lo = np.minimum(start, goal) - cfg.pad_m
    hi = np.maximum(start, goal) + cfg.pad_m
    h = cfg.resolution_m
    while True:
        nx, ny = int(math.ceil((hi[0] - lo[0]) / h)) + 1, int(math.ceil((hi[1] - lo[1]) / h)) + 1
        if nx * ny <= cfg.max_cells:
            return lo, h, nx, ny
        h *= 1.25


def _astar(free: np.ndarray, extra: np.ndarray, s: int, g: int, nx: int, ny: int) -> list[int] | None:
    """A* over the flattened (nx, ny) grid, 8-connected; a move costs its length times
    1 + (extra[from] + extra[to]) / 2. The grid's border cells must be blocked."""
    moves = [(di * ny + dj, math.hypot(di, dj)) for di in (-1, 0, 1) for dj in (-1, 0, 1) if di or dj]
    gi, gj = divmod(g, ny)
    ii, jj = np.divmod(np.arange(nx * ny), ny)
    dx, dy = np.abs(ii - gi), np.abs(jj - gj)
    heur = ((dx + dy) + (math.sqrt(2.0) - 2.0) * np.minimum(dx, dy)).tolist()  # octile distance to the goal

    best = [math.inf] * (nx * ny)
    best[s] = 0.0
    parent = [-1] * (nx * ny)
    heap = [(heur[s], 0.0, s)]
    freel, extral = free.tolist(), extra.tolist()
    while heap:
        _, cost, c = heapq.heappop(heap)
        if c == g:
            cells = [g]
            while cells[-1] != s:
                cells.append(parent[cells[-1]])
            return cells[::-1]
        if cost > best[c]:
            continue
        ec = extral[c]
        for off, L in moves:
            n = c + off
            if not freel[n]:
                continue
            nc = cost + L * (1.0 + 0.5 * (ec + extral[n]))
            if nc < best[n]:
                best[n] = nc
                parent[n] = c
                heapq.heappush(heap, (nc + heur[n], nc, n))
    return None


def shorten(world: ObstacleMap, path: np.ndarray, clearance: float) -> np.ndarray:
    """From each vertex, jump to the farthest later vertex whose straight piece clears the map by
    `clearance` (the next vertex when none does)."""
    out = [path[0]]
    i = 0
    while i < len(path) - 1:
        ok = world.piece_clearance(np.repeat(path[i][None, :], len(path) - i - 1, axis=0), path[i + 1:], clearance)
        j = i + 1 + (int(np.flatnonzero(ok)[-1]) if ok.any() else 0)
        out.append(path[j])
        i = j
    return np.array(out)


def plan_guide(world: ObstacleMap, start: np.ndarray, goal: np.ndarray, cfg: GuideConfig) -> np.ndarray | None:
    """The guide's path (k, 2) from near `start` to `goal` over the map, or None when there is none.

    The path starts at the free cell nearest to `start` (the start itself when it is free) and ends
    at the goal (at the free cell nearest to it when the goal is inside a margin); every piece
    clears the map by cfg.clearance_m (see the module docstring).
    """
    start, goal = np.asarray(start, dtype=float)[:2], np.asarray(goal, dtype=float)[:2]
    lo, h, nx, ny = _grid_window(start, goal, cfg)
    xs, ys = lo[0] + h * np.arange(nx), lo[1] + h * np.arange(ny)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    cells = np.column_stack([gx.ravel(), gy.ravel()])
    dist = world.distance(cells)
    need = cfg.clearance_m + h * math.sqrt(0.5)
    free = dist >= need
    border = np.zeros((nx, ny), dtype=bool)
    border[[0, -1], :] = True
    border[:, [0, -1]] = True
    free &= ~border.ravel()
    extra = cfg.soft_weight * np.clip((need + cfg.soft_m - dist) / max(cfg.soft_m, 1e-9), 0.0, 1.0)
    if not free.any():
        return None

    def nearest_free(p: np.ndarray) -> int:
        d = np.linalg.norm(cells - p[None, :], axis=1)
        d[~free] = np.inf
        return int(np.argmin(d))

    s, g = nearest_free(start), nearest_free(goal)
    if np.linalg.norm(cells[g] - goal) > 1.0:
        return None  # the goal is walled in
    order = _astar(free, extra, s, g, nx, ny)
    if order is None:
        return None
    path = cells[order]
    if world.piece_clearance(path[-1], goal, cfg.clearance_m)[0] and np.linalg.norm(path[-1] - goal) > 1e-12:
        path = np.vstack([path, goal[None, :]])
    if world.piece_clearance(start, path[0], cfg.clearance_m)[0]:
        path = np.vstack([start[None, :], path])
    return shorten(world, path, cfg.clearance_m)


def _densify(path: np.ndarray, step: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    """Points every `step` along the path (its vertices included) and their arc lengths."""
    pts, s = [path[0]], [0.0]
    for a, b in zip(path[:-1], path[1:]):
        L = float(np.linalg.norm(b - a))
        n = max(1, int(math.ceil(L / step)))
        for k in range(1, n + 1):
            pts.append(a + (b - a) * k / n)
            s.append(s[-1] + L / n)
    return np.array(pts), np.array(s)


class GuideSupervisor:
    """The NMPC guided along a shortest path over the map of what has been seen (module docstring).

    Attributes:
        target: the position (x, y, z) tracked now (the goal, the carrot, or the escape's set-point).
        mode: "guide" (goal or carrot of the guide), or the escape's "goal" / "escape" while no path exists.
        path: the current path (k, 2) or None; guide_paths: every path planned, for the figures.
        plan_times_ms: the wall time of every plan.
        events: stalls and fallbacks of the guide, with the escape's own events.
    """

    def __init__(self, nmpc: NmpcController, goal: np.ndarray, config: GuideConfig | None = None) -> None:
        self.nmpc = nmpc
        self.goal = np.asarray(goal, dtype=float).reshape(3)
        self.cfg = config or GuideConfig()
        self.name = f"{nmpc.name}+guide"
        self.map = ObstacleMap(self.cfg)
        self.escape = EscapeSupervisor(nmpc, goal)
        self.reset()

    @property
    def events(self) -> list[dict[str, Any]]:
        """The guide's events and the escape's, in time order."""
        return sorted(self._events + self.escape.events, key=lambda e: e["t"])

    def reset(self) -> None:
        """Forget the run: map, plans, events, and the NMPC's warm start."""
        self.escape.reset()
        self.map.clear()
        self.k = 0
        self.mode = "guide"
        self.target = self.goal.copy()
        self.path: np.ndarray | None = None
        self.guide_paths: list[np.ndarray] = []
        self.plan_times_ms: list[float] = []
        self._events: list[dict[str, Any]] = []
        self._dense: np.ndarray | None = None
        self._s: np.ndarray | None = None
        self._plan_t = -math.inf
        self._no_path = False
        self._best = math.inf
        self._best_t = 0.0

    def _event(self, t: float, kind: str, p: np.ndarray) -> None:
        self._events.append({"t": round(t, 10), "kind": kind, "position": [float(v) for v in p[:2]]})

    def _plan(self, t: float, p: np.ndarray, v: np.ndarray | None = None) -> None:
        t0 = time.perf_counter()
        start = p
        if v is not None:
            ahead = p + self.cfg.lead_s * np.asarray(v, dtype=float)[:2]
            if self.map.piece_clearance(p, ahead, self.cfg.clearance_m)[0]:
                start = ahead
        path = plan_guide(self.map, start, self.goal[:2], self.cfg)
        self.plan_times_ms.append(1e3 * (time.perf_counter() - t0))
        self._plan_t = t
        self._best, self._best_t = math.inf, t
        if path is None:
            if not self._no_path:
                self._event(t, "guide_no_path", p)
                # the escape watches for a stall from now on
                self.escape._best, self.escape._best_t = float(np.linalg.norm(p - self.goal[:2])), t
            self._no_path = True
            self.path = self._dense = self._s = None
            return
        if self._no_path:
            self._event(t, "guide_path_found", p)
            # the escape hands back: its next turn starts afresh
            self.escape.mode, self.escape.target, self.escape.path = "goal", self.goal.copy(), None
        self._no_path = False
        self.path = path
        self.guide_paths.append(path)
        self._dense, self._s = _densify(path)

    def _path_blocked(self, k0: int) -> bool:
        """True when a piece of the path ahead no longer clears the map."""
        path = self.path
        assert path is not None and self._dense is not None
        # vertices of the path from the one before the UAV's nearest point on
        v = np.linalg.norm(path[:, None, :] - self._dense[None, k0, :], axis=2)[:, 0]
        i0 = max(int(np.argmin(v)) - 1, 0)
        if i0 >= len(path) - 1:
            return False
        return not bool(np.all(self.map.piece_clearance(path[i0:-1], path[i0 + 1:], self.cfg.clearance_m)))

    def _carrot(self, p: np.ndarray, clear: float) -> np.ndarray:
        dense, s = self._dense, self._s
        assert dense is not None and s is not None
        k0 = int(np.argmin(np.linalg.norm(dense - p[None, :], axis=1)))
        ahead = dense[k0 + 1:] if k0 + 1 < len(dense) else dense[-1:]
        vis = self.map.piece_clearance(np.repeat(p[None, :], len(ahead), axis=0), ahead, clear)
        k = 0
        while k + 1 < len(ahead) and vis[k + 1]:
            k += 1
        if not vis[k] and k == 0:
            w = ahead[0]
        else:
            w = ahead[k]
        left = float(s[-1] - s[k0]) + float(np.linalg.norm(dense[k0] - p))
        d = float(np.linalg.norm(w - p))
        reach = min(left, self.cfg.carrot_m)
        if d > 1e-9 and reach > d:
            w = p + (w - p) * (reach / d)
        return w

    def compute(self, x_est: np.ndarray, obstacles: Obstacles) -> ControlOutput:
        """Input to apply now: the NMPC towards the goal, the guide's carrot, or the escape's set-point."""
        cfg = self.cfg
        t = self.k * TS
        self.k += 1
        x_est = np.asarray(x_est, dtype=float).reshape(NX)
        p = x_est[:2].copy()
        changed = self.map.add(p, obstacles)
        here = float(self.map.distance(p)[0])
        clear = cfg.clearance_m if here >= cfg.clearance_m else max(here - 0.02, 0.0)
        if self.map.piece_clearance(p, self.goal[:2], clear)[0]:
            self.mode, self.target = "guide", self.goal.copy()
            self._best, self._best_t = math.inf, t
            return self._solve(x_est, obstacles)
        if self._no_path:
            if changed or t - self._plan_t >= cfg.retry_period_s - 1e-9:
                self._plan(t, p, x_est[3:5])
        elif self.path is None or self._dense is None:
            self._plan(t, p, x_est[3:5])
        else:
            k0 = int(np.argmin(np.linalg.norm(self._dense - p[None, :], axis=1)))
            left = float(self._s[-1] - self._s[k0]) + float(np.linalg.norm(self._dense[k0] - p))
            if left < self._best - cfg.stall_progress_m:
                self._best, self._best_t = left, t
            if float(np.linalg.norm(self._dense[k0] - p)) > cfg.off_path_m or (changed and self._path_blocked(k0)):
                self._plan(t, p, x_est[3:5])
            elif t - self._best_t >= cfg.stall_time_s:
                self._event(t, "guide_stall", p)
                self._plan(t, p, x_est[3:5])
        if self._no_path:
            self.escape.k = self.k - 1
            out = self.escape.compute(x_est, obstacles)
            self.mode, self.target = self.escape.mode, self.escape.target.copy()
            return out
        self.mode = "guide"
        w = self._carrot(p, clear)
        self.target = np.array([w[0], w[1], self.goal[2]])
        return self._solve(x_est, obstacles)

    def _solve(self, x_est: np.ndarray, obstacles: Obstacles) -> ControlOutput:
        self.escape.memory.add(x_est[:2], obstacles)
        xref = np.concatenate([self.target, np.zeros(NX - 3)])
        out = self.nmpc.solve(x_est, xref, obstacles)
        out.mode = self.mode
        return out
