"""Motor drives of the 8 joints: command in, joint torque out, one plant sub-step at a time.

| quantity              | unit  | meaning                                         |
|-----------------------|-------|-------------------------------------------------|
| command               | A or 1| motor current (current mode) or duty (pwm mode) |
| motor_velocity_rad_s  | rad/s | rotor speed ω_m = N·q̇ (the caller converts)      |
| dt_s                  | s     | length of the plant sub-step                    |
| current_a             | A     | armature current of the last step               |
| returned torque       | N·m   | at the joint, after the gear: N·Kt·i            |

Two drives:

* :class:`IdealCurrentDrive` — the paper's assumption (Section IV.1): the current
  follows the command exactly, clamped at the current limit.
* :class:`PwmVoltageDrive` — duty → quantized duty → V = duty·V_bus, armature
  current from R, Kb·ω_m and, optionally, L; clamped at the current limit.

Motor constants come from Table 2 (paper.parameters); bus voltage, current limits,
PWM resolution and inductance are ours (see the drives section there).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from dualarm_hil.paper.parameters import (
    DRIVE_BUS_VOLTAGE_V,
    DRIVE_PWM_BITS,
    N_JOINTS,
    drive_current_limit_a,
    motor,
    reduction,
)
from dualarm_hil.protocol.frames import DRIVE_MODE_ALIASES, DRIVE_MODE_NAMES

Vector = NDArray[np.float64]

REDUCTION = np.array([reduction(j) for j in range(N_JOINTS)])
TORQUE_CONSTANT_NM_PER_A = np.array([motor(j).torque_constant_nm_per_a for j in range(N_JOINTS)])
BACK_EMF_V_S_PER_RAD = np.array([motor(j).back_emf_v_s_per_rad for j in range(N_JOINTS)])
RESISTANCE_OHM = np.array([motor(j).resistance_ohm for j in range(N_JOINTS)])
#: Joint torque per ampere of motor current, N·Kt (N·m/A).
JOINT_TORQUE_PER_A = REDUCTION * TORQUE_CONSTANT_NM_PER_A
DEFAULT_CURRENT_LIMIT_A = np.array([drive_current_limit_a(j) for j in range(N_JOINTS)])


class DriveError(ValueError):
    """A drive was built or stepped with a bad value; the message names the field."""


class UnknownDriveModeError(DriveError):
    """``make_drive`` got a mode it does not know."""


class Drive(Protocol):
    """One drive per joint, stepped together once per plant sub-step."""

    mode: str

    @property
    def current_a(self) -> Vector:
        """Armature current of the last step (A), (8,)."""
        ...

    @property
    def saturated(self) -> NDArray[np.bool_]:
        """Per joint: the last command was out of range or the current was clamped."""
        ...

    def reset(self) -> None:
        """Zero the current and the saturation flags."""
        ...

    def step(self, command: Vector, motor_velocity_rad_s: Vector, dt_s: float) -> Vector:
        """Advance one sub-step; return the joint torque N·Kt·i (N·m), (8,)."""
        ...

    def advance(self, command: Vector, motor_velocity_rad_s: Vector, dt_s: float) -> Vector:
        """:meth:`step` for the host loop's hot path: the inputs are float64 (8,) arrays
        already checked at the edge (the decoder's range checks, the plant's state)."""
        ...

    def snapshot(self) -> tuple[Any, ...]:
        """The drive's state now, for :meth:`restore`."""
        ...

    def restore(self, snapshot: tuple[Any, ...]) -> None:
        """Back to a :meth:`snapshot` (the host's speculative plant segment, rewound)."""
        ...


def _per_joint(name: str, value: float | Sequence[float] | Vector) -> Vector:
    """A positive finite value per joint from 1, 4 (joints 5–8 mirror) or 8 values."""
    values = np.atleast_1d(np.asarray(value, dtype=float))
    if values.size == 1:
        values = np.full(N_JOINTS, values[0])
    elif values.size == N_JOINTS // 2:
        values = np.concatenate([values, values])
    if values.shape != (N_JOINTS,) or not np.all(np.isfinite(values)) or np.any(values <= 0):
        raise DriveError(f"{name}: expected 1, 4 or 8 finite values > 0, got {value!r}")
    return values


def _clamp(value: Vector, limit: Vector) -> Vector:
    """``np.clip(value, -limit, limit)``, bit for bit, without np.clip's ~2 µs of wrapper
    (the host clamps twice a period)."""
    return np.minimum(np.maximum(value, -limit), limit)


def _checked(name: str, value: Vector) -> Vector:
    array = np.asarray(value, dtype=float)
    if array.shape != (N_JOINTS,) or not np.all(np.isfinite(array)):
        raise DriveError(f"{name}: expected {N_JOINTS} finite values, got {value!r}")
    return array


def _checked_dt(dt_s: float) -> float:
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise DriveError(f"dt_s: expected a finite step > 0 s, got {dt_s!r}")
    return float(dt_s)


class IdealCurrentDrive:
    """Current-mode drive: i = clamp(command, ±limit), torque = N·Kt·i (the paper's)."""

    mode = "current"

    def __init__(
        self, current_limit_a: float | Sequence[float] | Vector = DEFAULT_CURRENT_LIMIT_A
    ) -> None:
        self.current_limit_a = _per_joint("current_limit_a", current_limit_a)
        self.reset()

    @property
    def current_a(self) -> Vector:
        """Motor current of the last step (A)."""
        return self._current_a.copy()

    @property
    def saturated(self) -> NDArray[np.bool_]:
        """Per joint: the last commanded current exceeded the limit."""
        return self._saturated.copy()

    def reset(self) -> None:
        """Zero the current and the flags."""
        self._current_a = np.zeros(N_JOINTS)
        self._saturated = np.zeros(N_JOINTS, dtype=bool)

    def snapshot(self) -> tuple[Any, ...]:
        """Current and flags now (arrays are replaced by each step, never mutated)."""
        return self._current_a, self._saturated

    def restore(self, snapshot: tuple[Any, ...]) -> None:
        """Back to a :meth:`snapshot`."""
        self._current_a, self._saturated = snapshot

    def step(self, command: Vector, motor_velocity_rad_s: Vector, dt_s: float) -> Vector:
        """``command`` is the motor current (A); the velocity does not matter here."""
        return self.advance(_checked("command", command), motor_velocity_rad_s,
                            _checked_dt(dt_s))

    def advance(self, command: Vector, motor_velocity_rad_s: Vector, dt_s: float) -> Vector:
        """:meth:`step` without the checks (see :meth:`Drive.advance`)."""
        current_a = command
        self._saturated = np.abs(current_a) > self.current_limit_a
        self._current_a = _clamp(current_a, self.current_limit_a)
        return JOINT_TORQUE_PER_A * self._current_a


class PwmVoltageDrive:
    """PWM voltage drive: duty → V = duty_q·V_bus → armature current → N·Kt·i.

    Duty quantization (``pwm_bits`` = b, 2^b levels, a signed compare register):
    the duty is clamped to [-1, 1], then k = round(duty·2^(b−1)) (half to even) is
    clamped to [−2^(b−1), 2^(b−1) − 1] and duty_q = k / 2^(b−1). The step is
    2^(1−b) (1/2048 at 12 bits), 0 is a level, −1 is the lowest and 1 − 2^(1−b) the
    highest level.

    Armature current, with the rotor speed ω_m held over the sub-step:

    * without L: i = (V − Kb·ω_m)/R (the electrical transient is instantaneous);
    * with L: di/dt = (V − R·i − Kb·ω_m)/L, stepped exactly for constant V and ω_m:
      i ← i_ss + (i − i_ss)·exp(−R·dt/L), i_ss = (V − Kb·ω_m)/R. Unconditionally
      stable for any dt, and exact in steady state.

    The current limit clamps i (the drive's current limiter; with L the clamped value
    is the state carried to the next step). The torque uses the current at the end
    of the sub-step: torque = N·Kt·i.
    """

    mode = "pwm"

    def __init__(
        self,
        bus_voltage_v: float = DRIVE_BUS_VOLTAGE_V,
        pwm_bits: int = DRIVE_PWM_BITS,
        current_limit_a: float | Sequence[float] | Vector = DEFAULT_CURRENT_LIMIT_A,
        inductance_h: float | Sequence[float] | Vector | None = None,
    ) -> None:
        if not (math.isfinite(bus_voltage_v) and bus_voltage_v > 0):
            raise DriveError(f"bus_voltage_v: expected a finite value > 0 V, got {bus_voltage_v!r}")
        if isinstance(pwm_bits, bool) or not isinstance(pwm_bits, int) or not 1 <= pwm_bits <= 24:
            raise DriveError(f"pwm_bits: expected an integer in 1..24, got {pwm_bits!r}")
        self.bus_voltage_v = float(bus_voltage_v)
        self.pwm_bits = pwm_bits
        self.current_limit_a = _per_joint("current_limit_a", current_limit_a)
        self.inductance_h = (
            None if inductance_h is None else _per_joint("inductance_h", inductance_h)
        )
        self._half_levels = 2 ** (pwm_bits - 1)
        self.reset()

    @property
    def duty_step(self) -> float:
        """Distance between two duty levels, 2^(1−bits)."""
        return 1.0 / self._half_levels

    @property
    def current_a(self) -> Vector:
        """Armature current at the end of the last step (A)."""
        return self._current_a.copy()

    @property
    def saturated(self) -> NDArray[np.bool_]:
        """Per joint: the last duty was outside [-1, 1] or the current was clamped."""
        return self._saturated.copy()

    @property
    def voltage_v(self) -> Vector:
        """Motor voltage of the last step (V)."""
        return self._voltage_v.copy()

    def reset(self) -> None:
        """Zero the current, the voltage and the flags."""
        self._current_a = np.zeros(N_JOINTS)
        self._voltage_v = np.zeros(N_JOINTS)
        self._saturated = np.zeros(N_JOINTS, dtype=bool)

    def snapshot(self) -> tuple[Any, ...]:
        """Current, voltage and flags now (replaced by each step, never mutated)."""
        return self._current_a, self._voltage_v, self._saturated

    def restore(self, snapshot: tuple[Any, ...]) -> None:
        """Back to a :meth:`snapshot`."""
        self._current_a, self._voltage_v, self._saturated = snapshot

    def quantize(self, duty: Vector) -> Vector:
        """Clamp ``duty`` to [-1, 1] and round it to the PWM levels (see the class doc)."""
        half = self._half_levels
        levels = np.clip(np.rint(np.clip(duty, -1.0, 1.0) * half), -half, half - 1)
        return levels / half

    def step(self, command: Vector, motor_velocity_rad_s: Vector, dt_s: float) -> Vector:
        """``command`` is the duty in [-1, 1] (values outside are clamped and flagged)."""
        return self.advance(_checked("command", command),
                            _checked("motor_velocity_rad_s", motor_velocity_rad_s),
                            _checked_dt(dt_s))

    def advance(self, command: Vector, motor_velocity_rad_s: Vector, dt_s: float) -> Vector:
        """:meth:`step` without the checks (see :meth:`Drive.advance`)."""
        duty, omega_rad_s = command, motor_velocity_rad_s
        self._voltage_v = self.quantize(duty) * self.bus_voltage_v
        steady_a = (self._voltage_v - BACK_EMF_V_S_PER_RAD * omega_rad_s) / RESISTANCE_OHM
        if self.inductance_h is None:
            current_a = steady_a
        else:
            decay = np.exp(-RESISTANCE_OHM * dt_s / self.inductance_h)
            current_a = steady_a + (self._current_a - steady_a) * decay
        limit = self.current_limit_a
        self._saturated = (np.abs(duty) > 1.0) | (np.abs(current_a) > limit)
        self._current_a = _clamp(current_a, limit)
        return JOINT_TORQUE_PER_A * self._current_a


DRIVE_MODES = (*DRIVE_MODE_NAMES, *DRIVE_MODE_ALIASES)


def make_drive(mode: str, **overrides: Any) -> Drive:
    """Build a drive: ``"ideal"`` or ``"current"`` (the same) or ``"pwm"``.

    ``overrides`` are the drive's constructor arguments (e.g. ``current_limit_a``,
    ``bus_voltage_v``, ``pwm_bits``, ``inductance_h``).
    """
    classes: dict[str, type[IdealCurrentDrive] | type[PwmVoltageDrive]] = {
        "ideal": IdealCurrentDrive,
        "current": IdealCurrentDrive,
        "pwm": PwmVoltageDrive,
    }
    if mode not in classes:
        raise UnknownDriveModeError(f"drive: {mode!r} is not one of {', '.join(DRIVE_MODES)}")
    cls = classes[mode]
    allowed = tuple(cls.__init__.__code__.co_varnames[1 : cls.__init__.__code__.co_argcount])
    unknown = sorted(set(overrides) - set(allowed))
    if unknown:
        raise DriveError(
            f"{mode} drive: unknown option {', '.join(unknown)}; allowed: {', '.join(allowed)}"
        )
    return cls(**overrides)
