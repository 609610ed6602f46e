"""Peg-in-hole geometry and trial metrics (PyBullet collision queries, no bench)."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pybullet as p
import pytest

from dualarm_hil.host.peg import (
    ContactParameters,
    PegGeometry,
    PegInsertion,
    build_fixture_and_table,
    set_contact,
    tip_ik_rad,
    tip_position_m,
    trial_metrics,
)

TOP_M = np.array([0.0, 0.0, 1.0])
DIRECTIONS_RAD = [k * 2 * math.pi / 7 for k in range(7)]  # not aligned with the 24 staves


@pytest.fixture
def world() -> Iterator[tuple[int, list[int], int, PegGeometry]]:
    geometry = PegGeometry(clearance_mm=0.5, chamfer_mm=1.0)
    client = p.connect(p.DIRECT)
    fixtures, _ = build_fixture_and_table(client, geometry, TOP_M)
    radius_m, length_m = geometry.peg_radius_mm * 1e-3, geometry.peg_length_mm * 1e-3
    shape = p.createCollisionShape(p.GEOM_CYLINDER, radius=radius_m, height=length_m,
                                   physicsClientId=client)
    peg = p.createMultiBody(0.1, shape, -1, [0, 0, 3], physicsClientId=client)
    for body in (*fixtures, peg):
        set_contact(client, body, -1, ContactParameters())
    yield client, fixtures, peg, geometry
    p.disconnect(client)


def _clearance_mm(world: tuple[int, list[int], int, PegGeometry], offset_mm: float,
                  direction_rad: float, tip_depth_mm: float) -> float:
    """Smallest distance peg–fixture (negative: overlap) with the peg's tip at that depth."""
    client, fixtures, peg, geometry = world
    offset = np.array([math.cos(direction_rad), math.sin(direction_rad), 0.0]) * offset_mm
    centre = TOP_M + (offset + np.array([0, 0, geometry.peg_length_mm / 2 - tip_depth_mm])) * 1e-3
    p.resetBasePositionAndOrientation(peg, centre.tolist(), [0, 0, 0, 1], physicsClientId=client)
    points = [c for f in fixtures for c in p.getClosestPoints(peg, f, 0.01,
                                                               physicsClientId=client)]
    return min((c[8] for c in points), default=0.01) * 1e3


@pytest.mark.parametrize("direction_rad", DIRECTIONS_RAD[::3])
def test_a_centred_peg_fits_with_the_stated_clearance(world, direction_rad: float) -> None:
    for depth_mm in (2.0, 10.0, 25.0):
        gap_mm = _clearance_mm(world, 0.0, direction_rad, depth_mm)
        # the 24-gon's corners add at most r(1/cos(pi/24) - 1) = 0.09 mm
        assert 0.5 - 1e-3 <= gap_mm <= 0.5 + 0.1


@pytest.mark.parametrize("direction_rad", DIRECTIONS_RAD)
def test_an_offset_within_the_clearance_enters_straight(world, direction_rad: float) -> None:
    for depth_mm in (1.0, 10.0, 25.0):
        assert _clearance_mm(world, 0.4, direction_rad, depth_mm) > 0.0


@pytest.mark.parametrize("direction_rad", DIRECTIONS_RAD)
def test_an_offset_beyond_clearance_plus_chamfer_cannot_enter(world, direction_rad: float) -> None:
    # 1.7 mm > 0.5 + 1.0 mm: the peg's rim overlaps the fixture's flat top as soon as it
    # is 0.2 mm below the mouth (no chamfer under it there).
    assert _clearance_mm(world, 1.7, direction_rad, 0.2) < 0.0


@pytest.mark.parametrize("direction_rad", DIRECTIONS_RAD)
def test_the_chamfer_catches_an_offset_the_clearance_does_not(world, direction_rad: float) -> None:
    # 1.2 mm: clear of the mouth's flat top (on the chamfer), blocked deeper in the bore.
    assert _clearance_mm(world, 1.2, direction_rad, -0.3) > 0.0
    assert _clearance_mm(world, 1.2, direction_rad, 5.0) < 0.0


def test_the_insertion_ends_on_the_bore_axis_at_the_insertion_depth() -> None:
    geometry = PegGeometry()
    insertion = PegInsertion(geometry)
    end = insertion.sample(insertion.duration_s)
    tip = tip_position_m(end.q_rad[:4], geometry.tool_forearm_m)
    target = geometry.hole_top_m() - [0, 0, geometry.insert_depth_mm * 1e-3]
    assert tip == pytest.approx(target, abs=1e-9)
    assert end.q_rad[1] == pytest.approx(0.0, abs=1e-9)  # upper arm horizontal
    assert end.q_rad[2] == pytest.approx(math.pi / 2, abs=1e-9)  # forearm vertical


def test_tip_ik_inverts_tip_fk() -> None:
    forearm_m = PegGeometry().tool_forearm_m
    q = np.array([0.3, 0.2, 1.2, 0.0])
    assert tip_ik_rad(tip_position_m(q, forearm_m), forearm_m) == pytest.approx(q)


def test_descent_velocity_is_the_derivative_of_its_position() -> None:
    insertion = PegInsertion(PegGeometry())
    t = insertion.descent_start_s + 0.6
    h = 1e-5
    before, now, after = (insertion.sample(t + d) for d in (-h, 0.0, h))
    assert now.qd_rad_s == pytest.approx((after.q_rad - before.q_rad) / (2 * h), abs=1e-6)
    assert now.qdd_rad_s2 == pytest.approx((after.qd_rad_s - before.qd_rad_s) / (2 * h),
                                           abs=1e-3)


def _columns(depth_mm: list[float], force_n: list[float]) -> dict[str, np.ndarray]:
    t = np.arange(len(depth_mm)) * 0.01
    return {"t_s": t, "depth_mm": np.array(depth_mm), "lateral_mm": np.zeros(len(t)),
            "force_n": np.array(force_n)}


def test_metrics_of_an_insertion() -> None:
    depth = list(np.linspace(-5, 20, 50)) + [20.0] * 10
    metrics = trial_metrics(_columns(depth, [1.0] * 60), PegGeometry(), 0.0, 10.0)
    assert metrics["success"] and not metrics["jammed"]
    assert metrics["insertion_time_s"] == pytest.approx(0.45, abs=0.011)


def test_metrics_of_a_jam() -> None:
    depth = list(np.linspace(-5, 0.5, 20)) + [0.5] * 40
    force = [0.0] * 20 + [40.0] * 40
    metrics = trial_metrics(_columns(depth, force), PegGeometry(), 0.0, 10.0)
    assert metrics["jammed"] and not metrics["success"]
    assert metrics["max_contact_force_n"] == 40.0
    assert metrics["insertion_time_s"] is None


def test_a_stall_without_force_is_no_jam() -> None:
    depth = list(np.linspace(-5, 0.5, 20)) + [0.5] * 40
    metrics = trial_metrics(_columns(depth, [0.0] * 60), PegGeometry(), 0.0, 10.0)
    assert not metrics["jammed"] and not metrics["success"]


def test_erp_and_cfm_follow_the_time_step() -> None:
    contact = ContactParameters(stiffness_n_m=1e6, damping_n_s_m=2e3)
    assert contact.erp_cfm(0.25e-3) == pytest.approx((250 / 2250, 1 / 2250))
    assert contact.erp_cfm(1e-3)[0] > contact.erp_cfm(0.25e-3)[0]
