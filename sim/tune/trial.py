"""What a worker runs: the battery of scenarios (`Battery`, `read_battery`), one trial flown
(`fly_trial`, the Dask task, found by the workers as ``sim.tune.trial.fly_trial``) and its score
(`score`). No Optuna here: a worker needs the simulator and the solver only."""
from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from ..scene import ScenarioError, load_scenario, scenario_from_dict
from .space import DEFAULT_MAX_VIOLATION, DEFAULT_MIN_CLEARANCE, Setup, TuneError

@dataclass
class Battery:
    """The scenarios a trial flies and how: validated scenario dictionaries, perceptions, options."""

    scenarios: list[dict[str, Any]]
    perceptions: tuple[str, ...] = ("ideal",)
    escape: bool = False
    seed: int = 0
    max_time_s: float | None = None
    guide: bool = False

    @property
    def names(self) -> list[str]:
        return [s["name"] for s in self.scenarios]


def read_battery(names: Sequence[str], perceptions: Sequence[str] = ("ideal",), escape: bool = False,
                 seed: int = 0, max_time_s: float | None = None, what: str = "scenario",
                 guide: bool = False) -> Battery:
    """Scenario files (or names under scenarios/) read and validated; TuneError names a bad one."""
    from ..study import scenario_path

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
    return Battery(out, tuple(perceptions), escape, seed, max_time_s, guide)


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
    from ..solvers import DEFAULT_GENERATED
    from ..variants import FINGERPRINT_FILE, ensure_variant, source_fingerprint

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
    from ..controllers import NmpcController
    from ..loop import RunConfig, run_scenario
    from ..study import RunSpec, make_solver
    from ..guide import GuideSupervisor
    from ..supervisor import EscapeSupervisor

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
            if battery.guide:
                ctrl = GuideSupervisor(ctrl, sc.goal)
            elif battery.escape:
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
