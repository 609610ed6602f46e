"""Pose repeatability after ISO 9283 (§7.2.2): the paper's "repeating precision tasks".

Each arm goes ``cycles`` times from a fixed start pose to a commanded pose and back,
dwelling at both to settle; the pose attained at the end of each dwell at the
commanded pose is measured (forward kinematics of the TRUE joint angles, the way a
laser tracker sees the hand, not the resolvers). From the n attained positions
(x_j, y_j, z_j) ISO 9283 defines

| quantity                 | formula                                              |
|--------------------------|------------------------------------------------------|
| barycentre (x̄, ȳ, z̄)    | mean of the attained positions                       |
| l_j                      | √((x_j − x̄)² + (y_j − ȳ)² + (z_j − z̄)²)             |
| l̄                        | mean of l_j                                          |
| S_l                      | √(Σ (l_j − l̄)² / (n − 1))                           |
| RP_l (pose repeatability)| l̄ + 3·S_l                                            |
| AP_p (pose accuracy)     | distance from the barycentre to the commanded position |
| RP_a, RP_b, RP_c         | ±3·S_a, ±3·S_b, ±3·S_c (S: sample std of the angles a, b, c) |

Angles a, b, c are the components of the rotation vector of R_c⊤·R_j (attained
relative to commanded orientation): for the sub-degree spreads met here they are
the angles about x, y and z that ISO 9283 names.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dualarm_hil.host import kinematics
from dualarm_hil.host.telemetry import Telemetry
from dualarm_hil.host.trajectories import (
    MIRROR_SIGNS,
    PiecewisePolynomial,
    TrajectoryError,
    neutral_rad,
    quintic_sequence_pieces,
)
from dualarm_hil.paper.parameters import JOINTS_PER_ARM

Vector = NDArray[np.float64]
M_TO_MM = 1e3
ARM_NAMES = ("left", "right")


@dataclass(frozen=True)
class PoseRepeatability:
    """ISO 9283 pose repeatability and accuracy of one pose (mm, mrad)."""

    n: int
    barycentre_mm: tuple[float, float, float]
    l_mean_mm: float
    s_l_mm: float
    rp_mm: float
    ap_mm: float | None
    s_abc_mrad: tuple[float, float, float] | None
    rp_abc_mrad: tuple[float, float, float] | None

    def as_dict(self) -> dict[str, Any]:
        """For summary.json."""
        return asdict(self)


def pose_repeatability(positions_mm: ArrayLike, commanded_mm: ArrayLike | None = None,
                       angles_mrad: ArrayLike | None = None) -> PoseRepeatability:
    """ISO 9283 RP_l = l̄ + 3·S_l (and AP_p, RP_a/b/c) of n ≥ 2 attained poses."""
    points = np.asarray(positions_mm, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < 2:
        raise ValueError(f"positions_mm: need n >= 2 rows of (x, y, z), got shape {points.shape}")
    barycentre = points.mean(axis=0)
    distances = np.linalg.norm(points - barycentre, axis=1)
    l_mean = float(distances.mean())
    s_l = float(distances.std(ddof=1))
    ap = None
    if commanded_mm is not None:
        ap = float(np.linalg.norm(barycentre - np.asarray(commanded_mm, dtype=float)))
    s_abc = rp_abc = None
    if angles_mrad is not None:
        angles = np.asarray(angles_mrad, dtype=float)
        std = angles.std(axis=0, ddof=1)
        s_abc = (float(std[0]), float(std[1]), float(std[2]))
        rp_abc = (3 * s_abc[0], 3 * s_abc[1], 3 * s_abc[2])
    x, y, z = (float(v) for v in barycentre)
    return PoseRepeatability(len(points), (x, y, z), l_mean, s_l, l_mean + 3 * s_l, ap,
                             s_abc, rp_abc)


def rotation_vector(rotation: NDArray[np.float64]) -> Vector:
    """Axis·angle (rad) of a 3×3 rotation matrix (angle < π)."""
    cos_angle = min(1.0, max(-1.0, (float(np.trace(rotation)) - 1.0) / 2.0))
    angle = math.acos(cos_angle)
    skew = np.array([rotation[2, 1] - rotation[1, 2], rotation[0, 2] - rotation[2, 0],
                     rotation[1, 0] - rotation[0, 1]])
    if angle < 1e-9:
        return skew / 2.0
    return skew * (angle / (2.0 * math.sin(angle)))


def hand_pose(q_arm_rad: Vector, arm: int) -> tuple[Vector, NDArray[np.float64]]:
    """World position (m) and orientation (3×3) of the hand of ``arm``."""
    frame = kinematics.link_frames(q_arm_rad, arm)[-1]
    return frame[:3, 3].copy(), frame[:3, :3].copy()


# --------------------------------------------------------------------- the cycles
@dataclass(frozen=True)
class RepeatabilityCycles:
    """Start pose → commanded pose → start, ``cycles`` times (quintic, rest to rest).

    Timing: ``settle_s`` at the start pose, then per cycle ``move_s`` out, ``dwell_s``
    at the commanded pose (the pose is measured at its end), ``move_s`` back and
    ``dwell_s`` at the start pose. The commanded pose is the neutral hand position
    moved by ``offset_mm`` (left arm; the right arm mirrors it), through the IK.
    """

    cycles: int = 30
    move_s: float = 0.55
    dwell_s: float = 0.3
    settle_s: float = 0.5
    offset_mm: tuple[float, float, float] = (-20.0, -15.0, 20.0)

    def __post_init__(self) -> None:
        if not 2 <= self.cycles <= 1000:
            raise TrajectoryError(f"cycles: {self.cycles} is out of range [2, 1000]")
        for name in ("move_s", "dwell_s", "settle_s"):
            if not 0.05 <= getattr(self, name) <= 60.0:
                raise TrajectoryError(f"{name}: {getattr(self, name)} is out of range [0.05, 60]")

    @property
    def cycle_s(self) -> float:
        """One start → commanded → start cycle, s."""
        return 2 * (self.move_s + self.dwell_s)

    @property
    def duration_s(self) -> float:
        """The whole test, s."""
        return self.settle_s + self.cycles * self.cycle_s

    def measure_times_s(self) -> list[float]:
        """End of each dwell at the commanded pose (the measurement instants), s."""
        return [self.settle_s + k * self.cycle_s + self.move_s + self.dwell_s
                for k in range(self.cycles)]

    def commanded_position_m(self, arm: int) -> Vector:
        """Commanded hand position of ``arm`` (world, m)."""
        left = (kinematics.end_effector_position_m(neutral_rad()[:JOINTS_PER_ARM], 0)
                + np.asarray(self.offset_mm) / M_TO_MM)
        if arm == 0:
            return left
        return left * np.array([1.0, -1.0, 1.0])

    def commanded_joints_rad(self) -> Vector:
        """The commanded pose of all 8 joints (left through the IK, right mirrored)."""
        try:
            left = kinematics.inverse_kinematics_rad(self.commanded_position_m(0), arm=0)
        except kinematics.UnreachableError as error:
            raise TrajectoryError(f"offset_mm: {error}") from error
        signs = np.array(MIRROR_SIGNS)
        neutral = neutral_rad()
        right = neutral[JOINTS_PER_ARM:] + signs * (left - neutral[:JOINTS_PER_ARM])
        return np.concatenate([left, right])

    def trajectory(self) -> PiecewisePolynomial:
        """The joint reference of the whole test."""
        start, target = neutral_rad(), self.commanded_joints_rad()
        times = [0.0, self.settle_s]
        for k in range(self.cycles):
            t0 = self.settle_s + k * self.cycle_s
            times += [t0 + self.move_s, t0 + self.move_s + self.dwell_s,
                      t0 + 2 * self.move_s + self.dwell_s, t0 + self.cycle_s]
        pieces = []
        for j in range(len(start)):
            values = [start[j], start[j]] + [target[j], target[j], start[j], start[j]] * self.cycles
            pieces.append(quintic_sequence_pieces(values, times))
        return PiecewisePolynomial(pieces, start)


def attained_poses(telemetry: Telemetry, test: RepeatabilityCycles,
                   arm: int) -> tuple[Vector, Vector]:
    """Attained positions (mm) and angles a, b, c (mrad) at the measurement instants
    that the run reached."""
    t = telemetry.column("t_s")
    q = telemetry.joints("q")
    columns = slice(arm * JOINTS_PER_ARM, (arm + 1) * JOINTS_PER_ARM)
    _, commanded_rotation = hand_pose(test.commanded_joints_rad()[columns], arm)
    positions, angles = [], []
    for instant in test.measure_times_s():
        row = int(np.searchsorted(t, instant - 1e-9)) - 1  # the last tick of the dwell
        if row < 0 or instant > t[-1] + 1e-9:
            break
        position, rotation = hand_pose(q[row, columns], arm)
        positions.append(position * M_TO_MM)
        angles.append(rotation_vector(commanded_rotation.T @ rotation) * 1e3)
    return np.array(positions).reshape(-1, 3), np.array(angles).reshape(-1, 3)


def repeatability_summary(telemetry: Telemetry, test: RepeatabilityCycles) -> dict[str, Any]:
    """summary.json's ``repeatability``: per arm, ISO 9283 figures of the cycles run."""
    result: dict[str, Any] = {"cycles_commanded": test.cycles}
    for arm, name in enumerate(ARM_NAMES):
        positions, angles = attained_poses(telemetry, test, arm)
        if len(positions) < 2:
            result[name] = None
            continue
        commanded = test.commanded_position_m(arm) * M_TO_MM
        result[name] = pose_repeatability(positions, commanded, angles).as_dict()
        result[name]["attained_mm"] = positions.tolist()
        result[name]["commanded_mm"] = commanded.tolist()
    return result


def plot_repeatability(summary: dict[str, Any], path: Path, title: str) -> Path | None:
    """Attained positions around their barycentre, per arm, with the RP circle."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    arms: list[tuple[str, dict[str, Any]]] = [
        (name, summary[name]) for name in ARM_NAMES if summary.get(name)]
    if not arms:
        return None
    largest_mm = max(figures["rp_mm"] for _, figures in arms)
    scale, unit = (1.0, "mm") if largest_mm >= 1.0 else (1e3, "µm")
    fig, axes = plt.subplots(len(arms), 2, figsize=(10, 4.4 * len(arms)), squeeze=False)
    fig.suptitle(f"ISO 9283 pose repeatability — {title}", fontsize=11)
    for row, (name, figures) in enumerate(arms):
        points = (np.array(figures["attained_mm"]) - np.array(figures["barycentre_mm"])) * scale
        rp = figures["rp_mm"] * scale
        for col, (i, k) in enumerate(((0, 1), (0, 2))):
            ax = axes[row][col]
            dots = ax.scatter(points[:, i], points[:, k], c=np.arange(len(points)),
                              cmap="viridis", s=18)
            ax.add_patch(plt.Circle((0, 0), rp, fill=False, color="C3", lw=1.2,
                                    label=f"RP = l̄ + 3·S_l = {rp:.3g} {unit}"))
            ax.plot(0, 0, "k+", ms=10, label="barycentre")
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_xlabel(f"{'xyz'[i]} − barycentre ({unit})", fontsize=8)
            ax.set_ylabel(f"{'xyz'[k]} − barycentre ({unit})", fontsize=8)
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=7, loc="upper right")
        axes[row][0].set_title(
            f"{name} arm: n = {figures['n']}, l̄ = {figures['l_mean_mm'] * scale:.3g} {unit}, "
            f"S_l = {figures['s_l_mm'] * scale:.3g} {unit}, AP = {figures['ap_mm']:.3g} mm",
            fontsize=9, loc="left")
        fig.colorbar(dots, ax=axes[row].tolist(), label="cycle")
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
