"""Command-line interface of the simulator."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

from .lidar import LidarConfig
from .loop import CONTROLLERS, PERCEPTIONS, RunConfig, run_scenario
from .model import NOMINAL, NoiseModel
from .scene import ScenarioError, load_scenario, scenario_file, scenario_names
from .solvers import SolverUnavailable


#: what a command that needs an extra says when its packages are missing
EXTRAS = {"sim": ("matplotlib", "the figures need matplotlib"),
          "tune": ("optuna distributed matplotlib", "automatic tuning needs Optuna, Dask distributed and matplotlib")}


class MissingExtra(Exception):
    """A feature's packages are not installed; the message names the extra to install."""


def need_extra(extra: str, what: str, skip: Sequence[str] = ()) -> None:
    """Raise MissingExtra naming ``pip install 'mpc-codegen[extra]'`` when a module it carries
    (other than those in ``skip``) is missing."""
    import importlib.util

    modules, needs = EXTRAS[extra]
    missing = [m for m in modules.split() if m not in skip and importlib.util.find_spec(m) is None]
    if missing:
        raise MissingExtra(f"{what}: {needs} ({', '.join(missing)} not installed): "
                           f"pip install 'mpc-codegen[{extra}]'")


def _parser() -> argparse.ArgumentParser:
    names = ", ".join(scenario_names())
    ap = argparse.ArgumentParser(
        prog="python -m sim", description="Closed-loop UAV navigation simulator.",
        epilog=f"A SCENARIO is a scenario JSON file or the name of a packaged one: {names}.")
    sub = ap.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="fly one scenario; prints a JSON summary as the last line of stdout",
                         epilog=f"packaged scenarios: {names}")
    run.add_argument("scenario", metavar="SCENARIO",
                     help=f"scenario JSON file, or the name of a packaged scenario ({names})")
    run.add_argument("--controller", choices=CONTROLLERS, default="nmpc")
    run.add_argument("--perception", choices=PERCEPTIONS, default="ideal")
    run.add_argument("--out", type=Path, default=None, help="folder for log.csv and the figures")
    run.add_argument("--seed", type=int, default=0)
    run.add_argument("--max-time", type=float, default=None, help="override the scenario's max_time_s")
    run.add_argument("--substeps", type=int, default=10, help="RK4 substeps per control period")
    run.add_argument("--damping-scale", type=float, default=1.0, help="plant damping = nominal x this")
    run.add_argument("--tau-scale", type=float, default=1.0, help="plant attitude time constants = nominal x this")
    run.add_argument("--noise-pos", type=float, default=0.0, help="std of the position estimate noise [m]")
    run.add_argument("--noise-vel", type=float, default=0.0, help="std of the velocity estimate noise [m/s]")
    run.add_argument("--noise-angle", type=float, default=0.0, help="std of the angle estimate noise [rad]")
    run.add_argument("--lidar-beams", type=int, default=720, help="LiDAR beams per revolution")
    run.add_argument("--lidar-noise", type=float, default=0.01, help="std of the LiDAR range noise [m]")
    run.add_argument("--scan-rate", type=float, default=10.0, help="LiDAR revolutions per second")
    run.add_argument("--generated", type=Path, default=None, help="solver folder root (default: generated/)")
    run.add_argument("--server", default=None, metavar="URL",
                     help="use a running solver server, udp://HOST:PORT or tcp://HOST:PORT (default: in-process)")
    run.add_argument("--escape", action="store_true",
                     help="stall detection and escape supervisor around the NMPC (sim/supervisor.py)")
    run.add_argument("--guide", action="store_true",
                     help="the global guide around the NMPC: a shortest path over what has been seen (sim/guide.py)")
    run.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    demo = sub.add_parser("demo", help="the paper's three scenarios with the NMPC and both APFs, then the "
                                       "moving obstacles with nmpc, nmpc-static and the enhanced APF",
                          epilog=f"packaged scenarios: {names}")
    demo.add_argument("scenarios", nargs="*", metavar="SCENARIO",
                      help="files or names of packaged scenarios to fly instead (default: cylinder two_walls "
                           "opening, then crossing head_on overtaking crossers_wall); those with moving circles "
                           "are flown with the moving-obstacle controllers")
    demo.add_argument("--out", type=Path, default=Path("generated/report"))
    demo.add_argument("--perception", choices=PERCEPTIONS, default="lidar")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--generated", type=Path, default=None)
    demo.add_argument("--guide", action="store_true",
                      help="also fly nmpc+guide (the NMPC with the global guide) on the scenarios without moving circles")
    demo.add_argument("--no-progress", action="store_true")
    sw = sub.add_parser("sweep", help="closed loop over a grid of weights (tunable build, no rebuild)")
    sw.add_argument("--grid", action="append", required=True, metavar="BLOCK.INDEX=V1,V2,...",
                    help="a grid axis, e.g. qx.2=20,40,80 (0-based index; qx.0:2=... sets entries 0 and 1)")
    sw.add_argument("--scenarios", default="cylinder,two_walls,opening",
                    help=f"comma-separated scenario files or names ({names})")
    sw.add_argument("--perception", choices=PERCEPTIONS, default="ideal")
    sw.add_argument("--workers", type=int, default=None, help="worker processes (default: 2, both cores)")
    sw.add_argument("--seed", type=int, default=0)
    sw.add_argument("--tuning", type=Path, default=None,
                    help="TOML of default weights (default: examples/uav_nav.tuning.toml)")
    sw.add_argument("--out", type=Path, default=Path("generated/report/sweep"))
    sw.add_argument("--generated", type=Path, default=None)
    tu = sub.add_parser("tune", help="search weights and solver settings (Optuna), trials on Dask "
                                     "(needs pip install 'mpc-codegen[tune]')",
                        epilog=f"packaged scenarios: {names}")
    tu.add_argument("scenarios", nargs="*", metavar="SCENARIO",
                    help=f"scenario files or names of the battery (default: cylinder two_walls opening; {names})")
    tu.add_argument("--trials", type=int, default=30, help="trials to run (more on a resumed study)")
    tu.add_argument("--out", type=Path, default=Path("generated/tune"), help="study folder (study.db, report)")
    tu.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="an existing Dask scheduler, e.g. tcp://10.0.0.5:8786 (default: a local cluster)")
    tu.add_argument("--workers", type=int, default=None, help="worker processes of the local cluster (default: 2)")
    tu.add_argument("--space", type=Path, default=None, help="SPACE.toml overriding the search ranges")
    tu.add_argument("--with-settings", action="store_true",
                    help="also search the run-time solver settings and the groups' penalty scales")
    tu.add_argument("--holdout", nargs="+", default=[], metavar="SCENARIO",
                    help="scenarios the search does not see, flown with the best and the default values")
    tu.add_argument("--perception", choices=PERCEPTIONS + ("both",), default="ideal")
    tu.add_argument("--escape", action="store_true", help="stall detection and escape supervisor on")
    tu.add_argument("--guide", action="store_true", help="the global guide on (its fallback: the escape)")
    tu.add_argument("--min-clearance", type=float, default=None,
                    help="clearance a feasible trial keeps [m] (default: the safety distance less 2 cm)")
    tu.add_argument("--max-violation", type=float, default=None,
                    help="largest violation a feasible trial's solver may report, in the constraints' own units [m, rad] (default: 0.01)")
    tu.add_argument("--max-time", type=float, default=None, help="override the scenarios' max_time_s")
    tu.add_argument("--seed", type=int, default=0, help="seed of the search and of the runs' noise")
    tu.add_argument("--timeout-s", type=float, default=None, help="start no trial after this many seconds")
    tu.add_argument("--tuning", type=Path, default=None,
                    help="TOML of default weights of the tunable build (default: examples/uav_nav.tuning.toml)")
    tu.add_argument("--no-report", action="store_true", help="write the tables and best.toml only")
    tu.add_argument("--generated", type=Path, default=None)
    be = sub.add_parser("beyond", help="the study of the features beyond the paper (report.md per item)")
    be.add_argument("--out", type=Path, default=Path("generated/report/beyond"))
    be.add_argument("--perception", choices=PERCEPTIONS, default="ideal")
    be.add_argument("--workers", type=int, default=None)
    be.add_argument("--items", default="1,2,3,4,5,6", help="comma-separated item numbers to run")
    be.add_argument("--generated", type=Path, default=None)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the process exit code (2 on a usage or scenario error)."""
    args = _parser().parse_args(argv)
    try:
        if args.command == "run":
            if args.out is not None:
                need_extra("sim", "python -m sim run --out")
            scenario = load_scenario(scenario_file(args.scenario))
            cfg = RunConfig(
                controller=args.controller, perception=args.perception, seed=args.seed,
                max_time_s=args.max_time, substeps=args.substeps,
                plant=NOMINAL.scaled(damping=args.damping_scale, time_constants=args.tau_scale),
                noise=NoiseModel(args.noise_pos, args.noise_vel, args.noise_angle),
                lidar=LidarConfig(beams=args.lidar_beams, noise_std=args.lidar_noise, scan_rate_hz=args.scan_rate),
                generated_dir=args.generated, server=args.server, progress=not args.no_progress,
                escape=args.escape, guide=args.guide)
            result = run_scenario(scenario, cfg)
            if args.out is not None:
                from .plots import write_run_outputs
                write_run_outputs(result, args.out)
                (Path(args.out) / "summary.json").write_text(json.dumps(result.summary, indent=2) + "\n")
            print(json.dumps(result.summary))
            return 0
        if args.command == "sweep":
            need_extra("sim", "python -m sim sweep")
            from .sweep import parse_axis, run_sweep, sweep_table
            from .variants import load_tuning
            axes = [parse_axis(g) for g in args.grid]
            tuning = load_tuning(args.tuning) if args.tuning is not None else None
            scen = [x.strip() for x in args.scenarios.split(",") if x.strip()]
            rows = run_sweep(axes, scen, perception=args.perception, workers=args.workers, seed=args.seed,
                             generated_dir=args.generated, tuning=tuning, out_dir=args.out)
            print(sweep_table(rows, [a.key for a in axes]))
            print(f"results: {Path(args.out) / 'sweep.json'}, {Path(args.out) / 'sweep.md'}")
            return 0
        if args.command == "tune":
            from .tune import DEFAULT_MIN_CLEARANCE, TuneError, main_tune
            from .tune import DEFAULT_MAX_VIOLATION
            need_extra("tune", "python -m sim tune", skip=("matplotlib",) if args.no_report else ())
            if args.min_clearance is None:
                args.min_clearance = DEFAULT_MIN_CLEARANCE
            if args.max_violation is None:
                args.max_violation = DEFAULT_MAX_VIOLATION
            try:
                return main_tune(args)
            except TuneError as exc:
                print(f"error: {exc}", file=sys.stderr)
                return 2
        if args.command == "beyond":
            need_extra("sim", "python -m sim beyond")
            from .beyond import run_beyond
            items = [int(x) for x in args.items.split(",") if x.strip()]
            path = run_beyond(args.out, perception=args.perception, workers=args.workers, items=items,
                              generated_dir=args.generated)
            print(f"report: {path}")
            return 0
        need_extra("sim", "python -m sim demo")
        from .report import (GUIDE_COLUMNS, MOVING_COLUMNS, MOVING_SCENARIOS, PAPER_SCENARIOS, TABLE_COLUMNS,
                             comparison_table, run_demo)
        still, moving_names = list(PAPER_SCENARIOS), list(MOVING_SCENARIOS)
        if args.scenarios:
            chosen = [(n, load_scenario(scenario_file(n))) for n in args.scenarios]
            still = [n for n, sc in chosen if not sc.scene.moving]
            moving_names = [n for n, sc in chosen if sc.scene.moving]
        summaries = run_demo(args.out, perception=args.perception, seed=args.seed, scenarios=still,
                             moving_scenarios=moving_names, progress=not args.no_progress,
                             generated_dir=args.generated, guide=args.guide)
        moving_labels = {load_scenario(scenario_file(n)).name for n in moving_names}
        paper = [s for s in summaries if s["scenario"] not in moving_labels]
        moving = [s for s in summaries if s["scenario"] in moving_labels]
        if paper or not moving:
            print(comparison_table(paper, columns=GUIDE_COLUMNS if args.guide else TABLE_COLUMNS))
        if moving:
            print("\nMoving obstacles:" if paper else "Moving obstacles:")
            print(comparison_table(moving, columns=MOVING_COLUMNS))
        print(f"report: {Path(args.out) / 'report.md'}")
        return 0
    except (ScenarioError, MissingExtra) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except (SolverUnavailable, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
