"""The global guide on seeded cluttered fields none of its settings were chosen on (prints figures; not a test).

    python bench/bench_guide.py [--fields 12] [--seed 7] [--perception ideal|lidar|both]

Each field: start (0, 0), goal (10, 0), six cylinders (radius 0.15-0.35 m, centres in
[1.5, 8.5] x [-2.5, 2.5]) and four walls (1-2.5 m long, any direction, one end in [2, 8] x [-2, 2]),
drawn from `--seed`; fields whose start or goal the scenario check rejects are drawn again. Every
field is flown by the reactive NMPC (`nmpc`), the NMPC with the stall escape (`nmpc+escape`) and
the NMPC with the global guide (`nmpc+guide`), 30 s at most, with the solver's time budget lifted so
that the paths do not depend on the machine's load (the solve and plan times still do).

Writes bench/results/guide.json and guide.md and prints the table.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import cpu_model  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sim.loop import RunConfig, run_scenario  # noqa: E402
from sim.scene import Scenario, ScenarioError, scenario_from_dict  # noqa: E402
from sim.solvers import load_solver  # noqa: E402

RUNS = (("nmpc", False), ("nmpc", True), ("nmpc+guide", False))


def fields(count: int, seed: int) -> list[Scenario]:
    """`count` seeded cluttered fields (see the module docstring)."""
    rng = np.random.default_rng(seed)
    out: list[Scenario] = []
    while len(out) < count:
        circles = [[float(rng.uniform(1.5, 8.5)), float(rng.uniform(-2.5, 2.5)), float(rng.uniform(0.15, 0.35))]
                   for _ in range(6)]
        walls = []
        for _ in range(4):
            x, y, a, L = rng.uniform(2, 8), rng.uniform(-2, 2), rng.uniform(0, np.pi), rng.uniform(1, 2.5)
            walls.append([float(x), float(y), float(x + L * np.cos(a)), float(y + L * np.sin(a))])
        d = {"name": f"field{len(out)}", "start": [0, 0, 1], "goal": [10, 0, 1], "circles": circles,
             "segments": walls, "polygons": [], "max_time_s": 30}
        try:
            out.append(scenario_from_dict(d))
        except ScenarioError:
            continue
    return out


def fly(scenarios: list[Scenario], perception: str, solvers: dict[str, Any]) -> list[dict[str, Any]]:
    rows = []
    for sc in scenarios:
        for controller, escape in RUNS:
            s = run_scenario(sc, RunConfig(controller=controller, perception=perception, escape=escape),
                             solvers=solvers).summary
            rows.append({k: s[k] for k in ("scenario", "controller", "perception", "reached", "ended", "time_to_goal_s",
                                           "min_clearance_m", "collision", "solve_time_median_ms",
                                           "solve_time_max_ms", "guide_plans", "guide_time_median_ms",
                                           "guide_time_max_ms")})
            print(f"{sc.name} {perception} {s['controller']}: {s['ended']} {s['time_to_goal_s']} "
                  f"{s['min_clearance_m']:.3f}", flush=True)
    return rows


def _f(v: Any, d: int = 2) -> str:
    return "-" if v is None else (f"{v:.{d}f}" if isinstance(v, float) else str(v))


def tables(rows: list[dict[str, Any]]) -> list[str]:
    """Per controller and perception: fields reached, collisions, lowest clearance, mean time over the
    fields every controller reached, plan times; then one row per run."""
    lines = ["| perception | controller | reached | collisions | lowest clearance [m] | mean time to goal where all "
             "reach [s] | solve median / max [ms] | plans per run | plan median / max [ms] |", "|---|---|---|---|---|---|---|---|---|"]
    for perc in dict.fromkeys(r["perception"] for r in rows):
        mine = [r for r in rows if r["perception"] == perc]
        names = list(dict.fromkeys(r["scenario"] for r in mine))
        everyone = [n for n in names if all(r["reached"] for r in mine if r["scenario"] == n)]
        for ctrl in dict.fromkeys(r["controller"] for r in mine):
            rs = [r for r in mine if r["controller"] == ctrl]
            both = [r["time_to_goal_s"] for r in rs if r["scenario"] in everyone]
            plans = [r["guide_time_median_ms"] for r in rs if r["guide_time_median_ms"] is not None]
            pmax = [r["guide_time_max_ms"] for r in rs if r["guide_time_max_ms"] is not None]
            lines.append(f"| {perc} | {ctrl} | {sum(r['reached'] for r in rs)}/{len(rs)} | {sum(r['collision'] for r in rs)} | "
                         f"{min(r['min_clearance_m'] for r in rs):.3f} | {np.mean(both) if both else float('nan'):.2f} "
                         f"({len(both)} fields) | {np.median([r['solve_time_median_ms'] for r in rs]):.2f} / "
                         f"{max(r['solve_time_max_ms'] for r in rs):.2f} | {np.mean([r['guide_plans'] for r in rs]):.1f} | "
                         + (f"{np.median(plans):.1f} / {max(pmax):.1f} |" if plans else "- |"))
    lines += ["", "| field | perception | controller | ended | time to goal [s] | min clearance [m] | plans |",
              "|---|---|---|---|---|---|---|"]
    lines += [f"| {r['scenario']} | {r['perception']} | {r['controller']} | {r['ended']} | {_f(r['time_to_goal_s'])} | "
              f"{r['min_clearance_m']:.3f} | {r['guide_plans']} |" for r in rows]
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fields", type=int, default=12)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--perception", choices=("ideal", "lidar", "both"), default="both")
    ap.add_argument("--generated", type=Path, default=None)
    a = ap.parse_args()
    solvers = {"nav": load_solver("nav", a.generated)}
    solvers["nav"].set_settings(time_budget_ms=0)
    load_before = os.getloadavg()[0]
    scen = fields(a.fields, a.seed)
    rows: list[dict[str, Any]] = []
    for perc in (("ideal", "lidar") if a.perception == "both" else (a.perception,)):
        rows += fly(scen, perc, solvers)
    load_after = os.getloadavg()[0]
    head = (f"Machine: {cpu_model()}, {os.cpu_count()} cores, load average {load_before:.1f} before and "
            f"{load_after:.1f} after; {a.fields} fields of seed {a.seed}, no time budget.")
    lines = ["# The global guide on seeded cluttered fields (bench/bench_guide.py)", "", head, "", *tables(rows)]
    out = ROOT / "bench" / "results"
    out.mkdir(parents=True, exist_ok=True)
    (out / "guide.json").write_text(json.dumps({"machine": head, "rows": rows}, indent=1) + "\n")
    (out / "guide.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines[4:4 + 2 + 3 * (2 if a.perception == "both" else 1)]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
