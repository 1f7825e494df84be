"""CSV log and figures of a run (matplotlib with the Agg backend)."""
from __future__ import annotations

import csv
from pathlib import Path
from typing import Sequence

try:
    import matplotlib
except ImportError as exc:  # an installed wheel without its [sim] extra
    raise ImportError("the simulator's figures need matplotlib: pip install 'mpc-codegen[sim]' "
                      "(or pip install matplotlib)") from exc

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle, Polygon  # noqa: E402

from .loop import LOG_COLUMNS, RunResult  # noqa: E402
from .model import U_MAX, U_MIN  # noqa: E402
from .scene import SAFETY_DISTANCE, UAV_RADIUS, Scene  # noqa: E402

TIME_BOUND_MS = 40.0


def write_csv(result: RunResult, path: str | Path) -> Path:
    """Write one row per control step with the columns of `LOG_COLUMNS`."""
    path = Path(path)
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=LOG_COLUMNS)
        w.writeheader()
        for row in result.log:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
    return path


def _rectangle(seg: np.ndarray, margin: float) -> np.ndarray:
    a, b = seg[:2], seg[2:]
    L = np.linalg.norm(b - a)
    t = (b - a) / L if L > 1e-9 else np.array([1.0, 0.0])
    n = np.array([-t[1], t[0]])
    m = 0.5 * (a + b)
    h = 0.5 * L + margin
    return np.array([m + h * t + margin * n, m - h * t + margin * n, m - h * t - margin * n, m + h * t - margin * n])


def draw_scene(ax: plt.Axes, scene: Scene, safety: float = SAFETY_DISTANCE) -> None:
    """Obstacles in grey with the safety margins the NMPC uses (dashed)."""
    for cx, cy, r in scene.circles:
        ax.add_patch(Circle((cx, cy), r, color="0.45", zorder=2))
        ax.add_patch(Circle((cx, cy), r + safety, fill=False, ls="--", color="tab:red", lw=1, zorder=2))
    for seg in scene.segments:
        ax.plot(seg[[0, 2]], seg[[1, 3]], color="0.2", lw=3, zorder=2)
        ax.add_patch(Polygon(_rectangle(seg, safety), closed=True, fill=False, ls="--", color="tab:red", lw=1))
    for poly in scene.polygons:
        ax.add_patch(Polygon(poly, closed=True, color="0.45", zorder=2))
        for k in range(len(poly)):
            seg = np.concatenate([poly[k], poly[(k + 1) % len(poly)]])
            ax.add_patch(Polygon(_rectangle(seg, safety), closed=True, fill=False, ls=":", color="tab:red", lw=0.7))


def snapshot_times(results: Sequence[RunResult], count: int = 4) -> np.ndarray:
    """Instants for the moving obstacles' snapshots: when each run came closest to a moving
    circle, then instants spread over the time the circles move (within the runs), `count` at most."""
    sc = results[0].scenario.scene
    t_end = max(float(r.path_t[-1]) for r in results)
    times: list[float] = []
    for r in results:
        c = sc.moving_clearance(r.path[:, :2], r.path_t)
        if np.isfinite(c).any():
            times.append(round(float(r.path_t[int(np.argmin(c))]), 1))
    t_move = min(max((float(m.path[-1, 0]) for m in sc.moving), default=0.0), t_end)
    for t in np.linspace(0.0, t_move, count + 1)[1:]:
        if len(set(times)) >= count:
            break
        if all(abs(t - u) > 0.3 for u in times):
            times.append(round(float(t), 1))
    return np.array(sorted(set(times))[:count])


def draw_moving(ax: plt.Axes, scene: Scene, results: Sequence[RunResult], colors: Sequence[str],
                safety: float = SAFETY_DISTANCE, count: int = 4) -> None:
    """The moving circles' centre paths over the runs (dotted, arrow at the end), and at a few
    instants each circle where it is then (filled, with its margin) and each run's UAV where it is
    then (a dot of the run's colour), labelled with the time."""
    if not scene.moving:
        return
    times = snapshot_times(results, count)
    t_end = max(float(r.path_t[-1]) for r in results)
    tt = np.linspace(0.0, t_end, 200)
    shades = plt.cm.Purples(np.linspace(0.45, 0.95, max(len(times), 1)))
    for m in scene.moving:
        c = m.position(tt)
        ax.plot(c[:, 0], c[:, 1], ls=":", color="tab:purple", lw=1.2, zorder=2)
        if len(c) > 1 and np.linalg.norm(c[-1] - c[-2]) > 1e-9:
            ax.annotate("", xy=tuple(c[-1]), xytext=tuple(c[-2]),
                        arrowprops=dict(arrowstyle="->", color="tab:purple", lw=1.2))
        for t, shade in zip(times, shades):
            p = m.position(t)
            ax.add_patch(Circle(tuple(p), m.radius, color=shade, alpha=0.55, zorder=2))
            ax.add_patch(Circle(tuple(p), m.radius + safety, fill=False, ls="--", color=shade, lw=0.8, zorder=2))
            ax.annotate(f"{t:.1f}s", tuple(p), fontsize=6, ha="center", va="center", zorder=4)
    for res, color in zip(results, colors):
        for t in times:
            if t > res.path_t[-1] + 1e-9:
                continue
            i = int(np.searchsorted(res.path_t, t))
            i = min(i, len(res.path) - 1)
            ax.plot(*res.path[i, :2], "o", ms=4, color=color, mec="k", mew=0.5, zorder=5)
            ax.annotate(f"{t:.1f}s", tuple(res.path[i, :2]), xytext=(3, 3), textcoords="offset points",
                        fontsize=6, color=color, zorder=5)


def draw_guide_paths(ax: plt.Axes, paths: Sequence[np.ndarray], color: str, label: str) -> None:
    """The global guide's paths of a run: the last plan dashed, the earlier ones (at most 10) dotted."""
    if not len(paths):
        return
    for p in paths[-11:-1]:
        ax.plot(p[:, 0], p[:, 1], ls=":", color=color, lw=0.8, alpha=0.5, zorder=3)
    last = paths[-1]
    ax.plot(last[:, 0], last[:, 1], ls="--", color=color, lw=1.2, marker=".", ms=4, zorder=3,
            label=f"{label}: guide's path" + (f" (last of {len(paths)} plans; dotted: earlier)" if len(paths) > 1 else ""))


def finish_path_axes(ax: plt.Axes, sc, results: Sequence[RunResult], title: str, y_span: float = 2.0,
                     fontsize: int = 8, title_size: float | None = None) -> None:
    """Start and goal marks, equal aspect, limits around every path (at least +-y_span in y),
    grid, legend and title of a top-view path plot."""
    ax.plot(*sc.start[:2], "ko", ms=6, label="start")
    ax.plot(*sc.goal[:2], "k*", ms=12, label="goal")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    allp = np.vstack([r.path[:, :2] for r in results] + [sc.start[None, :2], sc.goal[None, :2]])
    lo, hi = allp.min(0) - 1.0, allp.max(0) + 1.0
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(min(lo[1], -y_span), max(hi[1], y_span))
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=fontsize)
    ax.set_title(title, fontsize=title_size)


def plot_paths(results: Sequence[RunResult], path: str | Path, title: str | None = None) -> Path:
    """Top view: the scene, its safety margins and the path of each run (same scenario)."""
    sc = results[0].scenario
    fig, ax = plt.subplots(figsize=(7, 5))
    draw_scene(ax, sc.scene)
    for res in results:
        for obs in res.obstacles_seen:
            for cx, cy, r in obs.circles:
                ax.add_patch(Circle((cx, cy), r, fill=False, color="tab:green", lw=0.4, alpha=0.4))
            for s in obs.segments:
                ax.plot(s[[0, 2]], s[[1, 3]], color="tab:green", lw=0.6, alpha=0.35)
    colors = []
    for res in results:
        label = f"{res.summary['controller']}"
        line, = ax.plot(res.path[:, 0], res.path[:, 1], lw=1.8, label=label, zorder=3)
        colors.append(line.get_color())
        draw_guide_paths(ax, res.guide_paths, line.get_color(), label)
        ax.add_patch(Circle(tuple(res.path[-1, :2]), UAV_RADIUS, fill=False, color=line.get_color(), lw=0.8))
    draw_moving(ax, sc.scene, results, colors)
    default = f"{sc.name}: path (dashed: safety margin {SAFETY_DISTANCE} m)"
    if sc.scene.moving:
        default = (f"{sc.name}: paths; moving obstacles (dotted) and the UAVs at the same instants\n"
                   f"(dashed: safety margin {SAFETY_DISTANCE} m)")
    finish_path_axes(ax, sc, results, title or default, y_span=2.0, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def log_floor(values: Sequence[np.ndarray]) -> float:
    """Where zeros are drawn on a log axis: a decade below the smallest positive value (1e-12 without one)."""
    pos = np.concatenate([np.asarray(v, float)[np.asarray(v, float) > 0] for v in values] + [np.empty(0)])
    return float(10.0 ** (np.floor(np.log10(pos.min())) - 1)) if pos.size else 1e-12


def _time_plot(results: Sequence[RunResult], column: str, ylabel: str, path: str | Path, title: str,
               log: bool = False, lines: Sequence[tuple[float, str]] = ()) -> Path:
    """One curve per run over time; reference lines and (on a log axis) the zero floor in the legend."""
    fig, ax = plt.subplots(figsize=(7, 3.2))
    floor = log_floor([res.column(column) for res in results]) if log else 0.0
    zeros = False
    for res in results:
        t = res.column("t")
        y = res.column(column)
        if log:  # a zero cannot be drawn on a log axis: shown at the floor, marked as such
            zeros = zeros or bool(np.any(y == 0))
            y = np.where(y == 0, floor, y)
        ax.plot(t, y, lw=1.2, label=res.summary["controller"])
    styles = ("--", "-.", ":")
    for k, (value, label) in enumerate(lines):
        ax.axhline(value, ls=styles[k % len(styles)], color="k", lw=0.8, label=label)
    if zeros:
        ax.axhline(floor, ls=":", color="0.5", lw=0.8, label=f"0 (drawn at the floor {floor:.0e})")
    if log:
        ax.set_yscale("log")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    if len(results) > 1 or lines or zeros:
        ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def plot_inputs(result: RunResult, path: str | Path) -> Path:
    """Thrust, and each angle reference with its angle state, over time."""
    t = result.column("t")
    fig, axs = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
    axs[0].step(t, result.column("T"), where="pre", label="T")
    axs[0].axhline(9.81, ls=":", color="k", lw=0.8)
    axs[0].set_ylabel("T [m/s^2]")
    for ax, ref, state, i in ((axs[1], "phi_ref", "phi", 1), (axs[2], "theta_ref", "theta", 2)):
        ax.step(t, result.column(ref), where="pre", label=ref)
        ax.plot(t, result.column(state), label=state)
        ax.axhline(U_MIN[i], ls="--", color="k", lw=0.6)
        ax.axhline(U_MAX[i], ls="--", color="k", lw=0.6)
        ax.set_ylabel(f"{state} [rad]")
        ax.legend(fontsize=8, loc="upper right")
    axs[0].legend(fontsize=8, loc="upper right")
    axs[2].set_xlabel("t [s]")
    axs[0].set_title(f"{result.scenario.name} / {result.summary['controller']}: inputs and angles")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def write_run_outputs(result: RunResult, out_dir: str | Path) -> dict[str, Path]:
    """CSV log and the figures of one run into out_dir; returns the files by kind."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = {"log": write_csv(result, out / "log.csv")}
    files.update(figures([result], out))
    files["inputs"] = plot_inputs(result, out / "inputs.png")
    return files


def figures(results: Sequence[RunResult], out: Path, prefix: str = "") -> dict[str, Path]:
    """Path, clearance, solver time, fixed-point residual and infeasibility figures."""
    name = results[0].scenario.name
    return {
        "path": plot_paths(results, out / f"{prefix}path.png"),
        "clearance": _time_plot(results, "clearance", "clearance [m]", out / f"{prefix}clearance.png",
                                f"{name}: distance from the UAV centre to the nearest obstacle",
                                lines=[(SAFETY_DISTANCE, f"safety distance {SAFETY_DISTANCE} m"),
                                       (UAV_RADIUS, f"UAV radius {UAV_RADIUS} m")]),
        "solver_time": _time_plot(results, "solve_time_ms", "solve time [ms]", out / f"{prefix}solver_time.png",
                                  f"{name}: solver time", lines=[(TIME_BOUND_MS, f"time bound {TIME_BOUND_MS:g} ms")]),
        "fpr": _time_plot(results, "fpr", "FPR ||z - T(z)|| [input units]", out / f"{prefix}fpr.png",
                          f"{name}: fixed-point residual of the last inner problem", log=True,
                          lines=[(1e-4, "tolerance 1e-4")]),
        "infeasibility": _time_plot(results, "f2_norm", "||G|| [m², m⁴, rad]", out / f"{prefix}infeasibility.png",
                                    f"{name}: constraint violation ||G||", log=True,
                                    lines=[(1e-3, "tolerance 1e-3")]),
    }
