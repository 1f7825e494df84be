"""The example problems shipped with the package, by name.

A checkout has them in ``examples/``; an installed wheel carries the same files as package data
(``site-packages/sim/examples``, beside the simulator that flies the flagship). An example is a
Python file there that defines a problem the way ``python -m codegen build`` looks for one
(``make_problem()``, ``problem`` or ``nlp``); its name is the file's stem.

    python -m codegen examples                  # one line each
    python -m codegen build uav_nav             # the packaged file, from any folder
    python -m codegen examples --copy crane     # crane.py into the current folder, to edit
"""
from __future__ import annotations

import ast
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional

from .errors import CodegenError

_PACKAGE = Path(__file__).resolve().parent
#: where the examples are: the wheel's sim/examples, or the checkout's examples/
EXAMPLES_DIR = (_PACKAGE.parent / "sim" / "examples") if (_PACKAGE.parent / "sim" / "examples").is_dir() \
    else _PACKAGE.parent / "examples"
#: the names ``python -m codegen build`` looks for, in this order (a function is called)
PROBLEM_NAMES = ("make_problem", "problem", "nlp")


@dataclass(frozen=True)
class Example:
    """One packaged example: its name, file and the first line of its docstring."""
    name: str
    path: Path
    summary: str


def _describe(path: Path) -> Optional[str]:
    """The first docstring line of a file that defines a problem under one of PROBLEM_NAMES."""
    try:
        tree = ast.parse(path.read_text(), str(path))
    except (OSError, SyntaxError):
        return None
    names = set()
    for node in tree.body:
        if isinstance(node, ast.FunctionDef):
            names.add(node.name)
        elif isinstance(node, ast.Assign):
            names.update(t.id for t in node.targets if isinstance(t, ast.Name))
    if not names & set(PROBLEM_NAMES):
        return None
    doc = ast.get_docstring(tree) or ""
    return doc.strip().splitlines()[0] if doc.strip() else ""


def list_examples() -> List[Example]:
    """Every packaged example, by name."""
    out = []
    for path in sorted(EXAMPLES_DIR.glob("*.py")):
        summary = _describe(path)
        if summary is not None:
            out.append(Example(path.stem, path, summary))
    return out


def example_names() -> List[str]:
    """The packaged examples' names."""
    return [e.name for e in list_examples()]


def find_example(arg: str) -> Optional[Example]:
    """The packaged example that ``arg`` names: ``uav_nav``, ``uav_nav.py`` or ``examples/uav_nav.py``
    (when no such file exists where the command runs); None for anything else."""
    p = Path(arg)
    if p.suffix not in ("", ".py") or (len(p.parts) > 1 and p.parent.name != "examples"):
        return None
    for e in list_examples():
        if e.name == p.stem:
            return e
    return None


def copy_example(name: str, dest: Path = Path("."), force: bool = False) -> List[Path]:
    """Copy an example's file (and its ``<name>.*.toml`` tuning files) into ``dest``; returns the
    files written. An existing file is not overwritten unless ``force``: nothing is written then."""
    e = find_example(name)
    if e is None:
        raise CodegenError(f"{name}: no such example; the examples are: {', '.join(example_names())}")
    files = [e.path] + sorted(EXAMPLES_DIR.glob(f"{e.name}.*.toml"))
    targets = [Path(dest) / f.name for f in files]
    existing = [str(t) for t in targets if t.exists()]
    if existing and not force:
        raise CodegenError(f"{', '.join(existing)}: already exists (--force to overwrite); nothing copied")
    for f, t in zip(files, targets):
        shutil.copyfile(f, t)
    return targets
