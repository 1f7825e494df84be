"""No heap allocation in the generated flagship solver.

* Link time: the solver's objects (kernels, glue, runtime) reference no
  allocator and no stdio; their undefined symbols are libc string/time and
  libm functions only.
* Run time: a C program with a static solver runs 1 and 20 flagship solves
  (cold and warm, with and without explicit guesses) under valgrind's
  memcheck, printing nothing until the solves are done (into a static stdio
  buffer). The heap usage must be 0 allocations in both runs, and memcheck
  must report no errors.
"""
from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from codegen.generator import CORE_RUNTIME
from support import cc_compile, run

#: the library's objects: the generated ones and every runtime file it links (codegen/generator.py)
CORE_OBJECTS = ["uav_nav_kernels.o", "uav_nav_cset_kernels.o", "uav_nav_solver.o", "uav_nav_describe.o",
                *(f"rt_{Path(n).stem}.o" for n in CORE_RUNTIME)]
FORBIDDEN = {"malloc", "calloc", "realloc", "free", "aligned_alloc", "posix_memalign", "memalign",
             "valloc", "strdup", "strndup", "alloca", "printf", "fprintf", "puts", "fwrite", "fopen",
             "sprintf", "snprintf", "exit", "abort"}
LIBM = {"sin", "cos", "tan", "asin", "acos", "atan", "atan2", "sinh", "cosh", "tanh", "exp", "expm1",
        "log", "log1p", "log10", "log2", "pow", "sqrt", "cbrt", "hypot", "fabs", "floor", "ceil",
        "fmod", "fmin", "fmax", "erf", "erfc", "sincos", "round", "trunc", "copysign"}
ALLOWED = LIBM | {"memcpy", "memset", "memmove", "clock_gettime", "_GLOBAL_OFFSET_TABLE_",
                  "__stack_chk_fail"}

PROGRAM = r"""
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "uav_nav_solver.h"
#include "instances.h"

static uav_nav_solver solver;
static char outbuf[4096];
static double last[NINST][UAV_NAV_NZ];

int main(int argc, char **argv)
{
    int nsolves = argc > 1 ? atoi(argv[1]) : 1, i, bad = 0, nonfinite = 0, j;
    mpc_info info;
    double z[UAV_NAV_NZ], guess[UAV_NAV_NZ];
    if (uav_nav_init(&solver) != MPC_OK) return 2;
    solver.settings.time_budget_ms = 0.0; /* the same work however slow the machine */
    for (j = 0; j < UAV_NAV_NZ; ++j) guess[j] = (j % 3 == 0) ? 9.81 : 0.0;
    for (i = 0; i < nsolves; ++i) {
        int k = i % NINST, rc;
        if (i % 4 == 0) uav_nav_reset(&solver);                  /* cold */
        if (i % 4 == 2)
            rc = uav_nav_solve(&solver, instances[k], guess, NULL, NULL, z, NULL, &info);
        else                                                     /* warm start */
            rc = uav_nav_solve(&solver, instances[k], NULL, NULL, NULL, z, NULL, &info);
        if (rc != MPC_OK) bad++;
        for (j = 0; j < UAV_NAV_NZ; ++j)
            if (!(z[j] == z[j])) nonfinite++;
        memcpy(last[k], z, sizeof z);
    }
    setvbuf(stdout, outbuf, _IOFBF, sizeof outbuf);
    printf("solves=%d bad=%d nonfinite=%d u0=%.17g\n", nsolves, bad, nonfinite, last[0][0]);
    return bad || nonfinite ? 1 : 0;
}
"""


def _undefined(obj: Path):
    r = run(["nm", "-u", obj])
    assert r.returncode == 0, r.stderr
    return {line.split()[-1].split("@")[0] for line in r.stdout.splitlines() if line.strip()}


def _defined(obj: Path):
    r = run(["nm", "--defined-only", obj])
    return {line.split()[-1] for line in r.stdout.splitlines() if len(line.split()) == 3}


@pytest.mark.skipif(shutil.which("nm") is None, reason="nm is not installed")
def test_objects_reference_no_allocator(flagship_folder):
    objs = [flagship_folder / "build" / "native" / o for o in CORE_OBJECTS]
    for o in objs:
        assert o.exists(), o
    defined = set().union(*(_defined(o) for o in objs))
    external = set().union(*(_undefined(o) for o in objs)) - defined
    bad = external & FORBIDDEN
    assert not bad, f"the solver's objects reference {sorted(bad)}"
    unknown = external - ALLOWED
    assert not unknown, f"unexpected external symbols {sorted(unknown)} (all: {sorted(external)})"
    # the static library holds the same and nothing more
    lib = flagship_folder / "build" / "native" / "libuav_nav.a"
    assert not (_undefined(lib) - _defined(lib)) & FORBIDDEN


@pytest.fixture(scope="module")
def nomalloc_exe(flagship_folder, uav, tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("nomalloc")
    ins = uav.instances()
    with open(d / "instances.h", "w") as f:
        f.write(f"#define NINST {len(ins)}\nstatic const double instances[NINST][77] = {{\n")
        for p in ins:
            f.write("    {" + ", ".join(repr(float(v)) for v in p) + "},\n")
        f.write("};\n")
    (d / "nomalloc.c").write_text(PROGRAM)
    return cc_compile([d / "nomalloc.c", flagship_folder / "build" / "native" / "libuav_nav.a"],
                      d / "nomalloc", extra=["-O2"], include=[flagship_folder, d])


def test_program_runs(nomalloc_exe):
    r = run([nomalloc_exe, "8"])
    assert r.returncode == 0, r.stdout + r.stderr
    assert "solves=8 bad=0 nonfinite=0" in r.stdout


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed")
def test_no_heap_allocation_under_valgrind(nomalloc_exe):
    runs = {}
    procs = {n: subprocess.Popen(["valgrind", "--tool=memcheck", "--error-exitcode=3", str(nomalloc_exe), str(n)],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for n in (1, 20)}
    for n, pr in procs.items():
        out, err = pr.communicate(timeout=240)
        runs[n] = (pr.returncode, out, err)
    allocs = {}
    for n, (rc, out, err) in runs.items():
        assert rc == 0, f"{n} solves: exit {rc}\n{out}\n{err}"
        assert f"solves={n} bad=0 nonfinite=0" in out, out
        m = re.search(r"total heap usage: ([\d,]+) allocs, ([\d,]+) frees, ([\d,]+) bytes allocated", err)
        assert m, err
        allocs[n] = int(m.group(1).replace(",", ""))
        assert re.search(r"ERROR SUMMARY: 0 errors", err), err
    print(f"heap allocations: 1 solve -> {allocs[1]}, 20 solves -> {allocs[20]}")
    assert allocs[1] == allocs[20], allocs
    assert allocs[20] == 0, allocs
