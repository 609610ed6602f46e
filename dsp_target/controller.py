"""The object the target calls once per tick: counts and reference in, drive command out.

Per tick (:meth:`ControlLaw.step`):

1. counts → joint angle q and the M-method velocity estimate q̇ (dsp_target.velocity);
2. E = q_r − q, Ė = q̇_r − q̇ (the estimate is what the law sees);
3. the law's torque τ (adaptive eq. (9), or a baseline: PID, PID + J_nom·q̈_r, computed
   torque on the nominal model);
4. τ → current (ideal current drive) or duty (PWM drive), clipped at the drive limits;
5. the law keeps its integral increments only for the joints that did not saturate
   (conditional-integration anti-windup), and none while frozen.

``torque_nm`` in the result is the law's demanded torque before the drive limit.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
import numpy.typing as npt

from dualarm_hil.dsp_target.adaptive import STRUCTURES, AdaptiveLaw
from dualarm_hil.dsp_target.computed_torque import ComputedTorqueLaw
from dualarm_hil.dsp_target.gains import ControllerError, GainSet, load_gains
from dualarm_hil.dsp_target.output import OutputStage, normalize_drive_mode
from dualarm_hil.dsp_target.pid import PidFfLaw, PidLaw
from dualarm_hil.dsp_target.velocity import VelocityEstimator

F32 = np.float32
FloatArray = npt.NDArray[np.float32]
BoolArray = npt.NDArray[np.bool_]

#: Controller kind → its law's class; the one list of controller names.
LAWS: dict[str, type] = {
    "adaptive": AdaptiveLaw,
    "pid": PidLaw,
    "pid-ff": PidFfLaw,
    "computed-torque": ComputedTorqueLaw,
}
KINDS = tuple(LAWS)
#: Gain set each controller kind uses when none is given: its tuned one (tools/tune.py).
DEFAULT_GAINS = {
    "adaptive": "tuned", "pid": "pid", "pid-ff": "pid-ff", "computed-torque": "computed-torque",
}


class Law(Protocol):
    """What a control law offers the controller."""

    frozen: bool

    def reset(self) -> None: ...

    def compute(
        self,
        error_rad: FloatArray,
        error_rate_rad_s: FloatArray,
        q_r_rad: FloatArray,
        qd_r_rad_s: FloatArray,
        qdd_r_rad_s2: FloatArray,
    ) -> FloatArray: ...

    def commit(self, saturated: BoolArray) -> None: ...


@dataclass(frozen=True)
class ControlOutput:
    """One tick's result (arrays are the controller's buffers, overwritten next tick).

    | field      | unit            | meaning                                   |
    |------------|-----------------|-------------------------------------------|
    | command    | A or 1          | motor current (current drive) or duty (PWM) |
    | torque_nm  | N·m             | joint torque demanded by the law          |
    | saturated  | bool            | command clipped at a drive limit          |
    """

    command: FloatArray
    torque_nm: FloatArray
    saturated: BoolArray


class ControlLaw:
    """Velocity estimator + law + output stage for n joints."""

    def __init__(
        self, kind: str, law: Law, estimator: VelocityEstimator, output: OutputStage,
        gains: GainSet | None = None,
    ) -> None:
        self.kind = kind
        #: The gain set the law was built from (the budget reads its robust options).
        self.gains = gains if gains is not None else GainSet()
        self.law = law
        self.estimator = estimator
        self.output = output
        self.n_joints = estimator.n_joints
        self._error = np.zeros(self.n_joints, dtype=F32)
        self._error_rate = np.zeros(self.n_joints, dtype=F32)

    def reset(self) -> None:
        """Back to the initial gains; the next tick has no previous count (velocity 0)."""
        self.law.reset()
        self.estimator.reset()

    def freeze(self, frozen: bool) -> None:
        """Freeze (True) or resume (False) adaptation and integration."""
        self.law.frozen = bool(frozen)

    @property
    def frozen(self) -> bool:
        return self.law.frozen

    @property
    def angle_rad(self) -> FloatArray:
        """Joint angles measured on the last tick."""
        return self.estimator.angle_rad

    @property
    def velocity_rad_s(self) -> FloatArray:
        """Joint velocity estimate of the last tick."""
        return self.estimator.velocity_rad_s

    def step(
        self,
        counts: npt.ArrayLike,
        q_r_rad: npt.ArrayLike,
        qd_r_rad_s: npt.ArrayLike,
        qdd_r_rad_s2: npt.ArrayLike,
    ) -> ControlOutput:
        """One control period (see the module docstring); references are cast to float32."""
        n = self.n_joints
        q_r, qd_r, qdd_r = (_f32(q_r_rad, n, "q_r"), _f32(qd_r_rad_s, n, "qd_r"),
                            _f32(qdd_r_rad_s2, n, "qdd_r"))
        angle, velocity = self.estimator.update(counts)
        np.subtract(q_r, angle, out=self._error)
        np.subtract(qd_r, velocity, out=self._error_rate)
        torque = self.law.compute(self._error, self._error_rate, q_r, qd_r, qdd_r)
        command, saturated = self.output.convert(torque, velocity)
        self.law.commit(saturated)
        return ControlOutput(command=command, torque_nm=torque, saturated=saturated)


def _f32(values: npt.ArrayLike, n_joints: int, name: str) -> FloatArray:
    array = np.asarray(values, dtype=F32)
    if array.shape != (n_joints,):
        raise ControllerError(f"{name}: expected shape ({n_joints},), got {array.shape}")
    return array


def make_controller(
    kind: str,
    gains: GainSet | str | Path | None = None,
    structure: str = "decentralized",
    drive_mode: str = "current",
    n_joints: int = 8,
    period_s: float = 0.001,
    current_limit_a: float | Sequence[float] | None = None,
    bus_voltage_v: float | None = None,
) -> ControlLaw:
    """A controller of ``kind`` (one of :data:`KINDS`).

    ``gains`` is a GainSet, a gain-set name or a TOML path (None: :data:`DEFAULT_GAINS`).
    ``structure`` (adaptive only) is ``decentralized`` or ``full``; ``drive_mode`` is
    ``current`` (alias ``ideal``) or ``pwm``. Drive limits default to paper.parameters.
    """
    if kind not in KINDS:
        raise ControllerError(f"kind: {kind!r} is not one of {', '.join(KINDS)}")
    if structure not in STRUCTURES:
        raise ControllerError(f"structure: {structure!r} is not one of {', '.join(STRUCTURES)}")
    gain_set = gains if isinstance(gains, GainSet) else load_gains(gains or DEFAULT_GAINS[kind])
    try:
        mode = normalize_drive_mode(drive_mode)
        estimator = VelocityEstimator(n_joints, period_s, gain_set.velocity.filter_cutoff_hz)
        output = OutputStage(n_joints, mode, current_limit_a, bus_voltage_v)
    except ValueError as error:
        raise ControllerError(str(error)) from error
    law: Law = (
        AdaptiveLaw(gain_set, n_joints, period_s, structure) if kind == "adaptive"
        else LAWS[kind](gain_set, n_joints, period_s)
    )
    return ControlLaw(kind, law, estimator, output, gain_set)
