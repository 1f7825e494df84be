"""Cross-compilation of a generated solver for the robot, and a deployable bundle.

    python -m codegen.cross build  --target atom-x5 --solver uav_nav
    python -m codegen.cross bundle --target atom-x5 --solver uav_nav

Targets: ``native`` (this machine's default code), ``atom-x5`` (Intel Atom
x5-Z8350, Airmont: x86-64 with SSE4.2, no AVX, no FMA), ``aarch64`` (64-bit
ARM through Debian's aarch64-linux-gnu-gcc). The server and the self-test
are statically linked, so the robot needs nothing installed. Outputs go to
``generated/<solver>/build/<target>/``.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List

from .errors import BuildError


@dataclass(frozen=True)
class Target:
    """A build target: compiler, flags and how to run its binaries here."""

    name: str  #: target name used in paths and make variables
    cc: str  #: C compiler
    flags: str  #: target code-generation flags
    emulator: List[str]  #: command prefix that runs the target's binaries on this host
    description: str  #: one line for humans


TARGETS: Dict[str, Target] = {
    "native": Target("native", "cc", "", [], "this machine, baseline x86-64 (or the host's arch)"),
    "atom-x5": Target("atom-x5", "cc", "-march=silvermont -mtune=silvermont", ["qemu-x86_64", "-cpu", "Denverton"],
                      "Intel Atom x5-Z8350 (UP-Board): x86-64, SSE4.2, no AVX, no FMA"),
    "aarch64": Target("aarch64", "aarch64-linux-gnu-gcc", "-march=armv8-a", ["qemu-aarch64"],
                      "64-bit ARM (Jetson, Raspberry Pi 4/5), Linux, glibc"),
}


def get_target(name: str) -> Target:
    """The target of that name, or a BuildError listing the known ones."""
    try:
        return TARGETS[name]
    except KeyError:
        raise BuildError(f"unknown target {name!r}; known: {', '.join(TARGETS)}") from None


def build_target(folder: Path, target: Target, jobs: int = 2) -> Path:
    """Build the server and the self-test of a generated folder for a target (static)."""
    folder = Path(folder)
    if not (folder / "Makefile").exists():
        raise BuildError(f"{folder}: not a generated solver folder (no Makefile); build it first")
    if shutil.which(target.cc) is None:
        raise BuildError(f"the compiler {target.cc!r} of target {target.name} is not installed "
                         f"(make deps installs it)")
    out = Path("build") / target.name
    cmd = ["make", "-s", f"-j{jobs}", f"BUILD={out}", f"CC={target.cc}", f"TARGET_FLAGS={target.flags}",
           "STATIC=1", "all"]
    r = subprocess.run(cmd, cwd=folder, capture_output=True, text=True)
    if r.returncode != 0:
        raise BuildError(f"cross build for {target.name} failed ({' '.join(cmd)}):\n{r.stdout}{r.stderr}")
    return folder / out


def sizes(folder: Path, target: Target) -> Dict[str, int]:
    """Static binary sizes and the solver's RAM (workspace) in bytes."""
    name = folder.name
    bdir = folder / "build" / target.name
    manifest = json.loads((folder / "manifest.json").read_text())
    res = {"server_bytes": (bdir / f"{name}_server").stat().st_size,
           "selftest_bytes": (bdir / f"{name}_selftest").stat().st_size,
           "workspace_bytes": 8 * int(manifest["workspace_doubles"])}
    # the whole solver object (workspace, warm start, scratch), as the self-test prints it
    run = target.emulator + [str(bdir / f"{name}_selftest"), "1"]
    try:
        r = subprocess.run(run, capture_output=True, text=True, timeout=120)
        first = r.stdout.splitlines()[0] if r.stdout else ""
        if "solver memory" in first:
            res["solver_memory_bytes"] = int(first.split("solver memory")[1].split()[0])
    except (OSError, subprocess.TimeoutExpired, ValueError, IndexError):
        pass
    return res


ROBOT_README = """# {name} solver for {target}

{description}. Built by codegen {version}; statically linked: nothing else is needed on the robot.

## Files
- `{name}_server`: the solver served over TCP (OpEn-compatible JSON) and UDP (compact binary).
- `{name}_selftest`: solves fixed instances and prints solve statistics on this machine.
- `manifest.json`: dimensions, parameter layout ({np} numbers), settings.
- `{name}.service`: a systemd unit.

## Run
    ./{name}_selftest 20                       # how fast is it here?
    ./{name}_server --bind 127.0.0.1 --tcp 8333 --udp 8334

It prints the addresses it listens on; `--tcp 0` or `--udp 0` turns one protocol off. Kill
requests are refused unless `--allow-kill` is given.

## On the robot's network
Other hosts need a key: the server refuses a non-loopback `--bind` without `--key` (unless
`--insecure`). Make a 32-byte key once and give the same file to every client:

    sudo install -d -m 700 /etc/{name}
    head -c 32 /dev/urandom | od -An -tx1 | tr -d ' \\n' | sudo tee /etc/{name}/{name}.key >/dev/null
    sudo chmod 600 /etc/{name}/{name}.key
    ./{name}_server --bind 0.0.0.0 --key /etc/{name}/{name}.key

Every request and reply then carries an HMAC-SHA256 tag and a counter (replays are refused).
Clients: Python `UdpClient(host, port, key=...)`, C `mpcc_udp_set_key()` (TCP: `mpcc_key_init()`), Go `Key`.

## Check it
    echo '{{"Ping": 1}}' | nc -q 1 127.0.0.1 8333      # answers {{"Pong": 1}}

## Install as a service
    sudo install -m 755 {name}_server /usr/local/bin/
    sudo install -m 644 {name}.service /etc/systemd/system/
    sudo systemctl daemon-reload && sudo systemctl enable --now {name}

The unit serves loopback only. To serve the robot's network, make the key above and, in the
unit, swap the `ExecStart` lines and uncomment `LoadCredential` (the server runs as an
unprivileged dynamic user that reads the key through systemd's credentials).

Solver memory: {solver_memory} bytes (workspace {workspace} bytes). Server binary: {server_bytes} bytes.
"""

SYSTEMD_UNIT = """[Unit]
Description={name} NMPC solver server (codegen)
After=network.target

[Service]
# Loopback only:
ExecStart=/usr/local/bin/{name}_server --bind 127.0.0.1 --tcp 8333 --udp 8334 --quiet
# The robot's network, every request authenticated (make the key first, see README.md),
# instead of the line above:
#ExecStart=/usr/local/bin/{name}_server --bind 0.0.0.0 --tcp 8333 --udp 8334 --key ${{CREDENTIALS_DIRECTORY}}/key --quiet
#LoadCredential=key:/etc/{name}/{name}.key
DynamicUser=yes
NoNewPrivileges=yes
ProtectSystem=strict
ProtectHome=yes
PrivateTmp=yes
Restart=always
RestartSec=1
Nice=-10

[Install]
WantedBy=multi-user.target
"""


def bundle(folder: Path, target: Target, out: Path) -> Path:
    """A tarball with the target's binaries, the manifest, a README and a systemd unit."""
    from .version import __version__
    folder = Path(folder)
    bdir = build_target(folder, target)
    name = folder.name
    manifest = json.loads((folder / "manifest.json").read_text())
    sz = sizes(folder, target)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / f"{name}-{target.name}"
        root.mkdir()
        for prod in (f"{name}_server", f"{name}_selftest"):
            shutil.copy2(bdir / prod, root / prod)
        shutil.copy2(folder / "manifest.json", root / "manifest.json")
        (root / "README.md").write_text(ROBOT_README.format(
            name=name, target=target.name, description=target.description, version=__version__,
            np=manifest["np"], solver_memory=sz.get("solver_memory_bytes", "?"),
            workspace=sz["workspace_bytes"], server_bytes=sz["server_bytes"]))
        (root / f"{name}.service").write_text(SYSTEMD_UNIT.format(name=name))
        with tarfile.open(out, "w:gz") as tf:
            tf.add(root, arcname=root.name)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m codegen.cross", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("cmd", choices=["build", "bundle"])
    ap.add_argument("--target", default="native", help=f"one of {', '.join(TARGETS)}")
    ap.add_argument("--solver", default="uav_nav")
    ap.add_argument("--generated", default="generated")
    args = ap.parse_args(argv)
    try:
        target = get_target(args.target)
        folder = Path(args.generated) / args.solver
        if args.cmd == "build":
            bdir = build_target(folder, target)
            sz = sizes(folder, target)
            print(f"built {args.solver} for {target.name} ({target.description}) in {bdir}")
            print(f"  {args.solver}_server: {sz['server_bytes']} bytes (static)")
            print(f"  {args.solver}_selftest: {sz['selftest_bytes']} bytes (static)")
            print(f"  PANOC workspace: {sz['workspace_bytes']} bytes; whole solver object: "
                  f"{sz.get('solver_memory_bytes', 'unknown')} bytes")
        else:
            out = Path(args.generated) / f"{args.solver}-{target.name}.tar.gz"
            bundle(folder, target, out)
            print(f"wrote {out}")
    except BuildError as e:
        print(f"codegen.cross: error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
