"""Multi-target tracking of the circles the LiDAR extractor finds, scan after scan.

Each track is a constant-velocity Kalman filter on the circle's centre, state (x, y, vx, vy),
with white-acceleration process noise (spectral density ``accel_std^2``) and the extractor's
centre as the measurement (standard deviation ``meas_std``). The radius is the running mean of
the fitted radii.

Per scan:

1. every track is predicted to the scan's time;
2. association, gated nearest neighbour: the pairs (track, detection) whose Mahalanobis
   distance of the centre is within the gate (chi-square with 2 degrees of freedom,
   ``gate_probability``), whose Euclidean distance is below ``gate_max`` and whose radii differ by
   less than ``radius_gate`` are taken in order of increasing distance, each track and each
   detection at most once (global nearest neighbour, greedy);
3. a matched track is corrected with its detection; an unmatched detection starts a tentative
   track (velocity 0, velocity variance ``init_vel_std^2``); a track is confirmed after
   ``confirm_hits`` matched scans and dropped after ``max_misses`` scans in a row without a match
   (a tentative track at its first miss).

`CircleTracker.circles(t)` hands every live track to the NMPC: its centre predicted to time t,
its radius and, for a confirmed track, its velocity (a tentative track reports velocity 0: it is
treated as standing until it has been seen often enough to trust its motion).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class TrackerConfig:
    """Tuning of `CircleTracker` (metres, seconds).

    Attributes:
        accel_std: standard deviation of the white acceleration driving the constant-velocity
            model [m/s^2 per sqrt(Hz)]: how fast a tracked obstacle may change its velocity.
        meas_std: standard deviation of the extractor's centre estimate [m].
        init_vel_std: standard deviation of a new track's velocity [m/s].
        gate_probability: probability mass of the Mahalanobis gate (chi-square, 2 dof).
        gate_max: largest Euclidean distance between a track's prediction and its detection [m].
        radius_gate: largest difference between a track's radius and a detection's [m].
        confirm_hits: matched scans after which a track's velocity is used.
        max_misses: scans in a row without a match after which a confirmed track is dropped.
    """

    accel_std: float = 0.5
    meas_std: float = 0.02
    init_vel_std: float = 2.0
    gate_probability: float = 0.9999
    gate_max: float = 0.8
    radius_gate: float = 0.25
    confirm_hits: int = 3
    max_misses: int = 3

    def validate(self) -> None:
        """Raise ValueError naming a field that is out of range."""
        for name in ("accel_std", "meas_std", "init_vel_std", "gate_max", "radius_gate"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"tracker {name}: expected a finite number > 0, got {v!r}")
        if not 0.0 < self.gate_probability < 1.0:
            raise ValueError(f"tracker gate_probability: expected a number in (0, 1), got {self.gate_probability!r}")
        for name in ("confirm_hits", "max_misses"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"tracker {name}: expected an integer >= 1, got {v!r}")

    def gate(self) -> float:
        """The squared Mahalanobis gate: chi-square quantile with 2 dof, -2 ln(1 - P)."""
        return -2.0 * math.log(1.0 - self.gate_probability)


@dataclass
class Track:
    """One tracked circle: Kalman state (x, y, vx, vy) and covariance at time `t`, radius."""

    id: int
    x: np.ndarray
    P: np.ndarray
    radius: float
    t: float
    hits: int = 1
    misses: int = 0
    radii: list[float] = field(default_factory=list)


_H = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])


class CircleTracker:
    """Associates circle detections from scan to scan and estimates each one's velocity."""

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = config or TrackerConfig()
        self.config.validate()
        self.tracks: list[Track] = []
        self._next_id = 0

    def reset(self) -> None:
        """Forget every track."""
        self.tracks = []
        self._next_id = 0

    def _predict(self, tr: Track, t: float) -> tuple[np.ndarray, np.ndarray]:
        dt = t - tr.t
        if dt <= 0:
            return tr.x.copy(), tr.P.copy()
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt
        q = self.config.accel_std ** 2
        q11, q12, q22 = q * dt ** 3 / 3.0, q * dt ** 2 / 2.0, q * dt
        Q = np.array([[q11, 0, q12, 0], [0, q11, 0, q12], [q12, 0, q22, 0], [0, q12, 0, q22]])
        return F @ tr.x, F @ tr.P @ F.T + Q

    def confirmed(self, tr: Track) -> bool:
        """True when the track has been matched on at least `confirm_hits` scans."""
        return tr.hits >= self.config.confirm_hits

    def update(self, t: float, detections: np.ndarray, origin: np.ndarray | None = None) -> None:
        """One scan at time t: detections (k, 3) of (cx, cy, r_real), seen from `origin`.

        With the sensor's position `origin`, a matched detection's centre is first moved along the
        line of sight by its radius error against the track's radius (the scanner sees the near
        side of a cylinder, so an over-estimated radius pushes the fitted centre away by as much):
        this removes most of the fit's error along the line of sight.
        """
        cfg = self.config
        det = np.asarray(detections, dtype=float).reshape(-1, 3)
        R = np.eye(2) * cfg.meas_std ** 2
        predicted = [self._predict(tr, t) for tr in self.tracks]
        pairs = []
        gate = cfg.gate()
        for i, (tr, (x, P)) in enumerate(zip(self.tracks, predicted)):
            S = P[:2, :2] + R
            Si = np.linalg.inv(S)
            for j, d in enumerate(det):
                e = d[:2] - x[:2]
                m2 = float(e @ Si @ e)
                if m2 <= gate and np.linalg.norm(e) <= cfg.gate_max and abs(d[2] - tr.radius) <= cfg.radius_gate:
                    pairs.append((m2, i, j))
        pairs.sort()
        used_t: set[int] = set()
        used_d: set[int] = set()
        match: dict[int, int] = {}
        for _, i, j in pairs:
            if i in used_t or j in used_d:
                continue
            used_t.add(i)
            used_d.add(j)
            match[i] = j
        alive: list[Track] = []
        for i, (tr, (x, P)) in enumerate(zip(self.tracks, predicted)):
            if i in match:
                d = det[match[i]]
                z = d[:2].copy()
                if origin is not None:
                    los = z - np.asarray(origin, dtype=float)[:2]
                    n = float(np.linalg.norm(los))
                    if n > 1e-9:
                        z -= (d[2] - tr.radius) * los / n
                S = P[:2, :2] + R
                K = P @ _H.T @ np.linalg.inv(S)
                x = x + K @ (z - x[:2])
                P = (np.eye(4) - K @ _H) @ P
                P = 0.5 * (P + P.T)
                tr.radii.append(float(d[2]))
                tr.radius = float(np.mean(tr.radii[-20:]))
                tr.hits += 1
                tr.misses = 0
            else:
                tr.misses += 1
                if tr.misses >= (cfg.max_misses if self.confirmed(tr) else 1):
                    continue
            tr.x, tr.P, tr.t = x, P, t
            alive.append(tr)
        for j, d in enumerate(det):
            if j in used_d:
                continue
            P0 = np.diag([cfg.meas_std ** 2] * 2 + [cfg.init_vel_std ** 2] * 2)
            alive.append(Track(self._next_id, np.array([d[0], d[1], 0.0, 0.0]), P0, float(d[2]), t,
                               radii=[float(d[2])]))
            self._next_id += 1
        self.tracks = alive

    def circles(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Every live track at time t: (k, 3) of (cx, cy, r_real), centres predicted to t, and
        (k, 2) velocities (zero for a tentative track)."""
        circ, vel = [], []
        for tr in self.tracks:
            v = tr.x[2:4] if self.confirmed(tr) else np.zeros(2)
            c = tr.x[:2] + v * max(t - tr.t, 0.0)
            circ.append([c[0], c[1], tr.radius])
            vel.append(v.copy())
        return np.array(circ).reshape(-1, 3), np.array(vel).reshape(-1, 2)
