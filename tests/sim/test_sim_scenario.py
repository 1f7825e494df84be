"""Scenario files and their validation; scene geometry."""
import copy
import json

import numpy as np
import pytest

from sim.scene import ScenarioError, Scene, load_scenario, scenario_from_dict

from support import ROOT

SCEN = ROOT / "scenarios"

GOOD = {"name": "t", "start": [0, 0, 1], "goal": [6, 0, 1], "circles": [[3.0, 0.1, 0.3]],
        "segments": [[2.0, -1.5, 2.0, -0.1]], "polygons": [[[4, 1], [5, 1], [5, 2]]], "max_time_s": 20}


def test_shipped_scenarios_load():
    cyl = load_scenario(SCEN / "cylinder.json")
    assert np.allclose(cyl.scene.circles, [[3.0, 0.1, 0.3]]) and np.allclose(cyl.goal, [6, 0, 1])
    tw = load_scenario(SCEN / "two_walls.json")
    assert np.allclose(tw.scene.segments, [[2.0, -1.5, 2.0, -0.1], [4.0, 0.1, 4.0, 1.5]])
    op = load_scenario(SCEN / "opening.json")
    assert np.allclose(op.start, [0, 1.5, 1]) and np.allclose(op.goal, [6, -1.5, 1])
    assert np.allclose(op.scene.segments, [[3.0, -3.0, 3.0, -0.6], [3.0, 0.6, 3.0, 3.0]])
    cl = load_scenario(SCEN / "cluttered.json")
    assert len(cl.scene.circles) > 5 and len(cl.scene.segments) > 10


def test_round_trip():
    sc = scenario_from_dict(GOOD)
    again = scenario_from_dict(json.loads(json.dumps(sc.to_dict())))
    assert np.allclose(again.scene.polygons[0], sc.scene.polygons[0])


def broken(**changes):
    d = copy.deepcopy(GOOD)
    for k, v in changes.items():
        if v is None:
            d.pop(k)
        else:
            d[k] = v
    return d


@pytest.mark.parametrize("data, field", [
    (broken(goal=None), "goal"),
    (broken(start=None), "start"),
    (broken(name=None), "name"),
    (broken(max_time_s=None), "max_time_s"),
    (broken(start=[0, 0]), "start"),
    (broken(goal=[6, 0, "a"]), r"goal\[2\]"),
    (broken(circles=[[3.0, 0.1, -0.3]]), r"circles\[0\]"),
    (broken(circles=[[3.0, 0.1, 0.0]]), r"circles\[0\]"),
    (broken(circles=[[3.0, 0.1]]), r"circles\[0\]"),
    (broken(segments=[[2.0, -1.5, 2.0]]), r"segments\[0\]"),
    (broken(segments="wall"), "segments"),
    (broken(polygons=[[[0, 5], [1, 5]]]), r"polygons\[0\]"),
    (broken(polygons=[[[0, 5], [1, 5], [2, 5]]]), r"polygons\[0\]"),
    (broken(max_time_s=-1), "max_time_s"),
    (broken(goal=[3.0, 0.1, 1.0]), "goal"),              # inside the cylinder
    (broken(goal=[3.0, 0.5, 1.0]), "goal"),              # closer than the UAV radius
    (broken(goal=[4.5, 1.2, 1.0]), "goal"),              # inside the polygon
    (broken(start=[2.0, -1.0, 1.0]), "start"),           # on the wall
    (broken(colour="red"), "colour"),
    ([1, 2], "scenario"),
])
def test_validation_names_the_field(data, field):
    with pytest.raises(ScenarioError, match=field):
        scenario_from_dict(data)


def test_load_errors(tmp_path):
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ScenarioError, match="not valid JSON"):
        load_scenario(bad)


def test_clearance_geometry():
    scene = Scene(circles=[[0, 0, 1.0]], segments=[[3, -1, 3, 1]], polygons=[[[10, 0], [12, 0], [12, 2], [10, 2]]])
    pts = np.array([[2.0, 0.0], [0.0, 0.5], [3.0, 2.0], [11.0, 1.0], [9.0, 1.0]])
    c = scene.clearance(pts)
    assert c[0] == pytest.approx(1.0)
    assert c[1] == pytest.approx(-0.5)
    assert c[2] == pytest.approx(1.0)
    assert c[3] < 0
    assert c[4] == pytest.approx(1.0)
