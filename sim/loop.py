"""The closed navigation loop at 20 Hz: perception, controller, plant, metrics and log."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from codegen.abi import Status

from .controllers import ApfController, ControlOutput, NmpcController
from .lidar import LidarConfig
from .model import NOMINAL, NX, TS, U_HOVER, ModelParams, NoiseModel, Plant
from .perception import IdealPerception, LidarPerception, Obstacles
from .scene import UAV_RADIUS, Scenario
from .progress import ProgressBar

CONTROLLERS = ("nmpc", "nmpc-static", "apf-baseline", "apf-enhanced", "nmpc+guide")
#: the controllers of the paper's comparison
PAPER_CONTROLLERS = ("nmpc", "apf-baseline", "apf-enhanced")
PERCEPTIONS = ("ideal", "lidar")


@dataclass
class RunConfig:
    """Options of one closed-loop run.

    Attributes:
        controller: "nmpc", "nmpc-static", "apf-baseline", "apf-enhanced" or "nmpc+guide" (the
            NMPC with the global guide, as `guide`). On a scenario with
            moving circles, "nmpc" flies the moving-obstacle build (`uav_nav_moving`) with the
            circles' velocities (LiDAR: tracked from scan to scan), "nmpc-static" the flagship
            build with every scan taken as a still world; without moving circles both are the
            flagship NMPC. The potential fields always see a still world.
        perception: "ideal" (true obstacles) or "lidar" (what the extractor finds in scans).
        plant: model coefficients of the simulated UAV (differ from NOMINAL for mismatch).
        noise: state-estimate noise.
        lidar: scanner settings (lidar perception only).
        substeps: RK4 substeps per 0.05 s control period.
        seed: seed of the estimate noise and of the LiDAR noise.
        goal_tolerance: the goal is reached when the UAV centre is this close (m, 3D).
        stall_time_s, stall_progress_m: the run ends as stalled when the distance to the goal has
            not improved by stall_progress_m during stall_time_s. With a controller that tracks an
            intermediate set-point (attribute ``target``, e.g. the escape supervisor), progress is
            measured towards that set-point and the clock restarts when it changes.
        max_time_s: overrides the scenario's time limit when set.
        generated_dir: where the solvers are generated (default: the repo's generated/).
        server: address of a running solver server (udp://HOST:PORT or tcp://HOST:PORT) to use
            instead of the in-process solver.
        progress: draw a progress bar on stderr.
        escape: wrap the NMPC in the stall-detection and escape supervisor (`sim.supervisor`).
        guide: guide the NMPC along a shortest path over the map of what has been seen
            (`sim.guide`; the escape is its fallback when no path exists). The controller
            "nmpc+guide" is "nmpc" with the guide.
    """

    controller: str = "nmpc"
    perception: str = "ideal"
    plant: ModelParams = NOMINAL
    noise: NoiseModel = field(default_factory=NoiseModel)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    substeps: int = 10
    seed: int = 0
    goal_tolerance: float = 0.1
    stall_time_s: float = 5.0
    stall_progress_m: float = 0.05
    max_time_s: float | None = None
    generated_dir: str | Path | None = None
    server: str | None = None
    progress: bool = False
    escape: bool = False
    guide: bool = False

    def validate(self) -> None:
        """Raise ValueError on an unknown controller or perception or a bad number."""
        if self.controller not in CONTROLLERS:
            raise ValueError(f"controller: expected one of {', '.join(CONTROLLERS)}, got {self.controller!r}")
        if self.perception not in PERCEPTIONS:
            raise ValueError(f"perception: expected one of {', '.join(PERCEPTIONS)}, got {self.perception!r}")
        if self.substeps < 1:
            raise ValueError(f"substeps: expected at least 1, got {self.substeps}")
        if self.goal_tolerance <= 0 or self.stall_time_s <= 0:
            raise ValueError("goal_tolerance and stall_time_s must be positive")
        if self.lidar.beams < 3 or self.lidar.scan_rate_hz <= 0 or self.lidar.noise_std < 0:
            raise ValueError("lidar: expected at least 3 beams, a positive scan rate and a noise std >= 0")


LOG_COLUMNS = [
    "step", "t", "px", "py", "pz", "vx", "vy", "vz", "phi", "theta",
    "est_px", "est_py", "est_pz", "T", "phi_ref", "theta_ref", "ref_x", "ref_y", "ref_z",
    "dist_goal", "clearance", "solve_time_ms", "exit_status", "fpr", "f2_norm", "cost",
    "outer_iterations", "inner_iterations", "penalty", "n_circles", "n_segments",
    "g_obstacles", "g_rate", "mode", "v_obstacles", "v_rate",
    "clearance_static", "clearance_moving", "track_pos_err", "track_vel_err",
]

#: exit statuses of the safety guard (the solve did not converge and its plan was unsafe)
GUARD_STATUSES = (Status.GUARD_PREVIOUS_PLAN.wire, Status.GUARD_FALLBACK.wire)


@dataclass
class RunResult:
    """Outcome of a run: the summary printed by the CLI, the per-step log and the fine path."""

    summary: dict[str, Any]
    log: list[dict[str, Any]]
    path: np.ndarray  # (k, 8) true state at every RK4 substep
    path_t: np.ndarray  # (k,) times of `path`
    scenario: Scenario
    obstacles_seen: list[Obstacles] = field(default_factory=list)  # LiDAR detections, every 10th step
    guide_paths: list[np.ndarray] = field(default_factory=list)  # every path the guide planned (k, 2)

    def column(self, name: str) -> np.ndarray:
        """One log column as a numpy array (exit_status as strings)."""
        vals = [row[name] for row in self.log]
        return np.array(vals) if name == "exit_status" else np.array(vals, dtype=float)


def make_controller(name: str, goal: np.ndarray, generated_dir: str | Path | None = None,
                    solvers: dict[str, Any] | None = None, server: str | None = None,
                    escape: bool = False, moving: bool = False, guide: bool = False) -> Any:
    """Controller `name` for a goal; solvers are built or loaded on demand unless given.

    `solvers` may hold already loaded solvers under "nav", "nav_moving" and "track". With
    `server` (``udp://HOST:PORT`` or ``tcp://HOST:PORT``) the controller's solver (the flagship
    for "nmpc", the tracking NMPC for the APFs) is a socket client of that running server instead.
    With `escape`, the NMPC is wrapped in the stall-detection and escape supervisor; with `guide`
    (or the name "nmpc+guide"), in the global guide (`sim.guide`, the escape its fallback). With `moving`
    (the scenario has moving circles), "nmpc" uses the moving-obstacle build.
    """
    from .solvers import connect_solver, load_solver

    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; expected one of {', '.join(CONTROLLERS)}")
    if name == "nmpc+guide":
        name, guide = "nmpc", True
    solvers = solvers if solvers is not None else {}
    kind = {"nmpc": "nav_moving" if moving else "nav", "nmpc-static": "nav"}.get(name, "track")
    if server is not None:
        solvers = dict(solvers)
        solvers[kind] = connect_solver(kind, server, generated_dir)
    elif kind not in solvers:
        solvers[kind] = load_solver(kind, generated_dir)
    if name in ("nmpc", "nmpc-static"):
        ctrl = NmpcController(solvers[kind], goal)
        ctrl.name = name
        if guide:
            from .guide import GuideSupervisor
            return GuideSupervisor(ctrl, goal)
        if escape:
            from .supervisor import EscapeSupervisor
            return EscapeSupervisor(ctrl, goal)
        return ctrl
    if escape or guide:
        raise ValueError(f"the {'guide' if guide else 'escape supervisor'} wraps the NMPC controller only")
    if name in ("apf-baseline", "apf-enhanced"):
        return ApfController(NmpcController(solvers["track"], goal), goal, method=name.split("-", 1)[1])
    raise ValueError(f"unknown controller {name!r}; expected one of {', '.join(CONTROLLERS)}")


def _percentile(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if len(a) else float("nan")


def _finite_or_none(v: float) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


def _make_perception(scenario: Scenario, cfg: RunConfig, predicts: bool) -> IdealPerception | LidarPerception:
    """The run's perception: the true scene, or LiDAR scans (tracking moving circles when the
    controller predicts them)."""
    if cfg.perception == "ideal":
        return IdealPerception(scenario.scene)
    moving = bool(scenario.scene.moving)
    return LidarPerception(scenario.scene, cfg.lidar, seed=cfg.seed + 1, tracking=moving and predicts)


def _log_row(k: int, t: float, x: np.ndarray, x_est: np.ndarray, out: ControlOutput, obstacles: Obstacles,
             clear_static: float, clear_moving: float, track_err: tuple[float, float], dist: float) -> dict[str, Any]:
    """The log's row of step `k` (state after the step, estimate, control, solver figures)."""
    pos_err, vel_err = track_err
    return {
        "step": k, "t": round(t + TS, 10),
        "px": x[0], "py": x[1], "pz": x[2], "vx": x[3], "vy": x[4], "vz": x[5], "phi": x[6], "theta": x[7],
        "est_px": x_est[0], "est_py": x_est[1], "est_pz": x_est[2],
        "T": out.u[0], "phi_ref": out.u[1], "theta_ref": out.u[2],
        "ref_x": out.reference[0], "ref_y": out.reference[1], "ref_z": out.reference[2],
        "dist_goal": dist, "clearance": min(clear_static, clear_moving), "solve_time_ms": out.solve_time_ms,
        "exit_status": out.exit_status, "fpr": out.fpr, "f2_norm": out.f2_norm, "cost": out.cost,
        "outer_iterations": out.outer_iterations, "inner_iterations": out.inner_iterations,
        "penalty": out.penalty, "n_circles": len(obstacles.circles), "n_segments": len(obstacles.segments),
        "g_obstacles": out.group_norms.get("obstacles", float("nan")),
        "g_rate": out.group_norms.get("rate", float("nan")), "mode": out.mode,
        "v_obstacles": out.group_violations.get("obstacles", float("nan")),
        "v_rate": out.group_violations.get("rate", float("nan")),
        "clearance_static": clear_static, "clearance_moving": clear_moving,
        "track_pos_err": pos_err, "track_vel_err": vel_err,
    }


def _nanmax_or_nan(a: np.ndarray) -> float:
    return float(np.nanmax(a)) if np.isfinite(a).any() else float("nan")


def _nanmean_or_nan(a: np.ndarray) -> float:
    return float(np.nanmean(a)) if np.isfinite(a).any() else float("nan")


def _min_or_inf(a: np.ndarray) -> float:
    return float(np.min(a)) if np.isfinite(a).any() else float("inf")


@dataclass
class _Flight:
    """What the step loop leaves for the summary."""

    log: list[dict[str, Any]]
    path: np.ndarray
    path_t: np.ndarray
    final_x: np.ndarray
    reached: bool
    stalled: bool
    time_to_goal: float | None


def _summarize(scenario: Scenario, cfg: RunConfig, controller: Any, fl: _Flight) -> dict[str, Any]:
    """The run's summary (what the CLI prints) from its log and fine path."""
    log, goal = fl.log, scenario.goal
    clear_s = scenario.scene.clearance(fl.path[:, :2])
    clear_m = scenario.scene.moving_clearance(fl.path[:, :2], fl.path_t)
    min_clear = _min_or_inf(np.minimum(clear_s, clear_m))
    min_clear_s = _min_or_inf(clear_s)
    min_clear_m = _min_or_inf(clear_m)

    def col(name: str) -> np.ndarray:
        return np.array([r[name] for r in log], dtype=float)

    pos_err, vel_err = col("track_pos_err"), col("track_vel_err")
    st = col("solve_time_ms")
    st = st[np.isfinite(st)]
    status = [r["exit_status"] for r in log]
    steps = len(log)
    inner = col("inner_iterations")
    events = [dict(e) for e in getattr(controller, "events", [])]
    plans = np.asarray(getattr(controller, "plan_times_ms", []), dtype=float)
    ended = "goal" if fl.reached else ("stalled" if fl.stalled else "time_limit")
    summary: dict[str, Any] = {
        "scenario": scenario.name,
        "controller": getattr(controller, "name", cfg.controller),
        "perception": cfg.perception,
        "reached": fl.reached,
        "time_to_goal_s": None if fl.time_to_goal is None else round(fl.time_to_goal, 10),
        "min_clearance_m": _finite_or_none(min_clear),
        "collision": bool(min_clear < UAV_RADIUS),
        "min_clearance_static_m": _finite_or_none(min_clear_s),
        "min_clearance_moving_m": _finite_or_none(min_clear_m),
        "collision_moving": bool(min_clear_m < UAV_RADIUS),
        "collision_static": bool(min_clear_s < UAV_RADIUS),
        # perception against the truth: per step, the largest error over the reported circles
        # near a true moving circle (centre [m], velocity [m/s]); mean and max over the steps
        "track_pos_err_mean_m": _finite_or_none(_nanmean_or_nan(pos_err)),
        "track_pos_err_max_m": _finite_or_none(_nanmax_or_nan(pos_err)),
        "track_vel_err_mean_mps": _finite_or_none(_nanmean_or_nan(vel_err)),
        "track_vel_err_max_mps": _finite_or_none(_nanmax_or_nan(vel_err)),
        "stalled": fl.stalled,
        "ended": ended,
        "duration_s": round(steps * TS, 10),
        "steps": steps,
        "final_distance_m": float(np.linalg.norm(fl.final_x[:3] - goal)),
        "solve_time_mean_ms": _finite_or_none(float(np.mean(st)) if len(st) else float("nan")),
        "solve_time_median_ms": _finite_or_none(_percentile(st, 50)),
        "solve_time_p95_ms": _finite_or_none(_percentile(st, 95)),
        "solve_time_max_ms": _finite_or_none(float(np.max(st)) if len(st) else float("nan")),
        "time_bound_fraction": (sum(s == Status.NOT_CONVERGED_OUT_OF_TIME.wire for s in status) / steps) if steps else 0.0,
        "converged_fraction": (sum(s == Status.CONVERGED.wire for s in status) / steps) if steps else 0.0,
        "max_fpr": _finite_or_none(_nanmax_or_nan(col("fpr"))),
        "max_f2_norm": _finite_or_none(_nanmax_or_nan(col("f2_norm"))),
        "inner_iterations_mean": float(np.mean(inner)) if len(inner) else 0.0,
        "penalty_mean": _finite_or_none(_nanmean_or_nan(col("penalty"))),
        "fallbacks": sum(s in GUARD_STATUSES for s in status),
        "guard_previous_plan": sum(s == Status.GUARD_PREVIOUS_PLAN.wire for s in status),
        "guard_fallback": sum(s == Status.GUARD_FALLBACK.wire for s in status),
        "stall_events": sum(e.get("kind") == "stall" for e in events),
        "escape_events": sum(e.get("kind") == "escape_start" for e in events),
        "escape_time_s": round(sum(r["mode"] == "escape" for r in log) * TS, 10),
        "events": events,
        # the global guide (sim.guide): plans made and the wall time of a plan, beside the solver's
        "guide_plans": len(plans),
        "guide_time_median_ms": _finite_or_none(_percentile(plans, 50)),
        "guide_time_max_ms": _finite_or_none(float(np.max(plans)) if len(plans) else float("nan")),
    }
    for g in ("obstacles", "rate"):
        summary[f"max_g_{g}"] = _finite_or_none(_nanmax_or_nan(col(f"g_{g}")))
        # the largest violation the solver reported, in the constraints' own units (metres, radians)
        summary[f"max_violation_{g}"] = _finite_or_none(_nanmax_or_nan(col(f"v_{g}")))
    return summary


def run_scenario(scenario: Scenario, config: RunConfig | None = None,
                 controller: NmpcController | ApfController | None = None,
                 solvers: dict[str, Any] | None = None) -> RunResult:
    """Fly `scenario` in closed loop and measure it.

    Each 0.05 s step: perception update (ideal, or a LiDAR scan when one is due), the controller
    computes u_0 from the state estimate, the plant integrates it with RK4 substeps. The run ends
    when the goal is reached, when it stalls, or at the time limit.
    """
    cfg = config or RunConfig()
    cfg.validate()
    if controller is None:
        controller = make_controller(cfg.controller, scenario.goal, cfg.generated_dir, solvers, cfg.server,
                                     escape=cfg.escape, moving=bool(scenario.scene.moving), guide=cfg.guide)
    controller.reset()
    x0 = np.zeros(NX)
    x0[:3] = scenario.start
    plant = Plant(x0, params=cfg.plant, noise=cfg.noise, ts=TS, substeps=cfg.substeps, seed=cfg.seed)
    moving = bool(scenario.scene.moving)
    # the controller predicts moving circles when its solver has velocity slots
    predicts = bool(getattr(getattr(controller, "nmpc", controller), "moving", False))
    perception = _make_perception(scenario, cfg, predicts)
    max_time = cfg.max_time_s if cfg.max_time_s is not None else scenario.max_time_s
    n_steps = int(math.ceil(max_time / TS - 1e-9))
    bar = ProgressBar(n_steps, label=f"{scenario.name}/{cfg.controller}/{cfg.perception}", enabled=cfg.progress)

    log: list[dict[str, Any]] = []
    path = [plant.x.copy()]
    path_t = [0.0]
    seen: list[Obstacles] = []
    goal = scenario.goal
    target = np.asarray(getattr(controller, "target", goal), dtype=float).copy()
    best_dist = float(np.linalg.norm(plant.x[:3] - target))
    best_t = 0.0
    reached = stalled = False
    time_to_goal: float | None = None
    for k in range(n_steps):
        t = k * TS
        x_est = plant.estimate()
        obstacles = perception.update(t, plant.x[:2], x_est[:2])
        if moving and not predicts:
            obstacles = obstacles.frozen()  # every scan a still world
        out = controller.compute(x_est, obstacles)
        traj = plant.step(out.u)
        path.extend(traj[1:])
        path_t.extend((t + TS * np.arange(1, cfg.substeps + 1) / cfg.substeps).tolist())
        dist = float(np.linalg.norm(plant.x[:3] - goal))
        log.append(_log_row(k, t, plant.x, x_est, out, obstacles, scenario.scene.clearance(plant.x[:2]),
                            scenario.scene.moving_clearance(plant.x[:2], t + TS), perception.track_errors(t), dist))
        if k % 10 == 0 and cfg.perception == "lidar":
            seen.append(obstacles)
        bar.update(k + 1, f"t={t + TS:5.2f}s d={dist:5.2f}m")
        new_target = np.asarray(getattr(controller, "target", goal), dtype=float)
        dist_target = float(np.linalg.norm(plant.x[:3] - new_target))
        if not np.array_equal(new_target, target):
            target = new_target.copy()
            best_dist, best_t = dist_target, t + TS
        elif dist_target < best_dist - cfg.stall_progress_m:
            best_dist, best_t = dist_target, t + TS
        if dist <= cfg.goal_tolerance:
            reached, time_to_goal = True, t + TS
            break
        if t + TS - best_t >= cfg.stall_time_s:
            stalled = True
            break
    fl = _Flight(log, np.array(path), np.array(path_t), plant.x, reached, stalled, time_to_goal)
    summary = _summarize(scenario, cfg, controller, fl)
    bar.close(f"{summary['ended']} t={len(log) * TS:.2f}s")
    return RunResult(summary=summary, log=log, path=fl.path, path_t=fl.path_t, scenario=scenario,
                     obstacles_seen=seen, guide_paths=[np.array(p) for p in getattr(controller, "guide_paths", [])])
