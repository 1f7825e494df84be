"""The shape of the Python code in codegen/ and sim/, read with `ast` (nothing is imported):

- no import circle among the project's modules (imports inside functions count; imports under
  ``if TYPE_CHECKING:`` do not, they never run);
- no file over 700 lines;
- no function over 120 lines.

sim/ meets all three. codegen/ is checked against a list of today's known offenders: a new one
fails, a fixed one only needs its entry removed (the list can only shrink).

And the tests' own layout: every test module sits in a layer folder of tests/ (no ``__init__.py``
there), its name is unique, no test module (nor conftest.py, nor the support package) imports
a test module or conftest (what several modules share lives in tests/support/), and no test
module locates the repository from its own file (support.ROOT does).
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

from support import ROOT

PACKAGES = ("codegen", "sim")
MAX_FILE_LINES = 700
MAX_FUNCTION_LINES = 120

#: the folders of tests/ that hold test modules, one per layer of the code
TEST_LAYERS = ("codegen", "runtime", "server", "clients", "sim", "oracles", "project")
#: what else tests/ holds: the shared fixtures, the shared helpers, the C tests
TEST_SHARED = ("conftest.py", "support", "c")

#: codegen/ files over MAX_FILE_LINES today
KNOWN_LONG_FILES_CODEGEN = {
    "codegen/binding.py",      # 767
    "codegen/client.py",       # 803
    "codegen/sets.py",         # 753
}
#: codegen/ functions over MAX_FUNCTION_LINES today, as "path:qualified name"
KNOWN_LONG_FUNCTIONS_CODEGEN = {
    "codegen/lowering.py:FinalProblem.__init__",     # 298
}
#: import circles among codegen/ modules today, each as the set of its modules
KNOWN_CIRCLES_CODEGEN: list[frozenset[str]] = [
    frozenset({"codegen", "codegen.generator"}),     # generator.py: from . import __version__
]


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _files() -> dict[str, Path]:
    """Module name -> file of every Python file under the packages."""
    out = {}
    for pkg in PACKAGES:
        for p in sorted((ROOT / pkg).rglob("*.py")):
            out[_module_name(p)] = p
    return out


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")


def _imports(tree: ast.AST) -> list[ast.Import | ast.ImportFrom]:
    """Every import statement that can run, at any depth."""
    found: list[ast.Import | ast.ImportFrom] = []

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            found.append(node)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return found


def import_graph() -> dict[str, set[str]]:
    """Module -> the project modules it imports (the deepest module an import names)."""
    files = _files()
    graph: dict[str, set[str]] = {m: set() for m in files}
    for mod, path in files.items():
        package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        for node in _imports(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                if node.level:
                    base_parts = package.split(".")
                    base_parts = base_parts[:len(base_parts) - (node.level - 1)]
                    base = ".".join(base_parts + ([node.module] if node.module else []))
                else:
                    base = node.module or ""
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in files else base for a in node.names]
            for t in targets:
                while t and t not in files:       # `import codegen.x.y` names module codegen.x.y or a parent
                    t = t.rpartition(".")[0]
                if t and t != mod:
                    graph[mod].add(t)
    return graph


def circles(graph: dict[str, set[str]]) -> list[frozenset[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[frozenset[str]] = []
    counter = [0]

    def strong(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(frozenset(comp))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    return out


def long_files() -> dict[str, int]:
    """Repository-relative path -> line count of every file over MAX_FILE_LINES."""
    out = {}
    for path in _files().values():
        n = len(path.read_text().splitlines())
        if n > MAX_FILE_LINES:
            out[str(path.relative_to(ROOT))] = n
    return out


def long_functions() -> dict[str, int]:
    """"path:Class.function" -> line count of every function over MAX_FUNCTION_LINES."""
    out = {}
    for path in _files().values():
        rel = str(path.relative_to(ROOT))

        def visit(node: ast.AST, prefix: str) -> None:
            for child in ast.iter_child_nodes(node):
                if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    n = child.end_lineno - child.lineno + 1
                    if n > MAX_FUNCTION_LINES:
                        out[f"{rel}:{prefix}{child.name}"] = n
                    visit(child, f"{prefix}{child.name}.")
                elif isinstance(child, ast.ClassDef):
                    visit(child, f"{prefix}{child.name}.")
                else:
                    visit(child, prefix)

        visit(ast.parse(path.read_text(), rel), "")
    return out


def _test_files() -> list[Path]:
    """Every Python file under tests/ (test modules, conftest.py, the support package)."""
    return sorted(p for p in (ROOT / "tests").rglob("*.py") if "__pycache__" not in p.parts)


def _is_test_module(path: Path) -> bool:
    return path.name.startswith("test_") and path.suffix == ".py"


def imports_of_test_modules() -> list[str]:
    """"path:line name" of every import under tests/ that names a test module or conftest."""
    found = []
    for path in _test_files():
        rel = path.relative_to(ROOT)
        for node in _imports(ast.parse(path.read_text(), str(rel))):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] + [a.name for a in node.names if not node.module]
            for name in names:
                parts = name.split(".")
                if any(p.startswith("test_") or p == "conftest" for p in parts):
                    found.append(f"{rel}:{node.lineno} {name}")
    return found


def file_relative_paths() -> list[str]:
    """"path:line" of every use of __file__ in a test module (a path computed from the module's
    own place breaks when the module moves; support.ROOT is the repository)."""
    return [f"{p.relative_to(ROOT)}:{n.lineno}" for p in _test_files() if _is_test_module(p)
            for n in ast.walk(ast.parse(p.read_text(), str(p))) if isinstance(n, ast.Name) and n.id == "__file__"]


def misplaced_tests() -> list[str]:
    """What in tests/ breaks the layout: a test module outside a layer folder (or deeper in
    one), an __init__.py in a layer folder, two test modules of one name, an unknown entry."""
    tests = ROOT / "tests"
    out = []
    seen: dict[str, Path] = {}
    for path in _test_files():
        rel = path.relative_to(tests)
        if _is_test_module(path):
            if len(rel.parts) != 2 or rel.parts[0] not in TEST_LAYERS:
                out.append(f"tests/{rel}: not in a layer folder {TEST_LAYERS}")
            if path.name in seen:
                out.append(f"tests/{rel}: same name as tests/{seen[path.name].relative_to(tests)}")
            seen.setdefault(path.name, path)
        elif rel.parts[0] in TEST_LAYERS:
            out.append(f"tests/{rel}: a layer folder holds test modules only (helpers go to tests/support/)")
    for entry in sorted(tests.iterdir()):
        if entry.name not in TEST_LAYERS + TEST_SHARED and entry.name != "__pycache__":
            out.append(f"tests/{entry.name}: neither a layer folder nor {TEST_SHARED}")
    return out


def _in(pkg: str, name: str) -> bool:
    return name == pkg or name.startswith(pkg + ".") or name.startswith(pkg + "/")


# ------------------------------------------------------------------------ the checker itself
def test_the_checks_see_a_circle_a_long_function_and_function_level_imports(tmp_path, monkeypatch):
    """The checks find what they look for: a circle made by an import inside a function, one
    through ``from . import``, a TYPE_CHECKING import left out, a 121-line function."""
    pkg = tmp_path / "sim"
    (pkg / "sub").mkdir(parents=True)
    (tmp_path / "codegen").mkdir()
    (tmp_path / "codegen" / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from .b import g\n    return g\n")
    (pkg / "b.py").write_text("from . import a\ng = 1\n")
    (pkg / "c.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .d import x\n")
    (pkg / "d.py").write_text("from sim.c import TYPE_CHECKING\n")
    (pkg / "sub" / "__init__.py").write_text("from ..a import f\n")
    (pkg / "e.py").write_text("def long():\n" + "    x = 1\n" * 120)
    monkeypatch.setitem(globals(), "ROOT", tmp_path)
    g = import_graph()
    assert g["sim.a"] == {"sim.b"} and g["sim.b"] == {"sim.a"}
    assert g["sim.c"] == set() and g["sim.d"] == {"sim.c"} and g["sim.sub"] == {"sim.a"}
    assert circles(g) == [frozenset({"sim.a", "sim.b"})]
    assert long_functions() == {"sim/e.py:long": 121}
    assert long_files() == {}


def test_the_checks_see_a_test_importing_a_test_and_a_test_out_of_place(tmp_path, monkeypatch):
    """The tests' checks find what they look for: a test module importing another (at the top and
    inside a function), conftest imported, a test module at the top of tests/, an __init__.py in
    a layer folder, one name twice, a stray folder; imports from support pass."""
    t = tmp_path / "tests"
    for d in ("codegen", "server", "support", "misc"):
        (t / d).mkdir(parents=True)
    (t / "conftest.py").write_text("from support import ROOT\n")
    (t / "support" / "__init__.py").write_text("import os\n")
    (t / "codegen" / "test_a.py").write_text("from support.docs import x\nfrom test_b import y\n")
    (t / "server" / "test_b.py").write_text("def f():\n    import test_a\n    from conftest import ROOT\n")
    (t / "server" / "__init__.py").write_text("")
    (t / "test_top.py").write_text("")
    (t / "server" / "test_a.py").write_text("from . import test_b\nHERE = __file__\n")
    monkeypatch.setitem(globals(), "ROOT", tmp_path)
    assert imports_of_test_modules() == ["tests/codegen/test_a.py:2 test_b", "tests/server/test_a.py:1 test_b",
                                     "tests/server/test_b.py:2 test_a", "tests/server/test_b.py:3 conftest"]
    assert file_relative_paths() == ["tests/server/test_a.py:2"]
    assert misplaced_tests() == [
        "tests/server/__init__.py: a layer folder holds test modules only (helpers go to tests/support/)",
        "tests/server/test_a.py: same name as tests/codegen/test_a.py",
        "tests/test_top.py: not in a layer folder " + str(TEST_LAYERS),
        "tests/misc: neither a layer folder nor " + str(TEST_SHARED),
        "tests/test_top.py: neither a layer folder nor " + str(TEST_SHARED)]


# ------------------------------------------------------------------------------------ tests/
def test_no_test_module_imports_another():
    """Test modules, conftest.py and tests/support/ import no test module and not conftest."""
    found = imports_of_test_modules()
    assert found == [], "imports of test modules (move what they share to tests/support/):\n" + "\n".join(found)


def test_no_test_module_finds_the_repository_from_its_own_place():
    found = file_relative_paths()
    assert found == [], "__file__ in test modules (use support.ROOT): " + ", ".join(found)


def test_tests_live_in_the_layer_folders():
    found = misplaced_tests()
    assert found == [], "\n".join(found)
    layers = {p.parent.name for p in _test_files() if _is_test_module(p)}
    assert layers == set(TEST_LAYERS), layers


# ------------------------------------------------------------------------------------- sim/
def test_sim_has_no_import_circle():
    found = [sorted(c) for c in circles(import_graph()) if any(_in("sim", m) for m in c)]
    assert found == [], f"import circles through sim/: {found}"


def test_sim_files_at_most_700_lines():
    found = {p: n for p, n in long_files().items() if _in("sim", p)}
    assert found == {}, f"sim/ files over {MAX_FILE_LINES} lines: {found}"


def test_sim_functions_at_most_120_lines():
    found = {f: n for f, n in long_functions().items() if _in("sim", f)}
    assert found == {}, f"sim/ functions over {MAX_FUNCTION_LINES} lines: {found}"


def test_sim_tune_package_by_who_runs_what():
    """What a worker runs (sim.tune.trial) and the search space import nothing of the study, the
    report or the command; the trial imports no Optuna, not even inside a function."""
    g = import_graph()
    for mod in ("sim.tune.space", "sim.tune.trial"):
        assert not {"sim.tune.study", "sim.tune.report", "sim.tune.cli", "sim.tune"} & g[mod], (mod, g[mod])
    tree = ast.parse(_files()["sim.tune.trial"].read_text())
    top = {a.name.split(".")[0] for n in _imports(tree) if isinstance(n, ast.Import) for a in n.names}
    top |= {(n.module or "").split(".")[0] for n in _imports(tree) if isinstance(n, ast.ImportFrom) and not n.level}
    assert "optuna" not in top and "numpy" in top


# --------------------------------------------------------------------------------- codegen/
def test_codegen_no_new_import_circle():
    found = [c for c in circles(import_graph()) if all(_in("codegen", m) for m in c)]
    new = [sorted(c) for c in found if c not in KNOWN_CIRCLES_CODEGEN]
    fixed = [sorted(c) for c in KNOWN_CIRCLES_CODEGEN if c not in found]
    print(f"codegen/ import circles: {[sorted(c) for c in found]}; fixed since listed: {fixed}")
    assert new == [], f"new import circles in codegen/: {new}"


def test_codegen_no_new_file_over_700_lines():
    found = {p: n for p, n in long_files().items() if _in("codegen", p)}
    print(f"codegen/ files over {MAX_FILE_LINES} lines: {found}; "
          f"fixed since listed: {sorted(KNOWN_LONG_FILES_CODEGEN - set(found))}")
    new = {p: n for p, n in found.items() if p not in KNOWN_LONG_FILES_CODEGEN}
    assert new == {}, f"codegen/ files over {MAX_FILE_LINES} lines, not in the known list: {new}"


def test_codegen_no_new_function_over_120_lines():
    found = {f: n for f, n in long_functions().items() if _in("codegen", f)}
    print(f"codegen/ functions over {MAX_FUNCTION_LINES} lines: {found}; "
          f"fixed since listed: {sorted(KNOWN_LONG_FUNCTIONS_CODEGEN - set(found))}")
    new = {f: n for f, n in found.items() if f not in KNOWN_LONG_FUNCTIONS_CODEGEN}
    assert new == {}, f"codegen/ functions over {MAX_FUNCTION_LINES} lines, not in the known list: {new}"


@pytest.mark.parametrize("pkg", PACKAGES)
def test_every_file_parses(pkg):
    """Every Python file of the package parses (a file the checks skip would hide offenders)."""
    paths = [p for p in _files().values() if p.relative_to(ROOT).parts[0] == pkg]
    assert len(paths) >= 10
    for p in paths:
        ast.parse(p.read_text(), str(p))
