"""The lowering as a pipeline: check(problem) -> CheckedProblem -> lower -> LoweredProblem.

- check() raises the faults of a problem's fields without evaluating a callback or building a
  casadi.Function; lower() raises those only an evaluation shows;
- every stage's result is frozen;
- the kernel plan's argument order (codegen/kernels.py: SIGNATURES) is the order the kernels take
  their inputs in (checked by evaluating a kernel by name against numpy), and the generated glue
  indexes its argument arrays by the C enum emitted from it, never by a literal index.
"""
from __future__ import annotations

import dataclasses
import re

import casadi as ca
import numpy as np
import pytest

import codegen
from codegen.checking import CheckedProblem, check
from codegen.errors import ProblemError
from codegen.kernels import SIGNATURES, STAGE_INPUTS
from codegen.lowering import LoweredProblem, lower

TS = 0.1


def _never(*_a):
    raise RuntimeError("a callback was evaluated")


def cart(name="cart", *, never=False, soft_and_hard=False, groups=1, guard=None):
    """A double integrator (nx=2, nu=1) with a stage parameter, a derived quantity, a rate cost on
    u - u_prev and an inequality; ``never``: every callback raises when called."""
    prob = codegen.Problem(name, nx=2, nu=1, horizon=5, ts=TS)
    prob.parameter("x0", 2)
    prob.parameter("up", 1)
    prob.parameter("w", 2, default=[1.0, 2.0])
    prob.stage_parameter("ref", 2)
    prob.initial_state("x0")
    prob.previous_input("up")
    sq = prob.derived("w2", prob.p.w * prob.p.w)
    prob.discrete_dynamics(_never if never else (lambda x, u, p: ca.vertcat(x[0] + TS * x[1], x[1] + TS * u[0])))
    prob.stage_cost(_never if never else (
        lambda s: sq[0] * ca.sumsqr(s.x_next - s.p.ref) + sq[1] * ca.sumsqr(s.u - s.u_prev)))
    prob.input_bounds([-1.0], [1.0])
    for g in range(groups):
        prob.inequality_constraints(_never if never else (lambda s: s.x_next[1] - 2.0), group=f"g{g}")
    if soft_and_hard:
        prob.soft_constraints(_never if never else (lambda s: s.x_next[0] - 5.0), l1=1.0, group="g0")
    if guard is not None:
        prob.settings(safety_guard=True, guard_group=guard)
    return prob


def test_check_evaluates_no_callback_and_builds_no_casadi_function(monkeypatch):
    def no_function(*a, **k):
        raise AssertionError("check() built a casadi.Function")
    with monkeypatch.context() as m:
        m.setattr(ca, "Function", no_function)
        c = check(cart(never=True))
    assert isinstance(c, CheckedProblem)
    assert (c.nz, c.np, c.x0_offset, c.uprev_offset) == (5, 15, 0, 2)
    assert c.group_names == ("g0",) and [cs.group for cs in c.constraints] == [0]
    assert c.lower == (-1.0,) and c.initial_guess == (0.0,)
    # the callbacks' faults are the lowering's
    with pytest.raises(ProblemError, match="dynamics: evaluating the function failed: a callback was evaluated"):
        lower(c)


@pytest.mark.parametrize("make, message", [
    (lambda: cart(never=True, soft_and_hard=True), "group 'g0' holds soft and hard constraints"),
    (lambda: cart(never=True, groups=17), "constraint groups: at most 16, got 17"),
    (lambda: cart(never=True, guard="nowhere"), "the guarded group 'nowhere' has no constraints"),
])
def test_check_refuses_faults_of_the_fields_without_evaluating(make, message):
    with pytest.raises(ProblemError, match=message):
        check(make())


def test_a_missing_binding_is_refused_by_check():
    prob = cart(never=True)
    prob.previous_input("nope")
    with pytest.raises(ProblemError, match="previous_input: parameter block 'nope' does not exist"):
        check(prob)


def test_every_stage_is_frozen():
    lp = cart().finalize()
    assert isinstance(lp, LoweredProblem)
    with pytest.raises(dataclasses.FrozenInstanceError):
        lp.nx = 3
    with pytest.raises(dataclasses.FrozenInstanceError):
        lp.constraint_layout[0].offset = 1
    with pytest.raises(dataclasses.FrozenInstanceError):
        lp.plan.families[0].of = ()
    c = check(cart())
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.settings = None
    # a later change of the problem's settings leaves the checked copy as it was
    prob = cart()
    c = check(prob)
    prob.settings(tolerance=0.5)
    assert c.settings.tolerance != 0.5


def test_kernels_take_their_arguments_in_the_plans_order():
    """stage_val and core_adj evaluated with their inputs placed by name give numpy's x_{k+1}, l and
    its gradient: a plan whose order differed from the kernels' would fail here."""
    lp = cart().finalize()
    F = lp.functions()
    rng = np.random.default_rng(3)
    pv = rng.uniform(-1, 1, lp.np)
    x, u, up = rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 1), rng.uniform(-1, 1, 1)
    k = 2
    ref = pv[5 + 2 * k:5 + 2 * k + 2]  # the stage block after the plain ones (x0, up, w)
    w2 = pv[3:5] ** 2
    vals = {"x": x, "u": u, "u_prev": up, "p": pv, "d": np.array(F["prep"](pv)).ravel(),
            "st": np.array(lp.stage_input(pv, k)).ravel()}
    assert np.allclose(vals["d"], w2) and vals["st"][0] == k and np.allclose(vals["st"][1:], ref)
    sig = SIGNATURES["stage_val"]
    out = F[lp.kernel_name("stage_val", k)](*[vals[n] for n in sig.inputs])
    xn = np.array([x[0] + TS * x[1], x[1] + TS * u[0]])
    assert np.allclose(np.array(out[sig.res("x_next")]).ravel(), xn, rtol=0, atol=1e-15)
    l = w2[0] * np.sum((xn - ref) ** 2) + w2[1] * np.sum((u - up) ** 2)
    assert abs(float(out[sig.res("l")]) - l) <= 1e-13 * max(1.0, abs(l))
    sig = SIGNATURES["core_adj"]
    lam = rng.uniform(-1, 1, 2)
    vals.update(lam=lam, trig=np.zeros(0))
    g = F[lp.kernel_name("core_adj", k)](*[vals[n] for n in sig.inputs])
    # d/du [l + lam' F] and d/du_prev l, by hand
    dxn_du = np.array([0.0, TS])
    gu = 2 * w2[0] * (xn - ref) @ dxn_du + 2 * w2[1] * (u[0] - up[0]) + lam @ dxn_du
    assert abs(float(g[sig.res("g_u")]) - gu) <= 1e-12 and abs(float(g[sig.res("g_u_prev")]) +
                                                                 2 * w2[1] * (u[0] - up[0])) <= 1e-12


@pytest.mark.parametrize("which", ["flagship_final", "flagship_paper_final"])
def test_every_kernel_has_its_signatures_sizes(which, request):
    lp = request.getfixturevalue(which)
    sizes = {"x": lp.nx, "u": lp.nu, "u_prev": lp.nu, "p": lp.np, "d": lp.nd, "st": lp.nst, "x_next": lp.nx,
             "lam": lp.nx, "trig": lp.ntrig, "l": 1, "V": 1, "h_base": lp.nh_base, "g_x": lp.nx, "g_u": lp.nu,
             "g_u_prev": lp.nu, "g_x_next": lp.nx}
    kinds = {"prep": "prep", "term_val": "term_val", "term_adj": "term_adj", "fallback": "fallback"}
    for fam in lp.plan.families:
        for m in range(len(fam.variants)):
            kinds[fam.kernel_of_variant(m)] = fam.kind
    F = lp.functions()
    assert set(F) == set(kinds)
    for name, f in F.items():
        sig = SIGNATURES[kinds[name]]
        assert (f.n_in(), f.n_out()) == (len(sig.inputs), len(sig.outputs)), name
        j = int(re.match(r"cset(\d+)_", name).group(1)) if name.startswith("cset") else None
        count = lp.constraint_layout[j].count if j is not None else None
        want = dict(sizes, mu=count, h=count, measure=count, u=lp.nu, d=lp.nd)
        assert [f.size1_in(i) for i in range(f.n_in())] == [want[n] for n in sig.inputs], name
        assert [f.size1_out(i) for i in range(f.n_out())] == [want[n] for n in sig.outputs], name
    # the flagship exercises d and the kernels of boxed sets; the paper's penalised rate limits h_base
    assert lp.nd > 0 and any(c.box for c in lp.constraint_layout) and (lp.nh_base > 0) == (which != "flagship_final")


def _starts(counts):
    return [sum(counts[:i]) for i in range(len(counts))]


@pytest.mark.parametrize("which", ["flagship_final", "flagship_paper_final"])
def test_constraint_layout_is_contiguous(which, request):
    lp = request.getfixturevalue(which)
    offsets = [c.offset for c in lp.constraint_layout]
    counts = [c.count for c in lp.constraint_layout]
    assert offsets == _starts(counts) and sum(counts) == lp.nh_stage
    base = [c for c in lp.constraint_layout if c.box is None]
    assert [c.base_offset for c in base] == _starts([c.count for c in base])
    assert sum(c.count for c in base) == lp.nh_base
    boxed = [j for j, c in enumerate(lp.constraint_layout) if c.box is not None]
    assert boxed and all(lp.constraint_layout[j].base_offset is None and lp.plan.has(f"cset{j}_val")
                         for j in boxed)
    assert all(lp.plan.has(f"cset{j}_viol") == c.measured for j, c in enumerate(lp.constraint_layout))


def test_generated_glue_indexes_kernels_by_the_plans_enum(tmp_path):
    folder = codegen.generate(cart("cart_enum"), tmp_path)
    src = (folder / "cart_enum_solver.c").read_text()
    assert not re.findall(r"\b(?:arg|res)\[\d+\] =", src)  # a slot set by a literal index
    enum = dict((n, int(v)) for n, v in re.findall(r"\b((?:ARG|RES)_[A-Z_]+) = (\d+),", src))
    want = {f"ARG_STAGE_{n}".upper(): i for i, n in enumerate(STAGE_INPUTS)}
    for kind, sig in SIGNATURES.items():
        want.update({f"ARG_{kind}_{n}".upper(): i for i, n in enumerate(sig.inputs)})
        want.update({f"RES_{kind}_{n}".upper(): i for i, n in enumerate(sig.outputs)})
    assert enum == want
    used = set(re.findall(r"\b(?:arg|res)\[((?:ARG|RES)_[A-Z_]+)\]", src))
    assert used and used <= set(want)
