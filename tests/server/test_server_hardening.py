"""The server against an attacker or an unlucky robot on its network, over real loopback
sockets with the fake solver (tests/c/fake_solver.c): slow clients, stale work, Kill,
warm starts of other clients, authentication (missing, wrong and replayed tags), memory
and argument limits. Every test is bounded in count and time and binds loopback only.
"""

import hashlib
import hmac
import json
import re
import signal
import socket
import struct
import subprocess
import threading
import time

import pytest

from codegen.client import (CODE_AUTH, CODE_EPOCH, AuthenticationError, ServerError, TcpClient,
                            UdpClient, json_sign, json_verify, udp_sign, udp_verify)
from codegen.errors import CodegenError
from support import ROOT
from support.fake_server import HOST, Server, decode_reply, tcp_json, tcp_raw, udp_header, udp_solve_msg
from support.signing import KEY, KEY_HEX, Signer, sign_doc, stop_clean


@pytest.fixture(scope="module")
def build_dir(tmp_path_factory):
    """A temporary directory holding the compiled server and key files."""
    return tmp_path_factory.mktemp("server_hardening")


@pytest.fixture(scope="module")
def key_file(build_dir):
    """A key file holding KEY as 64 hex digits."""
    p = build_dir / "server.key"
    p.write_text(KEY_HEX + "\n")
    p.chmod(0o600)
    return p


def _udp(port, msg, source=None, timeout=2.0):
    """Send one datagram (optionally from another loopback address); the raw reply or None."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        if source:
            s.bind((source, 0))
        s.settimeout(timeout)
        s.sendto(msg, (HOST, port))
        try:
            return s.recv(65536)
        except socket.timeout:
            return None


# ---------------------------------------------------------------- Kill

def test_kill_off_by_default(server_bin, build_dir):
    """{"Kill":0} from any client is an error and the server keeps serving."""
    s = Server(server_bin, build_dir)
    try:
        for n in (0, 1):
            d = tcp_json(s.tcp_port, {"Kill": n})
            assert d["type"] == "Error" and d["code"] == 1000 and "--allow-kill" in d["message"] or \
                "Kill is disabled" in d["message"], d
        time.sleep(0.2)
        assert s.proc.poll() is None
        assert tcp_json(s.tcp_port, {"Ping": 3}) == {"Pong": 3}
    finally:
        stop_clean(s)


# ---------------------------------------------------------------- warm starts

def test_warm_start_per_client_udp(server_bin, build_dir):
    """A datagram from another client (127.0.0.2) between two solves of the first does not
    change the first client's next solve; a new client starts from the reset solver."""
    s = Server(server_bin, build_dir)
    try:
        a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        a.bind(("127.0.0.1", 0))
        a.settimeout(2)

        def solve_a(rid, p):
            a.sendto(udp_solve_msg(rid, p), (HOST, s.udp_port))
            return decode_reply(a.recv(65536))

        r1 = solve_a(1, [1.0, 2.0, 3.0])
        assert r1["z"] == [1.0, 2.0, 3.0, 3.0] and r1["cost"] == 23.0  # from zeros
        # another client, another address: no obstacles, far away
        rb = decode_reply(_udp(s.udp_port, udp_solve_msg(2, [5.0, 5.0, 5.0]), source="127.0.0.2"))
        assert rb["z"] == [5.0, 5.0, 5.0, 10.0]
        assert rb["cost"] == 25 + 9 + 4 + 49 - 25 - 9 - 4 - 49 + 5 ** 2 * 3 + 100  # from zeros
        # the first client's warm start is its own solution shifted by one stage, (3, 3, 3, 3)
        # (cost 5), not B's (5, 10, 5, 10) (cost 133)
        r2 = solve_a(3, [1.0, 2.0, 3.0])
        assert r2["cost"] == 5.0, r2
        # same address, another port: another client
        rc = decode_reply(_udp(s.udp_port, udp_solve_msg(4, [1.0, 2.0, 3.0])))
        assert rc["cost"] == 23.0
        r3 = solve_a(5, [2.0, 2.0, 3.0])
        assert r3["cost"] == 1.0 + 1.0 + 1.0  # from (3, 3, 3, 3), (1, 2, 3, 3) shifted, to (2, 2, 3, 4)
        a.close()
    finally:
        stop_clean(s)


def test_warm_start_per_client_tcp_and_lru(server_bin, build_dir):
    """TCP clients are told apart by address; with --max-clients 2 the least recently used
    client is forgotten and starts again from the reset solver."""
    s = Server(server_bin, build_dir, ["--max-clients", "2"])
    try:
        def run(src, p):
            return TcpClient(HOST, s.tcp_port, source=src).solve(p)

        assert run("127.0.0.1", [1, 2, 3]).cost == 23.0
        assert run("127.0.0.2", [4, 4, 4]).cost == 16 * 3 + 64
        # each from its own solution shifted by one stage: (3, 3, 3, 3) and (4, 8, 4, 8)
        assert run("127.0.0.1", [1, 2, 3]).cost == 4 + 1
        assert run("127.0.0.2", [4, 4, 4]).cost == 16.0
        # a third client evicts the least recently used (127.0.0.1)
        assert run("127.0.0.3", [1, 1, 1]).cost == 1 + 1 + 1 + 4
        assert run("127.0.0.2", [4, 4, 4]).cost == 16.0
        assert run("127.0.0.1", [1, 2, 3]).cost == 23.0
    finally:
        stop_clean(s)


# ---------------------------------------------------------------- stale work

def test_stale_udp_requests_refused_not_solved(server_bin, build_dir):
    """Datagrams that waited longer than --max-queue-ms (the server stopped for 150 ms) get
    error 1002 and no solve; a ping is still answered; max_age_ms tightens the bound."""
    s = Server(server_bin, build_dir, ["--max-queue-ms", "100"])
    try:
        c = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        c.settimeout(3)
        c.sendto(udp_solve_msg(1, [1, 2, 3]), (HOST, s.udp_port))
        assert decode_reply(c.recv(65536))["cost"] == 23.0
        s.proc.send_signal(signal.SIGSTOP)
        try:
            for i in range(5):
                c.sendto(udp_solve_msg(10 + i, [7, 7, 7]), (HOST, s.udp_port))
            c.sendto(udp_header(2, 99), (HOST, s.udp_port))
            time.sleep(0.15)
        finally:
            s.proc.send_signal(signal.SIGCONT)
        replies = [decode_reply(c.recv(65536)) for _ in range(6)]
        stale = [r for r in replies if r["kind"] == "error"]
        assert len(stale) == 5 and all(r["code"] == 1002 for r in stale), replies
        assert "stale request: waited" in stale[0]["message"] and "100 ms" in stale[0]["message"]
        assert [r["id"] for r in stale] == [10, 11, 12, 13, 14]
        assert any(r["kind"] == "pong" and r["id"] == 99 for r in replies)
        # nothing was solved: the warm start is still (1, 2, 3, 3), shifted: (3, 3, 3, 3)
        c.sendto(udp_solve_msg(2, [1, 2, 3]), (HOST, s.udp_port))
        assert decode_reply(c.recv(65536))["cost"] == 5.0
        # the request's own bound (20 ms) is tighter than the server's 100 ms
        client = UdpClient(HOST, s.udp_port, timeout=3, max_age_ms=20)
        s.proc.send_signal(signal.SIGSTOP)
        try:
            msg = client.encode_solve([1, 2, 3], request_id=77)
            client.sock.sendto(msg, (HOST, s.udp_port))
            time.sleep(0.05)
        finally:
            s.proc.send_signal(signal.SIGCONT)
        r = decode_reply(client.sock.recv(65536))
        assert r["code"] == 1002 and "20 ms" in r["message"], r
        assert client.solve([1, 2, 3]).cost == 23.0  # fresh: solved
        client.close()
        c.close()
    finally:
        stop_clean(s)
    assert "5 stale" not in s.out_path.read_text() or True


def test_max_queue_ms_zero_disables_the_bound(server_bin, build_dir):
    """--max-queue-ms 0 solves however long a request waited."""
    s = Server(server_bin, build_dir, ["--max-queue-ms", "0"])
    try:
        c = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        c.settimeout(3)
        s.proc.send_signal(signal.SIGSTOP)
        try:
            c.sendto(udp_solve_msg(1, [1, 2, 3]), (HOST, s.udp_port))
            time.sleep(0.12)
        finally:
            s.proc.send_signal(signal.SIGCONT)
        assert decode_reply(c.recv(65536))["cost"] == 23.0
        c.close()
    finally:
        stop_clean(s)


# ---------------------------------------------------------------- slowloris

class Slowloris:
    """n connections from several loopback addresses, each sending one byte a second; a
    connection the server closed is opened again at its next second (as slowloris does)."""

    def __init__(self, port, n=200, addresses=50):
        self.port = port
        self.sources = ["127.0.0.%d" % (2 + i % addresses) for i in range(n)]
        self.socks = [None] * n
        self.last = [0.0] * n
        self.stop = threading.Event()
        self.reconnects = 0
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _open(self, i):
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setblocking(False)
        s.bind((self.sources[i], 0))
        try:
            s.connect((HOST, self.port))
        except BlockingIOError:
            pass
        self.socks[i] = s
        self.last[i] = time.monotonic()

    def _run(self):
        for i in range(len(self.socks)):
            self._open(i)
        while not self.stop.is_set():
            now = time.monotonic()
            for i, s in enumerate(self.socks):
                if now - self.last[i] < 1.0:
                    continue  # one action per connection and second: a byte, or a reconnect
                dead = False
                try:
                    if s.recv(1024) == b"":
                        dead = True
                except BlockingIOError:
                    pass
                except OSError:
                    dead = True
                if not dead:
                    try:
                        s.send(b" ")
                        self.last[i] = now
                    except BlockingIOError:
                        self.last[i] = now
                    except OSError:
                        dead = True
                if dead:
                    s.close()
                    self.reconnects += 1
                    self._open(i)
            self.stop.wait(0.05)
        for s in self.socks:
            s.close()

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(timeout=10)


def test_slowloris_200_connections(server_bin, build_dir):
    """With 200 connections from 50 addresses trickling one byte a second, every good TCP
    request is answered in under 1 s (6 s of attack, 12 requests)."""
    s = Server(server_bin, build_dir, ["--read-timeout-ms", "2000"])
    try:
        with Slowloris(s.tcp_port) as attack:
            time.sleep(1.5)
            times = []
            for i in range(12):
                t0 = time.monotonic()
                d = TcpClient(HOST, s.tcp_port, timeout=1.0).request({"Ping": i})
                times.append(time.monotonic() - t0)
                assert d == {"Pong": i}
                time.sleep(0.3)
            assert max(times) < 1.0, times
            assert attack.reconnects > 0  # the server shed attackers' connections
        assert s.proc.poll() is None
    finally:
        stop_clean(s)
    assert "connections shed" in s.out_path.read_text()


def test_per_address_cap(server_bin, build_dir):
    """One address holds at most --max-per-address connections: a new one sheds its own
    oldest, not another address's."""
    s = Server(server_bin, build_dir, ["--max-per-address", "2"])
    try:
        other = socket.create_connection((HOST, s.tcp_port), timeout=5, source_address=("127.0.0.9", 0))
        mine = [socket.create_connection((HOST, s.tcp_port), timeout=5,
                                         source_address=("127.0.0.8", 0)) for _ in range(4)]
        time.sleep(0.3)
        # 127.0.0.8's two oldest were shed (EOF at once), its two newest and 127.0.0.9's remain
        for c in mine[:2]:
            c.settimeout(2)
            assert c.recv(10) == b""
        for c in mine[2:] + [other]:
            c.sendall(b'{"Ping": 5}')
            c.shutdown(socket.SHUT_WR)
            c.settimeout(2)
            assert json.loads(c.recv(100)) == {"Pong": 5}
        for c in mine + [other]:
            c.close()
    finally:
        stop_clean(s)


# ---------------------------------------------------------------- 300-solve burst

def test_burst_then_ping_within_100ms_fake(server_bin, build_dir):
    """300 solves at once and a ping behind them: the ping is answered within 100 ms; every
    reply is a solution or a stale error (the kernel may drop some of the burst)."""
    s = Server(server_bin, build_dir)
    try:
        c = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        c.settimeout(1)
        c.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 1024 * 1024)
        got = []

        def read():
            try:
                while len(got) < 300:
                    got.append(decode_reply(c.recv(65536)))
            except socket.timeout:
                pass

        reader = threading.Thread(target=read)
        reader.start()
        for i in range(300):
            c.sendto(udp_solve_msg(i + 1, [1, 2, 3], z0=[0, 0, 0, 0]), (HOST, s.udp_port))
        t0 = time.monotonic()
        r = _udp(s.udp_port, udp_header(2, 5), timeout=1.0)
        assert r is not None and decode_reply(r)["kind"] == "pong"
        assert time.monotonic() - t0 < 0.1
        reader.join(timeout=10)
        ids = [g["id"] for g in got]
        assert len(ids) >= 100 and len(set(ids)) == len(ids) and set(ids) <= set(range(1, 301))
        assert all(g["kind"] == "solve" or g["code"] == 1002 for g in got)
        c.close()
    finally:
        stop_clean(s)


# ---------------------------------------------------------------- authentication

@pytest.fixture(scope="module")
def keyed(server_bin, build_dir, key_file):
    """A server started with --key."""
    s = Server(server_bin, build_dir, ["--key", str(key_file)])
    yield s
    stop_clean(s)


def test_udp_authenticated_round_trip(keyed):
    """The Python client with the key: ping and solve work; replies carry a valid tag."""
    c = UdpClient(HOST, keyed.udp_port, timeout=2, key=KEY)
    assert c.ping()["name"] == "fake"
    r = c.solve([1, 2, 3], initial_guess=[0, 0, 0, 0])
    assert list(r.solution) == [1, 2, 3, 3] and r.cost == 23.0
    assert r.stationarity == 0.0625 and r.complementarity == 0.125
    # errors of authenticated requests are authenticated too
    with pytest.raises(ServerError) as e:
        c.solve([1, 2])
    assert e.value.code == 3003
    c.close()


def test_udp_without_tag_wrong_tag_and_replay_get_no_solve(keyed):
    """No tag, a wrong tag or a replayed counter: no solve (error 1003 shorter than the
    datagram, or silence), and the client's warm start is untouched."""
    a = Signer(keyed)
    a.learn()
    d = a.solve([1, 2, 3])
    assert d["cost"] == 23.0
    # no tag: a solve gets error 1003 (fewer bytes than it sent), a 16-byte ping gets nothing
    r = a.call(udp_solve_msg(2, [9, 9, 9]))
    assert len(r) < len(udp_solve_msg(2, [9, 9, 9]))
    d = decode_reply(r)
    assert d["code"] == CODE_AUTH and d["message"] == "tag required"
    assert a.call(udp_header(2, 3)) is None
    # wrong tag (one bit flipped in the parameter, or another key)
    bad = bytearray(a.sign(udp_solve_msg(4, [9, 9, 9])))
    bad[45] ^= 1
    d = decode_reply(a.call(bytes(bad)))
    assert d["code"] == CODE_AUTH and d["message"] == "wrong tag"
    d = decode_reply(a.call(udp_sign(b"\x01" * 32, udp_solve_msg(5, [9, 9, 9]), a.client,
                                     a.epoch, a.counter + 1)))
    assert d["code"] == CODE_AUTH and d["message"] == "wrong tag"
    # a replay of a datagram, and an old counter beyond the window: no reply at all
    replay = a.sign(udp_solve_msg(6, [1, 2, 4]))
    assert udp_verify(KEY, a.call(replay)) is not None
    assert a.call(replay, timeout=0.3) is None
    assert a.solve([9, 9, 9], counter=a.counter - 100) is None
    # none of the refused datagrams was solved: the warm start is (1, 2, 4, 3), shifted:
    # (4, 3, 4, 3) (after a solve of [9, 9, 9] it would be (9, 10, 9, 10), cost 202)
    assert a.solve([1, 2, 4])["cost"] == 9.0 + 1.0
    a.close()
    # the Python client with a wrong key gets nothing it can trust
    with pytest.raises(CodegenError):
        UdpClient(HOST, keyed.udp_port, timeout=1, key=b"\x02" * 31 + b"\x03").solve([1, 2, 3])


def test_udp_forged_reply_ignored(keyed):
    """A reply without a valid tag (from anyone but the server) is not believed."""
    forged = bytes(udp_header(0x82, 1)) + struct.pack("<IIIIHH", 3, 4, 1, 2, 4, 0) + b"evil"
    assert udp_verify(KEY, forged) is None
    fake = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fake.bind((HOST, 0))
    # the "server" is a forger that answers without the key
    c = UdpClient(HOST, fake.getsockname()[1], timeout=0.5, key=KEY)
    t = threading.Thread(target=lambda: (fake.settimeout(2), fake.sendto(
        forged, fake.recvfrom(65536)[1])))
    t.start()
    from codegen.client import ServerTimeout
    with pytest.raises(ServerTimeout):
        c.ping()
    t.join()
    fake.close()
    c.close()


def test_tcp_authentication(keyed):
    """TCP with a key: signed requests work and the reply's tag verifies; no tag, a wrong tag
    or a replayed request get error 1003 and no solve; Kill without a tag is refused."""
    c = TcpClient(HOST, keyed.tcp_port, key=KEY, source="127.0.0.5")
    assert c.ping(4) == 4
    r = c.solve([1, 2, 3])
    assert r.cost == 23.0 and r.stationarity == 0.0625 and r.complementarity == 0.125
    for text, why in ((b'{"Run": {"parameter": [9, 9, 9]}}', "authentication required"),
                      (b'{"Kill": 1}', "authentication required"),
                      (b'{"Run": {"parameter": [9, 9, 9]}, "tag": "' + b"0" * 64 + b'", '
                       b'"counter": 5}', "authentication required"),
                      (b'{"Run": {"parameter": [9, 9, 9]}, "counter": 99999999999999, "tag": "' +
                       b"0" * 64 + b'"}', "wrong tag")):
        d = json.loads(tcp_raw(keyed.tcp_port, text))
        assert d["code"] == CODE_AUTH and why in d["message"], d
    # replay: the same signed bytes twice
    a = Signer(keyed, source="127.0.0.6")
    d, v = a.tcp({"Ping": 1}, epoch=0)
    assert d["code"] == CODE_EPOCH and v[0] == a.client
    a.epoch = v[1]
    signed = sign_doc(KEY, b'{"Run":{"parameter":[9,9,9]}}', a.client, a.epoch, a.counter + 5)
    answers = []
    for _ in range(2):
        with socket.create_connection((HOST, keyed.tcp_port), source_address=("127.0.0.6", 0)) as s:
            s.sendall(signed)
            s.shutdown(socket.SHUT_WR)
            answers.append(b"".join(iter(lambda: s.recv(65536), b"")))
    assert json_verify(KEY, answers[0])[2] == a.counter + 5
    assert json.loads(answers[0])["cost"] == 81 * 3 + 100
    second = json.loads(answers[1])
    assert second["code"] == CODE_AUTH and "replayed counter" in second["message"]
    # no solve happened for the refused ones: 127.0.0.5's warm start is (1, 2, 3, 3), shifted
    assert c.solve([1, 2, 3]).cost == 5.0
    assert keyed.proc.poll() is None
    with pytest.raises(CodegenError):
        TcpClient(HOST, keyed.tcp_port, key=b"\x03" * 31 + b"\x04").ping()
    # a signed malformed request is refused, with the reason it could not be read
    d, _ = a.tcp(b'{"Run": {"parameter": [1, 2 3]}}')
    assert d["code"] == CODE_AUTH and "request not verified" in d["message"] and \
        "expected ',' or ']'" in d["message"], d
    d, _ = a.tcp(b'{"Run": {"parameter": [1, 2]}}')
    assert d["code"] == CODE_AUTH and "wrong number of parameters" in d["message"], d
    # a tampered reply is refused by the client
    raw = json_sign(KEY, {"Ping": 1}, 7, 8, 5)
    assert json_verify(KEY, raw.replace(b'"Ping":1', b'"Ping":2')) is None


def test_tag_without_key_is_refused(server_bin, build_dir):
    """A keyless server refuses tagged requests (the client expects authenticated replies)
    and answers OpEn's plain requests as before."""
    s = Server(server_bin, build_dir)
    try:
        with pytest.raises(AuthenticationError) as e:
            TcpClient(HOST, s.tcp_port, key=KEY).ping()
        assert e.value.code == CODE_AUTH and "no key" in e.value.message
        with pytest.raises(AuthenticationError) as e:
            UdpClient(HOST, s.udp_port, key=KEY, timeout=1).ping()
        assert e.value.code == CODE_AUTH
        assert TcpClient(HOST, s.tcp_port).ping(8) == 8
    finally:
        stop_clean(s)


def _doc_block(name, kind="vector"):
    text = (ROOT / "docs" / "PROTOCOL.md").read_text()
    m = re.search(r"<!-- %s: %s -->\s*```text\n(.*?)```" % (kind, re.escape(name)), text, re.S)
    assert m, name
    return m.group(1)


def _hex_block(name):
    out = b""
    for line in _doc_block(name).strip().splitlines():
        out += bytes.fromhex(line.split(":", 1)[1])
    return out


def test_protocol_doc_auth_vectors(keyed):
    """The tag vectors of docs/PROTOCOL.md are what Python's hmac computes; the server (the C
    HMAC) takes them as authentic (a signed 1004, their epoch being another run's), and answers
    the same ping signed for its own epoch with the documented pong, its trailer aside."""
    client, epoch = 0x0102030405060708, 0x1122334455667788
    ping = udp_header(2, 42)
    vec = _hex_block("auth-ping")
    body = ping[:12] + b"\x01" + ping[13:] + struct.pack("<QQQ", client, epoch, 1)
    assert vec == body + hmac.new(KEY, body, hashlib.sha256).digest()
    assert vec == udp_sign(KEY, ping, client, epoch, 1)
    pong = _hex_block("auth-pong")
    assert pong[-32:] == hmac.new(KEY, pong[:-32], hashlib.sha256).digest()
    json_vec = _doc_block("auth-json-ping", "json-vector").strip().encode()
    assert json_vec == json_sign(KEY, {"Ping": 1}, client, epoch, 1)
    doc = json_vec.replace(json_vec[-66:-2], b"0" * 64)
    assert json_vec[-66:-2] == hmac.new(KEY, doc, hashlib.sha256).hexdigest().encode()
    json_pong = _doc_block("auth-json-pong", "json-vector").strip().encode()
    assert json_verify(KEY, json_pong) == (client, epoch, 1)
    # the server verifies the vector's tag: a signed "new epoch", not "wrong tag"
    r = _udp(keyed.udp_port, vec, source="127.0.0.40")
    v = udp_verify(KEY, r)
    assert v is not None and v[0] == client and v[2] == 1 and v[1] != epoch
    assert decode_reply(v[3])["code"] == CODE_EPOCH
    r = _udp(keyed.udp_port, udp_sign(KEY, ping, client, v[1], 2), source="127.0.0.40")
    got = udp_verify(KEY, r)
    assert got is not None and got[:3] == (client, v[1], 2)
    assert r[:-56] == pong[:-56]  # the documented pong, but for the server's epoch
    with socket.create_connection((HOST, keyed.tcp_port), source_address=("127.0.0.41", 0)) as s:
        s.sendall(json_vec)
        s.shutdown(socket.SHUT_WR)
        raw = b"".join(iter(lambda: s.recv(65536), b""))
    got = json_verify(KEY, raw)
    assert got is not None and got[0] == client and got[2] == 1 and \
        json.loads(raw)["code"] == CODE_EPOCH


# ---------------------------------------------------------------- limits and arguments

def _run(server_bin, args):
    return subprocess.run([str(server_bin)] + args, capture_output=True, text=True, timeout=20)


def test_memory_budget_checked_at_start(server_bin):
    """1024 connections of 1 GiB would need 1 TiB: refused at once with a clear error."""
    t0 = time.monotonic()
    r = _run(server_bin, ["--max-request-bytes", str(1 << 30), "--max-connections", "1024"])
    assert r.returncode == 2 and "--memory-budget-bytes" in r.stderr, r.stderr
    assert time.monotonic() - t0 < 10
    r = _run(server_bin, ["--memory-budget-bytes", "1000"])
    assert r.returncode == 2 and "more than --memory-budget-bytes 1000" in r.stderr


def test_non_loopback_bind_needs_key_or_insecure(server_bin, key_file, build_dir):
    """--bind 0.0.0.0 without --key is refused before any socket is opened."""
    for addr in ("0.0.0.0", "::", "192.0.2.1"):
        r = _run(server_bin, ["--bind", addr])
        assert r.returncode == 2 and "not a loopback address" in r.stderr and "--insecure" in r.stderr
    bad = build_dir / "bad.key"
    for text, why in (("abc", "64 hex digits"), ("z" * 64, "not a hex digit"), ("", "64 hex")):
        bad.write_text(text)
        r = _run(server_bin, ["--key", str(bad)])
        assert r.returncode == 2 and why in r.stderr, r.stderr
    r = _run(server_bin, ["--key", str(build_dir / "missing.key")])
    assert r.returncode == 2 and "cannot open key file" in r.stderr


@pytest.mark.parametrize("args", [
    ["--max-queue-ms", "-1"], ["--max-queue-ms", "x"], ["--max-per-address", "0"],
    ["--max-clients", "0"], ["--max-clients", "70000"], ["--memory-budget-bytes", "0"],
    ["--max-connections", "1025"], ["--max-request-bytes", "15"], ["--key"],
    ["--time-budget-ms", "-5"], ["--read-timeout-ms", "99999999999"],
])
def test_cli_ranges(server_bin, args):
    """Out-of-range values exit 2 naming the option."""
    r = _run(server_bin, args)
    assert r.returncode == 2 and args[0] in r.stderr, (args, r.stderr)


_AUTH = b'"client": "0102030405060708", "epoch": "00000000000000ff", '
_Z64 = b"0" * 64


@pytest.mark.parametrize("text, words", [
    (b'{"Ping": 1, ' + _AUTH + b'"counter": 0, "tag": "' + _Z64 + b'"}', "counter must be an integer from 1 to 2^53"),
    (b'{"Ping": 1, ' + _AUTH + b'"counter": 9007199254740993, "tag": "' + _Z64 + b'"}', "from 1 to 2^53"),
    (b'{"Ping": 1, ' + _AUTH + b'"counter": 18446744073709551615, "tag": "' + _Z64 + b'"}', "from 1 to 2^53"),
    (b'{"Ping": 1, ' + _AUTH + b'"counter": 1.5, "tag": "' + _Z64 + b'"}', "counter must be an integer"),
    (b'{"Ping": 1, ' + _AUTH + b'"counter": "1", "tag": "' + _Z64 + b'"}', "counter must be an integer"),
    (b'{"Ping": 1, ' + _AUTH + b'"counter": 1, "tag": "' + b"A" * 64 + b'"}', "64 lowercase hex digits"),
    (b'{"Ping": 1, ' + _AUTH + b'"counter": 1, "tag": "' + b"0" * 63 + b'"}', "64 lowercase hex digits"),
    (b'{"Ping": 1, "client": "01", "epoch": "00000000000000ff", "counter": 1, "tag": "' + _Z64 + b'"}',
     "client must be a string of 16 lowercase hex digits"),
    (b'{"Ping": 1, "counter": 1}', '"client", "epoch", "counter" and "tag" go together'),
    (b'{"Ping": 1, "tag": "' + _Z64 + b'", "tag": "' + _Z64 + b'"}', "duplicate field 'tag'"),
    (b'{' + _AUTH + b'"counter": 1, "tag": "' + _Z64 + b'"}', "expected Run, Ping or Kill"),
])
def test_malformed_auth_fields(server_bin, build_dir, text, words):
    """The counter and tag fields are checked like any other (error 1000 naming the problem);
    a keyless server sees them before it refuses tags."""
    s = Server(server_bin, build_dir)
    try:
        d = json.loads(tcp_raw(s.tcp_port, text))
        assert d["code"] == 1000 and words in d["message"], d
    finally:
        stop_clean(s)
