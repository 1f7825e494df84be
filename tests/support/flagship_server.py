"""The flagship's generated server for the clients' and servers' tests: its launcher on free
loopback ports, the statuses by code, the hex vectors of docs/PROTOCOL.md, and the comparison of a
client's request sequence with the in-process solve, bit for bit (the fixtures that start it are in
tests/conftest.py)."""
from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np
import pytest

from support import ROOT, run

HOST = "127.0.0.1"
CLIENTS_C = ROOT / "clients" / "c"
CLIENTS_GO = ROOT / "clients" / "go"
PROTOCOL_MD = ROOT / "docs" / "PROTOCOL.md"
OUT_OF_TIME = "NotConvergedOutOfTime"
ATTEMPTS = 3  # repeats of a sequence that ran out of time (only with a time budget)
STATUS = {0: "Converged", 1: "NotConvergedIterations", 2: "NotConvergedOutOfTime", 3: "NotFiniteInput",
          4: "NotConvergedNotFiniteComputation", 5: "GuardPreviousPlan", 6: "GuardFallback",
          7: "NotConvergedInfeasible"}


def doc_vectors() -> Dict[str, bytes]:
    """The `<!-- vector: NAME -->` hex blocks of docs/PROTOCOL.md, by name."""
    text = PROTOCOL_MD.read_text()
    out = {}
    for m in re.finditer(r"<!-- vector: ([\w-]+) -->\s*```text\n(.*?)```", text, re.S):
        data = b""
        for line in m.group(2).strip().splitlines():
            off, hexes = line.split(":", 1)
            assert int(off, 16) == len(data), f"vector {m.group(1)}: offset {off}"
            data += bytes.fromhex(hexes)
        out[m.group(1)] = data
    return out


def free_port(kind: int) -> int:
    """A free loopback port of the socket kind (SOCK_STREAM or SOCK_DGRAM)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


class Server:
    """A running flagship server on free loopback ports (stdout to a file)."""

    def __init__(self, exe: Path, workdir: Path, extra: List[str]):
        last = ""
        for attempt in range(3):  # a free port may be taken between the probe and the bind
            self.tcp, self.udp = free_port(socket.SOCK_STREAM), free_port(socket.SOCK_DGRAM)
            self.log = workdir / f"server-{self.tcp}.out"
            with open(self.log, "w") as out:
                self.proc = subprocess.Popen([str(exe), "--bind", HOST, "--tcp", str(self.tcp), "--udp", str(self.udp),
                                              "--quiet", *extra], stdout=out, stderr=subprocess.STDOUT)
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline and self.proc.poll() is None:
                last = self.log.read_text()
                if "listening udp" in last:
                    return
                time.sleep(0.02)
            self.stop()
        raise RuntimeError(f"server did not start: {last}")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)


def takes_budget_option(exe: Path) -> bool:
    """True when the server program accepts --time-budget-ms."""
    r = run([exe, "--help"], timeout=10)
    return "--time-budget-ms" in (r.stdout + r.stderr)


def result_bits(r) -> Dict:
    """The bits a client must reproduce (everything but the solve time)."""
    d = r if isinstance(r, dict) else {k: getattr(r, k) for k in (
        "exit_status", "num_outer_iterations", "num_inner_iterations", "last_problem_norm_fpr",
        "delta_y_norm_over_c", "f2_norm", "cost", "penalty", "solution")}
    out = {k: d[k] for k in d if k != "solution"}
    for k in ("last_problem_norm_fpr", "delta_y_norm_over_c", "f2_norm", "cost", "penalty"):
        if k in out:
            out[k] = float(out[k]).hex()
    out["solution"] = np.asarray(d["solution"], dtype=np.float64).tobytes().hex()
    return out


def same_sequence(run_client, run_reference) -> None:
    """Run a request sequence through a client and in-process; the bits must agree."""
    for attempt in range(ATTEMPTS):
        got, want = run_client(), run_reference()
        got_k, want_k = [result_bits(r) for r in got], [result_bits(r) for r in want]
        if any(k["exit_status"] == OUT_OF_TIME for k in got_k + want_k) and attempt + 1 < ATTEMPTS:
            continue  # timing decided the result on one side; not a protocol question
        assert len(got_k) == len(want_k)
        for i, (g, w) in enumerate(zip(got_k, want_k)):
            missing = {"exit_status", "num_inner_iterations", "f2_norm", "cost", "solution"} - set(g)
            assert not missing, f"solve {i}: the client gave no {sorted(missing)}"
            diff = {k: (g.get(k), w[k]) for k in w if k in g and g[k] != w[k]}
            assert not diff, f"solve {i} differs from the in-process solve: {sorted(diff)}"
        return


def ref_sequence(solver, steps):
    """steps: [(p, guess or None), ...] in-process, in order."""
    return [solver.solve(p, initial_guess=z) for p, z in steps]


def need_cc() -> None:
    """Skip the test when there is no C compiler."""
    cc = os.environ.get("CC", "cc")
    if shutil.which(cc) is None:
        pytest.skip(f"no C compiler ({cc}) on PATH")


def parse_example(text: str) -> List[Dict]:
    """The result lines of example.c (-z): 'status ...', 'u0 ...', 'z ...'."""
    out = []
    for line in text.splitlines():
        f = line.split()
        if not f:
            continue
        if f[0] == "status":
            kv = dict(zip(f[3::2], f[4::2]))
            assert STATUS[int(f[1])] == f[2]
            out.append({"exit_status": f[2], "num_outer_iterations": int(f[4]),
                        "num_inner_iterations": int(kv["inner"]), "last_problem_norm_fpr": float(kv["fpr"]),
                        "f2_norm": float(kv["f2_norm"]), "cost": float(kv["cost"]),
                        "penalty": float(kv["penalty"])})
        elif f[0] == "u0":
            out[-1]["u0"] = [float(v) for v in f[1:]]
        elif f[0] == "z":
            out[-1]["solution"] = [float(v) for v in f[1:]]
    return out


def c_values(*vs) -> str:
    """Vectors as the text example.c reads on stdin."""
    return " ".join(repr(float(v)) for vec in vs for v in vec)


def go_toolchain() -> Optional[str]:
    """The go command, or None when the Go toolchain is not installed."""
    return shutil.which("go") or next((g for g in ("/usr/local/go/bin/go",) if os.access(g, os.X_OK)), None)


def go_solve(go_cmd, args, request, timeout=30):
    """Run the Go client's mpcsolve command with a JSON request on stdin."""
    return subprocess.run([str(go_cmd), *args], input=json.dumps(request), capture_output=True, text=True,
                          timeout=timeout)


#: the key of the keyed flagship server (the bytes 00 01 .. 1f)
KEY = bytes(range(32))
