"""Convex sets of inputs and decision variables, with exact Euclidean projections.

    from codegen.sets import Ball2, Rectangle
    s = Ball2(None, 2.0).sized(3, "input_set")
    s.project([3.0, 0.0, 0.0])          # array([2., 0., 0.])
    decls, stmt = s.c_project("z + 3", 3, "u_ball")

Each set has a numpy reference projection (:meth:`Set.project`), computed
with the same operations in the same order as its C counterpart in
``runtime_c/mpc_sets.c``; a smooth description ``g(v) <= 0`` for NLP
oracles (:meth:`Set.constraints`); and the C text that projects in place
(:meth:`Set.c_project`).

Rounding: a point within a few units of rounding of the set is taken as
inside and left exactly as it is (the slack is ``4 DBL_EPSILON`` times the
size of the quantities compared, given on each class), so points on the
boundary stay there bit for bit and projecting twice changes nothing more.
:meth:`Set.distance` is 0 and :meth:`Set.contains` true on those points.

Non-finite input: the box projections (:class:`Rectangle`, :class:`BallInf`)
work entry by entry (a NaN stays NaN, an infinity goes to its bound); the
others make every entry NaN when the point holds a NaN, or an infinity whose
projection they do not define. ``distance`` is then NaN and ``contains``
false: a NaN never passes as a point inside.
"""
from __future__ import annotations

import math
import re
import sys
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import casadi as ca
import numpy as np

from .errors import ProblemError

__all__ = ["Set", "Rectangle", "Ball2", "BallInf", "Halfspace", "SecondOrderCone", "BoxIntersection"]

#: relative slack of the inside tests, as SET_SLACK in runtime_c/mpc_sets.c
SLACK = 4.0 * sys.float_info.epsilon
_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


# ------------------------------------------------------------------ validation and C text helpers

def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, (bool, np.bool_))


def _show(x: Any) -> str:
    """x for a message: numpy scalars as plain Python numbers."""
    return repr(x.item() if isinstance(x, np.generic) else x)


def _number(x: Any, setname: str, field: str, rule: str, ok: Callable[[float], bool]) -> float:
    """float(x) if x is a real number (not bool) with ok(x) true, else a ProblemError."""
    if not _is_number(x) or math.isnan(float(x)) or not ok(float(x)):
        raise ProblemError(f"{setname}: {field} must be {rule}, got {_show(x)}")
    return float(x)


def _vector(x: Any, setname: str, field: str, finite: bool) -> List[float]:
    """A non-empty sequence of real numbers (no NaN; no infinity when finite) as a list of floats."""
    if isinstance(x, (str, bytes)) or not hasattr(x, "__len__") or not hasattr(x, "__iter__"):
        raise ProblemError(f"{setname}: {field} must be a sequence of numbers, got {x!r}")
    if isinstance(x, np.ndarray) and x.ndim != 1:
        raise ProblemError(f"{setname}: {field} must be one-dimensional, got shape {x.shape}")
    out = []
    for i, e in enumerate(x):
        if not _is_number(e) or math.isnan(float(e)) or (finite and math.isinf(float(e))):
            rule = "a finite number" if finite else "a number (not NaN)"
            raise ProblemError(f"{setname}: {field}[{i}] must be {rule}, got {_show(e)}")
        out.append(float(e))
    if not out:
        raise ProblemError(f"{setname}: {field} must not be empty")
    return out


def _project_box(v: np.ndarray, lo: Sequence[float], hi: Sequence[float]) -> np.ndarray:
    """v clipped to [lo, hi] entry by entry, in place (as mpc_project_box: NaN stays NaN)."""
    for i in range(v.size):
        if v[i] < lo[i]:
            v[i] = lo[i]
        elif v[i] > hi[i]:
            v[i] = hi[i]
    return v


def c_double(v: float) -> str:
    """A double as exact C text (repr round-trips); infinities as HUGE_VAL / -HUGE_VAL."""
    v = float(v)
    if math.isnan(v):
        raise ProblemError("a NaN cannot be rendered into C")
    if math.isinf(v):
        return "HUGE_VAL" if v > 0 else "-HUGE_VAL"
    r = repr(v)
    if "e" not in r and "." not in r:
        r += ".0"
    return r


def _c_array(name: str, values: Sequence[float]) -> str:
    return f"static const double {name}[] = {{{', '.join(c_double(v) for v in values)}}};"


def _json_float(v: float) -> Optional[float]:
    """A float for strict JSON: None for an infinity (no bound on that side)."""
    return None if math.isinf(v) else v


def _norm2(d: Sequence[float]) -> float:
    """||d||_2 scaled by its largest entry, as norm2() in runtime_c/mpc_sets.c (same order)."""
    m = 0.0
    for x in d:
        a = abs(x)
        if a > m or a != a:
            m = a
    if m != m or m == 0.0 or m == math.inf:
        return m
    s = 0.0
    for x in d:
        q = x / m
        s += q * q
    return m * math.sqrt(s)


def _as_point(v: Any) -> np.ndarray:
    """v as a new one-dimensional float array."""
    return np.array(v, dtype=float).reshape(-1)


# ------------------------------------------------------------------ the base class

class Set:
    """A closed convex set of R^dim (dim None: of any dimension, fixed by :meth:`sized`)."""

    #: dimension, or None when the set applies to any number of entries
    dim: Optional[int] = None

    @property
    def name(self) -> str:
        """The set's class name, for messages."""
        return type(self).__name__

    # -- dimension
    def _min_dim(self) -> int:
        return 1

    def _with_dim(self, n: int) -> "Set":
        """A copy of dimension n (n already checked against dim)."""
        raise NotImplementedError

    def sized(self, n: int, what: str) -> "Set":
        """This set fixed to dimension n; a ProblemError naming `what` when it does not apply to n numbers."""
        if not isinstance(n, (int, np.integer)) or isinstance(n, bool):
            raise ProblemError(f"{what}: the dimension must be an integer, got {n!r}")
        n = int(n)
        if self.dim is not None and self.dim != n:
            raise ProblemError(f"{what}: {self.name} has dimension {self.dim}, but it applies to {n} numbers")
        if n < self._min_dim():
            need = "at least 2 numbers (v, t)" if self._min_dim() == 2 else "at least 1 number"
            raise ProblemError(f"{what}: {self.name} needs {need}, but it applies to {n} numbers")
        return self._with_dim(n)

    def _point(self, v: Any, method: str) -> Tuple[np.ndarray, "Set"]:
        """v as a float array, and this set sized to it."""
        a = _as_point(v)
        return a, self.sized(a.size, f"{self.name}.{method}")

    # -- numerics (numpy reference of the C projections)
    def project(self, v: Any) -> np.ndarray:
        """The Euclidean projection of v onto the set (a new array), as the C function computes it."""
        a, s = self._point(v, "project")
        return s._project(a.copy())

    def _project(self, v: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def distance(self, v: Any) -> float:
        """Euclidean distance from v to the set, in the set's units: 0 inside (up to rounding), NaN for NaN."""
        a, s = self._point(v, "distance")
        return s._distance(a)

    def _distance(self, v: np.ndarray) -> float:
        return _norm2(list(v - self._project(v.copy())))

    def contains(self, v: Any, tol: float = 0.0) -> bool:
        """True when v lies within `tol` of the set (points the projection leaves unchanged count as inside)."""
        tol = _number(tol, f"{self.name}.contains", "tol", "a number >= 0", lambda x: x >= 0)
        d = self.distance(v)
        return bool(d <= tol)

    # -- boxes
    def is_box(self) -> bool:
        """True when the set is a box lower <= v <= upper (then :meth:`box` gives the bounds)."""
        return False

    def box(self, n: int) -> Tuple[List[float], List[float]]:
        """(lower, upper) of a box set of dimension n (infinities for missing sides)."""
        raise ProblemError(f"{self.name} is not a box")

    # -- symbolic and C forms
    def constraints(self, v: ca.SX) -> ca.SX:
        """A column g(v) with the set = {v : g(v) <= 0}, smooth where possible (for NLP oracles)."""
        v = self._sym(v)
        return self.sized(v.numel(), f"{self.name}.constraints")._constraints(v)

    @staticmethod
    def _sym(v: Any) -> ca.SX:
        if not isinstance(v, (ca.SX, ca.MX, ca.DM)):
            raise ProblemError(f"constraints: v must be a CasADi column, got {type(v).__name__}")
        if v.shape[1] != 1 and v.shape[0] != 1:
            raise ProblemError(f"constraints: v must be a vector, got shape {v.shape}")
        return v if v.shape[1] == 1 else v.T

    def _constraints(self, v: ca.SX) -> ca.SX:
        raise NotImplementedError

    def c_project(self, ptr: str, n: int, ident: str) -> Tuple[str, str]:
        """C text projecting the n contiguous doubles at C expression `ptr` in place.

        Returns (declarations, statement): the declarations are ``static const double
        <ident>_...[] = {...};`` lines of the set's data (may be empty), the statement calls the
        runtime's mpc_project_* function (runtime/mpc_sets.h).
        """
        if not isinstance(ident, str) or not _IDENT.match(ident):
            raise ProblemError(f"c_project: ident must be a C identifier, got {ident!r}")
        if not isinstance(ptr, str) or not ptr.strip():
            raise ProblemError(f"c_project: ptr must be a C expression, got {ptr!r}")
        return self.sized(n, "c_project")._c_project(ptr, int(n), ident)

    def _c_project(self, ptr: str, n: int, ident: str) -> Tuple[str, str]:
        raise NotImplementedError

    def as_dict(self) -> Dict[str, Any]:
        """JSON-able description (kind and data; None stands for an infinite bound)."""
        raise NotImplementedError


# ------------------------------------------------------------------ boxes

class Rectangle(Set):
    """The box lower <= v <= upper, entry by entry; infinite entries leave a side open.

    lower and upper are sequences of one length (that is the dimension), or numbers (the same bound
    on every entry; with both numbers the set applies to any dimension). lower[i] <= upper[i],
    lower[i] < inf, upper[i] > -inf. The projection clips each entry.
    """

    def __init__(self, lower: Any, upper: Any):
        scal_lo, scal_hi = _is_number(lower), _is_number(upper)
        lo = [_number(lower, "Rectangle", "lower", "a number (not NaN)", lambda x: True)] if scal_lo else \
            _vector(lower, "Rectangle", "lower", finite=False)
        hi = [_number(upper, "Rectangle", "upper", "a number (not NaN)", lambda x: True)] if scal_hi else \
            _vector(upper, "Rectangle", "upper", finite=False)
        if not scal_lo and not scal_hi and len(lo) != len(hi):
            raise ProblemError(f"Rectangle: lower has {len(lo)} entries but upper has {len(hi)}")
        if scal_lo and not scal_hi:
            lo = lo * len(hi)
        if scal_hi and not scal_lo:
            hi = hi * len(lo)
        idx = (lambda i: "") if scal_lo and scal_hi else (lambda i: f"[{i}]")
        for i, (a, b) in enumerate(zip(lo, hi)):
            if a == math.inf:
                raise ProblemError(f"Rectangle: lower{idx(i)} must be below +inf, got {a!r}")
            if b == -math.inf:
                raise ProblemError(f"Rectangle: upper{idx(i)} must be above -inf, got {b!r}")
            if a > b:
                raise ProblemError(f"Rectangle: lower{idx(i)} = {a!r} > upper{idx(i)} = {b!r} (the set is empty)")
        self.lower: List[float] = lo  #: lower bounds (one entry: the same on every entry, dim None)
        self.upper: List[float] = hi  #: upper bounds
        self.dim = None if scal_lo and scal_hi else len(lo)

    def _with_dim(self, n: int) -> "Rectangle":
        return self if self.dim == n else Rectangle(self.lower * n, self.upper * n)

    def is_box(self) -> bool:
        return True

    def box(self, n: int) -> Tuple[List[float], List[float]]:
        s = self.sized(n, "box")
        return list(s.lower), list(s.upper)

    def _project(self, v: np.ndarray) -> np.ndarray:
        return _project_box(v, *self.box(v.size))

    def _constraints(self, v: ca.SX) -> ca.SX:
        return _box_constraints(v, *self.box(v.numel()))

    def _c_project(self, ptr: str, n: int, ident: str) -> Tuple[str, str]:
        decls = "\n".join([_c_array(f"{ident}_lo", self.lower), _c_array(f"{ident}_hi", self.upper)])
        return decls, f"mpc_project_box({ptr}, {n}, {ident}_lo, {ident}_hi);"

    def as_dict(self) -> Dict[str, Any]:
        return {"kind": "rectangle", "dim": self.dim, "lower": [_json_float(x) for x in self.lower],
                "upper": [_json_float(x) for x in self.upper]}

    def __repr__(self) -> str:
        if self.dim is None:
            return f"Rectangle(lower={self.lower[0]!r}, upper={self.upper[0]!r})"
        return f"Rectangle(lower={self.lower!r}, upper={self.upper!r})"


def _box_constraints(v: ca.SX, lo: Sequence[float], hi: Sequence[float]) -> ca.SX:
    """[v_i - hi_i for finite hi_i; lo_i - v_i for finite lo_i] (upper sides first)."""
    rows = [v[i] - hi[i] for i in range(len(hi)) if math.isfinite(hi[i])]
    rows += [lo[i] - v[i] for i in range(len(lo)) if math.isfinite(lo[i])]
    return ca.vertcat(*rows) if rows else ca.SX(0, 1)


def _center(center: Any, setname: str) -> Optional[List[float]]:
    return None if center is None else _vector(center, setname, "center", finite=True)


class _Ball(Set):
    """Shared parts of the balls: center (None: the origin, any dimension) and radius."""

    def __init__(self, center: Optional[Sequence[float]] = None, radius: float = 1.0):
        self.center: Optional[List[float]] = _center(center, self.name)  #: center, None: the origin
        self.radius: float = _number(radius, self.name, "radius", "a finite number >= 0",
                                     lambda x: math.isfinite(x) and x >= 0)  #: radius
        self.dim = None if self.center is None else len(self.center)

    def _with_dim(self, n: int) -> "_Ball":
        if self.dim == n:
            return self
        s = type(self)(None, self.radius)
        s.dim = n
        return s

    def _c(self, n: int) -> List[float]:
        return self.center if self.center is not None else [0.0] * n

    def _c_project_call(self, fn: str, ptr: str, n: int, ident: str) -> Tuple[str, str]:
        if self.center is None:
            return "", f"{fn}({ptr}, {n}, NULL, {c_double(self.radius)});"
        return (_c_array(f"{ident}_center", self.center),
                f"{fn}({ptr}, {n}, {ident}_center, {c_double(self.radius)});")

    def as_dict(self) -> Dict[str, Any]:
        return {"kind": self.name.lower(), "dim": self.dim, "center": self.center, "radius": self.radius}

    def __repr__(self) -> str:
        return f"{self.name}(center={self.center!r}, radius={self.radius!r})"


class Ball2(_Ball):
    """The Euclidean ball ||v - center||_2 <= radius.

    Projection: v inside when the computed ||v - c|| <= r + 4 eps (r + ||c||) (unchanged), else
    v = c + ((v - c) / ||v - c||) r. A NaN or infinite entry makes every entry NaN.
    """

    def _project(self, v: np.ndarray) -> np.ndarray:
        n = v.size
        c = self._c(n)
        d = _norm2([v[i] - c[i] for i in range(n)] if self.center is not None else list(v))
        slack = SLACK * (self.radius + (_norm2(c) if self.center is not None else 0.0))
        if d <= self.radius + slack:
            return v
        if not d < math.inf:
            v[:] = math.nan
            return v
        for i in range(n):
            v[i] = c[i] + ((v[i] - c[i]) / d) * self.radius
        return v

    def _distance(self, v: np.ndarray) -> float:
        n = v.size
        c = self._c(n)
        d = _norm2([v[i] - c[i] for i in range(n)])
        slack = SLACK * (self.radius + _norm2(c))
        if d <= self.radius + slack:
            return 0.0
        return d - self.radius  # inf for an infinite entry, NaN for a NaN

    def _constraints(self, v: ca.SX) -> ca.SX:
        c = ca.DM(self._c(v.numel()))
        return ca.sumsqr(v - c) - self.radius ** 2

    def _c_project(self, ptr: str, n: int, ident: str) -> Tuple[str, str]:
        return self._c_project_call("mpc_project_ball2", ptr, n, ident)


class BallInf(_Ball):
    """The infinity-norm ball ||v - center||_inf <= radius: the box [c_i - r, c_i + r].

    The bounds are c_i - r and c_i + r rounded as computed (in :meth:`box` and in C alike).
    """

    def is_box(self) -> bool:
        return True

    def box(self, n: int) -> Tuple[List[float], List[float]]:
        s = self.sized(n, "box")
        c = s._c(n)
        return [x - self.radius for x in c], [x + self.radius for x in c]

    def _project(self, v: np.ndarray) -> np.ndarray:
        return _project_box(v, *self.box(v.size))

    def _constraints(self, v: ca.SX) -> ca.SX:
        return _box_constraints(v, *self.box(v.numel()))

    def _c_project(self, ptr: str, n: int, ident: str) -> Tuple[str, str]:
        return self._c_project_call("mpc_project_ballinf", ptr, n, ident)


# ------------------------------------------------------------------ halfspace and cone

class Halfspace(Set):
    """The halfspace normal' v <= offset (normal not zero; its length is the dimension).

    Projection: with w = normal / max|normal_i| and b = offset / max|normal_i| (the same set, no
    overflow), s = w'v - b; inside when s <= 4 eps (sum |w_i v_i| + |b|), else v = v - s w / ||w||^2.
    A NaN, or an infinity that puts v outside, makes every entry NaN.
    """

    def __init__(self, normal: Sequence[float], offset: float = 0.0):
        self.normal: List[float] = _vector(normal, "Halfspace", "normal", finite=True)  #: normal
        if all(x == 0.0 for x in self.normal):
            raise ProblemError("Halfspace: normal must not be zero")
        self.offset: float = _number(offset, "Halfspace", "offset", "a finite number", math.isfinite)  #: offset
        self.dim = len(self.normal)

    def _with_dim(self, n: int) -> "Halfspace":
        return self

    def _scaled(self) -> Tuple[List[float], float, float]:
        m = max(abs(x) for x in self.normal)
        return [x / m for x in self.normal], self.offset / m, m

    def _residual(self, v: np.ndarray) -> Tuple[float, float, float, List[float]]:
        """(s, slack, ||w||^2, w) with w, b the scaled normal and offset and s = w'v - b."""
        w, b, _ = self._scaled()
        s = mag = nn = 0.0
        for i in range(v.size):
            p = w[i] * v[i]
            s += p
            mag += abs(p)
            nn += w[i] * w[i]
        s -= b
        return s, SLACK * (mag + abs(b)), nn, w

    def _project(self, v: np.ndarray) -> np.ndarray:
        s, slack, nn, w = self._residual(v)
        if s <= slack and s < math.inf:
            return v
        if not s < math.inf:
            v[:] = math.nan
            return v
        f = s / nn
        for i in range(v.size):
            v[i] -= f * w[i]
        return v

    def _distance(self, v: np.ndarray) -> float:
        s, slack, nn, _ = self._residual(v)
        if s <= slack and s < math.inf:
            return 0.0
        return s / math.sqrt(nn)

    def _constraints(self, v: ca.SX) -> ca.SX:
        return ca.dot(ca.DM(self.normal), v) - self.offset

    def _c_project(self, ptr: str, n: int, ident: str) -> Tuple[str, str]:
        return (_c_array(f"{ident}_normal", self.normal),
                f"mpc_project_halfspace({ptr}, {n}, {ident}_normal, {c_double(self.offset)});")

    def as_dict(self) -> Dict[str, Any]:
        return {"kind": "halfspace", "dim": self.dim, "normal": list(self.normal), "offset": self.offset}

    def __repr__(self) -> str:
        return f"Halfspace(normal={self.normal!r}, offset={self.offset!r})"


class SecondOrderCone(Set):
    """The cone {(x, t) : ||x||_2 <= a t} of v = (x, t), t the last entry (dimension >= 2, any).

    Projection: inside when ||x|| <= a t (1 + 4 eps) (unchanged); in the polar cone, a ||x|| <= -t,
    to 0; else onto the boundary ray: with h = sqrt(1 + a^2) and L = (a ||x|| + t) / h,
    (x, t) -> (L a / h x / ||x||, L / h). A NaN makes every entry NaN.
    """

    def __init__(self, a: float = 1.0):
        self.a: float = _number(a, "SecondOrderCone", "a", "a finite number > 0",
                                lambda x: math.isfinite(x) and x > 0)  #: slope: ||x|| <= a t
        self.dim = None

    def _min_dim(self) -> int:
        return 2

    def _with_dim(self, n: int) -> "SecondOrderCone":
        s = SecondOrderCone(self.a)
        s.dim = n
        return s

    def _ray(self) -> Tuple[float, float]:
        """(a / h, 1 / h), h = sqrt(1 + a^2) computed without overflow."""
        a = self.a
        if a <= 1.0:
            h = math.sqrt(1.0 + a * a)
        else:
            q = 1.0 / a
            h = a * math.sqrt(1.0 + q * q)
        return a / h, 1.0 / h

    def _project(self, v: np.ndarray) -> np.ndarray:
        n = v.size
        t = float(v[n - 1])
        nx = _norm2(list(v[:n - 1]))
        at = self.a * t
        if nx <= at + SLACK * abs(at):
            return v
        ca_, sa = self._ray()
        L = ca_ * nx + sa * t
        if L <= 0.0:
            v[:] = 0.0
            return v
        if not (L < math.inf and nx < math.inf):
            v[:] = math.nan
            return v
        g = L * ca_
        for i in range(n - 1):
            v[i] = (v[i] / nx) * g
        v[n - 1] = L * sa
        return v

    def _distance(self, v: np.ndarray) -> float:
        n = v.size
        t = float(v[n - 1])
        nx = _norm2(list(v[:n - 1]))
        at = self.a * t
        if nx <= at + SLACK * abs(at):
            return 0.0
        ca_, sa = self._ray()
        L = ca_ * nx + sa * t
        if L <= 0.0:
            return _norm2([nx, t])
        # the distance to the ray, along its normal (sa, -ca) in the (||x||, t) plane
        return sa * nx - ca_ * t

    def _constraints(self, v: ca.SX) -> ca.SX:
        n = v.numel()
        x, t = v[:n - 1], v[n - 1]
        return ca.vertcat(ca.sumsqr(x) - self.a ** 2 * t ** 2, -t)

    def _c_project(self, ptr: str, n: int, ident: str) -> Tuple[str, str]:
        return "", f"mpc_project_soc({ptr}, {n}, {c_double(self.a)});"

    def as_dict(self) -> Dict[str, Any]:
        return {"kind": "second_order_cone", "dim": self.dim, "a": self.a}

    def __repr__(self) -> str:
        return f"SecondOrderCone(a={self.a!r})"


# ------------------------------------------------------------------ a ball or halfspace with a box

class BoxIntersection(Set):
    """A :class:`Ball2` or :class:`Halfspace` intersected with the box lower <= v <= upper.

    What ``input_set`` with finite ``input_bounds`` on the same inputs projects onto. The
    projection is exact to rounding: it is the box projection of a point on a line parametrised
    by the other set's multiplier (ball: clip(c + t (v - c)), t in [0, 1]; halfspace:
    clip(v - mu w), mu >= 0), where the distance to the center grows with t and w'x falls with
    mu piecewise; the root is bracketed between the values where an entry meets a bound, and
    the one piece that holds it is solved in closed form (as ``mpc_project_ball2_box`` and
    ``mpc_project_halfspace_box`` in runtime_c/mpc_sets.c, with the same operations in the same
    order). clip(v) inside the other set is the projection (points of the intersection stay bit
    for bit). A NaN or infinite entry makes every entry NaN. An empty intersection is refused.
    """

    def __init__(self, inner: Set, lower: Sequence[float], upper: Sequence[float]):
        if not isinstance(inner, (Ball2, Halfspace)):
            raise ProblemError(f"BoxIntersection: the set must be a Ball2 or a Halfspace (their intersection with a "
                               f"box has an exact projection), got {inner!r}")
        lo = _vector(lower, "BoxIntersection", "lower", finite=False)
        hi = _vector(upper, "BoxIntersection", "upper", finite=False)
        if len(lo) != len(hi):
            raise ProblemError(f"BoxIntersection: lower has {len(lo)} entries but upper has {len(hi)}")
        for i, (a, b) in enumerate(zip(lo, hi)):
            if a > b or a == math.inf or b == -math.inf:
                raise ProblemError(f"BoxIntersection: entry {i} needs lower <= upper, got [{a!r}, {b!r}]")
        self.inner: Set = inner.sized(len(lo), "BoxIntersection")  #: the ball or halfspace
        self.lower: List[float] = lo  #: the box's lower bounds
        self.upper: List[float] = hi  #: the box's upper bounds
        self.dim = len(lo)
        if self._empty():
            raise ProblemError(f"{self.inner!r} and the box [{lo}, {hi}] have no point in common (the intersection "
                               f"is empty)")

    def _empty(self) -> bool:
        s = self.inner
        if isinstance(s, Ball2):
            c = s._c(self.dim)
            near = _project_box(np.array(c, dtype=float), self.lower, self.upper)
            return _norm2([near[i] - c[i] for i in range(self.dim)]) > s.radius
        w, b, _ = s._scaled()
        least = 0.0
        for wi, a, h in zip(w, self.lower, self.upper):
            least += wi * (a if wi > 0 else h) if wi != 0.0 else 0.0
        return least > b

    def _with_dim(self, n: int) -> "BoxIntersection":
        return self

    @staticmethod
    def _finite(v: np.ndarray) -> bool:
        if all(abs(x) < math.inf for x in v):
            return True
        v[:] = math.nan
        return False

    # -- the ball
    def _ball_x(self, vi: float, c: float, lo: float, hi: float, t: float) -> float:
        return _clip1(vi if t == 1.0 else c + t * (vi - c), lo, hi)

    def _ball_dist(self, v, c, t: float) -> float:
        return _norm2([self._ball_x(v[i], c[i], self.lower[i], self.upper[i], t) - c[i] for i in range(v.size)])

    def _project_ball(self, v: np.ndarray) -> np.ndarray:
        s, n, lo, hi = self.inner, v.size, self.lower, self.upper
        r = s.radius
        c = s._c(n)
        slack = SLACK * (r + (_norm2(c) if s.center is not None else 0.0))
        if self._ball_dist(v, c, 1.0) <= r + slack:
            return _project_box(v, lo, hi)
        m = 0.0
        for i in range(n):
            e = abs(v[i] - c[i])
            if e > m:
                m = e
        if m == 0.0:
            return _project_box(v, lo, hi)
        a, b = 0.0, 1.0
        for i in range(n):
            d = v[i] - c[i]
            if d == 0.0:
                continue
            for bound in (lo[i], hi[i]):
                tb = (bound - c[i]) / d
                if a < tb < b:
                    if self._ball_dist(v, c, tb) <= r:
                        a = tb
                    else:
                        b = tb
        tm = a + 0.5 * (b - a)
        A = D = 0.0
        for i in range(n):
            y = c[i] + tm * (v[i] - c[i])
            if lo[i] < y < hi[i]:
                q = (v[i] - c[i]) / m
                D += q * q
            else:
                q = (_clip1(y, lo[i], hi[i]) - c[i]) / m
                A += q * q
        rho = r / m
        num = rho * rho - A
        t = math.sqrt(num / D) if D > 0.0 and num > 0.0 else a
        t = min(max(t, a), b)
        for i in range(n):
            v[i] = self._ball_x(v[i], c[i], lo[i], hi[i], t)
        return v

    # -- the halfspace
    def _half_g(self, v, w, b: float, mu: float) -> Tuple[float, float]:
        s = mag = 0.0
        for i in range(v.size):
            p = w[i] * _clip1(v[i] if mu == 0.0 else v[i] - mu * w[i], self.lower[i], self.upper[i])
            s += p
            mag += abs(p)
        return s - b, mag

    def _project_half(self, v: np.ndarray) -> np.ndarray:
        n, lo, hi = v.size, self.lower, self.upper
        mx = max(abs(x) for x in self.inner.normal)
        w = [x / mx for x in self.inner.normal]
        b = self.inner.offset / mx
        s, mag = self._half_g(v, w, b, 0.0)
        if s <= SLACK * (mag + abs(b)):
            return _project_box(v, lo, hi)
        a, e = 0.0, math.inf
        for i in range(n):
            if w[i] == 0.0:
                continue
            for bound in (lo[i], hi[i]):
                mb = (v[i] - bound) / w[i]
                if a < mb < e:
                    if self._half_g(v, w, b, mb)[0] > 0.0:
                        a = mb
                    else:
                        e = mb
        mm = a + 0.5 * (e - a) if e < math.inf else 2.0 * a + 1.0
        A = F = D = 0.0
        for i in range(n):
            y = v[i] - mm * w[i]
            if lo[i] < y < hi[i]:
                F += w[i] * v[i]
                D += w[i] * w[i]
            else:
                A += w[i] * _clip1(y, lo[i], hi[i])
        mu = (A + F - b) / D if D > 0.0 else a
        mu = min(max(mu, a), e)
        for i in range(n):
            v[i] = _clip1(v[i] - mu * w[i], lo[i], hi[i])
        # one more step from the point itself along the entries inside the box (v - mu w cancels)
        s, mag = self._half_g(v, w, b, 0.0)
        if s > SLACK * (mag + abs(b)):
            D = 0.0
            for i in range(n):
                if lo[i] < v[i] < hi[i]:
                    D += w[i] * w[i]
            if D > 0.0:
                f = s / D
                for i in range(n):
                    if lo[i] < v[i] < hi[i]:
                        v[i] = _clip1(v[i] - f * w[i], lo[i], hi[i])
        return v

    def _project(self, v: np.ndarray) -> np.ndarray:
        if not self._finite(v):
            return v
        return self._project_ball(v) if isinstance(self.inner, Ball2) else self._project_half(v)

    def _constraints(self, v: ca.SX) -> ca.SX:
        return ca.vertcat(_box_constraints(v, self.lower, self.upper), self.inner._constraints(v))

    def _c_project(self, ptr: str, n: int, ident: str) -> Tuple[str, str]:
        box = [_c_array(f"{ident}_lo", self.lower), _c_array(f"{ident}_hi", self.upper)]
        s = self.inner
        if isinstance(s, Ball2):
            if s.center is None:
                return "\n".join(box), (f"mpc_project_ball2_box({ptr}, {n}, NULL, {c_double(s.radius)}, {ident}_lo, "
                                        f"{ident}_hi);")
            return ("\n".join(box + [_c_array(f"{ident}_center", s.center)]),
                    f"mpc_project_ball2_box({ptr}, {n}, {ident}_center, {c_double(s.radius)}, {ident}_lo, {ident}_hi);")
        return ("\n".join(box + [_c_array(f"{ident}_normal", s.normal)]),
                f"mpc_project_halfspace_box({ptr}, {n}, {ident}_normal, {c_double(s.offset)}, {ident}_lo, "
                f"{ident}_hi);")

    def as_dict(self) -> Dict[str, Any]:
        return {"kind": "box_intersection", "dim": self.dim, "set": self.inner.as_dict(),
                "lower": [_json_float(x) for x in self.lower], "upper": [_json_float(x) for x in self.upper]}

    def __repr__(self) -> str:
        return f"BoxIntersection({self.inner!r}, lower={self.lower!r}, upper={self.upper!r})"


def _clip1(y: float, lo: float, hi: float) -> float:
    """y clipped to [lo, hi] (as clip1 in runtime_c/mpc_sets.c: a NaN stays)."""
    return lo if y < lo else (hi if y > hi else y)
