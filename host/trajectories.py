"""Command generator: reference trajectories with analytic q_r, q̇_r, q̈_r (C²).

Every trajectory gives all 8 joints and holds its final value (zero velocity and
acceleration) after ``duration_s``; before t = 0 it holds its start. All of the
registered ones start at the neutral pose at rest.

| quantity    | unit   |
|-------------|--------|
| t_s         | s      |
| q_rad       | rad    |
| qd_rad_s    | rad/s  |
| qdd_rad_s2  | rad/s² |
| x (B path)  | m, m/s, m/s² (world frame) |

Building blocks:

* :class:`PiecewisePolynomial` — per-joint polynomial pieces merged onto one
  breakpoint grid, so a sample is one bisection and one matrix-vector product.
  Rest-to-rest quintics (:func:`quintic_sequence_pieces`) and trapezoid-like
  velocity profiles with smoothstep corners (:func:`velocity_profile_pieces`)
  both become pieces.
* :class:`FadedSinusoid` — sinusoids about the neutral pose, multiplied by a C²
  window (quintic smoothstep in and out), so q̇ and q̈ start and end at 0.
* :class:`JointSelect` — joints taken from several trajectories.
* :class:`BShapePath` — the letter B in a vertical plane, through the arm's
  analytic inverse kinematics.

The sets C and D are ours: the paper's Figs. 3–6 are not in the text, only that
each of joints 1–4 gets a different trajectory. Joints 5–8 mirror 1–4 (yaw and roll
change sign, pitch stays), so the two arms move symmetrically and never meet.
"""

from __future__ import annotations

import inspect
import itertools
import math
from bisect import bisect_right
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from dualarm_hil.host import kinematics
from dualarm_hil.paper.parameters import (
    JOINTS_PER_ARM,
    N_JOINTS,
    joint_limits_rad,
    neutral_pose_rad,
)

Vector = NDArray[np.float64]

#: Sign of a left-arm joint's excursion from neutral on its right-arm mirror
#: (mirror about the x-z plane: yaw J1 and roll J4 flip, the pitches J2, J3 stay).
MIRROR_SIGNS = (-1.0, 1.0, 1.0, -1.0)


class TrajectoryError(ValueError):
    """A trajectory cannot be built as asked; the message names the parameter."""


class UnknownTrajectoryError(TrajectoryError):
    """The trajectory name is not in :data:`TRAJECTORIES`."""


@dataclass
class Reference:
    """One sample of the reference: position, velocity, acceleration of 8 joints."""

    q_rad: Vector
    qd_rad_s: Vector
    qdd_rad_s2: Vector


class Trajectory(Protocol):
    """A C² joint reference of 8 joints; holds its final value after ``duration_s``."""

    duration_s: float

    def sample(self, t_s: float) -> Reference:
        """Reference at time ``t_s`` (s)."""
        ...


def neutral_rad() -> Vector:
    """The neutral pose of all 8 joints as an array (rad)."""
    return np.array(neutral_pose_rad(), dtype=float)


def _at_rest(q_rad: Vector) -> Reference:
    return Reference(q_rad.copy(), np.zeros(N_JOINTS), np.zeros(N_JOINTS))


# --------------------------------------------------------------------- scalar pieces
#: One polynomial piece of one joint: (t_start_s, t_end_s, coefficients in ascending
#: powers of (t − t_start_s)).
Piece = tuple[float, float, Vector]


def smoothstep(x: float) -> tuple[float, float, float]:
    """Quintic smoothstep S(x) = 10x³ − 15x⁴ + 6x⁵ on [0, 1] and its 1st, 2nd derivatives.

    S'(x) and S''(x) vanish at both ends, which is what makes every blend C².
    """
    x = min(max(x, 0.0), 1.0)
    x2 = x * x
    return (
        x2 * x * (10.0 + x * (-15.0 + 6.0 * x)),
        30.0 * x2 * (1.0 - x) ** 2,
        60.0 * x * (1.0 - x) * (1.0 - 2.0 * x),
    )


def quintic_coefficients(q_start_rad: float, q_end_rad: float, duration_s: float) -> Vector:
    """Rest-to-rest quintic q(τ) = q0 + Δ·S(τ/T), ascending powers of τ."""
    delta = q_end_rad - q_start_rad
    t = duration_s
    return np.array(
        [q_start_rad, 0.0, 0.0, 10 * delta / t**3, -15 * delta / t**4, 6 * delta / t**5]
    )


def velocity_blend_coefficients(
    q_start_rad: float, v_start_rad_s: float, v_end_rad_s: float, duration_s: float
) -> Vector:
    """Position while the velocity goes v0 → v1 as v0 + Δv·S(τ/T) (S quintic smoothstep).

    The integral of that velocity: q0 + v0·τ + Δv·T·(2.5x⁴ − 3x⁵ + x⁶), x = τ/T.
    """
    dv = v_end_rad_s - v_start_rad_s
    t = duration_s
    return np.array(
        [q_start_rad, v_start_rad_s, 0.0, 0.0, 2.5 * dv / t**3, -3.0 * dv / t**4, dv / t**5]
    )


def _poly_value(coefficients: Vector, tau_s: float) -> float:
    return float(np.polynomial.polynomial.polyval(tau_s, coefficients))


def quintic_sequence_pieces(
    waypoints_rad: Sequence[float], times_s: Sequence[float]
) -> list[Piece]:
    """Rest-to-rest quintics through ``waypoints_rad`` reached at ``times_s`` (one joint).

    Consecutive equal waypoints are a dwell. The joint stops at every waypoint, so
    position, velocity and acceleration are continuous at every join.
    """
    if len(waypoints_rad) != len(times_s) or len(times_s) < 2:
        raise TrajectoryError("waypoints_rad and times_s: need two or more of each, same length")
    if any(b <= a for a, b in itertools.pairwise(times_s)):
        raise TrajectoryError(f"times_s: must increase strictly, got {list(times_s)}")
    return [
        (float(t0), float(t1), quintic_coefficients(float(q0), float(q1), float(t1 - t0)))
        for q0, q1, t0, t1 in zip(
            waypoints_rad, waypoints_rad[1:], times_s, times_s[1:], strict=False
        )
    ]


def velocity_profile_pieces(
    q_start_rad: float, times_s: Sequence[float], velocities_rad_s: Sequence[float]
) -> list[Piece]:
    """Velocity knots (t_i, v_i) joined by smoothstep blends (one joint).

    Between two knots of equal velocity the joint cruises; between different ones the
    velocity blends smoothly, so a trapezoid has C² corners. The first and last knot
    velocities must be 0 (start and end at rest).
    """
    if len(times_s) != len(velocities_rad_s) or len(times_s) < 2:
        raise TrajectoryError("times_s and velocities_rad_s: need two or more of each, same length")
    if velocities_rad_s[0] != 0.0 or velocities_rad_s[-1] != 0.0:
        raise TrajectoryError("velocities_rad_s: the first and last knot must be 0 (rest)")
    if any(b <= a for a, b in itertools.pairwise(times_s)):
        raise TrajectoryError(f"times_s: must increase strictly, got {list(times_s)}")
    pieces: list[Piece] = []
    q_rad = float(q_start_rad)
    for t0, t1, v0, v1 in zip(
        times_s, times_s[1:], velocities_rad_s, velocities_rad_s[1:], strict=False
    ):
        coefficients = velocity_blend_coefficients(q_rad, float(v0), float(v1), float(t1 - t0))
        pieces.append((float(t0), float(t1), coefficients))
        q_rad = _poly_value(coefficients, float(t1 - t0))
    return pieces


def trapezoid_move_knots(
    t_start_s: float, displacement_rad: float, peak_speed_rad_s: float, blend_s: float
) -> tuple[list[float], list[float]]:
    """Velocity knots of one trapezoid move of ``displacement_rad`` (rest to rest).

    Area = v·(blend + cruise), so the cruise lasts |Δq|/v − blend (≥ 0 is required).
    """
    cruise_s = abs(displacement_rad) / peak_speed_rad_s - blend_s
    if cruise_s < 0:
        raise TrajectoryError(
            f"peak_speed_rad_s: {peak_speed_rad_s} too high for a move of {displacement_rad} rad "
            f"with {blend_s} s blends"
        )
    v = math.copysign(peak_speed_rad_s, displacement_rad)
    t1, t2 = t_start_s + blend_s, t_start_s + blend_s + cruise_s
    if cruise_s == 0.0:
        return [t_start_s, t1, t1 + blend_s], [0.0, v, 0.0]
    return [t_start_s, t1, t2, t2 + blend_s], [0.0, v, v, 0.0]


def knots_displacement_rad(times_s: Sequence[float], velocities_rad_s: Sequence[float]) -> float:
    """Displacement of velocity knots (exact: a smoothstep blend averages its end speeds)."""
    return sum(
        (t1 - t0) * (v0 + v1) / 2
        for t0, t1, v0, v1 in zip(
            times_s, times_s[1:], velocities_rad_s, velocities_rad_s[1:], strict=False
        )
    )


def mirror_pieces(pieces: Sequence[Piece], sign: float, center_rad: float) -> list[Piece]:
    """Pieces of q' = center + sign·(q − center) (the right arm's mirror of a left joint)."""
    out = []
    for t0, t1, c in pieces:
        mirrored = sign * c
        mirrored[0] = center_rad + sign * (c[0] - center_rad)
        out.append((t0, t1, mirrored))
    return out


def _taylor_shift(coefficients: Vector, shift_s: float) -> Vector:
    """Coefficients of p(σ + d) in powers of σ, from those of p(τ) (d = ``shift_s``)."""
    degree = len(coefficients) - 1
    out = np.zeros_like(coefficients)
    for m in range(degree + 1):
        out[m] = sum(
            coefficients[n] * math.comb(n, m) * shift_s ** (n - m) for n in range(m, degree + 1)
        )
    return out


# --------------------------------------------------------------------- trajectories
class PiecewisePolynomial:
    """Per-joint polynomial pieces on one merged breakpoint grid.

    Each joint holds its start before its first piece and its last value after its
    last piece (so a joint may start late and finish early). Sampling is one
    bisection and one (24 × degree+1) matrix-vector product.
    """

    def __init__(
        self,
        joint_pieces: Sequence[Sequence[Piece]],
        start_rad: Vector,
        duration_s: float | None = None,
    ) -> None:
        if len(joint_pieces) != N_JOINTS:
            raise TrajectoryError(f"joint_pieces: need {N_JOINTS} joints, got {len(joint_pieces)}")
        self._start = np.asarray(start_rad, dtype=float).copy()
        breaks = sorted({0.0, *(t for pieces in joint_pieces for p in pieces for t in p[:2])})
        if duration_s is not None:
            if duration_s < breaks[-1]:
                raise TrajectoryError(
                    f"duration_s: {duration_s} ends before the last piece at {breaks[-1]}"
                )
            breaks = sorted({*breaks, float(duration_s)})
        self.duration_s = float(breaks[-1])
        self._breaks = breaks
        degree = max((len(p[2]) - 1 for pieces in joint_pieces for p in pieces), default=0)
        self._powers = np.arange(degree + 1, dtype=float)
        self._coef = self._merge(joint_pieces, breaks, degree)
        self._final = np.array(
            [
                _joint_value_at(pieces, self._start[j], self.duration_s)
                for j, pieces in enumerate(joint_pieces)
            ]
        )

    def _merge(
        self, joint_pieces: Sequence[Sequence[Piece]], breaks: list[float], degree: int
    ) -> NDArray[np.float64]:
        intervals = max(len(breaks) - 1, 1)
        coef = np.zeros((intervals, 3 * N_JOINTS, degree + 1))
        for k in range(len(breaks) - 1):
            t0, t1 = breaks[k], breaks[k + 1]
            for j, pieces in enumerate(joint_pieces):
                c = _joint_local_coefficients(pieces, self._start[j], t0, 0.5 * (t0 + t1), degree)
                coef[k, j] = c
                coef[k, N_JOINTS + j, :degree] = c[1:] * np.arange(1, degree + 1)
                coef[k, 2 * N_JOINTS + j, : degree - 1] = (
                    c[2:] * np.arange(1, degree) * np.arange(2, degree + 1)
                )
        if len(breaks) == 1:
            coef[0, :N_JOINTS, 0] = self._start
        return coef

    def sample(self, t_s: float) -> Reference:
        """Reference at ``t_s``; holds the start before 0 and the end after ``duration_s``."""
        if t_s >= self.duration_s:
            return _at_rest(self._final)
        if t_s <= 0.0:
            return _at_rest(self._start)
        k = bisect_right(self._breaks, t_s) - 1
        out = self._coef[k] @ ((t_s - self._breaks[k]) ** self._powers)
        return Reference(out[:N_JOINTS], out[N_JOINTS : 2 * N_JOINTS], out[2 * N_JOINTS :])

    @property
    def breakpoints_s(self) -> list[float]:
        """The merged breakpoints (where pieces join)."""
        return list(self._breaks)


def _joint_value_at(pieces: Sequence[Piece], start_rad: float, t_s: float) -> float:
    if not pieces:
        return float(start_rad)
    last = pieces[-1]
    return _poly_value(last[2], min(t_s, last[1]) - last[0]) if t_s >= last[0] else float(start_rad)


def _joint_local_coefficients(
    pieces: Sequence[Piece], start_rad: float, origin_s: float, probe_s: float, degree: int
) -> Vector:
    """Coefficients in powers of (t − origin_s) of the piece covering ``probe_s``."""
    out = np.zeros(degree + 1)
    for t0, t1, c in pieces:
        if t0 <= probe_s < t1:
            shifted = _taylor_shift(np.asarray(c, dtype=float), origin_s - t0)
            out[: len(shifted)] = shifted
            return out
    # Outside every piece the joint rests: at its start before, at its last value after.
    before_all = not pieces or probe_s < pieces[0][0]
    if not before_all:
        gaps = [p for p in pieces if p[1] <= probe_s]
        out[0] = _poly_value(gaps[-1][2], gaps[-1][1] - gaps[-1][0])
    else:
        out[0] = start_rad
    return out


class Hold:
    """Stay at one pose (default the neutral pose) for ``duration_s``."""

    def __init__(self, duration_s: float, q_rad: Vector | None = None) -> None:
        self.duration_s = float(duration_s)
        self._q = neutral_rad() if q_rad is None else np.asarray(q_rad, dtype=float).copy()

    def sample(self, t_s: float) -> Reference:
        """The held pose, at rest."""
        return _at_rest(self._q)


class Settled:
    """Hold the start pose for ``settle_s`` under control, then run ``inner`` from its t = 0.

    A bench's start: brakes released at t = 0 with the arm at its start pose, the controller
    holds it (the integrators take the gravity load) and the motion begins at ``settle_s``.
    Every registered trajectory holds its start before its t = 0, so the shifted sample is the
    whole of it. ``duration_s`` is the settle plus the inner duration; ``settle_s = 0`` is the
    inner trajectory unchanged.
    """

    def __init__(self, inner: Trajectory, settle_s: float) -> None:
        if not (math.isfinite(settle_s) and 0.0 <= settle_s <= 60.0):
            raise TrajectoryError(f"settle_s: {settle_s!r} is out of range [0, 60]")
        self.inner, self.settle_s = inner, float(settle_s)
        self.duration_s = self.settle_s + inner.duration_s

    def sample(self, t_s: float) -> Reference:
        """The inner reference at t − settle_s."""
        return self.inner.sample(t_s - self.settle_s)

    def cartesian_m(self, t_s: float, arm: int) -> tuple[Vector, Vector, Vector]:
        """A Cartesian path's hand position, velocity, acceleration at t − settle_s."""
        return self.inner.cartesian_m(t_s - self.settle_s, arm)  # type: ignore[attr-defined]


class Periodic:
    """``inner`` (a rest-to-rest trajectory ending where it starts) repeated for
    ``duration_s``: C² at the joins, since each repetition starts and ends at rest."""

    def __init__(self, inner: Trajectory, duration_s: float) -> None:
        start, end = inner.sample(0.0), inner.sample(inner.duration_s)
        if np.abs(start.q_rad - end.q_rad).max() > 1e-9 or np.abs(end.qd_rad_s).max() > 1e-9:
            raise TrajectoryError("periodic: the trajectory does not end at rest where it starts")
        self.inner, self.duration_s = inner, float(duration_s)
        self.period_s = inner.duration_s

    def sample(self, t_s: float) -> Reference:
        """The inner reference at t modulo its period (its start before 0 and after the end)."""
        if t_s < 0.0 or t_s >= self.duration_s:
            return self.inner.sample(0.0 if t_s >= self.duration_s else t_s)
        return self.inner.sample(math.fmod(t_s, self.period_s))


class FadedSinusoid:
    """q = center + A·w(t)·sin(2πft) per joint, w a C² window (smoothstep in and out).

    w rises over [0, fade_s] and falls over [T − fade_s, T]; with sin(0) = 0 the
    reference starts at ``center_rad`` at rest and ends there at rest.
    """

    def __init__(
        self,
        duration_s: float,
        amplitude_rad: float | Vector,
        frequency_hz: float | Vector,
        fade_s: float,
        center_rad: Vector | None = None,
    ) -> None:
        if not 0.0 < fade_s <= duration_s / 2:
            raise TrajectoryError(
                f"fade_s: {fade_s} must lie in (0, duration_s/2 = {duration_s / 2}]"
            )
        self.duration_s = float(duration_s)
        self._fade_s = float(fade_s)
        self._amplitude = np.broadcast_to(
            np.asarray(amplitude_rad, dtype=float), (N_JOINTS,)
        ).copy()
        self._omega = (
            2 * np.pi * np.broadcast_to(np.asarray(frequency_hz, dtype=float), (N_JOINTS,))
        )
        self._center = (
            neutral_rad() if center_rad is None else np.asarray(center_rad, dtype=float).copy()
        )

    def _window(self, t_s: float) -> tuple[float, float, float]:
        fade = self._fade_s
        if t_s < fade:
            w, wd, wdd = smoothstep(t_s / fade)
            return w, wd / fade, wdd / fade**2
        if t_s > self.duration_s - fade:
            w, wd, wdd = smoothstep((self.duration_s - t_s) / fade)
            return w, -wd / fade, wdd / fade**2
        return 1.0, 0.0, 0.0

    def sample(self, t_s: float) -> Reference:
        """Reference at ``t_s``; at rest at the center outside [0, duration_s]."""
        if t_s <= 0.0 or t_s >= self.duration_s:
            return _at_rest(self._center)
        w, wd, wdd = self._window(t_s)
        s, c = np.sin(self._omega * t_s), np.cos(self._omega * t_s)
        a, om = self._amplitude, self._omega
        return Reference(
            self._center + a * w * s,
            a * (wd * s + w * om * c),
            a * (wdd * s + 2 * wd * om * c - w * om**2 * s),
        )


class JointSelect:
    """Joints taken from several trajectories: ``parts`` = [(joint indices, trajectory)]."""

    def __init__(self, parts: Sequence[tuple[Sequence[int], Trajectory]]) -> None:
        owners = sorted(j for joints, _ in parts for j in joints)
        if owners != list(range(N_JOINTS)):
            raise TrajectoryError(f"parts: every joint 0..7 exactly once, got {owners}")
        self._parts = [(np.asarray(joints, dtype=int), traj) for joints, traj in parts]
        self.duration_s = max(traj.duration_s for _, traj in parts)

    def sample(self, t_s: float) -> Reference:
        """Each joint's reference from the trajectory that owns it."""
        q, qd, qdd = np.empty(N_JOINTS), np.empty(N_JOINTS), np.empty(N_JOINTS)
        for joints, traj in self._parts:
            ref = traj.sample(t_s)
            q[joints], qd[joints], qdd[joints] = (
                ref.q_rad[joints],
                ref.qd_rad_s[joints],
                ref.qdd_rad_s2[joints],
            )
        return Reference(q, qd, qdd)


# --------------------------------------------------------------------- B path
@dataclass(frozen=True)
class _Segment:
    """A line (radius 0) or an arc of the B, in plane coordinates (u, v) m."""

    start_uv: tuple[float, float]
    end_uv: tuple[float, float]
    center_uv: tuple[float, float] = (0.0, 0.0)
    radius_m: float = 0.0
    start_angle_rad: float = 0.0

    @property
    def length_m(self) -> float:
        if self.radius_m:
            return math.pi * self.radius_m  # every arc of the B is a clockwise half circle
        return math.dist(self.start_uv, self.end_uv)

    def point(
        self, s_m: float
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Position, d/ds and d²/ds² at arc length ``s_m`` (plane coordinates)."""
        if not self.radius_m:
            d = (np.array(self.end_uv) - np.array(self.start_uv)) / self.length_m
            return np.array(self.start_uv) + d * s_m, d, np.zeros(2)
        r = self.radius_m
        phi = self.start_angle_rad - s_m / r  # clockwise
        radial = np.array([math.cos(phi), math.sin(phi)])
        tangent = np.array([math.sin(phi), -math.cos(phi)])
        return np.array(self.center_uv) + r * radial, tangent, -radial / r


def b_segments(height_m: float, upper_bar_m: float, lower_bar_m: float) -> list[_Segment]:
    """The B as one stroke from the stem's foot: stem, upper bowl, back to the stem, lower bowl.

    Plane coordinates: u to the right (as written), v up; bowls of radius h/4.
    """
    h, r, a, b = height_m, height_m / 4, upper_bar_m, lower_bar_m
    half = math.pi / 2
    return [
        _Segment((0.0, 0.0), (0.0, h)),
        _Segment((0.0, h), (a, h)),
        _Segment((a, h), (a, h / 2), center_uv=(a, 3 * h / 4), radius_m=r, start_angle_rad=half),
        _Segment((a, h / 2), (0.0, h / 2)),
        _Segment((0.0, h / 2), (b, h / 2)),
        _Segment((b, h / 2), (b, 0.0), center_uv=(b, h / 4), radius_m=r, start_angle_rad=half),
        _Segment((b, 0.0), (0.0, 0.0)),
    ]


class BShapePath:
    """The letter B drawn by both hands in vertical planes, mapped through the IK.

    The left hand starts at its neutral end-effector position (the foot of the
    stem), in the plane x = x_neutral; u (the writing direction) points along −y,
    so the B reads correctly from behind the robot and the bowls point inwards.
    ``right_arm="mirror"`` (default) draws the mirror image with the right hand
    (bowls inwards too); ``"same"`` draws the same B translated to the right arm's
    base (bowls outwards). Either way the right arm's joints follow from the left's
    (the arms are translated copies with the same axes).

    Time law: each segment is traversed rest to rest with s(τ) = L·S(τ/T) (quintic
    smoothstep), so the hand stops at every corner; T_i ∝ √L_i gives every segment
    the same peak path acceleration. J4 is held at 0. Per sample:
    q_r = IK(x), q̇_r = J⁻¹ẋ, q̈_r = J⁻¹(ẍ − J̇q̇) with the 3×3 position Jacobian.
    """

    def __init__(
        self,
        duration_s: float,
        height_m: float = 0.16,
        upper_bar_m: float = 0.04,
        lower_bar_m: float = 0.05,
        right_arm: str = "mirror",
    ) -> None:
        if right_arm not in ("mirror", "same"):
            raise TrajectoryError(f"right_arm: {right_arm!r} is not one of mirror, same")
        if not 0.02 <= height_m <= 0.2:
            raise TrajectoryError(f"height_m: {height_m} is out of range [0.02, 0.2]")
        self.duration_s = float(duration_s)
        self._segments = b_segments(height_m, upper_bar_m, lower_bar_m)
        lengths = np.array([seg.length_m for seg in self._segments])
        times = np.sqrt(lengths) * (duration_s / np.sqrt(lengths).sum())
        self._starts_s = [0.0, *np.cumsum(times)[:-1].tolist()]
        self._times_s = times.tolist()
        self._origin = kinematics.end_effector_position_m(neutral_rad()[:JOINTS_PER_ARM], arm=0)
        self._right_signs = np.array(
            MIRROR_SIGNS if right_arm == "mirror" else (1.0,) * JOINTS_PER_ARM
        )
        self._right_mirror = right_arm == "mirror"
        self._start = self._left_sample(0.0)

    def _path_state(self, t_s: float) -> tuple[_Segment, float, float, float]:
        k = max(bisect_right(self._starts_s, t_s) - 1, 0)
        seg, duration = self._segments[k], self._times_s[k]
        s, sd, sdd = smoothstep((t_s - self._starts_s[k]) / duration)
        length = seg.length_m
        return seg, length * s, length * sd / duration, length * sdd / duration**2

    def cartesian_left_m(self, t_s: float) -> tuple[Vector, Vector, Vector]:
        """Left hand's reference x, ẋ, ẍ (world, m, m/s, m/s²) at ``t_s``."""
        t_s = min(max(t_s, 0.0), self.duration_s)
        seg, s, sd, sdd = self._path_state(t_s)
        p_uv, dp_ds, d2p_ds2 = seg.point(s)
        v_uv, a_uv = dp_ds * sd, d2p_ds2 * sd**2 + dp_ds * sdd
        return self._to_world(p_uv, self._origin), self._to_world(v_uv), self._to_world(a_uv)

    def cartesian_m(self, t_s: float, arm: int) -> tuple[Vector, Vector, Vector]:
        """Reference x, ẋ, ẍ of ``arm`` (0 left, 1 right) at ``t_s``."""
        x, xd, xdd = self.cartesian_left_m(t_s)
        if arm == 0:
            return x, xd, xdd
        offset = kinematics.base_position_m(1) - kinematics.base_position_m(0)
        if not self._right_mirror:
            return x + offset, xd, xdd
        flip = np.array([1.0, -1.0, 1.0])
        return x * flip, xd * flip, xdd * flip

    @staticmethod
    def _to_world(uv: NDArray[np.float64], origin: Vector | None = None) -> Vector:
        world = np.array([0.0, -uv[0], uv[1]])
        return world if origin is None else world + origin

    def _left_sample(self, t_s: float) -> tuple[Vector, Vector, Vector]:
        x, xd, xdd = self.cartesian_left_m(t_s)
        q = kinematics.inverse_kinematics_rad(x, arm=0)
        jac = kinematics.position_jacobian(q)[:, :3]
        qd = np.zeros(JOINTS_PER_ARM)
        qd[:3] = np.linalg.solve(jac, xd)
        bias = kinematics.end_effector_acceleration_m_s2(q, qd, np.zeros(JOINTS_PER_ARM))
        qdd = np.zeros(JOINTS_PER_ARM)
        qdd[:3] = np.linalg.solve(jac, xdd - bias)
        return q, qd, qdd

    def sample(self, t_s: float) -> Reference:
        """Both arms' joint reference at ``t_s`` (at rest outside [0, duration_s])."""
        q, qd, qdd = self._start if t_s <= 0.0 else self._left_sample(min(t_s, self.duration_s))
        if t_s >= self.duration_s:
            qd, qdd = np.zeros(JOINTS_PER_ARM), np.zeros(JOINTS_PER_ARM)
        signs = self._right_signs
        return Reference(
            np.concatenate([q, signs * q]),
            np.concatenate([qd, signs * qd]),
            np.concatenate([qdd, signs * qdd]),
        )

    @property
    def corner_times_s(self) -> list[float]:
        """Times at which the hand stops at a corner (segment joins)."""
        return self._starts_s[1:]


# --------------------------------------------------------------------- sets C and D
def _mirrored_joint_pieces(left: Sequence[Sequence[Piece]]) -> list[list[Piece]]:
    """8 joints' pieces: the left arm's 4, then their mirror images on joints 5–8."""
    neutral = neutral_rad()
    right = [
        mirror_pieces(pieces, MIRROR_SIGNS[j], float(neutral[j])) for j, pieces in enumerate(left)
    ]
    return [list(p) for p in left] + right


def trajectory_c(duration_s: float = 5.0) -> Trajectory:
    """Set C, four position trajectories (times are fractions of ``duration_s``).

    * J1 (yaw): quintic point-to-point sequence 0 → +0.7 → −0.3 → 0 rad (outwards,
      then inwards); swings the whole arm, couples into J2 and J3.
    * J2 (shoulder pitch): 0.35 → −0.45 → +0.6 → 0.35 rad: lifts the upper arm
      through the horizontal (largest gravity torque) and lowers it far down.
    * J3 (elbow pitch): two periods (0.4 Hz at 5 s) of a faded sinusoid of ±0.45 rad about 1.05.
    * J4 (wrist roll): fast back and forth 0 → +0.7 → −0.7 → 0 rad.
    * J5–J8 mirror J1–J4.
    """
    t = duration_s
    n = neutral_rad()
    j1 = quintic_sequence_pieces([0.0, 0.7, -0.3, 0.0], [0.0, 0.3 * t, 0.65 * t, 0.9 * t])
    j2 = quintic_sequence_pieces([n[1], -0.45, 0.6, n[1]], [0.1 * t, 0.45 * t, 0.8 * t, t])
    j4 = quintic_sequence_pieces(
        [0.0, 0.7, 0.7, -0.7, -0.7, 0.0], [0.05 * t, 0.3 * t, 0.35 * t, 0.7 * t, 0.75 * t, 0.95 * t]
    )
    polys = PiecewisePolynomial(_mirrored_joint_pieces([j1, j2, [], j4]), n)
    sine = FadedSinusoid(t, amplitude_rad=0.45, frequency_hz=2.0 / t, fade_s=0.25 * t)
    return JointSelect([((0, 1, 3, 4, 5, 7), polys), ((2, 6), sine)])


#: Set D at its nominal duration: per joint, velocity knots (s, rad/s).
_D_NOMINAL_S = 5.0


def _d_left_knots() -> list[tuple[list[float], list[float]]]:
    j1_out = trapezoid_move_knots(0.2, 1.0, 0.8, 0.5)
    j1_back = trapezoid_move_knots(2.8, -1.0, 0.8, 0.5)
    j2_up = trapezoid_move_knots(0.4, -0.8, 1.0, 0.5)
    j2_down = trapezoid_move_knots(2.2, 0.8, 0.6, 0.5)
    # J3: a two-step velocity staircase extending the elbow, then one trapezoid back.
    j3_times = [0.3, 0.6, 0.9, 1.2, 1.5, 1.95]
    j3_speeds = [0.0, -0.4, -0.4, -0.8, -0.8, 0.0]
    j3_back = trapezoid_move_knots(2.8, -knots_displacement_rad(j3_times, j3_speeds), 1.0, 0.5)
    # J4: accelerate, reverse without stopping (through zero velocity), come back.
    j4_times = [0.5, 1.0, 1.5, 2.5, 3.0, 3.5]
    j4_speeds = [0.0, 1.2, 1.2, -1.2, -1.2, 0.0]
    return [
        (j1_out[0] + j1_back[0], j1_out[1] + j1_back[1]),
        (j2_up[0] + j2_down[0], j2_up[1] + j2_down[1]),
        (j3_times + j3_back[0], j3_speeds + j3_back[1]),
        (j4_times, j4_speeds),
    ]


def trajectory_d(duration_s: float = _D_NOMINAL_S) -> Trajectory:
    """Set D, four velocity-profile trajectories (trapezoids with C² smoothstep corners).

    At the nominal 5 s (other durations scale time; displacements stay):

    * J1: +1.0 rad at 0.8 rad/s, then −1.0 rad at 0.8 rad/s (0.5 s corners).
    * J2: lift by 0.8 rad at 1.0 rad/s (against gravity), lower it back at 0.6 rad/s.
    * J3: staircase −0.4 → −0.8 rad/s extending the elbow by 0.78 rad, back at 1.0 rad/s.
    * J4: +1.2 rad/s, reversal to −1.2 rad/s without a stop (peak 1.31 rad), back to 0.
    * J5–J8 mirror J1–J4. Every joint ends where it started (the neutral pose).
    """
    scale = duration_s / _D_NOMINAL_S
    n = neutral_rad()
    left = [
        velocity_profile_pieces(n[j], [t * scale for t in times], [v / scale for v in speeds])
        for j, (times, speeds) in enumerate(_d_left_knots())
    ]
    return PiecewisePolynomial(_mirrored_joint_pieces(left), n, duration_s)


def trajectory_sine(
    duration_s: float = 5.0,
    amplitude_rad: float | Sequence[float] = (0.3, 0.3, 0.4, 0.4),
    frequency_hz: float | Sequence[float] = (0.3, 0.4, 0.4, 0.5),
    fade_s: float = 1.25,
) -> Trajectory:
    """Faded sinusoids about the neutral pose, one amplitude/frequency per joint.

    4 values apply to both arms (the right arm mirrored), 8 values to the joints
    one by one, one value to all.
    """
    amplitude = _per_joint("amplitude_rad", amplitude_rad, mirror=True)
    frequency = _per_joint("frequency_hz", frequency_hz, mirror=False)
    return FadedSinusoid(duration_s, amplitude, frequency, fade_s)


def trajectory_c_periodic(duration_s: float = 60.0, period_s: float = 5.0) -> Trajectory:
    """Set C (of ``period_s``) repeated for ``duration_s``: the long runs' trajectory."""
    if not (math.isfinite(period_s) and 0.5 <= period_s <= duration_s):
        raise TrajectoryError(f"period_s: {period_s!r} is out of range [0.5, {duration_s}]")
    return Periodic(trajectory_c(period_s), duration_s)


def trajectory_hold(duration_s: float = 5.0) -> Trajectory:
    """Stay at the neutral pose."""
    return Hold(duration_s)


def trajectory_p2p(
    duration_s: float = 5.0, target_rad: Sequence[float] = (0.4, -0.2, 1.4, 0.6)
) -> Trajectory:
    """Quintic point-to-point: neutral → target (4 or 8 values) → neutral, with dwells."""
    target = _per_joint("target_rad", target_rad, mirror=True, offset_from_neutral=True)
    n = neutral_rad()
    times = [0.0, 0.4 * duration_s, 0.6 * duration_s, duration_s]
    pieces = [
        quintic_sequence_pieces([n[j], target[j], target[j], n[j]], times) for j in range(N_JOINTS)
    ]
    return PiecewisePolynomial(pieces, n)


def trajectory_b_shape(
    duration_s: float = 6.0, height_m: float = 0.16, right_arm: str = "mirror"
) -> Trajectory:
    """The B-shaped Cartesian path (Fig. 10), see :class:`BShapePath`."""
    return BShapePath(duration_s, height_m=height_m, right_arm=right_arm)


def _per_joint(
    name: str, value: float | Sequence[float], mirror: bool, offset_from_neutral: bool = False
) -> Vector:
    values = np.atleast_1d(np.asarray(value, dtype=float))
    if not np.all(np.isfinite(values)):
        raise TrajectoryError(f"{name}: expected finite numbers, got {value!r}")
    if values.size == 1:
        values = np.full(JOINTS_PER_ARM, values[0])
    if values.size == JOINTS_PER_ARM:
        if offset_from_neutral:
            left = values - neutral_rad()[:JOINTS_PER_ARM]
            right = neutral_rad()[:JOINTS_PER_ARM] + np.array(MIRROR_SIGNS) * left
            return np.concatenate([values, right])
        signs = np.array(MIRROR_SIGNS) if mirror else np.ones(JOINTS_PER_ARM)
        return np.concatenate([values, signs * values])
    if values.size == N_JOINTS:
        return values
    raise TrajectoryError(f"{name}: expected 1, 4 or 8 values, got {values.size}")


# --------------------------------------------------------------------- registry
TRAJECTORIES: dict[str, Callable[..., Trajectory]] = {
    "C": trajectory_c,
    "C-periodic": trajectory_c_periodic,
    "D": trajectory_d,
    "b-shape": trajectory_b_shape,
    "hold": trajectory_hold,
    "sine": trajectory_sine,
    "p2p": trajectory_p2p,
}

#: Margin kept from every joint limit by the registered trajectories (rad).
LIMIT_MARGIN_RAD = 0.05


def make_trajectory(
    name: str, duration_s: float | None = None, settle_s: float = 0.0, **params: Any
) -> Trajectory:
    """Build a registered trajectory; check its parameters and joint limits.

    ``settle_s`` > 0 holds the start pose that long first (:class:`Settled`)."""
    if name not in TRAJECTORIES:
        raise UnknownTrajectoryError(
            f"trajectory: {name!r} is not one of {', '.join(TRAJECTORIES)}"
        )
    factory = TRAJECTORIES[name]
    allowed = [p for p in inspect.signature(factory).parameters if p != "duration_s"]
    unknown = sorted(set(params) - set(allowed))
    if unknown:
        raise TrajectoryError(
            f"{name}: unknown parameter {', '.join(unknown)}; "
            f"allowed: {', '.join(allowed) or 'none'}"
        )
    if duration_s is not None:
        if not (math.isfinite(duration_s) and 0.5 <= duration_s <= 3600.0):
            raise TrajectoryError(f"duration_s: {duration_s!r} is out of range [0.5, 3600]")
        params["duration_s"] = float(duration_s)
    trajectory = factory(**params)
    check_joint_limits(trajectory, LIMIT_MARGIN_RAD)
    return Settled(trajectory, settle_s) if settle_s else trajectory


def check_joint_limits(trajectory: Trajectory, margin_rad: float, samples: int = 401) -> None:
    """Raise TrajectoryError if any joint comes within ``margin_rad`` of its limit."""
    times = np.linspace(0.0, trajectory.duration_s, samples)
    q = np.array([trajectory.sample(float(t)).q_rad for t in times])
    if not np.all(np.isfinite(q)):
        raise TrajectoryError("parameters: the trajectory is not finite everywhere")
    for j in range(N_JOINTS):
        lower, upper = joint_limits_rad(j)
        low, high = float(q[:, j].min()), float(q[:, j].max())
        if low < lower + margin_rad or high > upper - margin_rad:
            raise TrajectoryError(
                f"joint {j + 1}: range [{low:.3f}, {high:.3f}] rad leaves the limits "
                f"[{lower:.3f}, {upper:.3f}] minus {margin_rad} rad margin"
            )


# Task trajectories (ISO 9283 cycles, peg-in-hole) live beside their tasks.
from dualarm_hil.host.task_trajectories import TASK_TRAJECTORIES  # noqa: E402

TRAJECTORIES.update(TASK_TRAJECTORIES)
