"""The generator: per-stage CasADi kernels, C glue from jinja2 templates, a
manifest, and a build with the system C compiler.

Generated per stage, not per horizon: CasADi emits small kernels (the
dynamics step, the stage's cost and constraints, and their reverse-mode
products); the generated glue does the forward rollout and the backward
adjoint sweep, so the penalised cost and its gradient still come from one
pass, and the whole folder compiles in well under a second.
"""
from __future__ import annotations

import functools
import hashlib
import json
import os
import re
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Dict, List, Optional, Sequence, Union

import casadi as ca
import jinja2

from . import abi
from .buildcache import (ObjectCache, ObjectReport, cache_dir, compile_commands, compiled_by, folder_lock,
                         prefill, store_after)
from .describe import build_fingerprint, library_description
from .directions import DirectionPlan, plan as direction_plan
from .errors import BuildError, ProblemError
from .lowering import LoweredProblem
from .problem import Problem
from .render import render_model
from .sets import c_double
from .version import __version__

if TYPE_CHECKING:
    from .nlp import Nlp

PACKAGE = Path(__file__).resolve().parent
ROOT = PACKAGE.parent
# an installed wheel carries the templates and the C runtime inside the package (codegen/templates,
# codegen/runtime_c); a checkout has them at the top of the repository
_DATA = PACKAGE if (PACKAGE / "templates").is_dir() else ROOT
TEMPLATES = _DATA / "templates"
RUNTIME = _DATA / "runtime_c"
#: runtime files the solver library needs
CORE_RUNTIME = ["panoc.c", "mpc_sets.c", "mpc_status.c", "mpc_riccati.c", "mpc_gauss_newton.c",
                "mpc_solver.c"]
#: runtime files the server needs on top
SERVER_RUNTIME = ["json.c", "mpc_protocol.c", "mpc_auth.c", "mpc_session.c", "mpc_server.c",
                  "mpc_server_cli.c"]


def c_float(v: float) -> str:
    """A double as exact C text (repr round-trips); infinities mapped to HUGE_VAL."""
    return c_double(v)


_ARG_CHECK = re.compile(r"arg\[(\d+)\]\? arg\[\1\]\[(\d+)\] : 0")
_RES_CHECK = re.compile(r"if \(res\[(\d+)\]!=0\) (res\[\1\]\[\d+\]=)")


def _strip_null_checks(path: Path) -> None:
    """Drop CasADi's per-element NULL tests of argument and result pointers.

    CasADi guards every element access (``arg[3]? arg[3][8] : 0``) so that a
    caller may pass NULL for an input or an output it does not need. The
    generated glue always passes every pointer, so the tests only cost
    branches: about 10% of the flagship's instructions per solve.
    """
    src = path.read_text()
    src = _ARG_CHECK.sub(r"arg[\1][\2]", src)
    src = _RES_CHECK.sub(r"\2", src)
    path.write_text(src)


def _env() -> jinja2.Environment:
    return _env_for(cache_dir())


@functools.lru_cache(maxsize=4)
def _env_for(cache: Optional[Path]) -> jinja2.Environment:
    """One environment per process (templates compiled once, reloaded when they change), with
    the compiled templates also kept in the object cache's folder, for the next process."""
    bcc = None
    if cache is not None:
        try:
            (cache / "jinja").mkdir(parents=True, exist_ok=True)
            bcc = jinja2.FileSystemBytecodeCache(str(cache / "jinja"))
        except OSError:
            bcc = None
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(TEMPLATES)),
                             undefined=jinja2.StrictUndefined, autoescape=False,
                             keep_trailing_newline=True, trim_blocks=True, lstrip_blocks=True,
                             bytecode_cache=bcc)
    return env


def source_fingerprint() -> str:
    """SHA-256 over the generator's own sources (codegen/, templates/, runtime_c/).

    Written into every manifest, so a tool can tell a folder built by other
    generator sources from a current one.
    """
    import hashlib
    h = hashlib.sha256()
    # by folder, then by name: the same order (and digest) in a checkout and in an installed wheel
    files = (sorted(PACKAGE.glob("*.py")) + sorted(TEMPLATES.glob("*.j2")) + sorted(RUNTIME.glob("*.[ch]")))
    for f in files:
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def runtime_prefix_header(name: str) -> str:
    """runtime/mpc_prefix.h of a generated folder: the runtime's symbols prefixed with ``name``.

    With it, that folder's runtime compiles ``mpc_solve`` as ``<name>_mpc_solve``
    and so on (see runtime_c/mpc_namespace.h), whatever build compiles it, so
    the objects of several generated solvers link into one program.
    """
    return (f"/*\n * mpc_prefix.h - the runtime of solver \"{name}\": its external symbols are\n"
            f" * {name}_mpc_solve, {name}_mpcj_next, ... (see mpc_namespace.h).\n */\n"
            f"#ifndef MPC_PREFIX_H\n#define MPC_PREFIX_H\n#ifndef MPC_PREFIX\n#define MPC_PREFIX {name}\n"
            f"#endif\n#endif /* MPC_PREFIX_H */\n")


def workspace_doubles(nz: int, nh: int, memory: int) -> int:
    """The runtime's mpc_workspace_doubles(), from codegen/abi.py's WORKSPACE."""
    return abi.workspace_doubles(nz, nh, memory)


def parameter_names(fp: LoweredProblem) -> List[str]:
    """Per entry of p, how messages name it: "x0[3]", "circles slot 2 (r)"."""
    names: List[str] = []
    for b in fp.blocks:
        for i in range(b.size):
            if b.kind in ("circles", "segments") and b.fields:
                names.append(f"{b.name} slot {i // b.item} ({b.fields[i % b.item]})")
            elif b.kind == "stage":
                names.append(f"{b.name} stage {i // b.item} [{i % b.item}]")
            else:
                names.append(f"{b.name}[{i}]")
    return names


class Log:
    """Prints what the build does and how long each step took."""

    def __init__(self, verbose: bool):
        self.verbose = verbose
        self.t0 = time.perf_counter()
        self.steps: List[Dict[str, float]] = []

    def step(self, what: str, t_start: float) -> None:
        dt = time.perf_counter() - t_start
        self.steps.append({"step": what, "seconds": round(dt, 4)})
        if self.verbose:
            print(f"  {what:<44s} {dt * 1000:8.1f} ms", flush=True)


def _manifest(fp: LoweredProblem, s, work_doubles: int, extra: Dict) -> Dict:
    blocks = []
    for b in fp.blocks:
        d = {"name": b.name, "offset": b.offset, "size": b.size, "kind": b.kind}
        if b.default is not None:
            d["default"] = b.default
        if b.kind == "stage":
            d["per_stage"] = True
            d["stage_size"] = b.item
        if b.kind in ("circles", "segments"):
            d["item"] = b.item
            d["count"] = b.size // b.item
            d["pad"] = b.pad
        if hasattr(b, "safety"):
            d["safety"] = b.safety
            d["shape"] = getattr(b, "shape", "rectangle")
        if b.lower is not None:
            d["lower"] = b.lower
            d["upper"] = b.upper
        if b.fields:
            d["fields"] = b.fields
        blocks.append(d)
    return {
        "name": fp.name,
        "form": fp.form,
        "codegen_version": __version__,
        "source_fingerprint": source_fingerprint(),
        "casadi_version": ca.__version__,
        "nx": fp.nx, "nu": fp.nu, "N": fp.N, "Ts": fp.ts,
        "nz": fp.nz, "np": fp.np, "nh": fp.nh, "nh_stage": fp.nh_stage,
        "ny": fp.nh if s.outer_method == "alm" else 0,
        "parameters": blocks,
        "x0_block": fp.x0_block, "uprev_block": fp.uprev_block,
        "groups": fp.group_names,
        "constraints_per_stage": [c.manifest() for c in fp.constraint_layout],
        "u_min": fp.lower, "u_max": fp.upper,
        "rate_chains": [{"input": c.input, "max_rate": c.rate, "group": fp.group_names[c.group]}
                        for c in fp.rate_chains],
        "input_sets": [{"inputs": list(c.inputs), "set": c.set.as_dict()} for c in fp.input_sets],
        "stage_kernels": fp.stage_classes,
        "initial_guess": fp.initial_guess,
        "settings": s.as_dict(),
        "workspace_doubles": work_doubles,
        "abi": abi.describe(),
        "library": f"lib{fp.name}.so",
        "server": f"{fp.name}_server",
        **extra,
    }


def _out(out: Union[str, Path], out_dir: Union[str, Path, None], fn: str) -> Union[str, Path]:
    """``out``, or the deprecated ``out_dir=`` given instead (with a DeprecationWarning)."""
    if out_dir is None:
        return out
    if out != "generated" and Path(out) != Path(out_dir):
        raise TypeError(f"codegen.{fn}: out= and out_dir= are the same option; give one")
    import warnings
    warnings.warn(f"codegen.{fn}(out_dir=...) is deprecated; the keyword is out= (the command line's --out)",
                  DeprecationWarning, stacklevel=3)
    return out_dir


def generate(problem: Union[Problem, "Nlp", LoweredProblem], out: Union[str, Path] = "generated",
             instances: Optional[Sequence[Sequence[float]]] = None, verbose: bool = False,
             log: Optional[Log] = None, *, out_dir: Union[str, Path, None] = None) -> Path:
    """Write ``out/<name>/``: CasADi kernels, glue, Makefile, runtime copy, manifest.

    ``instances`` (parameter vectors) go into the generated self-test program.
    Returns the folder. Raises :class:`ProblemError` before writing anything
    when the problem is wrong. ``out_dir=`` is the former spelling of ``out`` (deprecated).
    """
    out_dir = _out(out, out_dir, "generate")
    log = log or Log(verbose)
    fp, funcs, instances, direction = _checked(problem, instances, log)
    folder = Path(out_dir) / fp.name
    with folder_lock(folder):
        _write_folder(fp, folder, funcs, instances, log, direction)
    return folder


def _checked(problem: Union[Problem, "Nlp", LoweredProblem], instances: Optional[Sequence[Sequence[float]]],
             log: Log) -> "tuple[LoweredProblem, Dict, Sequence[Sequence[float]], Optional[DirectionPlan]]":
    """generate()'s checks, before anything is written (the folder's lock file included); the
    kernels, and the direction's plan when the settings ask for the Gauss-Newton direction."""
    t = time.perf_counter()
    fp = problem if isinstance(problem, LoweredProblem) else problem.finalize()
    funcs = fp.functions()
    direction = None
    if fp.settings.direction == "gauss-newton":
        direction = direction_plan(fp)
        funcs.update(direction.functions)
    log.step("checked the problem, built CasADi functions", t)
    if instances is None:
        # the blocks' defaults, obstacle slots unused, zeros elsewhere: the self-test always has one
        instances = [default_parameter(fp)]
    _check_instances(fp, instances)
    return fp, funcs, instances, direction


def _check_instances(fp: LoweredProblem, instances: Optional[Sequence[Sequence[float]]]) -> None:
    """Each self-test instance has the problem's number of parameters."""
    for i, p in enumerate(instances or []):
        if len(p) != fp.np:
            raise ProblemError(f"instances[{i}]: expected {fp.np} parameters, got {len(p)}")


def _write_kernels(fp: LoweredProblem, folder: Path, funcs: Dict) -> "tuple[Dict[str, str], List[str]]":
    """The kernels through CasADi's code generator, in three files compiled apart: the cost and
    dynamics kernels (what a change of weights touches), the kernels of the constraint sets
    (cset<j>_*) and the direction's (gn_*); their texts and the units besides the first."""
    units = {f"{fp.name}_kernels": [f for k, f in funcs.items() if not k.startswith(("cset", "gn_"))],
             f"{fp.name}_cset_kernels": [f for k, f in funcs.items() if k.startswith("cset")],
             f"{fp.name}_gn_kernels": [f for k, f in funcs.items() if k.startswith("gn_")]}
    kernel_texts: Dict[str, str] = {}
    with tempfile.TemporaryDirectory(prefix="codegen-kernels-") as tmp:
        # generated aside, then written only where it changed: make recompiles only that
        for unit, fs in units.items():
            if not fs:
                for stale in (folder / f"{unit}.c", folder / f"{unit}.h"):
                    stale.unlink(missing_ok=True)
                continue
            # the prefix names CasADi's own helpers (unit_casadi_version, ...): one per file
            cg = ca.CodeGenerator(f"{unit}.c", {"with_header": True, "casadi_real": "double",
                                                "casadi_int": "int", "prefix": f"{unit}_"})
            for f in fs:
                cg.add(f)
            cg.generate(tmp + os.sep)
            _strip_null_checks(Path(tmp) / f"{unit}.c")
            kernel_texts.update({n: (Path(tmp) / n).read_text() for n in (f"{unit}.c", f"{unit}.h")})
    cset_units = [u for u, fs in units.items() if fs and u != f"{fp.name}_kernels"]
    for u in cset_units:
        kernel_texts[f"{fp.name}_kernels.h"] += f'#include "{u}.h"\n'
    for n, text in kernel_texts.items():
        write_if_changed(folder / n, text)
    return kernel_texts, cset_units


def _write_runtime(fp: LoweredProblem, folder: Path) -> List[str]:
    """The runtime's copy in ``folder/runtime`` (its symbols prefixed with the solver's name); the
    server's sources, or none when this installation has no server."""
    rt = folder / "runtime"
    rt.mkdir(exist_ok=True)
    for src in sorted(RUNTIME.glob("*.[ch]")):
        if src.name != "mpc_prefix.h":
            write_if_changed(rt / src.name, src.read_bytes())
    # this copy's external symbols carry the solver's name (runtime_c/mpc_namespace.h)
    write_if_changed(rt / "mpc_prefix.h", runtime_prefix_header(fp.name))
    server_sources = [f"runtime/{n}" for n in SERVER_RUNTIME if (RUNTIME / n).exists()]
    if len(server_sources) != len(SERVER_RUNTIME) or not (TEMPLATES / "server.c.j2").exists():
        server_sources = []
    return server_sources


def _write_folder(fp: LoweredProblem, folder: Path, funcs: Dict, instances: Sequence[Sequence[float]],
                  log: Log, direction: Optional[DirectionPlan] = None) -> None:
    """generate()'s writing steps, under the folder's build lock."""
    s = fp.settings
    folder.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    kernel_texts, cset_units = _write_kernels(fp, folder, funcs)
    log.step("CasADi code generation (per-stage kernels)", t)

    t = time.perf_counter()
    server_sources = _write_runtime(fp, folder)
    work = workspace_doubles(fp.nz, fp.nh, s.lbfgs_memory)
    model = render_model(fp, funcs, direction, instances, work, parameter_names(fp),
                         {"runtime_sources": [f"runtime/{n}" for n in CORE_RUNTIME], "server_sources": server_sources,
                          "kernel_units": [f"{fp.name}_kernels", *cset_units]})
    ctx = model.context()
    env = _env()
    outputs = {"solver.h.j2": f"{fp.name}_solver.h", "solver.c.j2": f"{fp.name}_solver.c",
               "selftest.c.j2": f"{fp.name}_selftest.c", "Makefile.j2": "Makefile"}
    if server_sources:
        outputs["server.c.j2"] = f"{fp.name}_server.c"
    texts = {out: env.get_template(tpl).render(**ctx) for tpl, out in outputs.items()}
    manifest = _manifest(fp, s, work, {"instances": [list(map(float, p)) for p in instances]})
    # the build's fingerprint, in the manifest and in the library (codegen.load checks both)
    sources = [kernel_texts[n] for n in sorted(kernel_texts)] + [texts[f"{fp.name}_solver.c"],
                                                                 texts[f"{fp.name}_solver.h"]]
    manifest["build_fingerprint"] = build_fingerprint(manifest, sources)
    desc = json.dumps(library_description(manifest), separators=(",", ":")).encode()
    texts[f"{fp.name}_describe.c"] = env.get_template("describe.c.j2").render(
        name=fp.name, fingerprint=manifest["build_fingerprint"], description=list(desc))
    for out, text in texts.items():
        write_if_changed(folder / out, text)
    write_if_changed(folder / "manifest.json", json.dumps(manifest, indent=2) + "\n")
    log.step("rendered glue, Makefile and manifest", t)


def write_if_changed(path: Path, data: Union[str, bytes]) -> bool:
    """Write ``data`` to ``path`` unless the file already holds it; True when written.

    An unchanged file keeps its modification time, so make recompiles only
    the sources a regeneration changed.
    """
    raw = data.encode() if isinstance(data, str) else data
    try:
        if path.read_bytes() == raw:
            return False
    except OSError:
        pass
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(raw)
    os.replace(tmp, path)
    return True


def default_parameter(fp: LoweredProblem) -> List[float]:
    """A parameter vector from the blocks' defaults, obstacle slots padded (unused)."""
    p: List[float] = []
    for b in fp.blocks:
        if b.default is not None:
            p += b.default
        elif b.kind in ("circles", "segments"):
            p += b.pad * (b.size // b.item)
        else:
            p += [0.0] * b.size
    return p


def compile_folder(folder: Union[str, Path], verbose: bool = False, log: Optional[Log] = None,
                   jobs: int = 2, make_args: Sequence[str] = ()) -> ObjectReport:
    """Run make in a generated folder (native build) and copy the products to its top.

    The library is built first, then the server and the self-test. Objects come from the
    object cache when it has them (codegen/buildcache.py) and go into it when make compiled
    them; the report says which (also written to ``build/native/build-report.json``).
    """
    log = log or Log(verbose)
    folder = Path(folder)
    t = time.perf_counter()
    build_dir = "build/native"
    for a in make_args:
        if a.startswith("BUILD="):
            build_dir = a[len("BUILD="):]
    make_vars = ["BUILD=build/native", *make_args]
    report = ObjectReport()
    with folder_lock(folder):
        root = cache_dir()
        cache = ObjectCache(root) if root is not None else None
        pending = prefill(folder, build_dir, compile_commands(folder, make_vars, ["all"]), cache, report)
        make_log = ""
        for targets in (["lib"], ["all"]):  # the library first: it is what load() needs
            cmd = ["make", "--no-print-directory", f"-j{jobs}", *make_vars, *targets]
            r = subprocess.run(cmd, cwd=folder, capture_output=True, text=True)
            make_log += r.stdout
            if r.returncode != 0:
                raise BuildError(f"compiling {folder} failed ({' '.join(cmd)}):\n{r.stdout}{r.stderr}")
        report.compiled = compiled_by(make_log)
        store_after(folder, build_dir, {o: k for o, k in pending.items() if o in report.compiled}, cache, report)
        write_if_changed(folder / build_dir / "build-report.json",
                         json.dumps({"cache": str(root) if root else None, **report.__dict__}, indent=1))
        name = folder.name
        for prod in (f"lib{name}.so", f"{name}_server", f"{name}_selftest"):
            src = folder / build_dir / prod
            if src.exists():
                # copy then rename: a running server or a loaded library keeps its old file
                tmp = folder / f".{prod}.tmp"
                shutil.copy2(src, tmp)
                os.replace(tmp, folder / prod)
    log.step(f"compiled with the C compiler (make -j{jobs}): objects compiled {len(report.compiled)}, "
             f"from the cache {len(report.cached)}", t)
    return report


def build(problem: Union[Problem, "Nlp", LoweredProblem], out: Union[str, Path] = "generated",
          instances: Optional[Sequence[Sequence[float]]] = None, verbose: Optional[bool] = None,
          compile: bool = True, *, out_dir: Union[str, Path, None] = None) -> Path:
    """Generate and compile a solver; returns its folder (``out/<name>``).

    The keywords are the command line's options (``python -m codegen build FILE``): ``out``
    is ``--out`` (the folder the solver's folder goes into), ``compile=False`` is
    ``--no-compile``, ``verbose=False`` is ``--quiet``. ``verbose=None`` (the default) prints a
    line per step with its time, as the command line does, when standard output is a terminal,
    and nothing otherwise. ``out_dir=`` is the former spelling of ``out`` (deprecated).

    Two builds of one folder never run at once: the second waits for the first
    (codegen/buildcache.py: folder_lock).
    """
    out = _out(out, out_dir, "build")
    if verbose is None:
        import sys
        verbose = bool(getattr(sys.stdout, "isatty", lambda: False)())
    log = Log(verbose)
    t0 = time.perf_counter()
    fp, funcs, instances, direction = _checked(problem, instances, log)  # every ProblemError before any write
    folder = Path(out) / fp.name
    with folder_lock(folder):
        _write_folder(fp, folder, funcs, instances, log, direction)
        if compile:
            compile_folder(folder, verbose=verbose, log=log)
    if verbose:
        print(f"  {'total':<44s} {(time.perf_counter() - t0) * 1000:8.1f} ms", flush=True)
    return folder
