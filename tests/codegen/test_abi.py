"""codegen/abi.py is the one home of the contract: the C runtime's generated blocks are current,
the ctypes structures match the C compiler's layout field by field, the workspace carving of
mpc_solve follows WORKSPACE, the Go, Rust and C clients' status tables match Status, the Python
validation, the binding and the C check accept and refuse the same values, and a status name is
spelled in two files only."""
from __future__ import annotations

import ctypes as C
import math
import re
import subprocess

import pytest

from codegen import abi, abi_c
from codegen.binding import _Info, _Settings, _View, _check_setting
from codegen.errors import ProblemError, SolverError
from codegen.settings import NLP_DEFAULTS, SolverSettings, setting_names
from support import CC, CFLAGS_STRICT, ROOT, RUNTIME as RT
WIRE = [s.wire for s in sorted(abi.Status, key=lambda s: s.code)]


def test_generated_blocks_are_current():
    assert all((abi_c.REPO / f).is_file() for f in abi_c.GENERATED)  # none skipped in a checkout
    assert abi_c.stale_files() == [], "run: python -m codegen abi --write"


def test_codes_are_dense_and_unique():
    assert [s.code for s in sorted(abi.Status, key=lambda s: s.code)] == list(range(len(abi.Status)))
    assert len(set(WIRE)) == len(WIRE) and abi.STATUS_NAMES[8] == "NotConvergedDiverged"
    assert sorted(e.code for e in abi.Error) == list(range(-len(abi.Error) + 1, 1))
    assert [g.index for g in abi.GROUP_ARRAYS] == list(range(len(abi.GROUP_ARRAYS)))


# ------------------------------------------------------------------------------- C layout
_PROBE = r"""
#include <stddef.h>
#include <stdio.h>
#include "panoc.h"
#define F(T, f) printf("%s %s %lu\n", #T, #f, (unsigned long)offsetof(T, f));
int main(void)
{
@FIELDS@
    printf("size mpc_info %lu\n", (unsigned long)sizeof(mpc_info));
    printf("size mpc_settings %lu\n", (unsigned long)sizeof(mpc_settings));
    printf("size mpc_solver_view %lu\n", (unsigned long)sizeof(mpc_solver_view));
@WORK@
    printf("status %s\n", mpc_status_name((mpc_status)@NSTAT@));
    return 0;
}
"""
_TRIPLES = [(1, 0, 1), (7, 3, 5), (120, 403, 10)]


@pytest.fixture(scope="module")
def probe(tmp_path_factory) -> str:
    """What the C compiler says: offsets, sizes, workspace sizes."""
    d = tmp_path_factory.mktemp("abi")
    lines = [f"    F({t}, {f.name})" for t, fs in (("mpc_info", abi.INFO_FIELDS),
                                                   ("mpc_settings", abi.settings_fields()),
                                                   ("mpc_solver_view", abi.VIEW_FIELDS)) for f in fs]
    work = [f'    printf("work {a} {b} {c} %ld\\n", mpc_workspace_doubles({a}, {b}, {c}));' for a, b, c in _TRIPLES]
    src = d / "probe.c"
    src.write_text(_PROBE.replace("@FIELDS@", "\n".join(lines)).replace("@WORK@", "\n".join(work))
                   .replace("@NSTAT@", str(len(abi.Status))))
    exe = d / "probe"
    subprocess.run([CC, *CFLAGS_STRICT, f"-I{RT}", str(src),
                    str(RT / "panoc.c"), str(RT / "mpc_status.c"), "-lm", "-o", str(exe)], check=True)
    return subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout


@pytest.mark.parametrize("struct, cls", [("mpc_info", _Info), ("mpc_settings", _Settings),
                                         ("mpc_solver_view", _View)])
def test_ctypes_match_c_field_by_field(probe, struct, cls):
    rows = [ln.split() for ln in probe.splitlines()]
    c_off = {r[1]: int(r[2]) for r in rows if r[0] == struct}
    py_off = {name: getattr(cls, name).offset for name, _ in cls._fields_}
    assert py_off == c_off
    size = next(int(ln.split()[2]) for ln in probe.splitlines() if ln.startswith(f"size {struct} "))
    assert C.sizeof(cls) == size


def test_workspace_size_matches_the_runtime(probe):
    for a, b, c in _TRIPLES:
        got = next(int(ln.split()[4]) for ln in probe.splitlines() if ln.startswith(f"work {a} {b} {c} "))
        assert got == abi.workspace_doubles(a, b, c), (a, b, c)


def test_workspace_carving_follows_the_layout():
    """mpc_solve carves its workspace in WORKSPACE's order and sizes."""
    text = (RT / "panoc.c").read_text()
    body = text[text.index("int mpc_solve("):]
    carved = [(m.group(1).replace("st.", ""), m.group(2).replace("(long)", "").strip())
              for m in re.finditer(r"([\w.]+) = base; base \+= ([^;]+);", body)]
    if "double *lo = base, *up = base + nz;" in body:  # the scaled box, taken after the carving
        carved += [("lo", "nz"), ("up", "nz")]
    assert carved == list(abi.WORKSPACE)


def test_unknown_status_is_named_by_the_c(probe):
    assert "status UnknownStatus" in probe


# ------------------------------------------------------------------------------- clients
def test_go_status_table():
    text = (ROOT / "clients/go/protocol.go").read_text()
    block = re.search(r"var StatusNames = \[\]string\{(.*?)\}", text, re.S).group(1)
    assert re.findall(r'"(\w+)"', block) == WIRE


def test_rust_status_table():
    text = (ROOT / "clients/rust/src/protocol.rs").read_text()
    variants = re.findall(r"^\s+(\w+),$", re.search(r"pub enum ExitStatus \{(.*?)\n\}", text, re.S).group(1), re.M)
    all_ = re.findall(r"ExitStatus::(\w+)", re.search(r"const ALL: \[ExitStatus; (\d+)\] = \[(.*?)\];", text, re.S).group(2))
    count = int(re.search(r"const ALL: \[ExitStatus; (\d+)\]", text).group(1))
    names = dict(re.findall(r'ExitStatus::(\w+) => "(\w+)"', text))
    assert variants == all_ and count == len(WIRE)
    assert [names[v] for v in all_] == WIRE


def test_c_client_status_table():
    text = (ROOT / "clients/c/mpc_client.h").read_text()
    cases = {int(c): n for c, n in re.findall(r'case (\d+): return "(\w+)";', text)}
    assert [cases.get(i) for i in range(len(WIRE))] == WIRE and len(cases) == len(WIRE)


def test_status_names_spelled_in_two_files():
    """Of codegen/, runtime_c/, templates/ and sim/, only abi.py and mpc_status.c spell a status."""
    pat = re.compile(r"(?<![A-Za-z_])(" + "|".join(sorted(WIRE, key=len, reverse=True)) + r")(?![A-Za-z_])")
    files = {str(f.relative_to(ROOT)) for d in ("codegen", "runtime_c", "templates", "sim")
             for f in (ROOT / d).rglob("*") if f.suffix in (".py", ".c", ".h", ".j2") and f.is_file()
             and pat.search(f.read_text())}
    assert files == {"codegen/abi.py", "runtime_c/mpc_status.c"}


# ------------------------------------------------------------------------------- settings
def test_solver_settings_are_the_schema():
    assert setting_names() == [s.name for s in abi.SETTINGS]
    s = SolverSettings()
    assert all(getattr(s, x.name) == x.default for x in abi.SETTINGS)
    assert NLP_DEFAULTS == {"tolerance": 1e-6, "constraint_tolerance": 1e-6, "initial_penalty_rule": "auto",
                            "scaling": "auto", "max_outer_iterations": 50, "max_inner_iterations": 5000,
                            "direction": "lbfgs", "time_budget_ms": 0.0}


def _edges(x: abi.Setting):
    """Values just inside and just outside each end of a numeric setting's range."""
    if x.kind == "int":
        return [(x.low, True), (x.low - 1, False), (x.high, True), (x.high + 1, False)]
    out = []
    lo = x.low
    out += [(lo, not x.low_open), (math.nextafter(lo, math.inf), True), (math.nextafter(lo, -math.inf), False)]
    if x.high is not None and math.isfinite(x.high):
        out += [(x.high, not x.high_open), (math.nextafter(x.high, -math.inf), True)]
    out += [(math.nan, False), (math.inf, False)]
    return out


def _c_check(lib, name: str, value) -> int:
    st = _Settings()
    for x in abi.SETTINGS:
        if x.c_field:
            setattr(st, x.c_field, x.c_value(x.default))
    x = abi.SETTING[name]
    setattr(st, x.c_field, value)
    return lib.mpc_settings_check(C.byref(st))


@pytest.fixture(scope="module")
def check_lib(tmp_path_factory):
    d = tmp_path_factory.mktemp("abi_check")
    so = d / "libcheck.so"
    subprocess.run([CC, "-std=c99", "-shared", "-fPIC", "-O1", f"-I{RT}", str(RT / "mpc_status.c"), "-lm",
                    "-o", str(so)], check=True)
    lib = C.CDLL(str(so))
    lib.mpc_settings_check.argtypes = [C.POINTER(_Settings)]
    lib.mpc_settings_check.restype = C.c_int
    return lib


@pytest.mark.parametrize("name", [x.name for x in abi.SETTINGS if x.kind in ("real", "int")])
def test_python_binding_and_c_agree_on_ranges(check_lib, name):
    """SolverSettings.validate, Solver.set_settings' check and the C mpc_settings_check accept and
    refuse the same values at each end of the range."""
    x = abi.SETTING[name]
    for v, ok in _edges(x):
        v = int(v) if x.kind == "int" else v
        s = SolverSettings()
        setattr(s, name, v)
        if ok:
            s.validate()
        else:
            with pytest.raises(ProblemError, match=name):
                s.validate()
        if x.runtime:
            if ok:
                _check_setting(name, v)
            else:
                with pytest.raises(SolverError, match=name):
                    _check_setting(name, v)
        if x.c_field and (x.kind == "real" or -2 ** 31 <= v < 2 ** 31):
            assert (_c_check(check_lib, name, v) == abi.Error.OK.code) == ok, (name, v)


def test_c_refuses_codes_outside_a_choice(check_lib):
    for x in abi.SETTINGS:
        if x.kind == "choice" and x.c_field:
            codes = [c for _, c in x.choices]
            assert _c_check(check_lib, x.name, max(codes)) == 0
            assert _c_check(check_lib, x.name, max(codes) + 1) == abi.Error.SETTINGS.code
            assert _c_check(check_lib, x.name, -1) == abi.Error.SETTINGS.code


def test_tuning_ranges_come_from_the_schema():
    from sim.tune.space import SolverDescription, _clip_to_valid

    desc = SolverDescription(folder="", weights={}, settings={"penalty_factor": 4.0, "sufficient_decrease": 0.25},
                             integer_settings=(), groups=[])
    assert _clip_to_valid("penalty_factor", 0.4, 4.0, desc) == 1.01   # > 1: a round number inside
    assert _clip_to_valid("sufficient_decrease", 2.5, 0.25, desc) == 0.99   # < 1
    assert _clip_to_valid("sufficient_decrease", 0.025, 0.25, desc) == 0.025
    assert abi.tuning_range("penalty_factor") == (1.0, True, math.inf, False)


def test_one_entry_reaches_every_generated_copy(monkeypatch):
    """A setting and an info field added to the tables reach the C blocks, the ctypes fields and
    the manifest's description with no other edit; every status reaches the C name table, the
    clients' tables and the status count."""
    extra = abi.Setting("step_rule", "choice", "fbe", "line search", choices=(("fbe", 0), ("armijo", 1)),
                        c_field="step_rule", c_doc="0: FBE; 1: Armijo", macro="STEP_RULE", runtime=True)
    monkeypatch.setattr(abi, "SETTINGS", abi.SETTINGS + (extra,))
    monkeypatch.setattr(abi, "INFO_FIELDS", abi.INFO_FIELDS + (abi.Field("num_backtracks", "int", "halvings"),))
    assert "    int step_rule;" in abi_c.render_settings()
    assert "if (!(settings->step_rule >= 0 && settings->step_rule <= 1)) return MPC_ERR_SETTINGS;" in abi_c.render_tables()
    assert ("step_rule", C.c_int) in abi.ctypes_fields(abi.settings_fields())
    assert "    int num_backtracks;" in abi_c.render_types()
    assert abi.ctypes_fields(abi.INFO_FIELDS)[-1] == ("num_backtracks", C.c_int)
    d = abi.describe()
    assert d["settings"][-1]["choices"] == {"fbe": 0, "armijo": 1} and d["info"][-1]["name"] == "num_backtracks"
    assert extra.check("armijo") == "armijo" and extra.c_value("armijo") == 1
    with pytest.raises(ValueError, match="expected 'fbe' or 'armijo'"):
        extra.check("wolfe")
    n = len(abi.Status)
    for render in (abi_c.render_go, abi_c.render_rust, abi_c.render_c_client, abi_c.render_tables):
        assert all(s.wire in render() for s in abi.Status)
    assert f"const ALL: [ExitStatus; {n}]" in abi_c.render_rust()
    assert f"#define MPC_STATUS_COUNT {n} " in abi_c.render_types()
