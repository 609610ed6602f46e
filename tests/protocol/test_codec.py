"""The fast codec: identical to cantools, CRC-protected, rejects what it must."""

from __future__ import annotations

import math
import re
import struct
from collections.abc import Callable
from typing import Any

import can
import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dualarm_hil.protocol import codec, e2e
from dualarm_hil.protocol.codec import (
    ArmCommand,
    ArmFrame,
    CommandFrame,
    Controller,
    DriveMode,
    HeartbeatFrame,
    NodeId,
    ReferenceFrame,
    RejectCounters,
    SensorFrame,
    StatusFrame,
    SyncFrame,
    TargetState,
)
from dualarm_hil.protocol.database import load_database
from dualarm_hil.protocol.errors import (
    CrcError,
    LayoutError,
    LengthError,
    RangeError,
    StaleError,
    UnknownIdError,
)

DB = load_database()

ticks = st.integers(0, 2**32 - 1)
alives = st.integers(0, 255)
u16 = st.integers(0, 0xFFFF)


def f32(low: float, high: float) -> st.SearchStrategy[float]:
    """Floats exactly representable in float32 (so both codecs return them unchanged)."""
    return st.floats(low, high, width=32, allow_nan=False)


def quad(strategy: st.SearchStrategy[Any]) -> st.SearchStrategy[tuple[Any, ...]]:
    return st.tuples(*[strategy] * 4)


def octet(strategy: st.SearchStrategy[Any]) -> st.SearchStrategy[tuple[Any, ...]]:
    return st.tuples(*[strategy] * 8)


def reference_frames(value: Callable[[float, float], st.SearchStrategy[float]] = f32) -> Any:
    return st.builds(
        ReferenceFrame, ticks, st.sampled_from([0, 4]), quad(value(-6.5, 6.5)),
        quad(value(-20.0, 20.0)), quad(value(-500.0, 500.0)),
    )


FRAMES: dict[str, st.SearchStrategy[Any]] = {
    "sync": st.builds(SyncFrame, ticks),
    "sensor": st.builds(SensorFrame, ticks, octet(st.integers(-(2**31), 2**31 - 1))),
    "reference": reference_frames(),
    "command-current": st.builds(
        CommandFrame, ticks, st.just(DriveMode.CURRENT), octet(f32(-100.0, 100.0))
    ),
    "command-pwm": st.builds(CommandFrame, ticks, st.just(DriveMode.PWM), octet(f32(-1.0, 1.0))),
    "status": st.builds(
        StatusFrame, ticks, st.integers(0, 2**32 - 1), st.sampled_from(TargetState),
        st.builds(RejectCounters, *[u16] * len(RejectCounters.STATUS_ORDER)),
    ),
    "arm": st.builds(
        ArmFrame, alives, st.sampled_from(ArmCommand), st.sampled_from(Controller),
        st.booleans(), st.sampled_from(DriveMode),
    ),
    "heartbeat": st.builds(
        HeartbeatFrame, alives, st.sampled_from(NodeId), st.sampled_from(TargetState)
    ),
}
any_frame = st.one_of(*FRAMES.values())


#: The SecOC trailer of an unauthenticated frame (protocol.secoc fills it when auth is on).
NO_MAC = {"Mac": 0}
NO_MAC_FRESHNESS = {"Mac": 0, "Freshness": 0}


def signals_of(frame: Any) -> dict[str, Any]:
    """The cantools signal dict of a frame, written out independently of the codec."""
    trailer = NO_MAC_FRESHNESS if isinstance(frame, ArmFrame | HeartbeatFrame) else NO_MAC
    return _data_signals_of(frame) | trailer


def _data_signals_of(frame: Any) -> dict[str, Any]:
    match frame:
        case SyncFrame(tick):
            return {"Tick": tick}
        case SensorFrame(tick, counts):
            return {"Tick": tick} | {f"Count_J{j + 1}": c for j, c in enumerate(counts)}
        case ReferenceFrame(tick, first, q, qd, qdd):
            joints = range(first + 1, first + 5)
            return (
                {"Tick": tick}
                | {f"QRef_J{j}": v for j, v in zip(joints, q, strict=True)}
                | {f"QdRef_J{j}": v for j, v in zip(joints, qd, strict=True)}
                | {f"QddRef_J{j}": v for j, v in zip(joints, qdd, strict=True)}
            )
        case CommandFrame(tick, mode, commands):
            name = "Current" if mode == DriveMode.CURRENT else "Duty"
            return {"Tick": tick, "Mode": int(mode)} | {
                f"{name}_J{j + 1}": c for j, c in enumerate(commands)
            }
        case StatusFrame(tick, cycles, state, rejects):
            names = ["Crc", "Length", "Unknown", "Stale", "Repeated", "Missing", "Range",
                     "Sequence", "Conflict", "Auth", "Refused"]
            return {"Tick": tick, "DspCycles": cycles, "State": int(state)} | {
                f"Reject{n}": v for n, v in zip(names, rejects, strict=True)
            }
        case ArmFrame(alive, command, controller, reset, drive_mode):
            return {
                "Alive": alive, "Command": int(command), "Controller": int(controller),
                "ResetAdaptation": int(reset), "DriveMode": int(drive_mode),
            }
        case HeartbeatFrame(alive, node, state):
            return {"Alive": alive, "NodeId": int(node), "State": int(state)}
    raise AssertionError(f"no signals for {frame!r}")


def restamp(can_id: int, payload: bytes | bytearray) -> bytes:
    """The payload with a correct E2E CRC in byte 0."""
    return bytes([e2e.frame_crc(can_id, payload)]) + bytes(payload[1:])


def signal_offset(message_name: str, signal_name: str) -> int:
    return DB.get_message_by_name(message_name).get_signal_by_name(signal_name).start // 8


# --------------------------------------------------------------------------- round trips
@pytest.mark.parametrize("kind", list(FRAMES))
def test_fast_codec_is_identical_to_cantools(kind: str) -> None:
    @settings(max_examples=150, deadline=None)
    @given(FRAMES[kind])
    def check(frame: Any) -> None:
        can_id, payload = codec.encode(frame)
        expected = {"Crc": payload[0]} | signals_of(frame)
        assert DB.encode_message(can_id, expected, strict=True) == payload
        assert DB.decode_message(can_id, payload, decode_choices=False) == expected
        assert codec.decode(can_id, payload) == frame
        assert e2e.crc_ok(can_id, payload)

    check()


@settings(max_examples=200, deadline=None)
@given(reference_frames(lambda low, high: st.floats(low, high, allow_nan=False)))
def test_float64_inputs_round_to_float32_exactly_as_cantools(frame: ReferenceFrame) -> None:
    can_id, payload = codec.encode(frame)
    assert DB.encode_message(can_id, {"Crc": payload[0]} | signals_of(frame)) == payload
    from_cantools = DB.decode_message(can_id, payload, decode_choices=False)
    assert {"Crc": payload[0]} | signals_of(codec.decode(can_id, payload)) == from_cantools


def test_cantools_encoded_frames_decode_with_the_fast_codec() -> None:
    message = DB.get_message_by_name("COMMAND")
    duties = {f"Duty_J{j}": 0.25 * (j - 4) for j in range(1, 9)}
    signals = {"Crc": 0, "Tick": 77, "Mode": 1} | duties | NO_MAC
    payload = restamp(message.frame_id, DB.encode_message("COMMAND", signals))
    frame = codec.decode(message.frame_id, payload)
    assert frame == CommandFrame(77, DriveMode.PWM, tuple(0.25 * (j - 4) for j in range(1, 9)))


def test_encode_references_splits_8_joints_into_a_and_b() -> None:
    q = [0.125 * j for j in range(8)]
    (id_a, a), (id_b, b) = codec.encode_references(9, q, [1.0] * 8, [-2.0] * 8)
    assert (id_a, id_b) == (codec.REFERENCE_A_ID, codec.REFERENCE_B_ID)
    assert codec.decode(id_a, a) == ReferenceFrame(9, 0, tuple(q[:4]), (1.0,) * 4, (-2.0,) * 4)
    assert codec.decode(id_b, b) == ReferenceFrame(9, 4, tuple(q[4:]), (1.0,) * 4, (-2.0,) * 4)


@pytest.mark.parametrize(
    "as_type", [bytes, bytearray, memoryview], ids=["bytes", "bytearray", "memoryview"]
)
def test_decode_accepts_any_bytes_like(as_type: Callable[[bytes], Any]) -> None:
    can_id, payload = codec.encode_sensor(3, range(8))
    assert codec.decode(can_id, as_type(payload)) == SensorFrame(3, tuple(range(8)))


def test_padding_is_zero() -> None:
    _, payload = codec.encode_sensor(1, [-1] * 8)
    assert payload[37:] == bytes(11)


# --------------------------------------------------------------------------- E2E
@settings(max_examples=40, deadline=None)
@given(any_frame)
def test_every_single_bit_flip_is_caught_by_the_crc(frame: Any) -> None:
    can_id, payload = codec.encode(frame)
    for bit in range(len(payload) * 8):
        corrupted = bytearray(payload)
        corrupted[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(CrcError):
            codec.decode(can_id, bytes(corrupted))


@pytest.mark.parametrize(
    ("sent", "received_as"),
    [
        (codec.encode_reference(5, 0, [0.0] * 4, [0.0] * 4, [0.0] * 4), codec.REFERENCE_B_ID),
        (codec.encode_heartbeat(1, NodeId.HOST, TargetState.RUNNING),
         codec.HEARTBEAT_IDS[NodeId.TARGET]),
    ],
    ids=["reference-a-as-b", "host-heartbeat-as-target"],
)
def test_crc_covers_the_data_id(sent: tuple[int, bytes], received_as: int) -> None:
    with pytest.raises(CrcError):
        codec.decode(received_as, sent[1])


# --------------------------------------------------------------------------- rejects
@pytest.mark.parametrize(
    "transform",
    [lambda p: p[:-1], lambda p: p + b"\0", lambda p: b""],
    ids=["truncated", "extended", "empty"],
)
def test_wrong_length_is_rejected(transform: Callable[[bytes], bytes]) -> None:
    can_id, payload = codec.encode_status(1, 2, TargetState.ARMED, [0] * 11)
    with pytest.raises(LengthError, match="STATUS"):
        codec.decode(can_id, transform(payload))


@pytest.mark.parametrize("can_id", [0x000, 0x011, 0x7FF], ids=["0x000", "0x011", "0x7FF"])
def test_unknown_id_is_rejected(can_id: int) -> None:
    with pytest.raises(UnknownIdError, match=f"0x{can_id:03X}"):
        codec.decode(can_id, b"\0" * 8)


BAD_ENCODES: dict[str, tuple[Callable[[], object], str]] = {
    "q-nan": (lambda: codec.encode_reference(1, 0, [math.nan, 0, 0, 0], [0] * 4, [0] * 4),
              "QRef_J1 = nan outside [-6.5, 6.5] rad"),
    "qd-inf": (lambda: codec.encode_reference(1, 4, [0] * 4, [0, math.inf, 0, 0], [0] * 4),
               "QdRef_J6 = inf outside [-20, 20] rad/s"),
    "qdd-beyond": (lambda: codec.encode_reference(1, 0, [0] * 4, [0] * 4, [0, 0, -500.5, 0]),
                   "QddRef_J3 = -500.5 outside [-500, 500]"),
    "current-beyond": (lambda: codec.encode_command(1, DriveMode.CURRENT, [0] * 7 + [100.5]),
                       "Current_J8 = 100.5 outside [-100, 100] A"),
    "duty-beyond": (lambda: codec.encode_command(1, DriveMode.PWM, [1.01] + [0] * 7),
                    "Duty_J1 = 1.01 outside [-1, 1]"),
    "mode-unknown": (lambda: codec.encode_command(1, 2, [0] * 8),
                     "COMMAND.Mode = 2 outside [0, 1] (0 CURRENT, 1 PWM)"),
    "count-overflow": (lambda: codec.encode_sensor(1, [2**31] + [0] * 7),
                       "Count_J1 = 2147483648 outside"),
    "count-not-int": (lambda: codec.encode_sensor(1, [0.5] + [0] * 7),  # type: ignore[arg-type]
                      "is not an integer"),
    "count-number": (lambda: codec.encode_sensor(1, [0] * 7), "counts has 7 values"),
    "tick-overflow": (lambda: codec.encode_sync(2**32), "SYNC.Tick = 4294967296 outside"),
    "tick-negative": (lambda: codec.encode_sync(-1), "SYNC.Tick = -1 outside"),
    "tick-text": (lambda: codec.encode_sync("7"), "is not a number"),  # type: ignore[arg-type]
    "state-unknown": (lambda: codec.encode_status(1, 0, 4, [0] * 11), "State = 4 outside [0, 3]"),
    "reject-overflow": (lambda: codec.encode_status(1, 0, 0, [0, 65536] + [0] * 9),
                        "RejectLength = 65536 outside"),
    "controller-unknown": (lambda: codec.encode_arm(1, ArmCommand.ARM, 4), "Controller = 4"),
    "alive-overflow": (lambda: codec.encode_arm(256, ArmCommand.ARM), "ARM.Alive = 256"),
    "node-unknown": (lambda: codec.encode_heartbeat(1, 3, 0),
                     "NodeId = 3 outside [1, 2] (1 HOST, 2 TARGET)"),
    "first-joint": (lambda: codec.encode_reference(1, 2, [0] * 4, [0] * 4, [0] * 4),
                    "first_joint = 2: allowed 0"),
    "joint-count": (lambda: codec.encode_reference(1, 0, [0] * 5, [0] * 4, [0] * 4),
                    "REFERENCE_A.q_rad has 5 values, allowed exactly 4"),
}


@pytest.mark.parametrize("case", list(BAD_ENCODES))
def test_out_of_range_values_are_refused_with_the_field_and_range(case: str) -> None:
    encode, message = BAD_ENCODES[case]
    with pytest.raises(RangeError) as raised:
        encode()
    assert message in str(raised.value)
    assert "\n" not in str(raised.value)


def _patched(encoded: tuple[int, bytes], message: str, signal: str, raw: bytes) -> bytes:
    can_id, payload = encoded
    offset = signal_offset(message, signal)
    patched = bytearray(payload)
    patched[offset:offset + len(raw)] = raw
    return restamp(can_id, patched)


_ZERO_REFERENCE = codec.encode_reference(3, 0, [0] * 4, [0] * 4, [0] * 4)
BAD_DECODES: dict[str, tuple[tuple[int, bytes], str, str, bytes, str]] = {
    "q-nan": (_ZERO_REFERENCE, "REFERENCE_A", "QRef_J2", struct.pack("<f", math.nan),
              "QRef_J2 = nan"),
    "q-inf": (_ZERO_REFERENCE, "REFERENCE_A", "QRef_J1", struct.pack("<f", -math.inf),
              "QRef_J1 = -inf"),
    "q-beyond": (_ZERO_REFERENCE, "REFERENCE_A", "QRef_J4", struct.pack("<f", 7.0),
                 "QRef_J4 = 7.0 outside [-6.5, 6.5]"),
    "qdd-huge": (_ZERO_REFERENCE, "REFERENCE_A", "QddRef_J1", struct.pack("<f", 1e30),
                 "QddRef_J1 = 1.0000000150474662e+30"),
    "mode-unknown": (codec.encode_command(1, 0, [0] * 8), "COMMAND", "Mode", b"\x02",
                     "COMMAND.Mode = 2 outside [0, 1] (0 CURRENT, 1 PWM)"),
    "current-beyond": (codec.encode_command(1, 0, [0] * 8), "COMMAND", "Current_J5",
                       struct.pack("<f", 150.0), "Current_J5 = 150.0 outside"),
    "duty-beyond-in-pwm": (codec.encode_command(1, 1, [0] * 8), "COMMAND", "Duty_J1",
                           struct.pack("<f", 50.0), "Duty_J1 = 50.0 outside [-1, 1]"),
    "state-unknown": (codec.encode_status(1, 0, 0, [0] * 11), "STATUS", "State", b"\x09",
                      "STATUS.State = 9 outside [0, 3]"),
    "arm-command": (codec.encode_arm(1, 1), "ARM", "Command", b"\x05", "ARM.Command = 5"),
    "node-mismatch": (codec.encode_heartbeat(1, NodeId.HOST, 0), "HEARTBEAT_HOST", "NodeId",
                      b"\x02", "HEARTBEAT_HOST.NodeId = 2: allowed 1 (HOST)"),
}


@pytest.mark.parametrize("case", list(BAD_DECODES))
def test_received_out_of_range_values_are_rejected(case: str) -> None:
    encoded, message, signal, raw, text = BAD_DECODES[case]
    payload = _patched(encoded, message, signal, raw)
    with pytest.raises(RangeError) as raised:
        codec.decode(encoded[0], payload)
    assert text in str(raised.value)


# --------------------------------------------------------------------------- python-can glue
def test_to_can_message_makes_an_fd_frame_that_decodes_back() -> None:
    encoded = codec.encode_command(12, DriveMode.CURRENT, [1.5] * 8)
    message = codec.to_can_message(encoded, timestamp=2.5)
    assert isinstance(message, can.Message)
    assert (message.is_fd, message.bitrate_switch, message.is_extended_id) == (True, True, False)
    assert (message.arbitration_id, bytes(message.data), message.timestamp) == (
        encoded[0], encoded[1], 2.5,
    )
    assert codec.decode_message(message) == CommandFrame(12, DriveMode.CURRENT, (1.5,) * 8)


@pytest.mark.parametrize(
    "flags",
    [{"is_extended_id": True}, {"is_error_frame": True}, {"is_remote_frame": True}],
    ids=["extended", "error-frame", "remote"],
)
def test_decode_message_rejects_non_standard_data_frames(flags: dict[str, bool]) -> None:
    can_id, payload = codec.encode_sync(1)
    message = can.Message(arbitration_id=can_id, data=payload, **flags)
    with pytest.raises(UnknownIdError, match="standard data frames"):
        codec.decode_message(message)


# --------------------------------------------------------------------------- tables
def test_counter_widths_come_from_the_dbc() -> None:
    assert {
        codec.SYNC_ID: 32, codec.COMMAND_ID: 32, codec.STATUS_ID: 32, codec.SENSOR_ID: 32,
        codec.REFERENCE_A_ID: 32, codec.REFERENCE_B_ID: 32, codec.ARM_ID: 8,
        codec.HEARTBEAT_IDS[NodeId.HOST]: 8, codec.HEARTBEAT_IDS[NodeId.TARGET]: 8,
    } == codec.COUNTER_WIDTH_BITS
    assert {m.frame_id for m in DB.messages} == codec.FRAME_IDS


def test_sequence_guards_reject_a_replayed_frame() -> None:
    guards = e2e.SequenceGuards(codec.COUNTER_WIDTH_BITS)
    old = codec.encode_sensor(41, range(8))
    for encoded in (old, codec.encode_sensor(42, range(8))):
        guards.accept(encoded[0], codec.decode(*encoded)[0])
    with pytest.raises(StaleError):
        guards.accept(old[0], codec.decode(*old)[0])


def test_command_range_is_the_dbc_range() -> None:
    assert codec.COMMAND_RANGE == {DriveMode.CURRENT: (-100, 100), DriveMode.PWM: (-1, 1)}


# --------------------------------------------------------------------------- compiler
_TINY_DBC = """VERSION ""
BS_:
BU_: A
BO_ 256 TINY: 12 A
 SG_ Crc : 0|8@1+ (1,0) [0|255] "" A
 SG_ Small : 8|16@1- (1,0) [-300|300] "mm" A
 SG_ Level : 32|32@1- (1,0) [-2|2] "V" A
 SG_ Big : 64|32@1+ (1,0) [0|4294967295] "" A
SIG_VALTYPE_ 256 Level : 1;
"""


def _tiny(replace: tuple[str, str] | None = None) -> cantools.database.can.Message:
    text = _TINY_DBC if replace is None else _TINY_DBC.replace(*replace)
    database = cantools.database.load_string(text, database_format="dbc")
    assert isinstance(database, cantools.database.can.Database)
    return database.get_message_by_name("TINY")


def test_compiler_handles_gaps_signedness_and_floats_like_cantools() -> None:
    message = _tiny()
    compiled = codec.CompiledMessage(message)
    payload = compiled.encode((-299, 1.5, 4000000000))
    assert message.encode({"Crc": payload[0], "Small": -299, "Level": 1.5, "Big": 4000000000}) \
        == payload
    assert compiled.decode(payload) == (-299, 1.5, 4000000000)
    with pytest.raises(RangeError, match=re.escape("TINY.Small = 301 outside [-300, 300] mm")):
        compiled.encode((301, 0.0, 0))


@pytest.mark.parametrize(
    ("replace", "message"),
    [
        (("Small : 8|16@1- (1,0)", "Small : 8|16@1- (0.5,0)"), "scale 0.5"),
        (("Small : 8|16@1-", "Small : 23|16@0-"), "little-endian"),
        (("Small : 8|16@1-", "Small : 12|16@1-"), "byte-aligned"),
        (("Small : 8|16@1-", "Small : 8|12@1-"), "12-bit"),
        (("SG_ Crc :", "SG_ Check :"), "byte 0 must be the 8-bit Crc"),
    ],
    ids=["scale", "big-endian", "unaligned", "odd-width", "no-crc"],
)
def test_compiler_refuses_layouts_it_cannot_handle(replace: tuple[str, str], message: str) -> None:
    with pytest.raises(LayoutError) as raised:
        codec.CompiledMessage(_tiny(replace))
    assert message in str(raised.value)
