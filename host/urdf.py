"""The dual-arm robot's URDF, generated from :mod:`paper.parameters`.

Layout (:data:`paper.parameters.ARM_GEOMETRY`, the same as :mod:`host.kinematics`):
a fixed ``torso`` base link at the world origin, two 4-joint arms on it.

| joint   | arm       | parent → child            | origin in parent     | axis |
|---------|-----------|---------------------------|----------------------|------|
| j1 / j5 | left/right| torso → link1             | arm base (0, ±y, z)  | z    |
| j2 / j6 |           | link1 → link2             | (0, 0, l1)           | y    |
| j3 / j7 |           | link2 → link3             | (l2, 0, 0)           | y    |
| j4 / j8 |           | link3 → link4             | (l3, 0, 0)           | x    |
| fixed   |           | link4 → payload           | (l4, 0, 0)           | —    |

The payload link's frame is the tool frame at the flange tip (the end effector of
:mod:`host.kinematics`); its point mass sits at :data:`TOOL_OFFSET_M` in that frame,
off the J4 roll axis, so the wrist (J4/J8) and the coupling terms of eq. (7) see it.

Each link's centre of mass is at its middle. Table 1's inertia is about the centre
of mass across the link's long axis; about the long axis a thin cylinder of
``link_radius_m`` (½·m·r²); link 4 (the 7 mm flange) takes Table 1's inertia on
every axis. The ``payload`` link is a point mass at the tool offset whose mass the
plant changes at run time (:data:`EMPTY_PAYLOAD_KG` stands for "no payload").

``uncertainty_factor`` scales every link mass and inertia: the plant's "true"
parameters against the nominal ones (1.06 = the paper's +6 %). Rotor inertias are
not in the URDF (the plant adds N²·Jm itself) and stay nominal: they are motor
datasheet values (Table 2), not the link-inertia uncertainty the paper studies.
PyBullet must load this with ``URDF_USE_INERTIA_FROM_FILE``, or it recomputes the
inertias from the collision shapes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from dualarm_hil.host.payload import PayloadError, check_mass_kg
from dualarm_hil.paper.parameters import (
    ARM_GEOMETRY,
    JOINTS_PER_ARM,
    TABLE_1_ARM,
    TOOL_OFFSET_M,
    LinkParameters,
    joint_limits_rad,
)

#: Mass of the payload link with no payload, kg: non-zero so that PyBullet keeps the
#: link's dynamics well defined; 1e-6 kg at 0.8 m changes M by < 1e-6 kg·m².
EMPTY_PAYLOAD_KG = 1e-6
#: Inertia of the payload point mass about its own centre, kg·m² (tiny, not zero,
#: for the same reason).
PAYLOAD_POINT_INERTIA_KGM2 = 1e-12

ARM_NAMES = ("left", "right")
JOINT_AXES_XYZ = ((0, 0, 1), (0, 1, 0), (0, 1, 0), (1, 0, 0))
#: Effort and velocity attributes of the URDF limit tags. PyBullet does not clamp
#: TORQUE_CONTROL torques by them; the drives apply the real current limits.
URDF_EFFORT_NM = 1000.0
URDF_VELOCITY_RAD_S = 50.0


class RobotModelError(ValueError):
    """Base of the robot model's errors (URDF generator and plant)."""


class UrdfError(RobotModelError):
    """Bad argument to the URDF generator."""


def joint_name(joint_index: int) -> str:
    """Name of joint ``joint_index`` (0-based): ``j1`` .. ``j8``."""
    return f"j{joint_index + 1}"


def payload_link_name(arm: int) -> str:
    """Name of the payload (end-effector) link of arm 0 (left) or 1 (right)."""
    return f"{ARM_NAMES[arm]}_payload"


def link_name(arm: int, link_number: int) -> str:
    """Name of link ``link_number`` (1..4) of an arm."""
    return f"{ARM_NAMES[arm]}_link{link_number}"


@dataclass(frozen=True)
class LinkInertia:
    """Mass and principal inertia of one link in its own frame (kg, kg·m²)."""

    mass_kg: float
    ixx_kgm2: float
    iyy_kgm2: float
    izz_kgm2: float
    com_xyz_m: tuple[float, float, float]


def link_inertia(link_number: int, uncertainty_factor: float = 1.0) -> LinkInertia:
    """Mass, inertia and COM of link ``link_number`` (1..4) scaled by the factor."""
    row: LinkParameters = TABLE_1_ARM[link_number - 1]
    mass_kg = row.mass_kg * uncertainty_factor
    across_kgm2 = row.inertia_kgm2 * uncertainty_factor
    along_kgm2 = 0.5 * mass_kg * ARM_GEOMETRY.link_radius_m**2
    half_m = row.length_m / 2
    if link_number == 1:  # vertical column along z
        return LinkInertia(mass_kg, across_kgm2, across_kgm2, along_kgm2, (0.0, 0.0, half_m))
    if link_number == JOINTS_PER_ARM:  # flange: Table 1 inertia on every axis
        return LinkInertia(mass_kg, across_kgm2, across_kgm2, across_kgm2, (half_m, 0.0, 0.0))
    return LinkInertia(mass_kg, along_kgm2, across_kgm2, across_kgm2, (half_m, 0.0, 0.0))


def _xyz(values: tuple[float, ...]) -> str:
    return " ".join(repr(float(v)) for v in values)


def _inertial(inertia: LinkInertia) -> str:
    return (
        f'    <inertial><origin xyz="{_xyz(inertia.com_xyz_m)}" rpy="0 0 0"/>'
        f'<mass value="{inertia.mass_kg!r}"/>'
        f'<inertia ixx="{inertia.ixx_kgm2!r}" iyy="{inertia.iyy_kgm2!r}" '
        f'izz="{inertia.izz_kgm2!r}" ixy="0" ixz="0" iyz="0"/></inertial>\n'
    )


def _cylinder(length_m: float, along_z: bool) -> str:
    """Visual and collision cylinder from the link origin along its long axis."""
    xyz = (0.0, 0.0, length_m / 2) if along_z else (length_m / 2, 0.0, 0.0)
    rpy = "0 0 0" if along_z else f"0 {math.pi / 2!r} 0"
    radius = ARM_GEOMETRY.link_radius_m
    geometry = f'<geometry><cylinder radius="{radius!r}" length="{length_m!r}"/></geometry>'
    origin = f'<origin xyz="{_xyz(xyz)}" rpy="{rpy}"/>'
    return (
        f"    <visual>{origin}{geometry}</visual>\n"
        f"    <collision>{origin}{geometry}</collision>\n"
    )


def _torso() -> str:
    width_y_m = 2 * (ARM_GEOMETRY.base_offset_y_m - ARM_GEOMETRY.link_radius_m)
    height_m = ARM_GEOMETRY.torso_height_m
    size = (0.2, width_y_m, height_m)
    geometry = f'<geometry><box size="{_xyz(size)}"/></geometry>'
    origin = f'<origin xyz="0 0 {height_m / 2!r}" rpy="0 0 0"/>'
    return (
        '  <link name="torso">\n'
        '    <inertial><origin xyz="0 0 0"/><mass value="0"/>'
        '<inertia ixx="0" iyy="0" izz="0" ixy="0" ixz="0" iyz="0"/></inertial>\n'
        f"    <visual>{origin}{geometry}</visual>\n"
        f"    <collision>{origin}{geometry}</collision>\n"
        "  </link>\n"
    )


def _revolute(joint_index: int, parent: str, child: str, origin: tuple[float, ...]) -> str:
    lower_rad, upper_rad = joint_limits_rad(joint_index)
    axis = JOINT_AXES_XYZ[joint_index % JOINTS_PER_ARM]
    return (
        f'  <joint name="{joint_name(joint_index)}" type="revolute">'
        f'<parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="{_xyz(origin)}" rpy="0 0 0"/><axis xyz="{_xyz(axis)}"/>'
        f'<limit lower="{lower_rad!r}" upper="{upper_rad!r}" '
        f'effort="{URDF_EFFORT_NM!r}" velocity="{URDF_VELOCITY_RAD_S!r}"/>'
        "<dynamics damping=\"0\" friction=\"0\"/></joint>\n"
    )


def _payload(arm: int, mass_kg: float) -> str:
    flange_m = TABLE_1_ARM[-1].length_m
    i = PAYLOAD_POINT_INERTIA_KGM2
    return (
        f'  <link name="{payload_link_name(arm)}">\n'
        f'    <inertial><origin xyz="{_xyz(TOOL_OFFSET_M)}"/><mass value="{mass_kg!r}"/>'
        f'<inertia ixx="{i!r}" iyy="{i!r}" izz="{i!r}" ixy="0" ixz="0" iyz="0"/></inertial>\n'
        "  </link>\n"
        f'  <joint name="{payload_link_name(arm)}_joint" type="fixed">'
        f'<parent link="{link_name(arm, JOINTS_PER_ARM)}"/>'
        f'<child link="{payload_link_name(arm)}"/>'
        f'<origin xyz="{flange_m!r} 0 0" rpy="0 0 0"/></joint>\n'
    )


def _arm(arm: int, uncertainty_factor: float, payload_kg: float) -> str:
    parts = []
    parent = "torso"
    origin: tuple[float, ...] = ARM_GEOMETRY.base_xyz_m(arm)
    for number, row in enumerate(TABLE_1_ARM, start=1):
        child = link_name(arm, number)
        parts.append(_revolute(arm * JOINTS_PER_ARM + number - 1, parent, child, origin))
        parts.append(f'  <link name="{child}">\n')
        parts.append(_inertial(link_inertia(number, uncertainty_factor)))
        parts.append(_cylinder(row.length_m, along_z=number == 1))
        parts.append("  </link>\n")
        parent = child
        origin = (0.0, 0.0, row.length_m) if number == 1 else (row.length_m, 0.0, 0.0)
    parts.append(_payload(arm, max(payload_kg, EMPTY_PAYLOAD_KG)))
    return "".join(parts)


def urdf_text(
    uncertainty_factor: float = 1.0, payload_kg: tuple[float, float] = (0.0, 0.0)
) -> str:
    """The robot's URDF; link masses and inertias scaled by ``uncertainty_factor``.

    ``payload_kg`` is the point mass at the left and right end effectors (kg; 0 is
    stored as :data:`EMPTY_PAYLOAD_KG`).
    """
    if not (math.isfinite(uncertainty_factor) and uncertainty_factor > 0):
        raise UrdfError(f"uncertainty_factor must be a finite number > 0, got {uncertainty_factor}")
    for arm, mass_kg in enumerate(payload_kg):
        try:
            check_mass_kg(mass_kg)  # the one payload rule (host.payload)
        except PayloadError as error:
            raise UrdfError(f"payload_kg[{arm}]: {error}") from None
    body = "".join(_arm(arm, uncertainty_factor, payload_kg[arm]) for arm in range(2))
    return (
        '<?xml version="1.0"?>\n'
        "<!-- generated by host.urdf from paper.parameters; do not edit -->\n"
        '<robot name="dualarm">\n' + _torso() + body + "</robot>\n"
    )
