"""Link timing (the modelled wire times, with babbling nodes) and actuation (commands taking
effect on the sub-step grid, stale ones discarded, the brakes), in-process."""

from __future__ import annotations

import numpy as np
import pytest

from dualarm_hil.host.actuation import Brakes, CommandSchedule, PendingCommand, is_late
from dualarm_hil.host.faults import Babble, parse_fault
from dualarm_hil.host.linktiming import link_timing
from dualarm_hil.protocol.bus import BusSpec
from dualarm_hil.protocol.errors import ConfigError
from tests.host.fakes import timing


def _babble(spec: str) -> Babble:
    fault = parse_fault(spec)
    assert isinstance(fault, Babble)
    return fault


def test_frames_end_in_arbitration_order_and_sync_last() -> None:
    link = timing()
    ends = link.frame_ends_s
    assert ends == sorted(ends) and len(ends) == 4
    assert 0 < link.command_wire_s < 1e-3 and link.status_wire_s > 0
    assert 0 < link.load < 1


def test_babble_delays_our_frames_and_the_command() -> None:
    link = timing()
    babble = [_babble("babble=20000,id=0x001,len=64")]
    assert link.host_frame_ends_s(babble, 0.01)[-1] > link.frame_ends_s[-1]
    assert link.command_end_s(0.01, babble) > 0.01 + link.command_wire_s
    assert link.host_frame_ends_s([], 0.01) == link.frame_ends_s
    assert link.command_end_s(0.01, []) == pytest.approx(0.01 + link.command_wire_s)


def test_babble_load_is_rate_times_frame_time() -> None:
    link = timing()
    fault = _babble("babble=1000,len=8")
    assert link.babble_load([fault]) == pytest.approx(1000 * link.config.frame_time_s(8, 1))


def test_a_bus_too_slow_for_the_period_is_a_bus_config_error() -> None:
    with pytest.raises(ConfigError, match=r"^bus:"):
        link_timing(BusSpec.parse("uvcan:x,fd=0,bitrate=125000"), 1e-3)


def _command(arrival_s: float, tick: int, value: float) -> PendingCommand:
    return PendingCommand(arrival_s, tick, np.full(8, value))


def test_commands_take_effect_at_the_first_substep_after_arrival() -> None:
    schedule = CommandSchedule()
    schedule.add(_command(0.30e-3, 0, 1.0))
    assert schedule.take_effect(0.25e-3) == 0 and schedule.in_effect_tick == -1
    assert schedule.take_effect(0.50e-3) == 1 and schedule.in_effect[0] == 1.0
    assert schedule.take_effect(0.75e-3) == 0  # zero-order hold


def test_an_older_command_arriving_later_is_discarded_as_stale() -> None:
    schedule = CommandSchedule()
    schedule.add(_command(0.1e-3, 2, 2.0))
    schedule.add(_command(0.2e-3, 1, 1.0))  # reordered by jitter
    assert schedule.take_effect(0.25e-3) == 1
    assert schedule.in_effect_tick == 2 and schedule.discarded_stale == 1


def test_clear_drops_everything_in_flight_and_in_effect() -> None:
    schedule = CommandSchedule()
    schedule.add(_command(0.0, 0, 1.0))
    schedule.take_effect(0.0)
    schedule.add(_command(1e-3, 1, 1.0))
    schedule.clear()
    assert not schedule.in_effect.any() and schedule.take_effect(1.0) == 0


def test_brakes_hold_like_a_spring_damper_and_slip_at_their_limit() -> None:
    brakes = Brakes(inertia_kgm2=np.ones(8), bandwidth_rad_s=100.0, holding_torque_nm=50.0)
    q = np.zeros(8)
    assert not brakes.torque_nm(q, q).any()
    brakes.engage(q)
    small = brakes.torque_nm(np.full(8, 1e-3), np.zeros(8))
    assert small == pytest.approx(np.full(8, -10.0))  # K = J ω² = 1e4 N·m/rad
    assert brakes.torque_nm(np.full(8, 1.0), np.zeros(8)) == pytest.approx(np.full(8, -50.0))
    brakes.release()
    assert not brakes.engaged


@pytest.mark.parametrize(("arrival_s", "late"), [(1.0e-3, False), (1.001e-3, True),
                                                 (float("nan"), True)],
                         ids=["at-next-sync", "after-next-sync", "never"])
def test_late_means_after_the_next_sync(arrival_s: float, late: bool) -> None:
    assert is_late(arrival_s, 0.0, 1e-3) is late


@pytest.mark.parametrize(("period_s", "data_bitrate"), [(0.002, 5_000_000), (0.001, 5_000_000),
                                                        (0.0005, 12_000_000)],
                         ids=["2ms", "1ms", "0.5ms"])
def test_the_lowest_data_rate_whose_schedule_fits(period_s: float, data_bitrate: int) -> None:
    from dualarm_hil.host.linktiming import DATA_BITRATES, data_bitrate_for

    assert data_bitrate_for(period_s) == data_bitrate
    lower = [rate for rate in DATA_BITRATES if rate < data_bitrate]
    for rate in lower:  # every lower rate is refused at this period
        with pytest.raises(ConfigError):
            link_timing(BusSpec(interface="uvcan", channel="x", data_bitrate=rate), period_s)
    with pytest.raises(ConfigError, match="no CAN FD data rate"):
        data_bitrate_for(0.0002)
