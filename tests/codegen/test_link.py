"""Several generated solvers link into one C program.

Each generated folder compiles its own copy of the runtime; that copy names
its external symbols after the solver (runtime/mpc_prefix.h, see
runtime_c/mpc_namespace.h). Checked here on two small solvers of different
shapes: ``nm`` finds no external symbol of theirs without the solver's name,
and one program linking both solvers' objects (library and server objects)
solves both, directly and through each one's JSON protocol handler, to the
bits of the Python binding.
"""
from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

import codegen
from codegen.generator import CORE_RUNTIME, SERVER_RUNTIME, c_float

from support import CC, CFLAGS_STRICT, run
from support.problems import dint_problem, planar_problem

PARAMS = {"dint": [0.2, -0.1, 1.0], "planar": [0.0, 0.0, 0.1, 0.0, 0.3, -0.2]}


#: one translation unit per solver: solves through the generated API and through the
#: runtime's JSON handler (the server's code path), each with that solver's own runtime
UNIT = r"""
#include <stdio.h>
#include <string.h>
#include "@name@_solver.h"
#include "runtime/mpc_protocol.h"
#include "runtime/mpc_server.h"

static @name@_solver solver;
static double mem[4 * @NAME@_NZ + @NAME@_NP + 4 * @NAME@_NH + 64];
static mpc_proto_work work;
static char reply[65536];

static void print_z(const char *what, const double *z)
{
    int i;
    printf("@name@ %s", what);
    for (i = 0; i < @NAME@_NZ; ++i) printf(" %a", z[i]);
    printf("\n");
}

int run_@name@(void)
{
    static const double p[@NAME@_NP] = { @p@ };
    double z[@NAME@_NZ];
    char req[4096];
    size_t n = 0, len = 0;
    int i, k;
    mpc_info info;
    mpc_solver_view view;
    mpc_server_options opt;
    if (@name@_init(&solver) != MPC_OK) return 1;
    for (k = 0; k < 2; ++k) { /* a cold solve, then a warm one */
        if (@name@_solve(&solver, p, NULL, NULL, NULL, z, NULL, &info) != MPC_OK) return 1;
        printf("@name@ status %d inner %d\n", (int)info.status, info.num_inner_iterations);
        print_z(k == 0 ? "cold" : "warm", z);
    }
    /* the server's code: a JSON Run request through this solver's own protocol handler */
    view = @name@_view(&solver);
    mpc_server_default_options(&opt);
    if (mpc_server_memory_needed(&view, &opt) == 0) return 1;
    if (mpc_proto_work_doubles(&view) > sizeof(mem) / sizeof(mem[0])) return 1;
    if (mpc_proto_work_init(&work, &view, mem, sizeof(mem) / sizeof(mem[0])) != MPC_OK) return 1;
    n += (size_t)sprintf(req + n, "{\"Run\": {\"parameter\": [");
    for (i = 0; i < @NAME@_NP; ++i) n += (size_t)sprintf(req + n, "%s%.17g", i ? ", " : "", p[i]);
    n += (size_t)sprintf(req + n, "]}}");
    if (mpc_json_reply_capacity(&view) > sizeof(reply)) return 1;
    if (mpc_json_handle(&work, req, n, 0, reply, sizeof(reply), &len) != MPC_ACTION_REPLY) return 1;
    printf("@name@ json %.*s\n", (int)len, reply);
    return 0;
}
"""

MAIN = r"""
#include <stdio.h>
int run_dint(void);
int run_planar(void);
int main(void)
{
    if (run_dint() != 0 || run_planar() != 0) {
        printf("failed\n");
        return 1;
    }
    return 0;
}
"""


@pytest.fixture(scope="module")
def folders(tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("link")
    return {"dint": codegen.build(dint_problem(), out), "planar": codegen.build(planar_problem(), out)}


def _objects(folder: Path) -> list:
    """The objects of a solver another program links: kernels, glue, library and server runtime."""
    b = folder / "build" / "native"
    name = folder.name
    objs = [b / f"{name}_kernels.o", b / f"{name}_solver.o"]
    objs += [b / f"{name}_{k}.o" for k in ("cset_kernels", "gn_kernels") if (folder / f"{name}_{k}.c").exists()]
    objs += [b / f"rt_{Path(s).stem}.o" for s in CORE_RUNTIME + SERVER_RUNTIME]
    for o in objs:
        assert o.exists(), o
    return objs


@pytest.mark.skipif(shutil.which("nm") is None, reason="nm not installed")
@pytest.mark.parametrize("name", ["dint", "planar"])
def test_every_external_symbol_carries_the_solver_name(folders, name):
    objs = _objects(folders[name])
    r = run(["nm", "-g", "--defined-only", "-P", *objs, folders[name] / "build" / "native" / f"lib{name}.a"])
    assert r.returncode == 0, r.stderr
    syms = {ln.split()[0] for ln in r.stdout.splitlines()
            if len(ln.split()) >= 2 and not ln.endswith(":") and ln.split()[1] not in ("U", "w", "v")}
    assert f"{name}_solve" in syms and f"{name}_mpc_solve" in syms and f"{name}_mpcj_next" in syms
    assert len(syms) > 60
    bad = sorted(s for s in syms if not s.startswith(f"{name}_"))
    assert not bad, f"external symbols without the prefix {name}_: {bad}"


def test_runtime_alone_keeps_the_plain_names(tmp_path):
    """Compiled on its own (no generated mpc_prefix.h), the runtime's symbols are the plain
    names the C tests and tools use."""
    from support import RUNTIME
    obj = tmp_path / "panoc.o"
    r = run([CC, *CFLAGS_STRICT, "-c", RUNTIME / "panoc.c", "-o", obj])
    assert r.returncode == 0, r.stderr
    r = run(["nm", "-g", "--defined-only", "-P", obj])
    names = {ln.split()[0] for ln in r.stdout.splitlines() if ln.strip()}
    assert {"mpc_solve", "mpc_now_ms", "mpc_workspace_doubles"} <= names


def test_two_solvers_in_one_program_match_the_binding(folders, tmp_path):
    for name in folders:
        src = UNIT.replace("@name@", name).replace("@NAME@", name.upper())
        src = src.replace("@p@", ", ".join(c_float(v) for v in PARAMS[name]))
        (tmp_path / f"unit_{name}.c").write_text(src)
    (tmp_path / "main.c").write_text(MAIN)
    objs = []
    for name, folder in folders.items():
        o = tmp_path / f"unit_{name}.o"
        r = run([CC, *CFLAGS_STRICT, "-O2", f"-I{folder}", "-c", tmp_path / f"unit_{name}.c", "-o", o])
        assert r.returncode == 0, r.stderr
        objs += [o, *_objects(folder)]
    exe = tmp_path / "two_solvers"
    r = run([CC, "-o", exe, tmp_path / "main.c", *objs, "-lm"])
    assert r.returncode == 0, f"link failed:\n{r.stdout}{r.stderr}"
    r = run([exe])
    assert r.returncode == 0, r.stdout + r.stderr
    lines = r.stdout.splitlines()

    for name, folder in folders.items():
        s = codegen.load(folder)
        p = PARAMS[name]
        got = {}
        for ln in lines:
            parts = ln.split(" ", 2)
            if parts[0] == name and parts[1] in ("cold", "warm"):
                got[parts[1]] = np.array([float.fromhex(v) for v in parts[2].split()])
            elif parts[0] == name and parts[1] == "json":
                got["json"] = json.loads(parts[2])
        cold = s.solve(p)
        warm = s.solve(p)
        third = s.solve(p)
        assert got["cold"].tobytes() == cold.solution.tobytes(), name
        assert got["warm"].tobytes() == warm.solution.tobytes(), name
        assert np.array(got["json"]["solution"]).tobytes() == third.solution.tobytes(), name
        assert got["json"]["exit_status"] == third.exit_status
        # a real solve: the two solvers give different plans, and each one converged
        assert cold.exit_status == "Converged", (name, cold.exit_status)
        assert re.search(rf"^{name} status 0 ", r.stdout, re.M)
