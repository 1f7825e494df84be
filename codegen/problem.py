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
import re
from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional, Sequence, Tuple, Union

import casadi as ca

from .errors import ProblemError
from .settings import SolverSettings

Number = Union[int, float]
ExprFn = Callable[["Stage"], ca.SX]

_NAME_RE = re.compile(r"^[a-z_][a-z0-9_]*$")

#: margin of obstacle bounding boxes: a position farther outside than this is
#: inactive beyond rounding, so the generated code skips the obstacle there
BBOX_MARGIN = 1e-6


def pos(h: ca.SX) -> ca.SX:
    """[h]+ = max(h, 0), written as 0.5 (h + |h|).

    Exact for finite h (h >= 0 gives h, h < 0 gives +0), compiled to inline
    instructions (CasADi's fmax is a libm call), and NaN stays NaN.
    """
    return 0.5 * (h + ca.fabs(h))


@dataclass
class ParameterBlock:
    """A named slice of the parameter vector."""

    name: str  #: block name, a C identifier
    size: int  #: number of entries
    offset: int  #: index of the first entry in p
    symbol: ca.SX  #: the CasADi symbols of the block
    kind: str = "plain"  #: "plain", "circles", "segments" or "weight"
    default: Optional[List[float]] = None  #: values used when a named solve omits the block
    pad: Optional[List[float]] = None  #: per-item filler for unused obstacle slots
    item: int = 1  #: numbers per item (3 for circles, 4 for segments)
    lower: Optional[List[float]] = None  #: per entry: smallest accepted value (None: any finite)
    upper: Optional[List[float]] = None  #: per entry: largest accepted value (None: any finite)
    fields: Optional[List[str]] = None  #: names of an item's numbers, for messages ("cx", "cy", "r")


class Params:
    """Attribute and item access to the parameter blocks' symbols: ``p.xref``, ``p["xref"]``."""

    def __init__(self, blocks: Dict[str, ParameterBlock]):
        self._blocks = blocks

    def __getattr__(self, name: str) -> ca.SX:
        try:
            return self._blocks[name].symbol
        except KeyError:
            raise ProblemError(f"parameter block {name!r} does not exist; blocks: "
                               f"{', '.join(self._blocks) or '(none)'}") from None

    def __getitem__(self, name: str) -> ca.SX:
        return self.__getattr__(name)


@dataclass
class Stage:
    """Symbols of one stage, handed to the user's cost and constraint functions."""

    x: ca.SX  #: state x_k at the start of the stage
    u: ca.SX  #: input u_k
    u_prev: ca.SX  #: previous input u_{k-1}
    x_next: ca.SX  #: x_{k+1} = F(x_k, u_k, p)
    p: Params  #: the parameter blocks


@dataclass
class ConstraintSet:
    """Entries h of one declaration: inequalities (h <= 0, G = [h]+) or equalities (G = h)."""

    group: str  #: penalty group: "obstacles", "rate", "user", ...
    kind: str  #: "ineq" or "eq"
    build: ExprFn  #: stage -> column of entries
    label: str  #: where it came from, for messages
    bbox: Optional[ca.SX] = None  #: derived (xmin, xmax, ymin, ymax): outside it every entry is inactive
    position: Optional[Tuple[int, int]] = None  #: state indices the bounding box refers to (of x_{k+1})
    #: stage -> violation in the constraint's own units (positive exactly where h > 0), e.g. metres of
    #: penetration for an obstacle; None: h itself is in the constraint's units
    measure: Optional[ExprFn] = None
    #: rate limits: (input indices, max rates); these sets may be handled exactly by projection
    rates: Optional[Tuple[List[int], List[float]]] = None


class Problem:
    """A parametric optimal control problem, single shooting over N stages.

    Example::

        prob = Problem("ball", nx=2, nu=1, horizon=20, ts=0.1)
        x0 = prob.parameter("x0", 2)
        prob.initial_state("x0")
        prob.continuous_dynamics(lambda x, u, p: ca.vertcat(x[1], u[0]))
        prob.stage_cost(lambda s: ca.sumsqr(s.x_next) + 0.1 * ca.sumsqr(s.u))
        prob.input_bounds([-1], [1])
    """

    def __init__(self, name: str, nx: int, nu: int, horizon: int, ts: Number):
        if not isinstance(name, str) or not _NAME_RE.match(name):
            raise ProblemError(f"name: expected a lower-case C identifier such as 'uav_nav', got {name!r}")
        for fname, v in (("nx", nx), ("nu", nu), ("horizon", horizon)):
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ProblemError(f"{fname}: expected an integer >= 1, got {v!r}")
        if not isinstance(ts, (int, float)) or not math.isfinite(ts) or ts <= 0:
            raise ProblemError(f"ts: expected a sampling time > 0 in seconds, got {ts!r}")
        self.name = name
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
        self._final = None
        return blk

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

    def circles(self, n: int, name: str = "circles", position: Tuple[int, int] = (0, 1),
                group: str = "obstacles", limit: Number = 1e4, backoff: Number = 0.0) -> ca.SX:
        """n circular obstacles (cx, cy, r) as a parameter block, r including the safety distance.

        Adds ``[rb^2 - (px - cx)^2 - (py - cy)^2]+`` at the position of x_{k+1}, rb = r +
        backoff (r > 0); its violation is measured as penetration depth ``r - distance`` in
        metres, against r itself. A backoff > 0 plans a little outside the circle, so that a
        plant that drifts from the prediction by less than it stays outside (constraint
        tightening). Unused slot: r = 0 anywhere. Every solve refuses a centre coordinate
        outside [-limit, limit] or a radius outside [0, limit] (metres).
        """
        self._check_count("circles", n)
        self._check_position("circles", position)
        limit = self._check_limit("circles", limit)
        backoff = self._check_backoff("circles", backoff)
        blk = self._add_block(name, 3 * n, "circles", pad=[0.0, 0.0, 0.0], item=3)
        blk.fields = ["cx", "cy", "r"]
        self._set_bounds(blk, ([-limit, -limit, 0.0] * n, [limit] * (3 * n)))
        if n == 0:
            return blk.symbol
        sym = blk.symbol
        ix, iy = position
        for c in range(n):
            cx, cy, r = sym[3 * c], sym[3 * c + 1], sym[3 * c + 2]
            ext = ca.fabs(r) + backoff + BBOX_MARGIN
            bbox = self.derived(f"{name}_{c}_bbox", ca.vertcat(cx - ext, cx + ext, cy - ext, cy + ext))
            rb = ca.if_else(r > 0, r + backoff, r) if backoff > 0 else r

            def build(s: Stage, cx=cx, cy=cy, r=rb) -> ca.SX:
                px, py = s.x_next[ix], s.x_next[iy]
                return r * r - (px - cx) ** 2 - (py - cy) ** 2

            def depth(s: Stage, cx=cx, cy=cy, r=r) -> ca.SX:
                px, py = s.x_next[ix], s.x_next[iy]
                return r - ca.sqrt((px - cx) ** 2 + (py - cy) ** 2)

            self._constraints.append(ConstraintSet(group, "ineq", build, f"circles({name})[{c}]",
                                                   bbox=bbox, position=(ix, iy), measure=depth))
        return blk.symbol

    def segments(self, n: int, safety: Number, name: str = "segments",
                 position: Tuple[int, int] = (0, 1), group: str = "obstacles",
                 shape: str = "rectangle", limit: Number = 1e4, backoff: Number = 0.0) -> ca.SX:
        """n wall-like segments (x1, y1, x2, y2) as a parameter block, grown by ``safety``.

        ``shape="rectangle"`` (the paper's): the entry is the product of four
        line terms with unit tangent t and normal n, midpoint m, length L:
        ``[L/2 + d - a]+ [L/2 + d + a]+ [d - b]+ [d + b]+``, a = t.(p - m),
        b = n.(p - m), the same set for every slope. A zero-length segment
        gives a square of side 2d.

        ``shape="capsule"``: the points within d of the segment, as the
        inequality ``d^2 - dist(p, segment)^2 <= 0``; its squared penalty
        ``[d^2 - dist^2]+^2`` has a Lipschitz gradient everywhere. A
        zero-length segment gives a disc of radius d.

        Violation is measured as the depth inside the grown shape, in metres. ``backoff``
        grows the shape the solver plans with by that much more, while violations are still
        measured against the shape grown by ``safety`` (constraint tightening, as for circles).
        Unused slot: far away. Every solve refuses a coordinate outside
        [-limit, limit] (metres).
        """
        self._check_count("segments", n)
        self._check_position("segments", position)
        limit = self._check_limit("segments", limit)
        backoff = self._check_backoff("segments", backoff)
        if not isinstance(safety, (int, float)) or not math.isfinite(safety) or safety < 0:
            raise ProblemError(f"segments: safety must be a finite distance >= 0, got {safety!r}")
        if shape not in ("rectangle", "capsule"):
            raise ProblemError(f"segments: shape must be 'rectangle' or 'capsule', got {shape!r}")
        if shape == "capsule":
            return self._capsules(n, float(safety), name, position, group, limit, backoff)
        blk = self._add_block(name, 4 * n, "segments", pad=[1000.0, 1000.0, 1000.001, 1000.0], item=4)
        blk.fields = ["x1", "y1", "x2", "y2"]
        self._set_bounds(blk, ([-limit] * (4 * n), [limit] * (4 * n)))
        blk.safety = float(safety)  # type: ignore[attr-defined]
        if n == 0:
            return blk.symbol
        sym = blk.symbol
        ix, iy = position
        d = float(safety)

        # per segment, from the parameters once per solve: unit tangent, midpoint, L/2 + d
        geom = []
        for j in range(n):
            x1, y1, x2, y2 = (sym[4 * j + i] for i in range(4))
            dx, dy = x2 - x1, y2 - y1
            L = ca.sqrt(dx * dx + dy * dy)
            small = L < 1e-9
            Ls = ca.if_else(small, 1.0, L)
            geom += [ca.if_else(small, 1.0, dx / Ls), ca.if_else(small, 0.0, dy / Ls),
                     0.5 * (x1 + x2), 0.5 * (y1 + y2), 0.5 * L + d]
        gs = self.derived(f"{name}_geometry", ca.vertcat(*geom))

        for j in range(n):
            tx, ty, mx, my, half = (gs[5 * j + i] for i in range(5))
            # the rectangle's corners are m +- half t +- d n, n = (-ty, tx) (from the parameters)
            gtx, gty, gmx, gmy, ghalf = geom[5 * j:5 * j + 5]
            ex = ca.fabs(gtx) * (ghalf + backoff) + ca.fabs(gty) * (d + backoff) + BBOX_MARGIN
            ey = ca.fabs(gty) * (ghalf + backoff) + ca.fabs(gtx) * (d + backoff) + BBOX_MARGIN
            bbox = self.derived(f"{name}_{j}_bbox", ca.vertcat(gmx - ex, gmx + ex, gmy - ey, gmy + ey))

            def build(s: Stage, tx=tx, ty=ty, mx=mx, my=my, half=half) -> ca.SX:
                px, py = s.x_next[ix], s.x_next[iy]
                a = tx * (px - mx) + ty * (py - my)
                b = -ty * (px - mx) + tx * (py - my)
                hb, db = half + backoff, d + backoff
                return pos(hb - a) * pos(hb + a) * pos(db - b) * pos(db + b)

            def depth(s: Stage, tx=tx, ty=ty, mx=mx, my=my, half=half) -> ca.SX:
                px, py = s.x_next[ix], s.x_next[iy]
                a = tx * (px - mx) + ty * (py - my)
                b = -ty * (px - mx) + tx * (py - my)
                return ca.fmin(ca.fmin(half - a, half + a), ca.fmin(d - b, d + b))

            self._constraints.append(ConstraintSet(group, "ineq", build, f"segments({name})[{j}]",
                                                   bbox=bbox, position=(ix, iy), measure=depth))
        return blk.symbol

    def _capsules(self, n: int, d: float, name: str, position: Tuple[int, int], group: str,
                  limit: float, backoff: float = 0.0) -> ca.SX:
        blk = self._add_block(name, 4 * n, "segments", pad=[1000.0, 1000.0, 1000.001, 1000.0], item=4)
        blk.fields = ["x1", "y1", "x2", "y2"]
        self._set_bounds(blk, ([-limit] * (4 * n), [limit] * (4 * n)))
        blk.safety = d  # type: ignore[attr-defined]
        blk.shape = "capsule"  # type: ignore[attr-defined]
        if n == 0:
            return blk.symbol
        sym = blk.symbol
        ix, iy = position

        # per segment, from the parameters once per solve: 1 / L^2 (0 for a point)
        inv = []
        for j in range(n):
            x1, y1, x2, y2 = (sym[4 * j + i] for i in range(4))
            L2 = (x2 - x1) ** 2 + (y2 - y1) ** 2
            inv.append(ca.if_else(L2 < 1e-18, 0.0, 1.0 / ca.if_else(L2 < 1e-18, 1.0, L2)))
        invs = self.derived(f"{name}_inv_length2", ca.vertcat(*inv))

        for j in range(n):
            x1, y1, x2, y2 = (sym[4 * j + i] for i in range(4))
            m = d + backoff + BBOX_MARGIN
            bbox = self.derived(f"{name}_{j}_bbox", ca.vertcat(ca.fmin(x1, x2) - m, ca.fmax(x1, x2) + m,
                                                              ca.fmin(y1, y2) - m, ca.fmax(y1, y2) + m))

            def offset(s: Stage, x1=x1, y1=y1, x2=x2, y2=y2, inv=invs[j]) -> Tuple[ca.SX, ca.SX]:
                px, py = s.x_next[ix], s.x_next[iy]
                dx, dy = x2 - x1, y2 - y1
                t = ((px - x1) * dx + (py - y1) * dy) * inv
                t = pos(t) - pos(t - 1.0)  # clamp to [0, 1] without branches
                return px - (x1 + t * dx), py - (y1 + t * dy)

            def build(s: Stage, offset=offset) -> ca.SX:
                ex, ey = offset(s)
                return (d + backoff) ** 2 - ex * ex - ey * ey

            def depth(s: Stage, offset=offset) -> ca.SX:
                ex, ey = offset(s)
                return d - ca.sqrt(ex * ex + ey * ey)

            self._constraints.append(ConstraintSet(group, "ineq", build, f"segments({name}, capsule)[{j}]",
                                                   bbox=bbox, position=(ix, iy), measure=depth))
        return blk.symbol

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
    def _check_count(self, what: str, n: int) -> None:
        if not isinstance(n, int) or isinstance(n, bool) or n < 0:
            raise ProblemError(f"{what}: the count must be an integer >= 0, got {n!r}")

    def _check_backoff(self, what: str, backoff: Number) -> float:
        if not isinstance(backoff, (int, float)) or isinstance(backoff, bool) or not math.isfinite(backoff) \
                or backoff < 0:
            raise ProblemError(f"{what}: backoff must be a finite distance >= 0, got {backoff!r}")
        return float(backoff)

    def _check_limit(self, what: str, limit: Number) -> float:
        if not isinstance(limit, (int, float)) or isinstance(limit, bool) or not math.isfinite(limit) \
                or limit <= 0:
            raise ProblemError(f"{what}: limit must be a finite distance > 0, got {limit!r}")
        return float(limit)

    def _check_position(self, what: str, position: Tuple[int, int]) -> None:
        if len(position) != 2 or any(not isinstance(i, int) or not (0 <= i < self.nx) for i in position):
            raise ProblemError(f"{what}: position must be two state indices in 0..{self.nx - 1}, got {position!r}")

    def finalize(self) -> "FinalProblem":
        """Check every field and build the per-stage CasADi functions."""
        if self._final is None:
            self._final = FinalProblem(self)
        return self._final


def _as_column(expr, what: str, rows: Optional[int] = None) -> ca.SX:
    """Turn expr into an SX column, checking its shape."""
    if isinstance(expr, (int, float)):
        expr = ca.SX(expr)
    elif isinstance(expr, (list, tuple)):
        expr = ca.vertcat(*expr) if expr else ca.SX(0, 1)
    elif isinstance(expr, ca.DM):
        expr = ca.SX(expr)
    if isinstance(expr, ca.MX):
        raise ProblemError(f"{what}: expected an SX expression, got MX (use casadi.SX symbols)")
    if not isinstance(expr, ca.SX):
        raise ProblemError(f"{what}: expected a CasADi SX expression, got {type(expr).__name__}")
    if expr.shape[1] != 1 and expr.shape[0] == 1:
        expr = expr.T
    if expr.shape[1] != 1 and expr.numel() > 0:
        raise ProblemError(f"{what}: expected a column vector, got shape {expr.shape}")
    if rows is not None and expr.shape[0] != rows:
        raise ProblemError(f"{what}: expected {rows} rows, got {expr.shape[0]} (shape {expr.shape})")
    return expr


class _StateTrig:
    """While the dynamics are built, casadi.sin and casadi.cos of a state element
    return symbols (S_j, C_j), so that the generated backward kernel can take
    their values from the forward pass instead of calling sin and cos again."""

    def __init__(self, x: ca.SX):
        self.x = x
        self.used: Dict[int, Tuple[ca.SX, ca.SX]] = {}
        self._orig = (ca.sin, ca.cos)

    def _index(self, a) -> Optional[int]:
        if not isinstance(a, ca.SX) or a.shape != (1, 1) or not a.is_symbolic():
            return None
        for j in range(self.x.shape[0]):
            if ca.is_equal(a, self.x[j]):
                return j
        return None

    def _pair(self, j: int) -> Tuple[ca.SX, ca.SX]:
        if j not in self.used:
            self.used[j] = (ca.SX.sym(f"sin_x{j}"), ca.SX.sym(f"cos_x{j}"))
        return self.used[j]

    def __enter__(self) -> "_StateTrig":
        sin0, cos0 = self._orig

        def sin(a):
            j = self._index(a)
            return sin0(a) if j is None else self._pair(j)[0]

        def cos(a):
            j = self._index(a)
            return cos0(a) if j is None else self._pair(j)[1]

        ca.sin, ca.cos = sin, cos
        return self

    def __exit__(self, *exc) -> None:
        ca.sin, ca.cos = self._orig

    def states(self) -> List[int]:
        """The state indices whose sin and cos were taken, in T's order."""
        return sorted(self.used)

    def symbols(self) -> Tuple[ca.SX, ca.SX]:
        """T (S_j, C_j per state, in order) and its expression (sin x_j, cos x_j)."""
        js = self.states()
        if not js:
            return ca.SX(0, 1), ca.SX(0, 1)
        sin0, cos0 = self._orig
        sym = ca.vertcat(*[v for j in js for v in self.used[j]])
        expr = ca.vertcat(*[v for j in js for v in (sin0(self.x[j]), cos0(self.x[j]))])
        return sym, expr


class FinalProblem:
    """A checked problem with its per-stage CasADi functions, ready for the generator."""

    def __init__(self, prob: Problem):
        self.src = prob
        P = prob
        if P._dyn is None:
            raise ProblemError("dynamics: missing; call continuous_dynamics(...) or discrete_dynamics(...)")
        if P._stage_cost is None:
            raise ProblemError("stage_cost: missing; call stage_cost(fn) with a scalar stage cost")
        if P._lower is None or P._upper is None:
            raise ProblemError("input_bounds: missing; call input_bounds(lower, upper) with nu numbers each")
        if len(P._lower) != P.nu or len(P._upper) != P.nu:
            raise ProblemError(f"input_bounds: expected {P.nu} numbers each, got {len(P._lower)} and {len(P._upper)}")
        for i, (lo, up) in enumerate(zip(P._lower, P._upper)):
            if math.isnan(lo) or math.isnan(up) or lo > up or lo == math.inf or up == -math.inf:
                raise ProblemError(f"input_bounds: entry {i} needs lower <= upper, got [{lo}, {up}]")
        if P._x0_block is None:
            raise ProblemError("initial_state: missing; bind the parameter block of x_0 with initial_state(name)")
        for what, b, size in (("initial_state", P._x0_block, P.nx), ("previous_input", P._uprev_block, P.nu)):
            if b is None:
                continue
            if b not in P.blocks:
                raise ProblemError(f"{what}: parameter block {b!r} does not exist")
            if P.blocks[b].size != size:
                raise ProblemError(f"{what}: block {b!r} has {P.blocks[b].size} numbers, expected {size}")
        if P._initial_guess is not None and len(P._initial_guess) != P.nu:
            raise ProblemError(f"initial_guess: expected {P.nu} numbers, got {len(P._initial_guess)}")
        P.settings_obj.validate()

        self.name = P.name
        self.nx, self.nu, self.N, self.ts = P.nx, P.nu, P.N, P.ts
        self.np = P.np
        self.nz = P.N * P.nu
        self.blocks = list(P.blocks.values())
        self.settings = P.settings_obj
        self.x0_offset = P.blocks[P._x0_block].offset
        self.uprev_offset = P.blocks[P._uprev_block].offset if P._uprev_block else -1
        lo = [max(v, -1e300) for v in P._lower]
        up = [min(v, 1e300) for v in P._upper]
        self.lower, self.upper = lo, up
        if P._initial_guess is not None:
            g = P._initial_guess
        else:
            g = [min(max(0.0, l), u) for l, u in zip(lo, up)]
        self.initial_guess = [min(max(v, l), u) for v, l, u in zip(g, lo, up)]

        x = ca.SX.sym("x", P.nx)
        u = ca.SX.sym("u", P.nu)
        up_ = ca.SX.sym("u_prev", P.nu)
        psyms = [b.symbol for b in self.blocks]
        p = ca.vertcat(*psyms) if psyms else ca.SX(0, 1)
        self.d = ca.vertcat(*[ds for _, ds, _ in P._derived]) if P._derived else ca.SX(0, 1)
        self.d_expr = ca.vertcat(*[de for _, _, de in P._derived]) if P._derived else ca.SX(0, 1)
        self.nd = int(self.d.shape[0])
        if self.nd:
            pset = set(ca.symvar(p)) if p.numel() else set()
            extra = [str(v) for v in ca.symvar(self.d_expr) if v not in pset]
            if extra:
                raise ProblemError(f"derived: depends on symbols that are not parameter blocks: {', '.join(extra)}")
        params = Params(P.blocks)
        self.x, self.u, self.u_prev, self.p = x, u, up_, p

        # dynamics; sin and cos of a state are handed over as symbols T, so the
        # backward kernel takes their values from the forward pass
        kind, f, integ, sub = P._dyn
        trig = _StateTrig(x)
        try:
            trig.__enter__()
            if kind == "discrete":
                xn = _as_column(f(x, u, params), "discrete dynamics F(x, u, p)", P.nx)
            else:
                def fc(xx):
                    return _as_column(f(xx, u, params), "continuous dynamics f(x, u, p)", P.nx)
                h = P.ts / sub
                xn = x
                fc(x)  # shape check at x
                for _ in range(sub):
                    if integ == "euler":
                        xn = xn + h * fc(xn)
                    else:
                        k1 = fc(xn)
                        k2 = fc(xn + h / 2 * k1)
                        k3 = fc(xn + h / 2 * k2)
                        k4 = fc(xn + h * k3)
                        xn = xn + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        except ProblemError:
            raise
        except Exception as e:  # CasADi shape errors and the like
            raise ProblemError(f"dynamics: evaluating the function failed: {e}") from e
        finally:
            trig.__exit__()
        self.trig_sym, self.trig_expr = trig.symbols()
        self.ntrig = int(self.trig_sym.shape[0])
        self.trig_states = trig.states()
        self.x_next_T = xn
        self.x_next = ca.substitute(xn, self.trig_sym, self.trig_expr) if self.ntrig else xn
        xn = self.x_next
        # costs and constraints are built on a free symbol for x_{k+1}, so their
        # reverse-mode products need no second pass through the dynamics
        xn_s = ca.SX.sym("x_next", P.nx)
        self.xn_sym = xn_s
        stage = Stage(x, u, up_, xn_s, params)

        # cost
        try:
            l = P._stage_cost(stage)
        except Exception as e:
            raise ProblemError(f"stage_cost: evaluating the function failed: {e}") from e
        l = self._scalar(l, "stage_cost")
        if P._terminal_cost is not None:
            try:
                V = P._terminal_cost(x, params)
            except Exception as e:
                raise ProblemError(f"terminal_cost: evaluating the function failed: {e}") from e
            V = self._scalar(V, "terminal_cost")
        else:
            V = ca.SX(0.0)
        self.l_free = l
        self.l, self.V = ca.substitute(l, xn_s, xn), V
        if P._fallback is not None:
            try:
                fb = P._fallback(x, params)
            except Exception as e:
                raise ProblemError(f"fallback_input: evaluating the function failed: {e}") from e
            self.fallback = _as_column(fb, "fallback_input", P.nu)
        else:
            self.fallback = ca.DM(self.initial_guess)

        # constraints; rate limits handled exactly (projected) leave h and become chains of z
        hs, kinds, groups, self.constraint_layout = [], [], [], []
        self.group_names: List[str] = []
        #: per input: (max rate, group index) of the exact rate-limit chains
        self.rate_chains: Dict[int, Tuple[float, int]] = {}
        projected = self.settings.rate_limits == "projected"
        for cs in P._constraints:
            if cs.rates is not None and projected:
                if cs.group not in self.group_names:
                    self.group_names.append(cs.group)
                gi = self.group_names.index(cs.group)
                for i, r in zip(*cs.rates):
                    old = self.rate_chains.get(i)
                    if old is not None and old[1] != gi:
                        raise ProblemError(f"rate_limit: input {i} is rate-limited in two groups "
                                           f"({self.group_names[old[1]]!r} and {cs.group!r})")
                    self.rate_chains[i] = (min(r, old[0]) if old else r, gi)
                continue
            try:
                e = cs.build(stage)
            except ProblemError:
                raise
            except Exception as ex:
                raise ProblemError(f"{cs.label}: evaluating the function failed: {ex}") from ex
            e = _as_column(e, cs.label)
            if cs.group not in self.group_names:
                self.group_names.append(cs.group)
            gi = self.group_names.index(cs.group)
            self.constraint_layout.append({"label": cs.label, "group": cs.group, "kind": cs.kind,
                                           "offset": len(kinds), "count": int(e.shape[0])})
            hs.append(e)
            self.constraint_layout[-1]["_expr"] = e
            if cs.measure is not None:
                try:
                    m = _as_column(cs.measure(stage), f"{cs.label} (violation measure)", int(e.shape[0]))
                except ProblemError:
                    raise
                except Exception as ex:
                    raise ProblemError(f"{cs.label}: evaluating its violation measure failed: {ex}") from ex
                self.constraint_layout[-1]["_measure"] = m
                self.constraint_layout[-1]["measure"] = True
            if cs.bbox is not None:
                self.constraint_layout[-1]["bbox_offset"] = self._derived_offset(cs.bbox)
                self.constraint_layout[-1]["position"] = list(cs.position)
            kinds += [1 if cs.kind == "eq" else 0] * e.shape[0]
            groups += [gi] * e.shape[0]
        self.h = ca.substitute(ca.vertcat(*hs), xn_s, xn) if hs else ca.SX(0, 1)
        # sets without a bounding box are computed by the stage kernel; the others by
        # their own kernels, only where x_{k+1} is inside the box
        base = [c for c in self.constraint_layout if "bbox_offset" not in c]
        off = 0
        for c in base:
            c["base_offset"] = off
            off += c["count"]
        self.nh_base = off
        self.h_base = ca.substitute(ca.vertcat(*[c["_expr"] for c in base]), xn_s, xn) if base else ca.SX(0, 1)
        self.nh_stage = int(self.h.shape[0])
        self.nh = self.nh_stage * P.N
        self.is_eq_stage = kinds
        self.group_stage = groups
        if not self.group_names:
            self.group_names = ["none"]
        for gname in self.group_names:
            if not isinstance(gname, str) or not _NAME_RE.match(gname):
                raise ProblemError(f"constraint group {gname!r}: expected a lower-case C identifier such as 'obstacles'")
        if len(self.group_names) > 16:
            raise ProblemError(f"constraint groups: at most 16, got {len(self.group_names)}: "
                               f"{', '.join(self.group_names)}")
        # the range every solve checks, per entry of p (infinite: any finite value)
        self.p_lower: List[float] = []
        self.p_upper: List[float] = []
        for b in self.blocks:
            self.p_lower += b.lower if b.lower is not None else [-math.inf] * b.size
            self.p_upper += b.upper if b.upper is not None else [math.inf] * b.size
        self.has_p_bounds = any(math.isfinite(v) for v in self.p_lower + self.p_upper)
        gg = self.settings.guard_group
        self.guard_group_index = self.group_names.index(gg) if gg in self.group_names else -1
        if self.settings.safety_guard and self.guard_group_index < 0:
            raise ProblemError(f"settings.safety_guard: the guarded group {gg!r} has no constraints; "
                               f"groups: {', '.join(self.group_names)}")

        # what may each function depend on
        allowed = set(ca.symvar(ca.vertcat(x, u, up_, p, self.d)))
        for what, e in (("stage_cost", self.l), ("terminal_cost", V), ("constraints", self.h),
                        ("dynamics", xn), ("fallback_input", ca.SX(self.fallback))):
            extra = [str(s) for s in ca.symvar(e) if s not in allowed] if e.numel() else []
            if extra:
                raise ProblemError(f"{what}: depends on symbols that are not the state, input or a "
                                   f"parameter block: {', '.join(extra)}")
        if self.uprev_offset < 0:
            uses = [what for what, e in (("stage_cost", self.l), ("constraints", self.h))
                    if e.numel() and ca.depends_on(e, up_)]
            if self.rate_chains:
                uses.append("rate_limit")
            if uses:
                raise ProblemError(f"previous_input: {' and '.join(uses)} use u_prev, so u_(-1) is needed; "
                                   f"bind a parameter block of size {P.nu} with previous_input(name)")

    def _derived_offset(self, sym: ca.SX) -> int:
        """Index in d of the first entry of a derived symbol vector."""
        off = 0
        for _, ds, _ in self.src._derived:
            if ds.shape == sym.shape and ca.is_equal(ds, sym):
                return off
            off += ds.shape[0]
        raise ProblemError("internal: a bounding box is not among the derived quantities")

    @staticmethod
    def _scalar(e, what: str) -> ca.SX:
        if isinstance(e, (int, float)):
            return ca.SX(float(e))
        if isinstance(e, ca.DM):
            e = ca.SX(e)
        if not isinstance(e, ca.SX):
            raise ProblemError(f"{what}: expected a scalar CasADi SX expression, got {type(e).__name__}")
        if e.shape != (1, 1):
            raise ProblemError(f"{what}: expected a scalar, got shape {e.shape}")
        return e

    # ----------------------------------------------------------- CasADi functions
    def pen_expr(self, w: ca.SX, s: ca.SX) -> ca.SX:
        """sum_i w_i pen_i(h_i + s_i) with pen = [v]+^2 (inequality) or v^2 (equality)."""
        terms = []
        for i in range(self.nh_stage):
            v = self.h[i] + s[i]
            v = v if self.is_eq_stage[i] else pos(v)
            terms.append(w[i] * v * v)
        return ca.sum1(ca.vertcat(*terms)) if terms else ca.SX(0.0)

    def functions(self) -> Dict[str, ca.Function]:
        """The per-stage kernels the generated C calls (names prefixed with the solver name).

        - ``prep(p) -> d``: parameter-only quantities, once per solve;
        - ``stage_val(x, u, u_prev, p, d) -> (x_next, l, h_base)``: the forward pass, with
          the entries of the constraint sets that have no bounding box;
        - ``cset<j>_val(x, u, u_prev, x_next, p, d) -> h_j``: a set with a bounding box
          (an obstacle), called only where x_{k+1} is inside the box: outside it every
          entry is inactive, so G and the gradient are exactly those of h_j = 0;
        - ``core_adj(x, u, u_prev, p, d, lam) -> (g_x, g_u, g_up)``: gradient of
          l + lam' F(x, u) (cost and dynamics, no constraints);
        - ``cset<j>_adj(x, u, u_prev, x_next, p, d, mu) -> (g_x, g_u, g_up, g_xn)``:
          gradient of mu' h_j for constraint set j, called only for stages where
          some entry of the set is active (mu != 0): an inactive inequality adds
          exactly nothing to the gradient;
        - ``term_val``, ``term_adj``, ``fallback``.
        """
        n = self.name
        x, u, up_, p, d, xn_s = self.x, self.u, self.u_prev, self.p, self.d, self.xn_sym
        lam = ca.SX.sym("lam", self.nx)
        T = self.trig_sym
        # l + lam' F with sin/cos of the states as inputs T; d/dx_j adds the chain
        # rule through T: dS_j/dx_j = C_j, dC_j/dx_j = -S_j
        core = ca.substitute(self.l_free, self.xn_sym, self.x_next_T) + ca.dot(lam, self.x_next_T)
        g_x = ca.gradient(core, x)
        if self.ntrig:
            gT = ca.gradient(core, T)
            extra = [ca.SX(0)] * self.nx
            for k, j in enumerate(self.trig_states):
                extra[j] = extra[j] + gT[2 * k] * T[2 * k + 1] - gT[2 * k + 1] * T[2 * k]
            g_x = g_x + ca.vertcat(*extra)
        o = {"cse": True}  # common subexpressions eliminated
        F = {
            "prep": ca.Function(f"{n}_prep", [p], [self.d_expr], o),
            "stage_val": ca.Function(f"{n}_stage_val", [x, u, up_, p, d],
                                     [self.x_next, self.l, self.h_base, self.trig_expr], o),
            "core_adj": ca.Function(f"{n}_core_adj", [x, u, up_, p, d, lam, T],
                                    [g_x, ca.gradient(core, u), ca.gradient(core, up_)], o),
            "term_val": ca.Function(f"{n}_term_val", [x, p, d], [self.V], o),
            "term_adj": ca.Function(f"{n}_term_adj", [x, p, d], [self.V, ca.gradient(self.V, x)], o),
            "fallback": ca.Function(f"{n}_fallback", [x, p, d], [ca.SX(self.fallback)], o),
        }
        for j, c in enumerate(self.constraint_layout):
            mu = ca.SX.sym("mu", c["count"])
            e = ca.dot(mu, c["_expr"])
            if "bbox_offset" in c:
                F[f"cset{j}_val"] = ca.Function(f"{n}_cset{j}_val", [x, u, up_, xn_s, p, d], [c["_expr"]], o)
            if "_measure" in c:
                F[f"cset{j}_viol"] = ca.Function(f"{n}_cset{j}_viol", [x, u, up_, xn_s, p, d], [c["_measure"]], o)
            F[f"cset{j}_adj"] = ca.Function(
                f"{n}_cset{j}_adj", [x, u, up_, xn_s, p, d, mu],
                [ca.gradient(e, x), ca.gradient(e, u), ca.gradient(e, up_), ca.gradient(e, xn_s)], o)
        return F

    def horizon_functions(self) -> Dict[str, ca.Function]:
        """Whole-horizon CasADi functions of (z, p): cost J, constraint vector h and G, the exact
        rate chains as inequalities ("rate") and the violation measures ("measure").

        For oracles (IPOPT) and for building the same problem in other tools.
        """
        z = ca.SX.sym("z", self.nz)
        p = self.p
        F = self.functions()
        d = F["prep"](p)
        xk = p[self.x0_offset:self.x0_offset + self.nx]
        uprev = p[self.uprev_offset:self.uprev_offset + self.nu] if self.uprev_offset >= 0 else ca.SX.zeros(self.nu)
        J = 0
        hs, ms = [], []
        for k in range(self.N):
            uk = z[k * self.nu:(k + 1) * self.nu]
            xn, lk, hb, _ = F["stage_val"](xk, uk, uprev, p, d)
            J = J + lk
            for j, c in enumerate(self.constraint_layout):
                if "bbox_offset" in c:
                    hj = F[f"cset{j}_val"](xk, uk, uprev, xn, p, d)
                else:
                    hj = hb[c["base_offset"]:c["base_offset"] + c["count"]]
                hs.append(hj)
                ms.append(F[f"cset{j}_viol"](xk, uk, uprev, xn, p, d) if f"cset{j}_viol" in F else hj)
            xk, uprev = xn, uk
        J = J + F["term_val"](xk, p, d)
        h = ca.vertcat(*hs) if self.nh else ca.SX(0, 1)
        eq = self.is_eq_stage * self.N
        G = ca.vertcat(*[h[i] if eq[i] else pos(h[i]) for i in range(self.nh)]) if self.nh else ca.SX(0, 1)
        # the exact rate chains as inequalities du - r <= 0, -du - r <= 0 (for hard-constraint oracles)
        rate = []
        for i, (r, _) in sorted(self.rate_chains.items()):
            prev = uprev[i]
            for k in range(self.N):
                du = z[k * self.nu + i] - prev
                rate += [du - r, -du - r]
                prev = z[k * self.nu + i]
        hr = ca.vertcat(*rate) if rate else ca.SX(0, 1)
        m = ca.vertcat(*ms) if self.nh else ca.SX(0, 1)
        return {"J": ca.Function("J", [z, p], [J]), "h": ca.Function("h", [z, p], [h]),
                "G": ca.Function("G", [z, p], [G]), "is_eq": eq,
                "rate": ca.Function("rate", [z, p], [hr]),
                # per entry of h, the violation measure in the constraint's own units (positive exactly
                # where h > 0): the constraints as an oracle states them, measure <= 0
                "measure": ca.Function("measure", [z, p], [m])}
