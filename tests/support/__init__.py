"""What the tests share: the repository's paths, the strict C flags, the flagship's instances, and
small helpers to run commands and compile C. The fixtures built on them are in tests/conftest.py.

The submodules hold the helpers of one layer each (a test module imports them from here, never
from another test module; tests/project/test_structure.py checks it):

* ``support.fake_server``: the server program of runtime_c/ around the fake solver of tests/c,
  its launcher and its wire formats;
* ``support.signing``: the key of the keyed-server tests and a signer of requests;
* ``support.flagship_server``: the flagship's generated server, its launcher and the request
  sequences the clients are compared on;
* ``support.hostile_server``: a server that lies, for the clients' distrust;
* ``support.set_driver``: the C driver of the set projections;
* ``support.problems``: small problems several layers solve;
* ``support.closed_loop``: the stand-in solver of the closed-loop tests;
* ``support.docs``: the commands the documentation names.
"""
from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path
from typing import List, Sequence

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

EXAMPLES = ROOT / "examples"
RUNTIME = ROOT / "runtime_c"
TESTS_C = ROOT / "tests" / "c"
CC = os.environ.get("CC", "cc")
#: strict flags every C test is compiled with
CFLAGS_STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]
SANITIZE = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer"]


def import_example(name: str = "uav_nav"):
    """Import examples/<name>.py by path, once (cached in sys.modules as examples_<name>)."""
    key = f"examples_{name}"
    if key in sys.modules:
        return sys.modules[key]
    path = EXAMPLES / f"{name}.py"
    spec = importlib.util.spec_from_file_location(key, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[key] = mod
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    return mod


def flagship_instances() -> List[List[float]]:
    """The example's own instances()."""
    return import_example().instances()


def random_obstacle_instances(n: int, seed: int = 7) -> List[List[float]]:
    """Seeded random flagship instances: circles and segments (vertical ones included)
    placed in front of the UAV, between it and the goal 6 m ahead on x.

    The UAV starts at (0, 0, 1), hovering or already moving forward; the
    obstacles sit at 1.2 .. 2.8 m on x, near the straight path.
    """
    uav = import_example()
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        vx = float(rng.choice([0.0, 0.5, 1.0]))
        x0 = [0.0, float(rng.uniform(-0.2, 0.2)), 1.0, vx, 0.0, 0.0, 0.0, 0.0]
        goal = [6.0, float(rng.uniform(-0.5, 0.5)), 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        circles, segments = [], []
        kind = i % 3  # 0: circles, 1: segments, 2: both
        if kind in (0, 2):
            for _ in range(int(rng.integers(1, 3))):
                circles.append([float(rng.uniform(1.2, 2.8)), float(rng.uniform(-0.4, 0.4)),
                                float(rng.uniform(0.5, 0.8))])
        if kind in (1, 2):
            for j in range(int(rng.integers(1, 3))):
                x1 = float(rng.uniform(1.5, 2.8))
                if j == 0:
                    # vertical wall (constant x) reaching across part of the path
                    y1 = float(rng.uniform(-1.5, -0.6))
                    y2 = float(rng.uniform(-0.3, 0.3))
                    segments.append([x1, y1, x1, y2])
                else:
                    # slanted segment
                    y1 = float(rng.uniform(0.3, 0.8))
                    segments.append([x1, y1, x1 + float(rng.uniform(-0.5, 0.5)), y1 + float(rng.uniform(0.5, 1.5))])
        out.append(uav.parameter(x0, goal, circles=circles, segments=segments))
    return out


def run(cmd: Sequence[str], cwd=None, timeout: float = 300, env=None) -> subprocess.CompletedProcess:
    """Run a command and capture its text output (no check)."""
    return subprocess.run(list(map(str, cmd)), cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, env=env)


def cc_compile(sources: Sequence, out: Path, extra: Sequence[str] = (), include: Sequence = (),
               libs: Sequence[str] = ("-lm",)) -> Path:
    """Compile C sources to an executable with the strict flags; fail the test on an error."""
    cmd = [CC, *CFLAGS_STRICT, *extra, *[f"-I{d}" for d in include], *map(str, sources),
           "-o", str(out), *libs]
    r = run(cmd)
    assert r.returncode == 0, f"compile failed: {' '.join(cmd)}\n{r.stdout}{r.stderr}"
    return out
