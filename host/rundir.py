"""The run directory: config.toml, bus.log, telemetry.csv, summary.json, PNG plots.

A summary marked ``"complete": false`` is written as soon as the run starts and again
whenever it stops early, so an interrupted run still leaves a readable directory.
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dualarm_hil.paper.parameters import N_JOINTS

RUNS_DIR = Path("runs")

SUMMARY_KEYS = (
    "scenario", "controller", "clock", "period_s", "sim_time_s", "wall_time_s",
    "real_time_factor", "joints", "rms_position_error_rad", "max_position_error_rad",
    "rms_velocity_error_rad_s", "peak_current_a", "ticks", "late_commands",
    "missing_commands", "frames_rejected", "bus_load", "dsp_cycles_max",
    "dsp_budget_fraction_max", "safe_state", "exit_reason",
)


#: Longest scenario name part of a run directory's name.
MAX_NAME_CHARS = 64


class RunDirError(ValueError):
    """The run directory cannot be used; the message says why, in one line."""


def safe_name(scenario: str) -> str:
    """``scenario`` as a file-name part: letters, digits, ``.-_`` only, no leading dots,
    at most :data:`MAX_NAME_CHARS` characters ("scenario" if nothing is left)."""
    cleaned = re.sub(r"[^A-Za-z0-9._-]+", "_", scenario).lstrip("._")[:MAX_NAME_CHARS]
    return cleaned or "scenario"


def new_run_dir(out: Path | None, scenario: str, force: bool = False) -> Path:
    """``out`` if given (new or empty; non-empty only with ``force``), else a new
    time-stamped folder under ``runs/`` named after the sanitized scenario."""
    if out is None:
        stamp = datetime.now(timezone.utc).strftime("%Y%m%d-%H%M%S")
        out = RUNS_DIR / f"{stamp}-{safe_name(scenario)}-{os.getpid()}"
    elif out.is_file() or (out.exists() and not out.is_dir()):
        raise RunDirError(f"--out {out}: is a file, not a directory")
    elif out.is_dir() and any(out.iterdir()) and not force:
        raise RunDirError(f"--out {out}: directory is not empty (give --force to write into it)")
    for parent in out.parents:
        if parent.exists() and not parent.is_dir():
            raise RunDirError(f"--out {out}: {parent} is a file, not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise RunDirError(f"--out {out}: {error.strerror}") from None
    return out


@dataclass
class ErrorStats:
    """Streaming per-joint error statistics (RMS, max, peak current)."""

    n_joints: int = N_JOINTS
    ticks: int = 0
    _sum_sq_e: NDArray[np.float64] = field(init=False)
    _sum_sq_ed: NDArray[np.float64] = field(init=False)
    _max_e: NDArray[np.float64] = field(init=False)
    _peak_i: NDArray[np.float64] = field(init=False)

    def __post_init__(self) -> None:
        self._sum_sq_e = np.zeros(self.n_joints)
        self._sum_sq_ed = np.zeros(self.n_joints)
        self._max_e = np.zeros(self.n_joints)
        self._peak_i = np.zeros(self.n_joints)

    def add(
        self,
        position_error_rad: NDArray[np.float64],
        velocity_error_rad_s: NDArray[np.float64],
        current_a: NDArray[np.float64],
    ) -> None:
        """Account for one tick."""
        self.ticks += 1
        self._sum_sq_e += np.square(position_error_rad)
        self._sum_sq_ed += np.square(velocity_error_rad_s)
        np.maximum(self._max_e, np.abs(position_error_rad), out=self._max_e)
        np.maximum(self._peak_i, np.abs(current_a), out=self._peak_i)

    def as_dict(self) -> dict[str, list[float | None]]:
        """The per-joint figures of summary.json (null for each when no tick was scored)."""
        if self.ticks == 0:
            return {key: [None] * self.n_joints for key in ERROR_ROWS}
        count = self.ticks
        return {
            "rms_position_error_rad": _floats(np.sqrt(self._sum_sq_e / count)),
            "max_position_error_rad": _floats(self._max_e),
            "rms_velocity_error_rad_s": _floats(np.sqrt(self._sum_sq_ed / count)),
            "peak_current_a": _floats(self._peak_i),
        }


#: The per-joint rows of summary.json that :class:`ErrorStats` fills.
ERROR_ROWS = ("rms_position_error_rad", "max_position_error_rad", "rms_velocity_error_rad_s",
              "peak_current_a")


def _floats(values: NDArray[np.float64]) -> list[float | None]:
    return [float(v) for v in values]


def _json_safe(value: Any) -> Any:
    """NaN and inf become null: summary.json stays strict JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def write_summary(run_dir: Path, summary: dict[str, Any]) -> Path:
    """Write summary.json atomically (a reader never sees half a file)."""
    path = run_dir / "summary.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(_json_safe(summary), indent=2, allow_nan=False) + "\n")
    os.replace(tmp, path)
    return path


def read_summary(run_dir: Path) -> dict[str, Any]:
    """The summary.json of a run directory."""
    result: dict[str, Any] = json.loads((run_dir / "summary.json").read_text())
    return result
