"""Joint torque → drive command, with the drive limits and the saturation report.

| quantity             | unit   | meaning                                                  |
|----------------------|--------|----------------------------------------------------------|
| torque_nm            | N·m    | joint torque demanded by the law                         |
| current_a            | A      | motor current i = τ / (N · Kt), clipped to ±current limit |
| duty                 | 1      | PWM duty (R·i + Kb·ω_motor)/V_bus, clipped to [−1, 1]    |
| velocity_rad_s       | rad/s  | estimated joint velocity; ω_motor = N · q̇                |
| bus_voltage_v        | V      | PWM drive supply                                         |
| current_limit_a      | A      | per joint                                                 |

Two drive modes: ``current`` (the paper's ideal current drive; the command is the current
in A) and ``pwm`` (a voltage drive; the command is the duty). ``saturated[i]`` is True when
joint i's command was clipped this tick; the law uses it for conditional integration
(anti-windup: the gains of a saturated joint are not integrated on that tick).

Drive limits default to ``paper.parameters`` (``DRIVE_BUS_VOLTAGE_V``,
``drive_current_limit_a``), the same numbers the host's drives use.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from dualarm_hil.paper.parameters import (
    DRIVE_BUS_VOLTAGE_V,
    drive_current_limit_a,
    motor,
    reduction,
)
from dualarm_hil.protocol.frames import DRIVE_MODE_ALIASES, DRIVE_MODE_NAMES

F32 = np.float32
FloatArray = npt.NDArray[np.float32]
BoolArray = npt.NDArray[np.bool_]

DRIVE_MODES = DRIVE_MODE_NAMES

def normalize_drive_mode(drive_mode: str) -> str:
    """``current`` or ``pwm`` (``ideal`` is taken as ``current``); anything else is refused."""
    mode = DRIVE_MODE_ALIASES.get(drive_mode, drive_mode)
    if mode not in DRIVE_MODES:
        allowed = ", ".join([*DRIVE_MODES, *DRIVE_MODE_ALIASES])
        raise ValueError(f"drive_mode: {drive_mode!r} is not one of {allowed}")
    return mode


class OutputStage:
    """Torque → current or duty for n joints, float32, preallocated."""

    def __init__(
        self,
        n_joints: int,
        drive_mode: str = "current",
        current_limit_a: float | Sequence[float] | None = None,
        bus_voltage_v: float | None = None,
    ) -> None:
        self.n_joints = n_joints
        self.drive_mode = normalize_drive_mode(drive_mode)
        limits = (
            [drive_current_limit_a(j) for j in range(n_joints)] if current_limit_a is None
            else [float(current_limit_a)] * n_joints if isinstance(current_limit_a, (int, float))
            else [float(v) for v in current_limit_a]
        )
        if len(limits) != n_joints or min(limits) <= 0.0:
            raise ValueError(f"current_limit_a: expected {n_joints} values > 0, got {limits}")
        self.bus_voltage_v = DRIVE_BUS_VOLTAGE_V if bus_voltage_v is None else bus_voltage_v
        if self.bus_voltage_v <= 0.0:
            raise ValueError(f"bus_voltage_v: {self.bus_voltage_v!r} must be > 0")
        joints = range(n_joints)
        self.current_limit_a = np.array(limits, dtype=F32)
        self.reduction = np.array([reduction(j) for j in joints], dtype=F32)
        self._amps_per_nm = np.array(
            [1.0 / (reduction(j) * motor(j).torque_constant_nm_per_a) for j in joints], dtype=F32
        )
        self._duty_per_amp = np.array(
            [motor(j).resistance_ohm / self.bus_voltage_v for j in joints], dtype=F32
        )
        # Kb · N / V_bus: duty per rad/s of joint velocity
        self._duty_per_rad_s = np.array(
            [motor(j).back_emf_v_s_per_rad * reduction(j) / self.bus_voltage_v for j in joints],
            dtype=F32,
        )
        self.current_a = np.zeros(n_joints, dtype=F32)
        self.command = np.zeros(n_joints, dtype=F32)
        self.saturated = np.zeros(n_joints, dtype=np.bool_)
        self._clipped = np.zeros(n_joints, dtype=F32)
        self._negative_limit = -self.current_limit_a

    def convert(self, torque_nm: FloatArray, velocity_rad_s: FloatArray) -> tuple[
        FloatArray, BoolArray
    ]:
        """(command, saturated) for this tick's torques; views overwritten on the next call."""
        np.multiply(torque_nm, self._amps_per_nm, out=self.current_a)
        # the clips as max then min: np.clip's own order, without its Python wrapper; the
        # clipped current goes to the command (its value in current drive)
        np.maximum(self.current_a, self._negative_limit, out=self.command)
        np.minimum(self.command, self.current_limit_a, out=self.command)
        np.not_equal(self.command, self.current_a, out=self.saturated)
        self.current_a[:] = self.command
        if self.drive_mode == "current":
            return self.command, self.saturated
        np.multiply(self.current_a, self._duty_per_amp, out=self.command)
        self.command += velocity_rad_s * self._duty_per_rad_s
        np.maximum(self.command, F32(-1.0), out=self._clipped)
        np.minimum(self._clipped, F32(1.0), out=self._clipped)
        self.saturated |= self._clipped != self.command
        self.command[:] = self._clipped
        return self.command, self.saturated
