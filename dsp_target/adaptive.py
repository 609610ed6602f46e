"""The paper's model-reference adaptive law, eq. (9) with the adaptation laws (28)–(33).

    τ = [P_A q̈_r + P_B q̇_r + P_C q_r] + [P_V Ė + P_P E + P_I],   E = q_r − q

For each gain X ∈ {A, B, C, P, V} acting on the signal x_X ∈ {q̈_r, q̇_r, q_r, E, Ė}:

    w_X  = p_x1 E + p_x2 Ė                         (n,)   weighted error
    O_X  = w_X x_Xᵀ                                (n×n)  outer product
    P_X  = x1 O_X + x2 ∫ O_X dt + P_X(0)
    P_I  = λ2 p_i2 E + λ1 ∫ p_i1 E dt + P_I(0)     (n,)   eq. (31) as printed

with (x1, x2) = (a1, a2), (b1, b2), (c1, c2), (p1, p2), (v1, v2). Eq. (28) is printed with
q̇_rᵀ; P_A multiplies q̈_r, so q̈_rᵀ is used (see DESIGN.md).

Integration rule (per tick k, period Ts): rectangular, right end point (backward Euler),
``S_k = S_{k−1} + Ts·O_k`` with S_{−1} = 0, so the integral term of tick k already includes
tick k's sample. Anti-windup by conditional integration: the increment of tick k is kept
for the rows of the joints whose command did not saturate on tick k (row i of every gain
matrix and P_I[i] feed τ_i) and dropped for the others; :meth:`AdaptiveLaw.commit` does
this after the output stage has reported. While frozen (the target's safe state) no
increment is kept at all.

Structures: ``full`` uses n×n gains per arm (joints 1–4, 5–8 are separate blocks, so the
cross-arm terms are zero by construction); ``decentralized`` uses 1×1 blocks (diagonal
gains: each joint adapts from its own signals only). Both are the same code on blocks of
size 4 or 1, stored as arrays (5, n_blocks, s, s) in float32.

Readings of the paper (``adaptation.reading``): ``printed`` follows (28)–(33) as printed
(x1 on the proportional term, x2 on the integral); ``derived`` follows the derivation
(24)–(27), where H_X = x1⁻¹D* makes x1 the integral rate and H*_X = x2·D*⁻¹ the
proportional one, and (25)'s Ż₂ ∝ Ṗ_pᵀ, Ż₃ ∝ Ṗ_vᵀ make P_P, P_V grow from the transposed
product x_X w_Xᵀ (the same thing in ``decentralized``, not in ``full``). P_I (31) reads the
same both ways.

Robust options (not in the paper; off by default, which reproduces it):

* leakage (``leakage = "sigma"``, rate σ in 1/s): S_k = (1 − σTs)·S_{k−1} + Ts·O_k, so
  without excitation the adapted gains relax to their initial values (σ-modification);
  ``leakage = "e"`` uses σ·|w_i| for row i (e-modification: no leakage at zero error);
* projection (``projection_ratio`` ρ > 0): after each step S is clipped elementwise so
  that |x2·S| ≤ ρ·ref_X,i with ref = (J_nom, 2ξω·J_nom, ω²·J_nom, ω²·J_nom, 2ξω·J_nom) of
  row i for X = A, B, C, P, V (a box projection of the parameter integrals; with ρ < 1
  P_V's integral part can never cancel P_V(0)).

P_I's integral is the law's integral action (it carries gravity) and is neither leaked
nor projected.

Initial values: P_P(0) = J_nom ω², P_V(0) = 2ξω J_nom (the reference model's PD on the
nominal inertia), P_A(0) = factor·J_nom, P_B(0), P_C(0) from the gain set, P_I(0) = 0, all
diagonal. With ``inertia_weighted`` the adaptation rates of row i are multiplied by J_nom,i
(the choice H_X ∝ D*·J_nom⁻¹ instead of H_X ∝ D* in eq. (26)), so one set of scalars suits
joints whose inertias differ by two orders of magnitude.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from dualarm_hil.dsp_target.gains import ControllerError, GainSet
from dualarm_hil.paper.parameters import JOINTS_PER_ARM
from dualarm_hil.protocol.frames import STRUCTURE_NAMES

F32 = np.float32
FloatArray = npt.NDArray[np.float32]
BoolArray = npt.NDArray[np.bool_]

STRUCTURES = STRUCTURE_NAMES
#: Gain order in the stacked arrays: P_A, P_B, P_C, P_P, P_V.
GAIN_NAMES = ("A", "B", "C", "P", "V")


def block_size(n_joints: int, structure: str) -> int:
    """Joints per gain block: 1 (decentralized) or one arm (full; n itself if n < 4)."""
    if structure not in STRUCTURES:
        raise ControllerError(f"structure: {structure!r} is not one of {', '.join(STRUCTURES)}")
    if n_joints < 1:
        raise ControllerError(f"n_joints: {n_joints!r} must be ≥ 1")
    if structure == "decentralized":
        return 1
    size = min(JOINTS_PER_ARM, n_joints)
    if n_joints % size:
        raise ControllerError(
            f"n_joints: {n_joints} is not a whole number of {JOINTS_PER_ARM}-joint arms"
        )
    return size


class AdaptiveLaw:
    """Eq. (9) with (28)–(33) for n joints, float32, preallocated; see the module docstring."""

    def __init__(
        self, gains: GainSet, n_joints: int, period_s: float, structure: str = "decentralized"
    ) -> None:
        if len(gains.initial.nominal_inertia_kgm2) < n_joints:
            raise ControllerError(f"n_joints: {n_joints} exceeds the gain set's joints")
        self.n_joints = n_joints
        self.structure = structure
        size = block_size(n_joints, structure)
        blocks = n_joints // size
        self._shape = (blocks, size)
        self._ts = F32(period_s)
        self._build_constants(gains, blocks, size)
        self._integral = np.zeros((5, blocks, size, size), dtype=F32)
        self._integral_next = np.zeros_like(self._integral)
        self._outer = np.zeros_like(self._integral)
        self._gain = np.zeros_like(self._integral)
        self._signals = np.zeros((5, blocks, size), dtype=F32)
        self._weighted = np.zeros((5, blocks, size), dtype=F32)
        self._scratch = np.zeros((5, blocks, size), dtype=F32)
        self._products = np.zeros((5, blocks, size, 1), dtype=F32)
        self._pi_integral = np.zeros((blocks, size), dtype=F32)
        self._pi_integral_next = np.zeros_like(self._pi_integral)
        self._pi = np.zeros((blocks, size), dtype=F32)
        self._torque = np.zeros((blocks, size), dtype=F32)
        self._keep = np.zeros((blocks, size), dtype=np.bool_)
        self.frozen = False

    def _build_constants(self, gains: GainSet, blocks: int, size: int) -> None:
        a, init = gains.adaptation, gains.initial
        inertia = np.array(init.nominal_inertia_kgm2[: self.n_joints], dtype=F32)
        row_weight = inertia if a.inertia_weighted else np.ones_like(inertia)
        row_weight = row_weight.reshape(1, blocks, size, 1)

        def per_gain(values: tuple[float, ...]) -> FloatArray:
            return np.array(values, dtype=F32).reshape(5, 1, 1, 1) * row_weight

        first, second = (a.a1, a.b1, a.c1, a.p1, a.v1), (a.a2, a.b2, a.c2, a.p2, a.v2)
        if a.reading == "derived":
            first, second = second, first
        self._transposed = a.reading == "derived" and size > 1
        self._outer_rate = per_gain(first)
        self._integral_rate = per_gain(second)
        self._build_robust(gains, blocks, size)
        self._weight_e = np.array([a.p_a1, a.p_b1, a.p_c1, a.p_p1, a.p_v1], F32).reshape(5, 1, 1)
        self._weight_ed = np.array([a.p_a2, a.p_b2, a.p_c2, a.p_p2, a.p_v2], F32).reshape(5, 1, 1)
        weight = row_weight.reshape(blocks, size)
        self._pi_proportional = (F32(a.lambda2 * a.p_i2) * weight).astype(F32)
        self._pi_rate = (F32(a.lambda1 * a.p_i1) * self._ts * weight).astype(F32)
        kp, kd = gains.pd_gains(self.n_joints)  # the same PD as the PID baseline's
        diagonals = (
            [init.feedforward_inertia_factor * j for j in init.nominal_inertia_kgm2],
            init.p_b0_nm_s_per_rad,
            init.p_c0_nm_per_rad,
            kp,
            kd,
        )
        self._initial = np.zeros((5, blocks, size, size), dtype=F32)
        eye = np.eye(size, dtype=F32)
        for k, diagonal in enumerate(diagonals):
            values = np.asarray(diagonal[: self.n_joints], dtype=F32)
            self._initial[k] = eye * values.reshape(blocks, size, 1)

    def _build_robust(self, gains: GainSet, blocks: int, size: int) -> None:
        """Leakage and projection constants (module docstring)."""
        a, init = gains.adaptation, gains.initial
        self._leakage = a.leakage
        self._leak_factor = F32(1.0 - a.leakage_rate * float(self._ts))
        self._leak_rate_ts = F32(a.leakage_rate * float(self._ts))
        self._decay = np.zeros((5, blocks, size, 1), dtype=F32)
        self._abs_w = np.zeros((5, blocks, size), dtype=F32)
        self._projected = a.projection_ratio > 0.0
        inertia = np.array(init.nominal_inertia_kgm2[: self.n_joints], dtype=np.float64)
        w, xi = init.omega_rad_s, init.xi
        scales = np.array([1.0, 2 * xi * w, w**2, w**2, 2 * xi * w]).reshape(5, 1)
        reference = (scales * inertia.reshape(1, -1)).reshape(5, blocks, size, 1)
        rate = np.abs(self._integral_rate.astype(np.float64))
        with np.errstate(divide="ignore", invalid="ignore"):
            bound = np.where(rate > 0, a.projection_ratio * reference / rate, np.inf)
        self._s_bound = np.broadcast_to(bound, (5, blocks, size, size)).astype(F32)
        self._s_bound_neg = (-self._s_bound).astype(F32)

    def reset(self) -> None:
        """Integrals back to zero: the gains return to their initial values."""
        self._integral.fill(0.0)
        self._integral_next.fill(0.0)
        self._pi_integral.fill(0.0)
        self._pi_integral_next.fill(0.0)

    def compute(
        self,
        error_rad: FloatArray,
        error_rate_rad_s: FloatArray,
        q_r_rad: FloatArray,
        qd_r_rad_s: FloatArray,
        qdd_r_rad_s2: FloatArray,
    ) -> FloatArray:
        """τ (N·m, float32 (n,), overwritten next call) of eq. (9) for this tick.

        The integral increments are held until :meth:`commit`."""
        shape = self._shape
        e = error_rad.reshape(shape)
        ed = error_rate_rad_s.reshape(shape)
        x = self._signals
        x[0] = qdd_r_rad_s2.reshape(shape)
        x[1] = qd_r_rad_s.reshape(shape)
        x[2] = q_r_rad.reshape(shape)
        x[3] = e
        x[4] = ed
        np.multiply(self._weight_e, e, out=self._weighted)
        np.multiply(self._weight_ed, ed, out=self._scratch)
        self._weighted += self._scratch
        np.multiply(self._weighted[..., :, None], x[..., None, :], out=self._outer)
        if self._transposed:  # P_P, P_V of the derived reading: x wᵀ
            np.multiply(x[3:, ..., :, None], self._weighted[3:, ..., None, :],
                        out=self._outer[3:])
        np.multiply(self._outer, self._ts, out=self._integral_next)
        self._integrate_robust()
        np.multiply(self._outer, self._outer_rate, out=self._gain)
        np.multiply(self._integral_next, self._integral_rate, out=self._outer)
        self._gain += self._outer
        self._gain += self._initial
        np.matmul(self._gain, x[..., None], out=self._products)
        np.add.reduce(self._products[..., 0], axis=0, out=self._torque)
        # P_I of eq. (31)
        np.multiply(e, self._pi_rate, out=self._pi_integral_next)
        self._pi_integral_next += self._pi_integral
        np.multiply(e, self._pi_proportional, out=self._pi)
        self._pi += self._pi_integral_next
        self._torque += self._pi
        return self._torque.reshape(self.n_joints)

    def _integrate_robust(self) -> None:
        """S_next (holding Ts·O) += the leaked previous S, then the projection.

        The gain buffer serves as scratch: it is computed afresh right after."""
        if self._leakage == "none":
            self._integral_next += self._integral
        elif self._leakage == "sigma":
            np.multiply(self._integral, self._leak_factor, out=self._gain)
            self._integral_next += self._gain
        else:  # e-modification: decay 1 − σ·Ts·|w_i| per row, never below 0
            np.abs(self._weighted, out=self._abs_w)
            np.multiply(self._abs_w[..., None], -self._leak_rate_ts, out=self._decay)
            self._decay += F32(1.0)
            np.maximum(self._decay, F32(0.0), out=self._decay)
            np.multiply(self._integral, self._decay, out=self._gain)
            self._integral_next += self._gain
        if self._projected:  # the clip as max then min (np.clip's own order, without its wrapper)
            np.maximum(self._integral_next, self._s_bound_neg, out=self._integral_next)
            np.minimum(self._integral_next, self._s_bound, out=self._integral_next)

    def commit(self, saturated: BoolArray) -> None:
        """Keep this tick's integral increments for the joints not saturated (unless frozen)."""
        if self.frozen:
            return
        np.logical_not(saturated.reshape(self._shape), out=self._keep)
        np.copyto(self._integral, self._integral_next, where=self._keep[None, :, :, None])
        np.copyto(self._pi_integral, self._pi_integral_next, where=self._keep)

    def gain_matrix(self, name: str) -> FloatArray:
        """The n×n gain P_A … P_V (``name`` in A, B, C, P, V) used on the last tick, dense."""
        k = GAIN_NAMES.index(name)
        blocks, size = self._shape
        dense = np.zeros((self.n_joints, self.n_joints), dtype=F32)
        for b in range(blocks):
            rows = slice(b * size, (b + 1) * size)
            dense[rows, rows] = self._gain[k, b]
        return dense

    @property
    def integral_term_nm(self) -> FloatArray:
        """P_I (N·m, (n,)) of the last tick."""
        return self._pi.reshape(self.n_joints)
