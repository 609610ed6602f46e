"""An in-process closed loop without a bus: plant, drives, resolvers, reference, controller.

For gain tuning and closed-loop tests. Everything is handed in; nothing is built here.

One control period k (t_k = k·Ts):

1. sample the resolvers at the true joint angles q(t_k);
2. ``controller.step(counts, q_r(t_k), q̇_r(t_k), q̈_r(t_k))`` → command;
3. hold the command over the period: ``substeps`` times drive step (with the rotor speed
   N·q̇ of the sub-step's start) then one plant sub-step.

Computational and transport delay: with ``delay_s = 0`` (default) the command of tick
k acts from t_k on. With ``delay_s > 0`` (at most one period) the previous command is
held for the first ceil(delay_s / sub-step) sub-steps of period k and the new one acts
from then on, as the HIL host applies a command from its arrival time; zero is applied
before the first command. ``delay_s = period_s`` is a full period of delay.

| SimResult field    | shape   | unit   | meaning                                      |
|--------------------|---------|--------|----------------------------------------------|
| t_s                | (K,)    | s      | sample times t_k                             |
| q_r_rad, q_rad     | (K, 8)  | rad    | reference and true angle at t_k              |
| qd_r_rad_s, qd_rad_s | (K, 8) | rad/s | reference and true velocity at t_k          |
| command            | (K, 8)  | A or 1 | controller output of tick k                  |
| current_a          | (K, 8)  | A      | drive current at the end of period k         |
| saturated          | (K, 8)  | bool   | controller reported a clipped command        |
| diverged           | —       | bool   | a non-finite command stopped the run early   |
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from dualarm_hil.host.drives import REDUCTION, Drive
from dualarm_hil.host.plant import DualArmPlant
from dualarm_hil.host.resolver import Resolvers
from dualarm_hil.host.trajectories import Trajectory
from dualarm_hil.paper.parameters import N_JOINTS

Vector = npt.NDArray[np.float64]


class SimError(ValueError):
    """A closed-loop simulation was asked something inconsistent."""


class TickController(Protocol):
    """What the loop needs of a controller (dsp_target.controller.Controller fits)."""

    def step(self, counts: Any, q_r_rad: Any, qd_r_rad_s: Any, qdd_r_rad_s2: Any) -> Any: ...


@dataclass(frozen=True)
class SimResult:
    """Per-tick arrays of one closed-loop run (see the module table)."""

    t_s: Vector
    q_r_rad: Vector
    q_rad: Vector
    qd_r_rad_s: Vector
    qd_rad_s: Vector
    command: Vector
    current_a: Vector
    saturated: npt.NDArray[np.bool_]
    diverged: bool

    @property
    def position_error_rad(self) -> Vector:
        """E = q_r − q per tick and joint."""
        return self.q_r_rad - self.q_rad

    @property
    def rms_position_error_rad(self) -> Vector:
        """RMS of E over the run, per joint (NaN-free only when the run completed)."""
        return np.sqrt(np.mean(self.position_error_rad**2, axis=0))

    @property
    def max_position_error_rad(self) -> Vector:
        """max |E| over the run, per joint."""
        return np.max(np.abs(self.position_error_rad), axis=0)

    @property
    def rms_velocity_error_rad_s(self) -> Vector:
        """RMS of q̇_r − q̇ over the run, per joint."""
        return np.sqrt(np.mean((self.qd_r_rad_s - self.qd_rad_s) ** 2, axis=0))

    @property
    def saturated_share(self) -> Vector:
        """Share of ticks with a clipped command, per joint."""
        return np.mean(self.saturated, axis=0)


def simulate(
    plant: DualArmPlant,
    drive: Drive,
    resolvers: Resolvers,
    trajectory: Trajectory,
    controller: TickController,
    duration_s: float,
    period_s: float | None = None,
    substeps: int | None = None,
    delay_s: float = 0.0,
) -> SimResult:
    """Run the closed loop for ``duration_s`` from the plant's current state.

    ``period_s`` and ``substeps`` default to the plant's configuration and must match it
    (the plant's sub-step length is fixed when it is built). The plant, drive and
    controller are not reset here: reset them before the run if a fresh start is meant.
    """
    period_s = plant.config.period_s if period_s is None else period_s
    substeps = plant.config.substeps if substeps is None else substeps
    if abs(period_s - plant.config.period_s) > 1e-12 or substeps != plant.config.substeps:
        raise SimError(
            f"period_s/substeps: {period_s} s/{substeps} differ from the plant's "
            f"{plant.config.period_s} s/{plant.config.substeps}"
        )
    substep_s = plant.config.substep_s
    if not 0.0 <= delay_s <= period_s + 1e-12:
        raise SimError(f"delay_s: {delay_s!r} is outside [0, {period_s}] s")
    delay_substeps = min(substeps, math.ceil(delay_s / substep_s - 1e-9))
    ticks = max(1, round(duration_s / period_s))
    log = _Log(ticks)
    applied = np.zeros(N_JOINTS)
    t0_s = plant.time_s
    for k in range(ticks):
        t_s = t0_s + k * period_s
        state = plant.state
        reference = trajectory.sample(k * period_s)
        output = controller.step(
            resolvers.counts(state.q_rad), reference.q_rad, reference.qd_rad_s,
            reference.qdd_rad_s2,
        )
        command = np.asarray(output.command, dtype=np.float64)
        if not np.all(np.isfinite(command)):
            return log.result(k, diverged=True)
        log.record(k, t_s, reference, state.q_rad, state.qd_rad_s, command, output.saturated)
        for substep in range(substeps):
            if substep == delay_substeps:
                applied = command
            torque_nm = drive.step(applied, REDUCTION * plant.state.qd_rad_s, substep_s)
            plant.step(torque_nm)
        if delay_substeps == substeps:
            applied = command
        log.current_a[k] = drive.current_a
    return log.result(ticks, diverged=False)


class _Log:
    """Preallocated per-tick arrays."""

    def __init__(self, ticks: int) -> None:
        shape = (ticks, N_JOINTS)
        self.t_s = np.zeros(ticks)
        self.q_r_rad, self.q_rad = np.zeros(shape), np.zeros(shape)
        self.qd_r_rad_s, self.qd_rad_s = np.zeros(shape), np.zeros(shape)
        self.command, self.current_a = np.zeros(shape), np.zeros(shape)
        self.saturated = np.zeros(shape, dtype=bool)

    def record(
        self, k: int, t_s: float, reference: Any, q_rad: Vector, qd_rad_s: Vector,
        command: Vector, saturated: Any,
    ) -> None:
        self.t_s[k] = t_s
        self.q_r_rad[k], self.qd_r_rad_s[k] = reference.q_rad, reference.qd_rad_s
        self.q_rad[k], self.qd_rad_s[k] = q_rad, qd_rad_s
        self.command[k], self.saturated[k] = command, saturated

    def result(self, ticks: int, diverged: bool) -> SimResult:
        return SimResult(
            self.t_s[:ticks], self.q_r_rad[:ticks], self.q_rad[:ticks], self.qd_r_rad_s[:ticks],
            self.qd_rad_s[:ticks], self.command[:ticks], self.current_a[:ticks],
            self.saturated[:ticks], diverged,
        )
