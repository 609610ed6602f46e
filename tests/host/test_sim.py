"""The in-process closed loop: sampling, command hold, arrival delay, divergence stop."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from dualarm_hil.host.drives import IdealCurrentDrive
from dualarm_hil.host.plant import DualArmPlant, PlantConfig
from dualarm_hil.host.resolver import Resolvers, joint_rad_to_counts
from dualarm_hil.host.sim import SimError, simulate
from dualarm_hil.host.trajectories import make_trajectory
from dualarm_hil.paper.parameters import N_JOINTS

PERIOD_S = 0.001
SUBSTEPS = 4


@pytest.fixture(scope="module")
def plant() -> Iterator[DualArmPlant]:
    with DualArmPlant(PlantConfig(period_s=PERIOD_S, substeps=SUBSTEPS)) as built:
        yield built


@dataclass
class _Output:
    command: np.ndarray
    saturated: np.ndarray


class ScriptedController:
    """Command of tick k = k + 1 on every joint (tiny currents); records what it sees."""

    def __init__(self, nan_at_tick: int | None = None) -> None:
        self.seen_counts: list[np.ndarray] = []
        self.seen_q_r: list[np.ndarray] = []
        self.nan_at_tick = nan_at_tick

    def step(self, counts: Any, q_r_rad: Any, qd_r_rad_s: Any, qdd_r_rad_s2: Any) -> _Output:
        tick = len(self.seen_counts)
        self.seen_counts.append(np.array(counts))
        self.seen_q_r.append(np.array(q_r_rad))
        value = np.nan if tick == self.nan_at_tick else 1e-3 * (tick + 1)
        return _Output(np.full(N_JOINTS, value), np.zeros(N_JOINTS, dtype=bool))


class RecordingDrive(IdealCurrentDrive):
    """The real ideal drive, recording the command of every sub-step."""

    def __init__(self) -> None:
        super().__init__()
        self.commands: list[float] = []

    def step(self, command: Any, motor_velocity_rad_s: Any, dt_s: float) -> Any:
        self.commands.append(float(command[0]))
        return super().step(command, motor_velocity_rad_s, dt_s)


def _run(plant: DualArmPlant, controller: Any, drive: Any, ticks: int, **kwargs: Any) -> Any:
    plant.reset()
    return simulate(
        plant, drive, Resolvers(), make_trajectory("C"), controller, ticks * PERIOD_S, **kwargs
    )


def test_samples_and_reference_per_tick(plant: DualArmPlant) -> None:
    controller = ScriptedController()
    trajectory = make_trajectory("C")
    result = _run(plant, controller, RecordingDrive(), 20)
    assert result.t_s.shape == (20,) and result.q_rad.shape == (20, N_JOINTS)
    np.testing.assert_allclose(result.t_s, np.arange(20) * PERIOD_S)
    for k in (0, 7, 19):
        expected_counts = joint_rad_to_counts(result.q_rad[k])
        np.testing.assert_array_equal(controller.seen_counts[k], expected_counts)
        np.testing.assert_allclose(result.q_r_rad[k], trajectory.sample(k * PERIOD_S).q_rad)
        np.testing.assert_allclose(controller.seen_q_r[k], result.q_r_rad[k])
    np.testing.assert_allclose(result.command[:, 0], 1e-3 * np.arange(1, 21))
    assert not result.diverged


@pytest.mark.parametrize(
    ("delay_s", "late_substeps"),
    [(0.0, 0), (0.00025, 1), (0.0004, 2), (0.0005, 2), (PERIOD_S, 4)],
    ids=["none", "quarter", "0.4ms-rounds-up", "half", "full-period"],
)
def test_command_held_and_applied_from_its_arrival(
    plant: DualArmPlant, delay_s: float, late_substeps: int
) -> None:
    drive = RecordingDrive()
    _run(plant, ScriptedController(), drive, 3, delay_s=delay_s)
    per_tick = np.array(drive.commands).reshape(3, SUBSTEPS)
    for k in range(3):
        previous = 1e-3 * k  # tick k−1's command (0 before the first one)
        expected = [previous] * late_substeps + [1e-3 * (k + 1)] * (SUBSTEPS - late_substeps)
        np.testing.assert_allclose(per_tick[k], expected)


def test_non_finite_command_stops_the_run(plant: DualArmPlant) -> None:
    result = _run(plant, ScriptedController(nan_at_tick=5), RecordingDrive(), 20)
    assert result.diverged
    assert result.q_rad.shape == (5, N_JOINTS)
    assert np.all(np.isfinite(result.rms_position_error_rad))


def test_error_statistics(plant: DualArmPlant) -> None:
    result = _run(plant, ScriptedController(), RecordingDrive(), 50)
    error = result.q_r_rad - result.q_rad
    np.testing.assert_allclose(result.rms_position_error_rad, np.sqrt((error**2).mean(axis=0)))
    np.testing.assert_allclose(result.max_position_error_rad, np.abs(error).max(axis=0))
    assert result.saturated_share.shape == (N_JOINTS,)


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [({"period_s": 0.002}, "period_s"), ({"substeps": 8}, "period_s"),
     ({"delay_s": 0.0015}, "delay_s"), ({"delay_s": -1e-4}, "delay_s")],
    ids=["period", "substeps", "delay-too-long", "delay-negative"],
)
def test_inconsistent_arguments_refused(
    plant: DualArmPlant, kwargs: dict[str, Any], key: str
) -> None:
    with pytest.raises(SimError, match=rf"^{key}"):
        _run(plant, ScriptedController(), RecordingDrive(), 2, **kwargs)
