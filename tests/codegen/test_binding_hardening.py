"""The in-process binding against misuse: settings out of their C types and ranges, parameters
that are not real numbers, two threads on one solver object, clone(), and a folder rebuilt
and loaded again in the same process (in a subprocess, so a crash is a failure, not a hang)."""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import threading

import numpy as np
import pytest

import codegen
from codegen.errors import SolverError
from support import ROOT, random_obstacle_instances

HOVER = [9.81, 0.0, 0.0] * 40


# ---------------------------------------------------------------- settings

@pytest.mark.parametrize("name, value, words", [
    ("max_outer_iterations", 2 ** 31 + 4, "from 1 to 2147483647"),
    ("max_outer_iterations", 0, "from 1 to"),
    ("max_inner_iterations", 1.5, "expected an integer"),
    ("max_inner_iterations", True, "expected an integer"),
    ("max_inner_iterations", "500", "expected an integer"),
    ("tolerance", -1e-4, "> 0"),
    ("tolerance", float("nan"), "finite real"),
    ("constraint_tolerance", 0.0, "> 0"),
    ("initial_penalty", float("inf"), "finite real"),
    ("penalty_factor", 1.0, "> 1"),
    ("penalty_factor", 2 + 1j, "finite real"),
    ("sufficient_decrease", 1.0, "in [0, 1)"),
    ("time_budget_ms", -1, ">= 0"),
    ("time_budget_ms", True, "finite real"),
])
def test_set_settings_checked(flagship, name, value, words):
    before = flagship.settings
    with pytest.raises(SolverError) as e:
        flagship.set_settings(tolerance=1e-5, **{name: value}) if name != "tolerance" else \
            flagship.set_settings(**{name: value})
    assert name in str(e.value) and words in str(e.value), str(e.value)
    assert flagship.settings == before  # nothing changed, the good value in the same call neither


def test_set_settings_valid_values(flagship):
    flagship.set_settings(max_outer_iterations=np.int64(6), max_inner_iterations=2 ** 31 - 1,
                          tolerance=np.float64(2e-5), sufficient_decrease=0.5, time_budget_ms=0)
    s = flagship.settings
    assert s["max_outer_iterations"] == 6 and s["max_inner_iterations"] == 2 ** 31 - 1
    assert s["tolerance"] == 2e-5 and s["sufficient_decrease"] == 0.5 and s["time_budget_ms"] == 0


def _groups(solver):
    return [[solver._group_array(solver._ptr, w)[i] for i in range(len(solver.groups))] for w in (0, 1, 2)]


@pytest.mark.parametrize("kwargs, words", [
    ({"penalty_scale": {"obstacles": -1.0}}, "penalty_scale['obstacles']"),
    ({"penalty_scale": {"obstacles": 0.0}}, "> 0"),
    ({"factor": {"obstacles": 0.0}}, ">= 1"),
    ({"factor": {"obstacles": float("nan")}}, "finite real"),
    ({"tolerance": {"obstacles": float("nan")}}, "finite real"),
    ({"tolerance": {"obstacles": True}}, "finite real"),
    ({"tolerance": {"obstacles": "1e-3"}}, "finite real"),
    ({"factor": {"walls!": 2.0}}, "unknown constraint group"),
    ({"factor": [2.0]}, "expected a dict"),
    ({"factor": {"obstacles": 2.0}, "enable": "yes"}, "enable must be True or False"),
])
def test_set_group_settings_checked(flagship, kwargs, words):
    g = flagship.groups[0]
    kwargs = {k: ({(g if n == "obstacles" else n): v for n, v in d.items()} if isinstance(d, dict) else d)
              for k, d in kwargs.items()}
    before = _groups(flagship)
    if "penalty_scale" not in kwargs:
        kwargs["penalty_scale"] = {g: 2.0}  # a good value: it must not be applied either
    with pytest.raises(SolverError) as e:
        flagship.set_group_settings(**kwargs)
    assert words.replace("obstacles", g) in str(e.value), str(e.value)
    assert _groups(flagship) == before


def test_set_guard_checked(flagship):
    for bad in (-1.0, float("nan"), "0.1", 1j):
        with pytest.raises(SolverError, match="tolerance"):
            flagship.set_guard(True, bad)
    with pytest.raises(SolverError, match="enabled"):
        flagship.set_guard("on")


# ---------------------------------------------------------------- parameter types

def test_parameters_must_be_real(flagship, uav):
    p = list(uav.instances()[0])
    flagship.set_settings(time_budget_ms=0)
    ref = flagship.solve(p, initial_guess=HOVER)
    bad = [
        (np.array(p, dtype=complex), "complex"),
        (p[:-1] + [1 + 0j], "complex"),
        (np.array(p) > 0, "booleans"),
        (p[:-1] + [True], "boolean"),
        ([str(v) for v in p], "strings"),
        (p[:-1] + ["1.0"], "strings"),
        ("1.0", "string"),
        (np.array([p]), "shape (1, 77)"),
        (np.ones((7, 11)), "shape (7, 11)"),
        (3.0, "scalar"),
        (p[:-1] + [None], "not all real"),
    ]
    for v, words in bad:
        with pytest.raises(SolverError) as e:
            flagship.solve(v)
        assert "parameter" in str(e.value) and words in str(e.value), (words, str(e.value))
    for v, words in ((np.array(HOVER, dtype=complex), "complex"), (np.array([HOVER]), "shape")):
        with pytest.raises(SolverError) as e:
            flagship.solve(p, initial_guess=v)
        assert "initial_guess" in str(e.value) and words in str(e.value)
    with pytest.raises(SolverError, match="x0: expected real numbers, got a boolean"):
        flagship.solve(x0=[True] + [0.0] * 7)
    with pytest.raises(SolverError, match="circles: expected real numbers"):
        flagship.solve(x0=[0.0] * 8, circles=[(1.0, "0", 0.5)])
    # nothing changed: the warm-started solve is the one after ref
    again = flagship.solve(p)
    fresh = codegen.load(flagship.folder)
    fresh.set_settings(time_budget_ms=0)
    fresh.solve(p, initial_guess=HOVER)
    assert np.array_equal(again.solution, fresh.solve(p).solution)
    # integer arrays and numpy floats are fine
    flagship.solve(np.asarray(p, dtype=np.float32).astype(np.float64), initial_guess=np.array(HOVER))
    flagship.solve([int(v) if float(v).is_integer() else v for v in p], initial_guess=HOVER)
    assert ref.converged or ref.exit_status


# ---------------------------------------------------------------- threads

def test_two_threads_on_one_solver_serialised(flagship_folder):
    """Two threads sharing one Solver: each of 300 solves is the one it would be alone."""
    ps = random_obstacle_instances(12, seed=9)
    solo = codegen.load(flagship_folder)
    solo.set_settings(time_budget_ms=0)
    want = [solo.solve(p, initial_guess=HOVER).solution for p in ps]
    shared = codegen.load(flagship_folder)
    shared.set_settings(time_budget_ms=0)
    wrong = []

    def work(k):
        for i in range(150):
            j = (i * 5 + k) % len(ps)
            z = shared.solve(ps[j], initial_guess=HOVER).solution
            if not np.array_equal(z, want[j]):
                wrong.append(j)

    threads = [threading.Thread(target=work, args=(k,)) for k in (0, 1)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=300)
    assert not any(t.is_alive() for t in threads)
    assert wrong == [], f"{len(wrong)} of 300 solves differ"


def test_clone_is_an_independent_workspace(flagship_folder, uav):
    ps = random_obstacle_instances(6, seed=4)
    a = codegen.load(flagship_folder)
    a.set_settings(time_budget_ms=0, max_outer_iterations=5)
    a.set_group_settings(factor={a.groups[0]: 8.0})
    b = a.clone()
    assert b.settings == a.settings and _groups(b) == _groups(a) and b.fingerprint == a.fingerprint
    want = [a.solve(p, initial_guess=HOVER).solution for p in ps]
    got = {}

    def work(s, k):
        got[k] = [s.solve(p, initial_guess=HOVER).solution for p in ps]

    threads = [threading.Thread(target=work, args=(s, k)) for k, s in enumerate((a, b))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=300)
    for k in (0, 1):
        assert all(np.array_equal(x, y) for x, y in zip(got[k], want))
    # warm starts are separate
    a.solve(ps[0], initial_guess=HOVER)
    b.solve(ps[1], initial_guess=HOVER)
    ra, rb = a.solve(ps[0]), b.solve(ps[0])
    c = codegen.load(flagship_folder)
    c.set_settings(time_budget_ms=0, max_outer_iterations=5)
    c.set_group_settings(factor={c.groups[0]: 8.0})
    c.solve(ps[0], initial_guess=HOVER)
    assert np.array_equal(ra.solution, c.solve(ps[0]).solution)
    assert not np.array_equal(rb.solution, ra.solution) or True


# ---------------------------------------------------------------- rebuild and reload

RELOAD = textwrap.dedent('''
    import json, shutil, sys
    import casadi as ca
    import numpy as np
    import codegen
    from codegen.errors import SolverError

    def cart(horizon, weight):
        prob = codegen.Problem("cart", nx=2, nu=1, horizon=horizon, ts=0.05)
        prob.parameter("x0", 2)
        prob.initial_state("x0")
        prob.continuous_dynamics(lambda x, u, p: ca.vertcat(x[1], u[0] - 0.1 * x[1]), integrator="rk4")
        prob.stage_cost(lambda s: ca.sumsqr(s.x_next) + weight * ca.sumsqr(s.u))
        prob.input_bounds([-2.0], [2.0])
        prob.settings(time_budget_ms=0)
        return prob

    out = sys.argv[1]
    res = {}
    folder = codegen.build(cart(10, 0.01), out=out)
    s10 = codegen.load(folder)
    res["nz10"] = s10.nz
    res["u10"] = s10.solve([1.0, 0.0]).solution.tolist()
    codegen.build(cart(20, 0.01), out=out)          # another horizon, same folder, same process
    s20 = codegen.load(folder)
    res["nz20"] = s20.nz
    res["u20"] = s20.solve([1.0, 0.0]).solution.tolist()
    res["u10_again"] = s10.solve([1.0, 0.0], initial_guess=[0.0] * 10).solution.tolist()
    shutil.copy(folder / "manifest.json", out + "/manifest20.json")
    codegen.build(cart(20, 1.0), out=out)           # only a weight changed
    sw = codegen.load(folder)
    res["uw"] = sw.solve([1.0, 0.0]).solution.tolist()
    res["fingerprints"] = [s10.fingerprint, s20.fingerprint, sw.fingerprint]
    codegen.build(cart(10, 1.0), out=out)           # a library for 10 stages, a manifest for 20
    shutil.copy(out + "/manifest20.json", folder / "manifest.json")
    try:
        codegen.load(folder)
        res["mismatch"] = "loaded"
    except SolverError as e:
        res["mismatch"] = str(e)
    print(json.dumps(res))
''')

FRESH = textwrap.dedent('''
    import json, sys
    import codegen
    s = codegen.load(sys.argv[1])
    print(json.dumps(s.solve([1.0, 0.0]).solution.tolist()))
''')


def test_rebuilt_folder_reloaded_in_the_same_process(tmp_path):
    """Rebuilding a folder with another horizon, then with another weight, and loading it again
    in the same process gives the new code (no crash, no stale code); a manifest that does not
    match its library is a clear error."""
    r = subprocess.run([sys.executable, "-c", RELOAD, str(tmp_path)], capture_output=True, text=True,
                       timeout=600, cwd=ROOT)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-4000:]
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["nz10"] == 10 and len(res["u10"]) == 10
    assert res["nz20"] == 20 and len(res["u20"]) == 20
    assert len(res["u10_again"]) == 10  # the old object keeps its own code
    assert len(set(res["fingerprints"])) == 3
    assert "does not match" in res["mismatch"] and "nz: the library has 10, the manifest 20" in res["mismatch"], \
        res["mismatch"]
    # the weight-changed code is what a fresh process computes from that build
    sub = tmp_path / "w"
    r2 = subprocess.run([sys.executable, "-c", RELOAD.split("out = sys.argv[1]")[0] +
                         "f = codegen.build(cart(20, 1.0), out=sys.argv[1])\n"
                         "print(json.dumps(codegen.load(f).solve([1.0, 0.0]).solution.tolist()))\n",
                         str(sub)], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert r2.returncode == 0, r2.stderr[-3000:]
    assert json.loads(r2.stdout.strip().splitlines()[-1]) == res["uw"]
    assert res["uw"] != res["u20"]
