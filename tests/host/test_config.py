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
    ],
    ids=["unknown-key", "bad-choice", "negative", "one-value", "wrong-type", "zero-period",
         "few-substeps", "bad-clock", "float-seed", "nan"],
)
def test_bad_values_name_their_key(values: dict[str, object], key: str) -> None:
    with pytest.raises(ConfigError) as error:
        config_from_mapping(values).validate()
    message = str(error.value)
    assert message.startswith(f"{key}:")
    assert "\n" not in message


def test_scalar_payload_applies_to_both_hands_and_ints_become_floats() -> None:
    config = config_from_mapping({"payload_kg": 6, "duration_s": 2}).validate()
    assert config.payload_kg == [6.0, 6.0]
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


def test_effective_config_round_trips_through_toml(tmp_path: Path) -> None:
    config = config_from_mapping({"controller": "pid", "payload_kg": [4.0, 0.0]}).validate()
    path = tmp_path / "config.toml"
    path.write_text(config.to_toml())
    assert load_scenario(str(path)) == config
