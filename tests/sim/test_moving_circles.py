"""Moving circles in the DSL (``circles(n, moving=True)``) and the flagship's moving-obstacle
build: the predicted constraint at every stage against numpy, the swept bounding box, the
parameter bounds of the velocities, and a closed loop where prediction keeps the margin that
the still-world NMPC loses."""
from pathlib import Path

import numpy as np
import pytest

import codegen
from sim.loop import RunConfig, run_scenario
from sim.scene import load_scenario

from support import ROOT

TS, N = 0.05, 40


@pytest.fixture(scope="module")
def moving_final(uav):
    return uav.make_problem(moving_circles=True).finalize()


@pytest.fixture(scope="module")
def moving_folder(tmp_path_factory, uav):
    return codegen.build(uav.make_problem(name="uav_nav_moving", moving_circles=True),
                         out=tmp_path_factory.mktemp("moving"))


def random_moving_instance(rng, uav, k_circles=3):
    x0 = [0.0, float(rng.uniform(-0.3, 0.3)), 1.0, float(rng.uniform(0, 1.5)), 0.0, 0.0, 0.0, 0.0]
    goal = [6.0, float(rng.uniform(-0.5, 0.5)), 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    circles = [[float(rng.uniform(1.0, 5.0)), float(rng.uniform(-2.0, 2.0)), float(rng.uniform(0.5, 0.8)),
                float(rng.uniform(-1.5, 1.5)), float(rng.uniform(-1.5, 1.5))] for _ in range(k_circles)]
    return uav.parameter(x0, goal, circles=circles, moving=True)


def test_layout_and_manifest(moving_folder):
    import json
    man = json.loads((Path(moving_folder) / "manifest.json").read_text())
    blocks = {b["name"]: b for b in man["parameters"]}
    assert man["np"] == 87
    assert (blocks["circles"]["offset"], blocks["circles"]["size"], blocks["circles"]["item"]) == (22, 25, 5)
    assert blocks["circles"]["fields"] == ["cx", "cy", "r", "vx", "vy"]
    assert blocks["segments"]["offset"] == 47
    assert blocks["circles"]["upper"][3:5] == [100.0, 100.0] and blocks["circles"]["lower"][3:5] == [-100.0, -100.0]


def test_predicted_constraint_against_numpy(moving_final, uav):
    # h and the violation measure of every moving circle at every stage k, evaluated by the
    # whole-horizon CasADi functions, against numpy with the centre (cx, cy) + (k + 1) Ts (vx, vy)
    H = moving_final.horizon_functions()
    per_stage = moving_final.nh_stage
    labels = [c["label"] for c in moving_final.constraint_layout]
    circle_sets = [j for j, lab in enumerate(labels) if lab.startswith("circles(circles, moving)")]
    assert len(circle_sets) == 5
    offsets = [moving_final.constraint_layout[j]["offset"] for j in circle_sets]
    rng = np.random.default_rng(11)
    backoff = uav.FORMULATIONS["default"]["obstacle_backoff"] + uav.MOVING_BACKOFF  # 6 cm
    for _ in range(8):
        p = np.array(random_moving_instance(rng, uav, k_circles=5))
        z = np.tile([9.81, 0.0, 0.0], N) + rng.normal(scale=[0.5, 0.1, 0.1], size=(N, 3)).reshape(-1)
        z = np.clip(z, np.tile(uav.U_MIN, N), np.tile(uav.U_MAX, N))
        h = np.asarray(H["h"](z, p)).reshape(N, per_stage)
        m = np.asarray(H["measure"](z, p)).reshape(N, per_stage)
        pos = uav.rollout(p, z)[:, :2]
        for c, off in enumerate(offsets):
            cx, cy, r, vx, vy = p[22 + 5 * c: 27 + 5 * c]
            k = np.arange(N)
            centre = np.column_stack([cx + (k + 1) * TS * vx, cy + (k + 1) * TS * vy])
            assert np.allclose(centre, uav.moving_centres(p[22 + 5 * c: 27 + 5 * c]))
            d2 = np.sum((pos - centre) ** 2, axis=1)
            np.testing.assert_allclose(h[:, off], (r + backoff) ** 2 - d2, rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(m[:, off], r - np.sqrt(d2), rtol=1e-9, atol=1e-9)


def test_solver_meets_the_predicted_constraints(moving_folder, uav):
    solver = codegen.load(moving_folder)
    solver.set_settings(time_budget_ms=0)  # statuses independent of the machine's load
    rng = np.random.default_rng(5)
    met = 0
    for _ in range(12):
        p = random_moving_instance(rng, uav)
        r = solver.solve(p)
        v = uav.violations(p, r.solution, moving=True)
        if r.exit_status == "Converged" or r.constraints_met:
            assert v["obstacles"] <= 1e-3 and v["rate"] <= 1e-6 and v["box"] <= 1e-9, (r.exit_status, v)
            met += 1
        # the solver's own measure agrees with numpy's
        assert r.group_violations["obstacles"] == pytest.approx(v["obstacles"], abs=1e-6)
    assert met >= 10


def test_bounding_box_covers_the_swept_path(moving_folder, uav):
    # a circle 6 m ahead coming at 2.5 m/s: its box at t = 0 is far from every predicted position,
    # its swept box is not. Planned as standing, the path runs into where it will be; planned as
    # moving, the plan keeps out
    solver = codegen.load(moving_folder)
    solver.set_settings(time_budget_ms=0)  # the status must not depend on the machine's load
    x0 = [0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0]
    goal = [8.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    moving = [6.0, 0.1, 0.7, -2.5, 0.0]
    p_still = uav.parameter(x0, goal, circles=[moving[:3] + [0.0, 0.0]], moving=True)
    p_moving = uav.parameter(x0, goal, circles=[moving], moving=True)
    still = solver.solve(p_still)
    assert uav.violations(p_moving, still.solution, moving=True)["obstacles"] > 0.1
    r = solver.solve(p_moving)
    assert r.exit_status == "Converged"
    assert uav.violations(p_moving, r.solution, moving=True)["obstacles"] <= 1e-3
    assert r.group_violations["obstacles"] <= 1e-3


def test_velocity_bounds_name_the_slot(moving_folder, uav):
    solver = codegen.load(moving_folder)
    p = uav.parameter([0.0] * 2 + [1.0] + [0.0] * 5, circles=[[2.0, 0.0, 0.5, 0.0, 0.0], [3.0, 0.0, 0.5, 0.0, 150.0]],
                      moving=True)
    with pytest.raises(codegen.SolverError, match=r"circles slot 1 \(vy\)"):
        solver.solve(p)


def test_dsl_errors_name_the_field():
    def prob():
        pr = codegen.Problem("m", nx=2, nu=1, horizon=5, ts=0.1)
        pr.parameter("x0", 2)
        return pr
    with pytest.raises(codegen.ProblemError, match="circles: moving"):
        prob().circles(2, moving="yes")
    with pytest.raises(codegen.ProblemError, match="circles: max_speed"):
        prob().circles(2, moving=True, max_speed=-1.0)
    with pytest.raises(codegen.ProblemError, match="circles: backoff"):
        prob().circles(2, moving=True, backoff=-0.1)


def test_closed_loop_crossing_prediction_keeps_the_margin(tmp_path_factory):
    # a cylinder crossing the path at 1 m/s, ideal perception: the NMPC that takes every instant
    # as a still world steers round where the cylinder is and runs into where it goes; the
    # moving-obstacle build keeps the 0.4 m margin
    from sim.solvers import load_solver
    d = tmp_path_factory.mktemp("generated_moving")
    solvers = {"nav": load_solver("nav", d), "nav_moving": load_solver("nav_moving", d)}
    sc = load_scenario(ROOT / "scenarios" / "crossing.json")
    cfg = dict(perception="ideal", max_time_s=6.0)
    static = run_scenario(sc, RunConfig(controller="nmpc-static", **cfg), solvers=solvers).summary
    moving = run_scenario(sc, RunConfig(controller="nmpc", **cfg), solvers=solvers).summary
    assert static["min_clearance_moving_m"] < 0.4 - 0.02 or static["collision"]
    assert not moving["collision"] and moving["min_clearance_moving_m"] >= 0.4
    assert moving["controller"] == "nmpc" and static["controller"] == "nmpc-static"
