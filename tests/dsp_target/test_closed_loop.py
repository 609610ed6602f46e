"""Closed loop in one process (PyBullet plant, drives, resolvers; no bus): the tuned
adaptive law against the PID baseline on the default scenario (trajectory C, 4 kg per arm,
+6 % inertia, Ts = 1 ms), with the command applied one period late (the worst arrival the
bus allows, as the gains were tuned)."""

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
from dualarm_hil.protocol.parameters import (
    DRIVE_INDUCTANCE_H,
    INERTIA_UNCERTAINTY,
    SAMPLING_PERIOD_S,
)

DURATION_S = 5.0  # trajectory C's own length
DELAY_S = SAMPLING_PERIOD_S
BOUND_RAD = 0.1
KINDS = ("adaptive", "pid")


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


@pytest.fixture(scope="module")
def rms_4kg(plants: dict[float, DualArmPlant]) -> dict[str, np.ndarray]:
    return {kind: _run(plants[4.0], kind, "tuned").rms_position_error_rad for kind in KINDS}


def test_adaptive_beats_pid_on_every_joint(rms_4kg: dict[str, np.ndarray]) -> None:
    adaptive, pid = rms_4kg["adaptive"], rms_4kg["pid"]
    assert np.all(adaptive < pid), f"adaptive {adaptive * 1e3} mrad vs pid {pid * 1e3} mrad"


def test_adaptive_at_least_three_times_better_on_the_mean(rms_4kg: dict[str, np.ndarray]) -> None:
    ratio = rms_4kg["pid"].mean() / rms_4kg["adaptive"].mean()
    assert ratio >= 3.0, f"mean RMS ratio PID/adaptive {ratio:.2f}"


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
