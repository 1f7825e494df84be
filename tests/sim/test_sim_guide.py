"""The global guide (sim/guide.py): the map of what has been seen, the planner's margins checked
geometrically, replanning, the escape as fallback, and closed loops with the generated flagship on
the trap fields (where the reactive NMPC stalls) and the paper's three scenarios."""
import json
import subprocess
import sys

import numpy as np
import pytest

from sim.controllers import NmpcController
from sim.guide import GuideConfig, GuideSupervisor, ObstacleMap, plan_guide, rectangle_distance
from sim.loop import RunConfig, make_controller, run_scenario
from sim.perception import Obstacles
from sim.scene import load_scenario
from sim.solvers import solvers_available

from support import ROOT
from support.closed_loop import SCEN, FakeSolver
PAPER = ("cylinder", "two_walls", "opening")
TRAPS = ("u_trap", "pocket_field")
CLEAR = GuideConfig().clearance_m
#: the clearance a closed loop must keep (the 0.4 m safety distance less 2 cm, as the tuning's feasibility)
MIN_CLEARANCE = 0.38


def margin_distance(points, circles, segments):
    """The margin distance, written here apart from sim.guide: to a circle's surface, and for a
    segment the larger of the distance beyond its ends along it and the distance across it."""
    pts = np.atleast_2d(points)
    best = np.full(len(pts), np.inf)
    for cx, cy, r in circles:
        best = np.minimum(best, np.hypot(pts[:, 0] - cx, pts[:, 1] - cy) - r)
    for x0, y0, x1, y1 in segments:
        L = np.hypot(x1 - x0, y1 - y0)
        ux, uy = ((x1 - x0) / L, (y1 - y0) / L) if L > 1e-9 else (1.0, 0.0)
        rx, ry = pts[:, 0] - 0.5 * (x0 + x1), pts[:, 1] - 0.5 * (y0 + y1)
        along, across = np.abs(rx * ux + ry * uy), np.abs(-rx * uy + ry * ux)
        best = np.minimum(best, np.maximum(along - 0.5 * L, across))
    return best


def sample_path(path, step=1e-3):
    pts = [path[:1]]
    for a, b in zip(path[:-1], path[1:]):
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / step)) + 1)
        pts.append(a + np.linspace(0, 1, n)[1:, None] * (b - a))
    return np.vstack(pts)


def scene_map(name):
    sc = load_scenario(SCEN / f"{name}.json")
    world = ObstacleMap()
    world.add(sc.start[:2], Obstacles.from_scene(sc.scene))
    return sc, world


# ---------------------------------------------------------------- the map

def test_map_keeps_no_repeats_and_stays_bounded():
    world = ObstacleMap(GuideConfig(max_segments=30, max_circles=3))
    wall = Obstacles(segments=[[2.0, -1.0, 2.0, 1.0]], circles=[[4.0, 0.0, 0.3]])
    assert world.add(np.zeros(2), wall)
    assert len(world.segments) == 1 and len(world.circles) == 1
    rng = np.random.default_rng(0)
    for _ in range(20):  # the same wall and cylinder scanned again with 1 cm noise
        noisy = Obstacles(segments=[[2.0 + rng.normal(0, 0.01), -1.0, 2.0 + rng.normal(0, 0.01), 1.0]],
                          circles=[[4.0 + rng.normal(0, 0.01), rng.normal(0, 0.01), 0.3 + rng.normal(0, 0.01)]])
        assert not world.add(np.zeros(2), noisy)
    assert len(world.segments) == 1 and len(world.circles) == 1
    # the wall seen longer: only the new part is added, and the union covers the whole wall
    # (every point of it within merge_m of a mapped segment)
    assert world.add(np.zeros(2), Obstacles(segments=[[2.0, -1.0, 2.0, 2.0]]))
    assert len(world.segments) == 2
    new = world.segments[1]
    assert new[1] >= 0.9 and new[3] == pytest.approx(2.0)
    ys = np.linspace(-1.0, 2.0, 301)
    d = margin_distance(np.column_stack([np.full_like(ys, 2.0), ys]), [], world.segments)
    assert d.max() <= world.cfg.merge_m + 1e-12
    # moving circles are not mapped; obstacles beyond the map radius are not mapped
    moving = Obstacles(circles=[[1.0, 3.0, 0.3]], velocities=[[0.5, 0.0]])
    assert not world.add(np.zeros(2), moving)
    assert not world.add(np.zeros(2), Obstacles(circles=[[20.0, 0.0, 0.3]]))
    # bounded: the farthest are forgotten
    many = rng.uniform(-6, 6, size=(200, 2))
    world.add(np.zeros(2), Obstacles(segments=np.hstack([many, many + 0.2]),
                                     circles=[[x, 5.0, 0.2] for x in range(-4, 5)]))
    assert len(world.segments) == 30 and len(world.circles) == 3
    kept = np.min(margin_distance(np.zeros((1, 2)), [], world.segments))
    assert kept <= np.min(margin_distance(np.zeros((1, 2)), [], np.hstack([many, many + 0.2]))) + 1e-12


def test_rectangle_distance_by_hand():
    seg = np.array([[0.0, 0.0, 2.0, 0.0]])
    pts = np.array([[1.0, 0.5], [3.0, 0.0], [2.3, 0.4], [-0.1, -0.05], [1.0, 0.0]])
    assert np.allclose(rectangle_distance(pts, seg)[:, 0], [0.5, 1.0, 0.4, 0.1, 0.0])
    assert np.allclose(rectangle_distance(pts, seg)[:, 0], margin_distance(pts, [], seg))


def test_piece_clearance_is_exact():
    """Pieces the map calls clear keep the clearance at every point; those it calls blocked come
    nearer than the clearance somewhere (both checked by sampling every 1 mm)."""
    rng = np.random.default_rng(1)
    circles = np.array([[1.0, 1.0, 0.3], [-1.0, 0.5, 0.2]])
    segments = np.array([[0.0, -1.0, 1.5, -0.5], [-1.5, -1.5, -1.5, 0.0], [0.5, 0.5, 0.5, 0.5]])
    world = ObstacleMap()
    world.circles, world.segments = circles, segments
    a = rng.uniform(-3, 3, size=(300, 2))
    b = rng.uniform(-3, 3, size=(300, 2))
    ok = world.piece_clearance(a, b, CLEAR)
    assert 30 < ok.sum() < 270
    for ai, bi, oki in zip(a, b, ok):
        d = margin_distance(sample_path(np.array([ai, bi])), circles, segments).min()
        assert (d >= CLEAR - 1e-9) if oki else (d < CLEAR + 1e-3), (ai, bi, d)


# ---------------------------------------------------------------- the planner

@pytest.mark.parametrize("name", TRAPS + PAPER + ("cluttered", "wall_across"))
def test_path_clears_every_mapped_obstacle_by_the_margin(name):
    sc, world = scene_map(name)
    path = plan_guide(world, sc.start, sc.goal, GuideConfig())
    assert path is not None
    assert np.linalg.norm(path[0] - sc.start[:2]) < 0.2 and np.allclose(path[-1], sc.goal[:2])
    d = margin_distance(sample_path(path), world.circles, world.segments)
    assert d.min() >= CLEAR - 1e-9, d.min()
    # and against the true scene (ideal perception maps all of it within 8 m)
    assert sc.scene.clearance(sample_path(path)).min() >= CLEAR - 1e-9


def test_no_path_into_a_closed_box():
    world = ObstacleMap()
    box = [[5, -1, 5, 1], [5, 1, 7, 1], [7, 1, 7, -1], [7, -1, 5, -1]]
    world.add(np.array([5.0, 0.0]), Obstacles(segments=box))
    assert plan_guide(world, np.zeros(2), np.array([6.0, 0.0]), GuideConfig()) is None


def _state(x, y):
    s = np.zeros(8)
    s[:3] = x, y, 1.0
    return s


def test_replans_when_a_new_obstacle_blocks_the_path():
    goal = np.array([8.0, 0.0, 1.0])
    solver = FakeSolver(hover_only=True)
    guide = GuideSupervisor(NmpcController(solver, goal), goal)
    wall = Obstacles(segments=[[3.0, -1.2, 3.0, 1.2]])
    out = guide.compute(_state(0, 0), wall)
    assert out.mode == "guide" and len(guide.guide_paths) == 1
    first = guide.path.copy()
    assert not np.allclose(guide.target[:2], goal[:2])           # the carrot, not the goal
    assert np.allclose(solver.calls[-1][0][8:11], guide.target)          # the NMPC's goal parameter is the carrot
    # the same wall again: no new plan
    guide.compute(_state(0, 0), wall)
    assert len(guide.guide_paths) == 1
    # a wall across the path the guide chose (it went round one end of the first wall)
    side = np.sign(first[np.argmax(np.abs(first[:, 1])), 1])
    block = Obstacles(segments=[[3.0, -1.2, 3.0, 1.2], [3.0, 1.2 * side, 3.0, 3.5 * side]])
    guide.compute(_state(0, 0), block)
    assert len(guide.guide_paths) == 2
    second = guide.path
    d = margin_distance(sample_path(second), [], guide.map.segments)
    assert d.min() >= CLEAR - 1e-9
    assert np.sign(second[np.argmax(np.abs(second[:, 1])), 1]) == -side   # round the other end
    assert len(guide.plan_times_ms) == 2 and all(t > 0 for t in guide.plan_times_ms)


def test_replans_when_the_uav_stalls():
    goal = np.array([8.0, 0.0, 1.0])
    guide = GuideSupervisor(NmpcController(FakeSolver(hover_only=True), goal), goal)
    wall = Obstacles(segments=[[3.0, -1.2, 3.0, 1.2]])
    for _ in range(100):   # hovering: no progress along the path
        guide.compute(_state(0, 0), wall)
        if guide.events:
            break
    assert [e["kind"] for e in guide.events] == ["guide_stall"] and len(guide.guide_paths) == 2
    assert guide.cfg.stall_time_s <= guide.events[0]["t"] <= guide.cfg.stall_time_s + 0.1


def test_escape_flies_when_no_path_exists():
    goal = np.array([6.0, 0.0, 1.0])
    guide = GuideSupervisor(NmpcController(FakeSolver(hover_only=True), goal), goal)
    box = Obstacles(segments=[[5, -1, 5, 1], [5, 1, 7, 1], [7, 1, 7, -1], [7, -1, 5, -1]])
    out = guide.compute(_state(0, 0), box)
    assert guide.path is None and out.mode == "goal"            # the escape's mode, towards the goal
    assert [e["kind"] for e in guide.events] == ["guide_no_path"]
    for k in range(60):  # hovering: the escape sees a stall after 2 s and plans its own way
        out = guide.compute(_state(0, 0), box)
    kinds = [e["kind"] for e in guide.events]
    assert "stall" in kinds
    assert len(guide.plan_times_ms) >= 3                         # the guide tried again every second


# ---------------------------------------------------------------- closed loops with the generated flagship

needs_solver = pytest.mark.skipif(not solvers_available(), reason="codegen or examples/uav_nav.py not available")
_cache = {}


@pytest.fixture(scope="module")
def solvers(tmp_path_factory):
    """A private build; no time budget, so that no verdict depends on the machine's load."""
    from sim.solvers import load_solver
    d = tmp_path_factory.mktemp("generated")
    nav = load_solver("nav", d)
    nav.set_settings(time_budget_ms=0)
    _cache["dir"] = d
    return {"nav": nav}


def fly(solvers, name, controller, perception):
    key = (name, controller, perception)
    if key not in _cache:
        sc = load_scenario(SCEN / f"{name}.json")
        ctrl = make_controller(controller, sc.goal, solvers=solvers)
        _cache[key] = (run_scenario(sc, RunConfig(perception=perception), controller=ctrl), ctrl)
    return _cache[key]


@needs_solver
@pytest.mark.parametrize("perception", ["ideal", "lidar"])
@pytest.mark.parametrize("name", TRAPS)
def test_the_guide_leads_out_of_the_trap_where_the_nmpc_stalls(name, perception, solvers):
    alone = fly(solvers, name, "nmpc", perception)[0].summary
    assert alone["stalled"] and not alone["reached"], alone
    res, ctrl = fly(solvers, name, "nmpc+guide", perception)
    s = res.summary
    assert s["controller"] == "nmpc+guide"
    assert s["reached"] and not s["collision"], s
    assert s["min_clearance_m"] >= MIN_CLEARANCE, s
    assert s["guide_plans"] >= 1 and s["guide_time_median_ms"] > 0 and s["guide_time_max_ms"] >= s["guide_time_median_ms"]
    assert res.guide_paths and all(len(p) >= 2 for p in res.guide_paths)
    # every plan cleared the map of its time; the last one clears the final map and the true scene
    last = res.guide_paths[-1]
    assert margin_distance(sample_path(last), ctrl.map.circles, ctrl.map.segments).min() >= CLEAR - 1e-9
    if perception == "ideal":
        assert res.scenario.scene.clearance(sample_path(last)).min() >= CLEAR - 1e-9
    # the map stays small: repeated scans of the same walls are not added again
    assert len(ctrl.map.segments) <= 150 and len(ctrl.map.circles) <= 30


@needs_solver
@pytest.mark.parametrize("perception", ["ideal", "lidar"])
@pytest.mark.parametrize("name", PAPER)
def test_the_paper_scenarios_take_no_longer_with_the_guide(name, perception, solvers):
    alone = fly(solvers, name, "nmpc", perception)[0].summary
    s = fly(solvers, name, "nmpc+guide", perception)[0].summary
    assert alone["reached"] and s["reached"] and not s["collision"], (alone, s)
    assert s["min_clearance_m"] >= MIN_CLEARANCE, s
    assert s["time_to_goal_s"] <= 1.05 * alone["time_to_goal_s"], (s["time_to_goal_s"], alone["time_to_goal_s"])


@needs_solver
def test_cli_run_with_the_guide_draws_its_path(tmp_path, solvers):
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "sim", "run", str(SCEN / "u_trap.json"), "--guide", "--out", str(out),
                        "--generated", str(_cache["dir"]), "--no-progress"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout.strip().splitlines()[-1])
    assert s["controller"] == "nmpc+guide" and s["guide_plans"] >= 1
    for key in ("guide_time_median_ms", "guide_time_max_ms", "solve_time_median_ms", "solve_time_max_ms"):
        assert s[key] is not None
    assert (out / "path.png").stat().st_size > 0


def test_the_path_figure_draws_the_guides_paths(tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    import sim.plots as plots
    from sim.loop import RunResult
    sc, world = scene_map("u_trap")
    first = plan_guide(world, sc.start, sc.goal, GuideConfig())
    second = first + np.array([0.0, 0.1])
    path = np.column_stack([np.linspace(0, 8, 50), np.zeros(50), np.ones(50), np.zeros((50, 5))])
    res = RunResult(summary={"controller": "nmpc+guide"}, log=[], path=path, path_t=np.linspace(0, 10, 50),
                    scenario=sc, guide_paths=[first, second])
    figs = []
    monkeypatch.setattr(plots.plt, "close", lambda fig: figs.append(fig))
    plots.plot_paths([res], tmp_path / "path.png")
    lines = figs[0].axes[0].get_lines()
    last = [ln for ln in lines if "guide's path" in ln.get_label()]
    assert len(last) == 1 and "last of 2 plans" in last[0].get_label()
    assert np.allclose(np.column_stack(last[0].get_data()), second)
    assert any(ln.get_linestyle() == ":" and np.allclose(np.column_stack(ln.get_data()), first) for ln in lines)
    assert (tmp_path / "path.png").stat().st_size > 0
