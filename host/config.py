"""Run configuration: scenario files (TOML), command-line overrides, validation.

A scenario is a TOML file of the keys of :class:`RunConfig` (see ``scenarios/``).
Every value is checked; a bad one raises :class:`ConfigError` whose one-line message
names the key and the allowed values. Command-line values override the file.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomli_w

from dualarm_hil.protocol.codec import CONTROLLER_KINDS
from dualarm_hil.protocol.named_files import list_names, resolve_named_toml
from dualarm_hil.protocol.parameters import INERTIA_UNCERTAINTY, SAMPLING_PERIOD_S

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on 3.10 only
    import tomli as tomllib

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"

CONTROLLERS = tuple(CONTROLLER_KINDS)
STRUCTURES = ("decentralized", "full")
DRIVES = ("ideal", "pwm")
CLOCKS = ("virtual", "wall")


class ConfigError(ValueError):
    """A scenario or command-line value is wrong; the message names the key."""


@dataclass
class RunConfig:
    """Everything one run needs. Units are in the names.

    | key                  | meaning                                               |
    |----------------------|-------------------------------------------------------|
    | scenario             | name of the scenario (file stem)                      |
    | controller           | adaptive or pid                                       |
    | structure            | decentralized or full (adaptive gains)                |
    | gains                | gain set name or TOML path ("" = the controller's default) |
    | trajectory           | command-generator trajectory name                     |
    | payload_kg           | payload at each end effector, [left, right]           |
    | uncertainty          | plant inertia scale − 1 (0.06 = the paper's +6 %)     |
    | duration_s           | simulated time of the trajectory (run: settle + it)   |
    | settle_s             | start pose held under control first (brakes released  |
    |                      | at t = 0); summary errors are scored after it         |
    | period_s             | control period Ts                                     |
    | substeps             | plant sub-steps per period (≥ 4)                      |
    | drive                | ideal (current) or pwm                                |
    | clock                | virtual (lock-step) or wall (real time)               |
    | seed                 | seed of every random source of the run                |
    | bus                  | bus spec (see ``protocol.bus.BusSpec.parse``)         |
    | watchdog_periods     | periods without a valid command before the safe state |
    | pass_max_rms_position_error_rad | pass criterion (0 = none)                  |
    | faults               | fault specs (see ``dualarm-hil faults``)              |
    | recover              | leave the safe state when the target answers again    |
    | recover_reset_adaptation | on recovery the target restarts its adaptation (else keeps it) |
    | reentry_s            | duration of the smooth re-entry to the trajectory     |
    | rearm_interval_periods | periods between ARM attempts in the safe state      |
    | realtime_priority    | SCHED_FIFO priority of host and target loops (0: off) |
    | start_timeout_s      | wall time the target has to start and report ARMED    |
    | bus_log              | bus-log file in the run directory; its suffix is the format |
    |                      | (.log candump -L, .asc, .blf, .mf4), or just the format |
    | start_unix_s         | the run's wall-clock start, Unix s (0: now); the      |
    |                      | virtual clock stamps its bus log from it              |
    | task                 | ``[task]`` table: the trajectory's task parameters (host.tasks) |
    """

    scenario: str = "default"
    controller: str = "adaptive"
    structure: str = "decentralized"
    gains: str = ""
    trajectory: str = "C"
    payload_kg: list[float] = field(default_factory=lambda: [4.0, 4.0])
    uncertainty: float = INERTIA_UNCERTAINTY
    duration_s: float = 5.0
    settle_s: float = 0.5
    period_s: float = SAMPLING_PERIOD_S
    substeps: int = 4
    drive: str = "ideal"
    clock: str = "virtual"
    seed: int = 0
    bus: str = "auto"
    watchdog_periods: int = 3
    pass_max_rms_position_error_rad: float = 0.0
    faults: list[str] = field(default_factory=list)
    recover: bool = False
    recover_reset_adaptation: bool = False
    reentry_s: float = 0.5
    rearm_interval_periods: int = 10
    realtime_priority: int = 0
    start_timeout_s: float = 15.0
    bus_log: str = "bus.log"
    start_unix_s: float = 0.0
    description: str = ""
    task: dict[str, float] = field(default_factory=dict)

    def validate(self) -> RunConfig:
        """Check every value; return self or raise ConfigError naming the key."""
        _choice("controller", self.controller, CONTROLLERS)
        _choice("structure", self.structure, STRUCTURES)
        _choice("drive", self.drive, DRIVES)
        _choice("clock", self.clock, CLOCKS)
        if len(self.payload_kg) != 2:
            raise ConfigError(f"payload_kg: expected 2 values [left, right], got {self.payload_kg}")
        for mass in self.payload_kg:
            _range("payload_kg", mass, 0.0, 50.0)
        _range("uncertainty", self.uncertainty, -0.5, 1.0)
        _range("duration_s", self.duration_s, 1e-3, 3600.0, low_open=False)
        _range("period_s", self.period_s, 1e-4, 0.1)
        _range("substeps", self.substeps, 4, 100)
        _range("seed", self.seed, 0, 2**32 - 1)
        _range("watchdog_periods", self.watchdog_periods, 1, 10_000)
        _range("pass_max_rms_position_error_rad", self.pass_max_rms_position_error_rad, 0.0, 10.0)
        _range("reentry_s", self.reentry_s, 1e-3, 60.0)
        _range("settle_s", self.settle_s, 0.0, 60.0)
        _range("rearm_interval_periods", self.rearm_interval_periods, 1, 100_000)
        _range("realtime_priority", self.realtime_priority, 0, 99)
        _range("start_timeout_s", self.start_timeout_s, 0.1, 3600.0)
        _range("start_unix_s", self.start_unix_s, 0.0, 1e11)
        _check_bus_log(self.bus_log)
        from dualarm_hil.host.faults import FaultSpecError, parse_fault

        for spec in self.faults:
            try:
                parse_fault(spec)
            except FaultSpecError as error:
                raise ConfigError(f"faults: {error}") from error
        from dualarm_hil.host.tasks import TaskParameterError, task_class

        try:
            task_class(self.trajectory).check(self.trajectory, self.task)
        except TaskParameterError as error:
            raise ConfigError(str(error)) from error
        return self

    @property
    def ticks(self) -> int:
        """Number of control periods in the run (the settle hold, then the trajectory)."""
        return max(1, round((self.settle_s + self.duration_s) / self.period_s))

    def to_toml(self) -> str:
        """The effective configuration, as saved in the run directory."""
        return tomli_w.dumps(dataclasses.asdict(self))


def _choice(key: str, value: object, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ConfigError(f"{key}: {value!r} is not one of {', '.join(allowed)}")


def _check_bus_log(value: str) -> None:
    from dualarm_hil.host.logformats import bus_log_file_name, format_available, format_name

    try:
        missing = format_available(format_name(Path(bus_log_file_name(value))))
    except ValueError as error:
        raise ConfigError(f"bus_log: {error}") from error
    if missing:
        raise ConfigError(f"bus_log: {value!r} needs {missing}")


def _range(key: str, value: float, low: float, high: float, low_open: bool = False) -> None:
    if not math.isfinite(value) or value < low or value > high or (low_open and value == low):
        raise ConfigError(f"{key}: {value!r} is out of range [{low}, {high}]")


_FIELDS = {f.name: f for f in dataclasses.fields(RunConfig)}


def _coerce(key: str, value: Any) -> Any:
    """Check the TOML type of one key against the dataclass field and convert ints to floats."""
    default = getattr(RunConfig(), key)
    if isinstance(default, bool):
        ok = isinstance(value, bool)
    elif isinstance(default, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif isinstance(default, float):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        value = float(value) if ok else value
    elif key == "faults":
        ok = isinstance(value, list) and all(isinstance(v, str) for v in value)
    elif key == "task":
        ok = isinstance(value, dict) and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value.values())
        value = {str(k): float(v) for k, v in value.items()} if ok else value
    elif isinstance(default, list):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            value = [float(value), float(value)]
        ok = isinstance(value, list) and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value
        )
        value = [float(v) for v in value] if ok else value
    else:
        ok = isinstance(value, str)
    if not ok:
        kind = type(default).__name__
        raise ConfigError(f"{key}: expected {kind}, got {type(value).__name__} {value!r}")
    return value


def config_from_mapping(values: Mapping[str, Any], base: RunConfig | None = None) -> RunConfig:
    """A RunConfig from ``base`` with ``values`` applied; unknown keys are refused."""
    config = dataclasses.replace(base) if base is not None else RunConfig()
    for key, value in values.items():
        if key not in _FIELDS:
            allowed = ", ".join(sorted(_FIELDS))
            raise ConfigError(f"{key}: unknown key (allowed: {allowed})")
        setattr(config, key, _coerce(key, value))
    return config


def resolve_scenario_path(name_or_path: str) -> Path:
    """A scenario name (a file in ``scenarios/``) or a path to a TOML file."""
    return resolve_named_toml(name_or_path, SCENARIO_DIR, "scenario", ConfigError)


def list_scenarios() -> list[str]:
    """Names of the scenarios shipped in ``scenarios/``."""
    return list_names(SCENARIO_DIR)


def load_scenario(name_or_path: str) -> RunConfig:
    """Read and validate a scenario file."""
    path = resolve_scenario_path(name_or_path)
    try:
        values = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"scenario: {path} is not valid TOML: {error}") from error
    values.setdefault("scenario", path.stem)
    return config_from_mapping(values).validate()
