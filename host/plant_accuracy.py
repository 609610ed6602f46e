"""How accurately the plant integrates a closed loop: a scheme against a fine reference.

The closed loop is the in-process one of :mod:`host.sim` (resolvers sampled at t_k, the
controller's command of tick k acting from its arrival t_k + ``arrival_s`` on, zero-order
hold), integrated by one of three schemes:

* ``grid``: ``substeps`` fixed semi-implicit Euler steps per period, the arrival quantized
  up to the grid (the plant before the event-driven host);
* ``segments``: one Heun step from t_k to the arrival and one from it to t_{k+1} (the
  host's event-driven plant);
* ``reference``: Heun cut at the exact arrival, at least :data:`REFERENCE_STEPS` steps per
  period.

The error is max |q − q_ref| over every tick and joint, rad.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from dualarm_hil.host.drives import REDUCTION, Drive, make_drive
from dualarm_hil.host.plant import DualArmPlant, PlantConfig
from dualarm_hil.host.resolver import Resolvers
from dualarm_hil.host.sim import TickController
from dualarm_hil.host.trajectories import make_trajectory
from dualarm_hil.paper.parameters import INERTIA_UNCERTAINTY, N_JOINTS, SAMPLING_PERIOD_S

Vector = NDArray[np.float64]

#: Heun steps per period of the fine reference (the issue asks for at least 40).
REFERENCE_STEPS = 40
SCHEMES = ("grid", "segments", "reference")


@dataclass(frozen=True)
class LoopSetup:
    """The closed loop compared (defaults: the default scenario's plant and schedule)."""

    duration_s: float = 2.0
    arrival_s: float = 0.83e-3
    period_s: float = SAMPLING_PERIOD_S
    payload_kg: float = 4.0
    grid_substeps: int = 4


def _segment(plant: DualArmPlant, drive: Drive, command: Vector, end_s: float,
             steps: int) -> None:
    torque = drive.step(command, REDUCTION * plant.qd_rad_s, end_s - plant.time_s)
    plant.advance_to(end_s, torque, steps)


def _period_segments(plant: DualArmPlant, drive: Drive, held: Vector, command: Vector,
                     t_k: float, setup: LoopSetup, steps_per_period: int) -> None:
    arrival = t_k + setup.arrival_s
    end = t_k + setup.period_s
    first = max(1, math.ceil(steps_per_period * setup.arrival_s / setup.period_s - 1e-9))
    second = max(1, math.ceil(steps_per_period * (1 - setup.arrival_s / setup.period_s) - 1e-9))
    _segment(plant, drive, held, arrival, first if steps_per_period > 1 else 1)
    _segment(plant, drive, command, end, second if steps_per_period > 1 else 1)


def _period_grid(plant: DualArmPlant, drive: Drive, held: Vector, command: Vector,
                 setup: LoopSetup) -> None:
    substep_s = plant.config.substep_s
    delay = min(setup.grid_substeps, math.ceil(setup.arrival_s / substep_s - 1e-9))
    for substep in range(setup.grid_substeps):
        applied = held if substep < delay else command
        plant.step(drive.step(applied, REDUCTION * plant.qd_rad_s, substep_s))


def closed_loop_q_rad(scheme: str, controller: TickController,
                      setup: LoopSetup | None = None) -> Vector:
    """q(t_k) of every tick (ticks × 8) of the closed loop integrated by ``scheme``."""
    setup = setup or LoopSetup()
    config = PlantConfig(period_s=setup.period_s, substeps=setup.grid_substeps,
                         payload_kg=(setup.payload_kg, setup.payload_kg),
                         uncertainty_factor=1 + INERTIA_UNCERTAINTY)
    trajectory = make_trajectory("C")
    resolvers, drive = Resolvers(), make_drive("ideal")
    ticks = max(1, round(setup.duration_s / setup.period_s))
    q_rad = np.zeros((ticks, N_JOINTS))
    held = np.zeros(N_JOINTS)
    with DualArmPlant(config) as plant:
        plant.reset()
        for k in range(ticks):
            t_k = k * setup.period_s
            q_rad[k] = plant.q_rad
            ref = trajectory.sample(t_k)
            output = controller.step(resolvers.counts(plant.q_rad), ref.q_rad, ref.qd_rad_s,
                                     ref.qdd_rad_s2)
            command = np.asarray(output.command, dtype=np.float64)
            if scheme == "grid":
                _period_grid(plant, drive, held, command, setup)
            else:
                steps = REFERENCE_STEPS if scheme == "reference" else 1
                _period_segments(plant, drive, held, command, t_k, setup, steps)
            held = command
    return q_rad


def scheme_errors_rad(make_controller: Callable[[], TickController],
                      setup: LoopSetup | None = None,
                      schemes: tuple[str, ...] = ("grid", "segments")) -> dict[str, float]:
    """max |q − q_ref| (rad) of each scheme; ``make_controller()`` builds a fresh one per run."""
    reference = closed_loop_q_rad("reference", make_controller(), setup)
    return {scheme: float(np.abs(closed_loop_q_rad(scheme, make_controller(), setup)
                                 - reference).max())
            for scheme in schemes}
