"""The search space: what the tunable build exposes (`SolverDescription`), the searched dimensions
and their ranges (`default_space`, `load_space` with a SPACE.toml), and a trial's solver setup
(`make_setup`). Read by the tune process; the workers receive `Setup` values only."""
from __future__ import annotations

import copy
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ..scene import SAFETY_DISTANCE

#: not a tuning knob (a SPACE.toml may still search it)
EXCLUDED_SETTINGS = ("time_budget_ms",)
#: default clearance required of a feasible trial: the 0.4 m safety distance less 2 cm for the
#: flight between the 20 Hz prediction points
DEFAULT_MIN_CLEARANCE = round(SAFETY_DISTANCE - 0.02, 6)
#: Optuna constraints of a trial (feasible when all are <= 0), in the order of `Score.constraints`
CONSTRAINT_NAMES = ("collisions", "clearance_shortfall_m", "missed_goals", "violation_excess")
#: default largest violation a feasible trial's solver may report at any step, in the constraints'
#: own units (metres of penetration into an obstacle's margin, radians of rate excess); the
#: default formulation meets 1 mm except where a state fixed by x_0 is already inside a margin
DEFAULT_MAX_VIOLATION = 0.01
DEFAULT_SCENARIOS = ("cylinder", "two_walls", "opening")
STUDY_NAME = "tune"


class TuneError(ValueError):
    """A bad search space, scenario list, option or study folder; the message names what is wrong."""


@dataclass(frozen=True)
class Dim:
    """One searched value.

    Attributes:
        name: the Optuna parameter name: ``qx.2`` (weight block entry), ``setting.initial_penalty``,
            ``group.penalty_scale.obstacles`` (``penalty_scale``, ``factor`` or ``tolerance`` of a group).
        low, high: the range; log: sampled log-uniformly; integer: an integer setting.
        default: the build's (or the binding's) value, the study's first trial.
    """

    name: str
    low: float
    high: float
    default: float
    log: bool = True
    integer: bool = False

    def distribution(self) -> Any:
        """The Optuna distribution of this dimension."""
        import optuna

        if self.integer:
            return optuna.distributions.IntDistribution(int(self.low), int(self.high), log=self.log)
        return optuna.distributions.FloatDistribution(float(self.low), float(self.high), log=self.log)


@dataclass
class SolverDescription:
    """What the tunable build exposes at run time: weight blocks, run-time settings, groups."""

    folder: str
    weights: dict[str, list[float]]
    settings: dict[str, float]
    integer_settings: tuple[str, ...]
    groups: list[str]
    #: `sim.variants.source_fingerprint` of the sources the build came from
    sources: str | None = None

    @classmethod
    def from_folder(cls, folder: str | Path) -> "SolverDescription":
        """Read the manifest's weight blocks and groups, and the loaded solver's run-time settings."""
        from ..solvers import _codegen

        codegen = _codegen()
        from codegen import binding  # noqa: PLC0415

        solver = codegen.load(str(folder))
        man = solver.manifest
        weights = {b["name"]: [float(x) for x in b.get("default") or []]
                   for b in man["parameters"] if b.get("kind") == "weight"}
        runtime = getattr(binding, "RUNTIME_SETTINGS", tuple(solver.settings))
        current = solver.settings
        settings: dict[str, float] = {}
        ints: list[str] = []
        for k in runtime:
            v = current.get(k)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                continue
            settings[k] = float(v)
            if isinstance(v, int):
                ints.append(k)
        return cls(folder=str(folder), weights=weights, settings=settings, integer_settings=tuple(ints),
                   groups=list(solver.groups), sources=_variant_sources())


def _variant_sources() -> str:
    from ..variants import source_fingerprint

    return source_fingerprint()


def _schema(name: str) -> Any:
    """The setting's entry of codegen/abi.py's SETTINGS (None for a name it does not declare)."""
    from ..solvers import _codegen

    _codegen()
    from codegen import abi  # noqa: PLC0415

    return abi.SETTING.get(name)


def _settings_valid(name: str, value: float, desc: SolverDescription) -> bool:
    """True when `value` of setting `name` is in its range (codegen/abi.py's SETTINGS)."""
    s = _schema(name)
    if s is None:
        return math.isfinite(value) and value > 0
    try:
        s.check(int(value) if name in desc.integer_settings else float(value))
    except (ValueError, OverflowError):
        return False
    return True


def _clip_to_valid(name: str, bound: float, default: float, desc: SolverDescription) -> float:
    """`bound`, or the end of the setting's range (codegen/abi.py) it lies beyond; an open end
    becomes a round number just inside it."""
    if _settings_valid(name, bound, desc):
        return bound
    s = _schema(name)
    if s is None:
        return default
    edge = s.low if bound < default else s.high
    inward = float(f"{edge * (1.01 if bound < default else 0.99):.3g}")   # a round number just inside
    if _settings_valid(name, edge, desc):
        return edge
    return inward if _settings_valid(name, inward, desc) and min(edge, default) <= inward <= max(edge, default) \
        else default


def default_space(desc: SolverDescription, with_settings: bool = False, spread: float = 10.0) -> list[Dim]:
    """Every weight entry log-uniform in [default/spread, default*spread]; with `with_settings`,
    also every positive non-integer run-time setting (ranges clipped to valid values, the time
    budget left out) and each group's initial penalty scale in [1/spread, spread]."""
    dims = [Dim(f"{b}.{i}", d / spread, d * spread, d)
            for b, vals in desc.weights.items() for i, d in enumerate(vals) if d > 0]
    if with_settings:
        for k, d in desc.settings.items():
            if k in EXCLUDED_SETTINGS or k in desc.integer_settings or not d > 0:
                continue
            lo = _clip_to_valid(k, d / spread, d, desc)
            hi = _clip_to_valid(k, d * spread, d, desc)
            if hi > lo:
                dims.append(Dim(f"setting.{k}", lo, hi, d))
        dims += [Dim(f"group.penalty_scale.{g}", 1.0 / spread, spread, 1.0) for g in desc.groups]
    return dims


def _dim_default(name: str, desc: SolverDescription) -> tuple[float, bool]:
    """(default value, integer?) of a parameter name; TuneError on an unknown name."""
    parts = name.split(".")
    if parts[0] == "setting" and len(parts) == 2:
        if parts[1] not in desc.settings:
            raise TuneError(f"space: unknown run-time setting {parts[1]!r}; settings: {', '.join(desc.settings)}")
        return desc.settings[parts[1]], parts[1] in desc.integer_settings
    if parts[0] == "group" and len(parts) == 3:
        field_, g = parts[1], parts[2]
        if g not in desc.groups:
            raise TuneError(f"space: unknown constraint group {g!r}; groups: {', '.join(desc.groups)}")
        base = {"penalty_scale": 1.0, "factor": desc.settings.get("penalty_factor", 1.0),
                "tolerance": desc.settings.get("constraint_tolerance", 1.0)}
        if field_ not in base:
            raise TuneError(f"space: group field {field_!r}: expected penalty_scale, factor or tolerance")
        return base[field_], False
    if len(parts) == 2 and parts[0] in desc.weights:
        vals = desc.weights[parts[0]]
        if not parts[1].isdigit() or int(parts[1]) >= len(vals):
            raise TuneError(f"space: {name!r}: index out of range for weight block {parts[0]} (size {len(vals)})")
        return vals[int(parts[1])], False
    raise TuneError(f"space: unknown name {name!r}; expected BLOCK.INDEX with a weight block of "
                    f"{', '.join(desc.weights)}, setting.NAME or group.FIELD.GROUP")


def _range_from(spec: Any, where: str, integer: bool, default: float) -> tuple[float, float, bool] | float | None:
    """[low, high] / {low, high, log} -> (low, high, log); a number -> pinned value; false -> None."""
    if spec is False:
        return None
    if isinstance(spec, bool):
        raise TuneError(f"space: {where}: true is not a range; give [low, high], a number or false")
    if isinstance(spec, (int, float)):
        if not math.isfinite(spec):
            raise TuneError(f"space: {where}: expected a finite number, got {spec!r}")
        return float(spec)
    log = True
    if isinstance(spec, dict):
        unknown = set(spec) - {"low", "high", "log"}
        if unknown or "low" not in spec or "high" not in spec:
            raise TuneError(f"space: {where}: expected {{low = ..., high = ..., log = true|false}}, got {spec!r}")
        low, high, log = spec["low"], spec["high"], spec.get("log", True)
        if not isinstance(log, bool):
            raise TuneError(f"space: {where}: log must be true or false, got {log!r}")
    elif isinstance(spec, list) and len(spec) == 2:
        low, high = spec
    else:
        raise TuneError(f"space: {where}: expected [low, high], {{low, high, log}}, a number or false, got {spec!r}")
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in (low, high)):
        raise TuneError(f"space: {where}: low and high must be finite numbers, got {low!r}, {high!r}")
    if not low < high:
        raise TuneError(f"space: {where}: expected low < high, got [{low}, {high}]")
    if log and low <= 0:
        raise TuneError(f"space: {where}: a log-uniform range needs low > 0, got {low}; add log = false")
    if integer and (low != int(low) or high != int(high)):
        raise TuneError(f"space: {where}: an integer setting needs integer bounds, got [{low}, {high}]")
    return float(low), float(high), log


@dataclass
class Space:
    """The searched dimensions and the pinned values (names as in `Dim`)."""

    dims: list[Dim]
    fixed: dict[str, float] = field(default_factory=dict)

    def defaults(self) -> dict[str, float]:
        """The default value of every searched dimension (the study's first trial)."""
        out: dict[str, float] = {}
        for d in self.dims:
            v = min(max(d.default, d.low), d.high)
            out[d.name] = int(round(v)) if d.integer else float(v)
        return out

    def distributions(self) -> dict[str, Any]:
        """Optuna distributions by parameter name."""
        return {d.name: d.distribution() for d in self.dims}

    def describe(self) -> list[dict[str, Any]]:
        """JSON-able list of the dimensions (stored with the study, compared on resume)."""
        return [asdict(d) for d in self.dims] + [{"name": k, "fixed": v} for k, v in sorted(self.fixed.items())]


def load_space(desc: SolverDescription, path: str | Path | None = None, with_settings: bool = False) -> Space:
    """The default space (`default_space`) with the overrides of a SPACE.toml.

    Tables ``[weights]``, ``[settings]`` and ``[groups]``; each key is a name and its value a range
    ``[low, high]`` (log-uniform), ``{low = .., high = .., log = false}``, a number (pinned to it) or
    ``false`` (left at its default, not searched)::

        [weights]
        qx = [0.5, 50]          # every entry of block qx
        "qx.2" = [10, 400]      # one entry (0-based index)
        qdu = false
        [settings]
        initial_penalty = [100, 10000]
        max_inner_iterations = {low = 100, high = 1000}
        [groups]
        "penalty_scale.obstacles" = [0.1, 10]

    TuneError names the first bad table, key or range.
    """
    import tomllib

    dims = {d.name: d for d in default_space(desc, with_settings)}
    fixed: dict[str, float] = {}
    if path is None:
        return Space(list(dims.values()), fixed)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except OSError as exc:
        raise TuneError(f"space {path}: cannot read the file ({exc.strerror})") from exc
    except tomllib.TOMLDecodeError as exc:
        raise TuneError(f"space {path}: not valid TOML ({exc})") from exc
    for table in data:
        if table not in ("weights", "settings", "groups") or not isinstance(data[table], dict):
            raise TuneError(f"space {path}: unknown table {table!r}; expected [weights], [settings] or [groups]")
    prefix = {"weights": "", "settings": "setting.", "groups": "group."}
    for table, entries in data.items():
        for key, spec in entries.items():
            if table == "weights" and key in desc.weights:      # a whole block
                names = [f"{key}.{i}" for i in range(len(desc.weights[key]))]
            else:
                names = [prefix[table] + key]
            for name in names:
                default, integer = _dim_default(name, desc)
                r = _range_from(spec, f"[{table}] {key}", integer, default)
                dims.pop(name, None)
                fixed.pop(name, None)
                if r is None:
                    continue
                if isinstance(r, float):
                    fixed[name] = int(r) if integer else r
                    continue
                low, high, log = r
                dims[name] = Dim(name, low, high, default, log=log, integer=integer)
    for name, value in fixed.items():
        if name.startswith("setting.") and not _settings_valid(name[8:], value, desc):
            raise TuneError(f"space {path}: {name} = {value} is not a valid setting value")
    for d in dims.values():
        if d.name.startswith("setting.") and not (_settings_valid(d.name[8:], d.low, desc)
                                                  and _settings_valid(d.name[8:], d.high, desc)):
            raise TuneError(f"space {path}: {d.name} range [{d.low}, {d.high}] holds invalid setting values")
    if not dims:
        raise TuneError(f"space {path}: nothing left to search (every entry pinned or switched off)")
    return Space(list(dims.values()), fixed)


@dataclass
class Setup:
    """The solver configuration of one trial: weight blocks, settings and group schedules."""

    weights: dict[str, list[float]]
    settings: dict[str, float]
    groups: dict[str, dict[str, float]] | None


def make_setup(values: dict[str, float], desc: SolverDescription) -> Setup:
    """Full weight blocks (defaults where not given), settings and group schedules of a trial.

    Group schedules are passed only when a group value differs from its default (so the default
    trial is the build's own schedule); then every group gets a penalty scale, a factor and a
    tolerance (1, the trial's penalty_factor and constraint_tolerance unless set per group), since
    per-group schedules replace the global ones in the solver."""
    weights = copy.deepcopy(desc.weights)
    settings: dict[str, float] = {}
    group_vals: dict[str, dict[str, float]] = {}
    for name, v in values.items():
        parts = name.split(".")
        if parts[0] == "setting":
            settings[parts[1]] = int(v) if parts[1] in desc.integer_settings else float(v)
        elif parts[0] == "group":
            if float(v) != _dim_default(name, desc)[0]:
                group_vals.setdefault(parts[1], {})[parts[2]] = float(v)
        else:
            weights[parts[0]][int(parts[1])] = float(v)
    groups = None
    if group_vals:
        factor = settings.get("penalty_factor", desc.settings.get("penalty_factor"))
        tol = settings.get("constraint_tolerance", desc.settings.get("constraint_tolerance"))
        groups = {
            "penalty_scale": {g: group_vals.get("penalty_scale", {}).get(g, 1.0) for g in desc.groups},
            "factor": {g: group_vals.get("factor", {}).get(g, factor) for g in desc.groups},
            "tolerance": {g: group_vals.get("tolerance", {}).get(g, tol) for g in desc.groups},
        }
    return Setup(weights, settings, groups)
