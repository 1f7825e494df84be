"""Two accelerators of :func:`codegen.build` that the generated folder does not need:
a lock per output folder, and a cache of compiled objects shared by every build.

**The lock.** A build holds an exclusive ``fcntl`` lock on ``<out_dir>/.<name>.build.lock``
while it writes and compiles ``<out_dir>/<name>``. A second build of the same folder, from
this process or another, waits for it; after :data:`LOCK_NOTICE_S` it says on stderr which
process it waits for, and after ``CODEGEN_BUILD_LOCK_TIMEOUT`` seconds (default 600) it
raises :class:`BuildError` naming that process. The lock is released when its holder exits,
however it exits.

**The object cache.** Before ``make`` runs, each object the folder's Makefile would compile
is looked up by a key: SHA-256 over the exact compile command (compiler, flags, source
path), the compiler's identity (resolved path, size, modification time, ``--version``),
the host's name when a flag says ``=native``, the source's bytes and the bytes of every
header it may include (the runtime's sources:
``runtime/*.h``, which carries the solver's symbol prefix; the generated sources: the
folder's ``*.h`` too). A hit is copied into the build folder, newer than its sources, so make
leaves it; a miss is compiled by make and stored afterwards. The runtime is so compiled
once per (runtime sources, compiler, flags, prefix), and a regeneration recompiles only
the generated files whose text changed.

The cache lives in ``$CODEGEN_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/codegen`` (by default
``~/.cache/codegen``); ``CODEGEN_CACHE_DIR=off`` turns it off. Entries are written to a
temporary name and renamed into place, so concurrent builds share it safely; it is kept
under :data:`CACHE_MAX_BYTES` by dropping the least recently used objects (to 3/4 of it, when a
ledger of the bytes stored says it is over: a build does not list a large cache). A key does not
cover system headers or files named only by flags (``-include``, ``-I``): clear the
cache after changing those.
"""
from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import os
import shlex
import shutil
import socket
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, Iterator, List, Optional, Sequence, Tuple

from .errors import BuildError

#: seconds a build waits for another build of its folder before it says so on stderr
LOCK_NOTICE_S = 2.0
#: default of CODEGEN_BUILD_LOCK_TIMEOUT: seconds before waiting becomes a BuildError
LOCK_TIMEOUT_S = 600.0
#: the object cache is pruned (least recently used first) above this size
CACHE_MAX_BYTES = 512 * 1024 * 1024
#: bump when the key's recipe changes
_KEY_VERSION = b"codegen-objects-1"

_GUARD = threading.Lock()
_THREAD_LOCKS: Dict[str, threading.RLock] = {}
_HELD: Dict[str, List] = {}  # lock path -> [file descriptor, depth], for the owning thread


def lock_path(folder: Path) -> Path:
    """The lock file of a generated folder: beside it, so it is never part of the folder."""
    folder = Path(folder)
    return folder.parent / f".{folder.name}.build.lock"


def _holder(path: Path) -> str:
    try:
        info = json.loads(path.read_text() or "{}")
        return (f"process {info['pid']} on {info['host']} ({info['command']}, since "
                f"{time.strftime('%H:%M:%S', time.localtime(info['since']))})")
    except (OSError, ValueError, KeyError, TypeError):
        return "another process"


@contextmanager
def folder_lock(folder: Path, timeout: Optional[float] = None) -> Iterator[None]:
    """Hold the build lock of ``folder`` (re-entrant within one thread)."""
    path = lock_path(Path(folder))
    path.parent.mkdir(parents=True, exist_ok=True)
    key = str(path.resolve())
    if timeout is None:
        timeout = float(os.environ.get("CODEGEN_BUILD_LOCK_TIMEOUT", LOCK_TIMEOUT_S))
    with _GUARD:
        tlock = _THREAD_LOCKS.setdefault(key, threading.RLock())
    t0 = time.monotonic()
    if not tlock.acquire(timeout=max(timeout, 0.0)):
        raise BuildError(f"another thread of this process has been building {folder} for {timeout:.0f} s")
    try:
        held = _HELD.get(key)
        if held is not None:  # nested: generate() inside build()
            held[1] += 1
            try:
                yield
            finally:
                held[1] -= 1
            return
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            told = False
            while True:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except OSError as e:
                    if e.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                        raise
                waited = time.monotonic() - t0
                if waited >= timeout:
                    raise BuildError(f"{folder} is being built by {_holder(path)}; waited {waited:.0f} s "
                                     f"for its lock {path}. Let that build finish (or stop it) and build "
                                     f"again; CODEGEN_BUILD_LOCK_TIMEOUT sets how long to wait")
                if not told and waited >= LOCK_NOTICE_S:
                    print(f"codegen: waiting for {_holder(path)}, which is building {folder}",
                          file=sys.stderr, flush=True)
                    told = True
                time.sleep(0.05)
            me = {"pid": os.getpid(), "host": socket.gethostname(), "since": time.time(),
                  "command": " ".join(sys.argv)[:200] or "python"}
            os.ftruncate(fd, 0)
            os.pwrite(fd, json.dumps(me).encode(), 0)
            _HELD[key] = [fd, 1]
            try:
                yield
            finally:
                del _HELD[key]
                os.ftruncate(fd, 0)
        finally:
            os.close(fd)  # releases the flock
    finally:
        tlock.release()


# ------------------------------------------------------------------ object cache

def cache_dir() -> Optional[Path]:
    """Where compiled objects are kept, or None when the cache is off."""
    v = os.environ.get("CODEGEN_CACHE_DIR", "").strip()
    if v.lower() in ("off", "0", "no", "none"):
        return None
    if v:
        return Path(v).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "codegen"


_COMPILERS: Dict[Tuple[str, int, int], bytes] = {}


def _compiler_identity(words: Sequence[str]) -> Optional[bytes]:
    """Resolved path, size, mtime and --version of the compiler words of a command; None when
    the compiler is not found (then nothing is cached)."""
    out = b""
    for w in words:
        exe = shutil.which(w)
        if exe is None:
            return None
        real = os.path.realpath(exe)
        st = os.stat(real)
        k = (real, st.st_size, st.st_mtime_ns)
        if k not in _COMPILERS:
            try:
                r = subprocess.run([exe, "--version"], capture_output=True, timeout=30)
                _COMPILERS[k] = r.stdout + r.stderr
            except (OSError, subprocess.TimeoutExpired):
                _COMPILERS[k] = b"?"
        out += repr(k).encode() + _COMPILERS[k]
    return out


@dataclass
class Compile:
    """One compile command of the Makefile."""

    argv: List[str]
    source: str  #: relative to the folder
    output: str  #: relative to the folder


def compile_commands(folder: Path, make_vars: Sequence[str], targets: Sequence[str]) -> List[Compile]:
    """The compile commands (``-c src -o obj``) make would run for ``targets``, from a dry run."""
    r = subprocess.run(["make", "-n", "-B", *make_vars, *targets], cwd=folder, capture_output=True, text=True)
    if r.returncode != 0:
        return []
    out = []
    for line in r.stdout.splitlines():
        try:
            argv = shlex.split(line)
        except ValueError:
            continue
        if "-c" in argv and "-o" in argv and argv.index("-c") + 1 < len(argv) and argv.index("-o") + 1 < len(argv):
            out.append(Compile(argv, argv[argv.index("-c") + 1], argv[argv.index("-o") + 1]))
    return out


def _headers(folder: Path, source: str) -> List[Path]:
    rt = sorted((folder / "runtime").glob("*.h"))
    return rt if source.startswith("runtime/") else sorted(folder.glob("*.h")) + rt


def object_key(folder: Path, c: Compile) -> Optional[str]:
    """The cache key of one compile, or None when it cannot be formed."""
    words = [c.argv[0]] + ([c.argv[1]] if len(c.argv) > 1 and not c.argv[1].startswith("-") else [])
    ident = _compiler_identity(words)
    if ident is None:
        return None
    i = c.argv.index("-o")
    h = hashlib.sha256(_KEY_VERSION)
    h.update(ident)
    h.update(json.dumps(c.argv[:i] + c.argv[i + 2:]).encode())
    if any("=native" in a for a in c.argv):  # -march=native: this machine's code, not another's
        h.update(socket.gethostname().encode())
    try:
        for p in [folder / c.source, *_headers(folder, c.source)]:
            h.update(b"\0" + str(p.relative_to(folder)).encode() + b"\0" + p.read_bytes())
    except (OSError, ValueError):
        return None
    return h.hexdigest()


@dataclass
class ObjectReport:
    """What one compile of a folder did with its objects (paths relative to the folder)."""

    cached: List[str] = field(default_factory=list)  #: taken from the cache
    kept: List[str] = field(default_factory=list)  #: already up to date in the build folder
    compiled: List[str] = field(default_factory=list)  #: compiled by make (from its log)
    stored: List[str] = field(default_factory=list)  #: put into the cache afterwards


def _copy_atomic(src: Path, dst: Path) -> bool:
    """Copy ``src`` to ``dst`` through a temporary name and a rename, so that a reader never
    sees half a file and concurrent writers of one name are safe; False when it cannot."""
    tmp = dst.with_name(f".{dst.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    try:
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, tmp)
        os.replace(tmp, dst)
        return True
    except OSError:
        try:
            tmp.unlink()
        except OSError:
            pass
        return False


class ObjectCache:
    """Compiled objects by key under ``root/objects`` (see the module's docstring)."""

    def __init__(self, root: Path):
        self.root = Path(root)

    def _path(self, key: str) -> Path:
        return self.root / "objects" / key[:2] / f"{key}.o"

    def fetch(self, key: str, dest: Path) -> bool:
        """Copy the object of ``key`` to ``dest`` (atomically); False on a miss."""
        src = self._path(key)
        if not _copy_atomic(src, dest):
            return False
        try:
            os.utime(src)  # recently used
        except OSError:
            pass
        return True

    def store(self, key: str, obj: Path) -> bool:
        """Put ``obj`` in the cache under ``key``; False when the cache cannot be written."""
        if not _copy_atomic(obj, self._path(key)):
            return False
        try:
            self._add_usage(obj.stat().st_size)
        except OSError:
            pass
        return True

    def _usage_path(self) -> Path:
        return self.root / "objects" / _USAGE_FILE

    def _add_usage(self, n: int, counted: bool = False) -> None:
        """Add ``n`` bytes to the ledger (``counted``: set it to ``n``, creating it), under a lock.

        Without a ledger nothing is added: the next prune counts the cache and writes it."""
        path = self._usage_path()
        if not counted and not path.exists():
            return
        with open(path, "a+") as f:
            fcntl.flock(f, fcntl.LOCK_EX)
            f.seek(0)
            try:
                total = int(f.read().strip() or "0")
            except ValueError:
                total = 0
            f.seek(0)
            f.truncate()
            f.write(str(n if counted else total + n))

    def usage(self) -> Optional[int]:
        """The ledger's bytes: those counted at the last prune plus those stored since (None: unknown)."""
        try:
            return int(self._usage_path().read_text().strip())
        except (OSError, ValueError):
            return None

    def prune(self, max_bytes: int = CACHE_MAX_BYTES) -> None:
        """Keep the cache under ``max_bytes``.

        The ledger (:meth:`usage`) says when: while it is at most ``max_bytes`` nothing is
        read (a build does not list a large cache). Above it, or when the ledger is missing,
        every object is listed; where they hold more than ``max_bytes`` the least recently used
        are dropped until 3/4 of it is left; the ledger is set to what is left.
        """
        known = self.usage()
        if known is not None and known <= max_bytes:
            return
        keep = max_bytes * 3 // 4
        entries = []
        for p in (self.root / "objects").glob("*/*.o"):
            try:
                st = p.stat()
            except OSError:
                continue
            entries.append((st.st_mtime, st.st_size, p))
        total = sum(e[1] for e in entries)
        for _, size, p in sorted(entries) if total > max_bytes else ():
            if total <= keep:
                break
            try:
                p.unlink()
                total -= size
            except OSError:
                pass
        try:
            self._add_usage(total, counted=True)
        except OSError:
            pass


_KEYS_FILE = ".object-keys.json"
#: the object cache's ledger of bytes (ObjectCache.usage), in its objects folder
_USAGE_FILE = "usage"


def prefill(folder: Path, build_dir: str, commands: List[Compile], cache: Optional[ObjectCache],
            report: ObjectReport) -> Dict[str, str]:
    """Before make: put every cached object in place; returns the key of each object to store
    after make (the misses). Objects already built from the same key are left alone."""
    keys_path = folder / build_dir / _KEYS_FILE
    try:
        built = json.loads(keys_path.read_text())
    except (OSError, ValueError):
        built = {}
    pending: Dict[str, str] = {}
    for c in commands:
        key = object_key(folder, c)
        if key is None:
            continue
        dest = folder / c.output
        if built.get(c.output) == key and dest.exists():
            # built from this very key: its bytes are right; make must also see it as new
            if any(dest.stat().st_mtime_ns < p.stat().st_mtime_ns
                   for p in [folder / c.source, *_headers(folder, c.source)]):
                os.utime(dest)
            report.kept.append(c.output)
            continue
        if cache is not None and cache.fetch(key, dest):
            report.cached.append(c.output)
            built[c.output] = key
        else:
            # an object from another key (other flags, say) must not pass make's mtime test
            pending[c.output] = key
            built.pop(c.output, None)
            try:
                dest.unlink()
            except OSError:
                pass
    _write_keys(keys_path, built)
    return pending


def _write_keys(path: Path, keys: Dict[str, str]) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(keys, indent=0, sort_keys=True))
        os.replace(tmp, path)
    except OSError:
        pass


def compiled_by(make_log: str) -> List[str]:
    """The objects a make log (commands echoed) shows compiled."""
    out = []
    for line in make_log.splitlines():
        try:
            argv = shlex.split(line)
        except ValueError:
            continue
        if "-c" in argv and "-o" in argv and argv.index("-o") + 1 < len(argv):
            out.append(argv[argv.index("-o") + 1])
    return out


def store_after(folder: Path, build_dir: str, pending: Dict[str, str], cache: Optional[ObjectCache],
                report: ObjectReport) -> None:
    """After make: record the keys of the objects make built (``pending``: only those its log
    shows compiled), and store them in the cache."""
    keys_path = folder / build_dir / _KEYS_FILE
    try:
        built = json.loads(keys_path.read_text())
    except (OSError, ValueError):
        built = {}
    for out, key in pending.items():
        obj = folder / out
        if not obj.exists():
            continue
        built[out] = key
        if cache is not None and cache.store(key, obj):
            report.stored.append(out)
    _write_keys(keys_path, built)
    if cache is not None and report.stored:
        cache.prune()
