"""The in-process binding on the flagship: result fields, parameter layout,
named solves, rejected requests and the warm start."""
from __future__ import annotations

import math

import numpy as np
import pytest

import codegen

#: the parameter layout of docs/FLAGSHIP.md: (name, offset, size)
LAYOUT = [("x0", 0, 8), ("xref", 8, 8), ("uref", 16, 3), ("uprev", 19, 3),
          ("circles", 22, 15), ("segments", 37, 40)]

RESULT_FIELDS = {"solution": np.ndarray, "cost": float, "exit_status": str, "num_outer_iterations": int,
                 "num_inner_iterations": int, "last_problem_norm_fpr": float, "f2_norm": float,
                 "penalty": float, "solve_time_ms": float}


def test_parameter_layout_matches_problem_md(flagship, flagship_paper):
    # the paper's formulation: 19 entries per stage (5 circles, 10 segments, 4 rate terms)
    m = flagship_paper.manifest
    assert m["np"] == 77 and m["nz"] == 120 and m["nh"] == 760 and m["nh_stage"] == 19
    assert m["rate_chains"] == []
    # the default: the rate limits are exact (projected chains), so h holds the 15 obstacles
    d = flagship.manifest
    assert d["np"] == 77 and d["nz"] == 120 and d["nh"] == 600 and d["nh_stage"] == 15
    assert d["rate_chains"] == [{"input": 1, "max_rate": 0.08, "group": "rate"},
                                {"input": 2, "max_rate": 0.08, "group": "rate"}]
    assert d["groups"] == ["obstacles", "rate"] == m["groups"]
    for mm in (m, d):
        assert [(b["name"], b["offset"], b["size"]) for b in mm["parameters"]] == LAYOUT
        blocks = {b["name"]: b for b in mm["parameters"]}
        assert blocks["circles"]["count"] == 5 and blocks["circles"]["item"] == 3
        assert blocks["segments"]["count"] == 10 and blocks["segments"]["item"] == 4
        assert blocks["segments"]["safety"] == 0.4
        # the ranges every solve checks: |coordinate| <= 1e4 m, 0 <= r <= 1e4 m
        assert blocks["circles"]["lower"] == [-1e4, -1e4, 0.0] * 5
        assert blocks["circles"]["upper"] == [1e4] * 15
        assert blocks["segments"]["lower"] == [-1e4] * 40 and blocks["segments"]["upper"] == [1e4] * 40
        assert mm["u_min"] == [5.0, -0.2, -0.2] and mm["u_max"] == [13.5, 0.2, 0.2]
        assert mm["N"] == 40 and mm["Ts"] == 0.05 and mm["nx"] == 8 and mm["nu"] == 3
    # the C header says the same
    h = (flagship.folder / "uav_nav_solver.h").read_text()
    for name, off, size in LAYOUT:
        assert f"UAV_NAV_P_{name.upper()}_OFFSET {off}\n" in h
        assert f"UAV_NAV_P_{name.upper()}_SIZE {size}\n" in h


def test_result_fields(flagship_paper, uav):
    """The paper's formulation: psi = J + q ||G||^2 at the schedule's penalties."""
    flagship = flagship_paper
    p = uav.instances()[1]
    r = flagship.solve(p)
    for name, typ in RESULT_FIELDS.items():
        assert hasattr(r, name), name
        assert isinstance(getattr(r, name), typ), (name, type(getattr(r, name)))
    assert r.solution.shape == (120,) and np.all(np.isfinite(r.solution))
    assert r.exit_status in ("Converged", "NotConvergedIterations", "NotConvergedOutOfTime")
    assert 1 <= r.num_outer_iterations <= 4 and r.num_inner_iterations > 0
    assert r.penalty in (1e3, 4e3, 1.6e4, 6.4e4)
    assert r.solve_time_ms > 0
    # the reported numbers agree with an evaluation of the returned solution
    J, h, G = flagship.evaluate(p, r.solution)
    assert J == pytest.approx(r.cost, rel=1e-12)
    assert np.linalg.norm(G) == pytest.approx(r.f2_norm, rel=1e-9, abs=1e-15)
    psi, _ = flagship.evaluate_psi_grad(p, r.solution, r.penalty)
    assert psi == pytest.approx(r.psi, rel=1e-12)
    assert r.cost == pytest.approx(r.psi - r.penalty * float(G @ G), rel=1e-9)
    # the box holds
    lo = np.tile([5.0, -0.2, -0.2], 40)
    up = np.tile([13.5, 0.2, 0.2], 40)
    assert np.all(r.solution >= lo) and np.all(r.solution <= up)
    assert set(r.group_norms) == {"obstacles", "rate"}
    assert math.hypot(*r.group_norms.values()) == pytest.approx(r.f2_norm, rel=1e-9, abs=1e-15)


@pytest.mark.parametrize("which", ["flagship", "flagship_paper"])
def test_violations_reported_in_metres_and_radians(which, request, uav):
    """max_violation and group_violations are those numpy computes from the returned inputs."""
    solver = request.getfixturevalue(which)
    for p in uav.instances():
        solver.reset()
        r = solver.solve(p)
        v = uav.violations(p, r.solution)
        assert r.group_violations["obstacles"] == pytest.approx(v["obstacles"], abs=1e-9)
        assert r.group_violations["rate"] == pytest.approx(v["rate"], abs=1e-9)
        assert r.max_violation == pytest.approx(max(v["obstacles"], v["rate"]), abs=1e-9)
        assert r.constraints_met == (max(v["obstacles"], v["rate"]) <= 1e-3)
        assert v["box"] == 0.0
        if r.exit_status == "Converged":
            assert r.constraints_met


def test_named_solve_equals_positional(flagship, uav):
    x0 = [1.0, 0.5, 1.0, 1.0, 0.0, 0.0, 0.0, 0.05]
    xref = [6.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    circles = [[2.2, 0.4, 0.7], [2.5, -0.8, 0.6]]
    segments = [[3.0, -3.0, 3.0, -0.6], [3.0, 0.6, 3.0, 3.0]]
    p = uav.parameter(x0, xref, circles=circles, segments=segments)
    assert np.array_equal(flagship.parameter_vector(x0=x0, xref=xref, circles=circles, segments=segments), p)
    guess = np.tile([9.81, 0.0, 0.0], 40)
    flagship.set_settings(time_budget_ms=0)  # a solve cut short by a loaded machine would differ
    r1 = flagship.solve(p, initial_guess=guess)
    r2 = flagship.solve(x0=x0, xref=xref, circles=circles, segments=segments, initial_guess=guess)
    assert r1.solution.tobytes() == r2.solution.tobytes()
    assert r1.cost == r2.cost and r1.exit_status == r2.exit_status
    with pytest.raises(codegen.SolverError, match="circles"):
        flagship.solve(x0=x0, circles=[[0.0, 0.0, 1.0]] * 6)
    with pytest.raises(codegen.SolverError, match="segments"):
        flagship.solve(x0=x0, segments=[[0.0, 0.0, 1.0]])
    with pytest.raises(codegen.SolverError, match="nonsense"):
        flagship.solve(x0=x0, nonsense=[1.0])
    with pytest.raises(codegen.SolverError, match="x0"):
        flagship.solve(xref=xref)  # x0 has no default


BAD_REQUESTS = [
    ("parameter", "short", lambda p, z: dict(p=p[:-1])),
    ("parameter", "long", lambda p, z: dict(p=p + [0.0])),
    ("parameter", "NaN", lambda p, z: dict(p=p[:5] + [math.nan] + p[6:])),
    ("parameter", "Inf", lambda p, z: dict(p=p[:40] + [math.inf] + p[41:])),
    ("parameter", "-Inf", lambda p, z: dict(p=p[:76] + [-math.inf])),
    ("initial_guess", "short", lambda p, z: dict(p=p, initial_guess=z[:-3])),
    ("initial_guess", "NaN", lambda p, z: dict(p=p, initial_guess=np.r_[z[:7], math.nan, z[8:]])),
    ("initial_guess", "Inf", lambda p, z: dict(p=p, initial_guess=np.r_[z[:119], math.inf])),
    ("initial_penalty", "NaN", lambda p, z: dict(p=p, initial_penalty=math.nan)),
    ("initial_penalty", "zero", lambda p, z: dict(p=p, initial_penalty=0.0)),
]


@pytest.mark.parametrize("field,what,make", BAD_REQUESTS, ids=[f"{f}-{w}" for f, w, _ in BAD_REQUESTS])
def test_bad_request_rejected_and_warm_start_kept(flagship_folder, uav, field, what, make):
    """A rejected solve raises SolverError naming the field, and changes nothing:
    the next good (warm-started) solve gives the same bits as without it."""
    ins = uav.instances()
    a, b = codegen.load(flagship_folder), codegen.load(flagship_folder)
    for s in (a, b):  # the same bits and iterations whatever the machine's load
        s.set_settings(time_budget_ms=0)
    ra, rb = a.solve(ins[1]), b.solve(ins[1])
    assert ra.solution.tobytes() == rb.solution.tobytes()
    with pytest.raises(codegen.SolverError, match=field) as ei:
        b.solve(**make(list(ins[2]), rb.solution.copy()))
    assert what != "NaN" or "NaN" in str(ei.value) or "nan" in str(ei.value)
    # warm-started solves on a different instance: bit-identical
    ra2, rb2 = a.solve(ins[2]), b.solve(ins[2])
    assert ra2.solution.tobytes() == rb2.solution.tobytes()
    assert ra2.num_inner_iterations == rb2.num_inner_iterations
    assert np.all(np.isfinite(rb2.solution))


def test_same_solve_twice_same_bits(flagship, uav):
    guess = np.tile([9.81, 0.0, 0.0], 40)
    flagship.set_settings(time_budget_ms=0)
    for p in uav.instances():
        r1 = flagship.solve(p, initial_guess=guess)
        r2 = flagship.solve(p, initial_guess=guess)
        assert r1.solution.tobytes() == r2.solution.tobytes()
        assert r1.cost == r2.cost and r1.psi == r2.psi and r1.f2_norm == r2.f2_norm
        assert r1.num_inner_iterations == r2.num_inner_iterations
    # reset() returns to the cold start: the same as the first cold solve
    flagship.reset()
    r3 = flagship.solve(uav.instances()[0])
    flagship.reset()
    r4 = flagship.solve(uav.instances()[0])
    assert r3.solution.tobytes() == r4.solution.tobytes()


def test_solution_always_finite(flagship, uav):
    """Extreme but finite requests still return finite solutions in the box."""
    hover = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    cases = [
        uav.parameter(hover, [1e4, -1e4, 1e3, 0, 0, 0, 0, 0]),  # goal very far away
        uav.parameter([0.0, 0.0, 1.0, 30.0, -30.0, 10.0, 0.5, -0.5], [0.0] * 8),  # fast, tilted
        uav.parameter(hover, [6.0, 0, 1, 0, 0, 0, 0, 0], circles=[[0.0, 0.0, 0.7]]),  # inside a circle
        uav.parameter(hover, [6.0, 0, 1, 0, 0, 0, 0, 0], segments=[[0.0, 0.0, 0.0, 0.0]]),  # zero length
        uav.parameter(hover, [6.0, 0, 1, 0, 0, 0, 0, 0], segments=[[0.0, -1.0, 0.0, 1.0]]),  # inside a wall
    ]
    for p in cases:
        r = flagship.solve(p, initial_guess=np.tile([9.81, 0.0, 0.0], 40))
        assert np.all(np.isfinite(r.solution)), p
        assert np.isfinite(r.cost) and np.isfinite(r.f2_norm)
        assert np.all(r.solution >= np.tile([5.0, -0.2, -0.2], 40))
        assert np.all(r.solution <= np.tile([13.5, 0.2, 0.2], 40))


def test_settings_round_trip(flagship):
    flagship.set_settings(time_budget_ms=0, max_inner_iterations=1000, tolerance=1e-6)
    s = flagship.settings
    assert s["time_budget_ms"] == 0 and s["max_inner_iterations"] == 1000 and s["tolerance"] == 1e-6
    with pytest.raises(codegen.SolverError, match="lbfgs_memory"):
        flagship.set_settings(lbfgs_memory=5)
    with pytest.raises(codegen.SolverError, match="tolerance"):
        flagship.set_settings(tolerance=math.nan)


def test_evaluate_gradient_matches_finite_differences(flagship, uav):
    """The adjoint sweep's gradient of psi = J + q ||G||^2 against central differences."""
    p = uav.instances()[3]
    rng = np.random.default_rng(3)
    z = np.tile([9.81, 0.0, 0.0], 40) + rng.uniform(-0.05, 0.05, 120)
    q = 1e3
    psi, g = flagship.evaluate_psi_grad(p, z, q)
    J, h, G = flagship.evaluate(p, z)
    assert psi == pytest.approx(J + q * float(G @ G), rel=1e-12)
    eps = 1e-6
    fd = np.empty(120)
    for i in range(120):
        e = np.zeros(120)
        e[i] = eps
        fd[i] = (flagship.evaluate_psi_grad(p, z + e, q)[0] - flagship.evaluate_psi_grad(p, z - e, q)[0]) / (2 * eps)
    assert np.max(np.abs(fd - g)) <= 1e-4 * max(1.0, np.max(np.abs(g)))
