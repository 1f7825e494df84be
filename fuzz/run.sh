#!/usr/bin/env bash
# Build and run the libFuzzer harnesses of the networking runtime, and of the real generated
# flagship through the protocols (fuzz_flagship, needs FLAGSHIP_DIR: a generated uav_nav folder,
# default generated/uav_nav; skipped with a note when there is none).
#   fuzz/run.sh [SECONDS]     run each harness for SECONDS (default 60)
# Needs clang with the libFuzzer runtime (Debian: apt-get install clang libclang-rt-14-dev).
# Exit code: 0 when no harness found a crash, 1 on a finding, 77 when clang cannot fuzz here.
set -euo pipefail
SECONDS_EACH="${1:-60}"
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/.." && pwd)"
OUT="${FUZZ_OUT:-$ROOT/build/fuzz}"
CLANG="${CLANG:-}"
if [ -z "$CLANG" ]; then
    for c in clang clang-19 clang-18 clang-17 clang-16 clang-15 clang-14; do
        if command -v "$c" >/dev/null 2>&1; then CLANG="$c"; break; fi
    done
fi
if [ -z "$CLANG" ]; then
    echo "fuzz/run.sh: clang not found (apt-get install clang libclang-rt-14-dev)" >&2
    exit 77
fi
mkdir -p "$OUT"
RT="$ROOT/runtime_c"
TC="$ROOT/tests/c"
FLAGS=(-std=c99 -g -O1 -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=undefined
       -Wall -Wextra -Werror -I"$RT" -I"$TC")
COMMON=("$RT/json.c" "$RT/mpc_protocol.c" "$RT/mpc_session.c" "$RT/mpc_auth.c" "$RT/mpc_status.c"
        "$TC/fake_solver.c")
HARNESSES=(fuzz_json_request fuzz_datagram)
FLAGSHIP_DIR="${FLAGSHIP_DIR:-$ROOT/generated/uav_nav}"
if [ -f "$FLAGSHIP_DIR/uav_nav_solver.h" ] && [ -f "$FLAGSHIP_DIR/manifest.json" ]; then
    # the generated solver's own runtime sources (its Makefile's RUNTIME_SRC), then the server's codec and sessions
    read -r -a CORE < <(sed -n 's/^RUNTIME_SRC = //p' "$FLAGSHIP_DIR/Makefile")
    CORE=("${CORE[@]/#/$FLAGSHIP_DIR/}")
    read -r UMIN UMAX < <(python3 -c 'import json,sys; m=json.load(open(sys.argv[1])); print("{%s}" % ",".join(map(repr, m["u_min"])), "{%s}" % ",".join(map(repr, m["u_max"])))' "$FLAGSHIP_DIR/manifest.json")
    if ! "$CLANG" -std=c99 -g -O1 -fsanitize=fuzzer,address,undefined \
            -fno-sanitize-recover=undefined -Wall -Wextra -Werror -Wno-unused-parameter \
            -I"$FLAGSHIP_DIR" -I"$FLAGSHIP_DIR/runtime" "-DFUZZ_U_MIN=$UMIN" "-DFUZZ_U_MAX=$UMAX" \
            "$HERE/fuzz_flagship.c" "$FLAGSHIP_DIR/uav_nav_solver.c" "$FLAGSHIP_DIR"/uav_nav_*kernels.c \
            "${CORE[@]}" "$FLAGSHIP_DIR/runtime/json.c" "$FLAGSHIP_DIR/runtime/mpc_protocol.c" \
            "$FLAGSHIP_DIR/runtime/mpc_session.c" "$FLAGSHIP_DIR/runtime/mpc_auth.c" \
            -lm -o "$OUT/fuzz_flagship" 2>"$OUT/fuzz_flagship.build.log"; then
        cat "$OUT/fuzz_flagship.build.log" >&2
        exit 1
    fi
    HARNESSES+=(fuzz_flagship)
    mkdir -p "$OUT/corpus_flagship"
    python3 - "$OUT/corpus_flagship" "$FLAGSHIP_DIR/manifest.json" <<'PY'
import json, struct, sys
d, m = sys.argv[1], json.load(open(sys.argv[2]))
p = m["instances"][0] if m.get("instances") else [0.0] * m["np"]
nz = m["nz"]
def solve(rid, p, z0=None):
    flags = 1 if z0 is not None else 0
    z0 = list(z0 or [])
    vals = list(p) + z0
    return (b"MPC1" + struct.pack("<BBHII", 1, 1, flags, rid, 0)
            + struct.pack("<IIIId", len(p), len(z0), 0, 0, 0.0) + struct.pack("<%dd" % len(vals), *vals))
open(d + "/udp_solve", "wb").write(b"\x00" + solve(1, p))
open(d + "/udp_solve_guess_reset", "wb").write(b"\x02" + solve(2, p, [9.81, 0.0, 0.0] * (nz // 3)))
open(d + "/udp_ping", "wb").write(b"\x00" + b"MPC1" + struct.pack("<BBHII", 1, 2, 0, 3, 0))
open(d + "/json_run", "wb").write(b"\x01" + json.dumps({"Run": {"parameter": p}}).encode())
open(d + "/json_run_guess", "wb").write(b"\x03" + json.dumps({"Run": {"parameter": p, "initial_guess": [9.81, 0.0, 0.0] * (nz // 3), "initial_penalty": 10.0}}).encode())
PY
else
    echo "fuzz/run.sh: no generated flagship in $FLAGSHIP_DIR (make build): fuzz_flagship skipped" >&2
fi
for h in fuzz_json_request fuzz_datagram; do
    if ! "$CLANG" "${FLAGS[@]}" "$HERE/$h.c" "${COMMON[@]}" -lm -o "$OUT/$h" 2>"$OUT/$h.build.log"; then
        if grep -q -i -e "libclang_rt.fuzzer" -e "cannot find" "$OUT/$h.build.log"; then
            echo "fuzz/run.sh: $CLANG cannot link libFuzzer (install libclang-rt-*-dev)" >&2
            cat "$OUT/$h.build.log" >&2
            exit 77
        fi
        cat "$OUT/$h.build.log" >&2
        exit 1
    fi
done
# Seed corpora: valid requests of both protocols, so the fuzzer starts deep.
mkdir -p "$OUT/corpus_json" "$OUT/corpus_datagram"
printf '%s' '{"Ping": 1}' > "$OUT/corpus_json/ping"
printf '%s' '{"Kill": 1}' > "$OUT/corpus_json/kill"
printf '%s' '{"Run": {"parameter": [1, 2, 3]}}' > "$OUT/corpus_json/run"
printf '%s' '{"Run": {"parameter": [1.5e3, -2, 0.25], "initial_guess": [0, 0, 0, 0], "initial_lagrange_multipliers": [1], "initial_penalty": 10}}' > "$OUT/corpus_json/run_full"
printf '%s' '{"Run": {"parameter": [777, 0, 0], "initial_guess": null}}' > "$OUT/corpus_json/run_nan"
printf '%s' '["\u00e9\ud83d\ude00", {"a": [true, false, null, -0.0e+1]}]' > "$OUT/corpus_json/misc"
printf 'MPC1\x01\x02\x00\x00\x2a\x00\x00\x00\x00\x00\x00\x00' > "$OUT/corpus_datagram/ping"
python3 - "$OUT/corpus_datagram" <<'PY'
import struct, sys
d = sys.argv[1]
def solve(rid, p, z0=None, y0=None, q0=None):
    flags = (1 if z0 is not None else 0) | (2 if y0 is not None else 0) | (4 if q0 is not None else 0)
    z0, y0 = list(z0 or []), list(y0 or [])
    vals = list(p) + z0 + y0
    return (b"MPC1" + struct.pack("<BBHII", 1, 1, flags, rid, 0)
            + struct.pack("<IIIId", len(p), len(z0), len(y0), 0, q0 or 0.0)
            + struct.pack("<%dd" % len(vals), *vals))
open(d + "/solve", "wb").write(solve(7, [1, -2, 0.5]))
open(d + "/solve_full", "wb").write(solve(8, [1, -2, 0.5], [0, 0, 0, 0], [1], 100.0))
open(d + "/solve_fail", "wb").write(solve(9, [999, 0, 0]))
PY
status=0
for h in "${HARNESSES[@]}"; do
    corpus="$OUT/corpus_${h#fuzz_}"
    [ "$h" = fuzz_json_request ] && corpus="$OUT/corpus_json"
    echo "== $h for ${SECONDS_EACH}s"
    if ! (cd "$OUT" && ASAN_OPTIONS=detect_leaks=1 "./$h" -max_total_time="$SECONDS_EACH" \
            -max_len=$([ "$h" = fuzz_flagship ] && echo 8192 || echo 4096) -timeout=10 -rss_limit_mb=1024 -print_final_stats=1 \
            "$corpus" >"$OUT/$h.log" 2>&1); then
        echo "== $h FOUND A PROBLEM, see $OUT/$h.log" >&2
        tail -40 "$OUT/$h.log" >&2
        status=1
    else
        grep -E "stat::number_of_executed_units|Done" "$OUT/$h.log" | head -3 || true
    fi
done
exit $status
