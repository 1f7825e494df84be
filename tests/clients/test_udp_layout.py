"""The UDP byte layout has one home, codegen/abi.py's ``UDP_LAYOUT``, and every codec follows it.

* the server's table, ``MPC_UDP_LAYOUT`` in runtime_c/mpc_protocol.h (which tests/c/test_protocol.c
  holds to docs/PROTOCOL.md), is the home's, entry by entry (name, offset, size);
* each client's table (Go and Rust constants, the C client's macros, the Python client's names)
  has every field of the server's table at the same offset and size, and no other;
* the generated blocks are what ``python -m codegen abi --write`` writes now;
* the protocol's other numbers each client names by hand (magic, version, message types, flags,
  limits, error codes) are the server's (mpc_protocol.h);
* the Python client's codec writes and reads the bytes of docs/PROTOCOL.md's vectors (the C, Go
  and Rust clients' own tests read the same vectors: tests/clients/test_clients.py,
  test_client_rust.py);
* the client codecs (the functions that frame, encode and decode datagrams) hold no integer
  literal but 0 and 1: no offset or fixed size is written as a number, so none can drift from
  the table. Each scan is shown to fail on a literal put back into the real source.
"""
from __future__ import annotations

import ast
import re
from typing import Dict, List, Tuple

import pytest

from codegen import abi, abi_c, client
from codegen.client import UdpClient, udp_sign, udp_verify
from support import ROOT
from support.flagship_server import KEY, doc_vectors

Table = Dict[str, Tuple[int, int]]


def _server_table() -> Table:
    text = (ROOT / "runtime_c/mpc_protocol.h").read_text()
    body = text[text.index("#define MPC_UDP_LAYOUT(X)"):]
    body = body[:body.index("\n\n")]
    rows = re.findall(r'X\((\w+), "[\d.]+", "\w+", (\d+), (\d+)\)', body)
    assert len(rows) == body.count("\n    X(")  # every row read
    return {n: (int(o), int(s)) for n, o, s in rows}


def test_the_server_table_is_the_home():
    home = {f.name: (f.offset, f.size) for f in abi.UDP_LAYOUT}
    assert list(_server_table().items()) == list(home.items())
    assert len(home) == len(abi.UDP_LAYOUT) == 47  # no name twice


def _pairs(text: str, at: str, size: str, value: str) -> Table:
    """name -> (offset, size) from the definitions ``<at>NAME <value>`` and ``<size>NAME <value>``."""
    offs = dict(re.findall(rf"{at}(\w+){value}", text))
    sizes = dict(re.findall(rf"{size}(\w+){value}", text))
    sizes.pop("VALUE", None)  # an array value's size, not a field
    assert offs.keys() == sizes.keys(), set(offs) ^ set(sizes)
    return {n: (int(offs[n]), int(sizes[n])) for n in offs}


def _go_table() -> Table:
    text = (ROOT / "clients/go/protocol.go").read_text()
    rows = re.findall(r"^\tAT_(\w+), SIZE_(\w+) += (\d+), (\d+)", text, re.M)
    assert all(a == b for a, b, _, _ in rows)
    return {a: (int(o), int(s)) for a, _, o, s in rows}


def _rust_table() -> Table:
    return _pairs((ROOT / "clients/rust/src/protocol.rs").read_text(), r"pub const AT_", r"pub const SIZE_",
                  r": usize = (\d+);")


def _c_table() -> Table:
    return _pairs((ROOT / "clients/c/mpc_client.h").read_text(), r"#define MPCC_AT_", r"#define MPCC_SIZE_",
                  r" (\d+)u\b")


def _python_table() -> Table:
    return {n: (getattr(client.AT, n), getattr(client.SIZE, n)) for n in vars(client.AT)}


@pytest.mark.parametrize("read", [_go_table, _rust_table, _c_table, _python_table],
                         ids=["go", "rust", "c", "python"])
def test_client_table_matches_the_server_entry_by_entry(read):
    server, table = _server_table(), read()
    missing = [n for n in server if n not in table]
    assert not missing, f"fields missing in the client: {missing}"
    assert not [n for n in table if n not in server], "fields the server does not know"
    wrong = {n: (table[n], server[n]) for n in server if table[n] != server[n]}
    assert not wrong, f"(client, server) offset and size differ: {wrong}"
    assert abi.UDP_VALUE_SIZE == 8


def test_python_client_reads_the_home_itself():
    assert client.AT is abi.UDP_AT and client.SIZE is abi.UDP_SIZE
    assert client.HEADER == 16 and client.TRAILER == 56 and client.AUTH_BYTE == 12


def test_generated_layout_blocks_are_current():
    for name, (tag, render) in abi_c.GENERATED_LAYOUT.items():
        path = ROOT / name
        text = path.read_text()
        assert abi_c._splice(text, tag, render(), path) == text, f"{name}: run python -m codegen abi --write"


#: the server's protocol constants (runtime_c/mpc_protocol.h) and each client's name for them:
#: Go, Rust (an ErrorCode variant for an error code), the C client, Python (None: not named there)
CONSTANTS = (
    ("MPC_UDP_VERSION", "Version", "VERSION", "MPCC_VERSION", "VERSION"),
    ("MPC_UDP_SOLVE", "TypeSolve", "T_SOLVE", "MPCC_T_SOLVE", "T_SOLVE"),
    ("MPC_UDP_PING", "TypePing", "T_PING", "MPCC_T_PING", "T_PING"),
    ("MPC_UDP_SOLVE_REPLY", "TypeSolveReply", "T_SOLVE_REPLY", "MPCC_T_SOLVE_REPLY", "T_SOLVE_REPLY"),
    ("MPC_UDP_PONG", "TypePong", "T_PONG", "MPCC_T_PONG", "T_PONG"),
    ("MPC_UDP_ERROR", "TypeError", "T_ERROR", "MPCC_T_ERROR", "T_ERROR"),
    ("MPC_UDP_FLAG_INITIAL_GUESS", "FlagInitialGuess", "F_GUESS", "MPCC_F_INITIAL_GUESS", "F_GUESS"),
    ("MPC_UDP_FLAG_MULTIPLIERS", "FlagMultipliers", "F_MULTIPLIERS", "MPCC_F_MULTIPLIERS", "F_MULT"),
    ("MPC_UDP_FLAG_INITIAL_PENALTY", "FlagInitialPenalty", "F_PENALTY", "MPCC_F_INITIAL_PENALTY", "F_PENALTY"),
    ("MPC_UDP_MAX_GROUPS", "MaxGroups", None, "MPCC_MAX_GROUPS", "MAX_GROUPS"),
    ("MPC_UDP_NAME_MAX", "NameMax", None, "MPCC_NAME_MAX", "NAME_MAX"),
    ("MPC_MESSAGE_MAX", "MessageMax", None, "MPCC_MESSAGE_MAX", "MESSAGE_MAX"),
    ("MPC_UDP_MAX_DATAGRAM", "MaxDatagram", "MAX_DATAGRAM", "MPCC_MAX_DATAGRAM", "MAX_DATAGRAM"),
    ("MPC_CODE_INVALID_REQUEST", "CodeInvalidRequest", "InvalidRequest", "MPCC_CODE_INVALID_REQUEST", None),
    ("MPC_CODE_UNSUPPORTED_VERSION", "CodeUnsupportedVersion", "UnsupportedVersion",
     "MPCC_CODE_UNSUPPORTED_VERSION", None),
    ("MPC_CODE_STALE", "CodeStale", None, "MPCC_CODE_STALE", "CODE_STALE"),
    ("MPC_CODE_AUTH", "CodeAuth", None, "MPCC_CODE_AUTH", "CODE_AUTH"),
    ("MPC_CODE_EPOCH", "CodeEpoch", "CODE_EPOCH", "MPCC_CODE_EPOCH", "CODE_EPOCH"),
    ("MPC_CODE_INITIAL_GUESS", "CodeInitialGuess", "InitialGuessDimensions", "MPCC_CODE_INITIAL_GUESS", None),
    ("MPC_CODE_MULTIPLIERS", "CodeMultipliers", "MultiplierDimensions", "MPCC_CODE_MULTIPLIERS", None),
    ("MPC_CODE_NOT_FINITE", "CodeNotFinite", "NonFiniteValue", "MPCC_CODE_NOT_FINITE", None),
    ("MPC_CODE_SOLVE_FAILED", "CodeSolveFailed", "SolverFailed", "MPCC_CODE_SOLVE_FAILED", None),
    ("MPC_CODE_PARAMETERS", "CodeParameters", "ParameterCount", "MPCC_CODE_PARAMETERS", None),
    ("MPC_CODE_PARAMETER_RANGE", None, "ParameterRange", "MPCC_CODE_PARAMETER_RANGE", None),
)
_INT = r"(0[xX][0-9a-fA-F]+|\d+)"


def _source(*globs: str) -> str:
    return "\n".join(p.read_text() for g in globs for p in sorted(ROOT.glob(g)) if not p.name.endswith("_test.go"))


def _value(pattern: str, text: str, name: str) -> int:
    found = {int(v, 0) for v in re.findall(pattern, text, re.M)}
    assert len(found) == 1, f"{name}: {sorted(found) or 'not defined'}"
    return found.pop()


def test_protocol_constants_are_the_servers():
    server = (ROOT / "runtime_c/mpc_protocol.h").read_text()
    go, rust, c = _source("clients/go/*.go"), _source("clients/rust/src/*.rs"), _source("clients/c/*.h")
    variants = {v: int(k) for k, v in re.findall(r"(\d+) => ErrorCode::(\w+),", rust)}  # from_u32
    assert variants == {k: int(v) for k, v in re.findall(r"ErrorCode::(\w+) => (\d+),", rust)}  # code
    checked = 0
    for macro, go_name, rust_name, c_name, py_name in CONSTANTS:
        want = _value(rf"^#define {macro} {_INT}\b", server, macro)
        got = {"go": go_name and _value(rf"^\s*{go_name}\s*=\s*{_INT}\b", go, go_name),
               "rust": rust_name and (variants[rust_name] if rust_name in variants else
                                      _value(rf"pub const {rust_name}: \w+ = {_INT}", rust, rust_name)),
               "c": c_name and _value(rf"^#define {c_name} \(?{_INT}u?\b", c, c_name),
               "python": py_name and getattr(client, py_name)}
        wrong = {k: v for k, v in got.items() if v is not None and v != want}
        assert not wrong, f"{macro} = {want}, the clients' {wrong}"
        checked += sum(v is not None for v in got.values())
    assert checked == 82
    magic = bytes(_value(rf"^#define MPC_UDP_MAGIC{i} {_INT}\b", server, "magic") for i in range(4))
    assert magic == b"MPC1" == client.MAGIC
    assert re.search(r"var Magic = \[4\]byte\{'M', 'P', 'C', '1'\}", go)
    assert 'pub const MAGIC: [u8; 4] = *b"MPC1";' in rust and '#define MPCC_MAGIC "MPC1"' in c


def test_python_codec_against_the_doc_vectors():
    v = doc_vectors()
    assert UdpClient.header(client.T_PING, 0, 42) == v["ping"]
    assert UdpClient.decode_pong(v["pong"]) == {"name": "fake", "np": 3, "nz": 4, "ny": 1, "nu": 2}
    udp = UdpClient.__new__(UdpClient)
    udp.max_age_ms = 0
    assert udp.encode_solve([1.0, -2.0, 0.5], initial_guess=[0.0] * 4, initial_penalty=100.0,
                            request_id=7) == v["solve-request"]
    assert udp.encode_solve([1.0, 2.0], request_id=9) == v["solve-request-wrong-count"]
    r = UdpClient.decode_reply(v["solve-reply"], groups=["box"])
    assert (r.exit_status, r.num_outer_iterations, r.num_inner_iterations, r._nu) == ("Converged", 1, 3, 2)
    assert (r.last_problem_norm_fpr, r.delta_y_norm_over_c, r.f2_norm, r.cost, r.penalty, r.solve_time_ms) == \
        (1e-6, 0.0, 0.0, 6.25, 100.0, 0.25)
    assert list(r.solution) == [1.0, -2.0, 0.5, -1.0] and list(r.lagrange_multipliers) == [0.5]
    assert (r.max_violation, r.stationarity, r.complementarity, r.group_violations, r.constraints_met) == \
        (0.0, 0.0625, 0.125, {"box": 0.0}, True)
    assert client._error_text(v["error-reply"]) == (3003, "wrong number of parameters: provided 2, expected 3")
    signed = udp_sign(KEY, v["ping"], 0x0102030405060708, 0x1122334455667788, 1)
    assert signed == v["auth-ping"]
    assert udp_verify(KEY, v["auth-pong"]) == (0x0102030405060708, 0x1122334455667788, 1, v["pong"])
    assert udp_verify(KEY, v["auth-pong"][:-1] + b"\x00") is None


# ------------------------------------------------------------------------------------- literals
#: each codec file: ("only", the functions that frame, encode or decode datagrams) or ("all but",
#: the functions that do not: JSON, SHA-256, keys, checks of values)
CODECS = {
    "clients/go/protocol.go": ("all but", ("StatusName", "StatusCode", "Error", "finite", "malformed", "U0")),
    "clients/go/udp.go": ("all but", ()),
    "clients/go/auth.go": ("only", ("SignDatagram", "VerifyDatagram")),
    "clients/rust/src/protocol.rs": ("all but", ("from_code", "from_name", "code", "new", "initial_guess",
                                                 "initial_lagrange_multipliers", "initial_penalty", "u0", "count",
                                                 "finite", "all_finite", "parse_json_reply", "json_array",
                                                 "encode_run", "field", "f64_field", "u32_field", "f64_list",
                                                 "check_json_error", "decode_run_reply")),
    "clients/rust/src/udp.rs": ("only", ("exchange_once", "ping", "solve")),
    "clients/rust/src/auth.rs": ("only", ("sign_datagram", "verify_datagram")),
    "clients/c/mpc_client.h": ("only", ("mpcc_sign_datagram", "mpcc_verify_datagram", "mpcc_encode_header",
                                        "mpcc_encode_ping", "mpcc_encode_solve", "mpcc_check_header",
                                        "mpcc_decode_error", "mpcc_decode_solve_reply", "mpcc_decode_pong",
                                        "mpcc_udp_exchange", "mpcc_udp_exchange_signed_", "mpcc_udp_solve",
                                        "mpcc_udp_ping")),
    "codegen/client.py": ("only", ("_get", "_error_text", "udp_sign", "udp_verify",
                                   "UdpClient.header", "UdpClient._message", "UdpClient._exchange",
                                   "UdpClient._check_error", "UdpClient.decode_pong",
                                   "UdpClient.encode_solve", "UdpClient.decode_reply")),
}
ALLOWED = {0, 1}
_STRIP = re.compile(r'//[^\n]*|/\*.*?\*/|`[^`]*`|r#*"(?:.|\n)*?"#*|b?"(?:\\.|[^"\\\n])*"|'
                    r"b?'(?:\\.|[^'\\\n])'", re.S)
_NUMBER = re.compile(r"(?<![\w.])(0[xX][0-9a-fA-F_]+|\d[\d_]*)(?:[uUlL]+|[ui](?:8|16|32|64|128|size))?(?![\w.])")
_FUNC = {"go": r"^func (?:\([^)]*\) )?(\w+)\(", "rust": r"^\s*(?:pub(?:\([\w:]+\))? )?fn (\w+)\b",
         "c": r"^MPCC_API [^(]*?\b(\w+)\("}


def _blank(m: re.Match) -> str:
    return re.sub(r"[^\n]", " ", m.group(0))


def _functions(text: str, lang: str) -> List[Tuple[str, int, str]]:
    """(name, line of its brace, body without comments and strings) of each function, generated blocks
    left out."""
    text = re.sub(r"/\* BEGIN generated.*?/\* END generated[^\n]*", _blank, text, flags=re.S)
    code = _STRIP.sub(_blank, text)
    out = []
    for m in re.finditer(_FUNC[lang], code, re.M):
        i = code.index("{", m.end())
        if ";" in re.sub(r"\[[^\]]*\]", "", code[m.end():i]):
            continue  # a C declaration (a semicolon outside an array type)
        depth, j = 0, i
        while True:
            depth += {"{": 1, "}": -1}.get(code[j], 0)
            j += 1
            if depth == 0:
                break
        out.append((m.group(1), code.count("\n", 0, i) + 1, code[i:j]))  # the body, from its brace
    return out


def _python_functions(text: str) -> List[Tuple[str, int, ast.AST]]:
    tree = ast.parse(text)
    out = [(n.name, n.lineno, n) for n in tree.body if isinstance(n, ast.FunctionDef)]
    for c in (n for n in tree.body if isinstance(n, ast.ClassDef)):
        out += [(f"{c.name}.{f.name}", f.lineno, f) for f in c.body if isinstance(f, ast.FunctionDef)]
    return out


def literals(name: str, text: str) -> List[str]:
    """``file:line function literal`` for each integer literal other than 0 and 1 in the codec's
    functions (the scan of CODECS[name])."""
    mode, names = CODECS[name]
    hits = []
    if name.endswith(".py"):
        funcs = _python_functions(text)
        for fn, _, node in funcs:
            if (fn in names) != (mode == "only"):
                continue
            for c in ast.walk(node):
                if isinstance(c, ast.Constant) and type(c.value) is int and c.value not in ALLOWED:
                    hits.append(f"{name}:{c.lineno} {fn} {c.value}")
        found = {fn for fn, _, _ in funcs}
    else:
        lang = "go" if name.endswith(".go") else "rust" if name.endswith(".rs") else "c"
        funcs = _functions(text, lang)
        for fn, line, body in funcs:
            if (fn in names) != (mode == "only"):
                continue
            for m in _NUMBER.finditer(body):
                if int(m.group(1).replace("_", ""), 0) not in ALLOWED:
                    hits.append(f"{name}:{line + body.count(chr(10), 0, m.start())} {fn} {m.group(0)}")
        found = {fn for fn, _, _ in funcs}
    assert not set(names) - found, f"{name}: no function {sorted(set(names) - found)} (renamed? update CODECS)"
    return hits


@pytest.mark.parametrize("name", sorted(CODECS))
def test_codec_writes_no_offset_as_a_number(name):
    assert literals(name, (ROOT / name).read_text()) == []


#: a named offset of each codec and the literal it stands for, put back to show the scan fails
_PUT_BACK = {
    "clients/go/protocol.go": ("b[AT_REP_STATUS:]", "b[16:]"),
    "clients/go/udp.go": ("r[AT_AUTH]", "r[12]"),
    "clients/go/auth.go": ("n+AT_AUTH_EPOCH", "n+8"),
    "clients/rust/src/protocol.rs": ("f64_at(b, AT_REP_TIME)", "f64_at(b, 80)"),
    "clients/rust/src/udp.rs": ("buf[AT_AUTH]", "buf[12]"),
    "clients/rust/src/auth.rs": ("u(AT_AUTH_COUNTER)", "u(16)"),
    "clients/c/mpc_client.h": ("b + MPCC_AT_REP_NU", "b + 36"),
    "codegen/client.py": ('_get("<I", r, t + AT.TR_FLAGS)', '_get("<I", r, t + 4)'),
}


@pytest.mark.parametrize("name", sorted(CODECS))
def test_the_scan_finds_a_literal_put_back(name):
    named, literal = _PUT_BACK[name]
    text = (ROOT / name).read_text()
    assert named in text
    hits = literals(name, text.replace(named, literal, 1))
    assert len(hits) == 1 and hits[0].endswith(" " + re.findall(r"\b\d+\b", literal)[-1]), hits
    # a literal in a comment or a string is not code
    assert literals(name, text.replace(named, named, 1) + ("\n# b[16:]\n" if name.endswith(".py") else
                                                          "\n// b[16:] \"f(80)\"\n")) == []
