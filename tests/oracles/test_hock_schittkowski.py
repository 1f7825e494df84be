"""The Hock-Schittkowski test set (bench/problems/hs.py): every problem built as a codegen.Nlp and
solved from the book's start, against the published optimum and IPOPT from the same start.

Every answer is checked outside the solver from the returned z alone (bench/problems/hs.py):
solved = feasible to 1e-6 in the problem's units and f within 1e-6 relative of f* or of the local
minimum IPOPT reaches; false ``Converged`` = status ``Converged`` while IPOPT started at z lowers
the cost by more than 1e-4 relative (staying feasible). Three runs of the same builds:

* ``default``: the build's defaults as they are (only the false-Converged check: a run that ends
  out of time is not Converged, so the verdict does not depend on the machine's load);
* ``default_no_budget``: the same without the time budget (the solved floor);
* ``accuracy``: ``hs.ACCURACY_SETTINGS`` (tolerances 1e-6, no budget, 20000 x 60 iterations).

And two runs of builds with the flagship's stop rule and first penalty (``stop_on="scaled_residual"``,
OpEn's gamma-scaled stop, and the fixed first penalty 1e3), only for the false-Converged check:

* ``gamma_stop``: the flagship's tolerances (1e-4, constraints 1e-3) and iteration caps, no budget;
* ``gamma_stop_accuracy``: ``hs.ACCURACY_SETTINGS``.

The issue's targets are asserted per problem: every problem solved with the accuracy settings, no
false Converged under any setting. What today's solver does not reach is marked ``xfail`` (not
strict) with the problems named in ``TODAY``: when the solver reaches them they XPASS, and the
names are to be removed. The whole set's solved counts are also asserted as floors.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from bench.problems import hs

SETTINGS = {
    "default": hs.DEFAULT_SETTINGS,
    "default_no_budget": {"time_budget_ms": 0.0},
    "accuracy": hs.ACCURACY_SETTINGS,
}
#: the build settings of the gamma-scaled runs, and their run-time settings
GAMMA_BUILD = {"stop_on": "scaled_residual", "initial_penalty_rule": "fixed"}
GAMMA_SETTINGS = {
    "gamma_stop": hs.FLAGSHIP_SETTINGS,
    "gamma_stop_accuracy": hs.ACCURACY_SETTINGS,
}

#: where the solver falls short of the issue's targets today (the NLP defaults: first penalty by
#: the start's cost and violation, tolerances 1e-6, no budget; KKT-based Converged): a problem that
#: reaches the target shows as XPASS (then remove its name). No false Converged under any setting.
TODAY = {
    "false_converged:default": set(),
    "false_converged:default_no_budget": set(),
    "false_converged:accuracy": set(),
    # the gamma-scaled stop tests the unit-step stationarity to half the digits (sqrt(tol)) of the
    # cost's scale cs, which the flagship's answers need (up to 9.3e-3 cs, median 5.8e-4, at
    # tolerance 1e-4 over its 636 Converged on bench/data/instances.npz); that test is what admits
    # these four, every other test of the stop passing with room: HS038 8e-3 from a saddle point of
    # Wood's function (f = 7.877, stationarity 1.7e-4 cs; no first-order test tells a saddle from a
    # minimum), HS018 and HS100 6.3e-4 and 3.9e-4 above f* (5.4e-3 and 7.1e-3 cs), HS118 1.9e-2
    # above (2.8e-3 cs). Tighter stationarity tests cost the flagship (bench/results/hs.md). (HS042 was Converged 1.1e-4 above f* with an equality violated by 7.1e-4; the
    # stop now asks the equalities' violation cost too, and it goes on to 6.8e-7 of f*.)
    "false_converged:gamma_stop": {"hs018", "hs038", "hs100", "hs118"},
    "false_converged:gamma_stop_accuracy": {"hs038"},
    # not solved with the accuracy settings: hs116, out of iterations at f = 97.59103 (IPOPT 97.58747),
    # stationarity 6e-6 at a penalty of 1.2e8, with 50, 100 or 200 outer iterations alike
    "solved:accuracy": {"hs116"},
}
#: solved counts reached today (61 of 62 in both runs): floors that a regression breaks
FLOOR_ACCURACY = 61
FLOOR_DEFAULT_NO_BUDGET = 61

#: IPOPT from the published start stops at another local minimum than f* (checked below)
IPOPT_LOCAL = {"hs002": 4.941229, "hs044": -13.0, "hs108": -0.6749814}
#: the book's f* is printed from a rounded x*: IPOPT's feasible minimum is this much lower (relative)
ROUNDED_F_STAR = {"hs095": 2e-6, "hs116": 1e-5}

NAMES = [p.name for p in hs.PROBLEMS]


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    """Every problem's solver library, built once into one temporary folder."""
    return hs.build_all(tmp_path_factory.mktemp("hs"))


@pytest.fixture(scope="module")
def folders_gamma(tmp_path_factory):
    """Every problem built with the flagship's stop rule and first penalty (GAMMA_BUILD)."""
    return hs.build_all(tmp_path_factory.mktemp("hs_gamma"), **GAMMA_BUILD)


@pytest.fixture(scope="module")
def oracles():
    """IPOPT from each published start."""
    return {p.name: hs.ipopt(p, p.x0) for p in hs.PROBLEMS}


def _run(settings, folders, oracles):
    out = {}
    for label, s in settings.items():
        r = hs.run_hs(s, folders=folders, oracles=oracles)
        print("\n" + hs.format_table(r, title=f"{label}: {s}"))
        out[label] = {row["problem"]: row for row in r}
    return out


@pytest.fixture(scope="module")
def rows(folders, oracles):
    """{setting: {problem: row}}, every table printed (pytest -s shows them)."""
    return _run(SETTINGS, folders, oracles)


@pytest.fixture(scope="module")
def rows_gamma(folders_gamma, oracles):
    """The same for the gamma-scaled builds (GAMMA_SETTINGS)."""
    return _run({k: v for k, v in GAMMA_SETTINGS.items()}, folders_gamma, oracles)


def _mark(key: str, name: str):
    if name in TODAY[key]:
        return pytest.param(name, marks=pytest.mark.xfail(
            strict=False, reason=f"{key}: not reached today ({', '.join(sorted(TODAY[key]))})"))
    return name


def test_the_set_is_the_book_s():
    """At least 40 problems from 2 to 15 variables, the named failures among them, of every kind."""
    assert len(hs.PROBLEMS) >= 40 and len(set(NAMES)) == len(NAMES)
    assert {"hs005", "hs044", "hs071", "hs100", "hs106", "hs108", "hs113"} <= set(NAMES)
    kinds = {p.kind for p in hs.PROBLEMS}
    assert kinds == {"bounds", "equality", "inequality", "mixed"}
    assert min(p.n for p in hs.PROBLEMS) == 2 and max(p.n for p in hs.PROBLEMS) >= 15


@pytest.mark.parametrize("name", NAMES)
def test_ipopt_from_the_start_reaches_the_published_optimum(name, oracles):
    """The formulation is the book's: IPOPT from the published start ends feasible at f* (or at the
    local minimum the set documents, above f*)."""
    p, o = hs.BY_NAME[name], oracles[name]
    assert o["violation"] <= hs.FEAS_TOL, o
    err = abs(o["f"] - p.f_star) / max(1.0, abs(p.f_star))
    if name in IPOPT_LOCAL:
        assert o["f"] > p.f_star + 1e-3 and abs(o["f"] - IPOPT_LOCAL[name]) <= 1e-5 * max(1, abs(o["f"]))
    else:
        assert err <= ROUNDED_F_STAR.get(name, hs.F_REL), (o["f"], p.f_star)


def test_the_kkt_check_tells_a_minimum_from_a_non_stationary_point(oracles):
    """The false-Converged check can fail: HS044's z = 0 (the false Converged point) is lowered by
    IPOPT by far more than 1e-4, HS071's and HS106's minima are not."""
    assert hs.kkt_drop(hs.BY_NAME["hs044"], np.zeros(4)) > 0.5
    assert hs.kkt_drop(hs.BY_NAME["hs005"], [4.0, 3.0]) > 0.5
    for name in ("hs071", "hs106"):
        assert hs.kkt_drop(hs.BY_NAME[name], oracles[name]["x"]) <= 1e-6


@pytest.mark.parametrize("name", [_mark("false_converged:default", n) for n in NAMES])
def test_no_false_converged_with_the_defaults(name, rows):
    r = rows["default"][name]
    assert not r["false_converged"], r


@pytest.mark.parametrize("name", [_mark("false_converged:default_no_budget", n) for n in NAMES])
def test_no_false_converged_with_the_defaults_without_budget(name, rows):
    r = rows["default_no_budget"][name]
    assert not r["false_converged"], r


@pytest.mark.parametrize("name", [_mark("false_converged:accuracy", n) for n in NAMES])
def test_no_false_converged_with_the_accuracy_settings(name, rows):
    r = rows["accuracy"][name]
    assert not r["false_converged"], r


@pytest.mark.parametrize("name", [_mark("false_converged:gamma_stop", n) for n in NAMES])
def test_no_false_converged_with_the_gamma_scaled_stop(name, rows_gamma):
    """OpEn's stop at the flagship's tolerance (HS044 was Converged at f = -4.05, f* = -15: the
    gain of one step of a short gamma is small anywhere)."""
    r = rows_gamma["gamma_stop"][name]
    assert not r["false_converged"], r


@pytest.mark.parametrize("name", [_mark("false_converged:gamma_stop_accuracy", n) for n in NAMES])
def test_no_false_converged_with_the_gamma_scaled_stop_and_the_accuracy_settings(name, rows_gamma):
    r = rows_gamma["gamma_stop_accuracy"][name]
    assert not r["false_converged"], r


@pytest.mark.parametrize("name", [_mark("solved:accuracy", n) for n in NAMES])
def test_solved_with_the_accuracy_settings(name, rows):
    """Feasible to 1e-6 and within 1e-6 of f* or of IPOPT's local minimum."""
    r = rows["accuracy"][name]
    assert r["solved"], r


def test_solved_floors(rows):
    """Whole-set floors: no fewer problems solved than today, and Converged only within the
    constraint tolerance the run asked for (feasibility measured here)."""
    n_acc = sum(r["solved"] for r in rows["accuracy"].values())
    n_def = sum(r["solved"] for r in rows["default_no_budget"].values())
    assert n_acc >= FLOOR_ACCURACY, n_acc
    assert n_def >= FLOOR_DEFAULT_NO_BUDGET, n_def
    for label, table in rows.items():
        for r in table.values():
            tol = r["settings"]["constraint_tolerance"]
            if r["status"] == "Converged":
                assert r["violation"] <= tol * (1 + 1e-6) + 1e-12 and math.isfinite(r["f"]), (label, r)


#: the problems that ended in a false Converged under the flagship's stop rule at some state of the
#: solver (bench/results/hs.md, and HS044 and HS053 above): built alone with the flagship's build
#: (its stop, its fixed first penalty 1e3) and solved with its tolerances, so this check costs 8
#: builds, not 62
FLAGSHIP_STOP_PROBLEMS = ("hs010", "hs018", "hs038", "hs042", "hs044", "hs053", "hs100", "hs118")
FLAGSHIP_STOP_BUILD = hs.FLAGSHIP_STOP_BUILD


@pytest.fixture(scope="module")
def rows_flagship_stop(tmp_path_factory, oracles):
    probs = [hs.BY_NAME[n] for n in FLAGSHIP_STOP_PROBLEMS]
    folders = hs.build_all(tmp_path_factory.mktemp("hs_flagship_stop"), probs, **FLAGSHIP_STOP_BUILD)
    rows = hs.run_hs(GAMMA_SETTINGS["gamma_stop"], probs, folders=folders, oracles=oracles)
    print("\n" + hs.format_table(rows, title=f"flagship stop {FLAGSHIP_STOP_BUILD}: {GAMMA_SETTINGS['gamma_stop']}"))
    return {r["problem"]: r for r in rows}


@pytest.mark.parametrize("name", [_mark("false_converged:gamma_stop", n) for n in FLAGSHIP_STOP_PROBLEMS])
def test_no_false_converged_with_the_flagship_stop_on_the_problems_it_got_wrong(name, rows_flagship_stop):
    """IPOPT started at a Converged answer must not lower the cost by more than 1e-4 (relative)."""
    r = rows_flagship_stop[name]
    assert not r["false_converged"], r


def test_the_flagship_stop_asks_the_equalities_violation_cost(rows_flagship_stop):
    """HS042 (two equalities) was Converged 1.1e-4 above f* with an equality violated by 7.1e-4,
    inside the constraint tolerance 1e-3: its violation's first-order cost was 1.12 tol |J|. Now
    it goes on to an answer within 1e-5 of f* whose violation is far inside the tolerance."""
    r = rows_flagship_stop["hs042"]
    assert r["status"] == "Converged" and not r["false_converged"], r
    assert r["rel_err"] <= 1e-5 and r["violation"] <= 1e-4, r


@pytest.fixture(scope="module")
def row_hs116_scaled(tmp_path_factory, oracles):
    p = hs.BY_NAME["hs116"]
    folders = hs.build_all(tmp_path_factory.mktemp("hs116_all"), [p], scaling="all")
    return hs.solve_one(p, folders["hs116"], hs.ACCURACY_SETTINGS, oracles["hs116"])


def test_a_feasible_problem_is_not_declared_infeasible_where_the_violation_can_still_fall(row_hs116_scaled):
    """HS116 with scaling="all" (constraints and variables scaled) ended NotConvergedInfeasible
    after 2 outer iterations with a violation of 49: the violation had not moved while the penalty
    grew, and the test of its stationarity, a unit projected-gradient step against 1e-3 of its
    gradient, passed because the scaled box is 1 wide and the gradient 2e4. IPOPT finds the problem
    feasible; the verdict is now the solver's answer (checked here outside the solver)."""
    r = row_hs116_scaled
    assert r["ipopt_violation"] <= hs.FEAS_TOL, r
    assert r["status"] != "NotConvergedInfeasible", r
    assert not r["false_converged"], r
    if r["status"] == "Converged":
        assert r["violation"] <= r["settings"]["constraint_tolerance"] * (1 + 1e-6) + 1e-12, r
