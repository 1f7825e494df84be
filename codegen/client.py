"""Clients of a generated solver's server (docs/PROTOCOL.md): TCP JSON and UDP binary.

    from codegen.client import UdpClient, TcpClient
    c = UdpClient("127.0.0.1", 8334, manifest="generated/uav_nav/manifest.json")
    r = c.solve(x0=[...], xref=[...], circles=[(3, 0.1, 0.7)])
    r.solution[:3]          # u_0

Both return :class:`codegen.SolverResult` with OpEn's field names; server
errors raise :class:`ServerError` with the server's code and message;
timeouts raise :class:`ServerTimeout`.

Replies are not trusted: the UDP socket is connected (the kernel drops
datagrams from any other address), a reply must carry this request's id and
the type that answers it, every number in it must be finite, a TCP reply is
read within one deadline and up to ``max_reply_bytes``. A reply that breaks
docs/PROTOCOL.md raises :class:`ReplyError`; a socket failure
:class:`ServerUnreachable`. Every failure of a call is a
:class:`codegen.CodegenError`.

Against a server started with ``--key FILE``, give both clients the same
32-byte secret: ``UdpClient(..., key=secret)``, ``TcpClient(..., key=secret)``.
Every request then carries the client's id, the server's epoch, a counter and
an HMAC-SHA256 tag, and every reply is checked against the key before it is
believed (docs/PROTOCOL.md, section 6): an unauthenticated error reply (anyone
can send one) is not raised as the server's answer. Over UDP it is ignored
while the client waits for the server's signed reply; when none comes,
:class:`AuthenticationError` says what the unauthenticated reply claimed
(``wrong tag``: check the key).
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

from .abi import UDP_AT as AT, UDP_SIZE as SIZE, UDP_VALUE_SIZE as VALUE, status_name
from .binding import SolverResult, pack_parameters
from .errors import CodegenError, ProblemError

MAGIC = b"MPC1"
VERSION = 1
T_SOLVE, T_PING, T_SOLVE_REPLY, T_PONG, T_ERROR = 0x01, 0x02, 0x81, 0x82, 0x8F
F_GUESS, F_MULT, F_PENALTY = 0x1, 0x2, 0x4
# the byte layout: codegen/abi.py's UDP_LAYOUT (AT.<field> its offset, SIZE.<field> its size)
AUTH_BYTE = AT.AUTH     #: header byte that is 1 when an authentication trailer follows
TRAILER = AT.AUTH_TAG + SIZE.AUTH_TAG  #: u64 client id, u64 epoch, u64 counter, 32-byte HMAC-SHA256 tag
HEADER = AT.RESERVED + SIZE.RESERVED   #: bytes of the common header
KEY_SIZE = 32           #: bytes of a key
KEY_MIN_DISTINCT = 8    #: a key with fewer different byte values is refused as weak
COUNTER_MAX = 2 ** 53   #: counters run from 1 to 2^53
CODE_STALE = 1002       #: the request waited longer than its bound and was not solved
CODE_AUTH = 1003        #: missing, wrong or replayed authentication
CODE_EPOCH = 1004       #: signed for another server epoch: sign again for the reply's epoch
_REPLY_TAG = re.compile(rb',"client":"([0-9a-f]{16})","epoch":"([0-9a-f]{16})",'
                        rb'"counter":([0-9]+),"tag":"([0-9a-f]{64})"}$')
MAX_DATAGRAM = 65507    #: largest UDP payload over IPv4
RECEIVE_BYTES = 65536   #: the receive buffer: any datagram, so that none is cut short
MAX_GROUPS = 16         #: constraint groups a reply carries at most
NAME_MAX = 64           #: longest solver name in a pong
MESSAGE_MAX = 200       #: longest error message
MAX_REPLY_BYTES = 16 << 20  #: default cap of a TCP reply (the flagship's is about 20 kB)


class ServerError(CodegenError):
    """The server answered with an error reply."""

    def __init__(self, code: int, message: str):
        super().__init__(f"server error {code}: {message}")
        self.code = code  #: the protocol's error code (1000, 1600, 1700, 1800, 2000, 3003, ...)
        self.message = message  #: the server's message


class ServerTimeout(CodegenError):
    """No reply within the timeout."""


class ServerUnreachable(CodegenError):
    """A socket call failed: nothing listens there, the connection was refused or reset, no route."""


class ReplyError(CodegenError):
    """A reply that breaks docs/PROTOCOL.md: malformed, of the wrong type or size, not JSON,
    a missing or mistyped field, a NaN or an Inf, dimensions other than the solver's."""


class AuthenticationError(CodegenError):
    """With a key: no reply with a valid tag for this request.

    ``code`` and ``message`` are what an unauthenticated error reply claimed (None when there
    was none); it was not believed, since anyone can send one."""

    def __init__(self, text: str, code: Optional[int] = None, message: Optional[str] = None):
        super().__init__(text)
        self.code = code  #: the code of the unauthenticated error reply, if one came
        self.message = message  #: its message (e.g. "wrong tag": check the key)


def _refuse_non_finite(values: Sequence[tuple]) -> None:
    """ReplyError naming the first NaN or Inf among (name, number or sequence) pairs."""
    for name, v in values:
        arr = np.asarray(v, dtype=float).reshape(-1)
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            i = int(bad[0])
            where = name if np.ndim(v) == 0 else f"{name}[{i}]"
            raise ReplyError(f"refused a reply with a non-finite {where} ({float(arr[i])!r}); a server's "
                             f"reply carries finite numbers only")


def _all_finite(a: np.ndarray) -> bool:
    """True when every value of ``a`` is finite (a Python loop for a short array: cheaper than a ufunc)."""
    if a.size <= 64:
        return all(map(math.isfinite, a.tolist()))
    return bool(np.isfinite(a).all())


def _wait_at_most(sock: socket.socket, left: float) -> None:
    """Make the next blocking call on ``sock`` wait at most ``left`` seconds (give or take 1 ms:
    the timeout is only changed when it differs by more, which spares a system call or two)."""
    cur = sock.gettimeout()
    if cur is None or abs(cur - left) > 1e-3:
        sock.settimeout(left)


def _check_dimensions(manifest: Optional[Dict[str, Any]], nz: int, ny: int) -> None:
    """ReplyError when a reply's solution or multipliers disagree with the solver's manifest."""
    if not manifest:
        return
    for name, got, key in (("solution", nz, "nz"), ("lagrange_multipliers", ny, "ny")):
        want = manifest.get(key)
        if isinstance(want, int) and got != want:
            raise ReplyError(f"refused a reply with {got} {name} values; the solver's manifest "
                             f"says {key} = {want}")


def _get(fmt: str, r: bytes, at: int) -> Any:
    """The little-endian field of struct format ``fmt`` ("<I": u32, "<d": f64, ...) at byte ``at``."""
    return struct.unpack_from(fmt, r, at)[0]


def _error_text(r: bytes) -> Optional[tuple]:
    """(code, message) of a UDP error reply, or None when it is not a well-formed one."""
    if len(r) < AT.ERR_MESSAGE or r[AT.TYPE] != T_ERROR:
        return None
    code, n = _get("<I", r, AT.ERR_CODE), _get("<H", r, AT.ERR_LEN)
    if n > MESSAGE_MAX or len(r) != AT.ERR_MESSAGE + n:
        return None
    return code, r[AT.ERR_MESSAGE:AT.ERR_MESSAGE + n].decode("utf-8", "replace")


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
    n = len(datagram)
    msg = bytearray(n + AT.AUTH_TAG)
    msg[:n] = datagram
    msg[AT.AUTH] = 1
    for at, v in ((AT.AUTH_CLIENT, client), (AT.AUTH_EPOCH, epoch), (AT.AUTH_COUNTER, counter)):
        struct.pack_into("<Q", msg, n + at, v)
    return bytes(msg) + hmac.new(key, msg, hashlib.sha256).digest()


def udp_verify(key: bytes, datagram: bytes) -> Optional[tuple]:
    """(client, epoch, counter, datagram without its trailer and byte 12 cleared) if the tag
    is right, else None."""
    if len(datagram) < HEADER + TRAILER or datagram[AT.AUTH] != 1:
        return None
    n = len(datagram) - TRAILER  # the plain message's length
    body, tag = datagram[:n + AT.AUTH_TAG], datagram[n + AT.AUTH_TAG:]
    if not hmac.compare_digest(hmac.new(key, body, hashlib.sha256).digest(), tag):
        return None
    client, epoch, counter = (_get("<Q", datagram, n + at)
                              for at in (AT.AUTH_CLIENT, AT.AUTH_EPOCH, AT.AUTH_COUNTER))
    plain = bytearray(datagram[:n])
    plain[AT.AUTH] = 0
    return client, epoch, counter, bytes(plain)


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
            return
        try:
            self.manifest = json.loads(Path(manifest).read_text())
        except (OSError, UnicodeDecodeError, ValueError, RecursionError) as e:
            raise CodegenError(f"manifest {manifest}: cannot be read as JSON ({e})") from None
        if not isinstance(self.manifest, dict):
            raise CodegenError(f"manifest {manifest}: expected a JSON object")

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
        try:
            return np.asarray(p, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise ProblemError(f"solve: the parameter vector must be numbers, got {_show(p)}") from None


class UdpClient(_Named):
    """Client of the compact binary UDP protocol (one datagram per request and reply)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8334, timeout: float = 1.0,
                 manifest: Union[None, str, Path, Dict[str, Any]] = None, retries: int = 0,
                 key: Optional[bytes] = None, max_age_ms: int = 0,
                 source: Optional[str] = None):
        """Client of the server at host:port.

        timeout: seconds to wait for the reply to one attempt, however many datagrams arrive
        meanwhile (``retries`` more attempts after a timeout). key: the server's 32-byte secret
        (requests signed, replies verified). max_age_ms: the longest a request may wait in the
        server before its solve (0: the server's bound). source: local address to send from
        (e.g. another loopback address). The socket is connected to host:port, so datagrams
        from any other address never reach the client.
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
        self._load_manifest(manifest)
        self.sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET,
                                  socket.SOCK_DGRAM)
        try:
            if source is not None:
                self.sock.bind((source, 0))
            self.sock.connect(self.addr)
        except OSError as e:
            self.sock.close()
            raise ServerUnreachable(f"UDP socket to {host}:{port}: {e.strerror or e}") from None
        self._ids = itertools.count(1)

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
        return bytes(UdpClient._message(kind, flags, request_id, HEADER))

    @staticmethod
    def _message(kind: int, flags: int, request_id: int, size: int) -> bytearray:
        """A message of ``size`` bytes, zero but for its common header."""
        b = bytearray(size)
        b[AT.MAGIC:AT.MAGIC + SIZE.MAGIC] = MAGIC
        b[AT.VERSION], b[AT.TYPE] = VERSION, kind
        struct.pack_into("<H", b, AT.FLAGS, flags)
        struct.pack_into("<I", b, AT.ID, request_id)
        return b

    def _exchange(self, msg: bytes, rid: int, answers: tuple) -> bytes:
        """Send ``msg`` and return the reply that answers it: request id ``rid``, a message
        type in ``answers`` (or an error reply) and, with a key, a valid tag over this client's
        id and this attempt's counter. Anything else is dropped; each attempt waits ``timeout``
        in all. A signed refusal for a new server epoch (1004) is answered by signing again,
        once."""
        refusal = None      # an unauthenticated error reply seen (with a key), not believed
        refused = False     # an ICMP port unreachable came back
        where = f"{self.addr[0]}:{self.addr[1]}"
        attempt = resigned = 0
        while attempt <= self.retries:
            attempt += 1
            counter = 0
            out = msg
            auth = self._auth
            if auth is not None:
                counter = auth.next()
                out = udp_sign(auth.key, msg, auth.client, auth.epoch, counter)
            deadline = time.monotonic() + self.timeout
            try:
                self.sock.send(out)
            except ConnectionRefusedError:
                refused = True  # reported by an earlier datagram: try this one anyway
                try:
                    self.sock.send(out)
                except ConnectionRefusedError:
                    continue
            except OSError as e:
                raise ServerUnreachable(f"UDP send to {where}: {e.strerror or e}") from None
            while True:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                _wait_at_most(self.sock, left)
                try:
                    r = self.sock.recv(RECEIVE_BYTES)
                except socket.timeout:
                    break
                except ConnectionRefusedError:
                    refused = True
                    continue
                except OSError as e:
                    raise ServerUnreachable(f"UDP receive from {where}: {e.strerror or e}") from None
                if len(r) < HEADER or r[AT.MAGIC:AT.MAGIC + SIZE.MAGIC] != MAGIC or _get("<I", r, AT.ID) != rid:
                    continue  # not an answer to this request (id 0, another id, not ours)
                if auth is not None:
                    v = udp_verify(auth.key, r)
                    signer, epoch, got, plain = v or (None, None, None, r)
                    if v is None or (signer, got) != (auth.client, counter):
                        if v is None and r[AT.AUTH] == 0:
                            refusal = _error_text(r) or refusal
                        continue  # not the server's answer to this attempt: not believed
                    auth.epoch, r = epoch, plain
                    if r[AT.TYPE] == T_ERROR and len(r) >= AT.ERR_CODE + SIZE.ERR_CODE and not resigned and \
                            _get("<I", r, AT.ERR_CODE) == CODE_EPOCH:
                        resigned = 1  # a new server epoch: sign again for it, once
                        attempt -= 1
                        break
                if r[AT.VERSION] != VERSION or r[AT.TYPE] not in answers + (T_ERROR,):
                    raise ReplyError(f"refused a UDP reply of type 0x{r[AT.TYPE]:02x}, version {r[AT.VERSION]} "
                                     f"({len(r)} bytes) to a request of type 0x{msg[AT.TYPE]:02x}")
                return r
        text = f"no UDP reply from {where} within {self.timeout} s"
        if self.retries:
            text += f" ({self.retries + 1} attempts)"
        if refusal is not None:
            raise AuthenticationError(f"{text} with a valid tag; an unauthenticated error reply "
                                      f"came instead, not believed: {refusal[0]} {refusal[1]} "
                                      f"(is the key the server's?)", *refusal)
        if refused:
            text += " (the port refused the datagram: is the server running?)"
        raise ServerTimeout(text)

    @staticmethod
    def _check_error(r: bytes) -> None:
        if r[AT.TYPE] == T_ERROR:
            e = _error_text(r)
            if e is None:
                raise ReplyError(f"malformed UDP error reply ({len(r)} bytes)")
            raise ServerError(*e)

    def ping(self) -> Dict[str, Any]:
        """Ping; returns the solver's name and dimensions."""
        rid = next(self._ids) & 0xFFFFFFFF or next(self._ids)
        r = self._exchange(self.header(T_PING, 0, rid), rid, (T_PONG,))
        return self.decode_pong(r)

    @staticmethod
    def decode_pong(r: bytes) -> Dict[str, Any]:
        """A pong datagram as {name, np, nz, ny, nu} (raises ServerError for an error reply)."""
        UdpClient._check_error(r)
        if len(r) < AT.PONG_NAME or r[AT.TYPE] != T_PONG:
            raise ReplyError(f"malformed pong ({len(r)} bytes, type 0x{r[AT.TYPE]:02x})")
        np_, nz, ny, nu = (_get("<I", r, at) for at in (AT.PONG_NP, AT.PONG_NZ, AT.PONG_NY, AT.PONG_NU))
        nlen = _get("<H", r, AT.PONG_NAME_LEN)
        if nlen > NAME_MAX or len(r) != AT.PONG_NAME + nlen:
            raise ReplyError(f"malformed pong: {len(r)} bytes for a name of {nlen}")
        try:
            name = r[AT.PONG_NAME:AT.PONG_NAME + nlen].decode()
        except UnicodeDecodeError:
            raise ReplyError("malformed pong: the solver's name is not UTF-8") from None
        return {"name": name, "np": np_, "nz": nz, "ny": ny, "nu": nu}

    def encode_solve(self, p: Sequence[float], initial_guess=None, initial_lagrange_multipliers=None,
                     initial_penalty: Optional[float] = None, request_id: int = 1,
                     max_age_ms: Optional[int] = None) -> bytes:
        """The solve-request datagram without its authentication trailer (for tests and tools)."""
        try:
            p = list(map(float, p))
            z0 = [] if initial_guess is None else list(map(float, initial_guess))
            y0 = [] if initial_lagrange_multipliers is None else list(map(float, initial_lagrange_multipliers))
        except (TypeError, ValueError):
            raise ProblemError("solve: parameter, initial_guess and initial_lagrange_multipliers must be "
                               "numbers") from None
        flags = (F_GUESS if initial_guess is not None else 0) | \
                (F_MULT if initial_lagrange_multipliers is not None else 0) | \
                (F_PENALTY if initial_penalty is not None else 0)
        age = self.max_age_ms if max_age_ms is None else max_age_ms
        vals = p + z0 + y0
        size = AT.REQ_PARAMETER + VALUE * len(vals)
        if size > MAX_DATAGRAM:
            raise ProblemError(f"a solve request of {len(vals)} values does not fit one datagram "
                               f"({size} bytes, at most {MAX_DATAGRAM})")
        b = self._message(T_SOLVE, flags, request_id, size)
        for at, n in ((AT.REQ_NP, len(p)), (AT.REQ_NZ0, len(z0)), (AT.REQ_NY0, len(y0)), (AT.REQ_MAX_AGE, age)):
            struct.pack_into("<I", b, at, n)
        struct.pack_into("<d", b, AT.REQ_PENALTY, float(initial_penalty) if initial_penalty is not None else 0.0)
        struct.pack_into(f"<{len(vals)}d", b, AT.REQ_PARAMETER, *vals)
        return bytes(b)

    @staticmethod
    def decode_reply(r: bytes, groups: Optional[Sequence[str]] = None) -> SolverResult:
        """A solve-reply datagram as a SolverResult (raises ServerError for an error reply).

        ``groups``: the constraint groups' names (the manifest's "groups"), for
        ``group_violations``; without them the groups are named by index.
        """
        if len(r) < HEADER or r[AT.MAGIC:AT.MAGIC + SIZE.MAGIC] != MAGIC:
            raise ReplyError(f"not a reply of this protocol ({len(r)} bytes)")
        UdpClient._check_error(r)
        if r[AT.TYPE] != T_SOLVE_REPLY or len(r) < AT.REP_SOLUTION:
            raise ReplyError(f"unexpected reply type 0x{r[AT.TYPE]:02x} ({len(r)} bytes)")
        status, outer, inner, nz, ny, nu = (_get("<I", r, at) for at in (
            AT.REP_STATUS, AT.REP_OUTER, AT.REP_INNER, AT.REP_NZ, AT.REP_NY, AT.REP_NU))
        fpr, dy, f2, cost, penalty, ms = (_get("<d", r, at) for at in (
            AT.REP_FPR, AT.REP_DELTA_Y, AT.REP_F2, AT.REP_COST, AT.REP_PENALTY, AT.REP_TIME))
        t = AT.REP_SOLUTION + VALUE * (nz + ny)
        if len(r) < t + AT.TR_GROUPS:
            raise ReplyError(f"reply of {len(r)} bytes, expected at least {t + AT.TR_GROUPS}")
        ng, flags = _get("<I", r, t + AT.TR_NGROUPS), _get("<I", r, t + AT.TR_FLAGS)
        max_violation, stationarity, complementarity = (
            _get("<d", r, t + at) for at in (AT.TR_MAX_VIOLATION, AT.TR_STATIONARITY, AT.TR_COMPLEMENTARITY))
        if len(r) != t + AT.TR_GROUPS + VALUE * ng or ng > MAX_GROUPS or flags > 1 or nu > nz:
            raise ReplyError(f"malformed solve reply: {len(r)} bytes for nz {nz}, ny {ny}, nu {nu}, "
                             f"{ng} groups, flags {flags}")
        vals = np.frombuffer(r, "<f8", nz + ny, AT.REP_SOLUTION).astype(float)  # z, y: contiguous
        z = vals[:nz]
        y = vals[nz:].tolist()
        gv = struct.unpack_from(f"<{ng}d", r, t + AT.TR_GROUPS)
        if not _all_finite(vals) or not all(map(math.isfinite, (fpr, dy, f2, cost, penalty, ms, max_violation,
                                                                stationarity, complementarity, *gv))):
            _refuse_non_finite([("last_problem_norm_fpr", fpr), ("delta_y_norm_over_c", dy), ("f2_norm", f2),
                                ("cost", cost), ("penalty", penalty), ("solve_time_ms", ms), ("solution", z),
                                ("lagrange_multipliers", y), ("max_violation", max_violation),
                                ("stationarity", stationarity), ("complementarity", complementarity),
                                ("group_violations", gv)])
        names = list(groups) if groups is not None and len(groups) == ng else [str(i) for i in range(ng)]
        res = SolverResult(exit_status=status_name(status), num_outer_iterations=outer,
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
        rid = next(self._ids) & 0xFFFFFFFF or next(self._ids)
        msg = self.encode_solve(pv, initial_guess, initial_lagrange_multipliers, initial_penalty, rid)
        man = getattr(self, "manifest", None)
        res = self.decode_reply(self._exchange(msg, rid, (T_SOLVE_REPLY,)),
                                groups=man.get("groups") if man else None)
        _check_dimensions(man, len(res.solution), len(res.lagrange_multipliers))
        return res


class TcpClient(_Named):
    """Client of the OpEn-compatible JSON protocol over TCP (one request per connection)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8333, timeout: float = 5.0,
                 manifest: Union[None, str, Path, Dict[str, Any]] = None, nu: Optional[int] = None,
                 key: Optional[bytes] = None, source: Optional[str] = None,
                 max_reply_bytes: int = MAX_REPLY_BYTES):
        """Client of the server at host:port.

        timeout: seconds for a whole exchange (connect, send, the reply read to its end), however
        the server paces its bytes. nu: inputs per stage, for ``result.u0`` (default: the
        manifest's; JSON replies do not carry it). key: the server's 32-byte secret (requests
        signed, replies verified). source: local address to connect from. max_reply_bytes: a
        longer reply is refused (:class:`ReplyError`) without being read to its end.
        """
        if not isinstance(max_reply_bytes, int) or isinstance(max_reply_bytes, bool) or max_reply_bytes < 1:
            raise CodegenError(f"max_reply_bytes must be a positive integer, got {max_reply_bytes!r}")
        self.max_reply_bytes = max_reply_bytes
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
        raw = self._transfer(data)
        if not raw:
            return None
        if auth is not None and counter:
            got = json_verify(auth.key, raw)
            if got is None or got[0] != auth.client or got[2] != counter:
                claim = _unverified_error(raw)
                text = "TCP reply without a valid tag for this request, not believed"
                if claim is not None:
                    text += f": an error reply {claim[0]} {claim[1]} (is the key the server's?)"
                raise AuthenticationError(text, *(claim or (None, None)))
            auth.epoch = got[1]
            d = _parse_json(raw)
            if isinstance(d, dict):
                for k in ("client", "epoch", "counter", "tag"):
                    d.pop(k, None)
            return d
        return _parse_json(raw)

    def _transfer(self, data: bytes) -> bytes:
        """Connect, send ``data``, half-close, read the reply until the server closes: all within
        one deadline, and at most max_reply_bytes."""
        where = f"{self.addr[0]}:{self.addr[1]}"
        deadline = time.monotonic() + self.timeout

        def left() -> float:
            t = deadline - time.monotonic()
            if t <= 0:
                raise socket.timeout()
            return t
        cap = self.max_reply_bytes
        chunks, total = [], 0
        try:
            src = (self.source, 0) if self.source is not None else None
            with socket.create_connection(self.addr, timeout=left(), source_address=src) as s:
                _wait_at_most(s, left())
                s.sendall(data)
                try:
                    s.shutdown(socket.SHUT_WR)
                except OSError:
                    pass  # the server closed first: its reply may be waiting
                while True:
                    _wait_at_most(s, left())
                    c = s.recv(min(65536, cap + 1 - total))
                    if not c:
                        break
                    chunks.append(c)
                    total += len(c)
                    if total > cap:
                        raise ReplyError(f"TCP reply from {where} longer than {cap} bytes "
                                         f"(max_reply_bytes), refused")
        except socket.timeout:
            raise ServerTimeout(f"no complete TCP reply from {where} within {self.timeout} s") from None
        except OSError as e:
            raise ServerUnreachable(f"TCP exchange with {where}: {e.strerror or e}") from None
        return b"".join(chunks)

    def ping(self, n: int = 1) -> int:
        """Ping; returns the echoed number."""
        d = _raise_error_reply(self.request({"Ping": n}))
        if not isinstance(d, dict) or not _is_int(d.get("Pong")) or d["Pong"] != n:
            raise ReplyError(f"expected {{\"Pong\": {n}}} in reply to a ping, got {_show(d)}")
        return d["Pong"]

    def kill(self) -> None:
        """Ask the server to exit (if it allows Kill)."""
        d = self.request({"Kill": 1})
        if d is not None:
            _raise_error_reply(d)
            raise ReplyError(f"unexpected reply to Kill: {_show(d)}")

    def solve(self, p: Optional[Sequence[float]] = None, initial_guess=None,
              initial_lagrange_multipliers=None, initial_penalty: Optional[float] = None,
              **blocks: Any) -> SolverResult:
        """Solve; without ``initial_guess`` the server warm-starts from its last solution."""
        pv = self._params(p, blocks)
        try:
            run = {"parameter": [float(v) for v in pv],
                   "initial_guess": None if initial_guess is None else [float(v) for v in initial_guess],
                   "initial_lagrange_multipliers": None if initial_lagrange_multipliers is None
                   else [float(v) for v in initial_lagrange_multipliers],
                   "initial_penalty": None if initial_penalty is None else float(initial_penalty)}
        except (TypeError, ValueError):
            raise ProblemError("solve: parameter, initial_guess and initial_lagrange_multipliers must be "
                               "numbers") from None
        for name, v in run.items():
            vs = v if isinstance(v, list) else [] if v is None else [v]
            if not all(map(math.isfinite, vs)):
                i = next(i for i, x in enumerate(vs) if not math.isfinite(x))
                raise ProblemError(f"solve: JSON cannot carry the non-finite {name}"
                                   f"{f'[{i}]' if isinstance(v, list) else ''}")
        d = _raise_error_reply(self.request({"Run": run}))
        if not isinstance(d, dict):
            raise ReplyError(f"expected a JSON object in reply to a solve, got {_show(d)}")
        solution, mult = np.array(_vector(d, "solution")), _vector(d, "lagrange_multipliers")
        gv = d.get("group_violations", {})
        if not isinstance(gv, dict) or not all(_is_num(v) for v in gv.values()):
            raise ReplyError(f"group_violations must map groups to numbers, got {_show(gv)}")
        met = d.get("constraints_met", False)
        if not isinstance(met, bool):
            raise ReplyError(f"constraints_met must be true or false, got {_show(met)}")
        _check_dimensions(self.manifest, len(solution), len(mult))
        res = SolverResult(exit_status=_field(d, "exit_status", str),
                           num_outer_iterations=_field(d, "num_outer_iterations", int),
                           num_inner_iterations=_field(d, "num_inner_iterations", int),
                           last_problem_norm_fpr=_field(d, "last_problem_norm_fpr", float),
                           delta_y_norm_over_c=_field(d, "delta_y_norm_over_c", float),
                           f2_norm=_field(d, "f2_norm", float),
                           solve_time_ms=_field(d, "solve_time_ms", float), penalty=_field(d, "penalty", float),
                           solution=solution, lagrange_multipliers=mult,
                           cost=_field(d, "cost", float), psi=math.nan, num_gradient_evaluations=-1,
                           num_cost_evaluations=-1,
                           max_violation=_field(d, "max_violation", float) if "max_violation" in d else math.nan,
                           group_violations={str(k): float(v) for k, v in gv.items()},
                           constraints_met=met)
        for k in ("stationarity", "complementarity"):  # absent from an older server's replies
            setattr(res, k, _field(d, k, float) if k in d else math.nan)
        res._nu = self.nu
        return res


# ---------------------------------------------------------------- reading JSON replies

def _refuse_constant(name: str) -> float:
    raise ReplyError(f"refused a TCP reply holding {name}; a server's reply carries finite numbers only")


_DECODER = json.JSONDecoder(parse_constant=_refuse_constant)  #: made once (json.loads with options makes one per call)


def _parse_json(raw: bytes) -> Any:
    """A reply's JSON, without NaN/Infinity tokens (a number beyond the double range parses as
    an infinity: the fields read from the reply are checked to be finite)."""
    try:
        return _DECODER.decode(raw.decode("utf-8"))
    except RecursionError:
        raise ReplyError("TCP reply nested too deeply to be a reply of this protocol") from None
    except UnicodeDecodeError:
        raise ReplyError("TCP reply is not UTF-8") from None
    except ValueError as e:
        raise ReplyError(f"TCP reply is not JSON ({e}): {_show(raw)}") from None


def _unverified_error(raw: bytes) -> Optional[tuple]:
    """(code, message) when an unverified reply reads as an error reply, else None."""
    try:
        d = _parse_json(raw)
    except ReplyError:
        return None
    if isinstance(d, dict) and d.get("type") == "Error" and _is_int(d.get("code")):
        return d["code"], str(d.get("message"))[:200]
    return None


def _show(v: Any) -> str:
    text = v.decode("utf-8", "replace") if isinstance(v, (bytes, bytearray)) else repr(v)
    return text if len(text) <= 120 else text[:120] + "..."


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v: Any) -> bool:
    """A finite JSON number (an integer within the double range, or a finite float)."""
    t = type(v)
    if t is float:
        return v - v == 0.0  # False for NaN and the infinities
    return t is int and -_BIG < v < _BIG


_MISSING = object()
_BIG = 2 ** 1023   #: integers beyond it do not fit a double
_U64 = 2 ** 64


def _field(d: Dict[str, Any], name: str, kind: type) -> Any:
    """d[name] as kind (str, int >= 0, or a finite float), or ReplyError naming the field."""
    v = d.get(name, _MISSING)
    t = type(v)
    if kind is float:
        if t is float and v - v == 0.0:
            return v
        if t is int and -_BIG < v < _BIG:
            return float(v)
    elif kind is int:
        if t is int and 0 <= v < _U64:
            return v
    elif t is kind:
        return v
    if v is _MISSING:
        raise ReplyError(f"reply without {name!r}")
    if t in (int, float):
        raise ReplyError(f"refused a TCP reply whose {name!r} is beyond the double range ({_show(v)})")
    raise ReplyError(f"reply field {name!r} must be {'a string' if kind is str else 'a number'}, "
                     f"got {_show(v)}")


def _vector(d: Dict[str, Any], name: str) -> list:
    """d[name] as a list of floats: a list of finite numbers, or ReplyError naming the field."""
    v = d.get(name)
    kinds = set(map(type, v)) if isinstance(v, list) else None
    if kinds is None or not kinds <= {float, int}:
        raise ReplyError(f"reply field {name!r} must be a list of numbers, got {_show(v)}")
    try:  # the sum is finite only when every value is (a fast path; an overflow is looked at closely)
        if math.isfinite(sum(v, 0.0)) or all(map(_is_num, v)):
            return v if int not in kinds else [float(x) for x in v]
    except OverflowError:  # an integer beyond the double range
        pass
    i = next(i for i, x in enumerate(v) if not _is_num(x))
    raise ReplyError(f"refused a TCP reply whose {name}[{i}] is beyond the double range")


def _raise_error_reply(d: Any) -> Any:
    """ServerError for an error reply {"type": "Error", "code": n, "message": text}; else d."""
    if d is None:
        raise ReplyError("the server closed the connection without a reply")
    if isinstance(d, dict) and d.get("type") == "Error":
        if not _is_int(d.get("code")) or not isinstance(d.get("message"), str):
            raise ReplyError(f"malformed error reply: {_show(d)}")
        raise ServerError(d["code"], d["message"])
    return d
