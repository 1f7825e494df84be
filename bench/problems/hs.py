"""Hock-Schittkowski test problems as ``codegen.Nlp``, with IPOPT (through CasADi) as the oracle.

The problems are written from W. Hock and K. Schittkowski, *Test Examples for Nonlinear Programming
Codes*, Lecture Notes in Economics and Mathematical Systems 187, Springer 1981: the book's numbering,
variables x1..xn (``x[1]``..``x[n]`` below, ``z[0]``..``z[n-1]`` in the solver), start point, bounds,
constraints as printed (``g(x) >= 0`` becomes ``h = -g <= 0``) and optimal value f*. One formulation
feeds both solvers: :meth:`HsProblem.nlp` lowers it to a ``codegen.Nlp``, :meth:`HsProblem.casadi`
to the dictionary ``casadi.nlpsol`` takes, with the constraints hard.

What counts (the issue's rules, checked outside the solver from the returned z alone):

* **feasible**: the largest violation of bounds, inequalities and equalities, in the problem's
  own units, at most ``FEAS_TOL`` = 1e-6;
* **solved**: feasible and f(z) within ``F_REL`` = 1e-6 of f* or of the local minimum IPOPT reaches
  from the same start, relative to max(1, |f|);
* **false Converged**: status ``Converged`` while IPOPT, started at the returned z, reaches a
  feasible point whose cost is lower by more than ``KKT_REL`` = 1e-4 relative (so z was not a
  KKT point).

``run_hs(settings)`` builds every problem (once per folder), solves each from its published start
with the given run-time settings, checks the answers, and returns one row (a dict) per problem;
``format_table(rows)`` prints them. ``python bench/problems/hs.py`` prints the table for the default
and the accuracy settings; with ``--flagship-stop`` every problem is built with the flagship's stop
rule and first penalty, and a third table has the flagship's tolerances.
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import casadi as ca
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import codegen  # noqa: E402
from codegen.generator import compile_folder, generate  # noqa: E402
from codegen.sets import Rectangle  # noqa: E402

INF = math.inf
#: feasibility to this, in the problem's own units
FEAS_TOL = 1e-6
#: solved: |f - f_ref| <= F_REL max(1, |f_ref|)
F_REL = 1e-6
#: false Converged: IPOPT from z lowers the cost by more than KKT_REL max(1, |f(z)|)
KKT_REL = 1e-4

#: the accuracy settings (run-time settings of a built solver): tight tolerances, no time budget,
#: room for iterations
ACCURACY_SETTINGS: Dict[str, Any] = {
    "tolerance": 1e-6, "constraint_tolerance": 1e-6, "time_budget_ms": 0.0,
    "max_inner_iterations": 20000, "max_outer_iterations": 60,
}
#: the build's defaults (an empty override)
DEFAULT_SETTINGS: Dict[str, Any] = {}
#: the flagship's stop rule and first penalty (build settings; ``--flagship-stop``) and its
#: tolerances and iteration caps without its time budget (run-time settings)
FLAGSHIP_STOP_BUILD: Dict[str, Any] = {"stop_on": "scaled_residual", "initial_penalty_rule": "fixed",
                                       "initial_penalty": 1000.0}
FLAGSHIP_SETTINGS: Dict[str, Any] = {
    "tolerance": 1e-4, "constraint_tolerance": 1e-3, "time_budget_ms": 0.0,
    "max_inner_iterations": 500, "max_outer_iterations": 30,
}

Expr = Any  # a CasADi SX/MX scalar expression
XFn = Callable[[List[Expr]], Any]


def _x(z: Any, n: int) -> List[Expr]:
    """The book's 1-based variables: x[1] = z[0], ..., x[n] = z[n-1] (x[0] unused)."""
    return [None] + [z[i] for i in range(n)]


@dataclass(frozen=True)
class HsProblem:
    """One test problem: the book's data and its functions of x (1-based, see :func:`_x`)."""

    name: str  #: "hs071"
    n: int  #: number of variables
    x0: Tuple[float, ...]  #: the published start (may lie outside the bounds: both solvers project it)
    f_star: float  #: the published optimal value
    f: XFn  #: the cost f(x)
    lower: Tuple[float, ...]  #: bounds (-inf: none)
    upper: Tuple[float, ...]
    ineq: Optional[XFn] = None  #: h(x) <= 0, a list of expressions
    eq: Optional[XFn] = None  #: c(x) = 0, a list of expressions
    kind: str = ""  #: "bounds", "equality", "inequality", "mixed" (filled in by _hs)
    note: str = ""  #: what the problem is known for

    @property
    def m_ineq(self) -> int:
        """Number of inequalities."""
        return len(self._h(ca.SX.sym("z", self.n))) if self.ineq else 0

    @property
    def m_eq(self) -> int:
        """Number of equalities."""
        return len(self._c(ca.SX.sym("z", self.n))) if self.eq else 0

    def _h(self, z: Any) -> List[Expr]:
        return list(self.ineq(_x(z, self.n))) if self.ineq else []

    def _c(self, z: Any) -> List[Expr]:
        return list(self.eq(_x(z, self.n))) if self.eq else []

    def nlp(self, name: Optional[str] = None, **build_settings: Any) -> codegen.Nlp:
        """The problem as a ``codegen.Nlp`` named ``name`` (default: the problem's name), with
        ``build_settings`` (``Nlp.settings``) over the build's defaults.

        It has one unused parameter (an ``Nlp`` without parameters may not build on every version),
        the start as its initial guess and the bounds as its decision set.
        """
        nlp = codegen.Nlp(name or self.name, nz=self.n)
        nlp.parameter("unused", 1, default=[0.0])
        nlp.cost(lambda z, p: self.f(_x(z, self.n)))
        if any(math.isfinite(v) for v in self.lower + self.upper):
            nlp.decision_set(Rectangle(list(self.lower), list(self.upper)))
        if self.ineq:
            nlp.inequalities(lambda z, p: ca.vertcat(*self._h(z)))
        if self.eq:
            nlp.equalities(lambda z, p: ca.vertcat(*self._c(z)))
        nlp.initial_guess(list(self.x0))
        if build_settings:
            nlp.settings(**build_settings)
        return nlp

    def casadi(self) -> Dict[str, Any]:
        """The same problem for ``casadi.nlpsol``: {"nlp": {x, f, g}, lbx, ubx, lbg, ubg}, the
        inequalities first, then the equalities."""
        x = ca.SX.sym("x", self.n)
        h, c = self._h(x), self._c(x)
        g = ca.vertcat(*(h + c)) if h or c else ca.SX(0, 1)
        return {"nlp": {"x": x, "f": self.f(_x(x, self.n)), "g": g},
                "lbx": np.array(self.lower, float), "ubx": np.array(self.upper, float),
                "lbg": np.r_[np.full(len(h), -INF), np.zeros(len(c))],
                "ubg": np.zeros(len(h) + len(c))}

    def evaluate(self, z: Sequence[float]) -> Tuple[float, float]:
        """(f(z), largest violation of bounds, inequalities and equalities), computed here."""
        z = np.asarray(z, float).reshape(-1)
        d = self._evaluator()
        f, h, c = (np.asarray(v, float).reshape(-1) for v in d(z))
        viol = [0.0,
                float(np.max(np.maximum(np.array(self.lower) - z, 0.0))),
                float(np.max(np.maximum(z - np.array(self.upper), 0.0)))]
        if self.ineq:
            viol.append(float(np.max(np.maximum(h, 0.0))))
        if self.eq:
            viol.append(float(np.max(np.abs(c))))
        v = max(viol)
        return float(f[0]), (v if np.all(np.isfinite(np.r_[h, c])) else INF)

    def _evaluator(self) -> ca.Function:
        x = ca.SX.sym("x", self.n)
        h, c = self._h(x), self._c(x)
        return ca.Function(f"{self.name}_eval", [x], [self.f(_x(x, self.n)),
                                                      ca.vertcat(*h) if h else ca.SX(0, 1),
                                                      ca.vertcat(*c) if c else ca.SX(0, 1)])


def _hs(name: str, n: int, x0: Sequence[float], f_star: float, f: XFn,
        lower: Any = -INF, upper: Any = INF, ineq: Optional[XFn] = None,
        eq: Optional[XFn] = None, note: str = "") -> HsProblem:
    lo = tuple(float(v) for v in (lower if isinstance(lower, (list, tuple)) else [lower] * n))
    hi = tuple(float(v) for v in (upper if isinstance(upper, (list, tuple)) else [upper] * n))
    x0t = tuple(float(v) for v in (x0 if isinstance(x0, (list, tuple)) else [x0] * n))
    assert len(lo) == len(hi) == len(x0t) == n, name
    if ineq and eq:
        kind = "mixed"
    elif ineq:
        kind = "inequality"
    elif eq:
        kind = "equality"
    else:
        kind = "bounds"
    return HsProblem(name, n, x0t, float(f_star), f, lo, hi, ineq, eq, kind, note)


def _rosen(x: List[Expr]) -> Expr:
    return 100 * (x[2] - x[1] ** 2) ** 2 + (1 - x[1]) ** 2


S2, S3 = math.sqrt(2.0), math.sqrt(3.0)

# inequalities: each entry h <= 0; the book's g >= 0 is written -g.
PROBLEMS: List[HsProblem] = [
    # --------------------------------------------------------------- bounds only
    _hs("hs001", 2, [-2, 1], 0.0, _rosen, [-INF, -1.5], INF),
    _hs("hs002", 2, [-2, 1], 0.0504261879, _rosen, [-INF, 1.5], INF,
        note="the bound is active; from the start a local minimum 4.9412293 (x1 < 0) lies nearer"),
    _hs("hs003", 2, [10, 1], 0.0, lambda x: x[2] + 1e-5 * (x[2] - x[1]) ** 2, [-INF, 0.0], INF,
        note="a flat valley (curvature 1e-5)"),
    _hs("hs004", 2, [1.125, 0.125], 8.0 / 3.0, lambda x: (x[1] + 1) ** 3 / 3 + x[2], [1.0, 0.0], INF),
    _hs("hs005", 2, [0, 0], -math.sqrt(3) / 2 - math.pi / 3,
        lambda x: ca.sin(x[1] + x[2]) + (x[1] - x[2]) ** 2 - 1.5 * x[1] + 2.5 * x[2] + 1,
        [-1.5, -3.0], [4.0, 3.0], note="false Converged at the box corner with the defaults"),
    _hs("hs038", 4, [-3, -1, -3, -1], 0.0,
        lambda x: (100 * (x[2] - x[1] ** 2) ** 2 + (1 - x[1]) ** 2 + 90 * (x[4] - x[3] ** 2) ** 2
                   + (1 - x[3]) ** 2 + 10.1 * ((x[2] - 1) ** 2 + (x[4] - 1) ** 2)
                   + 19.8 * (x[2] - 1) * (x[4] - 1)), -10.0, 10.0, note="Wood's function"),
    _hs("hs045", 5, 2, 1.0, lambda x: 2 - x[1] * x[2] * x[3] * x[4] * x[5] / 120,
        0.0, [1, 2, 3, 4, 5], note="the optimum is the upper corner"),
    _hs("hs110", 10, 9, -45.77846971,
        lambda x: (sum(ca.log(x[i] - 2) ** 2 + ca.log(10 - x[i]) ** 2 for i in range(1, 11))
                   - (x[1] * x[2] * x[3] * x[4] * x[5] * x[6] * x[7] * x[8] * x[9] * x[10]) ** 0.2),
        2.001, 9.999),
    # --------------------------------------------------------------- equalities
    _hs("hs006", 2, [-1.2, 1], 0.0, lambda x: (1 - x[1]) ** 2, eq=lambda x: [10 * (x[2] - x[1] ** 2)]),
    _hs("hs007", 2, [2, 2], -S3, lambda x: ca.log(1 + x[1] ** 2) - x[2],
        eq=lambda x: [(1 + x[1] ** 2) ** 2 + x[2] ** 2 - 4]),
    _hs("hs008", 2, [2, 1], -1.0, lambda x: -1.0 + 0 * x[1],
        eq=lambda x: [x[1] ** 2 + x[2] ** 2 - 25, x[1] * x[2] - 9],
        note="a constant cost: only feasibility"),
    _hs("hs009", 2, [0, 0], -0.5, lambda x: ca.sin(math.pi * x[1] / 12) * ca.cos(math.pi * x[2] / 16),
        eq=lambda x: [4 * x[1] - 3 * x[2]]),
    _hs("hs026", 3, [-2.6, 2, 2], 0.0, lambda x: (x[1] - x[2]) ** 2 + (x[2] - x[3]) ** 4,
        eq=lambda x: [(1 + x[2] ** 2) * x[1] + x[3] ** 4 - 3]),
    _hs("hs027", 3, 2, 0.04, lambda x: 0.01 * (x[1] - 1) ** 2 + (x[2] - x[1] ** 2) ** 2,
        eq=lambda x: [x[1] + x[3] ** 2 + 1]),
    _hs("hs028", 3, [-4, 1, 1], 0.0, lambda x: (x[1] + x[2]) ** 2 + (x[2] + x[3]) ** 2,
        eq=lambda x: [x[1] + 2 * x[2] + 3 * x[3] - 1]),
    _hs("hs039", 4, 2, -1.0, lambda x: -x[1],
        eq=lambda x: [x[2] - x[1] ** 3 - x[3] ** 2, x[1] ** 2 - x[2] - x[4] ** 2]),
    _hs("hs040", 4, 0.8, -0.25, lambda x: -x[1] * x[2] * x[3] * x[4],
        eq=lambda x: [x[1] ** 3 + x[2] ** 2 - 1, x[1] ** 2 * x[4] - x[3], x[4] ** 2 - x[2]]),
    _hs("hs042", 4, 1, 28 - 10 * S2,
        lambda x: (x[1] - 1) ** 2 + (x[2] - 2) ** 2 + (x[3] - 3) ** 2 + (x[4] - 4) ** 2,
        eq=lambda x: [x[1] - 2, x[3] ** 2 + x[4] ** 2 - 2]),
    _hs("hs046", 5, [S2 / 2, 1.75, 0.5, 2, 2], 0.0,
        lambda x: (x[1] - x[2]) ** 2 + (x[3] - 1) ** 2 + (x[4] - 1) ** 4 + (x[5] - 1) ** 6,
        eq=lambda x: [x[1] ** 2 * x[4] + ca.sin(x[4] - x[5]) - 1, x[2] + x[3] ** 4 * x[4] ** 2 - 2]),
    _hs("hs047", 5, [2, S2, -1, 2 - S2, 0.5], 0.0,
        lambda x: (x[1] - x[2]) ** 2 + (x[2] - x[3]) ** 3 + (x[3] - x[4]) ** 4 + (x[4] - x[5]) ** 4,
        eq=lambda x: [x[1] + x[2] ** 2 + x[3] ** 3 - 3, x[2] - x[3] ** 2 + x[4] - 1, x[1] * x[5] - 1]),
    _hs("hs048", 5, [3, 5, -3, 2, -2], 0.0, lambda x: (x[1] - 1) ** 2 + (x[2] - x[3]) ** 2 + (x[4] - x[5]) ** 2,
        eq=lambda x: [x[1] + x[2] + x[3] + x[4] + x[5] - 5, x[3] - 2 * (x[4] + x[5]) + 3]),
    _hs("hs049", 5, [10, 7, 2, -3, 0.8], 0.0,
        lambda x: (x[1] - x[2]) ** 2 + (x[3] - 1) ** 2 + (x[4] - 1) ** 4 + (x[5] - 1) ** 6,
        eq=lambda x: [x[1] + x[2] + x[3] + 4 * x[4] - 7, x[3] + 5 * x[5] - 6]),
    _hs("hs050", 5, [35, -31, 11, 5, -5], 0.0,
        lambda x: (x[1] - x[2]) ** 2 + (x[2] - x[3]) ** 2 + (x[3] - x[4]) ** 4 + (x[4] - x[5]) ** 2,
        eq=lambda x: [x[1] + 2 * x[2] + 3 * x[3] - 6, x[2] + 2 * x[3] + 3 * x[4] - 6,
                      x[3] + 2 * x[4] + 3 * x[5] - 6]),
    _hs("hs051", 5, [2.5, 0.5, 2, -1, 0.5], 0.0,
        lambda x: (x[1] - x[2]) ** 2 + (x[2] + x[3] - 2) ** 2 + (x[4] - 1) ** 2 + (x[5] - 1) ** 2,
        eq=lambda x: [x[1] + 3 * x[2] - 4, x[3] + x[4] - 2 * x[5], x[2] - x[5]]),
    _hs("hs052", 5, 2, 1859.0 / 349.0,
        lambda x: (4 * x[1] - x[2]) ** 2 + (x[2] + x[3] - 2) ** 2 + (x[4] - 1) ** 2 + (x[5] - 1) ** 2,
        eq=lambda x: [x[1] + 3 * x[2], x[3] + x[4] - 2 * x[5], x[2] - x[5]]),
    _hs("hs053", 5, 2, 176.0 / 43.0,
        lambda x: (x[1] - x[2]) ** 2 + (x[2] + x[3] - 2) ** 2 + (x[4] - 1) ** 2 + (x[5] - 1) ** 2,
        -10.0, 10.0, eq=lambda x: [x[1] + 3 * x[2], x[3] + x[4] - 2 * x[5], x[2] - x[5]]),
    _hs("hs056", 7, [1, 1, 1] + [math.asin(math.sqrt(1 / 4.2))] * 3 + [math.asin(math.sqrt(5 / 7.2))],
        -3.456, lambda x: -x[1] * x[2] * x[3],
        eq=lambda x: [x[1] - 4.2 * ca.sin(x[4]) ** 2, x[2] - 4.2 * ca.sin(x[5]) ** 2,
                      x[3] - 4.2 * ca.sin(x[6]) ** 2, x[1] + 2 * x[2] + 2 * x[3] - 7.2 * ca.sin(x[7]) ** 2]),
    _hs("hs061", 3, 0, -143.6461422,
        lambda x: 4 * x[1] ** 2 + 2 * x[2] ** 2 + 2 * x[3] ** 2 - 33 * x[1] + 16 * x[2] - 24 * x[3],
        eq=lambda x: [3 * x[1] - 2 * x[2] ** 2 - 7, 4 * x[1] - x[3] ** 2 - 11]),
    _hs("hs077", 5, 2, 0.24150513,
        lambda x: ((x[1] - 1) ** 2 + (x[1] - x[2]) ** 2 + (x[3] - 1) ** 2 + (x[4] - 1) ** 4
                   + (x[5] - 1) ** 6),
        eq=lambda x: [x[1] ** 2 * x[4] + ca.sin(x[4] - x[5]) - 2 * S2, x[2] + x[3] ** 4 * x[4] ** 2 - 8 - S2]),
    _hs("hs078", 5, [-2, 1.5, 2, -1, -1], -2.91970041, lambda x: x[1] * x[2] * x[3] * x[4] * x[5],
        eq=lambda x: [x[1] ** 2 + x[2] ** 2 + x[3] ** 2 + x[4] ** 2 + x[5] ** 2 - 10,
                      x[2] * x[3] - 5 * x[4] * x[5], x[1] ** 3 + x[2] ** 3 + 1]),
    _hs("hs079", 5, 2, 0.0787768209,
        lambda x: ((x[1] - 1) ** 2 + (x[1] - x[2]) ** 2 + (x[2] - x[3]) ** 2 + (x[3] - x[4]) ** 4
                   + (x[4] - x[5]) ** 4),
        eq=lambda x: [x[1] + x[2] ** 2 + x[3] ** 3 - 2 - 3 * S2, x[2] - x[3] ** 2 + x[4] + 2 - 2 * S2,
                      x[1] * x[5] - 2]),
    _hs("hs081", 5, [-2, 2, 2, -1, -1], 0.0539498478,
        lambda x: ca.exp(x[1] * x[2] * x[3] * x[4] * x[5]) - 0.5 * (x[1] ** 3 + x[2] ** 3 + 1) ** 2,
        [-2.3, -2.3, -3.2, -3.2, -3.2], [2.3, 2.3, 3.2, 3.2, 3.2],
        eq=lambda x: [x[1] ** 2 + x[2] ** 2 + x[3] ** 2 + x[4] ** 2 + x[5] ** 2 - 10,
                      x[2] * x[3] - 5 * x[4] * x[5], x[1] ** 3 + x[2] ** 3 + 1]),
    # --------------------------------------------------------------- inequalities (and mixed)
    _hs("hs010", 2, [-10, 10], -1.0, lambda x: x[1] - x[2],
        ineq=lambda x: [3 * x[1] ** 2 - 2 * x[1] * x[2] + x[2] ** 2 - 1]),
    _hs("hs011", 2, [4.9, 0.1], -8.498464223, lambda x: (x[1] - 5) ** 2 + x[2] ** 2 - 25,
        ineq=lambda x: [x[1] ** 2 - x[2]]),
    _hs("hs012", 2, [0, 0], -30.0, lambda x: 0.5 * x[1] ** 2 + x[2] ** 2 - x[1] * x[2] - 7 * x[1] - 7 * x[2],
        ineq=lambda x: [4 * x[1] ** 2 + x[2] ** 2 - 25]),
    _hs("hs014", 2, [2, 2], 9 - 23.0 / 8.0 * math.sqrt(7), lambda x: (x[1] - 2) ** 2 + (x[2] - 1) ** 2,
        ineq=lambda x: [0.25 * x[1] ** 2 + x[2] ** 2 - 1], eq=lambda x: [x[1] - 2 * x[2] + 1]),
    _hs("hs015", 2, [-2, 1], 306.5, _rosen, [-INF, -INF], [0.5, INF],
        ineq=lambda x: [1 - x[1] * x[2], -x[1] - x[2] ** 2]),
    _hs("hs016", 2, [-2, 1], 0.25, _rosen, [-0.5, -INF], [0.5, 1.0],
        ineq=lambda x: [-x[1] - x[2] ** 2, -x[1] ** 2 - x[2]]),
    _hs("hs018", 2, [2, 2], 5.0, lambda x: 0.01 * x[1] ** 2 + x[2] ** 2, [2.0, 0.0], [50.0, 50.0],
        ineq=lambda x: [25 - x[1] * x[2], 25 - x[1] ** 2 - x[2] ** 2]),
    _hs("hs021", 2, [-1, -1], -99.96, lambda x: 0.01 * x[1] ** 2 + x[2] ** 2 - 100, [2.0, -50.0], [50.0, 50.0],
        ineq=lambda x: [10 + x[2] - 10 * x[1]], note="the start lies outside the box"),
    _hs("hs022", 2, [2, 2], 1.0, lambda x: (x[1] - 2) ** 2 + (x[2] - 1) ** 2,
        ineq=lambda x: [x[1] + x[2] - 2, x[1] ** 2 - x[2]]),
    _hs("hs023", 2, [3, 1], 2.0, lambda x: x[1] ** 2 + x[2] ** 2, -50.0, 50.0,
        ineq=lambda x: [1 - x[1] - x[2], 1 - x[1] ** 2 - x[2] ** 2, 9 - 9 * x[1] ** 2 - x[2] ** 2,
                        x[2] - x[1] ** 2, x[1] - x[2] ** 2]),
    _hs("hs024", 2, [1, 0.5], -1.0, lambda x: ((x[1] - 3) ** 2 - 9) * x[2] ** 3 / (27 * S3), 0.0, INF,
        ineq=lambda x: [x[2] - x[1] / S3, -x[1] - S3 * x[2], x[1] + S3 * x[2] - 6]),
    _hs("hs029", 3, 1, -16 * S2, lambda x: -x[1] * x[2] * x[3],
        ineq=lambda x: [x[1] ** 2 + 2 * x[2] ** 2 + 4 * x[3] ** 2 - 48]),
    _hs("hs030", 3, 1, 1.0, lambda x: x[1] ** 2 + x[2] ** 2 + x[3] ** 2, [1.0, -10.0, -10.0], 10.0,
        ineq=lambda x: [1 - x[1] ** 2 - x[2] ** 2]),
    _hs("hs035", 3, 0.5, 1.0 / 9.0,
        lambda x: (9 - 8 * x[1] - 6 * x[2] - 4 * x[3] + 2 * x[1] ** 2 + 2 * x[2] ** 2 + x[3] ** 2
                   + 2 * x[1] * x[2] + 2 * x[1] * x[3]), 0.0, INF,
        ineq=lambda x: [x[1] + x[2] + 2 * x[3] - 3]),
    _hs("hs036", 3, 10, -3300.0, lambda x: -x[1] * x[2] * x[3], 0.0, [20.0, 11.0, 42.0],
        ineq=lambda x: [x[1] + 2 * x[2] + 2 * x[3] - 72]),
    _hs("hs037", 3, 10, -3456.0, lambda x: -x[1] * x[2] * x[3], 0.0, 42.0,
        ineq=lambda x: [x[1] + 2 * x[2] + 2 * x[3] - 72, -x[1] - 2 * x[2] - 2 * x[3]]),
    _hs("hs043", 4, 0, -44.0,
        lambda x: x[1] ** 2 + x[2] ** 2 + 2 * x[3] ** 2 + x[4] ** 2 - 5 * x[1] - 5 * x[2] - 21 * x[3] + 7 * x[4],
        ineq=lambda x: [x[1] ** 2 + x[2] ** 2 + x[3] ** 2 + x[4] ** 2 + x[1] - x[2] + x[3] - x[4] - 8,
                        x[1] ** 2 + 2 * x[2] ** 2 + x[3] ** 2 + 2 * x[4] ** 2 - x[1] - x[4] - 10,
                        2 * x[1] ** 2 + x[2] ** 2 + x[3] ** 2 + 2 * x[1] - x[2] - x[4] - 5],
        note="Rosen-Suzuki"),
    _hs("hs044", 4, 0, -15.0,
        lambda x: x[1] - x[2] - x[3] - x[1] * x[3] + x[1] * x[4] + x[2] * x[3] - x[2] * x[4], 0.0, INF,
        ineq=lambda x: [x[1] + 2 * x[2] - 8, 4 * x[1] + x[2] - 12, 3 * x[1] + 4 * x[2] - 12,
                        2 * x[3] + x[4] - 8, x[3] + 2 * x[4] - 8, x[3] + x[4] - 5],
        note="indefinite bilinear cost; false Converged at z = 0; local minima at -13"),
    _hs("hs065", 3, [-5, 5, 0], 0.9535288567,
        lambda x: (x[1] - x[2]) ** 2 + (x[1] + x[2] - 10) ** 2 / 9 + (x[3] - 5) ** 2,
        [-4.5, -4.5, -5.0], [4.5, 4.5, 5.0], ineq=lambda x: [x[1] ** 2 + x[2] ** 2 + x[3] ** 2 - 48]),
    _hs("hs066", 3, [0, 1.05, 2.9], 0.5181632741, lambda x: 0.2 * x[3] - 0.8 * x[1], 0.0, [100.0, 100.0, 10.0],
        ineq=lambda x: [ca.exp(x[1]) - x[2], ca.exp(x[2]) - x[3]]),
    _hs("hs071", 4, [1, 5, 5, 1], 17.0140173, lambda x: x[1] * x[4] * (x[1] + x[2] + x[3]) + x[3], 1.0, 5.0,
        ineq=lambda x: [25 - x[1] * x[2] * x[3] * x[4]],
        eq=lambda x: [x[1] ** 2 + x[2] ** 2 + x[3] ** 2 + x[4] ** 2 - 40],
        note="'infeasible' with more iterations"),
    _hs("hs076", 4, 0.5, -4.681818181,
        lambda x: (x[1] ** 2 + 0.5 * x[2] ** 2 + x[3] ** 2 + 0.5 * x[4] ** 2 - x[1] * x[3] + x[3] * x[4]
                   - x[1] - 3 * x[2] + x[3] - x[4]), 0.0, INF,
        ineq=lambda x: [x[1] + 2 * x[2] + x[3] + x[4] - 5, 3 * x[1] + x[2] + 2 * x[3] - x[4] - 4,
                        1.5 - x[2] - 4 * x[3]]),
    _hs("hs083", 5, [78, 33, 27, 27, 27], -30665.53867,
        lambda x: 5.3578547 * x[3] ** 2 + 0.8356891 * x[1] * x[5] + 37.293239 * x[1] - 40792.141,
        [78.0, 33.0, 27.0, 27.0, 27.0], [102.0, 45.0, 45.0, 45.0, 45.0],
        ineq=lambda x: _hs083_ineq(x), note="Colville's: coefficients from 6e-4 to 4e4"),
    _hs("hs095", 6, 0, 0.015619514, lambda x: (4.3 * x[1] + 31.8 * x[2] + 63.3 * x[3] + 15.8 * x[4]
                                              + 68.5 * x[5] + 4.7 * x[6]),
        0.0, [0.31, 0.046, 0.068, 0.042, 0.028, 0.0134], ineq=lambda x: _hs095_ineq(x, 4.97, -1.88),
        note="badly scaled: variables of 1e-2, coefficients up to 2.6e4 (the book's x* is rounded: "
             "IPOPT reaches 0.0156177)"),
    _hs("hs100", 7, [1, 2, 0, 4, 0, 1, 1], 680.6300573,
        lambda x: ((x[1] - 10) ** 2 + 5 * (x[2] - 12) ** 2 + x[3] ** 4 + 3 * (x[4] - 11) ** 2 + 10 * x[5] ** 6
                   + 7 * x[6] ** 2 + x[7] ** 4 - 4 * x[6] * x[7] - 10 * x[6] - 8 * x[7]),
        ineq=lambda x: [2 * x[1] ** 2 + 3 * x[2] ** 4 + x[3] + 4 * x[4] ** 2 + 5 * x[5] - 127,
                        7 * x[1] + 3 * x[2] + 10 * x[3] ** 2 + x[4] - x[5] - 282,
                        23 * x[1] + x[2] ** 2 + 6 * x[6] ** 2 - 8 * x[7] - 196,
                        4 * x[1] ** 2 + x[2] ** 2 - 3 * x[1] * x[2] + 2 * x[3] ** 2 + 5 * x[6] - 11 * x[7]],
        note="runs off with the first penalty 1e3"),
    _hs("hs106", 8, [5000, 5000, 5000, 200, 350, 150, 225, 425], 7049.24802,
        lambda x: x[1] + x[2] + x[3], [100.0, 1000.0, 1000.0] + [10.0] * 5, [10000.0] * 3 + [1000.0] * 5,
        ineq=lambda x: [0.0025 * (x[4] + x[6]) - 1, 0.0025 * (x[5] + x[7] - x[4]) - 1, 0.01 * (x[8] - x[5]) - 1,
                        -(x[1] * x[6] - 833.33252 * x[4] - 100 * x[1] + 83333.333),
                        -(x[2] * x[7] - 1250 * x[5] - x[2] * x[4] + 1250 * x[4]),
                        -(x[3] * x[8] - 1250000 - x[3] * x[5] + 2500 * x[5])],
        note="badly scaled: variables of 1e3, constraints of 1e-3 and 1e6 (the book prints "
             "f* = 7049.330923 from a rounded x*; the minimum is 7049.24802)"),
    _hs("hs108", 9, 1, -S3 / 2,
        lambda x: -0.5 * (x[1] * x[4] - x[2] * x[3] + x[3] * x[9] - x[5] * x[9] + x[5] * x[8] - x[6] * x[7]),
        [-INF] * 8 + [0.0], INF,
        ineq=lambda x: [x[3] ** 2 + x[4] ** 2 - 1, x[5] ** 2 + x[6] ** 2 - 1, x[9] ** 2 - 1,
                        x[1] ** 2 + (x[2] - x[9]) ** 2 - 1, (x[1] - x[5]) ** 2 + (x[2] - x[6]) ** 2 - 1,
                        (x[1] - x[7]) ** 2 + (x[2] - x[8]) ** 2 - 1, (x[3] - x[5]) ** 2 + (x[4] - x[6]) ** 2 - 1,
                        (x[3] - x[7]) ** 2 + (x[4] - x[8]) ** 2 - 1, x[7] ** 2 + (x[8] - x[9]) ** 2 - 1,
                        x[2] * x[3] - x[1] * x[4], -x[3] * x[9], x[5] * x[9], x[6] * x[7] - x[5] * x[8]],
        note="largest hexagon of diameter 1; local minima"),
    _hs("hs113", 10, [2, 3, 5, 5, 1, 2, 7, 3, 6, 10], 24.3062091,
        lambda x: (x[1] ** 2 + x[2] ** 2 + x[1] * x[2] - 14 * x[1] - 16 * x[2] + (x[3] - 10) ** 2
                   + 4 * (x[4] - 5) ** 2 + (x[5] - 3) ** 2 + 2 * (x[6] - 1) ** 2 + 5 * x[7] ** 2
                   + 7 * (x[8] - 11) ** 2 + 2 * (x[9] - 10) ** 2 + (x[10] - 7) ** 2 + 45),
        ineq=lambda x: [4 * x[1] + 5 * x[2] - 3 * x[7] + 9 * x[8] - 105,
                        10 * x[1] - 8 * x[2] - 17 * x[7] + 2 * x[8],
                        -8 * x[1] + 2 * x[2] + 5 * x[9] - 2 * x[10] - 12,
                        3 * (x[1] - 2) ** 2 + 4 * (x[2] - 3) ** 2 + 2 * x[3] ** 2 - 7 * x[4] - 120,
                        5 * x[1] ** 2 + 8 * x[2] + (x[3] - 6) ** 2 - 2 * x[4] - 40,
                        0.5 * (x[1] - 8) ** 2 + 2 * (x[2] - 4) ** 2 + 3 * x[5] ** 2 - x[6] - 30,
                        x[1] ** 2 + 2 * (x[2] - 2) ** 2 - 2 * x[1] * x[2] + 14 * x[5] - 6 * x[6],
                        -3 * x[1] + 6 * x[2] + 12 * (x[9] - 8) ** 2 - 7 * x[10]],
        note="runs off with the first penalty 1e3"),
    _hs("hs116", 13, [0.5, 0.8, 0.9, 0.1, 0.14, 0.5, 489, 80, 650, 450, 150, 150, 150], 97.5884089,
        lambda x: x[11] + x[12] + x[13],
        [0.1, 0.1, 0.1, 0.0001, 0.1, 0.1, 0.1, 0.1, 500, 0.1, 1, 0.0001, 0.0001],
        [1, 1, 1, 0.1, 0.9, 0.9, 1000, 1000, 1000, 500, 150, 150, 150],
        ineq=lambda x: _hs116_ineq(x), note="badly scaled: variables from 1e-4 to 1e3, 15 inequalities; "
        "the book's x* is rounded (IPOPT reaches 97.58747, 1e-5 lower)"),
    _hs("hs118", 15, [20, 55, 15, 20, 60, 20, 20, 60, 20, 20, 60, 20, 20, 60, 20], 664.8204500,
        lambda x: sum(2.3 * x[3 * k + 1] + 1e-4 * x[3 * k + 1] ** 2 + 1.7 * x[3 * k + 2]
                      + 1e-4 * x[3 * k + 2] ** 2 + 2.2 * x[3 * k + 3] + 1.5e-4 * x[3 * k + 3] ** 2
                      for k in range(5)),
        [8, 43, 3] + [0] * 12, [21, 57, 16] + [90, 120, 60] * 4,
        ineq=lambda x: _hs118_ineq(x), note="a convex QP in 15 variables, 29 linear inequalities"),
]


def _hs083_ineq(x: List[Expr]) -> List[Expr]:
    a = [None, 85.334407, 0.0056858, 0.0006262, 0.0022053, 80.51249, 0.0071317,
         0.0029955, 0.0021813, 9.300961, 0.0047026, 0.0012547, 0.0019085]
    g1 = a[1] + a[2] * x[2] * x[5] + a[3] * x[1] * x[4] - a[4] * x[3] * x[5]
    g2 = a[5] + a[6] * x[2] * x[5] + a[7] * x[1] * x[2] + a[8] * x[3] ** 2
    g3 = a[9] + a[10] * x[3] * x[5] + a[11] * x[1] * x[3] + a[12] * x[3] * x[4]
    # 0 <= g1 <= 92, 90 <= g2 <= 110, 20 <= g3 <= 25
    return [-g1, g1 - 92, 90 - g2, g2 - 110, 20 - g3, g3 - 25]


def _hs095_ineq(x: List[Expr], b1: float, b2: float) -> List[Expr]:
    g1 = (17.1 * x[1] + 38.2 * x[2] + 204.2 * x[3] + 212.3 * x[4] + 623.4 * x[5] + 1495.5 * x[6]
          - 169 * x[1] * x[3] - 3580 * x[3] * x[5] - 3810 * x[4] * x[5] - 18500 * x[4] * x[6]
          - 24300 * x[5] * x[6])
    g2 = (17.9 * x[1] + 36.8 * x[2] + 113.9 * x[3] + 169.7 * x[4] + 337.8 * x[5] + 1385.2 * x[6]
          - 139 * x[1] * x[3] - 2450 * x[4] * x[5] - 16600 * x[4] * x[6] - 17200 * x[5] * x[6])
    g3 = -273 * x[2] - 70 * x[4] - 819 * x[5] + 26000 * x[4] * x[5]
    g4 = 159.9 * x[1] - 311 * x[2] + 587 * x[4] + 391 * x[5] + 2198 * x[6] - 14000 * x[1] * x[6]
    return [b1 - g1, b2 - g2, -29.08 - g3, -78.02 - g4]


def _hs116_ineq(x: List[Expr]) -> List[Expr]:
    a, b, c, d, e, f = 0.002, 1.262626, 1.231059, 0.03475, 0.975, 0.00975
    g = [x[3] - x[2], x[2] - x[1], 1 - a * x[7] + a * x[8], x[11] + x[12] + x[13] - 50,
         x[13] - b * x[10] + c * x[3] * x[10], x[5] - d * x[2] - e * x[2] * x[5] + f * x[2] ** 2,
         x[6] - d * x[3] - e * x[3] * x[6] + f * x[3] ** 2, x[4] - d * x[1] - e * x[1] * x[4] + f * x[1] ** 2,
         x[12] - b * x[9] + c * x[2] * x[9], x[11] - b * x[8] + c * x[1] * x[8],
         x[5] * x[7] - x[1] * x[8] - x[4] * x[7] + x[4] * x[8],
         1 - a * (x[2] * x[9] + x[5] * x[8] - x[1] * x[8] - x[6] * x[9]) - x[5] - x[6],
         x[2] * x[9] - x[3] * x[10] - x[6] * x[9] - 500 * x[2] + 500 * x[6] + x[2] * x[10],
         x[2] - 0.9 - a * (x[2] * x[10] - x[3] * x[10]), 250 - x[11] - x[12] - x[13]]
    return [-v for v in g]


def _hs118_ineq(x: List[Expr]) -> List[Expr]:
    out: List[Expr] = []
    for j in range(1, 5):
        for k, top in ((1, 13.0), (2, 14.0), (3, 13.0)):
            # 0 <= x[3j+k] - x[3j+k-3] + 7 <= top
            d = x[3 * j + k] - x[3 * j + k - 3] + 7
            out += [-d, d - top]
    for k, rhs in enumerate((60.0, 50.0, 70.0, 85.0, 100.0)):
        out.append(rhs - (x[3 * k + 1] + x[3 * k + 2] + x[3 * k + 3]))
    return out


BY_NAME: Dict[str, HsProblem] = {p.name: p for p in PROBLEMS}


# ------------------------------------------------------------------ the oracle and the checks
def _rel(a: float, b: float) -> float:
    """|a - b| relative to max(1, |b|)."""
    return abs(a - b) / max(1.0, abs(b))


def ipopt(problem: HsProblem, start: Sequence[float], tol: float = 1e-9,
          max_iter: int = 3000) -> Dict[str, Any]:
    """IPOPT (casadi.nlpsol) on the problem from ``start``, the constraints hard.

    Returns {"x", "f", "violation", "status", "iterations", "time_ms"}; f and the violation are
    computed here from x, not taken from IPOPT.
    """
    d = problem.casadi()
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": tol,
            "ipopt.max_iter": max_iter}
    s = ca.nlpsol(f"{problem.name}_ipopt", "ipopt", d["nlp"], opts)
    t = time.perf_counter()
    r = s(x0=np.asarray(start, float), lbx=d["lbx"], ubx=d["ubx"], lbg=d["lbg"], ubg=d["ubg"])
    ms = (time.perf_counter() - t) * 1e3
    st = s.stats()
    x = np.asarray(r["x"], float).reshape(-1)
    f, v = problem.evaluate(x)
    return {"x": x, "f": f, "violation": v, "status": st.get("return_status", "?"),
            "iterations": int(st.get("iter_count", -1)), "time_ms": ms}


def kkt_drop(problem: HsProblem, z: Sequence[float]) -> float:
    """How much IPOPT, started at z, lowers the cost while staying feasible (to FEAS_TOL):
    (f(z) - f_ipopt) / max(1, |f(z)|), 0 when it finds no feasible lower point.

    Above KKT_REL, z was not a KKT point: a ``Converged`` there is false."""
    f, _ = problem.evaluate(z)
    if not math.isfinite(f):
        return 0.0
    r = ipopt(problem, z)
    if not (r["violation"] <= FEAS_TOL and math.isfinite(r["f"])):
        return 0.0
    return max(0.0, (f - r["f"]) / max(1.0, abs(f)))


# ------------------------------------------------------------------ building and running
def build_all(out_dir: Any, problems: Optional[Sequence[HsProblem]] = None,
              verbose: bool = False, **build_settings: Any) -> Dict[str, Path]:
    """Generate and compile every problem's solver library into ``out_dir/<name>`` (make's
    ``lib`` target first), ``build_settings`` given to each ``Nlp``; returns {name: folder}."""
    out = Path(out_dir)
    folders = {}
    for p in problems or PROBLEMS:
        t = time.perf_counter()
        folder = generate(p.nlp(**build_settings), out)
        compile_folder(folder, make_args=["lib"])
        folders[p.name] = folder
        if verbose:
            print(f"  built {p.name} in {time.perf_counter() - t:.1f} s", flush=True)
    return folders


def solve_one(problem: HsProblem, folder: Any, settings: Optional[Dict[str, Any]] = None,
              oracle: Optional[Dict[str, Any]] = None, check_kkt: bool = True) -> Dict[str, Any]:
    """Solve one problem from its start with the built solver in ``folder`` (a fresh workspace,
    the build's settings updated by ``settings``) and check the answer; one row."""
    solver = codegen.load(folder)
    if settings:
        solver.set_settings(**settings)
    r = solver.solve([0.0], initial_guess=list(problem.x0))
    z = np.asarray(r.solution, float)
    f, viol = problem.evaluate(z)
    oracle = oracle or ipopt(problem, problem.x0)
    err_star = _rel(f, problem.f_star)
    err_ipopt = _rel(f, oracle["f"]) if oracle["violation"] <= FEAS_TOL else INF
    solved = bool(viol <= FEAS_TOL and min(err_star, err_ipopt) <= F_REL)
    drop = kkt_drop(problem, z) if (check_kkt and r.exit_status == "Converged") else float("nan")
    return {
        "problem": problem.name, "n": problem.n, "m": problem.m_ineq + problem.m_eq, "kind": problem.kind,
        "status": r.exit_status, "f": f, "f_star": problem.f_star, "f_ipopt": oracle["f"],
        "rel_err": min(err_star, err_ipopt), "violation": viol, "solved": solved,
        "kkt_drop": drop, "false_converged": bool(r.exit_status == "Converged" and drop > KKT_REL),
        "inner_iterations": r.num_inner_iterations, "outer_iterations": r.num_outer_iterations,
        "solve_time_ms": r.solve_time_ms, "stationarity": getattr(r, "stationarity", None),
        "complementarity": getattr(r, "complementarity", None),
        "ipopt_status": oracle["status"], "ipopt_iterations": oracle["iterations"],
        "ipopt_time_ms": oracle["time_ms"], "ipopt_violation": oracle["violation"],
        "settings": dict(solver.settings),
    }


_BUILT: Dict[str, Path] = {}


def run_hs(settings: Optional[Dict[str, Any]] = None, problems: Optional[Sequence[HsProblem]] = None,
           out_dir: Any = None, folders: Optional[Dict[str, Path]] = None,
           oracles: Optional[Dict[str, Dict[str, Any]]] = None) -> List[Dict[str, Any]]:
    """Every problem solved once with ``settings`` (run-time settings over the build's defaults;
    None: the defaults), checked against f* and IPOPT from the same start; one dict per problem.

    ``folders`` ({name: folder}, from :func:`build_all`) reuses built solvers; otherwise they are
    built into ``out_dir`` (default: a temporary folder, once per process). ``oracles`` ({name: :func:`ipopt` result})
    reuses IPOPT's runs from the start.
    """
    probs = list(problems or PROBLEMS)
    if folders is None:
        if out_dir is not None:
            folders = build_all(out_dir, probs)
        else:  # built once per process into a temporary folder
            import tempfile
            missing = [p for p in probs if p.name not in _BUILT]
            if missing:
                _BUILT.update(build_all(tempfile.mkdtemp(prefix="hs_"), missing))
            folders = _BUILT
    rows = []
    for p in probs:
        o = (oracles or {}).get(p.name) or ipopt(p, p.x0)
        rows.append(solve_one(p, folders[p.name], settings, o))
    return rows


def format_table(rows: Sequence[Dict[str, Any]], title: str = "") -> str:
    """A plain-text table of :func:`run_hs` rows and a summary line."""
    head = (f"{'problem':<8} {'n':>2} {'m':>2} {'kind':<10} {'status':<26} {'f':>14} {'f*':>14} "
            f"{'rel err':>8} {'viol':>8} {'inner':>7} {'outer':>5} {'ms':>8} {'ok':>3} {'KKT drop':>8}"
            f" {'ipopt f':>14} {'it':>4}")
    with_stat = any(r.get("stationarity") is not None for r in rows)
    if with_stat:
        head += f" {'station.':>9}"
    lines = [title] if title else []
    lines += [head, "-" * len(head)]
    for r in rows:
        drop = "-" if r["kkt_drop"] != r["kkt_drop"] else f"{r['kkt_drop']:.1e}"
        mark = "yes" if r["solved"] else "no"
        if r["false_converged"]:
            mark = "FC"
        lines.append(
            f"{r['problem']:<8} {r['n']:>2} {r['m']:>2} {r['kind']:<10} {r['status']:<26} {r['f']:>14.7g} "
            f"{r['f_star']:>14.7g} {r['rel_err']:>8.1e} {r['violation']:>8.1e} {r['inner_iterations']:>7} "
            f"{r['outer_iterations']:>5} {r['solve_time_ms']:>8.2f} {mark:>3} {drop:>8} {r['f_ipopt']:>14.7g} "
            f"{r['ipopt_iterations']:>4}" + (f" {r['stationarity']:>9.1e}" if with_stat else ""))
    n = len(rows)
    lines.append(f"solved {sum(r['solved'] for r in rows)}/{n}, false Converged "
                 f"{sum(r['false_converged'] for r in rows)} "
                 f"({', '.join(r['problem'] for r in rows if r['false_converged']) or 'none'}), "
                 f"Converged {sum(r['status'] == 'Converged' for r in rows)}/{n}; IPOPT at f* "
                 f"{sum(r['ipopt_violation'] <= FEAS_TOL and _rel(r['f_ipopt'], r['f_star']) <= F_REL for r in rows)}/{n}")
    return "\n".join(lines)


def summarize(rows: Sequence[Dict[str, Any]]) -> Dict[str, Any]:
    """Counts over :func:`run_hs` rows: problems, solved, Converged, and the false Converged by name."""
    return {"problems": len(rows), "solved": sum(r["solved"] for r in rows),
            "converged": sum(r["status"] == "Converged" for r in rows),
            "false_converged": [r["problem"] for r in rows if r["false_converged"]],
            "not_solved": [r["problem"] for r in rows if not r["solved"]]}


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Build every problem, print the table for the default and the accuracy settings."""
    import argparse
    import tempfile
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None, help="build folder (default: a temporary one)")
    ap.add_argument("--only", nargs="*", default=None, help="problem names (e.g. hs071 hs106)")
    ap.add_argument("--build", nargs="*", default=[], metavar="NAME=VALUE",
                    help="build settings of every Nlp (e.g. scaling=gradient); numbers as numbers")
    ap.add_argument("--flagship-stop", action="store_true",
                    help="the flagship's stop rule and first penalty (FLAGSHIP_STOP_BUILD, before --build), "
                         "and a third table with its tolerances (FLAGSHIP_SETTINGS)")
    a = ap.parse_args(argv)
    probs = [BY_NAME[n] for n in a.only] if a.only else PROBLEMS
    from bench.problems import build_settings
    build: Dict[str, Any] = dict(FLAGSHIP_STOP_BUILD) if a.flagship_stop else {}
    build.update(build_settings(a.build))
    t = time.perf_counter()
    folders = build_all(a.out or tempfile.mkdtemp(prefix="hs_"), probs, **build)
    if build:
        print(f"build settings {build}")
    print(f"built {len(probs)} problems in {time.perf_counter() - t:.0f} s", flush=True)
    oracles = {p.name: ipopt(p, p.x0) for p in probs}
    runs = [("build defaults", DEFAULT_SETTINGS), (f"accuracy settings {ACCURACY_SETTINGS}", ACCURACY_SETTINGS)]
    if a.flagship_stop:
        runs.append((f"the flagship's tolerances {FLAGSHIP_SETTINGS}", FLAGSHIP_SETTINGS))
    for label, s in runs:
        print()
        print(format_table(run_hs(s, probs, folders=folders, oracles=oracles), title=label), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
