"""Solver-side features beyond the paper's formulation: runtime weights,
per-group penalty schedules, the capsule wall shape, the augmented
Lagrangian outer loop, the safety guard, parameter-only quantities. Each is
built on the paper's formulation and compared with it."""
from __future__ import annotations

import numpy as np
import pytest

import codegen

from support import random_obstacle_instances

HOVER = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
GOAL = [6.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]


@pytest.fixture(scope="module")
def variants(tmp_path_factory, uav):
    out = tmp_path_factory.mktemp("variants")
    def mk(**kw):
        return uav.make_problem(formulation="paper", **kw)
    return {
        "tune": codegen.build(mk(name="uav_tune", tunable=True), out),
        "capsule": codegen.build(mk(name="uav_capsule", segment_shape="capsule"), out),
        "alm": codegen.build(mk(name="uav_alm", outer_method="alm"), out),
        "guard": codegen.build(mk(name="uav_guard", safety_guard=True), out),
    }


def test_paper_layout_kept_and_tunable_layout_extends_it(flagship_paper, variants):
    flagship = flagship_paper
    assert flagship.np == 77
    t = codegen.load(variants["tune"])
    blocks = {b["name"]: b for b in t.manifest["parameters"]}
    assert t.np == 77 + 8 + 3 + 3
    assert [blocks[n]["offset"] for n in ("qx", "qu", "qdu")] == [77, 85, 88]
    assert blocks["qx"]["kind"] == "weight" and blocks["qx"]["default"] == [2.0, 2.0, 40.0, 5.0, 5.0, 5.0, 8.0, 8.0]


def test_runtime_weights_equal_the_built_ones_and_change_the_answer(flagship_paper, variants, uav):
    flagship = flagship_paper
    t = codegen.load(variants["tune"])
    for s in (flagship, t):  # the same bits whatever the machine's load
        s.set_settings(time_budget_ms=0)
    for p in uav.instances()[:3]:
        flagship.reset()
        t.reset()
        r1 = flagship.solve(p)
        r2 = t.solve(list(p) + [2.0, 2.0, 40.0, 5.0, 5.0, 5.0, 8.0, 8.0, 5.0, 10.0, 10.0, 10.0, 20.0, 20.0])
        assert r1.solution.tobytes() == r2.solution.tobytes()
    # a weight changed at run time equals a rebuild with that weight
    w = {k: list(v) for k, v in uav.WEIGHTS.items()}
    w["Qx"][1] = 20.0
    rebuilt = codegen.load(codegen.build(uav.make_problem(name="uav_w", tuning=w, formulation="paper"),
                                         variants["tune"].parent))
    p = uav.instances()[1]
    r3 = rebuilt.solve(p)
    r4 = t.solve(t.parameter_vector(**{b["name"]: p[b["offset"]:b["offset"] + b["size"]]
                                       for b in flagship.manifest["parameters"]}, qx=w["Qx"]),
                 initial_guess=[9.81, 0, 0] * 40)
    np.testing.assert_allclose(r4.solution, r3.solution, atol=1e-12)
    assert np.abs(r3.solution - flagship.solve(p, initial_guess=[9.81, 0, 0] * 40).solution).max() > 1e-3


def test_tuning_file_rebuilds_with_its_weights(tmp_path, uav):
    import subprocess
    import sys
    toml = tmp_path / "t.toml"
    toml.write_text("Qx = [2.0, 2.0, 40.0, 5.0, 5.0, 5.0, 8.0, 8.0]\nQu = [5.0, 10.0, 10.0]\nQdu = [1.0, 2.0, 3.0]\n")
    r = subprocess.run([sys.executable, "-m", "codegen", "build", "examples/uav_nav.py", "--tuning", str(toml),
                        "--out", str(tmp_path / "g"), "--no-compile"], cwd=codegen.generator.ROOT,
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text("Qx = [1.0]\n")
    r = subprocess.run([sys.executable, "-m", "codegen", "build", "examples/uav_nav.py", "--tuning", str(bad),
                        "--out", str(tmp_path / "g2"), "--no-compile"], cwd=codegen.generator.ROOT,
                       capture_output=True, text=True)
    assert r.returncode == 1 and "tuning.Qx: expected 8 numbers, got 1" in r.stderr
    assert not (tmp_path / "g2").exists()


def test_group_schedules_raise_only_the_failing_group(flagship_paper, uav):
    flagship = flagship_paper
    p = uav.parameter([0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0], GOAL, circles=[[1.6, 0.05, 0.7]])
    flagship.set_settings(time_budget_ms=0)
    base = flagship.solve(p, initial_guess=[9.81, 0, 0] * 40)
    # rate group: tolerance so loose it is met at once, so only the obstacle group's q grows
    flagship.set_group_settings(penalty_scale={"obstacles": 1.0, "rate": 0.1}, factor={"obstacles": 4.0, "rate": 2.0},
                                tolerance={"obstacles": 1e-3, "rate": 1e3})
    r = flagship.solve(p, initial_guess=[9.81, 0, 0] * 40)
    assert set(r.group_norms) == {"obstacles", "rate"}
    tot = np.hypot(r.group_norms["obstacles"], r.group_norms["rate"])
    assert abs(tot - r.f2_norm) < 1e-12 * max(1.0, tot)
    # the rate group kept its small penalty, so its violation is larger than with one schedule
    assert r.group_norms["rate"] > base.group_norms["rate"]
    assert r.penalty == pytest.approx(1e3 * 4 ** (r.num_outer_iterations - 1))
    assert r.group_penalties["obstacles"] == pytest.approx(r.penalty)
    assert r.group_penalties["rate"] == pytest.approx(1e3 * 0.1)  # met at once: never raised
    flagship.set_group_settings(enable=False)
    again = flagship.solve(p, initial_guess=[9.81, 0, 0] * 40)
    assert again.solution.tobytes() == base.solution.tobytes()


def capsule_h(px, py, seg, d):
    a, b = np.array(seg[:2]), np.array(seg[2:])
    ab = b - a
    L2 = ab @ ab
    t = 0.0 if L2 < 1e-18 else np.clip(((np.array([px, py]) - a) @ ab) / L2, 0.0, 1.0)
    c = a + t * ab
    return d * d - ((px - c[0]) ** 2 + (py - c[1]) ** 2)


def rect_entry(px, py, seg, d):
    a, b = np.array(seg[:2]), np.array(seg[2:])
    L = np.linalg.norm(b - a)
    t = (b - a) / L if L > 1e-9 else np.array([1.0, 0.0])
    n = np.array([-t[1], t[0]])
    m = (a + b) / 2
    pa = np.array([px, py]) - m
    aa, bb = t @ pa, n @ pa
    pos = lambda v: max(v, 0.0)  # noqa: E731
    return pos(L / 2 + d - aa) * pos(L / 2 + d + aa) * pos(d - bb) * pos(d + bb)


@pytest.mark.parametrize("shape", ["rectangle", "capsule"])
def test_wall_shapes_match_their_formulas(shape, variants, flagship_paper, uav):
    """h of the first segment slot at x_1 equals the shape's formula, slanted,
    vertical and zero-length segments included."""
    s = flagship_paper if shape == "rectangle" else codegen.load(variants["capsule"])
    rng = np.random.default_rng(3)
    segs = [[1.0, -1.0, 1.0, 1.0], [0.2, 0.3, 1.4, -0.5], [0.5, 0.5, 0.5, 0.5], [-0.3, 0.2, 0.9, 0.2]]
    nhs = s.manifest["nh_stage"]
    seg_off = [c for c in s.manifest["constraints_per_stage"] if c["label"].startswith("segments")][0]["offset"]
    for seg in segs:
        for _ in range(25):
            x0 = [rng.uniform(-0.5, 1.5), rng.uniform(-1.2, 1.2), 1.0, rng.uniform(-1, 1), rng.uniform(-1, 1), 0, 0, 0]
            p = uav.parameter(x0, GOAL, segments=[seg])
            z = np.array([9.81, 0.0, 0.0] * 40)
            _, h, _ = s.evaluate(p, z)
            # x_1 by Euler from x0 with hover input: position moves by Ts * v
            px, py = x0[0] + 0.05 * x0[3], x0[1] + 0.05 * x0[4]
            ref = rect_entry(px, py, seg, 0.4) if shape == "rectangle" else capsule_h(px, py, seg, 0.4)
            assert h[seg_off] == pytest.approx(ref, rel=1e-9, abs=1e-12)
            assert nhs == 19


def test_capsule_solves_flagship_instances(variants):
    s = codegen.load(variants["capsule"])
    s.set_settings(time_budget_ms=0)
    for p in random_obstacle_instances(6, seed=11):
        s.reset()
        r = s.solve(p)
        assert np.all(np.isfinite(r.solution))
        assert r.f2_norm < 2e-2, r


def test_alm_reaches_lower_infeasibility_than_the_penalty(flagship_paper, variants):
    flagship = flagship_paper
    alm = codegen.load(variants["alm"])
    flagship.set_settings(time_budget_ms=0)
    alm.set_settings(time_budget_ms=0)
    f_pen, f_alm = [], []
    for p in random_obstacle_instances(6, seed=5):
        flagship.reset()
        alm.reset()
        f_pen.append(flagship.solve(p).f2_norm)
        f_alm.append(alm.solve(p).f2_norm)
    assert np.median(f_alm) < np.median(f_pen)
    # ALM converges (||G|| under 1e-3) where the paper's penalty schedule ends short of it
    assert sum(f < 1e-3 for f in f_alm) > sum(f < 1e-3 for f in f_pen)


def test_guard_falls_back_only_when_unconverged_and_unsafe(variants, uav):
    g = codegen.load(variants["guard"])
    # heading at 2 m/s into a cylinder 0.6 m ahead, solves starved of iterations
    p = uav.parameter([0.0, 0.0, 1.0, 2.0, 0.0, 0.0, 0.0, 0.0], GOAL, circles=[[0.6, 0.0, 0.7]])
    g.set_settings(max_outer_iterations=1, max_inner_iterations=2, time_budget_ms=0)
    r = g.solve(p)
    assert r.exit_status == "GuardFallback"
    # the guard only ever returns a plan that violates the obstacles less than the solver's
    plain = codegen.load(variants["guard"])
    plain.set_guard(False)
    plain.set_settings(max_outer_iterations=1, max_inner_iterations=2, time_budget_ms=0)
    worst = lambda z: g.evaluate(p, z)[2].reshape(40, 19)[:, :15].max()  # noqa: E731
    assert worst(r.solution) < worst(plain.solve(p).solution)
    # braking rolled out: u_k = (g, vy_k / 2, -vx_k / 2) at the state the braking itself leads to,
    # clipped to the box (numpy rollout of the returned inputs)
    u = r.solution.reshape(40, 3)
    xs = np.vstack([np.array(p[:8]), uav.rollout(p, r.solution)[:-1]])
    want = np.clip(np.c_[np.full(40, 9.81), 0.5 * xs[:, 4], -0.5 * xs[:, 3]], uav.U_MIN, uav.U_MAX)
    np.testing.assert_allclose(u, want, atol=1e-12)
    assert u[0, 2] == -0.2 and u[-1, 2] > -0.2  # pitched back fully at first, less as the UAV slows
    # the previous plan, shifted, is used when it is safe
    safe = uav.parameter([0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0], GOAL)
    g.set_settings(max_outer_iterations=4, max_inner_iterations=500, time_budget_ms=0)
    g.reset()
    plan = g.solve(safe).solution
    g.set_settings(max_outer_iterations=1, max_inner_iterations=1)
    # the guess rolls the UAV to -y, into a cylinder at (0, -1.5); the free-flight plan passes it
    trap = uav.parameter([0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0], GOAL, circles=[[0.0, -1.5, 1.2]])
    r2 = g.solve(trap, initial_guess=[9.81, 0.2, 0.0] * 40)
    assert r2.exit_status == "GuardPreviousPlan"
    np.testing.assert_array_equal(r2.solution[:-3], plan[3:])
    np.testing.assert_array_equal(r2.solution[-3:], plan[-3:])
    # a converged solve is returned as it is
    g.set_settings(max_outer_iterations=4, max_inner_iterations=500)
    plain = codegen.load(variants["guard"])
    plain.set_guard(False)
    plain.set_settings(time_budget_ms=0)
    for q in uav.instances():
        g.reset()
        plain.reset()
        a, b = g.solve(q), plain.solve(q)
        if b.exit_status == "Converged":
            assert a.exit_status == "Converged" and a.solution.tobytes() == b.solution.tobytes()
    # and it can be turned off at run time
    g.set_guard(False)
    g.set_settings(max_outer_iterations=1, max_inner_iterations=2)
    assert g.solve(p).exit_status == "NotConvergedIterations"


def test_parameter_geometry_is_computed_once_per_solve(flagship_folder):
    src = "".join((flagship_folder / f).read_text() for f in ("uav_nav_kernels.c", "uav_nav_cset_kernels.c"))
    for kernel in ("uav_nav_stage_val:", "uav_nav_cset1_adj:"):
        body = src[src.index(kernel):]
        body = body[:body.index("CASADI_SYMBOL_EXPORT")]
        assert "sqrt(" not in body  # segment lengths come from the per-solve prep kernel
    prep = src[src.index("uav_nav_prep:"):]
    assert "sqrt(" in prep[:prep.index("CASADI_SYMBOL_EXPORT")]
