"""The DSL: a parametric optimal control problem described with CasADi symbols.

A :class:`Problem` holds named parameter blocks, the dynamics, the stage and
terminal costs, input bounds, input-rate limits, penalty constraints and
obstacle helpers. Nothing is evaluated until :meth:`Problem.finalize`, which
checks every field and raises :class:`~codegen.errors.ProblemError` naming
the field and what was expected, before any C is written.

Decision variable (single shooting): z = (u_0, ..., u_{N-1}), stage-major.
Stage k sees the state x_k, the input u_k, the previous input u_{k-1}
(u_{-1} is the parameter block bound with :meth:`Problem.previous_input`),
the next state x_{k+1} = F(x_k, u_k, p) and the parameters.
"""
from __future__ import annotations

import math
from typing import Callable, Dict, List, Optional, Sequence, Tuple, Union

import casadi as ca

from .checking import check
from .errors import ProblemError
from .lowering import LoweredProblem, lower
from .obstacles import ObstacleHelpers
from .settings import SolverSettings
from .symbols import (BBOX_MARGIN, ConstraintSet, ExprFn, Number, ParameterBlock, Params, Stage,  # noqa: F401
                      _NAME_RE, _as_column, pos)


class Problem(ObstacleHelpers):
    """A parametric optimal control problem, single shooting over N stages.

    Example::

        prob = Problem("ball", nx=2, nu=1, horizon=20, ts=0.1)
        x0 = prob.parameter("x0", 2)
        prob.initial_state("x0")
        prob.continuous_dynamics(lambda x, u, p: ca.vertcat(x[1], u[0]))
        prob.stage_cost(lambda s: ca.sumsqr(s.x_next) + 0.1 * ca.sumsqr(s.u))
        prob.input_bounds([-1], [1])
    """

    def __init__(self, name: str, nx: int, nu: int, horizon: int, ts: Number, *, _stateless: bool = False):
        if not isinstance(name, str) or not _NAME_RE.match(name):
            raise ProblemError(f"name: expected a lower-case C identifier such as 'uav_nav', got {name!r}")
        for fname, v in (("nx", nx), ("nu", nu), ("horizon", horizon)):
            if not isinstance(v, int) or isinstance(v, bool) or v < (0 if fname == "nx" and _stateless else 1):
                raise ProblemError(f"{fname}: expected an integer >= 1, got {v!r}")
        if not isinstance(ts, (int, float)) or not math.isfinite(ts) or ts <= 0:
            raise ProblemError(f"ts: expected a sampling time > 0 in seconds, got {ts!r}")
        self.name = name
        self.form = "ocp"  #: "ocp", or "nlp" for a codegen.Nlp (one stage, no state)
        self.nx = nx
        self.nu = nu
        self.N = horizon
        self.ts = float(ts)
        self.blocks: Dict[str, ParameterBlock] = {}
        self._np = 0
        self._x0_block: Optional[str] = None
        self._uprev_block: Optional[str] = None
        self._dyn: Optional[Tuple[str, Callable, str, int]] = None
        self._stage_cost: Optional[ExprFn] = None
        self._terminal_cost: Optional[Callable[[ca.SX, Params], ca.SX]] = None
        self._lower: Optional[List[float]] = None
        self._upper: Optional[List[float]] = None
        self._constraints: List[ConstraintSet] = []
        self._input_sets: List[Tuple[List[int], object]] = []
        self._initial_guess: Optional[List[float]] = None
        self._derived: List[Tuple[str, ca.SX, ca.SX]] = []
        self._fallback: Optional[Callable[[ca.SX, Params], ca.SX]] = None
        self.settings_obj = SolverSettings()
        self._final = None

    # ----------------------------------------------------------------- parameters
    def parameter(self, name: str, size: int, default: Optional[Sequence[Number]] = None,
                  bounds: Optional[Tuple[Union[Number, Sequence[Number]], Union[Number, Sequence[Number]]]] = None
                  ) -> ca.SX:
        """Add a named parameter block of ``size`` numbers; returns its symbols.

        ``default`` (optional) is used by the named solve helpers when the
        caller leaves the block out. ``bounds=(lower, upper)`` (numbers, or
        ``size`` numbers each) is the range every solve checks: a value outside
        it is refused before solving, naming the block and the entry.
        """
        blk = self._add_block(name, size, "plain", default=default)
        if bounds is not None:
            self._set_bounds(blk, bounds)
        return blk.symbol

    def _set_bounds(self, blk: ParameterBlock, bounds) -> None:
        what = f"parameter {blk.name!r}: bounds"
        if not isinstance(bounds, (tuple, list)) or len(bounds) != 2:
            raise ProblemError(f"{what}: expected (lower, upper), got {bounds!r}")
        out = []
        for side, b in zip(("lower", "upper"), bounds):
            vals = list(b) if isinstance(b, (list, tuple)) else [b] * blk.size
            if len(vals) != blk.size:
                raise ProblemError(f"{what}: {side} has {len(vals)} numbers, expected {blk.size}")
            for v in vals:
                if not isinstance(v, (int, float)) or isinstance(v, bool) or math.isnan(v):
                    raise ProblemError(f"{what}: {side} must hold numbers, got {v!r}")
            out.append([float(v) for v in vals])
        lo, up = out
        for i, (a, b) in enumerate(zip(lo, up)):
            if a > b:
                raise ProblemError(f"{what}: entry {i} has lower {a} > upper {b}")
        for vals, kind in ((blk.default, "default"), (blk.pad, "unused-slot filler")):
            if vals is None:
                continue
            full = vals if kind == "default" else vals * (blk.size // max(blk.item, 1))
            for i, v in enumerate(full):
                if not (lo[i] <= v <= up[i]):
                    raise ProblemError(f"{what}: the {kind} {v} of entry {i} is outside [{lo[i]}, {up[i]}]")
        blk.lower, blk.upper = lo, up

    def weight(self, name: str, default: Sequence[Number]) -> ca.SX:
        """A weight that is a runtime parameter with a default (tuning without rebuilding)."""
        default = list(default)
        return self._add_block(name, len(default), "weight", default=default).symbol

    def _add_block(self, name: str, size: int, kind: str, default=None, pad=None, item: int = 1) -> ParameterBlock:
        if not isinstance(name, str) or not _NAME_RE.match(name):
            raise ProblemError(f"parameter name: expected a lower-case C identifier, got {name!r}")
        if name in self.blocks:
            raise ProblemError(f"parameter {name!r}: a block of that name exists already")
        if not isinstance(size, int) or isinstance(size, bool) or size < 0:
            raise ProblemError(f"parameter {name!r}: size must be an integer >= 0, got {size!r}")
        if default is not None:
            default = [float(v) for v in default]
            if len(default) != size:
                raise ProblemError(f"parameter {name!r}: default has {len(default)} numbers, expected {size}")
            if not all(math.isfinite(v) for v in default):
                raise ProblemError(f"parameter {name!r}: default holds NaN or Inf")
        sym = ca.SX.sym(name, size)
        blk = ParameterBlock(name, size, self._np, sym, kind, default, pad, item)
        self.blocks[name] = blk
        self._np += size
        self._layout()
        self._final = None
        return blk

    def _layout(self) -> None:
        """Offsets of the blocks in p: the plain blocks in the order declared, then the stage
        parameter blocks (each stage 0 first)."""
        off = 0
        for per_stage in (False, True):
            for b in self.blocks.values():
                if (b.kind == "stage") == per_stage:
                    b.offset = off
                    off += b.size

    def stage_parameter(self, name: str, n: int, default: Optional[Sequence] = None) -> ca.SX:
        """A block of N x n numbers, n per stage; returns the symbols of one stage's n numbers.

        Inside stage k's callbacks (and the dynamics) ``s.p.<name>`` is stage k's n numbers;
        inside terminal callbacks (terminal cost and constraints, which see x_N) the last
        stage's (N-1), whose stage cost also sees x_N. In p the block comes after every plain
        block, stage 0 first (entry k * n + i is stage k's number i); the manifest marks it
        ``per_stage``; ``solve(<name>=array of shape (N, n))`` packs it. ``default``: n numbers
        (the same at every stage) or an (N, n) array.
        """
        if not isinstance(n, int) or isinstance(n, bool) or n < 1:
            raise ProblemError(f"stage_parameter {name!r}: n must be an integer >= 1, got {n!r}")
        flat = None
        if default is not None:
            try:
                import numpy as _np
                a = _np.asarray(default, dtype=float)
            except (TypeError, ValueError):
                raise ProblemError(f"stage_parameter {name!r}: default must hold numbers, got {default!r}") from None
            if a.shape == (n,) or (n == 1 and a.shape == ()):
                a = _np.tile(a.reshape(1, n), (self.N, 1))
            elif n == 1 and a.shape == (self.N,):
                a = a.reshape(self.N, 1)
            if a.shape != (self.N, n):
                raise ProblemError(f"stage_parameter {name!r}: default must be {n} numbers or an array of "
                                   f"shape (N, n) = ({self.N}, {n}), got shape {a.shape}")
            flat = [float(v) for v in a.reshape(-1)]
        blk = self._add_block(name, self.N * n, "stage", default=flat, item=n)
        return self._stage_symbol(blk)

    def _stage_symbol(self, blk: ParameterBlock) -> ca.SX:
        """The symbols of one stage's numbers of a stage parameter block (created once)."""
        if blk.stage_symbol is None:
            blk.stage_symbol = ca.SX.sym(f"{blk.name}_k", blk.item)
        return blk.stage_symbol

    @property
    def np(self) -> int:
        """Length of the parameter vector."""
        return self._np

    @property
    def p(self) -> Params:
        """The parameter blocks' symbols."""
        return Params(self.blocks)

    def derived(self, name: str, expr: ca.SX) -> ca.SX:
        """A quantity computed from the parameters alone, once per solve instead of per stage.

        Returns symbols standing for ``expr`` (a column of parameter-block
        expressions) in stage functions; the generated code evaluates ``expr``
        once when a solve starts.
        """
        expr = _as_column(expr, f"derived {name!r}")
        sym = ca.SX.sym(name, expr.shape[0])
        self._derived.append((name, sym, expr))
        self._final = None
        return sym

    def initial_state(self, block: str) -> None:
        """Bind the parameter block holding the measured state x_0 (size nx)."""
        self._x0_block = block
        self._final = None

    def previous_input(self, block: str) -> None:
        """Bind the parameter block holding u_{-1}, the input applied last (size nu)."""
        self._uprev_block = block
        self._final = None

    # ------------------------------------------------------------------- dynamics
    def continuous_dynamics(self, f: Callable[[ca.SX, ca.SX, Params], ca.SX],
                            integrator: str = "euler", substeps: int = 1) -> None:
        """dx/dt = f(x, u, p), discretised over ts by ``"euler"`` (as the paper) or ``"rk4"``."""
        if integrator not in ("euler", "rk4"):
            raise ProblemError(f"dynamics integrator: expected 'euler' or 'rk4', got {integrator!r}")
        if not isinstance(substeps, int) or substeps < 1:
            raise ProblemError(f"dynamics substeps: expected an integer >= 1, got {substeps!r}")
        self._dyn = ("continuous", f, integrator, substeps)
        self._final = None

    def discrete_dynamics(self, F: Callable[[ca.SX, ca.SX, Params], ca.SX]) -> None:
        """x_{k+1} = F(x_k, u_k, p)."""
        self._dyn = ("discrete", F, "", 1)
        self._final = None

    # ----------------------------------------------------------------------- cost
    def stage_cost(self, fn: ExprFn) -> None:
        """Stage cost l(stage), a scalar; summed over k = 0..N-1."""
        self._stage_cost = fn
        self._final = None

    def terminal_cost(self, fn: Callable[[ca.SX, Params], ca.SX]) -> None:
        """Terminal cost V(x_N, p), a scalar."""
        self._terminal_cost = fn
        self._final = None

    # ---------------------------------------------------------------- constraints
    def input_bounds(self, lower: Sequence[Number], upper: Sequence[Number]) -> None:
        """Box u_min <= u_k <= u_max on every stage (handled by projection)."""
        self._lower = [float(v) for v in lower]
        self._upper = [float(v) for v in upper]
        self._final = None

    def input_set(self, set_, inputs: Optional[Sequence[int]] = None) -> None:
        """u_k (or its entries ``inputs``) lies in ``set_`` (a :mod:`codegen.sets` set) at every
        stage, exactly: the solver projects onto it, with the box of :meth:`input_bounds` on the
        other inputs.

        A :class:`~codegen.sets.Rectangle` or :class:`~codegen.sets.BallInf` is a box and is
        intersected with the input bounds. A :class:`~codegen.sets.Ball2` or
        :class:`~codegen.sets.Halfspace` with finite input bounds on its inputs is projected
        exactly onto the intersection (:class:`~codegen.sets.BoxIntersection`; a ball strictly
        inside the box alone). A :class:`~codegen.sets.SecondOrderCone` must not have finite
        bounds on its inputs, and no set that is not a box may share inputs with another such set
        or an exact rate limit (``rate_limits="projected"``): the projection onto those
        intersections has no exact form, and :meth:`finalize` refuses them with
        :class:`ProblemError`. Without :meth:`input_bounds`, inputs outside every set are free.
        """
        self._add_input_set(set_, inputs, "input_set")

    def _add_input_set(self, set_, inputs: Optional[Sequence[int]], what: str) -> None:
        from .sets import Set
        if not isinstance(set_, Set):
            raise ProblemError(f"{what}: expected a set of codegen.sets (Rectangle, Ball2, BallInf, Halfspace, "
                               f"SecondOrderCone), got {type(set_).__name__}")
        idx = list(range(self.nu)) if inputs is None else list(inputs)
        if not idx:
            raise ProblemError("input_set: inputs must list at least one input index")
        for i in idx:
            if not isinstance(i, int) or isinstance(i, bool) or not (0 <= i < self.nu):
                raise ProblemError(f"input_set: input index {i!r} is not in 0..{self.nu - 1}")
        if len(set(idx)) != len(idx):
            raise ProblemError(f"input_set: inputs {idx} list an input twice")
        self._input_sets.append((idx, set_.sized(len(idx), what)))
        self._final = None

    def rate_limit(self, inputs: Sequence[int], max_rate: Union[Number, Sequence[Number]],
                   group: str = "rate") -> None:
        """|u_k[i] - u_{k-1}[i]| <= max_rate for each i in ``inputs``, as penalty entries.

        Adds ``[du - r]+`` and ``[-du - r]+`` per input and stage.
        """
        inputs = list(inputs)
        rates = list(max_rate) if isinstance(max_rate, (list, tuple)) else [max_rate] * len(inputs)
        if len(rates) != len(inputs):
            raise ProblemError(f"rate_limit: {len(inputs)} inputs but {len(rates)} rates")
        for i in inputs:
            if not isinstance(i, int) or not (0 <= i < self.nu):
                raise ProblemError(f"rate_limit: input index {i!r} is not in 0..{self.nu - 1}")
        for r in rates:
            if not isinstance(r, (int, float)) or not math.isfinite(r) or r < 0:
                raise ProblemError(f"rate_limit: max_rate must be a finite number >= 0, got {r!r}")

        def build(s: Stage) -> ca.SX:
            ent = []
            for i, r in zip(inputs, rates):
                du = s.u[i] - s.u_prev[i]
                ent += [du - r, -du - r]
            return ca.vertcat(*ent)

        self._constraints.append(ConstraintSet(group, "ineq", build, "rate_limit",
                                               rates=(inputs, [float(r) for r in rates])))
        self._rate_used = True
        self._final = None

    def penalty_constraints(self, fn: ExprFn, group: str = "user") -> None:
        """Entries G(stage) that should be 0 (write inequalities with :func:`pos`)."""
        self._constraints.append(ConstraintSet(group, "eq", fn, "penalty_constraints"))
        self._final = None

    def inequality_constraints(self, fn: ExprFn, group: str = "user") -> None:
        """Entries h(stage) <= 0; G = [h]+ (an augmented Lagrangian can shift them)."""
        self._constraints.append(ConstraintSet(group, "ineq", fn, "inequality_constraints"))
        self._final = None

    def soft_constraints(self, fn: ExprFn, l1: Union[Number, Sequence[Number]] = 0.0,
                         l2: Union[Number, Sequence[Number]] = 0.0, group: str = "soft") -> None:
        """Entries h(stage) <= 0 that may be violated at a price: the cost gains
        l1 [h]+ + l2 [h]+^2 per entry (an exact L1 penalty plus an L2 one, as acados' zl / Zl).

        Written with a slack per entry: h <= sigma, sigma >= 0 at cost l1 sigma + l2 sigma^2; the
        slack is eliminated in closed form inside the outer loop's penalty term, so the
        decision variable stays z = (u_0 .. u_{N-1}). With l1 above the constraint's multiplier
        the constraint holds exactly whenever it can. ``l1``, ``l2``: numbers >= 0 (not both 0),
        or one per entry. The entries form their own group (``group``, default "soft"), which
        no hard constraint may share: its violation is that of h <= sigma (met when the
        slacks account for h, in h's units), not h itself; :attr:`cost` excludes the price.
        """
        for name, v in (("l1", l1), ("l2", l2)):
            vals = list(v) if isinstance(v, (list, tuple)) else [v]
            for x in vals:
                if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) or x < 0:
                    raise ProblemError(f"soft_constraints: {name} must hold finite numbers >= 0, got {x!r}")
        if not callable(fn):
            raise ProblemError(f"soft_constraints: expected a function fn(stage), got {type(fn).__name__}")
        self._constraints.append(ConstraintSet(group, "ineq", fn, "soft_constraints", soft=(l1, l2)))
        self._final = None

    def equality_constraints(self, fn: ExprFn, group: str = "user") -> None:
        """Entries c(stage) = 0 (within the constraint tolerance); G = c."""
        self._constraints.append(ConstraintSet(group, "eq", fn, "equality_constraints"))
        self._final = None

    def state_bounds(self, lower: Sequence[Number], upper: Sequence[Number], group: str = "states") -> None:
        """x_min <= x_k <= x_max on every predicted state x_1 .. x_N, one number per state
        (``-inf`` / ``inf`` for none); violations are measured in the states' own units.

        x_0 is measured, not decided, so it is not bounded. The bounds are inequalities of the
        outer loop (penalty or augmented Lagrangian), like :meth:`inequality_constraints`.
        """
        lo = self._number_list(lower, self.nx, "state_bounds: lower", allow_inf=True)
        up = self._number_list(upper, self.nx, "state_bounds: upper", allow_inf=True)
        for i, (a, b) in enumerate(zip(lo, up)):
            if a > b or a == math.inf or b == -math.inf:
                raise ProblemError(f"state_bounds: entry {i} needs lower <= upper (finite on at least the "
                                   f"inner side), got [{a}, {b}]")
        ents = [(i, 1.0, -b) for i, b in enumerate(up) if math.isfinite(b)] + \
               [(i, -1.0, a) for i, a in enumerate(lo) if math.isfinite(a)]
        ents.sort(key=lambda t: (t[0], -t[1]))
        if not ents:
            return

        def build(s: Stage) -> ca.SX:
            return ca.vertcat(*[sg * s.x_next[i] + c for i, sg, c in ents])

        self._constraints.append(ConstraintSet(group, "ineq", build, "state_bounds"))
        self._state_bounds = (lo, up)
        self._final = None

    def terminal_constraints(self, fn: Callable[[ca.SX, Params], ca.SX], group: str = "terminal") -> None:
        """h(x_N, p) <= 0 on the last predicted state; ``fn(x, p)`` returns the column h.

        A stage parameter block reads as the last stage's numbers inside ``fn``.
        """
        self._terminal_set(fn, "ineq", "terminal_constraints", group)

    def terminal_equalities(self, fn: Callable[[ca.SX, Params], ca.SX], group: str = "terminal") -> None:
        """c(x_N, p) = 0 (within the constraint tolerance) on the last predicted state."""
        self._terminal_set(fn, "eq", "terminal_equalities", group)

    def _terminal_set(self, fn, kind: str, label: str, group: str) -> None:
        if not callable(fn):
            raise ProblemError(f"{label}: expected a function fn(x, p), got {type(fn).__name__}")
        N = self.N

        def build(s: Stage) -> ca.SX:
            e = _as_column(fn(s.x_next, s.p), label)
            if s.k == N - 1:
                return e
            # the entries exist at every stage (one layout per stage); before the last they are
            # constants that are never active: -1 for an inequality, 0 for an equality
            return ca.SX(ca.DM.ones(e.shape[0]) * (-1.0 if kind == "ineq" else 0.0))

        self._constraints.append(ConstraintSet(group, kind, build, label))
        self._final = None

    @staticmethod
    def _number_list(v, n: int, what: str, allow_inf: bool = False) -> List[float]:
        if isinstance(v, (str, bytes)) or not hasattr(v, "__len__"):
            raise ProblemError(f"{what}: expected {n} numbers, got {v!r}")
        out = []
        for x in v:
            if isinstance(x, bool) or not isinstance(x, (int, float)) and not hasattr(x, "__float__"):
                raise ProblemError(f"{what}: expected numbers, got {x!r}")
            f = float(x)
            if math.isnan(f) or (not allow_inf and math.isinf(f)):
                raise ProblemError(f"{what}: expected {'numbers' if allow_inf else 'finite numbers'}, got {x!r}")
            out.append(f)
        if len(out) != n:
            raise ProblemError(f"{what}: expected {n} numbers, got {len(out)}")
        return out

    def fallback_input(self, fn: Callable[[ca.SX, Params], ca.SX]) -> None:
        """u = fn(x_0, p): the input the safety guard applies on every stage when it
        has no safe plan (for a vehicle: a braking input). Default: the initial guess."""
        self._fallback = fn
        self._final = None

    def initial_guess(self, u_stage: Sequence[Number]) -> None:
        """Input used on every stage for a cold start (default: 0 projected on the box)."""
        self._initial_guess = [float(v) for v in u_stage]
        self._final = None

    def settings(self, **kwargs) -> "Problem":
        """Set solver settings by name (see :class:`~codegen.settings.SolverSettings`)."""
        self.settings_obj.update(**kwargs)
        self._final = None
        return self

    # ------------------------------------------------------------------ checking
    def finalize(self) -> LoweredProblem:
        """Check every field (:func:`~codegen.checking.check`) and lower the problem to its
        per-stage CasADi expressions and kernel plan (:func:`~codegen.lowering.lower`)."""
        if self._final is None:
            self._final = lower(check(self))
        return self._final
