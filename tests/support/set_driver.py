"""The C driver of the set projections (tests/c/sets_driver.c): build it, feed it cases, read
its answers. Numbers cross the pipe as hexadecimal floats, so every bit is kept."""
from __future__ import annotations

import subprocess
from pathlib import Path
from typing import List, Sequence, Tuple

import numpy as np

from codegen import sets
from codegen.errors import ProblemError
from support import RUNTIME, TESTS_C, cc_compile

DRIVER = TESTS_C / "sets_driver.c"


def build(out: Path, extra: Sequence[str] = ("-O2",), libs: Sequence[str] = ("-lm",)) -> Path:
    """The driver compiled with the strict flags (and `extra`) into `out`."""
    return cc_compile([DRIVER, RUNTIME / "mpc_sets.c"], out, extra=extra, include=[RUNTIME], libs=libs)


def hx(x: float) -> str:
    return float(x).hex()


def _vec(xs) -> str:
    return " ".join(hx(x) for x in xs)


def line(s: sets.Set, v: Sequence[float]) -> str:
    """The driver's input line projecting v onto s (sized to len(v))."""
    n = len(v)
    s = s.sized(n, "driver")
    if isinstance(s, sets.Rectangle):
        lo, hi = s.box(n)
        return f"box {n} {_vec(lo)} {_vec(hi)} {_vec(v)}"
    if isinstance(s, (sets.Ball2, sets.BallInf)):
        kind = "ball2" if isinstance(s, sets.Ball2) else "ballinf"
        if s.center is None:
            return f"{kind}o {n} {hx(s.radius)} {_vec(v)}"
        return f"{kind} {n} {_vec(s.center)} {hx(s.radius)} {_vec(v)}"
    if isinstance(s, sets.Halfspace):
        return f"half {n} {_vec(s.normal)} {hx(s.offset)} {_vec(v)}"
    if isinstance(s, sets.SecondOrderCone):
        return f"soc {n} {hx(s.a)} {_vec(v)}"
    if isinstance(s, sets.BoxIntersection):
        box = f"{_vec(s.lower)} {_vec(s.upper)} {_vec(v)}"
        if isinstance(s.inner, sets.Halfspace):
            return f"halfbox {n} {_vec(s.inner.normal)} {hx(s.inner.offset)} {box}"
        if s.inner.center is None:
            return f"ball2boxo {n} {hx(s.inner.radius)} {box}"
        return f"ball2box {n} {_vec(s.inner.center)} {hx(s.inner.radius)} {box}"
    raise TypeError(s)


def parse_float(tok: str) -> float:
    if tok.lstrip("-+") == "nan":
        return float("nan")
    return float.fromhex(tok)


def run_lines(exe: Path, lines: Sequence[str], env=None) -> Tuple[List[Tuple[int, np.ndarray]], str]:
    """Run the driver on the lines: ([(rc, v after), ...] one per line, stderr)."""
    r = subprocess.run([str(exe)], input="\n".join(lines) + "\n", capture_output=True, text=True,
                       timeout=120, env=env)
    assert r.returncode == 0, f"driver exit {r.returncode}\n{r.stderr}"
    out = []
    for ln in r.stdout.splitlines():
        toks = ln.split()
        out.append((int(toks[0]), np.array([parse_float(t) for t in toks[1:]])))
    assert len(out) == len(lines), (len(out), len(lines))
    return out, r.stderr


def mixed_lines(seed: int = 3, count: int = 400) -> List[str]:
    """Driver lines over every kind of set: seeded random sets and points of dimensions 1 .. 200
    at scales 1e-200 .. 1e200, NaN and infinite entries, and bad arguments."""
    rng = np.random.default_rng(seed)
    lines = []
    for i in range(count):
        n = int(rng.choice([1, 2, 3, 7, 200]))
        f = float(10.0 ** rng.choice([-200, -150, 0, 0, 0, 150, 200]))
        v = f * rng.normal(size=n) * 10 ** rng.uniform(-1, 1)
        if i % 17 == 0:
            v[int(rng.integers(n))] = float(rng.choice([np.nan, np.inf, -np.inf]))
        kind = i % 5
        c = None if i % 2 else list(f * rng.normal(size=n))
        if kind == 0:
            lo = f * rng.uniform(-2, 0, n)
            s = sets.Rectangle(list(lo), list(lo + f * rng.uniform(0, 2, n)))
        elif kind == 1:
            s = sets.Ball2(c, f * float(rng.uniform(0, 2)))
        elif kind == 2:
            s = sets.BallInf(c, f * float(rng.uniform(0, 2)))
        elif kind == 3:
            s = sets.Halfspace(list(rng.normal(size=n) * float(10.0 ** rng.choice([-200, 0, 200]))),
                               f * float(rng.normal()))
        else:
            s = sets.SecondOrderCone(float(10.0 ** rng.uniform(-3, 3)))
            if n == 1:
                v = np.append(v, f)
        lines.append(line(s, list(v)))
    for i in range(count // 4):
        # a ball or a halfspace with a box around a point q of both, at scales 1e-200 .. 1e200
        n = int(rng.choice([1, 2, 3, 7, 200]))
        f = float(10.0 ** rng.choice([-200, -150, 0, 0, 0, 150, 200]))
        v = f * rng.normal(size=n) * 10 ** rng.uniform(-1, 1)
        if i % 11 == 0:
            v[int(rng.integers(n))] = float(rng.choice([np.nan, np.inf, -np.inf]))
        q = np.zeros(n) if i % 3 == 0 else f * rng.normal(size=n)
        lo, hi = q - f * rng.uniform(0, 2, n), q + f * rng.uniform(0, 2, n)
        lo[rng.random(n) < 0.2] = -np.inf
        hi[rng.random(n) < 0.2] = np.inf
        w = rng.normal(size=n)
        b = float(np.dot(w, q) + f * rng.uniform(0, 1))
        try:
            inner = sets.Ball2(None if i % 3 == 0 else list(q), f * float(rng.uniform(0, 2))) if i % 2 else \
                sets.Halfspace(list(w), b)
            lines.append(line(sets.BoxIntersection(inner, list(lo), list(hi)), list(v)))
        except ProblemError:  # rounding left the set a hair off every box point: skip
            continue
    one = hx(1.0)
    lines += [f"ball2o 2 {hx(-1.0)} {one} {one}", f"half 2 0 0 {one} {one} {one}", f"soc 1 1 {one}",
              "box 0", "soc -1 1", "ballinfo -3 1"]
    return lines
