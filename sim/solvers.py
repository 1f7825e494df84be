"""Building (on demand) and loading the generated solvers that the controllers call.

Three solvers are used, all from ``examples/uav_nav.py``'s ``make_problem``:

* ``uav_nav``: the flagship navigation NMPC (5 circle and 10 segment slots);
* ``uav_nav_moving``: the same with moving circles (``moving_circles=True``: each slot
  (cx, cy, r, vx, vy), the centre predicted at constant velocity over the horizon), flown by
  ``nmpc`` on scenarios with moving circles;
* ``uav_track``: the same problem without obstacle slots (Nc = Nr = 0), the tracking NMPC that
  follows the reference shaped by an artificial potential field.

A solver folder is generated and compiled when its ``manifest.json`` is missing or was written by
other generator sources (the manifest's ``source_fingerprint``).
"""
from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

REPO_ROOT = Path(__file__).resolve().parent.parent
# an installed wheel carries the scenarios and the example inside the package (sim/scenarios,
# sim/examples) and builds into ./generated; a checkout uses the repository's folders
INSTALLED = (Path(__file__).resolve().parent / "scenarios").is_dir()
DATA_ROOT = Path(__file__).resolve().parent if INSTALLED else REPO_ROOT
DEFAULT_GENERATED = Path("generated") if INSTALLED else REPO_ROOT / "generated"
EXAMPLE = DATA_ROOT / "examples" / "uav_nav.py"

#: kind -> (folder name, circle slots, segment slots, further make_problem options)
SOLVERS: dict[str, tuple[str, int, int, dict[str, Any]]] = {
    "nav": ("uav_nav", 5, 10, {}),
    "nav_moving": ("uav_nav_moving", 5, 10, {"moving_circles": True}),
    "track": ("uav_track", 0, 0, {}),
}


class SolverUnavailable(RuntimeError):
    """The code generator or the example problem cannot be found, or the build failed."""


def _codegen() -> ModuleType:
    if str(REPO_ROOT) not in sys.path:
        sys.path.insert(0, str(REPO_ROOT))
    try:
        import codegen  # noqa: PLC0415
    except ImportError as exc:
        raise SolverUnavailable(f"cannot import the code generator 'codegen' from {REPO_ROOT}: {exc}") from exc
    if not hasattr(codegen, "load"):
        raise SolverUnavailable("the 'codegen' package has no 'load' function yet")
    return codegen


def _example() -> ModuleType:
    if not EXAMPLE.exists():
        raise SolverUnavailable(f"the example problem {EXAMPLE} does not exist")
    spec = importlib.util.spec_from_file_location("_sim_uav_nav_example", EXAMPLE)
    if spec is None or spec.loader is None:
        raise SolverUnavailable(f"cannot import {EXAMPLE}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def solvers_available() -> bool:
    """True when codegen exposes `load` and examples/uav_nav.py exists."""
    try:
        _codegen()
    except SolverUnavailable:
        return False
    return EXAMPLE.exists()


def ensure_solver(kind: str, generated_dir: str | Path | None = None) -> Path:
    """Folder of solver `kind` ("nav", "nav_moving" or "track"), generating and compiling it if needed."""
    if kind not in SOLVERS:
        raise ValueError(f"unknown solver kind {kind!r}; expected one of {', '.join(SOLVERS)}")
    name, n_circles, n_segments, options = SOLVERS[kind]
    out_dir = Path(generated_dir) if generated_dir is not None else DEFAULT_GENERATED
    folder = out_dir / name
    codegen = _codegen()
    mpath = folder / "manifest.json"
    if mpath.exists():
        try:
            current = json.loads(mpath.read_text()).get("source_fingerprint")
        except (OSError, ValueError):
            current = None
        if current == codegen.generator.source_fingerprint():
            return folder
    problem = _example().make_problem(name=name, n_circles=n_circles, n_segments=n_segments, **options)
    try:
        built = codegen.build(problem, out=str(out_dir))
    except Exception as exc:  # the generator's own error, reported with context
        raise SolverUnavailable(f"building solver '{name}' into {out_dir} failed: {exc}") from exc
    folder = Path(built)
    if not (folder / "manifest.json").exists():
        raise SolverUnavailable(f"building solver '{name}' produced no manifest.json in {folder}")
    return folder


def load_solver(kind: str, generated_dir: str | Path | None = None) -> Any:
    """Build if needed and load solver `kind`; returns the object of `codegen.load`."""
    folder = ensure_solver(kind, generated_dir)
    return _codegen().load(str(folder))


def connect_solver(kind: str, url: str, generated_dir: str | Path | None = None) -> Any:
    """A socket client of a running solver server, e.g. ``udp://127.0.0.1:8334`` or ``tcp://host:8333``.

    The manifest (parameter layout) is read from the local solver folder of `kind`, built if needed;
    the client has the same ``manifest`` and ``solve(p, initial_guess)`` as a loaded solver.
    """
    scheme, sep, rest = url.partition("://")
    host, colon, port = rest.rpartition(":")
    if not sep or scheme not in ("udp", "tcp") or not colon or not port.isdigit() or not host:
        raise ValueError(f"solver server address {url!r}: expected udp://HOST:PORT or tcp://HOST:PORT")
    manifest = json.loads((ensure_solver(kind, generated_dir) / "manifest.json").read_text())
    _codegen()
    from codegen.client import TcpClient, UdpClient  # noqa: PLC0415

    if scheme == "tcp":
        return TcpClient(host, int(port), manifest=manifest)
    client = UdpClient(host, int(port), manifest=manifest)
    served = client.ping()["name"]  # UDP names the solver: a server of another solver is refused here
    if served != manifest["name"]:
        client.close()
        raise SolverUnavailable(f"the server at {url} serves {served!r}; this controller needs {manifest['name']!r}")
    return client
