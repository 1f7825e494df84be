"""What the Python clients' checks of a reply cost (prints figures; not a test).

    python bench/bench_client_checks.py [--repeat 2000]

A flagship-sized reply (nz 120, ny 600, 7 groups) is decoded as the UDP client decodes a
datagram (``UdpClient.decode_reply``: lengths, types and every real checked finite) and as the
TCP client reads a JSON reply (strict JSON, every field typed and finite, the solver's
dimensions), without a network, so the figures are the clients' own work per reply. The
median of several timing passes is printed, in microseconds.
"""
from __future__ import annotations

import argparse
import json
import statistics
import struct
import sys
import timeit
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from codegen.client import TcpClient, UdpClient  # noqa: E402

NZ, NY, NG, NU = 120, 600, 7, 3


def udp_reply() -> bytes:
    head = b"MPC1" + struct.pack("<BBHII", 1, 0x81, 0, 5, 0)
    fixed = struct.pack("<6I6d", 0, 3, 60, NZ, NY, NU, 1e-6, 0.0, 0.0, 1.5, 10.0, 1.0)
    vals = [0.123456789012345678 * (i + 1) for i in range(NZ + NY)]
    return head + fixed + struct.pack(f"<{NZ + NY}d", *vals) + \
        struct.pack("<IIddd", NG, 1, 0.0, 1e-7, 2e-7) + struct.pack(f"<{NG}d", *([0.0] * NG))


def tcp_reply() -> bytes:
    vals = [0.123456789012345678 * (i + 1) for i in range(NZ + NY)]
    d = {"exit_status": "Converged", "num_outer_iterations": 3, "num_inner_iterations": 60,
         "last_problem_norm_fpr": 1e-6, "delta_y_norm_over_c": 0.0, "f2_norm": 0.0, "solve_time_ms": 1.0,
         "penalty": 10.0, "solution": vals[:NZ], "lagrange_multipliers": vals[NZ:], "cost": 1.5,
         "max_violation": 0.0, "group_violations": {f"g{i}": 0.0 for i in range(NG)}, "constraints_met": True,
         "stationarity": 1e-7, "complementarity": 2e-7}
    return json.dumps(d, separators=(",", ":")).encode()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2000, help="calls per timing pass")
    args = ap.parse_args()
    r = udp_reply()
    raw = tcp_reply()
    manifest = {"name": "uav_nav", "np": 77, "nz": NZ, "ny": NY, "nu": NU, "groups": [f"g{i}" for i in range(NG)],
                "parameters": []}
    tcp = TcpClient("127.0.0.1", 1, manifest=manifest)
    tcp._transfer = lambda data: raw  # the reply as if it came from the server
    p = [0.5] * 77

    def median_us(fn, n):
        return statistics.median(t / n * 1e6 for t in timeit.repeat(fn, number=n, repeat=7))
    n = args.repeat
    print(f"UDP  UdpClient.decode_reply, flagship-sized datagram ({len(r)} bytes): "
          f"{median_us(lambda: UdpClient.decode_reply(r), n):.1f} us")
    print(f"JSON json.loads alone, flagship-sized reply ({len(raw)} bytes): "
          f"{median_us(lambda: json.loads(raw), max(1, n // 10)):.1f} us")
    print(f"TCP  TcpClient.solve without the network (request built, reply read and checked): "
          f"{median_us(lambda: tcp.solve(p), max(1, n // 10)):.1f} us")


if __name__ == "__main__":
    main()
