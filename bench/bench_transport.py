"""Transport overhead of the solver server over loopback (prints figures; not a test).

    python bench/bench_transport.py [--requests 300] [--folder DIR] [--no-c] [--key]

The flagship is built into a temporary folder (or DIR is used) and its
``uav_nav_server`` started on free loopback ports with the time budget as
built. The same closed-loop requests (bench/data/instances.npz: parameter
and shifted warm start recorded along the scenarios' closed-loop runs) are
solved in-process (ctypes binding), over UDP (codegen.client.UdpClient),
over TCP JSON (codegen.client.TcpClient) and, when a C compiler is there,
over UDP from C (clients/c/mpc_client.h in a small timing loop). For each
request the round-trip time is measured by the client and the solver's own
solve time is taken from the reply, so the transport overhead (round trip
minus solve time) is a number per request; the table gives medians and p99.
An empty ping shows the bare round trip. Each mode gets a warm-up pass.
With --key the server runs with a fresh random key and every client signs its
requests and checks the replies' tags (docs/PROTOCOL.md section 6), so the
cost of authentication is the difference to a run without it.

Writes bench/results/transport.json and transport.md (transport_key.* with
--key) and prints the table.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Dict, List

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import cpu_model  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import codegen  # noqa: E402
from codegen.client import TcpClient, UdpClient  # noqa: E402

HOST = "127.0.0.1"
RESULTS = ROOT / "bench" / "results"
INSTANCES = ROOT / "bench" / "data" / "instances.npz"

C_LOOP = r"""
#include "mpc_client.h"
/* c_loop PORT FILE OUT WARMUP [KEYHEX]: FILE = u32 count, u32 np, u32 nz, then count x (np + nz) f64 (native
   order, written by the benchmark on this host); OUT gets count lines "rtt_ms solve_time_ms status"
   (a ping line first: "ping rtt_ms" x count). */
static double vals[16384], sol[4096], mult[4096];
static uint8_t buf[MPCC_UDP_AUTH_BUFFER_BYTES(4096, 4096, 4096)];
static double now_ms(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e3 + (double)ts.tv_nsec * 1e-6;
}
int main(int argc, char **argv) {
    FILE *f, *o;
    uint32_t hdr[3], i, k;
    int warm, rc;
    mpcc_udp c;
    mpcc_request req;
    mpcc_result res;
    mpcc_error err;
    mpcc_pong pong;
    if (argc != 5 && argc != 6) return 2;
    warm = atoi(argv[4]);
    f = fopen(argv[2], "rb");
    if (f == NULL || fread(hdr, sizeof hdr[0], 3, f) != 3 || hdr[1] + hdr[2] > 16384 || hdr[2] > 4096) return 2;
    o = fopen(argv[3], "w");
    if (o == NULL || mpcc_udp_open(&c, "127.0.0.1", (uint16_t)atoi(argv[1]), 2000) != MPCC_OK) return 1;
    if (argc == 6) {
        uint8_t key[32];
        for (i = 0; i < 32; ++i) {
            unsigned v;
            if (sscanf(argv[5] + 2 * i, "%2x", &v) != 1) return 2;
            key[i] = (uint8_t)v;
        }
        mpcc_udp_set_key(&c, key);
    }
    for (i = 0; i < hdr[0]; ++i) {
        double t0 = now_ms();
        if (mpcc_udp_ping(&c, &pong, &err) != MPCC_OK) return 1;
        fprintf(o, "ping %.9g\n", now_ms() - t0);
    }
    memset(&req, 0, sizeof req);
    req.np = hdr[1];
    req.nz0 = hdr[2];
    req.parameter = vals;
    req.initial_guess = vals + hdr[1];
    for (k = 0; k < 2; ++k) {
        long pos = (long)(3 * sizeof hdr[0]);
        fseek(f, pos, SEEK_SET);
        for (i = 0; i < hdr[0]; ++i) {
            double t0, t1;
            if (fread(vals, sizeof vals[0], hdr[1] + hdr[2], f) != hdr[1] + hdr[2]) return 2;
            if (k == 0 && (int)i >= warm) break;
            mpcc_result_init(&res, sol, 4096, mult, 4096);
            t0 = now_ms();
            rc = mpcc_udp_solve(&c, &req, &res, &err, buf, sizeof buf);
            t1 = now_ms();
            if (rc != MPCC_OK) { fprintf(stderr, "solve %u: %s\n", (unsigned)i, mpcc_strerror(rc)); return 1; }
            if (k == 1) fprintf(o, "%.9g %.9g %u\n", t1 - t0, res.solve_time_ms, (unsigned)res.status);
        }
    }
    mpcc_udp_close(&c);
    fclose(o);
    fclose(f);
    return 0;
}
"""



def free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


def start_server(exe: Path, log: Path, extra=()):
    for _ in range(3):
        tcp, udp = free_port(socket.SOCK_STREAM), free_port(socket.SOCK_DGRAM)
        with open(log, "w") as out:
            proc = subprocess.Popen([str(exe), "--bind", HOST, "--tcp", str(tcp), "--udp", str(udp), "--quiet",
                                     *extra], stdout=out, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and proc.poll() is None:
            if "listening udp" in log.read_text():
                return proc, tcp, udp
            time.sleep(0.02)
        stop_server(proc)
    raise RuntimeError("server did not start: " + log.read_text())


def stop_server(proc) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def stats(xs) -> Dict[str, float]:
    a = np.asarray(xs, dtype=float)
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "mean": float(a.mean()),
            "max": float(a.max()), "n": int(a.size)}


def timed(fn, requests, warmup: int):
    """(round trip ms, solver time ms, exit status) per request, after a warm-up pass."""
    for p, z in requests[:warmup]:
        fn(p, z)
    out = []
    for p, z in requests:
        t0 = time.perf_counter()
        r = fn(p, z)
        out.append(((time.perf_counter() - t0) * 1e3, r.solve_time_ms, r.exit_status))
    return out


def c_mode(folder_tmp: Path, udp_port: int, requests, warmup: int, key=None):
    cc = os.environ.get("CC", "cc")
    if shutil.which(cc) is None:
        return None, "no C compiler"
    src = folder_tmp / "c_loop.c"
    src.write_text(C_LOOP)
    exe = folder_tmp / "c_loop"
    r = subprocess.run([cc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2",
                        f"-I{ROOT / 'clients' / 'c'}", str(src), "-o", str(exe)], capture_output=True, text=True)
    if r.returncode != 0:
        return None, "compile failed: " + r.stderr[-500:]
    data = folder_tmp / "requests.bin"
    npar, nz = len(requests[0][0]), len(requests[0][1])
    with open(data, "wb") as f:
        f.write(struct.pack("=3I", len(requests), npar, nz))
        for p, z in requests:
            f.write(np.concatenate([p, z]).astype("=f8").tobytes())
    out = folder_tmp / "c_loop.out"
    r = subprocess.run([str(exe), str(udp_port), str(data), str(out), str(warmup)] + ([key.hex()] if key else []),
                       capture_output=True, text=True, timeout=600)
    if r.returncode != 0:
        return None, f"c_loop failed ({r.returncode}): {r.stderr}"
    pings, solves = [], []
    for line in out.read_text().splitlines():
        f = line.split()
        if f[0] == "ping":
            pings.append(float(f[1]))
        else:
            solves.append((float(f[0]), float(f[1]), codegen.binding.STATUS_NAMES[int(f[2])]))
    return (pings, solves), None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--requests", type=int, default=300)
    ap.add_argument("--warmup", type=int, default=30)
    ap.add_argument("--rounds", type=int, default=3, help="passes over the requests per mode, interleaved")
    ap.add_argument("--folder", type=Path, default=None, help="an already built flagship folder")
    ap.add_argument("--no-c", action="store_true", help="skip the C client")
    ap.add_argument("--key", action="store_true", help="authenticate every request and reply with a key")
    args = ap.parse_args()

    d = np.load(INSTANCES, allow_pickle=False)
    idx = np.flatnonzero(d["kind"] == "closed_loop")[: args.requests]
    requests = [(d["p"][i].astype(float), d["z0"][i].astype(float)) for i in idx]
    warmup = min(args.warmup, len(requests))

    with tempfile.TemporaryDirectory(prefix="bench_transport_") as tmp:
        tmp = Path(tmp)
        if args.folder is None:
            sys.path.insert(0, str(ROOT / "examples"))
            import uav_nav  # noqa: E402
            folder = codegen.build(uav_nav.make_problem(), out=tmp, instances=uav_nav.instances())
        else:
            folder = args.folder
        solver = codegen.load(folder)
        budget = solver.settings["time_budget_ms"]
        key = os.urandom(32) if args.key else None
        extra = []
        if key:
            (tmp / "bench.key").write_text(key.hex())
            extra = ["--key", str(tmp / "bench.key")]
        proc, tcp_port, udp_port = start_server(Path(folder) / "uav_nav_server", tmp / "server.log", extra)
        try:
            res: Dict[str, List] = {"in_process": [], "udp_python": [], "tcp_python": []}
            pings = {"udp_python": [], "tcp_python": []}
            udp = UdpClient(HOST, udp_port, timeout=2.0, key=key)
            tcp = TcpClient(HOST, tcp_port, timeout=5.0, key=key)
            c_note = "skipped (--no-c)" if args.no_c else None
            for rnd in range(args.rounds):  # the modes interleaved round by round, so that drift is shared
                w = warmup if rnd == 0 else 0
                res["in_process"] += timed(lambda p, z: solver.solve(p, initial_guess=z), requests, w)
                res["udp_python"] += timed(lambda p, z: udp.solve(p, initial_guess=z), requests, w)
                res["tcp_python"] += timed(lambda p, z: tcp.solve(p, initial_guess=z), requests, w)
                for name, ping in (("udp_python", udp.ping), ("tcp_python", tcp.ping)):
                    for _ in range(w):
                        ping()
                    for _ in range(len(requests)):
                        t0 = time.perf_counter()
                        ping()
                        pings[name].append((time.perf_counter() - t0) * 1e3)
                if c_note is None:
                    got, c_note = c_mode(tmp, udp_port, requests, warmup, key)
                    if got is not None:
                        pings.setdefault("udp_c", []).extend(got[0])
                        res.setdefault("udp_c", []).extend(got[1])
            udp.close()
        finally:
            stop_server(proc)

    rows = []
    for mode, xs in res.items():
        rtt = [x[0] for x in xs]
        solve = [x[1] for x in xs]
        over = [x[0] - x[1] for x in xs]
        rows.append({"mode": mode, "round_trip_ms": stats(rtt), "solve_time_ms": stats(solve),
                     "overhead_ms": stats(over),
                     "out_of_time": sum(1 for x in xs if x[2] == "NotConvergedOutOfTime")})
    ping_rows = {k: stats(v) for k, v in pings.items()}
    git = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                         text=True).stdout.strip()
    meta = {"cpu": cpu_model(), "cores": os.cpu_count(), "date": time.strftime("%Y-%m-%d"), "git": git,
            "requests": len(requests), "rounds": args.rounds, "warmup": warmup, "time_budget_ms": budget,
            "instances": "bench/data/instances.npz, closed_loop, first %d (parameter + shifted warm start)"
                         % len(requests),
            "load_average": os.getloadavg()[0], "c_client": c_note or "ok", "key": bool(key)}
    out = {"meta": meta, "solve": rows, "ping": ping_rows}
    RESULTS.mkdir(parents=True, exist_ok=True)
    stem = "transport_key" if key else "transport"
    (RESULTS / f"{stem}.json").write_text(json.dumps(out, indent=2) + "\n")

    names = {"in_process": "in-process (ctypes)", "udp_python": "UDP, Python client",
             "tcp_python": "TCP JSON, Python client", "udp_c": "UDP, C client"}
    L = ["# Transport overhead over loopback" + (", every request and reply authenticated (--key)" if key else ""),
         "",
         f"CPU: {meta['cpu']}, {meta['cores']} cores; load average {meta['load_average']:.2f}; "
         f"date {meta['date']}; git {git}. {meta['requests']} flagship requests ({meta['instances']}), "
         f"time budget {budget:g} ms as built; {args.rounds} rounds over them, the modes interleaved round "
         f"by round ({args.rounds * len(requests)} samples per mode), {warmup} warm-up requests per mode. "
         f"Command: `python bench/bench_transport.py{' --key' if key else ''}`.", "",
         "Round trip: measured by the client around one request (for in-process: the binding call). "
         "Solve: the solver's own solve time from the reply. Overhead: round trip minus solve time, "
         "per request (encoding, the socket round trip, decoding; for in-process the ctypes call). "
         "The p99 figures include scheduling delays: compare them with the load average above.", "",
         "| mode | round trip median ms | round trip p99 ms | solve median ms | overhead median ms "
         "| overhead p99 ms | out of time |",
         "|---|---|---|---|---|---|---|"]
    for r in rows:
        L.append(f"| {names[r['mode']]} | {r['round_trip_ms']['median']:.3f} | {r['round_trip_ms']['p99']:.3f} "
                 f"| {r['solve_time_ms']['median']:.3f} | {r['overhead_ms']['median']:.3f} "
                 f"| {r['overhead_ms']['p99']:.3f} | {r['out_of_time']} |")
    L += ["", "Empty ping (no solve):", "", "| client | median ms | p99 ms |", "|---|---|---|"]
    for k, s in ping_rows.items():
        L.append(f"| {names[k]} | {s['median']:.3f} | {s['p99']:.3f} |")
    if c_note:
        L += ["", f"C client: {c_note}."]
    md = "\n".join(L) + "\n"
    (RESULTS / f"{stem}.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
