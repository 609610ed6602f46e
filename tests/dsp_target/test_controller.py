"""The per-tick controller object: counts + reference in, command out."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dualarm_hil.dsp_target.controller import make_controller
from dualarm_hil.dsp_target.gains import ControllerError, GainSet, InitialGains
from dualarm_hil.paper.parameters import motor, reduction

F32 = np.float32
TS = 0.001
GAINS = GainSet(initial=InitialGains(nominal_inertia_kgm2=(1.0, 0.5) * 4))


def _reference(n: int, value: float) -> np.ndarray:
    return np.full(n, value, dtype=F32)


def test_pid_step_from_counts_by_hand() -> None:
    controller = make_controller("pid", GAINS, n_joints=2, period_s=TS, current_limit_a=100.0)
    zero = _reference(2, 0.0)
    controller.step([0, 0], zero, zero, zero)
    out = controller.step([100, -40], _reference(2, 0.01), _reference(2, 0.5), zero)
    scale = [2 * math.pi / (8096 * reduction(j)) for j in range(2)]
    torque = []
    for j, (count, kp, kd) in enumerate(zip([100, -40], [100.0, 50.0], [20.0, 10.0], strict=True)):
        e = 0.01 - count * scale[j]
        ed = 0.5 - count * scale[j] / TS
        integral = TS * e  # tick 0 had E = 0
        torque.append(kp * e + kd * ed + kp * 10 / 3 * integral)
    np.testing.assert_allclose(out.torque_nm, torque, rtol=1e-5)
    current = [t / (reduction(j) * motor(j).torque_constant_nm_per_a) for j, t in enumerate(torque)]
    np.testing.assert_allclose(out.command, current, rtol=1e-5)
    assert out.command.dtype == F32 and out.torque_nm.dtype == F32
    assert out.saturated.dtype == np.bool_ and not out.saturated.any()


@pytest.mark.parametrize("kind", ["adaptive", "pid"])
@pytest.mark.parametrize("structure", ["decentralized", "full"])
@pytest.mark.parametrize("drive_mode", ["current", "pwm"])
def test_outputs_are_float32_for_float64_inputs(kind: str, structure: str, drive_mode: str) -> None:
    controller = make_controller(kind, "paper", structure, drive_mode)
    assert controller.n_joints == 8
    reference = np.linspace(0.1, 0.8, 8)  # float64 on purpose
    for tick in range(3):
        out = controller.step(np.arange(8) * tick * 7, reference, reference, reference)
        assert out.command.dtype == F32 and out.torque_nm.dtype == F32
        assert np.all(np.isfinite(out.command))


@pytest.mark.parametrize("kind", ["adaptive", "pid"])
def test_saturated_joint_stops_integrating(kind: str) -> None:
    """Joint 1 held far from its reference at a tiny current limit: its integral stays put,
    so the torque it demands stays the same tick after tick; joint 2 (unsaturated) winds up."""
    controller = make_controller(kind, GAINS, n_joints=2, period_s=TS, current_limit_a=[0.01, 100])
    q_r = np.array([1.0, 0.001], F32)
    zero = _reference(2, 0.0)
    torques = []
    for _ in range(4):
        out = controller.step([0, 0], q_r, zero, zero)
        torques.append(out.torque_nm.copy())
        assert out.saturated.tolist() == [True, False]
    assert torques[1][0] == torques[3][0]
    assert torques[3][1] > torques[1][1]


@pytest.mark.parametrize("kind", ["adaptive", "pid"])
def test_freeze_holds_the_integrals(kind: str) -> None:
    controller = make_controller(kind, GAINS, n_joints=2, period_s=TS, current_limit_a=100.0)
    q_r = _reference(2, 0.01)
    zero = _reference(2, 0.0)
    controller.freeze(True)
    assert controller.frozen
    first = controller.step([0, 0], q_r, zero, zero).torque_nm.copy()
    later = [controller.step([0, 0], q_r, zero, zero).torque_nm.copy() for _ in range(3)]
    for torque in later:
        np.testing.assert_array_equal(torque, first)
    controller.freeze(False)
    controller.step([0, 0], q_r, zero, zero)
    assert np.all(controller.step([0, 0], q_r, zero, zero).torque_nm > first)
    controller.reset()
    np.testing.assert_array_equal(controller.step([0, 0], q_r, zero, zero).torque_nm, first)


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"kind": "lqr"}, "kind"),
        ({"kind": "pid", "structure": "diagonal"}, "structure"),
        ({"kind": "adaptive", "structure": "full", "n_joints": 6}, "n_joints"),
        ({"kind": "adaptive", "drive_mode": "voltage"}, "drive_mode"),
        ({"kind": "adaptive", "gains": "nonexistent"}, "gains"),
        ({"kind": "adaptive", "period_s": 0.0}, "period_s"),
    ],
    ids=["kind", "structure", "n-joints", "drive-mode", "gains", "period"],
)
def test_bad_arguments_refused(kwargs: dict[str, object], key: str) -> None:
    with pytest.raises(ControllerError, match=fr"^{key}: "):
        make_controller(**kwargs)  # type: ignore[arg-type]


def test_wrong_reference_shape_refused() -> None:
    controller = make_controller("pid", GAINS, n_joints=2)
    with pytest.raises(ControllerError, match=r"^q_r: "):
        controller.step([0, 0], np.zeros(3), np.zeros(2), np.zeros(2))
