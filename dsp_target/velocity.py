"""Joint angle and velocity from resolver counts, in single precision.

| quantity           | unit  | meaning                                                    |
|--------------------|-------|------------------------------------------------------------|
| counts             | 1     | multi-turn resolver count of a motor (8096 per motor rev)  |
| angle_rad          | rad   | joint angle = counts · 2π / (8096 · N)                     |
| velocity_rad_s     | rad/s | joint velocity estimate (what the law sees)                |
| period_s           | s     | control period Ts                                          |
| filter_cutoff_hz   | Hz    | first-order low-pass cut-off; 0 = no filter                |

Velocity by the M-method: the count difference over one period,
``v_k = (c_k − c_{k−1}) · scale / Ts``, the difference taken in integers (exact) before the
conversion to float32. On the first tick after :meth:`VelocityEstimator.reset` there is no
previous count and the estimate is 0. The optional filter is a discretized first-order lag
``y_k = y_{k−1} + α (v_k − y_{k−1})`` with ``α = 1 − exp(−2π f_c Ts)`` (exact for a
step held over the period).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from dualarm_hil.paper.parameters import RESOLVER_COUNTS_PER_REV, reduction

F32 = np.float32
FloatArray = npt.NDArray[np.float32]


def radians_per_count(n_joints: int) -> FloatArray:
    """Joint angle of one resolver count per joint: 2π / (8096 · N), float32 (n,)."""
    return np.array(
        [2.0 * math.pi / (RESOLVER_COUNTS_PER_REV * reduction(j)) for j in range(n_joints)],
        dtype=F32,
    )


def counts_to_angle_rad(counts: npt.ArrayLike, scale_rad: FloatArray) -> FloatArray:
    """Joint angles (rad, float32) of multi-turn counts, with ``scale_rad`` from
    :func:`radians_per_count`."""
    return np.asarray(counts).astype(F32) * scale_rad


class VelocityEstimator:
    """M-method velocity of n joints from counts, optionally low-pass filtered."""

    def __init__(self, n_joints: int, period_s: float, filter_cutoff_hz: float = 0.0) -> None:
        if period_s <= 0.0 or not math.isfinite(period_s):
            raise ValueError(f"period_s: {period_s!r} must be > 0")
        nyquist_hz = 0.5 / period_s
        if not 0.0 <= filter_cutoff_hz < nyquist_hz:
            raise ValueError(
                f"filter_cutoff_hz: {filter_cutoff_hz!r} must be in [0, {nyquist_hz}) "
                "(0 = off, below the Nyquist frequency)"
            )
        self.n_joints = n_joints
        self.scale_rad = radians_per_count(n_joints)
        self._rate_scale = (self.scale_rad / F32(period_s)).astype(F32)
        self._alpha = F32(
            1.0 - math.exp(-2.0 * math.pi * filter_cutoff_hz * period_s)
            if filter_cutoff_hz > 0.0
            else 1.0
        )
        self._filtered = bool(self._alpha != F32(1.0))
        self._previous_counts = np.zeros(n_joints, dtype=np.int64)
        self._delta = np.zeros(n_joints, dtype=np.int64)
        self._raw = np.zeros(n_joints, dtype=F32)
        self.angle_rad = np.zeros(n_joints, dtype=F32)
        self.velocity_rad_s = np.zeros(n_joints, dtype=F32)
        self._primed = False

    def reset(self) -> None:
        """Forget the previous count and the filter state."""
        self._primed = False
        self.velocity_rad_s.fill(0.0)

    def update(self, counts: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Take this tick's counts; return (angle_rad, velocity_rad_s), float32 views (n,)
        that are overwritten on the next call."""
        current = np.asarray(counts, dtype=np.int64)
        if current.shape != (self.n_joints,):
            raise ValueError(f"counts: expected shape ({self.n_joints},), got {current.shape}")
        np.multiply(current.astype(F32), self.scale_rad, out=self.angle_rad)
        if self._primed:
            np.subtract(current, self._previous_counts, out=self._delta)
            np.multiply(self._delta.astype(F32), self._rate_scale, out=self._raw)
            # y += α (v − y): α = 1 without a filter (the product by 1 is exact: skipped)
            self._raw -= self.velocity_rad_s
            if self._filtered:
                self._raw *= self._alpha
            self.velocity_rad_s += self._raw
        self._previous_counts[:] = current
        self._primed = True
        return self.angle_rad, self.velocity_rad_s
