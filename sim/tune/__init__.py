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

The package follows who runs what: `space` (the search space and its ranges, read by the tune
process), `trial` (what a worker runs: `fly_trial` and `score`, no Optuna), `study` (the store, the
ask/tell loop against an `Executor`, progress as a callback, `run_study`), `outputs` (trials.csv,
pareto.csv, best.toml, best.json), `report` (report.md and its figures) and `cli` (the subcommand).
"""
from __future__ import annotations

from .cli import main_tune, split_perceptions
from .outputs import _trial_row, _tuning_key, pareto_front, write_best, write_tables
from .space import (CONSTRAINT_NAMES, DEFAULT_MAX_VIOLATION, DEFAULT_MIN_CLEARANCE, DEFAULT_SCENARIOS,
                    EXCLUDED_SETTINGS, STUDY_NAME, Dim, Setup, SolverDescription, Space, TuneError, default_space,
                    load_space, make_setup)
from .study import (DaskExecutor, Executor, StudyResult, TuneConfig, _Lock, best_feasible, open_study, run_study,
                    run_trials, write_outputs)
from .trial import Battery, Score, _solver_folder, fly_trial, read_battery, score

__all__ = ["Battery", "CONSTRAINT_NAMES", "DEFAULT_MAX_VIOLATION", "DEFAULT_MIN_CLEARANCE", "DEFAULT_SCENARIOS",
           "DaskExecutor", "Dim", "EXCLUDED_SETTINGS", "Executor", "STUDY_NAME", "Score", "Setup",
           "SolverDescription", "Space", "StudyResult", "TuneConfig", "TuneError", "best_feasible",
           "default_space", "fly_trial", "load_space", "main_tune", "make_setup", "open_study", "pareto_front",
           "read_battery", "run_study", "run_trials", "score", "split_perceptions", "write_best",
           "write_outputs", "write_tables"]
