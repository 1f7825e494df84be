"""Build the flagship problem with OpEn (opengen + the optimization_engine crate).

The cost J and the penalty vector G are the whole-horizon CasADi expressions of
our own problem (``make_problem().finalize().horizon_functions()``), the box is
the same, and the penalty schedule and tolerances match ours (see README.md).

    python bench/open/build_open.py [--out bench/open_build] [--generate-only]
                                    [--python-bindings] [--jobs 1]

opengen writes the Rust crates; this script then makes the generated crate the
root of a cargo workspace whose members are the TCP server, the callgrind
driver (a copy of bench/open/driver) and the Python bindings, and compiles
them with cargo in release mode. opengen's own build compiles each crate in its
own target directory, and even a shared target directory does not help (cargo
hashes path dependencies relative to the workspace root), so the 21 MB of
CasADi C would be compiled once per crate (25 min each here); in one workspace
it is compiled once. Build times: <out>/build_times.json (this run) and
<out>/build_history.json (all runs).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "examples"))

NAME = "uav_nav_open"
#: optimization_engine crate for opengen 0.11.0: its TCP server template needs
#: Display on SolverError, which 0.11.1 lacks and 0.12.0 has
OPEN_VERSION = "0.12.0"
#: max_duration for the compiled OpEn solver: effectively none (ours runs with
#: time_budget_ms=0 in every measurement)
MAX_DURATION_MICROS = 3_600_000_000

# Settings, ours -> OpEn (README.md explains each conversion)
OUR_Q0 = 1e3
SETTINGS = dict(
    tolerance=1e-4, initial_tolerance=1e-4, delta_tolerance=1e-3,
    max_outer_iterations=4, max_inner_iterations=500, lbfgs_memory=10,
    initial_penalty=2.0 * OUR_Q0,        # OpEn: f + (c/2)||F2||^2, ours: f + q||G||^2
    penalty_weight_update_factor=4.0,
    sufficient_decrease_coefficient=1e-12,  # always increase c, like ours (0 there)
)


def make_open_problem(tuning=None):
    import casadi as ca
    import opengen as og
    import uav_nav

    fp = uav_nav.make_problem(tuning=tuning, formulation="paper").finalize()
    H = fp.horizon_functions()
    nz = H["J"].size1_in(0)
    npar = H["J"].size1_in(1)
    u = ca.SX.sym("u", nz)
    p = ca.SX.sym("p", npar)
    f = H["J"](u, p)
    F2 = H["G"](u, p)
    N = nz // 3
    box = og.constraints.Rectangle(list(uav_nav.U_MIN) * N, list(uav_nav.U_MAX) * N)
    prob = og.builder.Problem(u, p, f).with_penalty_constraints(F2).with_constraints(box)
    return prob, nz, npar, F2.size1()


def generate(out: Path, python_bindings: bool, tuning=None, port: int = 8333) -> None:
    import opengen as og

    prob, nz, npar, n2 = make_open_problem(tuning)
    meta = og.config.OptimizerMeta().with_optimizer_name(NAME)
    bc = (og.config.BuildConfiguration()
          .with_build_directory(str(out))
          .with_build_mode(og.config.BuildConfiguration.RELEASE_MODE)
          .with_open_version(OPEN_VERSION)
          .with_tcp_interface_config(og.config.TcpServerConfiguration(bind_ip="127.0.0.1", bind_port=port)))
    if python_bindings:
        bc = bc.with_build_python_bindings()
    s = SETTINGS
    sc = (og.config.SolverConfiguration()
          .with_tolerance(s["tolerance"])
          .with_initial_tolerance(s["initial_tolerance"])
          .with_delta_tolerance(s["delta_tolerance"])
          .with_max_outer_iterations(s["max_outer_iterations"])
          .with_max_inner_iterations(s["max_inner_iterations"])
          .with_lbfgs_memory(s["lbfgs_memory"])
          .with_initial_penalty(s["initial_penalty"])
          .with_penalty_weight_update_factor(s["penalty_weight_update_factor"])
          .with_sufficient_decrease_coefficient(s["sufficient_decrease_coefficient"])
          .with_max_duration_micros(MAX_DURATION_MICROS))
    builder = og.builder.OpEnOptimizerBuilder(prob, meta, bc, sc).with_generate_not_build_flag(True)
    builder.build()
    print(f"generated {out / NAME} (nz={nz}, np={npar}, n_F2={n2})", flush=True)


def make_workspace(crate: Path, members) -> None:
    """Make the generated crate a workspace root with `members`; copy the driver in."""
    drv = crate / "open_driver"
    (drv / "src").mkdir(parents=True, exist_ok=True)
    toml = (HERE / "driver" / "Cargo.toml").read_text().replace(
        'path = "../../open_build/uav_nav_open"', 'path = ".."')
    for name, text in (("Cargo.toml", toml), ("src/main.rs", (HERE / "driver" / "src" / "main.rs").read_text())):
        dst = drv / name
        if not dst.exists() or dst.read_text() != text:  # keep mtimes when unchanged
            dst.write_text(text)
    cargo_toml = crate / "Cargo.toml"
    text = cargo_toml.read_text()
    if "[workspace]" not in text:
        text += "\n[workspace]\nmembers = [" + ", ".join(f'"{m}"' for m in members) + "]\n"
        cargo_toml.write_text(text)


def cargo(crate_dir: Path, target_dir: Path, jobs: int, log, package=None) -> float:
    env = dict(os.environ, CARGO_TARGET_DIR=str(target_dir), CARGO_BUILD_JOBS=str(jobs),
               PYO3_PYTHON=sys.executable)
    t0 = time.perf_counter()
    cmd = ["nice", "-n", "10", "cargo", "build", "--release"] + (["-p", package] if package else [])
    print(f"[{time.strftime('%H:%M:%S')}] {' '.join(cmd)} in {crate_dir}", flush=True)
    log.write(f"\n=== {' '.join(cmd)} in {crate_dir}\n")
    log.flush()
    r = subprocess.run(cmd, cwd=crate_dir, env=env, stdout=log, stderr=subprocess.STDOUT)
    dt = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"cargo build failed in {crate_dir} (see the log)")
    print(f"[{time.strftime('%H:%M:%S')}] done in {dt:.1f} s", flush=True)
    return dt


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(ROOT / "bench" / "open_build"))
    ap.add_argument("--generate-only", action="store_true")
    ap.add_argument("--no-generate", action="store_true",
                    help="reuse the generated crate (regenerating rewrites the C and forces a full compile)")
    ap.add_argument("--python-bindings", action="store_true")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--target-dir", default=None, help="cargo target dir (default <out>/target)")
    ap.add_argument("--tuning", default=None, help="JSON weights {Qx:[..],...} (rebuild timing)")
    ap.add_argument("--skip", default="", help="comma list of crates not to build: tcp,driver,python")
    a = ap.parse_args(argv)
    out = Path(a.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    target = Path(a.target_dir).resolve() if a.target_dir else out / "target"
    tuning = json.loads(a.tuning) if a.tuning else None
    times = {}
    t0 = time.perf_counter()
    if not (a.no_generate and (out / NAME / "Cargo.toml").exists()):
        generate(out, a.python_bindings, tuning)
        times["generate_s"] = time.perf_counter() - t0
    crate = out / NAME
    members = [f"tcp_iface_{NAME}", "open_driver"]
    if (crate / f"python_bindings_{NAME}").exists():
        members.append(f"python_bindings_{NAME}")
    make_workspace(crate, members)
    c_bytes = sum(f.stat().st_size for f in (out / NAME).rglob("*.c"))
    times["generated_c_bytes"] = c_bytes
    if a.generate_only:
        print(json.dumps(times))
        return 0
    skip = set(filter(None, a.skip.split(",")))
    with open(out / "cargo.log", "a") as log:
        times["cargo_main_s"] = cargo(crate, target, a.jobs, log, NAME)
        if "tcp" not in skip:
            times["cargo_tcp_s"] = cargo(crate, target, a.jobs, log, f"tcp_iface_{NAME}")
        if "driver" not in skip:
            times["cargo_driver_s"] = cargo(crate, target, a.jobs, log, "open_driver")
        if a.python_bindings and "python" not in skip:
            try:
                times["cargo_python_s"] = cargo(crate, target, a.jobs, log, f"python_bindings_{NAME}")
                so = target / "release" / f"lib{NAME}.so"
                shutil.copyfile(so, out / NAME / f"{NAME}.so")
            except SystemExit as e:
                times["python_bindings_error"] = str(e)
                print(f"python bindings: {e}", flush=True)
    times["total_s"] = time.perf_counter() - t0
    times["jobs"] = a.jobs
    times["date"] = time.strftime("%Y-%m-%d %H:%M:%S")
    times["tuning"] = tuning
    (out / "build_times.json").write_text(json.dumps(times, indent=1))
    hist = out / "build_history.json"
    runs = json.loads(hist.read_text()) if hist.exists() else []
    runs.append(times)
    hist.write_text(json.dumps(runs, indent=1))
    print(json.dumps(times, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
