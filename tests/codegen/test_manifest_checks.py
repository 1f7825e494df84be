"""load() checks a folder's manifest against its library's own description: a doctored
manifest, a library of another solver or of another build, a malformed folder are each a
SolverError naming the file and what differs; a parameter block of the wrong rank is
refused, never reshaped."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import codegen
from codegen.errors import SolverError


def planar(name: str = "planar", weight: float = 0.01) -> codegen.Problem:
    """A point in the plane, rate-limited accelerations, a disc to keep out of: two groups."""
    prob = codegen.Problem(name, nx=4, nu=2, horizon=6, ts=0.1)
    prob.parameter("x0", 4)
    prob.parameter("uprev", 2)
    prob.parameter("goal", 2, default=[1.0, 0.5])
    prob.initial_state("x0")
    prob.previous_input("uprev")
    prob.continuous_dynamics(lambda x, u, p: ca.vertcat(x[2], x[3], u[0], u[1]), integrator="rk4")
    prob.stage_cost(lambda s: ca.sumsqr(s.x_next[:2] - s.p.goal) + 0.1 * ca.sumsqr(s.x_next[2:])
                    + weight * ca.sumsqr(s.u))
    prob.input_bounds([-2.0, -2.0], [2.0, 2.0])
    prob.rate_limit([0, 1], 0.5)
    prob.inequality_constraints(lambda s: ca.vertcat(0.3 ** 2 - (s.x_next[0] - 0.5) ** 2
                                                     - (s.x_next[1] - 0.2) ** 2), group="disc")
    prob.settings(time_budget_ms=0)
    return prob


P = [0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 1.0, 0.5]


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("manifest")
    folders = {"planar": codegen.build(planar(), out / "a"),
               "reweighted": codegen.build(planar(weight=0.5), out / "b"),
               "other": codegen.build(planar("other"), out / "c")}
    return folders


@pytest.fixture
def copy(built, tmp_path):
    """A fresh copy of the planar folder to doctor."""
    dst = tmp_path / "planar"
    shutil.copytree(built["planar"], dst, ignore=shutil.ignore_patterns("build"))
    return dst


def _edit(folder: Path, fn) -> None:
    m = json.loads((folder / "manifest.json").read_text())
    fn(m)
    (folder / "manifest.json").write_text(json.dumps(m, indent=2))


def test_the_untouched_copy_loads_and_solves(copy):
    s = codegen.load(copy)
    r = s.solve(P)
    assert r.exit_status == "Converged" and set(r.group_violations) == {"rate", "disc"}
    m = json.loads((copy / "manifest.json").read_text())
    assert s.build_fingerprint == m["build_fingerprint"] and len(s.build_fingerprint) == 64


def _drop_group(m):
    m["groups"] = ["rate"]


def _move_block(m):
    m["parameters"][0]["offset"], m["parameters"][1]["offset"] = 2, 0  # x0 and uprev swapped


def _resize_block(m):
    m["parameters"][2]["size"] = 3
    m["np"] = 9


def _relabel_set(m):
    m["constraints_per_stage"][-1]["group"] = "rate"


@pytest.mark.parametrize("doctor, words", [
    (lambda m: m.update(nh=m["nh"] - 6), ["nh: the library has {nh}, the manifest {nh_less}"]),
    (_drop_group, ['groups: the library has ["rate", "disc"], the manifest ["rate"]']),
    (_move_block, ["parameter layout [name, offset, size, kind]"]),
    (_resize_block, ["np: the library has 8, the manifest 9", "parameter layout"]),
    (_relabel_set, ["constraint layout [label, group, kind, offset, count]"]),
    (lambda m: m["parameters"][2].update(default=[2.0, 0.5]), ["manifest keys changed since the build: parameters"]),
    (lambda m: m["settings"].update(tolerance=1.0), ["manifest keys changed since the build: settings"]),
    (lambda m: m.update(u_max=[9.0, 9.0]), ["manifest keys changed since the build: u_max"]),
    (lambda m: m.update(build_fingerprint="0" * 64), ["build fingerprint: the library has"]),
    (lambda m: m.pop("build_fingerprint"), ["build fingerprint"]),
    (lambda m: m.update(nx=5, nu=3), ["nx: the library has 4, the manifest 5", "nu: the library has 2"]),
])
def test_doctored_manifest_refused_naming_what_differs(copy, doctor, words):
    nh = json.loads((copy / "manifest.json").read_text())["nh"]
    _edit(copy, doctor)
    with pytest.raises(SolverError) as e:
        codegen.load(copy)
    msg = str(e.value)
    assert str(copy / "manifest.json") in msg and str(copy / "libplanar.so") in msg, msg
    for w in words:
        assert w.format(nh=nh, nh_less=nh - 6) in msg, msg


def test_library_of_another_build_refused(copy, built):
    """The same solver with another weight: same manifest, other code; the fingerprint differs."""
    shutil.copy(built["reweighted"] / "libplanar.so", copy / "libplanar.so")
    with pytest.raises(SolverError) as e:
        codegen.load(copy)
    assert "build fingerprint: the library has" in str(e.value)
    assert "manifest keys changed" not in str(e.value)  # the manifests are the same


def test_library_of_another_solver_refused(copy, built):
    shutil.copy(built["other"] / "libother.so", copy / "libplanar.so")
    with pytest.raises(SolverError) as e:
        codegen.load(copy)
    assert "libplanar.so: has no function planar_description: not the library of solver 'planar'" \
        in str(e.value), str(e.value)


@pytest.mark.parametrize("damage, words", [
    (lambda f: (f / "manifest.json").write_text('{"name": "planar", '), "not a manifest (not valid JSON"),
    (lambda f: (f / "manifest.json").write_bytes(b"\xff\xfe\x00"), "not a manifest (not UTF-8"),
    (lambda f: (f / "manifest.json").write_text("[1, 2]"), "a JSON list, not an object"),
    (lambda f: _edit(f, lambda m: m.pop("nz")), "missing key nz"),
    (lambda f: _edit(f, lambda m: [m.pop(k) for k in ("groups", "library")]), "missing keys library, groups"),
    (lambda f: _edit(f, lambda m: m.update(nz="12")), "key 'nz' must be an integer >= 0"),
    (lambda f: _edit(f, lambda m: m.update(np=-1)), "key 'np' must be an integer >= 0"),
    (lambda f: _edit(f, lambda m: m.update(groups="rate")), "key 'groups' must be a list of names"),
    (lambda f: _edit(f, lambda m: m.update(parameters=[{"name": "x0"}])), "key 'parameters' must be"),
    (lambda f: _edit(f, lambda m: m.update(library="../libplanar.so")), "key 'library' must be a file name"),
    (lambda f: _edit(f, lambda m: m.update(name="planar; rm")), "key 'name' must be a C identifier"),
    (lambda f: (f / "libplanar.so").unlink(), "libplanar.so: missing"),
    (lambda f: (f / "libplanar.so").write_bytes(b"not an ELF file"), "libplanar.so: cannot load the library"),
    (lambda f: (f / "manifest.json").unlink(), "no manifest.json"),
])
def test_malformed_folder_is_a_solver_error_naming_the_file(copy, damage, words):
    damage(copy)
    with pytest.raises(SolverError) as e:
        codegen.load(copy)
    msg = str(e.value)
    assert words in msg and str(copy) in msg, msg


# ------------------------------------------------------------ wrong rank

def test_plain_block_of_the_wrong_rank_refused(flagship):
    x0 = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    for bad, shape in ((np.array(x0).reshape(2, 4), "(2, 4)"), ([x0[:4], x0[4:]], "(2, 4)"),
                       (np.array(x0).reshape(8, 1), "(8, 1)")):
        with pytest.raises(SolverError) as e:
            flagship.parameter_vector(x0=bad)
        assert "x0: expected a flat sequence of 8 numbers" in str(e.value) and shape in str(e.value), str(e.value)
        with pytest.raises(SolverError):
            flagship.solve(x0=bad)
    uref = np.array([[9.81, 0.0, 0.0]])
    with pytest.raises(SolverError, match=r"uref: expected a flat sequence of 3 numbers, got an array of shape \(1, 3\)"):
        flagship.parameter_vector(x0=x0, uref=uref)
    # the flat forms still work, and give the same vector
    a = flagship.parameter_vector(x0=x0)
    b = flagship.parameter_vector(x0=np.array(x0))
    assert np.array_equal(a, b) and np.array_equal(a[:8], x0)


def test_obstacle_block_of_the_wrong_rank_refused(flagship):
    x0 = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    good = flagship.parameter_vector(x0=x0, circles=[[2.0, 0.0, 0.5]])
    for bad in (np.array([[[2.0, 0.0, 0.5]]]), [[[2.0], [0.0], [0.5]]], 2.0):
        with pytest.raises(SolverError) as e:
            flagship.parameter_vector(x0=x0, circles=bad)
        assert "circles: expected a list of items of 3 numbers each" in str(e.value), str(e.value)
    assert np.array_equal(good, flagship.parameter_vector(x0=x0, circles=np.array([[2.0, 0.0, 0.5]])))


def test_manifest_describes_the_contract(built):
    """Every manifest carries codegen/abi.py's tables for clients: statuses, errors, settings
    (ranges and defaults), info fields, group arrays."""
    from codegen import abi

    m = json.loads((built["planar"] / "manifest.json").read_text())
    assert m["abi"] == json.loads(json.dumps(abi.describe()))
    assert [s["name"] for s in m["abi"]["statuses"]] == [s.wire for s in abi.Status]
    pf = next(s for s in m["abi"]["settings"] if s["name"] == "penalty_factor")
    assert (pf["low"], pf["low_open"], pf["high"], pf["runtime"]) == (1.0, True, None, True)
    assert set(m["settings"]) == {s["name"] for s in m["abi"]["settings"]}
