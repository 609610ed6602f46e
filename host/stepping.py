"""The event-driven plant of the host loop: drives and plant advanced in segments cut at
every command's exact arrival (both clocks).

Within ``advance_until(t)``, the plant runs from its own time to ``t`` in segments
[now, next arrival) … [last arrival, t): at each segment's start the commands that have
arrived take effect (zero-order hold), the drives are stepped over the segment's length
(with the rotor speed N·q̇ of its start) and the plant integrates it as one Heun step
(:meth:`DualArmPlant.advance_to`). A command therefore acts from its arrival instant,
not from the next point of a fixed grid. While the brakes hold (the safe state) the
segments are at most Ts / ``brake_segments`` long, the brake torque taken at each start
(``substeps`` of the configuration: the brakes are a stiff spring-damper).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from dualarm_hil.host.drives import REDUCTION, Drive
from dualarm_hil.paper.parameters import N_JOINTS

if TYPE_CHECKING:
    from dualarm_hil.host.actuation import Brakes, CommandSchedule
    from dualarm_hil.host.plant import DualArmPlant

#: Two times closer than this are the same instant (s): arrivals at a segment's end.
SAME_INSTANT_S = 1e-12


class PlantStepper:
    """Plant, drives and the command schedule, advanced from one event to the next."""

    def __init__(self, plant: DualArmPlant, drive: Drive, schedule: CommandSchedule,
                 period_s: float, brake_segments: int) -> None:
        self.plant = plant
        self.drive = drive
        self.schedule = schedule
        self._brake_step_s = period_s / brake_segments
        self._idle = np.zeros(N_JOINTS)
        self.segments = 0

    def advance_until(self, limit_s: float, brakes: Brakes | None = None) -> int:
        """Advance to ``limit_s``; the number of new commands that took effect on the way.
        ``brakes``: engaged brakes of the safe state (drives off), else None."""
        plant, schedule, drive = self.plant, self.schedule, self.drive
        applied = 0
        while (now_s := plant.time_s) < limit_s - SAME_INSTANT_S:
            applied += schedule.take_effect(now_s)
            end_s = limit_s
            arrival_s = schedule.next_arrival_s()
            if arrival_s is not None and now_s + SAME_INSTANT_S < arrival_s < end_s:
                end_s = arrival_s
            dt_s = end_s - now_s
            omega_rad_s = REDUCTION * plant.qd_rad_s
            if brakes is None:
                torque = drive.step(schedule.in_effect, omega_rad_s, dt_s)
            else:
                end_s = min(end_s, now_s + self._brake_step_s)
                dt_s = end_s - now_s
                torque = brakes.torque_nm(plant.q_rad, plant.qd_rad_s)
                drive.step(self._idle, omega_rad_s, dt_s)
            plant.advance_to(end_s, torque)
            self.segments += 1
        return applied
