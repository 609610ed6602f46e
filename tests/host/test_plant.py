"""The PyBullet plant: reflected rotor inertia, payload, uncertainty, friction, determinism."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pybullet as p
import pytest

from dualarm_hil.host import kinematics
from dualarm_hil.host.plant import DualArmPlant, JointState, PlantConfig, PlantError, RobotModel
from dualarm_hil.paper.parameters import (
    GRAVITY_M_S2,
    JOINTS_PER_ARM,
    N_JOINTS,
    PAYLOADS_KG,
    TOOL_OFFSET_M,
    joint_limits_rad,
    neutral_pose_rad,
    reflected_rotor_inertia_kgm2,
)

JOINT_IDS = [f"j{j + 1}" for j in range(N_JOINTS)]
NEUTRAL = np.array(neutral_pose_rad())
#: Elbow folded to q3 = 2.2 rad: there the J2–J3 inertia coupling M23 is ~0, so a
#: torque on one joint alone accelerates it by τ / (M_jj + N²·Jm) (< 0.2 % off).
FOLDED = np.array((0.0, 0.35, 2.2, 0.0) * 2)
TORQUE_STEP_NM = 2.0


@pytest.fixture(scope="module")
def weightless_plant() -> Iterator[DualArmPlant]:
    with DualArmPlant(PlantConfig(gravity=False)) as plant:
        yield plant


@pytest.fixture(scope="module")
def plant() -> Iterator[DualArmPlant]:
    with DualArmPlant() as plant:
        yield plant


def _unit_torque(joint: int) -> np.ndarray:
    torque = np.zeros(N_JOINTS)
    torque[joint] = TORQUE_STEP_NM
    return torque


@pytest.mark.parametrize("joint", range(N_JOINTS), ids=JOINT_IDS)
def test_torque_step_sees_the_reflected_rotor_inertia(
    weightless_plant: DualArmPlant, joint: int
) -> None:
    weightless_plant.reset(q0_rad=FOLDED)
    mass_jj = weightless_plant.mass_matrix(FOLDED)[joint, joint]
    state = weightless_plant.step(_unit_torque(joint))
    expected = TORQUE_STEP_NM / (mass_jj + reflected_rotor_inertia_kgm2(joint))
    assert state.qdd_rad_s2[joint] == pytest.approx(expected, rel=0.02)
    # Without the rotor term the joint would be at least 9 % faster: the 2 % bound bites.
    assert TORQUE_STEP_NM / mass_jj > 1.09 * expected


@pytest.mark.parametrize("joint", range(N_JOINTS), ids=JOINT_IDS)
def test_torque_step_at_neutral_pose_is_exact_with_coupling(
    weightless_plant: DualArmPlant, joint: int
) -> None:
    """q̈ = (M + D_r)⁻¹ τ on all 8 joints, M from PyBullet, to rounding."""
    weightless_plant.reset(q0_rad=NEUTRAL)
    inertia = weightless_plant.mass_matrix(NEUTRAL) + np.diag(
        weightless_plant.reflected_inertia_kgm2
    )
    state = weightless_plant.step(_unit_torque(joint))
    expected = np.linalg.solve(inertia, _unit_torque(joint))
    assert np.abs(state.qdd_rad_s2 - expected).max() < 1e-9 * np.abs(expected).max()


def test_gravity_torque_holds_the_arms_still(plant: DualArmPlant) -> None:
    start = plant.reset(q0_rad=NEUTRAL)
    holding_nm = plant.gravity_torque_nm(NEUTRAL)
    assert holding_nm[1] < 0  # q2 > 0 turns the arm down, so holding it needs τ2 < 0
    for _ in range(200):
        state = plant.step(holding_nm)
    assert np.abs(state.q_rad - start.q_rad).max() < 1e-9
    assert state.t_s == pytest.approx(200 * plant.config.substep_s, rel=1e-12)


def test_joint_limit_stops_a_falling_arm(plant: DualArmPlant) -> None:
    plant.reset(q0_rad=NEUTRAL)
    upper_q2_rad = joint_limits_rad(1)[1]
    peak_q2_rad = 0.0
    for _ in range(2000):  # 0.5 s of free fall, unpowered
        peak_q2_rad = max(peak_q2_rad, plant.step(np.zeros(N_JOINTS)).q_rad[1])
    assert upper_q2_rad - 0.05 < peak_q2_rad < upper_q2_rad + 0.02


def _tool_point_m(q_arm: np.ndarray, arm: int) -> np.ndarray:
    """World position of the grasped mass: TOOL_OFFSET_M in the end-effector frame."""
    return (kinematics.link_frames(q_arm, arm)[-1] @ np.array([*TOOL_OFFSET_M, 1.0]))[:3]


def _payload_gravity_nm(q_rad: np.ndarray, arm: int, mass_kg: float) -> np.ndarray:
    """τ_j = a_j · ((p_tool − o_j) × m g ẑ), 4 joints: minus the weight's moment about each
    axis, i.e. the torque that holds the point mass still."""
    q_arm = q_rad[arm * JOINTS_PER_ARM : (arm + 1) * JOINTS_PER_ARM]
    frames = kinematics.link_frames(q_arm, arm)
    tool = _tool_point_m(q_arm, arm)
    weight = np.array([0.0, 0.0, mass_kg * GRAVITY_M_S2])
    axes = {"x": 0, "y": 1, "z": 2}
    return np.array([
        frames[j][:3, axes[kinematics.JOINT_AXES[j]]] @ np.cross(tool - frames[j][:3, 3], weight)
        for j in range(JOINTS_PER_ARM)
    ])


@pytest.mark.parametrize("arm", [0, 1], ids=["left", "right"])
@pytest.mark.parametrize("mass_kg", PAYLOADS_KG, ids=[f"{m:g}kg" for m in PAYLOADS_KG])
def test_payload_at_the_tool_offset_changes_every_pitch_and_the_wrist_gravity_torque(
    plant: DualArmPlant, arm: int, mass_kg: float
) -> None:
    q = NEUTRAL + np.array([0.4, -0.1, -0.6, 1.0, -0.5, 0.15, -0.6, 0.8])  # forearms level-ish
    unloaded_nm = plant.gravity_torque_nm(q)
    plant.attach_payload(arm, mass_kg)
    try:
        assert plant.payload_kg[arm] == mass_kg
        change_nm = plant.gravity_torque_nm(q) - unloaded_nm
    finally:
        plant.release_payload(arm)
    joints = slice(arm * JOINTS_PER_ARM, (arm + 1) * JOINTS_PER_ARM)
    expected_nm = _payload_gravity_nm(q, arm, mass_kg)
    np.testing.assert_allclose(change_nm[joints], expected_nm, rtol=1e-6, atol=1e-9)
    assert abs(change_nm[joints][3]) > 0.1 * mass_kg  # the wrist (J4/J8) feels it
    other_arm = slice((1 - arm) * JOINTS_PER_ARM, (2 - arm) * JOINTS_PER_ARM)
    assert np.abs(change_nm[other_arm]).max() < 1e-9
    assert plant.payload_kg == (0.0, 0.0)
    assert np.array_equal(plant.gravity_torque_nm(q), unloaded_nm)


def test_payload_change_keeps_the_joint_state(plant: DualArmPlant) -> None:
    plant.reset(q0_rad=NEUTRAL)
    torque = plant.gravity_torque_nm(NEUTRAL) + 1.0
    for _ in range(40):
        before = plant.step(torque)
    plant.attach_payload(0, 4.0)
    try:
        assert plant.state is before
        after = plant.step(torque)
        assert after.t_s == pytest.approx(before.t_s + plant.config.substep_s, rel=1e-12)
        assert np.abs(after.q_rad - before.q_rad).max() < 1e-3
        # the heavier left arm now sags (q2 accelerates down), the right arm does not care
        assert after.qdd_rad_s2[1] > before.qdd_rad_s2[1] + 1.0
        assert after.qdd_rad_s2[5] == pytest.approx(before.qdd_rad_s2[5], rel=1e-2)
    finally:
        plant.release_payload(0)


def test_uncertainty_scales_the_mass_matrix_and_keeps_the_nominal_model() -> None:
    rng = np.random.default_rng(3)
    with RobotModel(1.0) as nominal, DualArmPlant(PlantConfig(uncertainty_factor=1.06)) as plant:
        for _ in range(5):
            q = NEUTRAL + rng.uniform(-0.3, 0.3, N_JOINTS)
            np.testing.assert_allclose(
                plant.mass_matrix(q), 1.06 * nominal.mass_matrix(q), rtol=1e-5, atol=1e-9
            )
            np.testing.assert_allclose(  # atol: the unscaled 1e-6 kg "empty" payload
                plant.gravity_torque_nm(q), 1.06 * nominal.gravity_torque_nm(q), rtol=1e-5,
                atol=1e-7,
            )
        expected_rotor = [reflected_rotor_inertia_kgm2(j) for j in range(N_JOINTS)]
        assert plant.reflected_inertia_kgm2.tolist() == expected_rotor  # rotors stay nominal
        assert nominal.uncertainty_factor == 1.0


def _spin(plant: DualArmPlant, joint: int, speed_rad_s: float) -> JointState:
    """Reset at the neutral pose and give ``joint`` a speed with one torque pulse."""
    plant.reset(q0_rad=NEUTRAL)
    inertia = plant.mass_matrix(NEUTRAL)[joint, joint] + plant.reflected_inertia_kgm2[joint]
    pulse = np.zeros(N_JOINTS)
    pulse[joint] = speed_rad_s * inertia / plant.config.substep_s
    return plant.step(pulse)


@pytest.mark.parametrize("joint", [3, 7], ids=["j4", "j8"])
def test_friction_is_off_by_default(weightless_plant: DualArmPlant, joint: int) -> None:
    start = _spin(weightless_plant, joint, 2.0)
    for _ in range(400):
        state = weightless_plant.step(np.zeros(N_JOINTS))
    assert state.qd_rad_s[joint] == pytest.approx(start.qd_rad_s[joint], rel=1e-9)
    assert state.qd_rad_s[joint] == pytest.approx(2.0, rel=1e-3)


def test_kinetic_energy_is_conserved_without_friction(weightless_plant: DualArmPlant) -> None:
    weightless_plant.reset(q0_rad=NEUTRAL)
    for _ in range(4):  # push every joint
        weightless_plant.step(np.array([1.0, 1.0, 0.5, 0.02, -1.0, -1.0, -0.5, -0.02]))

    def energy_j(state: JointState) -> float:
        inertia = weightless_plant.mass_matrix(state.q_rad) + np.diag(
            weightless_plant.reflected_inertia_kgm2
        )
        return float(0.5 * state.qd_rad_s @ inertia @ state.qd_rad_s)

    start_j = energy_j(weightless_plant.state)
    for _ in range(800):
        state = weightless_plant.step(np.zeros(N_JOINTS))
    assert energy_j(state) == pytest.approx(start_j, rel=1e-3)


def test_viscous_friction_decays_exponentially() -> None:
    damping = 0.02  # N·m·s/rad on j4
    config = PlantConfig(
        gravity=False, viscous_friction_nm_s_per_rad=(0.0, 0.0, 0.0, damping, 0.0, 0.0, 0.0, 0.0)
    )
    with DualArmPlant(config) as plant:
        start = _spin(plant, 3, 2.0)
        inertia = plant.mass_matrix(NEUTRAL)[3, 3] + plant.reflected_inertia_kgm2[3]
        for _ in range(800):
            state = plant.step(np.zeros(N_JOINTS))
    elapsed_s = state.t_s - start.t_s
    expected = start.qd_rad_s[3] * np.exp(-damping * elapsed_s / inertia)
    assert state.qd_rad_s[3] == pytest.approx(expected, rel=2e-3)
    assert state.qd_rad_s[3] < 0.8 * start.qd_rad_s[3]  # e^(-b·t/J) = 0.76 here


def test_coulomb_friction_decelerates_at_f_over_inertia_and_stops() -> None:
    friction_nm = 0.05
    coulomb_nm = (0.0, 0.0, 0.0, friction_nm, 0.0, 0.0, 0.0, 0.0)
    config = PlantConfig(gravity=False, coulomb_friction_nm=coulomb_nm)
    with DualArmPlant(config) as plant:
        start = _spin(plant, 3, 1.0)
        inertia = plant.mass_matrix(NEUTRAL)[3, 3] + plant.reflected_inertia_kgm2[3]
        for _ in range(400):
            state = plant.step(np.zeros(N_JOINTS))
        deceleration = (start.qd_rad_s[3] - state.qd_rad_s[3]) / (state.t_s - start.t_s)
        assert deceleration == pytest.approx(friction_nm / inertia, rel=1e-3)
        for _ in range(8000):
            state = plant.step(np.zeros(N_JOINTS))
    assert abs(state.qd_rad_s[3]) < plant.config.coulomb_velocity_rad_s
    assert state.qd_rad_s[3] > -1e-12  # slowed down to rest, did not reverse


def _trajectory(plant: DualArmPlant, seed: int) -> np.ndarray:
    plant.reset(seed=seed)
    rng = np.random.default_rng(seed)
    rows = []
    for n in range(300):
        if n == 150:
            plant.attach_payload(1, 6.0)
        torque = plant.gravity_torque_nm(plant.state.q_rad) + rng.normal(0.0, 2.0, N_JOINTS)
        state = plant.step(torque)
        rows.append(np.concatenate([[state.t_s], state.q_rad, state.qd_rad_s, state.qdd_rad_s2]))
    return np.array(rows)


def test_same_seed_gives_bit_identical_trajectories(plant: DualArmPlant) -> None:
    with DualArmPlant() as other:
        first = _trajectory(plant, seed=11)
        second = _trajectory(other, seed=11)
        again = _trajectory(plant, seed=11)  # reset restores the world exactly
    assert np.array_equal(first, second)
    assert np.array_equal(first, again)
    assert np.abs(first[-1, 1:9] - first[0, 1:9]).max() > 1e-3  # it did move


class _DetectingModel(RobotModel):
    touches_world = True  # collision detection kept, as in a world with things to touch


class _DetectingPlant(DualArmPlant):
    def _make_model(self) -> RobotModel:
        return _DetectingModel(self.config.uncertainty_factor, self.config.payload_kg,
                               self.config.gravity, self.config.gui)


def _touches(model: RobotModel, joint: int) -> bool:
    """Does a sphere put at ``joint``'s link touch the robot?"""
    client = model.client_id
    link_m = p.getLinkState(model.body_id, model.joint_indices[joint], physicsClientId=client)[0]
    shape = p.createCollisionShape(p.GEOM_SPHERE, radius=0.05, physicsClientId=client)
    sphere = p.createMultiBody(0.0, shape, basePosition=link_m, physicsClientId=client)
    try:
        p.performCollisionDetection(physicsClientId=client)
        return bool(p.getContactPoints(sphere, model.body_id, physicsClientId=client))
    finally:
        p.removeBody(sphere, physicsClientId=client)


def test_the_robot_alone_skips_collision_detection_bit_identically(plant: DualArmPlant) -> None:
    """With nothing to touch, the robot's links are left out of collision detection; its
    steps, a payload change and a joint limit's stop included, are bit-identical to those of
    a world that detects collisions."""
    with _DetectingPlant() as detecting:
        assert np.array_equal(_trajectory(plant, seed=5), _trajectory(detecting, seed=5))
        for world in (plant, detecting):
            world.reset(q0_rad=NEUTRAL)
        falls = [np.array([w.step(np.zeros(N_JOINTS)).q_rad for _ in range(2000)])
                 for w in (plant, detecting)]  # into the q2 limit, as the test above
        assert np.array_equal(*falls) and falls[0][:, 1].max() > joint_limits_rad(1)[1] - 0.05
        assert _touches(detecting.model, 2) and not _touches(plant.model, 2)


def test_plants_in_one_process_are_independent() -> None:
    with DualArmPlant() as falling, DualArmPlant(PlantConfig(gravity=False)) as floating:
        assert falling.model.client_id != floating.model.client_id
        for _ in range(100):
            falling.step(np.zeros(N_JOINTS))
            floating.step(np.zeros(N_JOINTS))
        assert falling.state.q_rad[1] > NEUTRAL[1] + 1e-3
        assert np.array_equal(floating.state.q_rad, NEUTRAL)


def test_pybullet_steps_the_substep_without_joint_damping(plant: DualArmPlant) -> None:
    """(The default velocity motors being off shows in the free-fall test.)"""
    client, body = plant.model.client_id, plant.model.body_id
    assert p.getPhysicsEngineParameters(physicsClientId=client)["fixedTimeStep"] == (
        plant.config.substep_s
    )
    for joint in plant.model.joint_indices:
        assert p.getJointInfo(body, joint, physicsClientId=client)[6] == 0.0  # joint damping


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"substeps": 3}, "substeps"),
        ({"period_s": 0.0}, "period_s"),
        ({"uncertainty_factor": 0.0}, "uncertainty_factor"),
        ({"payload_kg": (-4.0, 0.0)}, "payload of arm 0"),
        ({"viscous_friction_nm_s_per_rad": (0.1,) * 7}, "viscous_friction_nm_s_per_rad"),
        ({"coulomb_friction_nm": (-0.1,) + (0.0,) * 7}, r"coulomb_friction_nm\[0\]"),
        ({"coulomb_velocity_rad_s": 0.0}, "coulomb_velocity_rad_s"),
    ],
    ids=["substeps", "period", "uncertainty", "payload", "viscous-length", "coulomb-sign",
         "coulomb-velocity"],
)
def test_bad_config_names_the_field(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(PlantError, match=field):
        PlantConfig(**kwargs)  # type: ignore[arg-type]


def test_bad_inputs_are_refused(plant: DualArmPlant) -> None:
    with pytest.raises(PlantError, match="torque_nm"):
        plant.step(np.zeros(7))
    with pytest.raises(PlantError, match="torque_nm"):
        plant.step([np.nan] + [0.0] * 7)
    with pytest.raises(PlantError, match=r"q0_rad\[2\]"):
        plant.reset(q0_rad=[0.0, 0.0, 3.0, 0.0] * 2)
    with pytest.raises(PlantError, match="arm"):
        plant.attach_payload(2, 4.0)
    with pytest.raises(PlantError, match="payload of arm 1"):
        plant.attach_payload(1, -4.0)


def test_payload_adds_m_d_squared_to_the_wrist_inertia(plant: DualArmPlant) -> None:
    """ΔM₄₄ = m·d² with d the tool offset's distance from the J4 roll axis (eq. (7)'s D)."""
    q = NEUTRAL + np.array([0.2, 0.1, -0.3, 0.9, 0.0, 0.0, 0.0, 0.0])
    unloaded = plant.mass_matrix(q)
    plant.attach_payload(0, 4.0)
    try:
        change = plant.mass_matrix(q) - unloaded
    finally:
        plant.release_payload(0)
    distance_m = float(np.hypot(TOOL_OFFSET_M[1], TOOL_OFFSET_M[2]))
    assert change[3, 3] == pytest.approx(4.0 * distance_m**2, rel=1e-6)
    assert abs(change[2, 3]) > 1e-3  # the elbow–wrist coupling sees it too
