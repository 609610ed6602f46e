"""Computed torque on the nominal model: the model-based baseline next to the adaptive law.

    a = q̈_r + K_d Ė + K_p E + K_i ∫E dt          (outer PID on the acceleration)
    τ = M̂(q)·a + ĥ(q, q̇) + D_r·a                 (the target's own RNE, dsp_target.rne)

with q = q_r − E and q̇ = q̇_r − Ė (the measured angle and the estimated velocity),
M̂, ĥ the nominal model (Table 1 as printed, no payload: the +6 % and the payload are
unknown to it) and D_r = diag(N²·Jm). K_p = ω², K_d = 2ξω, K_i = integral_factor·ω³
from the gain set's ``[computed_torque]`` table (per joint the same, as the decoupled
error dynamics Ë + K_d Ė + K_p E + K_i ∫E = 0 of a perfect model would be).

The integral uses the rule of the other laws (S_k = S_{k−1} + Ts·E_k, the increment of
a saturated joint dropped).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from dualarm_hil.dsp_target.gains import ControllerError, GainSet
from dualarm_hil.dsp_target.integral import ConditionalIntegral
from dualarm_hil.dsp_target.rne import ArmDynamics
from dualarm_hil.paper.parameters import N_JOINTS

F32 = np.float32
FloatArray = npt.NDArray[np.float32]
BoolArray = npt.NDArray[np.bool_]


class ComputedTorqueLaw:
    """τ = RNE_nominal(q, q̇, q̈_r + PID(E)) for the 8 joints of the two arms."""

    def __init__(self, gains: GainSet, n_joints: int, period_s: float) -> None:
        if n_joints != N_JOINTS:
            raise ControllerError(
                f"n_joints: computed torque models both 4-joint arms ({N_JOINTS}), got {n_joints}"
            )
        self.n_joints = n_joints
        kp, kd, ki = gains.computed_torque.gains((1.0,) * n_joints)
        self.kp, self.kd, self.ki = (np.array(v, dtype=F32) for v in (kp, kd, ki))
        self._model = ArmDynamics()
        self._integral = ConditionalIntegral(n_joints, period_s)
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
        """τ (N·m, float32 (n,)) of the module docstring."""
        integral = self._integral.advance(error_rad)
        accel = (qdd_r_rad_s2 + self.kd * error_rate_rad_s + self.kp * error_rad
                 + self.ki * integral).astype(F32)
        q = (q_r_rad - error_rad).astype(F32)
        qd = (qd_r_rad_s - error_rate_rad_s).astype(F32)
        return self._model.inverse_dynamics_nm(q, qd, accel)

    def commit(self, saturated: BoolArray) -> None:
        """Keep this tick's integral increment for the joints not saturated (unless frozen)."""
        if not self.frozen:
            self._integral.commit(saturated)
