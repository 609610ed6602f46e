"""The event-driven plant: Heun segments to an exact end time (``DualArmPlant.advance_to``)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from dualarm_hil.dsp_target.controller import make_controller
from dualarm_hil.host.plant import DualArmPlant, PlantConfig
from dualarm_hil.host.plant_accuracy import LoopSetup, scheme_errors_rad
from dualarm_hil.paper.parameters import N_JOINTS, joint_limits_rad, neutral_pose_rad

NEUTRAL = np.array(neutral_pose_rad())


@pytest.fixture(scope="module")
def plant() -> Iterator[DualArmPlant]:
    with DualArmPlant(PlantConfig(payload_kg=(4.0, 4.0))) as built:
        yield built


def _fall(plant: DualArmPlant, duration_s: float, steps: int) -> np.ndarray:
    """Unpowered fall from the neutral pose, ``steps`` Heun steps over ``duration_s``."""
    plant.reset()
    for i in range(1, steps + 1):
        plant.advance_to(duration_s * i / steps, np.zeros(N_JOINTS))
    return plant.q_rad.copy()


def test_a_segment_ends_exactly_at_its_end_time(plant: DualArmPlant) -> None:
    plant.reset()
    plant.advance_to(0.83e-3, np.zeros(N_JOINTS))
    assert plant.time_s == 0.83e-3 and plant.state.t_s == 0.83e-3
    plant.advance_to(1e-3, np.zeros(N_JOINTS), steps=3)
    assert plant.time_s == 1e-3
    assert plant.q_rad[1] > NEUTRAL[1]  # it fell


def test_heun_is_second_order(plant: DualArmPlant) -> None:
    """Error against a fine reference falls ~4× per halved step (Euler's would fall 2×)."""
    reference = _fall(plant, 0.05, 800)
    errors = [np.abs(_fall(plant, 0.05, steps) - reference).max() for steps in (25, 50, 100)]
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    assert all(3.2 < ratio < 5.0 for ratio in ratios), (errors, ratios)


def test_a_segment_keeps_the_exact_rotor_inertia() -> None:
    """At rest, without gravity, q̈ of a tiny segment is (M + D_r)⁻¹ τ to rounding."""
    with DualArmPlant(PlantConfig(gravity=False)) as weightless:
        torque = np.array([1.0, 1.0, 0.5, 0.02, -1.0, -1.0, -0.5, -0.02])
        inertia = weightless.mass_matrix(NEUTRAL) + np.diag(weightless.reflected_inertia_kgm2)
        weightless.advance_to(1e-7, torque)
        expected = np.linalg.solve(inertia, torque)
        assert np.abs(weightless.state.qdd_rad_s2 - expected).max() < 1e-6 * np.abs(expected).max()
        # without the rotor term q̈ would differ by far more than that bound
        assert np.abs(np.linalg.solve(weightless.mass_matrix(NEUTRAL), torque) - expected).max() > (
            0.05 * np.abs(expected).max())


def test_segments_stop_at_the_joint_limit(plant: DualArmPlant) -> None:
    upper_q2_rad = joint_limits_rad(1)[1]
    plant.reset()
    peak_q2_rad = 0.0
    for k in range(1, 1001):  # 1 s of free fall in 1 ms segments
        plant.advance_to(k * 1e-3, np.zeros(N_JOINTS))
        peak_q2_rad = max(peak_q2_rad, plant.q_rad[1])
    assert upper_q2_rad - 0.05 < peak_q2_rad < upper_q2_rad + 0.02


def test_same_segments_give_bit_identical_states(plant: DualArmPlant) -> None:
    def run() -> np.ndarray:
        plant.reset()
        rng = np.random.default_rng(5)
        rows = []
        for k in range(100):
            torque = plant.gravity_torque_nm(plant.q_rad) + rng.normal(0.0, 2.0, N_JOINTS)
            plant.advance_to((k + 0.37) * 1e-3, torque)
            plant.advance_to((k + 1) * 1e-3, -torque)
            rows.append(np.concatenate([plant.q_rad, plant.qd_rad_s]))
        return np.array(rows)

    assert np.array_equal(run(), run())


def test_segments_at_the_arrival_err_less_than_the_fixed_grid() -> None:
    """Same closed loop (adaptive law, 4 kg, +6 %), 0.3 s, against a ≥ 40-step reference."""
    errors = scheme_errors_rad(lambda: make_controller("adaptive", "tuned"),
                               LoopSetup(duration_s=0.3))
    assert errors["segments"] <= errors["grid"]
    assert errors["segments"] < 2e-5


def _random_segments(plant: DualArmPlant, periods: int) -> np.ndarray:
    """Two segments a period (cut 0.83 ms in) with random torques about gravity."""
    plant.reset()
    rng = np.random.default_rng(3)
    rows = []
    for k in range(periods):
        torque = plant.gravity_torque_nm(plant.q_rad) + rng.normal(0.0, 3.0, N_JOINTS)
        plant.advance_to((k + 0.83) * 1e-3, torque)
        plant.advance_to((k + 1) * 1e-3, 0.5 * torque)
        rows.append(np.concatenate([plant.q_rad, plant.qd_rad_s]))
    return np.array(rows)


def test_free_steps_match_pybullets_own_step(monkeypatch: pytest.MonkeyPatch) -> None:
    """Away from the limits Heun needs nothing of PyBullet's step: the plant's own update
    and PyBullet's step give the same states to rounding (0.5 s, ~2.4 rad of motion)."""
    with DualArmPlant(PlantConfig(payload_kg=(4.0, 4.0))) as plant:
        free = _random_segments(plant, 500)
        assert plant._free_from_here  # the run stayed away from the limits
        monkeypatch.setattr(plant, "_free_at", lambda q, qd: False)
        stepped = _random_segments(plant, 500)
    assert np.abs(free - stepped).max() < 1e-12
    assert np.abs(free[-1, :N_JOINTS] - NEUTRAL).max() > 0.1  # it did move


def test_pybullet_follows_the_free_steps(plant: DualArmPlant) -> None:
    """A fixed PyBullet step after free segments starts from where they ended."""
    plant.reset()
    torque = plant.gravity_torque_nm(plant.q_rad) + 1.0
    for k in range(1, 51):
        plant.advance_to(k * 1e-3, torque)
    start_q, start_qd = plant.q_rad.copy(), plant.qd_rad_s.copy()
    state = plant.step(torque)
    assert np.abs(state.q_rad - start_q).max() < 1e-3  # one 0.25 ms step on, not a reset
    assert np.abs(state.q_rad - (start_q + plant.config.substep_s * state.qd_rad_s)).max() < 1e-12
    assert np.abs(start_qd).max() > 0.01


def test_a_rewound_plant_steps_pybullet_from_the_snapshot(plant: DualArmPlant) -> None:
    """After a rewind PyBullet's joints are set back before it steps, even when a PyBullet
    step came after the snapshot (speculation rewinds in the host loop)."""
    def segments_then_step(detour: bool) -> np.ndarray:
        plant.reset()
        torque = plant.gravity_torque_nm(plant.q_rad) + 2.0
        for k in range(1, 21):
            plant.advance_to(k * 1e-3, torque)
        if detour:
            snapshot = plant.snapshot()
            plant.advance_to(plant.time_s + 1e-3, -torque)
            plant.step(-torque)  # PyBullet's own step, last: its joints are where it ended
            plant.rewind(snapshot)
        return plant.step(torque).q_rad.copy()

    assert np.array_equal(segments_then_step(True), segments_then_step(False))
