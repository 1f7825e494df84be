"""A digest of every output bit of the flagship's and the NLP example's solves, to compare two commits.

    python bench/solve_digest.py [--out DIR]

Builds examples/uav_nav.py and examples/nlp.py into DIR (a temporary folder by default), lifts the
time budget (so no result depends on the machine's speed), solves each self-test instance three
times in a row (cold, then warm-started) and prints per solver one SHA-256 over the statuses,
iteration and evaluation counts, costs, residuals and the solutions' and multipliers' bytes. Two
commits whose generated C solves to the same bits print the same digests.
"""
from __future__ import annotations

import argparse
import hashlib
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

import codegen  # noqa: E402

FIELDS = ("exit_status", "num_outer_iterations", "num_inner_iterations", "cost", "psi", "penalty",
          "max_violation", "stationarity", "complementarity", "f2_norm", "last_problem_norm_fpr",
          "delta_y_norm_over_c", "num_gradient_evaluations", "num_cost_evaluations", "constraints_met")


def digest(folder: Path) -> str:
    """SHA-256 over three successive solves of each of the folder's self-test instances."""
    s = codegen.load(folder)
    s.set_settings(time_budget_ms=0.0)
    h = hashlib.sha256()
    for p in s.manifest["instances"]:
        for _ in range(3):
            r = s.solve(p)
            h.update(repr([getattr(r, f) for f in FIELDS]).encode())
            h.update(r.solution.tobytes())
            h.update(np.asarray(r.lagrange_multipliers, dtype=float).tobytes())
    return h.hexdigest()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", help="build folder (default: a temporary one)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="solve-digest-") as tmp:
        out = Path(a.out or tmp)
        for example in ("uav_nav", "nlp"):
            subprocess.run([sys.executable, "-m", "codegen", "build", str(ROOT / "examples" / f"{example}.py"),
                            "--out", str(out), "--quiet"], check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
        for m in sorted(out.glob("*/manifest.json")):
            print(f"{m.parent.name} {digest(m.parent)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
