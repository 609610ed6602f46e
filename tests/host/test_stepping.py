"""The event-driven stepper (host.stepping): segments cut at arrivals, and the lock-step
speculative first segment, kept or rewound, always bit-identical to stepping without it."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np
import pytest

from dualarm_hil.host.actuation import Brakes, CommandSchedule, PendingCommand
from dualarm_hil.host.drives import Drive, IdealCurrentDrive, PwmVoltageDrive
from dualarm_hil.host.plant import DualArmPlant, PlantConfig
from dualarm_hil.host.stepping import PlantStepper
from dualarm_hil.paper.parameters import N_JOINTS, joint_limits_rad, neutral_pose_rad

PERIOD_S = 1e-3
ARRIVAL_OFFSET_S = 0.83e-3  # the default schedule's COMMAND arrival, into the period


@pytest.fixture(scope="module")
def plant() -> Iterator[DualArmPlant]:
    with DualArmPlant(PlantConfig(payload_kg=(4.0, 4.0))) as built:
        yield built


def _commands(ticks: int, scale: float) -> list[np.ndarray]:
    rng = np.random.default_rng(11)
    return [rng.uniform(-scale, scale, N_JOINTS) for _ in range(ticks)]


def _run(plant: DualArmPlant, drive: Drive, commands: list[np.ndarray],
         predict: Callable[[int], float | None], brake_at: int | None = None,
         q0_rad: np.ndarray | None = None) -> tuple[np.ndarray, PlantStepper]:
    """Ticks of: (speculate to ``predict(k)``), the command arrives, step to t_{k+1}."""
    plant.reset(q0_rad=q0_rad)
    drive.reset()
    schedule = CommandSchedule(N_JOINTS)
    stepper = PlantStepper(plant, drive, schedule, PERIOD_S, 4)
    brakes: Brakes | None = None
    rows = []
    for k, command in enumerate(commands):
        t_k, limit_s = k * PERIOD_S, (k + 1) * PERIOD_S
        if k == brake_at:  # engaged at t_k (a speculation of the period is rewound)
            brakes = Brakes(inertia_kgm2=np.ones(N_JOINTS))
            brakes.engage(plant.q_rad)
        predicted = predict(k)
        if predicted is not None:
            stepper.speculate(limit_s, t_k + predicted)
        schedule.add(PendingCommand(t_k + ARRIVAL_OFFSET_S, k, command))
        stepper.advance_until(limit_s, brakes)
        rows.append(np.concatenate([plant.q_rad, plant.qd_rad_s, drive.current_a]))
    return np.array(rows), stepper


CURRENT_SCALE_A = 2.0


@pytest.mark.parametrize("make_drive", [
    IdealCurrentDrive, lambda: PwmVoltageDrive(inductance_h=2e-3),
], ids=["current", "pwm-with-inductance"])
@pytest.mark.parametrize(("predict", "kept"), [
    (lambda k: ARRIVAL_OFFSET_S, True),
    (lambda k: ARRIVAL_OFFSET_S - 0.1e-3, False),
    (lambda k: ARRIVAL_OFFSET_S if k % 2 else 0.5e-3, None),
], ids=["right", "wrong", "alternating"])
def test_speculation_is_bit_identical_to_stepping_without_it(
        plant: DualArmPlant, make_drive: Callable[[], Drive],
        predict: Callable[[int], float], kept: bool | None) -> None:
    scale = CURRENT_SCALE_A if make_drive is IdealCurrentDrive else 0.3
    commands = _commands(40, scale)
    reference, plain = _run(plant, make_drive(), commands, lambda k: None)
    speculated, stepper = _run(plant, make_drive(), commands, predict)
    assert np.array_equal(speculated, reference)
    assert stepper.segments == plain.segments
    if kept is True:
        assert (stepper.speculations_kept, stepper.speculations_rewound) == (40, 0)
    elif kept is False:
        assert (stepper.speculations_kept, stepper.speculations_rewound) == (0, 40)
    else:
        assert stepper.speculations_kept == stepper.speculations_rewound == 20


def test_speculation_is_rewound_when_the_brakes_engage(plant: DualArmPlant) -> None:
    commands = _commands(30, CURRENT_SCALE_A)
    reference, _ = _run(plant, IdealCurrentDrive(), commands, lambda k: None, brake_at=12)
    speculated, stepper = _run(plant, IdealCurrentDrive(), commands,
                               lambda k: ARRIVAL_OFFSET_S, brake_at=12)
    assert np.array_equal(speculated, reference)
    assert stepper.speculations_rewound == 30 - 12  # every braked period


def test_a_rewound_segment_at_a_joint_limit_is_bit_identical(plant: DualArmPlant) -> None:
    """PyBullet's joint-limit constraint acts inside the speculated segments; the rewind
    still puts the world back exactly (no state carried from the step it undid)."""
    q0 = np.array(neutral_pose_rad())
    q0[1] = joint_limits_rad(1)[1] - 0.01  # J2 just below its upper limit, pushed into it
    push = [np.where(np.arange(N_JOINTS) == 1, CURRENT_SCALE_A, 0.0) for _ in range(60)]
    reference, _ = _run(plant, IdealCurrentDrive(), push, lambda k: None, q0_rad=q0)
    speculated, stepper = _run(plant, IdealCurrentDrive(), push,
                               lambda k: ARRIVAL_OFFSET_S - 0.2e-3, q0_rad=q0)
    assert reference[:, 1].max() > joint_limits_rad(1)[1] - 1e-3  # the limit was reached
    assert np.array_equal(speculated, reference)
    assert stepper.speculations_rewound == 60


def test_a_plant_that_cannot_rewind_is_not_speculated(plant: DualArmPlant,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(plant, "rewindable", False)
    _, stepper = _run(plant, IdealCurrentDrive(), _commands(5, 1.0), lambda k: ARRIVAL_OFFSET_S)
    assert stepper.speculations_kept == stepper.speculations_rewound == 0
