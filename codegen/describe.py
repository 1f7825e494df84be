"""What a generated library says it was built as, and the check of a manifest against it.

The build writes a fingerprint (SHA-256 over the manifest and the library's
generated sources) into both ``manifest.json`` and the library, and renders
into the library (``<name>_describe.c``) a description: the dimensions, the
constraint groups, the parameter and constraint layouts by value, and a short
digest of every other manifest key. :func:`manifest_mismatches` compares a
manifest with that description and names what differs.
"""
from __future__ import annotations

import hashlib
import json
from typing import Any, Dict, List, Sequence

#: the manifest keys the description repeats by value (the others by digest)
DESCRIBED_KEYS = ("name", "nx", "nu", "N", "nz", "np", "nh", "nh_stage", "ny", "workspace_doubles", "groups")


def _canonical(value: Any) -> bytes:
    return json.dumps(value, sort_keys=True, separators=(",", ":")).encode()


def manifest_key_digests(manifest: Dict[str, Any]) -> Dict[str, str]:
    """Per manifest key (the fingerprint excepted): the first 16 hex digits of the SHA-256 of
    its canonical JSON."""
    return {k: hashlib.sha256(_canonical(v)).hexdigest()[:16]
            for k, v in manifest.items() if k != "build_fingerprint"}


def build_fingerprint(manifest: Dict[str, Any], sources: Sequence[str]) -> str:
    """SHA-256 over the manifest (without the fingerprint) and the library's generated sources."""
    h = hashlib.sha256(_canonical({k: v for k, v in manifest.items() if k != "build_fingerprint"}))
    for text in sources:
        h.update(b"\0" + text.encode())
    return h.hexdigest()


def parameter_layout(manifest: Dict[str, Any]) -> List[List[Any]]:
    """[name, offset, size, kind] per parameter block."""
    return [[b["name"], b["offset"], b["size"], b["kind"]] for b in manifest["parameters"]]


def constraint_layout(manifest: Dict[str, Any]) -> List[List[Any]]:
    """[label, group, kind, offset, count] per constraint set of one stage."""
    return [[c.get("label"), c["group"], c["kind"], c["offset"], c["count"]]
            for c in manifest["constraints_per_stage"]]


def library_description(manifest: Dict[str, Any]) -> Dict[str, Any]:
    """The description rendered into the library, from the manifest the build writes."""
    d: Dict[str, Any] = {k: manifest[k] for k in DESCRIBED_KEYS}
    d["parameters"] = parameter_layout(manifest)
    d["constraints"] = constraint_layout(manifest)
    d["fingerprint"] = manifest["build_fingerprint"]
    d["manifest_keys"] = manifest_key_digests(manifest)
    return d


def _short(v: Any, n: int = 120) -> str:
    t = json.dumps(v)
    return t if len(t) <= n else t[: n - 3] + "..."


def manifest_mismatches(manifest: Dict[str, Any], desc: Dict[str, Any]) -> List[str]:
    """What differs between a manifest and a library's description, one phrase per difference
    (empty when they agree): values for the described keys, key names for the others, and the
    fingerprint."""
    out: List[str] = []
    mine = library_description({**manifest, "build_fingerprint": manifest.get("build_fingerprint")})
    reported = set()
    for k in (*DESCRIBED_KEYS, "parameters", "constraints"):
        if mine.get(k) != desc.get(k):
            what = {"parameters": "parameter layout [name, offset, size, kind]",
                    "constraints": "constraint layout [label, group, kind, offset, count]"}.get(k, k)
            out.append(f"{what}: the library has {_short(desc.get(k))}, the manifest {_short(mine.get(k))}")
            reported.add("constraints_per_stage" if k == "constraints" else k)
    theirs = desc.get("manifest_keys", {})
    ours = mine["manifest_keys"]
    changed = sorted(k for k in set(theirs) | set(ours) if theirs.get(k) != ours.get(k) and k not in reported)
    if changed:
        out.append(f"manifest keys changed since the build: {', '.join(changed)}")
    if manifest.get("build_fingerprint") != desc.get("fingerprint"):
        out.append(f"build fingerprint: the library has {str(desc.get('fingerprint'))[:16]}..., "
                   f"the manifest {str(manifest.get('build_fingerprint'))[:16]}...")
    return out
