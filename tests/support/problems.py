"""Small problems the tests of several layers build: the point mass of the problem forms, IPOPT
with the constraints hard (the oracle of the general forms), the double integrator and the planar
point of the linking tests, and examples/nlp.py's Rosenbrock solved to a tighter tolerance."""
from __future__ import annotations

import casadi as ca
import numpy as np

import codegen
from support import import_example

#: the sampling time of the point mass
TS = 0.1


def ipopt_hard(fp, extra=None):
    """IPOPT minimising J(z, p) over the input box with h <= 0 (h = 0 for equalities) hard."""
    H = fp.horizon_functions()
    z = ca.SX.sym("z", fp.nz)
    p = ca.SX.sym("p", fp.np)
    g = [H["h"](z, p), H["rate"](z, p)]
    eq = list(H["is_eq"]) + [0] * int(H["rate"].size1_out(0))
    if "sets" in H:
        g.append(H["sets"](z, p))
        eq += [0] * int(H["sets"].size1_out(0))
    g = ca.vertcat(*g)
    eq = np.array(eq, dtype=bool)
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-12, "ipopt.max_iter": 3000,
            "ipopt.sb": "yes", "ipopt.constr_viol_tol": 1e-10}
    solver = ca.nlpsol("hard", "ipopt", {"x": z, "p": p, "f": H["J"](z, p), "g": g}, opts)
    lbx, ubx = np.array(fp.lower * fp.N), np.array(fp.upper * fp.N)

    def solve(pv, z0):
        sol = solver(x0=z0, p=pv, lbg=np.where(eq, 0.0, -np.inf), ubg=np.zeros(eq.size), lbx=lbx, ubx=ubx)
        assert solver.stats()["success"], solver.stats()["return_status"]
        return float(sol["f"]), np.array(sol["x"]).ravel()
    return solve


def step(x, u):
    """The point mass of the problem-form tests: (x, y, vx, vy) driven by accelerations u over one TS."""
    return ca.vertcat(x[0] + TS * x[2] + 0.5 * TS ** 2 * u[0], x[1] + TS * x[3] + 0.5 * TS ** 2 * u[1],
                      x[2] + TS * u[0], x[3] + TS * u[1])


def dint_problem(name: str = "dint", horizon: int = 12) -> codegen.Problem:
    """A double integrator towards a target, acceleration boxed (one input, 12 stages)."""
    prob = codegen.Problem(name, nx=2, nu=1, horizon=horizon, ts=0.1)
    prob.parameter("x0", 2)
    prob.parameter("target", 1, default=[1.0])
    prob.initial_state("x0")
    prob.continuous_dynamics(lambda x, u, p: ca.vertcat(x[1], u[0]), integrator="rk4")
    prob.stage_cost(lambda s: 10 * (s.x_next[0] - s.p.target) ** 2 + s.x_next[1] ** 2 + 0.1 * s.u[0] ** 2)
    prob.input_bounds([-1.0], [1.0])
    prob.settings(time_budget_ms=0)
    return prob


def planar_problem() -> codegen.Problem:
    """A point in the plane (x, y, vx, vy), two accelerations with exact rate limits (the
    runtime's chain projection), a disc to keep out of (8 stages)."""
    prob = codegen.Problem("planar", nx=4, nu=2, horizon=8, ts=0.1)
    prob.parameter("x0", 4)
    prob.parameter("uprev", 2)
    prob.initial_state("x0")
    prob.previous_input("uprev")
    prob.continuous_dynamics(lambda x, u, p: ca.vertcat(x[2], x[3], u[0], u[1]), integrator="rk4")
    prob.stage_cost(lambda s: (s.x_next[0] - 1.0) ** 2 + (s.x_next[1] - 0.5) ** 2
                    + 0.1 * ca.sumsqr(s.x_next[2:]) + 0.01 * ca.sumsqr(s.u))
    prob.input_bounds([-2.0, -2.0], [2.0, 2.0])
    prob.rate_limit([0, 1], 0.5)
    prob.inequality_constraints(lambda s: ca.vertcat(0.3 ** 2 - (s.x_next[0] - 0.5) ** 2 - (s.x_next[1] - 0.2) ** 2),
                                group="disc")
    prob.settings(time_budget_ms=0, rate_limits="projected")
    return prob


def rosenbrock():
    """examples/nlp.py's constrained Rosenbrock, solved to a tighter tolerance."""
    nlp = import_example("nlp").make_problem()
    nlp.settings(tolerance=1e-7, constraint_tolerance=1e-6, time_budget_ms=0, max_inner_iterations=20000)
    return nlp
