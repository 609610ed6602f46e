"""The generated URDF: structure from paper.parameters, kinematics as host.kinematics."""

from __future__ import annotations

import math
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pybullet as p
import pytest

from dualarm_hil.host import kinematics
from dualarm_hil.host.urdf import (
    EMPTY_PAYLOAD_KG,
    UrdfError,
    joint_name,
    link_name,
    payload_link_name,
    urdf_text,
)
from dualarm_hil.paper.parameters import (
    ARM_GEOMETRY,
    JOINTS_PER_ARM,
    N_JOINTS,
    TABLE_1_ARM,
    TOOL_OFFSET_M,
    joint_limits_rad,
)

ARMS = pytest.mark.parametrize("arm", [0, 1], ids=["left", "right"])


def _joint(root: ET.Element, name: str) -> ET.Element:
    (element,) = [j for j in root.iter("joint") if j.get("name") == name]
    return element


def _inertial(root: ET.Element, name: str) -> tuple[float, list[float]]:
    (element,) = [link for link in root.iter("link") if link.get("name") == name]
    mass = float(element.findall("inertial/mass")[0].attrib["value"])
    tensor = element.findall("inertial/inertia")[0].attrib
    return mass, [float(tensor[axis]) for axis in ("ixx", "iyy", "izz")]


def test_joints_axes_and_limits_come_from_parameters() -> None:
    root = ET.fromstring(urdf_text())
    revolute = [j for j in root.iter("joint") if j.get("type") == "revolute"]
    assert [j.get("name") for j in revolute] == [joint_name(i) for i in range(N_JOINTS)]
    expected_axes = ["0.0 0.0 1.0", "0.0 1.0 0.0", "0.0 1.0 0.0", "1.0 0.0 0.0"]
    for index, joint in enumerate(revolute):
        assert joint.find("axis").get("xyz") == expected_axes[index % 4]  # type: ignore[union-attr]
        limit = joint.find("limit")
        assert limit is not None
        assert (float(limit.get("lower")), float(limit.get("upper"))) == joint_limits_rad(index)  # type: ignore[arg-type]


@ARMS
def test_payload_link_is_fixed_at_the_flange_tip(arm: int) -> None:
    root = ET.fromstring(urdf_text(payload_kg=(4.0, 6.0)))
    joint = _joint(root, f"{payload_link_name(arm)}_joint")
    assert joint.get("type") == "fixed"
    assert joint.find("parent").get("link") == link_name(arm, 4)  # type: ignore[union-attr]
    origin = joint.find("origin").get("xyz")  # type: ignore[union-attr]
    assert [float(v) for v in origin.split()] == [TABLE_1_ARM[3].length_m, 0.0, 0.0]  # type: ignore[union-attr]
    mass, _ = _inertial(root, payload_link_name(arm))
    assert mass == (4.0, 6.0)[arm]
    link = next(e for e in root.iter("link") if e.get("name") == payload_link_name(arm))
    com = link.find("inertial/origin").get("xyz")  # type: ignore[union-attr]
    assert tuple(float(v) for v in com.split()) == TOOL_OFFSET_M  # type: ignore[union-attr]
    empty_mass, _ = _inertial(ET.fromstring(urdf_text()), payload_link_name(arm))
    assert empty_mass == EMPTY_PAYLOAD_KG


@pytest.mark.parametrize("number", [1, 2, 3, 4], ids=["link1", "link2", "link3", "link4"])
def test_link_inertia_scales_with_uncertainty(number: int) -> None:
    row = TABLE_1_ARM[number - 1]
    nominal_mass, nominal = _inertial(ET.fromstring(urdf_text()), link_name(0, number))
    mass, scaled = _inertial(ET.fromstring(urdf_text(1.06)), link_name(1, number))
    assert nominal_mass == row.mass_kg
    assert mass == pytest.approx(1.06 * row.mass_kg, rel=1e-12)
    assert scaled == pytest.approx([1.06 * i for i in nominal], rel=1e-12)
    across = sorted(nominal)[-1]
    assert across == row.inertia_kgm2  # Table 1 across the link (all axes for link 4)
    along = row.inertia_kgm2 if number == 4 else 0.5 * row.mass_kg * ARM_GEOMETRY.link_radius_m**2
    long_axis = {1: 2, 2: 0, 3: 0, 4: 0}[number]
    assert nominal[long_axis] == pytest.approx(along, rel=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"uncertainty_factor": 0.0}, "uncertainty_factor"),
        ({"uncertainty_factor": -1.0}, "uncertainty_factor"),
        ({"uncertainty_factor": math.nan}, "uncertainty_factor"),
        ({"payload_kg": (-1.0, 0.0)}, "payload_kg[0]"),
        ({"payload_kg": (0.0, math.inf)}, "payload_kg[1]"),
    ],
    ids=["zero-factor", "negative-factor", "nan-factor", "negative-payload", "inf-payload"],
)
def test_bad_arguments_name_the_field(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(UrdfError, match=field.replace("[", r"\[")):
        urdf_text(**kwargs)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def loaded_robot() -> Iterator[tuple[int, int, dict[str, int]]]:
    client = p.connect(p.DIRECT)
    with tempfile.TemporaryDirectory() as directory:
        path = Path(directory) / "robot.urdf"
        path.write_text(urdf_text(1.06))
        body = p.loadURDF(
            str(path), useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=client
        )
    by_name = {}
    for index in range(p.getNumJoints(body, physicsClientId=client)):
        info = p.getJointInfo(body, index, physicsClientId=client)
        by_name[info[1].decode()] = index
        by_name[info[12].decode()] = index
    yield client, body, by_name
    p.disconnect(physicsClientId=client)


def _set_pose(client: int, body: int, by_name: dict[str, int], q_rad: np.ndarray) -> None:
    for j, q in enumerate(q_rad):
        p.resetJointState(body, by_name[joint_name(j)], float(q), 0.0, physicsClientId=client)


def _random_pose(rng: np.random.Generator) -> np.ndarray:
    limits = np.array([joint_limits_rad(j) for j in range(N_JOINTS)])
    return rng.uniform(limits[:, 0], limits[:, 1])


@ARMS
def test_end_effector_matches_kinematics(
    loaded_robot: tuple[int, int, dict[str, int]], arm: int
) -> None:
    client, body, by_name = loaded_robot
    rng = np.random.default_rng(20 + arm)
    for _ in range(25):
        q = _random_pose(rng)
        _set_pose(client, body, by_name, q)
        state = p.getLinkState(
            body, by_name[payload_link_name(arm)], computeForwardKinematics=True,
            physicsClientId=client,
        )
        q_arm = q[arm * JOINTS_PER_ARM : (arm + 1) * JOINTS_PER_ARM]
        expected = kinematics.end_effector_position_m(q_arm, arm)
        assert np.abs(np.array(state[4]) - expected).max() < 1e-6


@ARMS
def test_link_centres_of_mass_match_kinematics(
    loaded_robot: tuple[int, int, dict[str, int]], arm: int
) -> None:
    client, body, by_name = loaded_robot
    rng = np.random.default_rng(40 + arm)
    for _ in range(10):
        q = _random_pose(rng)
        _set_pose(client, body, by_name, q)
        q_arm = q[arm * JOINTS_PER_ARM : (arm + 1) * JOINTS_PER_ARM]
        expected = kinematics.link_com_positions_m(q_arm, arm)
        for number, com in enumerate(expected, start=1):
            state = p.getLinkState(
                body, by_name[link_name(arm, number)], computeForwardKinematics=True,
                physicsClientId=client,
            )
            assert np.abs(np.array(state[0]) - com).max() < 1e-6


def test_pybullet_keeps_the_urdf_inertias(loaded_robot: tuple[int, int, dict[str, int]]) -> None:
    client, body, by_name = loaded_robot
    root = ET.fromstring(urdf_text(1.06))
    for number in range(1, 5):
        mass, inertia = _inertial(root, link_name(0, number))
        info = p.getDynamicsInfo(body, by_name[link_name(0, number)], physicsClientId=client)
        assert info[0] == pytest.approx(mass, rel=1e-12)
        assert list(info[2]) == pytest.approx(inertia, rel=1e-12)
