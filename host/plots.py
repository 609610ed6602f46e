"""PNG plots of a run, in the style of the paper's Figs. 3–6 and 11–14.

* ``tracking.png``: per joint, reference and actual position (left) and velocity (right).
* ``errors.png``: per joint, position error (left) and velocity error (right).
* :func:`plot_compare`: the errors of several runs on common axes (adaptive against PID).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from dualarm_hil.host.telemetry import Telemetry

RAD_TO_DEG = 180.0 / np.pi


def _grid(n_joints: int, title: str) -> tuple[Figure, np.ndarray]:
    fig, axes = plt.subplots(n_joints, 2, figsize=(11, 1.9 * n_joints + 0.8), sharex=True,
                             squeeze=False)
    fig.suptitle(title, fontsize=12)
    return fig, axes


def _finish(fig: Figure, axes: np.ndarray, path: Path) -> Path:
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelsize=8)
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _label(ax: Axes, joint: int, text: str) -> None:
    ax.set_ylabel(f"J{joint}\n{text}", fontsize=8)


def plot_tracking(telemetry: Telemetry, path: Path, title: str) -> Path:
    """Reference and actual position and velocity of every joint."""
    t = telemetry.column("t_s")
    fig, axes = _grid(telemetry.n_joints, f"Tracking — {title}")
    q_r, q = telemetry.joints("q_r"), telemetry.joints("q")
    qd_r, qd = telemetry.joints("qd_r"), telemetry.joints("qd")
    for j in range(telemetry.n_joints):
        left, right = axes[j]
        left.plot(t, q_r[:, j] * RAD_TO_DEG, "k--", lw=1.0, label="reference")
        left.plot(t, q[:, j] * RAD_TO_DEG, "C0", lw=1.0, label="actual")
        right.plot(t, qd_r[:, j] * RAD_TO_DEG, "k--", lw=1.0, label="reference")
        right.plot(t, qd[:, j] * RAD_TO_DEG, "C1", lw=1.0, label="actual")
        _label(left, j + 1, "position (deg)")
        _label(right, j + 1, "velocity (deg/s)")
    axes[0][0].legend(fontsize=7, loc="upper right")
    axes[0][1].legend(fontsize=7, loc="upper right")
    return _finish(fig, axes, path)


def plot_errors(telemetry: Telemetry, path: Path, title: str) -> Path:
    """Position and velocity error of every joint."""
    t = telemetry.column("t_s")
    fig, axes = _grid(telemetry.n_joints, f"Tracking errors — {title}")
    e = telemetry.joints("e")
    ed = telemetry.joints("qd_r") - telemetry.joints("qd")
    for j in range(telemetry.n_joints):
        left, right = axes[j]
        left.plot(t, e[:, j] * RAD_TO_DEG, "C3", lw=1.0)
        right.plot(t, ed[:, j] * RAD_TO_DEG, "C2", lw=1.0)
        _label(left, j + 1, "pos. error (deg)")
        _label(right, j + 1, "vel. error (deg/s)")
    return _finish(fig, axes, path)


def plot_run(run_dir: Path, title: str | None = None) -> list[Path]:
    """Draw tracking.png and errors.png of a run directory from its telemetry."""
    telemetry = Telemetry(run_dir / "telemetry.csv")
    if len(telemetry) == 0:
        return []
    name = title or run_dir.name
    return [
        plot_tracking(telemetry, run_dir / "tracking.png", name),
        plot_errors(telemetry, run_dir / "errors.png", name),
    ]


def plot_compare(run_dirs: Sequence[Path], labels: Sequence[str], path: Path) -> Path:
    """Position and velocity errors of several runs on common axes, per joint."""
    runs = [Telemetry(d / "telemetry.csv") for d in run_dirs]
    n_joints = min(r.n_joints for r in runs)
    fig, axes = _grid(n_joints, "Tracking errors — " + " vs ".join(labels))
    for index, (run, label) in enumerate(zip(runs, labels, strict=True)):
        t = run.column("t_s")
        e = run.joints("e")
        ed = run.joints("qd_r") - run.joints("qd")
        for j in range(n_joints):
            axes[j][0].plot(t, e[:, j] * RAD_TO_DEG, f"C{index}", lw=1.0, label=label)
            axes[j][1].plot(t, ed[:, j] * RAD_TO_DEG, f"C{index}", lw=1.0, label=label)
    for j in range(n_joints):
        _label(axes[j][0], j + 1, "pos. error (deg)")
        _label(axes[j][1], j + 1, "vel. error (deg/s)")
    axes[0][0].legend(fontsize=7, loc="upper right")
    return _finish(fig, axes, path)
