"""Moving obstacles in the simulator: scenario files, geometry at each instant, the circle
tracker against the truth, slot packing with velocities."""
import copy

import numpy as np
import pytest

from sim.lidar import LidarConfig
from sim.perception import (UNUSED_MOVING_CIRCLE, IdealPerception, LidarPerception, Obstacles,
                            select_obstacles)
from sim.scene import MovingCircle, ScenarioError, Scene, load_scenario, scenario_from_dict
from sim.tracking import CircleTracker, TrackerConfig

from support import ROOT

SCEN = ROOT / "scenarios"
MOVING = ("crossing", "head_on", "overtaking", "crossers_wall")

GOOD = {"name": "m", "start": [0, 0, 1], "goal": [8, 0, 1],
        "moving_circles": [{"radius": 0.3, "path": [[1.0, 3.0, -2.0], [3.0, 3.0, 2.0], [5.0, 5.0, 2.0]]}],
        "max_time_s": 20}


def with_moving(**changes):
    d = copy.deepcopy(GOOD)
    d["moving_circles"][0].update(changes)
    return d


@pytest.mark.parametrize("name", MOVING)
def test_shipped_moving_scenarios_load(name):
    sc = load_scenario(SCEN / f"{name}.json")
    assert sc.scene.moving and all(m.radius > 0 for m in sc.scene.moving)
    again = scenario_from_dict(sc.to_dict())
    assert np.array_equal(again.scene.moving[0].path, sc.scene.moving[0].path)


def test_piecewise_linear_path_holds_its_ends():
    m = scenario_from_dict(GOOD).scene.moving[0]
    assert np.allclose(m.position(0.0), [3.0, -2.0])  # before t0: at the first point
    assert np.allclose(m.position(2.0), [3.0, 0.0])
    assert np.allclose(m.position(4.0), [4.0, 2.0])
    assert np.allclose(m.position(9.0), [5.0, 2.0])  # after the last time: holds the last point
    assert np.allclose(m.position(np.array([1.0, 2.5])), [[3.0, -2.0], [3.0, 1.0]])
    assert np.allclose(m.velocity(2.0), [0.0, 2.0]) and np.allclose(m.velocity(4.0), [1.0, 0.0])
    assert np.allclose(m.velocity(0.5), 0.0) and np.allclose(m.velocity(5.0), 0.0)


@pytest.mark.parametrize("data, field", [
    (with_moving(path=[[0.0, 3.0, -2.0], [2.0, 3.0, 0.0], [1.5, 3.0, 1.0]]), "moving_circles[0].path[2]"),
    (with_moving(path=[[0.0, 3.0, -2.0], [0.0, 3.0, 0.0]]), "moving_circles[0].path[1]"),
    (with_moving(radius=-0.2), "moving_circles[0].radius"),
    (with_moving(radius=0.0), "moving_circles[0].radius"),
    (with_moving(path=[]), "moving_circles[0].path"),
    (with_moving(path=[[0.0, 3.0]]), "moving_circles[0].path[0]"),
    (with_moving(path=[[0.0, 3.0, "x"]]), "moving_circles[0].path[0][2]"),
    (with_moving(speed=1.0), "moving_circles[0].speed"),
    ({**GOOD, "moving_circles": [[3.0, 0.0, 0.3]]}, "moving_circles[0]"),
    ({**GOOD, "moving_circles": {"radius": 0.3}}, "moving_circles"),
    # a moving circle on the start at t = 0
    ({**GOOD, "moving_circles": [{"radius": 0.3, "path": [[0.0, 0.2, 0.0], [5.0, 0.2, 5.0]]}]}, "start"),
])
def test_scenario_errors_name_the_field(data, field):
    with pytest.raises(ScenarioError) as e:
        scenario_from_dict(data)
    assert str(e.value).startswith(field + ":"), str(e.value)


def test_missing_radius_is_named():
    d = copy.deepcopy(GOOD)
    del d["moving_circles"][0]["radius"]
    with pytest.raises(ScenarioError, match=r"^moving_circles\[0\]\.radius: missing field"):
        scenario_from_dict(d)


def test_ray_caster_and_clearance_see_the_circle_where_it_is():
    m = MovingCircle(0.5, [[0.0, 3.0, -3.0], [6.0, 3.0, 3.0]])  # 1 m/s along +y at x = 3
    scene = Scene(segments=[[-2.0, -5.0, -2.0, 5.0]], moving=[m])
    per = LidarPerception(scene, LidarConfig(beams=720, noise_std=0.0))
    for t, seen in ((0.0, False), (3.0, True)):
        per.next_scan_t = t
        per.update(t, np.zeros(2), np.zeros(2))
        r = per.last_scan.ranges[0]  # the beam along +x
        if seen:
            assert r == pytest.approx(2.5, abs=1e-9)
        else:
            assert np.isnan(r) or r > 20
    pts = np.array([[3.0, 1.0], [3.0, 1.0]])
    assert np.allclose(scene.moving_clearance(pts, np.array([4.0, 1.0])), [-0.5, 2.5])  # inside at t = 4
    assert scene.clearance_at(np.array([3.0, 1.0]), 3.0) == pytest.approx(0.5)
    assert scene.clearance(np.array([3.0, 1.0])) == pytest.approx(5.0)  # the still wall only
    ideal = IdealPerception(scene).update(3.0, np.zeros(2), np.zeros(2))
    assert np.allclose(ideal.circles, [[3.0, 0.0, 0.5]]) and np.allclose(ideal.velocities, [[0.0, 1.0]])


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("velocity", [(1.0, 0.0), (0.0, -1.2), (-0.7, 0.7), (0.4, 0.3)])
def test_tracker_velocity_after_one_second_of_scans(seed, velocity):
    # a cylinder at constant velocity, 2-4 m away, the default LiDAR (RPLiDAR-A3: 1 cm noise, 10 Hz)
    v = np.array(velocity)
    c0 = np.array([3.0, 0.8]) + 0.3 * np.array([np.cos(seed), np.sin(seed)])
    m = MovingCircle(0.3, [[0.0, *c0], [10.0, *(c0 + 10.0 * v)]])
    per = LidarPerception(Scene(moving=[m]), seed=seed, tracking=True)
    for k in range(21):  # 0 .. 1 s at 20 Hz: 11 scans
        obs = per.update(0.05 * k, np.zeros(2), np.zeros(2))
    assert len(obs.circles) == 1 and len(per.tracker.tracks) == 1
    assert np.linalg.norm(obs.velocities[0] - v) <= 0.1
    assert np.linalg.norm(obs.circles[0, :2] - m.position(1.0)) <= 0.03
    pos_err, vel_err = per.track_errors(1.0)
    assert vel_err == pytest.approx(np.linalg.norm(obs.velocities[0] - v))
    assert pos_err <= 0.03


def test_tracker_starts_confirms_and_drops_tracks():
    trk = CircleTracker(TrackerConfig(confirm_hits=3, max_misses=3))
    a = np.array([2.0, 0.0, 0.3])
    b = np.array([0.0, 3.0, 0.4])
    for k in range(5):  # a moves at 1 m/s along x, b stands
        trk.update(0.1 * k, [a + [0.1 * k, 0.0, 0.0], b])
    assert len(trk.tracks) == 2 and all(trk.confirmed(tr) for tr in trk.tracks)
    circ, vel = trk.circles(0.45)
    ia = int(np.argmin(np.linalg.norm(circ[:, :2] - [2.45, 0.0], axis=1)))
    assert np.allclose(vel[ia], [1.0, 0.0], atol=0.05) and np.allclose(vel[1 - ia], 0.0, atol=0.05)
    assert circ[ia, 0] == pytest.approx(2.45, abs=0.02)  # predicted to the time asked for
    ids = sorted(tr.id for tr in trk.tracks)
    # b disappears: coasts for two scans, dropped at the third miss; a new detection far away
    # starts a tentative track that reports zero velocity
    for k in range(5, 8):
        trk.update(0.1 * k, [a + [0.1 * k, 0.0, 0.0], [-3.0, -3.0, 0.2]] if k == 7 else [a + [0.1 * k, 0.0, 0.0]])
        if k < 7:
            assert len(trk.tracks) == 2
    live = {tr.id for tr in trk.tracks}
    assert ids[0] in live or ids[1] in live
    assert len(trk.tracks) == 2  # a and the new one; b dropped
    circ, vel = trk.circles(0.7)
    new = int(np.argmin(np.linalg.norm(circ[:, :2] - [-3.0, -3.0], axis=1)))
    assert np.allclose(vel[new], 0.0)
    # a single miss drops a tentative track
    trk.update(0.8, [a + [0.8, 0.0, 0.0]])
    assert len(trk.tracks) == 1


def test_tracker_config_errors_name_the_field():
    for bad, field in ((dict(meas_std=0.0), "meas_std"), (dict(gate_probability=1.0), "gate_probability"),
                       (dict(confirm_hits=0), "confirm_hits")):
        with pytest.raises(ValueError, match=field):
            CircleTracker(TrackerConfig(**bad))


def test_moving_slots_pack_velocities_and_keep_an_approaching_circle():
    obs = Obstacles(circles=[[6.0, 0.0, 0.3], [2.0, 2.5, 0.3]], velocities=[[-2.0, 0.0], [0.0, 0.0]])
    circ, _ = select_obstacles(np.zeros(2), obs, 3, 0, moving=True, horizon_s=2.0)
    assert circ.shape == (3, 5)
    # the circle 5.7 m away closes in at 2 m/s: within 3 m of the UAV along its 2 s path, kept
    # first (its swept distance is 1.7 m, the standing one's 2.9 m)
    assert np.allclose(circ[0], [6.0, 0.0, 0.7, -2.0, 0.0])
    assert np.allclose(circ[1], [2.0, 2.5, 0.7, 0.0, 0.0])
    assert np.allclose(circ[2], UNUSED_MOVING_CIRCLE)
    still, _ = select_obstacles(np.zeros(2), obs, 3, 0)  # a still-world build: 3 numbers, far one left out
    assert still.shape == (3, 3) and np.allclose(still[0], [2.0, 2.5, 0.7]) and still[1, 2] == 0.0
    assert np.allclose(obs.frozen().velocities, 0.0)
