"""Forward, differential and inverse kinematics of one 4-joint arm (numpy).

The layout is :data:`paper.parameters.ARM_GEOMETRY` (see its docstring): J1 yaw
about z, J2 and J3 pitch about y, J4 roll about x. J4 rolls about the axis the
end effector lies on, so the end-effector *position* depends on q1..q3 only and
its 3×3 position Jacobian is square (the B path is solved with it).

| quantity | unit  |
|----------|-------|
| q        | rad   |
| q̇        | rad/s |
| q̈        | rad/s²|
| p, ṗ, p̈  | m, m/s, m/s² (world frame) |
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from dualarm_hil.paper.parameters import ARM_GEOMETRY, TABLE_1_ARM

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]

L1_M, L2_M, L3_M, L4_M = (row.length_m for row in TABLE_1_ARM)
#: Length from J3 to the end effector: link 3 plus the flange (J4 rolls about it).
FOREARM_M = L3_M + L4_M


def _rot(axis: str, angle_rad: float) -> Matrix:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _transform(rotation: Matrix, translation: Vector) -> Matrix:
    t = np.eye(4)
    t[:3, :3] = rotation
    t[:3, 3] = translation
    return t


#: Joint axes in the frame of the link before them, and the offset of the next joint.
JOINT_AXES = ("z", "y", "y", "x")
LINK_OFFSETS_M = (
    np.array([0.0, 0.0, L1_M]),
    np.array([L2_M, 0.0, 0.0]),
    np.array([L3_M, 0.0, 0.0]),
    np.array([L4_M, 0.0, 0.0]),
)


def base_position_m(arm: int) -> Vector:
    """World position of the base (J1) of arm 0 (left) or 1 (right)."""
    return np.array(ARM_GEOMETRY.base_xyz_m(arm), dtype=float)


def link_frames(q_rad: Vector, arm: int = 0) -> list[Matrix]:
    """World 4×4 frames of links 1..4 at their joints, plus the end-effector frame.

    Frame i (0-based) has its origin on joint i+1 and is rotated by q[0..i];
    the last entry is the end effector at the tip of link 4.
    """
    frame = _transform(np.eye(3), base_position_m(arm))
    frames = []
    for axis, offset, angle in zip(JOINT_AXES, LINK_OFFSETS_M, q_rad[:4], strict=True):
        frame = frame @ _transform(_rot(axis, float(angle)), np.zeros(3))
        frames.append(frame)
        frame = frame @ _transform(np.eye(3), offset)
    frames.append(frame)
    return frames


def link_com_positions_m(q_rad: Vector, arm: int = 0) -> list[Vector]:
    """World positions of the centres of mass of links 1..4 (the middle of each link)."""
    frames = link_frames(q_rad, arm)
    pairs = zip(frames[:4], LINK_OFFSETS_M, strict=True)
    return [f[:3, :3] @ (off / 2) + f[:3, 3] for f, off in pairs]


def _planar(q_rad: Vector) -> tuple[float, float, float, float, float, float]:
    q1, q2, q3 = (float(v) for v in q_rad[:3])
    c2, s2 = np.cos(q2), np.sin(q2)
    c23, s23 = np.cos(q2 + q3), np.sin(q2 + q3)
    return q1, c2, s2, c23, s23, q2 + q3


def end_effector_position_m(q_rad: Vector, arm: int = 0) -> Vector:
    """World position of the end effector (the payload point)."""
    q1, c2, s2, c23, s23, _ = _planar(q_rad)
    reach = L2_M * c2 + FOREARM_M * c23
    drop = L2_M * s2 + FOREARM_M * s23
    return base_position_m(arm) + np.array([reach * np.cos(q1), reach * np.sin(q1), L1_M - drop])


def position_jacobian(q_rad: Vector) -> Matrix:
    """3×4 Jacobian d p / d q of the end-effector position (column 4 is zero)."""
    q1, c2, s2, c23, s23, _ = _planar(q_rad)
    c1, s1 = np.cos(q1), np.sin(q1)
    reach = L2_M * c2 + FOREARM_M * c23
    d_reach_d2 = -L2_M * s2 - FOREARM_M * s23
    d_reach_d3 = -FOREARM_M * s23
    d_drop_d2 = L2_M * c2 + FOREARM_M * c23
    d_drop_d3 = FOREARM_M * c23
    return np.array(
        [
            [-reach * s1, d_reach_d2 * c1, d_reach_d3 * c1, 0.0],
            [reach * c1, d_reach_d2 * s1, d_reach_d3 * s1, 0.0],
            [0.0, -d_drop_d2, -d_drop_d3, 0.0],
        ]
    )


def end_effector_acceleration_m_s2(q_rad: Vector, qd_rad_s: Vector, qdd_rad_s2: Vector) -> Vector:
    """p̈ = J q̈ + J̇ q̇, exact. With q̈ = 0 it is the bias term J̇ q̇."""
    q1, c2, s2, c23, s23, _ = _planar(q_rad)
    c1, s1 = np.cos(q1), np.sin(q1)
    w1, w2, w23 = float(qd_rad_s[0]), float(qd_rad_s[1]), float(qd_rad_s[1] + qd_rad_s[2])
    a1, a2, a23 = float(qdd_rad_s2[0]), float(qdd_rad_s2[1]), float(qdd_rad_s2[1] + qdd_rad_s2[2])
    reach = L2_M * c2 + FOREARM_M * c23
    reach_d = -L2_M * s2 * w2 - FOREARM_M * s23 * w23
    reach_dd = -L2_M * (c2 * w2**2 + s2 * a2) - FOREARM_M * (c23 * w23**2 + s23 * a23)
    drop_dd = L2_M * (-s2 * w2**2 + c2 * a2) + FOREARM_M * (-s23 * w23**2 + c23 * a23)
    x_dd = reach_dd * c1 - 2 * reach_d * s1 * w1 - reach * c1 * w1**2 - reach * s1 * a1
    y_dd = reach_dd * s1 + 2 * reach_d * c1 * w1 - reach * s1 * w1**2 + reach * c1 * a1
    return np.array([x_dd, y_dd, -drop_dd])


class UnreachableError(ValueError):
    """The Cartesian target lies outside the arm's workspace."""


def inverse_kinematics_rad(position_m: Vector, arm: int = 0, q4_rad: float = 0.0) -> Vector:
    """Joint angles (elbow down, q3 > 0) that put the end effector at ``position_m``."""
    rel = np.asarray(position_m, dtype=float) - base_position_m(arm)
    q1 = float(np.arctan2(rel[1], rel[0]))
    reach = float(np.hypot(rel[0], rel[1]))
    drop = L1_M - float(rel[2])
    cos_q3 = (reach**2 + drop**2 - L2_M**2 - FOREARM_M**2) / (2 * L2_M * FOREARM_M)
    if not -1.0 <= cos_q3 <= 1.0:
        raise UnreachableError(f"point {position_m} is out of reach of arm {arm}")
    q3 = float(np.arccos(cos_q3))
    elbow_rad = np.arctan2(FOREARM_M * np.sin(q3), L2_M + FOREARM_M * np.cos(q3))
    q2 = float(np.arctan2(drop, reach) - elbow_rad)
    return np.array([q1, q2, q3, q4_rad])
