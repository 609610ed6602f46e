"""Scenario files and run configuration: every bad value is refused naming its key."""

from __future__ import annotations

from pathlib import Path

import pytest

from dualarm_hil.host.config import (
    ConfigError,
    config_from_mapping,
    list_scenarios,
    load_scenario,
)

REQUIRED_SCENARIOS = [
    "paper-joint-4kg", "paper-joint-6kg", "paper-velocity-D", "paper-pid-4kg", "b-shape",
]


@pytest.mark.parametrize("name", REQUIRED_SCENARIOS)
def test_shipped_scenarios_load(name: str) -> None:
    config = load_scenario(name)
    assert config.scenario == name
    assert name in list_scenarios()


@pytest.mark.parametrize(
    ("values", "key"),
    [
        ({"controler": "pid"}, "controler"),
        ({"controller": "lqr"}, "controller"),
        ({"payload_kg": -1.0}, "payload_kg"),
        ({"payload_kg": [1.0]}, "payload_kg"),
        ({"duration_s": "long"}, "duration_s"),
        ({"period_s": 0.0}, "period_s"),
        ({"substeps": 2}, "substeps"),
        ({"clock": "sundial"}, "clock"),
        ({"seed": 1.5}, "seed"),
        ({"uncertainty": float("nan")}, "uncertainty"),
        ({"scenario": "x" * 129}, "scenario"),
        ({"scenario": "a\x1b[2Jb"}, "scenario"),
        ({"scenario": " "}, "scenario"),
    ],
    ids=["unknown-key", "bad-choice", "negative", "one-value", "wrong-type", "zero-period",
         "few-substeps", "bad-clock", "float-seed", "nan", "long-name", "control-chars",
         "blank-name"],
)
def test_bad_values_name_their_key(values: dict[str, object], key: str) -> None:
    with pytest.raises(ConfigError) as error:
        config_from_mapping(values).validate()
    message = str(error.value)
    assert message.startswith(f"{key}:")
    assert "\n" not in message


def test_scalar_payload_applies_to_both_hands_and_ints_become_floats() -> None:
    config = config_from_mapping({"payload_kg": 6, "duration_s": 2}).validate()
    assert config.payload_kg == (6.0, 6.0)
    assert isinstance(config.duration_s, float)
    assert config.settle_s == 0.5  # the default hold before the trajectory
    assert config.ticks == 2500


def test_scenario_file_errors(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('controller = "adaptive"\nwatchdog_periods = 0\n')
    with pytest.raises(ConfigError, match=r"^watchdog_periods:"):
        load_scenario(str(bad))
    broken = tmp_path / "broken.toml"
    broken.write_text("controller = \n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_scenario(str(broken))
    with pytest.raises(ConfigError, match=r"^scenario:.*paper-joint-4kg"):
        load_scenario("no-such-scenario")


@pytest.mark.parametrize(
    ("name", "content", "message"),
    [
        ("latin1.toml", b'description = "caf\xe9"\n', "not UTF-8 text"),
        ("x" * 200 + ".toml", b"duration_s = 1.0\n", "the name has 200 characters"),
    ],
    ids=["not-utf8", "long-stem"],
)
def test_scenario_file_content_and_name_errors_are_one_line(
        tmp_path: Path, name: str, content: bytes, message: str) -> None:
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(ConfigError, match=rf"^scenario: .*{message}") as error:
        load_scenario(str(path))
    assert "\n" not in str(error.value)


@pytest.mark.parametrize("name", ["a" * 300, "a" * 300 + ".toml", "nul\0byte"],
                         ids=["too-long-for-the-system", "too-long-path", "nul"])
def test_a_name_the_system_refuses_is_no_scenario(name: str) -> None:
    with pytest.raises(ConfigError, match=r"^scenario: ") as error:
        load_scenario(name)
    assert len(str(error.value)) < 400


def test_effective_config_round_trips_through_toml(tmp_path: Path) -> None:
    config = config_from_mapping({"controller": "pid", "payload_kg": [4.0, 0.0]}).validate()
    path = tmp_path / "config.toml"
    path.write_text(config.to_toml())
    assert load_scenario(str(path)) == config


# --------------------------------------------------------------------------- parse once
def _run_overrides(argv: list[str]) -> tuple[str, dict[str, object]]:
    import dataclasses

    from dualarm_hil.host.config import RunConfig
    from dualarm_hil.host.run_commands import run

    params = dict(run.make_context("run", argv).params)
    keys = {f.name for f in dataclasses.fields(RunConfig)} | {"extra_faults"}
    return params.pop("scenario"), {k: v for k, v in params.items() if k in keys}


def test_config_argv_is_the_inverse_of_the_command_line() -> None:
    from dualarm_hil.host.config import build_config, config_argv

    config = build_config("paper-joint-4kg", {
        "controller": "pid", "payload_kg": (4.0, 6.5), "duration_s": 0.25, "drive": "pwm",
        "clock": "wall", "seed": 7, "recover": True, "realtime_priority": 5,
        "extra_faults": ["latency=0.3ms,dir=both", "drop=0.01"],
    })
    keys = ("controller", "payload_kg", "duration_s", "drive", "clock", "seed", "recover",
            "realtime_priority", "faults")
    argv = config_argv({key: getattr(config, key) for key in keys})
    assert "--payload" in argv and argv[argv.index("--payload") + 1] == "4.0,6.5"
    scenario, overrides = _run_overrides(["--scenario", "paper-joint-4kg", *argv])
    # the scenario's own faults (none here) plus the ones given again
    assert build_config(scenario, overrides) == config


@pytest.mark.parametrize("drive", ["current", "pwm"])
def test_the_target_accepts_the_options_the_run_starts_it_with(drive: str) -> None:
    from dualarm_hil.dsp_target.commands import target
    from dualarm_hil.host.clocks import make_clock
    from dualarm_hil.host.config import build_config
    from dualarm_hil.host.run import target_options
    from dualarm_hil.protocol.bus import BusSpec
    from tests.host.fakes import timing

    config = build_config("paper-joint-4kg", {"drive": drive, "structure": "full",
                                              "realtime_priority": 3, "gains": "paper"})
    options = target_options(config, BusSpec.parse("uvcan:x"), make_clock("virtual", timing()))
    params = target.make_context("target", options).params
    assert (params["drive_mode"], params["kind"], params["structure"]) == (drive, "adaptive",
                                                                           "full")
    assert params["period_s"] == config.period_s and params["realtime_priority"] == 3
    assert params["gains"] == "paper" and params["sync_timeout_min_s"] == 30.0


@pytest.mark.parametrize(
    ("value", "expected"),
    [("4", (4.0, 4.0)), ("4,6", (4.0, 6.0)), (5, (5.0, 5.0)), ([1, 2], (1.0, 2.0))],
    ids=["cli-one", "cli-two", "toml-number", "toml-list"],
)
def test_one_payload_rule_for_every_form(value: object, expected: tuple[float, float]) -> None:
    from dualarm_hil.host.payload import PayloadType

    assert config_from_mapping({"payload_kg": value}).payload_kg == expected
    if isinstance(value, str):
        assert PayloadType().convert(value, None, None) == expected


@pytest.mark.parametrize("value", ["-1", "51", "4,nan", "1,2,3", [60.0, 0.0]],
                         ids=["negative", "over-cap", "nan", "three", "list-over-cap"])
def test_payload_out_of_the_rule_is_refused_everywhere(value: object) -> None:
    import click

    from dualarm_hil.host.faults import FaultSpecError, parse_fault
    from dualarm_hil.host.payload import PayloadType

    with pytest.raises(ConfigError, match=r"^payload_kg:"):
        config_from_mapping({"payload_kg": value})
    if isinstance(value, str):
        with pytest.raises(click.BadParameter):
            PayloadType().convert(value, None, None)
        if "," not in value and value != "nan":
            with pytest.raises(FaultSpecError):
                parse_fault(f"payload={value}@1")


def test_faults_are_parsed_once_into_typed_values() -> None:
    from dualarm_hil.host.faults import Drop, Latency

    config = config_from_mapping({"faults": ["latency=0.3ms,dir=both", "drop=0.01"]})
    latency, drop = config.faults
    assert isinstance(latency, Latency) and latency.delay_s == pytest.approx(3e-4)
    assert isinstance(drop, Drop) and drop.rate == 0.01
    assert config.fault_specs == ["latency=0.3ms,dir=both", "drop=0.01"]
    assert config_from_mapping({"faults": list(config.faults)}) == config  # no re-parse
    assert 'faults = [\n    "latency=0.3ms,dir=both",' in config.to_toml()


def test_old_drive_name_ideal_is_read_as_current() -> None:
    assert config_from_mapping({"drive": "ideal"}).drive == "current"


def test_every_shipped_scenario_has_pass_criteria() -> None:
    from dualarm_hil.host.config import list_scenarios, load_scenario

    for name in list_scenarios():
        config = load_scenario(name)
        assert 0 < config.pass_max_rms_position_error_rad < 1.0, name
        assert 0 < config.pass_max_position_error_rad < 1.0, name  # tracking at 1 rad fails
