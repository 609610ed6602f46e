"""Run configuration: parsed once, at the edge, from a scenario file and the command line.

A scenario is a TOML file of the keys of :class:`RunConfig` (see ``scenarios/``).
:func:`build_config` applies the command-line values over it; every value goes
through the same rules (:func:`config_from_mapping`): types checked, the payload
made a per-arm tuple, fault specs parsed into typed faults, names checked against
their one list. A bad value raises :class:`ConfigError` whose one-line message
names the key and the allowed values. The result is frozen and handed on unchanged.

One function turns values back into ``run`` options (:func:`config_argv`, used by
the HIL plugin, the target launcher and campaigns); :meth:`RunConfig.to_toml` is
the effective configuration saved in a run directory.

To add a key: a field (with its unit in the name, and a row in the table below),
its rule in :data:`_RULES` if it has a range or a list of names, and its option in
``host.run_commands`` (the option's name in :data:`OPTION_NAMES` if it is not
``--key-with-dashes``).
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomli_w

from dualarm_hil.common.named_files import list_names, resolve_named_toml
from dualarm_hil.host.clocks import CLOCK_NAMES
from dualarm_hil.host.faults import Fault, FaultSpecError, parse_faults
from dualarm_hil.host.payload import PayloadError, format_payload_kg, parse_payload_kg
from dualarm_hil.paper.parameters import INERTIA_UNCERTAINTY, SAMPLING_PERIOD_S
from dualarm_hil.protocol.codec import (
    CONTROLLER_NAMES,
    DRIVE_MODE_ALIASES,
    DRIVE_MODE_NAMES,
    STRUCTURE_NAMES,
)
from dualarm_hil.protocol.errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on 3.10 only
    import tomli as tomllib

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"
#: What conflicting frames on the bus do (host.integrity).
ON_CONFLICT = ("safe", "count")

__all__ = ["CLOCK_NAMES", "CONTROLLER_NAMES", "DRIVE_MODE_NAMES", "ON_CONFLICT",
           "STRUCTURE_NAMES", "ConfigError", "RunConfig", "build_config", "config_argv",
           "config_from_mapping", "list_scenarios", "load_scenario", "resolve_scenario_path"]


@dataclass(frozen=True)
class RunConfig:
    """Everything one run needs. Units are in the names.

    | key                  | meaning                                               |
    |----------------------|-------------------------------------------------------|
    | scenario             | name of the scenario (file stem)                      |
    | controller           | adaptive or pid                                       |
    | structure            | decentralized or full (adaptive gains)                |
    | gains                | gain set name or TOML path ("" = the controller's default) |
    | trajectory           | command-generator trajectory name                     |
    | payload_kg           | payload at each end effector, (left, right)           |
    | uncertainty          | plant inertia scale − 1 (0.06 = the paper's +6 %)     |
    | duration_s           | simulated time of the trajectory (run: settle + it)   |
    | settle_s             | start pose held under control first (brakes released  |
    |                      | at t = 0); summary errors are scored after it         |
    | period_s             | control period Ts                                     |
    | substeps             | plant sub-steps per period (≥ 4)                      |
    | drive                | current or pwm (the drive model and the command's mode) |
    | clock                | virtual (lock-step) or wall (real time)               |
    | seed                 | seed of every random source of the run                |
    | bus                  | bus spec (see ``protocol.bus.BusSpec.parse``)         |
    | watchdog_periods     | periods without a valid command before the safe state |
    | pass_max_rms_position_error_rad | pass criterion (0 = none)                  |
    | pass_max_position_error_rad | pass criterion on the largest error (0 = none)  |
    | auth                 | SecOC-style frame authentication (per-run key)        |
    | on_conflict          | safe (safe state) or count, on conflicting frames     |
    | max_log_mb           | end the run (exit 1) when its files pass this (0: no cap) |
    | faults               | typed faults (specs: see ``dualarm-hil faults``)      |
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
    payload_kg: tuple[float, float] = (4.0, 4.0)
    uncertainty: float = INERTIA_UNCERTAINTY
    duration_s: float = 5.0
    settle_s: float = 0.5
    period_s: float = SAMPLING_PERIOD_S
    substeps: int = 4
    drive: str = "current"
    clock: str = "virtual"
    seed: int = 0
    bus: str = "auto"
    watchdog_periods: int = 3
    pass_max_rms_position_error_rad: float = 0.0
    pass_max_position_error_rad: float = 0.0
    auth: bool = False
    on_conflict: str = "safe"
    max_log_mb: float = 0.0
    faults: tuple[Fault, ...] = ()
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
        for key, rule in _RULES.items():
            rule(key, getattr(self, key))
        _check_task(self)
        return self

    @property
    def ticks(self) -> int:
        """Number of control periods in the run (the settle hold, then the trajectory)."""
        return max(1, round((self.settle_s + self.duration_s) / self.period_s))

    @property
    def fault_specs(self) -> list[str]:
        """The faults as spec text."""
        return [fault.spec for fault in self.faults]

    def to_mapping(self) -> dict[str, Any]:
        """The keys and plain (TOML/JSON) values: faults as specs, the payload a list."""
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        values.update(payload_kg=list(self.payload_kg), faults=self.fault_specs)
        return values

    def to_toml(self) -> str:
        """The effective configuration, as saved in the run directory."""
        return tomli_w.dumps(self.to_mapping())

    def to_argv(self, keys: Iterable[str]) -> list[str]:
        """``run`` options that set ``keys`` to this configuration's values."""
        return config_argv({key: getattr(self, key) for key in keys})


# --------------------------------------------------------------------------- rules
def _choice(allowed: Iterable[str]) -> Callable[[str, Any], None]:
    names = tuple(allowed)

    def check(key: str, value: Any) -> None:
        if value not in names:
            raise ConfigError(f"{key}: {value!r} is not one of {', '.join(names)}")

    return check


def _range(low: float, high: float) -> Callable[[str, Any], None]:
    def check(key: str, value: Any) -> None:
        if not math.isfinite(value) or value < low or value > high:
            raise ConfigError(f"{key}: {value!r} is out of range [{low}, {high}]")

    return check


def _trajectory(key: str, value: Any) -> None:
    from dualarm_hil.host.trajectories import TRAJECTORIES

    _choice(sorted(TRAJECTORIES))(key, value)


def _bus_log(key: str, value: Any) -> None:
    from dualarm_hil.host.logformats import bus_log_file_name, format_available, format_name

    try:
        missing = format_available(format_name(Path(bus_log_file_name(value))))
    except ValueError as error:
        raise ConfigError(f"{key}: {error}") from error
    if missing:
        raise ConfigError(f"{key}: {value!r} needs {missing}")


def _check_task(config: RunConfig) -> None:
    """The ``[task]`` table against the trajectory's task (a rule on two keys)."""
    from dualarm_hil.host.tasks import TaskParameterError, task_class

    try:
        task_class(config.trajectory).check(config.trajectory, config.task)
    except TaskParameterError as error:
        raise ConfigError(str(error)) from error


#: The rule of every key that has one (types are checked by the fields' types).
#: Longest scenario name (it names the run, the summary and, sanitized, the run directory).
MAX_SCENARIO_NAME_CHARS = 128


def _scenario_name(key: str, value: Any) -> None:
    if not isinstance(value, str) or not value.strip():
        raise ConfigError(f"{key}: a name of 1..{MAX_SCENARIO_NAME_CHARS} characters, "
                          f"got {value!r}")
    if len(value) > MAX_SCENARIO_NAME_CHARS:
        raise ConfigError(f"{key}: the name has {len(value)} characters, allowed at most "
                          f"{MAX_SCENARIO_NAME_CHARS}")
    if not value.isprintable():
        raise ConfigError(f"{key}: {value!r} has control characters")


_RULES: dict[str, Callable[[str, Any], None]] = {
    "scenario": _scenario_name,
    "controller": _choice(CONTROLLER_NAMES),
    "structure": _choice(STRUCTURE_NAMES),
    "drive": _choice(DRIVE_MODE_NAMES),
    "clock": _choice(CLOCK_NAMES),
    "trajectory": _trajectory,
    "uncertainty": _range(-0.5, 1.0),
    "duration_s": _range(1e-3, 3600.0),
    "period_s": _range(1e-4, 0.1),
    "substeps": _range(4, 100),
    "seed": _range(0, 2**32 - 1),
    "watchdog_periods": _range(1, 10_000),
    "pass_max_rms_position_error_rad": _range(0.0, 10.0),
    "pass_max_position_error_rad": _range(0.0, 10.0),
    "on_conflict": _choice(ON_CONFLICT),
    "max_log_mb": _range(0.0, 1e7),
    "reentry_s": _range(1e-3, 60.0),
    "settle_s": _range(0.0, 60.0),
    "rearm_interval_periods": _range(1, 100_000),
    "realtime_priority": _range(0, 99),
    "start_timeout_s": _range(0.1, 3600.0),
    "start_unix_s": _range(0.0, 1e11),
    "bus_log": _bus_log,
}

_FIELDS = {f.name: f for f in dataclasses.fields(RunConfig)}
_DEFAULT = RunConfig()


def _payload(key: str, value: Any) -> tuple[float, float]:
    try:
        return parse_payload_kg(value)
    except (PayloadError, TypeError) as error:
        raise ConfigError(f"{key}: {error}") from None


def _faults(key: str, value: Any) -> tuple[Fault, ...]:
    if not isinstance(value, (list, tuple)) or not all(
            isinstance(v, (str, Fault)) for v in value):
        raise ConfigError(f"{key}: expected a list of fault specs, got {value!r}")
    try:
        return parse_faults(value)
    except FaultSpecError as error:
        raise ConfigError(f"{key}: {error}") from error


def _task(key: str, value: Any) -> dict[str, float]:
    if not (isinstance(value, dict) and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value.values())):
        raise ConfigError(f"{key}: expected a table of numbers, got {type(value).__name__} "
                          f"{value!r}")
    return {str(k): float(v) for k, v in value.items()}


def _drive(key: str, value: Any) -> str:
    text = _typed(key, value, str)
    return DRIVE_MODE_ALIASES.get(text, text)


#: Conversions beyond the plain type check.
_CONVERT: dict[str, Callable[[str, Any], Any]] = {
    "payload_kg": _payload, "faults": _faults, "drive": _drive, "task": _task,
}


def _typed(key: str, value: Any, kind: type) -> Any:
    """``value`` as ``kind`` (bool, int, float or str); ints are taken as floats."""
    is_number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if kind is bool:
        ok = isinstance(value, bool)
    elif kind is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif kind is float:
        ok, value = is_number, float(value) if is_number else value
    else:
        ok = isinstance(value, str)
    if not ok:
        raise ConfigError(f"{key}: expected {kind.__name__}, got {type(value).__name__} "
                          f"{value!r}")
    return value


def _coerce(key: str, value: Any) -> Any:
    """One value of ``key`` from a scenario file or the command line, typed."""
    convert = _CONVERT.get(key)
    if convert is not None:
        return convert(key, value)
    return _typed(key, value, type(getattr(_DEFAULT, key)))


def config_from_mapping(values: Mapping[str, Any], base: RunConfig | None = None) -> RunConfig:
    """A RunConfig from ``base`` with ``values`` applied; unknown keys are refused."""
    typed: dict[str, Any] = {}
    for key, value in values.items():
        if key not in _FIELDS:
            allowed = ", ".join(sorted(_FIELDS))
            raise ConfigError(f"{key}: unknown key (allowed: {allowed})")
        typed[key] = _coerce(key, value)
    return dataclasses.replace(base if base is not None else _DEFAULT, **typed)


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
        values = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"scenario: {path} is not valid TOML: {error}") from error
    except UnicodeDecodeError as error:
        raise ConfigError(f"scenario: {path} is not UTF-8 text (byte {error.start}: "
                          f"{error.reason}); TOML files are UTF-8") from None
    except OSError as error:
        raise ConfigError(f"scenario: cannot read {path}: {error.strerror}") from None
    values.setdefault("scenario", path.stem)
    return config_from_mapping(values).validate()


def build_config(scenario: str, overrides: Mapping[str, Any]) -> RunConfig:
    """The scenario with the command-line values applied (None: not given); ``extra_faults``
    are added to the scenario's faults. ConfigError on a bad value."""
    config = load_scenario(scenario)
    given = {k: v for k, v in overrides.items() if v is not None and k != "extra_faults"}
    extra_faults = tuple(overrides.get("extra_faults") or ())
    if extra_faults:
        given["faults"] = (*config.faults, *extra_faults)
    return config_from_mapping(given, config).validate()


# --------------------------------------------------------------------------- argv
#: ``run`` option of each key whose name is not ``--key-with-dashes``.
OPTION_NAMES = {
    "payload_kg": "--payload", "duration_s": "--duration", "period_s": "--period",
    "realtime_priority": "--realtime", "start_timeout_s": "--start-timeout",
    "faults": "--fault", "extra_faults": "--fault",
}
#: Keys that are not ``run`` options (set in a scenario file only).
FILE_ONLY_KEYS = frozenset({"description", "recover_reset_adaptation", "reentry_s",
                            "rearm_interval_periods", "substeps",
                            "pass_max_rms_position_error_rad", "pass_max_position_error_rad",
                            "start_unix_s", "task"})


def option_name(key: str) -> str:
    """The ``run`` option that sets ``key``."""
    return OPTION_NAMES.get(key, "--" + key.replace("_", "-"))


def key_of(name: str) -> str:
    """The key set by an option given as a Python name (``duration`` → ``duration_s``);
    a key is its own name."""
    if name in _FIELDS or name == "extra_faults":
        return name
    by_option = {option_name(key)[2:].replace("-", "_"): key for key in _FIELDS}
    return by_option.get(name, name)


def _option_text(value: Any) -> str:
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, tuple) and len(value) == 2 and all(
            isinstance(v, float) for v in value):
        return format_payload_kg((value[0], value[1]))
    return str(value)


def config_argv(values: Mapping[str, Any]) -> list[str]:
    """``run`` options that set these keys (the inverse of the command line's parsing).

    Booleans become ``--key`` / ``--no-key``, faults one ``--fault SPEC`` each, the
    payload ``4.0`` or ``4.0,6.0``, floats their exact ``repr``; None is left out.
    """
    argv: list[str] = []
    for key, value in values.items():
        option = option_name(key)
        if value is None:
            continue
        if isinstance(value, bool):
            argv.append(option if value else "--no-" + option[2:])
        elif key in ("faults", "extra_faults"):
            for fault in value:
                argv += [option, str(fault)]
        elif key == "payload_kg":
            argv += [option, format_payload_kg(parse_payload_kg(value))]
        else:
            argv += [option, _option_text(value)]
    return argv
