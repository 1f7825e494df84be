"""A solver server that lies, for the clients' tests (tests/clients/test_clients_distrust.py).

:class:`HostileServer` listens on free loopback ports, UDP and TCP, and speaks
docs/PROTOCOL.md for the test solver's dimensions (np 3, nz 4, ny 1, nu 2, name
"fake"): pings are answered truly; a solve is answered the way ``mode`` says -
truly (solution TRUE, cost 6.25), or with a forged reply from another port, a
reply with another request id or with id 0, a NaN in the solution, an Inf in
the cost, a reply of the wrong type or length, datagrams that never answer
(a trickle), and over TCP: NaN/Infinity tokens, a number out of the double
range, a 60 MB reply, a reply at one byte per 100 ms, and malformed JSON of
many kinds. With a key it signs its true replies (and whatever the mode says)
the way a keyed server does, and can send the unauthenticated error 1003 a
keyed server sends to a request it cannot verify.

Everything is bounded: one thread per protocol, each blocking call has a
timeout, a trickle stops after TRICKLE_S seconds, the huge reply after 60 MB.
"""
from __future__ import annotations

import hashlib
import hmac
import re
import socket
import struct
import threading
import time
from typing import List, Optional

HOST = "127.0.0.1"
NP, NZ, NY, NU, NAME = 3, 4, 1, 2, b"fake"
TRUE = [1.0, -2.0, 0.5, -1.0]       #: the solution of a true reply
FORGED = [666.0, 666.0, 666.0, 666.0]  #: the solution of every forged reply
TRUE_COST = 6.25
TRICKLE_S = 10.0                     #: longest a trickle goes on
HUGE_BYTES = 60 * 1000 * 1000        #: size of the huge TCP reply

UDP_MODES = ("honest", "forged_source", "other_id", "nan_solution", "inf_cost", "nan_multiplier",
             "inf_violation", "nan_stationarity", "other_client", "trickle", "short", "wrong_length", "wrong_type", "bad_error",
             "unauth_then_signed", "unauth_only", "unsigned", "replayed_counter")
TCP_MODES = ("honest", "nan_token", "inf_token", "minus_inf_token", "big_number", "huge", "trickle",
             "truncated", "not_object", "missing_key", "wrong_type", "deep", "not_utf8", "bad_error",
             "empty", "unauth_error", "unsigned", "nan_string_solution", "bool_iterations", "pong_other",
             "big_in_solution", "huge_int_solution")


# ---------------------------------------------------------------- UDP messages

def header(kind: int, rid: int) -> bytes:
    return b"MPC1" + struct.pack("<BBHII", 1, kind, 0, rid, 0)


def pong(rid: int) -> bytes:
    return header(0x82, rid) + struct.pack("<IIIIHH", NP, NZ, NY, NU, len(NAME), 0) + NAME


def solve_reply(rid: int, z=TRUE, cost: float = TRUE_COST, y: float = 0.5, violation: float = 0.0,
                stationarity: float = 0.0625) -> bytes:
    fixed = struct.pack("<6I6d", 0, 1, 3, len(z), NY, NU, 1e-6, 0.0, 0.0, cost, 100.0, 0.25)
    return header(0x81, rid) + fixed + struct.pack(f"<{len(z)}d", *z) + struct.pack("<d", y) + \
        struct.pack("<IIdddd", 1, 1, violation, stationarity, 0.125, violation)


def error_reply(rid: int, code: int, message: str) -> bytes:
    m = message.encode()
    return header(0x8F, rid) + struct.pack("<IHH", code, len(m), 0) + m


EPOCH = 0x5EED5EED5EED5EED  #: this server run's epoch, signed in every keyed reply


def udp_sign(key: bytes, plain: bytes, client: int, counter: int) -> bytes:
    """A reply as a keyed server sends it: byte 12 set; the request's client id, the epoch,
    the request's counter; the tag."""
    msg = plain[:12] + b"\x01" + plain[13:] + struct.pack("<QQQ", client, EPOCH, counter)
    return msg + hmac.new(key, msg, hashlib.sha256).digest()


# ---------------------------------------------------------------- JSON messages

TRUE_JSON = ('{"exit_status":"Converged","num_outer_iterations":1,"num_inner_iterations":3,'
             '"last_problem_norm_fpr":9.9999999999999995e-07,"delta_y_norm_over_c":0,"f2_norm":0,'
             '"solve_time_ms":0.25,"penalty":100,"solution":[1,-2,0.5,-1],"lagrange_multipliers":[0.5],'
             '"cost":6.25,"max_violation":0,"group_violations":{"box":0},"constraints_met":true,'
             '"stationarity":0.0625,"complementarity":0.125}')


def json_sign(key: bytes, text: str, client: int, counter: int) -> bytes:
    """A JSON reply as a keyed server sends it: client id, epoch, counter and tag before the
    final brace."""
    head = text.encode()[:-1] + b',"client":"%016x","epoch":"%016x","counter":%d,"tag":"' % (
        client, EPOCH, counter)
    tag = hmac.new(key, head + b"0" * 64 + b'"}', hashlib.sha256).hexdigest().encode()
    return head + tag + b'"}'


def tcp_reply(mode: str) -> bytes:
    """The reply text of a TCP solve in ``mode`` (before signing)."""
    t = TRUE_JSON
    return {
        "honest": t, "trickle": t, "unsigned": t.replace("[1,-2,0.5,-1]", "[666,666,666,666]"),
        "nan_token": t.replace("[1,-2,0.5,-1]", "[1,NaN,0.5,-1]"),
        "inf_token": t.replace('"cost":6.25', '"cost":Infinity'),
        "minus_inf_token": t.replace('"f2_norm":0', '"f2_norm":-Infinity'),
        "big_number": t.replace('"cost":6.25', '"cost":1e999'),
        "big_in_solution": t.replace("[1,-2,0.5,-1]", "[1,-1e999,0.5,-1]"),
        "huge_int_solution": t.replace("[1,-2,0.5,-1]", "[1," + "9" * 400 + ",0.5,-1]"),
        "truncated": t[:57],
        "not_object": "[1,-2,0.5,-1]",
        "missing_key": t.replace('"cost":6.25,', ""),
        "wrong_type": t.replace('"solution":[1,-2,0.5,-1]', '"solution":"1,-2,0.5,-1"'),
        "nan_string_solution": t.replace("[1,-2,0.5,-1]", '[1,"NaN",0.5,-1]'),
        "bool_iterations": t.replace('"num_outer_iterations":1', '"num_outer_iterations":true'),
        "deep": "[" * 100000 + "]" * 100000,
        "bad_error": '{"type":"Error","code":"x","message":7}',
        "unauth_error": '{"type":"Error","code":1003,"message":"authentication failed: wrong tag"}',
        "empty": "",
    }[mode].encode()


# ---------------------------------------------------------------- the server

class HostileServer:
    """UDP and TCP on free loopback ports; set ``mode`` (UDP_MODES / TCP_MODES) before a request.

    ``udp_port``, ``tcp_port``: where it listens; ``forger_port``: the port forged replies come
    from. ``tcp_sent``: bytes sent in the last TCP reply; ``solves``: solve requests received."""

    def __init__(self, key: Optional[bytes] = None):
        self.key = key
        self.mode = "honest"
        self.tcp_sent = 0
        self.solves = 0
        self.errors: List[str] = []
        self._stop = threading.Event()
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp.bind((HOST, 0))
        self.udp.settimeout(0.1)
        self.forger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.forger.bind((HOST, 0))
        self.tcp = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.tcp.bind((HOST, 0))
        self.tcp.listen(8)
        self.tcp.settimeout(0.1)
        self.udp_port = self.udp.getsockname()[1]
        self.forger_port = self.forger.getsockname()[1]
        self.tcp_port = self.tcp.getsockname()[1]
        self._threads = [threading.Thread(target=self._serve_udp, daemon=True),
                         threading.Thread(target=self._serve_tcp, daemon=True)]
        for t in self._threads:
            t.start()

    def __enter__(self) -> "HostileServer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(TRICKLE_S + 5)
        for s in (self.udp, self.forger, self.tcp):
            s.close()

    # ------------------------------------------------------------ UDP
    def _serve_udp(self) -> None:
        while not self._stop.is_set():
            try:
                d, peer = self.udp.recvfrom(65536)
            except socket.timeout:
                continue
            except OSError:
                return
            try:
                self._answer_udp(d, peer)
            except OSError as e:  # the client went away
                self.errors.append(f"udp: {e}")

    def _answer_udp(self, d: bytes, peer) -> None:
        if len(d) < 16 or d[:4] != b"MPC1":
            return
        rid = struct.unpack_from("<I", d, 8)[0]
        client, _, counter = struct.unpack_from("<QQQ", d, len(d) - 56) if d[12] == 1 and len(d) >= 72 \
            else (0, 0, 0)

        def signed(plain: bytes) -> bytes:
            return udp_sign(self.key, plain, client, counter) if self.key is not None else plain

        def send(msg: bytes, sock=None) -> None:
            (sock or self.udp).sendto(msg, peer)
        if d[5] == 0x02:
            send(signed(pong(rid)))
            return
        self.solves += 1
        mode = self.mode
        if mode == "honest":
            send(signed(solve_reply(rid)))
        elif mode == "forged_source":  # the right id, signed if a key is known: only the port differs
            send(signed(solve_reply(rid, FORGED, 0.0)), self.forger)
            time.sleep(0.05)
            send(signed(solve_reply(rid)))
        elif mode == "other_id":
            send(signed(solve_reply(rid + 1, FORGED, 0.0)))
            send(signed(solve_reply(0, FORGED, 0.0)))
            send(signed(error_reply(0, 2000, "forged error with request id 0")))
            time.sleep(0.05)
            send(signed(solve_reply(rid)))
        elif mode == "nan_solution":
            send(signed(solve_reply(rid, [1.0, float("nan"), 0.5, -1.0])))
        elif mode == "inf_cost":
            send(signed(solve_reply(rid, cost=float("inf"))))
        elif mode == "nan_multiplier":
            send(signed(solve_reply(rid, y=float("nan"))))
        elif mode == "inf_violation":
            send(signed(solve_reply(rid, violation=float("-inf"))))
        elif mode == "nan_stationarity":
            send(signed(solve_reply(rid, stationarity=float("nan"))))
        elif mode == "other_client":  # signed with the key, but for another client id
            send(udp_sign(self.key, solve_reply(rid, FORGED, 0.0), client ^ 1, counter))
        elif mode == "trickle":  # datagrams all the time, none of them the answer, until the mode changes
            end = time.monotonic() + TRICKLE_S
            while time.monotonic() < end and not self._stop.is_set() and self.mode == "trickle":
                send(signed(solve_reply(rid + 1, FORGED, 0.0)))
                time.sleep(0.02)
        elif mode == "short":
            send(signed(solve_reply(rid)[:60]))
        elif mode == "wrong_length":
            send(signed(solve_reply(rid) + b"\0" * 8))
        elif mode == "wrong_type":
            send(signed(pong(rid)))
        elif mode == "bad_error":
            send(signed(error_reply(rid, 2000, "x")[:22]))
        elif mode in ("unauth_then_signed", "unauth_only"):  # anyone can send this
            send(error_reply(rid, 1003, "wrong tag"))
            if mode == "unauth_then_signed":
                time.sleep(0.05)
                send(signed(solve_reply(rid)))
        elif mode == "unsigned":
            send(solve_reply(rid, FORGED, 0.0))
        elif mode == "replayed_counter":  # a true reply, but signed over another counter
            send(udp_sign(self.key, solve_reply(rid, FORGED, 0.0), client, counter - 1))
        else:
            raise ValueError(f"unknown UDP mode {mode}")

    # ------------------------------------------------------------ TCP
    def _serve_tcp(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self.tcp.accept()
            except socket.timeout:
                continue
            except OSError:
                return
            with conn:
                try:
                    self._answer_tcp(conn)
                except OSError as e:  # the client closed: expected for huge and trickle
                    self.errors.append(f"tcp: {e}")

    def _answer_tcp(self, conn: socket.socket) -> None:
        conn.settimeout(2.0)
        req = b""
        while len(req) < 1 << 20:
            c = conn.recv(65536)
            if not c:
                break
            req += c
        m = re.search(rb'"client":"([0-9a-f]{16})","epoch":"[0-9a-f]{16}","counter":([0-9]+)', req)
        client, counter = (int(m.group(1), 16), int(m.group(2))) if m else (0, 0)
        self.tcp_sent = 0
        mode = self.mode
        if b'"Ping"' in req:
            n = int(re.search(rb'"Ping":\s*(-?[0-9]+)', req).group(1))
            text = b'{"Pong":%d}' % (n + 1 if mode == "pong_other" else n)
            mode = "honest"
        elif b'"Run"' in req:
            self.solves += 1
            if mode == "huge":
                self._send_huge(conn)
                return
            text = b'{"exit_status":"\xff\xfe"}' if mode == "not_utf8" else tcp_reply(mode)
        else:
            text = b'{"type":"Error","code":1000,"message":"invalid request"}'
        if self.key is not None and text and mode not in ("unauth_error", "unsigned", "deep", "truncated",
                                                          "not_object", "not_utf8", "empty"):
            text = json_sign(self.key, text.decode(), client, counter)
        if mode == "trickle":
            end = time.monotonic() + TRICKLE_S
            for i in range(len(text)):
                if time.monotonic() > end or self._stop.is_set():
                    return
                conn.sendall(text[i:i + 1])
                self.tcp_sent += 1
                time.sleep(0.1)
            return
        conn.sendall(text)
        self.tcp_sent = len(text)

    def _send_huge(self, conn: socket.socket) -> None:
        conn.settimeout(5.0)
        head = b'{"exit_status":"Converged","solution":['
        conn.sendall(head)
        self.tcp_sent = len(head)
        chunk = b"0," * (1 << 19)
        while self.tcp_sent < HUGE_BYTES and not self._stop.is_set():
            conn.sendall(chunk)
            self.tcp_sent += len(chunk)
        conn.sendall(b"0]}")

