"""Recursive Newton–Euler inverse dynamics of the two 4-joint arms, float32, on the target.

The target's own dynamics code for computed torque: built from the paper's parameters
(:mod:`paper.parameters`: Table 1 masses, lengths, inertias; :data:`ARM_GEOMETRY`'s
kinematics and link radius; gravity), never from PyBullet or host code. It is the
*nominal* model: Table 1 values as printed (the plant's +6 % is unknown to it), no
payload, and the reflected rotor inertias N²·Jm (datasheet values) on the diagonal.

Kinematics, the same as the URDF the plant loads (README, modelling section): each arm's
base frame is parallel to the world (z up); joint axes z, y, y, x; joint i+1 sits at
``OFFSETS_M[i]`` in link i's frame; link i's centre of mass is at ``COMS_M[i]``, its
principal inertia ``INERTIAS_KGM2[i]`` (Table 1 across the link, ½·m·r² along it; the
flange's on every axis). Both arms have the same axes, so one set of constants serves
both.

    τ = M(q)·q̈ + h(q, q̇)       (h: Coriolis, centrifugal and gravity torques)

Forward pass (i = 1..4, vectors in link i's frame, R_i = Rot(axis_i, q_i)):
ω_i = R_iᵀω_{i−1} + z_i q̇_i; ω̇_i = R_iᵀω̇_{i−1} + z_i q̈_i + (R_iᵀω_{i−1}) × z_i q̇_i;
a_i = R_iᵀ(a_{i−1} + ω̇_{i−1} × p_i + ω_{i−1} × (ω_{i−1} × p_i)), a_0 = −g;
a_c,i = a_i + ω̇_i × c_i + ω_i × (ω_i × c_i); F_i = m_i a_c,i; N_i = I_i ω̇_i + ω_i × I_i ω_i.
Backward pass: f_i = R_{i+1} f_{i+1} + F_i; n_i = N_i + R_{i+1} n_{i+1} + c_i × F_i
+ p_{i+1} × R_{i+1} f_{i+1}; τ_i = z_i · n_i.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from dualarm_hil.paper.parameters import (
    ARM_GEOMETRY,
    GRAVITY_M_S2,
    JOINTS_PER_ARM,
    N_JOINTS,
    TABLE_1_ARM,
    reflected_rotor_inertia_kgm2,
)

F32 = np.float32
FloatArray = npt.NDArray[np.float32]
ARMS = N_JOINTS // JOINTS_PER_ARM

#: Joint axis index (0 x, 1 y, 2 z) of joints 1..4 of an arm.
AXES = (2, 1, 1, 0)


def _link_constants() -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """(masses (4,), COMs (4, 3), principal inertias (4, 3), offsets to the next joint (4, 3))."""
    masses, coms, inertias, offsets = [], [], [], []
    radius_m = ARM_GEOMETRY.link_radius_m
    for number, row in enumerate(TABLE_1_ARM, start=1):
        along = 0.5 * row.mass_kg * radius_m**2
        across = row.inertia_kgm2
        half = row.length_m / 2
        com: tuple[float, float, float]
        inertia: tuple[float, float, float]
        offset: tuple[float, float, float]
        if number == 1:  # vertical column along z
            com, inertia, offset = (0, 0, half), (across, across, along), (0.0, 0.0, row.length_m)
        elif number == JOINTS_PER_ARM:  # flange: Table 1 inertia on every axis
            com, inertia, offset = (half, 0, 0), (across, across, across), (row.length_m, 0, 0)
        else:
            com, inertia, offset = (half, 0, 0), (along, across, across), (row.length_m, 0, 0)
        masses.append(row.mass_kg)
        coms.append(com)
        inertias.append(inertia)
        offsets.append(offset)
    return (np.array(masses, F32), np.array(coms, F32), np.array(inertias, F32),
            np.array(offsets, F32))


MASSES_KG, COMS_M, INERTIAS_KGM2, OFFSETS_M = _link_constants()
#: Reflected rotor inertia N²·Jm per joint (kg·m²), joints 1..8.
ROTOR_KGM2 = np.array([reflected_rotor_inertia_kgm2(j) for j in range(N_JOINTS)], F32)


Vec = tuple[np.float32, np.float32, np.float32]
#: For a rotation about axis k: the two other axes (i, j) in cyclic order.
_PLANE = {0: (1, 2), 1: (2, 0), 2: (0, 1)}


def _cross(a: Vec, b: Vec) -> Vec:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _add(a: Vec, b: Vec) -> Vec:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _rotate(axis: int, c: np.float32, s: np.float32, v: Vec) -> Vec:
    """Rot(axis, θ)·v with c = cos θ, s = sin θ (pass −s for Rot(axis, θ)ᵀ·v)."""
    i, j = _PLANE[axis]
    out = list(v)
    out[i] = c * v[i] - s * v[j]
    out[j] = s * v[i] + c * v[j]
    return (out[0], out[1], out[2])


def _vec(values: npt.ArrayLike) -> Vec:
    x, y, z = (F32(v) for v in np.asarray(values, dtype=F32))
    return (x, y, z)


class ArmDynamics:
    """The nominal model's inverse dynamics for 8 joints (2 arms), float32 scalars.

    Written as the scalar code a DSP would run (every operation a float32 operation);
    the rotations exploit that each joint turns about one coordinate axis."""

    def __init__(self, gravity_m_s2: float = GRAVITY_M_S2) -> None:
        zero = F32(0.0)
        self._gravity: Vec = (zero, zero, F32(gravity_m_s2))
        self._masses = [F32(m) for m in MASSES_KG]
        self._coms = [_vec(c) for c in COMS_M]
        self._inertias = [_vec(i) for i in INERTIAS_KGM2]
        self._offsets = [(zero, zero, zero)] + [_vec(o) for o in OFFSETS_M[:-1]]
        self._next_offsets = [_vec(o) for o in OFFSETS_M]
        self._rotors = [F32(r) for r in ROTOR_KGM2]
        self._out = np.zeros(N_JOINTS, dtype=F32)

    def inverse_dynamics_nm(
        self, q_rad: npt.ArrayLike, qd_rad_s: npt.ArrayLike, qdd_rad_s2: npt.ArrayLike,
        rotors: bool = True,
    ) -> FloatArray:
        """τ = M(q) q̈ + h(q, q̇) (+ N²·Jm·q̈ with ``rotors``), N·m, (8,) float32
        (the returned array is overwritten by the next call)."""
        q, qd, qdd = (np.asarray(v, dtype=F32).reshape(N_JOINTS) for v in (q_rad, qd_rad_s,
                                                                            qdd_rad_s2))
        for arm in range(ARMS):
            first = arm * JOINTS_PER_ARM
            torques = self._arm(q[first:first + JOINTS_PER_ARM].tolist(),
                                qd[first:first + JOINTS_PER_ARM], qdd[first:first + JOINTS_PER_ARM])
            for i, torque in enumerate(torques):
                joint = first + i
                if rotors:
                    torque = torque + self._rotors[joint] * qdd[joint]
                self._out[joint] = torque
        return self._out

    def _arm(self, q: list[float], qd: FloatArray, qdd: FloatArray) -> list[np.float32]:
        zero = F32(0.0)
        omega: Vec = (zero, zero, zero)
        omega_dot: Vec = (zero, zero, zero)
        accel = self._gravity
        trig, forces, moments = [], [], []
        for i, axis in enumerate(AXES):
            c, s = F32(np.cos(F32(q[i]))), F32(np.sin(F32(q[i])))
            offset = self._offsets[i]
            accel = _add(accel, _add(_cross(omega_dot, offset),
                                     _cross(omega, _cross(omega, offset))))
            accel = _rotate(axis, c, -s, accel)
            omega_in = _rotate(axis, c, -s, omega)
            omega_dot = _rotate(axis, c, -s, omega_dot)
            spin = [zero, zero, zero]
            spin[axis] = qd[i]
            rate = [zero, zero, zero]
            rate[axis] = qdd[i]
            omega = _add(omega_in, (spin[0], spin[1], spin[2]))
            omega_dot = _add(_add(omega_dot, (rate[0], rate[1], rate[2])),
                             _cross(omega_in, (spin[0], spin[1], spin[2])))
            com, inertia, mass = self._coms[i], self._inertias[i], self._masses[i]
            accel_com = _add(accel, _add(_cross(omega_dot, com), _cross(omega, _cross(omega, com))))
            forces.append((mass * accel_com[0], mass * accel_com[1], mass * accel_com[2]))
            momentum = (inertia[0] * omega[0], inertia[1] * omega[1], inertia[2] * omega[2])
            moments.append(_add((inertia[0] * omega_dot[0], inertia[1] * omega_dot[1],
                                 inertia[2] * omega_dot[2]), _cross(omega, momentum)))
            trig.append((c, s))
        f: Vec = (zero, zero, zero)
        n: Vec = (zero, zero, zero)
        torques = [zero] * JOINTS_PER_ARM
        for i in reversed(range(JOINTS_PER_ARM)):
            if i + 1 < JOINTS_PER_ARM:
                c, s = trig[i + 1]
                f = _rotate(AXES[i + 1], c, s, f)
                n = _rotate(AXES[i + 1], c, s, n)
            n = _add(_add(moments[i], n), _add(_cross(self._coms[i], forces[i]),
                                               _cross(self._next_offsets[i], f)))
            f = _add(f, forces[i])
            torques[i] = n[AXES[i]]
        return torques


def rne_ops_per_arm() -> dict[str, int]:
    """Float operations of one arm's RNE as written above (for the cycle budget).

    Per joint, forward: one sin and one cos (counted as a polynomial: 6 fmul + 6 fadd
    each after a 2-op range reduction), three R_iᵀ·v (9 fmul + 6 fadd each), the origin
    acceleration (2 cross products of ω̇, ω with p: 3 crosses = 18 fmul 9 fadd, 2 vector
    adds = 6 fadd), the spin term (a cross with a one-axis vector: 2 fmul 1 fadd, 2 adds),
    the COM acceleration (3 crosses + 2 adds), F = m·a (3 fmul), N = Iω̇ + ω × Iω
    (9 fmul 3 fadd). Backward: two R·v (18 fmul 12 fadd), two crosses (12 fmul 6 fadd),
    three vector adds (9 fadd), and the axis component (a load). Plus the rotor term
    N²Jm·q̈ (1 fmul 1 fadd) per joint.
    """
    sincos = {"fmul": 2 * 6 + 2, "fadd": 2 * 6}
    forward = {"fmul": 3 * 9 + 18 + 2 + 18 + 3 + 9, "fadd": 3 * 6 + 9 + 6 + 3 + 9 + 6 + 3}
    backward = {"fmul": 18 + 12, "fadd": 12 + 6 + 9}
    per_joint = {k: sincos[k] + forward[k] + backward[k] + 1 for k in ("fmul", "fadd")}
    loads = 30  # constants (m, c, I, p, axis) and state per joint
    return {"fmul": 4 * per_joint["fmul"], "fadd": 4 * per_joint["fadd"], "load": 4 * loads,
            "store": 4 * 12, "convert": 0}
