"""Lowering: a checked problem and its per-stage CasADi functions (what the generator emits)."""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Dict, List, Optional, Tuple

import casadi as ca

from .errors import ProblemError
from .symbols import _NAME_RE, Params, Stage, _as_column, pos

if TYPE_CHECKING:
    from .problem import Problem


def _evaluate(fn, stage: Stage, what: str):
    """fn(stage), a user's callback: its own ProblemError as it is, any other failure named."""
    try:
        return fn(stage)
    except ProblemError:
        raise
    except Exception as e:
        raise ProblemError(f"{what}: evaluating the function failed: {e}") from e


def _with_box(st_, idx: List[int], lower: List[float], upper: List[float]):
    """The set a non-box input set is projected onto, with the input bounds of its inputs: the
    set alone when those bounds are infinite or hold the set strictly inside, the exact
    :class:`~codegen.sets.BoxIntersection` for a ball or halfspace, else a ProblemError."""
    from .sets import Ball2, BoxIntersection, Halfspace
    lo, up = [lower[i] for i in idx], [upper[i] for i in idx]
    if not any(math.isfinite(v) for v in lo + up):
        return st_
    if isinstance(st_, Ball2):
        c = st_._c(len(idx))
        if all(ci - st_.radius > a and ci + st_.radius < b for ci, a, b in zip(c, lo, up)):
            return st_  # inside the box: its projection lies in the box
    if isinstance(st_, (Ball2, Halfspace)):
        try:
            return BoxIntersection(st_, lo, up)
        except ProblemError as e:
            raise ProblemError(f"input_set: {e} (input_bounds of inputs {idx})") from None
    bounded = [i for i in idx if math.isfinite(lower[i]) or math.isfinite(upper[i])]
    raise ProblemError(f"input_set: {st_!r} on inputs {idx} and finite input_bounds on input(s) {bounded}: the "
                       f"projection onto a {st_.name} intersected with a box has no exact form (only a Ball2 or "
                       f"a Halfspace with a box has); give -inf / inf bounds for those inputs, or write the "
                       f"bounds as inequality_constraints")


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


class FinalProblem:
    """A checked problem with its per-stage CasADi functions, ready for the generator."""

    def __init__(self, prob: "Problem"):
        self.src = prob
        P = prob
        if P._dyn is None:
            raise ProblemError("dynamics: missing; call continuous_dynamics(...) or discrete_dynamics(...)")
        if P._stage_cost is None:
            raise ProblemError("stage_cost: missing; call stage_cost(fn) with a scalar stage cost")
        if (P._lower is None or P._upper is None) and not P._input_sets:
            raise ProblemError("input_bounds: missing; call input_bounds(lower, upper) with nu numbers each "
                               "(-inf / inf for none), or input_set(...)")
        if P._lower is None or P._upper is None:
            lower0, upper0 = [-math.inf] * P.nu, [math.inf] * P.nu
        else:
            lower0, upper0 = list(P._lower), list(P._upper)
        if len(lower0) != P.nu or len(upper0) != P.nu:
            raise ProblemError(f"input_bounds: expected {P.nu} numbers each, got {len(lower0)} and {len(upper0)}")
        for i, (lo, up) in enumerate(zip(lower0, upper0)):
            if math.isnan(lo) or math.isnan(up) or lo > up or lo == math.inf or up == -math.inf:
                raise ProblemError(f"input_bounds: entry {i} needs lower <= upper, got [{lo}, {up}]")
        if P._x0_block is None and P.nx > 0:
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
        self.blocks = sorted(P.blocks.values(), key=lambda b: b.offset)
        self.settings = P.settings_obj
        self.x0_offset = P.blocks[P._x0_block].offset if P._x0_block else 0
        self.uprev_offset = P.blocks[P._uprev_block].offset if P._uprev_block else -1
        # input sets: a box set is intersected with the bounds; the others are projected onto
        #: per set projected at run time: {"inputs": [...], "set": the sized set}
        self.input_sets: List[Dict] = []
        owner: Dict[int, str] = {}
        # the box sets first: every box narrows the bounds, whatever the order of the calls
        for idx, st_ in P._input_sets:
            if st_.is_box():
                blo, bup = st_.box(len(idx))
                for i, a, b in zip(idx, blo, bup):
                    lower0[i], upper0[i] = max(lower0[i], a), min(upper0[i], b)
                    if lower0[i] > upper0[i]:
                        raise ProblemError(f"input_set: {st_!r} and input_bounds leave input {i} no value "
                                           f"(the intersection is empty)")
        for idx, st_ in P._input_sets:
            if st_.is_box():
                continue
            for i in idx:
                if i in owner:
                    raise ProblemError(f"input_set: input {i} is in two sets ({owner[i]} and {st_!r}); the "
                                       f"projection onto their intersection would not be exact")
                owner[i] = repr(st_)
            self.input_sets.append({"inputs": list(idx), "set": _with_box(st_, idx, lower0, upper0)})
        lo = [max(v, -1e300) for v in lower0]
        up = [min(v, 1e300) for v in upper0]
        self.lower, self.upper = lo, up
        if P._initial_guess is not None:
            g = P._initial_guess
        else:
            g = [min(max(0.0, l), u) for l, u in zip(lo, up)]
        g = [min(max(v, l), u) for v, l, u in zip(g, lo, up)]
        for c in self.input_sets:
            import numpy as _np
            v = c["set"].project(_np.array([g[i] for i in c["inputs"]], dtype=float))
            for i, vi in zip(c["inputs"], v):
                g[i] = float(vi)
        self.initial_guess = g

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
        # the per-stage input st = (k, stage k's numbers of every stage parameter block): the
        # stage kernels take it, so one kernel serves every stage
        self.k_sym = ca.SX.sym("k")
        self.stage_blocks = [b for b in self.blocks if b.kind == "stage"]
        stage_syms = {b.name: P._stage_symbol(b) for b in self.stage_blocks}
        self.st = ca.vertcat(self.k_sym, *stage_syms.values())
        self.nst = int(self.st.shape[0])
        #: per entry of st after k: the index in p of stage 0's number (stage k adds k * item)
        self.st_gather = [b.offset + i for b in self.stage_blocks for i in range(b.item)]
        self.st_stride = [b.item for b in self.stage_blocks for _ in range(b.item)]
        params = Params(P.blocks, stage_syms)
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
        self._kernel_inputs = [x, u, up_, xn_s, p, self.d, self.st]

        def stage(k: int) -> Stage:
            return Stage(x, u, up_, xn_s, params, k=k, k_symbol=self.k_sym, horizon=P.N)

        # cost
        def cost_at(k: int):
            s = stage(k)
            return self._scalar(_evaluate(P._stage_cost, s, "stage_cost"), "stage_cost"), s.k_read

        l0, reads = cost_at(0)
        #: per stage callback: its distinct expressions ("variants") and each stage's variant
        self.cost_variants, self.cost_of = self._per_stage(cost_at, l0, reads, "stage_cost")
        l = self.cost_variants[0]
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
        kinds, groups, self.constraint_layout = [], [], []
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

            def set_at(k: int, cs=cs):
                s = stage(k)
                e = _as_column(_evaluate(cs.build, s, cs.label), cs.label)
                m = None
                if cs.measure is not None:
                    m = _as_column(_evaluate(cs.measure, s, f"{cs.label} (violation measure)"),
                                   f"{cs.label} (violation measure)", int(e.shape[0]))
                return (e, m), s.k_read

            (e, m), reads = set_at(0)
            variants, of = self._per_stage(set_at, (e, m), reads, cs.label)
            for kk, (ev, _) in enumerate(variants):
                if ev.shape[0] != e.shape[0]:
                    k_bad = of.index(kk)
                    raise ProblemError(f"{cs.label}: stage {k_bad} gives {ev.shape[0]} entries, stage 0 gives "
                                       f"{e.shape[0]}; a constraint set has the same entries at every stage "
                                       f"(give an inactive value, e.g. -1 for an inequality, where it does not "
                                       f"apply, or use terminal_constraints for x_N)")
            if cs.group not in self.group_names:
                self.group_names.append(cs.group)
            gi = self.group_names.index(cs.group)
            c = {"label": cs.label, "group": cs.group, "kind": cs.kind,
                 "offset": len(kinds), "count": int(e.shape[0]),
                 "_expr": e, "_variants": variants, "_of": of}
            if len(variants) > 1:
                c["per_stage"] = True
            if m is not None:
                c["_measure"] = m
                c["measure"] = True
            if cs.bbox is not None:
                c["bbox_offset"] = self._derived_offset(cs.bbox)
                c["position"] = list(cs.position)
            if cs.soft is not None:
                c["soft"] = self._soft_weights(cs.soft, int(e.shape[0]))
            self.constraint_layout.append(c)
            kinds += [1 if cs.kind == "eq" else 0] * e.shape[0]
            groups += [gi] * e.shape[0]
        for gname in self.group_names:
            kinds_of = {"soft" in c for c in self.constraint_layout if c["group"] == gname}
            if len(kinds_of) > 1:
                raise ProblemError(f"soft_constraints: group {gname!r} holds soft and hard constraints; a soft "
                                   f"group is met by its own rule, so give the soft ones a group of their own")
        for i in self.rate_chains:
            if i in owner:
                raise ProblemError(f"input_set: input {i} is in {owner[i]} and has an exact rate limit "
                                   f"(rate_limits='projected'); the projection onto both would not be exact "
                                   f"(use rate_limits='penalty')")
        hs = [c["_expr"] for c in self.constraint_layout]
        self.h = ca.substitute(ca.vertcat(*hs), xn_s, xn) if hs else ca.SX(0, 1)
        # sets without a bounding box are computed by the stage kernel; the others by
        # their own kernels, only where x_{k+1} is inside the box
        base = [c for c in self.constraint_layout if "bbox_offset" not in c]
        off = 0
        for c in base:
            c["base_offset"] = off
            off += c["count"]
        self.nh_base = off
        self._base = base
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
        # the kernels of each stage: per family, its distinct kernels and each stage's kernel
        self._families()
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
        allowed = set(ca.symvar(ca.vertcat(x, u, up_, p, self.d, self.st)))
        every_h = [ev for c in self.constraint_layout for ev, _ in c["_variants"]]
        h_all = ca.substitute(ca.vertcat(*every_h), xn_s, xn) if every_h else ca.SX(0, 1)
        l_all = ca.substitute(ca.vertcat(*self.cost_variants), xn_s, xn)
        for what, e in (("stage_cost", l_all), ("terminal_cost", V), ("constraints", h_all),
                        ("dynamics", xn), ("fallback_input", ca.SX(self.fallback))):
            extra = [str(s) for s in ca.symvar(e) if s not in allowed] if e.numel() else []
            if extra:
                raise ProblemError(f"{what}: depends on symbols that are not the state, input or a "
                                   f"parameter block: {', '.join(extra)}")

        # the dynamics first: the costs and constraints of x_next contain them
        for what, e in (("dynamics", xn), ("stage_cost", l_all), ("terminal_cost", V), ("constraints", h_all),
                        ("fallback_input", ca.SX(self.fallback))):
            if e.numel() and not e.is_constant():
                _check_calls(what, ca.Function("calls", [ca.vertcat(*ca.symvar(e))], [e]))
        if self.uprev_offset < 0:
            uses = [what for what, e in (("stage_cost", l_all), ("constraints", h_all))
                    if e.numel() and ca.depends_on(e, up_)]
            if self.rate_chains:
                uses.append("rate_limit")
            if uses:
                raise ProblemError(f"previous_input: {' and '.join(uses)} use u_prev, so u_(-1) is needed; "
                                   f"bind a parameter block of size {P.nu} with previous_input(name)")

    def _per_stage(self, at, first, reads: bool, what: str):
        """A stage callback's distinct expressions over k = 0 .. N-1 and each stage's index in them.

        A callback that never read ``s.k`` gives the same expression at every stage (one kernel);
        one that did is evaluated at every stage, and stages whose expressions are the same
        share a kernel.
        """
        if not reads or self.N == 1:
            return [first], [0] * self.N
        variants, keys, of = [first], [self._key(first)], [0]
        for k in range(1, self.N):
            e, _ = at(k)
            key = self._key(e)
            if key in keys:
                of.append(keys.index(key))
            else:
                keys.append(key)
                variants.append(e)
                of.append(len(variants) - 1)
        return variants, of

    def _key(self, e) -> str:
        """A text that is equal for structurally equal expressions (same symbols, same graph)."""
        outs = [v for v in (e if isinstance(e, tuple) else (e,)) if v is not None]
        return ca.Function("key", self._kernel_inputs, outs).serialize()

    def _families(self) -> None:
        """Per kernel family ("stage_val", "core_adj", "cset<j>_val" ...): its distinct kernels
        (variants) and each stage's variant, from the callbacks' variants."""
        N = self.N
        fam: Dict[str, Tuple[List, List[int]]] = {}
        # stage_val: the cost and the sets without a bounding box
        combos: List[Tuple[int, ...]] = []
        of = []
        for k in range(N):
            key = (self.cost_of[k],) + tuple(c["_of"][k] for c in self._base)
            if key not in combos:
                combos.append(key)
            of.append(combos.index(key))
        fam["stage_val"] = (combos, of)
        fam["core_adj"] = (list(range(len(self.cost_variants))), list(self.cost_of))
        for j, c in enumerate(self.constraint_layout):
            nv = len(c["_variants"])
            if "bbox_offset" in c:
                fam[f"cset{j}_val"] = (list(range(nv)), list(c["_of"]))
            if "_measure" in c:
                fam[f"cset{j}_viol"] = (list(range(nv)), list(c["_of"]))
            fam[f"cset{j}_adj"] = (list(range(nv)), list(c["_of"]))
        self.kernel_families = fam

    def kernel_name(self, family: str, k: int) -> str:
        """The name (in :meth:`functions`) of stage k's kernel of a family."""
        variants, of = self.kernel_families[family]
        return family if len(variants) == 1 else f"{family}_v{of[k]}"

    @property
    def stage_classes(self) -> int:
        """How many distinct stages the kernels tell apart (1: one kernel set serves all)."""
        return len(self.kernel_families["stage_val"][0])

    @staticmethod
    def _soft_weights(soft, n: int) -> Dict[str, List[float]]:
        """l1 and l2 of a soft set, one per entry (a number stands for every entry)."""
        out = {}
        for name, v in zip(("l1", "l2"), soft):
            vals = [float(x) for x in v] if isinstance(v, (list, tuple)) else [float(v)] * n
            if len(vals) != n:
                raise ProblemError(f"soft_constraints: {name} has {len(vals)} numbers but the function gives {n} "
                                   f"entries")
            out[name] = vals
        if any(a == 0.0 and b == 0.0 for a, b in zip(out["l1"], out["l2"])):
            raise ProblemError("soft_constraints: an entry has l1 = l2 = 0 (a constraint at no price); give l1 > 0 "
                               "or l2 > 0")
        return out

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

        Every stage kernel takes st = (k, stage k's numbers of the stage parameter blocks), and
        every one begins (x, u, u_prev, p, d, st): the glue sets p and d once per pass.

        - ``prep(p) -> d``: parameter-only quantities, once per solve;
        - ``stage_val(x, u, u_prev, p, d, st) -> (x_next, l, h_base, T)``: the forward pass, with
          the entries of the constraint sets that have no bounding box;
        - ``cset<j>_val(x, u, u_prev, p, d, st, x_next) -> h_j``: a set with a bounding box
          (an obstacle), called only where x_{k+1} is inside the box: outside it every
          entry is inactive, so G and the gradient are exactly those of h_j = 0;
        - ``core_adj(x, u, u_prev, p, d, st, lam, T) -> (g_x, g_u, g_up)``: gradient of
          l + lam' F(x, u) (cost and dynamics, no constraints);
        - ``cset<j>_adj(x, u, u_prev, p, d, st, x_next, mu) -> (g_x, g_u, g_up, g_xn)``:
          gradient of mu' h_j for constraint set j, called only for stages where
          some entry of the set is active (mu != 0): an inactive inequality adds
          exactly nothing to the gradient;
        - ``term_val``, ``term_adj``, ``fallback`` (x, p, d, st).

        A family whose callbacks differ between stages (they read ``s.k``) has one kernel per
        distinct stage, named ``<family>_v<m>`` (:meth:`kernel_name`).
        """
        n = self.name
        x, u, up_, p, d, xn_s, st = self.x, self.u, self.u_prev, self.p, self.d, self.xn_sym, self.st
        lam = ca.SX.sym("lam", self.nx)
        T = self.trig_sym
        o = {"cse": True}  # common subexpressions eliminated
        F: Dict[str, ca.Function] = {
            "prep": ca.Function(f"{n}_prep", [p], [self.d_expr], o),
            "term_val": ca.Function(f"{n}_term_val", [x, p, d, st], [self.V], o),
            "term_adj": ca.Function(f"{n}_term_adj", [x, p, d, st], [self.V, ca.gradient(self.V, x)], o),
            "fallback": ca.Function(f"{n}_fallback", [x, p, d, st], [ca.SX(self.fallback)], o),
        }

        def named(family: str, m: int) -> str:
            return family if len(self.kernel_families[family][0]) == 1 else f"{family}_v{m}"

        for m, combo in enumerate(self.kernel_families["stage_val"][0]):
            l = self.cost_variants[combo[0]]
            hb = [c["_variants"][combo[1 + i]][0] for i, c in enumerate(self._base)]
            hb = ca.substitute(ca.vertcat(*hb), xn_s, self.x_next) if hb else ca.SX(0, 1)
            nm = named("stage_val", m)
            F[nm] = ca.Function(f"{n}_{nm}", [x, u, up_, p, d, st],
                                [self.x_next, ca.substitute(l, xn_s, self.x_next), hb, self.trig_expr], o)
        for m, l in enumerate(self.cost_variants):
            # l + lam' F with sin/cos of the states as inputs T; d/dx_j adds the chain
            # rule through T: dS_j/dx_j = C_j, dC_j/dx_j = -S_j
            core = ca.substitute(l, xn_s, self.x_next_T) + ca.dot(lam, self.x_next_T)
            g_x = ca.gradient(core, x)
            if self.ntrig:
                gT = ca.gradient(core, T)
                extra = [ca.SX(0)] * self.nx
                for kk, j in enumerate(self.trig_states):
                    extra[j] = extra[j] + gT[2 * kk] * T[2 * kk + 1] - gT[2 * kk + 1] * T[2 * kk]
                g_x = g_x + ca.vertcat(*extra)
            nm = named("core_adj", m)
            F[nm] = ca.Function(f"{n}_{nm}", [x, u, up_, p, d, st, lam, T],
                                [g_x, ca.gradient(core, u), ca.gradient(core, up_)], o)
        for j, c in enumerate(self.constraint_layout):
            mu = ca.SX.sym("mu", c["count"])
            for m, (ev, mv) in enumerate(c["_variants"]):
                e = ca.dot(mu, ev)
                if "bbox_offset" in c:
                    nm = named(f"cset{j}_val", m)
                    F[nm] = ca.Function(f"{n}_{nm}", [x, u, up_, p, d, st, xn_s], [ev], o)
                if "_measure" in c:
                    nm = named(f"cset{j}_viol", m)
                    F[nm] = ca.Function(f"{n}_{nm}", [x, u, up_, p, d, st, xn_s], [mv], o)
                nm = named(f"cset{j}_adj", m)
                F[nm] = ca.Function(
                    f"{n}_{nm}", [x, u, up_, p, d, st, xn_s, mu],
                    [ca.gradient(e, x), ca.gradient(e, u), ca.gradient(e, up_), ca.gradient(e, xn_s)], o)
        return F

    def stage_input(self, p, k: int):
        """st of stage k from p (a CasADi or numpy vector): (k, stage k's stage-parameter numbers)."""
        ent = [p[g + k * sd] for g, sd in zip(self.st_gather, self.st_stride)]
        return ca.vertcat(float(k), *ent)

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
        K = self.kernel_name
        for k in range(self.N):
            uk = z[k * self.nu:(k + 1) * self.nu]
            st = self.stage_input(p, k)
            xn, lk, hb, _ = F[K("stage_val", k)](xk, uk, uprev, p, d, st)
            J = J + lk
            for j, c in enumerate(self.constraint_layout):
                if "bbox_offset" in c:
                    hj = F[K(f"cset{j}_val", k)](xk, uk, uprev, p, d, st, xn)
                else:
                    hj = hb[c["base_offset"]:c["base_offset"] + c["count"]]
                hs.append(hj)
                ms.append(F[K(f"cset{j}_viol", k)](xk, uk, uprev, p, d, st, xn) if "_measure" in c else hj)
            xk, uprev = xn, uk
        J = J + F["term_val"](xk, p, d, self.stage_input(p, self.N - 1))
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
        # the input sets as smooth inequalities g(u_k) <= 0 (for hard-constraint oracles)
        sg = []
        for c in self.input_sets:
            for k in range(self.N):
                sg.append(c["set"].constraints(ca.vertcat(*[z[k * self.nu + i] for i in c["inputs"]])))
        hsets = ca.vertcat(*sg) if sg else ca.SX(0, 1)
        return {"J": ca.Function("J", [z, p], [J]), "h": ca.Function("h", [z, p], [h]),
                "G": ca.Function("G", [z, p], [G]), "is_eq": eq,
                "rate": ca.Function("rate", [z, p], [hr]),
                "sets": ca.Function("sets", [z, p], [hsets]),
                # per entry of h, the violation measure in the constraint's own units (positive exactly
                # where h > 0): the constraints as an oracle states them, measure <= 0
                "measure": ca.Function("measure", [z, p], [m])}
