"""Resolvers: floor quantization at 2π/(8096·N), multi-turn, signed, noise, offsets, stuck."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dualarm_hil.host.resolver import (
    RESOLUTION_RAD,
    ResolverError,
    Resolvers,
    counts_to_joint_rad,
    joint_rad_to_counts,
)
from dualarm_hil.paper.parameters import N_JOINTS, neutral_pose_rad

GEAR = [100, 80, 200, 75, 100, 80, 200, 75]
NEUTRAL = np.array(neutral_pose_rad())


@pytest.mark.parametrize("joint", range(N_JOINTS), ids=[f"J{j + 1}" for j in range(N_JOINTS)])
def test_quantization_step_is_two_pi_over_8096_n(joint: int) -> None:
    step_rad = 2 * math.pi / (8096 * GEAR[joint])
    assert Resolvers().resolution_rad[joint] == step_rad
    resolvers = Resolvers()
    for k in (0, 1, 7, 8095, 8096, 12345, -1, -8096, -54321):
        q = np.zeros(N_JOINTS)
        q[joint] = (k + 1e-6) * step_rad  # just above the edge of count k
        assert resolvers.counts(q)[joint] == k
        q[joint] = (k - 1e-6) * step_rad  # just below it
        assert resolvers.counts(q)[joint] == k - 1
        q[joint] = (k + 0.999) * step_rad  # the top of count k
        assert resolvers.counts(q)[joint] == k


def test_negative_angles_round_down() -> None:
    q = np.full(N_JOINTS, -0.1) * RESOLUTION_RAD
    np.testing.assert_array_equal(joint_rad_to_counts(q), np.full(N_JOINTS, -1))
    np.testing.assert_array_equal(joint_rad_to_counts(-q), np.zeros(N_JOINTS))


def test_counts_are_multi_turn_and_int64() -> None:
    turns = 3.25  # motor revolutions
    q = turns * 2 * math.pi / np.array(GEAR, dtype=float)
    counts = Resolvers().counts(q + 0.5 * RESOLUTION_RAD)
    assert counts.dtype == np.int64
    np.testing.assert_array_equal(counts, np.full(N_JOINTS, 3.25 * 8096))
    np.testing.assert_array_equal(Resolvers().counts(-q - 0.5 * RESOLUTION_RAD), -3.25 * 8096 - 1)


def test_counts_to_joint_rad_inverts_within_one_count() -> None:
    q = np.random.default_rng(3).uniform(-3, 3, N_JOINTS)
    angle = counts_to_joint_rad(Resolvers().counts(q))
    assert np.all(angle <= q) and np.all(q - angle < RESOLUTION_RAD)
    np.testing.assert_array_equal(counts_to_joint_rad(np.array([1] * 8)), RESOLUTION_RAD)
    np.testing.assert_array_equal(
        Resolvers().counts_to_joint_rad(np.array([2] * 8)), 2 * RESOLUTION_RAD
    )


def test_noise_is_seeded_rounded_and_reproducible() -> None:
    a, b, c = Resolvers(2.0, seed=7), Resolvers(2.0, seed=7), Resolvers(2.0, seed=8)
    ideal = joint_rad_to_counts(NEUTRAL)
    runs = [np.array([r.counts(NEUTRAL) for _ in range(2000)]) for r in (a, b, c)]
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])
    noise = runs[0] - ideal
    assert noise.dtype == np.int64
    assert abs(noise.mean()) < 0.1 and noise.std() == pytest.approx(2.0, rel=0.05)
    a.reset(seed=7)
    np.testing.assert_array_equal(a.counts(NEUTRAL), runs[0][0])


def test_no_noise_by_default() -> None:
    resolvers = Resolvers(seed=1)
    for _ in range(10):
        np.testing.assert_array_equal(resolvers.counts(NEUTRAL), joint_rad_to_counts(NEUTRAL))


def test_stuck_holds_the_last_count_until_unstuck() -> None:
    resolvers = Resolvers()
    q = NEUTRAL.copy()
    held = resolvers.counts(q)[2]
    resolvers.stick(2)
    assert resolvers.stuck[2] and not resolvers.stuck[3]
    for _ in range(5):
        q += 0.01
        counts = resolvers.counts(q)
        assert counts[2] == held
        assert counts[3] == joint_rad_to_counts(q)[3], "the other joints still follow"
    resolvers.unstick(2)
    assert resolvers.counts(q)[2] == joint_rad_to_counts(q)[2] != held


def test_stuck_at_a_given_value_and_before_any_reading() -> None:
    resolvers = Resolvers()
    resolvers.stick(0)  # no reading yet: holds the next one
    resolvers.stick(5, value=-42)
    first = resolvers.counts(NEUTRAL)
    later = resolvers.counts(NEUTRAL + 0.2)
    assert later[0] == first[0] == joint_rad_to_counts(NEUTRAL)[0]
    assert later[5] == first[5] == -42


def test_stuck_joint_keeps_the_noise_of_the_others_unchanged() -> None:
    clean, faulty = Resolvers(1.5, seed=4), Resolvers(1.5, seed=4)
    faulty.stick(1, value=0)
    for _ in range(20):
        a, b = clean.counts(NEUTRAL), faulty.counts(NEUTRAL)
        np.testing.assert_array_equal(np.delete(a, 1), np.delete(b, 1))


def test_offset_counts_shift_the_reading() -> None:
    resolvers = Resolvers()
    offset = np.array([5, -3, 0, 0, 100, 0, 0, -1])
    resolvers.offset_counts = offset
    np.testing.assert_array_equal(resolvers.offset_counts, offset)
    np.testing.assert_array_equal(resolvers.counts(NEUTRAL), joint_rad_to_counts(NEUTRAL) + offset)


@pytest.mark.parametrize(
    ("action", "field"),
    [
        (lambda r: r.counts(np.zeros(7)), "q_joint_rad"),
        (lambda r: r.counts(np.full(8, math.inf)), "q_joint_rad"),
        (lambda r: r.stick(8), "joint"),
        (lambda r: r.unstick(-1), "joint"),
        (lambda r: setattr(r, "offset_counts", np.zeros(8) + 0.5), "offset_counts"),
        (lambda r: Resolvers(noise_counts_std=-1.0), "noise_counts_std"),
    ],
    ids=[
        "short-angles",
        "infinite-angle",
        "joint-too-high",
        "negative-joint",
        "float-offset",
        "negative-noise",
    ],
)
def test_bad_values_raise_one_line_errors_naming_the_field(action, field: str) -> None:
    with pytest.raises(ResolverError) as caught:
        action(Resolvers())
    assert field in str(caught.value) and "\n" not in str(caught.value)
