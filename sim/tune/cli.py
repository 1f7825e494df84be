"""The ``tune`` subcommand: flags to a `TuneConfig`, the study run, its summary printed."""
from __future__ import annotations

import sys
from typing import Any

from .space import DEFAULT_SCENARIOS
from .study import TuneConfig, run_study

def split_perceptions(text: str) -> tuple[str, ...]:
    """``ideal``, ``lidar`` or ``both`` as a tuple of perceptions."""
    return ("ideal", "lidar") if text == "both" else (text,)


def main_tune(args: Any) -> int:
    """The ``tune`` subcommand (called by sim.cli with the parsed arguments)."""
    cfg = TuneConfig(scenarios=args.scenarios or list(DEFAULT_SCENARIOS), out=args.out, trials=args.trials,
                     scheduler=args.scheduler, workers=args.workers, space=args.space,
                     with_settings=args.with_settings, seed=args.seed, timeout_s=args.timeout_s,
                     holdout=args.holdout or [], perceptions=split_perceptions(args.perception),
                     escape=args.escape, guide=args.guide, min_clearance=args.min_clearance,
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
