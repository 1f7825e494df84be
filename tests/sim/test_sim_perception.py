"""LiDAR ray casting, obstacle extraction, selection and parameter packing."""
import numpy as np
import pytest

from sim.lidar import Lidar, LidarConfig, cast_rays
from sim.perception import (UNUSED_CIRCLE, UNUSED_SEGMENT, ExtractorConfig, Obstacles, ParameterLayout,
                            extract_obstacles, fit_circle, select_obstacles)
from sim.scene import Scene


def scan_of(scene, origin, noise=0.0, beams=720, seed=0):
    lidar = Lidar(LidarConfig(beams=beams, noise_std=noise), seed=seed)
    return lidar.scan(np.asarray(origin, float), scene)


def extract(scene, origin, noise=0.0, beams=720, seed=0):
    return extract_obstacles(scan_of(scene, origin, noise, beams, seed), ExtractorConfig(range_noise_std=noise))


def match_segment(found, true):
    """Smallest end-point error of the found segments against one true segment (either direction)."""
    best = np.inf
    for s in found:
        e1 = max(np.linalg.norm(s[:2] - true[:2]), np.linalg.norm(s[2:] - true[2:]))
        e2 = max(np.linalg.norm(s[:2] - true[2:]), np.linalg.norm(s[2:] - true[:2]))
        best = min(best, e1, e2)
    return best


def test_ray_casting_exact_distances():
    scene = Scene(circles=[[3.0, 0.0, 0.5]], segments=[[-2.0, -5.0, -2.0, 5.0]])
    r = cast_rays(np.zeros(2), np.array([0.0, np.pi, np.pi / 2]), scene)
    assert r[0] == pytest.approx(2.5)
    assert r[1] == pytest.approx(2.0)
    assert np.isinf(r[2])


def test_ray_casting_polygon_and_range_limit():
    scene = Scene(polygons=[[[1.0, -1.0], [2.0, -1.0], [2.0, 1.0], [1.0, 1.0]]])
    scan = Lidar(LidarConfig(beams=4, noise_std=0.0, range_max=25.0)).scan(np.zeros(2), scene)
    assert scan.ranges[0] == pytest.approx(1.0)
    assert np.isnan(scan.ranges[1:]).all()
    far = Lidar(LidarConfig(beams=4, noise_std=0.0, range_max=0.5)).scan(np.zeros(2), scene)
    assert np.isnan(far.ranges).all()


def test_noise_is_seeded():
    scene = Scene(circles=[[3.0, 0.0, 0.5]])
    a = scan_of(scene, [0, 0], noise=0.02, seed=3).ranges
    b = scan_of(scene, [0, 0], noise=0.02, seed=3).ranges
    c = scan_of(scene, [0, 0], noise=0.02, seed=4).ranges
    assert np.array_equal(a, b, equal_nan=True)
    assert not np.array_equal(a, c, equal_nan=True)


@pytest.mark.parametrize("noise, tol_c, tol_r", [(0.0, 0.005, 0.005), (0.01, 0.04, 0.04), (0.02, 0.06, 0.06)])
@pytest.mark.parametrize("circle", [(3.0, 0.1, 0.3), (1.5, -1.0, 0.2), (-2.0, 2.0, 0.5)])
def test_extractor_recovers_circles(circle, noise, tol_c, tol_r):
    # tolerances: centre and radius within 5 mm noise-free, 4 cm at sigma = 1 cm, 6 cm at 2 cm
    scene = Scene(circles=[circle])
    for seed in range(3):
        obs = extract(scene, [0.0, 0.0], noise=noise, seed=seed)
        assert len(obs.circles) == 1, obs
        assert len(obs.segments) == 0
        cx, cy, r = obs.circles[0]
        assert np.hypot(cx - circle[0], cy - circle[1]) < tol_c
        assert abs(r - circle[2]) < tol_r


def test_fit_circle_on_an_exact_arc():
    a = np.linspace(-1.0, 1.0, 15)
    pts = np.column_stack([2.0 + 0.4 * np.cos(a + np.pi), -1.0 + 0.4 * np.sin(a + np.pi)])
    c, r, rms = fit_circle(pts)
    assert np.allclose(c, [2.0, -1.0], atol=1e-8) and r == pytest.approx(0.4) and rms < 1e-9


@pytest.mark.parametrize("noise, tol", [(0.0, 0.05), (0.01, 0.08)])
@pytest.mark.parametrize("seg", [(2.0, -1.5, 2.0, -0.1),      # vertical wall
                                 (4.0, 0.1, 4.0, 1.5),        # vertical wall
                                 (-1.0, 1.2, 2.0, 1.2),       # horizontal wall
                                 (1.0, -2.0, 3.0, 0.0)])      # slanted wall
def test_extractor_recovers_segments(seg, noise, tol):
    # end points within 5 cm noise-free (beam spacing at grazing incidence), 8 cm at sigma = 1 cm
    scene = Scene(segments=[seg])
    obs = extract(scene, [0.0, 0.0], noise=noise, seed=1)
    assert len(obs.circles) == 0
    assert match_segment(obs.segments, np.array(seg)) < tol
    # one wall, one segment
    assert len(obs.segments) == 1


def test_extractor_paper_scenes_and_corner():
    scene = Scene(segments=[[3.0, -3.0, 3.0, -0.6], [3.0, 0.6, 3.0, 3.0]])
    obs = extract(scene, [1.0, 1.0], noise=0.01)
    for seg in scene.segments:
        assert match_segment(obs.segments, seg) < 0.08
    # an L-shaped corner is split into its two legs, not taken for a circle
    corner = Scene(segments=[[2.0, -1.0, 2.0, 1.0], [2.0, 1.0, 0.0, 1.0]])
    obs = extract(corner, [0.5, 0.0], noise=0.005)
    assert len(obs.circles) == 0
    for seg in corner.segments:
        assert match_segment(obs.segments, seg) < 0.08


def test_extractor_mixed_scene_separates_objects():
    scene = Scene(circles=[[2.0, 0.0, 0.25], [0.0, -2.5, 0.3]], segments=[[-1.0, 2.0, 3.0, 2.0]])
    obs = extract(scene, [0.0, 0.0], noise=0.01, seed=2)
    assert len(obs.circles) == 2
    for c in scene.circles:
        d = np.min(np.linalg.norm(obs.circles[:, :2] - c[:2], axis=1))
        assert d < 0.05
    assert match_segment(obs.segments, scene.segments[0]) < 0.1


def test_extractor_keeps_every_return():
    # a far, tiny object gives one or two returns: still reported (as a short segment)
    scene = Scene(circles=[[10.0, 0.0, 0.03]])
    obs = extract(scene, [0.0, 0.0], noise=0.0)
    assert len(obs.circles) + len(obs.segments) >= 1
    assert np.isnan(scan_of(Scene(), [0, 0]).ranges).all()
    assert len(extract(Scene(), [0, 0]).segments) == 0


def test_selection_more_obstacles_than_slots():
    p = np.array([0.0, 0.0])
    # 8 circles at surface distances 0.5, 1.0, ..., 4.0 (shuffled); 14 segments at 0.25 ... 3.5
    surf = np.arange(1, 9) * 0.5
    order = np.array([5, 2, 7, 0, 3, 6, 1, 4])
    circles = np.array([[s + 0.3, 0.0, 0.3] for s in surf[order]])
    dseg = np.arange(1, 15) * 0.25
    order_s = np.array([13, 4, 0, 9, 2, 11, 6, 1, 12, 3, 8, 10, 5, 7])
    segs = np.array([[-1.0, d, 1.0, d] for d in dseg[order_s]])
    circ, seg = select_obstacles(p, Obstacles(circles, segs), n_circles=5, n_segments=10)
    assert circ.shape == (5, 3) and seg.shape == (10, 4)
    got = np.linalg.norm(circ[:, :2], axis=1) - 0.3
    assert np.allclose(got, surf[:5])                                    # nearest first, 5 kept
    assert np.allclose(circ[:, 2], 0.3 + 0.4)                            # r = r_real + d_s
    assert np.allclose(seg[:, 1], dseg[:10])                             # nearest first, 10 kept
    # within 3 m only: with only obstacles beyond 3 m of a position, all slots are padding
    circ, seg = select_obstacles(np.array([-10.0, 0.0]), Obstacles(circles, segs), 5, 10)
    assert np.allclose(circ, UNUSED_CIRCLE) and np.allclose(seg, UNUSED_SEGMENT)


def test_selection_pads_and_filters_by_radius():
    obs = Obstacles([[1.0, 0.0, 0.2], [5.0, 0.0, 0.2]], [[0.0, 2.0, 1.0, 2.0], [0.0, 3.5, 1.0, 3.5]])
    circ, seg = select_obstacles(np.zeros(2), obs, 5, 10)
    assert np.allclose(circ[0], [1.0, 0.0, 0.6])
    assert np.allclose(circ[1:], UNUSED_CIRCLE)
    assert circ[1:, 2].max() == 0.0
    assert np.allclose(seg[0], [0.0, 2.0, 1.0, 2.0])
    assert np.allclose(seg[1:], UNUSED_SEGMENT)
    c0, s0 = select_obstacles(np.zeros(2), obs, 0, 0)
    assert c0.shape == (0, 3) and s0.shape == (0, 4)


FLAGSHIP_BLOCKS = [{"name": "x0", "offset": 0, "size": 8}, {"name": "xref", "offset": 8, "size": 8},
                   {"name": "uref", "offset": 16, "size": 3}, {"name": "uprev", "offset": 19, "size": 3},
                   {"name": "circles", "offset": 22, "size": 15}, {"name": "segments", "offset": 37, "size": 40}]


def test_parameter_layout_packs_by_blocks():
    lay = ParameterLayout(FLAGSHIP_BLOCKS, 77)
    assert lay.count("circles", 3) == 5 and lay.count("segments", 4) == 10
    circ, seg = select_obstacles(np.zeros(2), Obstacles([[1.0, 0.0, 0.2]]), 5, 10)
    p = lay.pack(x0=np.arange(8.0), xref=np.ones(8), uref=[9.81, 0, 0], uprev=[9.0, 0.1, -0.1],
                 circles=circ, segments=seg)
    assert p.shape == (77,)
    assert np.array_equal(p[:8], np.arange(8.0))
    assert np.allclose(p[22:25], [1.0, 0.0, 0.6])
    assert np.allclose(p[37:41], UNUSED_SEGMENT)
    with pytest.raises(ValueError, match="circles"):
        lay.pack(x0=np.zeros(8), xref=np.zeros(8), uref=np.zeros(3), uprev=np.zeros(3),
                 circles=np.zeros(12), segments=seg)
    with pytest.raises(ValueError, match="segments"):
        lay.pack(x0=np.zeros(8), xref=np.zeros(8), uref=np.zeros(3), uprev=np.zeros(3), circles=circ)
    track = ParameterLayout(FLAGSHIP_BLOCKS[:4], 22)
    assert track.count("circles", 3) == 0
    p = track.pack(x0=np.zeros(8), xref=np.zeros(8), uref=np.zeros(3), uprev=np.zeros(3),
                   circles=np.zeros((0, 3)), segments=np.zeros((0, 4)))
    assert p.shape == (22,)


def test_lidar_perception_on_a_polygon_scans_at_its_rate():
    from sim.perception import LidarPerception
    poly = [[2.0, -1.0], [3.0, -1.0], [3.0, 1.0], [2.0, 1.0]]
    per = LidarPerception(Scene(polygons=[poly]), LidarConfig(noise_std=0.005, scan_rate_hz=10.0), seed=0)
    first = per.update(0.0, np.zeros(2), np.zeros(2))
    assert len(first.circles) == 0
    # the facing edge x = 2 is found; the hidden edges are not
    assert match_segment(first.segments, np.array([2.0, -1.0, 2.0, 1.0])) < 0.08
    assert np.all(first.segments[:, [0, 2]] < 2.2)
    scan0 = per.last_scan
    assert per.update(0.05, np.zeros(2), np.zeros(2)) is first and per.last_scan is scan0   # held
    per.update(0.1, np.zeros(2), np.zeros(2))
    assert per.last_scan is not scan0                                                       # new scan
