"""The comparison demo: the paper's three scenarios with the NMPC and both APFs, then the moving
obstacles with the predicting NMPC, the NMPC that takes every scan as a still world, and the
enhanced APF."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Sequence

from .loop import PAPER_CONTROLLERS, RunConfig, RunResult, run_scenario
from .plots import figures, plot_inputs, write_csv
from .scene import load_scenario, scenario_file
from .solvers import DATA_ROOT

PAPER_SCENARIOS = ("cylinder", "two_walls", "opening")
#: the scenarios with moving circles, and the controllers compared on them
MOVING_SCENARIOS = ("crossing", "head_on", "overtaking", "crossers_wall")
MOVING_CONTROLLERS = ("nmpc", "nmpc-static", "apf-enhanced")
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


#: the table with the global guide: the guide's time per plan beside the solver's
GUIDE_COLUMNS = TABLE_COLUMNS[:3] + [("ended", "ended", 0)] + TABLE_COLUMNS[3:-1] + [
    ("guide_plans", "plans", 0), ("guide_time_median_ms", "plan median [ms]", 2),
    ("guide_time_max_ms", "plan max [ms]", 2), TABLE_COLUMNS[-1],
]


MOVING_COLUMNS = [
    ("scenario", "scenario", 0), ("controller", "controller", 0), ("reached", "reached", 0),
    ("time_to_goal_s", "time to goal [s]", 2), ("min_clearance_moving_m", "min clear. moving [m]", 3),
    ("min_clearance_static_m", "min clear. static [m]", 3), ("collision", "collision", 0),
    ("solve_time_mean_ms", "solve mean [ms]", 2), ("solve_time_max_ms", "solve max [ms]", 2),
    ("track_pos_err_mean_m", "track err. pos. [m]", 3), ("track_vel_err_mean_mps", "track err. vel. [m/s]", 3),
]


def comparison_table(summaries: Sequence[dict[str, Any]], markdown: bool = False,
                     columns: Sequence[tuple[str, str, int]] = TABLE_COLUMNS) -> str:
    """Results table, plain text or Markdown (`columns`: (summary key, heading, digits))."""
    head = [h for _, h, _ in columns]
    rows = [[_fmt(s.get(k), d) for k, _, d in columns] for s in summaries]
    if markdown:
        lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        return "\n".join(lines)
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(head)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    lines = [fmt.format(*head), fmt.format(*("-" * w for w in widths))]
    lines += [fmt.format(*r) for r in rows]
    return "\n".join(lines)


def _fly(out: Path, scenarios: Sequence[str], controllers: Sequence[str], perception: str, seed: int,
         progress: bool, generated_dir: str | Path | None, solvers: dict[str, Any],
         summaries: list[dict[str, Any]], sections: list[str]) -> None:
    """Fly every scenario with every controller; logs, figures and one report section per scenario."""
    for name in scenarios:
        sc = load_scenario(scenario_file(name))
        name = sc.name  # a scenario given by its file: its own name labels the folders and figures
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


def run_demo(out_dir: str | Path, perception: str = "lidar", scenarios: Sequence[str] = PAPER_SCENARIOS,
             controllers: Sequence[str] = PAPER_CONTROLLERS, seed: int = 0, progress: bool = True,
             generated_dir: str | Path | None = None,
             moving_scenarios: Sequence[str] = MOVING_SCENARIOS,
             moving_controllers: Sequence[str] = MOVING_CONTROLLERS, guide: bool = False) -> list[dict[str, Any]]:
    """Run every scenario with every controller; write plots, logs and report.md into out_dir.

    The paper's scenarios with `controllers`, then the moving-obstacle scenarios with
    `moving_controllers` (their own section of report.md, and `moving_summary.json`). With `guide`,
    "nmpc+guide" (the NMPC with the global guide, `sim.guide`) flies the still scenarios after "nmpc",
    and the table adds the guide's plans and its time per plan.
    Returns the run summaries in table order (the paper's first).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if guide and "nmpc+guide" not in controllers:
        controllers = list(controllers)
        controllers.insert(controllers.index("nmpc") + 1 if "nmpc" in controllers else 0, "nmpc+guide")
    solvers: dict[str, Any] = {}
    summaries: list[dict[str, Any]] = []
    sections: list[str] = []
    _fly(out, scenarios, controllers, perception, seed, progress, generated_dir, solvers, summaries, sections)
    moving: list[dict[str, Any]] = []
    moving_sections: list[str] = []
    _fly(out, moving_scenarios, moving_controllers, perception, seed, progress, generated_dir, solvers,
         moving, moving_sections)
    table = comparison_table(summaries, markdown=True, columns=GUIDE_COLUMNS if guide else TABLE_COLUMNS)
    guide_note = ("`nmpc+guide` is the NMPC tracking a point along the global guide's path (`sim/guide.py`: grid A* "
                  "over the circles and segments seen so far, clearing them by the safety distance plus the 3 cm "
                  "back-off; dashed in the path figures); plans: how many it made, with the wall time of a plan. "
                  if guide else "")
    report = "\n".join([
        "# Reactive UAV navigation: NMPC against artificial potential fields", "",
        f"Scenarios of Lindqvist et al. (IEEE TCST 2021), {perception} perception, closed loop at 20 Hz, "
        "plant integrated with RK4 substeps. Time to goal: first time the UAV centre is within 0.1 m of "
        "the goal. Min clearance: smallest distance from the UAV centre to a real obstacle surface "
        "(safety distance 0.4 m, UAV radius 0.3 m). Solver times are wall-clock times of the generated "
        "solver on this machine (the APF rows: the tracking NMPC). " + guide_note +
        "Per-step logs: `<scenario>/<controller>/log.csv`.",
        "", table, "", "## Figures", "", *sections,
    ])
    if moving:
        report += "\n" + "\n".join([
            "", "## Moving obstacles: predicted, tracked, flown", "",
            f"Cylinders that move (`moving_circles` of the scenario files), {perception} perception. `nmpc` flies "
            "the moving-obstacle build (`uav_nav_moving`: each circle slot (cx, cy, r, vx, vy), the centre "
            "predicted at constant velocity over the 2 s horizon) with the velocities of the circles tracked from "
            "scan to scan (`sim/tracking.py`: gated nearest neighbour, a constant-velocity Kalman filter per track); "
            "`nmpc-static` flies the flagship build with every scan taken as a still world (the paper's system); "
            "`apf-enhanced` is the enhanced potential field, also on still scans. Min clearance: smallest distance "
            "from the UAV centre to a moving circle's surface where it is at that instant, and to the still "
            "obstacles (collision: below the 0.3 m UAV radius, to either). Tracking errors: per step, the largest "
            "error of a reported circle against the true moving circle nearest to it (centre in m, velocity in "
            "m/s), averaged over the steps (`nmpc` tracks; the others report a velocity of zero).", "",
            comparison_table(moving, markdown=True, columns=MOVING_COLUMNS), "", "### Figures", "",
            *moving_sections,
        ])
    (out / "report.md").write_text(report + "\n")
    (out / "summary.json").write_text(json.dumps(summaries, indent=2) + "\n")
    (out / "moving_summary.json").write_text(json.dumps(moving, indent=2) + "\n")
    return summaries + moving
