"""A short, bounded libFuzzer pass over the JSON request parser, the UDP
datagram decoder and the real generated flagship driven through both
protocols (fuzz/run.sh), 20 seconds per harness.

Needs clang with the libFuzzer runtime. When clang is missing and the test
runs as root with apt-get, it installs clang and libclang-rt-14-dev first; it
is skipped, with the reason, only when that is not possible.
"""

import os
import shutil
import subprocess

import pytest

from support import ROOT

SECONDS_EACH = int(os.environ.get("MPC_FUZZ_SECONDS", "20"))


def _have_clang():
    """True when some clang is on PATH."""
    return any(shutil.which(c) for c in ("clang", "clang-19", "clang-18", "clang-17",
                                         "clang-16", "clang-15", "clang-14"))


def _try_install_clang():
    """Install clang and the libFuzzer runtime with apt-get; return a reason on failure."""
    if shutil.which("apt-get") is None:
        return "clang is not installed and apt-get is not available"
    if os.geteuid() != 0:
        return "clang is not installed and the tests do not run as root (apt-get needs root)"
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    try:
        subprocess.run(["apt-get", "update", "-qq"], env=env, capture_output=True, timeout=300,
                       check=True)
        subprocess.run(["apt-get", "install", "-y", "-qq", "clang", "libclang-rt-14-dev"],
                       env=env, capture_output=True, timeout=900, check=True)
    except (subprocess.SubprocessError, OSError) as exc:
        return "clang could not be installed with apt-get: %s" % exc
    return None if _have_clang() else "apt-get ran but no clang is on PATH"


def test_fuzz_short_pass(tmp_path, flagship_folder):
    """The three harnesses run SECONDS_EACH seconds each without a crash, leak or sanitizer
    report."""
    if not _have_clang():
        reason = _try_install_clang()
        if reason:
            pytest.skip(reason)
    env = dict(os.environ, FUZZ_OUT=str(tmp_path / "fuzz"), FLAGSHIP_DIR=str(flagship_folder))
    r = subprocess.run(["bash", str(ROOT / "fuzz" / "run.sh"), str(SECONDS_EACH)],
                       capture_output=True, text=True, env=env,
                       timeout=6 * SECONDS_EACH + 400)
    if r.returncode == 77:
        pytest.skip("clang cannot build libFuzzer harnesses here: " + r.stderr.strip()[-500:])
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-6000:]
    assert r.stdout.count("Done ") == 3, r.stdout + r.stderr[-2000:]
    assert "== fuzz_flagship" in r.stdout
