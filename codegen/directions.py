"""The kernels of the Gauss-Newton (OCP) and Newton (NLP) directions.

With ``settings(direction="gauss-newton")`` the generated solver computes, at each PANOC
iterate, a second-order step of the inner problem psi(z) = J(z) + sum_i w_i pen_i(h_i + s_i)
restricted to the inputs the projection leaves free, by a Riccati recursion over the stages
(runtime_c/mpc_riccati.c); PANOC's line search on the forward-backward envelope accepts it or
falls back to L-BFGS. The model of psi at stage k is built from these kernels, all in
v = (x_k, u_k, u_{k-1}, x_{k+1}) with x_{k+1} a free symbol, as the other stage kernels:

- ``gn_dyn(x, u, u_prev, p, d, st) -> (x_next, A, B)``: the dynamics and their Jacobians;
- ``gn_cost(x, u, u_prev, p, d, st, x_next) -> (g, H)``: gradient and Hessian of l_k in v;
- ``gn_cset<j>(..., x_next) -> J``: the Jacobian of constraint set j in v, called where an entry is
  active; the penalty adds J' mu to g and J' D J to H (mu = 2 w [h + s]+, D = 2 w on the active
  entries: the Gauss-Newton part of the penalty's Hessian);
- ``gn_cset<j>_hess(..., x_next, mu) -> H``: for NLPs only (the exact Newton step), the Hessian of
  mu' h_j in v;
- ``gn_term(x, p, d, st) -> (g, H)``: the terminal cost's gradient and Hessian.

The chain rule through x_{k+1} = A x_k + B u_k gives the stage's model in (x_k, u_k, u_{k-1}); the
Hessian of l in x_{k+1} is used, not the curvature of the dynamics (Gauss-Newton). Where a stage
reads u_{k-1}, the recursion's state is (x_k, u_{k-1}).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Dict, List, Tuple

import casadi as ca

if TYPE_CHECKING:  # pragma: no cover
    from .lowering import FinalProblem

#: the values of settings(direction=...)
DIRECTIONS = ("lbfgs", "gauss-newton")


@dataclass(frozen=True)
class DirectionPlan:
    """What the template needs to emit the direction's glue."""

    functions: Dict[str, ca.Function]
    #: per family: (variants, stage k's variant), as FinalProblem.kernel_families
    families: Dict[str, Tuple[List[int], List[int]]]
    exact: bool        #: the exact Hessian of the constraints' penalty too (NLPs)
    aug: bool          #: the recursion's state carries u_{k-1}
    nxi: int           #: the recursion's state size: nx (+ nu when aug)
    nv: int            #: 2 nx + 2 nu: the kernels' variable v = (x, u, u_prev, x_next)
    csets: List[int] = field(default_factory=list)  #: the constraint sets' indices


def _dense(e: ca.SX) -> ca.SX:
    return ca.densify(e)


def plan(fp: "FinalProblem") -> DirectionPlan:
    """The direction's kernels and families for a lowered problem."""
    n = fp.name
    x, u, up_, p, d, st, xn = fp.x, fp.u, fp.u_prev, fp.p, fp.d, fp.st, fp.xn_sym
    v = ca.vertcat(x, u, up_, xn)
    o = {"cse": True}
    exact = fp.src.form == "nlp"
    F: Dict[str, ca.Function] = {}
    fam: Dict[str, Tuple[List[int], List[int]]] = {}
    reads_up = False

    def named(family: str, nvar: int, m: int) -> str:
        return family if nvar == 1 else f"{family}_v{m}"

    if fp.nx:
        F["gn_dyn"] = ca.Function(f"{n}_gn_dyn", [x, u, up_, p, d, st],
                                  [fp.x_next, _dense(ca.jacobian(fp.x_next, x)),
                                   _dense(ca.jacobian(fp.x_next, u))], o)
        fam["gn_dyn"] = ([0], [0] * fp.N)
        reads_up = reads_up or bool(ca.depends_on(fp.x_next, up_))
    nvar = len(fp.cost_variants)
    for m, l in enumerate(fp.cost_variants):
        H, g = ca.hessian(l, v)
        nm = named("gn_cost", nvar, m)
        F[nm] = ca.Function(f"{n}_{nm}", [x, u, up_, p, d, st, xn], [_dense(g), _dense(H)], o)
        reads_up = reads_up or bool(ca.depends_on(l, up_))
    fam["gn_cost"] = (list(range(nvar)), list(fp.cost_of))
    csets = []
    for j, c in enumerate(fp.constraint_layout):
        csets.append(j)
        mu = ca.SX.sym("mu", c["count"])
        nvar = len(c["_variants"])
        for m, (ev, _mv) in enumerate(c["_variants"]):
            nm = named(f"gn_cset{j}", nvar, m)
            F[nm] = ca.Function(f"{n}_{nm}", [x, u, up_, p, d, st, xn], [_dense(ca.jacobian(ev, v))], o)
            reads_up = reads_up or bool(ca.depends_on(ev, up_))
            if exact:
                Hc, _ = ca.hessian(ca.dot(mu, ev), v)
                nm = named(f"gn_cset{j}_hess", nvar, m)
                F[nm] = ca.Function(f"{n}_{nm}", [x, u, up_, p, d, st, xn, mu], [_dense(Hc)], o)
        fam[f"gn_cset{j}"] = (list(range(nvar)), list(c["_of"]))
        if exact:
            fam[f"gn_cset{j}_hess"] = (list(range(nvar)), list(c["_of"]))
    HV, gV = ca.hessian(fp.V, x) if fp.nx else (ca.SX(0, 0), ca.SX(0, 1))
    F["gn_term"] = ca.Function(f"{n}_gn_term", [x, p, d, st], [_dense(gV), _dense(HV)], o)
    fam["gn_term"] = ([0], [0] * fp.N)
    # u_{-1} is a parameter: with one stage its deviation is zero, whatever the kernels read
    aug = reads_up and fp.N > 1
    return DirectionPlan(functions=F, families=fam, exact=exact, aug=aug,
                         nxi=fp.nx + (fp.nu if aug else 0), nv=2 * fp.nx + 2 * fp.nu, csets=csets)
