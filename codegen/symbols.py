"""The building blocks the DSL hands to users' functions: parameter blocks, the
named accessor ``p.<block>``, the stage symbols ``s`` and constraint sets."""
from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Callable, Dict, List, Optional, Tuple, Union

import casadi as ca

from .errors import ProblemError

Number = Union[int, float]
ExprFn = Callable[["Stage"], ca.SX]

_NAME_RE = re.compile(r"^[a-z_][a-z0-9_]*$")

#: margin of obstacle bounding boxes: a position farther outside than this is
#: inactive beyond rounding, so the generated code skips the obstacle there
BBOX_MARGIN = 1e-6


def pos(h: ca.SX) -> ca.SX:
    """[h]+ = max(h, 0), written as 0.5 (h + |h|).

    Exact for finite h (h >= 0 gives h, h < 0 gives +0), compiled to inline
    instructions (CasADi's fmax is a libm call), and NaN stays NaN.
    """
    return 0.5 * (h + ca.fabs(h))


@dataclass
class ParameterBlock:
    """A named slice of the parameter vector."""

    name: str  #: block name, a C identifier
    size: int  #: number of entries
    offset: int  #: index of the first entry in p
    symbol: ca.SX  #: the CasADi symbols of the block
    kind: str = "plain"  #: "plain", "circles", "segments", "weight" or "stage" (per stage, item numbers each)
    default: Optional[List[float]] = None  #: values used when a named solve omits the block
    pad: Optional[List[float]] = None  #: per-item filler for unused obstacle slots
    item: int = 1  #: numbers per item (3 for circles, 4 for segments)
    lower: Optional[List[float]] = None  #: per entry: smallest accepted value (None: any finite)
    upper: Optional[List[float]] = None  #: per entry: largest accepted value (None: any finite)
    fields: Optional[List[str]] = None  #: names of an item's numbers, for messages ("cx", "cy", "r")
    stage_symbol: Optional[ca.SX] = None  #: a stage parameter block: the symbols of one stage's numbers


class Params:
    """Attribute and item access to the parameter blocks' symbols: ``p.xref``, ``p["xref"]``.

    The same accessor reaches every function that receives parameters. A stage
    parameter block (:meth:`~codegen.problem.Problem.stage_parameter`) reads as
    the current stage's ``n`` numbers inside stage callbacks and the dynamics,
    as the last stage's inside terminal callbacks, as stage 0's inside the
    fallback input, and as the whole ``N * n`` block elsewhere (``prob.p``).
    """

    def __init__(self, blocks: Dict[str, ParameterBlock], stage: Optional[Dict[str, ca.SX]] = None):
        self._blocks = blocks
        self._stage = stage or {}

    def __getattr__(self, name: str) -> ca.SX:
        if name.startswith("__"):
            raise AttributeError(name)
        if name in self._stage:
            return self._stage[name]
        try:
            return self._blocks[name].symbol
        except KeyError:
            raise ProblemError(f"parameter block {name!r} does not exist; blocks: "
                               f"{', '.join(self._blocks) or '(none)'}") from None

    def __getitem__(self, name: str) -> ca.SX:
        return self.__getattr__(name)

    def __dir__(self):  # for completion in an interactive session
        return sorted(self._blocks)


class Stage:
    """Symbols of one stage, handed to the user's cost and constraint functions.

    ``s.x`` (x_k), ``s.u`` (u_k), ``s.u_prev`` (u_{k-1}), ``s.x_next`` (x_{k+1} = F(x_k, u_k, p)),
    ``s.p`` (the parameter blocks; a stage parameter is stage k's numbers), ``s.k`` (the stage
    index, a Python int 0 .. N-1: costs and constraints may differ per stage; each distinct
    stage gets kernels of its own) and ``s.k_symbol`` (the stage index as a CasADi symbol:
    an expression of it keeps one kernel for all stages).
    """

    def __init__(self, x: ca.SX, u: ca.SX, u_prev: ca.SX, x_next: ca.SX, p: Params, k: int = 0,
                 k_symbol: Optional[ca.SX] = None, horizon: int = 1):
        self.x = x
        self.u = u
        self.u_prev = u_prev
        self.x_next = x_next
        self.p = p
        self._k = int(k)
        self.k_symbol = k_symbol if k_symbol is not None else ca.SX(float(k))
        self.N = int(horizon)  #: the horizon N
        self.k_read = False  #: whether a callback asked for s.k (then it is evaluated per stage)

    @property
    def k(self) -> int:
        """The stage index, 0 .. N-1 (a Python int)."""
        self.k_read = True
        return self._k

    def __repr__(self) -> str:
        return f"Stage(k={self._k} of N={self.N})"


@dataclass
class ConstraintSet:
    """Entries h of one declaration: inequalities (h <= 0, G = [h]+) or equalities (G = h)."""

    group: str  #: penalty group: "obstacles", "rate", "user", ...
    kind: str  #: "ineq" or "eq"
    build: ExprFn  #: stage -> column of entries
    label: str  #: where it came from, for messages
    bbox: Optional[ca.SX] = None  #: derived (xmin, xmax, ymin, ymax): outside it every entry is inactive
    position: Optional[Tuple[int, int]] = None  #: state indices the bounding box refers to (of x_{k+1})
    #: stage -> violation in the constraint's own units (positive exactly where h > 0), e.g. metres of
    #: penetration for an obstacle; None: h itself is in the constraint's units
    measure: Optional[ExprFn] = None
    #: rate limits: (input indices, max rates); these sets may be handled exactly by projection
    rates: Optional[Tuple[List[int], List[float]]] = None
    #: soft constraints: (l1, l2), numbers or one per entry: h <= sigma, sigma >= 0 at cost
    #: l1 sigma + l2 sigma^2 (an exact L1 plus L2 penalty on the violation)
    soft: Optional[Tuple[object, object]] = None



def _as_column(expr, what: str, rows: Optional[int] = None) -> ca.SX:
    """Turn expr into an SX column, checking its shape."""
    if isinstance(expr, (int, float)):
        expr = ca.SX(expr)
    elif isinstance(expr, (list, tuple)):
        expr = ca.vertcat(*expr) if expr else ca.SX(0, 1)
    elif isinstance(expr, ca.DM):
        expr = ca.SX(expr)
    if isinstance(expr, ca.MX):
        raise ProblemError(f"{what}: expected an SX expression, got MX (use casadi.SX symbols)")
    if not isinstance(expr, ca.SX):
        raise ProblemError(f"{what}: expected a CasADi SX expression, got {type(expr).__name__}")
    if expr.shape[1] != 1 and expr.shape[0] == 1:
        expr = expr.T
    if expr.shape[1] != 1 and expr.numel() > 0:
        raise ProblemError(f"{what}: expected a column vector, got shape {expr.shape}")
    if rows is not None and expr.shape[0] != rows:
        raise ProblemError(f"{what}: expected {rows} rows, got {expr.shape[0]} (shape {expr.shape})")
    return expr

