"""Scenes (circles, wall segments, polygons), their geometry, and scenario files.

A scenario file is JSON::

    {"name": "cylinder", "start": [x, y, z], "goal": [x, y, z],
     "circles": [[cx, cy, r_real], ...], "segments": [[x1, y1, x2, y2], ...],
     "polygons": [[[x, y], ...], ...], "max_time_s": 20,
     "moving_circles": [{"radius": r_real, "path": [[t0, x0, y0], [t1, x1, y1], ...]}, ...]}

Radii are the real obstacle radii, without the safety distance. Obstacles are vertical
(cylinders, walls, prisms) of unlimited height, so all geometry is planar in (x, y).

A moving circle's centre moves piecewise-linearly through the listed (time, x, y) points (times
in seconds from the start, strictly increasing), stands at its first point before t0 and holds its
last point after the last time. The ray caster, the clearance measure and the collision test see
it where it is at each instant (`Scene.at`).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

UAV_RADIUS = 0.3
SAFETY_DISTANCE = 0.4

_HERE = Path(__file__).resolve().parent
#: the packaged scenarios: the wheel's sim/scenarios, or the checkout's scenarios/
SCENARIO_DIR = _HERE / "scenarios" if (_HERE / "scenarios").is_dir() else _HERE.parent / "scenarios"


class ScenarioError(ValueError):
    """A scenario file or dictionary is invalid; the message names the offending field."""


@dataclass
class MovingCircle:
    """A cylinder whose centre moves piecewise-linearly through timed way-points.

    Attributes:
        radius: real radius in metres (without the safety distance).
        path: (k, 3) array of (t, x, y), times strictly increasing; the centre stands at the first
            point before its time and holds the last point after its time.
    """

    radius: float
    path: np.ndarray

    def __post_init__(self) -> None:
        self.radius = float(self.radius)
        self.path = np.asarray(self.path, dtype=float).reshape(-1, 3)

    def position(self, t: float | np.ndarray) -> np.ndarray:
        """Centre (x, y) at time t (a number: shape (2,); an array of k times: shape (k, 2))."""
        tt = np.asarray(t, dtype=float)
        pts = np.column_stack([np.interp(tt.reshape(-1), self.path[:, 0], self.path[:, 1]),
                               np.interp(tt.reshape(-1), self.path[:, 0], self.path[:, 2])])
        return pts[0] if tt.ndim == 0 else pts

    def velocity(self, t: float) -> np.ndarray:
        """Centre velocity (vx, vy) at time t: that of the path piece holding t (zero outside the
        path's time span; at a way-point, the piece that starts there)."""
        tp = self.path[:, 0]
        if len(tp) < 2 or t < tp[0] or t >= tp[-1]:
            return np.zeros(2)
        i = int(np.searchsorted(tp, t, side="right")) - 1
        return (self.path[i + 1, 1:] - self.path[i, 1:]) / (tp[i + 1] - tp[i])


@dataclass
class Scene:
    """Real obstacles of a world.

    Attributes:
        circles: (n, 3) array of (cx, cy, r_real), standing still.
        segments: (m, 4) array of (x1, y1, x2, y2) wall segments (zero thickness).
        polygons: list of (k, 2) vertex arrays (closed implicitly, solid inside).
        moving: moving cylinders (`MovingCircle`); `at(t)` gives the scene frozen at time t.
    """

    circles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    segments: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    polygons: list[np.ndarray] = field(default_factory=list)
    moving: list[MovingCircle] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.circles = np.asarray(self.circles, dtype=float).reshape(-1, 3)
        self.segments = np.asarray(self.segments, dtype=float).reshape(-1, 4)
        self.polygons = [np.asarray(p, dtype=float).reshape(-1, 2) for p in self.polygons]
        self.moving = list(self.moving)

    def moving_circles_at(self, t: float) -> np.ndarray:
        """(k, 3) array of the moving circles' (cx, cy, r_real) at time t."""
        return np.array([[*m.position(t), m.radius] for m in self.moving]).reshape(-1, 3)

    def moving_velocities_at(self, t: float) -> np.ndarray:
        """(k, 2) array of the moving circles' centre velocities at time t."""
        return np.array([m.velocity(t) for m in self.moving]).reshape(-1, 2)

    def at(self, t: float) -> "Scene":
        """The static scene of time t: the still circles followed by the moving ones where they are."""
        if not self.moving:
            return self
        return Scene(np.vstack([self.circles, self.moving_circles_at(t)]), self.segments, self.polygons)

    def static(self) -> "Scene":
        """The scene without its moving circles."""
        return Scene(self.circles, self.segments, self.polygons) if self.moving else self

    def moving_clearance(self, points: np.ndarray, times: float | np.ndarray) -> np.ndarray:
        """Distance from each (x, y) point to the nearest moving circle's surface at that point's
        time (`times`: one time, or one per point); inf without moving circles."""
        pts = np.atleast_2d(np.asarray(points, dtype=float))[:, :2]
        tt = np.broadcast_to(np.asarray(times, dtype=float), (len(pts),))
        best = np.full(len(pts), np.inf)
        for m in self.moving:
            best = np.minimum(best, np.linalg.norm(pts - m.position(tt), axis=1) - m.radius)
        return best if np.ndim(points) > 1 else float(best[0])

    def clearance_at(self, points: np.ndarray, times: float | np.ndarray) -> np.ndarray:
        """Clearance (as `clearance`) to every obstacle, the moving circles where they are at each
        point's time."""
        c = np.minimum(self.clearance(points), self.moving_clearance(points, times))
        return c if np.ndim(points) > 1 else float(c)

    def polygon_edges(self) -> np.ndarray:
        """All polygon edges as (k, 4) segments."""
        edges = [np.hstack([p, np.roll(p, -1, axis=0)]) for p in self.polygons]
        return np.vstack(edges) if edges else np.zeros((0, 4))

    def all_segments(self) -> np.ndarray:
        """Wall segments followed by the polygon edges."""
        return np.vstack([self.segments, self.polygon_edges()])

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """Distance from each (x, y) point to the nearest still obstacle surface (moving circles:
        `moving_clearance`, `clearance_at`).

        Negative inside a circle or a polygon. `points` is (k, 2) or (2,); returns (k,) or a float.
        """
        pts = np.atleast_2d(np.asarray(points, dtype=float))[:, :2]
        best = np.full(len(pts), np.inf)
        if len(self.circles):
            d = np.linalg.norm(pts[:, None, :] - self.circles[None, :, :2], axis=2) - self.circles[None, :, 2]
            best = np.minimum(best, d.min(axis=1))
        segs = self.all_segments()
        if len(segs):
            best = np.minimum(best, point_segment_distance(pts, segs).min(axis=1))
        for poly in self.polygons:
            inside = points_in_polygon(pts, poly)
            best = np.where(inside, -np.abs(best), best)
        return best if np.ndim(points) > 1 else float(best[0])


def point_segment_distance(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Distances (k, m) from k points (k, 2) to m segments (m, 4)."""
    pts = np.atleast_2d(points)[:, None, :2]
    a = segments[None, :, 0:2]
    b = segments[None, :, 2:4]
    ab = b - a
    den = np.maximum(np.sum(ab * ab, axis=2), 1e-18)
    s = np.clip(np.sum((pts - a) * ab, axis=2) / den, 0.0, 1.0)
    closest = a + s[..., None] * ab
    return np.linalg.norm(pts - closest, axis=2)


def closest_point_on_segments(point: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Closest point (m, 2) on each of m segments to one point (2,)."""
    a = segments[:, 0:2]
    ab = segments[:, 2:4] - a
    den = np.maximum(np.sum(ab * ab, axis=1), 1e-18)
    s = np.clip(np.sum((point[None, :2] - a) * ab, axis=1) / den, 0.0, 1.0)
    return a + s[:, None] * ab


def points_in_polygon(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd test: which of the (k, 2) points lie inside the polygon (n, 2)."""
    x = points[:, 0][:, None]
    y = points[:, 1][:, None]
    x1, y1 = poly[:, 0][None, :], poly[:, 1][None, :]
    x2, y2 = np.roll(poly[:, 0], -1)[None, :], np.roll(poly[:, 1], -1)[None, :]
    crosses = (y1 > y) != (y2 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xint = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
    hit = crosses & (x < xint)
    return (np.count_nonzero(hit, axis=1) % 2) == 1


@dataclass
class Scenario:
    """A navigation task: start, goal, scene and time limit."""

    name: str
    start: np.ndarray
    goal: np.ndarray
    scene: Scene
    max_time_s: float = 30.0

    def to_dict(self) -> dict[str, Any]:
        """The JSON-ready dictionary of this scenario."""
        return {
            "name": self.name,
            "start": self.start.tolist(),
            "goal": self.goal.tolist(),
            "circles": self.scene.circles.tolist(),
            "segments": self.scene.segments.tolist(),
            "polygons": [p.tolist() for p in self.scene.polygons],
            "max_time_s": self.max_time_s,
            **({"moving_circles": [{"radius": m.radius, "path": m.path.tolist()} for m in self.scene.moving]}
               if self.scene.moving else {}),
        }


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f"{where}: expected a number, got {value!r}")
    if not math.isfinite(value):
        raise ScenarioError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def _vector(value: Any, length: int, where: str) -> np.ndarray:
    if not isinstance(value, (list, tuple)):
        raise ScenarioError(f"{where}: expected a list of {length} numbers, got {value!r}")
    if len(value) != length:
        raise ScenarioError(f"{where}: expected {length} numbers, got {len(value)}")
    return np.array([_number(v, f"{where}[{i}]") for i, v in enumerate(value)])


def _list(value: Any, where: str) -> list:
    if not isinstance(value, (list, tuple)):
        raise ScenarioError(f"{where}: expected a list, got {value!r}")
    return list(value)


def _moving_circle(value: Any, where: str) -> MovingCircle:
    if not isinstance(value, dict):
        raise ScenarioError(f"{where}: expected an object {{\"radius\": r, \"path\": [[t, x, y], ...]}}, got {value!r}")
    unknown = sorted(set(value) - {"radius", "path"})
    if unknown:
        raise ScenarioError(f"{where}.{unknown[0]}: unknown field (allowed: path, radius)")
    for key in ("radius", "path"):
        if key not in value:
            raise ScenarioError(f"{where}.{key}: missing field")
    radius = _number(value["radius"], f"{where}.radius")
    if radius <= 0:
        raise ScenarioError(f"{where}.radius: radius must be positive, got {radius}")
    pts = _list(value["path"], f"{where}.path")
    if not pts:
        raise ScenarioError(f"{where}.path: expected at least one [t, x, y] point")
    path = np.array([_vector(p, 3, f"{where}.path[{j}]") for j, p in enumerate(pts)])
    for j in range(1, len(path)):
        if path[j, 0] <= path[j - 1, 0]:
            raise ScenarioError(f"{where}.path[{j}]: times must increase, got t = {path[j, 0]:g} after "
                                f"{path[j - 1, 0]:g}")
    return MovingCircle(radius, path)


def scenario_from_dict(data: Any, clearance_required: float = UAV_RADIUS) -> Scenario:
    """Validate a scenario dictionary and build a Scenario.

    Raises ScenarioError naming the field on: a missing field, a wrong type or length, a
    non-positive radius, a degenerate polygon, a non-positive time limit, a moving circle's path
    whose times do not increase, or a start or goal closer than `clearance_required` to (or
    inside) an obstacle (for the start, the moving circles at t = 0 too).
    """
    if not isinstance(data, dict):
        raise ScenarioError(f"scenario: expected a JSON object, got {type(data).__name__}")
    known = {"name", "start", "goal", "circles", "segments", "polygons", "max_time_s", "moving_circles"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ScenarioError(f"{unknown[0]}: unknown field (allowed: {', '.join(sorted(known))})")
    for key in ("name", "start", "goal", "max_time_s"):
        if key not in data:
            raise ScenarioError(f"{key}: missing field")
    name = data["name"]
    if not isinstance(name, str) or not name:
        raise ScenarioError(f"name: expected a non-empty string, got {name!r}")
    start = _vector(data["start"], 3, "start")
    goal = _vector(data["goal"], 3, "goal")
    max_time = _number(data["max_time_s"], "max_time_s")
    if max_time <= 0:
        raise ScenarioError(f"max_time_s: must be positive, got {max_time}")
    circles = []
    for i, c in enumerate(_list(data.get("circles", []), "circles")):
        v = _vector(c, 3, f"circles[{i}]")
        if v[2] <= 0:
            raise ScenarioError(f"circles[{i}]: radius must be positive, got {v[2]}")
        circles.append(v)
    segments = []
    for i, s in enumerate(_list(data.get("segments", []), "segments")):
        v = _vector(s, 4, f"segments[{i}]")
        segments.append(v)
    polygons = []
    for i, poly in enumerate(_list(data.get("polygons", []), "polygons")):
        verts = _list(poly, f"polygons[{i}]")
        if len(verts) < 3:
            raise ScenarioError(f"polygons[{i}]: a polygon needs at least 3 vertices, got {len(verts)}")
        arr = np.array([_vector(v, 2, f"polygons[{i}][{j}]") for j, v in enumerate(verts)])
        area = 0.5 * abs(np.dot(arr[:, 0], np.roll(arr[:, 1], -1)) - np.dot(arr[:, 1], np.roll(arr[:, 0], -1)))
        if area <= 1e-12:
            raise ScenarioError(f"polygons[{i}]: the polygon has zero area")
        polygons.append(arr)
    moving = [_moving_circle(m, f"moving_circles[{i}]")
              for i, m in enumerate(_list(data.get("moving_circles", []), "moving_circles"))]
    scene = Scene(np.array(circles).reshape(-1, 3), np.array(segments).reshape(-1, 4), polygons, moving)
    for key, point in (("start", start), ("goal", goal)):
        c = scene.clearance(point[:2])
        if key == "start":  # a moving circle may cross the goal later, but not start on the UAV
            c = min(c, scene.moving_clearance(point[:2], 0.0))
        if c < clearance_required:
            where = "inside an obstacle" if c < 0 else f"{c:.3f} m from an obstacle (UAV radius {clearance_required} m)"
            raise ScenarioError(f"{key}: the {key} position is {where}")
    if np.linalg.norm(goal - start) < 1e-9:
        raise ScenarioError("goal: the goal equals the start")
    return Scenario(name=name, start=start, goal=goal, scene=scene, max_time_s=max_time)


def scenario_names() -> list[str]:
    """The names of the packaged scenarios (``cylinder``, ``two_walls``, ...)."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.json"))


def scenario_file(name: str | Path) -> Path:
    """The scenario file ``name`` stands for: the file itself when it exists, or else the packaged
    scenario of that name (``cylinder``, ``cylinder.json`` or ``scenarios/cylinder.json``).
    Raises ScenarioError listing the packaged names when it is neither."""
    p = Path(name)
    if p.is_file():
        return p
    if p.suffix in ("", ".json") and (len(p.parts) == 1 or p.parent.name == "scenarios"):
        packaged = SCENARIO_DIR / f"{p.stem}.json"
        if packaged.is_file():
            return packaged
    import difflib

    close = difflib.get_close_matches(p.stem, scenario_names(), n=1)
    hint = f"did you mean {close[0]!r}? " if close else ""
    raise ScenarioError(f"{name}: no such scenario file, and no packaged scenario of that name "
                        f"({hint}packaged: {', '.join(scenario_names())})")


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario JSON file (raises ScenarioError on any problem)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read the scenario file ({exc.strerror})") from exc
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ScenarioError(f"{path}: not valid JSON (line {exc.lineno}: {exc.msg})") from exc
    return scenario_from_dict(data)
