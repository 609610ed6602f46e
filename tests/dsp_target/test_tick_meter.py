"""TickMeter: precomputed per-frame cycles give exactly the full model's counts."""

from __future__ import annotations

import random

import pytest

from dualarm_hil.dsp_target.budget import RX_STAGES, TickMeter, cycles_per_tick, database_message

FRAMES = ("SENSOR", "REFERENCE_A", "REFERENCE_B", "SYNC")


@pytest.mark.parametrize(("kind", "drive"), [
    ("adaptive", "current"), ("adaptive", "pwm"), ("pid", "current"), ("pid", "pwm"),
], ids=["adaptive-current", "adaptive-pwm", "pid-current", "pid-pwm"])
def test_nominal_tick_equals_cycles_per_tick(kind: str, drive: str) -> None:
    meter = TickMeter(kind, drive_mode=drive)
    for _ in range(3):  # the second and third tick reuse the cached costs
        for name in FRAMES:
            meter.frame_in(name, database_message(name).length, "accepted")
        tick = meter.tick(computed=True)
        assert tick.cycles == cycles_per_tick(kind, 8, drive_mode=drive).cycles
        assert tick.time_s == pytest.approx(tick.cycles * 50e-9)


def test_breakdown_of_random_ticks_matches_the_total() -> None:
    rng = random.Random(7)
    meter = TickMeter("adaptive")
    names = [*FRAMES, None, "ARM"]
    for _ in range(300):
        for _ in range(rng.randint(0, 8)):
            meter.frame_in(rng.choice(names), rng.choice((5, 16, 48, 64)), rng.choice(RX_STAGES))
        tick = meter.tick(rng.random() < 0.8, rng.randint(0, 8))
        assert tick.breakdown().cycles == tick.cycles


def test_frames_are_charged_to_one_tick_only() -> None:
    meter = TickMeter("pid")
    meter.frame_in(None, 64, "unknown")
    first = meter.tick(computed=False)
    second = meter.tick(computed=False)
    assert first.cycles > second.cycles and len(first.frames) == 1 and not second.frames


def test_configure_switches_the_compute_cost() -> None:
    meter = TickMeter("adaptive")
    adaptive = meter.tick(computed=True).cycles
    meter.configure("pid", "decentralized", "current")
    assert meter.tick(computed=True).cycles < adaptive
