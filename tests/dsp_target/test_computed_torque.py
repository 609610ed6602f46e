"""Computed torque on the nominal model, and the list of controller kinds."""

from __future__ import annotations

import numpy as np
import pytest

from dualarm_hil.dsp_target.computed_torque import ComputedTorqueLaw
from dualarm_hil.dsp_target.controller import DEFAULT_GAINS, LAWS, make_controller
from dualarm_hil.dsp_target.gains import ControllerError, FeedbackGains, GainSet
from dualarm_hil.dsp_target.rne import ArmDynamics
from dualarm_hil.protocol import codec

TS = 0.001
F32 = np.float32
GAINS = GainSet(computed_torque=FeedbackGains(omega_rad_s=20.0, xi=0.8, integral_factor=0.5))


def test_torque_is_the_nominal_inverse_dynamics_of_the_outer_pid() -> None:
    law = ComputedTorqueLaw(GAINS, 8, TS)
    rng = np.random.default_rng(4)
    integral = np.zeros(8)
    dynamics = ArmDynamics()
    for _ in range(3):
        e, ed, q_r, qd_r, qdd_r = (rng.uniform(-0.5, 0.5, 8).astype(F32) for _ in range(5))
        torque = law.compute(e, ed, q_r, qd_r, qdd_r).copy()
        law.commit(np.zeros(8, dtype=bool))
        integral += TS * e
        accel = qdd_r + 2 * 0.8 * 20 * ed + 400 * e + 0.5 * 20**3 * integral
        expected = dynamics.inverse_dynamics_nm(q_r - e, qd_r - ed, accel)
        np.testing.assert_allclose(torque, expected, rtol=1e-4, atol=1e-3)


def test_saturated_joint_keeps_its_integral() -> None:
    law = ComputedTorqueLaw(GAINS, 8, TS)
    e, zero = np.full(8, 0.1, F32), np.zeros(8, F32)
    law.compute(e, zero, zero, zero, zero)
    law.commit(np.array([True] + [False] * 7))
    assert law._integral.value[0] == 0.0  # J1's increment dropped
    np.testing.assert_allclose(law._integral.value[1:], TS * 0.1, rtol=1e-6)


def test_needs_both_arms() -> None:
    with pytest.raises(ControllerError, match="n_joints"):
        ComputedTorqueLaw(GAINS, 4, TS)


def test_one_list_of_controller_kinds() -> None:
    from dualarm_hil.host.config import CONTROLLER_NAMES

    assert tuple(LAWS) == tuple(codec.CONTROLLER_KINDS) == CONTROLLER_NAMES == tuple(DEFAULT_GAINS)
    for kind in LAWS:  # every kind builds from its default (tuned) gain set
        assert make_controller(kind).kind == kind
