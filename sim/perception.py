"""Obstacle extraction from a LiDAR scan, obstacle selection and packing for the NMPC.

Extraction (`extract_obstacles`), from the scan alone:

1. Segmentation: consecutive returns are split into clusters where a beam has no return or
   where the jump between neighbouring points exceeds the adaptive breakpoint threshold
   ``D = r sin(dphi) / sin(lambda - dphi) + 3 sigma`` (Borges and Aldon), with lambda the smallest
   accepted incidence angle; the first and last clusters are joined across the 0/360 degree seam.
2. Circle test: a cluster of at least `min_circle_points` points is fitted with a circle (algebraic
   Kasa fit refined by Gauss-Newton on the geometric residual). It is accepted as a cylinder when
   the radius lies in [min_radius, max_radius], the RMS residual is below `circle_rms_max`, the
   centre lies behind the points as seen from the sensor, and the points are clearly not straight
   (their line-fit RMS is above `line_rms_circle_reject`).
3. Otherwise split-and-merge: recursive split at the point farthest from the chord while it is
   farther than max(`split_tolerance`, 4 sigma), then adjacent pieces are merged while one total-least-squares
   line still fits them within the tolerance. Each piece becomes a segment whose end points are the
   first and last points projected onto its fitted line. Clusters of one or two points become
   (possibly zero-length) segments: nothing returned by the scanner is thrown away.

Detected circles carry their fitted radius r_real; the safety distance d_s is added when packing
(r = r_real + d_s); segments are packed as detected and are grown by d_s inside the constraint.

With tracking (`LidarPerception(..., tracking=True)`, `sim.tracking`), the circles of each scan are
associated with those of the scans before, and every circle is handed on with a velocity
estimate; walls stay segments. The tracks' errors against the true moving circles are measured at
every step (`LidarPerception.track_errors`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from .lidar import Lidar, LidarConfig, Scan
from .scene import SAFETY_DISTANCE, Scene, point_segment_distance
from .tracking import CircleTracker, TrackerConfig

SELECTION_RADIUS = 3.0
UNUSED_CIRCLE = (1000.0, 1000.0, 0.0)
UNUSED_SEGMENT = (1000.0, 1000.0, 1000.001, 1000.0)
#: an unused slot of a moving-circle block: (cx, cy, r, vx, vy) far away, r = 0, standing
UNUSED_MOVING_CIRCLE = (1000.0, 1000.0, 0.0, 0.0, 0.0)
#: prediction horizon of the flagship, N Ts (s): how far ahead a moving circle's path is looked at
#: when choosing which circles fill the slots
HORIZON_S = 2.0


@dataclass
class Obstacles:
    """Obstacles in the world frame: circles (n, 3) = (cx, cy, r_real), segments (m, 4), and the
    circles' centre velocities (n, 2) (zero when unknown or standing)."""

    circles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    segments: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    velocities: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.circles = np.asarray(self.circles, dtype=float).reshape(-1, 3)
        self.segments = np.asarray(self.segments, dtype=float).reshape(-1, 4)
        if self.velocities is None:
            self.velocities = np.zeros((len(self.circles), 2))
        self.velocities = np.asarray(self.velocities, dtype=float).reshape(-1, 2)
        if len(self.velocities) != len(self.circles):
            raise ValueError(f"velocities: {len(self.velocities)} rows for {len(self.circles)} circles")

    @staticmethod
    def from_scene(scene: Scene, t: float = 0.0) -> "Obstacles":
        """The true obstacles of a scene at time t (moving circles where they are, with their
        velocities), polygons given as their edges (ideal perception)."""
        vel = np.vstack([np.zeros((len(scene.circles), 2)), scene.moving_velocities_at(t)])
        return Obstacles(scene.at(t).circles.copy(), scene.all_segments(), vel)

    def frozen(self) -> "Obstacles":
        """The same obstacles with every velocity set to zero (a scan taken as a still world)."""
        return Obstacles(self.circles, self.segments)


@dataclass(frozen=True)
class ExtractorConfig:
    """Tuning of `extract_obstacles` (distances in metres, angles in radians)."""

    range_noise_std: float = 0.01
    breakpoint_lambda: float = np.deg2rad(10.0)
    breakpoint_min: float = 0.05
    split_tolerance: float = 0.04
    min_circle_points: int = 5
    min_radius: float = 0.04
    max_radius: float = 1.0
    circle_rms_max: float = 0.025
    line_rms_circle_reject: float = 0.02


def _segment_indices(scan: Scan, cfg: ExtractorConfig) -> list[np.ndarray]:
    """Clusters of beam indices with a return, split at missing beams and range jumps."""
    r = scan.ranges
    n = len(r)
    valid = np.isfinite(r)
    if not valid.any():
        return []
    dphi = 2.0 * np.pi / n
    pts = scan.origin[None, :] + np.where(valid, r, 0.0)[:, None] * np.column_stack(
        [np.cos(scan.angles), np.sin(scan.angles)])
    nxt = np.roll(np.arange(n), -1)
    jump = np.linalg.norm(pts[nxt] - pts, axis=1)
    thresh = np.where(valid, r, 0.0) * np.sin(dphi) / np.sin(cfg.breakpoint_lambda - dphi) \
        + 3.0 * cfg.range_noise_std + cfg.breakpoint_min
    # link i -> i+1 exists when both have returns and the jump is small
    link = valid & valid[nxt] & (jump <= thresh)
    if link.all():
        return [np.arange(n)]
    clusters: list[np.ndarray] = []
    start = int(np.flatnonzero(~link)[0]) + 1  # begin right after a break: seams need no joining
    current: list[int] = []
    for k in range(n):
        i = (start + k) % n
        if valid[i]:
            current.append(i)
        if not link[i]:
            if current:
                clusters.append(np.array(current))
            current = []
    if current:
        clusters.append(np.array(current))
    return clusters


def fit_circle(points: np.ndarray, iterations: int = 15) -> tuple[np.ndarray, float, float]:
    """Least-squares circle through (k, 2) points: (centre, radius, RMS geometric residual)."""
    x, y = points[:, 0], points[:, 1]
    a = np.column_stack([x, y, np.ones_like(x)])
    b = -(x * x + y * y)
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    c = np.array([-sol[0] / 2.0, -sol[1] / 2.0])
    r2 = c @ c - sol[2]
    r = float(np.sqrt(r2)) if r2 > 0 else float(np.mean(np.linalg.norm(points - points.mean(0), axis=1)))
    for _ in range(iterations):
        diff = points - c
        dist = np.maximum(np.linalg.norm(diff, axis=1), 1e-12)
        res = dist - r
        jac = np.column_stack([-diff / dist[:, None], -np.ones(len(points))])
        step, *_ = np.linalg.lstsq(jac, -res, rcond=None)
        c = c + step[:2]
        r = r + step[2]
        if np.linalg.norm(step) < 1e-10:
            break
    res = np.linalg.norm(points - c, axis=1) - r
    return c, float(abs(r)), float(np.sqrt(np.mean(res ** 2)))


def fit_line(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Total-least-squares line: (point on line, unit direction, RMS and max orthogonal residual)."""
    m = points.mean(axis=0)
    if len(points) < 2:
        return m, np.array([1.0, 0.0]), 0.0, 0.0
    _, _, vt = np.linalg.svd(points - m, full_matrices=False)
    t = vt[0]
    nrm = np.array([-t[1], t[0]])
    dev = np.abs((points - m) @ nrm)
    return m, t, float(np.sqrt(np.mean(dev ** 2))), float(dev.max())


def _split(points: np.ndarray, tol: float) -> list[tuple[int, int]]:
    """Iterative end-point fit: index ranges [i, j] (inclusive) of the line pieces."""
    out: list[tuple[int, int]] = []
    stack = [(0, len(points) - 1)]
    while stack:
        i, j = stack.pop()
        if j - i < 2:
            out.append((i, j))
            continue
        a, b = points[i], points[j]
        ab = b - a
        L = np.linalg.norm(ab)
        seg = points[i + 1:j] - a
        if L < 1e-12:
            d = np.linalg.norm(seg, axis=1)
        else:
            d = np.abs(seg[:, 0] * ab[1] - seg[:, 1] * ab[0]) / L
        k = int(np.argmax(d))
        if d[k] > tol:
            m = i + 1 + k
            stack.append((m, j))
            stack.append((i, m))
        else:
            out.append((i, j))
    out.sort()
    return out


def _merge(points: np.ndarray, pieces: list[tuple[int, int]], tol: float) -> list[tuple[int, int]]:
    merged = [pieces[0]]
    for p in pieces[1:]:
        i0, _ = merged[-1]
        _, j1 = p
        _, _, _, dmax = fit_line(points[i0:j1 + 1])
        if dmax <= tol:
            merged[-1] = (i0, j1)
        else:
            merged.append(p)
    return merged


def _piece_segment(points: np.ndarray) -> np.ndarray:
    if len(points) <= 2:
        return np.concatenate([points[0], points[-1]])
    m, t, _, _ = fit_line(points)
    s0 = (points[0] - m) @ t
    s1 = (points[-1] - m) @ t
    return np.concatenate([m + s0 * t, m + s1 * t])


def extract_obstacles(scan: Scan, config: ExtractorConfig | None = None) -> Obstacles:
    """Circles and segments found in one scan (see the module docstring for the method)."""
    cfg = config or ExtractorConfig()
    circles: list[np.ndarray] = []
    segments: list[np.ndarray] = []
    dirs = np.column_stack([np.cos(scan.angles), np.sin(scan.angles)])
    for idx in _segment_indices(scan, cfg):
        pts = scan.origin[None, :] + scan.ranges[idx][:, None] * dirs[idx]
        if len(pts) >= cfg.min_circle_points:
            _, _, line_rms, _ = fit_line(pts)
            if line_rms > cfg.line_rms_circle_reject:
                c, r, rms = fit_circle(pts)
                behind = np.linalg.norm(c - scan.origin) > np.mean(np.linalg.norm(pts - scan.origin, axis=1))
                if cfg.min_radius <= r <= cfg.max_radius and rms <= cfg.circle_rms_max and behind:
                    circles.append(np.array([c[0], c[1], r]))
                    continue
        tol = max(cfg.split_tolerance, 4.0 * cfg.range_noise_std)
        pieces = _merge(pts, _split(pts, tol), tol)
        for i, j in pieces:
            segments.append(_piece_segment(pts[i:j + 1]))
    return Obstacles(np.array(circles).reshape(-1, 3), np.array(segments).reshape(-1, 4))


def obstacle_distances(position: np.ndarray, obstacles: Obstacles) -> tuple[np.ndarray, np.ndarray]:
    """Distances from a position to each circle surface (clamped at 0) and each segment."""
    p = np.asarray(position, dtype=float)[:2]
    dc = np.maximum(np.linalg.norm(obstacles.circles[:, :2] - p, axis=1) - obstacles.circles[:, 2], 0.0) \
        if len(obstacles.circles) else np.zeros(0)
    ds = point_segment_distance(p[None, :], obstacles.segments)[0] if len(obstacles.segments) else np.zeros(0)
    return dc, ds


def swept_distances(position: np.ndarray, obstacles: Obstacles, horizon_s: float = HORIZON_S) -> np.ndarray:
    """Distance from a position to each circle's surface anywhere along its centre's path over the
    next `horizon_s` seconds at its velocity (clamped at 0); for a standing circle, the distance now."""
    p = np.asarray(position, dtype=float)[:2]
    if not len(obstacles.circles):
        return np.zeros(0)
    segs = np.hstack([obstacles.circles[:, :2], obstacles.circles[:, :2] + horizon_s * obstacles.velocities])
    d = point_segment_distance(p[None, :], segs)[0]
    return np.maximum(d - obstacles.circles[:, 2], 0.0)


def select_obstacles(position: np.ndarray, obstacles: Obstacles, n_circles: int, n_segments: int,
                     radius: float = SELECTION_RADIUS, safety_distance: float = SAFETY_DISTANCE,
                     moving: bool = False, horizon_s: float = HORIZON_S) -> tuple[np.ndarray, np.ndarray]:
    """Pick the obstacles the NMPC sees and fill its slots.

    Circles and segments within `radius` of `position` (distance to the real surface of a circle,
    to the nearest point of a segment) are kept, sorted nearest first, truncated to the slot
    counts and padded: unused circles are (1000, 1000, 0) (r = 0), unused segments
    (1000, 1000, 1000.001, 1000). Circle radii are returned as r_real + safety_distance.

    With `moving`, circles are (cx, cy, r, vx, vy) (unused: (1000, 1000, 0, 0, 0)) and a circle's
    distance is the smallest along its path over the next `horizon_s` seconds
    (`swept_distances`), so that one coming towards the UAV is kept before it is near.

    Returns (n_circles, 3) (or (n_circles, 5) with `moving`) and (n_segments, 4) arrays.
    """
    dc, ds = obstacle_distances(position, obstacles)
    if moving:
        dc = swept_distances(position, obstacles, horizon_s)
        circ = np.tile(np.array(UNUSED_MOVING_CIRCLE), (n_circles, 1))
    else:
        circ = np.tile(np.array(UNUSED_CIRCLE), (n_circles, 1))
    seg = np.tile(np.array(UNUSED_SEGMENT), (n_segments, 1))
    if n_circles and len(dc):
        order = np.argsort(dc, kind="stable")
        order = order[dc[order] <= radius][:n_circles]
        chosen = obstacles.circles[order].copy()
        chosen[:, 2] += safety_distance
        if moving:
            chosen = np.hstack([chosen, obstacles.velocities[order]])
        circ[:len(order)] = chosen
    if n_segments and len(ds):
        order = np.argsort(ds, kind="stable")
        order = order[ds[order] <= radius][:n_segments]
        seg[:len(order)] = obstacles.segments[order]
    return circ, seg


class IdealPerception:
    """Reports the scene's true obstacles (polygons as their edges, moving circles where they are,
    with their true velocities) at every step."""

    name = "ideal"

    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        self.obstacles = Obstacles.from_scene(scene)
        self.last_scan: Scan | None = None

    def update(self, t: float, true_position: np.ndarray, estimated_position: np.ndarray) -> Obstacles:
        """The obstacles known at time t."""
        if self.scene.moving:
            self.obstacles = Obstacles.from_scene(self.scene, t)
        return self.obstacles

    def track_errors(self, t: float) -> tuple[float, float]:
        """Nothing is estimated: NaN (the reported circles are the truth)."""
        return float("nan"), float("nan")


class LidarPerception:
    """Scans at the LiDAR's scan rate and reports only what `extract_obstacles` finds.

    The scan is cast from the true position, in the scene as it is at the scan's time (moving
    circles where they are then); the returned points are placed in the world with the estimated
    position, so estimate noise moves the obstacle map. Between scans the last extraction is
    held. With `tracking`, the circles go through a `CircleTracker`: every step reports the tracks,
    centres predicted to the step's time, with their velocities.
    """

    name = "lidar"

    def __init__(self, scene: Scene, lidar: LidarConfig | None = None,
                 extractor: ExtractorConfig | None = None, seed: int = 0, tracking: bool = False,
                 tracker: TrackerConfig | None = None) -> None:
        self.scene = scene
        self.lidar = Lidar(lidar, seed=seed)
        self.extractor = extractor or ExtractorConfig(range_noise_std=self.lidar.config.noise_std)
        self.period = 1.0 / self.lidar.config.scan_rate_hz
        self.next_scan_t = 0.0
        self.obstacles = Obstacles()
        self.last_scan: Scan | None = None
        self.tracker = CircleTracker(tracker) if tracking else None

    def update(self, t: float, true_position: np.ndarray, estimated_position: np.ndarray) -> Obstacles:
        """The obstacles known at time t (a new scan is taken when one is due)."""
        if t + 1e-9 >= self.next_scan_t:
            scan = self.lidar.scan(true_position, self.scene.at(t))
            scan.origin = np.asarray(estimated_position, dtype=float)[:2].copy()
            self.last_scan = scan
            self.obstacles = extract_obstacles(scan, self.extractor)
            if self.tracker is not None:
                self.tracker.update(t, self.obstacles.circles, scan.origin)
            self.next_scan_t += self.period
        if self.tracker is not None:
            circ, vel = self.tracker.circles(t)
            return Obstacles(circ, self.obstacles.segments, vel)
        return self.obstacles

    def track_errors(self, t: float, match_distance: float = 0.5) -> tuple[float, float]:
        """The largest centre error [m] and velocity error [m/s] at time t over the reported circles
        that lie within `match_distance` of a true moving circle (each against the nearest
        one); NaN when none does (or the scene has no moving circle). Without tracking, a
        reported circle's velocity is zero."""
        truth = self.scene.moving_circles_at(t)
        if not len(truth):
            return float("nan"), float("nan")
        true_v = self.scene.moving_velocities_at(t)
        if self.tracker is not None:
            circ, vel = self.tracker.circles(t)
        else:
            circ, vel = self.obstacles.circles, np.zeros((len(self.obstacles.circles), 2))
        pos_err, vel_err = [], []
        for c, v in zip(circ, vel):
            d = np.linalg.norm(truth[:, :2] - c[:2], axis=1)
            j = int(np.argmin(d))
            if d[j] <= match_distance:
                pos_err.append(d[j])
                vel_err.append(float(np.linalg.norm(true_v[j] - v)))
        if not pos_err:
            return float("nan"), float("nan")
        return float(max(pos_err)), float(max(vel_err))


class ParameterLayout:
    """Named blocks of a solver's parameter vector, read from its manifest.

    Args:
        blocks: the manifest's "parameters" list of {"name", "offset", "size"}.
        np_total: the manifest's "np" (total length), checked against the blocks.
    """

    def __init__(self, blocks: Sequence[dict], np_total: int | None = None) -> None:
        self.blocks = {b["name"]: (int(b["offset"]), int(b["size"])) for b in blocks}
        self.items = {b["name"]: int(b["item"]) for b in blocks if "item" in b}
        end = max((o + s for o, s in self.blocks.values()), default=0)
        self.size = int(np_total) if np_total is not None else end
        if end > self.size:
            raise ValueError(f"parameter blocks reach index {end} but np is {self.size}")

    @staticmethod
    def from_manifest(manifest: dict) -> "ParameterLayout":
        """Layout of a solver manifest (keys "parameters" and "np")."""
        if "parameters" not in manifest:
            raise ValueError("the solver manifest has no 'parameters' list")
        return ParameterLayout(manifest["parameters"], manifest.get("np"))

    def item(self, name: str, default: int = 1) -> int:
        """Numbers per item of a block, from the manifest's "item" (`default` when it has none)."""
        return self.items.get(name, default)

    def count(self, name: str, width: int) -> int:
        """Number of `width`-wide entries the block holds (0 if the block is absent)."""
        if name not in self.blocks:
            return 0
        size = self.blocks[name][1]
        if size % width:
            raise ValueError(f"parameter block '{name}' has size {size}, not a multiple of {width}")
        return size // width

    def pack(self, **values: np.ndarray) -> np.ndarray:
        """Build the parameter vector; every block must be given, with exactly its size."""
        p = np.zeros(self.size)
        missing = [n for n in self.blocks if n not in values]
        if missing:
            raise ValueError(f"no value given for parameter block(s): {', '.join(missing)}")
        for name, v in values.items():
            if name not in self.blocks:
                if np.size(v) == 0:
                    continue
                raise ValueError(f"the solver has no parameter block '{name}'")
            off, size = self.blocks[name]
            flat = np.asarray(v, dtype=float).reshape(-1)
            if flat.size != size:
                raise ValueError(f"parameter block '{name}' needs {size} numbers, got {flat.size}")
            p[off:off + size] = flat
        return p
