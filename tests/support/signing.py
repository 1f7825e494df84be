"""The keyed fake server's side of authentication by hand: the key (the bytes 00 01 .. 1f), a
client that signs its requests (UDP datagrams and TCP documents), and a clean stop."""
from __future__ import annotations

import hashlib
import hmac
import json
import os
import socket
import time

from codegen.client import CODE_EPOCH, json_verify, udp_sign, udp_verify
from support.fake_server import HOST, decode_reply, udp_header, udp_solve_msg

KEY = bytes(range(32))
KEY_HEX = KEY.hex()


def stop_clean(s):
    """Stop a fake server: it exits with 0 and its sanitizers reported nothing."""
    code = s.stop()
    err = s.stderr_text()
    assert "Sanitizer" not in err and "runtime error" not in err, err
    assert code == 0, err


class Signer:
    """A keyed client by hand: a client id, the server epoch learnt from a signed 1004, and
    counters; sends from one UDP socket (or over TCP from one address)."""

    def __init__(self, server, source="127.0.0.1", client=None, key=KEY):
        self.server, self.key, self.source = server, key, source
        self.client = client if client is not None else int.from_bytes(os.urandom(8), "little") | 1
        self.epoch = 0
        self.counter = time.time_ns() // 1000
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((source, 0))
        self.sock.settimeout(1.0)

    def close(self):
        self.sock.close()

    def sign(self, msg, counter=None, epoch=None):
        """msg signed with the next counter (or the one given)."""
        if counter is None:
            self.counter += 1
            counter = self.counter
        return udp_sign(self.key, msg, self.client, self.epoch if epoch is None else epoch,
                        counter)

    def call(self, dgram, timeout=1.0):
        """Send a datagram, return the raw reply or None."""
        self.sock.settimeout(timeout)
        self.sock.sendto(dgram, (HOST, self.server.udp_port))
        try:
            return self.sock.recv(65536)
        except socket.timeout:
            return None

    def learn(self):
        """Learn the server's epoch from its signed 1004 to a ping signed for epoch 0."""
        r = self.call(self.sign(udp_header(2, 1), epoch=0))
        v = udp_verify(self.key, r)
        assert v is not None and v[0] == self.client, r
        d = decode_reply(v[3])
        assert d["code"] == CODE_EPOCH and d["message"] == "new epoch", d
        self.epoch = v[1]
        return self.epoch

    def solve(self, p, rid=1, counter=None):
        """A signed solve: the decoded plain reply, or None without a verified reply."""
        r = self.call(self.sign(udp_solve_msg(rid, p), counter))
        v = udp_verify(self.key, r) if r else None
        if v is None:
            return None
        assert v[0] == self.client
        return decode_reply(v[3])

    def tcp(self, obj_or_text, counter=None, epoch=None):
        """A signed TCP request from self.source: (parsed reply, verified (client, epoch, counter))."""
        if counter is None:
            self.counter += 1
            counter = self.counter
        text = obj_or_text if isinstance(obj_or_text, bytes) else \
            json.dumps(obj_or_text, separators=(",", ":")).encode()
        data = sign_doc(self.key, text, self.client, self.epoch if epoch is None else epoch,
                        counter)
        with socket.create_connection((HOST, self.server.tcp_port),
                                      source_address=(self.source, 0), timeout=5) as s:
            s.sendall(data)
            s.shutdown(socket.SHUT_WR)
            raw = b"".join(iter(lambda: s.recv(65536), b""))
        return (json.loads(raw) if raw else None), json_verify(self.key, raw)


def sign_doc(key, text, client, epoch, counter):
    """A JSON document (any bytes ending with '}') with the authentication members, tag last."""
    head = text[:-1] + b',"client":"%016x","epoch":"%016x","counter":%d,"tag":"' % (
        client, epoch, counter)
    tag = hmac.new(key, head + b"0" * 64 + b'"}', hashlib.sha256).hexdigest().encode()
    return head + tag + b'"}'
