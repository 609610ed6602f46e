"""Torque → current or duty, drive limits, saturation flags."""

from __future__ import annotations

import numpy as np
import pytest

from dualarm_hil.dsp_target.output import OutputStage, normalize_drive_mode
from dualarm_hil.paper.parameters import (
    DRIVE_BUS_VOLTAGE_V,
    drive_current_limit_a,
    motor,
    reduction,
)

F32 = np.float32


def _torque(values: list[float]) -> np.ndarray:
    return np.array(values, dtype=F32)


def test_current_is_torque_over_n_kt() -> None:
    stage = OutputStage(4, "current", current_limit_a=100.0)
    torque = _torque([10.0, -5.0, 2.0, 0.5])
    command, saturated = stage.convert(torque, np.zeros(4, F32))
    expected = [t / (reduction(j) * motor(j).torque_constant_nm_per_a) for j, t in
                enumerate(torque.tolist())]
    np.testing.assert_allclose(command, expected, rtol=1e-6)
    assert command.dtype == F32 and not saturated.any()


def test_current_saturates_at_the_limit_and_flags_the_joint() -> None:
    stage = OutputStage(4, "current", current_limit_a=[1.0, 1.0, 2.0, 0.5])
    # joint 1: 40/(100·0.2148) = 1.86 A > 1; joint 3: −40/(200·0.2001) = −0.9994 A inside 2;
    # joint 4: −10/(75·0.1766) = −0.755 A beyond −0.5
    command, saturated = stage.convert(_torque([40.0, 0.0, -40.0, -10.0]), np.zeros(4, F32))
    assert command[0] == pytest.approx(1.0)
    assert command[2] == pytest.approx(-40.0 / (200 * 0.200124), rel=1e-6)
    assert command[3] == pytest.approx(-0.5)
    assert saturated.tolist() == [True, False, False, True]


def test_pwm_duty_includes_resistance_and_back_emf() -> None:
    stage = OutputStage(2, "pwm", current_limit_a=100.0, bus_voltage_v=48.0)
    torque = _torque([20.0, -4.0])
    velocity = np.array([0.5, -1.0], dtype=F32)
    command, saturated = stage.convert(torque, velocity)
    expected = []
    for j in range(2):
        current = float(torque[j]) / (reduction(j) * motor(j).torque_constant_nm_per_a)
        emf = motor(j).back_emf_v_s_per_rad * reduction(j) * float(velocity[j])
        expected.append((motor(j).resistance_ohm * current + emf) / 48.0)
    np.testing.assert_allclose(command, expected, rtol=1e-5)
    assert not saturated.any()


def test_pwm_duty_clipped_to_one() -> None:
    stage = OutputStage(2, "pwm", current_limit_a=100.0, bus_voltage_v=24.0)
    # joint 1 at 5 rad/s: back-EMF 0.2149·100·5 = 107 V > 24 V
    command, saturated = stage.convert(_torque([0.0, 0.0]), np.array([5.0, 0.0], F32))
    assert command.tolist() == [1.0, 0.0]
    assert saturated.tolist() == [True, False]


def test_pwm_current_limit_applies_before_duty() -> None:
    stage = OutputStage(1, "pwm", current_limit_a=2.0, bus_voltage_v=48.0)
    command, saturated = stage.convert(_torque([100.0]), np.zeros(1, F32))
    assert command[0] == pytest.approx(1.5 * 2.0 / 48.0, rel=1e-6)
    assert saturated[0]


@pytest.mark.parametrize(("mode", "normal"), [("current", "current"), ("ideal", "current"),
                                              ("pwm", "pwm")], ids=["current", "ideal", "pwm"])
def test_drive_mode_names(mode: str, normal: str) -> None:
    assert normalize_drive_mode(mode) == normal


def test_bad_drive_mode_and_limits_refused() -> None:
    with pytest.raises(ValueError, match=r"^drive_mode: "):
        OutputStage(2, "voltage")
    with pytest.raises(ValueError, match=r"^current_limit_a: "):
        OutputStage(2, "current", current_limit_a=[1.0])
    with pytest.raises(ValueError, match=r"^bus_voltage_v: "):
        OutputStage(2, "pwm", current_limit_a=1.0, bus_voltage_v=0.0)


def test_default_limits_are_the_drives_parameters() -> None:
    stage = OutputStage(8, "pwm")
    assert stage.current_limit_a.tolist() == [drive_current_limit_a(j) for j in range(8)]
    assert stage.bus_voltage_v == DRIVE_BUS_VOLTAGE_V
