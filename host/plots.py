"""PNG plots of a run, in the style of the paper's Figs. 3–6 and 11–14.

* ``tracking.png``: per joint, reference and plant position (left); reference, the
  velocity estimate from resolver counts (what the target used) and the plant's true
  velocity (right).
* ``errors.png``: per joint, position error (left) and velocity error (right).
* ``drive.png``: commands and motor currents against the current limits, per arm, and
  the command latency with late and missing commands marked.
* :func:`plot_compare`: the errors of several runs on common axes (adaptive against PID).

Units are those of the tables and files: positions rad, velocities rad/s, position
errors mrad (the summary table's unit), currents A, latency µs. Every time axis is
shaded where a fault was active, where the host was in the safe state and where it
settled back onto the trajectory after a recovery (re-entry), with a legend above the
axes (never over the data). J1–J4 are the left arm, J5–J8 the right.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Patch
from numpy.typing import NDArray

from dualarm_hil.host.telemetry import Telemetry
from dualarm_hil.paper.parameters import JOINTS_PER_ARM, drive_current_limit_a

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on 3.10 only
    import tomli as tomllib

RAD_TO_MRAD = 1e3
S_TO_US = 1e6
ARMS = ("left", "right")
SHADES = {  # kind of window -> (colour, alpha, legend label)
    "fault": ("tab:orange", 0.18, "fault active"),
    "safe": ("tab:red", 0.22, "safe state"),
    "settle": ("tab:green", 0.18, "re-entry after recovery"),
    "hold": ("tab:grey", 0.15, "start hold (settle_s, not scored)"),
}


def arm_of(joint_index: int) -> str:
    """``left`` for J1–J4 (indices 0–3), ``right`` for J5–J8."""
    return ARMS[joint_index // JOINTS_PER_ARM]


def joint_label(joint_index: int) -> str:
    """``J1 left`` … ``J8 right``."""
    return f"J{joint_index + 1} {arm_of(joint_index)}"


@dataclass
class Windows:
    """Time windows shaded on every time axis, (start, end) in s by kind."""

    spans: dict[str, list[tuple[float, float]]] = field(default_factory=dict)
    instants: list[tuple[float, str]] = field(default_factory=list)  # faults with no window

    def add(self, kind: str, start_s: float, end_s: float) -> None:
        self.spans.setdefault(kind, []).append((start_s, end_s))

    def shade(self, ax: Axes) -> None:
        for kind, spans in self.spans.items():
            colour, alpha, _ = SHADES[kind]
            for start_s, end_s in spans:
                ax.axvspan(start_s, end_s, color=colour, alpha=alpha, lw=0)
        for t_s, _ in self.instants:
            ax.axvline(t_s, color=SHADES["fault"][0], lw=1.0, ls=":")

    def legend_handles(self) -> list[Any]:
        handles: list[Any] = [Patch(color=SHADES[k][0], alpha=SHADES[k][1] + 0.2,
                                    label=SHADES[k][2]) for k in SHADES if k in self.spans]
        if self.instants:
            handles.append(plt.Line2D([], [], color=SHADES["fault"][0], ls=":",
                                      label="fault event"))
        return handles


def _safe_spans(t_s: NDArray[np.float64], safe: NDArray[np.float64],
                period_s: float) -> list[tuple[float, float]]:
    """Runs of ``safe == 1`` in the telemetry, as (start, end) times."""
    flags = np.concatenate([[0], (safe > 0.5).astype(int), [0]])
    edges = np.flatnonzero(np.diff(flags))
    return [(float(t_s[a]), float(t_s[b - 1]) + period_s) for a, b in zip(edges[::2],
                                                                           edges[1::2],
                                                                           strict=True)]


def run_windows(telemetry: Telemetry, summary: dict[str, Any],
                config: dict[str, Any]) -> Windows:
    """Fault windows (summary's fault events), safe state (telemetry), re-entry (events)."""
    t_s = telemetry.column("t_s")
    period_s = float(t_s[1] - t_s[0]) if len(t_s) > 1 else 1e-3
    windows = Windows()
    settle_s = float(summary.get("settle_s") or 0.0)
    if settle_s > 0:
        windows.add("hold", 0.0, settle_s)
    started: dict[str, float] = {}
    for event in summary.get("fault_events") or []:
        name, t = event.get("fault", "?"), float(event.get("t_s", 0.0))
        if event.get("event") == "start":
            started[name] = t
        elif event.get("event") == "end" and name in started:
            windows.add("fault", started.pop(name), t)
        else:
            windows.instants.append((t, name))
    for t in started.values():  # still active at the end
        windows.add("fault", t, float(t_s[-1]) + period_s if len(t_s) else t)
    for start_s, end_s in _safe_spans(t_s, telemetry.column("safe"), period_s):
        windows.add("safe", start_s, end_s)
    reentry_s = float(config.get("reentry_s", 0.5))
    for event in summary.get("safe_state_events") or []:
        if event.get("event") == "recovered":
            windows.add("settle", float(event["t_s"]), float(event["t_s"]) + reentry_s)
    return windows


def _read_optional(run_dir: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """summary.json and config.toml of a run directory ({} where absent)."""
    summary: dict[str, Any] = {}
    config: dict[str, Any] = {}
    if (run_dir / "summary.json").is_file():
        summary = json.loads((run_dir / "summary.json").read_text())
    if (run_dir / "config.toml").is_file():
        config = tomllib.loads((run_dir / "config.toml").read_text())
    return summary, config


def run_title(summary: dict[str, Any], fallback: str) -> str:
    """The run's own title: ``scenario (controller)`` as ``run`` draws it."""
    if "scenario" in summary and "controller" in summary:
        return f"{summary['scenario']} ({summary['controller']})"
    return fallback


# ------------------------------------------------------------------ figure helpers
def _grid(rows: int, title: str, legend_rows: int = 1) -> tuple[Figure, np.ndarray]:
    fig, axes = plt.subplots(rows, 2, figsize=(12, 1.85 * rows + 1.2), sharex=True,
                             squeeze=False)
    fig.suptitle(title, fontsize=12, y=0.995)
    return fig, axes


def _finish(fig: Figure, axes: np.ndarray, path: Path, windows: Windows,
            handles: Sequence[Any]) -> Path:
    for ax in dict.fromkeys(axes.flat):  # each axis once (a wide one spans two cells)
        windows.shade(ax)
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    everything = [*handles, *windows.legend_handles()]
    columns = min(len(everything), 5)
    legend_rows = -(-len(everything) // columns)
    height_in = fig.get_figheight()
    fig.legend(handles=everything, loc="upper center", ncol=columns, fontsize=8,
               frameon=False, bbox_to_anchor=(0.5, 1 - 0.32 / height_in))
    top = 1 - (0.4 + 0.2 * legend_rows) / height_in
    fig.tight_layout(rect=(0, 0, 1, top))
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _line(style: str, colour: str, label: str) -> Any:
    return plt.Line2D([], [], ls=style, color=colour, lw=1.2, label=label)


def _ylabel(ax: Axes, joint_index: int, text: str) -> None:
    ax.set_ylabel(f"{joint_label(joint_index)}\n{text}", fontsize=8)


# ------------------------------------------------------------------ the figures
def plot_tracking(telemetry: Telemetry, path: Path, title: str,
                  windows: Windows | None = None) -> Path:
    """Reference and plant position; reference, count-based estimate and true velocity."""
    windows = windows or Windows()
    t = telemetry.column("t_s")
    fig, axes = _grid(telemetry.n_joints, f"Tracking — {title}")
    q_r, q = telemetry.joints("q_r"), telemetry.joints("q")
    qd_r, qd, qd_est = telemetry.joints("qd_r"), telemetry.joints("qd"), telemetry.joints("qd_est")
    for j in range(telemetry.n_joints):
        left, right = axes[j]
        left.plot(t, q_r[:, j], "k--", lw=1.0)
        left.plot(t, q[:, j], "C0", lw=1.0)
        right.plot(t, qd[:, j], "C0", lw=2.0, alpha=0.55)
        right.plot(t, qd_est[:, j], "C1", lw=0.7)
        right.plot(t, qd_r[:, j], "k--", lw=1.0)
        _ylabel(left, j, "position (rad)")
        _ylabel(right, j, "velocity (rad/s)")
    handles = [_line("--", "k", "reference"), _line("-", "C0", "plant (true position, velocity)"),
               _line("-", "C1", "velocity estimate from counts (used by the target)")]
    return _finish(fig, axes, path, windows, handles)


def plot_errors(telemetry: Telemetry, path: Path, title: str,
                windows: Windows | None = None) -> Path:
    """Position error (mrad) and velocity error (rad/s) of every joint."""
    windows = windows or Windows()
    t = telemetry.column("t_s")
    fig, axes = _grid(telemetry.n_joints, f"Tracking errors — {title}")
    e = telemetry.joints("e")
    ed = telemetry.joints("qd_r") - telemetry.joints("qd")
    for j in range(telemetry.n_joints):
        left, right = axes[j]
        left.plot(t, e[:, j] * RAD_TO_MRAD, "C3", lw=1.0)
        right.plot(t, ed[:, j], "C2", lw=1.0)
        _ylabel(left, j, "pos. error (mrad)")
        _ylabel(right, j, "vel. error (rad/s)")
    handles = [_line("-", "C3", "position error q_r − q"),
               _line("-", "C2", "velocity error q̇_r − q̇ (true)")]
    return _finish(fig, axes, path, windows, handles)


def plot_drive(telemetry: Telemetry, path: Path, title: str, drive: str = "current",
               windows: Windows | None = None) -> Path:
    """Commands and currents against the limits (left arm | right arm), then latency."""
    windows = windows or Windows()
    t = telemetry.column("t_s")
    rows = JOINTS_PER_ARM + 1
    fig, axes = _grid(rows, f"Drive and link — {title}")
    cmd, current = telemetry.joints("cmd"), telemetry.joints("current")
    for j in range(telemetry.n_joints):
        ax = axes[j % JOINTS_PER_ARM][j // JOINTS_PER_ARM]
        limit_a = drive_current_limit_a(j)
        ax.axhline(limit_a, color="0.3", lw=0.8, ls="-.")
        ax.axhline(-limit_a, color="0.3", lw=0.8, ls="-.")
        ax.plot(t, current[:, j], "C0", lw=1.0)
        if drive == "pwm":
            duty = ax.twinx()
            duty.plot(t, cmd[:, j], "C1", lw=0.8)
            duty.set_ylabel("duty (1)", fontsize=8)
            duty.set_ylim(-1.05, 1.05)
            duty.tick_params(labelsize=8)
        else:
            ax.plot(t, cmd[:, j], "C1", lw=0.8, ls="--")
        _ylabel(ax, j, "current (A)")
        margin = 1.15 * limit_a
        ax.set_ylim(min(-margin, float(np.min(current[:, j]))),
                    max(margin, float(np.max(current[:, j]))))
    for ax in axes[JOINTS_PER_ARM - 1]:
        ax.tick_params(labelbottom=True)
        ax.set_xlabel("time (s)", fontsize=8)
    _latency_row(fig, axes, t, telemetry)
    command = "command duty" if drive == "pwm" else "current command"
    handles = [_line("-", "C0", "motor current"), _line("--" if drive != "pwm" else "-",
                                                       "C1", command),
               _line("-.", "0.3", "current limit"), _line("-", "C4", "command latency"),
               plt.Line2D([], [], color="C3", marker="x", ls="", label="late command"),
               plt.Line2D([], [], color="k", marker="|", ls="", label="missing command")]
    return _finish(fig, axes, path, windows, handles)


def _latency_row(fig: Figure, axes: np.ndarray, t: NDArray[np.float64],
                 telemetry: Telemetry) -> None:
    """The last row: one axis across both columns, latency (µs) with late/missing marks."""
    grid = axes[-1][0].get_gridspec()
    for ax in axes[-1]:
        ax.remove()
    wide = fig.add_subplot(grid[-1, :], sharex=axes[0][0])
    latency_us = telemetry.column("latency_s") * S_TO_US
    wide.plot(t, latency_us, "C4", lw=0.8)
    late = telemetry.column("late") > 0.5
    missing = telemetry.column("missing") > 0.5
    finite = latency_us[np.isfinite(latency_us)]
    top = float(np.max(finite)) if finite.size else 1.0
    wide.plot(t[late], latency_us[late], "x", color="C3", ms=3, mew=0.6)
    wide.plot(t[missing], np.full(int(missing.sum()), top * 1.05), "|", color="k", ms=6)
    wide.set_ylabel(f"command latency (µs)\nlate {int(late.sum())}, "
                    f"missing {int(missing.sum())}", fontsize=8)
    axes[-1][0] = axes[-1][1] = wide


def plot_run(run_dir: Path, title: str | None = None) -> list[Path]:
    """Draw tracking.png, errors.png and drive.png of a run directory."""
    telemetry = Telemetry(run_dir / "telemetry.csv")
    if len(telemetry) == 0:
        return []
    summary, config = _read_optional(run_dir)
    name = title or run_title(summary, run_dir.name)
    windows = run_windows(telemetry, summary, config)
    return [
        plot_tracking(telemetry, run_dir / "tracking.png", name, windows),
        plot_errors(telemetry, run_dir / "errors.png", name, windows),
        plot_drive(telemetry, run_dir / "drive.png", name, str(config.get("drive", "current")),
                   windows),
    ]


def plot_compare(run_dirs: Sequence[Path], labels: Sequence[str], path: Path) -> Path:
    """Position and velocity errors of several runs on common axes, per joint."""
    runs = [Telemetry(d / "telemetry.csv") for d in run_dirs]
    n_joints = min(r.n_joints for r in runs)
    fig, axes = _grid(n_joints, "Tracking errors — " + " vs ".join(labels))
    handles = []
    for index, (run, label) in enumerate(zip(runs, labels, strict=True)):
        t = run.column("t_s")
        e = run.joints("e")
        ed = run.joints("qd_r") - run.joints("qd")
        for j in range(n_joints):
            axes[j][0].plot(t, e[:, j] * RAD_TO_MRAD, f"C{index}", lw=1.0)
            axes[j][1].plot(t, ed[:, j], f"C{index}", lw=1.0)
        handles.append(_line("-", f"C{index}", label))
    for j in range(n_joints):
        _ylabel(axes[j][0], j, "pos. error (mrad)")
        _ylabel(axes[j][1], j, "vel. error (rad/s)")
    return _finish(fig, axes, path, Windows(), handles)
