"""The target's RNE against PyBullet's calculateInverseDynamics (PyBullet in the test only)."""

from __future__ import annotations

import numpy as np
import pytest

from dualarm_hil.dsp_target.rne import ROTOR_KGM2, ArmDynamics
from dualarm_hil.host.plant import RobotModel


@pytest.fixture(scope="module")
def nominal_model():
    model = RobotModel(uncertainty_factor=1.0)  # the nominal plant, no payload
    yield model
    model.close()


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_rne_equals_pybullet_inverse_dynamics(nominal_model: RobotModel, seed: int) -> None:
    rng = np.random.default_rng(seed)
    q, qd, qdd = rng.uniform(-1.2, 1.2, 8), rng.uniform(-3, 3, 8), rng.uniform(-20, 20, 8)
    expected = nominal_model.inverse_dynamics_nm(q, qd, qdd)
    got = ArmDynamics().inverse_dynamics_nm(q, qd, qdd, rotors=False)
    assert got.dtype == np.float32
    np.testing.assert_allclose(got, expected, rtol=2e-5, atol=2e-4)


def test_rne_gravity_and_mass_matrix_columns(nominal_model: RobotModel) -> None:
    """τ(q, 0, 0) is gravity; τ(q, 0, e_j) − gravity is column j of M (with rotors: + N²Jm)."""
    q = np.array([0.3, 0.35, 1.05, 0.2, -0.4, 0.1, 0.8, -1.0])
    zero = np.zeros(8)
    dynamics = ArmDynamics()
    gravity = dynamics.inverse_dynamics_nm(q, zero, zero).copy()
    np.testing.assert_allclose(gravity, nominal_model.gravity_torque_nm(q), rtol=1e-5, atol=1e-4)
    mass = nominal_model.mass_matrix(q)
    for j in range(8):
        unit = np.eye(8)[j]
        column = dynamics.inverse_dynamics_nm(q, zero, unit) - gravity
        expected = mass[:, j] + ROTOR_KGM2 * unit
        np.testing.assert_allclose(column, expected, rtol=1e-4, atol=1e-4, err_msg=f"column {j}")


def test_rne_does_not_see_the_payload_or_the_uncertainty() -> None:
    """The nominal model: the plant with +6 % and 4 kg differs from it."""
    q, zero = np.array([0.0, 0.35, 1.05, 0.0] * 2), np.zeros(8)
    with RobotModel(uncertainty_factor=1.06, payload_kg=(4.0, 4.0)) as loaded:
        true_gravity = loaded.gravity_torque_nm(q)
    model_gravity = ArmDynamics().inverse_dynamics_nm(q, zero, zero).copy()
    assert abs(true_gravity[1]) > 1.2 * abs(model_gravity[1]) > 0
