"""Our solver and OpEn agree on one flagship instance (run by `make test-open`, not `make test`).

Builds OpEn (bench/open/build_open.py, ~16 min on 2 cores) unless bench/open_build/ already holds
the build, starts OpEn's TCP server on a free loopback port and compares its solution with ours
(in process, time budget lifted in both): u_0 within 1e-3 and psi = J + q||G||^2 within 1%, both
evaluated with our evaluate(). Skipped outside `make test-open` (OPEN_TESTS=1) and, with the
reason, when cargo is missing or cannot build OpEn.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from support import ROOT
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT / "examples"))

pytestmark = pytest.mark.skipif(os.environ.get("OPEN_TESTS") != "1",
                                reason="OpEn comparison: run with `make test-open` (OPEN_TESTS=1)")

#: a closed-loop step of the cylinder scenario with the obstacle constraint active
INSTANCE_KIND, INSTANCE_SCENARIO, INSTANCE_STEP = "closed_loop", "cylinder", 60


@pytest.fixture(scope="module")
def open_server_exe():
    import bench_open as B

    exe = B.TARGET / f"tcp_iface_{B.OPEN_NAME}"
    if exe.exists():
        return exe
    if shutil.which("cargo") is None:
        pytest.skip("cargo is not installed: OpEn cannot be built")
    try:
        import opengen  # noqa: F401
    except ImportError:
        pytest.skip("opengen is not installed (pip install -r bench/open/requirements.txt)")
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "open" / "build_open.py"), "--skip", "driver"],
                       cwd=ROOT, capture_output=True, text=True)
    if r.returncode != 0 or not exe.exists():
        pytest.skip(f"cargo could not build OpEn: {(r.stdout + r.stderr)[-800:]}")
    return exe


@pytest.fixture(scope="module")
def ours(tmp_path_factory):
    import bench_open as B

    folder, _ = B.build_ours(tmp_path_factory.mktemp("ours"))
    return B.Ours(folder)


def pick_instance():
    import bench_open as B

    inst = B.load_instances()
    for i in range(len(inst["p"])):
        if (inst["kind"][i] == INSTANCE_KIND and inst["scenario"][i] == INSTANCE_SCENARIO
                and int(inst["step"][i]) == INSTANCE_STEP):
            return inst["p"][i], inst["z0"][i]
    raise AssertionError("instance not found in bench/data/instances.npz")


def test_open_and_ours_agree(open_server_exe, ours, tmp_path):
    import bench_open as B

    p, z0 = pick_instance()
    port = B.free_port()
    srv = B.start_server([str(open_server_exe), "--ip", "127.0.0.1", "--port", str(port)], port,
                         tmp_path / "open_server.log")
    try:
        ro = B.TcpJson("open", port).solve(p, z0)
    finally:
        B.stop_server(srv)
    rs = ours.solve(p, z0)
    assert not ro["status"].startswith("Error"), ro["status"]
    q = B.quality(ours.s, [p], [rs], [ro])[0]
    du0 = float(np.max(np.abs(rs["z"][:3] - ro["z"][:3])))
    assert du0 <= 1e-3, f"u_0 differs by {du0:.3g} (ours {rs['z'][:3]}, OpEn {ro['z'][:3]})"
    rel = abs(q["psi_ours"] - q["psi_open"]) / abs(q["psi_open"])
    assert rel <= 0.01, f"psi ours {q['psi_ours']:.6g}, OpEn {q['psi_open']:.6g} (relative {rel:.3g})"
    assert q["G_ours"] <= B.TOL_G or q["G_ours"] <= q["G_open"] * 1.01, (q["G_ours"], q["G_open"])
