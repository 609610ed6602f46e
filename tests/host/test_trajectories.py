"""Command generator: analytic derivatives, C² joins, neutral start, limits, the B path."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from dualarm_hil.host import kinematics
from dualarm_hil.host.trajectories import (
    LIMIT_MARGIN_RAD,
    MIRROR_SIGNS,
    TRAJECTORIES,
    BShapePath,
    Periodic,
    PiecewisePolynomial,
    Trajectory,
    TrajectoryError,
    UnknownTrajectoryError,
    make_trajectory,
    quintic_sequence_pieces,
    trapezoid_move_knots,
    velocity_profile_pieces,
)
from dualarm_hil.paper.parameters import (
    ARM_GEOMETRY,
    N_JOINTS,
    joint_limits_rad,
    neutral_pose_rad,
)

NAMES = sorted(TRAJECTORIES)
NEUTRAL = np.array(neutral_pose_rad())
FD_STEP_S = 1e-5


def _sample_arrays(
    traj: Trajectory, times: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    refs = [traj.sample(float(t)) for t in times]
    return (
        np.array([r.q_rad for r in refs]),
        np.array([r.qd_rad_s for r in refs]),
        np.array([r.qdd_rad_s2 for r in refs]),
    )


def _join_times(traj: Trajectory) -> list[float]:
    """Where pieces join: breakpoints of polynomial parts, corners of the B."""
    if isinstance(traj, BShapePath) or hasattr(traj, "corner_times_s"):
        return list(traj.corner_times_s)  # type: ignore[attr-defined]
    if isinstance(traj, Periodic):  # the repetitions' joins and the inner joins of each
        inner = _join_times(traj.inner)
        starts = np.arange(0.0, traj.duration_s, traj.period_s)
        return sorted({float(s + t) for s in starts for t in [0.0, *inner]} - {0.0})
    parts = getattr(traj, "_parts", [(None, traj)])
    joins = [t for _, p in parts if isinstance(p, PiecewisePolynomial) for t in p.breakpoints_s]
    return sorted(t for t in set(joins) if 0.0 < t < traj.duration_s)


@pytest.fixture(scope="module", params=NAMES)
def named(request: pytest.FixtureRequest) -> tuple[str, Trajectory]:
    return request.param, make_trajectory(request.param)


def test_velocity_and_acceleration_match_central_differences(named: tuple[str, Trajectory]) -> None:
    _, traj = named
    times = np.random.default_rng(1).uniform(0.01, traj.duration_s - 0.01, 80)
    q_plus, qd_plus, _ = _sample_arrays(traj, times + FD_STEP_S)
    q_minus, qd_minus, _ = _sample_arrays(traj, times - FD_STEP_S)
    _, qd, qdd = _sample_arrays(traj, times)
    np.testing.assert_allclose(qd, (q_plus - q_minus) / (2 * FD_STEP_S), atol=1e-6)
    np.testing.assert_allclose(qdd, (qd_plus - qd_minus) / (2 * FD_STEP_S), atol=1e-5)


def test_position_velocity_acceleration_continuous_at_joins(named: tuple[str, Trajectory]) -> None:
    name, traj = named
    joins = _join_times(traj)
    if name != "hold" and name != "sine":
        assert joins, f"{name} should have joins to check"
    eps_s = 1e-8
    for t in joins:
        before, after = traj.sample(t - eps_s), traj.sample(t + eps_s)
        np.testing.assert_allclose(after.q_rad, before.q_rad, atol=1e-7, err_msg=f"q at {t}")
        np.testing.assert_allclose(after.qd_rad_s, before.qd_rad_s, atol=1e-6, err_msg=f"qd at {t}")
        np.testing.assert_allclose(
            after.qdd_rad_s2, before.qdd_rad_s2, atol=1e-5, err_msg=f"qdd at {t}"
        )


def test_starts_at_neutral_at_rest(named: tuple[str, Trajectory]) -> None:
    _, traj = named
    for t in (-1.0, 0.0, 1e-9):
        ref = traj.sample(t)
        np.testing.assert_allclose(ref.q_rad, NEUTRAL, atol=1e-9)
        np.testing.assert_allclose(ref.qd_rad_s, 0.0, atol=1e-6)
        np.testing.assert_allclose(ref.qdd_rad_s2, 0.0, atol=1e-6)


def test_holds_final_value_at_rest_after_the_end(named: tuple[str, Trajectory]) -> None:
    _, traj = named
    end, late = traj.sample(traj.duration_s), traj.sample(traj.duration_s + 3.0)
    np.testing.assert_array_equal(late.q_rad, end.q_rad)
    for ref in (end, late):
        np.testing.assert_array_equal(ref.qd_rad_s, np.zeros(N_JOINTS))
        np.testing.assert_array_equal(ref.qdd_rad_s2, np.zeros(N_JOINTS))
    just_before = traj.sample(traj.duration_s - 1e-7)
    np.testing.assert_allclose(just_before.q_rad, end.q_rad, atol=1e-7)
    np.testing.assert_allclose(just_before.qd_rad_s, 0.0, atol=1e-6)
    np.testing.assert_allclose(just_before.qdd_rad_s2, 0.0, atol=1e-4)


def test_samples_are_fresh_arrays(named: tuple[str, Trajectory]) -> None:
    _, traj = named
    for t in (0.0, traj.duration_s / 3, traj.duration_s + 1):
        first = traj.sample(t)
        expected = first.q_rad.copy()
        first.q_rad[:] = 99.0
        np.testing.assert_array_equal(traj.sample(t).q_rad, expected)


def test_inside_joint_limits_with_margin(named: tuple[str, Trajectory]) -> None:
    _, traj = named
    q, _, _ = _sample_arrays(traj, np.linspace(0.0, traj.duration_s, 2001))
    for j in range(N_JOINTS):
        lower, upper = joint_limits_rad(j)
        assert q[:, j].min() >= lower + LIMIT_MARGIN_RAD, f"joint {j + 1}"
        assert q[:, j].max() <= upper - LIMIT_MARGIN_RAD, f"joint {j + 1}"


def test_speeds_and_accelerations_within_design_bounds(named: tuple[str, Trajectory]) -> None:
    _, traj = named
    _, qd, qdd = _sample_arrays(traj, np.linspace(0.0, traj.duration_s, 2001))
    assert np.abs(qd).max() <= 1.5 + 1e-9
    assert np.abs(qdd).max() <= 5.0 + 1e-9


def _arm_points_m(q_rad: np.ndarray, arm: int) -> np.ndarray:
    """Points along links 2..4 of one arm (joint 2 to the end effector)."""
    origins = [f[:3, 3] for f in kinematics.link_frames(q_rad, arm)[1:]]
    return np.array(
        [a + (b - a) * s for a, b in itertools.pairwise(origins) for s in np.linspace(0, 1, 6)]
    )


def test_arms_stay_clear_of_each_other_and_of_the_torso(named: tuple[str, Trajectory]) -> None:
    _, traj = named
    clearance_m = 2 * ARM_GEOMETRY.link_radius_m + 0.05
    for t in np.linspace(0.0, traj.duration_s, 101):
        q = traj.sample(float(t)).q_rad
        left, right = _arm_points_m(q[:4], 0), _arm_points_m(q[4:], 1)
        gaps = np.linalg.norm(left[:, None, :] - right[None, :, :], axis=2)
        assert gaps.min() > clearance_m, f"arms {gaps.min():.3f} m apart at t={t:.2f}"
        for points in (left, right):
            low = points[points[:, 2] < ARM_GEOMETRY.torso_height_m + ARM_GEOMETRY.link_radius_m]
            assert np.all(low[:, 0] > 0.1 + ARM_GEOMETRY.link_radius_m), f"torso hit at t={t:.2f}"


@pytest.mark.parametrize("name", ["C", "D", "sine", "p2p"])
def test_right_arm_mirrors_left_arm(name: str) -> None:
    traj = make_trajectory(name)
    signs = np.array(MIRROR_SIGNS)
    for t in np.linspace(0.0, traj.duration_s, 37):
        ref = traj.sample(float(t))
        np.testing.assert_allclose(
            ref.q_rad[4:] - NEUTRAL[4:], signs * (ref.q_rad[:4] - NEUTRAL[:4]), atol=1e-12
        )
        np.testing.assert_allclose(ref.qd_rad_s[4:], signs * ref.qd_rad_s[:4], atol=1e-12)


@pytest.mark.parametrize("name", ["C", "D"])
def test_paper_sets_give_each_joint_a_different_motion(name: str) -> None:
    traj = make_trajectory(name)
    q, qd, _ = _sample_arrays(traj, np.linspace(0.0, traj.duration_s, 501))
    excursion = q[:, :4] - NEUTRAL[:4]
    assert np.all(np.ptp(excursion, axis=0) > 0.5), "every joint 1-4 moves by more than 0.5 rad"
    shapes = excursion / np.abs(excursion).max(axis=0)
    for a in range(4):
        for b in range(a + 1, 4):
            assert np.abs(shapes[:, a] - shapes[:, b]).max() > 0.3, (
                f"joints {a + 1} and {b + 1} alike"
            )
    assert q[:, 1].min() < 0.0 < q[:, 1].max(), "J2 passes through the horizontal (peak gravity)"
    moving = (np.abs(qd[:, :4]) > 0.3).sum(axis=1)
    assert moving.max() >= 3, "several joints move at once (coupling)"
    assert np.abs(qd).max() > 1.0, "fast motion"


def test_set_d_velocity_profiles_have_cruise_phases() -> None:
    traj = make_trajectory("D")
    _, qd, qdd = _sample_arrays(traj, np.linspace(0.0, traj.duration_s, 5001))
    for j in range(4):
        cruising = (np.abs(qd[:, j]) > 0.3) & (np.abs(qdd[:, j]) < 1e-9)
        assert cruising.sum() > 100, f"joint {j + 1} has no constant-velocity phase"


def test_duration_parameter_stretches_time_and_keeps_displacement() -> None:
    nominal, slow = make_trajectory("D"), make_trajectory("D", duration_s=10.0)
    assert slow.duration_s == 10.0
    for t in np.linspace(0.0, 5.0, 11):
        a, b = nominal.sample(float(t)), slow.sample(2.0 * float(t))
        np.testing.assert_allclose(b.q_rad, a.q_rad, atol=1e-12)
        np.testing.assert_allclose(b.qd_rad_s, a.qd_rad_s / 2, atol=1e-12)
        np.testing.assert_allclose(b.qdd_rad_s2, a.qdd_rad_s2 / 4, atol=1e-12)


def test_quintic_sequence_reaches_each_waypoint_at_rest() -> None:
    waypoints, times = [0.2, 1.0, 1.0, -0.4], [0.5, 1.5, 2.0, 3.5]
    pieces = [quintic_sequence_pieces(waypoints, times)] + [[] for _ in range(N_JOINTS - 1)]
    traj = PiecewisePolynomial(pieces, np.full(N_JOINTS, 0.2))
    for q_rad, t in zip(waypoints, times, strict=True):
        ref = traj.sample(t)
        assert ref.q_rad[0] == pytest.approx(q_rad, abs=1e-12)
        assert ref.qd_rad_s[0] == pytest.approx(0.0, abs=1e-12)
        assert ref.qdd_rad_s2[0] == pytest.approx(0.0, abs=1e-9)
    mid = traj.sample(1.0)
    assert mid.q_rad[0] == pytest.approx(0.6, abs=1e-12), "a quintic is symmetric about its middle"
    assert mid.qd_rad_s[0] == pytest.approx(1.875 * 0.8 / 1.0, abs=1e-12), "peak speed 15Δ/8T"


def test_trapezoid_move_covers_its_displacement_at_its_speed() -> None:
    times, speeds = trapezoid_move_knots(1.0, -0.9, 0.6, 0.4)
    pieces = [velocity_profile_pieces(0.3, times, speeds)] + [[] for _ in range(N_JOINTS - 1)]
    traj = PiecewisePolynomial(pieces, np.full(N_JOINTS, 0.3))
    assert traj.sample(times[-1]).q_rad[0] == pytest.approx(0.3 - 0.9, abs=1e-12)
    assert traj.sample(0.5 * (times[1] + times[2])).qd_rad_s[0] == pytest.approx(-0.6, abs=1e-12)


def test_velocity_profile_must_start_and_end_at_rest() -> None:
    with pytest.raises(TrajectoryError, match="velocities_rad_s"):
        velocity_profile_pieces(0.0, [0.0, 1.0], [0.0, 1.0])
    with pytest.raises(TrajectoryError, match="peak_speed_rad_s"):
        trapezoid_move_knots(0.0, 0.1, 2.0, 0.5)


# --------------------------------------------------------------------- B path
@pytest.fixture(scope="module", params=["mirror", "same"])
def b_path(request: pytest.FixtureRequest) -> BShapePath:
    traj = make_trajectory("b-shape", right_arm=request.param)
    assert isinstance(traj, BShapePath)
    return traj


def _b_times(traj: BShapePath) -> np.ndarray:
    return np.concatenate([np.linspace(0.0, traj.duration_s, 301), traj.corner_times_s])


def test_b_path_forward_kinematics_follow_the_cartesian_reference(b_path: BShapePath) -> None:
    for t in _b_times(b_path):
        ref = b_path.sample(float(t))
        for arm in (0, 1):
            q = ref.q_rad[4 * arm : 4 * arm + 4]
            qd, qdd = ref.qd_rad_s[4 * arm : 4 * arm + 4], ref.qdd_rad_s2[4 * arm : 4 * arm + 4]
            x, xd, xdd = b_path.cartesian_m(float(t), arm)
            np.testing.assert_allclose(kinematics.end_effector_position_m(q, arm), x, atol=1e-6)
            np.testing.assert_allclose(kinematics.position_jacobian(q) @ qd, xd, atol=1e-9)
            np.testing.assert_allclose(
                kinematics.end_effector_acceleration_m_s2(q, qd, qdd), xdd, atol=1e-8
            )


def test_b_path_stays_away_from_singularities(b_path: BShapePath) -> None:
    conditions = [
        np.linalg.cond(kinematics.position_jacobian(b_path.sample(float(t)).q_rad[:4])[:, :3])
        for t in _b_times(b_path)
    ]
    assert max(conditions) < 10.0


def test_b_path_draws_a_b_in_a_vertical_plane() -> None:
    traj = make_trajectory("b-shape", height_m=0.16)
    assert isinstance(traj, BShapePath)
    start = kinematics.end_effector_position_m(NEUTRAL[:4], 0)
    corners = [traj.cartesian_left_m(t)[0] - start for t in [0.0, *traj.corner_times_s]]
    # (x, y, z) offsets from the stem's foot: u (writing direction) is −y, v is z.
    expected = [
        (0, 0, 0),
        (0, 0, 0.16),
        (0, -0.04, 0.16),
        (0, -0.04, 0.08),
        (0, 0, 0.08),
        (0, -0.05, 0.08),
        (0, -0.05, 0.0),
    ]
    np.testing.assert_allclose(corners, expected, atol=1e-12)
    points = np.array(
        [traj.cartesian_left_m(float(t))[0] for t in np.linspace(0, traj.duration_s, 601)]
    )
    np.testing.assert_allclose(points[:, 0], start[0], atol=1e-12)
    assert start[1] - points[:, 1].max() == pytest.approx(0.0, abs=1e-12)
    assert start[1] - points[:, 1].min() == pytest.approx(0.05 + 0.04, abs=1e-4), "lower bowl"
    np.testing.assert_allclose(traj.cartesian_left_m(traj.duration_s)[0], start, atol=1e-12)
    for t in traj.corner_times_s:
        np.testing.assert_allclose(traj.cartesian_left_m(t)[1], 0.0, atol=1e-12)


def test_b_path_right_hand_mirror_or_translate() -> None:
    mirror, same = make_trajectory("b-shape"), make_trajectory("b-shape", right_arm="same")
    assert isinstance(mirror, BShapePath) and isinstance(same, BShapePath)
    offset = kinematics.base_position_m(1) - kinematics.base_position_m(0)
    for t in np.linspace(0.0, mirror.duration_s, 23):
        left = mirror.cartesian_m(float(t), 0)[0]
        np.testing.assert_allclose(
            mirror.cartesian_m(float(t), 1)[0], left * [1, -1, 1], atol=1e-12
        )
        np.testing.assert_allclose(same.cartesian_m(float(t), 1)[0], left + offset, atol=1e-12)


# --------------------------------------------------------------------- errors
def test_unknown_name_lists_the_allowed_names() -> None:
    with pytest.raises(UnknownTrajectoryError) as caught:
        make_trajectory("Z")
    message = str(caught.value)
    assert isinstance(caught.value, ValueError)
    assert "\n" not in message and "'Z'" in message
    for name in TRAJECTORIES:
        assert name in message


@pytest.mark.parametrize(
    ("name", "kwargs", "field"),
    [
        ("C", {"speed": 2.0}, "speed"),
        ("C", {"duration_s": -1.0}, "duration_s"),
        ("D", {"duration_s": math.nan}, "duration_s"),
        ("sine", {"amplitude_rad": 3.0}, "joint"),
        ("sine", {"amplitude_rad": [0.1, 0.2]}, "amplitude_rad"),
        ("sine", {"fade_s": 4.0}, "fade_s"),
        ("sine", {"frequency_hz": math.inf}, "frequency_hz"),
        ("b-shape", {"right_arm": "left"}, "right_arm"),
        ("b-shape", {"height_m": 1.0}, "height_m"),
    ],
    ids=[
        "unknown-param",
        "negative-duration",
        "nan-duration",
        "beyond-limits",
        "wrong-count",
        "fade-too-long",
        "infinite-frequency",
        "bad-right-arm",
        "too-tall",
    ],
)
def test_bad_parameters_give_a_one_line_error_naming_the_field(
    name: str, kwargs: dict, field: str
) -> None:
    with pytest.raises(TrajectoryError) as caught:
        make_trajectory(name, **kwargs)
    assert field in str(caught.value) and "\n" not in str(caught.value)


def test_settled_holds_the_start_then_runs_the_trajectory_shifted() -> None:
    from dualarm_hil.host.trajectories import Settled

    inner = make_trajectory("C")
    settled = make_trajectory("C", settle_s=0.5)
    assert isinstance(settled, Settled) and settled.duration_s == inner.duration_s + 0.5
    start = inner.sample(0.0)
    for t in (0.0, 0.2, 0.5):
        held = settled.sample(t)
        np.testing.assert_array_equal(held.q_rad, start.q_rad)
        assert not held.qd_rad_s.any() and not held.qdd_rad_s2.any()
    for t in (0.7, 2.3, 5.2):
        np.testing.assert_array_equal(settled.sample(t).q_rad, inner.sample(t - 0.5).q_rad)
    assert make_trajectory("C", settle_s=0.0).sample(1.0).q_rad.tolist() == (
        inner.sample(1.0).q_rad.tolist())
    with pytest.raises(TrajectoryError, match="settle_s"):
        make_trajectory("C", settle_s=-1.0)


def test_c_periodic_repeats_c_and_rests_at_the_joins() -> None:
    periodic = make_trajectory("C-periodic", 20.0)
    c = make_trajectory("C")
    assert periodic.duration_s == 20.0
    for t in (0.3, 2.7, 4.9):
        for k in (0, 1, 3):
            np.testing.assert_allclose(periodic.sample(t + 5.0 * k).q_rad, c.sample(t).q_rad,
                                       atol=1e-12)
    join = periodic.sample(10.0)
    assert not join.qd_rad_s.any() and not join.qdd_rad_s2.any()
    np.testing.assert_array_equal(periodic.sample(25.0).q_rad, c.sample(0.0).q_rad)
