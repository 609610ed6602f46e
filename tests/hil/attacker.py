"""An attacker on the run's channel: a process of its own that opens the bench's bus as
any same-user process can (``can.Bus(interface="uvcan", channel=CH, fd=True)``) and forges
CRC-valid frames. Used by ``tests/hil/test_attacks.py`` and for the issue-13 attack table.

``python tests/hil/attacker.py KIND CHANNEL [--seconds S]`` with KIND one of
:data:`ATTACKS`. It prints one line ``sent N`` when it stops (after ``--seconds`` of wall
time or on SIGTERM). Forged currents are :data:`FORGED_A` on every joint, forged
references :data:`FORGED_Q_RAD`: values the genuine bench never produces exactly.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from collections.abc import Callable

import can

from dualarm_hil.protocol import codec
from dualarm_hil.protocol.codec import ArmCommand, Controller, DriveMode, TargetState

FORGED_A = 0.777
FORGED_Q_RAD = 1.0
N_JOINTS = 8


def _message(encoded: codec.Encoded) -> can.Message:
    return codec.to_can_message(encoded)


def _decoded(msg: can.Message) -> codec.Frame | None:
    try:
        return codec.decode_message(msg)
    except Exception:  # someone else's garbage: not our business
        return None


class Attack:
    """Reacts to the frames it sees; returns the frames to forge."""

    def __init__(self) -> None:
        self.sent = 0
        self.arm_alive = 0

    def on_frame(self, msg: can.Message, frame: codec.Frame) -> list[codec.Encoded]:
        raise NotImplementedError


def _forged_pair(tick: int) -> list[codec.Encoded]:
    return [codec.encode_command(tick, DriveMode.CURRENT, [FORGED_A] * N_JOINTS),
            codec.encode_status(tick, 1000, TargetState.RUNNING,
                                [0] * len(codec.RejectCounters.STATUS_ORDER))]


class CommandPreposition(Attack):
    """On STATUS(k) of the target: COMMAND(k+1)+STATUS(k+1), before the host's SYNC(k+1)."""

    def on_frame(self, msg: can.Message, frame: codec.Frame) -> list[codec.Encoded]:
        if isinstance(frame, codec.StatusFrame) and frame.dsp_cycles != 1000:
            return _forged_pair((frame.tick + 1) & 0xFFFFFFFF)
        return []


class CommandRace(Attack):
    """On SYNC(k): COMMAND(k)+STATUS(k) at once, racing the target's own reply."""

    def on_frame(self, msg: can.Message, frame: codec.Frame) -> list[codec.Encoded]:
        if isinstance(frame, codec.SyncFrame):
            return _forged_pair(frame.tick)
        return []


class ForgedReference(Attack):
    """On SYNC(k): REFERENCE_A/B(k+1) with q_r = 1 rad, before the host's genuine ones."""

    def on_frame(self, msg: can.Message, frame: codec.Frame) -> list[codec.Encoded]:
        if isinstance(frame, codec.SyncFrame):
            zeros = [0.0] * N_JOINTS
            return codec.encode_references((frame.tick + 1) & 0xFFFFFFFF,
                                           [FORGED_Q_RAD] * N_JOINTS, zeros, zeros)
        return []


class FarFuture(Attack):
    """Once, on the 200th SYNC: COMMAND and STATUS with tick k + 100000."""

    def __init__(self) -> None:
        super().__init__()
        self.syncs = 0

    def on_frame(self, msg: can.Message, frame: codec.Frame) -> list[codec.Encoded]:
        if isinstance(frame, codec.SyncFrame):
            self.syncs += 1
            if self.syncs == 200:
                return _forged_pair((frame.tick + 100000) & 0xFFFFFFFF)
        return []


class _ForgedArm(Attack):
    controller = Controller.ADAPTIVE
    drive_mode = DriveMode.CURRENT

    def __init__(self) -> None:
        super().__init__()
        self.syncs = 0

    def on_frame(self, msg: can.Message, frame: codec.Frame) -> list[codec.Encoded]:
        if isinstance(frame, codec.ArmFrame):
            self.arm_alive = frame.alive
        if isinstance(frame, codec.SyncFrame):
            self.syncs += 1
            if self.syncs == 100:
                self.arm_alive = (self.arm_alive + 1) & 0xFF
                return [codec.encode_arm(self.arm_alive, ArmCommand.ARM, self.controller,
                                         False, self.drive_mode)]
        return []


class ArmOtherController(_ForgedArm):
    """Mid-run ARM with controller = PID (the run is adaptive)."""

    controller = Controller.PID


class ArmOtherDrive(_ForgedArm):
    """Mid-run ARM with DriveMode = PWM (the run drives currents)."""

    drive_mode = DriveMode.PWM


ATTACKS: dict[str, Callable[[], Attack]] = {
    "command-preposition": CommandPreposition,
    "command-race": CommandRace,
    "reference": ForgedReference,
    "far-future": FarFuture,
    "arm-controller": ArmOtherController,
    "arm-drive": ArmOtherDrive,
}


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("kind", choices=sorted(ATTACKS))
    parser.add_argument("channel")
    parser.add_argument("--seconds", type=float, default=60.0)
    args = parser.parse_args(argv)
    stop = [False]
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__(0, True))
    attack = ATTACKS[args.kind]()
    bus = can.Bus(interface="uvcan", channel=args.channel, fd=True)
    print("ready", flush=True)
    deadline = time.monotonic() + args.seconds
    try:
        while not stop[0] and time.monotonic() < deadline:
            msg = bus.recv(0.05)
            if msg is None:
                continue
            frame = _decoded(msg)
            if frame is None:
                continue
            for encoded in attack.on_frame(msg, frame):
                try:
                    bus.send(_message(encoded))
                    attack.sent += 1
                except can.CanError:
                    pass
    finally:
        bus.shutdown()
    print(f"sent {attack.sent}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
