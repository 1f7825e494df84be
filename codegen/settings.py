"""Solver settings: the one table of defaults of the toolchain.

The fields, their types, ranges and defaults (an OCP's and an NLP's) are
:data:`codegen.abi.SETTINGS`; the generated C header renders these values,
the templates hold no numbers of their own, and the Python binding reads
them back from the manifest.
"""
from __future__ import annotations

from dataclasses import dataclass, fields, asdict
from typing import Any, Dict, Iterable, List

from . import abi
from .errors import ProblemError


def did_you_mean(name: str, names: Iterable[str]) -> str:
    """``"did you mean 'x'? "`` for the name closest to a misspelt one, or ``""`` when none is close."""
    import difflib

    close = difflib.get_close_matches(str(name), list(names), n=1, cutoff=0.6)
    return f"did you mean {close[0]!r}? " if close else ""


def setting_names() -> List[str]:
    """Every setting's name (the fields of :class:`SolverSettings`)."""
    return [f.name for f in fields(SolverSettings)]


def _schema_fields(cls: type) -> type:
    """Give ``cls`` one field per setting of :data:`codegen.abi.SETTINGS` (type, default, doc)."""
    types = {"real": float, "int": int, "bool": bool, "choice": str, "name": str}
    cls.__annotations__ = {s.name: types[s.kind] for s in abi.SETTINGS}
    for s in abi.SETTINGS:
        setattr(cls, s.name, s.default)
    cls.__doc__ = (cls.__doc__ or "") + "\n".join(
        f"    {s.name} ({s.kind}, default {s.default!r}): {s.doc}" for s in abi.SETTINGS) + "\n"
    return cls


@dataclass
@_schema_fields
class SolverSettings:
    """Settings of the generated solver (penalty loop and PANOC).

    Every field can be passed to :meth:`codegen.Problem.settings`. The fields
    (codegen/abi.py's SETTINGS):

"""

    def validate(self) -> None:
        """Raise :class:`ProblemError` naming the first setting out of range."""
        for s in abi.SETTINGS:
            try:
                s.check(getattr(self, s.name))
            except ValueError as e:
                raise ProblemError(f"settings.{s.name}: {e}") from None

    def update(self, **kwargs: Any) -> None:
        """Set fields by name; an unknown name is an error."""
        names = {f.name for f in fields(self)}
        for k, v in kwargs.items():
            if k not in names:
                raise ProblemError(f"settings: unknown setting {k!r}; {did_you_mean(k, names)}"
                                   f"known: {', '.join(sorted(names))}")
            setattr(self, k, v)

    def as_dict(self) -> Dict[str, Any]:
        """The settings as a plain dictionary (for the manifest)."""
        return asdict(self)


#: The defaults of a :class:`codegen.Nlp`, where they differ from an OCP's (``nlp_default`` in
#: codegen/abi.py's SETTINGS): a plain NLP is solved once, not every sampling period, so there is
#: no time budget, the stop tests ask for six digits (inner residual and constraint violation 1e-6)
#: and the iteration caps are the bound that ends a solve instead of the clock. ``nlp.settings(...)``
#: overrides any of them. The first penalty is chosen per group from the cost and the violation at
#: the start (``initial_penalty_rule="auto"``): the flagship's fixed 1e3 runs HS071, HS100 and HS113 off.
NLP_DEFAULTS: Dict[str, Any] = dict(abi.NLP_DEFAULTS)
