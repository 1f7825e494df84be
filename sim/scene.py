"""Scenes (circles, wall segments, polygons), their geometry, and scenario files.

A scenario file is JSON::

    {"name": "cylinder", "start": [x, y, z], "goal": [x, y, z],
     "circles": [[cx, cy, r_real], ...], "segments": [[x1, y1, x2, y2], ...],
     "polygons": [[[x, y], ...], ...], "max_time_s": 20}

Radii are the real obstacle radii, without the safety distance. Obstacles are vertical
(cylinders, walls, prisms) of unlimited height, so all geometry is planar in (x, y).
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


class ScenarioError(ValueError):
    """A scenario file or dictionary is invalid; the message names the offending field."""


@dataclass
class Scene:
    """Real obstacles of a world.

    Attributes:
        circles: (n, 3) array of (cx, cy, r_real).
        segments: (m, 4) array of (x1, y1, x2, y2) wall segments (zero thickness).
        polygons: list of (k, 2) vertex arrays (closed implicitly, solid inside).
    """

    circles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    segments: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    polygons: list[np.ndarray] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.circles = np.asarray(self.circles, dtype=float).reshape(-1, 3)
        self.segments = np.asarray(self.segments, dtype=float).reshape(-1, 4)
        self.polygons = [np.asarray(p, dtype=float).reshape(-1, 2) for p in self.polygons]

    def polygon_edges(self) -> np.ndarray:
        """All polygon edges as (k, 4) segments."""
        edges = [np.hstack([p, np.roll(p, -1, axis=0)]) for p in self.polygons]
        return np.vstack(edges) if edges else np.zeros((0, 4))

    def all_segments(self) -> np.ndarray:
        """Wall segments followed by the polygon edges."""
        return np.vstack([self.segments, self.polygon_edges()])

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """Distance from each (x, y) point to the nearest real obstacle surface.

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


def scenario_from_dict(data: Any, clearance_required: float = UAV_RADIUS) -> Scenario:
    """Validate a scenario dictionary and build a Scenario.

    Raises ScenarioError naming the field on: a missing field, a wrong type or length, a
    non-positive radius, a degenerate polygon, a non-positive time limit, or a start or goal
    closer than `clearance_required` to (or inside) an obstacle.
    """
    if not isinstance(data, dict):
        raise ScenarioError(f"scenario: expected a JSON object, got {type(data).__name__}")
    known = {"name", "start", "goal", "circles", "segments", "polygons", "max_time_s"}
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
    scene = Scene(np.array(circles).reshape(-1, 3), np.array(segments).reshape(-1, 4), polygons)
    for key, point in (("start", start), ("goal", goal)):
        c = scene.clearance(point[:2])
        if c < clearance_required:
            where = "inside an obstacle" if c < 0 else f"{c:.3f} m from an obstacle (UAV radius {clearance_required} m)"
            raise ScenarioError(f"{key}: the {key} position is {where}")
    if np.linalg.norm(goal - start) < 1e-9:
        raise ScenarioError("goal: the goal equals the start")
    return Scenario(name=name, start=start, goal=goal, scene=scene, max_time_s=max_time)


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
