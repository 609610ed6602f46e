"""The frame model of the dualarm-hil protocol: the wire's enums, the word lists that
come from them, and one typed tuple per frame (see :mod:`protocol.codec` for the table
of frames and their IDs).

No DBC and no compilation here: both processes and the configuration import these
names cheaply. Field 0 of every frame tuple is its sequence counter (tick or alive
counter), for :class:`protocol.e2e.SequenceGuards`.
"""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple

from dualarm_hil.protocol.errors import RejectCounters


# --------------------------------------------------------------------------- enums
class DriveMode(IntEnum):
    """COMMAND.Mode / ARM.DriveMode: what the eight commands mean."""

    CURRENT = 0  #: motor current, A
    PWM = 1  #: PWM duty cycle, -1..1


class TargetState(IntEnum):
    """STATUS.State / HEARTBEAT.State."""

    DISARMED = 0
    ARMED = 1
    RUNNING = 2
    SAFE = 3


class Controller(IntEnum):
    """ARM.Controller: the control law the target runs."""

    ADAPTIVE = 0
    PID = 1
    COMPUTED_TORQUE = 2
    PID_FF = 3


#: Controller name (as on the command line and in scenarios) → ARM.Controller value: the
#: one list of controller names (dsp_target.controller.LAWS has a law for each).
CONTROLLER_KINDS: dict[str, Controller] = {
    "adaptive": Controller.ADAPTIVE,
    "pid": Controller.PID,
    "pid-ff": Controller.PID_FF,
    "computed-torque": Controller.COMPUTED_TORQUE,
}


class ArmCommand(IntEnum):
    """ARM.Command."""

    DISARM = 0
    ARM = 1


def enum_name(member: IntEnum) -> str:
    """The command-line and configuration name of an enum member (lower case)."""
    return member.name.lower()


#: The one vocabulary of each word list (command line, scenario files, summaries).
CONTROLLER_NAMES = tuple(CONTROLLER_KINDS)
DRIVE_MODE_NAMES = tuple(enum_name(mode) for mode in DriveMode)
#: Older names still read from scenario files and saved configurations.
DRIVE_MODE_ALIASES = {"ideal": "current"}
#: The adaptive law's gain structures (a start option of the target, not on the wire).
STRUCTURE_NAMES = ("decentralized", "full")


def controller_named(name: str) -> Controller:
    """The wire code of a controller name (``pid-ff`` → ``Controller.PID_FF``)."""
    return CONTROLLER_KINDS[name]


def drive_mode_named(name: str) -> DriveMode:
    """The wire code of a drive-mode name (``current``, ``pwm``; alias ``ideal``)."""
    return DriveMode[DRIVE_MODE_ALIASES.get(name, name).upper()]


class NodeId(IntEnum):
    """HEARTBEAT.NodeId; the heartbeat's arbitration ID is 0x700 + node id."""

    HOST = 1
    TARGET = 2


# --------------------------------------------------------------------------- frames
class SyncFrame(NamedTuple):
    """The interrupt of period ``tick``."""

    tick: int


class SensorFrame(NamedTuple):
    """Multi-turn resolver counts of the 8 motors (8096 counts per motor revolution)."""

    tick: int
    counts: tuple[int, ...]


class ReferenceFrame(NamedTuple):
    """Reference of 4 joints, ``first_joint`` .. ``first_joint + 3`` (0-based: 0 or 4).

    | field       | unit    |
    |-------------|---------|
    | q_rad       | rad     |
    | qd_rad_s    | rad/s   |
    | qdd_rad_s2  | rad/s²  |
    """

    tick: int
    first_joint: int
    q_rad: tuple[float, ...]
    qd_rad_s: tuple[float, ...]
    qdd_rad_s2: tuple[float, ...]


class CommandFrame(NamedTuple):
    """Eight drive commands: current in A (``DriveMode.CURRENT``) or duty -1..1 (``PWM``)."""

    tick: int
    mode: DriveMode
    commands: tuple[float, ...]


class StatusFrame(NamedTuple):
    """Target status of period ``tick``; ``dsp_cycles`` are 50 ns DSP cycles; ``rejects``
    the target's reject counters as STATUS carries them (16 bit, saturated)."""

    tick: int
    dsp_cycles: int
    state: TargetState
    rejects: RejectCounters


class ArmFrame(NamedTuple):
    """Arm / disarm the target, with the controller and drive mode to use."""

    alive: int
    command: ArmCommand
    controller: Controller
    reset_adaptation: bool
    drive_mode: DriveMode


class HeartbeatFrame(NamedTuple):
    """Heartbeat of one node."""

    alive: int
    node: NodeId
    state: TargetState


Frame = (
    SyncFrame | SensorFrame | ReferenceFrame | CommandFrame | StatusFrame | ArmFrame
    | HeartbeatFrame
)
Encoded = tuple[int, bytes]
