"""Quality of the flagship's answers, the default formulation beside the paper's (prints figures).

    python bench/bench_quality.py [--budget-ms 40] [--cold 40] [--seed 3]

Instance sets:
* "bench": bench/data/instances.npz (closed-loop states of the paper's three scenarios, flown with
  the paper's formulation, each warm-started from the previous plan shifted, and cold starts);
* "fresh": closed loops flown here by the default build on scenarios the default was not tuned on
  (cluttered walls, a wall across the path) and on the paper's three, every solve recorded with
  the warm start the loop handed it; plus seeded cold starts (no initial guess: the solver's own
  cold start) with walls across the path 1-2 m ahead at up to 1.5 m/s.

Per formulation and set: the fraction Converged, the fraction whose plan meets its constraints
as numpy computes them from the returned inputs (obstacle penetration <= 1 mm, rate limits
within 1 mrad), the worst violation in metres and radians, a Converged or constraints_met plan
that numpy finds violating (must be 0), median, p99 and max solve time, mean inner and outer
iterations. Writes bench/results/quality.json and quality.md.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from collections import Counter
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "examples"))
sys.path.insert(0, str(ROOT / "bench"))

import codegen  # noqa: E402
import uav_nav  # noqa: E402
from machine import cpu_model  # noqa: E402

TOL = 1e-3
FRESH_SCENARIOS = ("cluttered", "wall_across", "cylinder", "two_walls", "opening")


class _Recorder:
    """Looks like a loaded solver to sim; records (p, initial_guess) of every solve."""

    def __init__(self, solver):
        self.solver = solver
        self.manifest = solver.manifest
        self.records = []

    def solve(self, p, initial_guess=None, **kw):
        self.records.append((np.array(p, float), None if initial_guess is None else np.array(initial_guess, float)))
        return self.solver.solve(p, initial_guess=initial_guess, **kw)

    def __getattr__(self, name):
        return getattr(self.solver, name)


def fresh_instances(folder: Path, cold: int, seed: int):
    """Closed loops flown by the default build, and seeded cold starts at walls across the path."""
    import sim

    out = []
    for name in FRESH_SCENARIOS:
        scn = sim.load_scenario(ROOT / "scenarios" / f"{name}.json")
        rec = _Recorder(codegen.load(folder))
        sim.run_scenario(scn, sim.RunConfig(controller="nmpc", perception="lidar"), solvers={"nav": rec})
        out += [(p, z, f"closed loop {name}") for p, z in rec.records]
    rng = np.random.default_rng(seed)
    for _ in range(cold):
        v = rng.uniform(0.3, 1.5)
        x0 = [0.0, rng.uniform(-0.3, 0.3), 1.0, v, rng.uniform(-0.2, 0.2), 0.0, 0.0, rng.uniform(0.0, 0.1)]
        d = rng.uniform(1.0, 2.0)
        wall = [d, -2.0, d + rng.uniform(-0.3, 0.3), 2.0]
        out.append((np.array(uav_nav.parameter(x0, [6.0, 0.0, 1.0, 0, 0, 0, 0, 0], segments=[wall])), None, "cold"))
    return out


def evaluate(solver, instances, budget_ms: float):
    solver.set_settings(time_budget_ms=budget_ms)
    rows = []
    for p, z0, kind in instances:
        if z0 is None:
            solver.reset()
        r = solver.solve(p, initial_guess=z0)
        v = uav_nav.violations(p, r.solution)
        met = v["obstacles"] <= TOL + 1e-12 and v["rate"] <= TOL + 1e-12
        rows.append({"status": r.exit_status, "met": met, "claimed": r.exit_status == "Converged" or r.constraints_met,
                     "obst": v["obstacles"], "rate": v["rate"], "ms": r.solve_time_ms,
                     "inner": r.num_inner_iterations, "outer": r.num_outer_iterations, "kind": kind})
    return rows


def summary(rows):
    ms = np.array([r["ms"] for r in rows])
    return {
        "instances": len(rows),
        "converged": float(np.mean([r["status"] == "Converged" for r in rows])),
        "constraints_met_numpy": float(np.mean([r["met"] for r in rows])),
        "claimed_but_violating": int(sum(r["claimed"] and not r["met"] for r in rows)),
        "worst_penetration_m": float(max(r["obst"] for r in rows)),
        "worst_rate_excess_rad": float(max(r["rate"] for r in rows)),
        "median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max()),
        "inner_mean": float(np.mean([r["inner"] for r in rows])),
        "outer_mean": float(np.mean([r["outer"] for r in rows])),
        "statuses": dict(Counter(r["status"] for r in rows).most_common()),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--budget-ms", type=float, default=40.0, help="time budget per solve (the default build's)")
    ap.add_argument("--cold", type=int, default=40, help="cold starts at walls across the path")
    ap.add_argument("--seed", type=int, default=3)
    a = ap.parse_args(argv)

    tmp = Path(tempfile.mkdtemp(prefix="bench_quality_"))
    folders = {f: codegen.build(uav_nav.make_problem(name=f"uav_{f}", formulation=f), out=tmp)
               for f in ("default", "paper")}
    d = np.load(ROOT / "bench" / "data" / "instances.npz")
    sets = {"bench": [(p, z, str(k)) for p, z, k in zip(d["p"], d["z0"], d["kind"])],
            "fresh": fresh_instances(folders["default"], a.cold, a.seed)}
    results = {}
    for set_name, inst in sets.items():
        for f, folder in folders.items():
            solver = codegen.load(folder)
            evaluate(solver, inst[:20], a.budget_ms)  # warm the caches
            results[f"{set_name}/{f}"] = summary(evaluate(codegen.load(folder), inst, a.budget_ms))
    lines = [f"# Answer quality, default formulation beside the paper's ({cpu_model()})", "",
             f"Time budget {a.budget_ms:g} ms per solve; violations computed by numpy from the returned inputs; "
             f"met: penetration <= 1 mm and rate excess <= 1 mrad. `python bench/bench_quality.py`.", "",
             "| set | formulation | n | Converged | meets constraints | claimed but violating | worst penetration "
             "| worst rate excess | median | p99 | max | inner (mean) | outer (mean) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for key, s in results.items():
        set_name, f = key.split("/")
        lines.append(f"| {set_name} | {f} | {s['instances']} | {100 * s['converged']:.1f}% | "
                     f"{100 * s['constraints_met_numpy']:.1f}% | {s['claimed_but_violating']} | "
                     f"{1000 * s['worst_penetration_m']:.1f} mm | {1000 * s['worst_rate_excess_rad']:.2f} mrad | "
                     f"{s['median_ms']:.3f} ms | {s['p99_ms']:.2f} ms | {s['max_ms']:.1f} ms | "
                     f"{s['inner_mean']:.1f} | {s['outer_mean']:.2f} |")
    lines += ["", "Statuses:", ""] + [f"- {k}: {v['statuses']}" for k, v in results.items()]
    text = "\n".join(lines) + "\n"
    print(text)
    out = ROOT / "bench" / "results"
    out.mkdir(parents=True, exist_ok=True)
    (out / "quality.md").write_text(text)
    (out / "quality.json").write_text(json.dumps({"machine": cpu_model(), "budget_ms": a.budget_ms,
                                                  "results": results}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
