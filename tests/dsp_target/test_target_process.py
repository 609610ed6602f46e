"""The target's interrupt loop: in process (virtual bus, fake clock) and as a real process
over the userspace vcan against a scripted host."""

from __future__ import annotations

import re
import signal
import struct
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np
import pytest

from dualarm_hil.dsp_target.budget import (
    C80_COSTS,
    DEFAULT_CLOCK,
    CycleCount,
    _add_parts,
    compute_ops,
    cycles_per_tick,
    io_ops,
    law_options,
)
from dualarm_hil.dsp_target.controller import ControlLaw, make_controller
from dualarm_hil.dsp_target.target import Target, TargetConfig
from dualarm_hil.protocol import codec
from dualarm_hil.protocol.bus import open_bus
from dualarm_hil.protocol.codec import (
    ArmCommand,
    CommandFrame,
    DriveMode,
    NodeId,
    StatusFrame,
    TargetState,
)
from dualarm_hil.protocol.e2e import frame_crc
from dualarm_hil.protocol.errors import RejectCounters
from dualarm_hil.protocol.uvcan import channel_dir

N = 8
F32 = np.float32
DUALARM_HIL = Path(sys.executable).with_name("dualarm-hil")
STARTUP_S = 20.0
REPLY_S = 3.0
STOPPED = re.compile(r"^dualarm-hil target: stopped by (SIGTERM|SIGINT) after (\d+) ticks")


# --------------------------------------------------------------------------- scripted host
@dataclass
class Host:
    """Sends the host's frames of a tick and collects the target's replies."""

    bus: can.BusABC
    alive: int = 0
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(3))
    counts: np.ndarray = field(default_factory=lambda: np.arange(N) * 1000)

    def send(self, encoded: codec.Encoded) -> None:
        self.bus.send(codec.to_can_message(encoded))

    def arm(self, controller: codec.Controller = codec.Controller.ADAPTIVE, reset: bool = True,
            drive: DriveMode = DriveMode.CURRENT, command: ArmCommand = ArmCommand.ARM) -> None:
        self.alive = (self.alive + 1) & 0xFF
        self.send(codec.encode_arm(self.alive, command, controller, reset, drive))

    def inputs(self, tick: int) -> tuple[list[int], list[float], list[float], list[float]]:
        """Deterministic per-tick counts and reference."""
        self.counts = self.counts + self.rng.integers(-30, 30, N)
        q_r = (0.05 * np.sin(0.3 * tick + np.arange(N))).astype(F32)
        qd_r = (0.2 * np.cos(0.3 * tick + np.arange(N))).astype(F32)
        qdd_r = (-0.5 * np.sin(0.3 * tick + np.arange(N))).astype(F32)
        return [int(c) for c in self.counts], q_r.tolist(), qd_r.tolist(), qdd_r.tolist()

    def frames(self, tick: int, values, sensor: bool = True, sync: bool = True) -> None:
        counts, q_r, qd_r, qdd_r = values
        if sensor:
            self.send(codec.encode_sensor(tick, counts))
        for encoded in codec.encode_references(tick, q_r, qd_r, qdd_r):
            self.send(encoded)
        if sync:
            self.send(codec.encode_sync(tick))

    def replies(self, tick: int, timeout_s: float = REPLY_S) -> tuple[CommandFrame, StatusFrame]:
        """COMMAND(tick) and STATUS(tick), skipping heartbeats and older replies."""
        command = status = None
        deadline = time.monotonic() + timeout_s
        while command is None or status is None:
            remaining = deadline - time.monotonic()
            assert remaining > 0, f"no COMMAND/STATUS of tick {tick} within {timeout_s} s"
            message = self.bus.recv(remaining)
            if message is None:
                continue
            frame = codec.decode_message(message)
            if isinstance(frame, CommandFrame) and frame.tick == tick:
                command = frame
            elif isinstance(frame, StatusFrame) and frame.tick == tick:
                status = frame
        return command, status

    def tick(self, tick: int, values=None, **kwargs) -> tuple[CommandFrame, StatusFrame]:
        values = values or self.inputs(tick)
        self.frames(tick, values, **kwargs)
        return self.replies(tick)


def reference_controller(kind: str = "adaptive", drive: str = "current") -> ControlLaw:
    """The controller the target builds with its default options."""
    return make_controller(kind, None, "decentralized", drive, n_joints=N, period_s=0.001)


def expected_command(controller: ControlLaw, values, outputs: list | None = None) -> list[float]:
    counts, q_r, qd_r, qdd_r = values
    out = controller.step(counts, np.array(q_r, F32), np.array(qd_r, F32), np.array(qdd_r, F32))
    if outputs is not None:
        outputs.append(out)
    return out.command.astype(F32).tolist()


def nominal_cycles(saturated: int, kind: str = "adaptive", drive: str = "current") -> int:
    """Cycles of a tick with every frame in and ``saturated`` drives clipped.

    A clipped joint skips its gain integrals (anti-windup), so it costs fewer cycles.
    """
    parts = io_ops(N, drive)
    options = law_options(reference_controller(kind, drive).gains)  # the default set's
    _add_parts(parts, compute_ops(kind, N, "decentralized", drive, saturated, options))
    return CycleCount(parts, C80_COSTS, DEFAULT_CLOCK).cycles


def raw_message(can_id: int, data: bytes, **flags: bool) -> can.Message:
    return can.Message(arbitration_id=can_id, data=data, is_fd=True, bitrate_switch=True,
                       is_extended_id=flags.pop("is_extended_id", False), **flags)


# --------------------------------------------------------------------------- in process
class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0
        self.sleeps: list[float] = []

    def now(self) -> float:
        return self.t

    def sleep_until(self, deadline_s: float) -> None:
        self.sleeps.append(deadline_s - self.t)
        self.t = max(self.t, deadline_s)


@pytest.fixture
def loop() -> Iterator[tuple[Host, Target, FakeClock]]:
    """A Target on a python-can virtual bus (fake in a unit test of one piece)."""
    channel = f"vt-{uuid.uuid4().hex}"
    target_bus = can.Bus(interface="virtual", channel=channel)
    host_bus = can.Bus(interface="virtual", channel=channel)
    clock = FakeClock()
    config = TargetConfig(sync_timeout_periods=5, sync_timeout_min_s=0.0, heartbeat_period_s=0.0)
    target = Target(target_bus, reference_controller(), config, clock,
                    make_controller=lambda kind, drive: reference_controller(kind, drive))
    yield Host(host_bus), target, clock
    target_bus.shutdown()
    host_bus.shutdown()


def pump(host: Host, target: Target) -> None:
    """Hand every frame the host sent to the target."""
    while (message := target.bus.recv(0.0)) is not None:
        target.handle(message)
    target.poll()


def step(host: Host, target: Target, tick: int, values=None, **kwargs):
    values = values or host.inputs(tick)
    host.frames(tick, values, **kwargs)
    pump(host, target)
    return values, host.replies(tick, timeout_s=0.5)


def test_in_process_states_timeout_and_rearm(loop) -> None:
    host, target, clock = loop
    _, (command, status) = step(host, target, 0)
    assert status.state == TargetState.DISARMED and not any(command.commands)
    host.arm()
    pump(host, target)
    assert target.state == TargetState.ARMED
    for tick in range(3):
        clock.t += 0.001
        _, (command, status) = step(host, target, tick)
    assert status.state == TargetState.RUNNING and any(command.commands)
    clock.t += 0.0045  # 4.5 ms since the last SYNC: not yet 5 periods
    target.poll()
    assert target.state == TargetState.RUNNING
    clock.t += 0.001
    target.poll()
    assert target.state == TargetState.SAFE and target.controller.frozen
    _, (command, status) = step(host, target, 3)
    assert status.state == TargetState.SAFE and not any(command.commands)
    host.arm(reset=False)
    pump(host, target)
    _, (command, status) = step(host, target, 0)  # the host may restart its ticks
    assert status.state == TargetState.RUNNING and any(command.commands)
    assert not target.controller.frozen
    host.arm(command=ArmCommand.DISARM)
    pump(host, target)
    _, (command, status) = step(host, target, 1)
    assert status.state == TargetState.DISARMED and not any(command.commands)


def test_in_process_timeout_floor_for_slow_lockstep_hosts() -> None:
    config = TargetConfig(period_s=0.001, sync_timeout_periods=5, sync_timeout_min_s=0.5)
    assert config.sync_timeout_s == 0.5
    assert TargetConfig(period_s=0.2, sync_timeout_periods=5).sync_timeout_s == pytest.approx(1.0)


def test_in_process_missing_sensor_is_held_one_period_then_not_computed(loop) -> None:
    host, target, _ = loop
    host.arm()
    pump(host, target)
    mirror = reference_controller()
    sent = []
    for tick in range(3):
        values, (command, _) = step(host, target, tick)
        assert list(command.commands) == expected_command(mirror, values)
        sent.append(values[0])
    # tick 3: SENSOR missing, counts held as the tick-2 counts advanced by their last difference
    values = host.inputs(3)
    _, (command, status) = step(host, target, 3, values, sensor=False)
    held_counts = [2 * c - p for c, p in zip(sent[2], sent[1], strict=True)]
    assert list(command.commands) == expected_command(mirror, (held_counts, *values[1:]))
    assert status.rejects.missing == 1 and target.stats.held_sensor == 1
    # tick 4: missing again, older than one period: not computed, zero command
    _, (command, status) = step(host, target, 4, sensor=False)
    assert not any(command.commands) and status.rejects.missing == 2
    assert target.stats.not_computed == 1
    _, (command, status) = step(host, target, 5)
    assert any(command.commands) and status.state == TargetState.RUNNING


def test_in_process_hold_compute_waits_the_modelled_time(loop) -> None:
    host, target, clock = loop
    target.config = TargetConfig(hold_compute=True, heartbeat_period_s=0.0)
    host.arm()
    pump(host, target)
    mirror, outputs = reference_controller(), []
    values, _ = step(host, target, 0)
    expected_command(mirror, values, outputs)
    values, (_, status) = step(host, target, 1)
    expected_command(mirror, values, outputs)
    assert clock.sleeps[-1] == pytest.approx(status.dsp_cycles * 50e-9)
    assert status.dsp_cycles == nominal_cycles(int(outputs[-1].saturated.sum()))


def test_in_process_arm_switches_controller_pid_then_computed_torque(loop) -> None:
    host, target, _ = loop
    host.arm(codec.Controller.PID, drive=DriveMode.PWM)
    pump(host, target)
    mirror, outputs = reference_controller("pid", "pwm"), []
    for tick in range(2):
        values, (command, status) = step(host, target, tick)
        assert command.mode == DriveMode.PWM
        assert list(command.commands) == expected_command(mirror, values, outputs)
    clipped = int(outputs[-1].saturated.sum())
    assert status.dsp_cycles == nominal_cycles(clipped, "pid", "pwm")
    host.arm(codec.Controller.COMPUTED_TORQUE)  # while RUNNING: refused (issue 13)
    pump(host, target)
    assert target.rejects.refused == 1 and target.controller.kind == "pid"
    host.arm(command=ArmCommand.DISARM)
    host.arm(codec.Controller.COMPUTED_TORQUE)  # from DISARMED a switchable target switches
    pump(host, target)
    assert target.rejects.range == 0 and target.controller.kind == "computed-torque"
    step(host, target, 0)  # charges the refused ARM, DISARM and ARM frames
    _, (command, status) = step(host, target, 1)
    assert command.mode == DriveMode.CURRENT
    # the first tick after ARM (no previous count, clipped drives) differs by a few %
    expected = cycles_per_tick("computed-torque", N).cycles
    assert status.dsp_cycles == pytest.approx(expected, rel=0.05)
    assert status.dsp_cycles > cycles_per_tick("pid", N).cycles + 1000


# --------------------------------------------------------------------------- real process
@dataclass
class TargetProcess:
    process: subprocess.Popen[str]
    host: Host
    channel: str


def start_target(*options: str) -> TargetProcess:
    channel = f"tgt-{uuid.uuid4().hex[:12]}"
    process = subprocess.Popen(
        [str(DUALARM_HIL), "target", "--bus", f"uvcan:{channel}", *options],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    bus = open_bus(f"uvcan:{channel}")
    heartbeat = codec.HEARTBEAT_IDS[NodeId.TARGET]
    deadline = time.monotonic() + STARTUP_S
    while True:  # the first heartbeat says the target's socket is bound
        assert process.poll() is None, process.communicate()[1]
        assert time.monotonic() < deadline, "the target sent no heartbeat"
        message = bus.recv(0.2)
        if message is not None and message.arbitration_id == heartbeat:
            break
    return TargetProcess(process, Host(bus), channel)


@pytest.fixture
def target_process() -> Iterator[TargetProcess]:
    started = start_target("--sync-timeout-periods", "5", "--sync-timeout-s", "0.2")
    yield started
    if started.process.poll() is None:
        started.process.kill()
        started.process.communicate(timeout=10)
    started.host.bus.shutdown()


def test_process_replies_to_each_sync_with_the_controllers_command(target_process) -> None:
    host = target_process.host
    host.arm()
    mirror, outputs = reference_controller(), []
    for tick in range(6):
        values = host.inputs(tick)
        command, status = host.tick(tick, values)
        assert command.tick == status.tick == tick
        assert command.mode == DriveMode.CURRENT
        assert list(command.commands) == expected_command(mirror, values, outputs)
        nominal = nominal_cycles(int(outputs[-1].saturated.sum()))
        assert status.state == TargetState.RUNNING
        assert status.rejects == RejectCounters()
        # tick 0 also pays for the ARM frame; later ticks are the nominal tick
        assert status.dsp_cycles > nominal if tick == 0 else status.dsp_cycles == nominal
    assert any(abs(c) > 1e-3 for c in command.commands)


def _bad_crc(encoded: codec.Encoded) -> codec.Encoded:
    can_id, data = encoded
    return can_id, bytes([data[0] ^ 0x5A]) + data[1:]


def _nan_reference(tick: int) -> codec.Encoded:
    """REFERENCE_A with a NaN q_r and a correct CRC: only the range check rejects it."""
    can_id, data = codec.encode_references(tick, [0.0] * N, [0.0] * N, [0.0] * N)[0]
    payload = bytearray(data)
    payload[5:9] = struct.pack("<f", float("nan"))
    payload[0] = frame_crc(can_id, payload)
    return can_id, bytes(payload)


def test_process_counts_garbage_and_keeps_replying(target_process) -> None:
    host = target_process.host
    host.arm()
    mirror = reference_controller()
    values = host.inputs(0)
    command, clean = host.tick(0, values)
    assert list(command.commands) == expected_command(mirror, values)
    rng = np.random.default_rng(11)
    values = host.inputs(1)
    garbage = [
        raw_message(0x123, bytes(8)),  # unknown ID
        raw_message(int(rng.integers(0x200, 0x6FF)), bytes(rng.integers(0, 256, 12).tolist())),
        raw_message(codec.SENSOR_ID, bytes(10)),  # wrong length
        raw_message(codec.SYNC_ID, bytes(5), is_extended_id=True),  # extended: unknown
        can.Message(arbitration_id=codec.SYNC_ID, is_remote_frame=True, dlc=5),  # remote
        can.Message(arbitration_id=0x4, is_error_frame=True, data=bytes(8)),  # error frame
    ]
    for message in garbage:
        host.bus.send(message)
    host.send(_bad_crc(codec.encode_sensor(1, values[0])))  # bad CRC
    host.send(_nan_reference(1))  # NaN: range
    host.frames(1, values, sync=False)
    host.send(codec.encode_sensor(1, values[0]))  # the same tick again: repeated
    host.send(codec.encode_sensor(0, values[0]))  # an older tick: stale
    host.send(codec.encode_sync(1))
    command, status = host.replies(1)
    rejects = status.rejects
    assert rejects.unknown == 4 and rejects.length == 1 and rejects.crc == 1
    assert rejects.range == 1 and rejects.repeated == 1 and rejects.stale == 1
    assert rejects.missing == 0
    assert list(command.commands) == expected_command(mirror, values)  # good frames still used
    assert status.dsp_cycles > clean.dsp_cycles  # the garbage cost cycles too
    host.send(codec.encode_sync(1))  # a repeated SYNC is rejected, not answered twice
    command, status = host.tick(2)
    assert status.rejects.repeated == 2 and status.state == TargetState.RUNNING


def test_process_safe_after_missing_syncs_then_rearmed(target_process) -> None:
    host = target_process.host
    host.arm()
    for tick in range(3):
        command, status = host.tick(tick)
    assert status.state == TargetState.RUNNING and any(command.commands)
    time.sleep(0.6)  # > the 0.2 s SYNC timeout
    command, status = host.tick(3)
    assert status.state == TargetState.SAFE
    assert command.commands == (0.0,) * N
    host.arm(reset=False)
    command, status = host.tick(0)
    assert status.state == TargetState.RUNNING and any(command.commands)


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGTERM, 0), (signal.SIGINT, 130)],
                         ids=["sigterm-0", "sigint-130"])
def test_process_signal_exits_with_one_line_reason(target_process, sig: signal.Signals,
                                                   code: int) -> None:
    host = target_process.host
    host.arm()
    for tick in range(4):
        host.tick(tick)
    process = target_process.process
    process.send_signal(sig)
    out, err = process.communicate(timeout=10)
    assert process.returncode == code
    lines = err.strip().splitlines()
    assert len(lines) == 2 and out == "", err  # both state lines on stderr
    assert lines[0].startswith("dualarm-hil target: ready on uvcan:")
    match = STOPPED.match(lines[1])
    assert match and match.group(1) == sig.name and int(match.group(2)) == 4
    sockets = list(channel_dir(target_process.channel).glob("*.sock"))
    assert [s for s in sockets if s.name.startswith(f"{process.pid}-")] == []


@pytest.mark.parametrize(
    ("options", "field"),
    [
        pytest.param(["--bus", "udp_multicast:x"], "interface", id="forbidden-bus"),
        pytest.param(["--bus", "uvcan:x", "--controller", "lqr"], "--controller", id="controller"),
        pytest.param(["--bus", "uvcan:x", "--gains", "no-such-set"], "gains", id="gains"),
        pytest.param(["--bus", "uvcan:x", "--sync-timeout-periods", "0"], "sync_timeout_periods",
                     id="timeout"),
        pytest.param(["--bus", "uvcan:x", "--cpus", "one"], "--cpus", id="cpus"),
        pytest.param(["--bus", "uvcan:x", "--realtime", "120"], "--realtime", id="priority"),
    ],
)
def test_process_bad_options_are_one_line_usage_errors(options: list[str], field: str) -> None:
    result = subprocess.run([str(DUALARM_HIL), "target", *options], capture_output=True,
                            text=True, timeout=30)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dualarm-hil: error:") and field in lines[0]
