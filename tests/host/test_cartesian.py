"""The B path's Cartesian error in mm, from a telemetry file written by hand."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dualarm_hil.host.cartesian import cartesian_summary
from dualarm_hil.host.telemetry import Telemetry, TelemetryWriter
from dualarm_hil.host.trajectories import BShapePath
from dualarm_hil.paper.parameters import N_JOINTS


def _telemetry(tmp_path: Path, path: BShapePath, q_offset_rad: np.ndarray) -> Telemetry:
    zeros = np.zeros(N_JOINTS)
    with TelemetryWriter(tmp_path / "telemetry.csv") as writer:
        for tick, t_s in enumerate(np.arange(0.0, path.duration_s, 0.05)):
            ref = path.sample(float(t_s))
            q = ref.q_rad + q_offset_rad
            writer.write(tick, float(t_s), [ref.q_rad, q, ref.qd_rad_s, ref.qd_rad_s, zeros,
                                            ref.q_rad - q, zeros, zeros], [0.0, 0, 0, 0, 0, 0])
    return Telemetry(tmp_path / "telemetry.csv")


def test_joints_on_the_reference_give_no_cartesian_error(tmp_path: Path) -> None:
    path = BShapePath(2.0)
    summary = cartesian_summary(_telemetry(tmp_path, path, np.zeros(N_JOINTS)), path)
    assert max(summary["rms_cartesian_error_mm"]) < 1e-6
    assert max(summary["max_cartesian_error_mm"]) < 1e-6


def test_a_yaw_offset_shows_as_its_arc_length(tmp_path: Path) -> None:
    path = BShapePath(2.0)
    offset = np.zeros(N_JOINTS)
    offset[0] = 1e-3  # 1 mrad of J1 at a reach of ~0.3 m: ~0.3 mm sideways
    summary = cartesian_summary(_telemetry(tmp_path, path, offset), path)
    left, right = summary["rms_cartesian_error_mm"]
    assert 0.15 < left < 0.5
    assert right == pytest.approx(0.0, abs=1e-6)
