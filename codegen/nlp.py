"""A plain parametric NLP: minimise f(z, p) over z in a set, with h(z, p) <= 0 and c(z, p) = 0.

    nlp = codegen.Nlp("rosen", nz=2)
    nlp.parameter("a", 1, default=[1.0])
    nlp.cost(lambda z, p: (p.a[0] - z[0]) ** 2 + 100 * (z[1] - z[0] ** 2) ** 2)
    nlp.decision_set(codegen.sets.Ball2(None, 1.5))
    nlp.inequalities(lambda z, p: z[0] + z[1] - 1.2)
    solver = codegen.load(codegen.build(nlp))
    r = solver.solve([1.0], initial_guess=[0.0, 0.0])
    r = solver.solve()                  # every block has a default (or there is none)

An :class:`Nlp` lowers to the same internal form as an OCP: one stage with no state and no
dynamics, z the stage's input. The generator, runtime, binding, server and clients therefore
treat it exactly as an OCP with N = 1; the manifest says ``"form": "nlp"``.
"""
from __future__ import annotations

from typing import Any, Callable, Optional, Sequence

import casadi as ca

from .errors import ProblemError
from .problem import Problem
from .settings import NLP_DEFAULTS
from .symbols import Number, Params

ZFn = Callable[[ca.SX, Params], Any]


def _checked(fn: ZFn, what: str, scalar: bool) -> Callable[[Any], Any]:
    """The stage callback of a user's fn(z, p): its failures and wrong shapes named by the Nlp method
    the user called (``Nlp.cost: expected a scalar ...``), not by the lowered stage's field."""
    from .symbols import _as_column

    def call(s):
        try:
            e = fn(s.u, s.p)
        except ProblemError:
            raise
        except Exception as exc:
            raise ProblemError(f"{what}: evaluating the function failed: {exc}") from exc
        if not scalar:
            return _as_column(e, what)
        if isinstance(e, ca.DM):
            e = ca.SX(e)
        if isinstance(e, ca.SX) and e.shape != (1, 1):
            raise ProblemError(f"{what}: expected a scalar, got shape {e.shape}")
        if not isinstance(e, (ca.SX, int, float)):
            raise ProblemError(f"{what}: expected a scalar CasADi SX expression, got {type(e).__name__}")
        return e
    return call


class Nlp:
    """A parametric NLP in ``nz`` decision variables (names as opengen's builder)."""

    def __init__(self, name: str, nz: int):
        if not isinstance(nz, int) or isinstance(nz, bool) or nz < 1:
            raise ProblemError(f"nz: expected an integer >= 1, got {nz!r}")
        self.nz = nz
        self._prob = Problem(name, nx=0, nu=nz, horizon=1, ts=1.0, _stateless=True)
        self._prob.discrete_dynamics(lambda x, u, p: ca.SX(0, 1))
        self._prob.input_bounds([-float("inf")] * nz, [float("inf")] * nz)  # a decision set narrows them
        self._prob.form = "nlp"
        self._prob.settings(**NLP_DEFAULTS)
        self._has_set = False
        self._has_cost = False

    @property
    def name(self) -> str:
        """The solver's name (a C identifier)."""
        return self._prob.name

    @property
    def p(self) -> Params:
        """The parameter blocks' symbols."""
        return self._prob.p

    def parameter(self, name: str, n: int, default: Optional[Sequence[Number]] = None, bounds=None) -> ca.SX:
        """A named block of n parameters (in declaration order in p); returns its symbols."""
        return self._prob.parameter(name, n, default=default, bounds=bounds)

    def cost(self, fn: ZFn) -> "Nlp":
        """f(z, p), a scalar."""
        if not callable(fn):
            raise ProblemError(f"Nlp.cost: expected a function fn(z, p), got {type(fn).__name__}")
        self._prob.stage_cost(_checked(fn, "Nlp.cost", scalar=True))
        self._has_cost = True
        return self

    def decision_set(self, set_) -> "Nlp":
        """z in ``set_`` (a box :class:`~codegen.sets.Rectangle` or any set of :mod:`codegen.sets`),
        handled exactly by projection.

        Called again, z lies in the intersection: boxes intersect with each other and with one
        :class:`~codegen.sets.Ball2` or :class:`~codegen.sets.Halfspace` (projected exactly onto
        the intersection); two sets that are not boxes, or a
        :class:`~codegen.sets.SecondOrderCone` with a box, are refused (no exact projection)."""
        from .sets import Set
        other = isinstance(set_, Set) and not set_.is_box()
        if other and self._has_set:
            raise ProblemError("decision_set: two sets that are not boxes; the projection onto their "
                               "intersection would not be exact")
        self._prob._add_input_set(set_, None, "decision_set")
        self._has_set = self._has_set or other
        return self

    def inequalities(self, fn: ZFn, group: str = "inequalities") -> "Nlp":
        """h(z, p) <= 0 (a column), by the outer loop (augmented Lagrangian or penalty)."""
        if not callable(fn):
            raise ProblemError(f"Nlp.inequalities: expected a function fn(z, p), got {type(fn).__name__}")
        self._prob.inequality_constraints(_checked(fn, "Nlp.inequalities", scalar=False), group=group)
        return self

    def equalities(self, fn: ZFn, group: str = "equalities") -> "Nlp":
        """c(z, p) = 0 (a column), within the constraint tolerance."""
        if not callable(fn):
            raise ProblemError(f"Nlp.equalities: expected a function fn(z, p), got {type(fn).__name__}")
        self._prob.equality_constraints(_checked(fn, "Nlp.equalities", scalar=False), group=group)
        return self

    def initial_guess(self, z: Sequence[Number]) -> "Nlp":
        """The cold start (default: 0 projected onto the decision set)."""
        self._prob.initial_guess(z)
        return self

    def settings(self, **kwargs: Any) -> "Nlp":
        """Solver settings by name (see :class:`~codegen.settings.SolverSettings`); an Nlp starts
        from :data:`~codegen.settings.NLP_DEFAULTS` (no time budget, tolerances 1e-6)."""
        self._prob.settings(**kwargs)
        return self

    def finalize(self):
        """Check every field; the lowered one-stage problem."""
        if not self._has_cost:
            raise ProblemError("Nlp.cost: missing; call cost(fn) with fn(z, p) a scalar")
        return self._prob.finalize()
