"""Our generated solver against OpEn on the same problem and the same instances.

    python bench/bench_open.py [--repeats 3] [--limit N] [--callgrind 10] [--no-tcp]
                               [--no-native] [--no-rebuild]

Needs the OpEn build of bench/open/build_open.py (bench/open_build/) and the instance set of
bench/make_instances.py (bench/data/instances.npz). Our solver is generated from
examples/uav_nav.py into bench/open_build/ours/ with the time budget lifted (OpEn's is an hour),
so nothing another build does to generated/ changes what is measured.

Timings (each is the median of --repeats solves of the instance from the same initial guess):

* in process, pair by pair, alternating which goes first: ours through its ctypes binding, OpEn
  through its Python bindings (when they built); each solver's own clock (solve_time_ms) and an
  outside clock around the call;
* native drivers, no Python: bench/open/ours_driver.c (our static library) and bench/open/driver
  (Rust, OpEn's crate), whole set per pass, passes alternating;
* TCP round trips on loopback, pair by pair: OpEn's TCP server against ours (same JSON protocol,
  one request per connection for both), plus each one's own solve_time_ms.

Quality: both solutions are evaluated with our Solver.evaluate (one yardstick): J, ||G|| and
psi = J + q ||G||^2 at each one's final q (OpEn reports c, q = c/2). Instructions per solve:
callgrind on a fixed subset, both native drivers. Writes bench/results/open.json and open.md.
"""
from __future__ import annotations

import argparse
import json
import os
import socket
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import cpu_model  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "examples"))

DATA = ROOT / "bench" / "data" / "instances.npz"
BUILD = ROOT / "bench" / "open_build"
OPEN_NAME = "uav_nav_open"
OPEN_DIR = BUILD / OPEN_NAME
TARGET = BUILD / "target" / "release"
RESULTS = ROOT / "bench" / "results"
TOL_G = 1e-3  # constraint tolerance of both


# ----------------------------------------------------------------------------- helpers

def git_state() -> str:
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                             text=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "codegen", "runtime_c", "templates"],
                               cwd=ROOT, capture_output=True, text=True).stdout.strip()
        return rev + (" (codegen/runtime_c/templates modified in the work tree)" if dirty else "")
    except OSError:
        return "unknown"


def load_instances(limit=None):
    d = np.load(DATA)
    n = len(d["p"]) if not limit else min(limit, len(d["p"]))
    return {k: d[k][:n] for k in ("p", "z0", "kind", "scenario", "step", "n_circles", "n_segments")}


def write_bin(path: Path, P: np.ndarray, Z: np.ndarray) -> None:
    with open(path, "wb") as f:
        f.write(struct.pack("<3i", len(P), P.shape[1] if len(P) else 77, Z.shape[1] if len(Z) else 120))
        for p, z in zip(P, Z):
            f.write(np.asarray(p, "<f8").tobytes())
            f.write(np.asarray(z, "<f8").tobytes())


def read_driver_out(path: Path, ours: bool):
    rows = []
    for line in Path(path).read_text().splitlines():
        t = line.split()
        r = {"status": t[1], "outer": int(t[2]), "inner": int(t[3]), "wall_ms": float(t[4]),
             "own_ms": float(t[5]), "f2": float(t[6]), "cost": float(t[7]), "penalty": float(t[8])}
        if ours:
            r["psi"], r["grads"], r["costs"] = float(t[9]), int(t[10]), int(t[11])
            r["z"] = np.array([float(x) for x in t[12:]])
        else:
            r["z"] = np.array([float(x) for x in t[9:]])
        rows.append(r)
    return rows


def pct(a, q):
    a = np.asarray(a, float)
    return float(np.percentile(a, q)) if a.size else float("nan")


def dist(a):
    a = np.asarray(a, float)
    return {"median": pct(a, 50), "p95": pct(a, 95), "p99": pct(a, 99), "max": float(np.max(a)),
            "mean": float(np.mean(a))}


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def open_crate_version() -> str:
    lock = OPEN_DIR / "Cargo.lock"
    if lock.exists():
        lines = lock.read_text().splitlines()
        for i, line in enumerate(lines):
            if line.strip() == 'name = "optimization_engine"' and i + 1 < len(lines):
                return lines[i + 1].split('"')[1]
    return "unknown"


# ----------------------------------------------------------------------------- solvers
def build_ours(out_dir: Path, tuning=None):
    import codegen
    import uav_nav

    # the paper's formulation: the same J, G and penalty schedule as OpEn's build
    prob = uav_nav.make_problem(tuning=tuning, formulation="paper")
    prob.settings(time_budget_ms=0.0)
    t0 = time.perf_counter()
    folder = codegen.build(prob, str(out_dir))
    return Path(folder), time.perf_counter() - t0


class Ours:
    name = "ours"

    def __init__(self, folder: Path):
        import codegen
        self.s = codegen.load(str(folder))
        self.s.set_settings(time_budget_ms=0)

    def solve(self, p, z0):
        t0 = time.perf_counter()
        r = self.s.solve(p, initial_guess=z0)
        wall = (time.perf_counter() - t0) * 1e3
        return {"status": r.exit_status, "outer": r.num_outer_iterations, "inner": r.num_inner_iterations,
                "own_ms": r.solve_time_ms, "wall_ms": wall, "f2": r.f2_norm, "cost": r.cost,
                "penalty": r.penalty, "psi": r.psi, "grads": r.num_gradient_evaluations,
                "costs": r.num_cost_evaluations, "z": np.asarray(r.solution, float)}


class OpenPy:
    name = "open"

    def __init__(self):
        sys.path.insert(0, str(OPEN_DIR))
        import importlib
        mod = importlib.import_module(OPEN_NAME)
        self.s = mod.solver()

    def solve(self, p, z0):
        pl, zl = list(map(float, p)), list(map(float, z0))
        t0 = time.perf_counter()
        resp = self.s.run(p=pl, initial_guess=zl)
        wall = (time.perf_counter() - t0) * 1e3
        r = resp.get()
        if not resp.is_ok():
            return {"status": f"Error{r.code}", "outer": 0, "inner": 0, "own_ms": float("nan"), "wall_ms": wall,
                    "f2": float("nan"), "cost": float("nan"), "penalty": float("nan"), "z": np.array(zl)}
        return {"status": r.exit_status, "outer": r.num_outer_iterations, "inner": r.num_inner_iterations,
                "own_ms": r.solve_time_ms, "wall_ms": wall, "f2": r.f2_norm, "cost": r.cost,
                "penalty": r.penalty, "z": np.asarray(r.solution, float)}


class TcpJson:
    """One request per connection (OpEn's server closes after each reply); same for both servers."""

    def __init__(self, name: str, port: int):
        self.name, self.port = name, port

    def _exchange(self, data: bytes) -> bytes:
        """One request per connection, ended by the half-close (OpEn's framing)."""
        with socket.create_connection(("127.0.0.1", self.port), timeout=30) as s:
            s.sendall(data)
            s.shutdown(socket.SHUT_WR)
            chunks = []
            while True:
                b = s.recv(65536)
                if not b:
                    break
                chunks.append(b)
        return b"".join(chunks)

    def request(self, obj) -> dict:
        return json.loads(self._exchange(json.dumps(obj).encode()))

    def solve(self, p, z0):
        req = {"Run": {"parameter": [float(x) for x in p], "initial_guess": [float(x) for x in z0]}}
        data = json.dumps(req).encode()
        t0 = time.perf_counter()
        raw = self._exchange(data)
        wall = (time.perf_counter() - t0) * 1e3
        r = json.loads(raw)
        if "solution" not in r:
            return {"status": f"Error{r.get('code')}", "outer": 0, "inner": 0, "own_ms": float("nan"),
                    "wall_ms": wall, "f2": float("nan"), "cost": float("nan"), "penalty": float("nan"),
                    "z": np.asarray(z0, float)}
        return {"status": r["exit_status"], "outer": r["num_outer_iterations"], "inner": r["num_inner_iterations"],
                "own_ms": r["solve_time_ms"], "wall_ms": wall, "f2": r["f2_norm"], "cost": r["cost"],
                "penalty": r["penalty"], "z": np.asarray(r["solution"], float)}


def start_server(cmd, port: int, log: Path):
    fh = open(log, "w")
    proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, cwd=ROOT)
    for _ in range(200):
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                pass
            # the probe connection sent nothing; give the server a moment to drop it
            time.sleep(0.05)
            return proc
        except OSError:
            if proc.poll() is not None:
                raise RuntimeError(f"{cmd[0]} exited with {proc.returncode}; see {log}")
            time.sleep(0.05)
    proc.terminate()
    raise RuntimeError(f"{cmd[0]} did not listen on {port}")


def stop_server(proc) -> None:
    if proc is None:
        return
    proc.terminate()
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def median_result(fn, p, z0, repeats: int):
    walls, owns, r = [], [], None
    for _ in range(repeats):
        r = fn(p, z0)
        walls.append(r["wall_ms"])
        owns.append(r["own_ms"])
    r = dict(r)
    r["wall_ms"], r["own_ms"] = float(np.median(walls)), float(np.median(owns))
    return r


def pairwise(a, b, P, Z, repeats: int, label: str):
    """Alternate a and b instance by instance (a first on even instances)."""
    ra, rb = [], []
    t0 = time.perf_counter()
    for i, (p, z) in enumerate(zip(P, Z)):
        if i % 2 == 0:
            ra.append(median_result(a.solve, p, z, repeats))
            rb.append(median_result(b.solve, p, z, repeats))
        else:
            rb.append(median_result(b.solve, p, z, repeats))
            ra.append(median_result(a.solve, p, z, repeats))
        if (i + 1) % 100 == 0:
            print(f"  {label}: {i + 1}/{len(P)} ({time.perf_counter() - t0:.0f} s)", flush=True)
    return ra, rb


def native(ours_exe: Path, open_exe: Path, P, Z, repeats: int, passes: int, tmp: Path):
    inst = tmp / "instances.bin"
    write_bin(inst, P, Z)
    runs = {"ours": [], "open": []}
    for k in range(passes):
        order = [("ours", ours_exe), ("open", open_exe)] if k % 2 == 0 else [("open", open_exe), ("ours", ours_exe)]
        for name, exe in order:
            out = tmp / f"{name}_{k}.txt"
            subprocess.run([str(exe), str(inst), str(out), str(repeats)], check=True)
            runs[name].append(read_driver_out(out, name == "ours"))
    res = {}
    for name, rr in runs.items():
        last = rr[-1]
        for i, r in enumerate(last):
            r["wall_ms"] = float(np.median([x[i]["wall_ms"] for x in rr]))
            r["own_ms"] = float(np.median([x[i]["own_ms"] for x in rr]))
        res[name] = last
    return res["ours"], res["open"]


#: the solve call of each driver: callgrind counts only inside it (no file I/O or formatting)
SOLVE_FUNCTION = {"ours": "uav_nav_solve", "open": "uav_nav_open::solve*"}


def callgrind_ir(exe: Path, inst: Path, tmp: Path, tag: str, toggle: str) -> int:
    out = tmp / f"cg_{tag}.out"
    cmd = ["valgrind", "--tool=callgrind", f"--toggle-collect={toggle}", f"--callgrind-out-file={out}",
           str(exe), str(inst), str(tmp / f"cg_{tag}.txt"), "1"]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    for line in out.read_text().splitlines():
        if line.startswith("summary:") or line.startswith("totals:"):
            return int(line.split()[1])
    raise RuntimeError(f"no totals in {out}")


def instructions(ours_exe, open_exe, P, Z, idx, tmp: Path):
    """Callgrind instruction counts inside the solve call, instance by instance."""
    out = {}
    for name, exe in (("ours", ours_exe), ("open", open_exe)):
        per, inner = [], []
        for i in idx:
            one = tmp / f"cg_one_{i}.bin"
            write_bin(one, P[[i]], Z[[i]])
            per.append(callgrind_ir(exe, one, tmp, f"{name}_one", SOLVE_FUNCTION[name]))
            inner.append(read_driver_out(tmp / f"cg_{name}_one.txt", name == "ours")[0]["inner"])
        out[name] = {"instructions_per_solve": float(np.mean(per)), "per_instance": per, "inner": inner,
                     "counted_function": SOLVE_FUNCTION[name], "inner_iterations": int(sum(inner)),
                     "instructions_per_inner_iteration": float(sum(per)) / max(1, sum(inner))}
    ratios = np.array(out["open"]["per_instance"], float) / np.array(out["ours"]["per_instance"], float)
    out["ratio_open_over_ours"] = out["open"]["instructions_per_solve"] / out["ours"]["instructions_per_solve"]
    out["ratio_per_instance"] = ratios.tolist()
    out["ratio_per_instance_median"] = float(np.median(ratios))
    out["ratio_per_instance_min_max"] = [float(ratios.min()), float(ratios.max())]
    out["instances"] = [int(i) for i in idx]
    return out


def icache(ours_exe, open_exe, P, Z, idx, tmp: Path):
    """cachegrind's simulated I1/D1 figures for a whole driver run on instances idx (I/O included)."""
    inst = tmp / "cache.bin"
    write_bin(inst, P[idx], Z[idx])
    out = {}
    for name, exe in (("ours", ours_exe), ("open", open_exe)):
        r = subprocess.run(["valgrind", "--tool=cachegrind", "--cache-sim=yes", "--cachegrind-out-file=/dev/null",
                            str(exe), str(inst), str(tmp / f"cache_{name}.txt"), "1"], capture_output=True, text=True)
        d = {}
        for line in r.stderr.splitlines():
            t = " ".join(line.split("==", 2)[-1].split())
            for key, label in (("I refs:", "I_refs"), ("I1 misses:", "I1_misses"), ("D refs:", "D_refs"),
                               ("D1 misses:", "D1_misses")):
                if t.startswith(key):
                    d[label] = int(t[len(key):].split()[0].replace(",", ""))
        if "I_refs" in d and "I1_misses" in d:
            d["I1_miss_rate"] = d["I1_misses"] / d["I_refs"]
        out[name] = d
    out["instances"] = [int(i) for i in idx]
    return out


# ----------------------------------------------------------------------------- quality
def quality(yard, P, ours_rows, open_rows):
    """Evaluate both solutions with our evaluate(); q = our penalty, c/2 for OpEn."""
    q_rows = []
    for p, a, b in zip(P, ours_rows, open_rows):
        Ja, _, Ga = yard.evaluate(p, a["z"])
        Jb, _, Gb = yard.evaluate(p, b["z"])
        ga, gb = float(np.linalg.norm(Ga)), float(np.linalg.norm(Gb))
        qa, qb = a["penalty"], b["penalty"] / 2.0
        psi_a = Ja + qa * ga * ga
        psi_b = Jb + qb * gb * gb if np.isfinite(qb) else float("nan")
        cost_ok = psi_a <= psi_b + 1e-3 * abs(psi_b)
        g_ok = ga <= TOL_G or ga <= gb
        J_ok = Ja <= Jb + 1e-3 * abs(Jb)
        q_rows.append({"J_ours": Ja, "J_open": Jb, "G_ours": ga, "G_open": gb, "psi_ours": psi_a,
                       "psi_open": psi_b, "q_ours": qa, "q_open": qb,
                       "at_least_as_good": bool(cost_ok and g_ok),
                       "at_least_as_good_J": bool(J_ok and g_ok),
                       "du0": float(np.max(np.abs(a["z"][:3] - b["z"][:3])))})
    return q_rows


# ----------------------------------------------------------------------------- report
def side(rows, key):
    return [r[key] for r in rows]


def timing_block(ours_rows, open_rows, key, sel):
    a = np.array([ours_rows[i][key] for i in sel], float)
    b = np.array([open_rows[i][key] for i in sel], float)
    ok = np.isfinite(a) & np.isfinite(b) & (a > 0)
    ratio = b[ok] / a[ok]
    return {"ours": dist(a[ok]), "open": dist(b[ok]),
            "ratio_open_over_ours": {"median": pct(ratio, 50), "p10": pct(ratio, 10), "p90": pct(ratio, 90)},
            "ratio_of_p99": pct(b[ok], 99) / pct(a[ok], 99), "ratio_of_medians": pct(b[ok], 50) / pct(a[ok], 50),
            "n": int(ok.sum())}


def iter_block(ours_rows, open_rows, sel):
    def d(rows, k):
        v = np.array([rows[i][k] for i in sel], float)
        return {"median": pct(v, 50), "mean": float(np.mean(v)), "p95": pct(v, 95), "max": float(np.max(v))}
    out = {"ours": {"outer": d(ours_rows, "outer"), "inner": d(ours_rows, "inner"),
                    "gradient_evaluations": d(ours_rows, "grads"), "cost_evaluations": d(ours_rows, "costs")},
           "open": {"outer": d(open_rows, "outer"), "inner": d(open_rows, "inner")}}
    st = {}
    for name, rows in (("ours", ours_rows), ("open", open_rows)):
        c = {}
        for i in sel:
            c[rows[i]["status"]] = c.get(rows[i]["status"], 0) + 1
        st[name] = c
    out["status"] = st
    ia = np.array([ours_rows[i]["inner"] for i in sel], float)
    ib = np.array([open_rows[i]["inner"] for i in sel], float)
    out["inner_more_than_open_fraction"] = float(np.mean(ia > ib))
    out["inner_ratio_open_over_ours_median"] = pct(ib / np.maximum(ia, 1), 50)
    return out


def fmt(x, nd=3):
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "-"
    if isinstance(x, (int, np.integer)):
        return str(x)
    return f"{x:.{nd}g}" if abs(x) >= 1e-3 or x == 0 else f"{x:.2e}"


def markdown(res) -> str:
    L = []
    L.append("# Our solver against OpEn, side by side (flagship, shared instance set)")
    L.append("")
    m = res["machine"]
    L.append(f"Machine: {m['cpu']}, {m['cores']} cores; our solver {m['git']}; OpEn: opengen "
             f"{res['open']['opengen']}, optimization_engine {res['open']['crate']} (release). "
             f"Instances: {res['instances']['n']} ({res['instances']['closed_loop']} closed-loop steps of "
             f"{', '.join(res['instances']['scenarios'])}; {res['instances']['cold']} seeded cold starts), "
             f"{res['repeats']} solves per instance and method, median. Times in ms.")
    L.append("")
    for key, title in (("inprocess", "In process, pair by pair (ours: ctypes binding; OpEn: its Python bindings)"),
                       ("native", "Native drivers, no Python (C driver on our static library; Rust driver on OpEn's crate)"),
                       ("tcp", "TCP round trip on loopback, pair by pair (both servers, JSON, one request per connection)")):
        blk = res["timing"].get(key)
        if not blk:
            continue
        L.append(f"## {title}")
        L.append("")
        L.append("| set | clock | ours median | p95 | p99 | max | OpEn median | p95 | p99 | max | "
                 "ratio OpEn/ours median | p10 | p90 | ratio of p99s |")
        L.append("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for sset in ("all", "closed_loop", "cold"):
            for clock in ("own", "outside"):
                b = blk.get(sset, {}).get(clock)
                if not b:
                    continue
                o, q, r = b["ours"], b["open"], b["ratio_open_over_ours"]
                L.append(f"| {sset} ({b['n']}) | {clock} | {fmt(o['median'])} | {fmt(o['p95'])} | {fmt(o['p99'])} | "
                         f"{fmt(o['max'])} | {fmt(q['median'])} | {fmt(q['p95'])} | {fmt(q['p99'])} | {fmt(q['max'])} | "
                         f"**{fmt(r['median'])}** | {fmt(r['p10'])} | {fmt(r['p90'])} | {fmt(b['ratio_of_p99'])} |")
        L.append("")
    it = res["iterations"]
    L.append("## Iterations (source: " + res["iterations_source"] + ")")
    L.append("")
    L.append("| set | solver | outer median / mean / max | inner median / mean / p95 / max | gradient evals median / mean | statuses |")
    L.append("|---|---|---|---|---|---|")
    for sset in ("all", "closed_loop", "cold"):
        b = it.get(sset)
        if not b:
            continue
        for name in ("ours", "open"):
            x = b[name]
            ge = x.get("gradient_evaluations")
            ges = f"{fmt(ge['median'])} / {fmt(ge['mean'])}" if ge else "n/a (not reported by OpEn)"
            st = ", ".join(f"{k} {v}" for k, v in sorted(b["status"][name].items()))
            L.append(f"| {sset} | {name} | {fmt(x['outer']['median'])} / {fmt(x['outer']['mean'])} / "
                     f"{fmt(x['outer']['max'])} | {fmt(x['inner']['median'])} / {fmt(x['inner']['mean'])} / "
                     f"{fmt(x['inner']['p95'])} / {fmt(x['inner']['max'])} | {ges} | {st} |")
        L.append(f"| {sset} | | ours needs more inner iterations than OpEn on {100 * b['inner_more_than_open_fraction']:.1f}% "
                 f"of instances; median ratio of inner iterations OpEn/ours {fmt(b['inner_ratio_open_over_ours_median'])} | | | |")
    L.append("")
    qq = res["quality"]
    L.append("## Solution quality (both evaluated with our evaluate(): psi = J + q||G||^2 at each one's final q)")
    L.append("")
    L.append("| set | ours at least as good (psi within 0.1% or lower, and ||G|| <= 1e-3 or <= OpEn's) | "
             "same with J instead of psi | median psi ours | median psi OpEn | max ||G|| ours | max ||G|| OpEn | "
             "||G|| > 1e-3: ours / OpEn | median |u0 ours - u0 OpEn|inf | max |")
    L.append("|---|---|---|---|---|---|---|---|---|---|")
    for sset in ("all", "closed_loop", "cold"):
        b = qq.get(sset)
        if not b:
            continue
        L.append(f"| {sset} | **{100 * b['at_least_as_good']:.1f}%** | {100 * b['at_least_as_good_J']:.1f}% | "
                 f"{fmt(b['psi_ours_median'])} | {fmt(b['psi_open_median'])} | {fmt(b['G_ours_max'])} | "
                 f"{fmt(b['G_open_max'])} | {b['G_over_tol_ours']} / {b['G_over_tol_open']} | "
                 f"{fmt(b['du0_median'])} | {fmt(b['du0_max'])} |")
    L.append("")
    ins = res.get("instructions")
    if ins:
        L.append(f"## Instructions per solve (callgrind inside the solve call, {len(ins['instances'])} closed-loop "
                 f"instances spread over the set, native drivers, no time budget)")
        L.append("")
        L.append("| solver | instructions per solve | per inner iteration | inner iterations (sum) |")
        L.append("|---|---|---|---|")
        for name in ("ours", "open"):
            x = ins[name]
            L.append(f"| {name} | {x['instructions_per_solve'] / 1e6:.2f} M | {x['instructions_per_inner_iteration'] / 1e3:.0f} k | "
                     f"{x['inner_iterations']} |")
        L.append(f"| OpEn / ours, mean per solve | **{ins['ratio_open_over_ours']:.2f}x** | | |")
        lo, hi = ins["ratio_per_instance_min_max"]
        L.append(f"| OpEn / ours, per instance: median (min, max) | {ins['ratio_per_instance_median']:.2f}x "
                 f"({lo:.2f}, {hi:.2f}) | | |")
        L.append("")
        L.append("| instance | " + " | ".join(str(i) for i in ins["instances"]) + " |")
        L.append("|---" * (len(ins["instances"]) + 1) + "|")
        L.append("| inner ours / OpEn | " + " | ".join(f"{a} / {b}" for a, b in zip(ins["ours"]["inner"], ins["open"]["inner"])) + " |")
        L.append("| M instructions ours / OpEn | " + " | ".join(
            f"{a / 1e6:.2f} / {b / 1e6:.2f}" for a, b in zip(ins["ours"]["per_instance"], ins["open"]["per_instance"])) + " |")
        L.append("")
    c = res.get("cache")
    if c and all("I1_miss_rate" in c[n] for n in ("ours", "open")):
        L.append(f"Simulated caches (cachegrind, whole driver run on instances {c['instances']}): "
                 f"I1 miss rate ours {100 * c['ours']['I1_miss_rate']:.2f}%, OpEn {100 * c['open']['I1_miss_rate']:.2f}%; "
                 f"I1 misses ours {c['ours']['I1_misses']:,}, OpEn {c['open']['I1_misses']:,}; "
                 f"data references ours {c['ours'].get('D_refs', 0) / 1e6:.1f} M, OpEn {c['open'].get('D_refs', 0) / 1e6:.1f} M.")
        L.append("")
    bt = res["build"]
    L.append("## Regenerate and rebuild")
    L.append("")
    L.append("| solver | what | seconds |")
    L.append("|---|---|---|")
    for row in bt["rows"]:
        L.append(f"| {row[0]} | {row[1]} | {fmt(row[2], 4)} |")
    if bt.get("ratio") is not None:
        L.append(f"| OpEn / ours | rebuild after one weight change | **{bt['ratio']:.0f}x** |")
    L.append("")
    L.append("## Targets")
    L.append("")
    L.append("| target | figure | met |")
    L.append("|---|---|---|")
    for t in res["targets"]:
        L.append(f"| {t['target']} | {t['figure']} | {'yes' if t['met'] else 'no'} |")
    L.append("")
    return "\n".join(L)


def subsets(inst):
    n = len(inst["p"])
    cl = [i for i in range(n) if inst["kind"][i] == "closed_loop"]
    co = [i for i in range(n) if inst["kind"][i] == "cold"]
    return {"all": list(range(n)), "closed_loop": cl, "cold": co}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--passes", type=int, default=3, help="native driver passes (alternating)")
    ap.add_argument("--limit", type=int, default=None, help="first N instances only")
    ap.add_argument("--callgrind", type=int, default=12, help="instances for callgrind (0: skip)")
    ap.add_argument("--no-tcp", action="store_true")
    ap.add_argument("--no-native", action="store_true")
    ap.add_argument("--no-inprocess", action="store_true")
    ap.add_argument("--no-rebuild", action="store_true", help="skip timing our rebuild after a weight change")
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--report", action="store_true", help="only rewrite open.md from open.json")
    a = ap.parse_args(argv)
    if a.report:
        res = json.loads((Path(a.out) / "open.json").read_text())
        md_text = markdown(res)
        (Path(a.out) / "open.md").write_text(md_text + "\n")
        print(md_text)
        return 0

    import importlib.metadata as md

    inst = load_instances(a.limit)
    P, Z = inst["p"], inst["z0"]
    sets = subsets(inst)
    print(f"{len(P)} instances ({len(sets['closed_loop'])} closed-loop, {len(sets['cold'])} cold)", flush=True)
    tmp = Path(tempfile.mkdtemp(prefix="bench_open_"))

    print("building our solver (time budget lifted) into bench/open_build/ours", flush=True)
    ours_folder, t_ours_full = build_ours(BUILD / "ours")
    ours_exe = BUILD / "ours_driver"
    subprocess.run(["cc", "-O2", "-std=c99", "-I", str(ours_folder), str(ROOT / "bench" / "open" / "ours_driver.c"),
                    str(ours_folder / "build" / "native" / "libuav_nav.a"), "-lm", "-o", str(ours_exe)], check=True)
    open_exe = TARGET / "open_driver"
    open_server = TARGET / f"tcp_iface_{OPEN_NAME}"
    if not open_exe.exists() or not open_server.exists():
        raise SystemExit("OpEn is not built: run `make bench-open` (or python bench/open/build_open.py) first")
    ours = Ours(ours_folder)
    yard = ours.s

    res = {"machine": {"cpu": cpu_model(), "cores": os.cpu_count(), "git": git_state(),
                       "date": time.strftime("%Y-%m-%d %H:%M:%S")},
           "open": {"opengen": md.version("opengen"), "crate": open_crate_version()},
           "repeats": a.repeats,
           "instances": {"n": len(P), "closed_loop": len(sets["closed_loop"]), "cold": len(sets["cold"]),
                         "scenarios": sorted(set(inst["scenario"].tolist()))},
           "timing": {}}
    rows = {}

    # in process
    if not a.no_inprocess:
        try:
            op = OpenPy()
        except Exception as e:  # the bindings did not build or do not import
            op = None
            res["inprocess_unavailable"] = f"OpEn Python bindings unavailable: {e}"
            print(res["inprocess_unavailable"], flush=True)
        if op is not None:
            print("in process, pair by pair", flush=True)
            ra, rb = pairwise(ours, op, P, Z, a.repeats, "in process")
            rows["inprocess"] = (ra, rb)

    # native drivers
    if not a.no_native:
        print("native drivers", flush=True)
        rows["native"] = native(ours_exe, open_exe, P, Z, a.repeats, a.passes, tmp)

    # TCP
    if not a.no_tcp:
        print("TCP servers", flush=True)
        po, pp = free_port(), free_port()
        srv_o = srv_p = None
        try:
            srv_o = start_server([str(ours_folder / "uav_nav_server"), "--tcp", str(po), "--udp", "0", "--quiet"],
                                 po, tmp / "ours_server.log")
            srv_p = start_server([str(open_server), "--ip", "127.0.0.1", "--port", str(pp)], pp,
                                 tmp / "open_server.log")
            rows["tcp"] = pairwise(TcpJson("ours", po), TcpJson("open", pp), P, Z, a.repeats, "tcp")
        finally:
            stop_server(srv_o)
            stop_server(srv_p)

    for key, (ra, rb) in rows.items():
        blk = {}
        for sname, sel in sets.items():
            if sel:
                blk[sname] = {"own": timing_block(ra, rb, "own_ms", sel), "outside": timing_block(ra, rb, "wall_ms", sel)}
        res["timing"][key] = blk

    # iterations and quality from the in-process run (else native)
    src = "inprocess" if "inprocess" in rows else ("native" if "native" in rows else "tcp")
    ra, rb = rows[src]
    res["iterations_source"] = {"inprocess": "in-process run", "native": "native drivers", "tcp": "TCP run"}[src]
    res["iterations"] = {s: iter_block(ra, rb, sel) for s, sel in sets.items() if sel}
    qrows = quality(yard, P, ra, rb)
    res["quality"] = {}
    for sname, sel in sets.items():
        if not sel:
            continue
        q = [qrows[i] for i in sel]
        res["quality"][sname] = {
            "at_least_as_good": float(np.mean([r["at_least_as_good"] for r in q])),
            "at_least_as_good_J": float(np.mean([r["at_least_as_good_J"] for r in q])),
            "psi_ours_median": pct([r["psi_ours"] for r in q], 50), "psi_open_median": pct([r["psi_open"] for r in q], 50),
            "G_ours_max": float(max(r["G_ours"] for r in q)), "G_open_max": float(max(r["G_open"] for r in q)),
            "G_over_tol_ours": int(sum(r["G_ours"] > TOL_G for r in q)),
            "G_over_tol_open": int(sum(r["G_open"] > TOL_G for r in q)),
            "du0_median": pct([r["du0"] for r in q], 50), "du0_max": float(max(r["du0"] for r in q)),
        }
    worse = [i for i, r in enumerate(qrows) if not r["at_least_as_good"]]
    res["quality_not_as_good"] = [{"index": i, "kind": str(inst["kind"][i]), "scenario": str(inst["scenario"][i]),
                                   "step": int(inst["step"][i]), **{k: v for k, v in qrows[i].items()},
                                   "inner_ours": ra[i]["inner"], "inner_open": rb[i]["inner"],
                                   "outer_ours": ra[i]["outer"], "outer_open": rb[i]["outer"],
                                   "status_ours": ra[i]["status"], "status_open": rb[i]["status"]}
                                  for i in worse]

    # per-instance table (compact) for later analysis
    res["per_instance"] = {key: {"ours": {k: [r[k] for r in ra_] for k in ("own_ms", "wall_ms", "outer", "inner", "status")},
                                 "open": {k: [r[k] for r in rb_] for k in ("own_ms", "wall_ms", "outer", "inner", "status")}}
                           for key, (ra_, rb_) in rows.items()}
    res["per_instance"]["quality"] = {k: [r[k] for r in qrows] for k in ("psi_ours", "psi_open", "G_ours", "G_open", "du0")}

    # instructions
    if a.callgrind and not a.no_native:
        cl = sets["closed_loop"]
        k = min(a.callgrind, len(cl))
        idx = np.array([cl[int(j)] for j in np.linspace(0, len(cl) - 1, k)])
        print(f"callgrind on instances {idx.tolist()}", flush=True)
        res["instructions"] = instructions(ours_exe, open_exe, P, Z, idx, tmp)
        res["cache"] = icache(ours_exe, open_exe, P, Z, idx[:4], tmp)

    # build times
    rows_b = [("ours", "generate + compile into bench/open_build/ours (codegen.build; unchanged objects may be reused)",
               t_ours_full)]
    t_ours_re = None
    if not a.no_rebuild:
        import uav_nav
        w = {k: list(v) for k, v in uav_nav.WEIGHTS.items()}
        w["Qx"][0] *= 1.5
        _, t_ours_re = build_ours(tmp / "ours_tuned", tuning=w)
        rows_b.append(("ours", "regenerate + rebuild after one weight change (Qx[0] x 1.5)", t_ours_re))
    t_open = t_open_re = None
    hist_file = BUILD / "build_history.json"
    if hist_file.exists():
        runs = [r for r in json.loads(hist_file.read_text()) if not r.get("tuning")]
        full = max(runs, key=lambda r: r.get("cargo_main_s", 0))  # the run that compiled the C
        last = runs[-1]
        t_open = full.get("generate_s", 0) + full.get("cargo_main_s", 0) + last.get("cargo_tcp_s", 0)
        rows_b.append(("OpEn", f"generate ({full.get('generate_s', 0):.1f} s) + cargo build --release of the solver "
                               f"crate ({full.get('cargo_main_s', 0):.0f} s, {full.get('jobs', '?')} jobs) + TCP server "
                               f"reusing it ({last.get('cargo_tcp_s', 0):.1f} s)", t_open))
        for k2, what in (("cargo_driver_s", "cargo build of the callgrind driver (reuses the solver crate)"),
                         ("cargo_python_s", "cargo build of the Python bindings (reuses the solver crate)")):
            if k2 in last:
                rows_b.append(("OpEn", what, last[k2]))
    rb_file = BUILD / "rebuild" / "build_times.json"
    if rb_file.exists():
        rbt = json.loads(rb_file.read_text())
        t_open_re = rbt.get("generate_s", 0) + rbt.get("cargo_main_s", 0) + rbt.get("cargo_tcp_s", 0)
        rows_b.append(("OpEn", "regenerate + rebuild (solver crate + TCP server) after one weight change "
                               "(Qx[0] x 1.5), measured", t_open_re))
    ref = t_open_re if t_open_re is not None else t_open
    res["build"] = {"rows": rows_b, "ours_rebuild_s": t_ours_re, "open_build_s": t_open, "open_rebuild_s": t_open_re,
                    "ratio": (ref / t_ours_re) if (ref and t_ours_re) else None,
                    "open_rebuild_is_estimate": t_open_re is None}

    # targets
    tg = []
    main_key = "inprocess" if "inprocess" in res["timing"] else ("native" if "native" in res["timing"] else "tcp")
    for key in [main_key] + [k for k in res["timing"] if k != main_key]:
        for clock in ("outside", "own"):
            b = res["timing"][key]["closed_loop"][clock] if "closed_loop" in res["timing"][key] else None
            if not b:
                continue
            tg.append({"target": f"median speed-up >= 3x, closed loop ({key}, {clock} clock)",
                       "figure": f"{b['ratio_open_over_ours']['median']:.2f}x", "met": b["ratio_open_over_ours"]["median"] >= 3})
            tg.append({"target": f"speed-up >= 2x at p99, closed loop ({key}, {clock} clock; ratio of p99s)",
                       "figure": f"{b['ratio_of_p99']:.2f}x", "met": b["ratio_of_p99"] >= 2})
    if "instructions" in res:
        r = res["instructions"]["ratio_open_over_ours"]
        tg.append({"target": ">= 3x fewer instructions per solve (mean over the callgrind subset)",
                   "figure": f"{r:.2f}x (per-instance median {res['instructions']['ratio_per_instance_median']:.2f}x)",
                   "met": r >= 3})
    qa = res["quality"]["all"]["at_least_as_good"]
    tg.append({"target": "ours at least as good on >= 95% of instances", "figure": f"{100 * qa:.1f}%", "met": qa >= 0.95})
    if res["build"]["ratio"] is not None:
        r = res["build"]["ratio"]
        tg.append({"target": "regenerate + rebuild >= 10x faster" + (" (OpEn: full build time)" if t_open_re is None else ""),
                   "figure": f"{r:.0f}x", "met": r >= 10})
    res["targets"] = tg
    res["main_timing"] = main_key

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "open.json").write_text(json.dumps(res, indent=1, default=float))
    md_text = markdown(res)
    (out / "open.md").write_text(md_text + "\n")
    print(md_text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
