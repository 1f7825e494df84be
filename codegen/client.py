"""Clients of a generated solver's server (docs/PROTOCOL.md): TCP JSON and UDP binary.

    from codegen.client import UdpClient, TcpClient
    c = UdpClient("127.0.0.1", 8334, manifest="generated/uav_nav/manifest.json")
    r = c.solve(x0=[...], xref=[...], circles=[(3, 0.1, 0.7)])
    r.solution[:3]          # u_0

Both return :class:`codegen.SolverResult` with OpEn's field names; server
errors raise :class:`ServerError` with the server's code and message;
timeouts raise :class:`ServerTimeout`.

Against a server started with ``--key FILE``, give both clients the same
32-byte secret: ``UdpClient(..., key=secret)``, ``TcpClient(..., key=secret)``.
Every request then carries the client's id, the server's epoch, a counter and
an HMAC-SHA256 tag, and every reply is checked against the key before it is
believed (docs/PROTOCOL.md, section 6).
"""
from __future__ import annotations

import hashlib
import hmac
import itertools
import json
import math
import os
import re
import socket
import struct
import threading
import time
from pathlib import Path
from typing import Any, Dict, Optional, Sequence, Union

import numpy as np

from .binding import STATUS_NAMES, SolverResult, pack_parameters
from .errors import CodegenError

MAGIC = b"MPC1"
VERSION = 1
T_SOLVE, T_PING, T_SOLVE_REPLY, T_PONG, T_ERROR = 0x01, 0x02, 0x81, 0x82, 0x8F
F_GUESS, F_MULT, F_PENALTY = 0x1, 0x2, 0x4
AUTH_BYTE = 12          #: header byte that is 1 when an authentication trailer follows
TRAILER = 56            #: u64 client id, u64 epoch, u64 counter, 32-byte HMAC-SHA256 tag
KEY_SIZE = 32           #: bytes of a key
KEY_MIN_DISTINCT = 8    #: a key with fewer different byte values is refused as weak
COUNTER_MAX = 2 ** 53   #: counters run from 1 to 2^53
CODE_STALE = 1002       #: the request waited longer than its bound and was not solved
CODE_AUTH = 1003        #: missing, wrong or replayed authentication
CODE_EPOCH = 1004       #: signed for another server epoch: sign again for the reply's epoch
_REPLY_TAG = re.compile(rb',"client":"([0-9a-f]{16})","epoch":"([0-9a-f]{16})",'
                        rb'"counter":([0-9]+),"tag":"([0-9a-f]{64})"}$')


class ServerError(CodegenError):
    """The server answered with an error reply."""

    def __init__(self, code: int, message: str):
        super().__init__(f"server error {code}: {message}")
        self.code = code  #: the protocol's error code (1000, 1600, 1700, 1800, 2000, 3003, ...)
        self.message = message  #: the server's message


class ServerTimeout(CodegenError):
    """No reply within the timeout."""


class AuthenticationError(CodegenError):
    """A reply that should carry a valid tag did not."""


def weak_key(key: bytes) -> bool:
    """True for a trivially weak key: fewer than 8 different byte values (all zeros, ...), or
    its second half equal to its first (a short pattern repeated)."""
    half = len(key) // 2
    return len(set(key)) < KEY_MIN_DISTINCT or key[:half] == key[half:]


def read_key_file(path: Union[str, Path]) -> bytes:
    """The 32-byte key held as 64 hex digits in ``path`` (the server's ``--key`` file).

    As the server, refuses a file writable by its group or others and a weak key."""
    path = Path(path)
    try:
        mode = path.stat().st_mode
        raw = path.read_bytes()[:4097]
    except OSError as e:
        raise CodegenError(f"cannot read key file {path}: {e.strerror}") from None
    if mode & 0o022:
        raise CodegenError(f"key file {path} is writable by {'others' if mode & 0o002 else 'its group'} "
                           f"(mode {mode & 0o777:03o}): make it the owner's only (chmod 600)")
    text = raw.decode("ascii", "replace").strip(" \t\n\r\v\f")
    if len(raw) > 4096 or len(text) != 2 * KEY_SIZE or \
            any(c not in "0123456789abcdefABCDEF" for c in text):
        raise CodegenError(f"key file {path}: expected 64 hex digits (a 32-byte key), "
                           f"found {len(text)} characters")
    key = bytes.fromhex(text)
    if weak_key(key):
        raise CodegenError(f"key file {path} holds a weak key (fewer than {KEY_MIN_DISTINCT} "
                           f"different byte values, such as all zeros, or one half repeated): make one "
                           f"from random bytes")
    return key


def _check_key(key: Any) -> Optional[bytes]:
    if key is None:
        return None
    if not isinstance(key, (bytes, bytearray, memoryview)):
        raise CodegenError(f"key must be {KEY_SIZE} bytes (use read_key_file for a key file), "
                           f"got {type(key).__name__}")
    key = bytes(key)
    if len(key) != KEY_SIZE:
        raise CodegenError(f"key must be {KEY_SIZE} bytes, got {len(key)}")
    return key


class _Auth:
    """A keyed client's identity: its random client id, the server epoch it learnt from the
    last signed reply (0 before the first), and its counters 1, 2, 3, ... (consecutive, so that
    the server's window of 64 takes requests of several threads that overtake each other)."""

    def __init__(self, key: bytes) -> None:
        self.key = key
        self.client = 0
        while self.client == 0:
            self.client = int.from_bytes(os.urandom(8), "little")
        self.epoch = 0
        self._last = 0
        self._lock = threading.Lock()

    def next(self) -> int:
        """A fresh counter."""
        with self._lock:
            self._last += 1
            return self._last


def udp_sign(key: bytes, datagram: bytes, client: int, epoch: int, counter: int) -> bytes:
    """``datagram`` with its authentication trailer (header byte 12 set; client id, epoch,
    counter, tag)."""
    msg = datagram[:AUTH_BYTE] + b"\x01" + datagram[AUTH_BYTE + 1:] + \
        struct.pack("<QQQ", client, epoch, counter)
    return msg + hmac.new(key, msg, hashlib.sha256).digest()


def udp_verify(key: bytes, datagram: bytes) -> Optional[tuple]:
    """(client, epoch, counter, datagram without its trailer and byte 12 cleared) if the tag
    is right, else None."""
    if len(datagram) < 16 + TRAILER or datagram[AUTH_BYTE] != 1:
        return None
    body, tag = datagram[:-32], datagram[-32:]
    if not hmac.compare_digest(hmac.new(key, body, hashlib.sha256).digest(), tag):
        return None
    client, epoch, counter = struct.unpack_from("<QQQ", body, len(body) - 24)
    plain = body[:-24]
    return client, epoch, counter, plain[:AUTH_BYTE] + b"\x00" + plain[AUTH_BYTE + 1:]


def json_sign(key: bytes, obj: Any, client: int, epoch: int, counter: int) -> bytes:
    """The JSON request ``obj`` with ``"client"``, ``"epoch"``, ``"counter"`` and, last,
    ``"tag"`` (the tag over the document with the tag's 64 digits as zeros)."""
    text = json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()
    if not text.endswith(b"}"):
        raise CodegenError("only a JSON object can carry a tag")
    head = text[:-1] + b',"client":"%016x","epoch":"%016x","counter":%d,"tag":"' % (
        client, epoch, counter)
    doc = head + b"0" * 64 + b'"}'
    tag = hmac.new(key, doc, hashlib.sha256).hexdigest().encode()
    return head + tag + b'"}'


def json_verify(key: bytes, raw: bytes) -> Optional[tuple]:
    """(client, epoch, counter) of a JSON reply whose tag is right, else None."""
    m = _REPLY_TAG.search(raw)
    if not m:
        return None
    doc = raw[:m.start(4)] + b"0" * 64 + raw[m.end(4):]
    if not hmac.compare_digest(hmac.new(key, doc, hashlib.sha256).hexdigest().encode(), m.group(4)):
        return None
    return int(m.group(1), 16), int(m.group(2), 16), int(m.group(3))


class _Named:
    """Named-parameter packing from a manifest (shared by both clients)."""

    manifest: Optional[Dict[str, Any]]

    def _load_manifest(self, manifest: Union[None, str, Path, Dict[str, Any]]) -> None:
        if manifest is None or isinstance(manifest, dict):
            self.manifest = manifest
        else:
            self.manifest = json.loads(Path(manifest).read_text())

    def parameter_vector(self, **blocks: Any) -> np.ndarray:
        """Build p from named blocks using the manifest (obstacle blocks padded)."""
        if self.manifest is None:
            raise CodegenError("named parameters need the solver's manifest (manifest=...)")
        return pack_parameters(self.manifest, blocks)

    def _params(self, p, blocks) -> np.ndarray:
        if p is None:
            if not blocks:
                raise CodegenError("solve: give the parameter vector p or named blocks")
            return self.parameter_vector(**blocks)
        if blocks:
            raise CodegenError("solve: give either p or named blocks, not both")
        return np.asarray(p, dtype=float).reshape(-1)


class UdpClient(_Named):
    """Client of the compact binary UDP protocol (one datagram per request and reply)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8334, timeout: float = 1.0,
                 manifest: Union[None, str, Path, Dict[str, Any]] = None, retries: int = 0,
                 key: Optional[bytes] = None, max_age_ms: int = 0,
                 source: Optional[str] = None):
        """Client of the server at host:port.

        key: the server's 32-byte secret (requests signed, replies verified). max_age_ms: the
        longest a request may wait in the server before its solve (0: the server's bound).
        source: local address to send from (e.g. another loopback address).
        """
        if not isinstance(max_age_ms, int) or isinstance(max_age_ms, bool) or \
                not 0 <= max_age_ms <= 0xFFFFFFFF:
            raise CodegenError(f"max_age_ms must be an integer from 0 to 2^32-1, got {max_age_ms!r}")
        self.addr = (host, port)
        self.timeout = timeout
        self.retries = retries
        self.key = _check_key(key)
        self.max_age_ms = max_age_ms
        self._auth = _Auth(self.key) if self.key is not None else None
        self.sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET,
                                  socket.SOCK_DGRAM)
        if source is not None:
            self.sock.bind((source, 0))
        self.sock.settimeout(timeout)
        self._ids = itertools.count(1)
        self._load_manifest(manifest)

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()

    def __enter__(self) -> "UdpClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @staticmethod
    def header(kind: int, flags: int, request_id: int) -> bytes:
        """The 16-byte common header."""
        return MAGIC + struct.pack("<BBHII", VERSION, kind, flags, request_id, 0)

    def _exchange(self, msg: bytes, rid: int) -> bytes:
        attempt = resigned = 0
        while attempt <= self.retries:
            attempt += 1
            counter = 0
            out = msg
            auth = self._auth
            if auth is not None:
                counter = auth.next()
                out = udp_sign(auth.key, msg, auth.client, auth.epoch, counter)
            self.sock.sendto(out, self.addr)
            try:
                while True:
                    r = self.sock.recv(65536)
                    if not (len(r) >= 16 and r[:4] == MAGIC and struct.unpack_from("<I", r, 8)[0] in (rid, 0)):
                        continue
                    if auth is None:
                        return r
                    v = udp_verify(auth.key, r)
                    if v is not None and v[0] == auth.client and v[2] == counter:
                        auth.epoch = v[1]
                        plain = v[3]
                        if plain[5] == T_ERROR and len(plain) >= 20 and not resigned and \
                                struct.unpack_from("<I", plain, 16)[0] == CODE_EPOCH:
                            resigned = 1  # a new server epoch: sign again for it, once
                            attempt -= 1
                            break
                        return plain
                    if v is None and r[5] == T_ERROR and len(r) >= 24 and \
                            struct.unpack_from("<I", r, 16)[0] == CODE_AUTH:
                        n = struct.unpack_from("<H", r, 20)[0]
                        raise ServerError(CODE_AUTH, r[24:24 + n].decode("utf-8", "replace") +
                                          " (unauthenticated reply)")
                    # anything else without a valid tag is not from the server: ignore it
            except socket.timeout:
                continue
        raise ServerTimeout(f"no UDP reply from {self.addr[0]}:{self.addr[1]} within {self.timeout} s")

    @staticmethod
    def _check_error(r: bytes) -> None:
        if r[5] == T_ERROR:
            code, n = struct.unpack_from("<IH", r, 16)
            raise ServerError(code, r[24:24 + n].decode("utf-8", "replace"))

    def ping(self) -> Dict[str, Any]:
        """Ping; returns the solver's name and dimensions."""
        rid = next(self._ids)
        r = self._exchange(self.header(T_PING, 0, rid), rid)
        self._check_error(r)
        np_, nz, ny, nu, nlen = struct.unpack_from("<IIIIH", r, 16)
        return {"name": r[36:36 + nlen].decode(), "np": np_, "nz": nz, "ny": ny, "nu": nu}

    def encode_solve(self, p: Sequence[float], initial_guess=None, initial_lagrange_multipliers=None,
                     initial_penalty: Optional[float] = None, request_id: int = 1,
                     max_age_ms: Optional[int] = None) -> bytes:
        """The solve-request datagram without its authentication trailer (for tests and tools)."""
        p = list(map(float, p))
        z0 = [] if initial_guess is None else list(map(float, initial_guess))
        y0 = [] if initial_lagrange_multipliers is None else list(map(float, initial_lagrange_multipliers))
        flags = (F_GUESS if initial_guess is not None else 0) | \
                (F_MULT if initial_lagrange_multipliers is not None else 0) | \
                (F_PENALTY if initial_penalty is not None else 0)
        age = self.max_age_ms if max_age_ms is None else max_age_ms
        body = struct.pack("<IIIId", len(p), len(z0), len(y0), age,
                           float(initial_penalty) if initial_penalty is not None else 0.0)
        vals = p + z0 + y0
        return self.header(T_SOLVE, flags, request_id) + body + struct.pack(f"<{len(vals)}d", *vals)

    @staticmethod
    def decode_reply(r: bytes, groups: Optional[Sequence[str]] = None) -> SolverResult:
        """A solve-reply datagram as a SolverResult (raises ServerError for an error reply).

        ``groups``: the constraint groups' names (the manifest's "groups"), for
        ``group_violations``; without them the groups are named by index.
        """
        UdpClient._check_error(r)
        if r[5] != T_SOLVE_REPLY or len(r) < 88:
            raise CodegenError(f"unexpected reply type 0x{r[5]:02x} ({len(r)} bytes)")
        status, outer, inner, nz, ny, nu = struct.unpack_from("<6I", r, 16)
        fpr, dy, f2, cost, penalty, ms = struct.unpack_from("<6d", r, 40)
        t = 88 + 8 * (nz + ny)
        if len(r) < t + 32:
            raise CodegenError(f"reply of {len(r)} bytes, expected at least {t + 32}")
        ng, flags = struct.unpack_from("<II", r, t)
        max_violation, stationarity, complementarity = struct.unpack_from("<3d", r, t + 8)
        if len(r) != t + 32 + 8 * ng:
            raise CodegenError(f"reply of {len(r)} bytes, expected {t + 32 + 8 * ng}")
        z = np.array(struct.unpack_from(f"<{nz}d", r, 88))
        y = list(struct.unpack_from(f"<{ny}d", r, 88 + 8 * nz))
        gv = struct.unpack_from(f"<{ng}d", r, t + 32)
        names = list(groups) if groups is not None and len(groups) == ng else [str(i) for i in range(ng)]
        res = SolverResult(exit_status=STATUS_NAMES.get(status, str(status)), num_outer_iterations=outer,
                           num_inner_iterations=inner, last_problem_norm_fpr=fpr, delta_y_norm_over_c=dy,
                           f2_norm=f2, solve_time_ms=ms, penalty=penalty, solution=z,
                           lagrange_multipliers=y, cost=cost, psi=math.nan,
                           num_gradient_evaluations=-1, num_cost_evaluations=-1,
                           max_violation=max_violation, group_violations=dict(zip(names, gv)),
                           constraints_met=bool(flags & 1))
        res.stationarity = stationarity  # type: ignore[attr-defined]
        res.complementarity = complementarity  # type: ignore[attr-defined]
        res._nu = nu
        return res

    def solve(self, p: Optional[Sequence[float]] = None, initial_guess=None,
              initial_lagrange_multipliers=None, initial_penalty: Optional[float] = None,
              **blocks: Any) -> SolverResult:
        """Solve; without ``initial_guess`` the server warm-starts from its last solution."""
        pv = self._params(p, blocks)
        rid = next(self._ids) & 0xFFFFFFFF
        msg = self.encode_solve(pv, initial_guess, initial_lagrange_multipliers, initial_penalty, rid)
        man = getattr(self, "manifest", None)
        return self.decode_reply(self._exchange(msg, rid), groups=man.get("groups") if man else None)


class TcpClient(_Named):
    """Client of the OpEn-compatible JSON protocol over TCP (one request per connection)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8333, timeout: float = 5.0,
                 manifest: Union[None, str, Path, Dict[str, Any]] = None, nu: Optional[int] = None,
                 key: Optional[bytes] = None, source: Optional[str] = None):
        """Client of the server at host:port.

        nu: inputs per stage, for ``result.u0`` (default: the manifest's; JSON replies do not
        carry it). key: the server's 32-byte secret (requests signed, replies verified).
        source: local address to connect from.
        """
        self.addr = (host, port)
        self.timeout = timeout
        self.key = _check_key(key)
        self.source = source
        self._auth = _Auth(self.key) if self.key is not None else None
        self._load_manifest(manifest)
        self.nu = int(nu) if nu is not None else (int(self.manifest["nu"]) if self.manifest else None)

    def request(self, obj: Any) -> Any:
        """Send one JSON request, return the parsed reply (None when the server sent nothing).

        With a key, ``obj`` is signed and the reply must carry a valid tag for this request
        (raises :class:`AuthenticationError` otherwise); raw bytes are sent as they are. A
        signed refusal for a new server epoch (1004) is answered by signing again, once."""
        d = self._request_once(obj)
        if self._auth is not None and not isinstance(obj, (bytes, bytearray)) and \
                isinstance(d, dict) and d.get("type") == "Error" and d.get("code") == CODE_EPOCH:
            d = self._request_once(obj)
        return d

    def _request_once(self, obj: Any) -> Any:
        counter = 0
        auth = self._auth
        if isinstance(obj, (bytes, bytearray)):
            data = bytes(obj)
        elif auth is not None:
            counter = auth.next()
            data = json_sign(auth.key, obj, auth.client, auth.epoch, counter)
        else:
            data = json.dumps(obj).encode()
        try:
            src = (self.source, 0) if self.source is not None else None
            with socket.create_connection(self.addr, timeout=self.timeout, source_address=src) as s:
                s.sendall(data)
                s.shutdown(socket.SHUT_WR)
                chunks = []
                while True:
                    c = s.recv(65536)
                    if not c:
                        break
                    chunks.append(c)
        except socket.timeout:
            raise ServerTimeout(f"no TCP reply from {self.addr[0]}:{self.addr[1]} within {self.timeout} s") from None
        raw = b"".join(chunks)
        if not raw:
            return None
        d = json.loads(raw)
        if auth is not None and counter:
            got = json_verify(auth.key, raw)
            if got is None or got[0] != auth.client or got[2] != counter:
                if isinstance(d, dict) and d.get("type") == "Error" and d.get("code") == CODE_AUTH:
                    raise ServerError(CODE_AUTH, str(d.get("message")) + " (unauthenticated reply)")
                raise AuthenticationError("TCP reply without a valid tag for this request: "
                                          + raw[:200].decode("utf-8", "replace"))
            auth.epoch = got[1]
            for k in ("client", "epoch", "counter", "tag"):
                d.pop(k, None)
        return d

    def ping(self, n: int = 1) -> int:
        """Ping; returns the echoed number."""
        return self.request({"Ping": n})["Pong"]

    def kill(self) -> None:
        """Ask the server to exit (if it allows Kill)."""
        self.request({"Kill": 1})

    def solve(self, p: Optional[Sequence[float]] = None, initial_guess=None,
              initial_lagrange_multipliers=None, initial_penalty: Optional[float] = None,
              **blocks: Any) -> SolverResult:
        """Solve; without ``initial_guess`` the server warm-starts from its last solution."""
        pv = self._params(p, blocks)
        run = {"parameter": [float(v) for v in pv],
               "initial_guess": None if initial_guess is None else [float(v) for v in initial_guess],
               "initial_lagrange_multipliers": None if initial_lagrange_multipliers is None
               else [float(v) for v in initial_lagrange_multipliers],
               "initial_penalty": None if initial_penalty is None else float(initial_penalty)}
        d = self.request({"Run": run})
        if isinstance(d, dict) and d.get("type") == "Error":
            raise ServerError(int(d["code"]), str(d["message"]))
        res = SolverResult(exit_status=d["exit_status"], num_outer_iterations=d["num_outer_iterations"],
                           num_inner_iterations=d["num_inner_iterations"],
                           last_problem_norm_fpr=d["last_problem_norm_fpr"],
                           delta_y_norm_over_c=d["delta_y_norm_over_c"], f2_norm=d["f2_norm"],
                           solve_time_ms=d["solve_time_ms"], penalty=d["penalty"],
                           solution=np.array(d["solution"]), lagrange_multipliers=d["lagrange_multipliers"],
                           cost=d["cost"], psi=math.nan, num_gradient_evaluations=-1,
                           num_cost_evaluations=-1, max_violation=d.get("max_violation", math.nan),
                           group_violations=dict(d.get("group_violations", {})),
                           constraints_met=bool(d.get("constraints_met", False)))
        res.stationarity = d.get("stationarity", math.nan)  # type: ignore[attr-defined]
        res.complementarity = d.get("complementarity", math.nan)  # type: ignore[attr-defined]
        res._nu = self.nu
        return res
