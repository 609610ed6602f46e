"""What acts on the joints inside a period: commands taking effect at their arrival
times, and the brakes of the safe state.

A command takes effect at its arrival time (the host's plant is cut into segments at
every arrival, :mod:`host.stepping`), and stays in effect
(zero-order hold) until a newer one takes its place. A command older than the one
in effect is discarded when it arrives (reordered by jitter).
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from dualarm_hil.paper.parameters import N_JOINTS

Vector = NDArray[np.float64]


@dataclass(order=True)
class PendingCommand:
    """A command on its way: it takes effect at ``arrival_s`` (simulated time)."""

    arrival_s: float
    tick: int
    values: Vector = field(compare=False)
    late: bool = field(default=False, compare=False)


class CommandSchedule:
    """Commands in flight and the one in effect (zero-order hold)."""

    def __init__(self, n_joints: int = N_JOINTS) -> None:
        self._pending: list[PendingCommand] = []
        self.in_effect: Vector = np.zeros(n_joints)
        self.in_effect_tick = -1
        self.discarded_stale = 0

    def add(self, command: PendingCommand) -> None:
        """Queue a command that arrives at ``command.arrival_s``."""
        heapq.heappush(self._pending, command)

    def take_effect(self, substep_start_s: float) -> int:
        """Apply every command that has arrived by ``substep_start_s``; count the new ones."""
        applied = 0
        while self._pending and self._pending[0].arrival_s <= substep_start_s + 1e-12:
            command = heapq.heappop(self._pending)
            if command.tick <= self.in_effect_tick:
                self.discarded_stale += 1
                continue
            self.in_effect = command.values
            self.in_effect_tick = command.tick
            applied += 1
        return applied

    def next_arrival_s(self) -> float | None:
        """Arrival time of the earliest command still in flight (None: none)."""
        return self._pending[0].arrival_s if self._pending else None

    def clear(self, n_joints: int = N_JOINTS) -> None:
        """Drop everything in flight and in effect (the safe state: drives off)."""
        self._pending.clear()
        self.in_effect = np.zeros(n_joints)


@dataclass
class Brakes:
    """Joint brakes of the safe state: a stiff spring-damper about the engage position.

    | quantity           | unit      | meaning                                     |
    |--------------------|-----------|---------------------------------------------|
    | bandwidth_rad_s    | rad/s     | ω_b: K = J ω_b², D = 2 J ω_b per joint      |
    | holding_torque_nm  | N·m       | the brake slips beyond this torque          |
    | inertia_kgm2       | kg·m²     | J per joint (M_jj + N²·Jm where engaged)   |
    """

    inertia_kgm2: Vector
    bandwidth_rad_s: float = 200.0
    holding_torque_nm: float = 300.0
    engaged_at_rad: Vector | None = None

    def engage(self, q_rad: Vector) -> None:
        """Clamp the joints where they are."""
        self.engaged_at_rad = np.array(q_rad, dtype=float)

    def release(self) -> None:
        """Free the joints (recovery)."""
        self.engaged_at_rad = None

    @property
    def engaged(self) -> bool:
        """True while the brakes hold."""
        return self.engaged_at_rad is not None

    def torque_nm(self, q_rad: Vector, qd_rad_s: Vector) -> Vector:
        """Brake torque on each joint (zero when released)."""
        if self.engaged_at_rad is None:
            return np.zeros_like(q_rad)
        stiffness = self.inertia_kgm2 * self.bandwidth_rad_s**2
        damping = 2.0 * self.inertia_kgm2 * self.bandwidth_rad_s
        torque = -stiffness * (q_rad - self.engaged_at_rad) - damping * qd_rad_s
        return np.clip(torque, -self.holding_torque_nm, self.holding_torque_nm)


def is_late(arrival_s: float, t_k_s: float, period_s: float) -> bool:
    """A command of tick k is late when it arrives after SYNC(k+1) goes out."""
    return arrival_s > t_k_s + period_s * (1 + 1e-9) or math.isnan(arrival_s)
