"""``dualarm-hil urdf`` and ``dualarm-hil plant-info``, run as the installed command."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import pybullet as p
import pytest

from dualarm_hil.paper.parameters import N_JOINTS, RESOLVER_COUNTS_PER_REV, reduction

COMMAND = str(Path(sys.executable).parent / "dualarm-hil")


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([COMMAND, *args], capture_output=True, text=True, timeout=120)


def test_urdf_parses_and_loads_in_pybullet() -> None:
    result = _run("urdf", "--uncertainty", "1.06", "--payload-kg", "4,6")
    assert result.returncode == 0, result.stderr
    root = ET.fromstring(result.stdout)
    masses = {
        link.get("name"): float(link.findall("inertial/mass")[0].attrib["value"])
        for link in root.iter("link")
    }
    assert masses["left_payload"] == 4.0 and masses["right_payload"] == 6.0
    assert masses["left_link1"] == pytest.approx(1.06 * 15.0067, rel=1e-12)
    client = p.connect(p.DIRECT)
    try:
        with tempfile.TemporaryDirectory() as directory:
            path = Path(directory) / "robot.urdf"
            path.write_text(result.stdout)
            body = p.loadURDF(str(path), useFixedBase=True, physicsClientId=client)
        movable = [
            p.getJointInfo(body, i, physicsClientId=client)[1].decode()
            for i in range(p.getNumJoints(body, physicsClientId=client))
            if p.getJointInfo(body, i, physicsClientId=client)[2] == p.JOINT_REVOLUTE
        ]
    finally:
        p.disconnect(physicsClientId=client)
    assert movable == [f"j{j + 1}" for j in range(N_JOINTS)]


def test_plant_info_json_has_eight_joints_and_exact_resolver_steps() -> None:
    result = _run("plant-info", "--json", "--payload-kg", "4")
    assert result.returncode == 0, result.stderr
    info = json.loads(result.stdout)
    joints = info["joints"]
    assert [j["name"] for j in joints] == [f"j{j + 1}" for j in range(N_JOINTS)]
    assert info["payload_kg"] == [4.0, 4.0]
    assert info["uncertainty_factor"] == pytest.approx(1.06)
    for index, joint in enumerate(joints):
        assert joint["resolver_resolution_rad"] == 2 * math.pi / (
            RESOLVER_COUNTS_PER_REV * reduction(index)
        )
        diagonal = joint["mass_matrix_diagonal_kgm2"]
        assert diagonal["with_rotor_nominal"] == pytest.approx(
            diagonal["links_nominal"] + joint["reflected_inertia_kgm2"], rel=1e-12
        )
        assert diagonal["links_applied"] > diagonal["links_nominal"] > 0
        assert joint["link_inertia_applied"]["mass_kg"] == pytest.approx(
            1.06 * joint["link_nominal"]["mass_kg"], rel=1e-12
        )
    assert joints[0]["reflected_inertia_kgm2"] == pytest.approx(100**2 * 5.0031e-5, rel=1e-12)


def test_plant_info_table_lists_every_joint() -> None:
    result = _run("plant-info")
    assert result.returncode == 0, result.stderr
    rows = [line.split()[0] for line in result.stdout.splitlines()[2:]]
    assert rows == [f"j{j + 1}" for j in range(N_JOINTS)]


@pytest.mark.parametrize(
    ("args", "option"),
    [
        (("plant-info", "--json", "--payload-kg", "-4"), "--payload-kg"),
        (("urdf", "--payload-kg", "four"), "--payload-kg"),
        (("urdf", "--uncertainty", "0"), "--uncertainty"),
        (("plant-info", "--uncertainty", "abc"), "--uncertainty"),
    ],
    ids=["negative-payload", "non-numeric-payload", "zero-uncertainty", "non-numeric-uncertainty"],
)
def test_bad_values_give_one_line_and_exit_2(args: tuple[str, ...], option: str) -> None:
    result = _run(*args)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith("dualarm-hil: error:") and option in lines[0]
    assert result.stdout == ""
