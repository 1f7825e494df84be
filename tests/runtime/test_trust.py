"""Answers a robot can trust: constraints met by default, violations in the constraints' own
units checked outside the solver, statuses that mean it, bad geometry refused.

Oracles: numpy rollouts of the returned inputs (examples' `violations`), IPOPT through CasADi
with the constraints as hard constraints, Clarabel for the exact rate-chain projection.
"""
from __future__ import annotations

import ctypes as C
import math

import casadi as ca
import numpy as np
import pytest

import codegen

from support import RUNTIME, cc_compile, import_example, random_obstacle_instances

TOL = 1e-3  # the default constraint tolerance: 1 mm, 1 mrad
GOAL = [6.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]


# ------------------------------------------------------------------ the rate-chain projection

@pytest.fixture(scope="module")
def chain_lib(tmp_path_factory):
    d = tmp_path_factory.mktemp("chain")
    out = cc_compile([RUNTIME / "mpc_sets.c"], d / "libsets.so", extra=["-O2", "-shared", "-fPIC"], libs=())
    lib = C.CDLL(str(out))
    dp = C.POINTER(C.c_double)
    lib.mpc_project_rate_chain.argtypes = [dp, dp, C.c_int, C.c_int, dp, dp, C.c_double, C.c_double, dp, C.c_long]
    lib.mpc_rate_chain_scratch.restype = C.c_long
    lib.mpc_rate_chain_scratch.argtypes = [C.c_int]
    return lib


def _project(lib, v, lo, hi, r, c, stride=1):
    n = len(v) // stride
    dp = C.POINTER(C.c_double)
    v = np.ascontiguousarray(v, float)
    out = v.copy()
    lo = np.ascontiguousarray(lo, float)
    hi = np.ascontiguousarray(hi, float)
    scratch = np.zeros(lib.mpc_rate_chain_scratch(n))
    rc = lib.mpc_project_rate_chain(v.ctypes.data_as(dp), out.ctypes.data_as(dp), n, stride, lo.ctypes.data_as(dp),
                                    hi.ctypes.data_as(dp), r, c, scratch.ctypes.data_as(dp), scratch.size)
    assert rc == 0
    return out


def _clarabel_projection(v, lo, hi, r, c):
    import clarabel
    import scipy.sparse as sp
    n = len(v)
    D = np.eye(n) - np.eye(n, k=-1)
    cc = np.zeros(n)
    cc[0] = c
    A = np.vstack([np.eye(n), -np.eye(n), D, -D])
    b = np.concatenate([hi, -np.asarray(lo), r + cc, r - cc])
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = 1e-12
    sol = clarabel.DefaultSolver(sp.csc_matrix(2 * np.eye(n)), -2 * np.asarray(v), sp.csc_matrix(A), b,
                                 [clarabel.NonnegativeConeT(len(b))], s).solve()
    assert str(sol.status) == "Solved", sol.status
    return np.array(sol.x)


def test_rate_chain_projection_equals_clarabel(chain_lib):
    """The exact projection onto {lo <= u_k <= hi, |u_k - u_(k-1)| <= r, u_(-1) = c} equals
    Clarabel's solution of the projection QP, on 400 seeded feasible instances."""
    rng = np.random.default_rng(1)
    worst, active = 0.0, 0
    for t in range(400):
        n = int(rng.integers(1, 45))
        r = float(rng.choice([0.0, 0.01, 0.08, 0.3]))
        lo = np.full(n, -0.2) + (rng.uniform(-0.05, 0.0, n) if t % 5 == 0 else 0.0)  # per-stage boxes too
        hi = np.full(n, 0.2)
        c = float(rng.uniform(-0.2 - r, 0.2 + r))  # feasible: some u_0 within r of c
        v = rng.normal(0.0, 0.3, n) * rng.choice([0.1, 1.0, 3.0])
        ours = _project(chain_lib, v, lo, hi, r, c)
        ref = _clarabel_projection(v, lo, hi, r, c)
        worst = max(worst, float(np.max(np.abs(ours - ref))))
        # ours is in the set, exactly
        du = np.diff(np.r_[c, ours])
        assert np.all(ours >= lo) and np.all(ours <= hi)
        assert np.all(np.abs(du) <= r + 1e-12)
        active += int(np.any(np.abs(np.abs(du) - r) < 1e-9) and r > 0)
    assert worst < 1e-7, worst
    assert active > 200  # the rate limits were active in most instances


def test_rate_chain_projection_properties(chain_lib):
    rng = np.random.default_rng(2)
    n = 40
    lo, hi = np.full(n, -0.2), np.full(n, 0.2)
    for _ in range(50):
        v = rng.normal(0, 0.2, n)
        p1 = _project(chain_lib, v, lo, hi, 0.08, 0.05)
        # idempotent, and a point of the set (on its boundary too) stays where it is
        np.testing.assert_array_equal(_project(chain_lib, p1, lo, hi, 0.08, 0.05), p1)
    # strided: the channel of a stage-major z (nu = 3), the other entries untouched
    z = rng.normal(0, 0.3, 3 * n)
    out = z.copy()
    dp = C.POINTER(C.c_double)
    scratch = np.zeros(chain_lib.mpc_rate_chain_scratch(n))
    lo3, hi3 = np.tile([5.0, -0.2, -0.2], n), np.tile([13.5, 0.2, 0.2], n)
    at1 = lambda a: C.cast(a.ctypes.data + 8, dp)  # noqa: E731  (entry 1: the channel's first value)
    chain_lib.mpc_project_rate_chain(at1(z), at1(out), n, 3, at1(lo3), at1(hi3), 0.08, 0.0,
                                     scratch.ctypes.data_as(dp), scratch.size)
    assert np.array_equal(out[0::3], z[0::3]) and np.array_equal(out[2::3], z[2::3])
    np.testing.assert_allclose(out[1::3], _clarabel_projection(z[1::3], lo, hi, 0.08, 0.0), atol=1e-7)
    # an unreachable start (c farther than r outside the box): the nearest reachable chain
    u = _project(chain_lib, np.zeros(5), np.full(5, -0.2), np.full(5, 0.2), 0.08, 0.5)
    assert u[0] == 0.2 and np.all(np.abs(np.diff(u)) <= 0.08 + 1e-15)


# ------------------------------------------------------------------ property test: 1,000 instances

def _instances(n: int, seed: int):
    """Seeded flagship instances: obstacles near and far, the UAV moving or hovering, the previous
    input off hover (rate limits active), cold or warm-started."""
    uav = import_example()
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        x0 = [rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(0.8, 1.2), rng.uniform(0, 1.5),
              rng.uniform(-0.4, 0.4), 0.0, rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.15)]
        goal = [6.0, rng.uniform(-2.0, 2.0), 1.0, 0, 0, 0, 0, 0]
        uprev = [9.81, rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2)]
        dist = (1.3, 2.2) if i % 2 == 0 else (2.2, 3.0)
        circles, segments = [], []
        for _ in range(int(rng.integers(0, 4))):
            d, a = rng.uniform(*dist), rng.uniform(-0.7, 0.7)
            circles.append([x0[0] + d * np.cos(a), x0[1] + d * np.sin(a), rng.uniform(0.2, 0.5) + 0.4])
        for _ in range(int(rng.integers(0, 4))):
            d, a = rng.uniform(*dist), rng.uniform(-0.8, 0.8)
            cx, cy = x0[0] + d * np.cos(a), x0[1] + d * np.sin(a)
            ang, L = rng.uniform(0, np.pi), rng.uniform(0.0, 1.5)
            segments.append([cx - L / 2 * np.cos(ang), cy - L / 2 * np.sin(ang),
                             cx + L / 2 * np.cos(ang), cy + L / 2 * np.sin(ang)])
        out.append(uav.parameter(x0, goal, uprev=uprev, circles=circles, segments=segments))
    return out


def test_property_converged_or_met_means_met_in_numpy(flagship, uav):
    """1,000 seeded instances (half solved cold, half warm from the previous plan shifted): whenever
    the status is Converged or constraints_met is true, the violation computed by numpy from the
    returned inputs is within the tolerance; and the solver's reported violations are numpy's."""
    flagship.set_settings(time_budget_ms=0)
    claimed = converged = 0
    prev = None
    for i, p in enumerate(_instances(1000, seed=2026)):
        if i % 2 == 0 or prev is None:
            flagship.reset()
            r = flagship.solve(p)
        else:
            r = flagship.solve(p, initial_guess=np.r_[prev[3:], prev[-3:]])
        prev = r.solution
        v = uav.violations(p, r.solution)
        worst = max(v["obstacles"], v["rate"])
        assert v["box"] == 0.0
        assert r.max_violation == pytest.approx(worst, abs=1e-9)
        if r.exit_status == "Converged" or r.constraints_met:
            claimed += 1
            assert worst <= TOL + 1e-12, (i, r.exit_status, v)
        converged += r.exit_status == "Converged"
        if r.exit_status == "Converged":
            assert r.constraints_met
    print(f"\n1000 instances: {converged} Converged, {claimed} with constraints met")
    assert converged >= 900  # a floor against regressions (measured: 936)


# ------------------------------------------------------------------ bad geometry

@pytest.mark.parametrize("block,item,field,value", [
    ("segments", [1.2, -1e308, 1.2, 1e308], "segments slot 0 (y1)", -1e308),
    ("circles", [1.5, 0.0, 1e200], "circles slot 0 (r)", 1e200),
    ("circles", [1.5, 0.0, -0.7], "circles slot 0 (r)", -0.7),
    ("circles", [2e4, 0.0, 0.7], "circles slot 0 (cx)", 2e4),
])
def test_bad_geometry_refused_naming_the_slot(flagship, uav, block, item, field, value):
    good = uav.parameter([0.0, 0.0, 1.0, 0.5, 0.0, 0.0, 0.0, 0.0], GOAL, circles=[[2.0, 0.1, 0.7]])
    flagship.set_settings(time_budget_ms=0)
    first = flagship.solve(good)
    fresh = codegen.load(flagship.folder)
    fresh.set_settings(time_budget_ms=0)
    fresh.solve(good)
    kw = {"circles": [item]} if block == "circles" else {"segments": [item]}
    bad = uav.parameter([0.0, 0.0, 1.0, 0.5, 0.0, 0.0, 0.0, 0.0], GOAL, **kw)
    with pytest.raises(codegen.SolverError) as e:
        flagship.solve(bad)
    assert field in str(e.value) and "outside" in str(e.value) and "nothing was solved" in str(e.value)
    # nothing changed: the next solve equals that of a solver that never saw the bad request
    assert flagship.solve(good).solution.tobytes() == fresh.solve(good).solution.tobytes()
    assert first.exit_status == "Converged"


def test_bad_geometry_c_api_names_the_index(flagship, uav):
    """The C API: MPC_ERR_PARAMETER_RANGE (-6) with mpc_info.error_index the offending entry."""
    from codegen.binding import _Info
    p = np.array(uav.parameter([0.0] * 8, GOAL, segments=[[1.2, -1e308, 1.2, 1e308]]))
    info = _Info()
    dp = C.POINTER(C.c_double)
    z = np.zeros(120)
    rc = flagship._solve(flagship._ptr, p.ctypes.data_as(dp), None, None, None, z.ctypes.data_as(dp), None,
                         C.byref(info))
    assert rc == -6 and info.error_index == 38  # segments start at 37: slot 0, y1
    p[38] = math.nan
    rc = flagship._solve(flagship._ptr, p.ctypes.data_as(dp), None, None, None, z.ctypes.data_as(dp), None,
                         C.byref(info))
    assert rc == -4 and info.error_index == 38


def test_non_finite_constraint_is_a_failed_evaluation(tmp_path):
    """A constraint that evaluates to NaN is never "inactive": the status says the computation
    failed, and constraints_met is false."""
    prob = codegen.Problem("nanc", nx=1, nu=1, horizon=5, ts=0.1)
    prob.parameter("x0", 1)
    prob.parameter("a", 1, default=[1.0])
    prob.initial_state("x0")
    prob.discrete_dynamics(lambda x, u, p: x + 0.1 * u)
    prob.stage_cost(lambda s: ca.sumsqr(s.x_next - 1.0) + 0.1 * ca.sumsqr(s.u))
    prob.input_bounds([-1.0], [1.0])
    prob.inequality_constraints(lambda s: ca.sqrt(s.p.a) * s.x_next[0] - 0.5)
    prob.settings(time_budget_ms=0)
    s = codegen.load(codegen.build(prob, tmp_path))
    ok = s.solve(x0=[0.0], a=[1.0])
    assert ok.exit_status == "Converged" and ok.constraints_met
    bad = s.solve(x0=[0.0], a=[-1.0])  # sqrt(-1): NaN in every constraint entry
    assert bad.exit_status == "NotConvergedNotFiniteComputation"
    assert not bad.constraints_met and not math.isfinite(bad.max_violation)
    assert np.all(np.isfinite(bad.solution))


def test_subnormal_inputs_are_flushed(flagship, uav):
    """Subnormal numbers in p or in the initial guess cost nothing extra: they are flushed to zero,
    so the solve is the same, bit for bit and iteration for iteration, as with zeros."""
    tiny = 5e-324
    p = np.array(uav.parameter([0.0, 0.0, 1.0, 0.5, 0.0, 0.0, 0.0, 0.0], GOAL, circles=[[2.0, 0.1, 0.7]]))
    q = p.copy()
    q[[1, 4, 5, 6, 9, 11, 12, 13, 14, 15, 17, 18]] = [tiny, -tiny, 2 * tiny, 1e-310, tiny, tiny, tiny, -tiny,
                                                         tiny, 3e-320, tiny, -tiny]
    assert all(0 < abs(v) < 2.2250738585072014e-308 for v in q[[1, 4, 9]])
    z0 = np.array([9.81, 0.0, 0.0] * 40)
    z1 = z0.copy()
    z1[1::3] = tiny
    flagship.set_settings(time_budget_ms=0)
    a = flagship.solve(p, initial_guess=z0)
    b = flagship.solve(q, initial_guess=z1)
    assert a.solution.tobytes() == b.solution.tobytes()
    assert (a.num_inner_iterations, a.num_gradient_evaluations) == (b.num_inner_iterations,
                                                                      b.num_gradient_evaluations)


# ------------------------------------------------------------------ cold start, guard, statuses

def test_cold_start_at_a_wall_meets_the_constraints_or_says_so(flagship, uav):
    """No initial guess, 1.5 m/s, a wall across the path 1.2 m ahead: the plan meets the constraints
    (numpy) or carries a guard status; it never claims constraints_met while inside the wall."""
    p = uav.parameter([0.0, 0.0, 1.0, 1.5, 0.0, 0.0, 0.0, 0.0], GOAL, segments=[[1.2, -2.0, 1.2, 2.0]])
    flagship.set_settings(time_budget_ms=0)  # the status must not depend on how loaded the machine is
    flagship.reset()
    r = flagship.solve(p)
    v = uav.violations(p, r.solution)
    assert r.exit_status in ("Converged", "GuardPreviousPlan", "GuardFallback", "NotConvergedInfeasible")
    if r.exit_status == "Converged" or r.constraints_met:
        assert v["obstacles"] <= TOL
    assert v["obstacles"] < 0.05  # far from the 0.36 m of a hover start under the paper's penalty
    print(f"\ncold start at a wall: {r.exit_status}, penetration {v['obstacles'] * 1000:.2f} mm")


def test_uncontrollable_violation_stops_early_as_infeasible(flagship, uav):
    """x_1 depends on x_0 alone: a UAV already inside a margin cannot plan out of it at stage 1. The
    solve stops once the violation does not move and the point is stationary for the violation
    itself (a few outer iterations: 5 here, at most 3 before that second condition), says
    NotConvergedInfeasible, and reports the violation numpy sees."""
    p = uav.parameter([0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0], GOAL, circles=[[0.3, 0.0, 0.7]])
    flagship.set_settings(time_budget_ms=0)
    flagship.set_guard(False)
    r = flagship.solve(p)
    v = uav.violations(p, r.solution)
    assert r.exit_status == "NotConvergedInfeasible"
    assert not r.constraints_met and r.max_violation == pytest.approx(v["obstacles"], abs=1e-9)
    assert v["obstacles"] == pytest.approx(0.4, abs=1e-9)  # r - distance at x_1 = x_0
    assert r.num_outer_iterations <= 6


# ------------------------------------------------------------------ IPOPT, hard constraints

def _ipopt_hard(fp, tol=1e-10):
    """IPOPT minimising J over the box with the violation measures and the exact rate chains as
    hard constraints (measure <= 0; equalities = 0)."""
    H = fp.horizon_functions()
    z = ca.SX.sym("z", fp.nz)
    p = ca.SX.sym("p", fp.np)
    # circles as r^2 - d^2 <= 0 (smooth, the same set; r - d has no derivative at d = 0), the other
    # sets by their measure (a rectangle's depth: min of its four faces), user constraints by h
    circle = np.zeros(fp.nh_stage, dtype=bool)
    for c in fp.constraint_layout:
        if c["label"].startswith("circles"):
            circle[c["offset"]:c["offset"] + c["count"]] = True
    circle = np.tile(circle, fp.N)
    hh, mm = H["h"](z, p), H["measure"](z, p)
    cons = ca.vertcat(*[hh[i] if circle[i] else mm[i] for i in range(fp.nh)]) if fp.nh else ca.SX(0, 1)
    g = ca.vertcat(cons, H["rate"](z, p))
    eq = np.array(H["is_eq"] + [0] * int(H["rate"].size1_out(0)), dtype=bool)
    nlp = {"x": z, "p": p, "f": H["J"](z, p), "g": g}
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": tol, "ipopt.max_iter": 3000,
            "ipopt.sb": "yes", "ipopt.constr_viol_tol": 1e-9}
    solver = ca.nlpsol("hard", "ipopt", nlp, opts)
    lbg = np.where(eq, 0.0, -np.inf)
    ubg = np.zeros(eq.size)
    return solver, H, lbg, ubg, np.array(fp.lower * fp.N), np.array(fp.upper * fp.N)


def _ipopt_best(oracle, p, starts):
    solver, H, lbg, ubg, lbx, ubx = oracle
    best = None
    for z0 in starts:
        sol = solver(x0=z0, p=p, lbg=lbg, ubg=ubg, lbx=lbx, ubx=ubx)
        zi = np.array(sol["x"]).ravel()
        gi = np.array(sol["g"]).ravel()
        viol = float(np.max(np.maximum(gi, 0.0))) if gi.size else 0.0
        if viol <= 1e-6 and (best is None or float(sol["f"]) < best[0]):
            best = (float(sol["f"]), zi)
    return best


def _oracle_check(solver, fp, instances, violations, name, cold_guess):
    oracle = _ipopt_hard(fp)
    solver.set_settings(time_budget_ms=0)
    rows, basins = [], []
    for i, p in enumerate(instances):
        solver.reset()
        r = solver.solve(p)
        v = violations(p, r.solution)
        met = all(x <= TOL + 1e-12 for x in v.values())
        # agreement: IPOPT started from our plan (the same basin of this non-convex problem);
        # IPOPT from the cold guess may find another basin: reported, not asserted
        best = _ipopt_best(oracle, np.asarray(p, float), [r.solution])
        gap = (r.cost - best[0]) / max(abs(best[0]), 1e-9) if best else math.nan
        other = _ipopt_best(oracle, np.asarray(p, float), [cold_guess])
        basins.append(other is not None and r.cost <= other[0] * 1.01 + 1e-9)
        rows.append((i, r.exit_status, met, gap))
        if r.exit_status == "Converged":
            assert met, (name, i, v)
    # a guard status returns a plan chosen for safety (the previous plan, braking), not for cost
    rows = [row for row in rows if not row[1].startswith("Guard")] + \
        [row for row in rows if row[1].startswith("Guard")]
    ok = [met and gap <= 0.01 for _, status, met, gap in rows if not status.startswith("Guard")]
    print(f"\n{name}: {sum(ok)}/{len(rows)} meet the constraints with a cost within 1% of IPOPT's (hard "
          f"constraints, IPOPT from our plan); not: "
          f"{[(i, s, m, round(100 * g, 2)) for (i, s, m, g), o in zip(rows, ok) if not o]}; "
          f"as good as IPOPT from the cold guess (another basin): {sum(basins)}/{len(basins)}")
    return rows, ok


def test_ipopt_hard_constraints_flagship(flagship, flagship_final, uav):
    """Flagship instances (circles, segments, vertical ones, active rate limits): our cost within 1%
    of IPOPT's with the constraints hard, and our violation within the tolerance (numpy)."""
    inst = list(uav.instances()) + random_obstacle_instances(10, seed=11)
    # rate limits active: the previous input rolled hard to one side
    inst.append(uav.parameter([0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0], [6.0, 2.0, 1.0, 0, 0, 0, 0, 0],
                              uprev=[9.81, 0.2, -0.2], circles=[[2.0, 0.8, 0.6]]))
    rows, ok = _oracle_check(flagship, flagship_final, inst, uav.violations, "flagship",
                             np.array(flagship_final.initial_guess * 40))
    assert sum(ok) >= 0.9 * len(ok) and len(ok) >= len(rows) - 2


@pytest.mark.parametrize("example", ["bicycle", "crane"])
def test_examples_meet_constraints_and_agree_with_ipopt(example, tmp_path_factory):
    """The two examples unlike the flagship, default settings, 40 seeded random instances each:
    constraints met (numpy) on at least 95%, IPOPT's cost (hard constraints) within 1%."""
    mod = import_example(example)
    prob = mod.make_problem()
    fp = prob.finalize()
    s = codegen.load(codegen.build(prob, tmp_path_factory.mktemp(example)))
    inst = mod.random_instances(40, seed=1)
    rows, ok = _oracle_check(s, fp, inst, mod.violations, example, np.array(fp.initial_guess * fp.N))
    met = sum(m for _, _, m, _ in rows)
    assert met >= 0.95 * len(rows), rows
    assert sum(ok) >= 0.95 * len(ok) and len(ok) >= 0.95 * len(rows)


def test_backoff_plans_outside_and_measures_the_true_shape(tmp_path):
    """circles(backoff=b): h is that of the circle grown by b, the violation that of the circle
    itself; an unused slot (r = 0) stays unused."""
    prob = codegen.Problem("boff", nx=2, nu=2, horizon=3, ts=0.1)
    prob.parameter("x0", 2)
    prob.initial_state("x0")
    prob.discrete_dynamics(lambda x, u, p: x + 0.1 * u)
    prob.stage_cost(lambda s: ca.sumsqr(s.u))
    prob.input_bounds([-1.0, -1.0], [1.0, 1.0])
    prob.circles(2, backoff=0.05)
    s = codegen.load(codegen.build(prob, tmp_path))
    z = np.zeros(6)  # the point stays at x0
    for d, inside_h, viol in ((1.02, True, 0.0), (0.98, True, 0.02), (1.06, False, 0.0)):
        p = s.parameter_vector(x0=[d, 0.0], circles=[[0.0, 0.0, 1.0]])
        _, h, _ = s.evaluate(p, z)
        assert (h[0] > 0) == inside_h and h[0] == pytest.approx(1.05 ** 2 - d * d, abs=1e-12)
        gv = (C.c_double * 1)()
        cost, gn, met = C.c_double(), C.c_double(), C.c_int()
        dp = C.POINTER(C.c_double)
        pa = np.ascontiguousarray(p, float)
        za = np.ascontiguousarray(z, float)
        assess = getattr(s._lib, "boff_assess")
        assert assess(s._ptr, pa.ctypes.data_as(dp), za.ctypes.data_as(dp), gv, C.byref(cost), C.byref(gn),
                      C.byref(met)) == 0
        assert gv[0] == pytest.approx(viol, abs=1e-12) and met.value == (viol <= TOL)
    # the unused slot (r = 0, centre at the origin): no circle of radius b where the point is
    _, h, _ = s.evaluate(s.parameter_vector(x0=[0.01, 0.0], circles=[[5.0, 5.0, 1.0]]), z)
    assert h[1] <= 0 and h[0] <= 0
    with pytest.raises(codegen.ProblemError, match="backoff must be a finite distance >= 0"):
        codegen.Problem("b2", nx=2, nu=1, horizon=2, ts=0.1).circles(1, backoff=-0.1)
