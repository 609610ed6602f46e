"""Joint angle and M-method velocity from resolver counts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dualarm_hil.dsp_target.velocity import (
    VelocityEstimator,
    counts_to_angle_rad,
    radians_per_count,
)

TS = 0.001
# N = 1/r of Table 1: 100, 80, 200, 75, mirrored
REDUCTIONS = [100, 80, 200, 75, 100, 80, 200, 75]


def test_radians_per_count_is_2pi_over_8096_n() -> None:
    scale = radians_per_count(8)
    assert scale.dtype == np.float32
    expected = [2 * math.pi / (8096 * n) for n in REDUCTIONS]
    np.testing.assert_allclose(scale, expected, rtol=1e-7)


def test_one_motor_revolution_is_one_over_n_joint_revolution() -> None:
    angle = counts_to_angle_rad(np.full(8, 8096), radians_per_count(8))
    np.testing.assert_allclose(angle, [2 * math.pi / n for n in REDUCTIONS], rtol=1e-6)
    assert angle.dtype == np.float32


def test_first_tick_velocity_is_zero_then_count_difference_over_period() -> None:
    estimator = VelocityEstimator(8, TS)
    counts = np.arange(8) * 1000
    _, velocity = estimator.update(counts)
    assert np.all(velocity == 0.0)
    _, velocity = estimator.update(counts + np.array([3, -2, 0, 1, 5, 0, -7, 2]))
    deltas = [3, -2, 0, 1, 5, 0, -7, 2]
    expected = [d * 2 * math.pi / (8096 * n) / TS for d, n in zip(deltas, REDUCTIONS, strict=True)]
    np.testing.assert_allclose(velocity, expected, rtol=1e-6)
    assert velocity.dtype == np.float32


def test_large_multi_turn_counts_difference_is_exact() -> None:
    """The difference is taken in integers: one count at 10^9 is still one count."""
    estimator = VelocityEstimator(1, TS)
    estimator.update([1_000_000_000])
    _, velocity = estimator.update([1_000_000_001])
    assert velocity[0] == pytest.approx(2 * math.pi / (8096 * 100) / TS, rel=1e-6)


def test_reset_forgets_previous_count() -> None:
    estimator = VelocityEstimator(1, TS)
    estimator.update([0])
    estimator.update([50])
    estimator.reset()
    _, velocity = estimator.update([5000])
    assert velocity[0] == 0.0


def test_low_pass_step_response() -> None:
    """A constant count rate through the filter: y_k = v (1 − (1 − α)^k), α = 1 − e^(−2π f Ts)."""
    cutoff_hz = 50.0
    estimator = VelocityEstimator(1, TS, filter_cutoff_hz=cutoff_hz)
    alpha = 1 - math.exp(-2 * math.pi * cutoff_hz * TS)
    rate = 10 * 2 * math.pi / (8096 * 100) / TS
    estimator.update([0])
    for k in range(1, 6):
        _, velocity = estimator.update([10 * k])
        assert velocity[0] == pytest.approx(rate * (1 - (1 - alpha) ** k), rel=1e-5)


@pytest.mark.parametrize("cutoff_hz", [-1.0, 500.0, 1e4], ids=["negative", "nyquist", "above"])
def test_bad_cutoff_refused(cutoff_hz: float) -> None:
    with pytest.raises(ValueError, match=r"^filter_cutoff_hz: "):
        VelocityEstimator(8, TS, filter_cutoff_hz=cutoff_hz)


def test_wrong_count_shape_refused() -> None:
    with pytest.raises(ValueError, match=r"^counts: "):
        VelocityEstimator(8, TS).update(np.zeros(7, dtype=np.int64))
