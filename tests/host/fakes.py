"""Fakes for in-process tests of the host loop: a bus with a scripted DSP target behind it,
a target process control, and a host builder (the real plant, drive, resolvers)."""

from __future__ import annotations

import collections
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can

from dualarm_hil.host.clocks import Clock, VirtualClock
from dualarm_hil.host.drives import make_drive
from dualarm_hil.host.faults import FaultInjector, parse_faults
from dualarm_hil.host.hostloop import ControlPlan, FaultLayer, Host, Machine, Recorder
from dualarm_hil.host.linktiming import LinkTiming, link_timing
from dualarm_hil.host.plant import DualArmPlant, PlantConfig
from dualarm_hil.host.resolver import Resolvers
from dualarm_hil.host.trajectories import make_trajectory
from dualarm_hil.paper.parameters import N_JOINTS
from dualarm_hil.protocol import codec
from dualarm_hil.protocol.bus import BusSpec
from dualarm_hil.protocol.codec import Controller, DriveMode, NodeId, TargetState
from dualarm_hil.protocol.errors import RejectCounters

COMMAND_A = 0.25  # the fake target's command, A on every joint


@dataclass
class FakeTarget:
    """Answers ARM with an ARMED heartbeat and SYNC(k) with COMMAND(k) and STATUS(k).

    ``answers(tick)`` says whether it answers a SYNC; ``cycles`` is its reported DSP time.
    """

    cycles: int = 3000
    answers: Callable[[int], bool] = lambda tick: True
    syncs: list[int] = field(default_factory=list)
    arms: int = 0
    _alive: int = 0

    def on_frame(self, msg: can.Message) -> list[can.Message]:
        if msg.arbitration_id == codec.ARM_ID:
            self.arms += 1
            self._alive = (self._alive + 1) % 256
            return [codec.to_can_message(codec.encode_heartbeat(
                self._alive, NodeId.TARGET, TargetState.ARMED))]
        if msg.arbitration_id != codec.SYNC_ID:
            return []
        tick = int(codec.decode_message(msg)[0])
        self.syncs.append(tick)
        if not self.answers(tick):
            return []
        return [codec.to_can_message(codec.encode_command(tick, DriveMode.CURRENT,
                                                          [COMMAND_A] * N_JOINTS)),
                codec.to_can_message(codec.encode_status(
                    tick, self.cycles, TargetState.RUNNING, RejectCounters().status_counts()))]


class FakeBus(can.BusABC):
    """An in-memory bus: what the host sends goes to ``sent`` and to the fake target, whose
    replies wait in a queue; ``recv`` never blocks."""

    def __init__(self, target: FakeTarget | None = None) -> None:
        self.target = target
        self.sent: list[can.Message] = []
        self.rx: collections.deque[can.Message] = collections.deque()
        self.recv_timeouts: list[float | None] = []
        super().__init__(channel="fake")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append(msg)
        if self.target is not None:
            self.rx.extend(self.target.on_frame(msg))

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self.recv_timeouts.append(timeout)
        return (self.rx.popleft() if self.rx else None), False

    def shutdown(self) -> None:
        super().shutdown()


@dataclass
class FakeTargetControl:
    """The target process as the fault layer sees it (stall, crash), recorded."""

    calls: list[str] = field(default_factory=list)
    running: bool = True

    def alive(self) -> bool:
        return self.running

    def pause(self) -> None:
        self.calls.append("pause")

    def resume(self) -> None:
        self.calls.append("resume")

    def kill(self) -> None:
        self.calls.append("kill")
        self.running = False

    def restart(self) -> None:
        self.calls.append("restart")
        self.running = True


def timing() -> LinkTiming:
    """The default bus's timing at 1 kHz."""
    return link_timing(BusSpec.parse("uvcan:fake"), 1e-3)


def make_host(bus: can.BusABC, clock: Clock | None = None, faults: tuple[str, ...] = (),
              target: Any = None, watchdog_periods: int = 3, babbler: Any = None) -> Host:
    """A host with the real plant, drive, resolvers and trajectory C, unrecorded."""
    plant = DualArmPlant(PlantConfig(payload_kg=(4.0, 4.0)))
    plant.reset(seed=0)
    machine = Machine(plant, make_drive("current"), Resolvers(seed=0))
    plan = ControlPlan(make_trajectory("C"), 1e-3, Controller.ADAPTIVE, DriveMode.CURRENT,
                       watchdog_periods)
    layer = FaultLayer(FaultInjector(parse_faults(faults), seed=0), target, babbler)
    return Host(machine, bus, clock or VirtualClock(timing(), reply_timeout_s=0.05), plan,
                layer, Recorder())
