"""The stand-in solver of the closed-loop tests (no generated code: a PD law with the API of
codegen.load) and the scenarios' folder."""
from __future__ import annotations

import types

import numpy as np

from support import ROOT

SCEN = ROOT / "scenarios"


class FakeSolver:
    """Stand-in with the codegen.load API: a PD law towards xref, the same input on every stage."""

    def __init__(self, n_circles=5, n_segments=10, hover_only=False):
        blocks, off = [], 0
        for name, size in (("x0", 8), ("xref", 8), ("uref", 3), ("uprev", 3),
                           ("circles", 3 * n_circles), ("segments", 4 * n_segments)):
            blocks.append({"name": name, "offset": off, "size": size})
            off += size
        self.manifest = {"nz": 120, "np": off, "nx": 8, "nu": 3, "N": 40, "Ts": 0.05, "parameters": blocks}
        self.hover_only = hover_only
        self.calls = []

    def solve(self, p, initial_guess=None):
        self.calls.append((np.array(p), None if initial_guess is None else np.array(initial_guess)))
        x, xref = p[:8], p[8:16]
        u = np.array([9.81, 0.0, 0.0])
        if not self.hover_only:
            e = xref[:3] - x[:3]
            u[2] = np.clip(0.3 * e[0] - 0.6 * x[3], -0.2, 0.2)
            u[1] = np.clip(-(0.3 * e[1] - 0.6 * x[4]), -0.2, 0.2)
            u[0] = 9.81 + 2.0 * e[2] - 2.0 * x[5]
        return types.SimpleNamespace(solution=np.tile(u, 40), exit_status="Converged", cost=1.0, f2_norm=0.0,
                                     last_problem_norm_fpr=1e-5, solve_time_ms=0.1, num_outer_iterations=1,
                                     num_inner_iterations=3, penalty=1e3)
