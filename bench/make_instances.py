"""The instance set shared by the OpEn comparison: bench/data/instances.npz.

* closed-loop traces of the paper's three scenarios (cylinder, two_walls, opening), flown by
  sim's loop with ideal perception and our flagship solver with the time budget lifted; at every
  step the parameter vector and the shifted warm start handed to the solver are recorded (the
  solver object given to sim is wrapped, sim itself is unchanged);
* seeded cold starts: random states around each scenario's path, obstacles selected and packed
  by sim's own functions, initial guess hover on every stage; a few of them are drawn 3.5 to 6 m
  to the side so that no obstacle is in range (the closed-loop traces have obstacles in range at
  almost every step, and out of range slots at all of them).

    python bench/make_instances.py [--out bench/data/instances.npz] [--cold 20] [--seed 7]

Arrays: p (n, 77), z0 (n, 120), kind (n,) "closed_loop" | "cold", scenario (n,), step (n,)
(-1 for cold starts), n_circles, n_segments (obstacles in range, packed), plus meta (JSON).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

SCENARIOS = ("cylinder", "two_walls", "opening")


class Recorder:
    """Looks like a loaded solver to sim; records every (p, initial_guess) it is asked to solve."""

    def __init__(self, solver):
        self.solver = solver
        self.manifest = solver.manifest
        self.records = []

    def solve(self, p, initial_guess=None, **kw):
        self.records.append((np.array(p, dtype=float), np.array(initial_guess, dtype=float)))
        return self.solver.solve(p, initial_guess=initial_guess, **kw)

    def __getattr__(self, name):
        return getattr(self.solver, name)


def closed_loop(solver, name: str):
    import sim

    scn = sim.load_scenario(ROOT / "scenarios" / f"{name}.json")
    rec = Recorder(solver)
    res = sim.run_scenario(scn, sim.RunConfig(controller="nmpc", perception="ideal"), solvers={"nav": rec})
    return rec.records, res.summary


def cold_starts(name: str, count: int, rng: np.random.Generator, layout, n_c: int, n_s: int,
                free: bool = False):
    import sim
    from sim.perception import Obstacles, select_obstacles

    scn = sim.load_scenario(ROOT / "scenarios" / f"{name}.json")
    obstacles = Obstacles.from_scene(scn.scene)
    start, goal = np.asarray(scn.start, float), np.asarray(scn.goal, float)
    xref = np.concatenate([goal, np.zeros(5)])
    hover = np.array([9.81, 0.0, 0.0])
    out = []
    while len(out) < count:
        s = rng.uniform(-0.05, 1.0)
        dy = rng.uniform(-1.0, 1.0) if not free else rng.choice([-1.0, 1.0]) * rng.uniform(3.5, 6.0)
        pos = start + s * (goal - start) + np.array([0.0, dy, rng.uniform(-0.3, 0.3)])
        vel = np.array([rng.uniform(0.0, 1.5), rng.uniform(-0.5, 0.5), rng.uniform(-0.2, 0.2)])
        ang = rng.uniform(-0.1, 0.1, 2)
        x0 = np.concatenate([pos, vel, ang])
        circ, seg = select_obstacles(x0[:2], obstacles, n_c, n_s)
        p = layout.pack(x0=x0, xref=xref, uref=hover, uprev=hover, circles=circ, segments=seg)
        if free and sum(count_in_range(np.asarray(p, float), layout)) > 0:
            continue  # an obstacle is in range: draw again
        out.append((np.asarray(p, float), np.tile(hover, 40)))
    return out


def count_in_range(p: np.ndarray, layout) -> tuple:
    """Circles with r > 0 and segments not in the far-away parking spot."""
    c = p[22:37].reshape(5, 3)
    s = p[37:77].reshape(10, 4)
    return int(np.sum(c[:, 2] > 0)), int(np.sum(np.abs(s[:, 0]) < 999.0))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(ROOT / "bench" / "data" / "instances.npz"))
    ap.add_argument("--cold", type=int, default=20, help="cold starts per scenario")
    ap.add_argument("--free", type=int, default=5,
                    help="cold starts per scenario with every obstacle out of range")
    ap.add_argument("--seed", type=int, default=7)
    a = ap.parse_args(argv)

    import sim
    from sim.perception import ParameterLayout

    solver = sim.load_solver("nav")
    solver.set_settings(time_budget_ms=0)
    layout = ParameterLayout.from_manifest(solver.manifest)
    rng = np.random.default_rng(a.seed)
    P, Z, kind, scen, step, nc, ns = [], [], [], [], [], [], []
    summaries = {}
    for name in SCENARIOS:
        recs, summ = closed_loop(solver, name)
        summaries[name] = {k: summ[k] for k in ("reached", "time_to_goal_s", "min_clearance_m", "steps", "ended")}
        print(f"{name}: {len(recs)} closed-loop steps, {summaries[name]}", flush=True)
        for k, (p, z) in enumerate(recs):
            c, s = count_in_range(p, layout)
            P.append(p); Z.append(z); kind.append("closed_loop"); scen.append(name); step.append(k)
            nc.append(c); ns.append(s)
    for name in SCENARIOS:
        for p, z in cold_starts(name, a.cold, rng, layout, 5, 10):
            c, s = count_in_range(p, layout)
            P.append(p); Z.append(z); kind.append("cold"); scen.append(name); step.append(-1)
            nc.append(c); ns.append(s)
        for p, z in cold_starts(name, a.free, rng, layout, 5, 10, free=True):
            P.append(p); Z.append(z); kind.append("cold"); scen.append(name); step.append(-1)
            nc.append(0); ns.append(0)
    meta = {"scenarios": list(SCENARIOS), "seed": a.seed, "cold_per_scenario": a.cold,
            "cold_free_per_scenario": a.free,
            "perception": "ideal", "solver": "generated/uav_nav, time_budget_ms=0",
            "closed_loop_summaries": summaries}
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out, p=np.array(P), z0=np.array(Z), kind=np.array(kind), scenario=np.array(scen),
                        step=np.array(step), n_circles=np.array(nc), n_segments=np.array(ns),
                        meta=np.array(json.dumps(meta)))
    n_obs = sum(1 for c, s in zip(nc, ns) if c + s > 0)
    print(f"wrote {out}: {len(P)} instances ({kind.count('closed_loop')} closed-loop, {kind.count('cold')} cold; "
          f"{n_obs} with obstacles in range), {out.stat().st_size / 1024:.0f} KiB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
