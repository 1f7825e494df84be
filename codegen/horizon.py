"""Whole-horizon CasADi functions of a lowered problem, for oracles (IPOPT) and for building the
same problem in other tools: the kernels of :func:`codegen.kernels.build_functions` chained over
the N stages."""
from __future__ import annotations

from typing import TYPE_CHECKING, Dict

import casadi as ca

from .symbols import pos

if TYPE_CHECKING:
    from .lowering import LoweredProblem


def horizon_functions(lp: "LoweredProblem") -> Dict[str, object]:
    """Functions of (z, p): cost J, constraint vector h and G, the exact rate chains as
    inequalities ("rate"), the input sets as smooth inequalities ("sets") and the violation
    measures ("measure"); "is_eq" marks h's equalities."""
    z = ca.SX.sym("z", lp.nz)
    p = lp.p
    F = lp.functions()
    d = F["prep"](p)
    xk = p[lp.x0_offset:lp.x0_offset + lp.nx]
    uprev = p[lp.uprev_offset:lp.uprev_offset + lp.nu] if lp.uprev_offset >= 0 else ca.SX.zeros(lp.nu)
    J = 0
    hs, ms = [], []
    K = lp.kernel_name
    for k in range(lp.N):
        uk = z[k * lp.nu:(k + 1) * lp.nu]
        st = lp.stage_input(p, k)
        xn, lk, hb, _ = F[K("stage_val", k)](xk, uk, uprev, p, d, st)
        J = J + lk
        for j, c in enumerate(lp.constraint_layout):
            if c.box is not None:
                hj = F[K(f"cset{j}_val", k)](xk, uk, uprev, p, d, st, xn)
            else:
                hj = hb[c.base_offset:c.base_offset + c.count]
            hs.append(hj)
            ms.append(F[K(f"cset{j}_viol", k)](xk, uk, uprev, p, d, st, xn) if c.measured else hj)
        xk, uprev = xn, uk
    J = J + F["term_val"](xk, p, d, lp.stage_input(p, lp.N - 1))
    h = ca.vertcat(*hs) if lp.nh else ca.SX(0, 1)
    eq = list(lp.is_eq_stage) * lp.N
    G = ca.vertcat(*[h[i] if eq[i] else pos(h[i]) for i in range(lp.nh)]) if lp.nh else ca.SX(0, 1)
    # the exact rate chains as inequalities du - r <= 0, -du - r <= 0 (for hard-constraint oracles)
    rate = []
    for c in lp.rate_chains:
        prev = uprev[c.input]
        for k in range(lp.N):
            du = z[k * lp.nu + c.input] - prev
            rate += [du - c.rate, -du - c.rate]
            prev = z[k * lp.nu + c.input]
    hr = ca.vertcat(*rate) if rate else ca.SX(0, 1)
    m = ca.vertcat(*ms) if lp.nh else ca.SX(0, 1)
    # the input sets as smooth inequalities g(u_k) <= 0 (for hard-constraint oracles)
    sg = []
    for c in lp.input_sets:
        for k in range(lp.N):
            sg.append(c.set.constraints(ca.vertcat(*[z[k * lp.nu + i] for i in c.inputs])))
    hsets = ca.vertcat(*sg) if sg else ca.SX(0, 1)
    return {"J": ca.Function("J", [z, p], [J]), "h": ca.Function("h", [z, p], [h]),
            "G": ca.Function("G", [z, p], [G]), "is_eq": eq,
            "rate": ca.Function("rate", [z, p], [hr]),
            "sets": ca.Function("sets", [z, p], [hsets]),
            # per entry of h, the violation measure in the constraint's own units (positive exactly
            # where h > 0): the constraints as an oracle states them, measure <= 0
            "measure": ca.Function("measure", [z, p], [m])}
