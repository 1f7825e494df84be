"""The study's files: trials.csv, pareto.csv, best.toml, best.json, and the rows they are made of
(`trial_row` of a finished trial, `pareto_front`)."""
from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any, Sequence

from .space import Setup, SolverDescription, Space

def _trial_row(t: Any) -> dict[str, Any]:
    """JSON-able summary of a frozen trial."""
    a = t.user_attrs
    return {"number": t.number, "state": t.state.name, "params": dict(t.params), "value": t.value,
            "feasible": a.get("feasible"), "min_clearance_m": a.get("min_clearance_m"),
            "solve_time_mean_ms": a.get("solve_time_mean_ms"), "solve_time_max_ms": a.get("solve_time_max_ms"),
            "collisions": a.get("collisions"), "missed": a.get("missed"), "times": a.get("times", {}),
            "max_violation": a.get("max_violation"), "time_bound_fraction": a.get("time_bound_fraction"),
            "worker": a.get("worker"), "duration_s": a.get("duration_s"), "role": a.get("role", "search"),
            "error": a.get("error")}


def best_feasible(trials: Sequence[Any]) -> Any | None:
    """The complete feasible trial with the smallest objective (ties: the earlier), or None."""
    ok = [t for t in trials if t.state.name == "COMPLETE" and t.user_attrs.get("feasible")]
    return min(ok, key=lambda t: (t.value, t.number)) if ok else None


def pareto_front(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Feasible rows not dominated in (time to goal: lower, minimum clearance: higher)."""
    pts = [r for r in rows if r.get("feasible") and r.get("value") is not None]
    front = []
    for r in pts:
        dominated = any(o["value"] <= r["value"] and o["min_clearance_m"] >= r["min_clearance_m"]
                        and (o["value"] < r["value"] or o["min_clearance_m"] > r["min_clearance_m"]) for o in pts)
        if not dominated:
            front.append(r)
    return sorted(front, key=lambda r: r["value"])


def write_tables(out: Path, rows: Sequence[dict[str, Any]], space: Space, desc: SolverDescription) -> dict[str, Path]:
    """trials.csv (one row per trial: parameters, scores, worker, duration) and pareto.csv."""
    pnames = [d.name for d in space.dims]
    tnames = sorted({k for r in rows for k in (r.get("times") or {})})
    head = (["number", "state", "role", "feasible", "mean_time_to_goal_s", "min_clearance_m",
             "solve_time_mean_ms", "solve_time_max_ms", "collisions", "missed_goals", "max_violation",
             "time_bound_fraction", "worker", "duration_s"]
            + [f"time_to_goal_s:{n}" for n in tnames] + pnames + ["error"])

    def line(r: dict[str, Any]) -> list[Any]:
        return ([r["number"], r["state"], r["role"], r["feasible"], r["value"], r["min_clearance_m"],
                 r["solve_time_mean_ms"], r["solve_time_max_ms"], r["collisions"], r["missed"],
                 r.get("max_violation"), r.get("time_bound_fraction"), r["worker"],
                 r["duration_s"]] + [(r.get("times") or {}).get(n) for n in tnames]
                + [r["params"].get(p) for p in pnames] + [r.get("error") or ""])

    paths = {"trials": out / "trials.csv", "pareto": out / "pareto.csv"}
    with paths["trials"].open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(head)
        w.writerows(line(r) for r in rows)
    with paths["pareto"].open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(head)
        w.writerows(line(r) for r in pareto_front(rows))
    return paths


def _tuning_key(block: str) -> str:
    """The tuning-file key of a weight block (examples/uav_nav.tuning.toml: Qx for qx)."""
    from ..variants import load_tuning

    try:
        keys = list(load_tuning())
    except OSError:
        keys = []
    return next((k for k in keys if k.lower() == block.lower()), block)


def write_best(out: Path, best: dict[str, Any], setup: Setup, desc: SolverDescription,
               space: Space) -> dict[str, Path]:
    """best.toml (weights in the tuning-file format, for ``codegen build --tuning``) and best.json."""
    def num(v: float) -> str:
        return repr(round(float(v), 6))

    times = ", ".join(f"{k} {v:.2f} s" if v is not None else f"{k} -" for k, v in best["times"].items())
    lines = [f"# Weights of trial {best['number']} of the study in {out.name}/ (python -m sim tune).",
             f"# Mean time to goal {best['value']:.3f} s ({times}); minimum clearance "
             f"{best['min_clearance_m']:.3f} m.",
             "#   python -m codegen build examples/uav_nav.py --tuning " + str(out / "best.toml")]
    if setup.settings or setup.groups:
        lines.append("# Run-time settings of the trial (no rebuild; solver.set_settings / set_group_settings):")
        for k, v in setup.settings.items():
            lines.append(f"#   {k} = {num(v)}")
        for fld, vals in (setup.groups or {}).items():
            lines.append(f"#   group {fld}: " + ", ".join(f"{g} {num(v)}" for g, v in vals.items()))
    for block, vals in setup.weights.items():
        lines.append(f"{_tuning_key(block)} = [" + ", ".join(num(v) for v in vals) + "]")
    p = {"best_toml": out / "best.toml", "best_json": out / "best.json"}
    p["best_toml"].write_text("\n".join(lines) + "\n")
    p["best_json"].write_text(json.dumps({"trial": best, "weights": setup.weights, "settings": setup.settings,
                                          "groups": setup.groups}, indent=2) + "\n")
    return p
