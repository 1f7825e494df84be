"""The kernel plan: which CasADi kernels a lowered problem has, and in what order they take
their arguments and give their results.

The order is declared once, in :data:`SIGNATURES`: :func:`build_functions` builds every
``casadi.Function`` with its inputs in that order, :func:`expression_key` hashes the stage
callbacks' expressions over the same symbols, and the generator emits from it the C enum
(``ARG_STAGE_VAL_P``, ``RES_CSET_ADJ_G_X`` ...) the glue indexes its argument and result
arrays with (:meth:`KernelPlan.c_slots`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Dict, List, Mapping, Sequence, Tuple

import casadi as ca

if TYPE_CHECKING:
    from .lowering import LoweredProblem

#: the inputs every stage kernel begins with: the glue sets p and d once per pass
STAGE_INPUTS: Tuple[str, ...] = ("x", "u", "u_prev", "p", "d", "st")
#: the inputs of the kernels of x_N (the terminal cost) and of the fallback input
TERMINAL_INPUTS: Tuple[str, ...] = ("x", "p", "d", "st")
#: the symbols a stage callback's expressions may use, in the order they are hashed in
KEY_INPUTS: Tuple[str, ...] = STAGE_INPUTS + ("x_next",)


@dataclass(frozen=True)
class Signature:
    """The named inputs and outputs of one kind of kernel, in the order the kernel takes them."""

    inputs: Tuple[str, ...]
    outputs: Tuple[str, ...]

    def arg(self, name: str) -> int:
        """The index of input ``name``."""
        return self.inputs.index(name)

    def res(self, name: str) -> int:
        """The index of output ``name``."""
        return self.outputs.index(name)


#: every kind of kernel: its arguments and results, in order (the one home of that order)
SIGNATURES: Dict[str, Signature] = {
    "prep": Signature(("p",), ("d",)),
    "stage_val": Signature(STAGE_INPUTS, ("x_next", "l", "h_base", "trig")),
    "core_adj": Signature(STAGE_INPUTS + ("lam", "trig"), ("g_x", "g_u", "g_u_prev")),
    "cset_val": Signature(STAGE_INPUTS + ("x_next",), ("h",)),
    "cset_viol": Signature(STAGE_INPUTS + ("x_next",), ("measure",)),
    "cset_adj": Signature(STAGE_INPUTS + ("x_next", "mu"), ("g_x", "g_u", "g_u_prev", "g_x_next")),
    "term_val": Signature(TERMINAL_INPUTS, ("V",)),
    "term_adj": Signature(TERMINAL_INPUTS, ("V", "g_x")),
    "fallback": Signature(TERMINAL_INPUTS, ("u",)),
    # the Gauss-Newton direction's (codegen/directions.py), in v = (x, u, u_prev, x_next)
    "gn_dyn": Signature(STAGE_INPUTS, ("x_next", "A", "B")),
    "gn_cost": Signature(STAGE_INPUTS + ("x_next",), ("g", "H")),
    "gn_cset": Signature(STAGE_INPUTS + ("x_next",), ("J",)),
    "gn_cset_hess": Signature(STAGE_INPUTS + ("x_next", "mu"), ("H",)),
    "gn_term": Signature(TERMINAL_INPUTS, ("g", "H")),
}
#: the kinds whose kernels run once per stage (one kernel per distinct stage)
STAGE_KINDS = ("stage_val", "core_adj", "cset_val", "cset_viol", "cset_adj", "gn_dyn", "gn_cost", "gn_cset",
               "gn_cset_hess")
assert all(SIGNATURES[k].inputs[:len(STAGE_INPUTS)] == STAGE_INPUTS for k in STAGE_KINDS)
# the glue sets x_next once per stage for every kernel that takes it after the prefix
assert len({SIGNATURES[k].arg("x_next") for k in STAGE_KINDS if "x_next" in SIGNATURES[k].inputs}) == 1


@dataclass(frozen=True)
class KernelFamily:
    """The kernels of one family ("stage_val", "core_adj", "cset3_adj" ...): its distinct kernels
    (variants, each named by what it is built from) and each stage's variant."""

    name: str
    kind: str  #: the key of its :data:`SIGNATURES` entry
    variants: Tuple[Tuple[int, ...], ...]  #: stage_val: (cost variant, base sets' variants...); else (m,)
    of: Tuple[int, ...]  #: per stage k: the index of its variant

    @property
    def signature(self) -> Signature:
        return SIGNATURES[self.kind]

    def kernel(self, k: int) -> str:
        """The name (in :func:`build_functions`) of stage k's kernel."""
        return self.kernel_of_variant(self.of[k])

    def kernel_of_variant(self, m: int) -> str:
        return self.name if len(self.variants) == 1 else f"{self.name}_v{m}"


@dataclass(frozen=True)
class KernelPlan:
    """The stage kernel families of a lowered problem, in the order they are generated."""

    families: Tuple[KernelFamily, ...]

    def family(self, name: str) -> KernelFamily:
        for f in self.families:
            if f.name == name:
                return f
        raise KeyError(name)

    def has(self, name: str) -> bool:
        return any(f.name == name for f in self.families)

    def kernel_name(self, family: str, k: int) -> str:
        """The name of stage k's kernel of a family."""
        return self.family(family).kernel(k)

    @property
    def stage_classes(self) -> int:
        """How many distinct stages the kernels tell apart (1: one kernel set serves all)."""
        return len(self.family("stage_val").variants)

    @staticmethod
    def c_slots() -> List[Tuple[str, List[str]]]:
        """The C enum of the kernels' argument and result slots, as (comment, lines of enumerators):
        ``ARG_STAGE_<INPUT>`` for the inputs every stage kernel begins with, then per kind of
        kernel ``ARG_<KIND>_<INPUT>`` and ``RES_<KIND>_<OUTPUT>``."""
        def line(names: Sequence[str]) -> str:
            return " ".join(f"{n.upper()} = {i}," for i, n in enumerate(names))

        out = [("every stage kernel begins so", [line(f"ARG_STAGE_{n}" for n in STAGE_INPUTS)])]
        for kind, sig in SIGNATURES.items():
            out.append((kind, [line(f"ARG_{kind}_{n}" for n in sig.inputs),
                               line(f"RES_{kind}_{n}" for n in sig.outputs)]))
        return out


def plan_families(N: int, n_cost: int, cost_of: Sequence[int], sets: Sequence, base: Sequence) -> KernelPlan:
    """The families from the callbacks' variants: stage_val (the cost and the sets computed with
    it, ``base``), core_adj (the cost), and per constraint set j its cset<j>_val (a set with a
    bounding box), cset<j>_viol (a set with a violation measure) and cset<j>_adj."""
    combos: List[Tuple[int, ...]] = []
    of = []
    for k in range(N):
        key = (cost_of[k],) + tuple(c.of[k] for c in base)
        if key not in combos:
            combos.append(key)
        of.append(combos.index(key))
    fams = [KernelFamily("stage_val", "stage_val", tuple(combos), tuple(of)),
            KernelFamily("core_adj", "core_adj", tuple((m,) for m in range(n_cost)), tuple(cost_of))]
    for j, c in enumerate(sets):
        vs = tuple((m,) for m in range(len(c.variants)))
        if c.box is not None:
            fams.append(KernelFamily(f"cset{j}_val", "cset_val", vs, c.of))
        if c.measured:
            fams.append(KernelFamily(f"cset{j}_viol", "cset_viol", vs, c.of))
        fams.append(KernelFamily(f"cset{j}_adj", "cset_adj", vs, c.of))
    return KernelPlan(tuple(fams))


def expression_key(symbols: Mapping[str, ca.SX], e) -> str:
    """A text that is equal for structurally equal expressions (same symbols, same graph)."""
    outs = [v for v in (e if isinstance(e, tuple) else (e,)) if v is not None]
    return ca.Function("key", [symbols[n] for n in KEY_INPUTS], outs).serialize()


def kernel_function(name: str, kind: str, symbols: Mapping[str, ca.SX], outputs: Sequence[ca.SX]) -> ca.Function:
    """The casadi.Function of a kernel of ``kind``: its inputs the symbols named by its signature, in
    the signature's order (common subexpressions eliminated)."""
    sig = SIGNATURES[kind]
    assert len(outputs) == len(sig.outputs), (kind, len(outputs))
    return ca.Function(name, [symbols[n] for n in sig.inputs], list(outputs), {"cse": True})


def _core_adjoint(lp: "LoweredProblem", l: ca.SX, lam: ca.SX) -> List[ca.SX]:
    """The gradients of l + lam' F(x, u) with sin/cos of the states as inputs T; d/dx_j adds the
    chain rule through T: dS_j/dx_j = C_j, dC_j/dx_j = -S_j."""
    x, u, T = lp.x, lp.u, lp.trig.sym
    core = ca.substitute(l, lp.xn_sym, lp.trig.x_next_T) + ca.dot(lam, lp.trig.x_next_T)
    g_x = ca.gradient(core, x)
    if lp.trig.n:
        gT = ca.gradient(core, T)
        extra = [ca.SX(0)] * lp.nx
        for kk, j in enumerate(lp.trig.states):
            extra[j] = extra[j] + gT[2 * kk] * T[2 * kk + 1] - gT[2 * kk + 1] * T[2 * kk]
        g_x = g_x + ca.vertcat(*extra)
    return [g_x, ca.gradient(core, u), ca.gradient(core, lp.u_prev)]


def build_functions(lp: "LoweredProblem") -> Dict[str, ca.Function]:
    """The kernels the generated C calls, by name (each ``casadi.Function`` named with the solver's
    name in front), with their inputs and outputs in the order of :data:`SIGNATURES`.

    - ``prep(p) -> d``: parameter-only quantities, once per solve;
    - ``stage_val -> (x_next, l, h_base, T)``: the forward pass, with the entries of the
      constraint sets that have no bounding box;
    - ``cset<j>_val -> h_j``: a set with a bounding box (an obstacle), called only where x_{k+1}
      is inside the box: outside it every entry is inactive, so G and the gradient are exactly
      those of h_j = 0;
    - ``core_adj -> (g_x, g_u, g_up)``: gradient of l + lam' F(x, u) (cost and dynamics);
    - ``cset<j>_adj -> (g_x, g_u, g_up, g_xn)``: gradient of mu' h_j for constraint set j, called
      only for stages where some entry of the set is active (mu != 0);
    - ``cset<j>_viol``: a set's violation measure; ``term_val``, ``term_adj``, ``fallback``.

    A family whose callbacks differ between stages (they read ``s.k``) has one kernel per
    distinct stage, named ``<family>_v<m>`` (:meth:`KernelFamily.kernel`).
    """
    n = lp.name
    sy = dict(lp.symbols)
    sy["lam"] = ca.SX.sym("lam", lp.nx)
    F: Dict[str, ca.Function] = {
        "prep": kernel_function(f"{n}_prep", "prep", sy, [lp.d_expr]),
        "term_val": kernel_function(f"{n}_term_val", "term_val", sy, [lp.V]),
        "term_adj": kernel_function(f"{n}_term_adj", "term_adj", sy, [lp.V, ca.gradient(lp.V, lp.x)]),
        "fallback": kernel_function(f"{n}_fallback", "fallback", sy, [ca.SX(lp.fallback)]),
    }
    plan, xn_s, xn = lp.plan, lp.xn_sym, lp.x_next
    sv = plan.family("stage_val")
    for m, combo in enumerate(sv.variants):
        l = lp.cost_variants[combo[0]]
        hb = [c.variants[combo[1 + i]].h for i, c in enumerate(lp.base_sets)]
        hb = ca.substitute(ca.vertcat(*hb), xn_s, xn) if hb else ca.SX(0, 1)
        nm = sv.kernel_of_variant(m)
        F[nm] = kernel_function(f"{n}_{nm}", "stage_val", sy, [xn, ca.substitute(l, xn_s, xn), hb, lp.trig.expr])
    ca_ = plan.family("core_adj")
    for m, l in enumerate(lp.cost_variants):
        nm = ca_.kernel_of_variant(m)
        F[nm] = kernel_function(f"{n}_{nm}", "core_adj", sy, _core_adjoint(lp, l, sy["lam"]))
    for j, c in enumerate(lp.constraint_layout):
        sy["mu"] = mu = ca.SX.sym("mu", c.count)
        for m, var in enumerate(c.variants):
            e = ca.dot(mu, var.h)
            if c.box is not None:
                nm = plan.family(f"cset{j}_val").kernel_of_variant(m)
                F[nm] = kernel_function(f"{n}_{nm}", "cset_val", sy, [var.h])
            if c.measured:
                nm = plan.family(f"cset{j}_viol").kernel_of_variant(m)
                F[nm] = kernel_function(f"{n}_{nm}", "cset_viol", sy, [var.measure])
            nm = plan.family(f"cset{j}_adj").kernel_of_variant(m)
            F[nm] = kernel_function(f"{n}_{nm}", "cset_adj", sy, [ca.gradient(e, lp.x), ca.gradient(e, lp.u),
                                                             ca.gradient(e, lp.u_prev), ca.gradient(e, xn_s)])
    return F
