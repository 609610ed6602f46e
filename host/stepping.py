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

Lock-step speculation (:meth:`PlantStepper.speculate`): while the target computes, the
host advances the period's first segment to where this period's command is predicted to
arrive (the modelled arrival with the last STATUS's cycle count, which changes a few times
in a run). Once the replies are in, :meth:`PlantStepper.advance_until` keeps the segment when
the first arrival is exactly there, else rewinds plant and drive to its start and steps as
if nothing had been done: the result is bit-identical either way, and one Heun segment
of the period is off the host's reply-to-SYNC path. Only for a plant that can rewind
(:attr:`DualArmPlant.rewindable`: not the peg world, whose contacts carry solver state).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from dualarm_hil.host.drives import REDUCTION, Drive
from dualarm_hil.paper.parameters import N_JOINTS

if TYPE_CHECKING:
    from dualarm_hil.host.actuation import Brakes, CommandSchedule
    from dualarm_hil.host.plant import DualArmPlant, PlantSnapshot

#: Two times closer than this are the same instant (s): arrivals at a segment's end.
SAME_INSTANT_S = 1e-12


@dataclass(frozen=True)
class _Speculation:
    """A first segment advanced ahead of the replies, and where it began."""

    start_s: float
    end_s: float
    applied: int  # commands that took effect at its start (the schedule is not rewound)
    plant: PlantSnapshot
    drive: tuple[Any, ...]


class PlantStepper:
    """Plant, drives and the command schedule, advanced from one event to the next."""

    def __init__(self, plant: DualArmPlant, drive: Drive, schedule: CommandSchedule,
                 period_s: float, brake_segments: int) -> None:
        self.plant = plant
        self.drive = drive
        self.schedule = schedule
        self._brake_step_s = period_s / brake_segments
        self._idle = np.zeros(N_JOINTS)
        self._speculation: _Speculation | None = None
        self.segments = 0
        self.speculations_kept = 0
        self.speculations_rewound = 0

    def speculate(self, limit_s: float, predicted_arrival_s: float) -> None:
        """Advance the first segment of the period ending at ``limit_s`` now, to the
        predicted arrival (or an earlier one already scheduled), with the command in effect
        (see the module docstring); nothing for a plant that cannot rewind."""
        plant, schedule = self.plant, self.schedule
        if not plant.rewindable or self._speculation is not None:
            return
        start_s = plant.time_s
        snapshot, drive_snapshot = plant.snapshot(), self.drive.snapshot()
        applied = schedule.take_effect(start_s)
        end_s = self._first_end_s(start_s, limit_s)
        if start_s + SAME_INSTANT_S < predicted_arrival_s < end_s:
            end_s = predicted_arrival_s
        self._step(start_s, end_s, None)
        self._speculation = _Speculation(start_s, end_s, applied, snapshot, drive_snapshot)

    def _first_end_s(self, now_s: float, limit_s: float) -> float:
        """End of the segment from ``now_s``: the next arrival in the schedule, or the limit."""
        arrival_s = self.schedule.next_arrival_s()
        if arrival_s is not None and now_s + SAME_INSTANT_S < arrival_s < limit_s:
            return arrival_s
        return limit_s

    def _settle_speculation(self, limit_s: float, brakes: Brakes | None) -> int:
        """Keep the speculative segment when it is the one the schedule now asks for, else
        rewind it; the commands that took effect at its start."""
        spec, self._speculation = self._speculation, None
        if spec is None:
            return 0
        arrival_s = self.schedule.next_arrival_s()
        if (brakes is None and (arrival_s is None or arrival_s > spec.start_s + SAME_INSTANT_S)
                and self._first_end_s(spec.start_s, limit_s) == spec.end_s):
            self.speculations_kept += 1
        else:
            self.plant.rewind(spec.plant)
            self.drive.restore(spec.drive)
            self.segments -= 1
            self.speculations_rewound += 1
        return spec.applied

    def advance_until(self, limit_s: float, brakes: Brakes | None = None) -> int:
        """Advance to ``limit_s``; the number of new commands that took effect on the way.
        ``brakes``: engaged brakes of the safe state (drives off), else None."""
        plant, schedule = self.plant, self.schedule
        applied = self._settle_speculation(limit_s, brakes)
        while (now_s := plant.time_s) < limit_s - SAME_INSTANT_S:
            applied += schedule.take_effect(now_s)
            self._step(now_s, self._first_end_s(now_s, limit_s), brakes)
        return applied

    def _step(self, now_s: float, end_s: float, brakes: Brakes | None) -> None:
        """Drives and plant over one segment (brakes: at most a brake step long)."""
        plant, drive = self.plant, self.drive
        omega_rad_s = REDUCTION * plant.qd_rad_s
        if brakes is None:
            torque = drive.advance(self.schedule.in_effect, omega_rad_s, end_s - now_s)
        else:
            end_s = min(end_s, now_s + self._brake_step_s)
            torque = brakes.torque_nm(plant.q_rad, plant.qd_rad_s)
            drive.advance(self._idle, omega_rad_s, end_s - now_s)
        plant.advance_to(end_s, torque)
        self.segments += 1
