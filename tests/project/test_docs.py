"""Every command in the repository's documents works as written (after ``make demo``).

The commands are collected from every tracked Markdown file: shell blocks (```sh), indented
blocks and inline code that start with a program (``make``, ``python``, ``pip``, ``cargo``, a
generated server, ...). Optional parts (``[--seed N]``) are tried left out and put in, and each
alternative of ``a|b|c`` is tried once; placeholders (``DIR``, ``N``, ``URL``, ...) get values.
``python`` is the virtual environment's Python (README: "Install, demo, test"), the flagship's
folder is the one the tests build, and the documented ports are replaced by free ones.

How each command is checked:

* run as written: ``python -m codegen build ...`` (into a temporary folder), ``python
  my_problem.py`` (the README's example), ``python -m sim run ...`` (cut to a second of flight by
  ``--max-time 1``, solvers built in a temporary folder), the flagship server with its documented
  options, the one-line clients of docs/PROTOCOL.md against it (their output must be what the
  document says they print), ``cargo run ... mpcsolve`` against it, ``pip wheel``;
* ``make TARGET``: ``make -n`` (the targets build and run for minutes; ``make test`` runs this);
* ``pip install .``: ``pip install --dry-run`` (the wheel is installed for real by
  tests/codegen/test_package.py); long studies (``sim demo|sweep|beyond``) and benchmarks: their command
  lines are parsed by the programs' own argument parsers (or ``--help``);
* commands that are not to be run (``pip install codegen``, the documented wrong package) or are
  run by another test are listed in NOT_RUN with the reason.

A command that none of these rules covers fails the test, so a new command in the docs needs a
rule here.
"""
from __future__ import annotations

import itertools
import json
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional

import pytest

from support import ROOT, flagship_instances
from support.docs import PLACEHOLDERS, Command, copy_sources, doc_commands, readme_example, variants

#: commands shown in the docs that are not to be run here, and why
NOT_RUN = {
    "pip install codegen": "the README names it as the unrelated PyPI package",
    "cargo test": "run by tests/clients/test_client_rust.py (the crate's tests)",
    "cargo build --release -p ...": "bench/open/README.md describes what bench/open/build_open.py runs (make bench-open)",
}


class Context:
    """The flagship, a server on free ports, a temporary folder."""

    def __init__(self, flagship_folder: Path, tmp: Path):
        self.folder = flagship_folder
        self.tmp = tmp
        self.tcp, self.udp = self._free(socket.SOCK_STREAM), self._free(socket.SOCK_DGRAM)
        self.proc: Optional[subprocess.Popen] = None
        self.track: Optional[tuple] = None
        self.count = 0

    @staticmethod
    def _free(kind: int) -> int:
        with socket.socket(socket.AF_INET, kind) as s:
            s.bind(("127.0.0.1", 0))
            return s.getsockname()[1]

    def fresh(self, name: str) -> Path:
        self.count += 1
        d = self.tmp / f"{name}{self.count}"
        d.mkdir()
        return d

    def ports(self, text: str) -> str:
        return text.replace("8333", str(self.tcp)).replace("8334", str(self.udp))

    def start_server(self, args: List[str]) -> subprocess.Popen:
        log = self.fresh("server") / "out.txt"
        with open(log, "w") as fh:
            p = subprocess.Popen(args, stdout=fh, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and p.poll() is None:
            if "listening udp" in log.read_text() or ("--udp" in args and args[args.index("--udp") + 1] == "0"):
                return p
            time.sleep(0.02)
        raise AssertionError(f"{' '.join(args)}: did not start: {log.read_text()}")

    def server(self) -> None:
        """The flagship server on the free ports (for the clients in the docs)."""
        if self.proc is None or self.proc.poll() is not None:
            self.proc = self.start_server([str(self.folder / "uav_nav_server"), "--bind", "127.0.0.1",
                                           "--tcp", str(self.tcp), "--udp", str(self.udp), "--quiet",
                                           "--time-budget-ms", "0"])

    def track_server(self) -> int:
        """The tracking NMPC's server (the APFs' solver, built by the simulator); its UDP port."""
        if self.track is None:
            from sim.solvers import ensure_solver
            folder = ensure_solver("track", self.tmp / "sim_generated")
            port = self._free(socket.SOCK_DGRAM)
            self.track = (self.start_server([str(folder / "uav_track_server"), "--bind", "127.0.0.1", "--tcp", "0",
                                             "--udp", str(port), "--quiet"]), port)
        return self.track[1]

    def stop(self) -> None:
        for p in (self.proc, self.track[0] if self.track else None):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)
                p.wait(10)


def _run(args, cwd=ROOT, timeout=600, env=None, stdin=None, shell=False) -> subprocess.CompletedProcess:
    return subprocess.run(args if shell else [str(a) for a in args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, env=env, stdin=stdin, shell=shell)


def _ok(r: subprocess.CompletedProcess, what: str) -> None:
    assert r.returncode == 0, f"{what}: exit {r.returncode}\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}"


def _python_env() -> Dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


#: targets of a generated folder's Makefile (docs/DESIGN.md), not of the repository's
FOLDER_TARGETS = ("make lib", "make all")


def check_make(cmd: Command, ctx: Context) -> str:
    if cmd.text in FOLDER_TARGETS:  # in the flagship's folder, where codegen.build runs them
        _ok(_run(["make", "-n", cmd.text.split()[1]], cwd=ctx.folder, timeout=120), f"{cmd.text} ({cmd.source})")
        return "make -n"
    for v in variants(cmd.text):
        args = [a for a in v[1:] if not a.endswith("=...")]
        _ok(_run(["make", "-n", *args], timeout=120), f"make -n {' '.join(args)} ({cmd.source})")
    return "make -n"


def check_pip(cmd: Command, ctx: Context) -> str:
    args = shlex.split(cmd.text)
    src = copy_sources(ctx.fresh("src"))
    if args[:2] == ["pip", "install"] and args[2].startswith((".", "mpc-codegen[")):
        # the package with an extra, as the messages of a feature without it name it: from these sources
        target = str(src) + args[2][1 if args[2].startswith(".") else len("mpc-codegen"):]
        r = _run([sys.executable, "-m", "pip", "install", "--dry-run", "--no-index", "--no-build-isolation", target],
                 cwd=src, timeout=300)
        _ok(r, cmd.text)
        assert "Would install mpc-codegen-" in r.stdout, r.stdout
        return "pip --dry-run"
    if args[:2] == ["pip", "wheel"]:
        assert args[-1] == "." and "-w" in args, cmd.text
        r = _run([sys.executable, "-m", *args[:-1], "--no-build-isolation", "."], cwd=src, timeout=300)
        _ok(r, cmd.text)
        assert list((src / args[args.index("-w") + 1]).glob("mpc_codegen-*.whl")), r.stdout
        return "run"
    raise AssertionError(f"no rule for {cmd.text!r}")


def _fill(v: List[str], ctx: Context, out: Path) -> List[str]:
    r = []
    for a in v:
        if a in PLACEHOLDERS:
            a = PLACEHOLDERS[a]
        elif a == "DIR":
            a = str(out)
        elif a == "URL":
            a = f"udp://127.0.0.1:{ctx.udp}"
        r.append(a)
    return r


def check_python(cmd: Command, ctx: Context) -> str:
    text = ctx.ports(cmd.text)
    if text.startswith(("python3 -c", ".venv/bin/python -c")):
        ctx.server()
        args = shlex.split(text)
        args[0] = shutil.which("python3") or sys.executable if args[0] == "python3" else sys.executable
        r = _run(args, timeout=60)
        _ok(r, cmd.text)
        assert cmd.prints is not None, f"{cmd.source}: say what {cmd.text!r} prints"
        assert r.stdout.strip() == cmd.prints, (r.stdout, cmd.prints)
        return "run"
    m = re.fullmatch(r"python (bench/\S+\.py)((?: --[a-z-]+)*)", text)
    if m:
        r = _run([sys.executable, m.group(1), "--help"], env=_python_env(), timeout=120)
        _ok(r, cmd.text)
        for opt in m.group(2).split():  # every option the docs use is the script's own
            assert opt in r.stdout, (opt, r.stdout)
        return "--help"
    if text == "python my_problem.py":
        d = ctx.fresh("user")
        (d / "my_problem.py").write_text(readme_example())
        r = _run([sys.executable, "my_problem.py"], cwd=d, env=_python_env())
        _ok(r, cmd.text)
        assert re.search(r"^\w+ \[[^\]]*\] \S+ \S+ \S+$", r.stdout, re.M), r.stdout
        assert (d / "generated" / "cart" / "manifest.json").exists()
        return "run"
    if text.startswith("python -m codegen examples"):
        d = ctx.fresh("examples")  # run where the user would: a folder of their own
        r = _run([sys.executable, *shlex.split(text)[1:]], cwd=d, env=_python_env())
        _ok(r, cmd.text)
        if "--copy" in text:
            name = shlex.split(text)[shlex.split(text).index("--copy") + 1]
            assert (d / f"{name}.py").read_text() == (ROOT / "examples" / f"{name}.py").read_text()
        else:
            assert re.search(r"^uav_nav\s+The flagship", r.stdout, re.M), r.stdout
        return "run"
    if text.startswith("python -m codegen build"):
        if text.endswith(" ..."):
            _ok(_run([sys.executable, "-m", "codegen", "build", "--help"], env=_python_env()), cmd.text)
            return "--help"
        for v in variants(text):
            d = ctx.fresh("build")
            if "my_problem.py" in v:
                (d / "my_problem.py").write_text(readme_example())
                cwd = d
            else:
                cwd = ROOT
            if "--tuning" in v:
                # a tuning file the docs name under generated/ (a study's best.toml): one of that format
                i = v.index("--tuning") + 1
                if v[i].startswith("generated/") and not (ROOT / v[i]).exists():
                    v = v[:i] + [str(ROOT / "examples" / "uav_nav.tuning.toml")] + v[i + 1:]
            r = _run([sys.executable, *v[1:], "--out", d / "generated"], cwd=cwd, env=_python_env())
            _ok(r, " ".join(v))
            assert "codegen: wrote" in r.stdout, r.stdout
        return "run"
    if text.startswith("python -m sim"):
        from sim.cli import _parser  # the simulator's own command line
        v_all = variants(text)
        if len(v_all[0]) == 3:  # `python -m sim`: the program itself
            _ok(_run([sys.executable, "-m", "sim", "--help"], env=_python_env()), cmd.text)
            return "--help"
        for v in v_all:
            out = ctx.fresh("sim")
            argv = _fill(v[3:], ctx, out)
            _parser().parse_args(argv)  # raises SystemExit on an unknown option or value
            if argv[0] == "run":
                if "--server" in argv:
                    ctx.server()
                    if argv[argv.index("--controller") + 1] not in ("nmpc", "nmpc-static", "nmpc+guide"):
                        # the documented server is the flagship's; the APFs' solver is uav_track: refused, naming both
                        r = _run([sys.executable, "-m", "sim", *argv, "--max-time", "1", "--generated",
                                  ctx.tmp / "sim_generated", "--no-progress"], env=_python_env())
                        assert r.returncode != 0 and "serves 'uav_nav'; this controller needs 'uav_track'" in r.stderr, \
                            r.stderr[-2000:]
                        argv[argv.index("--server") + 1] = f"udp://127.0.0.1:{ctx.track_server()}"
                argv = [a if not a.startswith("scenarios/") else str(ROOT / a) for a in argv]
                r = _run([sys.executable, "-m", "sim", *argv, "--max-time", "1", "--generated",
                          ctx.tmp / "sim_generated", "--no-progress"], env=_python_env())
                _ok(r, " ".join(argv))
                summary = json.loads(r.stdout.strip().splitlines()[-1])
                assert "reached" in summary and "min_clearance_m" in summary, summary
        return "run" if v_all[0][3] == "run" else "parsed"
    raise AssertionError(f"no rule for {cmd.text!r}")


def check_server(cmd: Command, ctx: Context) -> str:
    for v in variants(ctx.ports(cmd.text)):
        assert v[0] == "generated/uav_nav/uav_nav_server", v
        v = list(v)
        if "--bind" in v and not v[v.index("--bind") + 1].startswith("127."):
            # a robot's address in the docs: tests serve loopback only, so another loopback address
            v[v.index("--bind") + 1] = "127.0.0.2"
        if "--key" in v and not Path(v[v.index("--key") + 1]).exists():
            key = ctx.tmp / "doc.key"  # the key file the docs make first: 32 random bytes as hex
            key.write_text(os.urandom(32).hex() + "\n")
            v[v.index("--key") + 1] = str(key)
        args = [str(ctx.folder / "uav_nav_server"), *v[1:]]
        if "--tcp" not in v:  # the documented default ports may be taken on this machine
            args += ["--tcp", str(Context._free(socket.SOCK_STREAM))]
        if "--udp" not in v:
            args += ["--udp", str(Context._free(socket.SOCK_DGRAM))]
        p = ctx.start_server(args)
        p.send_signal(signal.SIGTERM)
        assert p.wait(10) == 0
    return "run"


def check_cargo(cmd: Command, ctx: Context) -> str:
    cargo = shutil.which("cargo") or str(Path.home() / ".cargo" / "bin" / "cargo")
    if not os.access(cargo, os.X_OK):
        pytest.skip("the Rust toolchain (cargo) is not installed")
    assert cmd.source == "clients/rust/README.md" and "--bin mpcsolve" in cmd.text, cmd.text
    ctx.server()
    req = ctx.fresh("rust") / "request.json"
    req.write_text(json.dumps({"parameter": flagship_instances()[0]}))
    text = ctx.ports(cmd.text).replace("../../generated/uav_nav/manifest.json", shlex.quote(str(ctx.folder / "manifest.json")))
    text = text.replace("< request.json", "< " + shlex.quote(str(req)))
    assert text.startswith("cargo ")
    env = dict(os.environ)
    env["CARGO_TARGET_DIR"] = os.environ.get("MPC_CARGO_TARGET", str(Path(os.environ.get("TMPDIR", "/tmp")) / "mpcclient-rust-target"))
    r = _run(shlex.quote(cargo) + text[len("cargo"):], cwd=ROOT / "clients" / "rust", env=env, shell=True, timeout=900)
    _ok(r, cmd.text)
    lines = [json.loads(x) for x in r.stdout.splitlines()]
    assert lines[0] == {"name": "uav_nav", "np": 77, "nz": 120, "ny": 600, "nu": 3}, lines[0]
    assert len(lines[1]["solution"]) == 120 and len(lines[1]["u0"]) == 3
    return "run"


RULES = [("make ", check_make), ("pip ", check_pip), ("python", check_python), (".venv/bin/python", check_python),
         ("generated/", check_server), ("cargo ", check_cargo)]


@pytest.fixture(scope="module")
def ctx(flagship_folder, tmp_path_factory):
    c = Context(flagship_folder, tmp_path_factory.mktemp("docs"))
    yield c
    c.stop()


def test_commands_are_found():
    """The collection itself: the commands the docs are known to show are among those checked."""
    texts = {c.text for c in doc_commands()}
    for want in ("make demo", "make test", "pip install .", "python -m codegen build my_problem.py",
                 "python my_problem.py", "generated/uav_nav/uav_nav_server [--bind 127.0.0.1] [--tcp 8333] [--udp 8334]"):
        assert want in texts, want
    assert not any(re.match(r"(echo .*\| *)?nc\b", t) or " | nc " in t for t in texts)
    assert [v for v in variants("x --a b|c [--d N]")] == [["x", "--a", "b"], ["x", "--a", "c"], ["x", "--a", "b", "--d", "N"],
                                                          ["x", "--a", "c", "--d", "N"]]


@pytest.mark.parametrize("cmd", doc_commands(), ids=lambda c: f"{c.source}:{c.text[:60]}")
def test_documented_command_works(cmd: Command, ctx: Context):
    if cmd.text in NOT_RUN:
        return
    for prefix, rule in RULES:
        if cmd.text.startswith(prefix):
            rule(cmd, ctx)
            return
    pytest.fail(f"{cmd.source}: no rule checks the command {cmd.text!r}; add one to tests/project/test_docs.py")


def test_no_reference_outside_the_repository():
    """Nothing in the repository points at files outside it (the flagship's specification is docs/FLAGSHIP.md)."""
    r = subprocess.run(["git", "grep", "-n", "-I", "-E", r"/work/|shared/PROBLEM\.md|\bPROBLEM\.md"], cwd=ROOT,
                       capture_output=True, text=True)
    if r.returncode not in (0, 1):
        pytest.skip("not a git checkout")
    hits = [h for h in r.stdout.splitlines() if not h.startswith("tests/project/test_docs.py:")]
    assert not hits, "\n".join(hits)
