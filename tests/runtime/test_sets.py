"""The constraint sets of codegen.sets and their C projections (runtime_c/mpc_sets.c).

Oracles: Clarabel solving min ||w - v||^2 s.t. w in the set (the numpy reference must agree to
1e-7 relative to the scale); the numpy reference for the C functions (1e-12, and bit for bit on
interior and boundary points); exact power-of-two rescalings for huge and tiny entries (the
projection of 2^k v onto the set scaled by 2^k is 2^k times the projection of v, bit for bit,
which fails at once if a norm overflows or underflows); closed forms for a few hand-made points.
"""
from __future__ import annotations

import math
import re
import subprocess

import casadi as ca
import numpy as np
import pytest

import codegen
from codegen import sets
from codegen.errors import ProblemError
from codegen.sets import Ball2, BallInf, BoxIntersection, Halfspace, Rectangle, SecondOrderCone

from support import set_driver
from support import RUNTIME, cc_compile

clarabel = pytest.importorskip("clarabel")
sp = pytest.importorskip("scipy.sparse")

INF = math.inf
EPS = np.finfo(float).eps
KINDS = ["rectangle", "ball2", "ballinf", "halfspace", "soc", "ball2box", "halfbox"]
PER_SIDE = 100  # random points inside and outside, per kind


# ------------------------------------------------------------------ seeded instances and points

def instances(kind: str, rng) -> list:
    """A few sets of the kind, of dimensions 1 .. 6 (2 .. 6 for the cone), sized."""
    out = []
    for k in range(6):
        n = k + 2 if kind == "soc" else k + 1
        if kind == "rectangle":
            lo = rng.uniform(-3, 1, n)
            hi = lo + rng.uniform(0, 4, n)
            if n >= 2:
                lo[0], hi[-1] = -INF, INF  # open sides
            if n >= 3:
                hi[1] = lo[1]  # a pinned entry
            out.append(Rectangle(list(lo), list(hi)))
        elif kind in ("ball2", "ballinf"):
            cls = Ball2 if kind == "ball2" else BallInf
            c = None if k % 2 == 0 else list(rng.uniform(-5, 5, n))
            out.append(cls(c, float(rng.uniform(0.2, 3.0))).sized(n, "test"))
        elif kind == "halfspace":
            w = rng.normal(size=n)
            if n >= 3:
                w[1] = 0.0
            out.append(Halfspace(list(w), float(rng.uniform(-2, 2))))
        elif kind in ("ball2box", "halfbox"):
            # a box with open sides and a pinned entry around a point q of it, and a ball or halfspace
            # through q's neighbourhood that cuts the box
            c = None if k % 2 == 0 else list(rng.uniform(-1, 1, n))
            q = np.zeros(n) if c is None else np.array(c)
            lo = q - rng.uniform(0.2, 1.5, n)
            hi = q + rng.uniform(0.2, 1.5, n)
            if n >= 2:
                lo[0], hi[-1] = -INF, INF
            if n >= 4:
                lo[2] = hi[2] = q[2]
            if kind == "ball2box":
                inner = Ball2(c, float(rng.uniform(0.3, 2.0)))
            else:
                w = rng.normal(size=n)
                if n >= 3:
                    w[1] = 0.0
                inner = Halfspace(list(w), float(w @ q + rng.uniform(-0.1, 1.0) * np.linalg.norm(w)))
            out.append(BoxIntersection(inner, list(lo), list(hi)))
        else:
            out.append(SecondOrderCone([0.3, 1.0, 2.5][k % 3]).sized(n, "test"))
    return out


def random_points(kind: str, seed: int = 11):
    """[(set, v, inside)]: PER_SIDE points inside and PER_SIDE outside, over the kind's instances."""
    rng = np.random.default_rng(seed)
    insts = instances(kind, rng)
    got = {True: [], False: []}
    i = 0
    while min(len(got[True]), len(got[False])) < PER_SIDE:
        s = insts[i % len(insts)]
        i += 1
        n = s.dim
        base = np.zeros(n)
        inner = s.inner if isinstance(s, BoxIntersection) else s
        if isinstance(inner, (Ball2, BallInf)) and inner.center is not None:
            base = np.array(inner.center)
        scale = 10 ** rng.uniform(-1, 1)
        v = base + scale * rng.normal(size=n)
        if isinstance(s, SecondOrderCone) and rng.random() < 0.5:
            v[-1] = abs(v[-1]) * 3  # more points inside the cone
        inside = s.contains(v)
        if len(got[inside]) < PER_SIDE:
            got[inside].append((s, v, inside))
    return got[True] + got[False]


@pytest.fixture(scope="module")
def points():
    return {kind: random_points(kind) for kind in KINDS}


@pytest.fixture(scope="module")
def driver(tmp_path_factory):
    return set_driver.build(tmp_path_factory.mktemp("sets") / "sets_driver")


def scale_of(s: sets.Set, v) -> float:
    """The scale errors are measured against: the point's and the set's magnitudes."""
    m = [1.0, float(np.max(np.abs(v)))]
    if isinstance(s, BoxIntersection):
        m += [abs(x) for x in s.lower + s.upper if math.isfinite(x)]
        s = s.inner
    if isinstance(s, (Ball2, BallInf)):
        m += [s.radius] + (list(map(abs, s.center)) if s.center else [])
    if isinstance(s, Rectangle):
        m += [abs(x) for x in s.lower + s.upper if math.isfinite(x)]
    if isinstance(s, Halfspace):
        m += [abs(s.offset) / max(map(abs, s.normal))]
    return max(m)


# ------------------------------------------------------------------ (a) numpy reference vs Clarabel

def clarabel_projection(s: sets.Set, v: np.ndarray) -> np.ndarray:
    """argmin ||w - v||^2 over w in s, by Clarabel (A w + slack = b, slack in the cone)."""
    n = v.size
    I = np.eye(n)
    if isinstance(s, BoxIntersection):
        # a pinned entry as an equality (zero cone: two opposite rows leave no interior and
        # Clarabel a few 1e-7 off), the box's rows (nonnegative cone), the ball's cone or the
        # halfspace's row
        eqs = [i for i in range(n) if s.lower[i] == s.upper[i]]
        Aeq, beq = I[eqs].reshape(len(eqs), n), np.array([s.lower[i] for i in eqs])
        rows, b = [], []
        for i in range(n):
            if i in eqs:
                continue
            if math.isfinite(s.upper[i]):
                rows.append(I[i]); b.append(s.upper[i])
            if math.isfinite(s.lower[i]):
                rows.append(-I[i]); b.append(-s.lower[i])
        inner = s.inner
        zc = [clarabel.ZeroConeT(len(eqs))] if eqs else []
        if isinstance(inner, Halfspace):
            rows.append(np.array(inner.normal)); b.append(inner.offset)
            A, b = np.vstack([Aeq, np.array(rows)]), np.concatenate([beq, b])
            cones = zc + [clarabel.NonnegativeConeT(len(rows))]
        else:
            c = np.zeros(n) if inner.center is None else np.array(inner.center)
            nb = len(b)
            A = np.vstack([Aeq, np.array(rows).reshape(nb, n), np.zeros((1, n)), -I])
            b = np.concatenate([beq, b, [inner.radius], -c])
            cones = zc + ([clarabel.NonnegativeConeT(nb)] if nb else []) + [clarabel.SecondOrderConeT(n + 1)]
    elif s.is_box():
        lo, hi = s.box(n)
        rows, b = [], []
        for i in range(n):
            if math.isfinite(hi[i]):
                rows.append(I[i]); b.append(hi[i])
            if math.isfinite(lo[i]):
                rows.append(-I[i]); b.append(-lo[i])
        if not rows:
            return v.copy()
        A, b, cones = np.array(rows), np.array(b), [clarabel.NonnegativeConeT(len(b))]
    elif isinstance(s, Ball2):
        c = np.zeros(n) if s.center is None else np.array(s.center)
        # (r, w - c) in the second-order cone
        A = np.vstack([np.zeros((1, n)), -I])
        b = np.concatenate([[s.radius], -c])
        cones = [clarabel.SecondOrderConeT(n + 1)]
    elif isinstance(s, Halfspace):
        A, b, cones = np.array([s.normal]), np.array([s.offset]), [clarabel.NonnegativeConeT(1)]
    elif isinstance(s, SecondOrderCone):
        # (a t, x) in the second-order cone
        A = np.zeros((n, n))
        A[0, n - 1] = -s.a
        A[1:, :n - 1] = -np.eye(n - 1)
        b, cones = np.zeros(n), [clarabel.SecondOrderConeT(n)]
    else:
        raise TypeError(s)
    # the tightest tolerance Clarabel reports Solved at (at 1e-12 and the default refinement, some
    # cone instances end AlmostSolved a few 1e-6 off)
    for tol in (1e-11, 1e-10, 1e-9, 1e-8, 1e-7):
        st = clarabel.DefaultSettings()
        st.verbose = False
        st.tol_gap_abs = st.tol_gap_rel = st.tol_feas = tol
        st.iterative_refinement_reltol = st.iterative_refinement_abstol = 1e-16
        st.iterative_refinement_max_iter = 50
        sol = clarabel.DefaultSolver(sp.csc_matrix(2 * I), -2 * v, sp.csc_matrix(A), b, cones, st).solve()
        if str(sol.status) == "Solved":
            return np.array(sol.x)
    raise AssertionError(f"Clarabel: {sol.status} on {s!r}, {v!r}")


@pytest.mark.parametrize("kind", KINDS)
def test_project_equals_clarabel(points, kind):
    """The numpy projection equals Clarabel's on 100 points inside and 100 outside, to 1e-7."""
    worst = 0.0
    pts = points[kind]
    assert sum(1 for *_, ins in pts if ins) >= PER_SIDE and sum(1 for *_, ins in pts if not ins) >= PER_SIDE
    for s, v, inside in pts:
        p = s.project(v)
        w = clarabel_projection(s, v)
        err = float(np.max(np.abs(p - w))) / scale_of(s, v)
        worst = max(worst, err)
        if isinstance(s, BoxIntersection) and err >= 1e-7:
            # a ball or halfspace tangent to a box face: Clarabel's interior point stops up to 1e-6
            # short; ours must then be at least as close to v (and feasible, below), and the KKT
            # test below checks it on its own
            assert float(np.sum((p - v) ** 2)) <= float(np.sum((w - v) ** 2)) and err < 1e-5, (s, v, p, w)
        else:
            assert err < 1e-7, (s, v, p, w)
        # the projection is in the set, and the distance is the length of the step
        assert s.contains(p), (s, v, p)
        assert s.distance(v) == pytest.approx(float(np.linalg.norm(v - p)), rel=1e-9, abs=1e-12 * scale_of(s, v))
        if inside:
            assert p.tobytes() == v.tobytes() and s.distance(v) == 0.0
        else:
            assert s.distance(v) > 0.0
    print(f"{kind}: worst |numpy - clarabel| / scale = {worst:.1e}")


@pytest.mark.parametrize("kind", ["ball2box", "halfbox"])
def test_box_intersection_meets_kkt(points, kind):
    """A ball or halfspace with a box: the projection p meets the KKT conditions, checked with
    numpy alone: p in the box, g(p) = ||p - c|| - r or w'p - b <= 0 (to rounding), and with the
    multiplier lam >= 0 fitted on the free entries, v - p - lam grad g(p) is zero on the free
    entries, <= 0 at a lower bound, >= 0 at an upper bound; lam = 0 where g(p) < 0."""
    active = 0
    for s, v, _ in points[kind]:
        p = s.project(v)
        sc = scale_of(s, v)
        lo, hi = np.array(s.lower), np.array(s.upper)
        assert np.all(p >= lo) and np.all(p <= hi)
        if isinstance(s.inner, Ball2):
            c = np.array(s.inner._c(s.dim))
            g, grad = float(np.linalg.norm(p - c)) - s.inner.radius, p - c
        else:
            wn = np.array(s.inner.normal)
            g, grad = float(wn @ p) - s.inner.offset, wn
        assert g <= 1e-14 * sc * max(1.0, float(np.max(np.abs(grad)))), (s, v, p, g)
        r = v - p
        free = (p > lo) & (p < hi)
        tight = g >= -1e-12 * sc * max(1.0, float(np.max(np.abs(grad))))
        if tight and np.any(free & (grad != 0)):
            lam = float(r[free] @ grad[free]) / float(grad[free] @ grad[free])
            active += 1
        else:
            lam = 0.0  # the set's constraint inactive (or no free entry moves it): the box alone
        assert lam >= -1e-12, (s, v, lam)
        res = r - lam * grad
        tol = 1e-9 * sc
        pinned = lo == hi  # either sign
        assert np.all(np.abs(res[free]) <= tol), (s, v, p, res)
        assert np.all(res[(p == lo) & ~pinned] <= tol) and np.all(res[(p == hi) & ~pinned] >= -tol), (s, v, p, res)
    print(f"{kind}: KKT met on {len(points[kind])} points, the set's constraint active at {active}")
    assert active >= 20, active


# ------------------------------------------------------------------ (b) C functions vs numpy

@pytest.mark.parametrize("kind", KINDS)
def test_c_equals_numpy(points, driver, kind):
    """The C projection equals the numpy reference to 1e-12 relative on the same points; points
    inside come back bit for bit; projected points are fixed points (to a few ulps of the scale)."""
    pts = points[kind]
    res, _ = set_driver.run_lines(driver, [set_driver.line(s, v) for s, v, _ in pts])
    same_bits = 0
    projected = []
    for (s, v, inside), (rc, out) in zip(pts, res):
        assert rc == 0
        p = s.project(v)
        assert np.max(np.abs(out - p)) <= 1e-12 * scale_of(s, v), (s, v, out, p)
        same_bits += out.tobytes() == p.tobytes()
        if inside:
            assert out.tobytes() == v.tobytes(), (s, v, out)
        projected.append((s, out))
    # projecting the projections again: unchanged, up to rounding of the scale
    res2, _ = set_driver.run_lines(driver, [set_driver.line(s, p) for s, p in projected])
    fixed = 0
    for (s, p), (rc, out) in zip(projected, res2):
        assert np.max(np.abs(out - p)) <= 8 * EPS * scale_of(s, p), (s, p, out)
        fixed += out.tobytes() == p.tobytes()
    print(f"{kind}: C == numpy bit for bit on {same_bits}/{len(pts)}; fixed points bit for bit {fixed}/{len(pts)}")


def boundary_points():
    """(set, v) with v exactly on the boundary (exact in binary arithmetic) or in the interior."""
    out = []
    r = Rectangle([-1.0, 0.0, -INF], [2.0, 0.0, 0.5])
    out += [(r, [-1.0, 0.0, 0.5]), (r, [2.0, 0.0, -1e300]), (r, [0.25, 0.0, 0.0])]
    for c in (None, [1.0, -2.0, 0.5]):
        cc = np.zeros(3) if c is None else np.array(c)
        b2, bi = Ball2(c, 5.0).sized(3, "t"), BallInf(c, 0.75).sized(3, "t")
        out += [(b2, cc + [5.0, 0.0, 0.0]), (b2, cc + [0.0, -5.0, 0.0]), (b2, cc + [3.0, 0.0, 4.0]),
                (b2, cc + [0.0, -4.0, -3.0]), (b2, cc + [1.0, 2.0, -2.0]), (b2, cc)]
        lo, hi = bi.box(3)
        out += [(bi, lo), (bi, hi), (bi, [lo[0], cc[1], hi[2]]), (bi, cc + 0.5)]
    out += [(Ball2(None, 0.0).sized(2, "t"), [0.0, 0.0])]
    h = Halfspace([1.0, -2.0, 0.5], 1.5)  # v0 - 2 v1 + 0.5 v2 = 1.5
    out += [(h, [1.5, 0.0, 0.0]), (h, [0.5, -0.25, 1.0]), (h, [-3.0, -3.0, -3.0]), (h, [0.0, 0.0, 0.0]),
            (Halfspace([0.0, 3.0], -6.0), [7.0, -2.0])]
    for a, pts in ((1.0, [[3.0, 4.0, 5.0], [0.0, 0.0, 0.0], [0.0, 0.0, 2.0], [-5.0, 0.0, 5.0], [1.0, 1.0]]),
                   (2.0, [[3.0, 4.0, 2.5], [-8.0, 6.0, 5.0], [0.5, 0.5]]),
                   (0.5, [[1.5, -2.0, 5.0], [0.0, 1.0]])):
        out += [(SecondOrderCone(a), p) for p in pts]
    return [(s, np.array(v, float)) for s, v in out]


def test_c_boundary_and_interior_points_unchanged_bitwise(driver):
    """Points exactly on the boundary, and interior points, come back bit for bit (C and numpy)."""
    pts = boundary_points()
    res, _ = set_driver.run_lines(driver, [set_driver.line(s, v) for s, v in pts])
    for (s, v), (rc, out) in zip(pts, res):
        assert rc == 0
        assert out.tobytes() == v.tobytes(), (s, v, out)
        assert s.project(v).tobytes() == v.tobytes(), (s, v)
        assert s.distance(v) == 0.0 and s.contains(v)
    # and just outside the boundary, by far more than rounding: moved
    outside = [(s, v * (1 + 1e-9) + 1e-9 * np.sign(v)) for s, v in pts
               if isinstance(s, Ball2) and s.center is None and s.radius > 0 and np.linalg.norm(v) == s.radius]
    assert len(outside) == 4
    res, _ = set_driver.run_lines(driver, [set_driver.line(s, v) for s, v in outside])
    for (s, v), (rc, out) in zip(outside, res):
        assert out.tobytes() != v.tobytes() and not s.contains(v)
        assert np.linalg.norm(out) == pytest.approx(s.radius, rel=4 * EPS)


def scaled(s: sets.Set, f: float) -> sets.Set:
    """The set f * s (f a power of two, so that the scaling is exact)."""
    if isinstance(s, Rectangle):
        return Rectangle([f * x for x in s.lower], [f * x for x in s.upper])
    if isinstance(s, (Ball2, BallInf)):
        return type(s)(None if s.center is None else [f * x for x in s.center], f * s.radius).sized(s.dim, "t")
    if isinstance(s, Halfspace):
        return Halfspace(s.normal, f * s.offset)
    if isinstance(s, BoxIntersection):
        return BoxIntersection(scaled(s.inner, f), [f * x for x in s.lower], [f * x for x in s.upper])
    return s


@pytest.mark.parametrize("k", [500, 660, -500, -660])
def test_huge_and_tiny_entries_scale_exactly(points, driver, k):
    """With entries near 1e150 / 1e200 (k = 500, 660) and 1e-150 / 1e-200 (k = -500, -660): the
    projection of 2^k v onto 2^k S is 2^k P_S(v), bit for bit, in C and numpy."""
    f = 2.0 ** k
    cases = []
    for kind in KINDS:
        for s, v, _ in points[kind][::10]:
            cases.append((s, v, scaled(s, f), f * v))
    # a halfspace whose normal is huge or tiny (the same set)
    for s, v, _ in points["halfspace"][::10]:
        cases.append((s, v, Halfspace([f * x for x in s.normal], f * s.offset), v))
    lines = [set_driver.line(s, v) for s, v, _, _ in cases] + [set_driver.line(S, V) for _, _, S, V in cases]
    res, _ = set_driver.run_lines(driver, lines)
    base, big = res[:len(cases)], res[len(cases):]
    for (s, v, S, V), (_, p), (rc, P) in zip(cases, base, big):
        assert rc == 0
        want = p * (f if V is not v else 1.0)
        assert np.all(np.isfinite(P)), (S, V, P)
        assert P.tobytes() == want.tobytes(), (S, V, P, want)
        assert S.project(V).tobytes() == want.tobytes(), (S, V)


def test_closed_forms_huge_and_tiny(driver):
    """A few projections of huge and tiny points, by hand."""
    r2 = 1 / math.sqrt(2)
    cases = [
        (Ball2(None, 1.0), [1e200, 1e200], [r2, r2]),
        (Ball2(None, 1e-200), [3e-200, -4e-200], [0.6e-200, -0.8e-200]),
        (Ball2([1e150, 0.0], 1e150), [1e150, 5e150], [1e150, 1e150]),
        (Halfspace([1e200, 1e200], 1e200), [1e150, 0.0], [(1e150 + 1) / 2, -(1e150 - 1) / 2]),
        (Halfspace([1e-200, 0.0], 0.0), [3.0, 4.0], [0.0, 4.0]),
        (SecondOrderCone(1.0), [1e200, 0.0, -1e199], [0.45e200, 0.0, 0.45e200]),
        (SecondOrderCone(1.0), [3e-200, 4e-200, 0.0], [1.5e-200, 2e-200, 2.5e-200]),
        (SecondOrderCone(1e200), [1.0, -1e-190], [1.0, 1e-200]),   # almost the halfspace t >= 0
        (SecondOrderCone(1e-200), [3.0, 4.0, 1.0], [0.6e-200, 0.8e-200, 1.0]),  # almost the ray x = 0
        (BallInf(None, 1e-300), [1e300, -1e-301], [1e-300, -1e-301]),
        (SecondOrderCone(2.0), [0.0, 0.0, -3.0], [0.0, 0.0, 0.0]),  # the polar cone
        (SecondOrderCone(1.0), [3.0, 4.0, -5.0], [0.0, 0.0, 0.0]),  # its boundary
        (SecondOrderCone(2.0), [3.0, 4.0, 0.0], [2.4, 3.2, 2.0]),  # beta = (a ||x|| + t) / (1 + a^2) = 2
    ]
    res, _ = set_driver.run_lines(driver, [set_driver.line(s, v) for s, v, _ in cases])
    for (s, v, want), (rc, out) in zip(cases, res):
        assert rc == 0
        np.testing.assert_allclose(out, want, rtol=1e-14, atol=0, err_msg=repr(s))
        np.testing.assert_allclose(s.project(v), want, rtol=1e-14, atol=0, err_msg=repr(s))


def test_non_finite_input(driver):
    """A NaN never comes out as a finite point: per entry for the boxes, every entry otherwise."""
    nan = math.nan
    cases = [
        (Rectangle([-1.0, -1.0], [1.0, 1.0]), [nan, 5.0], [nan, 1.0]),
        (Rectangle([-1.0, -1.0], [1.0, 1.0]), [-INF, INF], [-1.0, 1.0]),
        (BallInf(None, 1.0), [nan, -3.0], [nan, -1.0]),
        (Ball2(None, 1.0), [nan, 0.0], [nan, nan]),
        (Ball2(None, 1.0), [INF, 0.0], [nan, nan]),
        (Ball2([1.0, 1.0], 1.0), [1.0, nan], [nan, nan]),
        (Halfspace([1.0, 1.0], 0.0), [nan, -5.0], [nan, nan]),
        (Halfspace([1.0, 1.0], 0.0), [INF, 0.0], [nan, nan]),
        (Halfspace([1.0, 1.0], 0.0), [-INF, 0.0], [-INF, 0.0]),  # inside
        (SecondOrderCone(), [nan, 1.0], [nan, nan]),
        (SecondOrderCone(), [0.0, nan], [nan, nan]),
        (SecondOrderCone(), [INF, 1.0], [nan, nan]),
        (SecondOrderCone(), [1.0, INF], [1.0, INF]),  # inside
        (SecondOrderCone(), [1.0, -INF], [0.0, 0.0]),  # the polar cone
        (BoxIntersection(Ball2(None, 1.0), [-1.0, -0.5], [1.0, 0.5]), [nan, 0.0], [nan, nan]),
        (BoxIntersection(Halfspace([1.0, 1.0], 0.0), [-1.0, -0.5], [1.0, 0.5]), [0.0, nan], [nan, nan]),
    ]
    res, _ = set_driver.run_lines(driver, [set_driver.line(s, v) for s, v, _ in cases])
    for (s, v, want), (rc, out) in zip(cases, res):
        assert rc == 0
        np.testing.assert_array_equal(out, want, err_msg=f"{s} {v}")
        np.testing.assert_array_equal(s.project(v), want, err_msg=f"{s} {v}")
        if any(map(math.isnan, v)):
            assert math.isnan(s.distance(v)) and not s.contains(v) and not s.contains(v, tol=1e300)
        elif np.array_equal(want, v):
            assert s.distance(v) == 0.0 and s.contains(v)
        else:
            assert s.distance(v) == INF and not s.contains(v, tol=1e300)


def test_c_bad_arguments_leave_v_alone(driver):
    """Bad arguments: -1, and v as it was."""
    one = set_driver.hx(1.0)
    lines = [f"ball2o 2 {set_driver.hx(-1.0)} {one} {one}", f"ball2o 2 nan {one} {one}",
             f"ball2o 2 inf {one} {one}", f"ballinfo 1 {set_driver.hx(-0.5)} {one}",
             f"half 2 0 0 {one} {one} {one}", f"half 2 nan 1 {one} {one} {one}",
             f"half 1 1 inf {one}", f"soc 2 0 {one} {one}", f"soc 2 nan {one} {one}",
             f"soc 1 1 {one}", "ball2o 0 1", "box 0", "soc -1 1", "ballinfo -3 1",
             f"ball2boxo 1 {set_driver.hx(-1.0)} 0 {one} {one}", f"ball2boxo 1 inf 0 {one} {one}",
             f"halfbox 1 0 0 0 {one} {one}", f"halfbox 1 1 inf 0 {one} {one}", "ball2boxo 0 1", "halfbox -2 1"]
    res, _ = set_driver.run_lines(driver, lines)
    for ln, (rc, out) in zip(lines, res):
        assert rc == -1, ln
        assert np.all(out == 1.0), ln
    res = subprocess.run([str(driver)], input="nullv 1\n", capture_output=True, text=True, timeout=60)
    assert res.stdout.split() == ["-1"] * 7


# ------------------------------------------------------------------ (c) constructor errors

@pytest.mark.parametrize("make,msg", [
    (lambda: Ball2(None, -1.0), "Ball2: radius must be a finite number >= 0, got -1.0"),
    (lambda: Ball2(None, math.nan), "Ball2: radius must be a finite number >= 0, got nan"),
    (lambda: Ball2(None, INF), "Ball2: radius must be a finite number >= 0, got inf"),
    (lambda: Ball2(None, True), "Ball2: radius must be a finite number >= 0, got True"),
    (lambda: Ball2(None, "1"), "Ball2: radius must be a finite number >= 0, got '1'"),
    (lambda: Ball2([0.0, math.nan], 1.0), "Ball2: center[1] must be a finite number, got nan"),
    (lambda: Ball2([0.0, INF], 1.0), "Ball2: center[1] must be a finite number, got inf"),
    (lambda: Ball2([0.0, False], 1.0), "Ball2: center[1] must be a finite number, got False"),
    (lambda: Ball2("ab", 1.0), "Ball2: center must be a sequence of numbers, got 'ab'"),
    (lambda: Ball2([], 1.0), "Ball2: center must not be empty"),
    (lambda: BallInf(None, -2), "BallInf: radius must be a finite number >= 0, got -2"),
    (lambda: BallInf([1.0], np.float64(-0.5)), "BallInf: radius must be a finite number >= 0, got -0.5"),
    (lambda: BallInf(5.0, 1.0), "BallInf: center must be a sequence of numbers, got 5.0"),
    (lambda: Halfspace([0.0, 0.0], 1.0), "Halfspace: normal must not be zero"),
    (lambda: Halfspace([1.0, math.nan], 1.0), "Halfspace: normal[1] must be a finite number, got nan"),
    (lambda: Halfspace([1.0], INF), "Halfspace: offset must be a finite number, got inf"),
    (lambda: Halfspace([1.0], "0"), "Halfspace: offset must be a finite number, got '0'"),
    (lambda: Halfspace([True], 0.0), "Halfspace: normal[0] must be a finite number, got True"),
    (lambda: Rectangle([0.0, 0.0, 3.0], [1.0, 1.0, 1.0]),
     "Rectangle: lower[2] = 3.0 > upper[2] = 1.0 (the set is empty)"),
    (lambda: Rectangle(2.0, 1.0), "Rectangle: lower = 2.0 > upper = 1.0 (the set is empty)"),
    (lambda: Rectangle([0.0, 0.0], [1.0]), "Rectangle: lower has 2 entries but upper has 1"),
    (lambda: Rectangle([0.0, math.nan], [1.0, 1.0]), "Rectangle: lower[1] must be a number (not NaN), got nan"),
    (lambda: Rectangle([0.0], ["1"]), "Rectangle: upper[0] must be a number (not NaN), got '1'"),
    (lambda: Rectangle(False, 1.0), "Rectangle: lower must be a sequence of numbers, got False"),
    (lambda: Rectangle([INF], [INF]), "Rectangle: lower[0] must be below +inf, got inf"),
    (lambda: Rectangle([-INF], [-INF]), "Rectangle: upper[0] must be above -inf, got -inf"),
    (lambda: SecondOrderCone(0), "SecondOrderCone: a must be a finite number > 0, got 0"),
    (lambda: SecondOrderCone(-1.0), "SecondOrderCone: a must be a finite number > 0, got -1.0"),
    (lambda: SecondOrderCone(math.nan), "SecondOrderCone: a must be a finite number > 0, got nan"),
    (lambda: SecondOrderCone(INF), "SecondOrderCone: a must be a finite number > 0, got inf"),
    (lambda: SecondOrderCone(True), "SecondOrderCone: a must be a finite number > 0, got True"),
    (lambda: BoxIntersection(SecondOrderCone(), [0.0, 0.0], [1.0, 1.0]),
     "BoxIntersection: the set must be a Ball2 or a Halfspace (their intersection with a box has an exact "
     "projection), got SecondOrderCone(a=1.0)"),
    (lambda: BoxIntersection(Ball2([3.0, 0.0], 1.0), [-1.0, -1.0], [1.0, 1.0]),
     "Ball2(center=[3.0, 0.0], radius=1.0) and the box [[-1.0, -1.0], [1.0, 1.0]] have no point in common "
     "(the intersection is empty)"),
    (lambda: BoxIntersection(Halfspace([1.0, 1.0], -2.5), [-1.0, -INF], [1.0, 1.0]), None),
    (lambda: BoxIntersection(Halfspace([1.0, 0.0], -2.5), [-1.0, -1.0], [1.0, INF]),
     "Halfspace(normal=[1.0, 0.0], offset=-2.5) and the box [[-1.0, -1.0], [1.0, inf]] have no point in "
     "common (the intersection is empty)"),
    (lambda: BoxIntersection(Ball2(None, 1.0), [0.0, 2.0], [1.0, 1.0]),
     "BoxIntersection: entry 1 needs lower <= upper, got [2.0, 1.0]"),
])
def test_constructor_errors(make, msg):
    if msg is None:  # a valid set (the open side makes the intersection non-empty)
        make()
        return
    with pytest.raises(ProblemError) as e:
        make()
    assert str(e.value) == msg


# ------------------------------------------------------------------ (d) dimensions

@pytest.mark.parametrize("s,n,msg", [
    (Ball2([0.0, 0.0], 1.0), 3, "input_set: Ball2 has dimension 2, but it applies to 3 numbers"),
    (BallInf([0.0], 1.0), 2, "input_set: BallInf has dimension 1, but it applies to 2 numbers"),
    (Halfspace([1.0, 2.0, 3.0], 0.0), 2, "input_set: Halfspace has dimension 3, but it applies to 2 numbers"),
    (Rectangle([0.0] * 4, [1.0] * 4), 3, "input_set: Rectangle has dimension 4, but it applies to 3 numbers"),
    (SecondOrderCone(2.0).sized(3, "x"), 4, "input_set: SecondOrderCone has dimension 3, but it applies to 4 numbers"),
    (SecondOrderCone(2.0), 1, "input_set: SecondOrderCone needs at least 2 numbers (v, t), but it applies to 1 numbers"),
    (Ball2(None, 1.0), 0, "input_set: Ball2 needs at least 1 number, but it applies to 0 numbers"),
])
def test_sized_mismatch(s, n, msg):
    with pytest.raises(ProblemError) as e:
        s.sized(n, "input_set")
    assert str(e.value) == msg


def test_sized_fixes_the_dimension():
    for s in (Ball2(None, 1.0), BallInf(None, 2.0), Rectangle(-1.0, 1.0), SecondOrderCone(0.5)):
        assert s.dim is None
        t = s.sized(4, "input_set")
        assert t.dim == 4 and s.dim is None and type(t) is type(s)
        with pytest.raises(ProblemError, match=r"^decision_set: .* has dimension 4, but it applies to 5 numbers$"):
            t.sized(5, "decision_set")
        assert t.sized(4, "x").dim == 4
    assert Rectangle(-1.0, [1.0, 2.0]).dim == 2 and Rectangle(-1.0, [1.0, 2.0]).lower == [-1.0, -1.0]
    assert Rectangle(-1.0, 1.0).sized(3, "x").box(3) == ([-1.0] * 3, [1.0] * 3)
    with pytest.raises(ProblemError, match="Ball2.project: Ball2 has dimension 2, but it applies to 3 numbers"):
        Ball2([0.0, 0.0], 1.0).project([1.0, 2.0, 3.0])


def test_boxes_and_reprs():
    assert BallInf([1.0, -2.0], 0.5).box(2) == ([0.5, -2.5], [1.5, -1.5])
    assert BallInf(None, 0.5).box(3) == ([-0.5] * 3, [0.5] * 3)
    assert Rectangle([-INF, 0.0], [1.0, INF]).box(2) == ([-INF, 0.0], [1.0, INF])
    for s in (Ball2(None, 1.0), Halfspace([1.0], 0.0), SecondOrderCone()):
        assert not s.is_box()
        with pytest.raises(ProblemError, match="is not a box"):
            s.box(1)
    assert repr(Ball2([1.0, 2.0], 3.0)) == "Ball2(center=[1.0, 2.0], radius=3.0)"
    assert repr(BallInf(None, 0.5)) == "BallInf(center=None, radius=0.5)"
    assert repr(Rectangle([-INF], [1.0])) == "Rectangle(lower=[-inf], upper=[1.0])"
    assert repr(Rectangle(-1, 1)) == "Rectangle(lower=-1.0, upper=1.0)"
    assert repr(Halfspace([1, -1], 2)) == "Halfspace(normal=[1.0, -1.0], offset=2.0)"
    assert repr(SecondOrderCone(2)) == "SecondOrderCone(a=2.0)"
    import json
    d = [s.as_dict() for s in (Rectangle([-INF, 0.0], [1.0, INF]), Ball2(None, 1.0), BallInf([1.0], 2.0),
                               Halfspace([1.0, 2.0], 3.0), SecondOrderCone(2.0).sized(3, "x"))]
    assert json.loads(json.dumps(d, allow_nan=False)) == d
    assert d[0] == {"kind": "rectangle", "dim": 2, "lower": [None, 0.0], "upper": [1.0, None]}
    assert d[4] == {"kind": "second_order_cone", "dim": 3, "a": 2.0}
    assert codegen.sets.Ball2 is Ball2 and "sets" in codegen.__all__


# ------------------------------------------------------------------ constraints g(v) <= 0

@pytest.mark.parametrize("kind", KINDS)
def test_constraints_describe_the_set(points, kind):
    """max g(v) <= 0 exactly on the points the set contains (away from the boundary)."""
    checked = 0
    for s, v, inside in points[kind]:
        x = ca.SX.sym("v", s.dim)
        g = ca.Function("g", [x], [s.constraints(x)])
        gv = np.array(g(v)).ravel()
        d = s.distance(v)
        if d > 1e-6 * scale_of(s, v):
            assert gv.max() > 0, (s, v)
        elif inside and (gv.size == 0 or s.distance(s.project(v) + 0) == 0.0):
            assert gv.size == 0 or gv.max() <= 1e-12 * scale_of(s, v) ** 2, (s, v, gv)
        checked += 1
    assert checked == len(points[kind])
    x = ca.SX.sym("v", 3)
    assert ca.Function("g", [x], [Rectangle([-INF] * 3, [INF] * 3).constraints(x)]).size1_out(0) == 0
    g = Rectangle([-1.0, -INF, 0.0], [1.0, 2.0, INF]).constraints(x)
    assert g.shape == (4, 1)
    np.testing.assert_array_equal(np.array(ca.Function("g", [x], [g])([0.5, 1.0, 3.0])).ravel(),
                                  [-0.5, -1.0, -1.5, -3.0])


# ------------------------------------------------------------------ (e) c_project

def test_c_project_text_compiles_and_matches(points, driver, tmp_path):
    """The declarations and statement of c_project, compiled into a program with the strict flags,
    give the numpy numbers (1e-12) and the direct calls' bits; the doubles around the block stay."""
    cases = []
    for kind in KINDS:
        cases += [(s, v) for s, v, _ in points[kind][::7]]
    cases += [(Rectangle([-INF, 0.1], [1 / 3, INF]), np.array([-1e300, -5.0])),
              (Ball2([0.1, 1e-300], 2 / 3), np.array([5.0, 7.0])), (SecondOrderCone(0.1), np.array([1.0, 2.0, 0.05]))]
    decls, calls = [], []
    for k, (s, v) in enumerate(cases):
        d, stmt = s.c_project("z + 1", v.size, f"set{k}")
        assert re.fullmatch(r"(static const double set\d+_[a-z]+\[\] = \{[^}]+\};\n?)*", d + ("\n" if d else "")), d
        assert stmt.startswith("mpc_project_") and stmt.endswith(");")
        decls.append(d)
        calls.append(f"        case {k}: {stmt} break;")
    src = tmp_path / "cproj.c"
    src.write_text("\n".join([
        "#include <math.h>", "#include <stdio.h>", "#include <stdlib.h>", '#include "mpc_sets.h"', *decls,
        "int main(void)", "{", "    int k, n, i;", "    double z[66];", "    char tok[128];",
        '    while (scanf("%d %d", &k, &n) == 2) {',
        "        z[0] = z[n + 1] = 7.0;",
        "        for (i = 0; i < n; ++i) {",
        '            if (scanf("%127s", tok) != 1) return 3;',
        "            z[i + 1] = strtod(tok, NULL);", "        }",
        "        switch (k) {", *calls, "        default: return 4;", "        }",
        '        printf("%d", z[0] == 7.0 && z[n + 1] == 7.0);',
        '        for (i = 0; i < n; ++i) printf(" %a", z[i + 1]);', '        printf("\\n");', "    }",
        "    return 0;", "}", ""]))
    exe = cc_compile([src, RUNTIME / "mpc_sets.c"], tmp_path / "cproj", extra=["-O2"], include=[RUNTIME])
    r = subprocess.run([str(exe)], input="".join(f"{k} {v.size} {' '.join(x.hex() for x in v)}\n"
                                                 for k, (_, v) in enumerate(cases)),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    got = [ln.split() for ln in r.stdout.splitlines()]
    assert len(got) == len(cases)
    direct, _ = set_driver.run_lines(driver, [set_driver.line(s, v) for s, v in cases])
    for (s, v), toks, (_, d) in zip(cases, got, direct):
        assert toks[0] == "1", "wrote outside the block"
        out = np.array([set_driver.parse_float(t) for t in toks[1:]])
        assert np.max(np.abs(out - s.project(v))) <= 1e-12 * scale_of(s, v), (s, v)
        assert out.tobytes() == d.tobytes(), (s, v)


def test_c_project_arguments():
    with pytest.raises(ProblemError, match="c_project: ident must be a C identifier, got '2x'"):
        Ball2(None, 1.0).c_project("z", 2, "2x")
    with pytest.raises(ProblemError, match="c_project: Halfspace has dimension 2, but it applies to 3 numbers"):
        Halfspace([1.0, 1.0], 0.0).c_project("z", 3, "h")
    assert Ball2(None, 0.1).c_project("u", 2, "b") == ("", "mpc_project_ball2(u, 2, NULL, 0.1);")
    assert Rectangle([-INF, 0], [1e300, INF]).c_project("z + 4", 2, "r") == (
        "static const double r_lo[] = {-HUGE_VAL, 0.0};\nstatic const double r_hi[] = {1e+300, HUGE_VAL};",
        "mpc_project_box(z + 4, 2, r_lo, r_hi);")
    assert SecondOrderCone(3).c_project("v", 3, "c") == ("", "mpc_project_soc(v, 3, 3.0);")
