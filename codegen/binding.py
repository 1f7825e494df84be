"""In-process binding of a generated solver (ctypes over its shared library).

    solver = codegen.load("generated/uav_nav")
    r = solver.solve(p, initial_guess=z)
    r.solution, r.cost, r.exit_status, r.num_inner_iterations, ...

Results use OpEn's field names. A rejected request (wrong length, NaN or
Inf, a non-real number) raises :class:`~codegen.errors.SolverError` and
changes nothing, the warm start included.

The shared library is loaded from a private copy named by its SHA-256, so a
folder rebuilt in the same process (another horizon, another weight) loads
its new code, and the manifest's dimensions are checked against the library.
One :class:`Solver` serialises its calls with a lock (threads sharing it
wait for each other); :meth:`Solver.clone` gives an independent workspace
for parallel solves.
"""
from __future__ import annotations

import atexit
import ctypes as C
import functools
import hashlib
import json
import math
import numbers
import os
import shutil
import tempfile
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Literal, Optional, Sequence, Union

import numpy as np

from . import abi
from .abi import RUNTIME_SETTINGS, STATUS_NAMES, status_name  # noqa: F401  (the names clients import)
from .describe import manifest_mismatches
from .errors import SolverError

#: warm_start= of Solver.solve: the C API's mpc_warm_start values
WARM_STARTS = {w.word: w.code for w in abi.WarmStart}
WarmStart = Literal["shift", "previous", "none"]

#: mpc_error codes of the C API
ERR_NOT_FINITE = abi.Error.NOT_FINITE.code
ERR_PARAMETER_RANGE = abi.Error.PARAMETER_RANGE.code


class _Info(C.Structure):
    """mpc_info (runtime_c/mpc_types.h), from codegen/abi.py's INFO_FIELDS."""
    _fields_ = abi.ctypes_fields(abi.INFO_FIELDS)


class _Settings(C.Structure):
    """mpc_settings (runtime_c/panoc.h), from codegen/abi.py's SETTINGS."""
    _fields_ = abi.ctypes_fields(abi.settings_fields())


class _View(C.Structure):
    """mpc_solver_view (runtime_c/mpc_types.h), to check a library against its manifest."""
    _fields_ = abi.ctypes_fields(abi.VIEW_FIELDS)


#: libraries loaded in this process, by the SHA-256 of their bytes
_LIBRARIES: Dict[str, C.CDLL] = {}
_LIBRARIES_LOCK = threading.Lock()
_PRIVATE_DIR: List[str] = []


def _private_dir() -> str:
    if not _PRIVATE_DIR:
        d = tempfile.mkdtemp(prefix="codegen-libs-")
        atexit.register(shutil.rmtree, d, True)
        _PRIVATE_DIR.append(d)
    return _PRIVATE_DIR[0]


def _load_library(path: Path) -> "tuple[C.CDLL, str]":
    """The library at ``path`` loaded from a private copy named by its SHA-256 (the same bytes
    give the same loaded library; changed bytes give the new code, never the old)."""
    data = path.read_bytes()
    digest = hashlib.sha256(data).hexdigest()
    with _LIBRARIES_LOCK:
        lib = _LIBRARIES.get(digest)
        if lib is None:
            copy = Path(_private_dir()) / f"{digest[:32]}-{path.name}"
            tmp = copy.with_suffix(".part")
            tmp.write_bytes(data)
            os.replace(tmp, copy)
            try:
                lib = C.CDLL(str(copy))
            except OSError as e:
                raise SolverError(f"{path}: cannot load the library: {e}") from None
            _LIBRARIES[digest] = lib
    return lib, digest


def _locked(method):
    """Run the method under the solver's lock (one call at a time per Solver)."""
    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        with self._lock:
            return method(self, *args, **kwargs)
    return wrapper


def _real(v: Any) -> bool:
    """A real number: int or float (numpy's too), not bool, not complex."""
    return isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))


def _check_setting(name: str, v: Any) -> Any:
    """A run-time setting's value checked against its C type and range (codegen/abi.py)."""
    s = abi.SETTING[name]
    try:
        v = s.check(v)
    except ValueError as e:
        raise SolverError(f"setting {name}: {e}") from None
    return float(v) if s.kind == "real" else v


@dataclass
class SolverResult:
    """Outcome of one solve (OpEn's field names)."""

    exit_status: str  #: the status's wire name (codegen.abi.Status: ``Status.CONVERGED.wire``, ...)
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
    #: True when every group is within its tolerance (always True when the solve converged)
    constraints_met: bool = False
    #: ||z - Pi_Z(z - grad L(z, y))||_inf at the solution (L the Lagrangian with the returned
    #: multipliers), in the cost's units: the projected gradient a converged solve bounds
    stationarity: float = math.nan
    #: max over the inequalities of |min(y_i, -h_i)| at the solution (0 without any)
    complementarity: float = math.nan
    #: every mpc_info field by its C name (codegen.abi.INFO_FIELDS; the status as its code); {} over sockets
    info: Dict[str, Any] = field(default_factory=dict)

    @property
    def u0(self) -> np.ndarray:
        """The first input, the one to apply (raises SolverError when nu is not known)."""
        if self._nu is None:
            raise SolverError("u0 needs the number of inputs per stage: give the client manifest=... or nu=...")
        return self.solution[: self._nu]

    _nu: Optional[int] = None

    @property
    def converged(self) -> bool:
        """True when the solve converged (exit_status is ``Status.CONVERGED.wire``)."""
        return self.exit_status == abi.Status.CONVERGED.wire


def _check_real_block(name: str, val: Any) -> None:
    """A parameter block's value must hold real numbers only (no bool, complex or string)."""
    if isinstance(val, (str, bytes)):
        raise SolverError(f"{name}: expected real numbers, got a string")
    try:
        a = np.asarray(val)
    except (TypeError, ValueError):
        a = None
    if a is not None and a.dtype.kind in "iuf":
        if a.dtype.kind == "f" and isinstance(val, (list, tuple)):
            flat = [x for it in val for x in (it if isinstance(it, (list, tuple)) else [it])]
            if any(isinstance(x, (bool, np.bool_)) for x in flat):
                raise SolverError(f"{name}: expected real numbers, got a boolean")
        return
    kinds = {"b": "booleans", "c": "complex numbers", "U": "strings", "S": "strings"}
    if a is not None and a.dtype.kind in kinds:
        raise SolverError(f"{name}: expected real numbers, got {kinds[a.dtype.kind]}")
    # ragged (obstacle items of different lengths) or objects: check every value
    for it in (val if isinstance(val, (list, tuple)) else [val]):
        for x in (it if isinstance(it, (list, tuple)) else [it]):
            if not _real(x):
                raise SolverError(f"{name}: expected real numbers, got {x!r}")


def _ndim(val: Any) -> Optional[int]:
    """np.ndim, or None for items of different lengths."""
    try:
        return int(np.ndim(val))
    except ValueError:
        return None


def _shape_words(val: Any) -> str:
    try:
        shape = np.shape(val)
    except ValueError:
        return "items of different shapes"
    return "a scalar" if shape == () else f"an array of shape {shape}"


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
            _check_real_block(name, val)
            flat_given = _ndim(val) == 1 and len(val) == size and b["kind"] in ("circles", "segments")
            if b.get("per_stage"):
                if _ndim(val) is None:
                    raise SolverError(f"{name}: expected an array with one row per stage, got rows of "
                                      f"different lengths")
                a = np.asarray(val, dtype=float)
                N, n = b["size"] // b["stage_size"], b["stage_size"]
                if not (a.shape == (N, n) or (n == 1 and a.shape == (N,))):
                    raise SolverError(f"{name}: expected an array of shape (N, n) = ({N}, {n}) (one row per "
                                      f"stage), got shape {a.shape}")
                flat = list(a.reshape(-1))
            elif b["kind"] in ("circles", "segments") and not flat_given:
                if _ndim(val) == 0 or any(_ndim(it) != 1 for it in val):
                    raise SolverError(f"{name}: expected a list of items of {b['item']} numbers each "
                                      f"(or one flat sequence of {size}), got "
                                      f"{_shape_words(val)}")
                items = [list(map(float, it)) for it in val]
                if len(items) > b["count"]:
                    raise SolverError(f"{name}: {len(items)} items but only {b['count']} slots")
                for i, it in enumerate(items):
                    if len(it) != b["item"]:
                        raise SolverError(f"{name}[{i}]: expected {b['item']} numbers, got {len(it)}")
                flat = [v for it in items for v in it] + b["pad"] * (b["count"] - len(items))
            else:
                if _ndim(val) != 0 and _ndim(val) != 1:
                    raise SolverError(f"{name}: expected a flat sequence of {size} numbers, got "
                                      f"{_shape_words(val)}; nothing is reshaped")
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


def _is_count(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


#: manifest keys the binding reads, and what each must be
_MANIFEST_KEYS = {
    "name": (lambda v: isinstance(v, str) and v.isidentifier(), "a C identifier"),
    "library": (lambda v: isinstance(v, str) and v != "" and "/" not in v and "\\" not in v
                and v not in (".", ".."), "a file name in the folder"),
    **{k: (_is_count, "an integer >= 0") for k in ("nx", "nu", "N", "nz", "np", "nh", "nh_stage", "ny")},
    "groups": (lambda v: isinstance(v, list) and all(isinstance(g, str) for g in v), "a list of names"),
    "parameters": (lambda v: isinstance(v, list) and all(
        isinstance(b, dict) and isinstance(b.get("name"), str) and _is_count(b.get("offset"))
        and _is_count(b.get("size")) and isinstance(b.get("kind"), str) for b in v),
        "a list of blocks with name, offset, size and kind"),
    "constraints_per_stage": (lambda v: isinstance(v, list) and all(
        isinstance(c, dict) and c.get("kind") in ("eq", "ineq") and _is_count(c.get("offset"))
        and _is_count(c.get("count")) and isinstance(c.get("group"), str) for c in v),
        "a list of constraint sets with group, kind, offset and count"),
}


def read_manifest(path: Union[str, Path]) -> Dict[str, Any]:
    """A solver folder's manifest.json, read and checked: :class:`SolverError` naming the file
    when it is not JSON, is not an object, or lacks or mistypes a key the binding reads."""
    path = Path(path)
    try:
        m = json.loads(path.read_text())
    except OSError as e:
        raise SolverError(f"{path}: cannot read it ({e.strerror or e})") from None
    except UnicodeDecodeError:
        raise SolverError(f"{path}: not a manifest (not UTF-8 text); rebuild the folder") from None
    except ValueError as e:
        raise SolverError(f"{path}: not a manifest (not valid JSON: {e}); rebuild the folder") from None
    if not isinstance(m, dict):
        raise SolverError(f"{path}: not a manifest (a JSON {type(m).__name__}, not an object); "
                          f"rebuild the folder")
    missing = [k for k in _MANIFEST_KEYS if k not in m]
    if missing:
        raise SolverError(f"{path}: missing key{'s' if len(missing) > 1 else ''} {', '.join(missing)}; "
                          f"rebuild the folder")
    for k, (ok, what) in _MANIFEST_KEYS.items():
        if not ok(m[k]):
            raise SolverError(f"{path}: key {k!r} must be {what}, got {m[k]!r:.80}; rebuild the folder")
    return m


def _check_description(lib: C.CDLL, m: Dict[str, Any], path: Path, mpath: Path) -> str:
    """The manifest checked against the library's own description (codegen/describe.py):
    :class:`SolverError` naming every difference; returns the build fingerprint."""
    n = m["name"]
    try:
        fn = getattr(lib, f"{n}_description")
    except AttributeError:
        raise SolverError(f"{path}: has no function {n}_description: not the library of solver {n!r} "
                          f"named by {mpath}, or built by an older generator; rebuild the folder") from None
    fn.restype = C.c_char_p
    fn.argtypes = []
    try:
        desc = json.loads(fn().decode())
        if not isinstance(desc, dict):
            raise ValueError("not an object")
    except (ValueError, UnicodeDecodeError, AttributeError) as e:
        raise SolverError(f"{path}: its description is unreadable ({e}); rebuild the folder") from None
    diff = manifest_mismatches(m, desc)
    if diff:
        raise SolverError(f"{mpath} does not match the library {path}: " + "; ".join(diff)
                          + "; rebuild the folder (the manifest and the library must come from one build)")
    return str(desc["fingerprint"])


class Solver:
    """A generated solver loaded in-process. Use :func:`load`."""

    def __init__(self, folder: Union[str, Path], _library: "Optional[tuple]" = None):
        folder = Path(folder)
        mpath = folder / "manifest.json"
        if not mpath.exists():
            raise SolverError(f"{folder}: no manifest.json; build the solver first "
                              f"(python -m codegen build ...)")
        self.folder = folder
        self.manifest: Dict[str, Any] = read_manifest(mpath)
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
        self._lib, self.fingerprint = _library or _load_library(lib)
        #: the build's fingerprint, the same in manifest.json and in the library
        self.build_fingerprint: str = _check_description(self._lib, m, lib, mpath)
        self._lock = threading.RLock()
        self._groups_on = False
        self._guard_state: Optional[tuple] = None
        n = self.name
        L = self._lib

        def sym(name: str):
            try:
                return getattr(L, f"{n}_{name}")
            except AttributeError:
                raise SolverError(f"{lib}: has no function {n}_{name}; it is not a complete library of "
                                  f"solver {n!r}; rebuild the folder") from None

        self._size = sym("solver_size")
        self._size.restype = C.c_size_t
        self._init = sym("init")
        self._reset = sym("reset")
        self._solve = sym("solve")
        self._evaluate = sym("evaluate")
        self._evaluate_grad = sym("evaluate_grad")
        self._settings = sym("settings")
        self._settings.restype = C.POINTER(_Settings)
        self._group_array = sym("group_array")
        self._group_array.restype = C.POINTER(C.c_double)
        self._use_groups = sym("use_group_settings")
        self._set_guard = sym("set_guard")
        self._set_guard.argtypes = [C.c_void_p, C.c_int, C.c_double]
        self._set_warm_start = getattr(L, f"{n}_set_warm_start", None)
        if self._set_warm_start is not None:
            self._set_warm_start.restype = C.c_int
            self._set_warm_start.argtypes = [C.c_void_p, C.c_int]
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
        self._check_library(lib)

    def _check_library(self, lib: Path) -> None:
        """The library's own dimensions must be the manifest's (a stale manifest or library is
        an error here, not a crash later)."""
        view_fn = getattr(self._lib, f"{self.name}_view", None)
        if view_fn is None:
            return
        view_fn.restype = _View
        view_fn.argtypes = [C.c_void_p]
        v = view_fn(self._ptr)
        got = {"nz": v.nz, "np": v.np, "ny": v.ny, "nu": v.nu}
        want = {"nz": self.nz, "np": self.np, "ny": self.ny, "nu": self.nu}
        if got != want:
            raise SolverError(f"{lib} does not match {self.folder / 'manifest.json'}: the library has "
                              f"{got}, the manifest {want}; rebuild the folder")

    def clone(self) -> "Solver":
        """A second solver on the same library with its own workspace (for another thread):
        the same settings, group settings and guard, and a cold start."""
        with self._lock:
            other = Solver(self.folder, _library=(self._lib, self.fingerprint))
            src, dst = self._settings(self._ptr).contents, other._settings(other._ptr).contents
            for k in RUNTIME_SETTINGS:
                f = abi.SETTING[k].c_field
                setattr(dst, f, getattr(src, f))
            for which in (g.index for g in abi.GROUP_ARRAYS if not g.output):
                a, b = self._group_array(self._ptr, which), other._group_array(other._ptr, which)
                for i in range(len(self.groups)):
                    b[i] = a[i]
            other._use_groups(other._ptr, 1 if self._groups_on else 0)
            other._groups_on = self._groups_on
            if self._guard_state is not None:
                other.set_guard(*self._guard_state)
            return other

    # ------------------------------------------------------------- settings
    @property
    def settings(self) -> Dict[str, Any]:
        """Current run-time settings."""
        s = self._settings(self._ptr).contents
        current = {k: abi.SETTING[k].from_c(getattr(s, abi.SETTING[k].c_field)) for k in RUNTIME_SETTINGS}
        return current | {"lbfgs_memory": s.lbfgs_memory, "use_multipliers": s.use_multipliers}

    def _check_direction(self, v: Any) -> str:
        """settings direction=: "lbfgs", or "gauss-newton" where its kernels were generated."""
        v = _check_setting("direction", v)
        built = self.manifest.get("settings", {}).get("direction", "lbfgs")
        if v == "gauss-newton" and built != "gauss-newton":
            raise SolverError("setting direction: this solver was built without the Gauss-Newton kernels; "
                              "build it with settings(direction='gauss-newton') (it can then switch to "
                              "'lbfgs' at run time)")
        return v

    @_locked
    def set_settings(self, **kwargs: float) -> None:
        """Change run-time settings (e.g. ``time_budget_ms=0`` to lift the budget).

        Every value is checked first against its C type and valid range (``codegen.abi.SETTINGS``,
        e.g. iteration limits: integers from 1 to 2^31 - 1; the penalty factor: > 1); a bad one
        raises :class:`SolverError` naming the setting, and nothing is changed.
        """
        checked = {}
        for k, v in kwargs.items():
            if k == "direction":
                checked[k] = self._check_direction(v)
                continue
            if k not in RUNTIME_SETTINGS:
                from .settings import did_you_mean, setting_names
                if k not in setting_names():  # a misspelt name: the closest valid one first
                    raise SolverError(f"set_settings: unknown setting {k!r}; "
                                      f"{did_you_mean(k, RUNTIME_SETTINGS + tuple(setting_names()))}"
                                      f"these can change at run time: {', '.join(RUNTIME_SETTINGS)}")
                raise SolverError(f"set_settings: setting {k!r} cannot be changed at run time (it is fixed "
                                  f"when the solver is built: settings({k}=...) of the problem); "
                                  f"these can: {', '.join(RUNTIME_SETTINGS)}")
            checked[k] = _check_setting(k, v)
        s = self._settings(self._ptr).contents
        for k, v in checked.items():
            setattr(s, abi.SETTING[k].c_field, abi.SETTING[k].c_value(v))

    @_locked
    def set_group_settings(self, penalty_scale: Optional[Dict[str, float]] = None,
                           factor: Optional[Dict[str, float]] = None,
                           tolerance: Optional[Dict[str, float]] = None, enable: bool = True) -> None:
        """Per-constraint-group penalty schedules: initial penalty scale (> 0), factor (>= 1:
        1 keeps that group's penalty fixed) and tolerance (> 0), each a dict by group name.

        All values are checked before any is set; a bad one raises :class:`SolverError`
        naming the group and the setting.
        """
        staged = []
        for what, d in (("penalty_scale", penalty_scale), ("factor", factor), ("tolerance", tolerance)):
            which = abi.GROUP_ARRAY[what]
            if d is None:
                continue
            if not isinstance(d, dict):
                raise SolverError(f"group setting {what}: expected a dict by group name, got {d!r}")
            for g, v in d.items():
                if g not in self.groups:
                    raise SolverError(f"{what}: unknown constraint group {g!r}; groups: {', '.join(self.groups)}")
                if not _real(v) or not math.isfinite(float(v)):
                    raise SolverError(f"group setting {what}[{g!r}]: expected a finite real number, got {v!r}")
                v = float(v)
                ga = abi.GROUP_ARRAYS[which]
                if not (v > ga.low if ga.low_open else v >= ga.low):
                    raise SolverError(f"group setting {what}[{g!r}]: expected a number "
                                      f"{'>' if ga.low_open else '>='} {ga.low:g}, got {v!r}")
                staged.append((which, self.groups.index(g), v))
        if not isinstance(enable, (bool, np.bool_)):
            raise SolverError(f"group settings: enable must be True or False, got {enable!r}")
        for which, i, v in staged:
            self._group_array(self._ptr, which)[i] = v
        self._use_groups(self._ptr, 1 if enable else 0)
        self._groups_on = bool(enable)

    @_locked
    def set_guard(self, enabled: bool, tolerance: Optional[float] = None) -> None:
        """Turn the safety guard on or off; ``tolerance`` (>= 0) on the guarded group's G entries."""
        if not isinstance(enabled, (bool, np.bool_)):
            raise SolverError(f"set_guard: enabled must be True or False, got {enabled!r}")
        if tolerance is not None and (not _real(tolerance) or not math.isfinite(float(tolerance))
                                      or float(tolerance) < 0):
            raise SolverError(f"set_guard: tolerance must be a finite number >= 0, got {tolerance!r}")
        self._set_guard(self._ptr, 1 if enabled else 0, -1.0 if tolerance is None else float(tolerance))
        self._guard_state = (bool(enabled), tolerance)

    @_locked
    def reset(self) -> None:
        """Forget the warm start: the next solve without a guess starts from the fallback plan
        (as ``warm_start="none"``)."""
        self._reset(self._ptr)

    # ---------------------------------------------------------------- input
    def _vector(self, v, n: int, what: str) -> np.ndarray:
        """v as n finite doubles: a flat sequence or 1-D array of real numbers (no bool, complex,
        string or nested sequence), else :class:`SolverError` naming ``what``."""
        if isinstance(v, (str, bytes)):
            raise SolverError(f"{what}: expected {n} real numbers, got a string")
        try:
            raw = np.asarray(v)
        except (TypeError, ValueError) as e:
            raise SolverError(f"{what}: expected {n} real numbers ({e})") from None
        if raw.ndim != 1:
            raise SolverError(f"{what}: expected a flat sequence of {n} real numbers, got "
                              f"{'a scalar' if raw.ndim == 0 else 'an array of shape %s' % (raw.shape,)}")
        if raw.dtype.kind not in "iuf" or (raw.dtype == object):
            kinds = {"b": "booleans", "c": "complex numbers", "U": "strings", "S": "strings",
                     "O": "objects that are not all real numbers"}
            raise SolverError(f"{what}: expected real numbers, got {kinds.get(raw.dtype.kind, raw.dtype)}")
        if isinstance(v, (list, tuple)) and raw.dtype.kind == "f" and \
                any(isinstance(x, (bool, np.bool_)) for x in v):
            raise SolverError(f"{what}: expected real numbers, got a boolean")
        a = np.ascontiguousarray(raw, dtype=float)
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
    @_locked
    def solve(self, p: Optional[Sequence[float]] = None, initial_guess: Optional[Sequence[float]] = None,
              initial_lagrange_multipliers: Optional[Sequence[float]] = None,
              initial_penalty: Optional[float] = None, warm_start: WarmStart = "shift",
              **blocks: Any) -> SolverResult:
        """Solve for parameter vector ``p`` (or named blocks); returns a :class:`SolverResult`.

        Blocks left out take their defaults, so ``solve()`` with no arguments solves a problem
        whose blocks all have defaults (or that has none, as an NLP without parameters).

        Without ``initial_guess``, ``warm_start`` says where the solve starts once a
        previous solution exists: ``"shift"`` (the default) from that solution shifted by
        one stage, z = (u_1, ..., u_{N-1}, u_{N-1}), as a receding horizon moves on;
        ``"previous"`` from that solution as it is (a re-solve of the same instance);
        ``"none"`` from the solver's fallback plan, as after :meth:`reset`. Before any
        solution, and after :meth:`reset`, every mode starts from the fallback plan. Any
        start is projected onto the input constraints. ``warm_start`` is ignored when
        ``initial_guess`` is given.
        """
        if not isinstance(warm_start, str) or warm_start not in WARM_STARTS:
            raise SolverError(f"warm_start: expected one of {', '.join(map(repr, WARM_STARTS))}, "
                              f"got {warm_start!r}")
        if self._set_warm_start is None and warm_start != "previous":
            raise SolverError(f"{self.name}: the library has no {self.name}_set_warm_start (built by an "
                              f"older generator, it starts from the previous solution only); rebuild the "
                              f"folder, or pass warm_start='previous'")
        if p is None:
            try:
                p = self.parameter_vector(**blocks)  # blocks left out take their defaults
            except SolverError as e:
                if blocks:
                    raise
                raise SolverError(f"solve: give the parameter vector p or named blocks ({e})") from None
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
        if self._set_warm_start is not None:
            self._set_warm_start(self._ptr, WARM_STARTS[warm_start])
        rc = self._solve(self._ptr, pa.ctypes.data_as(dp),
                         z0.ctypes.data_as(dp) if z0 is not None else None,
                         y0.ctypes.data_as(dp) if y0 is not None else None,
                         C.pointer(q0) if q0 is not None else None,
                         z.ctypes.data_as(dp), y.ctypes.data_as(dp), C.byref(info))
        if rc != 0:
            raise SolverError(self._rejection(rc, info, pa))
        norms = self._group_array(self._ptr, abi.GROUP_ARRAY["norms"])
        pens = self._group_array(self._ptr, abi.GROUP_ARRAY["penalties"])
        viols = self._group_array(self._ptr, abi.GROUP_ARRAY["violations"])
        res = SolverResult(
            exit_status=status_name(info.status),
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
            constraints_met=bool(info.constraints_met),
            stationarity=info.stationarity, complementarity=info.complementarity,
            info={f.name: getattr(info, f.name) for f in abi.INFO_FIELDS})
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
                if b.get("per_stage"):
                    return f"{b['name']} stage {i // b['stage_size']} [{i % b['stage_size']}]"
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
                f"{status_name(info.status)})")

    # ------------------------------------------------------------ evaluate
    @_locked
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

    @_locked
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

    @_locked
    def gauss_newton_step(self, p: Sequence[float], z: Sequence[float], q: float, gamma: float) -> np.ndarray:
        """The Gauss-Newton direction d at p, z (z - d is the step) of J + q ||G||^2 with PANOC's
        step gamma: the inputs Pi(z - gamma grad) moves are held there (a solver built with
        ``direction="gauss-newton"``; for diagnostics and tests)."""
        name = self.manifest["name"]
        fn = getattr(self._lib, f"{name}_direction_at", None) if hasattr(self._lib, f"{name}_direction_at") else None
        if fn is None:
            raise SolverError("gauss_newton_step: this solver was built without the Gauss-Newton kernels "
                              "(settings(direction='gauss-newton'))")
        dp = C.POINTER(C.c_double)
        fn.argtypes = [C.c_void_p, dp, dp, C.c_double, C.c_double, dp]
        fn.restype = C.c_int
        pa = self._vector(p, self.np, "parameter")
        za = self._vector(z, self.nz, "z")
        d = np.zeros(self.nz)
        rc = fn(self._ptr, pa.ctypes.data_as(dp), za.ctypes.data_as(dp), float(q), float(gamma), d.ctypes.data_as(dp))
        if rc != 0:
            raise SolverError(f"gauss_newton_step: no step at this point (code {rc})")
        return d


def load(folder: Union[str, Path]) -> Solver:
    """Load a generated solver folder (with its compiled shared library)."""
    return Solver(folder)
