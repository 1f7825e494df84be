"""The features beyond the paper in closed loop: runtime weights and the sweep, per-group penalty
schedules, capsule walls, the augmented Lagrangian, the safety guard, stall detection and escape,
and the study runner. Solvers are built into a temporary folder (never into generated/)."""
import dataclasses
import json
import math
import subprocess
import sys
import types

import numpy as np
import pytest

from sim.beyond import GROUP_SCHEDULE, run_beyond
from sim.controllers import NmpcController
from sim.loop import GUARD_STATUSES, RunConfig, run_scenario
from sim.perception import Obstacles
from sim.scene import load_scenario
from sim.solvers import solvers_available
from sim.study import RunSpec, execute, max_path_deviation, run_specs
from sim.supervisor import EscapeConfig, EscapeSupervisor, ObstacleMemory, line_of_sight, plan_path
from sim.sweep import grid_points, parse_axis, run_sweep

from support import ROOT

SCEN = ROOT / "scenarios"
PAPER = ("cylinder", "two_walls", "opening")
SHIPPED_PAPER = PAPER + ("cluttered",)

needs_solver = pytest.mark.skipif(not solvers_available(), reason="codegen or examples/uav_nav.py not available")


# ------------------------------------------------------------------ without solvers

def test_grid_axes_and_points():
    a = parse_axis("qx.2=20,40,80")
    assert (a.block, a.start, a.stop, a.values) == ("qx", 2, 3, (20.0, 40.0, 80.0)) and a.key == "qx.2"
    b = parse_axis("qdu.1:3=10,20")
    assert (b.start, b.stop, b.key) == (1, 3, "qdu.1:3")
    assert parse_axis("qu=1,2").key == "qu"
    for bad in ("qx.8=1", "qz.0=1", "qx.0=a", "qx.0=-1", "qx.2", "qx.3:2=1"):
        with pytest.raises(ValueError):
            parse_axis(bad)
    defaults = {"qx": [2.0] * 8, "qu": [5.0, 10.0, 10.0], "qdu": [10.0, 20.0, 20.0]}
    pts = grid_points([a, b], defaults)
    assert len(pts) == 6
    vals, w = pts[-1]
    assert vals == {"qx.2": 80.0, "qdu.1:3": 20.0}
    assert w["qx"][2] == 80.0 and w["qx"][1] == 2.0 and w["qdu"] == [10.0, 20.0, 20.0]
    assert defaults["qx"][2] == 2.0                      # defaults untouched


class WeightedFake:
    """Stand-in solver with weight blocks in its manifest; records the parameter vectors."""

    def __init__(self):
        blocks, off = [], 0
        for name, size in (("x0", 8), ("xref", 8), ("uref", 3), ("uprev", 3), ("circles", 15), ("segments", 40)):
            blocks.append({"name": name, "offset": off, "size": size, "kind": "plain"})
            off += size
        for name, default in (("qx", [2.0] * 8), ("qu", [5.0, 10.0, 10.0]), ("qdu", [10.0, 20.0, 20.0])):
            blocks.append({"name": name, "offset": off, "size": len(default), "kind": "weight", "default": default})
            off += len(default)
        self.manifest = {"nz": 120, "np": off, "nx": 8, "nu": 3, "N": 40, "parameters": blocks}
        self.ps = []

    def solve(self, p, initial_guess=None):
        self.ps.append(np.array(p))
        return types.SimpleNamespace(solution=np.tile([9.81, 0.0, 0.0], 40), exit_status="Converged", cost=0.0,
                                     f2_norm=0.0, last_problem_norm_fpr=0.0, solve_time_ms=0.1,
                                     num_outer_iterations=1, num_inner_iterations=1, penalty=1e3,
                                     group_norms={"obstacles": 0.0, "rate": 0.0})


def test_controller_packs_runtime_weights():
    fake = WeightedFake()
    c = NmpcController(fake, np.array([6.0, 0.0, 1.0]))
    c.compute(np.zeros(8), Obstacles())
    assert fake.ps[-1].size == 91 and np.allclose(fake.ps[-1][77:85], 2.0)
    c.set_weights(qx=[1, 2, 3, 4, 5, 6, 7, 8])
    c.compute(np.zeros(8), Obstacles())
    assert np.allclose(fake.ps[-1][77:85], np.arange(1, 9)) and np.allclose(fake.ps[-1][88:91], [10, 20, 20])
    with pytest.raises(ValueError, match="qz"):
        c.set_weights(qz=[1.0])
    with pytest.raises(ValueError, match="needs 3"):
        c.set_weights(qu=[1.0, 2.0])


def test_planner_goes_round_a_wall():
    mem = ObstacleMemory()
    mem.add(np.array([2.6, 0.0]), Obstacles(segments=[[3.0, -1.2, 3.0, 1.2]]))
    cfg = EscapeConfig()
    start, goal = np.array([2.6, 0.0]), np.array([6.0, 0.0])
    assert not line_of_sight(mem, start, goal, 0.55)
    path = plan_path(mem, start, goal, cfg)
    assert path is not None and np.allclose(path[0], start) and np.allclose(path[-1], goal)
    d = mem.distance(path[1:])
    assert d.min() >= cfg.safety_m - 1e-9                 # never through the blocked band
    assert np.abs(path[:, 1]).max() > 1.2 + cfg.safety_m  # round an end of the wall
    # nothing remembered beyond the memory radius
    far = ObstacleMemory(radius=3.0)
    far.add(np.zeros(2), Obstacles(circles=[[10.0, 0.0, 0.3]]))
    assert len(far.circles) == 0


# ------------------------------------------------------------------ with the generated solvers

@pytest.fixture(scope="module")
def gen(tmp_path_factory):
    from sim.variants import VARIANTS, ensure_variant
    d = tmp_path_factory.mktemp("generated_beyond")
    folders = {k: ensure_variant(k, d) for k in VARIANTS}
    return types.SimpleNamespace(dir=d, folders=folders)


def _run(gen, spec):
    """execute(spec) with the time budget lifted (unless the spec sets one): the closed loop's
    statuses and path must not depend on how loaded the machine is."""
    spec = dataclasses.replace(spec, settings={"time_budget_ms": 0.0, **(spec.settings or {})})
    return execute(spec, gen.folders[spec.variant])


@needs_solver
def test_tunable_layout_and_default_weights_equal_fixed_build(gen):
    man_p = json.loads((gen.folders["paper"] / "manifest.json").read_text())
    man_t = json.loads((gen.folders["tune_paper"] / "manifest.json").read_text())
    assert man_p["np"] == 77 and not any(b.get("kind") == "weight" for b in man_p["parameters"])
    w = {b["name"]: b["default"] for b in man_t["parameters"] if b.get("kind") == "weight"}
    assert man_t["np"] == 91 and w["qx"] == [2.0, 2.0, 40.0, 5.0, 5.0, 5.0, 8.0, 8.0] and w["qdu"] == [10.0, 20.0, 20.0]
    for sc in ("cylinder", "two_walls"):
        # no time budget: a solve cut short by a loaded machine would make the two runs differ
        a = _run(gen, RunSpec("paper", "paper", sc, keep=True, settings={"time_budget_ms": 0.0}))["result"]
        b = _run(gen, RunSpec("tune", "tune_paper", sc, keep=True, settings={"time_budget_ms": 0.0}))["result"]
        assert a.summary["reached"] and b.summary["reached"]
        assert max_path_deviation(a, b) < 1e-6, sc


@needs_solver
def test_sweep_on_two_workers_changes_behaviour(gen):
    rows = run_sweep([parse_axis("qx.0:2=1,4")], ["cylinder"], workers=2, generated_dir=gen.dir)
    assert [r["weights_set"]["qx.0:2"] for r in rows] == [1.0, 4.0]
    slow, fast = rows
    assert slow["weights"]["qx"][:2] == [1.0, 1.0] and fast["weights"]["qx"][:3] == [4.0, 4.0, 40.0]
    assert slow["reached"] and fast["reached"] and not slow["collision"] and not fast["collision"]
    # a larger position weight flies faster: the weights reach the solver without a rebuild
    assert fast["time_to_goal_s"] < slow["time_to_goal_s"] - 2.0, (slow["time_to_goal_s"], fast["time_to_goal_s"])


@needs_solver
def test_sweep_command_prints_a_table(gen, tmp_path):
    out = tmp_path / "sweep"
    r = subprocess.run([sys.executable, "-m", "sim", "sweep", "--grid", "qdu.1=10,40", "--scenarios", "opening",
                        "--workers", "2", "--generated", str(gen.dir), "--out", str(out)],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "qdu.1" in r.stdout and "p95 solve [ms]" in r.stdout and "min clearance [m]" in r.stdout
    rows = json.loads((out / "sweep.json").read_text())
    assert len(rows) == 2 and all(row["reached"] for row in rows)
    assert (out / "sweep.md").read_text().count("| opening |") == 2


@needs_solver
def test_group_schedule_changes_the_group_penalties(gen):
    from sim.study import make_solver
    spec = RunSpec("g", "paper", "cylinder")
    plain = make_solver(gen.folders["paper"], spec)
    grouped = make_solver(gen.folders["paper"], RunSpec("g", "paper", "cylinder", groups=GROUP_SCHEDULE))
    for s in (plain, grouped):  # outer iteration counts must not depend on the machine's load
        s.set_settings(time_budget_ms=0)
    assert plain.groups == ["obstacles", "rate"]
    # flying at 1 m/s towards a cylinder 1.2 m ahead: the first penalty is not enough
    p = plain.parameter_vector(x0=[0, 0, 1, 1.0, 0, 0, 0, 0], xref=[6, 0, 1, 0, 0, 0, 0, 0],
                               circles=[(1.2, 0.05, 0.7)])
    a = plain.solve(p)
    b = grouped.solve(p)
    assert set(a.group_norms) == set(b.group_norms) == {"obstacles", "rate"}
    assert a.num_outer_iterations >= 2 and b.num_outer_iterations >= 2
    # one schedule: q = 1e3 x 4^k; per group: the obstacles' q = 1e3 x 8^j and the rate limits'
    # 1e3 x 2^i, each raised only in the outer iterations where its group was still violated
    assert a.penalty == pytest.approx(1e3 * 4.0 ** (a.num_outer_iterations - 1))
    for g, fac in (("obstacles", 8.0), ("rate", 2.0)):
        k = math.log(b.group_penalties[g] / 1e3, fac)
        assert abs(k - round(k)) < 1e-9 and 0 <= round(k) <= b.num_outer_iterations - 1, (g, b.group_penalties)
    assert b.group_penalties["obstacles"] > 1e3  # the first penalty was not enough for the cylinder
    total = np.sqrt(sum(v * v for v in b.group_norms.values()))
    assert total == pytest.approx(b.f2_norm, rel=1e-9, abs=1e-12)
    if b.exit_status == "Converged":
        assert all(v <= 1e-3 for v in b.group_norms.values())


@needs_solver
@pytest.mark.parametrize("name", PAPER)
def test_group_schedule_closed_loop(gen, name):
    s = _run(gen, RunSpec("g", "paper", name, groups=GROUP_SCHEDULE))["summary"]
    assert s["reached"] and not s["collision"], s
    assert s["max_g_obstacles"] is not None and s["max_g_rate"] is not None


@needs_solver
@pytest.mark.parametrize("name", SHIPPED_PAPER)
def test_capsule_reaches_the_goal(gen, name):
    man = json.loads((gen.folders["capsule"] / "manifest.json").read_text())
    assert [b for b in man["parameters"] if b["name"] == "segments"][0]["shape"] == "capsule"
    s = _run(gen, RunSpec("capsule", "capsule", name))["summary"]
    assert s["reached"] and not s["collision"], s
    assert s["min_clearance_m"] >= 0.37, s


@needs_solver
@pytest.mark.parametrize("name", PAPER)
def test_alm_reaches_the_goal(gen, name):
    s = _run(gen, RunSpec("alm", "alm", name, multipliers="zero"))["summary"]
    assert s["reached"] and not s["collision"], s


@needs_solver
def test_alm_multipliers_are_warm_started(gen):
    from sim.study import make_solver
    solver = make_solver(gen.folders["alm"], RunSpec("a", "alm", "cylinder"))
    assert solver.ny == solver.nh > 0
    calls = []
    orig = solver.solve

    def spy(p, initial_guess=None, **kw):
        calls.append(kw.get("initial_lagrange_multipliers"))
        return orig(p, initial_guess=initial_guess, **kw)

    solver.solve = spy
    sc = load_scenario(SCEN / "cylinder.json")
    ctrl = NmpcController(solver, sc.goal, multipliers="shift")
    run_scenario(sc, RunConfig(max_time_s=4.0), controller=ctrl)
    assert np.allclose(calls[0], 0.0) and any(np.any(np.asarray(y) > 0) for y in calls[1:])


class Paired:
    """Solves with the guard on and, from the same warm start, with it off; the guarded result is used."""

    def __init__(self, on, off):
        self.on, self.off, self.manifest, self.pairs = on, off, on.manifest, []

    def solve(self, p, initial_guess=None):
        a = self.on.solve(p, initial_guess=initial_guess)
        b = self.off.solve(p, initial_guess=initial_guess)
        _, _, G = self.off.evaluate(p, b.solution)
        obs = np.zeros(len(G), dtype=bool)
        for c in self.manifest["constraints_per_stage"]:
            if c["group"] == "obstacles":
                for k in range(self.manifest["N"]):
                    o = k * self.manifest["nh_stage"] + c["offset"]
                    obs[o:o + c["count"]] = True
        self.pairs.append((a, b, float(G[obs].max())))
        return a


@needs_solver
def test_guard_triggers_on_starved_solves_and_is_counted(gen):
    s = _run(gen, RunSpec("guard", "guard", "cluttered", settings={"max_inner_iterations": 3}, keep=True))
    summ, log = s["summary"], s["result"].log
    n_guard = sum(r["exit_status"] in GUARD_STATUSES for r in log)
    assert summ["fallbacks"] == n_guard > 0
    assert summ["guard_previous_plan"] + summ["guard_fallback"] == summ["fallbacks"]
    plain = _run(gen, RunSpec("paper", "paper", "cluttered", settings={"max_inner_iterations": 3}))["summary"]
    assert plain["fallbacks"] == 0


@needs_solver
def test_guard_never_triggers_on_converged_solves(gen):
    from sim.study import make_solver
    # no time budget: which solves converge must not depend on the machine's load
    on = make_solver(gen.folders["guard"], RunSpec("g", "guard", "cluttered", settings={"time_budget_ms": 0.0}))
    off = make_solver(gen.folders["guard"], RunSpec("g", "guard", "cluttered", guard=(False, None),
                                                    settings={"time_budget_ms": 0.0}))
    tol = on.manifest["settings"]["guard_tolerance"]
    paired = Paired(on, off)
    sc = load_scenario(SCEN / "cluttered.json")
    run_scenario(sc, RunConfig(max_time_s=8.0), controller=NmpcController(paired, sc.goal))
    n_conv = 0
    for a, b, gmax in paired.pairs:
        if b.exit_status == "Converged":
            n_conv += 1
            assert a.exit_status == "Converged" and np.array_equal(a.solution, b.solution)
        if a.exit_status in GUARD_STATUSES:
            assert b.exit_status != "Converged" and gmax > tol
        elif b.exit_status not in ("NotConvergedOutOfTime",):
            assert a.exit_status == b.exit_status
    assert n_conv > 20


@needs_solver
def test_wall_across_stalls_and_the_escape_reaches_the_goal(gen):
    plain = _run(gen, RunSpec("paper", "paper", "wall_across"))["summary"]
    assert plain["stalled"] and not plain["reached"] and plain["stall_events"] == 0
    assert not plain["collision"]
    esc = _run(gen, RunSpec("escape", "paper", "wall_across", escape=True))["summary"]
    assert esc["reached"] and not esc["collision"] and not esc["stalled"], esc
    assert esc["stall_events"] >= 1 and esc["escape_events"] >= 1 and esc["escape_time_s"] > 0
    kinds = [e["kind"] for e in esc["events"]]
    assert kinds.index("stall") < kinds.index("escape_start") < kinds.index("escape_end")
    # the stall is detected where the plain NMPC stops: in front of the wall
    stall = [e for e in esc["events"] if e["kind"] == "stall"][0]
    assert 2.0 < stall["position"][0] < 3.0 and abs(stall["position"][1]) < 0.5


@needs_solver
def test_escape_does_not_trigger_in_the_paper_scenarios(gen):
    specs = [RunSpec("escape", "paper", n, escape=True) for n in PAPER]
    for item in run_specs(specs, workers=2, generated_dir=gen.dir):
        s = item["summary"]
        assert s["reached"] and s["stall_events"] == 0 and s["escape_events"] == 0, s


@needs_solver
def test_study_report_has_a_section_per_item(gen, tmp_path):
    path = run_beyond(tmp_path / "beyond", workers=2, generated_dir=gen.dir, paper_scenarios=("cylinder",),
                      shipped=("cylinder", "wall_across"), sweep_axes=("qx.0:2=2,4",))
    text = path.read_text()
    for title in ("## 1. Tuning without rebuilding", "## 2. Per-constraint-group penalty schedules",
                  "## 3. Capsule walls", "## 4. Augmented Lagrangian outer loop", "## 5. Safety guard",
                  "## 6. Stall detection and escape"):
        assert title in text
    assert "| cylinder | paper |" in text and "| wall_across | escape | yes |" in text
    for png in ("shape_cylinder.png", "wall_across_ideal_path.png", "wall_across_lidar_distance.png"):
        assert (path.parent / png).stat().st_size > 0
    summ = json.loads((path.parent / "summary.json").read_text())
    assert {s["spec"]["variant"] for s in summ} == {"paper", "tune_paper", "capsule", "alm", "guard"}
