"""Batches of closed-loop runs over solver variants and settings, on both cores.

A `RunSpec` names one run: the solver variant (`sim.variants`), the scenario, the perception, the
runtime weights (tunable variant), run-time solver settings, per-group penalty schedules, the
safety guard, the escape supervisor and the multiplier warm start. `run_specs` builds every variant
needed once in the calling process, then runs the specs in a pool of worker processes (each
loads its own solver objects: one fresh solver per run, so settings never leak between runs).
"""
from __future__ import annotations

import multiprocessing as mp
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .controllers import NmpcController
from .loop import RunConfig, RunResult, run_scenario
from .scene import load_scenario
from .solvers import DATA_ROOT

SCENARIO_DIR = DATA_ROOT / "scenarios"


@dataclass
class RunSpec:
    """One closed-loop run of the NMPC.

    Attributes:
        label: the column the run belongs to (e.g. "paper", "capsule").
        variant: solver variant key of `sim.variants.VARIANTS`.
        scenario: scenario name (scenarios/<name>.json) or a path to a scenario file.
        weights: runtime weight blocks, {"qx": [8 numbers], ...} (tunable variant only).
        settings: `solver.set_settings` keywords (e.g. max_inner_iterations).
        groups: `solver.set_group_settings` keywords (penalty_scale, factor, tolerance).
        guard: (enabled, tolerance) for `solver.set_guard`, tolerance None for the default.
        escape: wrap the NMPC in the stall-detection and escape supervisor.
        multipliers: multiplier warm start of an augmented-Lagrangian build ("solver", "shift", "zero").
        keep: return the whole RunResult (log and path), not only the summary.
    """

    label: str
    variant: str
    scenario: str
    perception: str = "ideal"
    seed: int = 0
    weights: dict[str, list[float]] | None = None
    settings: dict[str, float] | None = None
    groups: dict[str, Any] | None = None
    guard: tuple[bool, float | None] | None = None
    escape: bool = False
    multipliers: str = "solver"
    max_time_s: float | None = None
    keep: bool = False
    tags: dict[str, Any] = field(default_factory=dict)


def scenario_path(name: str) -> Path:
    """`name` itself when it is a file, or else the packaged scenario of that name (ScenarioError
    when it is neither)."""
    from .scene import scenario_file

    return scenario_file(name)


def make_solver(folder: str | Path, spec: RunSpec) -> Any:
    """A freshly loaded solver of `folder` with the spec's settings, group schedules and guard."""
    from .solvers import _codegen

    solver = _codegen().load(str(folder))
    if spec.settings:
        solver.set_settings(**spec.settings)
    if spec.groups:
        solver.set_group_settings(**spec.groups)
    if spec.guard is not None:
        solver.set_guard(bool(spec.guard[0]), spec.guard[1])
    return solver


def execute(spec: RunSpec, folder: str | Path) -> dict[str, Any]:
    """Run one spec with the solver folder of its variant; returns {"spec", "summary"[, "result"]}."""
    from .supervisor import EscapeSupervisor

    sc = load_scenario(scenario_path(spec.scenario))
    solver = make_solver(folder, spec)
    ctrl: Any = NmpcController(solver, sc.goal, weights=spec.weights, multipliers=spec.multipliers)
    if spec.escape:
        ctrl = EscapeSupervisor(ctrl, sc.goal)
    cfg = RunConfig(perception=spec.perception, seed=spec.seed, max_time_s=spec.max_time_s)
    res: RunResult = run_scenario(sc, cfg, controller=ctrl)
    out: dict[str, Any] = {"spec": asdict(spec), "summary": res.summary}
    if spec.keep:
        if spec.escape:
            res.summary["escape_paths"] = [p.tolist() for p in ctrl.paths]
        out["result"] = res
    return out


def _work(args: tuple[RunSpec, str]) -> dict[str, Any]:
    spec, folder = args
    return execute(spec, folder)


def default_workers() -> int:
    """Both cores (at most 2 workers, fewer on a one-core machine)."""
    return max(1, min(2, os.cpu_count() or 1))


def run_specs(specs: Sequence[RunSpec], workers: int | None = None,
              generated_dir: str | Path | None = None,
              tuning: dict[str, list[float]] | None = None) -> list[dict[str, Any]]:
    """Run the specs (results in spec order); variants are built first, in this process."""
    from .variants import ensure_variant

    folders: dict[str, str] = {}
    for spec in specs:
        if spec.variant not in folders:
            t = tuning if spec.variant in ("tune", "tune_paper") else None
            folders[spec.variant] = str(ensure_variant(spec.variant, generated_dir, t))
    jobs = [(s, folders[s.variant]) for s in specs]
    n = workers if workers is not None else default_workers()
    if n <= 1 or len(jobs) <= 1:
        return [_work(j) for j in jobs]
    ctx = mp.get_context("spawn")
    with ctx.Pool(processes=n) as pool:
        return pool.map(_work, jobs, chunksize=1)


def spec_summary_row(item: dict[str, Any]) -> dict[str, Any]:
    """Flat row: the spec's label, scenario and tags with the run summary."""
    spec, s = item["spec"], item["summary"]
    row = {"label": spec["label"], "scenario": spec["scenario"], "perception": spec["perception"]}
    row.update(spec.get("tags") or {})
    row.update({k: v for k, v in s.items() if k not in ("scenario", "events", "escape_paths")})
    return row


def max_path_deviation(a: RunResult, b: RunResult) -> float:
    """Largest difference of the true states of two runs over their common substeps (inf if lengths differ)."""
    if len(a.path) != len(b.path):
        return float("inf")
    return float(np.max(np.abs(a.path - b.path)))
