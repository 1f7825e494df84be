"""Command line of the code generator.

    python -m codegen build FILE.py|EXAMPLE [--out DIR] [--no-compile] [--quiet] [--tuning FILE.toml]
    python -m codegen examples [--copy NAME [--force]]
    python -m codegen abi [--write]

`build` finds the problem in FILE.py under these names, in this order: a function
`make_problem()` (called; with `--tuning`, as `make_problem(tuning=dict)`), a `problem`, an
`nlp`; failing those, the only codegen.Problem or codegen.Nlp the file defines. The file may
also define `instances` (parameter vectors, or a function returning them) for the self-test.
When no file FILE exists, FILE may name a packaged example (`uav_nav`, `uav_nav.py` or
`examples/uav_nav.py`): that one is built, from any folder. `--tuning` finds a packaged tuning
file (`uav_nav.tuning.toml`) the same way. `--out` is `codegen.build(problem, out=DIR)`.

`abi` says whether the blocks of runtime_c/ generated from codegen/abi.py (the statuses, errors,
settings and info fields) are current; `--write` rewrites them.

`examples` lists the packaged examples, one line each; `--copy NAME` copies one (and its
tuning file) into the current folder to edit.
"""
from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path
from typing import Any, Optional

from . import build
from .errors import CodegenError
from .examples import EXAMPLES_DIR, PROBLEM_NAMES, copy_example, find_example, list_examples


def load_module(path: str):
    """Import a problem file by path."""
    p = Path(path)
    if not p.exists():
        raise CodegenError(f"{path}: no such file")
    spec = importlib.util.spec_from_file_location(p.stem, p)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[p.stem] = mod
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    return mod


def resolve_file(arg: str) -> Path:
    """The problem file `arg` names: the file itself, or else the packaged example of that name."""
    if Path(arg).exists():
        return Path(arg)
    e = find_example(arg)
    if e is None:
        names = ", ".join(x.name for x in list_examples())
        raise CodegenError(f"{arg}: no such file, and no packaged example of that name "
                           f"(examples: {names}; `python -m codegen examples` describes them)")
    return e.path


def resolve_tuning(arg: str) -> Path:
    """A tuning file: the path itself, or else the packaged file of that name."""
    if Path(arg).exists():
        return Path(arg)
    packaged = EXAMPLES_DIR / Path(arg).name
    if packaged.is_file() and packaged.suffix == ".toml":
        return packaged
    raise CodegenError(f"{arg}: no such tuning file")


def find_problem(mod: Any, where: str, tuning: Optional[dict] = None):
    """The problem a module defines, under PROBLEM_NAMES or as the only one it defines."""
    from .nlp import Nlp
    from .problem import Problem

    kinds = (Problem, Nlp)
    if callable(getattr(mod, "make_problem", None)):
        return mod.make_problem(tuning=tuning) if tuning is not None else mod.make_problem()
    if tuning is not None:
        raise CodegenError(f"{where}: --tuning needs a make_problem(tuning=...) function")
    for name in PROBLEM_NAMES[1:]:
        obj = getattr(mod, name, None)
        if obj is not None:
            if not isinstance(obj, kinds):
                raise CodegenError(f"{where}: `{name}` is a {type(obj).__name__}, not a codegen.Problem "
                                   f"or codegen.Nlp")
            return obj
    found = {k: v for k, v in vars(mod).items() if isinstance(v, kinds) and not k.startswith("_")}
    if len(found) == 1:
        return next(iter(found.values()))
    if found:
        raise CodegenError(f"{where}: defines several problems ({', '.join(sorted(found))}); "
                           f"name the one to build `problem`")
    raise CodegenError(f"{where}: defines neither `problem` nor `make_problem()` (nor `nlp`, nor any "
                       f"codegen.Problem or codegen.Nlp)")


def _examples(args) -> int:
    if args.copy:
        for t in copy_example(args.copy, Path("."), force=args.force):
            print(f"codegen: wrote {t}")
        print(f"codegen: build it with `python -m codegen build {Path(args.copy).stem}.py`")
        return 0
    ex = list_examples()
    width = max((len(e.name) for e in ex), default=0)
    for e in ex:
        print(f"{e.name:<{width}s}  {e.summary}")
    print(f"\n(files in {EXAMPLES_DIR}; `python -m codegen build NAME` builds one, "
          f"`python -m codegen examples --copy NAME` copies one here to edit)")
    return 0


def _parser() -> argparse.ArgumentParser:
    names = ", ".join(e.name for e in list_examples())
    ap = argparse.ArgumentParser(prog="python -m codegen", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("build", help="generate and compile a solver from a problem file or a packaged example",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog=f"packaged examples: {names}")
    b.add_argument("file", metavar="FILE|EXAMPLE",
                   help="Python file defining `make_problem()`, `problem` or `nlp` (a codegen.Problem or "
                        f"codegen.Nlp), or the only one it defines; or a packaged example: {names}")
    b.add_argument("--out", default="generated", metavar="DIR",
                   help="output folder; the solver goes to DIR/<name> (default: generated)")
    b.add_argument("--no-compile", action="store_true", help="generate only")
    b.add_argument("--quiet", action="store_true", help="no line per step")
    b.add_argument("--tuning", metavar="FILE.toml",
                   help="TOML of weights passed as make_problem(tuning=...) (a packaged one by its name too)")
    e = sub.add_parser("examples", help="list the packaged examples, or copy one here to edit",
                       epilog=f"packaged examples: {names}")
    e.add_argument("--copy", metavar="NAME", help="copy this example (and its tuning file) into the current folder")
    e.add_argument("--force", action="store_true", help="overwrite files of the same name")
    a = sub.add_parser("abi", help="check (or --write) runtime_c/'s blocks generated from codegen/abi.py")
    a.add_argument("--write", action="store_true", help="rewrite the stale blocks")
    return ap


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    t0 = time.perf_counter()
    try:
        if args.cmd == "examples":
            return _examples(args)
        if args.cmd == "abi":
            from .abi_c import main as abi_main
            return abi_main(["--write"] if args.write else [])
        path = resolve_file(args.file)
        packaged = str(path) != args.file and not Path(args.file).exists()
        mod = load_module(str(path))
        tuning = None
        if args.tuning:
            import tomllib
            with open(resolve_tuning(args.tuning), "rb") as fh:
                tuning = tomllib.load(fh)
        prob = find_problem(mod, args.file, tuning)
        instances = getattr(mod, "instances", None)
        if callable(instances):
            instances = instances()
        where = f"the packaged example {path}" if packaged else args.file
        print(f"codegen: building {prob.name} from {where}", flush=True)
        folder = build(prob, out=args.out, instances=instances, verbose=not args.quiet,
                       compile=not args.no_compile)
    except CodegenError as e:
        print(f"codegen: error: {e}", file=sys.stderr)
        return 1
    print(f"codegen: wrote {folder} in {time.perf_counter() - t0:.2f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
