"""The target loop's cached settings and deadlines: what ``run`` derives once must follow
the state, the settings and the controller it serves."""

from __future__ import annotations

import uuid
from collections.abc import Iterator

import can
import numpy as np
import pytest

from dualarm_hil.dsp_target.controller import ControlLaw, make_controller
from dualarm_hil.dsp_target.output import OutputStage
from dualarm_hil.dsp_target.target import Target, TargetConfig
from dualarm_hil.protocol import codec
from dualarm_hil.protocol.codec import (
    ArmCommand,
    CommandFrame,
    Controller,
    DriveMode,
    HeartbeatFrame,
    StatusFrame,
    TargetState,
)

N = 8
F32 = np.float32
#: Beyond every COMMAND range: the reply's clip is what bounds it.
LOUD = 150.0


class FakeClock:
    """Fake time, moved by the test."""

    def __init__(self) -> None:
        self.t = 100.0

    def now(self) -> float:
        return self.t

    def sleep_until(self, deadline_s: float) -> None:
        self.t = max(self.t, deadline_s)


def controller(kind: str = "adaptive", drive: str = "current") -> ControlLaw:
    return make_controller(kind, None, "decentralized", drive)


class FixedOutput(OutputStage):
    """An output stage that commands ``values`` whatever the law asks (no limits)."""

    def __init__(self, drive: str, values: list[float]) -> None:
        super().__init__(N, drive)
        self.values = values

    def convert(self, torque_nm, velocity_rad_s):
        self.command[:] = self.values
        self.saturated[:] = False
        return self.command, self.saturated


def fixed_controller(kind: str, drive: str, values: list[float]) -> ControlLaw:
    law = controller(kind, drive)
    law.output = FixedOutput(drive, values)
    return law


def loud_controller(kind: str, drive: str) -> ControlLaw:
    """+-150 A or duty: beyond every COMMAND range."""
    return fixed_controller(kind, drive, [LOUD, -LOUD] * (N // 2))


@pytest.fixture
def buses() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    channel = f"tl-{uuid.uuid4().hex}"
    host = can.Bus(interface="virtual", channel=channel)
    dsp = can.Bus(interface="virtual", channel=channel)
    yield host, dsp
    host.shutdown()
    dsp.shutdown()


def send(bus: can.BusABC, *encoded: codec.Encoded) -> None:
    for frame in encoded:
        bus.send(codec.to_can_message(frame))


def tick_frames(tick: int, counts: list[int]) -> list[codec.Encoded]:
    zero = [0.0] * N
    return [codec.encode_sensor(tick, counts), *codec.encode_references(tick, zero, zero, zero),
            codec.encode_sync(tick)]


def pump(target: Target) -> None:
    while (message := target.bus.recv(0.0)) is not None:
        target.handle(message)


def received(bus: can.BusABC) -> list[codec.Frame]:
    frames = []
    while (message := bus.recv(0.0)) is not None:
        frames.append(codec.decode_message(message))
    return frames


def run_passes(target: Target, passes: int, clock: FakeClock, pass_s: float = 1e-3) -> None:
    """``passes`` passes of the loop (a frame or a poll each), ``pass_s`` apart."""
    left = [passes]

    def stop() -> bool:
        left[0] -= 1
        clock.t += pass_s
        return left[0] < 0

    target.run(stop, poll_s=0.0)


def test_run_sends_heartbeats_at_their_period_and_times_out_a_silent_host(buses) -> None:
    host, dsp = buses
    clock = FakeClock()
    config = TargetConfig(sync_timeout_periods=5, sync_timeout_min_s=0.0,
                          heartbeat_period_s=0.01)
    target = Target(dsp, controller(), config, clock, log=lambda _line: None)
    send(host, codec.encode_arm(1, ArmCommand.ARM, Controller.ADAPTIVE, True, DriveMode.CURRENT),
         *tick_frames(0, [0] * N))
    run_passes(target, 5, clock)  # the ARM and tick 0's four frames
    assert target.state == TargetState.RUNNING
    run_passes(target, 3, clock)  # 3 ms without SYNC: not yet 5 periods
    assert target.state == TargetState.RUNNING
    run_passes(target, 40, clock)
    assert target.state == TargetState.SAFE and target.stats.timeouts == 1
    beats = [f for f in received(host) if isinstance(f, HeartbeatFrame)]
    elapsed_s = clock.t - 100.0  # a beat at the first pass, then one every 10 ms
    assert len(beats) == pytest.approx(elapsed_s / 0.01, abs=1)
    assert [b.alive for b in beats] == list(range(len(beats)))
    assert beats[-1].state == TargetState.SAFE


def test_a_new_config_takes_its_sync_timeout_at_once(buses) -> None:
    host, dsp = buses
    clock = FakeClock()
    target = Target(dsp, controller(), TargetConfig(heartbeat_period_s=0.0), clock)
    send(host, codec.encode_arm(1, ArmCommand.ARM, Controller.ADAPTIVE, True, DriveMode.CURRENT),
         *tick_frames(0, [0] * N))
    pump(target)
    clock.t += 0.003
    target.poll()
    assert target.state == TargetState.RUNNING  # the default floor is 0.5 s
    target.config = TargetConfig(sync_timeout_periods=2, sync_timeout_min_s=0.0,
                                 heartbeat_period_s=0.0)
    target.poll()
    assert target.state == TargetState.SAFE


def _replies(host: can.BusABC) -> tuple[CommandFrame, StatusFrame]:
    frames = received(host)
    command = next(f for f in frames if isinstance(f, CommandFrame))
    status = next(f for f in frames if isinstance(f, StatusFrame))
    return command, status


def test_reply_clips_at_the_range_of_the_drive_switched_to(buses) -> None:
    """The clip range and COMMAND's mode follow a controller switch by ARM."""
    host, dsp = buses
    target = Target(dsp, loud_controller("adaptive", "current"), TargetConfig(
        heartbeat_period_s=0.0), FakeClock(), make_controller=loud_controller)
    for alive, drive in enumerate((DriveMode.PWM, DriveMode.CURRENT, DriveMode.PWM)):
        send(host, codec.encode_arm(2 * alive + 1, ArmCommand.DISARM),
             codec.encode_arm(2 * alive + 2, ArmCommand.ARM, Controller.PID, True, drive))
        pump(target)
        send(host, *tick_frames(0, [0] * N))
        pump(target)
        command, status = _replies(host)
        low, high = codec.COMMAND_RANGE[drive]
        assert command.mode == drive and status.state == TargetState.RUNNING
        assert list(command.commands) == pytest.approx([high, low] * (N // 2))


def test_status_counts_follow_every_reject(buses) -> None:
    host, dsp = buses
    target = Target(dsp, controller(), TargetConfig(heartbeat_period_s=0.0), FakeClock())
    send(host, codec.encode_arm(1, ArmCommand.ARM, Controller.ADAPTIVE, True, DriveMode.CURRENT))
    missing = []
    for tick in range(4):
        frames = tick_frames(tick, [0] * N)
        send(host, *(frames[1:] if tick % 2 else frames))  # odd ticks: no SENSOR
        pump(target)
        missing.append(_replies(host)[1].rejects.missing)
    assert missing == [0, 1, 1, 2]
    host.send(codec.to_can_message((0x555, bytes(8))))  # no such ID: unknown
    send(host, *tick_frames(4, [0] * N))
    pump(target)
    assert _replies(host)[1].rejects.unknown == 1


BIG = 3e38  # finite in float32; eight of them sum to inf


@pytest.mark.parametrize(("values", "sent", "non_finite"), [
    ([1.0, np.nan, -2.0, np.inf, -np.inf, 0.5, 0.0, 3.0],
     [1.0, 0.0, -2.0, 0.0, 0.0, 0.5, 0.0, 3.0], 1),
    ([BIG] * N, [codec.COMMAND_RANGE[DriveMode.CURRENT][1]] * N, 0),
], ids=["nan-and-inf-zeroed", "finite-with-an-overflowing-sum"])
def test_non_finite_commands_are_zeroed_and_counted(buses, values, sent, non_finite) -> None:
    host, dsp = buses
    target = Target(dsp, fixed_controller("adaptive", "current", values),
                    TargetConfig(heartbeat_period_s=0.0), FakeClock())
    send(host, codec.encode_arm(1, ArmCommand.ARM, Controller.ADAPTIVE, True, DriveMode.CURRENT),
         *tick_frames(0, [0] * N))
    pump(target)
    command, _ = _replies(host)
    assert list(command.commands) == pytest.approx(sent)
    assert target.stats.non_finite_commands == non_finite
