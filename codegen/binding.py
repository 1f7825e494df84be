"""In-process binding of a generated solver (ctypes over its shared library).

    solver = codegen.load("generated/uav_nav")
    r = solver.solve(p, initial_guess=z)
    r.solution, r.cost, r.exit_status, r.num_inner_iterations, ...

Results use OpEn's field names. A rejected request (wrong length, NaN or
Inf) raises :class:`~codegen.errors.SolverError` and changes nothing,
the warm start included.
"""
from __future__ import annotations

import ctypes as C
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Union

import numpy as np

from .errors import SolverError

STATUS_NAMES = {0: "Converged", 1: "NotConvergedIterations", 2: "NotConvergedOutOfTime",
                3: "NotFiniteInput", 4: "NotConvergedNotFiniteComputation",
                5: "GuardPreviousPlan", 6: "GuardFallback", 7: "NotConvergedInfeasible"}

#: mpc_error codes of the C API
ERR_NOT_FINITE = -4
ERR_PARAMETER_RANGE = -6


class _Info(C.Structure):
    _fields_ = [("status", C.c_int), ("num_outer_iterations", C.c_int),
                ("num_inner_iterations", C.c_int), ("last_problem_norm_fpr", C.c_double),
                ("delta_y_norm_over_c", C.c_double), ("f2_norm", C.c_double),
                ("cost", C.c_double), ("psi", C.c_double), ("penalty", C.c_double),
                ("solve_time_ms", C.c_double), ("num_gradient_evaluations", C.c_int),
                ("num_cost_evaluations", C.c_int), ("max_violation", C.c_double),
                ("constraints_met", C.c_int), ("error_index", C.c_int)]


class _Settings(C.Structure):
    _fields_ = [("tolerance", C.c_double), ("constraint_tolerance", C.c_double),
                ("initial_penalty", C.c_double), ("penalty_factor", C.c_double),
                ("sufficient_decrease", C.c_double), ("max_outer_iterations", C.c_int),
                ("max_inner_iterations", C.c_int), ("lbfgs_memory", C.c_int),
                ("time_budget_ms", C.c_double), ("use_multipliers", C.c_int),
                ("group_penalty_scale", C.c_void_p), ("group_factor", C.c_void_p),
                ("group_tolerance", C.c_void_p), ("scaled_residual", C.c_int), ("grow_all_groups", C.c_int)]


#: settings that may be changed at run time (the workspace fixes lbfgs_memory)
RUNTIME_SETTINGS = ("tolerance", "constraint_tolerance", "initial_penalty", "penalty_factor",
                    "sufficient_decrease", "max_outer_iterations", "max_inner_iterations",
                    "time_budget_ms")


@dataclass
class SolverResult:
    """Outcome of one solve (OpEn's field names)."""

    exit_status: str  #: "Converged", "NotConvergedIterations", "NotConvergedOutOfTime", ...
    num_outer_iterations: int  #: penalty iterations
    num_inner_iterations: int  #: PANOC iterations in all
    last_problem_norm_fpr: float  #: ||z - T(z)|| of the last inner problem
    delta_y_norm_over_c: float  #: multiplier change over penalty (0 for the pure penalty)
    f2_norm: float  #: ||G(z)||
    solve_time_ms: float  #: wall time of the solve
    penalty: float  #: penalty reached
    solution: np.ndarray  #: z = (u_0, ..., u_{N-1})
    lagrange_multipliers: List[float]  #: multipliers (augmented Lagrangian), else []
    cost: float  #: J(z) without penalty
    psi: float  #: J(z) + penalty at the final penalty
    num_gradient_evaluations: int  #: cost+gradient evaluations
    num_cost_evaluations: int  #: cost-only evaluations
    group_norms: Dict[str, float] = field(default_factory=dict)  #: ||G|| per constraint group
    group_penalties: Dict[str, float] = field(default_factory=dict)  #: penalty reached per group
    #: largest violation of the returned plan, in the constraints' own units (metres of
    #: penetration for the obstacle helpers, input units for rate limits, units of h otherwise)
    max_violation: float = 0.0
    #: per constraint group: largest violation, in the same units
    group_violations: Dict[str, float] = field(default_factory=dict)
    #: True when every group is within its tolerance (always True when exit_status is Converged)
    constraints_met: bool = False

    @property
    def u0(self) -> np.ndarray:
        """The first input, the one to apply (raises SolverError when nu is not known)."""
        if self._nu is None:
            raise SolverError("u0 needs the number of inputs per stage: give the client manifest=... or nu=...")
        return self.solution[: self._nu]

    _nu: Optional[int] = None

    @property
    def converged(self) -> bool:
        """True when exit_status is Converged."""
        return self.exit_status == "Converged"


def pack_parameters(manifest: Dict[str, Any], blocks: Dict[str, Any]) -> np.ndarray:
    """p from named blocks by a solver's manifest; obstacle blocks padded, defaults filled in.

    Raises :class:`SolverError` naming the block that is unknown, too long or missing.
    """
    p = np.zeros(manifest["np"])
    known = {b["name"]: b for b in manifest["parameters"]}
    for k in blocks:
        if k not in known:
            raise SolverError(f"unknown parameter block {k!r}; blocks: {', '.join(known)}")
    for name, b in known.items():
        off, size = b["offset"], b["size"]
        if name in blocks:
            val = blocks[name]
            flat_given = np.ndim(val) == 1 and len(val) == size and b["kind"] in ("circles", "segments")
            if b["kind"] in ("circles", "segments") and not flat_given:
                items = [list(map(float, it)) for it in val]
                if len(items) > b["count"]:
                    raise SolverError(f"{name}: {len(items)} items but only {b['count']} slots")
                for i, it in enumerate(items):
                    if len(it) != b["item"]:
                        raise SolverError(f"{name}[{i}]: expected {b['item']} numbers, got {len(it)}")
                flat = [v for it in items for v in it] + b["pad"] * (b["count"] - len(items))
            else:
                flat = list(np.asarray(val, dtype=float).reshape(-1))
            if len(flat) != size:
                raise SolverError(f"{name}: wrong length: provided {len(flat)}, expected {size}")
            p[off:off + size] = flat
        elif "default" in b:
            p[off:off + size] = b["default"]
        elif b["kind"] in ("circles", "segments"):
            p[off:off + size] = b["pad"] * b["count"]
        elif size:
            raise SolverError(f"parameter block {name!r} is missing and has no default")
    return p


class Solver:
    """A generated solver loaded in-process. Use :func:`load`."""

    def __init__(self, folder: Union[str, Path]):
        folder = Path(folder)
        mpath = folder / "manifest.json"
        if not mpath.exists():
            raise SolverError(f"{folder}: no manifest.json; build the solver first "
                              f"(python -m codegen build ...)")
        self.folder = folder
        self.manifest: Dict[str, Any] = json.loads(mpath.read_text())
        m = self.manifest
        self.name: str = m["name"]
        self.nz, self.np, self.nu, self.nx, self.N = m["nz"], m["np"], m["nu"], m["nx"], m["N"]
        self.nh, self.ny = m["nh"], m["ny"]
        self.groups: List[str] = m["groups"]
        #: per entry of h: True for an equality (G = h), False for an inequality (G = [h]+)
        self._is_eq = np.zeros(self.nh, dtype=bool)
        for c in m["constraints_per_stage"]:
            if c["kind"] == "eq":
                for k in range(self.N):
                    o = k * m["nh_stage"] + c["offset"]
                    self._is_eq[o:o + c["count"]] = True
        lib = folder / m["library"]
        if not lib.exists():
            raise SolverError(f"{lib}: missing; compile the folder (make -C {folder})")
        self._lib = C.CDLL(str(lib.resolve()))
        n = self.name
        L = self._lib
        self._size = getattr(L, f"{n}_solver_size")
        self._size.restype = C.c_size_t
        self._init = getattr(L, f"{n}_init")
        self._reset = getattr(L, f"{n}_reset")
        self._solve = getattr(L, f"{n}_solve")
        self._evaluate = getattr(L, f"{n}_evaluate")
        self._evaluate_grad = getattr(L, f"{n}_evaluate_grad")
        self._settings = getattr(L, f"{n}_settings")
        self._settings.restype = C.POINTER(_Settings)
        self._group_array = getattr(L, f"{n}_group_array")
        self._group_array.restype = C.POINTER(C.c_double)
        self._use_groups = getattr(L, f"{n}_use_group_settings")
        self._set_guard = getattr(L, f"{n}_set_guard")
        self._set_guard.argtypes = [C.c_void_p, C.c_int, C.c_double]
        dp = C.POINTER(C.c_double)
        for f in (self._init, self._reset, self._solve, self._evaluate, self._evaluate_grad):
            f.restype = C.c_int
        self._solve.argtypes = [C.c_void_p, dp, dp, dp, dp, dp, dp, C.POINTER(_Info)]
        self._evaluate.argtypes = [C.c_void_p, dp, dp, dp, dp]
        self._evaluate_grad.argtypes = [C.c_void_p, dp, dp, C.c_double, dp, dp]
        self._settings.argtypes = [C.c_void_p]
        self._group_array.argtypes = [C.c_void_p, C.c_int]
        self._use_groups.argtypes = [C.c_void_p, C.c_int]
        self._reset.argtypes = [C.c_void_p]
        self._init.argtypes = [C.c_void_p]
        nbytes = int(self._size())
        self.memory_bytes = nbytes
        self._mem = (C.c_double * (nbytes // 8 + 1))()
        self._ptr = C.cast(self._mem, C.c_void_p)
        rc = self._init(self._ptr)
        if rc != 0:
            raise SolverError(f"{n}_init failed with code {rc}")

    # ------------------------------------------------------------- settings
    @property
    def settings(self) -> Dict[str, Any]:
        """Current run-time settings."""
        s = self._settings(self._ptr).contents
        return {k: getattr(s, k) for k in RUNTIME_SETTINGS} | {"lbfgs_memory": s.lbfgs_memory,
                                                               "use_multipliers": s.use_multipliers}

    def set_settings(self, **kwargs: float) -> None:
        """Change run-time settings (e.g. ``time_budget_ms=0`` to lift the budget)."""
        s = self._settings(self._ptr).contents
        for k, v in kwargs.items():
            if k not in RUNTIME_SETTINGS:
                raise SolverError(f"setting {k!r} cannot be changed at run time; "
                                  f"these can: {', '.join(RUNTIME_SETTINGS)}")
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise SolverError(f"setting {k}: expected a finite number, got {v!r}")
            setattr(s, k, type(getattr(s, k))(v))

    def set_group_settings(self, penalty_scale: Optional[Dict[str, float]] = None,
                           factor: Optional[Dict[str, float]] = None,
                           tolerance: Optional[Dict[str, float]] = None, enable: bool = True) -> None:
        """Per-constraint-group penalty schedules: initial penalty scale, factor and tolerance."""
        for which, d in ((0, penalty_scale), (1, factor), (2, tolerance)):
            if not d:
                continue
            arr = self._group_array(self._ptr, which)
            for g, v in d.items():
                if g not in self.groups:
                    raise SolverError(f"unknown constraint group {g!r}; groups: {', '.join(self.groups)}")
                arr[self.groups.index(g)] = float(v)
        self._use_groups(self._ptr, 1 if enable else 0)

    def set_guard(self, enabled: bool, tolerance: Optional[float] = None) -> None:
        """Turn the safety guard on or off; ``tolerance`` on the guarded group's G entries."""
        self._set_guard(self._ptr, 1 if enabled else 0, -1.0 if tolerance is None else float(tolerance))

    def reset(self) -> None:
        """Forget the warm start (the next solve without a guess starts cold)."""
        self._reset(self._ptr)

    # ---------------------------------------------------------------- input
    def _vector(self, v, n: int, what: str) -> np.ndarray:
        try:
            a = np.ascontiguousarray(np.asarray(v, dtype=float).reshape(-1))
        except (TypeError, ValueError) as e:
            raise SolverError(f"{what}: expected {n} numbers ({e})") from None
        if a.size != n:
            raise SolverError(f"{what}: wrong length: provided {a.size}, expected {n}")
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            raise SolverError(f"{what}: entry {int(bad[0])} is {a[bad[0]]} (NaN or Inf is not allowed)")
        return a

    def parameter_vector(self, **blocks: Any) -> np.ndarray:
        """Build p from named blocks, e.g. ``x0=..., xref=..., circles=[(cx, cy, r), ...]``.

        Obstacle blocks accept fewer items than slots (padded as unused);
        blocks left out take their default.
        """
        p = pack_parameters(self.manifest, blocks)
        return self._vector(p, self.np, "parameter")

    # ---------------------------------------------------------------- solve
    def solve(self, p: Optional[Sequence[float]] = None, initial_guess: Optional[Sequence[float]] = None,
              initial_lagrange_multipliers: Optional[Sequence[float]] = None,
              initial_penalty: Optional[float] = None, **blocks: Any) -> SolverResult:
        """Solve for parameter vector ``p`` (or named blocks); returns a :class:`SolverResult`.

        Without ``initial_guess`` the previous solution is the warm start.
        """
        if p is None:
            if not blocks:
                raise SolverError("solve: give the parameter vector p or named blocks")
            p = self.parameter_vector(**blocks)
        elif blocks:
            raise SolverError("solve: give either p or named blocks, not both")
        pa = self._vector(p, self.np, "parameter")
        dp = C.POINTER(C.c_double)
        z0 = self._vector(initial_guess, self.nz, "initial_guess") if initial_guess is not None else None
        y0 = None
        if initial_lagrange_multipliers is not None:
            y0 = self._vector(initial_lagrange_multipliers, self.ny, "initial_lagrange_multipliers")
            if self.ny == 0:
                y0 = None
        q0 = None
        if initial_penalty is not None:
            if not isinstance(initial_penalty, (int, float)) or not math.isfinite(initial_penalty) \
                    or initial_penalty <= 0:
                raise SolverError(f"initial_penalty: expected a finite number > 0, got {initial_penalty!r}")
            q0 = C.c_double(float(initial_penalty))
        z = np.zeros(self.nz)
        y = np.zeros(max(self.ny, 1))
        info = _Info()
        rc = self._solve(self._ptr, pa.ctypes.data_as(dp),
                         z0.ctypes.data_as(dp) if z0 is not None else None,
                         y0.ctypes.data_as(dp) if y0 is not None else None,
                         C.pointer(q0) if q0 is not None else None,
                         z.ctypes.data_as(dp), y.ctypes.data_as(dp), C.byref(info))
        if rc != 0:
            raise SolverError(self._rejection(rc, info, pa))
        norms = self._group_array(self._ptr, 3)
        pens = self._group_array(self._ptr, 4)
        viols = self._group_array(self._ptr, 5)
        res = SolverResult(
            exit_status=STATUS_NAMES.get(info.status, str(info.status)),
            num_outer_iterations=info.num_outer_iterations,
            num_inner_iterations=info.num_inner_iterations,
            last_problem_norm_fpr=info.last_problem_norm_fpr,
            delta_y_norm_over_c=info.delta_y_norm_over_c,
            f2_norm=info.f2_norm, solve_time_ms=info.solve_time_ms, penalty=info.penalty,
            solution=z, lagrange_multipliers=list(y[: self.ny]) if self.ny else [],
            cost=info.cost, psi=info.psi,
            num_gradient_evaluations=info.num_gradient_evaluations,
            num_cost_evaluations=info.num_cost_evaluations,
            group_norms={g: norms[i] for i, g in enumerate(self.groups)},
            group_penalties={g: pens[i] for i, g in enumerate(self.groups)},
            max_violation=info.max_violation,
            group_violations={g: viols[i] for i, g in enumerate(self.groups)},
            constraints_met=bool(info.constraints_met))
        res._nu = self.nu
        return res

    def parameter_name(self, index: int) -> str:
        """How messages name entry ``index`` of p: ``"x0[3]"``, ``"circles slot 2 (r)"``."""
        off = 0
        for b in self.manifest["parameters"]:
            if off <= index < off + b["size"]:
                i = index - off
                if "fields" in b:
                    return f"{b['name']} slot {i // b['item']} ({b['fields'][i % b['item']]})"
                return f"{b['name']}[{i}]"
            off += b["size"]
        return f"parameter[{index}]"

    def _parameter_range(self, index: int) -> tuple:
        off = 0
        for b in self.manifest["parameters"]:
            if off <= index < off + b["size"]:
                if "lower" in b:
                    return b["lower"][index - off], b["upper"][index - off]
                break
            off += b["size"]
        return -math.inf, math.inf

    def _rejection(self, rc: int, info: "_Info", p: np.ndarray) -> str:
        """A plain message for a request the C solve refused."""
        i = info.error_index
        if rc == ERR_PARAMETER_RANGE and 0 <= i < self.np:
            lo, up = self._parameter_range(i)
            return (f"parameter {self.parameter_name(i)} (entry {i} of p) is {p[i]!r}, outside "
                    f"its block's range [{lo}, {up}]; nothing was solved")
        if rc == ERR_NOT_FINITE and 0 <= i < self.np:
            return f"parameter {self.parameter_name(i)} (entry {i} of p) is {p[i]!r}; nothing was solved"
        return (f"solve rejected the request (code {rc}, status "
                f"{STATUS_NAMES.get(info.status, info.status)})")

    # ------------------------------------------------------------ evaluate
    def evaluate(self, p: Sequence[float], z: Sequence[float]) -> tuple:
        """(J(z), h(z), G(z)) at parameter p, from the generated C."""
        pa = self._vector(p, self.np, "parameter")
        za = self._vector(z, self.nz, "z")
        cost = C.c_double()
        h = np.zeros(max(self.nh, 1))
        dp = C.POINTER(C.c_double)
        rc = self._evaluate(self._ptr, pa.ctypes.data_as(dp), za.ctypes.data_as(dp), C.byref(cost),
                            h.ctypes.data_as(dp))
        if rc != 0:
            raise SolverError(f"evaluate failed with code {rc}")
        h = h[: self.nh]
        G = np.where(self._is_eq, h, np.maximum(h, 0.0))
        return cost.value, h, G

    def evaluate_psi_grad(self, p: Sequence[float], z: Sequence[float], q: float) -> tuple:
        """(psi, grad) of J + q ||G||^2 at p, z, from the generated C."""
        pa = self._vector(p, self.np, "parameter")
        za = self._vector(z, self.nz, "z")
        psi = C.c_double()
        g = np.zeros(self.nz)
        dp = C.POINTER(C.c_double)
        rc = self._evaluate_grad(self._ptr, pa.ctypes.data_as(dp), za.ctypes.data_as(dp), float(q),
                                 C.byref(psi), g.ctypes.data_as(dp))
        if rc != 0:
            raise SolverError(f"evaluate_grad failed with code {rc}")
        return psi.value, g


def load(folder: Union[str, Path]) -> Solver:
    """Load a generated solver folder (with its compiled shared library)."""
    return Solver(folder)
