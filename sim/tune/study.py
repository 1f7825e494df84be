"""The study: Optuna's store (``DIR/study.db``, written by the tune process only), the ask/tell
loop against a small executor interface (`Executor`; `DaskExecutor` runs the trials on an embedded
``LocalCluster`` or the cluster at ``--scheduler``), progress lines through a callback, and
`run_study`, which ties them together and writes the outputs."""
from __future__ import annotations

import fcntl
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Collection, Protocol, Sequence, TextIO

from ..solvers import REPO_ROOT
from .outputs import _trial_row, write_best, write_tables
from .space import (CONSTRAINT_NAMES, DEFAULT_MAX_VIOLATION, DEFAULT_MIN_CLEARANCE, DEFAULT_SCENARIOS, STUDY_NAME,
                    Space, SolverDescription, TuneError, _variant_sources, load_space, make_setup)
from .trial import Battery, Score, fly_trial, read_battery, score

#: a progress callback: receives one line of text (no newline) per event of the study
Progress = Callable[[str], None]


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
    guide: bool = False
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
        from ..loop import PERCEPTIONS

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

    from ..study import default_workers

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


def best_feasible(trials: Sequence[Any]) -> Any | None:
    """The complete feasible trial with the smallest objective (ties: the earlier), or None."""
    ok = [t for t in trials if t.state.name == "COMPLETE" and t.user_attrs.get("feasible")]
    return min(ok, key=lambda t: (t.value, t.number)) if ok else None


def _study_meta(space: Space, battery: Battery, cfg: TuneConfig) -> dict[str, Any]:
    return {"space": space.describe(), "scenarios": battery.names, "perceptions": list(battery.perceptions),
            "escape": battery.escape, "guide": battery.guide, "seed_runs": battery.seed,
            "max_time_s": battery.max_time_s,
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


def _printer(stream: TextIO | None) -> Progress:
    """The progress callback writing each line to `stream` (none when `stream` is None)."""
    return lambda text: _print(stream, text)


class Executor(Protocol):
    """Where the trials run: what the ask/tell loop needs of a cluster."""

    def submit(self, fn: Callable[..., Any], *args: Any, key: str | None = None) -> Any:
        """Start ``fn(*args)``; returns a future (``.result()`` gives the value or raises)."""

    def wait(self, futures: Collection[Any], timeout: float) -> set[Any]:
        """The futures among `futures` that are done, waiting at most `timeout` s for the first."""

    def slots(self) -> int:
        """How many trials can run at once (at least 1)."""

    def close(self) -> None:
        """Release the cluster (an embedded one is shut down)."""


class DaskExecutor:
    """The trials as Dask tasks, on the cluster at `cfg.scheduler` or an embedded ``LocalCluster``
    of `cfg.workers` processes. A task whose worker dies is run once more on another worker."""

    def __init__(self, cfg: TuneConfig) -> None:
        self.client, self.cluster = _open_client(cfg)
        self.where = cfg.scheduler or f"a local cluster of {self.slots()} worker processes"
        self.has_workers = bool(self.client.nthreads())

    def submit(self, fn: Callable[..., Any], *args: Any, key: str | None = None) -> Any:
        return self.client.submit(fn, *args, key=key, pure=False, retries=1)

    def wait(self, futures: Collection[Any], timeout: float) -> set[Any]:
        from distributed import wait

        try:
            return set(wait(list(futures), timeout=timeout, return_when="FIRST_COMPLETED").done)
        except TimeoutError:      # none finished within the timeout
            return set()

    def slots(self) -> int:
        return _slots(self.client)

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def _read_batteries(cfg: TuneConfig) -> tuple[Battery, Battery]:
    """The battery and the held-out scenarios, validated; TuneError when they overlap."""
    battery = read_battery(cfg.scenarios, cfg.perceptions, cfg.escape, cfg.seed, cfg.max_time_s, guide=cfg.guide)
    holdout = read_battery(cfg.holdout, cfg.perceptions, cfg.escape, cfg.seed, cfg.max_time_s, what="holdout",
                           guide=cfg.guide)
    overlap = set(battery.names) & set(holdout.names)
    if overlap:
        raise TuneError(f"--holdout: {sorted(overlap)[0]!r} is also in the battery; held-out scenarios "
                        "must be ones the search does not see")
    return battery, holdout


def _check_resumed(study: Any, meta: dict[str, Any], out: Path, say: Progress) -> None:
    """TuneError when the stored study was run with other options than these."""
    old = study.user_attrs.get("meta")
    if old is None:
        raise TuneError(f"{out / 'study.db'}: holds a study that was not written by this command")
    for k in ("space", "scenarios", "perceptions", "escape", "guide", "seed_runs", "max_time_s", "min_clearance",
              "max_violation"):
        # a study stored before the guide existed flew without it
        was = json.loads(json.dumps(old.get(k, False if k == "guide" else None)))
        now = json.loads(json.dumps(meta[k]))
        if was != now:
            diff = _space_diff(was, now) if k == "space" else f"{was!r}, now {now!r}"
            raise TuneError(f"{out}: the study there was run with another {k.replace('_', ' ')} "
                            f"({diff}); resume with the same options or choose a new --out")
    if old.get("sources") not in (None, meta["sources"]):
        say("note: the generator, runtime, templates or example changed since the study began; "
            "earlier trials flew the solver of the older sources")


def open_study(out: Path, space: Space, meta: dict[str, Any], seed: int,
               enqueue: Sequence[dict[str, float]] = (), say: Progress = lambda _: None) -> Any:
    """The Optuna study in ``out/study.db``: created (defaults as its first trial) or resumed
    (options checked against the stored ones); trials left running by a killed run are marked
    failed and queued again with the same values; `enqueue` is queued after them."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = optuna.storages.RDBStorage(f"sqlite:///{(out / 'study.db').resolve()}")
    names = [s.study_name for s in optuna.study.get_all_study_summaries(storage)]
    new = STUDY_NAME not in names
    prior = 0 if new else len(optuna.load_study(study_name=STUDY_NAME, storage=storage).trials)
    sampler = optuna.samplers.TPESampler(seed=seed + prior, constant_liar=True, multivariate=True, n_startup_trials=10)
    study = optuna.create_study(study_name=STUDY_NAME, storage=storage, direction="minimize",
                                sampler=sampler, load_if_exists=True)
    if new:
        study.set_user_attr("meta", meta)
        study.enqueue_trial(space.defaults(), user_attrs={"role": "default"})
    else:
        _check_resumed(study, meta, out, say)
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        storage.set_trial_user_attr(t._trial_id, "error", "interrupted (the tune process ended)")
        study.tell(t.number, state=optuna.trial.TrialState.FAIL)
        study.enqueue_trial(dict(t.params), user_attrs={"role": t.user_attrs.get("role", "search"),
                                                        "retry_of": t.number})
        say(f"trial {t.number} was interrupted: queued again")
    for values in enqueue:
        study.enqueue_trial(dict(values), user_attrs={"role": "enqueued"})
    return study


def _record(study: Any, trial: Any, item: dict[str, Any], cfg: TuneConfig) -> Score:
    """Score a flown trial, store its figures as user attributes and its constraints, and tell it."""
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
    return sc


def _verdict_line(sc: Score) -> str:
    if sc.feasible:
        return f"mean time to goal {sc.objective:.2f} s, clearance {sc.min_clearance_m:.3f} m"
    return (f"infeasible ({sc.collisions} collisions, clearance {sc.min_clearance_m:.3f} m, "
            f"{sc.missed} goals missed, violation {sc.max_violation:.3g})")


@dataclass
class LoopResult:
    """What the ask/tell loop did: trials started and finished, the workers that ran them."""

    started: int
    finished: int
    workers: set[str]


def run_trials(study: Any, executor: Executor, space: Space, desc: SolverDescription, battery: Battery,
               folder: str, tuning: dict[str, list[float]] | None, cfg: TuneConfig,
               say: Progress = lambda _: None) -> LoopResult:
    """The ask/tell loop: keep one trial more than the executor's slots in flight (a worker never
    waits for this process), tell each result as it arrives, stop after ``cfg.trials`` trials or
    at ``cfg.timeout_s``. A trial whose task raises is told failed; the others go on."""
    import optuna

    dists = space.distributions()
    pending: dict[Any, Any] = {}
    res = LoopResult(0, 0, set())
    t_loop = time.perf_counter()
    deadline = None if cfg.timeout_s is None else t_loop + cfg.timeout_s
    bt0 = best_feasible(study.trials)
    best = None if bt0 is None else (bt0.value, bt0.number)
    while True:
        timed_out = deadline is not None and time.perf_counter() >= deadline
        while res.started < cfg.trials and not timed_out and len(pending) < executor.slots() + 1:
            trial = study.ask(dists)
            setup = make_setup({**space.fixed, **trial.params}, desc)
            fut = executor.submit(fly_trial, setup, battery, str(folder), desc.sources, tuning,
                                  key=f"tune-trial-{trial.number}-{os.getpid()}-{time.time_ns()}")
            pending[fut] = trial
            res.started += 1
        if not pending:
            break
        for fut in executor.wait(list(pending), timeout=1.0):
            trial = pending.pop(fut)
            res.finished += 1
            try:
                item = fut.result()
            except Exception as exc:  # noqa: BLE001 - a lost worker or a failing run: this trial only
                trial.set_user_attr("error", f"{type(exc).__name__}: {exc}"[:500])
                study.tell(trial, state=optuna.trial.TrialState.FAIL)
                say(f"trial {trial.number} failed: {type(exc).__name__}: {exc}")
                continue
            sc = _record(study, trial, item, cfg)
            res.workers.add(item["worker"])
            if sc.feasible and (best is None or (sc.objective, trial.number) < best):
                best = (sc.objective, trial.number)
            eta = (time.perf_counter() - t_loop) / res.finished * (cfg.trials - res.finished)
            best_txt = f"{best[0]:.2f} s (#{best[1]})" if best is not None else "none feasible"
            say(f"[{res.finished}/{cfg.trials}] trial {trial.number} on {item['worker']} "
                f"{item['duration_s']:.1f} s: {_verdict_line(sc)} | best {best_txt} | ETA {_fmt_eta(eta)}")
    if res.started < cfg.trials:
        say(f"--timeout-s {cfg.timeout_s:g} reached: {res.finished} of {cfg.trials} trials run")
    return res


def write_outputs(out: Path, study: Any, space: Space, desc: SolverDescription
                  ) -> tuple[list[dict[str, Any]], dict[str, Any] | None, dict[str, Any] | None, dict[str, Path]]:
    """trials.csv, pareto.csv and (with a feasible trial) best.toml, best.json; returns the rows of
    every trial, the best and the default trial's rows (None when there is none) and the files."""
    trials = study.get_trials()
    rows = [_trial_row(t) for t in trials]
    files: dict[str, Path] = dict(write_tables(out, rows, space, desc))
    bt = best_feasible(trials)
    default_t = next((t for t in trials if t.user_attrs.get("role") == "default"
                      and t.state.name == "COMPLETE"), None)
    best_row = _trial_row(bt) if bt is not None else None
    default_row = _trial_row(default_t) if default_t is not None else None
    if bt is not None:
        files.update(write_best(out, best_row, make_setup({**space.fixed, **bt.params}, desc), desc, space))
    return rows, best_row, default_row, files


def run_study(cfg: TuneConfig, enqueue: Sequence[dict[str, float]] = ()) -> StudyResult:
    """Run (or resume) the study in ``cfg.out`` with ``cfg.trials`` more trials, then write
    trials.csv, pareto.csv, best.toml, best.json and report.md (see `sim.tune`).

    `enqueue`: parameter values to try first (after the defaults of a new study)."""
    from ..variants import ensure_variant, load_tuning

    cfg.validate()
    say = _printer(cfg.progress)
    t_start = time.perf_counter()
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    battery, holdout = _read_batteries(cfg)
    lock = _Lock(out)
    try:
        tuning = load_tuning(cfg.tuning) if cfg.tuning is not None else None
        folder = ensure_variant("tune", cfg.generated_dir, tuning)
        desc = SolverDescription.from_folder(folder)
        space = load_space(desc, cfg.space, cfg.with_settings)
        study = open_study(out, space, _study_meta(space, battery, cfg), cfg.seed, enqueue, say)
        complete_before = sum(t.state.name == "COMPLETE" for t in study.trials)
        failed_before = sum(t.state.name == "FAIL" for t in study.trials)
        executor = DaskExecutor(cfg)
        try:
            if cfg.scheduler and not executor.has_workers:
                say(f"the cluster at {cfg.scheduler} has no workers yet: trials wait for one")
            say(f"study {out / 'study.db'}: {complete_before} trials complete before ({failed_before} failed); "
                f"{cfg.trials} more on {executor.where}; {len(space.dims)} dimensions, "
                f"{len(battery.scenarios) * len(battery.perceptions)} runs per trial")
            loop = run_trials(study, executor, space, desc, battery, str(folder), tuning, cfg, say)
            rows, best_row, default_row, files = write_outputs(out, study, space, desc)
            if cfg.report:
                from .report import write_report

                files["report"] = write_report(out, executor, study, rows, space, desc, battery, holdout, best_row,
                                               default_row, folder=str(folder), sources=desc.sources,
                                               tuning=tuning, min_clearance=cfg.min_clearance,
                                               max_violation=cfg.max_violation, workers=sorted(loop.workers))
        finally:
            executor.close()
        complete = sum(r["state"] == "COMPLETE" for r in rows)
        failed = sum(r["state"] == "FAIL" for r in rows)
        return StudyResult(out=out, finished=loop.finished, complete=complete, failed=failed, best=best_row,
                           default=default_row, files=files, elapsed_s=time.perf_counter() - t_start,
                           workers=sorted(loop.workers))
    finally:
        lock.release()
