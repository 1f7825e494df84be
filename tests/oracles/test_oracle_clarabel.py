"""Clarabel oracle: the flagship linearised at hover is a convex QP.

The flagship's dynamics are linearised at hover (x = (0, 0, 1, 0, ...),
u = (9.81, 0, 0)) and discretised by forward Euler (Ts = 0.05): x+ = A x +
B u + c. With docs/FLAGSHIP.md's quadratic cost, the input box and the rate limits
|du| <= 0.08 on phi_ref and theta_ref, and no obstacles, single shooting
gives a strictly convex QP in z, built here with numpy and solved by
Clarabel to 1e-12. The same problem is built with the DSL (discrete
dynamics of the linear model, augmented-Lagrangian outer loop, tight
tolerances, no time budget) and must match Clarabel's solution and cost to
1e-5 relative.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import pytest

import codegen

clarabel = pytest.importorskip("clarabel")
sp = pytest.importorskip("scipy.sparse")

NX, NU, N, TS = 8, 3, 40, 0.05
X_HOVER = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
U_HOVER = np.array([9.81, 0.0, 0.0])
RATE = 0.08
REL = 1e-5


@dataclass
class LinearModel:
    A: np.ndarray
    B: np.ndarray
    c: np.ndarray
    Qx: np.ndarray
    Qu: np.ndarray
    Qdu: np.ndarray
    lo: np.ndarray
    up: np.ndarray


def linear_model(uav) -> LinearModel:
    """The flagship linearised at hover, forward Euler."""
    x, u = ca.SX.sym("x", NX), ca.SX.sym("u", NU)
    f = uav.dynamics(x, u, None)
    F = ca.Function("lin", [x, u], [f, ca.jacobian(f, x), ca.jacobian(f, u)])
    f0, Ac, Bc = (np.array(v) for v in F(X_HOVER, U_HOVER))
    f0 = f0.ravel()
    assert np.allclose(f0, 0.0, atol=1e-12), "hover is an equilibrium"
    cc = f0 - Ac @ X_HOVER - Bc @ U_HOVER
    return LinearModel(A=np.eye(NX) + TS * Ac, B=TS * Bc, c=TS * cc,
                       Qx=np.diag(uav.WEIGHTS["Qx"]), Qu=np.diag(uav.WEIGHTS["Qu"]),
                       Qdu=np.diag(uav.WEIGHTS["Qdu"]), lo=np.array(uav.U_MIN), up=np.array(uav.U_MAX))


@pytest.fixture(scope="module")
def model(uav) -> LinearModel:
    return linear_model(uav)


def dsl_problem(m: LinearModel, name: str = "lin_uav", **settings) -> codegen.Problem:
    prob = codegen.Problem(name, nx=NX, nu=NU, horizon=N, ts=TS)
    for name, size in (("x0", 8), ("xref", 8), ("uref", 3), ("uprev", 3)):
        prob.parameter(name, size)
    prob.initial_state("x0")
    prob.previous_input("uprev")
    A, B, c = ca.DM(m.A), ca.DM(m.B), ca.DM(m.c)
    prob.discrete_dynamics(lambda x, u, p: ca.mtimes(A, x) + ca.mtimes(B, u) + c)
    Qx, Qu, Qdu = ca.DM(m.Qx), ca.DM(m.Qu), ca.DM(m.Qdu)

    def stage_cost(s):
        ex, eu, du = s.p.xref - s.x_next, s.p.uref - s.u, s.u - s.u_prev
        return ca.bilin(Qx, ex, ex) + ca.bilin(Qu, eu, eu) + ca.bilin(Qdu, du, du)

    prob.stage_cost(stage_cost)
    prob.input_bounds(list(m.lo), list(m.up))
    prob.rate_limit([1, 2], RATE)
    prob.initial_guess(list(U_HOVER))
    prob.settings(**settings)
    return prob


#: tight settings: augmented Lagrangian (a pure penalty needs q ~ 1e9 here), no time budget
TIGHT = dict(outer_method="alm", tolerance=1e-8, constraint_tolerance=1e-8, initial_penalty=1e3,
             penalty_factor=4.0, sufficient_decrease=0.25, max_outer_iterations=30, max_inner_iterations=5000,
             time_budget_ms=0.0, stop_on="scaled_residual", rate_limits="penalty")


@pytest.fixture(scope="module")
def lin_solver(model, tmp_path_factory) -> codegen.Solver:
    return codegen.load(codegen.build(dsl_problem(model, **TIGHT), out=tmp_path_factory.mktemp("lin_uav")))


@pytest.fixture(scope="module")
def lin_solver_projected(model, tmp_path_factory) -> codegen.Solver:
    """The same QP with the rate limits exact: z projected onto each input's box-and-rate chain."""
    tight = dict(TIGHT, rate_limits="projected")
    return codegen.load(codegen.build(dsl_problem(model, name="lin_uav_proj", **tight),
                                      out=tmp_path_factory.mktemp("lin_uav_proj")))


@dataclass
class QPSolution:
    z: np.ndarray
    cost: float
    status: str
    rate_slack: np.ndarray  # 0.08 - |du| per rate entry (>= 0 when feasible)
    box_slack: np.ndarray   # distance to the nearer bound per entry


def solve_qp(m: LinearModel, x0, xref, uref, uprev) -> QPSolution:
    """Condense the horizon (X = Sx x0 + Su z + Sc) and solve the QP with Clarabel."""
    x0, xref, uref, uprev = map(np.asarray, (x0, xref, uref, uprev))
    nz = N * NU
    Sx = np.zeros((N * NX, NX))
    Su = np.zeros((N * NX, nz))
    Sc = np.zeros(N * NX)
    Ak, ck = np.eye(NX), np.zeros(NX)
    powers = [np.eye(NX)]
    for _ in range(N):
        powers.append(m.A @ powers[-1])
    for k in range(N):
        Ak = m.A @ Ak
        ck = m.A @ ck + m.c
        Sx[k * NX:(k + 1) * NX] = Ak
        Sc[k * NX:(k + 1) * NX] = ck
        for j in range(k + 1):
            Su[k * NX:(k + 1) * NX, j * NU:(j + 1) * NU] = powers[k - j] @ m.B
    Qb, Qub, Qdb = (np.kron(np.eye(N), Q) for Q in (m.Qx, m.Qu, m.Qdu))
    D = np.eye(nz) - np.eye(nz, k=-NU)  # du_k = u_k - u_{k-1}
    d0 = np.zeros(nz)
    d0[:NU] = -uprev
    r = Sx @ x0 + Sc - np.tile(xref, N)
    ur = -np.tile(uref, N)
    # J = (Su z + r)' Qb (Su z + r) + (z + ur)' Qub (z + ur) + (D z + d0)' Qdb (D z + d0)
    P = 2.0 * (Su.T @ Qb @ Su + Qub + D.T @ Qdb @ D)
    q = 2.0 * (Su.T @ Qb @ r + Qub @ ur + D.T @ Qdb @ d0)
    const = r @ Qb @ r + ur @ Qub @ ur + d0 @ Qdb @ d0
    rows = [k * NU + i for k in range(N) for i in (1, 2)]
    Dr, dr = D[rows], d0[rows]
    lo, up = np.tile(m.lo, N), np.tile(m.up, N)
    Aineq = np.vstack([np.eye(nz), -np.eye(nz), Dr, -Dr])
    bineq = np.concatenate([up, -lo, RATE - dr, RATE + dr])
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = 1e-12
    solver = clarabel.DefaultSolver(sp.csc_matrix(np.triu(P)), q, sp.csc_matrix(Aineq), bineq,
                                    [clarabel.NonnegativeConeT(len(bineq))], s)
    res = solver.solve()
    z = np.array(res.x)
    du = Dr @ z + dr
    return QPSolution(z=z, cost=float(0.5 * z @ P @ z + q @ z + const), status=str(res.status),
                      rate_slack=np.concatenate([RATE - du, RATE + du]),
                      box_slack=np.minimum(z - lo, up - z))


def _case(axis=None, step=0.0, uprev=U_HOVER, xref=None):
    x0 = X_HOVER.copy()
    if xref is None:
        xref = X_HOVER.copy()
        xref[axis] += step
    return x0, np.asarray(xref, float), U_HOVER.copy(), np.asarray(uprev, float)


CASES = {
    "x+1m": _case(0, 1.0), "x+5m": _case(0, 5.0),
    "y+1m": _case(1, 1.0), "y+5m": _case(1, 5.0),
    "z+1m": _case(2, 1.0), "z+5m": _case(2, 5.0),
    # uprev tilted the other way: the first stages must ramp at the rate limit
    "rate-active": _case(xref=[2.0, -2.0, 1.5, 0, 0, 0, 0, 0], uprev=[9.81, -0.2, 0.2]),
}


def _p(case):
    return np.concatenate(case)


@pytest.fixture(scope="module")
def qp_solutions(model):
    out = {}
    for name, case in CASES.items():
        out[name] = solve_qp(model, *case)
        assert out[name].status == "Solved", (name, out[name].status)
    return out


def test_qp_condensing_matches_the_dsl_model(lin_solver, qp_solutions):
    """The numpy QP and the generated C agree on the cost and the constraints at Clarabel's z."""
    for name, qs in qp_solutions.items():
        J, h, G = lin_solver.evaluate(_p(CASES[name]), qs.z)
        assert J == pytest.approx(qs.cost, rel=1e-10), name
        assert np.linalg.norm(G) <= 1e-8, (name, np.linalg.norm(G))
        # the rate entries of h are the QP's rate rows, in another order
        assert np.sort(-h) == pytest.approx(np.sort(qs.rate_slack), abs=1e-9), name


def test_active_constraints_in_the_oracle(qp_solutions):
    """The instances exercise what they should: active rate limits and active bounds."""
    assert qp_solutions["rate-active"].rate_slack.min() < 1e-8
    assert qp_solutions["x+5m"].rate_slack.min() < 1e-8
    assert qp_solutions["x+5m"].box_slack.min() < 1e-8
    assert qp_solutions["z+1m"].rate_slack.min() > 1e-3  # unconstrained rates


@pytest.mark.parametrize("name", list(CASES))
@pytest.mark.parametrize("rates", ["penalised", "projected"])
def test_matches_clarabel(lin_solver, lin_solver_projected, qp_solutions, name, rates):
    qs = qp_solutions[name]
    if rates == "projected":
        lin_solver = lin_solver_projected
    lin_solver.reset()  # no multipliers carried over from another instance
    r = lin_solver.solve(_p(CASES[name]), initial_guess=np.tile(U_HOVER, N))
    zerr = np.linalg.norm(r.solution - qs.z) / np.linalg.norm(qs.z)
    cerr = abs(r.cost - qs.cost) / abs(qs.cost)
    print(f"{name}: |z - z*|/|z*| = {zerr:.2e}, |J - J*|/|J*| = {cerr:.2e}, {r.exit_status}, "
          f"outer {r.num_outer_iterations}, inner {r.num_inner_iterations}, ||G|| {r.f2_norm:.1e}, "
          f"min rate slack {qs.rate_slack.min():.1e}")
    assert r.exit_status == "Converged"
    assert zerr <= REL and cerr <= REL
    # the constraint tolerance bounds the largest violation (here in input units: radians)
    assert r.max_violation <= 1e-8 and r.constraints_met and r.f2_norm <= 1e-7
    # the multipliers of the rate limits agree with the QP's active set
    if qs.rate_slack.min() < 1e-8 and rates == "penalised":
        assert max(r.lagrange_multipliers) > 0.0
    if rates == "projected":
        # exact: no rate entry in h, and the chain is met to rounding
        du = np.diff(np.r_[_p(CASES[name])[19:22].reshape(1, 3), r.solution.reshape(N, 3)], axis=0)[:, 1:]
        assert np.abs(du).max() <= RATE + 1e-12 and r.group_violations["rate"] <= 1e-12


def test_pure_penalty_does_not_diverge_at_huge_penalties(model, tmp_path):
    """Pure penalty with a tolerance it cannot meet: the schedule goes on growing q
    (10x per outer iteration). The answer must not get worse than it was after a
    few outer iterations (||G|| ~ 4e-9 at q = 1e9 here)."""
    s = codegen.load(codegen.build(dsl_problem(model, outer_method="penalty", tolerance=1e-12,
                                               constraint_tolerance=1e-12, initial_penalty=1e3,
                                               penalty_factor=10.0, max_outer_iterations=7,
                                               max_inner_iterations=300, time_budget_ms=0.0),
                                   out=tmp_path))
    case = CASES["x+1m"]
    qs = solve_qp(model, *case)
    r7 = s.solve(_p(case), initial_guess=np.tile(U_HOVER, N))
    s.set_settings(max_outer_iterations=25)
    r25 = s.solve(_p(case), initial_guess=np.tile(U_HOVER, N))
    e7 = np.linalg.norm(r7.solution - qs.z) / np.linalg.norm(qs.z)
    e25 = np.linalg.norm(r25.solution - qs.z) / np.linalg.norm(qs.z)
    print(f"7 outer (q {r7.penalty:.0e}): ||G|| {r7.f2_norm:.2e}, z error {e7:.1e}; "
          f"25 outer (q {r25.penalty:.0e}): ||G|| {r25.f2_norm:.2e}, z error {e25:.1e}")
    assert e7 <= 1e-4
    assert r25.f2_norm <= max(10 * r7.f2_norm, 1e-6), "||G|| grew with the penalty"
    assert e25 <= 1e-4, "the solution moved away from the QP's"
