"""report.md of a tuning study: optimisation history, parameter importances, the Pareto front of
time to goal and minimum clearance, the best trial's paths against the defaults', and the held-out
scenarios flown with both (matplotlib, Agg backend)."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..scene import scenario_from_dict  # noqa: E402
from .outputs import pareto_front  # noqa: E402
from .space import SolverDescription, Space  # noqa: E402
from .trial import Battery, fly_trial, score  # noqa: E402
from .space import make_setup  # noqa: E402


def plot_history(rows: Sequence[dict[str, Any]], path: Path) -> Path:
    """Objective of every complete trial by trial number (infeasible ones as crosses), best so far."""
    fig, ax = plt.subplots(figsize=(7, 4))
    done = [r for r in rows if r["state"] == "COMPLETE" and r["value"] is not None]
    feas = [r for r in done if r["feasible"]]
    inf = [r for r in done if not r["feasible"]]
    ax.scatter([r["number"] for r in feas], [r["value"] for r in feas], s=18, color="tab:blue", label="feasible")
    ax.scatter([r["number"] for r in inf], [r["value"] for r in inf], s=22, marker="x", color="tab:red",
               label="infeasible (collision, clearance or goal missed)")
    best, xs, ys = None, [], []
    for r in sorted(done, key=lambda r: r["number"]):
        if r["feasible"] and (best is None or r["value"] < best):
            best = r["value"]
        if best is not None:
            xs.append(r["number"])
            ys.append(best)
    if xs:
        ax.step(xs, ys, where="post", color="k", lw=1.2, label="best feasible so far")
    ax.set_xlabel("trial number")
    ax.set_ylabel("mean time to goal [s]")
    ax.set_title("Optimisation history")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def importances(study: Any) -> dict[str, float] | None:
    """PED-ANOVA importances of the parameters over the complete trials (None with too few trials)."""
    import optuna

    try:
        ev = optuna.importance.PedAnovaImportanceEvaluator()
        return dict(optuna.importance.get_param_importances(study, evaluator=ev))
    except Exception:  # noqa: BLE001 - too few or too uniform trials: the report goes on without them
        return None


def plot_importances(imp: dict[str, float], path: Path, top: int = 15) -> Path:
    """Horizontal bars of the largest importances."""
    items = sorted(imp.items(), key=lambda kv: kv[1], reverse=True)[:top][::-1]
    fig, ax = plt.subplots(figsize=(7, 0.3 * len(items) + 1.2))
    ax.barh([k for k, _ in items], [v for _, v in items], color="tab:blue")
    ax.set_xlabel("importance for the mean time to goal (PED-ANOVA) [-]")
    ax.set_ylabel("parameter")
    ax.set_title("Parameter importances")
    ax.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_pareto(rows: Sequence[dict[str, Any]], path: Path, min_clearance: float,
                default: dict[str, Any] | None, best: dict[str, Any] | None) -> Path:
    """Feasible trials in (mean time to goal, minimum clearance), the non-dominated ones joined."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    feas = [r for r in rows if r.get("feasible") and r.get("value") is not None]
    inf = [r for r in rows if r["state"] == "COMPLETE" and not r.get("feasible") and r.get("value") is not None
           and r.get("min_clearance_m") is not None]
    ax.scatter([r["value"] for r in feas], [r["min_clearance_m"] for r in feas], s=16, color="tab:blue",
               alpha=0.6, label="feasible trials")
    ax.scatter([r["value"] for r in inf], [r["min_clearance_m"] for r in inf], s=16, marker="x",
               color="tab:red", alpha=0.5, label="infeasible trials")
    front = pareto_front(rows)
    if front:
        ax.plot([r["value"] for r in front], [r["min_clearance_m"] for r in front], "o-", color="k", ms=4,
                lw=1, label="Pareto front")
    if default is not None and default.get("value") is not None:
        ax.scatter([default["value"]], [default["min_clearance_m"]], s=70, marker="s", facecolor="none",
                   edgecolor="tab:green", lw=1.5, label="defaults", zorder=5)
    if best is not None:
        ax.scatter([best["value"]], [best["min_clearance_m"]], s=110, marker="*", color="tab:orange",
                   label="best (fastest feasible)", zorder=5)
    ax.axhline(min_clearance, color="tab:red", ls="--", lw=1, label=f"required clearance {min_clearance:.2f} m")
    ax.set_xlabel("mean time to goal [s]")
    ax.set_ylabel("minimum clearance [m]")
    ax.set_title("Time to goal against clearance")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_paths(battery: Battery, runs: dict[str, list[dict[str, Any]]], path: Path, title: str) -> Path:
    """One panel per scenario: the obstacles and the paths of each labelled set of runs."""
    from ..plots import draw_scene

    n = len(battery.scenarios)
    cols = min(n, 2)
    rws = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rws, cols, figsize=(6.2 * cols, 3.4 * rws), squeeze=False)
    colors = {"defaults": "tab:green", "best": "tab:orange"}
    for ax, data in zip(axes.flat, battery.scenarios):
        sc = scenario_from_dict(data)
        draw_scene(ax, sc.scene)
        ax.plot(*sc.start[:2], "ko", ms=5)
        ax.plot(*sc.goal[:2], "k*", ms=10)
        for label, rr in runs.items():
            for r in rr:
                if r["scenario"] != sc.name:
                    continue
                xy = np.asarray(r["path"])
                t = r.get("time_to_goal_s")
                extra = f"{t:.2f} s" if t is not None else "goal missed"
                ls = "-" if r.get("perception", "ideal") == "ideal" else ":"
                ax.plot(xy[:, 0], xy[:, 1], ls, color=colors.get(label, None), lw=1.4,
                        label=f"{label} ({r.get('perception', 'ideal')}): {extra}, "
                              f"clearance {r['min_clearance_m']:.3f} m")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title(sc.name, fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, loc="best")
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _f(v: Any, d: int = 2) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return "-" if not np.isfinite(v) else f"{v:.{d}f}"
    return str(v)


def verdict(sc: Any, min_clearance: float, max_violation: float) -> str:
    """"feasible", or "infeasible: " and what made it so."""
    if sc.feasible:
        return "feasible"
    why = []
    if sc.collisions:
        why.append(f"{sc.collisions} collisions")
    if sc.constraints[1] > 0:
        why.append(f"clearance {sc.min_clearance_m:.4f} m < {min_clearance:g} m")
    if sc.missed:
        why.append(f"{sc.missed} goals missed")
    if len(sc.constraints) > 3 and sc.constraints[3] > 0:
        why.append(f"violation {sc.max_violation:.3g} > {max_violation:g}")
    return "infeasible: " + ", ".join(why)


def _side_by_side(runs: dict[str, list[dict[str, Any]]]) -> str:
    head = ("| scenario | perception | defaults: time to goal [s] | best: time to goal [s] | "
            "defaults: min clearance [m] | best: min clearance [m] | defaults: collision | best: collision | "
            "defaults: mean solve [ms] | best: mean solve [ms] |")
    lines = [head, "|" + "---|" * 10]
    for d, b in zip(runs["defaults"], runs["best"]):
        lines.append(f"| {d['scenario']} | {d.get('perception', 'ideal')} | {_f(d['time_to_goal_s'])} | "
                     f"{_f(b['time_to_goal_s'])} | {_f(d['min_clearance_m'], 3)} | {_f(b['min_clearance_m'], 3)} | "
                     f"{_f(d['collision'])} | {_f(b['collision'])} | {_f(d['solve_time_mean_ms'])} | "
                     f"{_f(b['solve_time_mean_ms'])} |")
    return "\n".join(lines)


def write_report(out: Path, executor: Any, study: Any, rows: Sequence[dict[str, Any]], space: Space,
                 desc: SolverDescription, battery: Battery, holdout: Battery, best: dict[str, Any] | None,
                 default: dict[str, Any] | None, folder: str, sources: str | None,
                 tuning: dict[str, list[float]] | None, min_clearance: float,
                 workers: Sequence[str], max_violation: float = float("inf")) -> Path:
    """Fly the best and the default values again (paths kept, battery and held-out scenarios, on
    the executor of the study), draw the figures and write report.md; returns its path."""
    out = Path(out)
    figs: dict[str, Path] = {"history": plot_history(rows, out / "history.png")}
    imp = importances(study)
    if imp:
        figs["importances"] = plot_importances(imp, out / "importances.png")
    figs["pareto"] = plot_pareto(rows, out / "pareto.png", min_clearance, default, best)
    done = [r for r in rows if r["state"] == "COMPLETE"]
    feas = [r for r in done if r["feasible"]]
    lines = ["# Tuning study", "",
             f"Battery: {', '.join(battery.names)}; perception {', '.join(battery.perceptions)}"
             f"{'; escape supervisor on' if battery.escape else ''}"
             f"{'; global guide on' if battery.guide else ''}. "
             f"{len(rows)} trials in the study ({len(done)} complete, {len(feas)} feasible, "
             f"{sum(r['state'] == 'FAIL' for r in rows)} failed); {len(space.dims)} searched dimensions. "
             f"A trial is feasible when no run collides, every run reaches the goal, the minimum "
             f"clearance is at least {min_clearance:.2f} m and no constraint group's violation (metres, radians) exceeds "
             f"{max_violation:g} at any step; the objective is the mean time to goal.", ""]
    if workers:
        lines += [f"Workers of this run: {', '.join(workers)}.", ""]
    flown: dict[str, dict[str, list[dict[str, Any]]]] = {}
    if best is not None:
        setups = {"defaults": make_setup({**space.fixed, **space.defaults()}, desc),
                  "best": make_setup({**space.fixed, **best["params"]}, desc)}
        futs = {(part, label): executor.submit(fly_trial, setup, bat, folder, sources, tuning, True)
                for part, bat in (("battery", battery), ("holdout", holdout)) if bat.scenarios
                for label, setup in setups.items()}
        for (part, label), fut in futs.items():
            flown.setdefault(part, {})[label] = fut.result()["runs"]
    if best is not None and default is not None:
        d, b = default, best
        lines += ["## Best trial against the defaults", "",
                  "| | defaults (trial %d) | best (trial %d) |" % (d["number"], b["number"]), "|---|---|---|",
                  f"| mean time to goal [s] | {_f(d['value'])} | {_f(b['value'])} |",
                  f"| minimum clearance [m] | {_f(d['min_clearance_m'], 3)} | {_f(b['min_clearance_m'], 3)} |",
                  f"| feasible | {_f(d['feasible'])} | {_f(b['feasible'])} |",
                  f"| mean solve time [ms] | {_f(d['solve_time_mean_ms'])} | {_f(b['solve_time_mean_ms'])} |",
                  f"| max solve time [ms] | {_f(d['solve_time_max_ms'])} | {_f(b['solve_time_max_ms'])} |",
                  f"| largest per-group violation [m, rad] | {_f(d.get('max_violation'), 4)} | "
                  f"{_f(b.get('max_violation'), 4)} |",
                  f"| steps at the time bound (worst run) | {_f(d.get('time_bound_fraction'), 3)} | "
                  f"{_f(b.get('time_bound_fraction'), 3)} |", ""]
    elif best is None:
        lines += ["No feasible trial: no best values, no best.toml.", ""]
    if "battery" in flown:
        lines += ["### Battery, flown again with both", "", _side_by_side(flown["battery"]), ""]
        figs["paths"] = plot_paths(battery, flown["battery"], out / "paths.png", "Best trial against the defaults")
    if "holdout" in flown:
        hs = {k: score(v, min_clearance, max_violation) for k, v in flown["holdout"].items()}
        lines += ["## Held-out scenarios (not seen by the search)", "", _side_by_side(flown["holdout"]), "",
                  f"Held out, mean time to goal: defaults {hs['defaults'].objective:.2f} s "
                  f"({verdict(hs['defaults'], min_clearance, max_violation)}), best {hs['best'].objective:.2f} s "
                  f"({verdict(hs['best'], min_clearance, max_violation)}); largest per-group violation "
                  f"[m, rad]: defaults {hs['defaults'].max_violation:.4f}, best {hs['best'].max_violation:.4f}.", ""]
        figs["holdout_paths"] = plot_paths(holdout, flown["holdout"], out / "holdout_paths.png",
                                           "Held-out scenarios: best trial against the defaults")
    if best is not None:
        lines += ["## Best values", "", "| parameter | default | best | range |", "|---|---|---|---|"]
        for dm in space.dims:
            lines.append(f"| {dm.name} | {dm.default:.4g} | {best['params'].get(dm.name, float('nan')):.4g} | "
                         f"[{dm.low:.4g}, {dm.high:.4g}]{' log' if dm.log else ''} |")
        for k, v in sorted(space.fixed.items()):
            lines.append(f"| {k} | - | {v:.4g} (pinned) | - |")
        lines += ["", "Rebuild with them: `python -m codegen build examples/uav_nav.py --tuning "
                  f"{out / 'best.toml'}` (run-time settings, if any, are listed in best.toml and best.json).", ""]
    front = pareto_front(rows)
    if front:
        lines += ["## Pareto front (time to goal, minimum clearance)", "",
                  "| trial | mean time to goal [s] | minimum clearance [m] |", "|---|---|---|"]
        lines += [f"| {r['number']} | {_f(r['value'])} | {_f(r['min_clearance_m'], 3)} |" for r in front]
        lines += [""]
    if not imp:
        lines += ["Parameter importances: not computed (too few complete trials).", ""]
    else:
        lines += ["## Parameter importances (PED-ANOVA)", "", "| parameter | importance |", "|---|---|"]
        lines += [f"| {k} | {v:.3f} |" for k, v in sorted(imp.items(), key=lambda kv: -kv[1])[:15]]
        lines += [""]
    lines += ["## Figures", ""] + [f"![{k}]({p.name})" for k, p in figs.items()] + [""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path
