"""Which settings give what accuracy, and which rate-limit handling is faster: a table.

For the crane and the bicycle (examples/, 20 seeded cold starts each, no time budget) and four
published NLPs (Rosenbrock from (-1.2, 1); Hock-Schittkowski 35, 71, 76 from the book's starts),
per setting: the share of solves ending Converged, the share whose constraints numpy finds met
(OCPs: within the constraint tolerance, by the example's own rollout), the median and largest
relative cost gap to IPOPT (hard constraints, the same discretisation, tolerance 1e-12), the
median inner iterations and the median solve time on the solver's own clock.

    .venv/bin/python bench/bench_settings.py [--only crane,bicycle,nlp]   # 5-10 minutes
"""
from __future__ import annotations

import sys
import tempfile
from pathlib import Path
from typing import Callable, Dict, List, Tuple

import casadi as ca
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "examples")]

import codegen  # noqa: E402
from codegen.sets import Rectangle  # noqa: E402

N_INST = 20


def ipopt(fp) -> Callable:
    """IPOPT on J(z, p) over the input box, with h <= 0 (equalities = 0), the exact rate chains
    and the input sets as hard constraints."""
    H = fp.horizon_functions()
    z, p = ca.SX.sym("z", fp.nz), ca.SX.sym("p", fp.np)
    g = ca.vertcat(H["h"](z, p), H["rate"](z, p), H["sets"](z, p))
    eq = np.array(list(H["is_eq"]) + [0] * (g.shape[0] - len(H["is_eq"])), dtype=bool)
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-12, "ipopt.max_iter": 3000,
            "ipopt.sb": "yes", "ipopt.constr_viol_tol": 1e-10}
    S = ca.nlpsol("ref", "ipopt", {"x": z, "p": p, "f": H["J"](z, p), "g": g}, opts)
    lbx, ubx = np.array(fp.lower * fp.N), np.array(fp.upper * fp.N)

    def solve(pv, z0):
        sol = S(x0=z0, p=pv, lbg=np.where(eq, 0.0, -np.inf), ubg=np.zeros(eq.size), lbx=lbx, ubx=ubx)
        return float(sol["f"]) if S.stats()["success"] else float("nan")
    return solve


def hs_problems() -> Dict[str, Tuple[Callable[[], codegen.Nlp], float]]:
    def rosen():
        n = codegen.Nlp("b_rosen", nz=2)
        n.cost(lambda z, p: (1 - z[0]) ** 2 + 100 * (z[1] - z[0] ** 2) ** 2)
        return n.initial_guess([-1.2, 1.0])

    def hs035():
        n = codegen.Nlp("b_hs035", nz=3)
        n.cost(lambda z, p: 9 - 8 * z[0] - 6 * z[1] - 4 * z[2] + 2 * z[0] ** 2 + 2 * z[1] ** 2 + z[2] ** 2
               + 2 * z[0] * z[1] + 2 * z[0] * z[2])
        n.decision_set(Rectangle([0.0] * 3, [ca.inf] * 3))
        n.inequalities(lambda z, p: z[0] + z[1] + 2 * z[2] - 3)
        return n.initial_guess([0.5] * 3)

    def hs071():
        n = codegen.Nlp("b_hs071", nz=4)
        n.cost(lambda z, p: z[0] * z[3] * (z[0] + z[1] + z[2]) + z[2])
        n.decision_set(Rectangle([1.0] * 4, [5.0] * 4))
        n.inequalities(lambda z, p: 25 - z[0] * z[1] * z[2] * z[3])
        n.equalities(lambda z, p: ca.sumsqr(z) - 40)
        return n.initial_guess([1, 5, 5, 1])

    def hs076():
        n = codegen.Nlp("b_hs076", nz=4)
        n.cost(lambda z, p: z[0] ** 2 + 0.5 * z[1] ** 2 + z[2] ** 2 + 0.5 * z[3] ** 2 - z[0] * z[2] + z[2] * z[3]
               - z[0] - 3 * z[1] + z[2] - z[3])
        n.decision_set(Rectangle([0.0] * 4, [ca.inf] * 4))
        n.inequalities(lambda z, p: ca.vertcat(z[0] + 2 * z[1] + z[2] + z[3] - 5, 3 * z[0] + z[1] + 2 * z[2] - z[3] - 4,
                                               1.5 - z[1] - 4 * z[2]))
        return n.initial_guess([0.5] * 4)
    return {"rosenbrock": (rosen, 0.0), "hs035": (hs035, 1.0 / 9.0), "hs071": (hs071, 17.0140173),
            "hs076": (hs076, -4.681818181)}


def row(name: str, label: str, res: List, gaps: List[float], met: List[bool]) -> str:
    conv = sum(r.exit_status == "Converged" for r in res)
    g = np.array(gaps)
    return (f"{name:10s} {label:34s} {conv:3d}/{len(res):<3d} {sum(met):3d}/{len(met):<3d} "
            f"{np.nanmedian(g):9.1e} {np.nanmax(g):9.1e} {np.median([r.num_inner_iterations for r in res]):8.0f} "
            f"{np.median([r.solve_time_ms for r in res]):8.3f}")


def main() -> None:
    import argparse
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", default="crane,bicycle,nlp", help="comma-separated: crane, bicycle, nlp")
    only = set(ap.parse_args().only.split(","))
    out = Path(tempfile.mkdtemp(prefix="bench_settings_"))
    print(f"{'problem':10s} {'settings':34s} {'conv':7s} {'met':7s} {'gap med':>9s} {'gap max':>9s} "
          f"{'inner':>8s} {'ms':>8s}")
    import crane
    import bicycle
    ocp_variants = [("defaults, no budget", {}),
                    ("tolerance=1e-5", {"tolerance": 1e-5}),
                    ("tolerance=1e-7, constr 1e-5", {"tolerance": 1e-7, "constraint_tolerance": 1e-5,
                                                     "max_inner_iterations": 5000}),
                    ("rate_limits=projected", {"rate_limits": "projected"}),
                    ("projected, tolerance=1e-5", {"rate_limits": "projected", "tolerance": 1e-5})]
    for mod in [m for m in (crane, bicycle) if m.__name__ in only]:
        insts = mod.random_instances(N_INST, seed=11)
        ref = None
        for label, kw in ocp_variants:
            prob = mod.make_problem(f"b_{mod.__name__}")
            prob.settings(time_budget_ms=0, **kw)
            fp = prob.finalize()
            if ref is None:
                oracle = ipopt(fp)
                ref = [oracle(p, np.zeros(fp.nz)) for p in insts]
            s = codegen.load(codegen.build(prob, out))
            tol = fp.settings.constraint_tolerance
            res, gaps, met = [], [], []
            for p, f_ip in zip(insts, ref):
                r = s.solve(p, warm_start="none")
                res.append(r)
                gaps.append((r.cost - f_ip) / max(abs(f_ip), 1e-9))
                met.append(max(mod.violations(p, r.solution).values()) <= tol)
            print(row(mod.__name__, label, res, gaps, met), flush=True)
    nlp_variants = [("NLP defaults", {}), ("tolerance=1e-4, constr 1e-4", {"tolerance": 1e-4,
                                                                          "constraint_tolerance": 1e-4}),
                    ("tolerance=1e-9, constr 1e-9", {"tolerance": 1e-9, "constraint_tolerance": 1e-9})]
    for name, (make, fstar) in (hs_problems().items() if "nlp" in only else []):
        for label, kw in nlp_variants:
            nlp = make()
            nlp.settings(**kw)
            s = codegen.load(codegen.build(nlp, out))
            r = s.solve()
            tol = nlp.finalize().settings.constraint_tolerance
            print(row(name, label, [r], [abs(r.cost - fstar) / max(abs(fstar), 1.0)], [r.max_violation <= tol]),
                  flush=True)


if __name__ == "__main__":
    main()
