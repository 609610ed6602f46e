"""The default adaptive law over 120 s of a periodic trajectory (in-process closed loop).

Trajectory C repeated (``C-periodic``: each 5 s period starts and ends at rest), 4 kg per
arm, +6 % inertia, one period of command delay, the 0.5 s settle hold first. The paper's
law has no leakage: there P_P only grows (p_p1·∫E² never decreases). The default set has
σ-leakage and a projection bound: the adapted gains must stay inside the bound, the damping
positive, the command within the tuner's chatter bound, and the error must not grow over
the last third.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from dualarm_hil.dsp_target.controller import DEFAULT_GAINS, make_controller
from dualarm_hil.dsp_target.gains import load_gains
from dualarm_hil.host.drives import make_drive
from dualarm_hil.host.plant import DualArmPlant, PlantConfig
from dualarm_hil.host.resolver import Resolvers
from dualarm_hil.host.sim import simulate
from dualarm_hil.host.trajectories import make_trajectory
from dualarm_hil.tools.tune import CHATTER_SHARE, chatter_share

PERIOD_S = 5.0
CHUNKS = 24  # 120 s
SETTLE_S = 0.5
TS = 0.001


class Recording:
    """The controller, with the adapted P_P, P_V diagonals kept at the end of each period."""

    def __init__(self, controller: Any, every_ticks: int, first_tick: int) -> None:
        self.controller, self.every, self.first = controller, every_ticks, first_tick
        self.tick = 0
        self.stiffness: list[np.ndarray] = []
        self.damping: list[np.ndarray] = []

    def step(self, *args: Any) -> Any:
        out = self.controller.step(*args)
        self.tick += 1
        if self.tick > self.first and (self.tick - self.first) % self.every == 0:
            self.stiffness.append(np.diag(self.controller.law.gain_matrix("P")).copy())
            self.damping.append(np.diag(self.controller.law.gain_matrix("V")).copy())
        return out


@pytest.mark.slow
def test_default_adaptive_law_stays_bounded_over_120_s() -> None:
    gains = load_gains(DEFAULT_GAINS["adaptive"])
    a, init = gains.adaptation, gains.initial
    inertia = np.array(init.nominal_inertia_kgm2)
    w, xi = init.omega_rad_s, init.xi
    stiffness0, damping0 = inertia * w**2, inertia * 2 * xi * w
    per_period = round(PERIOD_S / TS)
    recording = Recording(make_controller("adaptive", gains), per_period, round(SETTLE_S / TS))
    trajectory = make_trajectory("C-periodic", PERIOD_S * CHUNKS, settle_s=SETTLE_S)
    with DualArmPlant(PlantConfig(payload_kg=(4.0, 4.0))) as plant:
        plant.reset()
        result = simulate(plant, make_drive("ideal"), Resolvers(), trajectory, recording,
                          trajectory.duration_s, delay_s=TS)
    assert not result.diverged
    error = result.position_error_rad[round(SETTLE_S / TS):]
    periods = error[: CHUNKS * per_period].reshape(CHUNKS, per_period, -1)
    rms = np.sqrt(np.mean(periods**2, axis=(1, 2)))
    chatter = chatter_share(result.command, "ideal")
    stiffness_a, damping_a = np.array(recording.stiffness), np.array(recording.damping)
    assert len(stiffness_a) == CHUNKS
    assert float(chatter.max()) <= CHATTER_SHARE, f"chatter {chatter.max():.2%}"
    assert np.all(damping_a > 0), "the adapted damping P_V went negative"
    if a.projection_ratio > 0:  # at the end of a period (at rest) only the integral part acts
        slack = 1.0 + a.projection_ratio + 0.05
        assert np.all(np.abs(stiffness_a) <= slack * stiffness0)
        assert np.all(np.abs(damping_a) <= slack * damping0)
    middle, last = float(np.mean(rms[8:16])), float(np.mean(rms[16:]))
    assert last <= 1.05 * middle + 1e-5, f"RMS {middle * 1e3:.3f} → {last * 1e3:.3f} mrad"
    growth = np.abs(stiffness_a[-1] - stiffness_a[CHUNKS // 3]) / stiffness0
    assert np.all(growth < 0.5), f"P_P still moving by {growth.max():.0%} of P_P(0)"
