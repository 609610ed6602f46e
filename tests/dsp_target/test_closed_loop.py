"""Closed loop in one process (PyBullet plant, drives, resolvers; no bus): the default
adaptive law on trajectory C with 6 kg per arm, +6 % inertia, Ts = 1 ms, the command applied
one period late (the worst arrival the bus allows, as the gains were tuned), and the paper's
raw list. Which controller tracks best is not asserted here: ``dualarm-hil evaluate``
measures it (tests/tools/test_evaluate.py checks every controller stays bounded)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from dualarm_hil.dsp_target.controller import make_controller
from dualarm_hil.host.drives import make_drive
from dualarm_hil.host.plant import DualArmPlant, PlantConfig
from dualarm_hil.host.resolver import Resolvers
from dualarm_hil.host.sim import SimResult, simulate
from dualarm_hil.host.trajectories import make_trajectory
from dualarm_hil.paper.parameters import (
    DRIVE_INDUCTANCE_H,
    INERTIA_UNCERTAINTY,
    SAMPLING_PERIOD_S,
)

DURATION_S = 5.0  # trajectory C's own length
DELAY_S = SAMPLING_PERIOD_S
BOUND_RAD = 0.1


@pytest.fixture(scope="module")
def plants() -> Iterator[dict[float, DualArmPlant]]:
    built = {
        payload: DualArmPlant(
            PlantConfig(payload_kg=(payload, payload), uncertainty_factor=1 + INERTIA_UNCERTAINTY)
        )
        for payload in (4.0, 6.0)
    }
    yield built
    for plant in built.values():
        plant.close()


def _run(plant: DualArmPlant, kind: str, gains: str, drive: str = "ideal") -> SimResult:
    plant.reset()
    options = {"inductance_h": list(DRIVE_INDUCTANCE_H)} if drive == "pwm" else {}
    controller = make_controller(kind, gains, structure="decentralized", drive_mode=drive)
    return simulate(
        plant, make_drive(drive, **options), Resolvers(), make_trajectory("C", DURATION_S),
        controller, DURATION_S, delay_s=DELAY_S,
    )


@pytest.mark.parametrize("drive", ["ideal", "pwm"], ids=["ideal", "pwm-with-inductance"])
def test_tuned_law_stays_bounded_with_6_kg(plants: dict[float, DualArmPlant], drive: str) -> None:
    result = _run(plants[6.0], "adaptive", "tuned", drive)
    assert not result.diverged
    assert np.all(np.isfinite(result.q_rad))
    assert float(result.max_position_error_rad.max()) < BOUND_RAD


def test_paper_gain_set_runs_without_nan(plants: dict[float, DualArmPlant]) -> None:
    result = _run(plants[4.0], "adaptive", "paper")
    assert not result.diverged
    assert np.all(np.isfinite(result.q_rad)) and np.all(np.isfinite(result.command))
