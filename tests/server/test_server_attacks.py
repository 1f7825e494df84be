"""The server under the attacks of issue 20, over real loopback sockets with the fake solver
(tests/c/fake_solver.c): a flood of 1 MiB TCP requests against UDP latency, a spoofed-source
reflection loop (raw socket), replays from another source and after a restart (a captured Kill
included), counters at and beyond their range and a fast clock, two clients on one host, a
second bind of the UDP port, and key files a careless operator might leave. Every loop is
bounded in count and time; servers bind loopback only.
"""

import errno
import json
import os
import socket
import statistics
import struct
import subprocess
import threading
import time

import pytest

from codegen.client import (CODE_AUTH, CODE_EPOCH, TcpClient, UdpClient, read_key_file,
                            udp_sign, udp_verify)
from codegen.errors import CodegenError
from support.fake_server import (HOST, SERVER_SOURCES, Server, compile_program, decode_reply, free_port_pair,
                                 tcp_raw, udp_header, udp_solve_msg)
from support.signing import KEY, KEY_HEX, Signer, sign_doc, stop_clean


@pytest.fixture(scope="module")
def build_dir(tmp_path_factory):
    """A temporary directory for the servers and key files of this module."""
    return tmp_path_factory.mktemp("server_attacks")


@pytest.fixture(scope="module")
def fast_bin(build_dir):
    """The fake-solver server without sanitizers, for latency figures."""
    exe = build_dir / "fake_server_fast"
    compile_program(exe, SERVER_SOURCES, sanitize=False)
    return exe


@pytest.fixture(scope="module")
def key_file(build_dir):
    """A key file holding KEY (mode 0600)."""
    p = build_dir / "server.key"
    p.write_text(KEY_HEX + "\n")
    p.chmod(0o600)
    return p


def _cpu_seconds(pid):
    """User + system CPU time of a process, from /proc."""
    fields = open("/proc/%d/stat" % pid).read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _stopped_line(server):
    """The server's final statistics line (after stop)."""
    return [l for l in server.out_path.read_text().splitlines() if l.startswith("stopped")][-1]


# ---------------------------------------------------------------- 1. fair polling

def _big_request(size):
    """A JSON Run request of about size bytes: far too many parameters."""
    n = (size - 40) // 4
    return b'{"Run":{"parameter":[' + b",".join([b"1.0"] * n) + b"]}}"


def _udp_round_trips(client, count, p=(1.0, 2.0, 3.0)):
    """count UDP solves, one after the other: their round trips in ms and their statuses."""
    out, kinds = [], []
    for _ in range(count):
        t0 = time.perf_counter()
        r = client.solve(list(p), initial_guess=[0, 0, 0, 0])
        out.append((time.perf_counter() - t0) * 1e3)
        kinds.append(r.exit_status)
    return out, kinds


@pytest.mark.parametrize("keyed", [False, True], ids=["no key", "key"])
def test_flood_of_1mib_tcp_requests_does_not_delay_udp(fast_bin, build_dir, key_file, keyed):
    """Four clients send 1 MiB requests back to back (unsigned ones on a keyed server): UDP
    solves keep their quiet latency (the median within a margin of the quiet median; on the
    previous main they waited 860-910 ms, and with a key were refused as stale), none is stale,
    and the flood is served meanwhile."""
    # a generous queueing bound: the verdict is about the flood, not the machine's scheduler
    args = (["--key", str(key_file)] if keyed else []) + ["--max-queue-ms", "1000"]
    s = Server(fast_bin, build_dir, args)
    flood_served = [0]
    stop = threading.Event()
    try:
        c = UdpClient(HOST, s.udp_port, timeout=2.0, key=KEY if keyed else None)
        c.solve([1, 2, 3])  # learns the epoch with a key
        quiet, _ = _udp_round_trips(c, 40)
        big = _big_request(1024 * 1024 - 64)
        assert len(big) <= 1024 * 1024

        def flood():
            while not stop.is_set():
                try:
                    reply = tcp_raw(s.tcp_port, big, timeout=5.0)
                except OSError:
                    continue
                if reply:
                    d = json.loads(reply)
                    assert d["code"] == (CODE_AUTH if keyed else 3003), d
                    flood_served[0] += 1

        threads = [threading.Thread(target=flood) for _ in range(4)]
        for t in threads:
            t.start()
        t_end = time.monotonic() + 10.0
        while flood_served[0] < 4 and time.monotonic() < t_end:
            time.sleep(0.02)  # the flood is under way
        loaded, statuses = _udp_round_trips(c, 60)
        served_during = flood_served[0]
        stop.set()
        for t in threads:
            t.join(timeout=20)
        c.close()
    finally:
        stop.set()
        stop_clean(s)
    q, m = statistics.median(quiet), statistics.median(loaded)
    print(f"UDP solve round trip: quiet median {q:.3f} ms, under the flood median {m:.3f} ms, "
          f"max {max(loaded):.1f} ms; {served_during} flood requests served meanwhile")
    assert all(st == "Converged" for st in statuses)  # none refused as stale (1002 would raise)
    assert served_during >= 4
    # generous against scheduling noise on a shared machine, far below the 860 ms of before
    assert m <= q + 25.0, (q, m)


def test_keyed_server_checks_the_tag_before_the_parse(server_bin, build_dir, key_file):
    """An unsigned (or wrongly signed) malformed request on a keyed server is refused for its
    tag, not for its syntax: the body is not parsed."""
    s = Server(server_bin, build_dir, ["--key", str(key_file)])
    try:
        d = json.loads(tcp_raw(s.tcp_port, b'{"Run": {"parameter": [1, 2 3]}}'))
        assert d["code"] == CODE_AUTH and "authentication required" in d["message"], d
        bad = b'{"Run": {"parameter": [1, 2 3]}, "tag": "' + b"0" * 64 + b'"}'
        d = json.loads(tcp_raw(s.tcp_port, bad))
        assert d["code"] == CODE_AUTH and d["message"] == "authentication failed: wrong tag", d
    finally:
        stop_clean(s)


# ---------------------------------------------------------------- 2. no reflection

def _raw_udp(src_port, dst_port, payload, src="127.0.0.1", dst="127.0.0.1"):
    """Send one UDP datagram with a forged source over a raw IPv4 socket (needs root)."""
    udp_len = 8 + len(payload)
    udp = struct.pack("!HHHH", src_port, dst_port, udp_len, 0) + payload  # checksum 0: none
    ip = struct.pack("!BBHHHBBH4s4s", 0x45, 0, 20 + udp_len, 0, 0, 64, socket.IPPROTO_UDP, 0,
                     socket.inet_aton(src), socket.inet_aton(dst))
    with socket.socket(socket.AF_INET, socket.SOCK_RAW, socket.IPPROTO_RAW) as r:
        r.setsockopt(socket.IPPROTO_IP, socket.IP_HDRINCL, 1)
        r.sendto(ip + udp, (dst, 0))


def _can_spoof():
    try:
        socket.socket(socket.AF_INET, socket.SOCK_RAW, socket.IPPROTO_RAW).close()
        return True
    except PermissionError:
        return False


@pytest.mark.skipif(not _can_spoof(), reason="a forged source address needs a raw socket (root)")
@pytest.mark.parametrize("keyed", [False, True], ids=["no key", "key"])
def test_spoofed_source_starts_no_loop(server_bin, build_dir, key_file, keyed):
    """Datagrams whose source is the server's own port, or a second server's port, start no
    exchange: each server spends almost no CPU in the next 2 s (under 0.05 s; the previous main,
    on this loaded machine, spent 0.35-0.64 s and 0.11-0.28 s in the same test, bouncing error
    replies for as long as it ran), and both still serve."""
    args = ["--key", str(key_file)] if keyed else []
    a = Server(server_bin, build_dir, args)
    b = Server(server_bin, build_dir, args)
    try:
        junk = [b"x" * 40, udp_header(7, 5) + b"\0" * 40, udp_solve_msg(3, [1, 2]),
                udp_header(0x8F, 0) + struct.pack("<IHH", 1000, 0, 0)]
        cpu0 = (_cpu_seconds(a.pid), _cpu_seconds(b.pid))
        for k in range(50):
            msg = junk[k % len(junk)]
            _raw_udp(a.udp_port, a.udp_port, msg)   # from itself
            _raw_udp(b.udp_port, a.udp_port, msg)   # from the other server
        time.sleep(2.0)
        used = (_cpu_seconds(a.pid) - cpu0[0], _cpu_seconds(b.pid) - cpu0[1])
        print(f"CPU in the 2 s after 100 spoofed datagrams: {used[0]:.2f} s and {used[1]:.2f} s")
        assert used[0] < 0.05 and used[1] < 0.05, used
        for srv in (a, b):
            c = UdpClient(HOST, srv.udp_port, timeout=2.0, key=KEY if keyed else None)
            assert list(c.solve([1, 2, 3], initial_guess=[0, 0, 0, 0]).solution) == [1, 2, 3, 3]
            c.close()
    finally:
        stop_clean(a)
        stop_clean(b)
    # a counted what it did not answer: at least the 50 from its own port
    dropped = int(_stopped_line(a).split(", ")[-1].split()[0])
    assert dropped >= 50, _stopped_line(a)


def test_replies_are_never_answered(server_bin, build_dir):
    """A datagram that is a reply of this protocol (type with bit 7 set: solve reply, pong,
    error) gets no answer, whatever else it holds; a request still does."""
    s = Server(server_bin, build_dir)
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as u:
            u.settimeout(0.3)
            for kind in (0x81, 0x82, 0x8F, 0xFF):
                u.sendto(udp_header(kind, 9) + b"\0" * 24, (HOST, s.udp_port))
                with pytest.raises(socket.timeout):
                    u.recv(65536)
            u.sendto(udp_header(2, 10), (HOST, s.udp_port))
            assert decode_reply(u.recv(65536))["kind"] == "pong"
    finally:
        stop_clean(s)


def test_error_replies_rate_limited_per_source(server_bin, build_dir):
    """Malformed datagrams from one source get at most the burst of error replies (32) and the
    rate after it (100 per second); another source is still answered at once."""
    s = Server(server_bin, build_dir)
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as u:
            u.bind(("127.0.0.1", 0))
            t0 = time.monotonic()
            for _ in range(300):
                u.sendto(b"junk", (HOST, s.udp_port))
            u.settimeout(0.5)
            got, last = 0, t0
            try:
                while True:
                    u.recv(65536)
                    got += 1
                    last = time.monotonic()
            except socket.timeout:
                pass
        allowed = 32 + 100 * (last - t0) + 2
        print(f"error replies to 300 malformed datagrams sent at once: {got} "
              f"(at most {allowed:.0f} in the {last - t0:.3f} s they took)")
        assert 32 <= got <= allowed, (got, allowed)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as v:
            v.bind(("127.0.0.9", 0))
            v.settimeout(2.0)
            v.sendto(b"junk", (HOST, s.udp_port))
            assert decode_reply(v.recv(65536))["code"] == 1000
    finally:
        stop_clean(s)


# ---------------------------------------------------------------- 3. replay-proof

@pytest.fixture
def killable(server_bin, build_dir, key_file):
    """A keyed server that allows Kill (a fresh one per test)."""
    s = Server(server_bin, build_dir, ["--key", str(key_file), "--allow-kill"])
    yield s
    if s.proc.poll() is None:
        stop_clean(s)
    else:
        s.stop()


def test_captured_datagram_refused_from_other_sources(killable):
    """A captured signed UDP request is solved once; replayed from 20 other ports, or from
    other addresses, it is not (no reply), and its client's warm start does not move. A
    request captured before delivery is not taken from another source either."""
    a = Signer(killable)
    a.learn()
    captured = a.sign(udp_solve_msg(1, [1, 2, 4]))
    assert udp_verify(KEY, a.call(captured)) is not None
    answered = 0
    for k in range(20):
        src = "127.0.0.%d" % (20 + k % 3)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as u:
            u.bind((src, 0))
            u.settimeout(0.15)
            u.sendto(captured, (HOST, killable.udp_port))
            try:
                u.recv(65536)
                answered += 1
            except socket.timeout:
                pass
    assert answered == 0
    undelivered = a.sign(udp_solve_msg(2, [9, 9, 9]))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as u:
        u.settimeout(0.3)
        u.sendto(undelivered, (HOST, killable.udp_port))
        with pytest.raises(socket.timeout):
            u.recv(65536)
    # nothing of it was solved: a's warm start is still (1, 2, 4, 3) shifted, (4, 3, 4, 3)
    assert a.solve([1, 2, 4])["cost"] == 10.0
    a.close()


def test_captured_tcp_request_refused_from_other_addresses(killable):
    """A captured signed TCP request is solved once; from 5 other addresses it is refused."""
    a = Signer(killable, source="127.0.0.30")
    d, v = a.tcp({"Ping": 1}, epoch=0)
    a.epoch = v[1]
    a.counter += 1
    captured = sign_doc(KEY, b'{"Run":{"parameter":[9,9,9]}}', a.client, a.epoch, a.counter)
    with socket.create_connection((HOST, killable.tcp_port), source_address=("127.0.0.30", 0)) as s:
        s.sendall(captured)
        s.shutdown(socket.SHUT_WR)
        assert json.loads(b"".join(iter(lambda: s.recv(65536), b""))).get("cost") == 343.0
    for k in range(5):
        with socket.create_connection((HOST, killable.tcp_port),
                                      source_address=("127.0.0.%d" % (31 + k), 0)) as s:
            s.sendall(captured)
            s.shutdown(socket.SHUT_WR)
            d = json.loads(b"".join(iter(lambda: s.recv(65536), b"")))
        assert d["code"] == CODE_AUTH and "another address" in d["message"], d
    a.close()


def test_captured_kill_works_at_most_once(server_bin, build_dir, key_file):
    """A captured signed Kill stops the server once; after a restart the same bytes are
    refused (another epoch: a signed 1004) and the server keeps running; so is a captured UDP
    request of the first run."""
    args = ["--key", str(key_file), "--allow-kill"]
    s = Server(server_bin, build_dir, args)
    a = Signer(s, source="127.0.0.50")
    a.learn()
    captured_udp = a.sign(udp_solve_msg(1, [1, 2, 3]))
    assert udp_verify(KEY, a.call(captured_udp)) is not None
    a.counter += 1
    kill = sign_doc(KEY, b'{"Kill":1}', a.client, a.epoch, a.counter)

    def send_kill(port):
        with socket.create_connection((HOST, port), source_address=("127.0.0.50", 0)) as c:
            c.sendall(kill)
            c.shutdown(socket.SHUT_WR)
            return b"".join(iter(lambda: c.recv(65536), b""))

    assert send_kill(s.tcp_port) == b""
    s.proc.wait(timeout=10)
    assert s.proc.returncode == 0 and "(Kill request)" in _stopped_line(s)
    s.stop()
    for run in range(2):
        s = Server(server_bin, build_dir, args)
        try:
            for _ in range(3):
                d = json.loads(send_kill(s.tcp_port))
                assert d["code"] == CODE_EPOCH, d
            assert s.proc.poll() is None
            a.server = s
            v = udp_verify(KEY, a.call(captured_udp))
            assert v is not None and decode_reply(v[3])["code"] == CODE_EPOCH
            assert TcpClient(HOST, s.tcp_port, key=KEY).ping(3) == 3
        finally:
            stop_clean(s)
    a.close()


def test_counters_at_their_range_and_a_fast_clock(server_bin, build_dir, key_file):
    """UDP: 2^53 is taken, 2^53 + 1 and 2^64 - 1 are refused (a signed 1003); a client at 2^53,
    or with a clock 60 s fast, locks out no one but itself. JSON: 2^53 is taken as the integer
    it is, 2^53 + 1 (9007199254740993, which a double rounds to 2^53) and 2^64 - 1 refused."""
    s = Server(server_bin, build_dir, ["--key", str(key_file)])
    try:
        top = Signer(s)
        top.learn()
        assert top.solve([1, 2, 3], counter=2 ** 53)["kind"] == "solve"
        for bad in (2 ** 53 + 1, 2 ** 64 - 1):
            v = udp_verify(KEY, top.call(top.sign(udp_solve_msg(1, [1, 2, 3]), counter=bad)))
            assert v is not None and v[2] == bad
            d = decode_reply(v[3])
            assert d["code"] == CODE_AUTH and "out of range" in d["message"], d
        fast = Signer(s, source="127.0.0.60")
        fast.learn()
        fast.counter = time.time_ns() // 1000 + 60 * 10 ** 6
        assert fast.solve([1, 2, 3])["kind"] == "solve"
        # new clients with ordinary counters are served at once
        for k in range(3):
            c = UdpClient(HOST, s.udp_port, timeout=2.0, key=KEY)
            assert c.solve([1, 2, 3]).exit_status == "Converged"
            c.close()
        t = TcpClient(HOST, s.tcp_port, key=KEY)
        assert t.ping(2) == 2
        # the fast client itself cannot go back below its own counter (beyond the window)
        assert fast.solve([1, 2, 3], counter=time.time_ns() // 1000) is None
        # JSON counters
        j = Signer(s, source="127.0.0.61")
        d, v = j.tcp({"Ping": 1}, epoch=0)
        j.epoch = v[1]
        d, v = j.tcp({"Ping": 5}, counter=2 ** 53)
        assert d["Pong"] == 5 and v[2] == 2 ** 53
        for bad in (2 ** 53 + 1, 2 ** 64 - 1):
            d, _ = j.tcp({"Ping": 5}, counter=bad)
            assert d["code"] == CODE_AUTH and "from 1 to 2^53" in d["message"], d
        assert TcpClient(HOST, s.tcp_port, key=KEY).ping(4) == 4
        top.close(), fast.close(), j.close()
    finally:
        stop_clean(s)


def test_evicted_client_is_no_floor_and_its_datagrams_stay_replays(server_bin, build_dir, key_file):
    """With a table of 4 clients: a client at 2^53 is evicted by 4 others, and new clients are
    not held below its counter; its captured datagrams do not come back (the epoch moved on:
    a signed 1004, nothing solved); one old datagram replayed from 64 sources evicts no one."""
    s = Server(server_bin, build_dir, ["--key", str(key_file), "--max-clients", "4"])
    try:
        old = Signer(s, source="127.0.0.70")
        old.learn()
        captured = old.sign(udp_solve_msg(1, [1, 2, 3]), counter=2 ** 53 - 10)
        assert udp_verify(KEY, old.call(captured)) is not None
        others = []
        for k in range(4):
            o = Signer(s, source="127.0.0.%d" % (71 + k))
            o.learn()
            assert o.solve([1, 2, 3])["kind"] == "solve"
            others.append(o)
        # old was evicted; its captured datagram is from an earlier epoch now
        old.sock.close()
        old.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        old.sock.bind(("127.0.0.70", 0))
        v = udp_verify(KEY, old.call(captured))
        assert v is not None and decode_reply(v[3])["code"] == CODE_EPOCH
        # a legitimate client's warm start survives one old datagram replayed from 64 sources
        keep = others[-1]
        assert keep.solve([1, 2, 4])["kind"] == "solve"
        for k in range(64):
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as u:
                u.bind(("127.0.1.%d" % (1 + k), 0))
                u.sendto(captured, (HOST, s.udp_port))
        assert keep.solve([1, 2, 4])["cost"] == 10.0  # warm: (4, 3, 4, 3) from its own last plan
        for o in others:
            o.close()
        old.close()
    finally:
        stop_clean(s)


def test_two_clients_on_one_host_never_refuse_each_other(server_bin, build_dir, key_file):
    """Two TcpClients and two UdpClients on one host, in threads, 40 requests each: none is
    refused (on the previous main 4-11% of the TCP requests got 1003)."""
    s = Server(server_bin, build_dir, ["--key", str(key_file)])
    errors, done = [], []
    try:
        clients = [TcpClient(HOST, s.tcp_port, key=KEY, timeout=10.0) for _ in range(2)] + \
                  [UdpClient(HOST, s.udp_port, key=KEY, timeout=5.0) for _ in range(2)]

        def run(c):
            for k in range(40):
                try:
                    r = c.solve([1.0, 2.0, float(k % 5)], initial_guess=[0, 0, 0, 0])
                    assert list(r.solution) == [1.0, 2.0, float(k % 5), 3.0]
                    done.append(1)
                except (CodegenError, AssertionError) as e:
                    errors.append(repr(e))

        threads = [threading.Thread(target=run, args=(c,)) for c in clients] + \
                  [threading.Thread(target=run, args=(clients[0],))]  # one client, two threads
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=120)
    finally:
        stop_clean(s)
    assert not errors, errors[:5]
    assert len(done) == 5 * 40


# ---------------------------------------------------------------- 4. the port is the server's

def test_second_bind_of_the_udp_port_fails(server_bin, build_dir):
    """While the server runs, no other socket can bind its UDP port, not even one asking for
    SO_REUSEADDR; a second server on the port fails to start (exit 1)."""
    s = Server(server_bin, build_dir)
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as u:
            u.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            with pytest.raises(OSError) as e:
                u.bind((HOST, s.udp_port))
            assert e.value.errno == errno.EADDRINUSE
        r = subprocess.run([str(server_bin), "--tcp", "0", "--udp", str(s.udp_port)],
                           capture_output=True, text=True, timeout=20)
        assert r.returncode == 1 and "cannot bind udp" in r.stderr, r.stderr
        c = UdpClient(HOST, s.udp_port, timeout=2.0)
        assert c.ping()["name"] == "fake"
        c.close()
    finally:
        stop_clean(s)


# ---------------------------------------------------------------- 6. key files

def _start(server_bin, key_path):
    """Start the server with this key file, expecting a refusal (a server that starts is
    stopped after 3 s, and the test fails on its exit code)."""
    port = free_port_pair()[0]
    try:
        return subprocess.run([str(server_bin), "--tcp", "0", "--udp", str(port), "--key",
                               str(key_path)], capture_output=True, text=True, timeout=3)
    except subprocess.TimeoutExpired as e:
        return subprocess.CompletedProcess(e.cmd, 0, "", "started with the key file")


@pytest.mark.parametrize("mode, words", [(0o666, "writable by others"), (0o620, "writable by its group"),
                                         (0o602, "writable by others")])
def test_key_file_writable_by_others_refused(server_bin, build_dir, mode, words):
    """A key file others (or the group) may write is refused, naming the file, by the server
    and by the Python client's read_key_file."""
    p = build_dir / ("mode_%o.key" % mode)
    p.write_text(KEY_HEX + "\n")
    p.chmod(mode)
    r = _start(server_bin, p)
    assert r.returncode == 2 and words in r.stderr and str(p) in r.stderr, r.stderr
    with pytest.raises(CodegenError, match="writable by"):
        read_key_file(p)


@pytest.mark.parametrize("text", ["00" * 32, "ff" * 32, "ab" * 32, "0123456789abcdef" * 4,
                                  "0001020304050600" * 4])
def test_weak_keys_refused(server_bin, build_dir, text):
    """An all-zero key, one byte repeated, or a short pattern repeated: refused as weak."""
    p = build_dir / "weak.key"
    p.write_text(text + "\n")
    p.chmod(0o600)
    r = _start(server_bin, p)
    assert r.returncode == 2 and "weak key" in r.stderr and str(p) in r.stderr, r.stderr
    with pytest.raises(CodegenError, match="weak key"):
        read_key_file(p)


def test_key_file_whitespace_around_the_digits(server_bin, build_dir):
    """Whitespace around the digits is ignored as the spec says (200 spaces, tabs, newlines);
    inside them, or more than 4096 bytes in all, it is refused."""
    p = build_dir / "padded.key"
    for text in (" " * 200 + KEY_HEX + " " * 200 + "\n", "\n\t" + KEY_HEX + "\r\n\n",
                 KEY_HEX.upper()):
        p.write_text(text)
        p.chmod(0o600)
        s = Server(server_bin, build_dir, ["--key", str(p)])
        c = UdpClient(HOST, s.udp_port, timeout=2.0, key=read_key_file(p))
        assert c.ping()["name"] == "fake"
        c.close()
        stop_clean(s)
    for text, words in ((KEY_HEX[:32] + " " + KEY_HEX[32:], "characters"),
                        (" " * 5000 + KEY_HEX, "too long")):
        p.write_text(text)
        r = _start(server_bin, p)
        assert r.returncode == 2 and words in r.stderr and str(p) in r.stderr, r.stderr
        with pytest.raises(CodegenError):
            read_key_file(p)
