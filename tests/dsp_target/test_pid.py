"""The PID baseline: the adaptive law's initial PD, a stated integral rule, no feedforward."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dualarm_hil.dsp_target.adaptive import AdaptiveLaw
from dualarm_hil.dsp_target.gains import FeedbackGains, GainSet, InitialGains
from dualarm_hil.dsp_target.pid import PidLaw

TS = 0.001
INITIAL = InitialGains(nominal_inertia_kgm2=(1.2, 0.8, 0.5, 0.1, 1.1, 0.9, 0.4, 0.05))
GAINS = GainSet(initial=INITIAL, pid=FeedbackGains(integral_factor=0.25))
F32 = np.float32


def test_gains_follow_the_rule() -> None:
    pid = PidLaw(GAINS, 2, TS)
    # by hand, ω = 10, ξ = 1: K_p = J·100, K_d = J·20, K_i = 0.25·10·K_p
    np.testing.assert_allclose(pid.kp, [120.0, 80.0], rtol=1e-6)
    np.testing.assert_allclose(pid.kd, [24.0, 16.0], rtol=1e-6)
    np.testing.assert_allclose(pid.ki, [300.0, 200.0], rtol=1e-6)


def test_pd_equals_the_adaptive_laws_initial_pd() -> None:
    pid = PidLaw(GAINS, 8, TS)
    law = AdaptiveLaw(GAINS, 8, TS, "decentralized")
    zero = np.zeros(8, F32)
    law.compute(zero, zero, zero, zero, zero)
    np.testing.assert_array_equal(np.diag(law.gain_matrix("P")), pid.kp)
    np.testing.assert_array_equal(np.diag(law.gain_matrix("V")), pid.kd)


def test_three_ticks_against_hand_computation() -> None:
    pid = PidLaw(GAINS, 2, TS)
    errors = [(0.1, -0.02), (0.05, 0.03), (-0.2, 0.01)]
    rates = [(1.0, 0.5), (-2.0, 0.0), (0.3, -0.4)]
    integral = [0.0, 0.0]
    for (e1, e2), (ed1, ed2) in zip(errors, rates, strict=True):
        torque = pid.compute(np.array([e1, e2], F32), np.array([ed1, ed2], F32),
                             np.zeros(2, F32), np.zeros(2, F32), np.zeros(2, F32))
        pid.commit(np.zeros(2, dtype=bool))
        integral = [integral[0] + TS * e1, integral[1] + TS * e2]
        expected = [120 * e1 + 24 * ed1 + 300 * integral[0], 80 * e2 + 16 * ed2 + 200 * integral[1]]
        np.testing.assert_allclose(torque, expected, rtol=1e-6)
        assert torque.dtype == F32


def test_no_reference_feedforward() -> None:
    pid = PidLaw(GAINS, 2, TS)
    e, ed = np.array([0.1, 0.2], F32), np.array([0.3, 0.4], F32)
    still = pid.compute(e, ed, np.zeros(2, F32), np.zeros(2, F32), np.zeros(2, F32)).copy()
    pid.reset()
    moving = pid.compute(e, ed, np.ones(2, F32), np.full(2, 5.0, F32), np.full(2, 50.0, F32))
    np.testing.assert_array_equal(still, moving)


def test_saturated_joint_does_not_integrate() -> None:
    pid = PidLaw(GAINS, 2, TS)
    e = np.array([0.1, 0.1], F32)
    zero = np.zeros(2, F32)
    for _ in range(5):
        pid.compute(e, zero, zero, zero, zero)
        pid.commit(np.array([True, False]))
    torque = pid.compute(zero, zero, zero, zero, zero)
    assert torque[0] == 0.0
    assert torque[1] == pytest.approx(200.0 * 5 * TS * 0.1, rel=1e-5)


@pytest.mark.parametrize("factor", [0.1, 1 / 3, 1.0, 1.9], ids=["0.1", "1/3", "1", "1.9"])
def test_pid_loop_on_nominal_inertia_is_stable_below_two_xi(factor: float) -> None:
    """J s³ + K_d s² + K_p s + K_i has its roots in the left half-plane for factor < 2ξ."""
    gains = dataclasses.replace(GAINS, pid=FeedbackGains(integral_factor=factor))
    pid = PidLaw(gains, 1, TS)
    roots = np.roots([1.2, float(pid.kd[0]), float(pid.kp[0]), float(pid.ki[0])])
    assert np.all(roots.real < 0.0)


def test_factor_two_xi_would_be_marginal() -> None:
    gains = dataclasses.replace(GAINS, pid=FeedbackGains(integral_factor=2.0))
    pid = PidLaw(gains, 1, TS)
    roots = np.roots([1.2, float(pid.kd[0]), float(pid.kp[0]), float(pid.ki[0])])
    assert np.max(roots.real) == pytest.approx(0.0, abs=1e-6)


def test_pid_ff_adds_the_nominal_inertia_times_the_reference_acceleration() -> None:
    from dualarm_hil.dsp_target.pid import PidFfLaw

    pid, ff = PidLaw(GAINS, 2, TS), PidFfLaw(GAINS, 2, TS)
    e, ed = np.array([0.1, 0.2], F32), np.array([0.3, 0.4], F32)
    qdd_r = np.array([5.0, -3.0], F32)
    plain = pid.compute(e, ed, np.zeros(2, F32), np.zeros(2, F32), qdd_r).copy()
    with_ff = ff.compute(e, ed, np.zeros(2, F32), np.zeros(2, F32), qdd_r)
    np.testing.assert_allclose(with_ff - plain, [1.2 * 5.0, 0.8 * -3.0], rtol=1e-6)


def test_pid_bandwidth_is_its_own() -> None:
    gains = dataclasses.replace(GAINS, pid=FeedbackGains(omega_rad_s=40.0, xi=0.7,
                                                         integral_factor=0.2))
    pid = PidLaw(gains, 1, TS)
    np.testing.assert_allclose([pid.kp[0], pid.kd[0], pid.ki[0]],
                               [1.2 * 1600, 1.2 * 2 * 0.7 * 40, 0.2 * 40 * 1.2 * 1600], rtol=1e-6)
