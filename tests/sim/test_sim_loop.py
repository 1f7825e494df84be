"""The closed loop, its metrics, logs, figures and command line; APF formulas; closed-loop results
with the generated solvers (skipped while the code generator is unavailable)."""
import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from sim.controllers import ApfController, ApfGains, NmpcController
from sim.loop import RunConfig, run_scenario
from sim.perception import Obstacles
from sim.plots import write_run_outputs
from sim.scene import load_scenario
from sim.solvers import solvers_available

from support import ROOT
from support.closed_loop import SCEN, FakeSolver

PAPER = ("cylinder", "two_walls", "opening")


def test_loop_with_a_stand_in_solver(tmp_path):
    sc = load_scenario(SCEN / "opening.json")
    solver = FakeSolver()
    ctrl = NmpcController(solver, sc.goal)
    res = run_scenario(sc, RunConfig(perception="lidar", max_time_s=4.0), controller=ctrl)
    s = res.summary
    assert s["steps"] == 80 and s["ended"] == "time_limit" and not s["reached"]
    assert s["solve_time_mean_ms"] == pytest.approx(0.1) and s["converged_fraction"] == 1.0
    p0, guess0 = solver.calls[0]
    assert np.allclose(p0[:3], sc.start) and np.allclose(p0[8:11], sc.goal) and np.allclose(p0[16:22], [9.81, 0, 0] * 2)
    assert np.allclose(guess0, np.tile([9.81, 0, 0], 40))
    # uprev of step k+1 is u_0 of step k
    u0 = solver.calls[0][0]  # parameter of step 0
    p1 = solver.calls[1][0]
    assert np.allclose(p1[19:22], res.log[0]["T"] * np.array([1, 0, 0]) + [0, res.log[0]["phi_ref"], res.log[0]["theta_ref"]])
    assert u0.shape == (77,)
    files = write_run_outputs(res, tmp_path)
    for f in files.values():
        assert f.exists() and f.stat().st_size > 0
    rows = list(csv.DictReader(open(files["log"])))
    assert len(rows) == 80 and float(rows[-1]["t"]) == pytest.approx(4.0)


def test_stall_ends_the_run():
    sc = load_scenario(SCEN / "cylinder.json")
    ctrl = NmpcController(FakeSolver(hover_only=True), sc.goal)
    res = run_scenario(sc, RunConfig(stall_time_s=2.0), controller=ctrl)
    assert res.summary["stalled"] and res.summary["ended"] == "stalled"
    assert res.summary["duration_s"] == pytest.approx(2.0)
    assert res.summary["min_clearance_m"] == pytest.approx(np.hypot(3.0, 0.1) - 0.3)


def test_apf_reference_formulas():
    goal = np.array([6.0, 0.0, 1.0])
    g = ApfGains()
    for method in ("baseline", "enhanced"):
        apf = ApfController(NmpcController(FakeSolver(0, 0), goal), goal, method=method)
        # free space: the attraction, limited to L_s
        assert np.allclose(apf.reference(np.array([0.0, 0.0]), Obstacles()), [g.L_s, 0.0, 1.0])
        assert np.allclose(apf.reference(np.array([5.5, 0.2]), Obstacles()), [6.0, 0.0, 1.0])
        # beyond r_F no repulsion; inside, it points away from the obstacle
        far = Obstacles([[0.0, 2.0, 0.3]])
        assert np.allclose(apf.repulsive_force(np.zeros(2), far), 0.0)
    base = ApfController(NmpcController(FakeSolver(0, 0), goal), goal, method="baseline")
    near = Obstacles([[0.0, 0.8, 0.3]])                 # surface 0.5 m above the UAV
    F = base.repulsive_force(np.zeros(2), near)
    expect = g.L_r[0] * (1 / (0.5 - g.r_s + g.L_offset) - 1 / (g.r_F - g.r_s + g.L_offset))
    assert np.allclose(F, [0.0, -expect])
    # enhanced: saturation and rate limit of the repulsion
    enh = ApfController(NmpcController(FakeSolver(0, 0), goal), goal, method="enhanced")
    very_near = Obstacles([[0.0, 0.68, 0.3]])   # surface 0.38 m away
    assert np.linalg.norm(enh.repulsive_force(np.zeros(2), very_near)) > g.F_max
    enh.reference(np.zeros(2), very_near)
    assert np.linalg.norm(enh.F_r_prev) == pytest.approx(g.dF_max)
    for _ in range(30):
        ref = enh.reference(np.zeros(2), very_near)
    assert np.linalg.norm(enh.F_r_prev) == pytest.approx(g.F_max)
    assert np.linalg.norm(ref[:2]) == pytest.approx(g.L_s)       # normalised step
    with pytest.raises(ValueError, match="APF method"):
        ApfController(NmpcController(FakeSolver(0, 0), goal), goal, method="fancy")


def test_cli_rejects_bad_scenario(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"name": "x", "start": [0, 0, 1], "goal": [6, 0], "max_time_s": 5}))
    r = subprocess.run([sys.executable, "-m", "sim", "run", str(bad)], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 2 and "goal" in r.stderr


# ---------------------------------------------------------------- with the generated solvers

needs_solver = pytest.mark.skipif(not solvers_available(), reason="codegen or examples/uav_nav.py not available")
_cache = {}


@pytest.fixture(scope="module")
def gen_dir(tmp_path_factory):
    """Private solver builds, so a concurrent rebuild of generated/ cannot swap a loaded library."""
    from sim.solvers import load_solver
    d = tmp_path_factory.mktemp("generated")
    _cache["solvers"] = {"nav": load_solver("nav", d), "track": load_solver("track", d)}
    for s in _cache["solvers"].values():  # closed loops whose verdict must not depend on the machine's load
        s.set_settings(time_budget_ms=0)
    return d


def run(name, controller, perception):
    key = (name, controller, perception)
    if key not in _cache:
        sc = load_scenario(SCEN / f"{name}.json")
        _cache[key] = run_scenario(sc, RunConfig(controller=controller, perception=perception),
                                   solvers=_cache["solvers"]).summary
    return _cache[key]


@needs_solver
@pytest.mark.parametrize("name", PAPER)
def test_nmpc_ideal_perception(name, gen_dir):
    s = run(name, "nmpc", "ideal")
    assert s["reached"], s
    assert not s["collision"]
    assert s["min_clearance_m"] >= 0.37, s


@needs_solver
@pytest.mark.parametrize("name", PAPER)
def test_nmpc_lidar_perception(name, gen_dir):
    s = run(name, "nmpc", "lidar")
    assert s["reached"], s
    assert not s["collision"], s


@needs_solver
@pytest.mark.parametrize("name", PAPER)
def test_nmpc_sooner_than_enhanced_apf(name, gen_dir):
    nmpc = run(name, "nmpc", "lidar")
    apf = run(name, "apf-enhanced", "lidar")
    assert nmpc["reached"]
    assert (not apf["reached"]) or nmpc["time_to_goal_s"] < apf["time_to_goal_s"], (nmpc, apf)


@needs_solver
def test_nmpc_cluttered_selection(gen_dir):
    s = run("cluttered", "nmpc", "lidar")
    assert s["reached"] and not s["collision"], s


@needs_solver
def test_cli_run_writes_outputs(tmp_path, gen_dir):
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "sim", "run", str(SCEN / "cylinder.json"), "--controller", "apf-enhanced",
                        "--perception", "lidar", "--out", str(out), "--generated", str(gen_dir)], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    for key in ("reached", "time_to_goal_s", "min_clearance_m", "collision", "stalled", "solve_time_mean_ms",
                "solve_time_median_ms", "solve_time_p95_ms", "solve_time_max_ms", "time_bound_fraction",
                "max_fpr", "max_f2_norm"):
        assert key in summary
    assert "%" in r.stderr                       # the progress bar
    for f in ("log.csv", "path.png", "clearance.png", "solver_time.png", "fpr.png", "infeasibility.png",
              "inputs.png"):
        assert (out / f).stat().st_size > 0


def _free_port(kind):
    import socket
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@needs_solver
def test_nmpc_over_the_socket_matches_in_process(gen_dir):
    import socket
    import time
    from sim.solvers import ensure_solver
    exe = ensure_solver("nav", gen_dir) / "uav_nav_server"
    if not exe.exists():
        pytest.skip("no solver server executable")
    tcp, udp = _free_port(socket.SOCK_STREAM), _free_port(socket.SOCK_DGRAM)
    proc = subprocess.Popen([str(exe), "--tcp", str(tcp), "--udp", str(udp), "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        time.sleep(0.3)
        sc = load_scenario(SCEN / "cylinder.json")
        remote = run_scenario(sc, RunConfig(server=f"udp://127.0.0.1:{udp}", max_time_s=3.0,
                                            generated_dir=gen_dir))
        local = run_scenario(sc, RunConfig(max_time_s=3.0), solvers=_cache["solvers"])
        a, b = remote.path[-1], local.path[-1]
        assert np.allclose(a, b, atol=1e-6), (a, b)
    finally:
        proc.terminate()
        proc.wait(timeout=5)
