"""Solver settings: the one table of defaults of the toolchain.

The generated C header renders these values; the templates hold no numbers
of their own, and the Python binding reads them back from the manifest.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, asdict
from typing import Any, Dict, Iterable, List

from .errors import ProblemError


def did_you_mean(name: str, names: Iterable[str]) -> str:
    """``"did you mean 'x'? "`` for the name closest to a misspelt one, or ``""`` when none is close."""
    import difflib

    close = difflib.get_close_matches(str(name), list(names), n=1, cutoff=0.6)
    return f"did you mean {close[0]!r}? " if close else ""


def setting_names() -> List[str]:
    """Every setting's name (the fields of :class:`SolverSettings`)."""
    return [f.name for f in fields(SolverSettings)]


@dataclass
class SolverSettings:
    """Settings of the generated solver (penalty loop and PANOC).

    Every field can be passed to :meth:`codegen.Problem.settings`.
    """

    #: Inner stop: the fixed-point residual below this; see stop_on.
    tolerance: float = 1e-3
    #: "relative_residual": ||R|| / max(1, |psi|), with ||R|| = ||z - Pi(z - gamma grad psi)|| / gamma
    #: the fixed-point residual (a projected gradient, whatever the step size), relative to the
    #: cost's scale; "residual": ||R||; "scaled_residual": gamma ||R|| (as OpEn and the paper: a small
    #: step size gamma, as on stiff or unstable dynamics, makes it pass early).
    stop_on: str = "relative_residual"
    #: Outer stop: every constraint group's largest violation below this, in the constraint's
    #: own units (metres of penetration for the obstacle helpers, input units for rate limits,
    #: the units of h for user constraints).
    constraint_tolerance: float = 1e-3
    #: Penalty q of the first outer iteration (psi = J + q ||G||^2), with initial_penalty_rule "fixed".
    initial_penalty: float = 1e3
    #: "fixed": every group starts at initial_penalty; "auto": each group's first q from the cost and
    #: violation at the start (Birgin-Martinez, as ALGENCAN and alpaqa):
    #: q_g = clamp(5 max(1, |J(z0)|) / max(1, 0.5 ||G_g(z0)||^2), 1e-8, 1e8). A q given to a solve wins.
    initial_penalty_rule: str = "fixed"
    #: "gradient": at the start of a solve each constraint entry is scaled to a unit gradient
    #: (c_i = 1 / ||grad h_i(z0)||_inf, clamped to [1e-6, 1e6]; one evaluation per entry, for NLPs
    #: and small problems); results, violations and multipliers stay in the user's units.
    #: "variables": the decision variables are scaled by the start's magnitude, z = d z~ with
    #: d_i = max(1, |z0_i|), when the decision set is a box (exact: a box stays a box; with any
    #: other set the variables are not scaled); the answer is in the user's units, the reported
    #: stationarity in the scaled variables. "all": both. "none".
    scaling: str = "none"
    #: q <- penalty_factor * q between outer iterations, for the groups still violated.
    penalty_factor: float = 4.0
    #: A violated group keeps its q when its violation fell below this fraction of the previous
    #: outer iteration's (the multipliers are doing the work); 0: always grow.
    sufficient_decrease: float = 0.25
    #: Outer iterations at most; the time budget bounds them too.
    max_outer_iterations: int = 30
    #: "violated": only the violated groups' penalties grow; "all": every group's penalty grows
    #: while any group is violated (one schedule, as the paper).
    penalty_update: str = "violated"
    #: Rate limits: "projected" (exactly: z is projected onto the box-and-rate-limited chain of
    #: each input) or "penalty" (penalised entries [du - r]+, as the paper).
    rate_limits: str = "penalty"
    #: PANOC iterations per outer iteration at most.
    max_inner_iterations: int = 500
    #: L-BFGS memory (pairs); the workspace is sized for it.
    lbfgs_memory: int = 10
    #: PANOC's direction: "lbfgs" (quasi-Newton from the last pairs; cheap per iteration, fast when
    #: warm-started) or "gauss-newton" (a second-order step of the inner problem on the inputs the
    #: projection leaves free, by a Riccati recursion over the stages; for an Nlp the exact Newton
    #: step; L-BFGS where it fails; fewer iterations on cold starts, each costlier). "gauss-newton"
    #: generates its kernels; such a solver can switch to "lbfgs" at run time (set_settings). With
    #: scaling="variables" or "all" the step is L-BFGS's (a Newton-type step needs no such scaling).
    direction: str = "lbfgs"
    #: Wall-time budget of one solve in milliseconds (0: none).
    time_budget_ms: float = 40.0
    #: Outer method: "alm" (augmented Lagrangian shifts) or "penalty" (quadratic penalty, as the paper).
    outer_method: str = "alm"
    #: Safety guard: when a solve did not converge and the plan violates the guarded
    #: constraint group by more than guard_tolerance, return the least violating of the
    #: plan, the previous plan shifted and the fallback input, and say so in the status.
    safety_guard: bool = False
    #: Largest violation of the guarded group tolerated before the guard looks for a safer
    #: plan, in the constraints' own units (metres of penetration for the obstacle helpers).
    guard_tolerance: float = 5e-3
    #: The constraint group the guard checks.
    guard_group: str = "obstacles"

    def validate(self) -> None:
        """Raise :class:`ProblemError` naming the first setting out of range."""
        def positive(name: str) -> None:
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ProblemError(f"settings.{name}: expected a finite number > 0, got {v!r}")

        for name in ("tolerance", "constraint_tolerance", "initial_penalty"):
            positive(name)
        if not isinstance(self.penalty_factor, (int, float)) or not (self.penalty_factor > 1.0) \
                or not math.isfinite(self.penalty_factor):
            raise ProblemError(
                f"settings.penalty_factor: the penalty schedule must increase, expected a factor > 1, "
                f"got {self.penalty_factor!r}")
        if not (0.0 <= self.sufficient_decrease < 1.0):
            raise ProblemError(
                f"settings.sufficient_decrease: expected a number in [0, 1), got {self.sufficient_decrease!r}")
        for name in ("max_outer_iterations", "max_inner_iterations", "lbfgs_memory"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ProblemError(f"settings.{name}: expected an integer >= 1, got {v!r}")
        if not isinstance(self.time_budget_ms, (int, float)) or not math.isfinite(self.time_budget_ms) \
                or self.time_budget_ms < 0:
            raise ProblemError(
                f"settings.time_budget_ms: expected a finite number >= 0 (0: no budget), got {self.time_budget_ms!r}")
        if not isinstance(self.safety_guard, bool):
            raise ProblemError(f"settings.safety_guard: expected True or False, got {self.safety_guard!r}")
        if not isinstance(self.guard_tolerance, (int, float)) or not (self.guard_tolerance >= 0) \
                or not math.isfinite(self.guard_tolerance):
            raise ProblemError(f"settings.guard_tolerance: expected a finite number >= 0, got {self.guard_tolerance!r}")
        if self.stop_on not in ("relative_residual", "residual", "scaled_residual"):
            raise ProblemError(f"settings.stop_on: expected 'relative_residual', 'residual' or "
                               f"'scaled_residual', got {self.stop_on!r}")
        if self.scaling not in ("none", "gradient", "variables", "all"):
            raise ProblemError(f"settings.scaling: expected 'none', 'gradient', 'variables' or 'all', "
                               f"got {self.scaling!r}")
        if self.initial_penalty_rule not in ("fixed", "auto"):
            raise ProblemError(f"settings.initial_penalty_rule: expected 'fixed' or 'auto', "
                               f"got {self.initial_penalty_rule!r}")
        if self.penalty_update not in ("violated", "all"):
            raise ProblemError(
                f"settings.penalty_update: expected 'violated' or 'all', got {self.penalty_update!r}")
        if self.rate_limits not in ("projected", "penalty"):
            raise ProblemError(
                f"settings.rate_limits: expected 'projected' or 'penalty', got {self.rate_limits!r}")
        if self.direction not in ("lbfgs", "gauss-newton"):
            raise ProblemError(
                f"settings.direction: expected 'lbfgs' or 'gauss-newton', got {self.direction!r}")
        if self.outer_method not in ("penalty", "alm"):
            raise ProblemError(
                f"settings.outer_method: expected 'penalty' or 'alm', got {self.outer_method!r}")

    def update(self, **kwargs: Any) -> None:
        """Set fields by name; an unknown name is an error."""
        names = {f.name for f in fields(self)}
        for k, v in kwargs.items():
            if k not in names:
                raise ProblemError(f"settings: unknown setting {k!r}; {did_you_mean(k, names)}"
                                   f"known: {', '.join(sorted(names))}")
            setattr(self, k, v)

    def as_dict(self) -> Dict[str, Any]:
        """The settings as a plain dictionary (for the manifest)."""
        return asdict(self)


#: The defaults of a :class:`codegen.Nlp`, where they differ from an OCP's: a plain NLP is solved
#: once, not every sampling period, so there is no time budget, the stop tests ask for six digits
#: (inner residual and constraint violation 1e-6) and the iteration caps are the bound that ends a
#: solve instead of the clock. ``nlp.settings(...)`` overrides any of them. The first penalty is
#: chosen per group from the cost and the violation at the start (``initial_penalty_rule="auto"``):
#: the flagship's fixed 1e3 runs HS071, HS100 and HS113 off.
NLP_DEFAULTS: Dict[str, Any] = {
    "initial_penalty_rule": "auto",
    "time_budget_ms": 0.0,
    "tolerance": 1e-6,
    "constraint_tolerance": 1e-6,
    "max_inner_iterations": 5000,
    "max_outer_iterations": 50,
}
