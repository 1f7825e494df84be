"""Automatic tuning: an Optuna search over the run-time weights and solver settings, run on Dask.

    python -m sim tune SCENARIO.json ... --trials N --out DIR [--scheduler ADDRESS] [--workers K]
        [--space SPACE.toml] [--with-settings] [--holdout SCENARIO.json ...] [--seed S] [--timeout-s T]
        [--perception ideal|lidar|both] [--escape] [--min-clearance M] [--max-violation V]

The search space is read at run time from the tunable build (``sim.variants`` "tune"): every entry
of every weight block of its manifest (log-uniform from a tenth to ten times the default) and, with
``--with-settings``, the run-time solver settings the binding accepts (``Solver.settings``, ranges
clipped to what ``codegen.settings.SolverSettings`` validates) and the initial penalty scale of each
constraint group. ``SPACE.toml`` overrides ranges, pins entries or adds settings (`load_space`).

One trial flies every scenario of the battery (with each perception asked for) with one set of
values and is scored by `score`: a collision, a clearance below the required minimum, a missed
goal or a constraint group violated beyond the allowed violation (metres, radians) makes the trial infeasible (Optuna's constraint, never averaged into the objective); among
feasible trials the objective is the mean time to goal. Trials are Dask tasks (`fly_trial`): on an
embedded ``LocalCluster`` of K worker processes, or on the cluster at ``--scheduler``. The study
lives in ``DIR/study.db`` (SQLite, written by this process only), so a killed run resumes and
repeats no finished trial; a trial that was running when the run was killed is marked failed and
queued again with the same values. A worker that dies mid-trial costs that trial only: Dask runs
it again on another worker, and a trial that keeps failing is marked failed.
"""
from __future__ import annotations

import contextlib
import copy
import csv
import fcntl
import json
import math
import os
import socket
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Iterator, Sequence, TextIO

import numpy as np

from .scene import SAFETY_DISTANCE, ScenarioError, load_scenario, scenario_from_dict
from .solvers import REPO_ROOT

#: settings left out of the default space: the time budget is the deadline of the real-time loop,
#: not a tuning knob (a SPACE.toml may still search it)
EXCLUDED_SETTINGS = ("time_budget_ms",)
#: default clearance required of a feasible trial: the 0.4 m safety distance less 2 cm for the
#: flight between the 20 Hz prediction points
DEFAULT_MIN_CLEARANCE = round(SAFETY_DISTANCE - 0.02, 6)
#: Optuna constraints of a trial (feasible when all are <= 0), in the order of `Score.constraints`
CONSTRAINT_NAMES = ("collisions", "clearance_shortfall_m", "missed_goals", "violation_excess")
#: default largest violation a feasible trial's solver may report at any step, in the constraints'
#: own units (metres of penetration into an obstacle's margin, radians of rate excess); the
#: default formulation meets 1 mm except where a state fixed by x_0 is already inside a margin
DEFAULT_MAX_VIOLATION = 0.01
DEFAULT_SCENARIOS = ("cylinder", "two_walls", "opening")
STUDY_NAME = "tune"


class TuneError(ValueError):
    """A bad search space, scenario list, option or study folder; the message names what is wrong."""


# --------------------------------------------------------------------------------- search space
@dataclass(frozen=True)
class Dim:
    """One searched value.

    Attributes:
        name: the Optuna parameter name: ``qx.2`` (weight block entry), ``setting.initial_penalty``,
            ``group.penalty_scale.obstacles`` (``penalty_scale``, ``factor`` or ``tolerance`` of a group).
        low, high: the range; log: sampled log-uniformly; integer: an integer setting.
        default: the build's (or the binding's) value, the study's first trial.
    """

    name: str
    low: float
    high: float
    default: float
    log: bool = True
    integer: bool = False

    def distribution(self) -> Any:
        """The Optuna distribution of this dimension."""
        import optuna

        if self.integer:
            return optuna.distributions.IntDistribution(int(self.low), int(self.high), log=self.log)
        return optuna.distributions.FloatDistribution(float(self.low), float(self.high), log=self.log)


@dataclass
class SolverDescription:
    """What the tunable build exposes at run time: weight blocks, run-time settings, groups."""

    folder: str
    weights: dict[str, list[float]]
    settings: dict[str, float]
    integer_settings: tuple[str, ...]
    groups: list[str]
    #: `sim.variants.source_fingerprint` of the sources the build came from
    sources: str | None = None

    @classmethod
    def from_folder(cls, folder: str | Path) -> "SolverDescription":
        """Read the manifest's weight blocks and groups, and the loaded solver's run-time settings."""
        from .solvers import _codegen

        codegen = _codegen()
        from codegen import binding  # noqa: PLC0415

        solver = codegen.load(str(folder))
        man = solver.manifest
        weights = {b["name"]: [float(x) for x in b.get("default") or []]
                   for b in man["parameters"] if b.get("kind") == "weight"}
        runtime = getattr(binding, "RUNTIME_SETTINGS", tuple(solver.settings))
        current = solver.settings
        settings: dict[str, float] = {}
        ints: list[str] = []
        for k in runtime:
            v = current.get(k)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                continue
            settings[k] = float(v)
            if isinstance(v, int):
                ints.append(k)
        return cls(folder=str(folder), weights=weights, settings=settings, integer_settings=tuple(ints),
                   groups=list(solver.groups), sources=_variant_sources())


def _variant_sources() -> str:
    from .variants import source_fingerprint

    return source_fingerprint()


def _settings_valid(name: str, value: float, desc: SolverDescription) -> bool:
    """True when `value` of setting `name` passes the toolchain's settings validation."""
    from .solvers import _codegen

    _codegen()
    from codegen.errors import ProblemError  # noqa: PLC0415
    from codegen.settings import SolverSettings  # noqa: PLC0415

    known = {f for f in SolverSettings.__dataclass_fields__}
    if name not in known:
        return math.isfinite(value) and value > 0
    kw = {k: (int(v) if k in desc.integer_settings else v) for k, v in desc.settings.items() if k in known}
    kw[name] = int(value) if name in desc.integer_settings else float(value)
    try:
        SolverSettings(**kw).validate()
    except (ProblemError, TypeError, ValueError):
        return False
    return True


def _clip_to_valid(name: str, bound: float, default: float, desc: SolverDescription) -> float:
    """Move `bound` towards `default` (geometrically) until the setting validates."""
    if _settings_valid(name, bound, desc):
        return bound
    lo, hi = math.log(default), math.log(bound)   # default valid, bound not
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if _settings_valid(name, math.exp(mid), desc):
            lo = mid
        else:
            hi = mid
    edge = math.exp(lo)
    inward = float(f"{edge * (1.01 if bound < default else 0.99):.3g}")   # a round number just inside
    return inward if _settings_valid(name, inward, desc) and min(edge, default) <= inward <= max(edge, default) \
        else edge


def default_space(desc: SolverDescription, with_settings: bool = False, spread: float = 10.0) -> list[Dim]:
    """Every weight entry log-uniform in [default/spread, default*spread]; with `with_settings`,
    also every positive non-integer run-time setting (ranges clipped to valid values, the time
    budget left out) and each group's initial penalty scale in [1/spread, spread]."""
    dims = [Dim(f"{b}.{i}", d / spread, d * spread, d)
            for b, vals in desc.weights.items() for i, d in enumerate(vals) if d > 0]
    if with_settings:
        for k, d in desc.settings.items():
            if k in EXCLUDED_SETTINGS or k in desc.integer_settings or not d > 0:
                continue
            lo = _clip_to_valid(k, d / spread, d, desc)
            hi = _clip_to_valid(k, d * spread, d, desc)
            if hi > lo:
                dims.append(Dim(f"setting.{k}", lo, hi, d))
        dims += [Dim(f"group.penalty_scale.{g}", 1.0 / spread, spread, 1.0) for g in desc.groups]
    return dims


def _dim_default(name: str, desc: SolverDescription) -> tuple[float, bool]:
    """(default value, integer?) of a parameter name; TuneError on an unknown name."""
    parts = name.split(".")
    if parts[0] == "setting" and len(parts) == 2:
        if parts[1] not in desc.settings:
            raise TuneError(f"space: unknown run-time setting {parts[1]!r}; settings: {', '.join(desc.settings)}")
        return desc.settings[parts[1]], parts[1] in desc.integer_settings
    if parts[0] == "group" and len(parts) == 3:
        field_, g = parts[1], parts[2]
        if g not in desc.groups:
            raise TuneError(f"space: unknown constraint group {g!r}; groups: {', '.join(desc.groups)}")
        base = {"penalty_scale": 1.0, "factor": desc.settings.get("penalty_factor", 1.0),
                "tolerance": desc.settings.get("constraint_tolerance", 1.0)}
        if field_ not in base:
            raise TuneError(f"space: group field {field_!r}: expected penalty_scale, factor or tolerance")
        return base[field_], False
    if len(parts) == 2 and parts[0] in desc.weights:
        vals = desc.weights[parts[0]]
        if not parts[1].isdigit() or int(parts[1]) >= len(vals):
            raise TuneError(f"space: {name!r}: index out of range for weight block {parts[0]} (size {len(vals)})")
        return vals[int(parts[1])], False
    raise TuneError(f"space: unknown name {name!r}; expected BLOCK.INDEX with a weight block of "
                    f"{', '.join(desc.weights)}, setting.NAME or group.FIELD.GROUP")


def _range_from(spec: Any, where: str, integer: bool, default: float) -> tuple[float, float, bool] | float | None:
    """[low, high] / {low, high, log} -> (low, high, log); a number -> pinned value; false -> None."""
    if spec is False:
        return None
    if isinstance(spec, bool):
        raise TuneError(f"space: {where}: true is not a range; give [low, high], a number or false")
    if isinstance(spec, (int, float)):
        if not math.isfinite(spec):
            raise TuneError(f"space: {where}: expected a finite number, got {spec!r}")
        return float(spec)
    log = True
    if isinstance(spec, dict):
        unknown = set(spec) - {"low", "high", "log"}
        if unknown or "low" not in spec or "high" not in spec:
            raise TuneError(f"space: {where}: expected {{low = ..., high = ..., log = true|false}}, got {spec!r}")
        low, high, log = spec["low"], spec["high"], spec.get("log", True)
        if not isinstance(log, bool):
            raise TuneError(f"space: {where}: log must be true or false, got {log!r}")
    elif isinstance(spec, list) and len(spec) == 2:
        low, high = spec
    else:
        raise TuneError(f"space: {where}: expected [low, high], {{low, high, log}}, a number or false, got {spec!r}")
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in (low, high)):
        raise TuneError(f"space: {where}: low and high must be finite numbers, got {low!r}, {high!r}")
    if not low < high:
        raise TuneError(f"space: {where}: expected low < high, got [{low}, {high}]")
    if log and low <= 0:
        raise TuneError(f"space: {where}: a log-uniform range needs low > 0, got {low}; add log = false")
    if integer and (low != int(low) or high != int(high)):
        raise TuneError(f"space: {where}: an integer setting needs integer bounds, got [{low}, {high}]")
    return float(low), float(high), log


@dataclass
class Space:
    """The searched dimensions and the pinned values (names as in `Dim`)."""

    dims: list[Dim]
    fixed: dict[str, float] = field(default_factory=dict)

    def defaults(self) -> dict[str, float]:
        """The default value of every searched dimension (the study's first trial)."""
        out: dict[str, float] = {}
        for d in self.dims:
            v = min(max(d.default, d.low), d.high)
            out[d.name] = int(round(v)) if d.integer else float(v)
        return out

    def distributions(self) -> dict[str, Any]:
        """Optuna distributions by parameter name."""
        return {d.name: d.distribution() for d in self.dims}

    def describe(self) -> list[dict[str, Any]]:
        """JSON-able list of the dimensions (stored with the study, compared on resume)."""
        return [asdict(d) for d in self.dims] + [{"name": k, "fixed": v} for k, v in sorted(self.fixed.items())]


def load_space(desc: SolverDescription, path: str | Path | None = None, with_settings: bool = False) -> Space:
    """The default space (`default_space`) with the overrides of a SPACE.toml.

    Tables ``[weights]``, ``[settings]`` and ``[groups]``; each key is a name and its value a range
    ``[low, high]`` (log-uniform), ``{low = .., high = .., log = false}``, a number (pinned to it) or
    ``false`` (left at its default, not searched)::

        [weights]
        qx = [0.5, 50]          # every entry of block qx
        "qx.2" = [10, 400]      # one entry (0-based index)
        qdu = false
        [settings]
        initial_penalty = [100, 10000]
        max_inner_iterations = {low = 100, high = 1000}
        [groups]
        "penalty_scale.obstacles" = [0.1, 10]

    TuneError names the first bad table, key or range.
    """
    import tomllib

    dims = {d.name: d for d in default_space(desc, with_settings)}
    fixed: dict[str, float] = {}
    if path is None:
        return Space(list(dims.values()), fixed)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except OSError as exc:
        raise TuneError(f"space {path}: cannot read the file ({exc.strerror})") from exc
    except tomllib.TOMLDecodeError as exc:
        raise TuneError(f"space {path}: not valid TOML ({exc})") from exc
    for table in data:
        if table not in ("weights", "settings", "groups") or not isinstance(data[table], dict):
            raise TuneError(f"space {path}: unknown table {table!r}; expected [weights], [settings] or [groups]")
    prefix = {"weights": "", "settings": "setting.", "groups": "group."}
    for table, entries in data.items():
        for key, spec in entries.items():
            if table == "weights" and key in desc.weights:      # a whole block
                names = [f"{key}.{i}" for i in range(len(desc.weights[key]))]
            else:
                names = [prefix[table] + key]
            for name in names:
                default, integer = _dim_default(name, desc)
                r = _range_from(spec, f"[{table}] {key}", integer, default)
                dims.pop(name, None)
                fixed.pop(name, None)
                if r is None:
                    continue
                if isinstance(r, float):
                    fixed[name] = int(r) if integer else r
                    continue
                low, high, log = r
                dims[name] = Dim(name, low, high, default, log=log, integer=integer)
    for name, value in fixed.items():
        if name.startswith("setting.") and not _settings_valid(name[8:], value, desc):
            raise TuneError(f"space {path}: {name} = {value} is not a valid setting value")
    for d in dims.values():
        if d.name.startswith("setting.") and not (_settings_valid(d.name[8:], d.low, desc)
                                                  and _settings_valid(d.name[8:], d.high, desc)):
            raise TuneError(f"space {path}: {d.name} range [{d.low}, {d.high}] holds invalid setting values")
    if not dims:
        raise TuneError(f"space {path}: nothing left to search (every entry pinned or switched off)")
    return Space(list(dims.values()), fixed)


@dataclass
class Setup:
    """The solver configuration of one trial: weight blocks, settings and group schedules."""

    weights: dict[str, list[float]]
    settings: dict[str, float]
    groups: dict[str, dict[str, float]] | None


def make_setup(values: dict[str, float], desc: SolverDescription) -> Setup:
    """Full weight blocks (defaults where not given), settings and group schedules of a trial.

    Group schedules are passed only when a group value differs from its default (so the default
    trial is the build's own schedule); then every group gets a penalty scale, a factor and a
    tolerance (1, the trial's penalty_factor and constraint_tolerance unless set per group), since
    per-group schedules replace the global ones in the solver."""
    weights = copy.deepcopy(desc.weights)
    settings: dict[str, float] = {}
    group_vals: dict[str, dict[str, float]] = {}
    for name, v in values.items():
        parts = name.split(".")
        if parts[0] == "setting":
            settings[parts[1]] = int(v) if parts[1] in desc.integer_settings else float(v)
        elif parts[0] == "group":
            if float(v) != _dim_default(name, desc)[0]:
                group_vals.setdefault(parts[1], {})[parts[2]] = float(v)
        else:
            weights[parts[0]][int(parts[1])] = float(v)
    groups = None
    if group_vals:
        factor = settings.get("penalty_factor", desc.settings.get("penalty_factor"))
        tol = settings.get("constraint_tolerance", desc.settings.get("constraint_tolerance"))
        groups = {
            "penalty_scale": {g: group_vals.get("penalty_scale", {}).get(g, 1.0) for g in desc.groups},
            "factor": {g: group_vals.get("factor", {}).get(g, factor) for g in desc.groups},
            "tolerance": {g: group_vals.get("tolerance", {}).get(g, tol) for g in desc.groups},
        }
    return Setup(weights, settings, groups)


# ------------------------------------------------------------------------------------- a trial
@dataclass
class Battery:
    """The scenarios a trial flies and how: validated scenario dictionaries, perceptions, options."""

    scenarios: list[dict[str, Any]]
    perceptions: tuple[str, ...] = ("ideal",)
    escape: bool = False
    seed: int = 0
    max_time_s: float | None = None

    @property
    def names(self) -> list[str]:
        return [s["name"] for s in self.scenarios]


def read_battery(names: Sequence[str], perceptions: Sequence[str] = ("ideal",), escape: bool = False,
                 seed: int = 0, max_time_s: float | None = None, what: str = "scenario") -> Battery:
    """Scenario files (or names under scenarios/) read and validated; TuneError names a bad one."""
    from .study import scenario_path

    out = []
    for n in names:
        try:
            p = scenario_path(n)
            sc = load_scenario(p)
            data = json.loads(Path(p).read_text())
        except ScenarioError as exc:
            raise TuneError(f"{what} {n}: {exc}") from exc
        data["name"] = sc.name
        out.append(data)
    seen = [d["name"] for d in out]
    dup = {n for n in seen if seen.count(n) > 1}
    if dup:
        raise TuneError(f"{what}s: the name {sorted(dup)[0]!r} appears twice")
    return Battery(out, tuple(perceptions), escape, seed, max_time_s)


def _worker_id() -> str:
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):
        return f"local:{socket.gethostname()}:{os.getpid()}"


@contextlib.contextmanager
def _file_lock(path: Path) -> Iterator[None]:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _solver_folder(folder: str, sources: str | None, tuning: dict[str, list[float]] | None) -> str:
    """The tunable build on the machine of this worker.

    `sources` is the tune process's `sim.variants.source_fingerprint` (generator, runtime,
    templates, example): a worker whose clone differs raises, so one study never mixes solvers.
    `folder` is used when it holds a build of these sources; otherwise (another machine) the
    worker builds the variant into its own clone's generated/ (once, under a file lock)."""
    from .solvers import DEFAULT_GENERATED
    from .variants import FINGERPRINT_FILE, ensure_variant, source_fingerprint

    mine = source_fingerprint()
    if sources is not None and mine != sources:
        raise RuntimeError(f"worker {_worker_id()}: its generator, runtime, templates or example differ from "
                           f"the tune process's (source fingerprint {mine[:12]} against {sources[:12]}); "
                           "bring its clone of the repository to the same commit")
    try:
        side = json.loads((Path(folder) / FINGERPRINT_FILE).read_text())
        if side.get("sources") == mine and (Path(folder) / "manifest.json").exists():
            return folder
    except (OSError, ValueError):
        pass
    with _file_lock(DEFAULT_GENERATED / ".tune_build.lock"):
        return str(ensure_variant("tune", DEFAULT_GENERATED, tuning))


def fly_trial(setup: Setup, battery: Battery, folder: str, sources: str | None = None,
              tuning: dict[str, list[float]] | None = None, keep_paths: bool = False) -> dict[str, Any]:
    """Fly every scenario of the battery with every perception (the Dask task of one trial).

    Returns {"runs": [run summaries], "worker", "host", "pid", "duration_s"}; with `keep_paths`,
    each run also has "path" (x, y every fifth RK4 substep)."""
    from .controllers import NmpcController
    from .loop import RunConfig, run_scenario
    from .study import RunSpec, make_solver
    from .supervisor import EscapeSupervisor

    t0 = time.perf_counter()
    folder = _solver_folder(folder, sources, tuning)
    runs = []
    for data in battery.scenarios:
        sc = scenario_from_dict(data)
        for perception in battery.perceptions:
            spec = RunSpec(label="tune", variant="tune", scenario=sc.name, perception=perception,
                           seed=battery.seed, weights=setup.weights, settings=setup.settings or None,
                           groups=setup.groups)
            solver = make_solver(folder, spec)
            ctrl: Any = NmpcController(solver, sc.goal, weights=setup.weights)
            if battery.escape:
                ctrl = EscapeSupervisor(ctrl, sc.goal)
            res = run_scenario(sc, RunConfig(perception=perception, seed=battery.seed,
                                             max_time_s=battery.max_time_s), controller=ctrl)
            s = {k: v for k, v in res.summary.items() if k != "events"}
            s["max_time_s"] = battery.max_time_s if battery.max_time_s is not None else sc.max_time_s
            if keep_paths:
                s["path"] = res.path[::5, :2].round(4).tolist()
            runs.append(s)
    return {"runs": runs, "worker": _worker_id(), "host": socket.gethostname(), "pid": os.getpid(),
            "duration_s": time.perf_counter() - t0}


@dataclass
class Score:
    """The score of one trial.

    objective: mean time to goal over the runs [s] (a missed goal counts as the run's time limit);
    constraints: (collisions, clearance shortfall [m], missed goals, excess of the largest per-group
    violation the solver reported, in metres and radians, over the allowed one), all <= 0 when feasible.
    """

    objective: float
    feasible: bool
    constraints: tuple[float, float, float, float]
    min_clearance_m: float
    max_violation: float
    solve_time_mean_ms: float
    solve_time_max_ms: float
    collisions: int
    missed: int
    times: dict[str, float | None]
    time_bound_fraction: float = 0.0


def score(runs: Sequence[dict[str, Any]], min_clearance: float = DEFAULT_MIN_CLEARANCE,
          max_violation: float = DEFAULT_MAX_VIOLATION) -> Score:
    """Score the runs of one trial: infeasible on any collision, clearance below `min_clearance`,
    missed goal, or a constraint group violated by more than `max_violation` (the run summaries'
    ``max_violation_<group>``: the largest violation the solver reported, in the constraints' own
    units, metres of penetration and radians); objective the mean time to goal."""
    if not runs:
        raise ValueError("score: a trial needs at least one run")
    times: dict[str, float | None] = {}
    tt, clear, means, maxes, viol, bound = [], [], [], [], [0.0], [0.0]
    collisions = missed = 0
    for r in runs:
        key = r["scenario"] + ("" if r.get("perception", "ideal") == "ideal" else f"/{r['perception']}")
        t = r.get("time_to_goal_s")
        times[key] = t
        if not r.get("reached") or t is None:
            missed += 1
            t = float(r.get("max_time_s") or r.get("duration_s") or 0.0)
        tt.append(float(t))
        collisions += bool(r.get("collision"))
        c = r.get("min_clearance_m")
        clear.append(float("inf") if c is None else float(c))
        if r.get("solve_time_mean_ms") is not None:
            means.append(float(r["solve_time_mean_ms"]))
        if r.get("solve_time_max_ms") is not None:
            maxes.append(float(r["solve_time_max_ms"]))
        viol += [float(v) for k, v in r.items() if k.startswith("max_violation_") and v is not None]
        bound.append(float(r.get("time_bound_fraction") or 0.0))
    cmin = min(clear)
    shortfall = max(0.0, min_clearance - cmin)
    vmax = max(viol)
    cons = (float(collisions), shortfall, float(missed), max(0.0, vmax - max_violation))
    return Score(objective=float(np.mean(tt)), feasible=all(c <= 0 for c in cons), constraints=cons,
                 min_clearance_m=cmin, solve_time_mean_ms=float(np.mean(means)) if means else float("nan"),
                 solve_time_max_ms=float(np.max(maxes)) if maxes else float("nan"),
                 collisions=collisions, missed=missed, times=times, max_violation=vmax,
                 time_bound_fraction=max(bound))


# ------------------------------------------------------------------------------------ the study
@dataclass
class TuneConfig:
    """Options of `run_study` (the command's flags)."""

    scenarios: Sequence[str] = DEFAULT_SCENARIOS
    out: str | Path = REPO_ROOT / "generated" / "tune"
    trials: int = 30
    scheduler: str | None = None
    workers: int | None = None
    space: str | Path | None = None
    with_settings: bool = False
    seed: int = 0
    timeout_s: float | None = None
    holdout: Sequence[str] = ()
    perceptions: Sequence[str] = ("ideal",)
    escape: bool = False
    min_clearance: float = DEFAULT_MIN_CLEARANCE
    max_violation: float = DEFAULT_MAX_VIOLATION
    max_time_s: float | None = None
    tuning: str | Path | None = None
    generated_dir: str | Path | None = None
    report: bool = True
    progress: TextIO | None = None

    def validate(self) -> None:
        """TuneError on an option out of range."""
        if not isinstance(self.trials, int) or self.trials < 0:
            raise TuneError(f"--trials: expected an integer >= 0, got {self.trials!r}")
        if self.workers is not None and self.workers < 1:
            raise TuneError(f"--workers: expected at least 1, got {self.workers}")
        if self.timeout_s is not None and not self.timeout_s > 0:
            raise TuneError(f"--timeout-s: expected a positive number of seconds, got {self.timeout_s}")
        if not self.scenarios:
            raise TuneError("scenarios: the battery needs at least one scenario")
        if not math.isfinite(self.min_clearance):
            raise TuneError(f"--min-clearance: expected a finite distance in m, got {self.min_clearance}")
        if not (math.isfinite(self.max_violation) and self.max_violation >= 0):
            raise TuneError(f"--max-violation: expected a finite number >= 0, got {self.max_violation}")
        from .loop import PERCEPTIONS

        for p in self.perceptions:
            if p not in PERCEPTIONS:
                raise TuneError(f"--perception: expected one of {', '.join(PERCEPTIONS)} or both, got {p!r}")
        if self.max_time_s is not None and not self.max_time_s > 0:
            raise TuneError(f"--max-time: expected a positive number of seconds, got {self.max_time_s}")
        if self.scheduler is not None and self.workers is not None:
            raise TuneError("--workers sizes the embedded local cluster; with --scheduler the cluster's "
                            "own workers run the trials")


@dataclass
class StudyResult:
    """What `run_study` did: trial counts, the best and the default trials, the files written."""

    out: Path
    finished: int
    complete: int
    failed: int
    best: dict[str, Any] | None
    default: dict[str, Any] | None
    files: dict[str, Path]
    elapsed_s: float
    workers: list[str]


class _Lock:
    """An exclusive lock on DIR/study.lock (released by the OS if the process dies)."""

    def __init__(self, out: Path) -> None:
        self.path = out / "study.lock"
        self.fh = open(self.path, "a+")
        try:
            fcntl.flock(self.fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self.fh.seek(0)
            pid = self.fh.read().strip() or "?"
            self.fh.close()
            raise TuneError(f"{out}: the study is in use by another tune process (pid {pid})") from None
        self.fh.truncate(0)
        self.fh.write(str(os.getpid()))
        self.fh.flush()

    def release(self) -> None:
        fcntl.flock(self.fh, fcntl.LOCK_UN)
        self.fh.close()


def _open_client(cfg: TuneConfig) -> tuple[Any, Any]:
    import logging

    from distributed import Client, LocalCluster

    from .study import default_workers

    if cfg.scheduler:
        try:
            return Client(cfg.scheduler, timeout="20s"), None
        except (OSError, TimeoutError) as exc:
            raise TuneError(f"--scheduler {cfg.scheduler}: cannot connect ({exc})") from exc
    n = cfg.workers or default_workers()
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address=None, silence_logs=logging.ERROR)
    return Client(cluster), cluster


def _slots(client: Any) -> int:
    try:
        return max(1, sum(client.nthreads().values()))
    except Exception:  # noqa: BLE001 - scheduler briefly unreachable: keep one trial in flight
        return 1


def _fmt_eta(s: float) -> str:
    s = int(round(max(s, 0)))
    return f"{s // 3600:d}:{s % 3600 // 60:02d}:{s % 60:02d}"


def _trial_row(t: Any) -> dict[str, Any]:
    """JSON-able summary of a frozen trial."""
    a = t.user_attrs
    return {"number": t.number, "state": t.state.name, "params": dict(t.params), "value": t.value,
            "feasible": a.get("feasible"), "min_clearance_m": a.get("min_clearance_m"),
            "solve_time_mean_ms": a.get("solve_time_mean_ms"), "solve_time_max_ms": a.get("solve_time_max_ms"),
            "collisions": a.get("collisions"), "missed": a.get("missed"), "times": a.get("times", {}),
            "max_violation": a.get("max_violation"), "time_bound_fraction": a.get("time_bound_fraction"),
            "worker": a.get("worker"), "duration_s": a.get("duration_s"), "role": a.get("role", "search"),
            "error": a.get("error")}


def best_feasible(trials: Sequence[Any]) -> Any | None:
    """The complete feasible trial with the smallest objective (ties: the earlier), or None."""
    ok = [t for t in trials if t.state.name == "COMPLETE" and t.user_attrs.get("feasible")]
    return min(ok, key=lambda t: (t.value, t.number)) if ok else None


def pareto_front(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Feasible rows not dominated in (time to goal: lower, minimum clearance: higher)."""
    pts = [r for r in rows if r.get("feasible") and r.get("value") is not None]
    front = []
    for r in pts:
        dominated = any(o["value"] <= r["value"] and o["min_clearance_m"] >= r["min_clearance_m"]
                        and (o["value"] < r["value"] or o["min_clearance_m"] > r["min_clearance_m"]) for o in pts)
        if not dominated:
            front.append(r)
    return sorted(front, key=lambda r: r["value"])


def _study_meta(space: Space, battery: Battery, cfg: TuneConfig) -> dict[str, Any]:
    return {"space": space.describe(), "scenarios": battery.names, "perceptions": list(battery.perceptions),
            "escape": battery.escape, "seed_runs": battery.seed, "max_time_s": battery.max_time_s,
            "min_clearance": cfg.min_clearance, "max_violation": cfg.max_violation, "sources": _variant_sources()}


def _space_diff(was: list[dict[str, Any]], now: list[dict[str, Any]]) -> str:
    """What differs between two stored spaces, in a few words."""
    a, b = {d["name"]: d for d in was}, {d["name"]: d for d in now}
    parts = []
    if set(b) - set(a):
        parts.append("added " + ", ".join(sorted(set(b) - set(a))))
    if set(a) - set(b):
        parts.append("removed " + ", ".join(sorted(set(a) - set(b))))
    changed = sorted(n for n in set(a) & set(b) if a[n] != b[n])
    if changed:
        parts.append("changed " + ", ".join(changed))
    return "; ".join(parts) or "different order"


def _print(stream: TextIO | None, text: str) -> None:
    if stream is not None:
        stream.write(text + "\n")
        stream.flush()


def run_study(cfg: TuneConfig, enqueue: Sequence[dict[str, float]] = ()) -> StudyResult:
    """Run (or resume) the study in ``cfg.out`` with ``cfg.trials`` more trials, then write
    trials.csv, pareto.csv, best.toml, best.json and report.md (see the module docstring).

    `enqueue`: parameter values to try first (after the defaults of a new study)."""
    import optuna
    from distributed import wait

    from .variants import ensure_variant, load_tuning

    cfg.validate()
    stream = cfg.progress
    t_start = time.perf_counter()
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    battery = read_battery(cfg.scenarios, cfg.perceptions, cfg.escape, cfg.seed, cfg.max_time_s)
    holdout = read_battery(cfg.holdout, cfg.perceptions, cfg.escape, cfg.seed, cfg.max_time_s, what="holdout")
    overlap = set(battery.names) & set(holdout.names)
    if overlap:
        raise TuneError(f"--holdout: {sorted(overlap)[0]!r} is also in the battery; held-out scenarios "
                        "must be ones the search does not see")
    lock = _Lock(out)
    try:
        tuning = load_tuning(cfg.tuning) if cfg.tuning is not None else None
        folder = ensure_variant("tune", cfg.generated_dir, tuning)
        desc = SolverDescription.from_folder(folder)
        space = load_space(desc, cfg.space, cfg.with_settings)
        meta = _study_meta(space, battery, cfg)
        optuna.logging.set_verbosity(optuna.logging.WARNING)
        storage = optuna.storages.RDBStorage(f"sqlite:///{(out / 'study.db').resolve()}")
        names = [s.study_name for s in optuna.study.get_all_study_summaries(storage)]
        new = STUDY_NAME not in names
        prior = 0 if new else len(optuna.load_study(study_name=STUDY_NAME, storage=storage).trials)
        sampler = optuna.samplers.TPESampler(seed=cfg.seed + prior, constant_liar=True, multivariate=True, n_startup_trials=10)
        study = optuna.create_study(study_name=STUDY_NAME, storage=storage, direction="minimize",
                                    sampler=sampler, load_if_exists=True)
        if new:
            study.set_user_attr("meta", meta)
            study.enqueue_trial(space.defaults(), user_attrs={"role": "default"})
        else:
            old = study.user_attrs.get("meta")
            if old is None:
                raise TuneError(f"{out / 'study.db'}: holds a study that was not written by this command")
            for k in ("space", "scenarios", "perceptions", "escape", "seed_runs", "max_time_s", "min_clearance",
                      "max_violation"):
                was, now = json.loads(json.dumps(old.get(k))), json.loads(json.dumps(meta[k]))
                if was != now:
                    diff = _space_diff(was, now) if k == "space" else f"{was!r}, now {now!r}"
                    raise TuneError(f"{out}: the study there was run with another {k.replace('_', ' ')} "
                                    f"({diff}); resume with the same options or choose a new --out")
            if old.get("sources") not in (None, meta["sources"]):
                _print(stream, "note: the generator, runtime, templates or example changed since the study began; "
                               "earlier trials flew the solver of the older sources")
        # trials left running by a killed run: marked failed and queued again with the same values
        for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
            storage.set_trial_user_attr(t._trial_id, "error", "interrupted (the tune process ended)")
            study.tell(t.number, state=optuna.trial.TrialState.FAIL)
            study.enqueue_trial(dict(t.params), user_attrs={"role": t.user_attrs.get("role", "search"),
                                                            "retry_of": t.number})
            _print(stream, f"trial {t.number} was interrupted: queued again")
        for values in enqueue:
            study.enqueue_trial(dict(values), user_attrs={"role": "enqueued"})
        complete_before = sum(t.state.name == "COMPLETE" for t in study.trials)
        failed_before = sum(t.state.name == "FAIL" for t in study.trials)

        client, cluster = _open_client(cfg)
        workers_seen: set[str] = set()
        try:
            dists = space.distributions()
            pending: dict[Any, Any] = {}
            started = finished = 0
            t_loop = time.perf_counter()
            deadline = None if cfg.timeout_s is None else t_loop + cfg.timeout_s
            bt0 = best_feasible(study.trials)
            best = None if bt0 is None else (bt0.value, bt0.number)
            where = cfg.scheduler or f"a local cluster of {_slots(client)} worker processes"
            if cfg.scheduler and not client.nthreads():
                _print(stream, f"the cluster at {cfg.scheduler} has no workers yet: trials wait for one")
            _print(stream, f"study {out / 'study.db'}: {complete_before} trials complete before "
                           f"({failed_before} failed); "
                           f"{cfg.trials} more on {where}; {len(space.dims)} dimensions, "
                           f"{len(battery.scenarios) * len(battery.perceptions)} runs per trial")
            while True:
                timed_out = deadline is not None and time.perf_counter() >= deadline
                # one trial more than the cluster's threads: a worker never waits for this process
                while started < cfg.trials and not timed_out and len(pending) < _slots(client) + 1:
                    trial = study.ask(dists)
                    values = {**space.fixed, **trial.params}
                    setup = make_setup(values, desc)
                    fut = client.submit(fly_trial, setup, battery, str(folder), desc.sources, tuning,
                                        key=f"tune-trial-{trial.number}-{os.getpid()}-{time.time_ns()}",
                                        pure=False, retries=1)
                    pending[fut] = trial
                    started += 1
                if not pending:
                    break
                try:
                    done_now = wait(list(pending), timeout=1.0, return_when="FIRST_COMPLETED").done
                except TimeoutError:      # none finished within the second: look at the slots again
                    done_now = set()
                for fut in done_now:
                    trial = pending.pop(fut)
                    try:
                        item = fut.result()
                    except Exception as exc:  # noqa: BLE001 - a lost worker or a failing run: this trial only
                        trial.set_user_attr("error", f"{type(exc).__name__}: {exc}"[:500])
                        study.tell(trial, state=optuna.trial.TrialState.FAIL)
                        finished += 1
                        _print(stream, f"trial {trial.number} failed: {type(exc).__name__}: {exc}")
                        continue
                    sc = score(item["runs"], cfg.min_clearance, cfg.max_violation)
                    for k, v in (("feasible", sc.feasible), ("constraints", list(sc.constraints)),
                                 ("min_clearance_m", sc.min_clearance_m),
                                 ("solve_time_mean_ms", sc.solve_time_mean_ms),
                                 ("solve_time_max_ms", sc.solve_time_max_ms), ("collisions", sc.collisions),
                                 ("missed", sc.missed), ("times", sc.times), ("max_violation", sc.max_violation),
                                 ("time_bound_fraction", sc.time_bound_fraction), ("worker", item["worker"]),
                                 ("host", item["host"]), ("pid", item["pid"]),
                                 ("duration_s", round(item["duration_s"], 3))):
                        trial.set_user_attr(k, v)
                    for k, v in zip(CONSTRAINT_NAMES, sc.constraints):
                        trial.set_constraint(k, v)
                    study.tell(trial, sc.objective)
                    workers_seen.add(item["worker"])
                    finished += 1
                    if sc.feasible and (best is None or (sc.objective, trial.number) < best):
                        best = (sc.objective, trial.number)
                    el = time.perf_counter() - t_loop
                    remaining = cfg.trials - finished
                    eta = el / finished * remaining
                    verdict = (f"mean time to goal {sc.objective:.2f} s, clearance {sc.min_clearance_m:.3f} m"
                               if sc.feasible else
                               f"infeasible ({sc.collisions} collisions, clearance {sc.min_clearance_m:.3f} m, "
                               f"{sc.missed} goals missed, violation {sc.max_violation:.3g})")
                    best_txt = f"{best[0]:.2f} s (#{best[1]})" if best is not None else "none feasible"
                    _print(stream, f"[{finished}/{cfg.trials}] trial {trial.number} on {item['worker']} "
                                   f"{item['duration_s']:.1f} s: {verdict} | best {best_txt} | "
                                   f"ETA {_fmt_eta(eta)}")
            if started < cfg.trials:
                _print(stream, f"--timeout-s {cfg.timeout_s:g} reached: {finished} of {cfg.trials} trials run")
            files: dict[str, Path] = {}
            trials = study.get_trials()
            rows = [_trial_row(t) for t in trials]
            files.update(write_tables(out, rows, space, desc))
            bt = best_feasible(trials)
            default_t = next((t for t in trials if t.user_attrs.get("role") == "default"
                              and t.state.name == "COMPLETE"), None)
            best_row = _trial_row(bt) if bt is not None else None
            default_row = _trial_row(default_t) if default_t is not None else None
            if bt is not None:
                best_setup = make_setup({**space.fixed, **bt.params}, desc)
                files.update(write_best(out, best_row, best_setup, desc, space))
            if cfg.report:
                from .tune_report import write_report

                files["report"] = write_report(out, client, study, rows, space, desc, battery, holdout, best_row,
                                               default_row, folder=str(folder), sources=desc.sources,
                                               tuning=tuning, min_clearance=cfg.min_clearance,
                                               max_violation=cfg.max_violation,
                                               workers=sorted(workers_seen))
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
        complete = sum(r["state"] == "COMPLETE" for r in rows)
        failed = sum(r["state"] == "FAIL" for r in rows)
        return StudyResult(out=out, finished=finished, complete=complete, failed=failed, best=best_row,
                           default=default_row, files=files, elapsed_s=time.perf_counter() - t_start,
                           workers=sorted(workers_seen))
    finally:
        lock.release()


# -------------------------------------------------------------------------------------- outputs
def write_tables(out: Path, rows: Sequence[dict[str, Any]], space: Space, desc: SolverDescription) -> dict[str, Path]:
    """trials.csv (one row per trial: parameters, scores, worker, duration) and pareto.csv."""
    pnames = [d.name for d in space.dims]
    tnames = sorted({k for r in rows for k in (r.get("times") or {})})
    head = (["number", "state", "role", "feasible", "mean_time_to_goal_s", "min_clearance_m",
             "solve_time_mean_ms", "solve_time_max_ms", "collisions", "missed_goals", "max_violation",
             "time_bound_fraction", "worker", "duration_s"]
            + [f"time_to_goal_s:{n}" for n in tnames] + pnames + ["error"])

    def line(r: dict[str, Any]) -> list[Any]:
        return ([r["number"], r["state"], r["role"], r["feasible"], r["value"], r["min_clearance_m"],
                 r["solve_time_mean_ms"], r["solve_time_max_ms"], r["collisions"], r["missed"],
                 r.get("max_violation"), r.get("time_bound_fraction"), r["worker"],
                 r["duration_s"]] + [(r.get("times") or {}).get(n) for n in tnames]
                + [r["params"].get(p) for p in pnames] + [r.get("error") or ""])

    paths = {"trials": out / "trials.csv", "pareto": out / "pareto.csv"}
    with paths["trials"].open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(head)
        w.writerows(line(r) for r in rows)
    with paths["pareto"].open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(head)
        w.writerows(line(r) for r in pareto_front(rows))
    return paths


def _tuning_key(block: str) -> str:
    """The tuning-file key of a weight block (examples/uav_nav.tuning.toml: Qx for qx)."""
    from .variants import load_tuning

    try:
        keys = list(load_tuning())
    except OSError:
        keys = []
    return next((k for k in keys if k.lower() == block.lower()), block)


def write_best(out: Path, best: dict[str, Any], setup: Setup, desc: SolverDescription,
               space: Space) -> dict[str, Path]:
    """best.toml (weights in the tuning-file format, for ``codegen build --tuning``) and best.json."""
    def num(v: float) -> str:
        return repr(round(float(v), 6))

    times = ", ".join(f"{k} {v:.2f} s" if v is not None else f"{k} -" for k, v in best["times"].items())
    lines = [f"# Weights of trial {best['number']} of the study in {out.name}/ (python -m sim tune).",
             f"# Mean time to goal {best['value']:.3f} s ({times}); minimum clearance "
             f"{best['min_clearance_m']:.3f} m.",
             "#   python -m codegen build examples/uav_nav.py --tuning " + str(out / "best.toml")]
    if setup.settings or setup.groups:
        lines.append("# Run-time settings of the trial (no rebuild; solver.set_settings / set_group_settings):")
        for k, v in setup.settings.items():
            lines.append(f"#   {k} = {num(v)}")
        for fld, vals in (setup.groups or {}).items():
            lines.append(f"#   group {fld}: " + ", ".join(f"{g} {num(v)}" for g, v in vals.items()))
    for block, vals in setup.weights.items():
        lines.append(f"{_tuning_key(block)} = [" + ", ".join(num(v) for v in vals) + "]")
    p = {"best_toml": out / "best.toml", "best_json": out / "best.json"}
    p["best_toml"].write_text("\n".join(lines) + "\n")
    p["best_json"].write_text(json.dumps({"trial": best, "weights": setup.weights, "settings": setup.settings,
                                          "groups": setup.groups}, indent=2) + "\n")
    return p


def split_perceptions(text: str) -> tuple[str, ...]:
    """``ideal``, ``lidar`` or ``both`` as a tuple of perceptions."""
    return ("ideal", "lidar") if text == "both" else (text,)


def main_tune(args: Any) -> int:
    """The ``tune`` subcommand (called by sim.cli with the parsed arguments)."""
    cfg = TuneConfig(scenarios=args.scenarios or list(DEFAULT_SCENARIOS), out=args.out, trials=args.trials,
                     scheduler=args.scheduler, workers=args.workers, space=args.space,
                     with_settings=args.with_settings, seed=args.seed, timeout_s=args.timeout_s,
                     holdout=args.holdout or [], perceptions=split_perceptions(args.perception),
                     escape=args.escape, min_clearance=args.min_clearance,
                     max_violation=args.max_violation, max_time_s=args.max_time,
                     tuning=args.tuning, generated_dir=args.generated, report=not args.no_report,
                     progress=sys.stdout)
    try:
        res = run_study(cfg)
    except KeyboardInterrupt:
        print(f"interrupted: the study in {cfg.out} resumes with the same command", file=sys.stderr)
        return 130
    print(f"{res.finished} trials run in {res.elapsed_s:.1f} s ({res.complete} complete, {res.failed} failed "
          f"in the study) on {len(res.workers)} workers")
    if res.default is not None and res.default.get("value") is not None:
        d = res.default
        print(f"defaults: mean time to goal {d['value']:.2f} s, minimum clearance {d['min_clearance_m']:.3f} m"
              + ("" if d["feasible"] else " (infeasible)"))
    if res.best is None:
        print("no feasible trial yet: no best.toml written")
    else:
        b = res.best
        print(f"best: trial {b['number']}, mean time to goal {b['value']:.2f} s, minimum clearance "
              f"{b['min_clearance_m']:.3f} m -> {res.files['best_toml']}")
    for k in ("trials", "pareto", "report"):
        if k in res.files:
            print(f"{k}: {res.files[k]}")
    return 0
