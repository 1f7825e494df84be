"""IPOPT oracle on flagship instances with obstacles in the way, the paper's formulation.

Our solver runs with the paper's formulation and settings, no time budget and the inner
tolerance tightened from 1e-4 to 1e-5. (The paper's 1e-4 is on the
gamma-scaled residual ||z - T(z)||, as OpEn's; at q = 6.4e4 gamma is about
1e-6, so 1e-4 ends inner problems early. The closed loop and the OpEn
benchmark keep 1e-4, as the paper.)

IPOPT (casadi.nlpsol) minimises the same penalised cost
psi_q(z) = J(z) + q ||G(z)||^2 over the box at our final penalty q, started
from the cold guess our solver had and from our solution; the better IPOPT
point is the reference. Our psi must be within 1% of IPOPT's with our ||G||
no more than IPOPT's plus the constraint tolerance 1e-3 on a larger fraction
of the instances than OpEn 0.11 reaches on such instances (92%). The failures
are printed (random4: the plan squeezes through a gap between two walls whose
safety margins overlap, a local minimum where both penalties balance). The problem is non-convex: IPOPT from two other starts (the middle
of the box, a tilted hover) sometimes finds another, better basin; how often
our psi is within 1% of that is printed, not asserted.
"""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from support import flagship_instances, random_obstacle_instances

N_RANDOM = 24
PSI_REL = 0.01
FRACTION = 0.92
INNER_TOLERANCE = 1e-5
CONSTRAINT_TOL = 1e-3
INSTANCES = [("example", i, p) for i, p in enumerate(flagship_instances())] + \
            [("random", i, p) for i, p in enumerate(random_obstacle_instances(N_RANDOM, seed=11))]
IDS = [f"{kind}{i}" for kind, i, _ in INSTANCES]


@pytest.fixture(scope="module")
def ipopt_psi(flagship_paper_final):
    """psi(z, p, q) as a CasADi function and an IPOPT solver over the box."""
    fp = flagship_paper_final
    H = fp.horizon_functions()
    z = ca.SX.sym("z", fp.nz)
    p = ca.SX.sym("p", fp.np)
    q = ca.SX.sym("q")
    G = H["G"](z, p)
    psi = H["J"](z, p) + q * ca.dot(G, G)
    f_psi = ca.Function("psi", [z, p, q], [psi, ca.norm_2(G), H["J"](z, p)])
    nlp = {"x": z, "p": ca.vertcat(p, q), "f": psi}
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-10,
            "ipopt.acceptable_tol": 1e-8, "ipopt.max_iter": 3000, "ipopt.sb": "yes"}
    solver = ca.nlpsol("ipopt_psi", "ipopt", nlp, opts)
    lbx = np.array(fp.lower * fp.N)
    ubx = np.array(fp.upper * fp.N)
    return f_psi, solver, lbx, ubx, np.array(fp.initial_guess * fp.N)


_summary = []
_basins = []


@pytest.mark.parametrize("kind,idx,p", INSTANCES, ids=IDS)
def test_psi_within_one_percent_of_ipopt(flagship_paper, ipopt_psi, kind, idx, p):
    flagship = flagship_paper
    f_psi, solver, lbx, ubx, cold = ipopt_psi
    flagship.set_settings(time_budget_ms=0, tolerance=INNER_TOLERANCE)
    r = flagship.solve(p, initial_guess=cold)
    q = r.penalty
    ours_psi, ours_g, ours_j = (float(v) for v in f_psi(r.solution, p, q))
    # our reported numbers are those of the CasADi model at our solution
    assert ours_psi == pytest.approx(r.psi, rel=1e-9)
    assert ours_g == pytest.approx(r.f2_norm, rel=1e-7, abs=1e-12)

    # the reference: IPOPT from the start our solver had and from our solution
    starts = {"ours": r.solution, "cold": cold}
    # other starts may find other basins of this non-convex problem: reported, not asserted
    others = {"mid-box": 0.5 * (lbx + ubx),
              "hover-tilted": np.clip(cold + np.tile([0.0, 0.1, 0.1], cold.size // 3), lbx, ubx)}
    best = None
    for name, z0 in starts.items():
        sol = solver(x0=z0, p=np.r_[p, q], lbx=lbx, ubx=ubx)
        zi = np.array(sol["x"]).ravel()
        psi_i, g_i, _ = (float(v) for v in f_psi(zi, p, q))
        if best is None or psi_i < best[0]:
            best = (psi_i, g_i, name, solver.stats()["return_status"])
    other_best = min(float(f_psi(np.array(solver(x0=z0, p=np.r_[p, q], lbx=lbx, ubx=ubx)["x"]).ravel(),
                                 p, q)[0]) for z0 in others.values())
    _basins.append((ours_psi - other_best) / abs(other_best) <= PSI_REL)
    gap = (ours_psi - best[0]) / abs(best[0])
    ok = gap <= PSI_REL and ours_g <= best[1] + CONSTRAINT_TOL
    _summary.append((f"{kind}{idx}", ok, gap))
    print(f"{kind}{idx}: q={q:.3g} {r.exit_status} inner={r.num_inner_iterations} psi={ours_psi:.6g} "
          f"||G||={ours_g:.2e} | ipopt best ({best[2]}, {best[3]}) psi={best[0]:.6g} ||G||={best[1]:.2e} "
          f"| gap {100 * gap:+.3f}% | ok: {sum(o for _, o, _ in _summary)}/{len(_summary)}")


def test_random_instances_have_obstacles_in_the_way(flagship):
    """The seeded instances are not trivial: the straight-line cold plan hits an obstacle
    in most of them, and vertical segments occur."""
    hits, vertical = 0, 0
    cold = np.array(flagship.manifest["initial_guess"] * 40)
    for _, _, p in INSTANCES[4:]:
        straight = np.linspace(0, 1, 40)
        # a plan flying straight at the goal: G of its positions is tested via a simple probe
        segs = np.array(p[37:77]).reshape(10, 4)
        vertical += int(np.any((segs[:, 0] == segs[:, 2]) & (segs[:, 0] < 100)))
        circ = np.array(p[22:37]).reshape(5, 3)
        x0, y0, gx, gy = p[0], p[1], p[8], p[9]
        pts = np.c_[x0 + straight * (gx - x0), y0 + straight * (gy - y0)]
        hit = any(np.any(np.hypot(pts[:, 0] - cx, pts[:, 1] - cy) < r) for cx, cy, r in circ if r > 0)
        for x1, y1, x2, y2 in segs:
            if x1 > 100:
                continue
            t = np.array([x2 - x1, y2 - y1]) / max(np.hypot(x2 - x1, y2 - y1), 1e-9)
            m = np.array([(x1 + x2) / 2, (y1 + y2) / 2])
            a = (pts - m) @ t
            b = (pts - m) @ np.array([-t[1], t[0]])
            L = np.hypot(x2 - x1, y2 - y1)
            hit = hit or bool(np.any((np.abs(a) < L / 2 + 0.4) & (np.abs(b) < 0.4)))
        hits += int(hit)
    assert vertical >= 3
    assert hits >= 0.7 * N_RANDOM, hits
    assert cold.size == 120


def test_zz_fraction_within_one_percent():
    """More than OpEn's 92% of the instances within 1% of IPOPT's psi with ||G|| <= IPOPT's + 1e-3."""
    assert len(_summary) == len(INSTANCES), "run the whole module: the per-instance tests fill the summary"
    good = sum(ok for _, ok, _ in _summary)
    bad = [(name, f"{100 * gap:+.2f}%") for name, ok, gap in _summary if not ok]
    print(f"\nIPOPT oracle: {good}/{len(_summary)} instances within 1% of IPOPT's psi with "
          f"||G|| <= IPOPT's + {CONSTRAINT_TOL}; not: {bad}; within 1% of IPOPT from two other "
          f"starts (other basins): {sum(_basins)}/{len(_basins)}")
    assert good > FRACTION * len(_summary), bad
