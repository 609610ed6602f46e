"""The campaign file: base scenario, axes, sampling, repetitions, controllers, metrics.

A campaign file is TOML::

    description = "payload x latency x seed"
    scenario = "paper-joint-4kg"      # shipped name or a .toml path (relative to this file)
    samples = 100                     # draws of the distribution axes (seeded)
    sampling = "lhs"                  # "lhs" (Latin hypercube, scipy.stats.qmc) or "random"
    seed = 2026                       # seed of the sampling
    repetitions = 1                   # runs per point; repetition r adds r to the run's seed
    controllers = ["adaptive", "pid"] # each point with each law (default: the scenario's)
    metrics = ["rms_error_max_rad", "late_commands"]   # the first is the one plotted

    [run]                             # RunConfig keys applied to every run
    duration_s = 1.0
    faults = ["sensor=noise:2"]

    [axes.payload_kg]                 # an axis on a RunConfig key ...
    uniform = [0.0, 6.0]
    [axes.latency_ms]                 # ... or on a fault: {value} is replaced by each value
    fault = "latency={value}ms"
    log-uniform = [0.05, 2.0]
    [axes.seed]
    values = [1, 2, 3]                # a grid axis (also: range = "0..2:5")

An axis is a **grid** (``values = [...]`` or ``range = "A..B:N"``, N evenly spaced values)
or a **distribution** (``uniform = [LO, HI]``, ``normal = [MEAN, STD]`` with an optional
``clip = [LO, HI]``, ``log-uniform = [LO, HI]``, ``choice = [...]``). The points are the
product of the grid axes with ``samples`` draws of the distribution axes (the same draws at
every grid point and for every controller, so comparisons are paired), times the
controllers, times the repetitions. Each point has a key (a hash of its values, controller
and repetition) by which the result table is deduplicated and a campaign resumed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
import sys
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dualarm_hil.host.campaign.metrics import METRICS

if TYPE_CHECKING:
    from dualarm_hil.host.config import RunConfig

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on 3.10 only
    import tomli as tomllib

CAMPAIGN_DIR = Path(__file__).resolve().parent.parent.parent / "campaigns"
SAMPLINGS = ("lhs", "random")
MAX_POINTS = 1_000_000
_TOP_KEYS = {"description", "scenario", "samples", "sampling", "seed", "repetitions",
             "controllers", "metrics", "run", "axes", "gather_runs"}
_RANGE = re.compile(r"^\s*(?P<a>[-+0-9.eE]+)\s*\.\.\s*(?P<b>[-+0-9.eE]+)\s*:\s*(?P<n>\d+)\s*$")

Value = float | int | str


class CampaignSpecError(ValueError):
    """A malformed campaign file; the one-line message names the key and the problem."""


# --------------------------------------------------------------------------- designs
class Design(ABC):
    """How an axis gets its values: a grid lists them, a distribution is sampled."""

    sampled: bool = True

    @abstractmethod
    def describe(self) -> str:
        """Short text for the campaign summary, e.g. ``uniform(0, 6)``."""


@dataclass(frozen=True)
class GridValues(Design):
    """Every value is run (the axes' product)."""

    values: tuple[Value, ...]
    sampled = False

    def describe(self) -> str:
        return f"grid of {len(self.values)}"


class Distribution(Design):
    """A sampled axis: maps unit-interval draws u in [0, 1) to values (inverse CDF)."""

    @abstractmethod
    def from_unit(self, u: np.ndarray) -> list[Value]:
        """The values at the unit draws ``u``."""


@dataclass(frozen=True)
class Uniform(Distribution):
    low: float
    high: float

    def from_unit(self, u: np.ndarray) -> list[Value]:
        return [float(v) for v in self.low + u * (self.high - self.low)]

    def describe(self) -> str:
        return f"uniform({self.low:g}, {self.high:g})"


@dataclass(frozen=True)
class LogUniform(Distribution):
    low: float
    high: float

    def from_unit(self, u: np.ndarray) -> list[Value]:
        log_low, log_high = math.log(self.low), math.log(self.high)
        return [float(v) for v in np.exp(log_low + u * (log_high - log_low))]

    def describe(self) -> str:
        return f"log-uniform({self.low:g}, {self.high:g})"


@dataclass(frozen=True)
class Normal(Distribution):
    mean: float
    std: float
    clip: tuple[float, float] | None = None

    def from_unit(self, u: np.ndarray) -> list[Value]:
        from scipy.stats import norm

        values = norm.ppf(np.clip(u, 1e-12, 1 - 1e-12), loc=self.mean, scale=self.std)
        if self.clip is not None:
            values = np.clip(values, *self.clip)
        return [float(v) for v in values]

    def describe(self) -> str:
        clip = f" clipped to [{self.clip[0]:g}, {self.clip[1]:g}]" if self.clip else ""
        return f"normal({self.mean:g}, {self.std:g}){clip}"


@dataclass(frozen=True)
class Choice(Distribution):
    values: tuple[Value, ...]

    def from_unit(self, u: np.ndarray) -> list[Value]:
        indices = np.minimum((u * len(self.values)).astype(int), len(self.values) - 1)
        return [self.values[i] for i in indices]

    def describe(self) -> str:
        return f"choice of {len(self.values)}"


# --------------------------------------------------------------------------- targets
class Target(ABC):
    """What an axis value changes in a run."""

    @abstractmethod
    def apply(self, value: Value, overrides: dict[str, Any]) -> None:
        """Put ``value`` into the run's overrides (RunConfig keys, ``extra_faults`` list)."""


@dataclass(frozen=True)
class KeyTarget(Target):
    """A RunConfig key, e.g. ``payload_kg`` (an int key gets the value rounded)."""

    key: str
    integer: bool

    def apply(self, value: Value, overrides: dict[str, Any]) -> None:
        overrides[self.key] = round(float(value)) if self.integer else value


@dataclass(frozen=True)
class FaultTarget(Target):
    """A fault spec template: ``{value}`` is replaced; a null fault (latency 0) is left out."""

    template: str

    def spec(self, value: Value) -> str:
        text = f"{value:.6g}" if isinstance(value, float) else str(value)
        return self.template.replace("{value}", text)

    def apply(self, value: Value, overrides: dict[str, Any]) -> None:
        from dualarm_hil.host.faults import FaultSpecError
        from dualarm_hil.host.sweep.grid import is_null_fault

        spec = self.spec(value)
        try:
            null = is_null_fault(spec)
        except FaultSpecError:
            null = False  # the run's validation names the bad spec
        if not null:
            overrides["extra_faults"] = [*overrides.get("extra_faults", []), spec]


@dataclass(frozen=True)
class Axis:
    """One campaign axis: its name (a table column), what it changes and how it is drawn."""

    name: str
    target: Target
    design: Design


# --------------------------------------------------------------------------- points
@dataclass(frozen=True)
class Point:
    """One run of the campaign: its key, axis values, controller and repetition."""

    key: str
    index: int
    controller: str
    repetition: int
    values: dict[str, Value]
    overrides: dict[str, Any] = field(hash=False)


def point_key(values: dict[str, Value], controller: str, repetition: int) -> str:
    """A stable 16-hex key of a point (the result table's dedupe key)."""
    text = json.dumps({"values": values, "controller": controller, "repetition": repetition},
                      sort_keys=True, default=str)
    return hashlib.sha1(text.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class CampaignSpec:
    """A parsed campaign file."""

    name: str
    description: str
    scenario: str
    run: dict[str, Any]
    axes: tuple[Axis, ...]
    samples: int
    sampling: str
    seed: int
    repetitions: int
    controllers: tuple[str, ...]
    metrics: tuple[str, ...]
    gather_runs: bool = False

    @property
    def grid_axes(self) -> tuple[Axis, ...]:
        return tuple(a for a in self.axes if not a.design.sampled)

    @property
    def sampled_axes(self) -> tuple[Axis, ...]:
        return tuple(a for a in self.axes if a.design.sampled)

    def designs(self) -> list[dict[str, Value]]:
        """The axis values of every design row: grid product x samples (grid fastest last)."""
        import itertools

        draws = self._draws()
        grid = [a.design.values for a in self.grid_axes if isinstance(a.design, GridValues)]
        rows = []
        for combo in itertools.product(*grid):
            for draw in draws:
                row = dict(zip((a.name for a in self.grid_axes), combo, strict=True))
                row.update(draw)
                rows.append({a.name: row[a.name] for a in self.axes})
        return rows

    def _draws(self) -> list[dict[str, Value]]:
        axes = self.sampled_axes
        if not axes:
            return [{}]
        if self.sampling == "lhs":
            from scipy.stats import qmc

            unit = qmc.LatinHypercube(d=len(axes), seed=self.seed).random(self.samples)
        else:
            unit = np.random.default_rng(self.seed).random((self.samples, len(axes)))
        columns = [a.design.from_unit(unit[:, i]) for i, a in enumerate(axes)
                   if isinstance(a.design, Distribution)]
        return [{a.name: columns[i][row] for i, a in enumerate(axes)}
                for row in range(self.samples)]

    def points(self) -> list[Point]:
        """Every run: design rows x controllers x repetitions, each with its overrides."""
        points: list[Point] = []
        for values in self.designs():
            for controller in self.controllers:
                for repetition in range(self.repetitions):
                    points.append(self._point(len(points), values, controller, repetition))
        return points

    def _point(self, index: int, values: dict[str, Value], controller: str,
               repetition: int) -> Point:
        overrides: dict[str, Any] = {k: v for k, v in self.run.items() if k != "faults"}
        overrides["extra_faults"] = list(self.run.get("faults", []))  # added to the scenario's
        if controller:
            overrides["controller"] = controller
        for axis in self.axes:
            axis.target.apply(values[axis.name], overrides)
        key = point_key(values, controller, repetition)
        return Point(key, index, controller, repetition, dict(values), overrides)


# --------------------------------------------------------------------------- parsing
def resolve_campaign_path(name_or_path: str | Path) -> Path:
    """A shipped campaign name (``campaigns/NAME.toml``) or a path to a TOML file."""
    from dualarm_hil.common.named_files import resolve_named_toml

    return resolve_named_toml(name_or_path, CAMPAIGN_DIR, "campaign", CampaignSpecError)


def load_campaign(name_or_path: str | Path) -> CampaignSpec:
    """Read and check a campaign file; CampaignSpecError names the first problem."""
    path = resolve_campaign_path(name_or_path)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as error:
        raise CampaignSpecError(f"campaign: {path} is not valid TOML: {error}") from error
    except (OSError, UnicodeDecodeError) as error:
        raise CampaignSpecError(f"campaign: cannot read {path}: {error}") from error
    return parse_campaign(data, path)


def parse_campaign(data: dict[str, Any], path: Path) -> CampaignSpec:
    """The campaign of a parsed TOML mapping (``path`` names it and anchors relative paths)."""
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        allowed = ", ".join(sorted(_TOP_KEYS))
        raise CampaignSpecError(f"{unknown[0]}: unknown key (allowed: {allowed})")
    scenario = _scenario(data.get("scenario", "paper-joint-4kg"), path)
    run = _table(data, "run")
    axes = tuple(_axis(name, table) for name, table in _table(data, "axes").items())
    if not axes:
        raise CampaignSpecError("axes: a campaign needs at least one axis ([axes.NAME])")
    sampled = any(a.design.sampled for a in axes)
    samples = _int(data, "samples", 1 if not sampled else None, 1)
    if not sampled and samples != 1:
        raise CampaignSpecError("samples: only distribution axes are sampled; this campaign "
                                "has grid axes only (leave samples out)")
    sampling = data.get("sampling", "lhs")
    if sampling not in SAMPLINGS:
        raise CampaignSpecError(f"sampling: {sampling!r} is not one of {', '.join(SAMPLINGS)}")
    controllers = _controllers(data.get("controllers", [""]))
    metrics = _metrics(data.get("metrics", ["rms_error_max_rad", "max_error_rad",
                                            "late_commands"]))
    spec = CampaignSpec(
        name=path.stem, description=str(data.get("description", "")), scenario=scenario,
        run=run, axes=axes, samples=samples, sampling=sampling,
        seed=_int(data, "seed", 0, 0), repetitions=_int(data, "repetitions", 1, 1),
        controllers=controllers, metrics=metrics,
        gather_runs=_bool(data, "gather_runs", False),
    )
    total = len(spec.designs()) * len(controllers) * spec.repetitions
    if total > MAX_POINTS:
        raise CampaignSpecError(f"campaign: {total} runs is more than {MAX_POINTS}")
    _check_runs(spec)
    return spec


def _scenario(value: Any, path: Path) -> str:
    if not isinstance(value, str):
        raise CampaignSpecError(f"scenario: expected a name or a path, got {value!r}")
    candidate = Path(value)
    if candidate.suffix == ".toml" and not candidate.is_absolute():
        candidate = (path.parent / candidate)
        return str(candidate.resolve())
    return value


def _table(data: dict[str, Any], key: str) -> dict[str, Any]:
    value = data.get(key, {})
    if not isinstance(value, dict):
        raise CampaignSpecError(f"{key}: expected a table [{key}], got {value!r}")
    return dict(value)


def _int(data: dict[str, Any], key: str, default: int | None, low: int) -> int:
    value = data.get(key, default)
    if value is None:
        raise CampaignSpecError(f"{key}: required with distribution axes (number of draws)")
    if not isinstance(value, int) or isinstance(value, bool) or value < low:
        raise CampaignSpecError(f"{key}: expected an integer >= {low}, got {value!r}")
    return value


def _bool(data: dict[str, Any], key: str, default: bool) -> bool:
    value = data.get(key, default)
    if not isinstance(value, bool):
        raise CampaignSpecError(f"{key}: expected true or false, got {value!r}")
    return value


def _controllers(value: Any) -> tuple[str, ...]:
    from dualarm_hil.host.config import CONTROLLER_NAMES

    if not isinstance(value, list) or not value or len(set(value)) != len(value):
        raise CampaignSpecError(f"controllers: expected a list of distinct names, got {value!r}")
    for name in value:
        if name not in (*CONTROLLER_NAMES, ""):
            raise CampaignSpecError(
                f"controllers: {name!r} is not one of {', '.join(CONTROLLER_NAMES)}")
    return tuple(value)


def _metrics(value: Any) -> tuple[str, ...]:
    if not isinstance(value, list) or not value:
        raise CampaignSpecError(f"metrics: expected a list of names, got {value!r}")
    for name in value:
        if name not in METRICS:
            raise CampaignSpecError(f"metrics: {name!r} is not one of {', '.join(METRICS)}")
    return tuple(value)


_DESIGN_KEYS = ("values", "range", "uniform", "normal", "log-uniform", "choice")


def _axis(name: str, table: Any) -> Axis:
    where = f"axes.{name}"
    if not isinstance(table, dict):
        raise CampaignSpecError(f"{where}: expected a table [axes.{name}], got {table!r}")
    unknown = sorted(set(table) - {*_DESIGN_KEYS, "fault", "key", "clip"})
    if unknown:
        raise CampaignSpecError(f"{where}: unknown key {unknown[0]!r} (allowed: fault, key, clip, "
                                f"{', '.join(_DESIGN_KEYS)})")
    given = [k for k in _DESIGN_KEYS if k in table]
    if len(given) != 1:
        raise CampaignSpecError(f"{where}: give exactly one of {', '.join(_DESIGN_KEYS)} "
                                f"(found {len(given)})")
    target = _target(where, name, table)
    design = _design(where, given[0], table[given[0]], table.get("clip"))
    if isinstance(target, KeyTarget) and target.integer and isinstance(design, Distribution) \
            and not isinstance(design, Choice):
        raise CampaignSpecError(f"{where}: {target.key} is an integer; use values, range or "
                                f"choice")
    return Axis(name, target, design)


def _target(where: str, name: str, table: dict[str, Any]) -> Target:
    from dualarm_hil.host.config import RunConfig

    if "fault" in table:
        template = table["fault"]
        if not isinstance(template, str) or "{value}" not in template:
            raise CampaignSpecError(f"{where}: fault must be a spec holding {{value}}, e.g. "
                                    f"'latency={{value}}ms', got {template!r}")
        return FaultTarget(template)
    key = table.get("key", name)
    defaults = RunConfig()
    if key in ("faults", "bus", "scenario", "description") or not hasattr(defaults, key):
        raise CampaignSpecError(f"{where}: {key!r} is not a RunConfig key to vary (name the "
                                f"axis after one, give key = '...', or fault = '...{{value}}')")
    default = getattr(defaults, key)
    return KeyTarget(key, isinstance(default, int) and not isinstance(default, bool))


def _numbers(where: str, value: Any, count: int | None = None) -> tuple[float, ...]:
    if not isinstance(value, list) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            for v in value) or (count is not None and len(value) != count):
        shape = f"{count} numbers" if count else "a list of numbers"
        raise CampaignSpecError(f"{where}: expected {shape}, got {value!r}")
    return tuple(float(v) for v in value)


def _design(where: str, kind: str, value: Any, clip: Any) -> Design:
    where = f"{where}.{kind}"
    if clip is not None and kind != "normal":
        raise CampaignSpecError(f"{where}: clip applies to normal only")
    if kind in ("values", "choice"):
        if not isinstance(value, list) or not value or not all(
                isinstance(v, (int, float, str)) and not isinstance(v, bool) for v in value):
            raise CampaignSpecError(f"{where}: expected a non-empty list, got {value!r}")
        return GridValues(tuple(value)) if kind == "values" else Choice(tuple(value))
    if kind == "range":
        return GridValues(_range(where, value))
    low, high = _numbers(where, value, 2)
    if kind == "normal":
        if high <= 0:
            raise CampaignSpecError(f"{where}: the standard deviation must be > 0, got {high:g}")
        bounds = _numbers(f"{where}.clip", clip, 2) if clip is not None else None
        if bounds is not None and not bounds[0] < bounds[1]:
            raise CampaignSpecError(f"{where}.clip: needs LO < HI, got {list(bounds)}")
        return Normal(low, high, (bounds[0], bounds[1]) if bounds else None)
    if not low < high:
        raise CampaignSpecError(f"{where}: needs LO < HI, got {[low, high]}")
    if kind == "log-uniform" and low <= 0:
        raise CampaignSpecError(f"{where}: needs 0 < LO, got {low:g}")
    return LogUniform(low, high) if kind == "log-uniform" else Uniform(low, high)


def _range(where: str, value: Any) -> tuple[float, ...]:
    match = _RANGE.match(value) if isinstance(value, str) else None
    if match is None:
        raise CampaignSpecError(f"{where}: expected 'A..B:N' (N >= 2 values from A to B), "
                                f"got {value!r}")
    try:
        low, high, count = float(match["a"]), float(match["b"]), int(match["n"])
    except ValueError as error:
        raise CampaignSpecError(f"{where}: bad number in {value!r}") from error
    if count < 2 or not low < high:
        raise CampaignSpecError(f"{where}: needs A < B and N >= 2, got {value!r}")
    return tuple(float(v) for v in np.linspace(low, high, count))


def _check_runs(spec: CampaignSpec) -> None:
    """Every value of every axis must make a valid run (checked on the first design row)."""
    from dualarm_hil.host.config import ConfigError
    from dualarm_hil.host.run_commands import build_config

    rows = spec.designs()
    probes = [rows[0], *({**rows[0], a.name: v} for a in spec.grid_axes
                         if isinstance(a.design, GridValues) for v in a.design.values)]
    for controller in spec.controllers:
        for values in probes[:200]:
            point = spec._point(0, values, controller, 0)
            try:
                build_config(spec.scenario, dict(point.overrides))
            except ConfigError as error:
                raise CampaignSpecError(f"{_blame(values)}{error}") from error


def _blame(values: dict[str, Value]) -> str:
    text = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                     for k, v in values.items())
    return f"at {text}: " if text else ""


def run_config(spec: CampaignSpec, point: Point) -> RunConfig:
    """The validated RunConfig of one point (ConfigError if a sampled value is out of range);
    repetition r runs with the seed + r."""
    from dualarm_hil.host.run_commands import build_config

    config = build_config(spec.scenario, dict(point.overrides))
    return dataclasses.replace(config, seed=config.seed + point.repetition).validate()


def axis_columns(axes: Sequence[Axis]) -> list[str]:
    """The table's axis columns, in file order."""
    return [axis.name for axis in axes]
