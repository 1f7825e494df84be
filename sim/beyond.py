"""The study of the features beyond the paper: one report section per item, each against the paper.

    python -m sim beyond --out generated/report/beyond [--perception ideal|lidar] [--workers 2]

The reference ("paper") is the flagship as the paper formulates it: the fixed-weight build
(77 parameters), rectangle walls, the pure quadratic penalty with one schedule (q = 1e3 x 4^k),
no safety guard, no escape. Every other configuration changes one thing:

1. runtime weights (tunable build): default weights against the fixed build, and a weight sweep;
2. per-group penalty schedules (obstacles / rate);
3. capsule walls instead of rectangles, on every shipped scenario;
4. the augmented Lagrangian outer loop instead of the pure penalty;
5. the safety guard, with the normal settings and with starved solves;
6. stall detection and escape, on the wall across the path (and the paper's scenarios).
"""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from codegen.abi import Status

from .report import PAPER_SCENARIOS, _fmt
from .study import RunSpec, max_path_deviation, run_specs
from .sweep import grid_points, parse_axis, default_weights
from .variants import ensure_variant

SHIPPED = ("cylinder", "two_walls", "opening", "cluttered", "wall_across")

#: the per-group schedule of item 2: the obstacle penalty grows 8x per outer iteration (the paper: 4x
#: for all), the rate limits' only 2x; both start at the paper's 1e3 and need ||G_g|| <= 1e-3
GROUP_SCHEDULE = {"penalty_scale": {"obstacles": 1.0, "rate": 1.0},
                  "factor": {"obstacles": 8.0, "rate": 2.0},
                  "tolerance": {"obstacles": 1e-3, "rate": 1e-3}}
#: the alternative of item 2: obstacles also start 4x higher (q0 = 4e3)
GROUP_SCHEDULE_HIGH = {"penalty_scale": {"obstacles": 4.0, "rate": 1.0},
                       "factor": {"obstacles": 8.0, "rate": 2.0},
                       "tolerance": {"obstacles": 1e-3, "rate": 1e-3}}
#: item 5: solves starved of iterations
STARVED = (3, 10)
#: item 1: the report's sweep (position weights of x, y together; the angle-rate weights together)
SWEEP_AXES = ("qx.0:2=1,2,4", "qdu.1:3=10,20,40")

BASE_COLUMNS = [
    ("reached", "reached", 0), ("time_to_goal_s", "time to goal [s]", 2),
    ("min_clearance_m", "min clear. [m]", 3), ("collision", "collision", 0),
    ("solve_time_mean_ms", "solve mean [ms]", 2), ("solve_time_p95_ms", "p95 [ms]", 2),
    ("solve_time_max_ms", "max [ms]", 2), ("inner_iterations_mean", "inner it. mean", 1),
    ("converged_fraction", "converged", 2),
]
EXTRA = {
    2: [("max_g_obstacles", "max ‖G_obs‖", 4), ("max_g_rate", "max ‖G_rate‖", 4), ("penalty_mean", "mean q", 0)],
    4: [("max_f2_norm", "max ‖G‖", 4)],
    5: [("fallbacks", "fallbacks", 0), ("guard_previous_plan", "prev. plan", 0), ("guard_fallback", "braking", 0)],
    6: [("stalled", "stalled", 0), ("stall_events", "stalls detected", 0), ("escape_events", "escapes", 0),
        ("escape_time_s", "escaping [s]", 2)],
}


def table(rows: Sequence[dict[str, Any]], columns: Sequence[tuple[str, str, int]],
          lead: Sequence[tuple[str, str]] = (("scenario", "scenario"), ("config", "configuration"))) -> str:
    """Markdown table: lead columns, then `columns` of each row."""
    head = [h for _, h in lead] + [h for _, h, _ in columns]
    out = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    for r in rows:
        cells = [str(r.get(k, "")) for k, _ in lead] + [_fmt(r.get(k), d) for k, _, d in columns]
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def versus_paper(rows: Sequence[dict[str, Any]], group: Sequence[str] = ("scenario",)) -> str:
    """Markdown table: each configuration against the paper row of the same group (scenario, ...).

    Per configuration: goals reached (its own and the paper's), mean change of the time to goal
    over the scenarios both reached, mean change of the min clearance, inner iterations and mean
    solve time relative to the paper's, mean converged fraction (its own and the paper's).
    """
    refs = {tuple(r[g] for g in group): r for r in rows if str(r["config"]).startswith("paper")}
    agg: dict[str, dict[str, list]] = {}
    for r in rows:
        ref = refs.get(tuple(r[g] for g in group))
        if ref is None or r is ref:
            continue
        a = agg.setdefault(r["config"], {k: [] for k in ("reach", "reach_p", "dt", "dc", "it", "st", "cv", "cv_p")})
        a["reach"].append(bool(r["reached"]))
        a["reach_p"].append(bool(ref["reached"]))
        if r["reached"] and ref["reached"]:
            a["dt"].append(r["time_to_goal_s"] - ref["time_to_goal_s"])
        if r.get("min_clearance_m") is not None and ref.get("min_clearance_m") is not None:
            a["dc"].append(r["min_clearance_m"] - ref["min_clearance_m"])
        if ref["inner_iterations_mean"]:
            a["it"].append(r["inner_iterations_mean"] / ref["inner_iterations_mean"])
        if ref.get("solve_time_mean_ms"):
            a["st"].append(r["solve_time_mean_ms"] / ref["solve_time_mean_ms"])
        a["cv"].append(r["converged_fraction"])
        a["cv_p"].append(ref["converged_fraction"])
    if not agg:
        return ""

    def m(v: list, d: int, sign: bool = False) -> str:
        if not v:
            return "-"
        x = float(np.mean(v))
        return f"{x:+.{d}f}" if sign else f"{x:.{d}f}"

    out = ["| configuration | reached (paper) | Δ time to goal [s] | Δ min clearance [m] | inner it. / paper "
           "| solve mean / paper | converged (paper) |", "|---|---|---|---|---|---|---|"]
    for cfg, a in agg.items():
        out.append(f"| {cfg} | {sum(a['reach'])}/{len(a['reach'])} ({sum(a['reach_p'])}/{len(a['reach_p'])}) "
                   f"| {m(a['dt'], 2, True)} | {m(a['dc'], 3, True)} | {m(a['it'], 2)} | {m(a['st'], 2)} "
                   f"| {m(a['cv'], 2)} ({m(a['cv_p'], 2)}) |")
    return "Against the paper's formulation (means over the rows above):\n\n" + "\n".join(out)


def _row(item: dict[str, Any]) -> dict[str, Any]:
    spec, s = item["spec"], item["summary"]
    r = dict(s)
    r["scenario"] = spec["scenario"] + ("" if spec["perception"] == "ideal" else f" ({spec['perception']})")
    r["config"] = spec["label"]
    return r


def _plot_paths(results: Sequence[Any], labels: Sequence[str], path: Path, title: str,
                capsule: bool = False, plans: Sequence[np.ndarray] = (), events: Sequence[dict] = ()) -> Path:
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    from .plots import draw_scene, finish_path_axes
    from .scene import SAFETY_DISTANCE, UAV_RADIUS

    sc = results[0].scenario
    fig, ax = plt.subplots(figsize=(7, 5))
    draw_scene(ax, sc.scene)
    if capsule:
        for seg in sc.scene.all_segments():
            a, b = seg[:2], seg[2:]
            d = b - a
            L = max(np.linalg.norm(d), 1e-9)
            n = np.array([-d[1], d[0]]) / L
            ang = np.arctan2(d[1], d[0])
            th1 = np.linspace(ang + np.pi / 2, ang + 3 * np.pi / 2, 30)
            th2 = np.linspace(ang - np.pi / 2, ang + np.pi / 2, 30)
            pts = np.vstack([a + SAFETY_DISTANCE * n, a[None, :] + SAFETY_DISTANCE * np.column_stack([np.cos(th1), np.sin(th1)]),
                             b - SAFETY_DISTANCE * n, b[None, :] + SAFETY_DISTANCE * np.column_stack([np.cos(th2), np.sin(th2)]),
                             a + SAFETY_DISTANCE * n])
            ax.plot(pts[:, 0], pts[:, 1], ls=":", color="tab:purple", lw=1)
    for pl in plans:
        ax.plot(pl[:, 0], pl[:, 1], ls="--", color="tab:orange", lw=0.8, alpha=0.6)
    for res, lab in zip(results, labels):
        line, = ax.plot(res.path[:, 0], res.path[:, 1], lw=1.8, label=lab, zorder=3)
        ax.add_patch(Circle(tuple(res.path[-1, :2]), UAV_RADIUS, fill=False, color=line.get_color(), lw=0.8))
    for e in events:
        mark = {"stall": ("rx", "stall"), "escape_end": ("g^", "escape ends")}.get(e["kind"])
        if mark:
            ax.plot(*e["position"], mark[0], ms=9, label=mark[1], zorder=4)
        if e["kind"] == "escape_start" and "waypoint" in e:
            ax.plot(*e["waypoint"], "o", color="tab:orange", ms=6, label="first set-point", zorder=4)
    finish_path_axes(ax, sc, results, title, y_span=2.2, fontsize=7, title_size=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _plot_distance(results: Sequence[Any], labels: Sequence[str], path: Path, title: str,
                   events: Sequence[dict] = ()) -> Path:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3))
    for res, lab in zip(results, labels):
        ax.plot(res.column("t"), res.column("dist_goal"), label=lab)
    seen: set[str] = set()
    for e in events:  # event lines are named in the legend (text beside them would overlap)
        if e["kind"] in ("stall", "escape_end"):
            label = {"stall": "stall", "escape_end": "escape ends"}[e["kind"]]
            ax.axvline(e["t"], ls="--", color="tab:red" if e["kind"] == "stall" else "tab:green", lw=0.8,
                       label=None if label in seen else label)
            seen.add(label)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("distance to goal [m]")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _specs(items: Sequence[int], perception: str, paper: Sequence[str], shipped: Sequence[str],
           sweep_axes: Sequence[str]) -> list[RunSpec]:
    P = perception
    PAPER_SCENARIOS, SHIPPED = tuple(paper), tuple(shipped)  # noqa: N806
    specs: list[RunSpec] = []
    if 1 in items:
        for sc in PAPER_SCENARIOS:
            specs.append(RunSpec("paper", "paper", sc, P, keep=True, tags={"item": 1, "eq": sc}))
            specs.append(RunSpec("tunable, default weights", "tune_paper", sc, P, keep=True,
                                 tags={"item": 1, "eq": sc}))
        axes = [parse_axis(a) for a in sweep_axes]
        for i, (vals, w) in enumerate(grid_points(axes, default_weights())):
            for sc in PAPER_SCENARIOS:
                specs.append(RunSpec("sweep", "tune_paper", sc, P, weights=w,
                                     tags={"item": 1, "point": i, "vals": vals}))
    if 2 in items:
        for sc in PAPER_SCENARIOS + ("cluttered",):
            specs.append(RunSpec("paper (one schedule)", "paper", sc, P, tags={"item": 2}))
            specs.append(RunSpec("per-group: obstacles x8, rate x2", "paper", sc, P, groups=GROUP_SCHEDULE,
                                 tags={"item": 2}))
            specs.append(RunSpec("per-group, obstacles start 4x", "paper", sc, P, groups=GROUP_SCHEDULE_HIGH,
                                 tags={"item": 2}))
    if 3 in items:
        for sc in SHIPPED:
            specs.append(RunSpec("paper (rectangle)", "paper", sc, P, keep=True, tags={"item": 3}))
            specs.append(RunSpec("capsule", "capsule", sc, P, keep=True, tags={"item": 3}))
    if 4 in items:
        for sc in PAPER_SCENARIOS + ("cluttered",):
            specs.append(RunSpec("paper (penalty)", "paper", sc, P, tags={"item": 4}))
            specs.append(RunSpec("ALM, y shifted", "alm", sc, P, multipliers="shift", tags={"item": 4}))
            specs.append(RunSpec("ALM, y from 0", "alm", sc, P, multipliers="zero", tags={"item": 4}))
    if 5 in items:
        for sc in PAPER_SCENARIOS + ("cluttered",):
            specs.append(RunSpec("paper", "paper", sc, P, tags={"item": 5, "budget": "normal"}))
            specs.append(RunSpec("guard", "guard", sc, P, tags={"item": 5, "budget": "normal"}))
            for mi in STARVED:
                st = {"max_inner_iterations": mi}
                specs.append(RunSpec(f"paper, {mi} inner it.", "paper", sc, P, settings=st,
                                     tags={"item": 5, "budget": mi}))
                specs.append(RunSpec(f"guard, {mi} inner it.", "guard", sc, P, settings=st,
                                     tags={"item": 5, "budget": mi}))
    if 6 in items:
        for perc in dict.fromkeys([P, "lidar"]):
            specs.append(RunSpec("paper (no escape)", "paper", "wall_across", perc, keep=True, tags={"item": 6}))
            specs.append(RunSpec("escape", "paper", "wall_across", perc, escape=True, keep=True, tags={"item": 6}))
        for sc in PAPER_SCENARIOS:
            specs.append(RunSpec("paper (no escape)", "paper", sc, P, tags={"item": 6}))
            specs.append(RunSpec("escape", "paper", sc, P, escape=True, tags={"item": 6}))
    return specs


def _section_1(its: list[dict[str, Any]], paper: Sequence[str], sweep_axes: Sequence[str],
                generated_dir: str | Path | None) -> list[str]:
    """Item 1: the tunable build against the fixed one, and the weight sweep."""
    cols = BASE_COLUMNS
    eq = [i for i in its if "eq" in i["spec"]["tags"]]
    sw = [i for i in its if "point" in i["spec"]["tags"]]
    rows = []
    for sc in paper:
        pair = [i for i in eq if i["spec"]["tags"]["eq"] == sc]
        dev = max_path_deviation(pair[0]["result"], pair[1]["result"])
        for i in pair:
            r = _row(i)
            r["dev"] = f"{dev:.1e}" if np.isfinite(dev) else "different length"
            rows.append(r)
    man_p = json.loads((ensure_variant("paper", generated_dir) / "manifest.json").read_text())
    man_t = json.loads((ensure_variant("tune_paper", generated_dir) / "manifest.json").read_text())
    wblocks = ", ".join(f"`{b['name']}` ({b['size']}, default {b['default']})" for b in man_t["parameters"]
                        if b.get("kind") == "weight")
    keys = [parse_axis(a).key for a in sweep_axes]
    srows = []
    for i in sw:
        r = _row(i)
        for k, v in i["spec"]["tags"]["vals"].items():
            r[k] = _fmt(v, 0)
        w = i["spec"]["weights"]
        r["config"] = "paper's weights" if w == default_weights() else ""
        srows.append(r)
    srows.sort(key=lambda r: (r["scenario"], *(float(r[k]) for k in keys)))
    return [
        "## 1. Tuning without rebuilding", "",
        f"The default flagship build keeps the paper's layout (np = {man_p['np']}); the tunable build "
        f"(`make_problem(tunable=True)`, np = {man_t['np']}) appends the weight blocks {wblocks}. "
        "A sweep changes only numbers in the parameter vector: `python -m sim sweep --grid 'qx.2=20,40,80' "
        "--grid 'qdu.1=10,20'` (two worker processes, one tunable build).", "",
        "**Default weights against the fixed build** (max |Δx| = largest difference of the true state over "
        "every RK4 substep of the two runs):", "",
        table(rows, cols + [("dev", "max |Δx| vs fixed", 0)]), "",
        f"**Sweep** over {' and '.join(keys)} (qx.0:2: position weights of x and y, paper 2; qdu.1:3: rate "
        "weights of phi_ref and theta_ref, paper 20), tunable build:", "",
        table(srows, cols, lead=(("scenario", "scenario"), *((k, k) for k in keys), ("config", ""))), "",
    ]


def _section_2(its: list[dict[str, Any]]) -> list[str]:
    """Item 2: per-group penalty schedules."""
    cols = BASE_COLUMNS
    rows = [_row(i) for i in its]
    g, gh = GROUP_SCHEDULE, GROUP_SCHEDULE_HIGH
    return [
        "## 2. Per-constraint-group penalty schedules", "",
        "Paper: one penalty for all of G, q = 1e3, x4 per outer iteration (at most 4), stop at ||G|| <= 1e-3. "
        f"Per-group (`solver.set_group_settings`): obstacles start at 1e3 x {g['penalty_scale']['obstacles']:g} "
        f"and grow x{g['factor']['obstacles']:g}, rate limits start at 1e3 x {g['penalty_scale']['rate']:g} and "
        f"grow x{g['factor']['rate']:g}; a group's penalty grows only while its ||G_g|| exceeds "
        f"{g['tolerance']['obstacles']:g}. The third configuration also starts the obstacles 4x higher "
        f"(q0 = {1e3 * gh['penalty_scale']['obstacles']:g}). max ‖G_obs‖, max ‖G_rate‖: largest per-group "
        "norm the solver reported over the run; mean q: the largest group penalty reached, averaged over the steps.", "",
        table(rows, cols + EXTRA[2]), "", versus_paper(rows), "",
    ]


def _section_3(its: list[dict[str, Any]], shipped: Sequence[str], out: Path) -> list[str]:
    """Item 3: capsule walls, with a figure per shipped scenario."""
    cols = BASE_COLUMNS
    rows = [_row(i) for i in its]
    figs = []
    for sc in shipped:
        pair = [i for i in its if i["spec"]["scenario"] == sc]
        f = _plot_paths([i["result"] for i in pair], [i["spec"]["label"] for i in pair],
                        out / f"shape_{sc}.png",
                        f"{sc}: rectangle (red dashed) and capsule (purple dotted) envelopes", capsule=True)
        figs.append(f"![{sc}]({f.name})")
    return [
        "## 3. Capsule walls", "",
        "Paper: each wall segment grown into a rectangle with margin d_s (product of four line terms). "
        "Capsule: `[d_s^2 - dist(p, segment)^2]+`, smooth, no corners beyond the ends. Every shipped scenario:", "",
        table(rows, cols + EXTRA[6][:1]), "", versus_paper(rows), "", *figs, "",
    ]


def _section_4(its: list[dict[str, Any]]) -> list[str]:
    """Item 4: the augmented Lagrangian outer loop."""
    cols = BASE_COLUMNS
    rows = [_row(i) for i in its]
    return [
        "## 4. Augmented Lagrangian outer loop", "",
        "Paper: pure penalty. ALM (`make_problem(outer_method=\"alm\")`): psi = J + sum q [G + y/(2q)]+^2 "
        "with y updated after each outer iteration, same penalty schedule. Multipliers in closed loop: "
        "\"y shifted\" warm-starts each solve with the last multipliers shifted one stage (like the inputs); "
        "\"y from 0\" starts every solve at y = 0.", "",
        table(rows, cols + EXTRA[4] + EXTRA[6][:1]), "", versus_paper(rows), "",
    ]


def _section_5(its: list[dict[str, Any]]) -> list[str]:
    """Item 5: the safety guard, normal and starved budgets."""
    cols = BASE_COLUMNS
    rows = [_row(i) for i in its]
    for r, i in zip(rows, its):
        b = i["spec"]["tags"]["budget"]
        r["budget"] = "normal (500)" if b == "normal" else str(b)
    rank = {"normal (500)": 0, **{str(b): k + 1 for k, b in enumerate(sorted(STARVED, reverse=True))}}
    rows.sort(key=lambda r: rank[r["budget"]])  # stable: scenarios keep their order
    return [
        "## 5. Safety guard", "",
        "Guard build (`safety_guard=True`): when a solve did not converge and the largest obstacle entry of G "
        "exceeds 1e-2, the runtime compares it with the previous plan shifted and the braking input on every "
        f"stage and returns the least violating of the three (`{Status.GUARD_PREVIOUS_PLAN.wire}`, "
        f"`{Status.GUARD_FALLBACK.wire}`, or the "
        "solver's plan when neither is better). Fallbacks: steps "
        "with either status. The starved rows limit each inner PANOC problem to 3 or 10 iterations (of 500).", "",
        table(rows, cols + EXTRA[5], lead=(("scenario", "scenario"), ("budget", "inner it."), ("config", "configuration"))), "",
        versus_paper(rows, ("scenario", "budget")), "",
    ]


def _section_6(its: list[dict[str, Any]], perception: str, out: Path) -> list[str]:
    """Item 6: stall detection and escape, with path and distance figures."""
    cols = BASE_COLUMNS
    rows = [_row(i) for i in its]
    figs = []
    for perc in dict.fromkeys([perception, "lidar"]):
        pair = [i for i in its if i["spec"]["scenario"] == "wall_across" and i["spec"]["perception"] == perc]
        esc = [i for i in pair if i["spec"]["escape"]][0]
        ev = esc["summary"]["events"]
        plans = [np.array(p) for p in esc["summary"].get("escape_paths", [])]
        f1 = _plot_paths([i["result"] for i in pair], [i["spec"]["label"] for i in pair],
                         out / f"wall_across_{perc}_path.png",
                         f"wall_across ({perc}): the NMPC stalls; the escape (dashed: A* plans) goes round",
                         plans=plans[:1] + plans[-1:], events=ev)
        f2 = _plot_distance([i["result"] for i in pair], [i["spec"]["label"] for i in pair],
                            out / f"wall_across_{perc}_distance.png",
                            f"wall_across ({perc}): distance to the goal", events=ev)
        figs += [f"![wall_across {perc} path]({f1.name})", "", f"![wall_across {perc} distance]({f2.name})", ""]
    return [
        "## 6. Stall detection and escape", "",
        "`scenarios/wall_across.json`: start (0, 0, 1), goal (6, 0, 1), a wall from (3, -1.2) to (3, 1.2) "
        "square across the path. Supervisor (`sim/supervisor.py`): a stall is no 0.05 m of progress towards the "
        "goal in 2 s while farther than 0.3 m from it; it then plans with A* (0.1 m grid) over the obstacles "
        "seen so far, blocked within 0.4 m and costlier within 0.7 m, and gives the NMPC an intermediate "
        "set-point (the farthest path point in line of sight, at most 2.5 m along the path, re-planned every "
        "0.5 s) until the goal itself is in line of sight. The loop ends a run as stalled after 5 s without "
        "progress (towards the goal, or the current set-point while escaping).", "",
        table(rows, cols + EXTRA[6] + EXTRA[5][:1]), "", versus_paper(rows), "", *figs,
    ]


def run_beyond(out_dir: str | Path = "generated/report/beyond", perception: str = "ideal",
               workers: int | None = None, items: Sequence[int] = (1, 2, 3, 4, 5, 6),
               generated_dir: str | Path | None = None, paper_scenarios: Sequence[str] = PAPER_SCENARIOS,
               shipped: Sequence[str] = SHIPPED, sweep_axes: Sequence[str] = SWEEP_AXES) -> Path:
    """Run the study and write out_dir/report.md (with figures and summary.json); returns the report.

    paper_scenarios, shipped, sweep_axes: the scenario sets and the sweep of item 1 (smaller ones
    make a quick check of the runner).
    """
    PAPER_SCENARIOS, SHIPPED, SWEEP_AXES = tuple(paper_scenarios), tuple(shipped), tuple(sweep_axes)  # noqa: N806
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    specs = _specs(items, perception, PAPER_SCENARIOS, SHIPPED, SWEEP_AXES)
    results = run_specs(specs, workers=workers, generated_dir=generated_dir)
    elapsed = time.perf_counter() - t0
    by_item: dict[int, list[dict[str, Any]]] = {}
    for it in results:
        by_item.setdefault(it["spec"]["tags"]["item"], []).append(it)
    sec: list[str] = [
        "# Beyond the paper: closed-loop study", "",
        "Each section sets one feature side by side with the paper's formulation (\"paper\": the fixed-weight "
        "flagship with 77 parameters, rectangle walls, pure quadratic penalty q = 1e3 x 4^k with one schedule, "
        "no safety guard, no escape). "
        f"Perception: {perception} (item 6 also LiDAR); closed loop at 20 Hz, RK4 plant, seed 0. "
        "Time to goal: first time within 0.1 m of the goal; min clearance: UAV centre to the nearest real obstacle "
        "surface over every RK4 substep (safety distance 0.4 m, UAV radius 0.3 m, collision below 0.3 m). "
        f"{Status.CONVERGED.wire}: fraction of steps whose solve ended `{Status.CONVERGED.wire}`. "
        "Solver times are wall-clock on this machine "
        "with two runs in parallel (one per core) and other work on the machine, so they are noisier than the "
        "iteration counts; a 40 ms bound applies to every solve.", "",
        f"Study: {len(specs)} closed-loop runs in {elapsed:.0f} s on {workers or 2} worker processes.", "",
    ]
    if 1 in by_item:
        sec += _section_1(by_item[1], PAPER_SCENARIOS, SWEEP_AXES, generated_dir)
    if 2 in by_item:
        sec += _section_2(by_item[2])
    if 3 in by_item:
        sec += _section_3(by_item[3], SHIPPED, out)
    if 4 in by_item:
        sec += _section_4(by_item[4])
    if 5 in by_item:
        sec += _section_5(by_item[5])
    if 6 in by_item:
        sec += _section_6(by_item[6], perception, out)
    path = out / "report.md"
    path.write_text("\n".join(sec) + "\n")
    summ = [{"spec": {k: v for k, v in i["spec"].items() if k != "keep"}, "summary": i["summary"]} for i in results]
    (out / "summary.json").write_text(json.dumps(summ, indent=2, default=str) + "\n")
    return path
