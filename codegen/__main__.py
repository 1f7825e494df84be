"""Command line: ``python -m codegen build FILE.py [--out DIR] [--no-compile]``.

FILE.py defines ``problem`` (a codegen.Problem) or ``make_problem()``; it
may also define ``instances`` (parameter vectors for the self-test) and
``apply_tuning(problem, dict)`` for ``--tuning FILE.toml``.
"""
from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path

from . import build
from .errors import CodegenError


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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m codegen", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("build", help="generate and compile a solver from a problem file")
    b.add_argument("file", help="Python file defining `problem` or `make_problem()`")
    b.add_argument("--out", default="generated", help="output folder (default: generated)")
    b.add_argument("--no-compile", action="store_true", help="generate only")
    b.add_argument("--tuning", help="TOML file of weights applied by the problem file's apply_tuning()")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    try:
        mod = load_module(args.file)
        tuning = None
        if args.tuning:
            import tomllib
            with open(args.tuning, "rb") as fh:
                tuning = tomllib.load(fh)
        if hasattr(mod, "make_problem"):
            prob = mod.make_problem(tuning=tuning) if tuning is not None else mod.make_problem()
        elif hasattr(mod, "problem"):
            if tuning is not None:
                raise CodegenError(f"{args.file}: --tuning needs a make_problem(tuning=...) function")
            prob = mod.problem
        else:
            raise CodegenError(f"{args.file}: defines neither `problem` nor `make_problem()`")
        instances = getattr(mod, "instances", None)
        if callable(instances):
            instances = instances()
        print(f"codegen: building {prob.name} from {args.file}", flush=True)
        folder = build(prob, args.out, instances=instances, verbose=True, compile=not args.no_compile)
    except CodegenError as e:
        print(f"codegen: error: {e}", file=sys.stderr)
        return 1
    print(f"codegen: wrote {folder} in {time.perf_counter() - t0:.2f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
