"""Build variants of the flagship solver for the studies beyond the paper's formulation.

Each variant is one set of ``make_problem`` options of ``examples/uav_nav.py``, generated into its
own folder (``generated/<name>``):

| key       | folder            | options                                              |
|-----------|-------------------|------------------------------------------------------|
| default   | uav_nav           | the toolchain's default formulation (77 parameters)  |
| paper     | uav_nav_paper     | the paper's formulation (77 parameters)              |
| tune      | uav_nav_tune      | default, ``tunable=True``: weights qx, qu, qdu as parameters (sweep, tune) |
| tune_paper | uav_nav_tune_paper | paper, ``tunable=True`` (the study beyond the paper)  |
| capsule   | uav_nav_capsule   | paper, ``segment_shape="capsule"``                   |
| alm       | uav_nav_alm       | paper, ``outer_method="alm"``                        |
| guard     | uav_nav_guard     | paper, ``safety_guard=True``                         |

A folder is (re)built only when its manifest is missing or stale: it does not match the variant
(parameter count, weight defaults, segment shape, settings; see `manifest_matches`), or
it was built from other sources than the current code generator, runtime, templates and example
(`source_fingerprint`, kept in the folder's ``sim_build.json``; a folder without it is stale when
a source file is newer than its library). So every variant of a study comes from the same code.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from .solvers import DATA_ROOT, DEFAULT_GENERATED, INSTALLED, REPO_ROOT, SolverUnavailable, _codegen, _example

TUNING_FILE = DATA_ROOT / "examples" / "uav_nav.tuning.toml"

VARIANTS: dict[str, dict[str, Any]] = {
    "default": {"name": "uav_nav"},
    "paper": {"name": "uav_nav_paper", "formulation": "paper"},
    "tune": {"name": "uav_nav_tune", "tunable": True},
    "tune_paper": {"name": "uav_nav_tune_paper", "tunable": True, "formulation": "paper"},
    "capsule": {"name": "uav_nav_capsule", "segment_shape": "capsule", "formulation": "paper"},
    "alm": {"name": "uav_nav_alm", "outer_method": "alm", "formulation": "paper"},
    "guard": {"name": "uav_nav_guard", "safety_guard": True, "formulation": "paper"},
}


SOURCE_GLOBS = ("codegen/*.py", "templates/*", "runtime_c/*.c", "runtime_c/*.h", "examples/uav_nav.py")
if INSTALLED:  # the same files where an installed wheel keeps them
    SOURCE_GLOBS = ("codegen/*.py", "codegen/templates/*", "codegen/runtime_c/*.c", "codegen/runtime_c/*.h",
                    "sim/examples/uav_nav.py")
FINGERPRINT_FILE = "sim_build.json"


def _sources() -> list[Path]:
    files: set[Path] = set()
    for g in SOURCE_GLOBS:
        files.update(p for p in REPO_ROOT.glob(g) if p.is_file())
    return sorted(files)


def source_fingerprint() -> str:
    """SHA-256 over the generator, runtime, templates and example sources (names and contents)."""
    h = hashlib.sha256()
    for f in _sources():
        h.update(str(f.relative_to(REPO_ROOT)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def _built_from_current_sources(folder: Path, library: str) -> bool:
    side = folder / FINGERPRINT_FILE
    lib = folder / library
    if not lib.exists():
        return False
    if side.exists():
        try:
            return json.loads(side.read_text()).get("sources") == source_fingerprint()
        except (OSError, ValueError):
            return False
    newest = max((f.stat().st_mtime for f in _sources()), default=0.0)
    return lib.stat().st_mtime >= newest


def load_tuning(path: str | Path | None = None) -> dict[str, list[float]]:
    """Weights of a tuning TOML file (default: the flagship's examples/uav_nav.tuning.toml)."""
    import tomllib

    with open(path or TUNING_FILE, "rb") as fh:
        data = tomllib.load(fh)
    return {k: [float(x) for x in v] for k, v in data.items()}


def variant_options(key: str, tuning: dict[str, list[float]] | None = None) -> dict[str, Any]:
    """make_problem keyword arguments of variant `key` (tuning: weights, tunable variant only)."""
    if key not in VARIANTS:
        raise ValueError(f"unknown solver variant {key!r}; expected one of {', '.join(VARIANTS)}")
    opts = dict(VARIANTS[key])
    if tuning is not None:
        if not opts.get("tunable"):
            raise ValueError(f"variant {key!r} has fixed weights; a tuning file applies to the 'tune' variant")
        opts["tuning"] = {k: list(v) for k, v in tuning.items()}
    return opts


def _expected(opts: dict[str, Any]) -> dict[str, Any]:
    ex = _example()
    weights = {k: list(v) for k, v in ex.WEIGHTS.items()}
    weights.update(opts.get("tuning") or {})
    tunable = bool(opts.get("tunable"))
    make = {k: v for k, v in opts.items() if k != "name"}
    return {
        "np": 77 + (14 if tunable else 0),
        "weights": ({"qx": weights["Qx"], "qu": weights["Qu"], "qdu": weights["Qdu"]} if tunable else {}),
        "shape": opts.get("segment_shape", "rectangle"),
        "settings": ex.make_problem(name=opts["name"], **make).settings_obj.as_dict(),
    }


def manifest_matches(manifest: dict[str, Any], opts: dict[str, Any]) -> bool:
    """True when a built manifest is the one make_problem(**opts) gives (layout and options)."""
    exp = _expected(opts)
    blocks = {b["name"]: b for b in manifest.get("parameters", [])}
    weights = {n: [float(x) for x in b.get("default", [])] for n, b in blocks.items() if b.get("kind") == "weight"}
    seg = blocks.get("segments", {})
    settings = manifest.get("settings", {})
    return (manifest.get("np") == exp["np"] and weights == exp["weights"]
            and seg.get("shape", "rectangle") == exp["shape"] and settings == exp["settings"])


def ensure_variant(key: str, generated_dir: str | Path | None = None,
                   tuning: dict[str, list[float]] | None = None) -> Path:
    """Folder of variant `key`, generated and compiled when missing or stale."""
    opts = variant_options(key, tuning)
    out_dir = Path(generated_dir) if generated_dir is not None else DEFAULT_GENERATED
    folder = out_dir / opts["name"]
    mpath = folder / "manifest.json"
    if mpath.exists():
        man = json.loads(mpath.read_text())
        if manifest_matches(man, opts) and _built_from_current_sources(folder, man.get("library", "")):
            return folder
    codegen = _codegen()
    try:
        built = Path(codegen.build(_example().make_problem(**opts), out=str(out_dir)))
    except Exception as exc:
        raise SolverUnavailable(f"building solver variant {key!r} ({opts['name']}) into {out_dir} failed: {exc}") from exc
    if not (built / "manifest.json").exists():
        raise SolverUnavailable(f"building solver variant {key!r} produced no manifest.json in {built}")
    (built / FINGERPRINT_FILE).write_text(json.dumps({"sources": source_fingerprint(), "options": opts}) + "\n")
    return built


def load_variant(key: str, generated_dir: str | Path | None = None,
                 tuning: dict[str, list[float]] | None = None) -> Any:
    """Build if needed and load variant `key` (a fresh solver object with default settings)."""
    return _codegen().load(str(ensure_variant(key, generated_dir, tuning)))
