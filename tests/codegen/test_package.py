"""The package as a user installs it: a wheel in a fresh virtual environment, outside the checkout.

The wheel is built from a copy of the checkout's sources (so the checkout gets no build folders),
installed with its declared dependencies and the extras ``[sim,tune]`` into a new virtual
environment in a temporary folder, and used from another, empty, temporary folder with nothing of
the checkout on the path:

* the README's DSL example, extracted from README.md and run exactly as printed
  (``python my_problem.py``), writes ``generated/cart/`` in that folder and prints the result the
  checkout's own build of the same problem gives;
* ``python -m codegen build my_problem.py`` writes and compiles ``generated/cart/`` there, with the
  manifest's ``source_fingerprint`` equal to the checkout's; the README's NLP block builds the same way;
* every command of the README's "Install, demo, test" section for an installed package runs as
  printed in an empty folder (examples and scenarios by name, a copied example, a two-trial
  ``sim tune`` on the local Dask cluster), and so do the simulator's README commands (``run`` cut to
  a second of flight; the minutes-long ``demo``, ``sweep`` and ``beyond`` parsed by the installed
  parser);
* a feature whose extra is missing names the install command (the extra's modules hidden).

Without a virtual environment: the extras' ranges hold requirements.txt's pins, every third-party
module the package imports is a dependency or in an extra, the Python keyword of ``--out`` is
``out=`` (``out_dir=`` warns), ``build(verbose=None)`` prints on a terminal only, the problem
file's names, and the messages in the user's words.
"""
from __future__ import annotations

import ast
import json
import math
import os
import re
import shlex
import subprocess
import sys
import tomllib
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest

from support import ROOT
from support.docs import copy_sources, readme_example

import codegen
import codegen.generator

#: the extras the fresh environment is installed with
EXTRAS = "sim,tune"


def readme_section(title: str) -> str:
    """The text of README.md's section ``## title`` (up to the next ``## ``)."""
    text = (ROOT / "README.md").read_text()
    return text.split(f"\n## {title}\n", 1)[1].split("\n## ", 1)[0]


def readme_nlp_block() -> str:
    """The python block after "**Plain NLPs.**" of README.md, as printed."""
    part = readme_section("Problem forms").split("**Plain NLPs.**", 1)[1]
    m = re.search(r"```python\n(.*?)```", part, re.S)
    assert m, "README.md: no python block in 'Plain NLPs'"
    return m.group(1)


def installed_commands() -> list[str]:
    """The indented block of "Install, demo, test" that runs in any folder once installed
    (the one after the paragraph that begins "Once installed"), comments cut."""
    part = readme_section("Install, demo, test").split("\nOnce installed", 1)[1]
    block = re.search(r"\n\n((?:    \S.*\n)+)", part)
    assert block, "README.md: no command block after 'Once installed'"
    return [re.sub(r"\s+#.*$", "", ln.strip()) for ln in block.group(1).splitlines()]


def install_commands() -> list[str]:
    """The section's pip commands (the first indented block)."""
    part = readme_section("Install, demo, test")
    block = re.search(r"\n\n((?:    \S.*\n)+)", part)
    return [re.sub(r"\s+#.*$", "", ln.strip()) for ln in block.group(1).splitlines()]


def examples_defining_problems() -> list[str]:
    """The stems of examples/*.py that define make_problem, problem or nlp at top level."""
    out = []
    for f in sorted((ROOT / "examples").glob("*.py")):
        names = set()
        for node in ast.parse(f.read_text()).body:
            if isinstance(node, ast.FunctionDef):
                names.add(node.name)
            elif isinstance(node, ast.Assign):
                names.update(t.id for t in node.targets if isinstance(t, ast.Name))
        if names & {"make_problem", "problem", "nlp"}:
            out.append(f.stem)
    return out


def _clean_env() -> dict:
    """The environment without anything that would put the checkout or the test's venv on the path."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    return env


def _run(args, cwd, timeout=600, env=None):
    r = subprocess.run([str(a) for a in args], cwd=cwd, capture_output=True, text=True, timeout=timeout,
                       env=env or _clean_env())
    return r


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
    """A fresh virtual environment with the wheel, its declared dependencies and the extras [sim,tune]
    (nothing else)."""
    d = tmp_path_factory.mktemp("fresh") / "venv"
    base = getattr(sys, "_base_executable", sys.executable)
    r = _run([base, "-m", "venv", d], cwd=d.parent, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    py = d / "bin" / "python"
    r = _run([py, "-m", "pip", "install", "-q", f"{wheel}[{EXTRAS}]"], cwd=d.parent, timeout=900)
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
            [f"sim/examples/{n}.py" for n in examples_defining_problems()] +
            [f"sim/examples/{f.name}" for f in (ROOT / "examples").glob("*.toml")] + ["codegen/__main__.py"])
    assert len(want) > 20 and len(examples_defining_problems()) >= 5
    missing = sorted(set(want) - names)
    assert not missing, missing
    meta = zipfile.ZipFile(wheel).read(next(n for n in names if n.endswith(".dist-info/METADATA"))).decode()
    assert re.search(r"^Name: mpc-codegen$", meta, re.M)
    assert re.search(r"^Requires-Dist: matplotlib.*extra == \"sim\"", meta, re.M), meta
    for extra, dist in (("tune", "optuna"), ("tune", "distributed"), ("tune", "dask"), ("all", "optuna"),
                        ("all", "matplotlib")):
        assert re.search(rf"^Requires-Dist: {dist}\b.*extra == \"{extra}\"", meta, re.M), (extra, dist)
    assert not re.search(r"^Requires-Dist: (matplotlib|optuna|dask|distributed)\b[^;]*$", meta, re.M), \
        "a feature's package became a core dependency"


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


def _hidden(modules: str, code: str) -> str:
    """Python code that runs `code` as if the modules were not installed."""
    return "import sys\n" + "".join(f"sys.modules[{m!r}] = None\n" for m in modules.split()) + code


def test_sim_from_the_wheel(venv, workdir):
    probe = ("import sim, sim.solvers as s, sim.study as st\n"
             "sc = sim.load_scenario(st.scenario_path('cylinder'))\n"
             "print(s.INSTALLED, s.EXAMPLE.is_file(), st.scenario_path('cylinder').is_file(), sc.name)\n")
    r = _run([venv, "-c", probe], cwd=workdir)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["True", "True", "True", "cylinder"], r.stdout
    # without an extra's packages, each feature names the install command
    r = _run([venv, "-c", _hidden("matplotlib", "import sim.plots")], cwd=workdir)
    assert r.returncode != 0
    assert "pip install 'mpc-codegen[sim]'" in r.stderr, r.stderr
    cli = "from sim.cli import main\nraise SystemExit(main(sys.argv[1:]))\n"
    for hidden, argv, extra in (("optuna", ["tune", "--trials", "1"], "tune"),
                                ("distributed", ["tune", "--trials", "1", "--no-report"], "tune"),
                                ("matplotlib", ["demo"], "sim"), ("matplotlib", ["sweep", "--grid", "qx.2=20"], "sim"),
                                ("matplotlib", ["run", "cylinder", "--out", "figs"], "sim")):
        r = _run([venv, "-c", _hidden(hidden, cli), *argv], cwd=workdir, timeout=120)
        assert r.returncode == 2, (argv, r.stdout, r.stderr)
        assert f"pip install 'mpc-codegen[{extra}]'" in r.stderr and hidden in r.stderr, (argv, r.stderr)
        assert not (workdir / "generated").exists() and not (workdir / "figs").exists(), argv  # nothing done


def test_extras_agree_with_requirements():
    """Every range of pyproject.toml (dependencies and extras) holds the version requirements.txt pins."""
    from packaging.requirements import Requirement

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    pins = {}
    for line in (ROOT / "requirements.txt").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, version = line.split("==")
            pins[name.lower().replace("_", "-")] = version
    reqs = [(None, r) for r in project["dependencies"]]
    reqs += [(extra, r) for extra, rs in project["optional-dependencies"].items() for r in rs]
    assert len(reqs) >= 10
    for extra, text in reqs:
        req = Requirement(text)
        name = req.name.lower().replace("_", "-")
        assert name in pins, f"{text} ({extra or 'core'}): not pinned in requirements.txt"
        assert req.specifier.contains(pins[name], prereleases=True), \
            f"{text} ({extra or 'core'}): requirements.txt pins {name}=={pins[name]}, outside the range"
    extras = project["optional-dependencies"]
    names = {e: {Requirement(r).name for r in rs} for e, rs in extras.items()}
    assert {"optuna", "dask", "distributed"} <= names["tune"]
    assert names["sim"] | names["tune"] <= names["all"]


def _imports(folder: Path) -> dict[str, set[str]]:
    """Top-level names of the modules imported anywhere in folder/*.py -> the files importing them."""
    out: dict[str, set[str]] = {}
    for f in folder.glob("*.py"):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and not node.level:
                mods = [node.module or ""]
            else:
                continue
            for m in mods:
                out.setdefault(m.split(".")[0], set()).add(f.name)
    return out


def test_every_imported_package_is_a_dependency_or_in_an_extra():
    """No feature needs a package that no extra installs: every third-party module codegen/ and sim/
    import belongs to a core dependency (codegen/: only those) or to the extras sim, tune."""
    import importlib.metadata as md
    from packaging.requirements import Requirement

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    core = {Requirement(r).name.lower() for r in project["dependencies"]}
    extras = {Requirement(r).name.lower() for e in ("sim", "tune") for r in project["optional-dependencies"][e]}
    dists = md.packages_distributions()
    local = {"codegen", "sim", "packaging"}  # packaging: a dependency of optuna, dask and distributed
    for folder, allowed in ((ROOT / "codegen", core), (ROOT / "sim", core | extras)):
        for mod, files in sorted(_imports(folder).items()):
            if mod in sys.stdlib_module_names or mod in local or not mod:
                continue
            owners = {d.lower() for d in dists.get(mod, [mod])}
            assert owners & allowed, f"{folder.name}/{sorted(files)} import {mod} ({owners}): in no dependency or extra"


def test_out_is_the_python_keyword_of_the_command_lines_out(tmp_path):
    """`--out DIR` of `python -m codegen build` and `codegen.build(..., out=DIR)` are one option; the
    former keyword out_dir= still works, with a DeprecationWarning."""
    import inspect

    from codegen.__main__ import _parser, main

    sub = next(a for a in _parser()._actions if isinstance(a, __import__("argparse")._SubParsersAction))
    opts = {o: a for a in sub.choices["build"]._actions for o in a.option_strings}
    sig = inspect.signature(codegen.build).parameters
    assert opts["--out"].dest == "out" and "out" in sig and opts["--out"].default == sig["out"].default
    assert "--out-dir" not in opts and list(sig)[:2] == ["problem", "out"]
    (tmp_path / "my_problem.py").write_text(readme_example())
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        assert main(["build", "my_problem.py", "--out", "cli", "--no-compile", "--quiet"]) == 0
    finally:
        os.chdir(cwd)
    ns: dict = {"__name__": "readme_example"}
    exec(compile(readme_example(), "README.md", "exec"), ns)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        py = codegen.build(ns["problem"], out=tmp_path / "py", compile=False, verbose=False)
    with pytest.warns(DeprecationWarning, match=r"out_dir=.*deprecated.*out="):
        old = codegen.build(ns["problem"], out_dir=tmp_path / "old", compile=False, verbose=False)
    assert py == tmp_path / "py" / "cart" and old == tmp_path / "old" / "cart"
    files = sorted(p.name for p in (tmp_path / "cli" / "cart").iterdir())
    assert files == sorted(p.name for p in py.iterdir()) == sorted(p.name for p in old.iterdir()) and len(files) > 5
    for f in ("cart_glue.c", "manifest.json"):
        if (py / f).exists():
            assert (py / f).read_text() == (tmp_path / "cli" / "cart" / f).read_text(), f
    with pytest.raises(TypeError, match="same option"):
        codegen.build(ns["problem"], out=tmp_path / "a", out_dir=tmp_path / "b", compile=False)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    # generate() (build without the compiler) spells it the same way
    assert list(inspect.signature(codegen.generate).parameters)[:2] == ["problem", "out"]
    with pytest.warns(DeprecationWarning, match=r"generate\(out_dir="):
        assert codegen.generate(ns["problem"], out_dir=tmp_path / "gen") == tmp_path / "gen" / "cart"


def test_build_prints_its_steps_on_a_terminal_only(tmp_path, capsys):
    """verbose=None: a line per step with its time when stdout is a terminal, nothing otherwise."""
    import pty

    ns: dict = {"__name__": "readme_example"}
    exec(compile(readme_example(), "README.md", "exec"), ns)
    codegen.build(ns["problem"], out=tmp_path / "a", compile=False)  # captured: not a terminal
    assert capsys.readouterr().out == ""
    codegen.build(ns["problem"], out=tmp_path / "b", compile=False, verbose=True)
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) >= 3 and all(re.fullmatch(r"  .{10,} +\d+\.\d ms", ln) for ln in lines), lines
    # the same call in a process whose stdout is a terminal (a pseudo-terminal)
    (tmp_path / "my_problem.py").write_text(readme_example())
    code = "import my_problem, codegen; codegen.build(my_problem.problem, out='t', compile=False); print('done')"
    master, slave = pty.openpty()
    p = subprocess.Popen([sys.executable, "-c", code], cwd=tmp_path, stdout=slave, stderr=subprocess.PIPE,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)))
    os.close(slave)
    out = b""
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:
            break
        if not chunk:
            break
        out += chunk
    os.close(master)
    assert p.wait(120) == 0, p.stderr.read()
    text = out.decode().replace("\r\n", "\n")
    assert re.search(r"^  rendered glue.* ms$", text, re.M) and re.search(r"^  total +\d+\.\d ms$", text, re.M), text
    # quiet when asked, on a terminal too
    code = code.replace("compile=False", "compile=False, verbose=False")
    master, slave = pty.openpty()
    p = subprocess.Popen([sys.executable, "-c", code], cwd=tmp_path, stdout=slave, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    os.close(slave)
    out = b""
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:
            break
        if not chunk:
            break
        out += chunk
    os.close(master)
    assert p.wait(120) == 0 and out.decode().strip() == "done", out


def test_build_finds_the_problem_under_the_readme_names(tmp_path):
    """make_problem(), problem, nlp, or the only Problem/Nlp a file defines; otherwise a plain error."""
    from types import SimpleNamespace

    from codegen.__main__ import find_problem

    def nlp(name):
        n = codegen.Nlp(name, nz=1)
        n.cost(lambda z, p: z[0] ** 2)
        return n

    a, b = nlp("a"), nlp("b")
    assert find_problem(SimpleNamespace(nlp=a), "f.py") is a
    assert find_problem(SimpleNamespace(problem=a, nlp=b), "f.py") is a
    assert find_problem(SimpleNamespace(make_problem=lambda: b, problem=a), "f.py") is b
    assert find_problem(SimpleNamespace(rosen=a, x=1), "f.py") is a
    with pytest.raises(codegen.CodegenError, match=r"several problems \(a, b\)"):
        find_problem(SimpleNamespace(a=a, b=b), "f.py")
    with pytest.raises(codegen.CodegenError, match=r"`nlp` is a int, not a codegen.Problem"):
        find_problem(SimpleNamespace(nlp=3), "f.py")
    with pytest.raises(codegen.CodegenError, match=r"--tuning needs a make_problem"):
        find_problem(SimpleNamespace(nlp=a), "f.py", tuning={"Qx": [1.0]})
    # the help says so, and names the packaged examples
    r = _run([sys.executable, "-m", "codegen", "build", "--help"], cwd=tmp_path,
             env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert r.returncode == 0
    help_text = " ".join(r.stdout.split())
    assert "`make_problem()`, `problem` or `nlp`" in help_text and "codegen.Nlp" in help_text, help_text
    for name in examples_defining_problems():
        assert name in help_text.split("packaged examples:")[-1], name


def test_messages_in_the_users_words(tmp_path):
    """The method the user called, the setting the user misspelt with the closest valid name first."""
    n = codegen.Nlp("vec", nz=2)
    n.parameter("a", 1, default=[1.0])
    n.cost(lambda z, p: z)  # a vector, not a scalar
    with pytest.raises(codegen.ProblemError, match=r"^Nlp\.cost: expected a scalar, got shape \(2, 1\)"):
        codegen.build(n, out=tmp_path, compile=False)
    assert not (tmp_path / "vec").exists()
    n = codegen.Nlp("vec", nz=2)
    n.parameter("a", 1, default=[1.0])
    n.cost(lambda z, p: z[0] ** 2)
    n.inequalities(lambda z, p: ca_horzcat(z))
    with pytest.raises(codegen.ProblemError, match=r"^Nlp\.inequalities: expected a column vector"):
        n.finalize()
    with pytest.raises(codegen.ProblemError, match=r"unknown setting 'tolerence'; did you mean 'tolerance'\?"):
        n.settings(tolerence=1e-6)
    ns: dict = {}
    exec(compile(readme_nlp_block(), "README.md", "exec"), ns)
    solver = codegen.load(codegen.build(ns["nlp"], out=tmp_path, verbose=False))
    before = solver.settings
    with pytest.raises(codegen.SolverError) as e:
        solver.set_settings(tolerance=1e-5, max_inner_iteration=100)
    msg = str(e.value)
    assert msg.startswith("set_settings: unknown setting 'max_inner_iteration'; did you mean 'max_inner_iterations'?"), msg
    assert "cannot be changed" not in msg.split("did you mean")[0]
    with pytest.raises(codegen.SolverError, match=r"^set_settings: setting 'lbfgs_memory' cannot be changed at run time"):
        solver.set_settings(lbfgs_memory=5)
    assert solver.settings == before  # nothing changed


def ca_horzcat(z):
    import casadi as ca
    return ca.horzcat(z, z)


def test_readme_nlp_block_builds_from_the_command_line(venv, workdir):
    """The NLP block of "Plain NLPs", saved as a file, builds as printed with `python -m codegen build`."""
    (workdir / "rosen_nlp.py").write_text(readme_nlp_block())
    r = _run([venv, "-m", "codegen", "build", "rosen_nlp.py"], cwd=workdir)
    assert r.returncode == 0, r.stdout + r.stderr
    folder = workdir / "generated" / "rosen"
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["form"] == "nlp" and (folder / "librosen.so").exists()
    # and solves: the constraint met by numpy on the returned z
    r = _run([venv, "-c", "import codegen, json; r = codegen.load('generated/rosen').solve([1.0]); "
                          "print(json.dumps([r.exit_status, list(r.solution)]))"], cwd=workdir)
    assert r.returncode == 0, r.stderr
    status, z = json.loads(r.stdout.strip().splitlines()[-1])
    assert len(z) == 2 and z[0] + z[1] - 1.2 <= 1e-3 and math.hypot(*z) <= 1.5 + 1e-9, (status, z)


def test_readme_install_section_from_an_empty_folder(venv, workdir, wheel):
    """Every command of "Install, demo, test" for an installed package, as printed, in an empty folder."""
    meta = zipfile.ZipFile(wheel).read(next(n for n in zipfile.ZipFile(wheel).namelist()
                                            if n.endswith(".dist-info/METADATA"))).decode()
    provided = set(re.findall(r"^Provides-Extra: (\S+)$", meta, re.M))
    for cmd in install_commands():  # the wheel is installed by the fixture: the extras these name exist
        args = shlex.split(cmd)
        assert args[:2] == ["pip", "install"], cmd
        m = re.fullmatch(r"\.(?:\[(\w+)\])?", args[2])
        assert m and (m.group(1) is None or m.group(1) in provided), (cmd, provided)
    commands = installed_commands()
    assert any(c.startswith("python -m sim tune") for c in commands)
    assert not list(workdir.iterdir())
    names = examples_defining_problems()
    seen = set()
    for cmd in commands:
        args = shlex.split(cmd)
        assert args[0] == "python", cmd
        r = _run([venv, *args[1:]], cwd=workdir, timeout=900)
        assert r.returncode == 0, f"{cmd}\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
        key = " ".join(args[1:4])
        seen.add(key)
        if args[1:4] == ["-m", "codegen", "examples"] and "--copy" not in args:
            listed = [ln.split()[0] for ln in r.stdout.splitlines() if ln and not ln.startswith(("(", " "))]
            assert listed == names, r.stdout
        elif "--copy" in args:
            name = args[args.index("--copy") + 1]
            assert (workdir / f"{name}.py").read_text() == (ROOT / "examples" / f"{name}.py").read_text()
        elif args[1:4] == ["-m", "codegen", "build"]:
            stem = Path(args[4]).stem
            assert f"codegen: wrote generated/{stem}" in r.stdout, r.stdout
            assert json.loads((workdir / "generated" / stem / "manifest.json").read_text())["name"] == stem
            assert (workdir / "generated" / stem / f"lib{stem}.so").exists()
        elif args[1:4] == ["-m", "sim", "run"]:
            summary = json.loads(r.stdout.strip().splitlines()[-1])
            assert summary["scenario"] == args[4] and summary["steps"] > 0, summary
            assert isinstance(summary["reached"], bool) and math.isfinite(summary["min_clearance_m"])
        elif args[1:4] == ["-m", "sim", "tune"]:
            out = workdir / args[args.index("--out") + 1]
            trials = (out / "trials.csv").read_text().splitlines()
            assert len(trials) == 1 + int(args[args.index("--trials") + 1]), trials
            assert (out / "best.toml").exists() and (out / "report.md").exists() and (out / "study.db").exists()
            assert "on a local cluster of" in r.stdout, r.stdout
        else:
            pytest.fail(f"README.md: no check for {cmd!r}; add one to tests/codegen/test_package.py")
    assert {"-m codegen examples", "-m codegen build", "-m sim run", "-m sim tune"} <= seen


def test_sim_readme_commands_from_an_empty_folder(venv, workdir):
    """sim/README.md's commands in an empty folder: `run` flown (a second of flight; the --server
    variants need a running server, tests/project/test_docs.py runs them), the others parsed by the installed
    simulator's own parser (they fly for minutes; `tune` flies in the test above)."""
    from support.docs import PLACEHOLDERS, doc_commands, variants

    cmds = [c.text for c in doc_commands() if c.source == "sim/README.md" and c.text.startswith("python -m sim")]
    assert len(cmds) >= 6
    parse = "import sys\nfrom sim.cli import _parser\n_parser().parse_args(sys.argv[1:])\n"
    flown = 0
    for text in cmds:
        for v in variants(text):
            argv = [PLACEHOLDERS.get(a, a) for a in v[3:]]
            argv = [str(workdir / "out") if a == "DIR" else a for a in argv]
            if not argv:
                r = _run([venv, "-m", "sim", "--help"], cwd=workdir)
                assert r.returncode == 0 and "packaged one" in r.stdout, r.stdout
                continue
            r = _run([venv, "-c", parse, *argv], cwd=workdir, timeout=60)
            assert r.returncode == 0, (argv, r.stderr)
            if argv[0] != "run" or "--server" in argv:
                continue
            r = _run([venv, "-m", "sim", *argv, "--max-time", "1", "--no-progress"], cwd=workdir)
            assert r.returncode == 0, (argv, r.stderr[-3000:])
            summary = json.loads(r.stdout.strip().splitlines()[-1])
            assert summary["scenario"] == argv[1] and summary["duration_s"] <= 1.0 + 1e-9, summary
            flown += 1
    assert flown >= 4


def test_sim_commands_take_scenario_names(tmp_path, monkeypatch):
    """`sim run`, `demo`, `tune` and `sweep` take a packaged scenario's name as well as a file; a name that
    is neither says so, with the closest name and the list."""
    import sim.report
    from sim.cli import main
    from sim.scene import ScenarioError, scenario_file, scenario_names
    from sim.study import scenario_path

    names = scenario_names()
    assert names == sorted(p.stem for p in (ROOT / "scenarios").glob("*.json")) and "cylinder" in names
    own = tmp_path / "mine.json"
    own.write_text((ROOT / "scenarios" / "crossing.json").read_text())
    monkeypatch.chdir(tmp_path)  # where no scenarios/ folder is
    assert scenario_file("cylinder") == scenario_file("scenarios/cylinder.json") == ROOT / "scenarios" / "cylinder.json"
    assert scenario_file(str(own)) == own and scenario_path("two_walls") == ROOT / "scenarios" / "two_walls.json"
    with pytest.raises(ScenarioError, match=r"cylindr: no such scenario file.*did you mean 'cylinder'\? packaged: "):
        scenario_file("cylindr")
    # demo: the scenarios given, those with moving circles flown with the moving-obstacle controllers
    calls = []
    monkeypatch.setattr(sim.report, "run_demo", lambda out, **kw: calls.append(kw) or [])
    assert main(["demo", "cylinder", str(own), "opening", "--out", str(tmp_path / "d"), "--no-progress"]) == 0
    assert calls[-1]["scenarios"] == ["cylinder", "opening"] and calls[-1]["moving_scenarios"] == [str(own)]
    assert main(["demo", "--out", str(tmp_path / "d")]) == 0
    assert calls[-1]["scenarios"] == list(sim.report.PAPER_SCENARIOS)
    assert calls[-1]["moving_scenarios"] == list(sim.report.MOVING_SCENARIOS)
    assert main(["demo", "nowhere", "--out", str(tmp_path / "d")]) == 2 and len(calls) == 2
    # tune reads its battery by name, or from a file
    from sim.tune import TuneError, read_battery
    battery = read_battery(["cylinder", str(own)])
    assert battery.names == ["cylinder", "crossing"]
    with pytest.raises(TuneError, match="cylindr"):
        read_battery(["cylindr"])
    # every subcommand's --help names them
    for sub in ("run", "demo", "tune"):
        r = _run([sys.executable, "-m", "sim", sub, "--help"], cwd=tmp_path, env=dict(os.environ, PYTHONPATH=str(ROOT)))
        assert r.returncode == 0 and all(n in " ".join(r.stdout.split()) for n in names), (sub, r.stdout)
