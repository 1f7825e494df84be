"""Benchmark of the generated flagship solver (prints figures; not a test).

    python bench/bench_solver.py [--instances 200] [--seed 1]

On a fixed, seeded set of flagship instances (obstacles close and far, cold
and warm starts): median, p95 and max solve time, iterations, evaluations;
the time of one penalised cost+gradient evaluation and of one cost-only
evaluation (in C, no Python in the loop), so the runtime's overhead above
the evaluations shows; and the time to regenerate and rebuild after a
one-weight change. Writes bench/results/solver.json and solver.md.
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import cpu_model  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "examples"))

import codegen  # noqa: E402
import uav_nav  # noqa: E402



def make_instances(n: int, seed: int):
    """Seeded flagship instances: UAV near the origin flying to (6, y, 1), obstacles close and far."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        x0 = [rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(0.8, 1.2),
              rng.uniform(0, 1.0), rng.uniform(-0.3, 0.3), 0.0, rng.uniform(-0.05, 0.05),
              rng.uniform(-0.05, 0.1)]
        goal = [6.0, rng.uniform(-1.5, 1.5), 1.0, 0, 0, 0, 0, 0]
        near = i % 2 == 0  # close obstacles on even instances, far on odd
        dist = (1.0, 2.0) if near else (2.5, 3.0)
        circles, segments = [], []
        for _ in range(rng.integers(0, 4)):
            d, a = rng.uniform(*dist), rng.uniform(-0.6, 0.6)
            circles.append([x0[0] + d * np.cos(a), x0[1] + d * np.sin(a), rng.uniform(0.2, 0.5) + 0.4])
        for _ in range(rng.integers(0, 4)):
            d, a = rng.uniform(*dist), rng.uniform(-0.8, 0.8)
            cx, cy = x0[0] + d * np.cos(a), x0[1] + d * np.sin(a)
            ang, L = rng.uniform(0, np.pi), rng.uniform(0.3, 1.5)
            segments.append([cx - L / 2 * np.cos(ang), cy - L / 2 * np.sin(ang),
                             cx + L / 2 * np.cos(ang), cy + L / 2 * np.sin(ang)])
        out.append(uav_nav.parameter(x0, goal, circles=circles, segments=segments))
    return out


def pct(v, q):
    return float(np.percentile(np.asarray(v), q))


def time_eval(folder: Path, p) -> dict:
    """One penalised cost+gradient evaluation and one cost evaluation, timed in C."""
    exe = folder / "build" / "eval_bench"
    cmd = ["cc", "-O2", "-std=c99", "-DSOLVER=" + folder.name, "-I", str(folder),
           str(ROOT / "bench" / "eval_bench.c"), str(folder / "build" / "native" / f"lib{folder.name}.a"),
           "-lm", "-o", str(exe)]
    subprocess.run(cmd, check=True)
    r = subprocess.run([str(exe), "20000"], input=" ".join(map(repr, p)), capture_output=True,
                       text=True, check=True)
    return json.loads(r.stdout)


def rebuild_time(runs: int = 3) -> dict:
    """Regenerate and rebuild the flagship after changing one weight, ``runs`` times (median).

    Each run gives Qx[2] a value never built before (so its kernels miss the object cache,
    as a user's new weight does) and rebuilds generated/uav_nav, the folder main() just
    built; the runtime comes from the cache. Wall time and the CPU time of this process
    and its children (the C compiler) are both reported: on a loaded machine the wall time
    grows, the CPU time does not.
    """
    import resource

    def cpu() -> float:
        a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime

    walls, cpus, compiled = [], [], []
    for i in range(runs):
        w = {k: list(v) for k, v in uav_nav.WEIGHTS.items()}
        w["Qx"][2] = 41.0 + (time.time_ns() % 10 ** 9) / 1e10 + i * 1e-3
        t0, c0 = time.perf_counter(), cpu()
        folder = codegen.build(uav_nav.make_problem(tuning=w), ROOT / "generated")
        walls.append(time.perf_counter() - t0)
        cpus.append(cpu() - c0)
        rep = json.loads((folder / "build" / "native" / "build-report.json").read_text())
        compiled.append(len(rep["compiled"]))
    codegen.build(uav_nav.problem, ROOT / "generated")  # the flagship as it was
    return {"regenerate_and_build_s": round(statistics.median(walls), 3),
            "regenerate_and_build_cpu_s": round(statistics.median(cpus), 3),
            "regenerate_and_build_runs_s": [round(t, 3) for t in walls],
            "regenerate_and_build_objects_compiled": compiled}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--instances", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", default=str(ROOT / "bench" / "results"))
    ap.add_argument("--rebuild-only", action="store_true",
                    help="only the regenerate + rebuild figure (printed, no files written)")
    args = ap.parse_args()
    if args.rebuild_only:
        codegen.build(uav_nav.problem, ROOT / "generated")
        print(json.dumps(rebuild_time()))
        return 0

    folder = codegen.build(uav_nav.problem, ROOT / "generated")
    solver = codegen.load(folder)
    inst = make_instances(args.instances, args.seed)
    rows = {"cold": [], "warm": []}
    for p in inst:
        solver.reset()
        r = solver.solve(p)
        rows["cold"].append(r)
        # warm: the same instance one step later, shifted warm start
        z = np.concatenate([r.solution[3:], r.solution[-3:]])
        r2 = solver.solve(p, initial_guess=z)
        rows["warm"].append(r2)
    res = {"cpu": cpu_model(), "date": time.strftime("%Y-%m-%d"), "instances": len(inst), "seed": args.seed}
    for k, rs in rows.items():
        t = [r.solve_time_ms for r in rs]
        res[k] = {
            "solve_ms_median": round(statistics.median(t), 4), "solve_ms_p95": round(pct(t, 95), 4),
            "solve_ms_max": round(max(t), 4),
            "inner_median": statistics.median(r.num_inner_iterations for r in rs),
            "inner_max": max(r.num_inner_iterations for r in rs),
            "outer_median": statistics.median(r.num_outer_iterations for r in rs),
            "grad_evals_median": statistics.median(r.num_gradient_evaluations for r in rs),
            "cost_evals_median": statistics.median(r.num_cost_evaluations for r in rs),
            "converged": sum(r.exit_status == "Converged" for r in rs),
            "out_of_time": sum(r.exit_status == "NotConvergedOutOfTime" for r in rs),
        }
    ev = time_eval(folder, inst[0])
    res["eval"] = ev
    allr = rows["cold"] + rows["warm"]
    tot_t = sum(r.solve_time_ms for r in allr) * 1e3
    tot_eval = sum(r.num_gradient_evaluations * ev["psi_grad_us_median"] + r.num_cost_evaluations
                   * ev["cost_us_median"] for r in allr)
    res["evaluation_share_of_solve_time"] = round(tot_eval / tot_t, 3)
    res.update(rebuild_time())

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "solver.json").write_text(json.dumps(res, indent=2) + "\n")
    md = [f"# Flagship solver benchmark", "", f"CPU: {res['cpu']}; date {res['date']}; "
          f"{res['instances']} seeded instances (seed {res['seed']}), each solved cold and then warm "
          f"(shifted warm start). Command: `python bench/bench_solver.py`.", "",
          "| start | median ms | p95 ms | max ms | inner (median/max) | outer median | grad evals median | converged | out of time |",
          "|---|---|---|---|---|---|---|---|---|"]
    for k in ("cold", "warm"):
        r = res[k]
        md.append(f"| {k} | {r['solve_ms_median']} | {r['solve_ms_p95']} | {r['solve_ms_max']} | "
                  f"{r['inner_median']}/{r['inner_max']} | {r['outer_median']} | {r['grad_evals_median']} | "
                  f"{r['converged']}/{res['instances']} | {r['out_of_time']} |")
    md += ["", f"One penalised cost+gradient evaluation: {ev['psi_grad_us_median']} us (median); one cost "
           f"evaluation: {ev['cost_us_median']} us. Evaluations take {res['evaluation_share_of_solve_time']:.0%} "
           f"of the solve time; the rest is the runtime.", "",
           f"Regenerate + rebuild after one weight change: {res['regenerate_and_build_s']} s (median of "
           f"{len(res['regenerate_and_build_runs_s'])}: {res['regenerate_and_build_runs_s']} s; CPU "
           f"{res['regenerate_and_build_cpu_s']} s; objects compiled per run: "
           f"{res['regenerate_and_build_objects_compiled']}, the rest from the object cache).", ""]
    (out / "solver.md").write_text("\n".join(md))
    print("\n".join(md))
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
