"""The render model: everything the templates print, computed here, in small named steps.

:func:`render_model` turns a lowered problem (and its kernels, the direction's plan and the
build's file lists) into a frozen :class:`RenderModel`; the templates only print its fields and
loop over its lists (no arithmetic, filters or decisions beyond ``if``/``for`` on them). Each step
computes one concern: the dimensions, the constraint sets, the static tables, the inputs'
projection, the kernel calls, the settings contract, the build's files.
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any, Dict, List, Optional, Sequence, Tuple

import casadi as ca

from . import abi
from .kernels import KernelPlan
from .sets import c_double
from .version import __version__

if TYPE_CHECKING:  # pragma: no cover
    from .directions import DirectionPlan
    from .lowering import LoweredProblem


@dataclass(frozen=True)
class CsetView:
    """One constraint set of a stage, as the glue's sweeps use it."""

    index: int           #: its number j (the kernels cset<j>_*)
    offset: int          #: first entry in the stage's h
    count: int           #: entries
    end: int             #: offset + count
    last: int            #: offset + count - 1
    eq: bool             #: equalities
    eq1: int             #: the same as 1 or 0 (C)
    label: str           #: what it is, for the comments
    bbox: int            #: offset in d of its bounding box, -1 without one
    boxed: bool          #: it has one (outside it the forward pass writes a placeholder 0 for h)
    boxed1: int          #: the same as 1 or 0 (C)
    pos: Tuple[int, int]  #: the state entries of the position its box bounds
    base: int            #: its entries' offset in the stage kernel's h_base, -1 when it has a kernel of its own
    measure: bool        #: measured in its own units by a cset<j>_viol kernel
    measure1: int        #: the same as 1 or 0 (C)
    soft: bool           #: soft (a closed-form slack)
    l1: Tuple[str, ...]  #: the slacks' linear costs (C text), soft sets only
    l2: Tuple[str, ...]  #: the slacks' quadratic costs
    group: int           #: its penalty group
    call_val: str        #: the C that calls stage k's kernel of h (cset<j>_val)
    call_adj: str        #: of mu' dh (cset<j>_adj)
    call_viol: str       #: of its measure (cset<j>_viol; "" when not measured)
    call_jac: str        #: of its Jacobian (gn_cset<j>; "" without the Gauss-Newton direction)
    call_hess: str       #: of mu' h's Hessian (gn_cset<j>_hess; "" unless exact)


@dataclass(frozen=True)
class RenderModel:
    """The templates' context (solver.h.j2, solver.c.j2, selftest.c.j2, Makefile.j2, server.c.j2)."""

    # names and versions
    name: str
    NAME: str
    version: str
    casadi_version: str
    # dimensions
    nx: int
    nu: int
    N: int
    N_last: int          #: N - 1
    ts: str
    nz: int
    nz_head: int         #: nz - nu: the inputs after the first stage's
    np: int
    np1: int             #: max(1, np)
    nh: int
    nh1: int             #: max(1, nh): the length of an array over h
    nh_stage: int
    ngroups: int
    ngroups2: int        #: 2 ngroups
    groups: List[str]
    ny: int
    nd: int
    ntrig: int
    nst: int
    nst_last: int        #: (N - 1) nst: the last stage's st
    x_last: int          #: N nx: x_N in the rollout
    nh_base: int
    blocks: Any
    x0_offset: int
    uprev_offset: int
    guard_group: int
    work_doubles: int
    # constraint sets
    csets: List[CsetView]
    ncsets: int
    soft_csets: List[CsetView]
    soft_sets: bool
    boxed_sets: bool
    max_cset: int
    bbox_positions: List[int]
    # static tables (C text)
    lower: List[str]
    upper: List[str]
    guess: List[str]
    is_eq: List[str]
    group: List[str]
    has_p_bounds: bool
    p_lower: List[str]
    p_upper: List[str]
    param_names: List[str]
    instances: List[List[str]]
    ninstances: int
    st_gather: Any
    st_stride: Any
    # the inputs' projection
    rate_chains: List[Dict[str, Any]]
    n_rate_chains: int
    chain_scratch: int
    input_sets: List[Dict[str, Any]]
    box_inputs: List[int]  #: inputs projected onto their box alone (neither rate-chained nor in a set)
    projected: bool        #: Z is more than a box (a rate chain or an input set): the glue projects
    # kernels
    kern: Dict[str, str]
    gkern: Dict[str, str]
    kernel_tables: List[Dict[str, Any]]
    kernel_slots: Any
    gn: Optional[Dict[str, Any]]
    sz_arg: int
    sz_res: int
    casadi_w: int
    casadi_iw: int
    # the lengths of the header's arrays (at least 1: C has no empty array)
    lengths: Dict[str, int]
    # the C names of the optional functions and tables ("NULL" where there is none)
    c_names: Dict[str, str]
    # the settings contract (codegen/abi.py)
    s: Any
    setting_macros: List[Dict[str, str]]
    setting_fields: List[Dict[str, str]]
    group_arrays: Any
    # the build's files
    runtime_sources: List[str]
    server_sources: List[str]
    kernel_units: List[str]

    def context(self) -> Dict[str, Any]:
        """The fields by name, for jinja2 (shallow: the lists and views as they are)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


def _dimensions(fp: "LoweredProblem", work_doubles: int) -> Dict[str, Any]:
    """Sizes and offsets."""
    s = fp.settings
    return dict(name=fp.name, NAME=fp.name.upper(), version=__version__, casadi_version=ca.__version__,
                nx=fp.nx, nu=fp.nu, N=fp.N, N_last=fp.N - 1, ts=c_double(fp.ts), nz=fp.nz, nz_head=fp.nz - fp.nu,
                np=fp.np, np1=max(1, fp.np), nh=fp.nh, nh1=max(1, fp.nh), nh_stage=fp.nh_stage, ngroups=len(fp.group_names),
                ngroups2=2 * len(fp.group_names), groups=fp.group_names,
                ny=fp.nh if s.outer_method == "alm" else 0, nd=fp.nd, ntrig=fp.ntrig, nst=fp.nst,
                nst_last=(fp.N - 1) * fp.nst, x_last=fp.N * fp.nx, nh_base=fp.nh_base, blocks=fp.blocks,
                x0_offset=fp.x0_offset, uprev_offset=fp.uprev_offset, guard_group=fp.guard_group_index,
                work_doubles=work_doubles)


def _constraint_sets(fp: "LoweredProblem", kern: Dict[str, str], gkern: Dict[str, str]) -> Dict[str, Any]:
    """The constraint sets of a stage and what the sweeps need of them (``kern``, ``gkern``: how
    the kernels are called, from :func:`_kernels`)."""
    csets = []
    for j, c in enumerate(fp.constraint_layout):
        csets.append(CsetView(
            index=j, offset=c.offset, count=c.count, end=c.offset + c.count, last=c.offset + c.count - 1,
            eq=c.kind == "eq", eq1=int(c.kind == "eq"), label=c.label, bbox=c.box.offset if c.box else -1,
            boxed=c.box is not None, boxed1=int(c.box is not None),
            pos=tuple(c.box.position) if c.box else (0, 0),
            base=c.base_offset if c.base_offset is not None else -1, measure=c.measured, measure1=int(c.measured), soft=c.soft is not None,
            l1=tuple(c_double(v) for v in c.soft.l1) if c.soft else (),
            l2=tuple(c_double(v) for v in c.soft.l2) if c.soft else (), group=c.group_index,
            call_val=kern.get(f"cset{j}_val", ""), call_adj=kern.get(f"cset{j}_adj", ""), call_viol=kern.get(f"cset{j}_viol", ""),
            call_jac=gkern.get(f"gn_cset{j}", ""), call_hess=gkern.get(f"gn_cset{j}_hess", "")))
    return dict(csets=csets, ncsets=len(csets), soft_csets=[c for c in csets if c.soft], soft_sets=any(c.soft for c in csets),
                boxed_sets=any(c.boxed for c in csets),
                max_cset=max([c.count for c in csets] + [1]),
                bbox_positions=sorted({i for c in csets if c.bbox >= 0 for i in c.pos}))


def _tables(fp: "LoweredProblem", instances: Sequence[Sequence[float]], names: List[str]) -> Dict[str, Any]:
    """The static arrays of the glue and the self-test, as exact C text."""
    return dict(lower=[c_double(v) for v in fp.lower * fp.N], upper=[c_double(v) for v in fp.upper * fp.N],
                guess=[c_double(v) for v in fp.initial_guess * fp.N],
                is_eq=[str(v) for v in fp.is_eq_stage * fp.N] or ["0"],
                group=[str(v) for v in fp.group_stage * fp.N] or ["0"], has_p_bounds=fp.has_p_bounds,
                p_lower=[c_double(v) for v in fp.p_lower] or ["0"], p_upper=[c_double(v) for v in fp.p_upper] or ["0"],
                param_names=names, instances=[[c_double(v) for v in p] for p in instances],
                st_gather=fp.st_gather, st_stride=fp.st_stride)


def rate_chain_scratch(n: int) -> int:
    """The same formula as the runtime's mpc_rate_chain_scratch()."""
    return 2 * (2 * n + 4) * 4 + 3 * n if n > 0 else 0


def _projection(fp: "LoweredProblem") -> Dict[str, Any]:
    """The rate chains, the input sets (their C projections) and the inputs left to their box."""
    sets = []
    for j, c in enumerate(fp.input_sets):
        idx = list(c.inputs)
        contiguous = idx == list(range(idx[0], idx[0] + len(idx)))
        decl, stmt = c.set.c_project(f"u + {idx[0]}" if contiguous else "t", len(idx), f"{fp.name}_set{j}")
        sets.append({"inputs": idx, "n": len(idx), "contiguous": contiguous, "decl": decl, "stmt": stmt})
    chained = {c.input for c in fp.rate_chains} | {i for c in fp.input_sets for i in c.inputs}
    return dict(rate_chains=[{"input": c.input, "rate": c_double(c.rate), "group": c.group} for c in fp.rate_chains],
                n_rate_chains=len(fp.rate_chains),
                chain_scratch=rate_chain_scratch(fp.N) if fp.rate_chains else 0, input_sets=sets,
                box_inputs=[i for i in range(fp.nu) if i not in chained],
                projected=bool(fp.rate_chains or fp.input_sets))


def _calls(fp: "LoweredProblem", families: Sequence[Any], tables: List[Dict[str, Any]]) -> Dict[str, str]:
    """Per kernel family, the C that calls stage k's kernel: the kernel itself, or its entry in a
    per-stage table when stages differ (the table goes into ``tables``)."""
    out = {}
    for fam in families:
        if len(fam.variants) == 1:
            out[fam.name] = f"{fp.name}_{fam.name}"
        else:
            out[fam.name] = f"{fp.name}_{fam.name}_tab[k]"
            tables.append({"family": fam.name, "names": [f"{fp.name}_{fam.kernel(k)}" for k in range(fp.N)]})
    return out


def _kernels(fp: "LoweredProblem", funcs: Dict[str, Any], gp: Optional["DirectionPlan"]) -> Dict[str, Any]:
    """How the glue calls the kernels: their families, the argument enum, the pointer arrays'
    and CasADi work arrays' sizes, the direction's plan (``gn`` None without it)."""
    tables: List[Dict[str, Any]] = []
    kern = _calls(fp, fp.plan.families, tables)
    gkern = _calls(fp, gp.families, tables) if gp is not None else {}
    gn = None if gp is None else {"aug": gp.aug, "nxi": gp.nxi, "nv": gp.nv, "exact": gp.exact}
    # a kernel that calls a casadi.Function of the user's (an interpolant, ...) uses the entries
    # after its own inputs for the call
    return dict(kern=kern, gkern=gkern, kernel_tables=tables, kernel_slots=KernelPlan.c_slots(), gn=gn,
                sz_arg=max([8] + [int(f.sz_arg()) for f in funcs.values()]),
                sz_res=max([5] + [int(f.sz_res()) for f in funcs.values()]),
                casadi_w=max(f.sz_w() for f in funcs.values()), casadi_iw=max(f.sz_iw() for f in funcs.values()))


class _CSettings:
    """Settings rendered for C: floats as exact text."""

    def __init__(self, s: Any):
        for k, v in s.as_dict().items():
            setattr(self, k, c_double(v) if isinstance(v, float) else v)


def setting_macros(s: Any) -> List[Dict[str, str]]:
    """The generated header's settings defaults: macro name and C value (with the setting's
    value in a comment when C holds a code for it)."""
    out = []
    for x in abi.SETTINGS:
        if x.macro is None:
            continue
        v = getattr(s, x.name)
        text = c_double(float(v)) if x.kind == "real" else str(int(x.c_value(v)))
        if x.kind in ("choice", "bool"):
            text += f" /* {x.name} = {v!r} */"
        out.append({"macro": x.macro, "value": text})
    return out


def _contract(s: Any) -> Dict[str, Any]:
    """From codegen/abi.py's tables: the settings (as C text), their header macros and
    mpc_settings fields, the group arrays."""
    return dict(s=_CSettings(s), setting_macros=setting_macros(s),
                setting_fields=[{"field": x.c_field, "macro": x.macro} for x in abi.SETTINGS if x.c_field],
                group_arrays=abi.GROUP_ARRAYS)


def _lengths(parts: Dict[str, Any]) -> Dict[str, Any]:
    """The lengths of the solver struct's and the self-test's arrays, each at least 1."""
    p = parts
    raw = {"nx": p["nx"], "nd": p["nd"], "st": p["N"] * p["nst"], "xs": (p["N"] + 1) * p["nx"], "trig": p["N"] * p["ntrig"],
           "hb": p["nh_base"], "chain": p["chain_scratch"], "cw": p["casadi_w"], "ciw": p["casadi_iw"],
           "instances": len(p["instances"])}
    return {"lengths": {k: max(1, int(v)) for k, v in raw.items()}, "ninstances": len(p["instances"])}


def _c_names(fp: "LoweredProblem", parts: Dict[str, Any]) -> Dict[str, Any]:
    """The C names the descriptors point at, or NULL: the projection, the direction and its
    model's kernels, the parameters' ranges, x_0 in the parameters."""
    n, gn, sets = fp.name, parts["gn"], bool(parts["csets"])

    def name_if(cond: bool, c: str) -> str:
        return c if cond else "NULL"
    return {"c_names": {
        "project": name_if(parts["projected"], f"{n}_project"), "direction": name_if(gn is not None, f"{n}_direction"),
        "p_lo": name_if(fp.has_p_bounds, f"{n}_p_lo"), "p_hi": name_if(fp.has_p_bounds, f"{n}_p_hi"),
        "x0": name_if(fp.nx > 0, f"e->p + {fp.x0_offset}"), "gn_sets": name_if(sets, f"{n}_gn_sets"),
        "model_dyn": name_if(fp.nx > 0, f"{n}_model_dyn"), "model_term": name_if(fp.nx > 0, f"{n}_model_term"),
        "model_jac": name_if(sets, f"{n}_model_jac"),
        "model_value": name_if(gn is not None and any(c.boxed for c in parts["csets"]), f"{n}_model_value"),
        "model_hess": name_if(sets and gn is not None and gn["exact"], f"{n}_model_hess"),
        "has_gn": "1" if gn is not None else "0", "gn_exact": "1" if gn is not None and gn["exact"] else "0",
        "gn_tangent": "1" if fp.input_sets and not fp.rate_chains else "0"}}


def render_model(fp: "LoweredProblem", funcs: Dict[str, Any], direction: Optional["DirectionPlan"],
                 instances: Sequence[Sequence[float]], work_doubles: int, param_names: List[str],
                 files: Dict[str, List[str]]) -> RenderModel:
    """The render model of a lowered problem; ``files``: runtime_sources, server_sources and
    kernel_units (the build's)."""
    parts: Dict[str, Any] = {}
    parts.update(_dimensions(fp, work_doubles))
    parts.update(_kernels(fp, funcs, direction))
    parts.update(_constraint_sets(fp, parts["kern"], parts["gkern"]))
    parts.update(_tables(fp, instances, param_names))
    parts.update(_projection(fp))
    parts.update(_c_names(fp, parts))
    parts.update(_lengths(parts))
    parts.update(_contract(fp.settings))
    parts.update(files)
    return RenderModel(**parts)
