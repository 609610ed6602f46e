"""External disturbances: the spec, the shapes' impulse, the joint torque Jᵀ·F, the plant."""

from __future__ import annotations

import numpy as np
import pytest

from dualarm_hil.host import kinematics
from dualarm_hil.host.disturbance import Disturbance, DisturbanceSpecError, parse_disturbance
from dualarm_hil.host.plant import DualArmPlant, PlantConfig
from dualarm_hil.paper.parameters import neutral_pose_rad

NEUTRAL = np.array(neutral_pose_rad())


@pytest.mark.parametrize("shape", ["step", "impulse"])
def test_both_shapes_deliver_the_same_impulse(shape: str) -> None:
    d = parse_disturbance("force:0:0:-100", "left", shape, 1.0, 1.2)
    t = np.linspace(0.9, 1.3, 400_001)
    impulse = np.trapezoid([d.scale(x) for x in t], t) * 100.0
    assert impulse == pytest.approx(20.0, rel=1e-3)
    assert d.impulse == pytest.approx(20.0)


def test_a_hand_force_becomes_the_jacobian_transpose_torque() -> None:
    d = parse_disturbance("force:10:-5:30", "right", None, 0.0, 1.0)
    torque = d.joint_torque_nm(0.5, NEUTRAL)
    expected = kinematics.position_jacobian(NEUTRAL[4:]).T @ np.array([10.0, -5.0, 30.0])
    assert torque[:4] == pytest.approx(0.0)
    assert torque[4:] == pytest.approx(expected)
    assert not d.joint_torque_nm(1.0, NEUTRAL).any()  # the window is [T0, T1)


def test_a_joint_torque_acts_on_its_joint_only() -> None:
    d = parse_disturbance("torque:3:2.5", None, "step", 0.0, 1.0)
    torque = d.joint_torque_nm(0.1, NEUTRAL)
    assert torque[2] == 2.5 and np.count_nonzero(torque) == 1


@pytest.mark.parametrize(("value", "arm", "message"), [
    ("force:1:2", "left", "force:FX:FY:FZ"),
    ("force:1:2:3", None, "arm=left"),
    ("torque:9:1", None, "joint 9"),
    ("torque:2:x", None, "numbers"),
    ("torque:2:1", "left", "no arm"),
    ("spin:1", None, "force:FX:FY:FZ"),
])
def test_bad_specs_say_what_is_expected(value: str, arm: str | None, message: str) -> None:
    with pytest.raises(DisturbanceSpecError, match=message):
        parse_disturbance(value, arm, None, 0.0, 1.0)


def test_a_window_is_required() -> None:
    with pytest.raises(DisturbanceSpecError, match="window"):
        Disturbance(start_s=1.0, end_s=float("inf"), joint=0, torque_nm=1.0)


def test_a_downward_push_lowers_the_hand_in_the_plant() -> None:
    config = PlantConfig(gravity=False)
    pushed, free = DualArmPlant(config), DualArmPlant(config)
    pushed.disturbances = [parse_disturbance("force:0:0:-50", "left", "step", 0.0, 1.0)]
    for plant in (pushed, free):
        plant.reset(seed=0)
        for _ in range(200):  # 50 ms
            plant.step(np.zeros(8))
    drop_m = (kinematics.end_effector_position_m(free.q_rad[:4])[2]
              - kinematics.end_effector_position_m(pushed.q_rad[:4])[2])
    assert drop_m > 1e-4
    assert pushed.q_rad[4:] == pytest.approx(free.q_rad[4:])  # the right arm is untouched
    pushed.close()
    free.close()


def test_the_fault_grammar_takes_a_disturbance_and_refuses_a_bad_one() -> None:
    from dualarm_hil.host.disturbance import plant_disturbances
    from dualarm_hil.host.faults import FaultSpecError, parse_fault

    fault = parse_fault("disturb=force:0:0:-100,arm=left,shape=impulse@2..2.2")
    (disturbance,) = plant_disturbances([fault, parse_fault("drop=0.1")])
    assert disturbance.arm == 0 and disturbance.shape == "impulse"
    assert (disturbance.start_s, disturbance.end_s) == (2.0, 2.2)
    for bad in ("disturb=force:0:0:1@1..2", "disturb=torque:2:5", "disturb=torque:2:5@1",
                "disturb=force:0:0:1,arm=left,shape=ramp@1..2"):
        with pytest.raises(FaultSpecError):
            parse_fault(bad)
