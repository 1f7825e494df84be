"""The comparison demo: the paper's three scenarios with the NMPC and both APFs."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Sequence

from .loop import CONTROLLERS, RunConfig, RunResult, run_scenario
from .plots import figures, plot_inputs, write_csv
from .scene import load_scenario
from .solvers import DATA_ROOT

PAPER_SCENARIOS = ("cylinder", "two_walls", "opening")
SCENARIO_DIR = DATA_ROOT / "scenarios"


def _fmt(v: Any, digits: int = 2) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


TABLE_COLUMNS = [
    ("scenario", "scenario", 0), ("controller", "controller", 0), ("reached", "reached", 0),
    ("time_to_goal_s", "time to goal [s]", 2), ("min_clearance_m", "min clearance [m]", 3),
    ("collision", "collision", 0), ("solve_time_mean_ms", "solve mean [ms]", 2),
    ("solve_time_max_ms", "solve max [ms]", 2), ("time_bound_fraction", "at time bound", 3),
]


def comparison_table(summaries: Sequence[dict[str, Any]], markdown: bool = False) -> str:
    """Results table, plain text or Markdown."""
    head = [h for _, h, _ in TABLE_COLUMNS]
    rows = [[_fmt(s.get(k), d) for k, _, d in TABLE_COLUMNS] for s in summaries]
    if markdown:
        lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        return "\n".join(lines)
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(head)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    lines = [fmt.format(*head), fmt.format(*("-" * w for w in widths))]
    lines += [fmt.format(*r) for r in rows]
    return "\n".join(lines)


def run_demo(out_dir: str | Path, perception: str = "lidar", scenarios: Sequence[str] = PAPER_SCENARIOS,
             controllers: Sequence[str] = CONTROLLERS, seed: int = 0, progress: bool = True,
             generated_dir: str | Path | None = None) -> list[dict[str, Any]]:
    """Run every scenario with every controller; write plots, logs and report.md into out_dir.

    Returns the run summaries in table order.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    solvers: dict[str, Any] = {}
    summaries: list[dict[str, Any]] = []
    sections: list[str] = []
    for name in scenarios:
        sc = load_scenario(SCENARIO_DIR / f"{name}.json")
        results: list[RunResult] = []
        for ctrl in controllers:
            cfg = RunConfig(controller=ctrl, perception=perception, seed=seed, progress=progress,
                            generated_dir=generated_dir)
            res = run_scenario(sc, cfg, solvers=solvers)
            run_dir = out / name / ctrl
            run_dir.mkdir(parents=True, exist_ok=True)
            write_csv(res, run_dir / "log.csv")
            plot_inputs(res, run_dir / "inputs.png")
            (run_dir / "summary.json").write_text(json.dumps(res.summary, indent=2) + "\n")
            results.append(res)
            summaries.append(res.summary)
        figs = figures(results, out, prefix=f"{name}_")
        rel = {k: v.name for k, v in figs.items()}
        sections.append("\n".join([
            f"### {name}", "",
            f"![{name} path]({rel['path']})", "",
            f"![{name} clearance]({rel['clearance']})", "",
            f"![{name} solver time]({rel['solver_time']})", "",
            f"![{name} fixed-point residual]({rel['fpr']})", "",
            f"![{name} infeasibility]({rel['infeasibility']})", "",
            "Inputs and angles: " + ", ".join(f"[{c}]({name}/{c}/inputs.png)" for c in controllers), "",
        ]))
    table = comparison_table(summaries, markdown=True)
    report = "\n".join([
        "# Reactive UAV navigation: NMPC against artificial potential fields", "",
        f"Scenarios of Lindqvist et al. (IEEE TCST 2021), {perception} perception, closed loop at 20 Hz, "
        "plant integrated with RK4 substeps. Time to goal: first time the UAV centre is within 0.1 m of "
        "the goal. Min clearance: smallest distance from the UAV centre to a real obstacle surface "
        "(safety distance 0.4 m, UAV radius 0.3 m). Solver times are wall-clock times of the generated "
        "solver on this machine (the APF rows: the tracking NMPC). Per-step logs: `<scenario>/<controller>/log.csv`.",
        "", table, "", "## Figures", "", *sections,
    ])
    (out / "report.md").write_text(report + "\n")
    (out / "summary.json").write_text(json.dumps(summaries, indent=2) + "\n")
    return summaries
