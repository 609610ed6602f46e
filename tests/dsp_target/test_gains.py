"""Gain sets from TOML: the paper's list by default, every bad value refused naming its key."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import pytest

from dualarm_hil.dsp_target.gains import GainsError, gains_from_mapping, list_gain_sets, load_gains
from dualarm_hil.paper.parameters import PAPER_GAINS, REFERENCE_MODEL


def test_paper_set_is_the_papers_list() -> None:
    gains = load_gains("paper")
    for name, value in dataclasses.asdict(PAPER_GAINS).items():
        assert getattr(gains.adaptation, name) == value, name
    assert gains.initial.omega_rad_s == REFERENCE_MODEL.omega_rad_s
    assert gains.initial.xi == REFERENCE_MODEL.xi


@pytest.mark.parametrize("name", list_gain_sets())
def test_shipped_sets_load(name: str) -> None:
    gains = load_gains(name)
    assert gains.name == name
    assert len(gains.initial.nominal_inertia_kgm2) == 8


def test_every_controller_has_its_default_and_the_omega10_sets_stay() -> None:
    from dualarm_hil.dsp_target.controller import DEFAULT_GAINS

    assert set(DEFAULT_GAINS.values()) | {"paper", "pid-omega10", "adaptive-omega10"} <= set(
        list_gain_sets())
    assert load_gains("pid-omega10").pid.omega_rad_s == REFERENCE_MODEL.omega_rad_s
    assert load_gains("adaptive-omega10").initial.omega_rad_s == REFERENCE_MODEL.omega_rad_s


def test_gain_set_round_trips_through_its_mapping() -> None:
    from dualarm_hil.dsp_target.gains import gains_to_mapping

    for name in list_gain_sets():
        gains = load_gains(name)
        assert gains_from_mapping(gains_to_mapping(gains), name) == gains


@pytest.mark.parametrize(("table", "key", "value", "match"), [
    ("adaptation", "reading", "sideways", "adaptation.reading"),
    ("adaptation", "leakage", "always", "adaptation.leakage"),
    ("adaptation", "leakage_rate", -1.0, "adaptation.leakage_rate"),
    ("adaptation", "projection_ratio", -0.5, "adaptation.projection_ratio"),
    ("computed_torque", "integral_factor", 2.5, "computed_torque.integral_factor"),
    ("pid", "omega_rad_s", 0.0, "pid.omega_rad_s"),
], ids=["reading", "leakage", "leakage-rate", "projection", "ct-routh", "pid-omega"])
def test_new_keys_are_checked(table: str, key: str, value: Any, match: str) -> None:
    with pytest.raises(GainsError, match=match):
        gains_from_mapping({table: {key: value}})


def test_values_override_defaults(tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text(
        "[adaptation]\na2 = 12\ninertia_weighted = true\n[velocity]\nfilter_cutoff_hz = 80\n"
    )
    gains = load_gains(path)
    assert gains.name == "mine"
    assert gains.adaptation.a2 == 12.0 and isinstance(gains.adaptation.a2, float)
    assert gains.adaptation.inertia_weighted is True
    assert gains.adaptation.b2 == PAPER_GAINS.b2
    assert gains.velocity.filter_cutoff_hz == 80.0


BAD_VALUES = [
    pytest.param({"adaptaton": {}}, "adaptaton", id="unknown-table"),
    pytest.param({"adaptation": {"a3": 1.0}}, "adaptation.a3", id="unknown-key"),
    pytest.param({"adaptation": {"a1": "fast"}}, "adaptation.a1", id="string"),
    pytest.param({"adaptation": {"a1": True}}, "adaptation.a1", id="bool-for-number"),
    pytest.param({"adaptation": {"b2": -0.1}}, "adaptation.b2", id="negative-rate"),
    pytest.param({"adaptation": {"p1": float("nan")}}, "adaptation.p1", id="nan"),
    pytest.param({"adaptation": {"inertia_weighted": 1}}, "adaptation.inertia_weighted",
                 id="int-for-bool"),
    pytest.param({"adaptation": 3}, "adaptation", id="not-a-table"),
    pytest.param({"initial": {"nominal_inertia_kgm2": [1.0] * 7}},
                 "initial.nominal_inertia_kgm2", id="vector-length"),
    pytest.param({"initial": {"nominal_inertia_kgm2": [0.0] * 8}},
                 "initial.nominal_inertia_kgm2", id="zero-inertia"),
    pytest.param({"initial": {"p_b0_nm_s_per_rad": [1.0] * 7 + ["x"]}},
                 "initial.p_b0_nm_s_per_rad", id="vector-type"),
    pytest.param({"initial": {"omega_rad_s": 0.0}}, "initial.omega_rad_s", id="omega-zero"),
    pytest.param({"pid": {"integral_factor": 2.0}}, "pid.integral_factor", id="pid-unstable"),
    pytest.param({"velocity": {"filter_cutoff_hz": -5}}, "velocity.filter_cutoff_hz",
                 id="negative-cutoff"),
    pytest.param({"name": 5}, "name", id="name-type"),
]


@pytest.mark.parametrize(("values", "key"), BAD_VALUES)
def test_bad_values_refused_naming_the_key(values: dict[str, Any], key: str) -> None:
    with pytest.raises(GainsError) as info:
        gains_from_mapping(values)
    message = str(info.value)
    assert message.startswith(f"{key}: ")
    assert "\n" not in message


def test_unknown_name_lists_the_sets() -> None:
    with pytest.raises(GainsError, match=r"^gains: 'fast' is not one of .*paper.*tuned"):
        load_gains("fast")


def test_missing_path_and_bad_toml(tmp_path: Path) -> None:
    with pytest.raises(GainsError, match=r"^gains: no such file"):
        load_gains(tmp_path / "absent.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("[adaptation\n")
    with pytest.raises(GainsError, match=r"^gains: .* is not valid TOML"):
        load_gains(broken)
