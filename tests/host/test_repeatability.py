"""ISO 9283 pose repeatability: the formulas against a set computed by hand, the cycles."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dualarm_hil.host.repeatability import (
    RepeatabilityCycles,
    pose_repeatability,
    rotation_vector,
)
from dualarm_hil.host.trajectories import TrajectoryError


def test_pose_repeatability_matches_a_hand_computed_set() -> None:
    # Barycentre (1, 1, 0), every distance 1 -> l̄ = 1, S_l = 0, RP = 1; AP = 2.
    points = [(2.0, 1.0, 0.0), (0.0, 1.0, 0.0), (1.0, 2.0, 0.0), (1.0, 0.0, 0.0)]
    result = pose_repeatability(points, commanded_mm=(1.0, 1.0, 2.0),
                                angles_mrad=[(1, 0, 0), (-1, 0, 0), (1, 2, 0), (-1, -2, 0)])
    assert result.barycentre_mm == pytest.approx((1.0, 1.0, 0.0))
    assert result.l_mean_mm == pytest.approx(1.0)
    assert result.s_l_mm == pytest.approx(0.0)
    assert result.rp_mm == pytest.approx(1.0)
    assert result.ap_mm == pytest.approx(2.0)
    # a: 1, -1, 1, -1 -> S = sqrt(4 / 3); b: 0, 0, 2, -2 -> S = sqrt(8 / 3)
    assert result.s_abc_mrad == pytest.approx((math.sqrt(4 / 3), math.sqrt(8 / 3), 0.0))
    assert result.rp_abc_mrad == pytest.approx((3 * math.sqrt(4 / 3), 3 * math.sqrt(8 / 3), 0.0))


def test_pose_repeatability_with_spread_distances() -> None:
    # On a line: 0, 0, 0, 4 -> barycentre 1; l = 1, 1, 1, 3; l̄ = 1.5;
    # S_l = sqrt((3 * 0.25 + 2.25) / 3) = 1; RP = 4.5.
    points = [(0.0, 0.0, 0.0)] * 3 + [(4.0, 0.0, 0.0)]
    result = pose_repeatability(points)
    assert result.barycentre_mm == pytest.approx((1.0, 0.0, 0.0))
    assert result.l_mean_mm == pytest.approx(1.5)
    assert result.s_l_mm == pytest.approx(1.0)
    assert result.rp_mm == pytest.approx(4.5)
    assert result.ap_mm is None


def test_pose_repeatability_needs_two_points() -> None:
    with pytest.raises(ValueError, match="n >= 2"):
        pose_repeatability([(0.0, 0.0, 0.0)])


def test_rotation_vector_of_a_small_rotation_about_y() -> None:
    angle = 0.01
    c, s = math.cos(angle), math.sin(angle)
    rotation = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    assert rotation_vector(rotation) == pytest.approx([0.0, angle, 0.0])


def test_cycles_visit_the_commanded_pose_at_every_measurement() -> None:
    test = RepeatabilityCycles(cycles=3)
    trajectory = test.trajectory()
    assert trajectory.duration_s == pytest.approx(test.duration_s)
    for instant in test.measure_times_s():
        ref = trajectory.sample(instant - 1e-3)
        assert ref.q_rad == pytest.approx(test.commanded_joints_rad())
        assert np.abs(ref.qd_rad_s).max() == 0.0


def test_an_unreachable_offset_is_refused() -> None:
    with pytest.raises(TrajectoryError, match="offset_mm"):
        RepeatabilityCycles(cycles=3, offset_mm=(500.0, 0.0, 0.0)).trajectory()
