"""The generated flagship folder under AddressSanitizer and UBSan, warnings
as errors with another compiler, and bitwise repeatability; the set
projections of runtime_c/mpc_sets.c under the sanitizers too."""
from __future__ import annotations

import os
import shutil

import numpy as np
import pytest

import codegen
from support import set_driver
from support import SANITIZE, run

SAN_MAKE = [f"EXTRA_CFLAGS={' '.join(SANITIZE)}", "LDLIBS=-lm -fsanitize=address,undefined"]


def test_makefile_variables(flagship_folder):
    """The sanitizer build below relies on these Makefile variables."""
    mk = (flagship_folder / "Makefile").read_text()
    for var in ("$(EXTRA_CFLAGS)", "$(LDLIBS)", "BUILD ?=", "-Werror", "-pedantic", "-std=c99"):
        assert var in mk, var


def test_selftest_under_asan_ubsan(flagship_folder):
    r = run(["make", "-s", "-j2", "BUILD=build/asan", *SAN_MAKE], cwd=flagship_folder)
    assert r.returncode == 0, r.stdout + r.stderr
    exe = flagship_folder / "build" / "asan" / "uav_nav_selftest"
    assert exe.exists()
    r = run([exe, "3"], timeout=120, env={**os.environ, "ASAN_OPTIONS": "detect_leaks=1:abort_on_error=0",
                                          "UBSAN_OPTIONS": "print_stacktrace=1"})
    print(r.stdout)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "runtime error" not in r.stderr and "Sanitizer" not in r.stderr, r.stderr
    assert "FAILED" not in r.stdout
    assert r.stdout.count("instance ") == 4


@pytest.mark.skipif(shutil.which("clang") is None, reason="clang is not installed")
def test_clang_build_warning_free(flagship_folder):
    """The generated folder builds with clang too, -Werror -pedantic, at -O3."""
    r = run(["make", "-s", "-j2", "CC=clang", "OPT=-O3", "BUILD=build/clang"], cwd=flagship_folder)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "warning" not in (r.stdout + r.stderr)
    r = run([flagship_folder / "build" / "clang" / "uav_nav_selftest", "1"], timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr


def test_same_solve_same_bits_across_solvers(flagship_folder, uav):
    """Two solver objects, the same sequence of solves (warm-started in turn): the same bits."""
    a, b = codegen.load(flagship_folder), codegen.load(flagship_folder)
    guess = np.tile([9.81, 0.0, 0.0], 40)
    for s in (a, b):
        s.set_settings(time_budget_ms=0)
    seq = uav.instances() * 2
    ra = [a.solve(p, initial_guess=guess if i == 0 else None) for i, p in enumerate(seq)]
    rb = [b.solve(p, initial_guess=guess if i == 0 else None) for i, p in enumerate(seq)]
    for x, y in zip(ra, rb):
        assert x.solution.tobytes() == y.solution.tobytes()
        assert (x.cost, x.psi, x.f2_norm, x.num_inner_iterations) == (y.cost, y.psi, y.f2_norm,
                                                                      y.num_inner_iterations)
    # and the same cold solve twice on one solver
    r1 = a.solve(seq[3], initial_guess=guess)
    r2 = a.solve(seq[3], initial_guess=guess)
    assert r1.solution.tobytes() == r2.solution.tobytes()


def test_set_projections_under_asan_ubsan(tmp_path):
    """The box, ball, halfspace and cone projections, driven over seeded random sets and points
    (dimensions up to 200, entries 1e-200 .. 1e200, NaN and infinities, bad arguments), under
    AddressSanitizer and UBSan with float division by zero trapped: no report, and the same bits
    as the plain -O2 build (which tests/runtime/test_sets.py checks against numpy)."""
    san = ["-fsanitize=address,undefined,float-divide-by-zero"]
    plain = set_driver.build(tmp_path / "sets_plain")
    checked = set_driver.build(tmp_path / "sets_san", extra=["-O1", *SANITIZE, *san], libs=["-lm", *san])
    lines = set_driver.mixed_lines()
    want, _ = set_driver.run_lines(plain, lines)
    got, err = set_driver.run_lines(checked, lines, env={**os.environ, "ASAN_OPTIONS": "detect_leaks=1",
                                                         "UBSAN_OPTIONS": "print_stacktrace=1"})
    assert "runtime error" not in err and "Sanitizer" not in err, err
    assert [rc for rc, _ in got[-6:]] == [-1] * 6
    assert sum(rc == 0 for rc, _ in got) == len(lines) - 6
    for (rw, w), (rg, g), ln in zip(want, got, lines):
        assert rw == rg and w.tobytes() == g.tobytes(), ln
