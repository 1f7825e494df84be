"""2D ray-casting LiDAR modelled on the Slamtec RPLiDAR-A3.

The scanner sits at the UAV centre, in the horizontal plane, with its angles in the world frame
(the model is yaw-compensated). Each beam returns the distance to the first obstacle surface
(circles, wall segments, polygon edges) plus Gaussian noise, or NaN when nothing lies within
[range_min, range_max]. Ray casting is vectorised over beams x obstacles with numpy.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scene import Scene


@dataclass(frozen=True)
class LidarConfig:
    """Scanner settings; the defaults follow the RPLiDAR-A3 data sheet, coarsened to 720 beams.

    Attributes:
        beams: beams per 360-degree revolution.
        range_min, range_max: measurable range in metres (A3: 0.2 m to 25 m).
        noise_std: standard deviation of the Gaussian range noise in metres.
        scan_rate_hz: revolutions per second (A3: 5 to 20 Hz, 10 Hz nominal).
        angle_offset: angle of beam 0 in radians.
    """

    beams: int = 720
    range_min: float = 0.2
    range_max: float = 25.0
    noise_std: float = 0.01
    scan_rate_hz: float = 10.0
    angle_offset: float = 0.0

    def angles(self) -> np.ndarray:
        """Beam angles in radians, increasing, in [offset, offset + 2 pi)."""
        return self.angle_offset + np.arange(self.beams) * (2.0 * np.pi / self.beams)


@dataclass
class Scan:
    """One revolution: beam angles, ranges (NaN: no return) and the sensor position."""

    angles: np.ndarray
    ranges: np.ndarray
    origin: np.ndarray

    def points(self) -> np.ndarray:
        """Returned points in world (x, y), shape (k, 2), in beam order, NaN beams dropped."""
        ok = np.isfinite(self.ranges)
        r = self.ranges[ok]
        a = self.angles[ok]
        return self.origin[None, :2] + r[:, None] * np.column_stack([np.cos(a), np.sin(a)])


def cast_rays(origin: np.ndarray, angles: np.ndarray, scene: Scene) -> np.ndarray:
    """Exact distance along each ray to the first surface; inf where a ray hits nothing."""
    o = np.asarray(origin, dtype=float)[:2]
    d = np.column_stack([np.cos(angles), np.sin(angles)])  # (B, 2)
    best = np.full(len(angles), np.inf)
    if len(scene.circles):
        c = scene.circles[:, :2] - o  # (C, 2)
        r = scene.circles[:, 2]
        proj = d @ c.T  # (B, C) distance along the ray to the closest approach
        disc = proj ** 2 - (np.sum(c * c, axis=1) - r ** 2)[None, :]
        with np.errstate(invalid="ignore"):
            sq = np.sqrt(np.where(disc >= 0, disc, np.nan))
        t1 = proj - sq
        t2 = proj + sq  # sensor inside a circle: the far intersection
        t = np.where(t1 > 1e-9, t1, np.where(t2 > 1e-9, t2, np.inf))
        t = np.where(np.isfinite(t), t, np.inf)
        best = np.minimum(best, t.min(axis=1))
    segs = scene.all_segments()
    if len(segs):
        a = segs[:, 0:2] - o  # (S, 2)
        e = segs[:, 2:4] - segs[:, 0:2]  # (S, 2)
        # o + t d = a + s e  ->  t d - s e = a ; Cramer's rule with cross products
        den = d[:, 0:1] * (-e[None, :, 1]) - d[:, 1:2] * (-e[None, :, 0])  # cross(d, -e)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (a[None, :, 0] * (-e[None, :, 1]) - a[None, :, 1] * (-e[None, :, 0])) / den
            s = (d[:, 0:1] * a[None, :, 1] - d[:, 1:2] * a[None, :, 0]) / den
        ok = (np.abs(den) > 1e-12) & (t > 1e-9) & (s >= 0.0) & (s <= 1.0)
        t = np.where(ok, t, np.inf)
        best = np.minimum(best, t.min(axis=1))
    return best


class Lidar:
    """Simulated scanner; `scan` returns one revolution taken from a position.

    The revolution is treated as instantaneous (motion during the 0.1 s revolution is ignored).
    """

    def __init__(self, config: LidarConfig | None = None, seed: int = 0) -> None:
        self.config = config or LidarConfig()
        self.rng = np.random.default_rng(seed)

    def scan(self, origin: np.ndarray, scene: Scene) -> Scan:
        """Scan `scene` from `origin` (x, y[, ...]); noisy ranges, NaN where out of range."""
        cfg = self.config
        angles = cfg.angles()
        r = cast_rays(origin, angles, scene)
        if cfg.noise_std > 0:
            r = r + self.rng.normal(scale=cfg.noise_std, size=r.shape)
        r = np.where((r >= cfg.range_min) & (r <= cfg.range_max), r, np.nan)
        return Scan(angles=angles, ranges=r, origin=np.asarray(origin, dtype=float)[:2].copy())
