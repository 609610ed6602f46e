"""Hot-path codec of the dualarm-hil frames: ``encode_*`` and ``decode`` of the typed
frames of :mod:`protocol.frames`, through the per-message encoders and decoders that
:mod:`protocol.compiler` generates at import from the DBC. The codec is pure:
``(can_id, bytes)`` in and out, no python-can; a property test checks it against
cantools' own encode/decode, byte for byte. The frame model's names (enums, frame
tuples, word lists) are re-exported here.

Frames (11-bit IDs, lower = higher priority; lengths from the DBC)::

    0x010 SYNC         16 B  tick                                  host -> target
    0x020 COMMAND      48 B  tick, mode, 8 x current A | duty      target -> host
    0x021 STATUS       48 B  tick, DSP cycles, state, 11 rejects   target -> host
    0x030 SENSOR       48 B  tick, 8 x resolver counts (int32)     host -> target
    0x040 REFERENCE_A  64 B  tick, q_r, qd_r, qdd_r of joints 1-4  host -> target
    0x041 REFERENCE_B  64 B  same, joints 5-8                      host -> target
    0x060 ARM          20 B  alive, command, controller, reset, drive mode
    0x701 HEARTBEAT_HOST   16 B  alive, node id, state
    0x702 HEARTBEAT_TARGET 16 B  alive, node id, state

Every frame ends in an 8-byte SecOC ``Mac`` (ARM and heartbeats also carry a 32-bit
``Freshness``): padding to this codec, written and checked by :mod:`protocol.secoc`
when authentication is on, zero otherwise.

Decoding rejects with a typed :class:`~protocol.errors.FrameError`
(:class:`UnknownIdError`, :class:`LengthError`, :class:`CrcError`,
:class:`RangeError`); encoding refuses out-of-range values with
:class:`RangeError`. Field 0 of every frame tuple is its sequence counter (tick
or alive counter), for :class:`protocol.e2e.SequenceGuards`.

Joint indices are 0-based (0..7) as in :mod:`paper.parameters`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol

from cantools.database.can import Message

from dualarm_hil.paper.parameters import JOINTS_PER_ARM, N_JOINTS
from dualarm_hil.protocol.compiler import (
    FLAG,
    VALUE,
    CompiledMessage,
    Field,
    FrameCodec,
    Payload,
    enum_field,
    joint_names,
    seq_field,
    signal_limits,
    verify_choices,
)
from dualarm_hil.protocol.database import load_database
from dualarm_hil.protocol.errors import RangeError, RejectCounters, UnknownIdError
from dualarm_hil.protocol.frames import (
    CONTROLLER_KINDS,
    CONTROLLER_NAMES,
    DRIVE_MODE_ALIASES,
    DRIVE_MODE_NAMES,
    STRUCTURE_NAMES,
    ArmCommand,
    ArmFrame,
    CommandFrame,
    Controller,
    DriveMode,
    Encoded,
    Frame,
    HeartbeatFrame,
    NodeId,
    ReferenceFrame,
    SensorFrame,
    StatusFrame,
    SyncFrame,
    TargetState,
    controller_named,
    drive_mode_named,
    enum_name,
)

__all__ = [
    "CONTROLLER_KINDS", "CONTROLLER_NAMES", "DRIVE_MODE_ALIASES", "DRIVE_MODE_NAMES",
    "STRUCTURE_NAMES", "ArmCommand", "ArmFrame", "CommandFrame", "CompiledMessage",
    "Controller", "DriveMode", "Encoded", "Frame", "FrameCodec", "HeartbeatFrame", "NodeId",
    "Payload", "ReferenceFrame", "RejectCounters", "SensorFrame", "StatusFrame", "SyncFrame",
    "TargetState", "controller_named", "drive_mode_named", "enum_name",
]


def _message(name: str) -> Message:
    return _DB.get_message_by_name(name)


_DB = load_database()
_REJECT_NAMES = [f"Reject{name.capitalize()}" for name in RejectCounters.STATUS_ORDER]

_SYNC = FrameCodec(
    SyncFrame, [VALUE], {None: CompiledMessage(_message("SYNC")).expect(["Tick"])}
)
_SENSOR = FrameCodec(
    SensorFrame, [VALUE, seq_field(N_JOINTS)],
    {None: CompiledMessage(_message("SENSOR")).expect(
        ["Tick", *joint_names("Count", 0, N_JOINTS)]
    )},
)
_REFERENCES = {
    first: FrameCodec(
        ReferenceFrame,
        [VALUE, Field("const", 0, first), *[seq_field(JOINTS_PER_ARM)] * 3],
        {None: CompiledMessage(_message(name)).expect([
            "Tick", *joint_names("QRef", first, JOINTS_PER_ARM),
            *joint_names("QdRef", first, JOINTS_PER_ARM),
            *joint_names("QddRef", first, JOINTS_PER_ARM),
        ])},
    )
    for name, first in (("REFERENCE_A", 0), ("REFERENCE_B", JOINTS_PER_ARM))
}
_COMMAND_VARIANTS: dict[int | None, CompiledMessage] = {
    DriveMode.CURRENT: CompiledMessage(_message("COMMAND"), DriveMode.CURRENT).expect(
        ["Tick", "Mode", *joint_names("Current", 0, N_JOINTS)]
    ),
    DriveMode.PWM: CompiledMessage(_message("COMMAND"), DriveMode.PWM).expect(
        ["Tick", "Mode", *joint_names("Duty", 0, N_JOINTS)]
    ),
}
_COMMAND_FIELDS = [VALUE, enum_field(DriveMode), seq_field(N_JOINTS)]
#: One encoder per drive mode (each with its own ranges); the decoder selects by Mode.
_COMMANDS = {
    mode: FrameCodec(CommandFrame, _COMMAND_FIELDS, {mode: _COMMAND_VARIANTS[mode]})
    for mode in DriveMode
}
_COMMAND_DECODER = FrameCodec(CommandFrame, _COMMAND_FIELDS, _COMMAND_VARIANTS, mux_index=1)
_STATUS = FrameCodec(
    StatusFrame,
    [VALUE, VALUE, enum_field(TargetState),
     Field("record", len(RejectCounters.STATUS_ORDER), RejectCounters)],
    {None: CompiledMessage(_message("STATUS")).expect(
        ["Tick", "DspCycles", "State", *_REJECT_NAMES]
    )},
)
_ARM = FrameCodec(
    ArmFrame, [VALUE, enum_field(ArmCommand), enum_field(Controller), FLAG, enum_field(DriveMode)],
    {None: CompiledMessage(_message("ARM")).expect(
        ["Alive", "Command", "Controller", "ResetAdaptation", "DriveMode"]
    )},
)
_HEARTBEATS = {
    node: FrameCodec(
        HeartbeatFrame, [VALUE, Field("pinned", 1, node), enum_field(TargetState)],
        {None: CompiledMessage(_message(f"HEARTBEAT_{node.name}")).expect(
            ["Alive", "NodeId", "State"]
        )},
    )
    for node in NodeId
}

for _name, _signal, _enum_type in (
    ("COMMAND", "Mode", DriveMode),
    ("STATUS", "State", TargetState),
    ("ARM", "Command", ArmCommand),
    ("ARM", "Controller", Controller),
    ("ARM", "DriveMode", DriveMode),
    *((f"HEARTBEAT_{node.name}", name, enum)
      for node in NodeId for name, enum in (("NodeId", NodeId), ("State", TargetState))),
):
    verify_choices(_message(_name), _signal, _enum_type)

SYNC_ID = _SYNC.frame_id
SENSOR_ID = _SENSOR.frame_id
REFERENCE_A_ID = _REFERENCES[0].frame_id
REFERENCE_B_ID = _REFERENCES[JOINTS_PER_ARM].frame_id
COMMAND_ID = _COMMAND_DECODER.frame_id
STATUS_ID = _STATUS.frame_id
ARM_ID = _ARM.frame_id
HEARTBEAT_IDS: dict[NodeId, int] = {node: _HEARTBEATS[node].frame_id for node in NodeId}

#: Counter width (bits) of every frame ID: 32 for the tick, 8 for alive counters.
COUNTER_WIDTH_BITS: dict[int, int] = {
    message.frame_id: next(s for s in message.signals if s.name in ("Tick", "Alive")).length
    for message in _DB.messages
}

#: Allowed command range per drive mode (from the DBC), for clamping before encoding.
COMMAND_RANGE: dict[DriveMode, tuple[float, float]] = {
    mode: signal_limits(_COMMAND_VARIANTS[mode].signals[-1]) for mode in DriveMode
}


# --------------------------------------------------------------------------- encoders
def _dispatch_error(codec: FrameCodec, signal: str, field: str, value: Any) -> RangeError:
    error = codec.layout.signal_error(signal, value)
    return RangeError(f"{error} (frame field {field})")


def encode_sync(tick: int) -> Encoded:
    """SYNC of period ``tick``."""
    return _SYNC.encode((tick,))


def encode_sensor(tick: int, counts: Sequence[int]) -> Encoded:
    """SENSOR: 8 resolver counts (int32) sampled at period ``tick``."""
    return _SENSOR.encode((tick, counts))


def encode_reference(
    tick: int,
    first_joint: int,
    q_rad: Sequence[float],
    qd_rad_s: Sequence[float],
    qdd_rad_s2: Sequence[float],
) -> Encoded:
    """REFERENCE_A (``first_joint`` 0) or REFERENCE_B (4): q_r, q̇_r, q̈_r of 4 joints."""
    return _encode_reference_frame((tick, first_joint, q_rad, qd_rad_s, qdd_rad_s2))


def _encode_reference_frame(frame: Sequence[Any]) -> Encoded:
    codec = _REFERENCES.get(frame[1])
    if codec is None:
        raise RangeError(
            f"REFERENCE.first_joint = {frame[1]!r}: allowed 0 (REFERENCE_A, joints 1-4) "
            f"or {JOINTS_PER_ARM} (REFERENCE_B, joints 5-8)"
        )
    return codec.encode(frame)


def encode_references(
    tick: int, q_rad: Sequence[float], qd_rad_s: Sequence[float], qdd_rad_s2: Sequence[float]
) -> list[Encoded]:
    """Both REFERENCE frames for all 8 joints."""
    arms = (slice(0, JOINTS_PER_ARM), slice(JOINTS_PER_ARM, N_JOINTS))
    return [
        _encode_reference_frame((tick, arm.start, q_rad[arm], qd_rad_s[arm], qdd_rad_s2[arm]))
        for arm in arms
    ]


def encode_command(tick: int, mode: DriveMode | int, commands: Sequence[float]) -> Encoded:
    """COMMAND: 8 currents (A) or duties (-1..1) per ``mode``."""
    return _encode_command_frame((tick, mode, commands))


def _encode_command_frame(frame: Sequence[Any]) -> Encoded:
    codec = _COMMANDS.get(frame[1])
    if codec is None:
        raise _dispatch_error(_COMMAND_DECODER, "Mode", "mode", frame[1])
    return codec.encode(frame)


def encode_status(
    tick: int, dsp_cycles: int, state: TargetState | int, rejects: Sequence[int]
) -> Encoded:
    """STATUS: tick echo, modelled DSP cycles, state, 11 reject counters (STATUS order)."""
    return _STATUS.encode((tick, dsp_cycles, state, rejects))


def encode_arm(
    alive: int,
    command: ArmCommand | int,
    controller: Controller | int = Controller.ADAPTIVE,
    reset_adaptation: bool = False,
    drive_mode: DriveMode | int = DriveMode.CURRENT,
) -> Encoded:
    """ARM control frame."""
    return _ARM.encode((alive, command, controller, reset_adaptation, drive_mode))


def encode_heartbeat(alive: int, node: NodeId | int, state: TargetState | int) -> Encoded:
    """HEARTBEAT of ``node`` (ID 0x700 + node id)."""
    return _encode_heartbeat_frame((alive, node, state))


def _encode_heartbeat_frame(frame: Sequence[Any]) -> Encoded:
    codec = _HEARTBEATS.get(frame[1])
    if codec is None:
        raise _dispatch_error(_HEARTBEATS[NodeId.HOST], "NodeId", "node", frame[1])
    return codec.encode(frame)


_ENCODERS: dict[type, Callable[[Any], Encoded]] = {
    SyncFrame: _SYNC.encode,
    SensorFrame: _SENSOR.encode,
    ReferenceFrame: _encode_reference_frame,
    CommandFrame: _encode_command_frame,
    StatusFrame: _STATUS.encode,
    ArmFrame: _ARM.encode,
    HeartbeatFrame: _encode_heartbeat_frame,
}


def encode(frame: Frame) -> Encoded:
    """``(can_id, payload)`` of any frame tuple."""
    return _ENCODERS[type(frame)](frame)


# --------------------------------------------------------------------------- decoders
_DECODERS: dict[int, Callable[[Payload], Frame]] = {
    SYNC_ID: _SYNC.decode,
    SENSOR_ID: _SENSOR.decode,
    REFERENCE_A_ID: _REFERENCES[0].decode,
    REFERENCE_B_ID: _REFERENCES[JOINTS_PER_ARM].decode,
    COMMAND_ID: _COMMAND_DECODER.decode,
    STATUS_ID: _STATUS.decode,
    ARM_ID: _ARM.decode,
    **{frame_id: _HEARTBEATS[node].decode for node, frame_id in HEARTBEAT_IDS.items()},
}

#: Every arbitration ID the codec knows.
FRAME_IDS: frozenset[int] = frozenset(_DECODERS)


def decode(can_id: int, data: Payload) -> Frame:
    """The typed frame of a received ``(can_id, payload)``; raises a FrameError if invalid."""
    try:
        decoder = _DECODERS[can_id]
    except KeyError:
        raise UnknownIdError(f"ID 0x{can_id:03X} is not a dualarm-hil frame") from None
    return decoder(data)


class _CanMessageLike(Protocol):
    arbitration_id: int
    data: bytearray
    is_extended_id: bool
    is_remote_frame: bool
    is_error_frame: bool


def decode_message(message: _CanMessageLike) -> Frame:
    """:func:`decode` of a python-can ``Message`` (extended, remote and error frames rejected)."""
    if message.is_extended_id or message.is_remote_frame or message.is_error_frame:
        raise UnknownIdError(
            f"ID 0x{message.arbitration_id:X}: only standard data frames are dualarm-hil frames"
        )
    return decode(message.arbitration_id, message.data)


def to_can_message(encoded: Encoded, timestamp: float = 0.0) -> Any:
    """Wrap ``(can_id, payload)`` into a ``can.Message`` (CAN FD with bitrate switch)."""
    import can  # deferred: the codec itself does not depend on python-can

    can_id, data = encoded
    return can.Message(
        timestamp=timestamp, arbitration_id=can_id, data=data, is_extended_id=False,
        is_fd=True, bitrate_switch=True,
    )
