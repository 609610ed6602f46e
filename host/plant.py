"""The dual-arm robot plant: PyBullet, torque-controlled, with reflected rotor inertia.

| quantity              | unit     | where                                    |
|-----------------------|----------|------------------------------------------|
| period_s, substep_s   | s        | control period, one PyBullet step        |
| torque_nm (8,)        | N·m      | joint torque from the drives, held over a sub-step |
| q_rad, qd_rad_s, qdd_rad_s2 (8,) | rad, rad/s, rad/s² | true joint state (:class:`JointState`) |
| payload_kg (2,)       | kg       | point mass at the left / right end effector |
| viscous friction      | N·m·s/rad| per joint, τ_f = −b·q̇                    |
| Coulomb friction      | N·m      | per joint, τ_f = −f·tanh(q̇ / v_c)        |
| reflected inertia     | kg·m²    | N²·Jm per joint (Table 1 N, Table 2 Jm)  |

Reflected rotor inertia (DESIGN.md, "Plant"): PyBullet has no armature, so each
sub-step takes M = calculateMassMatrix(q) and h = calculateInverseDynamics(q, q̇, 0),
solves q̈ = (M + D_r)⁻¹(τ_total − h) with D_r = diag(N²·Jm), and hands PyBullet
τ_total − D_r·q̈ in TORQUE_CONTROL: PyBullet's own q̈ = M⁻¹(τ_total − D_r·q̈ − h)
is then exactly that q̈ (measured: 1e-15 against (M + D_r)⁻¹τ). τ_total = τ +
friction, the friction taken at the sub-step's starting velocity.

Two ways to advance (both solve the rotor term exactly at every evaluation):

* ``step(τ)``: one fixed sub-step of ``period_s / substeps`` (PyBullet's semi-implicit
  Euler), the input checked. ``substeps`` now means only this fixed grid: ``host.sim``,
  the plant tests and the fixed-grid scheme of :mod:`host.plant_accuracy` use it.
* ``advance_to(t_end, τ)``: the event-driven segments of the host loop. A period is cut
  at the arrival of each command (t_k → arrival → t_{k+1}) and each segment is one Heun
  step (explicit trapezoid: q̈ at the start and at the Euler-predicted end, averaged;
  M and h from PyBullet at both). Away from the joint limits the plant updates q and q̇
  itself: PyBullet's step would add nothing (its limit constraint acts only in a step
  that would pass a limit; this body touches nothing), and PyBullet's joints are set to
  the plant's state only before PyBullet steps next. A step that starts or ends within
  ``FREE_LIMIT_MARGIN_RAD`` of a limit, or any step of a world with contacts (host.peg),
  is PyBullet's: driven at half the mean acceleration, its v ← v + h·a, q ← q + h·v
  lands exactly on Heun's position, and the velocity is then set to Heun's
  (``resetJointStatesMultiDof``); when a joint-limit constraint acted inside the step
  PyBullet's own state stands. Both give the same states to rounding (≤ 4e-16 rad over
  2 s; ``test_free_steps_match_pybullets_own_step``). Measured (``host.plant_accuracy``,
  adaptive law, 4 kg, +6 %, command arriving 0.83 ms into each period, 2 s) against a
  reference of ≥ 40 Heun steps per period cut at the exact arrival: 4 fixed Euler
  sub-steps err 7.4e-5 rad max, the two Heun segments 4.8e-6 rad.

Coulomb friction is the smooth ``tanh`` model (no stick phase): a true stick model
of 8 coupled joints needs a complementarity solve per sub-step, and the smooth one
keeps the sub-step work fixed. Choose ``coulomb_velocity_rad_s`` so that the
friction's slope f/v_c stays well below (M_jj + N²·Jm)/substep_s (explicit step).

Joint limits: the URDF's limits, enforced by PyBullet's own joint-limit constraint
(a hard, inelastic stop; PyBullet adds it for every revolute joint of a multibody,
torque control or not). At a stop the constraint impulse acts on the link inertias
only (the rotor term is a torque we add); the reported q̈ is then PyBullet's.
PyBullet also clamps every joint speed at 100 rad/s (btMultiBody's default), far
above what these drives reach.

Payload changes rebuild the PyBullet world (``resetSimulation`` + reload of a URDF
with the new mass, under a new file name) with the joint state carried over:
PyBullet caches its inverse-dynamics model per body and ``changeDynamics`` does not
refresh it (bullet3 issue 4809), so a mass changed in place would leave M and h
stale; ``resetSimulation`` drops that cache. It also caches URDF files by path.
Each plant (and each :class:`RobotModel`) has its own PyBullet client, so several
live in one process.
"""

from __future__ import annotations

import itertools
import math
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import ClassVar, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dualarm_hil.host.disturbance import Disturbance, total_torque_nm
from dualarm_hil.host.payload import PayloadError, check_mass_kg
from dualarm_hil.host.quiet_pybullet import pybullet as p
from dualarm_hil.host.urdf import (
    RobotModelError,
    joint_name,
    payload_link_name,
    urdf_text,
)
from dualarm_hil.paper.parameters import (
    GRAVITY_M_S2,
    INERTIA_UNCERTAINTY,
    N_JOINTS,
    SAMPLING_PERIOD_S,
    joint_limits_rad,
    neutral_pose_rad,
    reflected_rotor_inertia_kgm2,
)

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]


def _vector_solver() -> Callable[[Matrix, Vector], Vector]:
    """x of A·x = b for one (n, n) A and one (n,) b: the LAPACK gufunc that
    ``numpy.linalg.solve`` calls for a vector b, without its ~3 µs of dispatch per call
    (bit-identical results; the host solves 4 per period). ``numpy.linalg.solve`` where the
    gufunc is not there. The plant's M + D_r is positive definite: never singular."""
    try:
        from numpy.linalg import _umath_linalg

        return cast(Callable[[Matrix, Vector], Vector], _umath_linalg.solve1)
    except (ImportError, AttributeError):  # pragma: no cover - other numpy layouts
        return cast(Callable[[Matrix, Vector], Vector], np.linalg.solve)


_solve = _vector_solver()
_flat = itertools.chain.from_iterable

MIN_SUBSTEPS = 4
ZEROS_8 = (0.0,) * N_JOINTS
#: A Heun step keeps PyBullet's velocity (a joint-limit constraint acted) when it is
#: further than this (squared norm, (rad/s)²) from the unconstrained one.
VELOCITY_MATCH_RAD2_S2 = 1e-20
#: Tolerance on q0 outside the joint limits, rad.
LIMIT_TOLERANCE_RAD = 1e-9
#: A Heun step is done without PyBullet's step (:meth:`DualArmPlant._free_at`) only this far
#: inside the joint limits (rad; covers the URDF's decimal limits) ...
FREE_LIMIT_MARGIN_RAD = 1e-6
#: ... and below this speed (rad/s): PyBullet clamps joint speeds at 100 rad/s.
FREE_SPEED_LIMIT_RAD_S = 99.0


@dataclass(frozen=True)
class PlantSnapshot:
    """Where a step began (see :meth:`DualArmPlant.snapshot`)."""

    q_rad: Vector
    qd_rad_s: Vector
    qdd_rad_s2: Vector
    time_s: float
    state: JointState | None
    dynamics: tuple[Matrix, Vector] | None


class PlantError(RobotModelError):
    """A bad plant configuration, input or use."""


def _per_joint(name: str, values: Sequence[float]) -> None:
    if len(values) != N_JOINTS:
        raise PlantError(f"{name} must have {N_JOINTS} values (one per joint), got {len(values)}")
    for j, value in enumerate(values):
        if not (math.isfinite(value) and value >= 0):
            raise PlantError(f"{name}[{j}] must be a finite number >= 0, got {value}")


def _check_payload(arm: int, mass_kg: float) -> None:
    if arm not in (0, 1):
        raise PlantError(f"arm must be 0 (left) or 1 (right), got {arm}")
    try:
        check_mass_kg(mass_kg)  # the one payload rule (host.payload)
    except PayloadError as error:
        raise PlantError(f"payload of arm {arm}: {error}") from None


@dataclass(frozen=True)
class PlantConfig:
    """Plant settings.

    | field                          | unit      | default                 |
    |--------------------------------|-----------|-------------------------|
    | period_s                       | s         | 0.001 (paper's Ts)      |
    | substeps                       | 1         | 4 (≥ 4), fixed grid of ``step`` |
    | uncertainty_factor             | 1         | 1.06 (paper's +6 %)     |
    | payload_kg                     | kg        | (0, 0), left and right  |
    | viscous_friction_nm_s_per_rad  | N·m·s/rad | 0 on every joint (off)  |
    | coulomb_friction_nm            | N·m       | 0 on every joint (off)  |
    | coulomb_velocity_rad_s         | rad/s     | 0.01, tanh velocity scale |
    | gravity                        | —         | on (9.81 m/s², −z)      |
    | gui                            | —         | off (PyBullet DIRECT)   |
    """

    period_s: float = SAMPLING_PERIOD_S
    substeps: int = MIN_SUBSTEPS
    uncertainty_factor: float = 1.0 + INERTIA_UNCERTAINTY
    payload_kg: tuple[float, float] = (0.0, 0.0)
    viscous_friction_nm_s_per_rad: tuple[float, ...] = field(default=ZEROS_8)
    coulomb_friction_nm: tuple[float, ...] = field(default=ZEROS_8)
    coulomb_velocity_rad_s: float = 0.01
    gravity: bool = True
    gui: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.period_s) and self.period_s > 0):
            raise PlantError(f"period_s must be a finite time > 0 s, got {self.period_s}")
        if not isinstance(self.substeps, int) or self.substeps < MIN_SUBSTEPS:
            raise PlantError(f"substeps must be an integer >= {MIN_SUBSTEPS}, got {self.substeps}")
        if not (math.isfinite(self.uncertainty_factor) and self.uncertainty_factor > 0):
            raise PlantError(
                f"uncertainty_factor must be a finite number > 0, got {self.uncertainty_factor}"
            )
        if len(self.payload_kg) != 2:
            raise PlantError(f"payload_kg must have 2 values (left, right), got {self.payload_kg}")
        for arm, mass_kg in enumerate(self.payload_kg):
            _check_payload(arm, mass_kg)
        _per_joint("viscous_friction_nm_s_per_rad", self.viscous_friction_nm_s_per_rad)
        _per_joint("coulomb_friction_nm", self.coulomb_friction_nm)
        if not (math.isfinite(self.coulomb_velocity_rad_s) and self.coulomb_velocity_rad_s > 0):
            raise PlantError(
                f"coulomb_velocity_rad_s must be a finite speed > 0 rad/s, "
                f"got {self.coulomb_velocity_rad_s}"
            )

    @property
    def substep_s(self) -> float:
        """Length of one PyBullet step, s."""
        return self.period_s / self.substeps


@dataclass(frozen=True)
class JointState:
    """True joint state after a sub-step (float64 arrays of 8).

    | field      | unit   |
    |------------|--------|
    | t_s        | s      |
    | q_rad      | rad    |
    | qd_rad_s   | rad/s  |
    | qdd_rad_s2 | rad/s² (the sub-step's (q̇⁺ − q̇)/substep_s; 0 after reset) |
    """

    t_s: float
    q_rad: Vector
    qd_rad_s: Vector
    qdd_rad_s2: Vector


def _vector8(name: str, values: ArrayLike) -> Vector:
    vector = np.asarray(values, dtype=np.float64)
    if vector.shape != (N_JOINTS,):
        raise PlantError(f"{name} must be {N_JOINTS} numbers, got shape {vector.shape}")
    if not np.all(np.isfinite(vector)):
        raise PlantError(f"{name} must be finite, got {vector.tolist()}")
    return vector


def reflected_inertia_kgm2() -> Vector:
    """N²·Jm of the 8 joints, kg·m²."""
    return np.array([reflected_rotor_inertia_kgm2(j) for j in range(N_JOINTS)])


class RobotModel:
    """The robot as a PyBullet body in its own physics client (dynamics queries).

    | method                      | returns                                   |
    |-----------------------------|-------------------------------------------|
    | mass_matrix(q)              | M(q), 8×8 kg·m², links and payload, no rotors |
    | inverse_dynamics_nm(q,q̇,q̈)  | τ = M q̈ + h(q, q̇) incl. gravity, N·m     |
    | gravity_torque_nm(q)        | G(q): the torque that holds the arm still |

    Used by the plant for its own body, and on its own (uncertainty 1.0) as the
    nominal model of model-based code.
    """

    def __init__(
        self,
        uncertainty_factor: float = 1.0,
        payload_kg: tuple[float, float] = (0.0, 0.0),
        gravity: bool = True,
        gui: bool = False,
    ) -> None:
        self.uncertainty_factor = uncertainty_factor
        self.gravity = gravity
        self._payload_kg = (float(payload_kg[0]), float(payload_kg[1]))
        self._directory = tempfile.TemporaryDirectory(prefix="dualarm-urdf-")
        self.client_id: int = p.connect(p.GUI if gui else p.DIRECT)
        self.body_id = -1
        self.joint_indices: list[int] = []
        self.payload_link_indices: list[int] = []
        self._load_count = 0
        self.load()

    # ------------------------------------------------------------------ world
    def load(self) -> None:
        """(Re)build the world: one fixed-base robot with the current payloads."""
        # A new file name for every load: PyBullet caches URDF files by path, so a
        # rewritten file under the same name would load the old masses.
        self._load_count += 1
        path = Path(self._directory.name) / f"dualarm-{self._load_count}.urdf"
        path.write_text(self.urdf())
        p.resetSimulation(physicsClientId=self.client_id)
        p.setGravity(0, 0, -GRAVITY_M_S2 if self.gravity else 0.0, physicsClientId=self.client_id)
        self.body_id = p.loadURDF(
            str(path),
            useFixedBase=True,
            flags=self.urdf_flags(),
            physicsClientId=self.client_id,
        )
        path.unlink()
        self._index_joints()
        self.load_extras()
        if not self.touches_world:
            self._skip_collision_detection()

    def urdf(self) -> str:
        """The robot's URDF text (a world with tools overrides it, host.peg)."""
        return urdf_text(self.uncertainty_factor, self._payload_kg)

    def urdf_flags(self) -> int:
        """loadURDF flags: the file's inertias (else PyBullet recomputes them)."""
        return int(p.URDF_USE_INERTIA_FROM_FILE)

    def load_extras(self) -> None:
        """Bodies beside the robot, after every (re)load: none here (host.peg adds some)."""

    #: Bodies the robot can touch are in the world (host.peg); else its links take part in
    #: no collision detection: self-collision is off and there is nothing else, so only
    #: PyBullet's broadphase work goes (~3 µs of a ~10 µs step; the steps are bit-identical).
    touches_world: ClassVar[bool] = False

    def _skip_collision_detection(self) -> None:
        client = self.client_id
        for link in range(-1, p.getNumJoints(self.body_id, physicsClientId=client)):
            p.setCollisionFilterGroupMask(self.body_id, link, 0, 0, physicsClientId=client)

    def _index_joints(self) -> None:
        names = {}
        for index in range(p.getNumJoints(self.body_id, physicsClientId=self.client_id)):
            info = p.getJointInfo(self.body_id, index, physicsClientId=self.client_id)
            names[info[1].decode()] = (index, info[2], info[12].decode())
        self.joint_indices = [names[joint_name(j)][0] for j in range(N_JOINTS)]
        # PyBullet's DOF order (mass matrix, inverse dynamics) is the joint-index
        # order of the movable joints: it must be j1..j8.
        movable = sorted(i for i, kind, _ in names.values() if kind != p.JOINT_FIXED)
        if movable != self.joint_indices:
            raise PlantError(f"URDF joint order {movable} is not j1..j8 {self.joint_indices}")
        by_child = {child: index for index, _, child in names.values()}
        self.payload_link_indices = [by_child[payload_link_name(arm)] for arm in (0, 1)]

    @property
    def payload_kg(self) -> tuple[float, float]:
        """Point masses at the left and right end effectors, kg."""
        return self._payload_kg

    def set_payload_kg(self, payload_kg: tuple[float, float]) -> None:
        """Change the payloads and rebuild the world (joint state is NOT kept)."""
        for arm, mass_kg in enumerate(payload_kg):
            _check_payload(arm, mass_kg)
        self._payload_kg = (float(payload_kg[0]), float(payload_kg[1]))
        self.load()

    # -------------------------------------------------------------- dynamics
    def mass_matrix(self, q_rad: ArrayLike) -> Matrix:
        """M(q), 8×8 kg·m² (links and payloads; no rotor inertia)."""
        q = _vector8("q_rad", q_rad).tolist()
        return np.array(p.calculateMassMatrix(self.body_id, q, physicsClientId=self.client_id))

    def inverse_dynamics_nm(
        self, q_rad: ArrayLike, qd_rad_s: ArrayLike, qdd_rad_s2: ArrayLike
    ) -> Vector:
        """τ = M(q) q̈ + h(q, q̇) (Coriolis, centrifugal and gravity), N·m; no rotors."""
        q = _vector8("q_rad", q_rad).tolist()
        qd = _vector8("qd_rad_s", qd_rad_s).tolist()
        qdd = _vector8("qdd_rad_s2", qdd_rad_s2).tolist()
        return np.array(
            p.calculateInverseDynamics(self.body_id, q, qd, qdd, physicsClientId=self.client_id)
        )

    def gravity_torque_nm(self, q_rad: ArrayLike) -> Vector:
        """G(q), N·m: the joint torque that holds the arm still at q (τ = G at rest)."""
        return self.inverse_dynamics_nm(q_rad, ZEROS_8, ZEROS_8)

    # --------------------------------------------------------------- closing
    def close(self) -> None:
        """Disconnect the PyBullet client and remove the URDF file (idempotent)."""
        if self.client_id >= 0:
            p.disconnect(physicsClientId=self.client_id)
            self.client_id = -1
        self._directory.cleanup()

    def __enter__(self) -> RobotModel:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()


class DualArmPlant:
    """The 8-joint plant, Gymnasium-like: ``reset`` then ``step`` per sub-step, or
    ``advance_to`` per event-driven segment.

    ``step(torque_nm)`` advances ONE sub-step (``config.substep_s``) with the
    joint torques held, and returns the true :class:`JointState`; ``advance_to(t, τ)``
    integrates to the exact time ``t`` (Heun, see the module doc). The plant has
    no random part: ``reset(seed)`` records the seed, and the same seed, start
    and torques give bit-identical states. ``reset`` rebuilds the world with the
    configured payloads; :meth:`attach_payload` / :meth:`release_payload` change
    them at run time, keeping the joint state.
    """

    def __init__(self, config: PlantConfig | None = None) -> None:
        self.config = config or PlantConfig()
        self.model = self._make_model()
        self._client = self.model.client_id
        self._reflected_kgm2 = reflected_inertia_kgm2()
        self._rotor_matrix_kgm2 = np.diag(self._reflected_kgm2)
        self._viscous = np.array(self.config.viscous_friction_nm_s_per_rad, dtype=np.float64)
        self._coulomb = np.array(self.config.coulomb_friction_nm, dtype=np.float64)
        self._has_friction = bool(np.any(self._viscous) or np.any(self._coulomb))
        self._zeros_list = list(ZEROS_8)
        self._pybullet_dt_s = self.config.substep_s
        self.seed: int | None = None
        self._time_s = 0.0
        self._state: JointState | None = None
        #: External disturbances (host.disturbance), added to the drives' torque.
        self.disturbances: list[Disturbance] = []
        self._dynamics_now: tuple[Matrix, Vector] | None = None  # M, h at the state: prepare_step
        self._touches_world = self.model.touches_world
        limits_rad = [joint_limits_rad(j) for j in range(N_JOINTS)]
        self._free_lower_rad = [lower + FREE_LIMIT_MARGIN_RAD for lower, _ in limits_rad]
        self._free_upper_rad = [upper - FREE_LIMIT_MARGIN_RAD for _, upper in limits_rad]
        self._free_from_here = False
        self._pybullet_at_state = True  # PyBullet's joints are where the plant is
        self._reset_world(np.array(neutral_pose_rad()), np.zeros(N_JOINTS))

    # ------------------------------------------------------------------ world
    def _make_model(self) -> RobotModel:
        """The PyBullet world of the plant (a subclass may add tools and bodies)."""
        return RobotModel(self.config.uncertainty_factor, self.config.payload_kg,
                          self.config.gravity, self.config.gui)

    def _configure_world(self) -> None:
        """Time step, default motors off, damping zeroed (after every (re)load)."""
        client, body, joints = self._client, self.model.body_id, self.model.joint_indices
        p.setTimeStep(self.config.substep_s, physicsClientId=client)
        self._pybullet_dt_s = self.config.substep_s
        p.setJointMotorControlArray(
            body, joints, p.VELOCITY_CONTROL, forces=list(ZEROS_8), physicsClientId=client
        )
        for link in range(-1, p.getNumJoints(body, physicsClientId=client)):
            p.changeDynamics(
                body, link, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0,
                physicsClientId=client,
            )

    def _reset_world(self, q_rad: Vector, qd_rad_s: Vector, qdd_rad_s2: Vector | None = None,
                     ) -> None:
        """Configure the (re)loaded world and put the joints at (q, q̇); time unchanged."""
        self._configure_world()
        for joint, q, qd in zip(self.model.joint_indices, q_rad, qd_rad_s, strict=True):
            p.resetJointState(
                self.model.body_id, joint, float(q), float(qd), physicsClientId=self._client
            )
        self._pybullet_at_state = True
        qdd = np.zeros(N_JOINTS) if qdd_rad_s2 is None else qdd_rad_s2
        self._commit(q_rad.copy(), qd_rad_s.copy(), qdd, self._time_s)

    def reset(self, seed: int | None = None, q0_rad: ArrayLike | None = None) -> JointState:
        """Rebuild the world at q0 (default: the neutral pose) at rest, t = 0."""
        q0 = _vector8("q0_rad", neutral_pose_rad() if q0_rad is None else q0_rad)
        for j, q in enumerate(q0):
            lower, upper = joint_limits_rad(j)
            if not lower - LIMIT_TOLERANCE_RAD <= q <= upper + LIMIT_TOLERANCE_RAD:
                raise PlantError(
                    f"q0_rad[{j}] = {q} is outside the joint limits [{lower}, {upper}] rad"
                )
        self.seed = seed
        self._time_s = 0.0
        self.model.set_payload_kg(self.config.payload_kg)
        self._reset_world(q0, np.zeros(N_JOINTS))
        return self.state

    # ------------------------------------------------------------------ step
    @property
    def time_s(self) -> float:
        """Simulated time since reset, s."""
        return self._time_s

    @property
    def state(self) -> JointState:
        """The last joint state (built once per step, on demand; arrays not shared)."""
        if self._state is None:
            self._state = JointState(self._time_s, self._q, self._qd, self._qdd)
        return self._state

    @property
    def q_rad(self) -> Vector:
        """Joint angles now, rad (read only: the plant replaces, never mutates, it)."""
        return self._q

    @property
    def qd_rad_s(self) -> Vector:
        """Joint velocities now, rad/s (read only, like :attr:`q_rad`)."""
        return self._qd

    def friction_torque_nm(self, qd_rad_s: Vector) -> Vector:
        """Viscous −b·q̇ plus smooth Coulomb −f·tanh(q̇/v_c), N·m."""
        return -self._viscous * qd_rad_s - self._coulomb * np.tanh(
            qd_rad_s / self.config.coulomb_velocity_rad_s
        )

    def step(self, torque_nm: ArrayLike) -> JointState:
        """Advance one fixed sub-step (``config.substep_s``, semi-implicit Euler, PyBullet's
        own step) with ``torque_nm`` (8 joint torques, N·m) held; the input is checked."""
        torque = _vector8("torque_nm", torque_nm)
        if self._has_friction:
            torque = torque + self.friction_torque_nm(self._qd)
        if self.disturbances:
            torque = torque + total_torque_nm(self.disturbances, self._time_s, self._q)
        h = self.config.substep_s
        mass, bias = self._dynamics_at_start()
        qdd = _solve(mass + self._rotor_matrix_kgm2, torque - bias)
        self._sync_pybullet()
        self._pybullet_step(h, torque - self._reflected_kgm2 * qdd)
        q, qd = self._read_joints()
        self._commit(q, qd, (qd - self._qd) / h, self._time_s + h)
        return self.state

    def advance_to(self, end_time_s: float, torque_nm: Vector, steps: int = 1) -> None:
        """Integrate from now to ``end_time_s`` with ``torque_nm`` held: ``steps`` equal
        Heun steps (see :data:`SEGMENT_SCHEME`). The hot path: the caller hands a
        checked float64 (8,) torque (the drives' output); nothing is validated here."""
        start_s = self._time_s
        for i in range(1, steps + 1):
            stop_s = end_time_s if i == steps else start_s + (end_time_s - start_s) * i / steps
            h = stop_s - self._time_s
            if h > 0.0:
                torque = torque_nm
                if self.disturbances:
                    torque = torque + total_torque_nm(self.disturbances, self._time_s, self._q)
                self._heun_step(h, torque, stop_s)

    def prepare_step(self) -> None:
        """Evaluate M and h at the present state ahead of the next step, which then starts
        from them (the host calls this while it waits for the target's reply: M and h at
        t_k do not depend on the command). The results are bit-identical either way."""
        if self._dynamics_now is None:
            self._dynamics_now = self._dynamics(self._q_list, self._qd_list)

    #: The world can be put back exactly where a step began (:meth:`snapshot`,
    #: :meth:`rewind`): no contacts (whose solver carries state between steps), no
    #: per-step records.
    rewindable: bool = True

    def snapshot(self) -> PlantSnapshot:
        """The state now, for :meth:`rewind` (arrays are replaced, never mutated: no copies)."""
        return PlantSnapshot(self._q, self._qd, self._qdd, self._time_s, self._state,
                             self._dynamics_now)

    def rewind(self, snapshot: PlantSnapshot) -> None:
        """Put the plant back at ``snapshot`` (taken since the last reset or payload change):
        everything the next step starts from, bit for bit (PyBullet's joints are set when
        PyBullet steps next)."""
        self._commit(snapshot.q_rad, snapshot.qd_rad_s, snapshot.qdd_rad_s2, snapshot.time_s)
        self._pybullet_at_state = False  # set when PyBullet steps next
        self._state, self._dynamics_now = snapshot.state, snapshot.dynamics

    def _dynamics_at_start(self) -> tuple[Matrix, Vector]:
        ready = self._dynamics_now
        return ready if ready is not None else self._dynamics(self._q_list, self._qd_list)

    def _heun_step(self, h: float, torque: Vector, stop_s: float) -> None:
        q0, v0 = self._q, self._qd
        mass0, bias0 = self._dynamics_at_start()
        a0 = self._acceleration(mass0, bias0, torque, v0)
        v_pred = v0 + h * a0
        mass1, bias1 = self._dynamics((q0 + h * v0).tolist(), v_pred.tolist())
        a_half = 0.25 * (a0 + self._acceleration(mass1, bias1, torque, v_pred))
        v_mid = v0 + h * a_half  # Heun: q1 = q0 + h·(v0 + v1)/2 = q0 + h·v_mid
        q, qd = q0 + h * v_mid, v0 + (2.0 * h) * a_half
        q_list, qd_list = q.tolist(), qd.tolist()
        if self._free_from_here and self._free_at(q_list, qd_list):
            self._pybullet_at_state = False  # PyBullet's joints follow when it steps next
            self._commit(q, qd, (qd - v0) / h, stop_s, (q_list, qd_list, True))
            return
        # PyBullet steps: its joint-limit constraint and its contacts act
        q, qd = self._pybullet_heun(h, mass0 @ a_half + bias0, v_mid, qd)
        self._commit(q, qd, (qd - v0) / h, stop_s)

    def _free_at(self, q_list: list[float], qd_list: list[float]) -> bool:
        """A state from which, and to which, a Heun step needs nothing of PyBullet's own step:
        no world to touch, inside the joint limits (PyBullet's limit constraint acts only in
        a step that would pass one), below PyBullet's speed clamp. Heun's mid-step speed
        lies between the start's and the end's."""
        if self._touches_world:
            return False
        speed = FREE_SPEED_LIMIT_RAD_S
        return all(lower < q < upper and -speed < qd < speed for q, qd, lower, upper
                   in zip(q_list, qd_list, self._free_lower_rad, self._free_upper_rad,
                              strict=True))

    def _pybullet_heun(self, h: float, applied_nm: Vector, v_mid: Vector,
                       v1: Vector) -> tuple[Vector, Vector]:
        """The Heun step done by PyBullet: driven at a_mean/2 its v ← v + h·a, q ← q + h·v
        lands on Heun's position; its velocity is then set to Heun's, unless a joint-limit
        constraint or a contact acted in the step (then PyBullet's state stands)."""
        self._sync_pybullet()
        self._pybullet_step(h, applied_nm)
        q, qd_half = self._read_joints()
        off = qd_half - v_mid
        if float(off @ off) > VELOCITY_MATCH_RAD2_S2:
            return q, qd_half  # PyBullet's joints are at its own state
        self._set_joints(q, v1)
        return q, v1

    def _sync_pybullet(self) -> None:
        """PyBullet's joints put where the plant is (they lag after free steps)."""
        if not self._pybullet_at_state:
            self._set_joints(self._q, self._qd)

    def _set_joints(self, q_rad: Vector, qd_rad_s: Vector) -> None:
        """PyBullet's joint positions and velocities set to ``q_rad``, ``qd_rad_s``."""
        p.resetJointStatesMultiDof(
            self.model.body_id, self.model.joint_indices, q_rad.reshape(N_JOINTS, 1).tolist(),
            targetVelocities=qd_rad_s.reshape(N_JOINTS, 1).tolist(), physicsClientId=self._client,
        )
        self._pybullet_at_state = True

    def _acceleration(self, mass: Matrix, bias: Vector, torque: Vector, qd: Vector) -> Vector:
        """q̈ = (M + D_r)⁻¹(τ + τ_friction(q̇) − h): the exact rotor-inertia solve."""
        if self._has_friction:
            torque = torque + self.friction_torque_nm(qd)
        return _solve(mass + self._rotor_matrix_kgm2, torque - bias)

    def _dynamics(self, q_list: list[float], qd_list: list[float]) -> tuple[Matrix, Vector]:
        body, client = self.model.body_id, self._client
        mass = np.fromiter(_flat(p.calculateMassMatrix(body, q_list, physicsClientId=client)),
                           float, N_JOINTS * N_JOINTS).reshape(N_JOINTS, N_JOINTS)
        bias = np.array(p.calculateInverseDynamics(body, q_list, qd_list, self._zeros_list,
                                                   physicsClientId=client))
        return mass, bias

    def _pybullet_step(self, h: float, applied_nm: Vector) -> None:
        client = self._client
        if h != self._pybullet_dt_s:
            p.setTimeStep(h, physicsClientId=client)
            self._pybullet_dt_s = h
        p.setJointMotorControlArray(self.model.body_id, self.model.joint_indices,
                                    p.TORQUE_CONTROL, forces=applied_nm.tolist(),
                                    physicsClientId=client)
        p.stepSimulation(physicsClientId=client)

    def _read_joints(self) -> tuple[Vector, Vector]:
        states = p.getJointStates(self.model.body_id, self.model.joint_indices,
                                  physicsClientId=self._client)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def _commit(self, q: Vector, qd: Vector, qdd: Vector, time_s: float,
                known: tuple[list[float], list[float], bool] | None = None) -> None:
        """The new state; ``known``: ``q`` and ``qd`` as lists and :meth:`_free_at` of them,
        when the caller has them."""
        self._q, self._qd, self._qdd, self._time_s = q, qd, qdd, time_s
        if known is None:
            self._q_list, self._qd_list = q.tolist(), qd.tolist()
            self._free_from_here = self._free_at(self._q_list, self._qd_list)
        else:
            self._q_list, self._qd_list, self._free_from_here = known
        self._state = None
        self._dynamics_now = None

    # --------------------------------------------------------------- payload
    @property
    def payload_kg(self) -> tuple[float, float]:
        """Point masses now at the left and right end effectors, kg."""
        return self.model.payload_kg

    def attach_payload(self, arm: int, mass_kg: float) -> None:
        """Put a point mass of ``mass_kg`` at the end effector of arm 0 or 1."""
        _check_payload(arm, mass_kg)
        payload = list(self.model.payload_kg)
        payload[arm] = float(mass_kg)
        state = self.state
        self.model.set_payload_kg((payload[0], payload[1]))
        self._reset_world(self._q, self._qd, self._qdd)
        self._state = state  # same state, same time: only the world was rebuilt

    def release_payload(self, arm: int) -> None:
        """Remove the payload of arm 0 or 1."""
        self.attach_payload(arm, 0.0)

    # -------------------------------------------------------------- dynamics
    @property
    def reflected_inertia_kgm2(self) -> Vector:
        """N²·Jm of the 8 joints, kg·m² (nominal motor datasheet values)."""
        return self._reflected_kgm2.copy()

    def mass_matrix(self, q_rad: ArrayLike) -> Matrix:
        """M(q) of the plant's true links and current payloads, 8×8 kg·m², no rotors."""
        return self.model.mass_matrix(q_rad)

    def gravity_torque_nm(self, q_rad: ArrayLike) -> Vector:
        """G(q) of the plant (current payloads), N·m: the torque that holds it still."""
        return self.model.gravity_torque_nm(q_rad)

    # --------------------------------------------------------------- closing
    def close(self) -> None:
        """Release the PyBullet client (idempotent)."""
        self.model.close()

    def __enter__(self) -> DualArmPlant:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()
