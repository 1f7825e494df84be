"""Solve a few flagship instances with obstacles in front of the UAV and print
the results and statistics (part of ``make demo``).

    python examples/solve_flagship.py [generated/uav_nav]
"""
from __future__ import annotations

import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "examples"))

import codegen  # noqa: E402
import uav_nav  # noqa: E402


def main() -> int:
    folder = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "generated" / "uav_nav"
    solver = codegen.load(folder)
    hover = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    goal = [6.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    cases = [
        ("free flight to (6, 0, 1)", dict()),
        ("cylinder r=0.3+0.4 at (1.5, 0.1)", dict(circles=[(1.5, 0.1, 0.7)])),
        ("wall (1.5,-1.5)-(1.5,-0.1)", dict(segments=[(1.5, -1.5, 1.5, -0.1)])),
        ("two walls with an opening", dict(segments=[(2.0, -3.0, 2.0, -0.6), (2.0, 0.6, 2.0, 3.0)])),
        ("cylinder and slanted wall", dict(circles=[(1.2, -0.3, 0.6)], segments=[(2.0, 0.5, 2.8, -0.9)])),
    ]
    print(f"solver {solver.name}: nz={solver.nz} np={solver.np} constraints={solver.nh}, "
          f"memory {solver.memory_bytes} bytes")
    print(f"{'instance':<36s} {'status':<24s} {'met':>5s} {'max viol.':>9s} {'outer':>5s} {'inner':>5s} "
          f"{'cost':>10s} {'ms':>7s}  u0")
    times = []
    for label, obs in cases:
        solver.reset()
        p = uav_nav.parameter(hover, goal, **obs)
        r = solver.solve(p)
        # then a warm-started re-solve, as in the closed loop
        r2 = solver.solve(p)
        times += [r.solve_time_ms, r2.solve_time_ms]
        u0 = ", ".join(f"{v:.4f}" for v in r.u0)
        print(f"{label:<36s} {r.exit_status:<24s} {'yes' if r.constraints_met else 'NO':>5s} "
              f"{r.max_violation:>9.2e} {r.num_outer_iterations:>5d} "
              f"{r.num_inner_iterations:>5d} {r.cost:>10.3f} {r.solve_time_ms:>7.3f}  ({u0})")
    print(f"solve time over {len(times)} solves (cold and warm): median {statistics.median(times):.3f} ms, "
          f"max {max(times):.3f} ms")
    print("Converged means the plan is stationary and meets every constraint (max viol.: the largest "
          "violation, in metres for obstacles and radians for rate limits, within 1e-3); any other status "
          "says what happened, 'met' says whether the plan meets its constraints anyway, and Guard* "
          "statuses mean the safety guard returned a safer plan (README, Statuses).")
    return 0


if __name__ == "__main__":
    sys.exit(main())
