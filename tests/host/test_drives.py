"""Drives: current clamp, torque = N·Kt·i, PWM quantization, armature current with and without L."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dualarm_hil.host.drives import (
    DriveError,
    IdealCurrentDrive,
    PwmVoltageDrive,
    UnknownDriveModeError,
    make_drive,
)
from dualarm_hil.paper.parameters import (
    DRIVE_BUS_VOLTAGE_V,
    DRIVE_CURRENT_LIMIT_A,
    N_JOINTS,
    drive_inductance_h,
    motor,
    reduction,
)

N = np.array([reduction(j) for j in range(N_JOINTS)])
KT = np.array([motor(j).torque_constant_nm_per_a for j in range(N_JOINTS)])
KB = np.array([motor(j).back_emf_v_s_per_rad for j in range(N_JOINTS)])
R = np.array([motor(j).resistance_ohm for j in range(N_JOINTS)])
STILL = np.zeros(N_JOINTS)
DT_S = 0.00025


def test_ideal_drive_torque_is_reduction_times_kt_times_current() -> None:
    drive = IdealCurrentDrive(current_limit_a=100.0)
    current_a = np.array([0.5, -1.0, 2.0, 0.1, -0.3, 3.0, -2.5, 0.05])
    torque_nm = drive.step(current_a, STILL, DT_S)
    np.testing.assert_allclose(
        torque_nm, [100, 80, 200, 75] * 2 * np.array(KT) * current_a, rtol=1e-12
    )
    assert torque_nm[1] == pytest.approx(80 * 0.200124 * -1.0)
    np.testing.assert_array_equal(drive.current_a, current_a)
    assert not drive.saturated.any()


def test_ideal_drive_clamps_at_the_limit_and_flags_it() -> None:
    drive = IdealCurrentDrive(current_limit_a=[1.0, 2.0, 3.0, 4.0])
    command = np.array([1.5, -2.5, 2.9, 4.0, -1.0, 0.0, -3.1, 9.0])
    torque_nm = drive.step(command, STILL, DT_S)
    expected_a = np.array([1.0, -2.0, 2.9, 4.0, -1.0, 0.0, -3.0, 4.0])
    np.testing.assert_array_equal(drive.current_a, expected_a)
    np.testing.assert_allclose(torque_nm, N * KT * expected_a, rtol=1e-12)
    np.testing.assert_array_equal(drive.saturated, [1, 1, 0, 0, 0, 0, 1, 1])
    drive.reset()
    np.testing.assert_array_equal(drive.current_a, STILL)
    assert not drive.saturated.any()


def test_default_current_limits_come_from_parameters() -> None:
    drive = IdealCurrentDrive()
    drive.step(np.full(N_JOINTS, 1e3), STILL, DT_S)
    np.testing.assert_array_equal(drive.current_a, DRIVE_CURRENT_LIMIT_A * 2)


@pytest.mark.parametrize("bits", [4, 8, 12], ids=["4bit", "8bit", "12bit"])
def test_pwm_duty_has_two_to_the_bits_levels(bits: int) -> None:
    drive = PwmVoltageDrive(pwm_bits=bits)
    duty = np.linspace(-1.2, 1.2, 200_001)
    levels = np.unique(drive.quantize(duty))
    assert levels.size == 2**bits
    step = 2.0 / 2**bits
    np.testing.assert_allclose(np.diff(levels), step, rtol=1e-12)
    assert levels[0] == -1.0 and levels[-1] == 1.0 - step
    assert 0.0 in levels
    assert drive.duty_step == step


def test_pwm_rounds_to_the_nearest_level() -> None:
    drive = PwmVoltageDrive(pwm_bits=12)
    step = 1.0 / 2048
    duty = np.array([0.4 * step, 0.6 * step, -0.6 * step, 10.4 * step, 0.25, -0.999, 0.9999, 1.0])
    expected = np.array([0.0, step, -step, 10 * step, 0.25, -2046 * step, 2047 * step, 2047 * step])
    np.testing.assert_array_equal(drive.quantize(duty), expected)


def test_pwm_without_inductance_current_is_voltage_minus_back_emf_over_r() -> None:
    drive = PwmVoltageDrive(current_limit_a=1e3)
    duty = np.array([0.25, -0.5, 0.125, 0.0625, 0.5, 0.75, -0.25, 0.0])
    omega_rad_s = np.array([10.0, -40.0, 100.0, 0.0, 200.0, 50.0, -30.0, 20.0])
    torque_nm = drive.step(duty, omega_rad_s, DT_S)
    expected_a = (duty * DRIVE_BUS_VOLTAGE_V - KB * omega_rad_s) / R
    np.testing.assert_allclose(drive.current_a, expected_a, rtol=1e-12)
    np.testing.assert_allclose(torque_nm, N * KT * expected_a, rtol=1e-12)
    np.testing.assert_allclose(drive.voltage_v, duty * DRIVE_BUS_VOLTAGE_V, rtol=1e-12)


def test_pwm_with_inductance_settles_to_the_resistive_current() -> None:
    inductance_h = [drive_inductance_h(j) for j in range(4)]
    drive = PwmVoltageDrive(current_limit_a=1e3, inductance_h=inductance_h)
    duty = np.array([0.25, 0.5, -0.5, 0.125, 0.0625, 0.5, 0.75, -0.25])
    omega_rad_s = np.array([30.0, -40.0, 10.0, 60.0, 0.0, 90.0, -20.0, 5.0])
    first = drive.step(duty, omega_rad_s, DT_S) / (N * KT)
    steady_a = (duty * DRIVE_BUS_VOLTAGE_V - KB * omega_rad_s) / R
    assert np.all(np.abs(first) < np.abs(steady_a)), "one sub-step does not reach steady state"
    for _ in range(400):  # 100 ms, more than 60 electrical time constants
        drive.step(duty, omega_rad_s, DT_S)
    np.testing.assert_allclose(drive.current_a, steady_a, rtol=1e-9)


def test_pwm_inductance_step_is_the_exact_exponential_for_any_dt() -> None:
    inductance_h = 4e-3
    drive = PwmVoltageDrive(current_limit_a=1e3, inductance_h=inductance_h)
    duty = np.full(N_JOINTS, 0.5)
    steady_a = 0.5 * DRIVE_BUS_VOLTAGE_V / R
    for dt_s in (1e-5, 1e-3, 0.1):  # the last is many time constants: stays bounded
        drive.reset()
        drive.step(duty, STILL, dt_s)
        expected = steady_a * (1.0 - np.exp(-R * dt_s / inductance_h))
        np.testing.assert_allclose(drive.current_a, expected, rtol=1e-12)
    two_half_steps = PwmVoltageDrive(current_limit_a=1e3, inductance_h=inductance_h)
    two_half_steps.step(duty, STILL, 5e-4)
    two_half_steps.step(duty, STILL, 5e-4)
    one_step = PwmVoltageDrive(current_limit_a=1e3, inductance_h=inductance_h)
    one_step.step(duty, STILL, 1e-3)
    np.testing.assert_allclose(two_half_steps.current_a, one_step.current_a, rtol=1e-12)


@pytest.mark.parametrize("inductance_h", [None, 2e-3], ids=["no-L", "with-L"])
def test_pwm_current_limit_clamps_and_flags(inductance_h: float | None) -> None:
    drive = PwmVoltageDrive(current_limit_a=2.0, inductance_h=inductance_h)
    duty = np.array([1.0, 0.01, -1.0, 0.0, 0.5, -0.5, 0.02, 0.0])
    for _ in range(200):
        torque_nm = drive.step(duty, STILL, DT_S)
    current_a = drive.current_a
    assert np.all(np.abs(current_a) <= 2.0)
    np.testing.assert_array_equal(np.abs(current_a)[[0, 2]], [2.0, 2.0])
    np.testing.assert_allclose(torque_nm, N * KT * current_a, rtol=1e-12)
    np.testing.assert_array_equal(drive.saturated, np.abs(duty * DRIVE_BUS_VOLTAGE_V / R) > 2.0)


def test_pwm_duty_outside_unit_range_is_clamped_and_flagged() -> None:
    drive = PwmVoltageDrive(current_limit_a=1e3)
    duty = np.array([1.7, -3.0, 0.5, 0, 0, 0, 0, 0])
    drive.step(duty, STILL, DT_S)
    top = 1.0 - drive.duty_step
    np.testing.assert_allclose(drive.voltage_v[:3], [top * 100, -100, 50], rtol=1e-12)
    np.testing.assert_array_equal(drive.saturated, [1, 1, 0, 0, 0, 0, 0, 0])


def test_back_emf_brakes_a_spinning_motor_at_zero_duty() -> None:
    drive = PwmVoltageDrive()
    torque_nm = drive.step(np.zeros(N_JOINTS), np.full(N_JOINTS, 5.0), DT_S)
    assert np.all(torque_nm < 0.0)


@pytest.mark.parametrize(
    ("mode", "kind"),
    [("ideal", IdealCurrentDrive), ("current", IdealCurrentDrive), ("pwm", PwmVoltageDrive)],
)
def test_make_drive_builds_each_mode(mode: str, kind: type) -> None:
    drive = make_drive(mode)
    assert isinstance(drive, kind)
    assert drive.mode == ("pwm" if mode == "pwm" else "current")


def test_make_drive_passes_overrides() -> None:
    drive = make_drive("pwm", bus_voltage_v=48.0, pwm_bits=10, inductance_h=1e-3)
    assert isinstance(drive, PwmVoltageDrive)
    assert drive.bus_voltage_v == 48.0 and drive.duty_step == 2.0 / 1024
    assert drive.inductance_h is not None


def test_make_drive_unknown_mode_names_the_allowed_ones() -> None:
    with pytest.raises(UnknownDriveModeError) as caught:
        make_drive("voltage")
    message = str(caught.value)
    assert isinstance(caught.value, ValueError) and "\n" not in message
    for mode in ("ideal", "current", "pwm"):
        assert mode in message


@pytest.mark.parametrize(
    ("build", "field"),
    [
        (lambda: make_drive("ideal", bus_voltage_v=48.0), "bus_voltage_v"),
        (lambda: PwmVoltageDrive(bus_voltage_v=-1.0), "bus_voltage_v"),
        (lambda: PwmVoltageDrive(pwm_bits=0), "pwm_bits"),
        (lambda: PwmVoltageDrive(pwm_bits=12.5), "pwm_bits"),  # type: ignore[arg-type]
        (lambda: PwmVoltageDrive(inductance_h=[1e-3, 0.0]), "inductance_h"),
        (lambda: IdealCurrentDrive(current_limit_a=math.nan), "current_limit_a"),
        (lambda: IdealCurrentDrive().step(np.zeros(7), STILL, DT_S), "command"),
        (lambda: IdealCurrentDrive().step(np.full(8, math.nan), STILL, DT_S), "command"),
        (lambda: PwmVoltageDrive().step(STILL, np.zeros(3), DT_S), "motor_velocity_rad_s"),
        (lambda: PwmVoltageDrive().step(STILL, STILL, 0.0), "dt_s"),
    ],
    ids=[
        "option-of-other-mode",
        "negative-bus",
        "zero-bits",
        "fractional-bits",
        "zero-inductance",
        "nan-limit",
        "short-command",
        "nan-command",
        "short-velocity",
        "zero-dt",
    ],
)
def test_bad_values_raise_one_line_errors_naming_the_field(build, field: str) -> None:
    with pytest.raises(DriveError) as caught:
        build()
    assert field in str(caught.value) and "\n" not in str(caught.value)
