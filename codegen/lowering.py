"""The second stage of the lowering: :func:`lower` turns a checked problem
(:class:`~codegen.checking.CheckedProblem`) into a :class:`LoweredProblem`: the user's callbacks
evaluated on CasADi symbols, once per distinct stage, the constraint sets laid out
(:class:`LoweredSet`) and the :class:`~codegen.kernels.KernelPlan` of the kernels the generator
emits. Each step is a function of what the steps before it returned; every result is frozen.

The faults only an evaluation shows (a callback that fails or gives the wrong shape, uses a
symbol it may not, calls a function CasADi cannot generate, or needs u_{-1} when none is bound)
raise :class:`~codegen.errors.ProblemError` here; the others :func:`~codegen.checking.check` raised.
"""
from __future__ import annotations

import types
from dataclasses import dataclass
from typing import Callable, Dict, List, Mapping, Optional, Sequence, Tuple

import casadi as ca

from .checking import CheckedProblem, CheckedSet, ProblemLayout
from .errors import ProblemError
from .kernels import KernelFamily, KernelPlan, build_functions, expression_key, plan_families
from .symbols import Params, Stage, _as_column, pos


def _evaluate(fn, stage: Stage, what: str):
    """fn(stage), a user's callback: its own ProblemError as it is, any other failure named."""
    try:
        return fn(stage)
    except ProblemError:
        raise
    except Exception as e:
        raise ProblemError(f"{what}: evaluating the function failed: {e}") from e



#: classes of casadi.Function that generate C (the kernels call them, and their derivatives)
_CODEGEN_CLASSES = {"SXFunction", "MXFunction", "BSplineInterpolant", "LinearInterpolant", "LinearInterpolantJac",
                    "BSpline", "BSplineParametric", "Map", "Switch"}


def _check_calls(what: str, f: ca.Function) -> None:
    """The casadi.Functions a user's callback calls (an interpolant, ...) stay calls in the SX
    graph (an MX Function is expanded into it): each, and everything it calls, must generate C,
    and the ones called directly must have reverse-mode derivatives, else a ProblemError names
    the call and why."""
    def walk(g: ca.Function, top: bool, seen: Dict[str, str]) -> None:
        for name in g.get_function():
            h = g.get_function(name)
            if name in seen:
                continue
            seen[name] = h.class_name()
            if h.class_name() not in _CODEGEN_CLASSES:
                kind = "a Python casadi.Callback" if h.class_name() == "CallbackInternal" else h.class_name()
                raise ProblemError(f"{what}: calls casadi.Function {name!r} ({kind}), which CasADi cannot turn "
                                   f"into C code; write it with CasADi operations (or an interpolant) so "
                                   f"the solver can be generated")
            if top:
                try:
                    h.reverse(1)
                except Exception as e:
                    raise ProblemError(f"{what}: calls casadi.Function {name!r} ({h.class_name()}), which has no "
                                       f"derivatives ({str(e).strip().splitlines()[-1]}); the solver needs the "
                                       f"gradient of every callback") from None
            walk(h, False, seen)
    walk(f, True, {})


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


@dataclass(frozen=True, eq=False)
class Trig:
    """sin and cos of the states the dynamics take them of, as symbols T = (S_j, C_j per state),
    so that the backward kernel takes their values from the forward pass."""

    sym: ca.SX  #: T
    expr: ca.SX  #: (sin x_j, cos x_j) per state j
    states: Tuple[int, ...]  #: the states j, in T's order
    x_next_T: ca.SX  #: x_{k+1} written with T

    @property
    def n(self) -> int:
        return int(self.sym.shape[0])


@dataclass(frozen=True, eq=False)
class SetVariant:
    """One distinct expression of a constraint set (stages that read ``s.k`` may differ)."""

    h: ca.SX  #: the entries, of x_next as a free symbol
    measure: Optional[ca.SX]  #: the violation measure in the constraint's own units, or None


@dataclass(frozen=True)
class BoundingBox:
    """Derived (xmin, xmax, ymin, ymax) at ``offset`` in d: outside it every entry is inactive."""

    offset: int
    position: Tuple[int, int]  #: the state indices of x_{k+1} it bounds


@dataclass(frozen=True)
class SoftPrice:
    """A soft set's price per entry: l1 [h]+ + l2 [h]+^2."""

    l1: Tuple[float, ...]
    l2: Tuple[float, ...]


@dataclass(frozen=True, eq=False)
class LoweredSet:
    """A constraint set's place in h (entries offset .. offset + count - 1 of every stage) and its
    expressions. A set with a bounding box has kernels of its own, called only inside the box;
    the others are computed by the stage kernel, at base_offset in its h_base."""

    label: str
    group: str
    group_index: int
    kind: str  #: "ineq" or "eq"
    offset: int
    count: int
    variants: Tuple[SetVariant, ...]
    of: Tuple[int, ...]  #: per stage: the index of its variant
    box: Optional[BoundingBox]
    soft: Optional[SoftPrice]
    base_offset: Optional[int]  #: None for a set with a bounding box

    @property
    def measured(self) -> bool:
        return self.variants[0].measure is not None

    @property
    def per_stage(self) -> bool:
        return len(self.variants) > 1

    def manifest(self) -> Dict[str, object]:
        """The set as the manifest describes it."""
        d: Dict[str, object] = {"label": self.label, "group": self.group, "kind": self.kind,
                                "offset": self.offset, "count": self.count}
        if self.per_stage:
            d["per_stage"] = True
        if self.measured:
            d["measure"] = True
        if self.box is not None:
            d["bbox_offset"] = self.box.offset
            d["position"] = list(self.box.position)
        if self.soft is not None:
            d["soft"] = {"l1": list(self.soft.l1), "l2": list(self.soft.l2)}
        if self.base_offset is not None:
            d["base_offset"] = self.base_offset
        return d


@dataclass(frozen=True, eq=False)
class Symbols:
    """The symbols the kernels take (by the names of :data:`codegen.kernels.SIGNATURES`), the
    parameters' accessor and the stage input st."""

    by_name: Mapping[str, ca.SX]  #: x, u, u_prev, p, d, st, x_next, trig
    params: Params
    k: ca.SX  #: the stage index as a symbol, st's first entry
    d_expr: ca.SX  #: d as a function of p
    st_gather: Tuple[int, ...]  #: per entry of st after k: the index in p of stage 0's number
    st_stride: Tuple[int, ...]  #: ... and what stage k adds, times k

    def stage(self, k: int, N: int) -> Stage:
        s = self.by_name
        return Stage(s["x"], s["u"], s["u_prev"], s["x_next"], self.params, k=k, k_symbol=self.k, horizon=N)


@dataclass(frozen=True, eq=False, repr=False)
class LoweredProblem(ProblemLayout):
    """A checked problem with its per-stage CasADi expressions and its kernel plan, ready for the
    generator (:meth:`functions`) and for oracles (:meth:`horizon_functions`)."""

    symbols: Mapping[str, ca.SX]  #: the kernels' inputs by name
    k_sym: ca.SX
    d_expr: ca.SX
    st_gather: Tuple[int, ...]
    st_stride: Tuple[int, ...]
    trig: Trig
    x_next: ca.SX  #: x_{k+1} = F(x_k, u_k, p)
    cost_variants: Tuple[ca.SX, ...]  #: the stage cost's distinct expressions (of x_next as a symbol)
    cost_of: Tuple[int, ...]  #: per stage: its cost variant
    V: ca.SX  #: the terminal cost
    fallback: ca.SX  #: the fallback input, of (x, p, d, st)
    constraint_layout: Tuple[LoweredSet, ...]
    h: ca.SX  #: stage 0's entries of h (x_next substituted)
    nh_stage: int
    nh_base: int
    is_eq_stage: Tuple[int, ...]  #: per entry of a stage: 1 equality, 0 inequality
    group_stage: Tuple[int, ...]  #: per entry of a stage: its group
    plan: KernelPlan

    x = property(lambda self: self.symbols["x"])
    u = property(lambda self: self.symbols["u"])
    u_prev = property(lambda self: self.symbols["u_prev"])
    p = property(lambda self: self.symbols["p"])
    d = property(lambda self: self.symbols["d"])
    st = property(lambda self: self.symbols["st"])
    xn_sym = property(lambda self: self.symbols["x_next"])
    nd = property(lambda self: int(self.symbols["d"].shape[0]))
    nst = property(lambda self: int(self.symbols["st"].shape[0]))
    ntrig = property(lambda self: self.trig.n)
    nh = property(lambda self: self.nh_stage * self.N)

    @property
    def base_sets(self) -> Tuple[LoweredSet, ...]:
        """The sets the stage kernel computes (no bounding box), in h_base's order."""
        return tuple(c for c in self.constraint_layout if c.box is None)

    @property
    def kernel_families(self) -> Tuple[KernelFamily, ...]:
        return self.plan.families

    @property
    def stage_classes(self) -> int:
        """How many distinct stages the kernels tell apart (1: one kernel set serves all)."""
        return self.plan.stage_classes

    def kernel_name(self, family: str, k: int) -> str:
        """The name (in :meth:`functions`) of stage k's kernel of a family."""
        return self.plan.kernel_name(family, k)

    def functions(self) -> Dict[str, ca.Function]:
        """The per-stage kernels the generated C calls (:func:`codegen.kernels.build_functions`)."""
        return build_functions(self)

    def horizon_functions(self) -> Dict[str, object]:
        """Whole-horizon CasADi functions of (z, p) (:func:`codegen.horizon.horizon_functions`)."""
        from .horizon import horizon_functions
        return horizon_functions(self)

    def stage_input(self, p, k: int):
        """st of stage k from p (a CasADi or numpy vector): (k, stage k's stage-parameter numbers)."""
        ent = [p[g + k * sd] for g, sd in zip(self.st_gather, self.st_stride)]
        return ca.vertcat(float(k), *ent)

    def pen_expr(self, w: ca.SX, s: ca.SX) -> ca.SX:
        """sum_i w_i pen_i(h_i + s_i) with pen = [v]+^2 (inequality) or v^2 (equality)."""
        terms = []
        for i in range(self.nh_stage):
            v = self.h[i] + s[i]
            v = v if self.is_eq_stage[i] else pos(v)
            terms.append(w[i] * v * v)
        return ca.sum1(ca.vertcat(*terms)) if terms else ca.SX(0.0)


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


def _symbols(c: CheckedProblem) -> Symbols:
    """The state, input, u_{-1}, p, d and x_{k+1} symbols, and the per-stage input
    st = (k, stage k's numbers of every stage parameter block): the stage kernels take it, so
    one kernel serves every stage."""
    psyms = [b.symbol for b in c.blocks]
    k = ca.SX.sym("k")
    stage_syms = dict(c.stage_symbols)
    stage_blocks = [b for b in c.blocks if b.kind == "stage"]
    sy = {"x": ca.SX.sym("x", c.nx), "u": ca.SX.sym("u", c.nu), "u_prev": ca.SX.sym("u_prev", c.nu),
          "p": ca.vertcat(*psyms) if psyms else ca.SX(0, 1),
          "d": ca.vertcat(*[ds for _, ds, _ in c.derived]) if c.derived else ca.SX(0, 1),
          "st": ca.vertcat(k, *stage_syms.values())}
    return Symbols(sy, c.params, k,
                   ca.vertcat(*[de for _, _, de in c.derived]) if c.derived else ca.SX(0, 1),
                   tuple(b.offset + i for b in stage_blocks for i in range(b.item)),
                   tuple(b.item for b in stage_blocks for _ in range(b.item)))


def _integrate(c: CheckedProblem, x: ca.SX, u: ca.SX, params: Params) -> ca.SX:
    """x_{k+1}: the discrete dynamics, or the continuous ones by Euler or RK4 over ts."""
    dyn = c.dynamics
    if dyn.kind == "discrete":
        return _as_column(dyn.f(x, u, params), "discrete dynamics F(x, u, p)", c.nx)

    def fc(xx):
        return _as_column(dyn.f(xx, u, params), "continuous dynamics f(x, u, p)", c.nx)
    h = c.ts / dyn.substeps
    xn = x
    fc(x)  # shape check at x
    for _ in range(dyn.substeps):
        if dyn.integrator == "euler":
            xn = xn + h * fc(xn)
        else:
            k1 = fc(xn)
            k2 = fc(xn + h / 2 * k1)
            k3 = fc(xn + h / 2 * k2)
            k4 = fc(xn + h * k3)
            xn = xn + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return xn


def _dynamics(c: CheckedProblem, sy: Symbols) -> Tuple[Trig, ca.SX]:
    """x_{k+1} with sin and cos of the states handed over as symbols T (:class:`Trig`), and
    x_{k+1} itself (T substituted)."""
    x = sy.by_name["x"]
    trig = _StateTrig(x)
    try:
        trig.__enter__()
        xn = _integrate(c, x, sy.by_name["u"], sy.params)
    except ProblemError:
        raise
    except Exception as e:  # CasADi shape errors and the like
        raise ProblemError(f"dynamics: evaluating the function failed: {e}") from e
    finally:
        trig.__exit__()
    T, expr = trig.symbols()
    x_next = ca.substitute(xn, T, expr) if T.shape[0] else xn
    return Trig(T, expr, tuple(trig.states()), xn), x_next


def _per_stage(at: Callable, first, reads: bool, N: int, key: Callable) -> Tuple[list, Tuple[int, ...]]:
    """A stage callback's distinct expressions over k = 0 .. N-1 and each stage's index in them.

    A callback that never read ``s.k`` gives the same expression at every stage (one kernel);
    one that did is evaluated at every stage, and stages whose expressions are the same
    share a kernel.
    """
    if not reads or N == 1:
        return [first], (0,) * N
    variants, keys, of = [first], [key(first)], [0]
    for k in range(1, N):
        e, _ = at(k)
        ke = key(e)
        if ke in keys:
            of.append(keys.index(ke))
        else:
            keys.append(ke)
            variants.append(e)
            of.append(len(variants) - 1)
    return variants, tuple(of)


def _costs(c: CheckedProblem, sy: Symbols, key: Callable, guess: Sequence[float]
           ) -> Tuple[List[ca.SX], Tuple[int, ...], ca.SX, ca.SX]:
    """The stage cost's variants and each stage's, the terminal cost V(x_N) and the fallback
    input (the initial guess when none is given)."""
    def cost_at(k: int):
        s = sy.stage(k, c.N)
        return _scalar(_evaluate(c.stage_cost, s, "stage_cost"), "stage_cost"), s.k_read

    l0, reads = cost_at(0)
    variants, of = _per_stage(cost_at, l0, reads, c.N, key)
    x, params = sy.by_name["x"], sy.params
    V = ca.SX(0.0)
    if c.terminal_cost is not None:
        try:
            V = c.terminal_cost(x, params)
        except Exception as e:
            raise ProblemError(f"terminal_cost: evaluating the function failed: {e}") from e
        V = _scalar(V, "terminal_cost")
    if c.fallback is not None:
        try:
            fb = c.fallback(x, params)
        except Exception as e:
            raise ProblemError(f"fallback_input: evaluating the function failed: {e}") from e
        fallback = _as_column(fb, "fallback_input", c.nu)
    else:
        fallback = ca.DM(list(guess))
    return variants, of, V, fallback


def _soft_price(soft, n: int) -> SoftPrice:
    """l1 and l2 of a soft set, one per entry (a number stands for every entry)."""
    out = {}
    for name, v in zip(("l1", "l2"), soft):
        vals = [float(x) for x in v] if isinstance(v, (list, tuple)) else [float(v)] * n
        if len(vals) != n:
            raise ProblemError(f"soft_constraints: {name} has {len(vals)} numbers but the function gives {n} "
                               f"entries")
        out[name] = tuple(vals)
    if any(a == 0.0 and b == 0.0 for a, b in zip(out["l1"], out["l2"])):
        raise ProblemError("soft_constraints: an entry has l1 = l2 = 0 (a constraint at no price); give l1 > 0 "
                           "or l2 > 0")
    return SoftPrice(out["l1"], out["l2"])


def _set_variants(c: CheckedProblem, cs: CheckedSet, sy: Symbols, key: Callable
                  ) -> Tuple[List[SetVariant], Tuple[int, ...]]:
    """A constraint set's distinct expressions (entries and violation measure) and each stage's;
    every stage gives the same number of entries."""
    decl = cs.decl

    def set_at(k: int):
        s = sy.stage(k, c.N)
        e = _as_column(_evaluate(decl.build, s, decl.label), decl.label)
        m = None
        if decl.measure is not None:
            m = _as_column(_evaluate(decl.measure, s, f"{decl.label} (violation measure)"),
                           f"{decl.label} (violation measure)", int(e.shape[0]))
        return (e, m), s.k_read

    (e, m), reads = set_at(0)
    variants, of = _per_stage(set_at, (e, m), reads, c.N, key)
    for kk, (ev, _) in enumerate(variants):
        if ev.shape[0] != e.shape[0]:
            k_bad = of.index(kk)
            raise ProblemError(f"{decl.label}: stage {k_bad} gives {ev.shape[0]} entries, stage 0 gives "
                               f"{e.shape[0]}; a constraint set has the same entries at every stage "
                               f"(give an inactive value, e.g. -1 for an inequality, where it does not "
                               f"apply, or use terminal_constraints for x_N)")
    return [SetVariant(ev, mv) for ev, mv in variants], of


def _constraint_sets(c: CheckedProblem, sy: Symbols, key: Callable) -> Tuple[LoweredSet, ...]:
    """The constraint sets laid out in h, in the order declared: offsets in h, and in h_base for
    the sets the stage kernel computes (those without a bounding box)."""
    out: List[LoweredSet] = []
    offset = base = 0
    for cs in c.constraints:
        variants, of = _set_variants(c, cs, sy, key)
        n = int(variants[0].h.shape[0])
        decl = cs.decl
        soft = _soft_price(decl.soft, n) if decl.soft is not None else None
        box = BoundingBox(cs.bbox_offset, tuple(decl.position)) if cs.bbox_offset is not None else None
        out.append(LoweredSet(decl.label, decl.group, cs.group, decl.kind, offset, n, tuple(variants), of,
                              box, soft, base if box is None else None))
        offset += n
        if box is None:
            base += n
    return tuple(out)


def _check_symbols(c: CheckedProblem, sy: Symbols, x_next: ca.SX, costs: Sequence[ca.SX], V: ca.SX,
                   fallback, sets: Sequence[LoweredSet]) -> None:
    """Each function depends on the state, input, u_{-1} and parameter blocks alone, calls only
    functions that generate C, and uses u_{-1} only when a block is bound to it."""
    s = sy.by_name
    xn_s = s["x_next"]
    allowed = set(ca.symvar(ca.vertcat(s["x"], s["u"], s["u_prev"], s["p"], s["d"], s["st"])))
    every_h = [v.h for cset in sets for v in cset.variants]
    h_all = ca.substitute(ca.vertcat(*every_h), xn_s, x_next) if every_h else ca.SX(0, 1)
    l_all = ca.substitute(ca.vertcat(*costs), xn_s, x_next)
    for what, e in (("stage_cost", l_all), ("terminal_cost", V), ("constraints", h_all),
                    ("dynamics", x_next), ("fallback_input", ca.SX(fallback))):
        extra = [str(v) for v in ca.symvar(e) if v not in allowed] if e.numel() else []
        if extra:
            raise ProblemError(f"{what}: depends on symbols that are not the state, input or a "
                               f"parameter block: {', '.join(extra)}")
    # the dynamics first: the costs and constraints of x_next contain them
    for what, e in (("dynamics", x_next), ("stage_cost", l_all), ("terminal_cost", V), ("constraints", h_all),
                    ("fallback_input", ca.SX(fallback))):
        if e.numel() and not e.is_constant():
            _check_calls(what, ca.Function("calls", [ca.vertcat(*ca.symvar(e))], [e]))
    if c.uprev_offset < 0:
        uses = [what for what, e in (("stage_cost", l_all), ("constraints", h_all))
                if e.numel() and ca.depends_on(e, s["u_prev"])]
        if c.rate_chains:
            uses.append("rate_limit")
        if uses:
            raise ProblemError(f"previous_input: {' and '.join(uses)} use u_prev, so u_(-1) is needed; "
                               f"bind a parameter block of size {c.nu} with previous_input(name)")


def lower(c: CheckedProblem) -> LoweredProblem:
    """The checked problem's callbacks evaluated, its constraint sets laid out and its kernels
    planned; raises :class:`~codegen.errors.ProblemError` for a fault only an evaluation shows."""
    sy = _symbols(c)
    trig, x_next = _dynamics(c, sy)
    # costs and constraints are built on a free symbol for x_{k+1}, so their reverse-mode
    # products need no second pass through the dynamics
    names = dict(sy.by_name, x_next=ca.SX.sym("x_next", c.nx), trig=trig.sym)
    sy = Symbols(types.MappingProxyType(names), sy.params, sy.k, sy.d_expr, sy.st_gather, sy.st_stride)

    def key(e) -> str:
        return expression_key(names, e)

    costs, cost_of, V, fallback = _costs(c, sy, key, c.initial_guess)
    sets = _constraint_sets(c, sy, key)
    _check_symbols(c, sy, x_next, costs, V, fallback, sets)
    hs = [cs.variants[0].h for cs in sets]
    kinds = tuple(1 if cs.kind == "eq" else 0 for cs in sets for _ in range(cs.count))
    groups = tuple(cs.group_index for cs in sets for _ in range(cs.count))
    base = [cs for cs in sets if cs.box is None]
    return LoweredProblem(
        **c.layout_fields(), symbols=sy.by_name, k_sym=sy.k, d_expr=sy.d_expr, st_gather=sy.st_gather,
        st_stride=sy.st_stride, trig=trig, x_next=x_next, cost_variants=tuple(costs), cost_of=cost_of,
        V=V, fallback=fallback, constraint_layout=sets,
        h=ca.substitute(ca.vertcat(*hs), names["x_next"], x_next) if hs else ca.SX(0, 1),
        nh_stage=len(kinds), nh_base=sum(cs.count for cs in base), is_eq_stage=kinds, group_stage=groups,
        plan=plan_families(c.N, len(costs), cost_of, sets, base))
