"""The host loop in-process: a fake bus with a scripted target, the lock-step clock, the
real plant. What a period leaves (latency, late, missing), the watchdog, the fault layer."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from dualarm_hil.host.clocks import VirtualClock
from dualarm_hil.host.hostloop import Host
from dualarm_hil.paper.parameters import DSP_CYCLE_S
from dualarm_hil.protocol import codec
from tests.host.fakes import COMMAND_A, FakeBus, FakeTarget, FakeTargetControl, make_host, timing


@pytest.fixture
def hosts() -> Iterator[list[Host]]:
    made: list[Host] = []
    yield made
    for host in made:
        host.plant.close()
        host.bus.shutdown()


def _host(hosts: list[Host], fake: FakeTarget, **kwargs: object) -> tuple[Host, FakeBus]:
    bus = FakeBus(fake)
    host = make_host(bus, **kwargs)  # type: ignore[arg-type]
    hosts.append(host)
    host.arm_target(timeout_s=2.0)
    return host, bus


def test_lockstep_latency_is_the_modelled_arrival(hosts: list[Host]) -> None:
    target = FakeTarget(cycles=3000)
    host, _ = _host(hosts, target)
    record = host.run_tick()
    link = timing()
    expected_s = link.frame_ends_s[-1] + 3000 * DSP_CYCLE_S + link.command_wire_s
    assert record.latency_s == pytest.approx(expected_s, abs=1e-12)
    assert not record.late and not record.missing and record.dsp_cycles == 3000
    assert target.syncs == [0]


def test_a_command_acts_at_its_exact_arrival(hosts: list[Host]) -> None:
    host, _ = _host(hosts, FakeTarget(cycles=3000))
    segments_before = host.stepper.segments
    record = host.run_tick()
    # arrival ≈ 0.83 ms: the period is cut there, COMMAND(0) acts from that instant on
    assert host.schedule.in_effect_tick == 0 and host.counters.commands_received == 1
    assert np.all(host.schedule.in_effect == COMMAND_A)
    assert host.stepper.segments - segments_before == 2  # t_0 → arrival → t_1
    assert host.plant.time_s == pytest.approx(1e-3, abs=1e-15)
    assert 0.0 < record.latency_s < 1e-3
    host.run_tick()
    assert host.schedule.in_effect_tick == 1
    assert host.schedule.discarded_stale == 0


def test_lockstep_speculates_the_first_segment_and_keeps_it(hosts: list[Host]) -> None:
    """Tick 0 has no cycle count yet (its speculation is rewound); from then on the fake
    target's constant cycles put COMMAND(k) where it was predicted."""
    host, _ = _host(hosts, FakeTarget(cycles=3000))
    for _ in range(5):
        host.run_tick()
    assert (host.stepper.speculations_kept, host.stepper.speculations_rewound) == (4, 1)
    assert host.stepper.segments == 10


def test_frames_go_out_in_due_order_each_tick(hosts: list[Host]) -> None:
    host, bus = _host(hosts, FakeTarget())
    sent_before = len(bus.sent)
    host.run_tick()
    ids = [m.arbitration_id for m in bus.sent[sent_before:]]
    assert ids == [codec.SENSOR_ID, codec.REFERENCE_A_ID, codec.REFERENCE_B_ID, codec.SYNC_ID]


def test_uplink_latency_fault_makes_the_command_late(hosts: list[Host]) -> None:
    host, _ = _host(hosts, FakeTarget(), faults=("latency=0.5ms,dir=up,ids=0x020",))
    record = host.run_tick()
    assert record.late and not record.missing
    assert record.latency_s > 1e-3
    assert host.counters.late_commands == 1


def test_missing_replies_trip_the_watchdog_with_the_cause(hosts: list[Host]) -> None:
    target = FakeTarget(answers=lambda tick: tick < 5)
    host, _ = _host(hosts, target, watchdog_periods=3)
    records = [host.run_tick() for _ in range(10)]
    assert [r.missing for r in records[:5]] == [False] * 5
    assert all(r.missing for r in records[5:])
    # COMMAND(4) takes effect at its arrival in period 4: periods 5, 6 and 7 have
    # nothing new, and the watchdog trips at the third.
    assert host.safe_state == {"tick": 7, "cause": "missing commands"}
    assert host.in_safe_state


def test_stalled_target_reads_nothing_in_lockstep(hosts: list[Host]) -> None:
    control = FakeTargetControl()
    host, _ = _host(hosts, FakeTarget(), faults=("stall@0.002..0.004",), target=control)
    records = [host.run_tick() for _ in range(6)]
    assert control.calls == ["pause", "resume"]
    assert [r.missing for r in records] == [False, False, True, True, False, False]
    assert host.counters.stall_dropped_frames == 8  # 4 frames in each of 2 stalled periods
    assert VirtualClock.drops_frames_to_stalled_target


def test_crash_and_restart_act_on_the_target(hosts: list[Host]) -> None:
    control = FakeTargetControl()
    host, _ = _host(hosts, FakeTarget(), faults=("crash@0.001,restart=0.002",), target=control)
    for _ in range(4):
        host.run_tick()
    assert control.calls == ["kill", "restart"]


def test_sensor_and_payload_faults_act_on_resolvers_and_plant(hosts: list[Host]) -> None:
    host, _ = _host(hosts, FakeTarget(), faults=("sensor=offset:2:50@0.001..0.002",
                                                 "payload=1.5,arm=right@0.001"))
    host.run_tick()
    assert host.resolvers.offset_counts[1] == 0
    host.run_tick()
    assert host.resolvers.offset_counts[1] == 50
    assert host.plant.payload_kg == (4.0, 1.5)
    host.run_tick()
    assert host.resolvers.offset_counts[1] == 0


def test_babble_fault_reaches_the_babbler_at_start_and_end(hosts: list[Host]) -> None:
    calls: list[tuple[str, bool]] = []
    host, _ = _host(hosts, FakeTarget(), faults=("babble=1000@0.001..0.002",),
                    babbler=lambda fault, start: calls.append((fault.spec, start)))
    for _ in range(3):
        host.run_tick()
    assert calls == [("babble=1000@0.001..0.002", True), ("babble=1000@0.001..0.002", False)]


def test_corrupted_command_is_counted_and_not_applied(hosts: list[Host]) -> None:
    host, _ = _host(hosts, FakeTarget(), faults=("corrupt=1.0,dir=up,ids=0x020",))
    record = host.run_tick()
    assert record.missing
    assert host.counters.rejects.crc == 1
    assert host.schedule.in_effect_tick == -1


@pytest.mark.parametrize("reorder", [False, True], ids=["in-order", "reorder-1"])
def test_jitter_keeps_the_senders_order_unless_told(hosts: list[Host], reorder: bool) -> None:
    spec = "jitter=uniform:0:3ms,dir=down" + (",reorder=1" if reorder else "")
    host, bus = _host(hosts, FakeTarget(), faults=(spec,), watchdog_periods=1000)
    sent_before = len(bus.sent)
    for _ in range(30):
        host.run_tick()
    frames = [codec.decode_message(m) for m in bus.sent[sent_before:]
              if m.arbitration_id in (codec.SENSOR_ID, codec.SYNC_ID)]
    ticks = [frame[0] for frame in frames]
    in_order = ticks == sorted(ticks)
    assert in_order if not reorder else not in_order  # 3 ms of jitter at 1 kHz reorders


def test_periods_the_host_lost_are_not_the_targets_but_not_endless(hosts: list[Host]) -> None:
    from dualarm_hil.host.hostloop import HOST_OVERRUN_LIMIT_PERIODS

    target = FakeTarget(answers=lambda tick: tick < 3)
    host, _ = _host(hosts, target, watchdog_periods=3)
    host.clock.host_lost_period = lambda tick: tick >= 3  # type: ignore[method-assign]
    for _ in range(3 + HOST_OVERRUN_LIMIT_PERIODS - 1):
        host.run_tick()
    assert host.safe_state is None  # the silent periods were the host's own, not blamed
    assert host.counters.host_overrun_periods == HOST_OVERRUN_LIMIT_PERIODS - 1
    host.run_tick()
    assert host.safe_state == {"tick": 2 + HOST_OVERRUN_LIMIT_PERIODS, "cause": "host overrun"}


def test_the_last_period_is_scored_once_the_host_finishes(hosts: list[Host]) -> None:
    """A period's row and error statistics are written while the next one waits for the
    target; finish() writes the last one before the logs close."""
    host, _ = _host(hosts, FakeTarget(cycles=3000))
    for _ in range(4):
        host.run_tick()
    assert host.stats.ticks == 3  # the fourth period's row is still due
    host.finish()
    assert host.stats.ticks == 4
    host.finish()  # nothing left: idempotent
    assert host.stats.ticks == 4
