"""The two clocks in-process, against a fake exchange: how each waits for replies, when it
stops, and what else it brings to a run (target options, babble processes, pacing)."""

from __future__ import annotations

import gc
import time
from dataclasses import dataclass, field

import can
import pytest

from dualarm_hil.host.clocks import (
    CLOCK_NAMES,
    WALL_DRAIN_AFTER_COMMAND_FRAMES,
    VirtualClock,
    WallClock,
    make_clock,
)
from dualarm_hil.host.hostloop import TickRecord
from dualarm_hil.host.target_proc import Babbler
from tests.host.fakes import FakeBus, timing


@dataclass
class FakeExchange:
    """The host as a clock sees it: scripted awaited replies and downlink, recorded calls."""

    bus: FakeBus = field(default_factory=FakeBus)
    period_s: float = 1e-3
    awaiting: int = 0
    pointless: bool = False
    downlink_due_s: float | None = None
    delivered_until: list[float] = field(default_factory=list)
    modelled: list[int] = field(default_factory=list)
    measured: list[tuple[int, float]] = field(default_factory=list)
    warmed: int = 0
    waits_used: int = 0

    def deliver_until(self, limit_s: float) -> None:
        self.delivered_until.append(limit_s)
        if self.downlink_due_s is not None and self.downlink_due_s < limit_s:
            self.downlink_due_s = None

    def next_downlink_due_s(self) -> float | None:
        return self.downlink_due_s

    def awaiting_replies(self) -> bool:
        return self.awaiting > 0

    def use_wait(self, model: VirtualClock) -> None:
        self.waits_used += 1

    def waiting_pointless(self) -> bool:
        return self.pointless

    def receive_measured(self, msg: can.Message, now_s: float, tick: int,
                         record: TickRecord) -> None:
        self.measured.append((msg.arbitration_id, now_s))
        record.missing = False

    def receive_modelled(self, msg: can.Message, tick: int, record: TickRecord,
                         model: VirtualClock) -> None:
        self.modelled.append(msg.arbitration_id)
        self.awaiting -= 1

    def warm_up(self) -> int:
        self.warmed += 1
        return 0


def _frames(*ids: int) -> list[can.Message]:
    return [can.Message(arbitration_id=i, data=b"", is_extended_id=False) for i in ids]


def test_virtual_clock_waits_until_every_awaited_reply_is_in() -> None:
    exchange = FakeExchange(awaiting=2)
    exchange.bus.rx.extend(_frames(0x20, 0x21, 0x22))
    VirtualClock(timing()).collect_replies(exchange, 0, TickRecord())
    assert exchange.modelled == [0x20, 0x21]  # the third frame waits for the next period
    assert len(exchange.bus.rx) == 1
    assert exchange.waits_used == 1  # the host's reply-independent work, once per period


def test_virtual_clock_gives_up_after_its_reply_timeout() -> None:
    exchange = FakeExchange(awaiting=1)
    started = time.perf_counter()
    VirtualClock(timing(), reply_timeout_s=0.02).collect_replies(exchange, 0, TickRecord())
    assert exchange.modelled == []
    assert time.perf_counter() - started >= 0.02


def test_virtual_clock_does_not_wait_for_a_stopped_target() -> None:
    exchange = FakeExchange(awaiting=1, pointless=True)
    exchange.bus.rx.extend(_frames(0x20))
    VirtualClock(timing()).collect_replies(exchange, 0, TickRecord())
    assert exchange.modelled == [] and exchange.bus.recv_timeouts == []


def test_virtual_clock_delivers_the_whole_period_before_the_replies() -> None:
    exchange = FakeExchange(awaiting=1)
    VirtualClock(timing()).before_replies(exchange, 0.0)
    assert exchange.delivered_until == [1e-3]
    assert not VirtualClock(timing()).host_lost_period(0)  # lock-step has no schedule


def test_wall_clock_stops_as_soon_as_the_command_is_in() -> None:
    """Once COMMAND(k) is in, the frames already received beside it (STATUS(k)) are taken
    without waiting, a bounded number of them: the clock does not wait for more."""
    exchange = FakeExchange()
    exchange.bus.rx.extend(_frames(0x20, 0x21, *[0x702] * 10))
    clock = WallClock(timing())
    clock.start()
    clock.collect_replies(exchange, 0, TickRecord())
    taken = [can_id for can_id, _ in exchange.measured]
    assert taken == [0x20, 0x21] + [0x702] * (WALL_DRAIN_AFTER_COMMAND_FRAMES - 1)
    assert len(exchange.bus.rx) == 12 - len(taken)
    assert exchange.bus.recv_timeouts[1:] == [0.0] * WALL_DRAIN_AFTER_COMMAND_FRAMES


def test_wall_clock_waits_no_longer_than_the_next_due_host_frame() -> None:
    exchange = FakeExchange()
    clock = WallClock(timing())
    clock.start()  # t0 is 2 periods ahead: now_s() ≈ -2 ms
    exchange.downlink_due_s = -1.5e-3
    record = TickRecord(missing=False)
    clock.collect_replies(exchange, 0, record)
    assert exchange.bus.recv_timeouts and exchange.bus.recv_timeouts[0] <= 0.5e-3 + 1e-4
    assert exchange.downlink_due_s is None  # it went out when its time came


def test_wall_clock_behind_schedule_takes_what_is_there() -> None:
    exchange = FakeExchange()
    exchange.bus.rx.extend(_frames(0x21, 0x702))
    clock = WallClock(timing())
    clock.start()
    time.sleep(0.004)  # the window of tick 0 (until t0 + 0.75 ms) is over
    clock.collect_replies(exchange, 0, TickRecord())
    assert [can_id for can_id, _ in exchange.measured] == [0x21, 0x702]
    assert exchange.bus.recv_timeouts[-1] == 0.0


def test_wall_clock_counts_overruns() -> None:
    clock = WallClock(timing())
    clock.begin_period(0)
    time.sleep(0.003)
    clock.begin_period(1)  # t_1 + Ts already passed
    assert clock.overruns == 1


@pytest.mark.parametrize("name", CLOCK_NAMES)
def test_each_clock_brings_what_its_run_needs(name: str) -> None:
    clock = make_clock(name, timing())
    exchange = FakeExchange()
    clock.warm_up(exchange)
    babbler = clock.babble_processes("uvcan:x")
    with clock.pacing():
        gc_during = gc.isenabled()
    clock.begin_period(0)  # the wall clock fixes t0 (and its epoch) at the first period
    if name == "virtual":
        options = clock.target_options()
        assert "--sync-timeout-s" in options
        assert float(options[options.index("--spin-us") + 1]) == clock.bus_spin_s * 1e6 > 0
        assert babbler is None and exchange.warmed == 0 and gc_during
        assert clock.log_time(1.25) == 1.25
        assert clock.host_frame_ends_s([], 0.0) == timing().frame_ends_s
    else:
        assert clock.target_options() == ["--wake-before-sync-us", "300.0"]
        assert clock.bus_spin_s > 0  # the host spins for the reply; its target polls
        assert isinstance(babbler, Babbler) and exchange.warmed == 1 and not gc_during
        assert clock.log_time(1.25) > 1e9  # epoch time
        assert clock.host_frame_ends_s([], 0.0) == [0.0] * 4
    assert gc.isenabled()


def test_wall_clock_runs_the_idle_work_only_with_time_to_spare() -> None:
    """The host's log formatting goes before t_k when t_k is far enough, never when late."""
    clock = WallClock(timing())
    calls: list[int] = []
    clock.begin_period(0, lambda: calls.append(0))  # t_0 is two periods ahead
    assert calls == [0]
    time.sleep(0.01)  # now ten periods behind
    clock.begin_period(1, lambda: calls.append(1))
    assert calls == [0]
