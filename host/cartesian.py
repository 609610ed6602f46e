"""The B path in Cartesian space (Fig. 10): the hands' paths against the commanded B, mm.

The attained hand position is the forward kinematics of the TRUE joint angles of
each tick (telemetry ``q_j``); the commanded one is the B path's own Cartesian
reference at the same instant (``BShapePath.cartesian_m``), so the error is the
whole chain: reference → IK → control → plant.

| quantity                | unit | meaning                                       |
|-------------------------|------|-----------------------------------------------|
| cartesian error e(t)    | mm   | attained − commanded hand position (world)    |
| rms_cartesian_error_mm  | mm   | √mean |e|² over the run, [left, right]        |
| max_cartesian_error_mm  | mm   | max |e| over the run, [left, right]           |
| plane (u, v)            | mm   | the B's plane: u = −y (left hand), v = z; the normal x |
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dualarm_hil.host import kinematics
from dualarm_hil.host.telemetry import Telemetry
from dualarm_hil.host.trajectories import BShapePath
from dualarm_hil.paper.parameters import JOINTS_PER_ARM

Matrix = NDArray[np.float64]
M_TO_MM = 1e3
ARM_NAMES = ("left", "right")


def hand_paths_mm(telemetry: Telemetry, path: BShapePath, arm: int) -> tuple[Matrix, Matrix]:
    """(attained, commanded) hand positions, ticks × 3, world mm."""
    q = telemetry.joints("q")[:, arm * JOINTS_PER_ARM:(arm + 1) * JOINTS_PER_ARM]
    attained = np.array([kinematics.end_effector_position_m(row, arm) for row in q])
    commanded = np.array([path.cartesian_m(float(t), arm)[0] for t in telemetry.column("t_s")])
    return attained * M_TO_MM, commanded * M_TO_MM


def cartesian_summary(telemetry: Telemetry, path: BShapePath) -> dict[str, Any]:
    """RMS and max Cartesian error per hand (mm), and their in-plane and normal parts."""
    rms, peak, normal = [], [], []
    for arm in range(2):
        attained, commanded = hand_paths_mm(telemetry, path, arm)
        error = np.linalg.norm(attained - commanded, axis=1)
        rms.append(float(np.sqrt(np.mean(error**2))))
        peak.append(float(error.max()))
        normal.append(float(np.sqrt(np.mean((attained[:, 0] - commanded[:, 0]) ** 2))))
    return {"rms_cartesian_error_mm": rms, "max_cartesian_error_mm": peak,
            "rms_cartesian_error_off_plane_mm": normal}


def _plane(points_mm: Matrix, arm: int, origin_mm: Matrix) -> tuple[Matrix, Matrix]:
    """(u, v) in the B's plane; the right hand's mirrored B is read from its own side."""
    rel = points_mm - origin_mm
    sign = -1.0 if arm == 0 else 1.0
    return sign * rel[:, 1], rel[:, 2]


def plot_cartesian(telemetry: Telemetry, path: BShapePath, out: Path, title: str) -> Path:
    """cartesian.png: each hand's B against the commanded one, and |e|(t) in mm."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = telemetry.column("t_s")
    fig, axes = plt.subplots(2, 2, figsize=(11, 8.5),
                             gridspec_kw={"width_ratios": (1, 1.6)})
    fig.suptitle(f"B path in Cartesian space (Fig. 10) — {title}", fontsize=11)
    for arm, name in enumerate(ARM_NAMES):
        attained, commanded = hand_paths_mm(telemetry, path, arm)
        origin = commanded[:1]
        plane_ax, error_ax = axes[arm]
        plane_ax.plot(*_plane(commanded, arm, origin), "k--", lw=1.2, label="commanded B")
        plane_ax.plot(*_plane(attained, arm, origin), "C0", lw=1.0, label="hand (FK of q)")
        plane_ax.set_aspect("equal", adjustable="datalim")
        plane_ax.set_xlabel("u (mm)")
        plane_ax.set_ylabel("v (mm)")
        plane_ax.set_title(f"{name} hand in its plane", fontsize=9)
        plane_ax.legend(fontsize=7, loc="lower right")
        error = attained - commanded
        error_ax.plot(t, np.linalg.norm(error, axis=1), "C3", lw=1.0, label="|e|")
        for k, axis in enumerate("xyz"):
            error_ax.plot(t, error[:, k], f"C{k + 4}", lw=0.7, alpha=0.8, label=f"e_{axis}")
        rms = float(np.sqrt(np.mean(np.sum(error**2, axis=1))))
        error_ax.set_title(f"{name} hand Cartesian error: RMS {rms:.2f} mm, "
                           f"max {np.linalg.norm(error, axis=1).max():.2f} mm", fontsize=9)
        error_ax.set_xlabel("time (s)")
        error_ax.set_ylabel("error (mm)")
        error_ax.legend(fontsize=7, loc="upper right", ncol=4)
        for ax in (plane_ax, error_ax):
            ax.grid(True, alpha=0.3)
    fig.tight_layout(rect=(0, 0, 1, 0.96))
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out
