"""Problem sets shared by the tests and `make bench-problems`: optimal control problems from
other tools' example sets and this project's examples (ocp.py), each with an IPOPT oracle and a
numpy check of the constraints."""

from typing import Any, Dict, Sequence


def build_settings(pairs: Sequence[str]) -> Dict[str, Any]:
    """Build settings from the command line's ``NAME=VALUE`` words: numbers as numbers
    (with a ``.`` or an ``e``: floats), the rest as words."""
    out: Dict[str, Any] = {}
    for kv in pairs:
        k, _, v = kv.partition("=")
        try:
            out[k] = float(v) if any(c in v for c in ".e") else int(v)
        except ValueError:
            out[k] = v
    return out
