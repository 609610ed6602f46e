"""Every number of the paper, in one place, with the table it comes from.

It is a package of its own (``dualarm_hil.paper``), not part of the wire's, because both
sides read it: the host (plant, drives, resolvers) and the DSP target (motor constants,
gains), and neither process imports the other's package.

Sources (the paper in ``shared/seed``):

* Table 1, link parameters: mass (kg), length (m; the header says "kg", a typo),
  inertia (kg·m²; the header says "kg", a typo), gear ratio r (joint/motor).
  ``m5`` reads 15.067 where ``m1`` reads 15.0067: joints 5–8 mirror 1–4 (the text
  says so), so the mirror value 15.0067 is used for both.
* Table 2, motor parameters, read as SI demands: rotor inertia "×10^5" is
  ×10^-5 kg·m², torque constant "×10^2" is ×10^-2 N·m/A, back-EMF "×10^3" is
  ×10^-3 V·s/rad (then Kt ≈ Kb, as it must in SI), armature resistance in Ω.
* Section IV: the adaptation gains, the reference model (ω, ξ), the sampling time,
  the resolver resolution (8096 pulses per motor revolution), the payloads (4 kg,
  6 kg), the inertia uncertainty (6 %), the DSP instruction cycle (50 ns).

Known typos of the paper, decided in ``shared/DESIGN.md``: the gains list's
``P1, P2`` are p1, p2 of eq. (32) and ``u1, u2`` are v1, v2 of eq. (33); eq. (28)
multiplies by q̇_r^T where q̈_r^T is meant; p_i1, p_i2 of eq. (31) are not given.
The reference model is given both as ω = 10 rad/s, ξ = 1 and as S1 = 80 I,
S2 = 25 I; S1 = diag(ω²), S2 = diag(2ξω) by eq. (13) would be 100 I and 20 I, so
the printed S1, S2 disagree with ω, ξ. We keep both as printed and use ω, ξ.

Kinematic choices (Fig. 2 is not in the text, so these are ours, not the paper's)
are in :data:`ARM_GEOMETRY` below and in the README.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

N_JOINTS = 8
JOINTS_PER_ARM = 4


# --------------------------------------------------------------------------- Table 1
@dataclass(frozen=True)
class LinkParameters:
    """One row of Table 1.

    | quantity          | unit  |
    |-------------------|-------|
    | mass_kg           | kg    |
    | length_m          | m     |
    | inertia_kgm2      | kg·m² |
    | gear_ratio        | 1 (joint rev per motor rev, r = 1/N) |
    """

    mass_kg: float
    length_m: float
    inertia_kgm2: float
    gear_ratio: float

    @property
    def reduction(self) -> float:
        """N = 1/r, motor revolutions per joint revolution."""
        return 1.0 / self.gear_ratio


#: Table 1, joints 1–4; joints 5–8 mirror them (see :func:`link`).
TABLE_1_ARM: tuple[LinkParameters, ...] = (
    LinkParameters(mass_kg=15.0067, length_m=0.35, inertia_kgm2=0.1538, gear_ratio=1 / 100),
    LinkParameters(mass_kg=8.994, length_m=0.3, inertia_kgm2=0.0674, gear_ratio=1 / 80),
    LinkParameters(mass_kg=3.0, length_m=0.175, inertia_kgm2=0.045, gear_ratio=1 / 200),
    LinkParameters(mass_kg=1.0, length_m=0.007, inertia_kgm2=0.0016, gear_ratio=1 / 75),
)


# --------------------------------------------------------------------------- Table 2
@dataclass(frozen=True)
class MotorParameters:
    """One row of Table 2, in SI units.

    | quantity                 | unit    | printed as      |
    |--------------------------|---------|-----------------|
    | rotor_inertia_kgm2       | kg·m²   | "× 10^5"        |
    | torque_constant_nm_per_a | N·m/A   | "× 10^2"        |
    | back_emf_v_s_per_rad     | V·s/rad | "× 10^3"        |
    | resistance_ohm           | Ω       | as printed      |
    """

    rotor_inertia_kgm2: float
    torque_constant_nm_per_a: float
    back_emf_v_s_per_rad: float
    resistance_ohm: float


TABLE_2_ARM: tuple[MotorParameters, ...] = (
    MotorParameters(5.0031e-5, 21.4839e-2, 214.8592e-3, 1.5),
    MotorParameters(1.3734e-5, 20.0124e-2, 200.5352e-3, 4.2),
    MotorParameters(0.8829e-5, 20.0124e-2, 200.5352e-3, 9.0),
    MotorParameters(0.2256e-5, 17.6580e-2, 176.6620e-3, 20.0),
)


def link(joint_index: int) -> LinkParameters:
    """Table 1 row of joint ``joint_index`` (0-based, 0..7; 4..7 mirror 0..3)."""
    return TABLE_1_ARM[joint_index % JOINTS_PER_ARM]


def motor(joint_index: int) -> MotorParameters:
    """Table 2 row of joint ``joint_index`` (0-based, 0..7; 4..7 mirror 0..3)."""
    return TABLE_2_ARM[joint_index % JOINTS_PER_ARM]


def reduction(joint_index: int) -> float:
    """Gear reduction N = 1/r of a joint (100, 80, 200, 75)."""
    return link(joint_index).reduction


def reflected_rotor_inertia_kgm2(joint_index: int) -> float:
    """N²·Jm: the rotor inertia seen at the joint."""
    return reduction(joint_index) ** 2 * motor(joint_index).rotor_inertia_kgm2


# --------------------------------------------------------------------------- Section IV
#: Resolver resolution, pulses (counts) per motor revolution (Section IV.2).
RESOLVER_COUNTS_PER_REV = 8096

#: Sampling time of the paper's simulation and experiment, s (Section IV.1).
SAMPLING_PERIOD_S = 0.001

#: TMS320C80 instruction cycle time, s (Section IV.1: "50ns instruction cycle time").
DSP_CYCLE_S = 50e-9

#: Payloads of the experiments, kg (Figs. 3–21).
PAYLOADS_KG = (4.0, 6.0)

#: Inertia parameter uncertainty of the simulations (Figs. 3–6): +6 %.
INERTIA_UNCERTAINTY = 0.06

GRAVITY_M_S2 = 9.81


@dataclass(frozen=True)
class ReferenceModel:
    """Eq. (12)/(13) reference model as printed in Section IV."""

    omega_rad_s: float = 10.0
    xi: float = 1.0
    s1_printed: float = 80.0  # inconsistent with omega**2 = 100, see module docstring
    s2_printed: float = 25.0  # inconsistent with 2*xi*omega = 20

    @property
    def s1(self) -> float:
        """diag(ω²) of eq. (13), the value used."""
        return self.omega_rad_s**2

    @property
    def s2(self) -> float:
        """diag(2ξω) of eq. (13), the value used."""
        return 2.0 * self.xi * self.omega_rad_s


REFERENCE_MODEL = ReferenceModel()


@dataclass(frozen=True)
class PaperGains:
    """The adaptation gains of Section IV, as printed, with the typos mapped.

    ``lambda1, lambda2`` of eq. (31); ``a1, a2`` (28), ``b1, b2`` (29), ``c1, c2``
    (30), ``p1, p2`` (32, printed "P1, P2"), ``v1, v2`` (33, printed "u1, u2");
    the inner weights ``p_a1 .. p_v2`` of E and Ė in (28)–(33).
    """

    lambda1: float = 0.5
    lambda2: float = 0.02
    a1: float = 0.2
    a2: float = 0.3
    b1: float = 0.01
    b2: float = 0.3
    c1: float = 0.05
    c2: float = 0.1
    p1: float = 10.0
    p2: float = 20.0
    v1: float = 0.1
    v2: float = 10.0
    p_a1: float = 1e-5
    p_a2: float = 1e-4
    p_b1: float = 20.0
    p_b2: float = 30.0
    p_c1: float = 10.0
    p_c2: float = 15.0
    p_p1: float = 0.5
    p_p2: float = 0.4
    p_v1: float = 0.01
    p_v2: float = 0.05


PAPER_GAINS = PaperGains()


# --------------------------------------------------------------------------- ours
@dataclass(frozen=True)
class ArmGeometry:
    """Kinematic layout of one 4-joint arm (our choice; Fig. 2 is not in the text).

    Frames: world z up, x forward (in front of the torso), y to the robot's left.
    Each arm's base sits on the torso at ``base_xyz_m`` (left arm: +y, right: -y).

    * J1 yaw about the base's vertical z axis; link 1 is a vertical column of
      length l1 along +z (its Table 1 inertia about the axes across it).
    * J2 pitch about the y axis of the link-1 frame at the column's top; link 2
      points along +x at q2 = 0 (horizontal, so J2 carries the most gravity there);
      positive q2 turns the arm downwards (right-hand rule about +y).
    * J3 pitch about y at the end of link 2; link 3 along +x.
    * J4 roll about the x axis of link 3 at its end; link 4 (the flange, l4) along
      +x; the end effector (payload point) at the end of link 4.

    Each link's centre of mass is at its middle. Table 1's inertia is taken about
    the centre of mass across the link's long axis; about the long axis a thin
    cylinder of ``link_radius_m`` is used, except for link 4 (a hand with a
    flange of 7 mm), whose Table 1 inertia is used about every axis.
    """

    torso_height_m: float = 0.9
    base_offset_y_m: float = 0.25
    base_height_m: float = 0.9
    link_radius_m: float = 0.04
    #: Joint limits (rad), joints 1–4; joints 5–8 (the right arm, a translated copy
    #: of the left one with the same axes) use the same limits.
    lower_limits_rad: tuple[float, float, float, float] = (
        -math.pi / 2, -math.pi / 2, -2.4, -math.pi,
    )
    upper_limits_rad: tuple[float, float, float, float] = (
        math.pi / 2, math.pi / 2, 2.4, math.pi,
    )
    #: Neutral pose (rad), joints 1–4: upper arm 20° down, elbow 60° further down,
    #: both arms pointing forward, clear of each other and of the torso.
    neutral_rad: tuple[float, float, float, float] = (0.0, 0.35, 1.05, 0.0)

    def base_xyz_m(self, arm: int) -> tuple[float, float, float]:
        """Base of arm 0 (left, joints 1–4) or arm 1 (right, joints 5–8)."""
        y = self.base_offset_y_m if arm == 0 else -self.base_offset_y_m
        return (0.0, y, self.base_height_m)


ARM_GEOMETRY = ArmGeometry()


#: Where a grasped payload's centre of mass sits, in the flange (link 4) frame at the flange
#: tip, m (ours): 0.08 m from the J4 roll axis along the flange frame's −z (below the axis
#: at q4 = 0, like the grasp point of fingers hanging from the flange). Off the roll axis,
#: so the wrist feels the payload: ΔM₄₄ = m·0.08², and J4 carries m·g·0.08·sin-like gravity
#: torque once it rolls.
TOOL_OFFSET_M: tuple[float, float, float] = (0.0, 0.0, -0.08)


def neutral_pose_rad() -> tuple[float, ...]:
    """Neutral pose of all 8 joints (rad)."""
    return ARM_GEOMETRY.neutral_rad * 2


def joint_limits_rad(joint_index: int) -> tuple[float, float]:
    """(lower, upper) limit of a joint (rad)."""
    j = joint_index % JOINTS_PER_ARM
    return ARM_GEOMETRY.lower_limits_rad[j], ARM_GEOMETRY.upper_limits_rad[j]


# --------------------------------------------------------------------------- drives (ours)
# The paper assumes ideal drives (torque ∝ current, Section IV.1) and gives no drive
# numbers. Everything in this section is OUR choice, not the paper's. Sized with the
# default trajectories of host/trajectories.py under the worst case of the paper
# (6 kg payload, +6 % inertia; inverse dynamics plus N²·Jm·q̈): peak motor current
# 0.40, 3.64, 0.38, 0.01 A and peak motor voltage R·i + Kb·N·q̇ of 23, 31, 47, 20 V
# on J1..J4 (J3's back-EMF dominates: N = 200). The limits leave room for feedback
# transients on top of the feed-forward need.

#: DC bus of the PWM voltage drives, V: a "100 V class" servo amplifier; the highest
#: voltage the default trajectories need (J3, 47 V) is under half of it.
DRIVE_BUS_VOLTAGE_V = 100.0

#: Current limit per motor, J1..J4 (A); joints 5–8 mirror. J2 carries the gravity
#: load (3.6 A needed at 6 kg): 10 A is 2.7× that; J1, J3 need about 0.4 A and get
#: 5 A and 3 A (107 and 120 N·m at the joint); J4 (wrist roll, 0.01 A) gets 1 A.
DRIVE_CURRENT_LIMIT_A: tuple[float, float, float, float] = (5.0, 10.0, 3.0, 1.0)

#: PWM duty resolution, bits (2^bits duty levels across [-1, 1], see host/drives.py).
DRIVE_PWM_BITS = 12

#: Armature inductance per motor, J1..J4 (H), for the optional first-order current
#: model: electrical time constants L/R of 1.3, 0.95, 0.67, 0.5 ms, typical of
#: small DC servo motors. Table 2 has no inductance.
DRIVE_INDUCTANCE_H: tuple[float, float, float, float] = (2.0e-3, 4.0e-3, 6.0e-3, 10.0e-3)


def drive_current_limit_a(joint_index: int) -> float:
    """Current limit of a joint's motor (A); joints 5–8 mirror 1–4."""
    return DRIVE_CURRENT_LIMIT_A[joint_index % JOINTS_PER_ARM]


def drive_inductance_h(joint_index: int) -> float:
    """Armature inductance of a joint's motor (H); joints 5–8 mirror 1–4."""
    return DRIVE_INDUCTANCE_H[joint_index % JOINTS_PER_ARM]
