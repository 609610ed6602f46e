"""Motor-shaft resolvers of the 8 joints (Section IV.2: 8096 counts per motor revolution).

| quantity        | unit  | meaning                                            |
|-----------------|-------|----------------------------------------------------|
| q_joint_rad     | rad   | joint angle                                        |
| θ_motor         | rad   | rotor angle N·q (N = 1/r, the gear reduction)      |
| counts          | 1     | floor(θ_motor·8096/2π), multi-turn, signed (int64) |
| resolution_rad  | rad   | one count at the joint, 2π/(8096·N)                |
| offset_counts   | 1     | added to every reading (a zero-position error)     |

``floor`` makes negative angles round down (−0.1 count reads −1), so the count edges
sit at exact multiples of the resolution on both sides of zero. Joints are indexed
0..7 (J1 is 0). Faults: Gaussian noise in counts (seeded, rounded to whole counts)
and a stuck reading per joint.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from dualarm_hil.paper.parameters import N_JOINTS, RESOLVER_COUNTS_PER_REV, reduction

Vector = NDArray[np.float64]
Counts = NDArray[np.int64]

REDUCTION = np.array([reduction(j) for j in range(N_JOINTS)])
#: Counts per joint radian, 8096·N/2π.
COUNTS_PER_JOINT_RAD = RESOLVER_COUNTS_PER_REV * REDUCTION / (2 * math.pi)
#: Joint angle of one count, 2π/(8096·N) (rad).
RESOLUTION_RAD = 2 * math.pi / (RESOLVER_COUNTS_PER_REV * REDUCTION)


class ResolverError(ValueError):
    """A resolver was given a bad value; the message names the field."""


def joint_rad_to_counts(q_joint_rad: Vector) -> Counts:
    """Ideal counts floor(N·q·8096/2π) of 8 joints (no offset, noise or fault)."""
    return np.floor(np.asarray(q_joint_rad, dtype=float) * COUNTS_PER_JOINT_RAD).astype(np.int64)


def counts_to_joint_rad(counts: Counts) -> Vector:
    """Joint angle of the lower edge of each count: counts·2π/(8096·N) (rad)."""
    return np.asarray(counts, dtype=float) * RESOLUTION_RAD


class Resolvers:
    """The 8 resolvers, with optional seeded noise, offsets and stuck faults."""

    def __init__(self, noise_counts_std: float = 0.0, seed: int | None = None) -> None:
        if not (math.isfinite(noise_counts_std) and noise_counts_std >= 0):
            raise ResolverError(
                f"noise_counts_std: expected a finite value >= 0, got {noise_counts_std!r}"
            )
        self.noise_counts_std = float(noise_counts_std)
        self._offset = np.zeros(N_JOINTS, dtype=np.int64)
        self.reset(seed)

    def reset(self, seed: int | None = None) -> None:
        """Re-seed the noise, clear every stuck fault and the last reading (offsets stay)."""
        self._rng = np.random.default_rng(seed)
        self._stuck = np.zeros(N_JOINTS, dtype=bool)
        self._stuck_pending = np.zeros(N_JOINTS, dtype=bool)
        self._stuck_value = np.zeros(N_JOINTS, dtype=np.int64)
        self._any_stuck = False
        self._last: Counts | None = None

    @property
    def resolution_rad(self) -> Vector:
        """Joint angle of one count per joint, 2π/(8096·N) (rad)."""
        return RESOLUTION_RAD.copy()

    @property
    def offset_counts(self) -> Counts:
        """Offset added to each joint's reading (counts)."""
        return self._offset.copy()

    @offset_counts.setter
    def offset_counts(self, value: Counts) -> None:
        offset = np.asarray(value)
        if offset.shape != (N_JOINTS,) or not np.issubdtype(offset.dtype, np.integer):
            raise ResolverError(f"offset_counts: expected {N_JOINTS} integers, got {value!r}")
        self._offset = offset.astype(np.int64)

    @property
    def stuck(self) -> NDArray[np.bool_]:
        """Per joint: the reading is frozen."""
        return self._stuck | self._stuck_pending

    def stick(self, joint: int, value: int | None = None) -> None:
        """Freeze ``joint``'s reading at ``value``, or at its last count if ``value`` is None.

        With no reading yet, the next reading is computed and then held.
        """
        self._check_joint(joint)
        if value is not None:
            self._stuck_value[joint] = int(value)
            self._stuck[joint] = True
        elif self._last is not None:
            self._stuck_value[joint] = self._last[joint]
            self._stuck[joint] = True
        else:
            self._stuck_pending[joint] = True
        self._any_stuck = True

    def unstick(self, joint: int) -> None:
        """Let ``joint``'s reading follow the shaft again."""
        self._check_joint(joint)
        self._stuck[joint] = False
        self._stuck_pending[joint] = False
        self._any_stuck = bool(self._stuck.any() or self._stuck_pending.any())

    def counts(self, q_joint_rad: Vector) -> Counts:
        """Readings of the 8 resolvers at joint angles ``q_joint_rad`` (rad)."""
        q = np.asarray(q_joint_rad, dtype=float)
        if q.shape != (N_JOINTS,) or not math.isfinite(q.sum()):  # a sum of angles: no overflow
            raise ResolverError(
                f"q_joint_rad: expected {N_JOINTS} finite values, got {q_joint_rad!r}"
            )
        reading = joint_rad_to_counts(q) + self._offset
        if self.noise_counts_std > 0:
            # Drawn for every joint on every call, so a fault on one joint leaves the
            # others' noise sequence unchanged.
            noise = np.rint(self._rng.normal(0.0, self.noise_counts_std, N_JOINTS))
            reading = reading + noise.astype(np.int64)
        if self._any_stuck:
            reading = self._stuck_reading(reading)
        self._last = reading
        return reading.copy()

    def _stuck_reading(self, reading: Counts) -> Counts:
        if self._stuck_pending.any():
            self._stuck_value[self._stuck_pending] = reading[self._stuck_pending]
            self._stuck |= self._stuck_pending
            self._stuck_pending[:] = False
        return np.where(self._stuck, self._stuck_value, reading)

    def counts_to_joint_rad(self, counts: Counts) -> Vector:
        """The pure inverse :func:`counts_to_joint_rad` (offsets are not removed)."""
        return counts_to_joint_rad(counts)

    @staticmethod
    def _check_joint(joint: int) -> None:
        if (
            isinstance(joint, bool)
            or not isinstance(joint, (int, np.integer))
            or not 0 <= joint < N_JOINTS
        ):
            raise ResolverError(f"joint: {joint!r} is not an index in 0..{N_JOINTS - 1}")
