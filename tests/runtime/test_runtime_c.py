"""Unit tests of the C runtime (runtime_c/panoc.c, and runtime_c/mpc_solver.c: a generated
solver's generic entry points over a hand-written descriptor) on hand-written oracles.

tests/c/test_panoc*.c are compiled with the strict flags, once plain and once
with AddressSanitizer and UndefinedBehaviorSanitizer, and run; every C test
case is reported as its own pytest case.
"""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from support import RUNTIME, SANITIZE, TESTS_C, cc_compile, run

SOURCES = sorted(TESTS_C.glob("test_panoc*.c"))
RUNTIME_SRC = [RUNTIME / "panoc.c", RUNTIME / "mpc_status.c", RUNTIME / "mpc_solver.c"]
#: test case names of each C file, read from its begin("...") calls
CASES = [(src.stem, name) for src in SOURCES
         for name in re.findall(r'begin\("([a-z0-9_]+)"\)', src.read_text())]
MODES = {"plain": ["-O1"], "sanitized": ["-O1", *SANITIZE]}


@pytest.fixture(scope="module")
def c_runs(tmp_path_factory):
    """Compile and run every C test file in both modes: {(mode, stem): CompletedProcess}."""
    out = {}
    d = tmp_path_factory.mktemp("runtime_c")
    for mode, flags in MODES.items():
        for src in SOURCES:
            exe = cc_compile([src, *RUNTIME_SRC], d / f"{src.stem}_{mode}", extra=flags,
                             include=[RUNTIME], libs=["-lm"] + (["-fsanitize=address,undefined"]
                                                               if mode == "sanitized" else []))
            out[(mode, src.stem)] = run([exe], timeout=120)
    return out


def test_sources_found():
    assert SOURCES, "no tests/c/test_panoc*.c"
    assert len(CASES) >= 9, CASES


@pytest.mark.parametrize("mode", list(MODES))
@pytest.mark.parametrize("stem", [s.stem for s in SOURCES])
def test_c_program_summary(c_runs, mode, stem):
    """The program ends with 'N passed, 0 failed', N the number of cases, and exits 0."""
    r = c_runs[(mode, stem)]
    text = r.stdout + r.stderr
    print(text)
    m = re.search(r"^(\d+) passed, (\d+) failed$", r.stdout, re.M)
    assert m, f"no summary line; exit code {r.returncode}\n{text}"
    ncases = sum(1 for s, _ in CASES if s == stem)
    assert int(m.group(1)) + int(m.group(2)) == ncases, text
    assert "runtime error" not in r.stderr and "AddressSanitizer" not in r.stderr, text
    assert int(m.group(2)) == 0 and r.returncode == 0, text


@pytest.mark.parametrize("mode", list(MODES))
@pytest.mark.parametrize("stem,case", CASES)
def test_c_case(c_runs, mode, stem, case):
    """Each C test case on its own (its failure lines are shown)."""
    r = c_runs[(mode, stem)]
    out = r.stdout
    if f"ok: {case}\n" in out:
        return
    m = re.search(rf"^FAIL: {case}\n((?:    .*\n)*)", out, re.M)
    detail = m.group(1) if m else f"(no result line; exit code {r.returncode})\n{out}\n{r.stderr}"
    pytest.fail(f"{case} ({mode}):\n{detail}")
