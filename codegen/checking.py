"""The first stage of the lowering: :func:`check` reads a :class:`~codegen.problem.Problem` and
returns a :class:`CheckedProblem`, or raises the :class:`~codegen.errors.ProblemError` naming
what is wrong. It builds no CasADi function: what it checks (the fields given, their sizes,
the bindings of x_0 and u_{-1}, the settings, the input bounds and sets, the rate chains, the
constraint groups, the guarded group, the derived quantities' symbols) needs none. What needs
the user's callbacks evaluated (their shapes, the symbols they use, the functions they call) is
checked by :func:`codegen.lowering.lower`.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, Dict, List, Optional, Tuple

import casadi as ca

from .errors import ProblemError
from .settings import SolverSettings
from .symbols import _NAME_RE, ConstraintSet, ParameterBlock, Params

if TYPE_CHECKING:
    from .problem import Problem


@dataclass(frozen=True)
class InputSet:
    """A set the stage's inputs ``inputs`` are projected onto at run time (sized, with the box
    of the input bounds where it has an exact form)."""

    inputs: Tuple[int, ...]
    set: object  #: a :class:`codegen.sets.Set`


@dataclass(frozen=True)
class RateChain:
    """An exact rate limit |u_k[i] - u_{k-1}[i]| <= rate, handled by projection."""

    input: int
    rate: float
    group: int  #: index in group_names


@dataclass(frozen=True)
class Dynamics:
    """The dynamics as the user gave them."""

    kind: str  #: "discrete" or "continuous"
    f: Callable
    integrator: str  #: "euler" or "rk4" ("" when discrete)
    substeps: int


@dataclass(frozen=True)
class CheckedSet:
    """A constraint declaration left in h (an exact rate chain is not): the user's callbacks,
    the index of its group and, for a set with a bounding box, the box's offset in d."""

    decl: ConstraintSet
    group: int
    bbox_offset: Optional[int]


@dataclass(frozen=True, eq=False, repr=False)
class ProblemLayout:
    """What a checked problem and a lowered one share: sizes, parameter blocks, input bounds and
    sets, rate chains, groups, settings."""

    name: str
    form: str  #: "ocp" or "nlp"
    nx: int
    nu: int
    N: int
    ts: float
    np: int
    nz: int
    blocks: Tuple[ParameterBlock, ...]  #: by offset in p
    x0_block: Optional[str]
    uprev_block: Optional[str]
    x0_offset: int
    uprev_offset: int  #: -1: no block bound to u_{-1}
    settings: SolverSettings  #: a copy: later calls of Problem.settings do not change it
    lower: Tuple[float, ...]  #: the input box, clamped to +-1e300
    upper: Tuple[float, ...]
    input_sets: Tuple[InputSet, ...]
    initial_guess: Tuple[float, ...]
    rate_chains: Tuple[RateChain, ...]  #: by input
    group_names: Tuple[str, ...]
    guard_group_index: int
    p_lower: Tuple[float, ...]  #: the range every solve checks, per entry of p (infinite: any finite value)
    p_upper: Tuple[float, ...]
    has_p_bounds: bool

    def __repr__(self) -> str:
        return (f"{type(self).__name__}({self.name!r}, form={self.form!r}, nx={self.nx}, nu={self.nu}, "
                f"N={self.N}, np={self.np}, groups={list(self.group_names)})")

    def layout_fields(self) -> Dict[str, object]:
        """The fields of this class, by name (to build a later stage from)."""
        return {k: getattr(self, k) for k in ProblemLayout.__dataclass_fields__}


@dataclass(frozen=True, eq=False, repr=False)
class CheckedProblem(ProblemLayout):
    """A problem whose fields are checked, with the user's callbacks not yet evaluated."""

    dynamics: Dynamics
    stage_cost: Callable
    terminal_cost: Optional[Callable]
    fallback: Optional[Callable]
    constraints: Tuple[CheckedSet, ...]
    derived: Tuple[Tuple[str, ca.SX, ca.SX], ...]  #: (name, symbols, expression of p)
    stage_symbols: Tuple[Tuple[str, ca.SX], ...]  #: per stage parameter block: one stage's symbols
    params: Params  #: the accessor the callbacks see (a stage parameter block as one stage's numbers)


def _input_bounds(P: "Problem") -> Tuple[List[float], List[float]]:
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
    return lower0, upper0


def _bindings(P: "Problem") -> None:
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


def _input_sets(P: "Problem", lower0: List[float], upper0: List[float]
                ) -> Tuple[List[InputSet], Dict[int, str]]:
    """The sets projected at run time; a box set narrows the bounds (in place), whatever the order
    of the calls. Also, per input in a set that is not a box, the set's description."""
    owner: Dict[int, str] = {}
    for idx, st_ in P._input_sets:
        if st_.is_box():
            blo, bup = st_.box(len(idx))
            for i, a, b in zip(idx, blo, bup):
                lower0[i], upper0[i] = max(lower0[i], a), min(upper0[i], b)
                if lower0[i] > upper0[i]:
                    raise ProblemError(f"input_set: {st_!r} and input_bounds leave input {i} no value "
                                       f"(the intersection is empty)")
    sets: List[InputSet] = []
    for idx, st_ in P._input_sets:
        if st_.is_box():
            continue
        for i in idx:
            if i in owner:
                raise ProblemError(f"input_set: input {i} is in two sets ({owner[i]} and {st_!r}); the "
                                   f"projection onto their intersection would not be exact")
            owner[i] = repr(st_)
        sets.append(InputSet(tuple(idx), _with_box(st_, idx, lower0, upper0)))
    return sets, owner


def _initial_guess(P: "Problem", lo: List[float], up: List[float], sets: List[InputSet]) -> List[float]:
    """The cold start: the user's (or 0) in the box, then projected onto each input set."""
    import numpy as np
    g = list(P._initial_guess) if P._initial_guess is not None else [min(max(0.0, l), u) for l, u in zip(lo, up)]
    g = [min(max(v, l), u) for v, l, u in zip(g, lo, up)]
    for c in sets:
        v = c.set.project(np.array([g[i] for i in c.inputs], dtype=float))
        for i, vi in zip(c.inputs, v):
            g[i] = float(vi)
    return g


def _derived_offset(P: "Problem", sym: ca.SX) -> int:
    """Index in d of the first entry of a derived symbol vector."""
    off = 0
    for _, ds, _ in P._derived:
        if ds.shape == sym.shape and ca.is_equal(ds, sym):
            return off
        off += ds.shape[0]
    raise ProblemError("internal: a bounding box is not among the derived quantities")


def _groups(P: "Problem", owner: Dict[int, str]
            ) -> Tuple[List[str], List[RateChain], List[CheckedSet]]:
    """The constraint groups in the order declared; the rate limits handled exactly (projected)
    as chains of z; the other declarations, each with its group."""
    names: List[str] = []
    chains: Dict[int, Tuple[float, int]] = {}
    sets: List[CheckedSet] = []
    projected = P.settings_obj.rate_limits == "projected"
    for cs in P._constraints:
        if cs.group not in names:
            names.append(cs.group)
        gi = names.index(cs.group)
        if cs.rates is not None and projected:
            for i, r in zip(*cs.rates):
                old = chains.get(i)
                if old is not None and old[1] != gi:
                    raise ProblemError(f"rate_limit: input {i} is rate-limited in two groups "
                                       f"({names[old[1]]!r} and {cs.group!r})")
                chains[i] = (min(r, old[0]) if old else r, gi)
            continue
        box = _derived_offset(P, cs.bbox) if cs.bbox is not None else None
        sets.append(CheckedSet(cs, gi, box))
    for gname in names:
        kinds_of = {c.decl.soft is not None for c in sets if c.decl.group == gname}
        if len(kinds_of) > 1:
            raise ProblemError(f"soft_constraints: group {gname!r} holds soft and hard constraints; a soft "
                               f"group is met by its own rule, so give the soft ones a group of their own")
    for i in chains:
        if i in owner:
            raise ProblemError(f"input_set: input {i} is in {owner[i]} and has an exact rate limit "
                               f"(rate_limits='projected'); the projection onto both would not be exact "
                               f"(use rate_limits='penalty')")
    if not names:
        names = ["none"]
    for gname in names:
        if not isinstance(gname, str) or not _NAME_RE.match(gname):
            raise ProblemError(f"constraint group {gname!r}: expected a lower-case C identifier such as 'obstacles'")
    if len(names) > 16:
        raise ProblemError(f"constraint groups: at most 16, got {len(names)}: {', '.join(names)}")
    return names, [RateChain(i, r, g) for i, (r, g) in sorted(chains.items())], sets


def _derived(P: "Problem", p: ca.SX) -> None:
    """A derived quantity depends on the parameter blocks alone."""
    if not P._derived:
        return
    d_expr = ca.vertcat(*[de for _, _, de in P._derived])
    pset = set(ca.symvar(p)) if p.numel() else set()
    extra = [str(v) for v in ca.symvar(d_expr) if v not in pset]
    if extra:
        raise ProblemError(f"derived: depends on symbols that are not parameter blocks: {', '.join(extra)}")


def check(P: "Problem") -> CheckedProblem:
    """Every check of a problem's fields that needs no callback evaluated; a
    :class:`CheckedProblem`, or the :class:`~codegen.errors.ProblemError` of the first fault."""
    lower0, upper0 = _input_bounds(P)
    _bindings(P)
    input_sets, owner = _input_sets(P, lower0, upper0)
    lo = [max(v, -1e300) for v in lower0]
    up = [min(v, 1e300) for v in upper0]
    guess = _initial_guess(P, lo, up, input_sets)
    blocks = sorted(P.blocks.values(), key=lambda b: b.offset)
    _derived(P, ca.vertcat(*[b.symbol for b in blocks]) if blocks else ca.SX(0, 1))
    names, chains, sets = _groups(P, owner)
    settings = copy.deepcopy(P.settings_obj)
    gg = settings.guard_group
    guard = names.index(gg) if gg in names else -1
    if settings.safety_guard and guard < 0:
        raise ProblemError(f"settings.safety_guard: the guarded group {gg!r} has no constraints; "
                           f"groups: {', '.join(names)}")
    stage_syms = {b.name: P._stage_symbol(b) for b in blocks if b.kind == "stage"}
    p_lower: List[float] = []
    p_upper: List[float] = []
    for b in blocks:
        p_lower += b.lower if b.lower is not None else [-math.inf] * b.size
        p_upper += b.upper if b.upper is not None else [math.inf] * b.size
    return CheckedProblem(
        name=P.name, form=P.form, nx=P.nx, nu=P.nu, N=P.N, ts=P.ts, np=P.np, nz=P.N * P.nu,
        blocks=tuple(blocks), x0_block=P._x0_block, uprev_block=P._uprev_block,
        x0_offset=P.blocks[P._x0_block].offset if P._x0_block else 0,
        uprev_offset=P.blocks[P._uprev_block].offset if P._uprev_block else -1,
        settings=settings, lower=tuple(lo), upper=tuple(up), input_sets=tuple(input_sets),
        initial_guess=tuple(guess), rate_chains=tuple(chains), group_names=tuple(names),
        guard_group_index=guard, p_lower=tuple(p_lower), p_upper=tuple(p_upper),
        has_p_bounds=any(math.isfinite(v) for v in p_lower + p_upper),
        dynamics=Dynamics(*P._dyn), stage_cost=P._stage_cost, terminal_cost=P._terminal_cost,
        fallback=P._fallback, constraints=tuple(sets), derived=tuple(P._derived),
        stage_symbols=tuple(stage_syms.items()), params=Params(dict(P.blocks), stage_syms))
