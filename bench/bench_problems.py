"""Benchmark on problems the project was not built around (prints figures; not a test).

    python bench/bench_problems.py [--cold 50] [--seed 1] [--problems pendulum,chain,...]
                                   [--no-loop] [--no-alpaqa]

Optimal control problems from bench/problems/ocp.py (three from acados' example set, and this
project's crane and bicycle), each solved by:

* this project, default settings as built (the 40 ms time budget included: on a loaded machine
  this row measures the load), the same without the time budget, and with the accuracy settings
  of ``ocp.ACCURACY`` (tolerance 1e-5, constraint tolerance 1e-4, no budget);
* IPOPT (CasADi, multiple shooting, constraints hard, from zero inputs; where that fails, from the
  project's default solution) -- the cost reference;
* alpaqa (ALM + PANOC + L-BFGS, single shooting, the same constraints through its ALM) when the
  package imports (``make bench-problems`` installs it beside the benchmark, not into the
  environment), on ``--alpaqa-problems`` (by default not the chain and the race car: compiling
  their whole-horizon CasADi code for alpaqa took more than 10 minutes on a shared 2-core machine).

Cold starts: ``--cold`` seeded random initial states per problem. Closed loop: each problem's own
loop from ``ocp.closed_loop`` (default settings, warm-started), every step judged against IPOPT at
the same state (IPOPT warm-started from its own previous solution, shifted).

Per problem and solver: solved (Converged, constraints met by numpy, cost within 1% of IPOPT's),
within 1% of IPOPT's cost, constraints met (numpy rollout of the returned inputs, 1e-3), dishonest
statuses (Converged or constraints_met with a numpy violation above the solve's constraint
tolerance), out-of-time endings, median iterations (inner iterations for PANOC-based solvers,
IPOPT's iterations), the median solve time and the per-instance median of the time ratio to IPOPT,
each solver on its own clock. The Hock-Schittkowski section comes from bench/problems/hs.py when
that module exists. Writes bench/results/problems.md and problems.json.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Dict, List, Optional

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from machine import cpu_model  # noqa: E402
from problems import build_settings, ocp  # noqa: E402

from codegen import abi  # noqa: E402

RESULTS = HERE / "results"


# ------------------------------------------------------------------ alpaqa (benchmark only)
def alpaqa_module():
    """alpaqa when it imports (installed beside the benchmark by `make bench-problems`), else None."""
    try:
        import alpaqa  # noqa: F401
        return alpaqa
    except Exception:  # noqa: BLE001 - any import failure means: not available
        return None


class AlpaqaSolver:
    """alpaqa's ALM + PANOC + L-BFGS on the single-shooting problem: z = the inputs, the box on z,
    the path constraints and rate limits as g(z) <= 0 through its ALM; x0 (and the rest of p) a
    parameter. Tolerances 1e-5 (ALM's defaults), PANOC's ProjGradUnitNorm stop, L-BFGS memory 10."""

    def __init__(self, alpaqa, case: ocp.OcpCase):
        import casadi as ca
        self.alpaqa, self.case = alpaqa, case
        npar = len(case.instances(1, 0)[0])
        z = ca.SX.sym("z", case.N * case.nu)
        p = ca.SX.sym("p", npar)
        x = case.x0(p)
        up = case.u_prev0(p, ocp.CA)
        J, g = 0, []
        for k in range(case.N):
            uk = z[k * case.nu:(k + 1) * case.nu]
            xn = case.step(x, uk, p, ocp.CA)
            J = J + case.stage_cost(k, xn, uk, up, p, ocp.CA)
            for hs in case.path(k, xn, uk, p, ocp.CA).values():
                g += list(hs)
            if case.rate is not None:
                for i, r in enumerate(case.rate):
                    g += [uk[i] - up[i] - r, up[i] - uk[i] - r]
            x, up = xn, uk
        J = J + case.terminal_cost(x, p, ocp.CA)
        desc = alpaqa.minimize(J, z).subject_to_box((np.tile(case.u_lo, case.N), np.tile(case.u_hi, case.N)))
        if g:
            G = ca.vertcat(*g)
            desc = desc.subject_to(G, (np.full(G.numel(), -np.inf), np.zeros(G.numel())))
        self.problem = desc.with_param(p, np.zeros(npar)).with_name(f"bench_{case.name}").compile()
        self.solver = alpaqa.ALMSolver(
            alpaqa.ALMParams(tolerance=1e-5, dual_tolerance=1e-5, max_iter=100),
            alpaqa.PANOCSolver(alpaqa.PANOCParams(max_iter=5000, stop_crit=alpaqa.PANOCStopCrit.ProjGradUnitNorm),
                               alpaqa.LBFGSDirection({"memory": 10})))

    def solve(self, p) -> Dict[str, Any]:
        self.problem.param = np.asarray(p, float)
        z0 = np.clip(np.zeros(self.case.nu), self.case.u_lo, self.case.u_hi)
        z, _, st = self.solver(self.problem, x=np.tile(z0, self.case.N))
        ev = ocp.evaluate(self.case, p, z)
        status = str(st["status"]).split(".")[-1]
        return {"z": np.asarray(z), "eval": ev, "status": status, "converged": status == "Converged",
                "inner": int(st["inner"]["iterations"]), "time_ms": st["elapsed_time"].total_seconds() * 1e3}


# ------------------------------------------------------------------ figures
def _median(v: List[float]) -> float:
    v = [x for x in v if x is not None and math.isfinite(x)]
    return statistics.median(v) if v else math.nan


def _row(label: str, recs: List[Dict[str, Any]]) -> Dict[str, Any]:
    n = len(recs)
    judged = [r for r in recs if r["ref_ok"]]
    return {
        "solver": label, "n": n,
        "solved": sum(r["solved"] for r in recs), "within": sum(r["within"] for r in judged),
        "judged": len(judged), "met": sum(r["met"] for r in recs),
        "dishonest": sum(not r["honest"] for r in recs),
        "false_converged": sum(r.get("false_converged", False) for r in recs),
        "out_of_time": sum(r["status"] == "NotConvergedOutOfTime" for r in recs),
        "converged": sum(r["status"] == "Converged" for r in recs),
        "iterations": _median([r["iterations"] for r in recs]),
        "time_ms": _median([r["time_ms"] for r in recs]),
        "ratio": _median([r["time_ms"] / r["ref_ms"] for r in judged if r["ref_ms"] > 0]),
        "cost_gap_median": _median([r["cost"] / r["ref_cost"] - 1 for r in judged if r["ref_cost"] != 0]),
    }


def _rec(status: str, ev: Dict[str, Any], honest: bool, iterations: float, time_ms: float,
         ip: Dict[str, Any]) -> Dict[str, Any]:
    ref_ok = bool(ip["ok"])
    w = ref_ok and ocp.within(ev["cost"], ip["eval"]["cost"])
    met = ev["violation"] <= ocp.MET_TOL
    return {"status": status, "cost": ev["cost"], "violation": ev["violation"], "met": met, "within": w,
            "solved": status == "Converged" and met and w, "honest": honest, "iterations": iterations,
            "time_ms": time_ms, "ref_ok": ref_ok, "ref_cost": ip["eval"]["cost"], "ref_ms": ip["time_ms"]}


def _ours_rec(v: ocp.Verdict, ip: Dict[str, Any], oracle: ocp.IpoptOracle, case: ocp.OcpCase,
              p) -> Dict[str, Any]:
    o = v.ours
    r = _rec(o.status, {"cost": o.cost, "violation": o.violation}, v.honest, o.inner, o.time_ms, ip)
    # false Converged: IPOPT started at the returned inputs finds a lower cost (a KKT check outside)
    r["false_converged"] = bool(o.status == "Converged" and ocp.kkt_drop(oracle, p, o.z) > ocp.KKT_REL)
    return r


#: an OCP's build default direction (codegen/abi.py), and the other one, measured beside it
OCP_DIRECTION = next(x.default for x in abi.SETTINGS if x.name == "direction")
ALT_DIRECTION = "lbfgs" if OCP_DIRECTION == "gauss-newton" else "gauss-newton"
ALT_LABEL = {"lbfgs": "L-BFGS", "gauss-newton": "Gauss-Newton"}[ALT_DIRECTION]


def _ipopt_rec(ip: Dict[str, Any]) -> Dict[str, Any]:
    return _rec("Converged" if ip["success"] else ip["status"], ip["eval"], True, ip["iterations"],
                ip["time_ms"], ip)


def bench_case(case: ocp.OcpCase, n_cold: int, seed: int, out: Path, loop: bool, alpaqa,
               build: Optional[Dict[str, Any]] = None) -> Dict[str, Any]:
    """One problem: cold starts by every solver, then this project's closed loop (``build``:
    build settings of this project's solver, e.g. ``gn_rollout="feedback"``)."""
    t0 = time.perf_counter()
    solver = ocp.build(case, out, **dict(build or {}, direction="gauss-newton"))  # one library, both directions
    build_s = time.perf_counter() - t0
    oracle = ocp.IpoptOracle(case)
    default = dict(ocp.settings_of(solver), direction=OCP_DIRECTION)  # the build default of an OCP
    accuracy = dict(default, **ocp.ACCURACY)
    alt = dict(default, direction=ALT_DIRECTION)  # the other direction
    alt_no_budget = dict(alt, time_budget_ms=0)
    al = None
    if alpaqa is not None:
        try:
            al = AlpaqaSolver(alpaqa, case)
        except Exception as e:  # noqa: BLE001 - reported, the benchmark goes on without it
            print(f"  alpaqa: {case.name} did not build: {e}", flush=True)
    no_budget = dict(default, time_budget_ms=0)
    recs: Dict[str, List[Dict[str, Any]]] = {"ours default": [], "ours default, no budget": [],
                                             "ours accuracy": [], f"ours {ALT_LABEL}": [],
                                             f"ours {ALT_LABEL}, no budget": [], "IPOPT": []}
    if al is not None:
        recs["alpaqa"] = []
    for i, p in enumerate(case.instances(n_cold, seed)):
        ip = ocp.ipopt_reference(oracle, p)
        solver.set_settings(**default)
        vd = ocp.cold(solver, case, p, ip, oracle)  # IPOPT again from our solution when it failed
        solver.set_settings(**no_budget)
        vn = ocp.cold(solver, case, p, ip)
        solver.set_settings(**accuracy)
        va = ocp.cold(solver, case, p, ip)
        recs["ours default"].append(_ours_rec(vd, ip, oracle, case, p))
        recs["ours default, no budget"].append(_ours_rec(vn, ip, oracle, case, p))
        recs["ours accuracy"].append(_ours_rec(va, ip, oracle, case, p))
        solver.set_settings(**alt)
        vg = ocp.cold(solver, case, p, ip)
        solver.set_settings(**alt_no_budget)
        vgn = ocp.cold(solver, case, p, ip)
        recs[f"ours {ALT_LABEL}"].append(_ours_rec(vg, ip, oracle, case, p))
        recs[f"ours {ALT_LABEL}, no budget"].append(_ours_rec(vgn, ip, oracle, case, p))
        recs["IPOPT"].append(_ipopt_rec(ip))
        if al is not None:
            a = al.solve(p)
            recs["alpaqa"].append(_rec(a["status"], a["eval"], not (a["converged"] and a["eval"]["violation"] > 1e-3),
                                       a["inner"], a["time_ms"], ip))
    solver.set_settings(**default)
    res: Dict[str, Any] = {"problem": case.name, "source": case.source, "dims": f"{case.nx}/{case.nu}/{case.N}",
                           "build_s": build_s, "notes": case.notes,
                           "cold": [_row(k, v) for k, v in recs.items()]}
    for key, st in (("loop", default), ("loop_alt", alt)):
        if not loop:
            break
        solver.set_settings(**st)
        lp = ocp.ours_closed_loop(solver, case, oracle, check_every=1)
        vs = lp["verdicts"]
        res[key] = {
            "direction": st["direction"],
            "steps": len(lp["inputs"]), "of": case.loop_steps, "finite": lp["finite"], "failed": lp["failed"],
            "done": lp["done"], "trajectory_violation": lp["trajectory_violation"],
            "within": sum(v.within for v in vs), "judged": sum(v.ipopt_ok for v in vs),
            "met": sum(v.met for v in vs), "dishonest": sum(not v.honest for v in vs),
            "converged": sum(v.ours.status == "Converged" for v in vs),
            "statuses": sorted(set(v.ours.status for v in vs)),
            "inner": _median([v.ours.inner for v in vs]), "time_ms": _median([v.ours.time_ms for v in vs]),
            "ipopt_ms": _median([v.ipopt_ms for v in vs if v.ipopt_ok]),
            "ratio": _median([v.ours.time_ms / v.ipopt_ms for v in vs if v.ipopt_ok and v.ipopt_ms > 0]),
        }
    solver.set_settings(**default)
    return res


def hs_section(out: Path) -> Optional[Dict[str, Any]]:
    """The Hock-Schittkowski set (bench/problems/hs.py) with the build's defaults and the accuracy
    settings: rows per problem and the plain-text tables; None when the module does not exist."""
    try:
        from problems import hs  # type: ignore[attr-defined]
    except ImportError:
        return None
    t = time.perf_counter()
    folders = hs.build_all(out / "hs", hs.PROBLEMS)
    print(f"hs: built {len(folders)} problems in {time.perf_counter() - t:.0f} s", flush=True)
    oracles = {p.name: hs.ipopt(p, p.x0) for p in hs.PROBLEMS}
    res: Dict[str, Any] = {"settings": {}, "rows": {}, "tables": {}}
    for label, st in (("build defaults", hs.DEFAULT_SETTINGS), ("accuracy settings", hs.ACCURACY_SETTINGS)):
        rows = hs.run_hs(st, hs.PROBLEMS, folders=folders, oracles=oracles)
        res["settings"][label] = st
        res["rows"][label] = rows
        res["tables"][label] = hs.format_table(rows, title=f"{label} {st or ''}".strip())
        print(res["tables"][label].splitlines()[-1], flush=True)
    return res


def _f(v: float, fmt: str = "{:.3g}") -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)


def markdown(results: List[Dict[str, Any]], meta: Dict[str, Any], hs: Optional[Dict[str, Any]]) -> str:
    L = [f"# Problems beyond the flagship: this project, IPOPT{', alpaqa' if meta['alpaqa'] else ''}", "",
         f"{meta['date']}, {meta['cpu']}, load {meta['load']}; `make bench-problems` "
         f"(bench/bench_problems.py with {meta['cold']} cold starts per problem, seed {meta['seed']}"
         f"{', options ' + meta['options'] if meta.get('options') else ''}"
         f"{', build settings ' + meta['build'] if meta.get('build') else ''}). Each solver on its own clock; read ratios, not absolute "
         "times, on a shared machine.", "",
         "Cold starts: solved = Converged, constraints met (numpy rollout, 1e-3) and cost within 1% of "
         "IPOPT's; dishonest = Converged or constraints_met with a numpy violation above the solve's "
         "constraint tolerance; false Converged = Converged where IPOPT started at the returned inputs "
         "lowers the cost by more than 1e-4 relative; ratio = per-instance median of time / IPOPT's time. Iterations: inner "
         "(PANOC) iterations, IPOPT's iterations.", "",
         "| problem (nx/nu/N) | solver | solved | within 1% | met | dishonest | false Converged | Converged | out of time "
         "| median iterations | median ms | ratio to IPOPT | median cost gap |",
         "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        for row in r["cold"]:
            n = row["n"]
            L.append(f"| {r['problem']} ({r['dims']}) | {row['solver']} | {row['solved']}/{n} | "
                     f"{row['within']}/{row['judged']} | {row['met']}/{n} | {row['dishonest']} | "
                     f"{row.get('false_converged', '-')} | {row['converged']}/{n} | {row['out_of_time']} | {_f(row['iterations'], '{:.0f}')} | "
                     f"{_f(row['time_ms'])} | {_f(row['ratio'])} | {_f(row['cost_gap_median'], '{:+.2%}')} |")
    if any("loop" in r for r in results):
        L += ["", "Closed loops (this project, default settings as built with each direction, warm-started; "
              "every step judged against IPOPT at the same state, IPOPT warm-started from its previous "
              "solution shifted):", "",
              "| problem | direction | steps | loop completed | flown trajectory's worst violation | within 1% | met "
              "| dishonest | Converged | statuses | median inner | median ms | median IPOPT ms | ratio |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in results:
            for lp in (r.get("loop"), r.get("loop_alt")):
                if not lp:
                    continue
                n = lp["steps"]
                L.append(f"| {r['problem']} | {lp.get('direction', 'lbfgs')} | {n} of {lp['of']} | {'yes' if lp['done'] else 'no'} | "
                         f"{lp['trajectory_violation']:.2e} | {lp['within']}/{lp['judged']} | {lp['met']}/{n} | "
                         f"{lp['dishonest']} | {lp['converged']}/{n} | {', '.join(lp['statuses'])} | "
                         f"{_f(lp['inner'], '{:.0f}')} | {_f(lp['time_ms'])} | {_f(lp['ipopt_ms'])} | {_f(lp['ratio'])} |")
    L += ["", "Problems:"]
    for r in results:
        L.append(f"- {r['problem']}: {r['source']}; {r['notes']} (build {r['build_s']:.1f} s).")
    if hs is not None:
        L += ["", "## Hock-Schittkowski (bench/problems/hs.py)", "",
              "Each problem from the book's start; solved = within 1e-6 of f* or of IPOPT's local minimum "
              "and feasible to 1e-6; false Converged = Converged where IPOPT started at the returned point "
              "lowers the cost by more than 1e-4 relative.", "",
              "| settings | solved | false Converged | Converged | median inner iterations | "
              "per-instance median time ratio to IPOPT |", "|---|---|---|---|---|---|"]
        for label, rows in hs["rows"].items():
            n = len(rows)
            fc = [r["problem"] for r in rows if r["false_converged"]]
            ratio = _median([r["solve_time_ms"] / r["ipopt_time_ms"] for r in rows if r["ipopt_time_ms"] > 0])
            L.append(f"| {label} | {sum(r['solved'] for r in rows)}/{n} | {len(fc)} ({', '.join(fc) or 'none'}) | "
                     f"{sum(r['status'] == 'Converged' for r in rows)}/{n} | "
                     f"{_f(_median([r['inner_iterations'] for r in rows]), '{:.0f}')} | {_f(ratio)} |")
        for label, table in hs["tables"].items():
            L += ["", "```", table, "```"]
    return "\n".join(L) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cold", type=int, default=50, help="cold starts per problem")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--problems", default=",".join(ocp.cases()), help="comma-separated names")
    ap.add_argument("--no-loop", action="store_true", help="skip the closed loops")
    ap.add_argument("--no-alpaqa", action="store_true", help="skip alpaqa even when it imports")
    ap.add_argument("--alpaqa-problems", default="pendulum,crane,bicycle",
                    help="problems alpaqa runs on (its compile of the chain's and the race car's whole-horizon "
                         "code took over 10 minutes here)")
    ap.add_argument("--no-hs", action="store_true", help="skip the Hock-Schittkowski section")
    ap.add_argument("--build", nargs="*", default=[], metavar="NAME=VALUE",
                    help="build settings of every OCP (e.g. gn_rollout=feedback); numbers as numbers")
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args()
    build = build_settings(args.build)
    cases = ocp.cases()
    names = [n for n in args.problems.split(",") if n and n != "none"]
    unknown = [n for n in names if n not in cases]
    if unknown:
        ap.error(f"unknown problems {unknown}; known: {', '.join(cases)}")
    alpaqa = None if args.no_alpaqa else alpaqa_module()
    print(f"alpaqa: {getattr(alpaqa, '__version__', 'not installed') if alpaqa else 'not used'}", flush=True)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in names:
            print(f"{n}: {cases[n].source}", flush=True)
            use_alpaqa = alpaqa if n in args.alpaqa_problems.split(",") else None
            r = bench_case(cases[n], args.cold, args.seed, Path(tmp), not args.no_loop, use_alpaqa, build)
            for row in r["cold"]:
                print(f"  {row['solver']:23s} solved {row['solved']}/{row['n']} within {row['within']}/{row['judged']} "
                      f"met {row['met']}/{row['n']} dishonest {row['dishonest']} false-Converged "
                      f"{row['false_converged']} out-of-time {row['out_of_time']} "
                      f"it {_f(row['iterations'], '{:.0f}')} ms {_f(row['time_ms'])} ratio {_f(row['ratio'])}",
                      flush=True)
            if "loop" in r:
                lp = r["loop"]
                print(f"  loop: {lp['steps']}/{lp['of']} steps, completed {lp['done']}, worst flown violation "
                      f"{lp['trajectory_violation']:.2e}, within {lp['within']}/{lp['judged']}, dishonest "
                      f"{lp['dishonest']}, ratio {_f(lp['ratio'])}", flush=True)
            results.append(r)
        hs = None if args.no_hs else hs_section(Path(tmp))
    meta = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "cpu": cpu_model(),
            "load": " ".join(f"{x:.1f}" for x in os.getloadavg()), "cold": args.cold, "seed": args.seed,
            "alpaqa": getattr(alpaqa, "__version__", None) if alpaqa else None,
            "options": " ".join(a for a in sys.argv[1:] if a.startswith("--no-")),
            "build": " ".join(f"{k}={v}" for k, v in build.items())}
    md = markdown(results, meta, hs)
    print(md)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "problems.md").write_text(md)
    (out / "problems.json").write_text(json.dumps({"meta": meta, "ocp": results, "hs": hs}, indent=1, default=str))


if __name__ == "__main__":
    main()
