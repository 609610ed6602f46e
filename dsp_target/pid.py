"""The PID baseline per joint (the paper's comparison), float32.

    τ_i = K_p,i E_i + K_d,i Ė_i + K_i,i ∫ E_i dt

A plain PID on the tracking error E = q_r − q: no model or reference feedforward, as the
paper's PID and a fixed industrial joint controller. Fair by construction against the
adaptive law: K_p = J_nom ω² and K_d = 2ξω J_nom are the law's initial PD (same ω, ξ and
nominal inertia, i.e. tuned once for the unloaded arm and then left alone), and
K_i = integral_factor · ω · K_p (default factor 1/3; the loop on J_nom is stable iff the
factor is < 2ξ, see :class:`dsp_target.gains.PidGains`). The same output stage, current
limits and anti-windup rule as the adaptive law: the integral uses the same rectangular
rule ``S_k = S_{k−1} + Ts·E_k`` and the increment of a saturated joint is dropped.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from dualarm_hil.dsp_target.gains import ControllerError, GainSet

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
        kp, kd = gains.pd_gains(n_joints)
        self.kp = np.array(kp, dtype=F32)
        self.kd = np.array(kd, dtype=F32)
        self.ki = (self.kp * F32(gains.pid.integral_factor * gains.initial.omega_rad_s)).astype(
            F32
        )
        self._ts = F32(period_s)
        self._integral = np.zeros(n_joints, dtype=F32)
        self._integral_next = np.zeros(n_joints, dtype=F32)
        self._torque = np.zeros(n_joints, dtype=F32)
        self._scratch = np.zeros(n_joints, dtype=F32)
        self._keep = np.zeros(n_joints, dtype=np.bool_)
        self.frozen = False

    def reset(self) -> None:
        """Integral back to zero."""
        self._integral.fill(0.0)
        self._integral_next.fill(0.0)

    def compute(
        self,
        error_rad: FloatArray,
        error_rate_rad_s: FloatArray,
        q_r_rad: FloatArray,
        qd_r_rad_s: FloatArray,
        qdd_r_rad_s2: FloatArray,
    ) -> FloatArray:
        """τ (N·m, float32 (n,), overwritten next call); the reference is not fed forward."""
        np.multiply(error_rad, self._ts, out=self._integral_next)
        self._integral_next += self._integral
        np.multiply(self.kp, error_rad, out=self._torque)
        np.multiply(self.kd, error_rate_rad_s, out=self._scratch)
        self._torque += self._scratch
        np.multiply(self.ki, self._integral_next, out=self._scratch)
        self._torque += self._scratch
        return self._torque

    def commit(self, saturated: BoolArray) -> None:
        """Keep this tick's integral increment for the joints not saturated (unless frozen)."""
        if self.frozen:
            return
        np.logical_not(saturated, out=self._keep)
        np.copyto(self._integral, self._integral_next, where=self._keep)
