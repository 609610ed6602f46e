"""The fault grammar and the injector, without processes."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import can
import numpy as np
import pytest

from dualarm_hil.host.faults import (
    KINDS,
    FaultInjector,
    FaultSpecError,
    describe_faults,
    parse_fault,
    parse_time_s,
)


def _msg(can_id: int = 0x030, length: int = 48) -> can.Message:
    return can.Message(arbitration_id=can_id, data=bytes(range(length)), is_fd=True,
                       is_extended_id=False)


@pytest.mark.parametrize(
    ("text", "seconds"),
    [("1.5", 1.5), ("1.5s", 1.5), ("300ms", 0.3), ("250us", 250e-6), ("2e-3", 2e-3)],
)
def test_times(text: str, seconds: float) -> None:
    assert parse_time_s(text, "x", "t") == pytest.approx(seconds)


@pytest.mark.parametrize(
    ("spec", "kind", "params", "window"),
    [
        ("latency=0.3ms,dir=both@1.0..2.0", "latency", {"delay_s": 3e-4, "dir": "both"},
         (1.0, 2.0)),
        ("latency=1ms,dir=up,ids=0x020+0x021", "latency",
         {"delay_s": 1e-3, "dir": "up", "ids": frozenset({0x20, 0x21})}, (0.0, math.inf)),
        ("jitter=normal:0.2ms:0.1ms", "jitter", {"dist": "normal", "args": (2e-4, 1e-4)},
         (0.0, math.inf)),
        ("drop=ge:0.01:0.5:0.05:0.3", "drop",
         {"model": "ge", "p_gb": 0.01, "p_bg": 0.5, "loss_good": 0.05, "loss_bad": 0.3},
         (0.0, math.inf)),
        ("crash@2.0,restart=0.1s", "crash", {"restart": 0.1}, (2.0, math.inf)),
        ("sensor=offset:2:50", "sensor", {"mode": "offset", "joint": 1, "counts": 50},
         (0.0, math.inf)),
        ("payload=4,arm=left@2.5", "payload", {"mass_kg": 4.0, "arm": "left"}, (2.5, math.inf)),
        ("bus-off@1.0..1.02", "bus-off", {}, (1.0, 1.02)),
    ],
    ids=["latency", "latency-ids", "jitter", "ge", "crash-restart", "sensor-offset", "payload",
         "bus-off"],
)
def test_specs_parse(spec: str, kind: str, params: dict[str, object],
                     window: tuple[float, float]) -> None:
    fault = parse_fault(spec)
    assert fault.kind == kind
    for key, value in params.items():
        assert fault.params[key] == pytest.approx(value) if isinstance(value, float) else \
            fault.params[key] == value
    assert (fault.start_s, fault.end_s) == pytest.approx(window)


@pytest.mark.parametrize(
    ("spec", "problem"),
    [
        ("latency=fast", "not a time"),
        ("lag=1ms", "unknown kind"),
        ("latency", "needs a value"),
        ("stall", "needs a time"),
        ("stall@1.0", "needs a window"),
        ("latency=1ms,dir=sideways", "dir="),
        ("latency=1ms,colour=red", "not allowed"),
        ("drop=1.5", "out of range"),
        ("jitter=normal:1ms", "jitter is"),
        ("sensor=stuck:9", "out of range"),
        ("bus-off@2..1", "after its start"),
        ("crash@1..2", "single time"),
    ],
)
def test_bad_specs_show_the_grammar(spec: str, problem: str) -> None:
    with pytest.raises(FaultSpecError) as error:
        parse_fault(spec)
    message = str(error.value)
    assert problem in message and "KIND[=VALUE]" in message and "\n" not in message


def test_every_kind_has_an_example_in_the_listing() -> None:
    listing = describe_faults()
    for kind in KINDS:
        assert f"--fault {kind}" in listing


def test_frame_faults_respect_direction_ids_and_window() -> None:
    injector = FaultInjector([parse_fault("latency=1ms,dir=up,ids=0x020@1..2")])
    assert injector.frame("up", _msg(0x020), 1.5).delay_s == pytest.approx(1e-3)
    assert injector.frame("down", _msg(0x020), 1.5).delay_s == 0.0
    assert injector.frame("up", _msg(0x021), 1.5).delay_s == 0.0
    assert injector.frame("up", _msg(0x020), 2.5).delay_s == 0.0


def test_bus_off_loses_everything_in_its_window() -> None:
    injector = FaultInjector([parse_fault("bus-off@1..1.02")])
    assert injector.frame("down", _msg(), 1.01).message is None
    assert injector.frame("up", _msg(), 1.01).message is None
    assert injector.frame("up", _msg(), 1.03).message is not None
    assert injector.counts["bus-off_dropped"] == 2


@pytest.mark.parametrize("bits", [1, 3])
def test_corruption_flips_exactly_the_bits_asked(bits: int) -> None:
    injector = FaultInjector([parse_fault(f"corrupt=1.0,bits={bits}")], seed=3)
    original = _msg()
    verdict = injector.frame("down", original, 0.0)
    assert verdict.corrupted and verdict.message is not None
    flipped = sum(bin(a ^ b).count("1") for a, b in zip(original.data, verdict.message.data,
                                                         strict=True))
    assert flipped == bits
    assert injector.counts["corrupt_down"] == 1


def _losses(spec: str, seed: int, frames: int = 20000) -> np.ndarray:
    injector = FaultInjector([parse_fault(spec)], seed=seed)
    return np.array([injector.frame("down", _msg(), 0.0).message is None for _ in range(frames)])


def test_independent_drops_hit_their_rate_and_are_reproducible() -> None:
    lost = _losses("drop=0.05", seed=1)
    assert 0.045 < lost.mean() < 0.055
    assert (lost == _losses("drop=0.05", seed=1)).all()
    assert not (lost == _losses("drop=0.05", seed=2)).all()


def test_gilbert_elliott_drops_come_in_bursts() -> None:
    # Stationary bad share p_gb / (p_gb + p_bg) = 0.01 / 0.11; loss 0.9 there, 0 in good.
    lost = _losses("drop=ge:0.01:0.1:0:0.9", seed=4)
    assert 0.05 < lost.mean() < 0.11
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, lost.astype(int), 0])))[::2]
    independent = _losses(f"drop={lost.mean():.4f}", seed=4)
    runs_independent = np.diff(np.flatnonzero(np.diff(np.r_[0, independent.astype(int), 0])))[::2]
    assert runs.mean() > 3 * runs_independent.mean()


def test_jitter_is_never_negative() -> None:
    injector = FaultInjector([parse_fault("jitter=normal:0:0.3ms")], seed=0)
    delays = [injector.frame("down", _msg(), 0.0).delay_s for _ in range(2000)]
    assert min(delays) >= 0.0
    assert 0.1e-3 < float(np.mean(delays)) < 0.4e-3


@pytest.mark.parametrize(
    "spec", ["stall@1..1.05", "babble=1000@1..2", "sensor=stuck:2@1..2"],
    ids=["stall", "babble", "sensor"],
)
def test_windowed_faults_start_and_end_once(spec: str) -> None:
    injector = FaultInjector([parse_fault(spec)])
    events = [(tick, a.event) for tick in range(3000)
              for a in injector.actions(tick, tick * 1e-3)]
    fault = parse_fault(spec)
    assert events == [(round(fault.start_s * 1000), "start"), (round(fault.end_s * 1000), "end")]
    assert [e["event"] for e in injector.events] == ["start", "end"]


def test_crash_restarts_after_its_delay() -> None:
    injector = FaultInjector([parse_fault("crash@1.0,restart=0.1s")])
    events = [(tick, a.event) for tick in range(2000)
              for a in injector.actions(tick, tick * 1e-3)]
    assert events == [(1000, "start"), (1100, "restart")]


def test_a_new_kind_is_one_registered_class() -> None:
    from dualarm_hil.host.faults import (
        FAULT_KINDS,
        FaultSubject,
        TickFault,
        Window,
        grammar,
        parse_number,
        register_fault,
    )

    @register_fault
    @dataclass(frozen=True, kw_only=True)
    class Nudge(TickFault):
        kind: ClassVar[str] = "nudge"
        window: ClassVar[Window] = Window.REQUIRED
        keys: ClassVar[dict[str, Any]] = {
            "joint": ("joint", lambda spec, v: int(parse_number(v, spec, "joint", 1, 8)) - 1),
        }
        examples = (("nudge=2@1..2,joint=3", "joint 3 nudged by 2 N·m"),)
        torque_nm: float
        joint: int = 0

        @classmethod
        def parse_value(cls, spec: str, value: str) -> dict[str, Any]:
            return {"torque_nm": parse_number(value, spec, "nudge", 0.0, 100.0)}

        def act(self, host: FaultSubject, event: str) -> None:
            host.plant.nudges.append((event, self.joint, self.torque_nm))

    try:
        fault = parse_fault("nudge=2@1..2,joint=3")
        assert isinstance(fault, Nudge) and (fault.torque_nm, fault.joint) == (2.0, 2)
        assert "nudge" in grammar() and "--fault nudge=2" in describe_faults()
        with pytest.raises(FaultSpecError, match="needs a window"):
            parse_fault("nudge=2@1")

        nudges: list[tuple[str, int, float]] = []

        class Subject:
            plant = type("Plant", (), {"nudges": nudges})()

        injector = FaultInjector([fault])
        for tick in range(2500):
            for action in injector.actions(tick, tick * 1e-3):
                action.fault.act(Subject(), action.event)  # type: ignore[arg-type]
        assert nudges == [("start", 2, 2.0), ("end", 2, 2.0)]
    finally:
        del FAULT_KINDS["nudge"]
