"""Peg-in-hole with PyBullet contacts: the peg in the left hand, a fixture with a bore on a table.

World (only the peg, the fixture and the table have contact parameters set here; the
arms' link cylinders collide with them too, so an arm that touches the table is seen
— ``arm_contacts`` — but the arms never collide with each other or the torso):

* **peg**: a cylinder of ``peg_radius_mm`` × ``peg_length_mm`` on the left hand's
  flange, along the forearm/flange axis (the J4 roll axis), so the hand's roll does
  not move it. Its mass is the left payload (``payload_kg[0]``), at its centre.
* **fixture**: a block with a vertical bore of radius peg + ``clearance_mm`` (radial),
  its mouth chamfered at 45° over ``chamfer_mm``. PyBullet has no hollow primitive:
  the bore is ``STAVES`` boxes tangent to it (a 24-gon; its corners add
  r·(1/cos(π/24) − 1) = 0.09 mm to the clearance at r = 10 mm), the chamfer 24
  boxes inclined at 45°.
* **table**: a slab under the fixture.

Task: the hand lifts the peg at yaw 0, yaws over the NOMINAL hole at the approach
height, descends along the bore axis to the insertion depth through the IK (the
controller tracks in joint space, as in the paper), and holds. The descent ends
with the upper arm horizontal and the forearm vertical: there a vertical tip motion
leaves the forearm's pitch unchanged to first order (dq2 = −dq3), so the peg stays
vertical while it goes in. The REAL fixture sits ``lateral_error_mm`` off the
nominal position, in a direction drawn from the run's seed.

Contact parameters (set on peg, fixture and table; :class:`ContactParameters`):
lateral friction μ = 0.3 (steel on steel, lubricated), restitution 0, contact
stiffness k = 1e6 N/m and damping c = 2e3 N·s/m, collision margin 0.1 mm. Bullet
turns k, c into a per-step ERP = h·k/(h·k + c) and CFM = 1/(h·k + c). The host steps the
plant in segments cut at each command's arrival (host.stepping: two PyBullet steps per
1 ms period here, h ≈ 0.1–0.9 ms): at h = 0.25 ms ERP = 0.11, CFM = 4.4e-4 (a penetration
recovered over ~2 ms), at h = 1 ms ERP = 0.33 — the same k, c make a stiffer contact with
a longer step, so the contact's stiffness varies with where the command lands in the
period. Contact impulses act on the link inertias only (the rotor inertia N²·Jm is a
torque the plant adds from the contact-free solve, see host.plant): in a static push the
contact force PyBullet reports is M(M + D_r)⁻¹ of the rigid-rotor value — the forces here
are that, not a force sensor's reading.

Metrics per trial (``summary.json`` → ``peg``): success (tip ≥ 90 % of the insertion
depth below the bore's mouth at the end), insertion time (descent start → that
depth), max contact force (the resultant of normal and friction forces on the peg),
jammed (the depth gains < 0.2 mm over 0.2 s with a contact force above
``jam_force_n`` before success).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from dualarm_hil.host import kinematics
from dualarm_hil.host.plant import DualArmPlant, PlantConfig, RobotModel
from dualarm_hil.host.quiet_pybullet import pybullet as p
from dualarm_hil.host.tasks import Task
from dualarm_hil.host.telemetry import Telemetry
from dualarm_hil.host.trajectories import (
    PiecewisePolynomial,
    Reference,
    neutral_rad,
    quintic_sequence_pieces,
    smoothstep,
)
from dualarm_hil.paper.parameters import JOINTS_PER_ARM, N_JOINTS

if TYPE_CHECKING:
    from dualarm_hil.host.trajectories import Trajectory

Vector = NDArray[np.float64]
MM = 1e-3
STAVES = 24
SUCCESS_FRACTION = 0.9
STALL_WINDOW_S = 0.2
STALL_DEPTH_MM = 0.2
PEG_ARM = 0


@dataclass(frozen=True)
class ContactParameters:
    """Contact parameters of peg, fixture and table (see the module doc)."""

    friction: float = 0.3
    restitution: float = 0.0
    stiffness_n_m: float = 1e6
    damping_n_s_m: float = 2e3
    margin_m: float = 1e-4

    def erp_cfm(self, step_s: float) -> tuple[float, float]:
        """Bullet's ERP and CFM for a time step (the spring-damper it becomes)."""
        hk = step_s * self.stiffness_n_m
        return hk / (hk + self.damping_n_s_m), 1.0 / (hk + self.damping_n_s_m)


@dataclass(frozen=True)
class PegGeometry:
    """Peg, bore and task geometry (mm unless named otherwise)."""

    clearance_mm: float = 0.5
    chamfer_mm: float = 1.0
    peg_radius_mm: float = 10.0
    peg_length_mm: float = 80.0
    bore_depth_mm: float = 30.0
    block_radius_mm: float = 30.0
    insert_depth_mm: float = 20.0
    approach_mm: float = 25.0
    yaw_rad: float = 0.35
    table_half_mm: float = 50.0

    @property
    def bore_radius_mm(self) -> float:
        """Radius of the bore (inscribed in the staves)."""
        return self.peg_radius_mm + self.clearance_mm

    @property
    def tool_forearm_m(self) -> float:
        """J3 to the peg's tip: forearm, flange and peg (one straight line)."""
        return kinematics.FOREARM_M + self.peg_length_mm * MM

    def hole_top_m(self) -> Vector:
        """Nominal centre of the bore's mouth (world, m): under the tip with the upper
        arm horizontal and the forearm vertical, raised by the insertion depth."""
        base = kinematics.base_position_m(PEG_ARM)
        final = base + np.array([kinematics.L2_M * math.cos(self.yaw_rad),
                                 kinematics.L2_M * math.sin(self.yaw_rad),
                                 kinematics.L1_M - self.tool_forearm_m])
        return final + np.array([0.0, 0.0, self.insert_depth_mm * MM])


# --------------------------------------------------------------------- tool kinematics
def tip_position_m(q_arm_rad: Vector, forearm_m: float, arm: int = PEG_ARM) -> Vector:
    """World position of the tool tip on the forearm axis, ``forearm_m`` from J3."""
    q1, q2, q3 = (float(v) for v in q_arm_rad[:3])
    reach = kinematics.L2_M * math.cos(q2) + forearm_m * math.cos(q2 + q3)
    drop = kinematics.L2_M * math.sin(q2) + forearm_m * math.sin(q2 + q3)
    return kinematics.base_position_m(arm) + np.array(
        [reach * math.cos(q1), reach * math.sin(q1), kinematics.L1_M - drop])


def tip_jacobian(q_arm_rad: Vector, forearm_m: float) -> NDArray[np.float64]:
    """3×3 d(tip)/d(q1, q2, q3)."""
    q1, q2, q3 = (float(v) for v in q_arm_rad[:3])
    s2, c2, s23, c23 = math.sin(q2), math.cos(q2), math.sin(q2 + q3), math.cos(q2 + q3)
    reach = kinematics.L2_M * c2 + forearm_m * c23
    d_reach = (-kinematics.L2_M * s2 - forearm_m * s23, -forearm_m * s23)
    d_drop = (kinematics.L2_M * c2 + forearm_m * c23, forearm_m * c23)
    c1, s1 = math.cos(q1), math.sin(q1)
    return np.array([[-reach * s1, d_reach[0] * c1, d_reach[1] * c1],
                     [reach * c1, d_reach[0] * s1, d_reach[1] * s1],
                     [0.0, -d_drop[0], -d_drop[1]]])


def tip_ik_rad(position_m: Vector, forearm_m: float, arm: int = PEG_ARM) -> Vector:
    """Joints (elbow down, q4 = 0) that put the tool tip at ``position_m``."""
    rel = np.asarray(position_m, dtype=float) - kinematics.base_position_m(arm)
    q1 = math.atan2(rel[1], rel[0])
    reach, drop = math.hypot(rel[0], rel[1]), kinematics.L1_M - float(rel[2])
    l2 = kinematics.L2_M
    cos_q3 = (reach**2 + drop**2 - l2**2 - forearm_m**2) / (2 * l2 * forearm_m)
    if not -1.0 <= cos_q3 <= 1.0:
        raise kinematics.UnreachableError(f"tip {position_m} is out of reach")
    q3 = math.acos(cos_q3)
    q2 = math.atan2(drop, reach) - math.atan2(forearm_m * math.sin(q3),
                                              l2 + forearm_m * math.cos(q3))
    return np.array([q1, q2, q3, 0.0])


# --------------------------------------------------------------------- trajectory
@dataclass
class PegInsertion:
    """Neutral → lift (yaw 0) → yaw over the hole → straight descent → hold (C² joints).

    The right arm holds its neutral pose.
    """

    geometry: PegGeometry = field(default_factory=PegGeometry)
    lift_s: float = 0.9
    yaw_s: float = 0.65
    descent_s: float = 1.0
    hold_s: float = 0.35

    def __post_init__(self) -> None:
        g = self.geometry
        self._forearm_m = g.tool_forearm_m
        self._top_m = g.hole_top_m()
        self._approach_m = self._top_m + np.array([0.0, 0.0, g.approach_mm * MM])
        self._final_m = self._top_m - np.array([0.0, 0.0, g.insert_depth_mm * MM])
        approach = tip_ik_rad(self._approach_m, self._forearm_m)
        lift = approach.copy()
        lift[0] = 0.0
        n = neutral_rad()
        times = [0.0, self.lift_s, self.lift_s + self.yaw_s]
        pieces = [quintic_sequence_pieces([n[j], lift[j], approach[j]], times)
                  for j in range(JOINTS_PER_ARM)] + [[] for _ in range(JOINTS_PER_ARM)]
        self._joint_part = PiecewisePolynomial(pieces, n)
        self.descent_start_s = self.lift_s + self.yaw_s
        self.duration_s = self.descent_start_s + self.descent_s + self.hold_s

    @property
    def corner_times_s(self) -> list[float]:
        """Where the phases join (lift, yaw, descent, hold)."""
        return [self.lift_s, self.descent_start_s, self.descent_start_s + self.descent_s]

    def tip_reference_m(self, t_s: float) -> tuple[Vector, Vector, Vector]:
        """Tip x, ẋ, ẍ of the descent (world)."""
        tau = (t_s - self.descent_start_s) / self.descent_s
        s, ds, dds = smoothstep(tau)
        delta = self._final_m - self._approach_m
        return (self._approach_m + s * delta, delta * ds / self.descent_s,
                delta * dds / self.descent_s**2)

    def sample(self, t_s: float) -> Reference:
        """Joint reference at ``t_s``."""
        if t_s < self.descent_start_s:
            return self._joint_part.sample(t_s)
        x, xd, xdd = self.tip_reference_m(t_s)
        q = tip_ik_rad(x, self._forearm_m)
        jac = tip_jacobian(q, self._forearm_m)
        qd3 = np.linalg.solve(jac, xd)
        # ẍ = J q̈ + J̇ q̇; J̇ q̇ by a central difference of J along q̇ (exact enough for C²)
        eps = 1e-6
        jdot_qd = (tip_jacobian(q[:3] + eps * qd3, self._forearm_m)
                   - tip_jacobian(q[:3] - eps * qd3, self._forearm_m)) @ qd3 / (2 * eps)
        qdd3 = np.linalg.solve(jac, xdd - jdot_qd)
        n = neutral_rad()
        q_all, qd_all, qdd_all = n.copy(), np.zeros(N_JOINTS), np.zeros(N_JOINTS)
        q_all[:JOINTS_PER_ARM] = q
        qd_all[:3], qdd_all[:3] = qd3, qdd3
        if t_s >= self.descent_start_s + self.descent_s:
            qd_all[:], qdd_all[:] = 0.0, 0.0
        return Reference(q_all, qd_all, qdd_all)


# --------------------------------------------------------------------- fixture
Box = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, ...]]


def fixture_boxes(g: PegGeometry) -> list[Box]:
    """(half extents, centre, quaternion) of the fixture's boxes, m, in the frame of the
    bore's mouth (origin at its centre, z up)."""
    r_b, w, r_out = g.bore_radius_mm * MM, g.chamfer_mm * MM, g.block_radius_mm * MM
    depth = g.bore_depth_mm * MM
    tan = math.tan(math.pi / STAVES)
    boxes: list[Box] = []

    def ring(r0: float, r1: float, z0: float, z1: float, theta: float) -> Box:
        centre = ((r0 + r1) / 2 * math.cos(theta), (r0 + r1) / 2 * math.sin(theta), (z0 + z1) / 2)
        return ((r1 - r0) / 2, r1 * tan * 1.02, (z1 - z0) / 2), centre, \
            tuple(p.getQuaternionFromEuler([0.0, 0.0, theta]))

    for k in range(STAVES):
        theta = 2 * math.pi * k / STAVES
        boxes.append(ring(r_b, r_out, -depth, -w, theta))
        if w > 0:
            boxes.append(ring(r_b + w, r_out, -w, 0.0, theta))
            thickness = w
            radial = r_b + w / 2 + thickness / 2 / math.sqrt(2)
            z = -w / 2 - thickness / 2 / math.sqrt(2)
            half = (w * math.sqrt(2) / 2, (r_b + w + thickness) * tan * 1.02, thickness / 2)
            centre = (radial * math.cos(theta), radial * math.sin(theta), z)
            boxes.append((half, centre,
                          tuple(p.getQuaternionFromEuler([0.0, -math.pi / 4, theta]))))
    return boxes


#: PyBullet's limit of shapes in one createCollisionShapeArray (MAX_COMPOUND_COLLISION_SHAPES).
COMPOUND_LIMIT = 16


def _static_compounds(client: int, boxes: Sequence[Box], position_m: Vector) -> list[int]:
    """Static bodies made of ``boxes`` (several: one compound holds at most 16 shapes)."""
    bodies = []
    for first in range(0, len(boxes), COMPOUND_LIMIT):
        chunk = boxes[first:first + COMPOUND_LIMIT]
        shape = p.createCollisionShapeArray(
            [p.GEOM_BOX] * len(chunk), halfExtents=[b[0] for b in chunk],
            collisionFramePositions=[b[1] for b in chunk],
            collisionFrameOrientations=[b[2] for b in chunk], physicsClientId=client)
        bodies.append(int(p.createMultiBody(0.0, shape, -1, position_m.tolist(),
                                            physicsClientId=client)))
    return bodies


def build_fixture_and_table(client: int, g: PegGeometry,
                            top_m: Vector) -> tuple[list[int], int]:
    """The fixture's bodies (bore's mouth at ``top_m``) and the table under it."""
    fixture = _static_compounds(client, fixture_boxes(g), top_m)
    half = g.table_half_mm * MM
    thickness = 0.02
    table_top = top_m - np.array([0.0, 0.0, g.bore_depth_mm * MM])
    table_shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=[half, half, thickness / 2],
                                         physicsClientId=client)
    table = p.createMultiBody(0.0, table_shape, -1,
                              (table_top - np.array([0.0, 0.0, thickness / 2])).tolist(),
                              physicsClientId=client)
    return fixture, int(table)


def set_contact(client: int, body: int, link: int, contact: ContactParameters) -> None:
    """Friction, restitution, stiffness, damping and margin of one body link."""
    p.changeDynamics(body, link, lateralFriction=contact.friction,
                     restitution=contact.restitution, contactStiffness=contact.stiffness_n_m,
                     contactDamping=contact.damping_n_s_m, physicsClientId=client)
    if link == -1:  # a robot link's margin cannot change (its implicit cylinder has it inside)
        p.changeDynamics(body, link, collisionMargin=contact.margin_m, physicsClientId=client)


def peg_urdf(urdf: str, g: PegGeometry, arm_name: str = "left") -> str:
    """The robot's URDF with the peg on ``arm_name``'s payload link: a collision cylinder
    along the flange axis, the payload mass moved to the peg's centre."""
    length, radius = g.peg_length_mm * MM, g.peg_radius_mm * MM
    tag = f'<link name="{arm_name}_payload">\n'
    start = urdf.index(tag) + len(tag)
    end = urdf.index("</link>", start)
    inertial = urdf[start:end]
    mass = float(inertial.split('<mass value="')[1].split('"')[0])
    ixx = 0.5 * mass * radius**2
    iyy = mass * (3 * radius**2 + length**2) / 12
    peg = (f'    <inertial><origin xyz="{length / 2!r} 0 0"/><mass value="{mass!r}"/>'
           f'<inertia ixx="{ixx!r}" iyy="{iyy!r}" izz="{iyy!r}" ixy="0" ixz="0" iyz="0"/>'
           f'</inertial>\n    <collision><origin xyz="{length / 2!r} 0 0" '
           f'rpy="0 {math.pi / 2!r} 0"/><geometry><cylinder radius="{radius!r}" '
           f'length="{length!r}"/></geometry></collision>\n')
    return urdf[:start] + peg + urdf[end:]


# --------------------------------------------------------------------- the plant
class PegRobotModel(RobotModel):
    """The robot with the peg in its left hand, the fixture and the table."""

    touches_world = True

    def __init__(self, geometry: PegGeometry, contact: ContactParameters,
                 fixture_top_m: Vector, config: PlantConfig) -> None:
        self.geometry, self.contact, self.fixture_top_m = geometry, contact, fixture_top_m
        self.fixture_ids: list[int] = []
        self.world_ids: list[int] = []
        super().__init__(config.uncertainty_factor, config.payload_kg, config.gravity,
                         config.gui)

    def urdf(self) -> str:
        return peg_urdf(super().urdf(), self.geometry)

    def urdf_flags(self) -> int:
        # An implicit cylinder: its collision margin is inside the shape. The default
        # convex hull of a URDF cylinder stands 0.5 mm proud, the clearance itself.
        return super().urdf_flags() | int(p.URDF_USE_IMPLICIT_CYLINDER)

    def load_extras(self) -> None:
        self.fixture_ids, table = build_fixture_and_table(self.client_id, self.geometry,
                                                          self.fixture_top_m)
        self.world_ids = [*self.fixture_ids, table]
        for body in self.world_ids:
            set_contact(self.client_id, body, -1, self.contact)


@dataclass
class PegRecord:
    """Per PyBullet step: time, tip depth below the bore's mouth, contact force."""

    t_s: list[float] = field(default_factory=list)
    depth_mm: list[float] = field(default_factory=list)
    lateral_mm: list[float] = field(default_factory=list)
    force_n: list[float] = field(default_factory=list)
    arm_contacts: int = 0


class PegPlant(DualArmPlant):
    """The plant in the peg world; records the peg's depth and contact force after every
    PyBullet step, and writes them to ``record_path`` (peg.csv) on close."""

    rewindable = False  # contacts carry solver state from step to step; records per step

    def __init__(self, config: PlantConfig, geometry: PegGeometry, contact: ContactParameters,
                 fixture_top_m: Vector, record_path: Path | None = None) -> None:
        self.geometry, self.contact, self.fixture_top_m = geometry, contact, fixture_top_m
        self.record_path = record_path
        self.record = PegRecord()
        super().__init__(config)

    def _make_model(self) -> RobotModel:
        return PegRobotModel(self.geometry, self.contact, self.fixture_top_m, self.config)

    def _configure_world(self) -> None:
        super()._configure_world()  # after it: the robot's links keep no setting made on load
        model = self.model
        set_contact(model.client_id, model.body_id, model.payload_link_indices[PEG_ARM],
                    self.contact)

    def _pybullet_step(self, h: float, applied_nm: Vector) -> None:
        super()._pybullet_step(h, applied_nm)
        self._record(self._time_s + h)

    def _record(self, t_s: float) -> None:
        model, client, record = self.model, self._client, self.record
        assert isinstance(model, PegRobotModel)
        link = model.payload_link_indices[PEG_ARM]
        state = p.getLinkState(model.body_id, link, computeForwardKinematics=1,
                               physicsClientId=client)
        rotation = np.array(p.getMatrixFromQuaternion(state[5])).reshape(3, 3)
        tip = np.array(state[4]) + rotation[:, 0] * self.geometry.peg_length_mm * MM
        record.t_s.append(t_s)
        record.depth_mm.append(float(self.fixture_top_m[2] - tip[2]) / MM)
        record.lateral_mm.append(float(np.linalg.norm(tip[:2] - self.fixture_top_m[:2])) / MM)
        force = np.zeros(3)
        for body in model.world_ids:
            for c in p.getContactPoints(model.body_id, body, physicsClientId=client):
                if c[3] != link:
                    record.arm_contacts += 1
                    continue
                force += (c[9] * np.array(c[7]) + c[10] * np.array(c[11])
                          + c[12] * np.array(c[13]))
        record.force_n.append(float(np.linalg.norm(force)))

    def close(self) -> None:
        if self.record_path is not None and self.record.t_s and not self.record_path.exists():
            write_record(self.record, self.record_path)
        super().close()


def write_record(record: PegRecord, path: Path) -> None:
    """peg.csv: t_s, depth_mm, lateral_mm, force_n (every PyBullet step)."""
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["t_s", "depth_mm", "lateral_mm", "force_n"])
        writer.writerows(zip(record.t_s, record.depth_mm, record.lateral_mm, record.force_n,
                             strict=True))
    path.with_suffix(".arm_contacts").write_text(f"{record.arm_contacts}\n")


def read_record(path: Path) -> dict[str, NDArray[np.float64]]:
    """peg.csv back as columns."""
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {name: data[:, i] for i, name in enumerate(("t_s", "depth_mm", "lateral_mm",
                                                       "force_n"))}


# --------------------------------------------------------------------- metrics
def trial_metrics(columns: dict[str, NDArray[np.float64]], g: PegGeometry, descent_start_s: float,
                  jam_force_n: float) -> dict[str, Any]:
    """Success, insertion time, max contact force and jamming of one trial."""
    t, force = columns["t_s"], columns["force_n"]
    # Depth counts over the fixture from the descent on (before it the tip is elsewhere).
    over = (t >= descent_start_s) & (columns["lateral_mm"] < g.block_radius_mm)
    depth = np.where(over, columns["depth_mm"], -np.inf)
    goal_mm = SUCCESS_FRACTION * g.insert_depth_mm
    reached = np.nonzero(depth >= goal_mm)[0]
    first = int(reached[0]) if len(reached) else None
    success = bool(depth[-1] >= goal_mm)
    jam_s = _first_jam_s(t, depth, force, jam_force_n, t[first] if first is not None else None)
    return {
        "success": success,
        "insertion_time_s": float(t[first] - descent_start_s) if first is not None else None,
        "max_contact_force_n": float(force.max()),
        "final_depth_mm": float(depth[-1]) if over[-1] else None,
        "max_depth_mm": float(depth.max()) if over.any() else None,
        "jammed": jam_s is not None,
        "jam_time_s": jam_s,
        "goal_depth_mm": goal_mm,
    }


def _first_jam_s(t: Vector, depth: Vector, force: Vector, jam_force_n: float,
                 success_s: float | None) -> float | None:
    """First time the depth gained < STALL_DEPTH_MM over STALL_WINDOW_S with the force above
    the bound throughout, before success."""
    start = 0
    for end in range(len(t)):
        while t[end] - t[start] > STALL_WINDOW_S:
            start += 1
        if t[end] - t[start] < 0.95 * STALL_WINDOW_S:
            continue
        if success_s is not None and t[end] >= success_s:
            return None
        window = slice(start, end + 1)
        if depth[end] - depth[start] < STALL_DEPTH_MM and force[window].min() > jam_force_n:
            return float(t[end])
    return None


def lateral_offset_m(lateral_error_mm: float, seed: int) -> Vector:
    """The fixture's lateral offset from the nominal hole: the magnitude given, the
    direction drawn from the seed."""
    angle = float(np.random.default_rng([seed, 0x9E6]).uniform(0.0, 2 * math.pi))
    return np.array([math.cos(angle), math.sin(angle), 0.0]) * lateral_error_mm * MM


class PegTask(Task):
    """``peg-in-hole``: one trial (``[task]``: clearance_mm, chamfer_mm, lateral_error_mm,
    jam_force_n, friction)."""

    PARAMS: ClassVar[dict[str, tuple[float, float, float]]] = {
        "clearance_mm": (0.5, 0.01, 5.0), "chamfer_mm": (1.0, 0.0, 5.0),
        "lateral_error_mm": (0.0, 0.0, 20.0), "jam_force_n": (10.0, 0.1, 1e4),
        "friction": (0.3, 0.0, 2.0),
    }
    SETTLES: ClassVar[bool] = False  # the trial has its own timing from t = 0

    @property
    def geometry(self) -> PegGeometry:
        return PegGeometry(self.params["clearance_mm"], self.params["chamfer_mm"])

    def fixture_top_m(self) -> Vector:
        return self.geometry.hole_top_m() + lateral_offset_m(self.params["lateral_error_mm"],
                                                             self.seed)

    def make_plant(self, config: PlantConfig, run_dir: Path) -> DualArmPlant:
        contact = ContactParameters(friction=self.params["friction"])
        return PegPlant(config, self.geometry, contact, self.fixture_top_m(),
                        run_dir / "peg.csv")

    def make_trajectory(self) -> Trajectory:
        return PegInsertion(self.geometry)

    def summary(self, run_dir: Path, telemetry: Telemetry) -> dict[str, Any]:
        path = run_dir / "peg.csv"
        if not path.is_file():
            return {}
        insertion = PegInsertion(self.geometry)
        metrics = trial_metrics(read_record(path), self.geometry, insertion.descent_start_s,
                                self.params["jam_force_n"])
        contacts_path = path.with_suffix(".arm_contacts")
        contact = ContactParameters(friction=self.params["friction"])
        erp, cfm = contact.erp_cfm(0.25e-3)
        erp_1ms, cfm_1ms = contact.erp_cfm(1e-3)
        return {"peg": {**metrics, **{k: self.params[k] for k in self.PARAMS},
                        "fixture_offset_mm": (self.fixture_top_m() - self.geometry.hole_top_m())
                        [:2].__truediv__(MM).tolist(),
                        "arm_contacts": int(contacts_path.read_text()) if contacts_path.is_file()
                        else 0,
                        "contact": {"friction": contact.friction,
                                    "restitution": contact.restitution,
                                    "stiffness_n_m": contact.stiffness_n_m,
                                    "damping_n_s_m": contact.damping_n_s_m,
                                    "erp_at_0.25ms": erp, "cfm_at_0.25ms": cfm,
                                    "erp_at_1ms": erp_1ms, "cfm_at_1ms": cfm_1ms}}}

    def plot(self, run_dir: Path, telemetry: Telemetry, summary: dict[str, Any],
             title: str) -> list[Path]:
        path = run_dir / "peg.csv"
        if not path.is_file() or "peg" not in summary:
            return []
        return [plot_trial(read_record(path), summary["peg"], run_dir / "peg.png", title,
                           PegInsertion(self.geometry).descent_start_s)]


def plot_trial(columns: dict[str, NDArray[np.float64]], metrics: dict[str, Any], out: Path,
               title: str, descent_start_s: float) -> Path:
    """peg.png: tip depth, tip offset from the bore axis and contact force, from the descent."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = columns["t_s"] >= descent_start_s - 0.1
    t = columns["t_s"][shown]
    fig, (depth_ax, lateral_ax, force_ax) = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True)
    verdict = "inserted" if metrics["success"] else ("jammed" if metrics["jammed"] else "failed")
    if metrics["success"] and metrics["jammed"]:
        verdict = "stalled, then inserted"
    fig.suptitle(f"Peg-in-hole — {title}\nclearance {metrics['clearance_mm']:g} mm, chamfer "
                 f"{metrics['chamfer_mm']:g} mm, fixture off by {metrics['lateral_error_mm']:g} mm:"
                 f" {verdict}", fontsize=10)
    depth_ax.plot(t, columns["depth_mm"][shown], "C0", lw=1.0, label="tip depth below the mouth")
    depth_ax.axhline(metrics["goal_depth_mm"], color="C2", ls="--", lw=1.0, label="success depth")
    depth_ax.axhline(0.0, color="k", lw=0.6)
    depth_ax.set_ylabel("depth (mm)")
    lateral_ax.plot(t, columns["lateral_mm"][shown], "C1", lw=1.0,
                    label="tip offset from the bore axis")
    lateral_ax.axhline(metrics["clearance_mm"], color="C2", ls="--", lw=1.0, label="clearance")
    lateral_ax.axhline(metrics["clearance_mm"] + metrics["chamfer_mm"], color="C4", ls="--",
                       lw=1.0, label="clearance + chamfer")
    lateral_ax.set_ylabel("offset (mm)")
    force_ax.plot(t, columns["force_n"][shown], "C3", lw=0.8, label="contact force on the peg")
    force_ax.set_ylabel("force (N)")
    force_ax.set_xlabel("time (s)")
    for ax in (depth_ax, lateral_ax, force_ax):
        ax.axvline(descent_start_s, color="0.5", ls=":", lw=1.0, label="descent starts")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out
