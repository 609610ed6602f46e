"""The PID baseline per joint (the paper's comparison), float32.

    τ_i = K_p,i E_i + K_d,i Ė_i + K_i,i ∫ E_i dt

A plain PID on the tracking error E = q_r − q: no model or reference feedforward, as the
paper's PID and a fixed industrial joint controller. Its gains are written by a bandwidth
of its own (the gain set's ``[pid]`` table, :class:`dsp_target.gains.FeedbackGains`):
K_p = J_nom ω², K_d = 2ξω J_nom, K_i = integral_factor · ω · K_p; ``tools/tune.py`` tunes
ω, ξ and the factor under the same objective and constraints as the adaptive law's
rates. The named set ``pid-omega10`` keeps the adaptive law's initial PD (ω = 10 rad/s),
the project's first, untuned baseline.

:class:`PidFfLaw` (``pid-ff``) adds the nominal inertia as acceleration feedforward,
τ += J_nom·q̈_r: what the adaptive law's P_A(0) gives it before any adaptation.

The same output stage, current limits and anti-windup rule as the adaptive law: the
integral uses the same rectangular rule ``S_k = S_{k−1} + Ts·E_k`` and the increment of a
saturated joint is dropped.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from dualarm_hil.dsp_target.gains import ControllerError, GainSet
from dualarm_hil.dsp_target.integral import ConditionalIntegral

F32 = np.float32
FloatArray = npt.NDArray[np.float32]
BoolArray = npt.NDArray[np.bool_]


class PidLaw:
    """Per-joint PID with conditional integration; gains from a :class:`GainSet`.

    | quantity   | unit          |
    |------------|---------------|
    | kp         | N·m/rad       |
    | kd         | N·m·s/rad     |
    | ki         | N·m/(rad·s)   |
    """

    def __init__(self, gains: GainSet, n_joints: int, period_s: float) -> None:
        if len(gains.initial.nominal_inertia_kgm2) < n_joints:
            raise ControllerError(f"n_joints: {n_joints} exceeds the gain set's joints")
        self.n_joints = n_joints
        inertia = gains.initial.nominal_inertia_kgm2[:n_joints]
        kp, kd, ki = gains.pid.gains(inertia)
        self.kp = np.array(kp, dtype=F32)
        self.kd = np.array(kd, dtype=F32)
        self.ki = np.array(ki, dtype=F32)
        self.inertia = np.array(inertia, dtype=F32)
        self._integral = ConditionalIntegral(n_joints, period_s)
        self._torque = np.zeros(n_joints, dtype=F32)
        self._scratch = np.zeros(n_joints, dtype=F32)
        self.frozen = False

    def reset(self) -> None:
        """Integral back to zero."""
        self._integral.reset()

    def compute(
        self,
        error_rad: FloatArray,
        error_rate_rad_s: FloatArray,
        q_r_rad: FloatArray,
        qd_r_rad_s: FloatArray,
        qdd_r_rad_s2: FloatArray,
    ) -> FloatArray:
        """τ (N·m, float32 (n,), overwritten next call); the reference is not fed forward."""
        integral = self._integral.advance(error_rad)
        np.multiply(self.kp, error_rad, out=self._torque)
        np.multiply(self.kd, error_rate_rad_s, out=self._scratch)
        self._torque += self._scratch
        np.multiply(self.ki, integral, out=self._scratch)
        self._torque += self._scratch
        return self._torque

    def commit(self, saturated: BoolArray) -> None:
        """Keep this tick's integral increment for the joints not saturated (unless frozen)."""
        if not self.frozen:
            self._integral.commit(saturated)


class PidFfLaw(PidLaw):
    """The PID plus the nominal inertia's acceleration feedforward J_nom·q̈_r."""

    def compute(
        self,
        error_rad: FloatArray,
        error_rate_rad_s: FloatArray,
        q_r_rad: FloatArray,
        qd_r_rad_s: FloatArray,
        qdd_r_rad_s2: FloatArray,
    ) -> FloatArray:
        """τ of the PID + J_nom·q̈_r (N·m, float32 (n,), overwritten next call)."""
        torque = super().compute(error_rad, error_rate_rad_s, q_r_rad, qd_r_rad_s, qdd_r_rad_s2)
        np.multiply(self.inertia, qdd_r_rad_s2, out=self._scratch)
        torque += self._scratch
        return torque
