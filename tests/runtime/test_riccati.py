"""The Riccati recursion of runtime_c/mpc_riccati.c against a dense solve of the same problem (numpy).

Random stages (states, inputs, some inputs held at given values, a one-stage case without states as
the NLP's Newton step uses it), compiled plainly and under ASan/UBSan: the same step to 1e-10
relative, and a block that is not positive definite refused, not solved.
"""
from __future__ import annotations

import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
from support import ROOT

RT = ROOT / "runtime_c"
FLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]
SAN = ["-g", "-O1", "-fsanitize=address,undefined", "-fno-sanitize-recover=all"]


@pytest.fixture(scope="module", params=["plain", "sanitized"])
def driver(request, tmp_path_factory) -> Path:
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.fail("no C compiler")
    out = tmp_path_factory.mktemp("riccati") / f"riccati_{request.param}"
    extra = ["-O2"] if request.param == "plain" else SAN
    subprocess.run([cc, *FLAGS, *extra, f"-I{RT}", str(ROOT / "tests/c/riccati_driver.c"),
                    str(RT / "mpc_riccati.c"), "-lm", "-o", str(out)], check=True)
    return out


def _pack(N, nx, nu, reg, A, B, Q, S, R, q, r, QN, qN, fixed, ufix) -> bytes:
    def col(M):
        return np.asarray(M, float).ravel(order="F")  # column-major, as the C reads it
    parts = [struct.pack("<iiid", N, nx, nu, reg)]
    for blocks in (A, B, Q, S, R):
        parts += [np.ascontiguousarray(col(b), dtype="<f8").tobytes() for b in blocks]
    for vecs in (q, r):
        parts += [np.asarray(v, "<f8").tobytes() for v in vecs]
    parts += [np.ascontiguousarray(col(QN), dtype="<f8").tobytes(), np.asarray(qN, "<f8").tobytes(),
              np.asarray(fixed, np.uint8).tobytes(), np.asarray(ufix, "<f8").tobytes()]
    return b"".join(parts)


def _run(driver: Path, problems):
    data = b"".join(_pack(*pr) for pr in problems)
    out = subprocess.run([str(driver)], input=data, capture_output=True, check=True).stdout
    res, off = [], 0
    for pr in problems:
        N, nx, nu = pr[0], pr[1], pr[2]
        rc = struct.unpack_from("<i", out, off)[0]
        off += 4
        u = np.frombuffer(out, "<f8", N * nu, off).reshape(N, nu)
        off += 8 * N * nu
        x = np.frombuffer(out, "<f8", (N + 1) * nx, off).reshape(N + 1, nx)
        off += 8 * (N + 1) * nx
        res.append((rc, u, x))
    assert off == len(out)
    return res


def _random(rng, N, nx, nu, nfix):
    # near-neutral dynamics (spectral radius about 1), so that the dense reference is well conditioned
    A = [np.eye(nx) + 0.2 / np.sqrt(max(nx, 1)) * rng.standard_normal((nx, nx)) for _ in range(N)]
    B = [rng.standard_normal((nx, nu)) for _ in range(N)]
    Q, S, R = [], [], []
    for _ in range(N):
        M = rng.standard_normal((nx + nu, nx + nu + 2))
        H = M @ M.T / (nx + nu) + 1e-3 * np.eye(nx + nu)
        Q.append(H[:nx, :nx])
        S.append(H[nx:, :nx])
        R.append(H[nx:, nx:])
    M = rng.standard_normal((nx, nx))
    QN = M @ M.T / max(nx, 1)
    q = [rng.standard_normal(nx) for _ in range(N)]
    r = [rng.standard_normal(nu) for _ in range(N)]
    qN = rng.standard_normal(nx)
    fixed = np.zeros((N, nu), np.uint8)
    idx = rng.choice(N * nu, size=nfix, replace=False)
    fixed.ravel()[idx] = 1
    ufix = rng.standard_normal((N, nu))
    return A, B, Q, S, R, q, r, QN, qN, fixed, ufix


def _dense(N, nx, nu, reg, A, B, Q, S, R, q, r, QN, qN, fixed, ufix):
    """x = G u by the dynamics; the cost's Hessian H and gradient g in u; the held inputs eliminated."""
    n = N * nu
    G = np.zeros(((N + 1) * nx, n))
    for k in range(N):
        G[(k + 1) * nx:(k + 2) * nx] = A[k] @ G[k * nx:(k + 1) * nx]
        G[(k + 1) * nx:(k + 2) * nx, k * nu:(k + 1) * nu] += B[k]
    H = np.zeros((n, n))
    g = np.zeros(n)
    for k in range(N):
        Gk = G[k * nx:(k + 1) * nx]
        E = np.zeros((nu, n))
        E[:, k * nu:(k + 1) * nu] = np.eye(nu)
        H += Gk.T @ Q[k] @ Gk + E.T @ S[k] @ Gk + Gk.T @ S[k].T @ E + E.T @ R[k] @ E
        g += Gk.T @ q[k] + E.T @ r[k]
    GN = G[N * nx:]
    H += GN.T @ QN @ GN
    g += GN.T @ qN
    f = fixed.ravel().astype(bool)
    u = np.where(f, ufix.ravel(), 0.0)
    F = ~f
    Hf = H[np.ix_(F, F)] + reg * np.eye(F.sum())
    u[F] = np.linalg.solve(Hf, -(g[F] + H[np.ix_(F, f)] @ u[f]))
    return u.reshape(N, nu), (G @ u).reshape(N + 1, nx)


CASES = [(1, 0, 6, 0), (1, 0, 6, 2), (5, 3, 2, 0), (20, 4, 2, 7), (40, 11, 3, 30), (10, 6, 3, 30), (8, 2, 4, 5)]


def test_riccati_step_equals_the_dense_solve(driver: Path):
    rng = np.random.default_rng(7)
    problems = []
    for N, nx, nu, nfix in CASES:
        for reg in (0.0, 1e-3):
            problems.append((N, nx, nu, reg, *_random(rng, N, nx, nu, nfix)))
    for pr, (rc, u, x) in zip(problems, _run(driver, problems)):
        assert rc == 0, pr[:4]
        u_ref, x_ref = _dense(*pr)
        assert np.max(np.abs(u - u_ref)) <= 1e-10 * max(1.0, np.max(np.abs(u_ref))), pr[:4]
        if pr[1]:
            assert np.max(np.abs(x - x_ref)) <= 1e-10 * max(1.0, np.max(np.abs(x_ref))), pr[:4]
        held = pr[-2].astype(bool)
        assert np.array_equal(u[held], pr[-1][held])  # held inputs exactly at their values


def test_a_block_that_is_not_positive_definite_is_refused(driver: Path):
    rng = np.random.default_rng(3)
    N, nx, nu = 6, 3, 2
    data = list(_random(rng, N, nx, nu, 0))
    R = [m.copy() for m in data[4]]
    R[2] = -np.eye(nu) * 50.0          # an indefinite stage: no minimum
    data[4] = R
    ok = _random(rng, N, nx, nu, 0)
    (rc_bad, _, _), (rc_reg, u, _), (rc_ok, _, _) = _run(
        driver, [(N, nx, nu, 0.0, *data), (N, nx, nu, 1e3, *data), (N, nx, nu, 0.0, *ok)])
    assert rc_bad == 1  # MPC_RICCATI_NOT_PD
    assert rc_reg == 0 and np.all(np.isfinite(u))  # a large enough regularisation makes it definite
    assert rc_ok == 0
    # a zero block (an input the cost does not see) is refused too, not divided by
    z = list(_random(rng, 1, 0, 3, 0))
    z[4] = [np.zeros((3, 3))]
    (rc_zero, _, _), = _run(driver, [(1, 0, 3, 0.0, *z)])
    assert rc_zero == 1
