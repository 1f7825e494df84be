"""codegen.build's accelerators: the object cache (the runtime compiled once per sources,
compiler, flags and prefix; a regeneration recompiles only what changed; a changed source or
flag misses) and the lock per output folder (two builds of one folder never run at once).
The folder itself still builds with only make and a C compiler."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import casadi as ca
import pytest

import codegen
from codegen import buildcache, generator
from codegen.errors import BuildError
from support import ROOT

RUNTIME_OBJECTS = {f"build/native/rt_{Path(n).stem}.o" for n in generator.CORE_RUNTIME + generator.SERVER_RUNTIME}

PROBLEM = textwrap.dedent('''
    import casadi as ca
    import codegen

    def dint(weight=0.1):
        prob = codegen.Problem("dint", nx=2, nu=1, horizon=8, ts=0.1)
        prob.parameter("x0", 2)
        prob.initial_state("x0")
        prob.continuous_dynamics(lambda x, u, p: ca.vertcat(x[1], u[0]), integrator="rk4")
        prob.stage_cost(lambda s: 10 * (s.x_next[0] - 1.0) ** 2 + s.x_next[1] ** 2 + weight * s.u[0] ** 2)
        prob.input_bounds([-1.0], [1.0])
        prob.settings(time_budget_ms=0)
        return prob
''')
exec(PROBLEM)  # defines dint() here too


def report(folder: Path) -> dict:
    return json.loads((folder / "build" / "native" / "build-report.json").read_text())


@pytest.fixture
def cache(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv("CODEGEN_CACHE_DIR", str(d))
    return d


def test_second_build_takes_the_runtime_from_the_cache(tmp_path, cache):
    a = codegen.build(dint(), tmp_path / "a")  # noqa: F821
    ra = report(a)
    assert RUNTIME_OBJECTS <= set(ra["compiled"]) and RUNTIME_OBJECTS <= set(ra["stored"])
    assert ra["cached"] == [] and ra["cache"] == str(cache)
    b = codegen.build(dint(), tmp_path / "b")  # noqa: F821  (a fresh folder, the same problem)
    rb = report(b)
    assert rb["compiled"] == [], rb  # nothing compiled: every object from the cache
    assert RUNTIME_OBJECTS <= set(rb["cached"])
    for o in RUNTIME_OBJECTS:
        assert (a / o).read_bytes() == (b / o).read_bytes()
    s = codegen.load(b)
    r = s.solve([0.0, 0.0])
    assert r.exit_status == "Converged" and r.solution.tolist() == codegen.load(a).solve([0.0, 0.0]).solution.tolist()


def test_weight_change_recompiles_only_the_cost_kernels(tmp_path, cache):
    codegen.build(dint(0.1), tmp_path / "a")  # noqa: F821
    mtimes = {o: (tmp_path / "a" / "dint" / o).stat().st_mtime_ns for o in RUNTIME_OBJECTS}
    time.sleep(0.01)
    f = codegen.build(dint(0.3), tmp_path / "a")  # noqa: F821  (the same folder)
    r = report(f)
    # (the cost's kernels: the value and gradient kernels, and the Gauss-Newton model's)
    assert sorted(r["compiled"]) == ["build/native/dint_describe.o", "build/native/dint_gn_kernels.o",
                                     "build/native/dint_kernels.o"], r
    assert RUNTIME_OBJECTS <= set(r["kept"])
    assert {o: (f / o).stat().st_mtime_ns for o in RUNTIME_OBJECTS} == mtimes  # not even touched
    g = codegen.build(dint(0.3), tmp_path / "b")  # noqa: F821  (a fresh folder: all from the cache)
    assert report(g)["compiled"] == []
    # the weight took effect
    u1 = codegen.load(f).solve([0.0, 0.0]).solution
    u0 = codegen.load(codegen.build(dint(0.1), tmp_path / "c")).solve([0.0, 0.0]).solution  # noqa: F821
    assert float(abs(u1 - u0).max()) > 1e-3


def test_a_changed_flag_misses_and_the_old_objects_are_not_reused(tmp_path, cache):
    f = codegen.build(dint(), tmp_path)  # noqa: F821
    flagged = generator.compile_folder(f, make_args=["EXTRA_CFLAGS=-DCODEGEN_CACHE_TEST=1"])
    assert RUNTIME_OBJECTS <= set(flagged.compiled)  # another command: compiled again
    back = generator.compile_folder(f)
    assert back.compiled == [] and RUNTIME_OBJECTS <= set(back.cached)
    opt = generator.compile_folder(f, make_args=["OPT=-O1"])
    assert RUNTIME_OBJECTS <= set(opt.compiled)


def test_a_changed_runtime_source_misses(tmp_path, cache, monkeypatch):
    codegen.build(dint(), tmp_path / "a")  # noqa: F821
    rt = tmp_path / "runtime_c"
    shutil.copytree(generator.RUNTIME, rt)
    with open(rt / "panoc.c", "a") as fh:
        fh.write("\n/* a changed runtime source */\n")
    monkeypatch.setattr(generator, "RUNTIME", rt)
    r = report(codegen.build(dint(), tmp_path / "b"))  # noqa: F821
    assert "build/native/rt_panoc.o" in r["compiled"]
    assert "build/native/rt_mpc_sets.o" in r["cached"] and "build/native/rt_mpc_sets.o" not in r["compiled"]


def test_another_prefix_misses(tmp_path, cache):
    """The runtime's symbols carry the solver's name, so another solver does not share them."""
    codegen.build(dint(), tmp_path)  # noqa: F821
    other = dint()  # noqa: F821
    other.name = "dint2"
    r = report(codegen.build(other, tmp_path))
    assert RUNTIME_OBJECTS <= set(r["compiled"])


def test_cache_off_and_the_folder_builds_alone(tmp_path, monkeypatch):
    monkeypatch.setenv("CODEGEN_CACHE_DIR", "off")
    f = codegen.build(dint(), tmp_path / "a")  # noqa: F821
    r = report(f)
    assert r["cache"] is None and RUNTIME_OBJECTS <= set(r["compiled"])
    # a copy without its build folder builds with make and a C compiler only
    copy = tmp_path / "copy" / "dint"
    shutil.copytree(f, copy, ignore=shutil.ignore_patterns("build", "*.so", "dint_server", "dint_selftest"))
    p = subprocess.run(["make", "-s", "-j2"], cwd=copy, capture_output=True, text=True, timeout=600,
                       env={"PATH": os.environ["PATH"]})
    assert p.returncode == 0, p.stderr
    run = subprocess.run([str(copy / "build" / "native" / "dint_selftest"), "1"], capture_output=True,
                         text=True, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr


# ------------------------------------------------------------------ the lock

HOLD = textwrap.dedent('''
    import sys, time
    from pathlib import Path
    from codegen.buildcache import folder_lock
    with folder_lock(Path(sys.argv[1])):
        print("held", flush=True)
        time.sleep(float(sys.argv[2]))
''')

BUILD = PROBLEM + textwrap.dedent('''
    import sys
    folder = codegen.build(dint(), sys.argv[1])
    print("built", folder, flush=True)
''')


def _env() -> dict:
    return {**os.environ, "PYTHONPATH": str(ROOT)}


def test_a_build_waits_for_the_folder_lock_and_says_for_whom(tmp_path, monkeypatch):
    monkeypatch.setenv("CODEGEN_CACHE_DIR", "off")
    folder = tmp_path / "dint"
    with buildcache.folder_lock(folder):
        p = subprocess.Popen([sys.executable, "-c", BUILD, str(tmp_path)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, env=_env())
        try:
            line = p.stderr.readline()  # the notice, after LOCK_NOTICE_S of waiting
            assert f"waiting for process {os.getpid()}" in line and str(folder) in line, line
            assert not folder.exists() and p.poll() is None  # it waited: nothing written
        except BaseException:
            p.kill()
            raise
    out, err = p.communicate(timeout=600)
    assert p.returncode == 0, err
    assert codegen.load(folder).solve([0.0, 0.0]).exit_status == "Converged"


def test_a_lock_held_too_long_is_a_clear_error(tmp_path, monkeypatch):
    folder = tmp_path / "dint"
    h = subprocess.Popen([sys.executable, "-c", HOLD, str(folder), "120"], stdout=subprocess.PIPE, text=True,
                         env=_env())
    try:
        assert h.stdout.readline().strip() == "held"
        monkeypatch.setenv("CODEGEN_BUILD_LOCK_TIMEOUT", "0.5")
        with pytest.raises(BuildError) as e:
            codegen.build(dint(), tmp_path)  # noqa: F821
        msg = str(e.value)
        assert f"{folder} is being built by process {h.pid}" in msg and "CODEGEN_BUILD_LOCK_TIMEOUT" in msg, msg
        assert not folder.exists()
    finally:
        h.kill()
        h.wait(timeout=60)
    # the holder is gone: its lock went with it
    monkeypatch.setenv("CODEGEN_BUILD_LOCK_TIMEOUT", "600")
    assert codegen.load(codegen.build(dint(), tmp_path)).nz == 8  # noqa: F821


def test_two_concurrent_builds_into_one_folder_both_succeed(tmp_path):
    env = {**_env(), "CODEGEN_CACHE_DIR": "off"}  # real compiles, so the two overlap
    procs = [subprocess.Popen([sys.executable, "-c", BUILD, str(tmp_path)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=env) for _ in range(2)]
    results = [p.communicate(timeout=900) for p in procs]
    for p, (out, err) in zip(procs, results):
        assert p.returncode == 0 and "built" in out, err
    assert codegen.load(tmp_path / "dint").solve([0.0, 0.0]).exit_status == "Converged"


def test_the_lock_is_reentrant_in_one_thread(tmp_path):
    with buildcache.folder_lock(tmp_path / "x"):
        with buildcache.folder_lock(tmp_path / "x", timeout=0.0):
            pass
    assert buildcache.lock_path(tmp_path / "x") == tmp_path / ".x.build.lock"


def _objects(root: Path, sizes) -> list:
    """Objects of the given sizes stored through the cache, oldest first (mtime one second apart)."""
    c = buildcache.ObjectCache(root)
    paths = []
    for i, n in enumerate(sizes):
        src = root.parent / f"obj{i}.o"
        src.write_bytes(b"x" * n)
        key = f"{i:02d}" + "ab" * 31
        assert c.store(key, src)
        p = c._path(key)
        os.utime(p, (1_000_000 + i, 1_000_000 + i))
        paths.append(p)
    return paths


def test_the_cache_prunes_by_its_ledger_without_listing_a_cache_under_its_limit(tmp_path):
    root = tmp_path / "cache"
    c = buildcache.ObjectCache(root)
    paths = _objects(root, [1000] * 10)
    assert c.usage() is None  # (a new cache: the first prune counts it)
    c.prune(max_bytes=12_000)
    assert c.usage() == 10_000 and all(p.exists() for p in paths)
    # under the limit: nothing is listed, so an object the ledger does not know of stays
    stray = root / "objects" / "zz" / ("zz" * 32 + ".o")
    stray.parent.mkdir(parents=True)
    stray.write_bytes(b"y" * 5000)
    c.prune(max_bytes=12_000)
    assert stray.exists() and all(p.exists() for p in paths)
    # over it: the least recently used go until 3/4 of the limit, and the ledger is recounted
    _objects(root, [3000])  # (key 00 again: 3000 bytes, then made newer than the other nine)
    os.utime(paths[0], (2_000_000, 2_000_000))
    assert c.usage() == 13_000
    c.prune(max_bytes=12_000)
    left = sorted(root.glob("objects/*/*.o"))
    total = sum(p.stat().st_size for p in left)
    assert total <= 9_000 and c.usage() == total
    assert paths[0].exists() and paths[9].exists() and stray.exists()  # the newest three stay
    assert not any(p.exists() for p in paths[1:9])


def test_a_missing_ledger_is_recounted_by_the_next_prune(tmp_path):
    """A cache from before the ledger (or whose ledger was lost): a store does not start one
    from its own object alone, the next prune counts every object."""
    root = tmp_path / "cache"
    c = buildcache.ObjectCache(root)
    _objects(root, [1000] * 4)
    c.prune(max_bytes=10_000)
    assert c.usage() == 4000
    (root / "objects" / "usage").unlink()
    _objects(root, [1000] * 5)  # (key 04: a fifth object, stored without a ledger)
    assert c.usage() is None
    c.prune(max_bytes=10_000)
    assert c.usage() == 5000 and len(list(root.glob("objects/*/*.o"))) == 5
    c.prune(max_bytes=4_000)
    assert c.usage() == 3000 and len(list(root.glob("objects/*/*.o"))) == 3
