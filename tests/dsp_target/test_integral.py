"""The conditional float32 integral shared by the PID-family laws."""

from __future__ import annotations

import numpy as np
import pytest

from dualarm_hil.dsp_target.integral import ConditionalIntegral

F32 = np.float32


def test_advance_is_held_until_committed_and_a_saturated_joint_drops_its_increment() -> None:
    integral = ConditionalIntegral(3, 1e-3)
    error = np.array([1.0, 2.0, -4.0], F32)
    np.testing.assert_array_equal(integral.advance(error), error * F32(1e-3))
    np.testing.assert_array_equal(integral.value, np.zeros(3, F32))  # not kept yet
    integral.commit(np.array([False, True, False]))
    np.testing.assert_array_equal(integral.value, [F32(1e-3), 0.0, F32(-4e-3)])
    second = integral.advance(error)
    assert second.dtype == F32
    np.testing.assert_array_equal(second, integral.value + error * F32(1e-3))


def test_reset_and_a_read_only_value() -> None:
    integral = ConditionalIntegral(2, 1e-3)
    integral.advance(np.ones(2, F32))
    integral.commit(np.zeros(2, np.bool_))
    integral.reset()
    np.testing.assert_array_equal(integral.value, np.zeros(2, F32))
    with pytest.raises(ValueError):
        integral.value[0] = 1.0
