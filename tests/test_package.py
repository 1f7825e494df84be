"""The package as a user installs it: a wheel in a fresh virtual environment, outside the checkout.

The wheel is built from a copy of the checkout's sources (so the checkout gets no build folders),
installed with its declared dependencies into a new virtual environment in a temporary folder, and
used from another temporary folder with nothing of the checkout on the path:

* the README's DSL example, extracted from README.md and run exactly as printed
  (``python my_problem.py``), writes ``generated/cart/`` in that folder and prints the result the
  checkout's own build of the same problem gives;
* ``python -m codegen build my_problem.py`` writes and compiles ``generated/cart/`` there, with the
  manifest's ``source_fingerprint`` equal to the checkout's;
* the simulator finds its scenarios and the flagship inside the package, and without matplotlib
  (not a dependency of the core) its figures say which extra to install.
"""
from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT

import codegen
import codegen.generator

#: what the wheel is built from (the rest of the checkout is not part of the distribution)
SOURCES = ["codegen", "templates", "runtime_c", "sim", "scenarios", "examples", "pyproject.toml", "README.md"]


def readme_example() -> str:
    """The first python block of README.md's section "A problem in the DSL", as printed."""
    text = (ROOT / "README.md").read_text()
    section = text.split("\n## A problem in the DSL\n", 1)[1]
    m = re.search(r"```python\n(.*?)```", section, re.S)
    assert m, "README.md: no python block in 'A problem in the DSL'"
    return m.group(1)


def _clean_env() -> dict:
    """The environment without anything that would put the checkout or the test's venv on the path."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    return env


def _run(args, cwd, timeout=600, env=None):
    r = subprocess.run([str(a) for a in args], cwd=cwd, capture_output=True, text=True, timeout=timeout,
                       env=env or _clean_env())
    return r


def copy_sources(dst: Path) -> Path:
    """The distribution's sources copied to dst (a build there leaves the checkout untouched)."""
    for name in SOURCES:
        s = ROOT / name
        if s.is_dir():
            shutil.copytree(s, dst / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(s, dst / name)
    return dst


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    src = copy_sources(tmp_path_factory.mktemp("wheel_src"))
    dist = tmp_path_factory.mktemp("dist")
    r = _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", dist, src],
             cwd=src, timeout=300, env=dict(os.environ))
    assert r.returncode == 0, r.stdout + r.stderr
    wheels = list(dist.glob("mpc_codegen-*.whl"))
    assert len(wheels) == 1, wheels
    return wheels[0]


@pytest.fixture(scope="module")
def venv(wheel, tmp_path_factory) -> Path:
    """A fresh virtual environment with the wheel and its declared dependencies (nothing else)."""
    d = tmp_path_factory.mktemp("fresh") / "venv"
    base = getattr(sys, "_base_executable", sys.executable)
    r = _run([base, "-m", "venv", d], cwd=d.parent, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    py = d / "bin" / "python"
    r = _run([py, "-m", "pip", "install", "-q", wheel], cwd=d.parent, timeout=900)
    assert r.returncode == 0, r.stdout + r.stderr
    return py


@pytest.fixture
def workdir(tmp_path) -> Path:
    d = tmp_path / "user"
    d.mkdir()
    assert ROOT not in d.parents
    return d


def test_wheel_carries_templates_runtime_and_sim_data(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    want = ([f"codegen/templates/{f.name}" for f in (ROOT / "templates").glob("*.j2")] +
            [f"codegen/runtime_c/{f.name}" for f in (ROOT / "runtime_c").glob("*.[ch]")] +
            [f"sim/scenarios/{f.name}" for f in (ROOT / "scenarios").glob("*.json")] +
            ["sim/examples/uav_nav.py", "sim/examples/uav_nav.tuning.toml", "codegen/__main__.py"])
    assert len(want) > 20
    missing = sorted(set(want) - names)
    assert not missing, missing
    meta = zipfile.ZipFile(wheel).read(next(n for n in names if n.endswith(".dist-info/METADATA"))).decode()
    assert re.search(r"^Name: mpc-codegen$", meta, re.M)
    assert re.search(r"^Requires-Dist: matplotlib.*extra == \"sim\"", meta, re.M), meta


def test_installed_package_is_the_wheel(venv, workdir):
    r = _run([venv, "-c", "import codegen, codegen.generator as g; print(codegen.__file__); print(g.TEMPLATES)"],
             cwd=workdir)
    assert r.returncode == 0, r.stderr
    module, templates = r.stdout.split()
    assert Path(module).is_relative_to(venv.parent.parent), module
    assert Path(templates) == Path(module).parent / "templates"


def test_readme_example_from_the_wheel(venv, workdir, tmp_path):
    code = readme_example()
    (workdir / "my_problem.py").write_text(code)
    r = _run([venv, "my_problem.py"], cwd=workdir)
    assert r.returncode == 0, r.stdout + r.stderr
    assert (workdir / "generated" / "cart" / "libcart.so").exists()
    m = re.search(r"^(\w+) \[([^\]]*)\] (\S+) (\S+) (\S+)$", r.stdout, re.M)
    assert m, r.stdout
    status, u0, cost, f2, ms = m.group(1), np.array(m.group(2).split(), float), *map(float, m.groups()[2:])
    # the same problem built from the checkout
    ns: dict = {"__name__": "readme_example"}
    exec(compile(code, "README.md", "exec"), ns)
    ref = codegen.load(codegen.build(ns["problem"], tmp_path / "checkout_build")).solve([1.0, 0.0, 0.0, 0.0])
    if "NotConvergedOutOfTime" in (status, ref.exit_status):
        pytest.skip("the 10 ms time budget decided one of the two solves")
    assert status == ref.exit_status == "Converged"
    assert u0.shape == (1,) and abs(u0[0] - ref.u0[0]) <= 1e-6 * max(1.0, abs(ref.u0[0]))
    assert cost == ref.cost and f2 == ref.f2_norm  # printed with repr: the same double
    assert 0 <= ms < 1e4 and math.isfinite(ms)


def test_command_line_build_from_the_wheel(venv, workdir):
    (workdir / "my_problem.py").write_text(readme_example())
    r = _run([venv, "-m", "codegen", "build", "my_problem.py"], cwd=workdir)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "codegen: wrote generated/cart" in r.stdout, r.stdout
    folder = workdir / "generated" / "cart"
    for f in ("libcart.so", "cart_server", "cart_solver.h", "manifest.json"):
        assert (folder / f).exists(), f
    import json
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["source_fingerprint"] == codegen.generator.source_fingerprint()
    # a mistake in the problem file is reported, nothing is written
    (workdir / "bad.py").write_text("x = 1\n")
    r = _run([venv, "-m", "codegen", "build", "bad.py"], cwd=workdir)
    assert r.returncode == 1 and "defines neither `problem` nor `make_problem()`" in r.stderr, r.stderr


def test_sim_from_the_wheel(venv, workdir):
    probe = ("import sim, sim.solvers as s, sim.study as st\n"
             "sc = sim.load_scenario(st.scenario_path('cylinder'))\n"
             "print(s.INSTALLED, s.EXAMPLE.is_file(), st.scenario_path('cylinder').is_file(), sc.name)\n")
    r = _run([venv, "-c", probe], cwd=workdir)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["True", "True", "True", "cylinder"], r.stdout
    r = _run([venv, "-c", "import sim.plots"], cwd=workdir)
    assert r.returncode != 0
    assert "pip install 'mpc-codegen[sim]'" in r.stderr, r.stderr
