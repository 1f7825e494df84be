"""Optimal control problems from other tools' example sets and from this project's examples.

Each problem is written once, as plain functions of (x, u, p) over a small table of operations
(``CA`` for CasADi symbols, ``NP`` for numpy numbers), and used three ways:

* as a :class:`codegen.Problem` (the project's solver; ``case.make_problem()``);
* as an IPOPT problem (:class:`IpoptOracle`): CasADi's ``nlpsol("ipopt")`` on the same RK4
  discretisation, **multiple shooting** (decision variables u_0, x_1, u_1, x_2, ..., the dynamics as
  equality constraints), every constraint **hard** (input bounds as variable bounds, rate limits and
  path constraints as inequalities), started from zero inputs (inside the box) and their rollout;
* as a numpy check (:func:`evaluate`): an RK4 rollout of the returned inputs alone, the cost and
  the largest violation of every constraint group in its own units, so that nothing a solver
  reports is taken on trust.

The problems (nx / nu / N):

* ``pendulum``: acados' getting-started example, a pendulum on a cart swung up from hanging
  (acados ``examples/acados_python/getting_started``: M = 1 kg, m = 0.1 kg, l = 0.8 m, |F| <= 80 N,
  Q = diag(1e3, 1e3, 1e-2, 1e-2), R = 1e-2); 4 / 1 / 40, Ts = 0.05 s (2 s horizon; acados' example
  has 1 s over 20 steps).
* ``chain``: acados' chain of masses (``examples/acados_python/chain_mass``, after Wirsching,
  Bock and Diehl 2006): a fixed mass, two free masses and a controlled end mass whose velocity is
  the input, springs D = 1, L = 0.033 m, masses 0.033 kg, |u| <= 1 m/s, a wall y >= -0.05 m for
  every mass, the cost tracking the chain's rest position (Q = I, R = 1e-2 I); 15 / 3 / 40,
  Ts = 0.2 s, RK4 in two substeps. Cold starts are chains set swinging by a random constant end
  velocity held for a second.
* ``race_car``: acados' race car (``examples/acados_python/race_cars``, after Kloeser et al. 2020),
  a curvilinear bicycle model (s, n, alpha, v, D, delta) with inputs (dD, ddelta), the track
  half-width |n| <= 0.12 m, |D| <= 1, |delta| <= 0.4, |dD| <= 10, |ddelta| <= 2, lateral and
  longitudinal acceleration within 4 m/s^2 (at x_1 .. x_N, hard; acados makes them soft), and
  acados' weights (progress to s_0 + 3 m in 1 s). 6 / 2 / 50, Ts = 0.02 s. acados' track
  curvature is a CasADi bspline interpolant of a measured track; here it is the closed form
  kappa(s) = 1.5 sin(2 pi s / 4 m) (bends of 0.67 m radius, alternating), written with CasADi
  operations, because the DSL does not take CasADi Functions in callbacks.
* ``crane``: ``examples/crane.py`` (4 / 1 / 40): sway-angle state constraint, track, force rate limit.
* ``bicycle``: ``examples/bicycle.py`` (4 / 2 / 30): a kinematic bicycle among two circles, rate limits.

The closed loop of each problem (:func:`closed_loop`) applies u_0 of every solve to the same RK4
model (no plant mismatch) and re-solves from the reached state, warm-started.
"""
from __future__ import annotations

import importlib.util
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Callable, Dict, List, Optional, Sequence

import casadi as ca
import numpy as np

ROOT = Path(__file__).resolve().parent.parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import codegen  # noqa: E402

#: operations on CasADi symbols
CA = SimpleNamespace(sin=ca.sin, cos=ca.cos, tan=ca.tan, tanh=ca.tanh, sqrt=ca.sqrt,
                     vec=lambda v: ca.vertcat(*v))
#: the same operations on numpy numbers
NP = SimpleNamespace(sin=np.sin, cos=np.cos, tan=np.tan, tanh=np.tanh, sqrt=np.sqrt,
                     vec=lambda v: np.array([float(a) for a in v]))

#: the project's settings for "accuracy" (the README's accuracy row): the time budget lifted
ACCURACY = {"tolerance": 1e-5, "constraint_tolerance": 1e-4, "time_budget_ms": 0}
#: a constraint is met when its numpy violation is at most this (the default constraint_tolerance)
MET_TOL = 1e-3
#: "within 1%": J <= J_ipopt + WITHIN_REL |J_ipopt| + WITHIN_ABS
WITHIN_REL, WITHIN_ABS = 0.01, 1e-9


def _example(name: str):
    """Import examples/<name>.py by path (cached as examples_<name>, as the tests' conftest does)."""
    key = f"examples_{name}"
    if key in sys.modules:
        return sys.modules[key]
    spec = importlib.util.spec_from_file_location(key, ROOT / "examples" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[key] = mod
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    return mod


@dataclass
class OcpCase:
    """One optimal control problem: its model, constraints and instances, written once.

    Parameter vectors p are the codegen problem's (x0 first). Path constraints are
    ``path(k, x_next, u, p, m) -> {group: [h, ...]}`` with h <= 0, in the group's own units.
    """

    name: str  #: short name
    source: str  #: where the problem comes from
    nx: int
    nu: int
    N: int
    ts: float
    substeps: int  #: RK4 substeps per sampling interval
    f: Callable  #: continuous dynamics f(x, u, p, m) -> list
    stage_cost: Callable  #: l(k, x_next, u, u_prev, p, m), k an int or a CasADi symbol
    terminal_cost: Callable  #: V(x_N, p, m)
    path: Callable  #: path(k, x_next, u, p, m) -> {group: [h...]}
    u_lo: List[float]
    u_hi: List[float]
    make_problem: Callable[[str], "codegen.Problem"]  #: the codegen problem, named
    instances: Callable[[int, int], List[np.ndarray]]  #: seeded cold-start parameter vectors
    loop_start: np.ndarray  #: the closed loop's first parameter vector
    loop_steps: int  #: closed-loop length
    rate: Optional[List[float]] = None  #: |u_k - u_{k-1}| <= rate, u_{-1} = p[uprev]
    uprev: Optional[slice] = None  #: where u_{-1} sits in p
    loop_done: Optional[Callable[[np.ndarray], bool]] = None  #: the loop's goal reached (state)
    loop_failed: Optional[Callable[[np.ndarray], bool]] = None  #: the loop has failed (state): stop
    notes: str = ""

    def x0(self, p) -> Any:
        return p[0:self.nx]

    def u_prev0(self, p, m=NP) -> Any:
        if self.uprev is None:
            return m.vec([0.0] * self.nu) if m is NP else ca.DM.zeros(self.nu)
        return p[self.uprev]

    def step(self, x, u, p, m=NP):
        """One sampling interval: RK4 in ``substeps`` steps (as codegen's integrator="rk4")."""
        h = self.ts / self.substeps
        for _ in range(self.substeps):
            k1 = m.vec(self.f(x, u, p, m))
            k2 = m.vec(self.f(x + h / 2 * k1, u, p, m))
            k3 = m.vec(self.f(x + h / 2 * k2, u, p, m))
            k4 = m.vec(self.f(x + h * k3, u, p, m))
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    def next_parameters(self, p: np.ndarray, x_next: np.ndarray, u0: np.ndarray) -> np.ndarray:
        """The closed loop's next parameter vector: the reached state, u_{-1} = the applied input."""
        q = np.array(p, float)
        q[0:self.nx] = x_next
        if self.uprev is not None:
            q[self.uprev] = u0
        return q


# ------------------------------------------------------------------ numpy evaluation
def rollout(case: OcpCase, p: Sequence[float], z: Sequence[float]) -> np.ndarray:
    """States x_0 .. x_N of the inputs z from x0 = p[:nx] (numpy RK4), shape (N + 1, nx)."""
    p = np.asarray(p, float)
    u = np.asarray(z, float).reshape(case.N, case.nu)
    xs = [np.asarray(case.x0(p), float)]
    with np.errstate(all="ignore"):
        for k in range(case.N):
            xs.append(case.step(xs[-1], u[k], p, NP))
    return np.array(xs)


def evaluate(case: OcpCase, p: Sequence[float], z: Sequence[float]) -> Dict[str, Any]:
    """Cost and violations of the plan z, by numpy from the inputs alone.

    Returns ``{"cost", "violation" (the largest, 0 when met), "groups" {name: largest violation},
    "finite"}``; input bounds and rate limits are groups "box" and "rate".
    """
    p = np.asarray(p, float)
    u = np.asarray(z, float).reshape(case.N, case.nu)
    xs = rollout(case, p, z)
    groups: Dict[str, float] = {"box": float(np.max(np.maximum(u - case.u_hi, np.array(case.u_lo) - u)))}
    J = 0.0
    up = np.asarray(case.u_prev0(p), float)
    with np.errstate(all="ignore"):
        for k in range(case.N):
            J += float(case.stage_cost(k, xs[k + 1], u[k], up, p, NP))
            for g, hs in case.path(k, xs[k + 1], u[k], p, NP).items():
                groups[g] = max(groups.get(g, -np.inf), max(float(h) for h in hs))
            up = u[k]
        J += float(case.terminal_cost(xs[-1], p, NP))
    if case.rate is not None:
        du = np.diff(np.vstack([np.asarray(case.u_prev0(p), float), u]), axis=0)
        groups["rate"] = float(np.max(np.abs(du) - np.asarray(case.rate)))
    groups = {g: max(v, 0.0) if math.isfinite(v) else math.inf for g, v in groups.items()}
    finite = bool(np.all(np.isfinite(xs)) and math.isfinite(J))
    viol = max(groups.values()) if finite else math.inf
    return {"cost": J if finite else math.inf, "violation": viol, "groups": groups, "finite": finite}


def within(cost: float, ref: float) -> bool:
    """cost within 1% of the reference (or below it)."""
    return math.isfinite(cost) and cost <= ref + WITHIN_REL * abs(ref) + WITHIN_ABS


# ------------------------------------------------------------------ IPOPT, multiple shooting
class IpoptOracle:
    """IPOPT (CasADi nlpsol) on the case's RK4 discretisation, multiple shooting, constraints hard.

    ``solve(p, w0=None)`` starts from zero inputs (clipped into the box) and their rollout, or
    from ``w0`` (a previous ``w``, e.g. shifted); returns the inputs z, the numpy evaluation of
    z, IPOPT's status, iterations and its own wall time.
    """

    def __init__(self, case: OcpCase, tol: float = 1e-8, max_iter: int = 3000):
        self.case = c = case
        p = ca.SX.sym("p", self._np())
        x = c.x0(p)
        up = c.u_prev0(p, CA)
        w, g, lbw, ubw, lbg, ubg = [], [], [], [], [], []
        J = 0
        for k in range(c.N):
            uk = ca.SX.sym(f"u{k}", c.nu)
            xk = ca.SX.sym(f"x{k + 1}", c.nx)
            w += [uk, xk]
            lbw += list(c.u_lo) + [-np.inf] * c.nx
            ubw += list(c.u_hi) + [np.inf] * c.nx
            g.append(xk - c.step(x, uk, p, CA))
            lbg += [0.0] * c.nx
            ubg += [0.0] * c.nx
            for hs in c.path(k, xk, uk, p, CA).values():
                g += list(hs)
                lbg += [-np.inf] * len(hs)
                ubg += [0.0] * len(hs)
            if c.rate is not None:
                du = uk - up
                g.append(du)
                lbg += [-r for r in c.rate]
                ubg += list(c.rate)
            J = J + c.stage_cost(k, xk, uk, up, p, CA)
            x, up = xk, uk
        J = J + c.terminal_cost(x, p, CA)
        self.nw = sum(v.numel() for v in w)
        self.lbw, self.ubw = np.array(lbw), np.array(ubw)
        self.lbg, self.ubg = np.array(lbg), np.array(ubg)
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": tol,
                "ipopt.max_iter": max_iter, "ipopt.constr_viol_tol": 1e-9,
                "show_eval_warnings": False}
        self.solver = ca.nlpsol(f"ipopt_{c.name}", "ipopt", {"x": ca.vertcat(*w), "p": p, "f": J,
                                                            "g": ca.vertcat(*g)}, opts)

    def _np(self) -> int:
        return len(self.case.instances(1, 0)[0])

    def start(self, p: np.ndarray) -> np.ndarray:
        """Zero inputs clipped into the box and their rollout (x0 repeated where it is not finite)."""
        c = self.case
        u = np.clip(np.zeros(c.nu), c.u_lo, c.u_hi)
        z = np.tile(u, c.N)
        xs = rollout(c, p, z)
        if not np.all(np.isfinite(xs)):
            xs = np.tile(np.asarray(c.x0(p), float), (c.N + 1, 1))
        return np.concatenate([np.r_[u, xs[k + 1]] for k in range(c.N)])

    def from_inputs(self, p: np.ndarray, z: np.ndarray) -> np.ndarray:
        """w of the inputs z (clipped into the box) and their rollout."""
        c = self.case
        u = np.clip(np.asarray(z, float).reshape(c.N, c.nu), c.u_lo, c.u_hi)
        xs = rollout(c, p, u.reshape(-1))
        return np.concatenate([np.r_[u[k], xs[k + 1]] for k in range(c.N)])

    def inputs(self, w: np.ndarray) -> np.ndarray:
        c = self.case
        return np.asarray(w, float).reshape(c.N, c.nu + c.nx)[:, :c.nu].reshape(-1)

    @staticmethod
    def shift(case: OcpCase, w: np.ndarray) -> np.ndarray:
        """w shifted by one stage, the last stage repeated (a closed loop's warm start)."""
        W = np.asarray(w, float).reshape(case.N, case.nu + case.nx)
        return np.vstack([W[1:], W[-1:]]).reshape(-1)

    def solve(self, p: Sequence[float], w0: Optional[np.ndarray] = None) -> Dict[str, Any]:
        p = np.asarray(p, float)
        w0 = self.start(p) if w0 is None else np.clip(w0, self.lbw, self.ubw)
        t0 = time.perf_counter()
        sol = self.solver(x0=w0, p=p, lbx=self.lbw, ubx=self.ubw, lbg=self.lbg, ubg=self.ubg)
        wall = time.perf_counter() - t0
        st = self.solver.stats()
        w = np.array(sol["x"]).reshape(-1)
        z = self.inputs(w)
        ev = evaluate(self.case, p, z)
        return {"z": z, "w": w, "eval": ev, "f": float(sol["f"]), "status": st.get("return_status", "?"),
                "success": bool(st.get("success", False)), "iterations": int(st.get("iter_count", -1)),
                "time_ms": 1e3 * float(st.get("t_wall_total", wall))}


# ------------------------------------------------------------------ the problems
def _quad(v, w) -> Any:
    return sum(wi * vi * vi for vi, wi in zip(v, w))


def _pendulum() -> OcpCase:
    M, m_, l_, g = 1.0, 0.1, 0.8, 9.81
    ts, N, FMAX = 0.05, 40, 80.0
    Q, R = [1e3, 1e3, 1e-2, 1e-2], [1e-2]

    def f(x, u, p, m):
        th, v, w, F = x[1], x[2], x[3], u[0]
        s, c = m.sin(th), m.cos(th)
        den = M + m_ - m_ * c * c
        return [v, w, (-m_ * l_ * s * w * w + m_ * g * c * s + F) / den,
                (-m_ * l_ * c * s * w * w + F * c + (M + m_) * g * s) / (l_ * den)]

    def make_problem(name: str = "ocp_pendulum") -> codegen.Problem:
        prob = codegen.Problem(name, nx=4, nu=1, horizon=N, ts=ts)
        prob.parameter("x0", 4)
        prob.initial_state("x0")
        prob.continuous_dynamics(lambda x, u, p: CA.vec(f(x, u, p, CA)), integrator="rk4")
        prob.stage_cost(lambda s: ts * (_quad([s.x_next[i] for i in range(4)], Q) + R[0] * s.u[0] ** 2))
        prob.terminal_cost(lambda x, p: _quad([x[i] for i in range(4)], Q))
        prob.input_bounds([-FMAX], [FMAX])
        return prob

    def instances(n: int, seed: int) -> List[np.ndarray]:
        rng = np.random.default_rng(seed)
        return [np.array([rng.uniform(-0.5, 0.5), math.pi + rng.uniform(-0.5, 0.5),
                          rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5)]) for _ in range(n)]

    return OcpCase(
        name="pendulum", source="acados examples: getting_started (pendulum on a cart, swing-up)",
        nx=4, nu=1, N=N, ts=ts, substeps=1, f=f,
        stage_cost=lambda k, xn, u, up, p, m: ts * (_quad([xn[i] for i in range(4)], Q) + R[0] * u[0] * u[0]),
        terminal_cost=lambda x, p, m: _quad([x[i] for i in range(4)], Q),
        path=lambda k, xn, u, p, m: {},
        u_lo=[-FMAX], u_hi=[FMAX], make_problem=make_problem, instances=instances,
        loop_start=np.array([0.0, math.pi, 0.0, 0.0]), loop_steps=60,
        notes="no state constraints (as acados' example): the box on F only")


CHAIN_M = 2  # free masses between the fixed one and the controlled end
CHAIN_D, CHAIN_L, CHAIN_MASS, CHAIN_WALL = 1.0, 0.033, 0.033, -0.05
CHAIN_END = np.array([1.0, 0.0, 0.0])


def _chain_f(x, u, p, m):
    """acados' chain: positions of masses 1..M+1, velocities of 1..M; the end mass moves at u."""
    Mf = CHAIN_M
    pos = [[0.0, 0.0, 0.0]] + [[x[3 * i + j] for j in range(3)] for i in range(Mf + 1)]
    vel = [x[3 * (Mf + 1) + j] for j in range(3 * Mf)]
    F = []
    for i in range(Mf + 1):
        d = [pos[i + 1][j] - pos[i][j] for j in range(3)]
        nd = m.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        F.append([CHAIN_D * (1 - CHAIN_L / nd) * d[j] for j in range(3)])
    acc = []
    for i in range(Mf):
        acc += [(F[i + 1][j] - F[i][j]) / CHAIN_MASS + (-9.81 if j == 2 else 0.0) for j in range(3)]
    return vel + [u[j] for j in range(3)] + acc


def _chain_rest(end=CHAIN_END) -> np.ndarray:
    """The chain at rest with the end mass at ``end`` (Newton on the free masses' accelerations)."""
    Mf = CHAIN_M
    y = ca.SX.sym("y", 3 * Mf)
    x = ca.vertcat(y, ca.DM(end), ca.DM.zeros(3 * Mf))
    acc = ca.vertcat(*_chain_f(x, ca.DM.zeros(3), None, CA)[3 * Mf + 3:])
    rf = ca.rootfinder("chain_rest", "newton", ca.Function("acc", [y], [acc]))
    guess = np.concatenate([end * (i + 1) / (Mf + 1) + np.array([0, 0, -0.1]) for i in range(Mf)])
    free = np.array(rf(guess)).reshape(-1)
    return np.concatenate([free, end, np.zeros(3 * Mf)])


def _chain() -> OcpCase:
    ts, N, nx, nu = 0.2, 40, 6 * CHAIN_M + 3, 3
    rest = _chain_rest()
    R = 1e-2
    ys = [3 * i + 1 for i in range(CHAIN_M + 1)]  # y of every moving mass

    def stage_cost(k, xn, u, up, p, m):
        return sum((xn[i] - rest[i]) ** 2 for i in range(nx)) + R * sum(u[j] * u[j] for j in range(nu))

    def terminal_cost(x, p, m):
        return sum((x[i] - rest[i]) ** 2 for i in range(nx))

    def make_problem(name: str = "ocp_chain") -> codegen.Problem:
        prob = codegen.Problem(name, nx=nx, nu=nu, horizon=N, ts=ts)
        prob.parameter("x0", nx)
        prob.initial_state("x0")
        prob.continuous_dynamics(lambda x, u, p: CA.vec(_chain_f(x, u, p, CA)), integrator="rk4", substeps=2)
        prob.stage_cost(lambda s: stage_cost(0, s.x_next, s.u, s.u_prev, None, CA))
        prob.terminal_cost(lambda x, p: terminal_cost(x, p, CA))
        prob.input_bounds([-1.0] * 3, [1.0] * 3)
        lo = [-ca.inf] * nx
        for i in ys:
            lo[i] = CHAIN_WALL
        prob.state_bounds(lo, [ca.inf] * nx, group="wall")
        return prob

    def instances(n: int, seed: int) -> List[np.ndarray]:
        """The chain set swinging: a random constant end velocity held for 1 s from rest, kept only
        when no mass came closer than 2 cm to the wall."""
        rng = np.random.default_rng(seed)
        out = []
        case_stub = SimpleNamespace(ts=ts, substeps=2, f=_chain_f)
        while len(out) < n:
            u = rng.uniform(-1.0, 1.0, 3)
            x = rest.copy()
            ok = True
            for _ in range(5):
                x = OcpCase.step(case_stub, x, u, None, NP)  # type: ignore[arg-type]
                ok = ok and min(x[i] for i in ys) >= CHAIN_WALL + 0.02
            if ok:
                out.append(x)
        return out

    return OcpCase(
        name="chain", source="acados examples: chain_mass (4 masses, a wall), after Wirsching et al. 2006",
        nx=nx, nu=nu, N=N, ts=ts, substeps=2, f=_chain_f, stage_cost=stage_cost,
        terminal_cost=terminal_cost,
        path=lambda k, xn, u, p, m: {"wall": [CHAIN_WALL - xn[i] for i in ys]},
        u_lo=[-1.0] * 3, u_hi=[1.0] * 3, make_problem=make_problem, instances=instances,
        loop_start=instances(1, 123)[0], loop_steps=40,
        notes="RK4 in two substeps of 0.1 s; the wall hard (a state bound)")


RC = SimpleNamespace(m=0.043, C1=0.5, C2=15.5, Cm1=0.28, Cm2=0.05, Cr0=0.011, Cr2=0.006,
                     N_MAX=0.12, D_MAX=1.0, DELTA_MAX=0.40, DD_MAX=10.0, DDELTA_MAX=2.0, A_MAX=4.0,
                     K=1.5, PERIOD=4.0, LAP=8.0, PROGRESS=3.0)


def race_kappa(s, m=NP):
    """The track's curvature: kappa(s) = 1.5 sin(2 pi s / 4 m) (a closed form, not acados' spline)."""
    return RC.K * m.sin(2 * math.pi / RC.PERIOD * s)


def _race_car() -> OcpCase:
    ts, N, nx, nu = 0.02, 50, 6, 2
    Q = [1e-1, 1e-8, 1e-8, 1e-8, 1e-3, 5e-3]
    R = [1e-3, 5e-3]
    Qe = [5e0 / N, 1e1 / N, 1e-8 / N, 1e-8 / N, 5e-3 / N, 2e-3 / N]  # acados' W_e / (N / Tf)

    def fxd(x, m):
        v, D = x[3], x[4]
        return (RC.Cm1 - RC.Cm2 * v) * D - RC.Cr2 * v * v - RC.Cr0 * m.tanh(5 * v)

    def f(x, u, p, m):
        s, n, al, v, D, de = (x[i] for i in range(6))
        kap = race_kappa(s, m)
        sdot = v * m.cos(al + RC.C1 * de) / (1 - kap * n)
        return [sdot, v * m.sin(al + RC.C1 * de), v * RC.C2 * de - kap * sdot,
                fxd(x, m) / RC.m * m.cos(RC.C1 * de), u[0], u[1]]

    def sref(k, p):
        # progress reference of x_{k+1}: s0 + PROGRESS (k + 1) / N
        return p[0] + RC.PROGRESS * (k + 1) / N

    def stage_cost(k, xn, u, up, p, m):
        e = [xn[0] - sref(k, p)] + [xn[i] for i in range(1, 6)]
        return 0.5 * (_quad(e, Q) + _quad([u[0], u[1]], R))

    def terminal_cost(x, p, m):
        e = [x[0] - p[0] - RC.PROGRESS] + [x[i] for i in range(1, 6)]
        return 0.5 * _quad(e, Qe)

    def accel(xn, m):
        F = fxd(xn, m)
        alat = RC.C2 * xn[3] * xn[3] * xn[5] + F * m.sin(RC.C1 * xn[5]) / RC.m
        along = F / RC.m
        return alat, along

    def path(k, xn, u, p, m):
        alat, along = accel(xn, m)
        return {"track": [xn[1] - RC.N_MAX, -xn[1] - RC.N_MAX],
                "actuators": [xn[4] - RC.D_MAX, -xn[4] - RC.D_MAX, xn[5] - RC.DELTA_MAX, -xn[5] - RC.DELTA_MAX],
                "acceleration": [alat - RC.A_MAX, -alat - RC.A_MAX, along - RC.A_MAX, -along - RC.A_MAX]}

    def make_problem(name: str = "ocp_race_car") -> codegen.Problem:
        prob = codegen.Problem(name, nx=nx, nu=nu, horizon=N, ts=ts)
        prob.parameter("x0", nx)
        prob.initial_state("x0")
        prob.continuous_dynamics(lambda x, u, p: CA.vec(f(x, u, p, CA)), integrator="rk4")
        prob.stage_cost(lambda s: stage_cost(s.k_symbol, s.x_next, s.u, s.u_prev, s.p.x0, CA))
        prob.terminal_cost(lambda x, p: terminal_cost(x, p.x0, CA))
        prob.input_bounds([-RC.DD_MAX, -RC.DDELTA_MAX], [RC.DD_MAX, RC.DDELTA_MAX])
        inf = ca.inf
        prob.state_bounds([-inf, -RC.N_MAX, -inf, -inf, -inf, -inf], [inf, RC.N_MAX, inf, inf, inf, inf],
                          group="track")
        prob.state_bounds([-inf, -inf, -inf, -inf, -RC.D_MAX, -RC.DELTA_MAX],
                          [inf, inf, inf, inf, RC.D_MAX, RC.DELTA_MAX], group="actuators")
        prob.inequality_constraints(lambda s: CA.vec(path(0, s.x_next, s.u, None, CA)["acceleration"]),
                                    group="acceleration")
        return prob

    def instances(n: int, seed: int) -> List[np.ndarray]:
        rng = np.random.default_rng(seed)
        return [np.array([rng.uniform(0.0, RC.LAP), rng.uniform(-0.05, 0.05), rng.uniform(-0.1, 0.1),
                          rng.uniform(0.5, 1.5), rng.uniform(0.0, 0.2), rng.uniform(-0.05, 0.05)])
                for _ in range(n)]

    return OcpCase(
        name="race_car", source="acados examples: race_cars (curvilinear bicycle, Kloeser et al. 2020)",
        nx=nx, nu=nu, N=N, ts=ts, substeps=1, f=f, stage_cost=stage_cost, terminal_cost=terminal_cost,
        path=path, u_lo=[-RC.DD_MAX, -RC.DDELTA_MAX], u_hi=[RC.DD_MAX, RC.DDELTA_MAX],
        make_problem=make_problem, instances=instances,
        loop_start=np.array([0.0, 0.0, 0.0, 1.0, 0.1, 0.0]), loop_steps=400,
        loop_done=lambda x: x[0] >= RC.LAP, loop_failed=lambda x: abs(x[1]) > RC.N_MAX + 0.05,
        notes="curvature in closed form (kappa = 1.5 sin(2 pi s / 4 m)); acceleration and track "
              "constraints hard at x_1..x_N; the loop is one lap of 8 m")


def _crane() -> OcpCase:
    cr = _example("crane")
    N, ts = cr.N, cr.TS

    def f(x, u, p, m):
        th, v, w = x[1], x[2], x[3]
        s, c = m.sin(th), m.cos(th)
        den = cr.M_TROLLEY + cr.M_LOAD * s * s
        acc = (u[0] + cr.M_LOAD * s * (cr.L_ROPE * w * w + cr.G * c)) / den
        alpha = (-u[0] * c - cr.M_LOAD * cr.L_ROPE * w * w * c * s - (cr.M_TROLLEY + cr.M_LOAD) * cr.G * s) \
            / (cr.L_ROPE * den) - cr.DAMPING * w
        return [v, w, acc, alpha]

    def stage_cost(k, xn, u, up, p, m):
        return 10.0 * (xn[0] - p[4]) ** 2 + 1.0 * xn[2] ** 2 + 0.5 * xn[1] ** 2 + 0.01 * u[0] ** 2

    def path(k, xn, u, p, m):
        return {"sway": [xn[1] - p[6], -xn[1] - p[6]], "track": [xn[0] - cr.TRACK, -xn[0] - cr.TRACK]}

    return OcpCase(
        name="crane", source="this project: examples/crane.py",
        nx=4, nu=1, N=N, ts=ts, substeps=1, f=f, stage_cost=stage_cost,
        terminal_cost=lambda x, p, m: 0.0, path=path, u_lo=[-cr.F_MAX], u_hi=[cr.F_MAX],
        rate=[cr.F_RATE], uprev=slice(5, 6),
        make_problem=lambda name="ocp_crane": cr.make_problem(name),
        instances=lambda n, seed: [np.array(v, float) for v in cr.random_instances(n, seed)],
        loop_start=np.array([-0.5, 0.0, 0.0, 0.0, 0.7, 0.0, 0.12]), loop_steps=60,
        notes="the example as it is (rate limits penalised by default)")


def _bicycle() -> OcpCase:
    bi = _example("bicycle")
    N, ts = bi.N, bi.TS

    def f(x, u, p, m):
        return [x[3] * m.cos(x[2]), x[3] * m.sin(x[2]), x[3] * m.tan(u[1]) / bi.WHEELBASE, u[0]]

    def stage_cost(k, xn, u, up, p, m):
        e = [xn[i] - p[4 + i] for i in range(4)]
        return (e[0] ** 2 + e[1] ** 2 + 0.5 * e[2] ** 2 + 0.5 * e[3] ** 2 + 0.1 * u[0] ** 2 + 1.0 * u[1] ** 2
                + 2.0 * ((u[0] - up[0]) ** 2 + (u[1] - up[1]) ** 2))

    def path(k, xn, u, p, m):
        hs = []
        for j in range(2):
            cx, cy, r = p[10 + 3 * j], p[11 + 3 * j], p[12 + 3 * j]
            dx, dy = xn[0] - cx, xn[1] - cy
            hs.append(r - m.sqrt(dx * dx + dy * dy + 1e-12))
        return {"obstacles": hs}

    return OcpCase(
        name="bicycle", source="this project: examples/bicycle.py",
        nx=4, nu=2, N=N, ts=ts, substeps=1, f=f, stage_cost=stage_cost,
        terminal_cost=lambda x, p, m: 0.0, path=path, u_lo=list(bi.U_MIN), u_hi=list(bi.U_MAX),
        rate=list(bi.RATE), uprev=slice(8, 10),
        make_problem=lambda name="ocp_bicycle": bi.make_problem(name),
        instances=lambda n, seed: [np.array(v, float) for v in bi.random_instances(n, seed)],
        loop_start=np.array(bi.random_instances(1, 77)[0], float), loop_steps=50,
        notes="the example as it is; non-convex (two circles): IPOPT and the project may find different "
              "local minima")


def cases() -> Dict[str, OcpCase]:
    """Every problem by name, in the table's order."""
    return {c.name: c for c in (_pendulum(), _chain(), _race_car(), _crane(), _bicycle())}


# ------------------------------------------------------------------ running the project's solver
def build(case: OcpCase, out_dir, **settings: Any) -> "codegen.Solver":
    """Generate, compile and load the case's solver in ``out_dir`` (``settings`` given to the problem,
    e.g. ``direction="gauss-newton"``: that solver starts with it and can switch to L-BFGS)."""
    prob = case.make_problem(f"ocp_{case.name}")
    if settings:
        prob.settings(**settings)
    folder = codegen.build(prob, out=out_dir)
    return codegen.load(folder)


@dataclass
class Outcome:
    """One solve, checked by numpy: the solver's claims next to the rollout's figures."""

    status: str
    cost: float  #: numpy cost of the returned inputs
    violation: float  #: numpy largest violation
    groups: Dict[str, float]
    reported_violation: float
    claimed_met: bool
    inner: int
    outer: int
    time_ms: float
    z: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))

    def honest(self, tol: float) -> bool:
        """Converged (or constraints_met) never with a violation above the tolerance (numpy)."""
        slack = tol * (1 + 1e-6) + 1e-9
        if (self.status == "Converged" or self.claimed_met) and not self.violation <= slack:
            return False
        return True


def run_ours(solver: "codegen.Solver", case: OcpCase, p, **kw) -> Outcome:
    """Solve and check the returned inputs by numpy (kw goes to Solver.solve)."""
    r = solver.solve(np.asarray(p, float), **kw)
    ev = evaluate(case, p, r.solution)
    return Outcome(status=r.exit_status, cost=ev["cost"], violation=ev["violation"], groups=ev["groups"],
                   reported_violation=r.max_violation, claimed_met=r.constraints_met,
                   inner=r.num_inner_iterations, outer=r.num_outer_iterations, time_ms=r.solve_time_ms,
                   z=np.array(r.solution))


def closed_loop(case: OcpCase, solve: Callable[[np.ndarray, int], np.ndarray],
                steps: Optional[int] = None) -> Dict[str, Any]:
    """Run the case's closed loop: ``solve(p, step) -> z``; u_0 applied to the RK4 model.

    Returns the visited parameter vectors, the applied inputs, the reached states, whether the
    loop stayed finite, whether it failed (``loop_failed``: stopped there, e.g. the race car 5 cm
    off its track) and whether it reached its goal (``loop_done``; without one: finite and not
    failed). Stops at the first non-finite input or state.
    """
    p = np.array(case.loop_start, float)
    ps, us, xs = [], [], [np.array(case.x0(p), float)]
    finite, done, failed = True, False, False
    for k in range(steps if steps is not None else case.loop_steps):
        z = np.asarray(solve(p, k), float)
        u0 = z[:case.nu]
        ps.append(p.copy())
        if not np.all(np.isfinite(u0)):
            finite = False
            break
        with np.errstate(all="ignore"):
            x = case.step(np.asarray(case.x0(p), float), u0, p, NP)
        us.append(u0)
        xs.append(x)
        if not np.all(np.isfinite(x)):
            finite = False
            break
        p = case.next_parameters(p, x, u0)
        if case.loop_done is not None and case.loop_done(x):
            done = True
            break
        if case.loop_failed is not None and case.loop_failed(x):
            failed = True
            break
    # the path constraints along the trajectory actually flown (x_1 .. x_T)
    worst = 0.0
    for k in range(len(us)):
        for hs in case.path(k, xs[k + 1], us[k], ps[k], NP).values():
            worst = max(worst, max(float(h) for h in hs))
    return {"params": ps, "inputs": us, "states": np.array(xs), "finite": finite, "failed": failed,
            "done": done if case.loop_done is not None else (finite and not failed), "trajectory_violation": worst}


# ------------------------------------------------------------------ measurements (tests and bench)
def settings_of(solver: "codegen.Solver") -> Dict[str, float]:
    """The solver's current run-time settings (to restore them, or to name "default")."""
    from codegen.binding import RUNTIME_SETTINGS
    return {k: solver.settings[k] for k in RUNTIME_SETTINGS}


@dataclass
class Verdict:
    """One of our solves against IPOPT on the same instance."""

    ours: Outcome
    ipopt_cost: float  #: numpy cost of IPOPT's inputs (nan when IPOPT failed)
    ipopt_ok: bool  #: IPOPT succeeded and its inputs meet the constraints (numpy, 1e-6)
    ipopt_iterations: int
    ipopt_ms: float
    tol: float  #: the constraint tolerance the solve ran with

    @property
    def within(self) -> bool:
        return self.ipopt_ok and within(self.ours.cost, self.ipopt_cost)

    @property
    def met(self) -> bool:
        return self.ours.violation <= MET_TOL

    @property
    def honest(self) -> bool:
        return self.ours.honest(self.tol)

    @property
    def solved(self) -> bool:
        """Converged, the constraints met by numpy and the cost within 1% of IPOPT's."""
        return self.ours.status == "Converged" and self.met and self.within


def ipopt_reference(oracle: IpoptOracle, p, w0=None) -> Dict[str, Any]:
    """IPOPT's solve with ``ok``: success and its inputs feasible by numpy to 1e-6."""
    ip = oracle.solve(p, w0)
    ip["ok"] = bool(ip["success"] and ip["eval"]["violation"] <= 1e-6)
    return ip


def verdict(solver: "codegen.Solver", case: OcpCase, p, ip: Dict[str, Any], oracle: Optional[IpoptOracle] = None,
            **kw) -> Verdict:
    """Our solve at p (kw to Solver.solve) judged against IPOPT's solve ``ip``; when that failed
    and ``oracle`` is given, IPOPT is started again from our solution (its rollout), and ``ip``
    is updated in place."""
    tol = float(solver.settings["constraint_tolerance"])
    o = run_ours(solver, case, p, **kw)
    if not ip["ok"] and oracle is not None and np.all(np.isfinite(o.z)):
        again = ipopt_reference(oracle, p, oracle.from_inputs(np.asarray(p, float), o.z))
        again["second_start"] = True
        ip.update(again)
    return Verdict(ours=o, ipopt_cost=ip["eval"]["cost"] if ip["ok"] else math.nan, ipopt_ok=ip["ok"],
                   ipopt_iterations=ip["iterations"], ipopt_ms=ip["time_ms"], tol=tol)


def cold(solver: "codegen.Solver", case: OcpCase, p, ip: Dict[str, Any],
         oracle: Optional[IpoptOracle] = None) -> Verdict:
    """A cold start (no previous solution, the fallback plan as the first guess)."""
    solver.reset()
    return verdict(solver, case, p, ip, oracle, warm_start="none")


def ours_closed_loop(solver: "codegen.Solver", case: OcpCase, oracle: Optional[IpoptOracle] = None,
                     steps: Optional[int] = None, check_every: int = 1) -> Dict[str, Any]:
    """Our closed loop, warm-started (shift); every ``check_every``-th step judged against IPOPT
    at the same state (IPOPT warm-started from its own previous solution, shifted)."""
    solver.reset()
    verdicts: List[Verdict] = []
    outcomes: List[Outcome] = []
    last_w: List[Optional[np.ndarray]] = [None]

    def solve(p, k):
        if oracle is not None and k % check_every == 0:
            w0 = IpoptOracle.shift(case, last_w[0]) if last_w[0] is not None else None
            ip = ipopt_reference(oracle, p, w0)
            if not ip["ok"] and w0 is not None:
                ip = ipopt_reference(oracle, p)
            v = verdict(solver, case, p, ip, oracle)
            last_w[0] = ip["w"] if ip["ok"] else None
            verdicts.append(v)
            outcomes.append(v.ours)
            return v.ours.z
        o = run_ours(solver, case, p)
        outcomes.append(o)
        return o.z

    loop = closed_loop(case, solve, steps)
    loop["outcomes"] = outcomes
    loop["verdicts"] = verdicts
    return loop


#: false Converged: IPOPT started at the returned inputs lowers the cost by more than this, relative
KKT_REL = 1e-4


def kkt_drop(oracle: IpoptOracle, p, z) -> float:
    """How much IPOPT, started at the inputs z (and their rollout), lowers the cost while meeting
    the constraints (numpy, 1e-6), relative to max(1, |J(z)|); nan when IPOPT fails from there."""
    p = np.asarray(p, float)
    J = evaluate(oracle.case, p, z)["cost"]
    ip = ipopt_reference(oracle, p, oracle.from_inputs(p, z))
    if not ip["ok"] or not math.isfinite(J):
        return math.nan
    return (J - ip["eval"]["cost"]) / max(1.0, abs(J))
