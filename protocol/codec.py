"""Hot-path codec of the dualarm-hil frames, compiled at import from the DBC.

Each DBC message (each multiplexer variant for COMMAND) becomes one precompiled
``struct.Struct`` for payload bytes 1..n-1, built from cantools' signal definitions
(start bit, length, byte order, signedness, float flag, scale, offset), and its
[min, max] ranges become inlined comparisons ``low <= v <= high`` (false for NaN,
out of range for inf). :class:`CompiledMessage` is that for flat value tuples;
:class:`FrameCodec` generates, per frame type, one ``encode`` and one ``decode``
function that also map the typed frame tuple to and from the values. Byte 0 is the
E2E CRC-8 (:mod:`protocol.e2e`), filled in by the encoder, checked by the decoder.
The codec is pure: ``(can_id, bytes)`` in and out, no python-can; a property test
checks it against cantools' own encode/decode, byte for byte.

Frames (11-bit IDs, lower = higher priority; lengths from the DBC)::

    0x010 SYNC          5 B  tick                                  host -> target
    0x020 COMMAND      48 B  tick, mode, 8 x current A | duty      target -> host
    0x021 STATUS       24 B  tick, DSP cycles, state, 7 rejects    target -> host
    0x030 SENSOR       48 B  tick, 8 x resolver counts (int32)     host -> target
    0x040 REFERENCE_A  64 B  tick, q_r, qd_r, qdd_r of joints 1-4  host -> target
    0x041 REFERENCE_B  64 B  same, joints 5-8                      host -> target
    0x060 ARM           6 B  alive, command, controller, reset, drive mode
    0x701 HEARTBEAT_HOST    4 B  alive, node id, state
    0x702 HEARTBEAT_TARGET  4 B  alive, node id, state

Decoding rejects with a typed :class:`~protocol.errors.FrameError`
(:class:`UnknownIdError`, :class:`LengthError`, :class:`CrcError`,
:class:`RangeError`); encoding refuses out-of-range values with
:class:`RangeError`. Field 0 of every frame tuple is its sequence counter (tick
or alive counter), for :class:`protocol.e2e.SequenceGuards`.

Joint indices are 0-based (0..7) as in :mod:`protocol.parameters`.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterable, Sequence
from enum import IntEnum
from typing import Any, NamedTuple, Protocol

import anycrc
from cantools.database.can import Message, Signal

from dualarm_hil.protocol.database import load_database
from dualarm_hil.protocol.e2e import data_id_crc
from dualarm_hil.protocol.errors import (
    CrcError,
    LayoutError,
    LengthError,
    RangeError,
    UnknownIdError,
)
from dualarm_hil.protocol.parameters import JOINTS_PER_ARM, N_JOINTS

_crc = anycrc.Model("CRC8-SAE-J1850").calc  # the E2E CRC of protocol.e2e, called directly
_BYTES = tuple(bytes((value,)) for value in range(256))  # CRC byte -> bytes, no allocation

Payload = bytes | bytearray | memoryview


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


class RejectCounts(NamedTuple):
    """The reject counters carried by STATUS (16 bit, saturating), in STATUS order."""

    crc: int = 0
    length: int = 0
    unknown: int = 0
    stale: int = 0
    repeated: int = 0
    missing: int = 0
    range: int = 0


class StatusFrame(NamedTuple):
    """Target status of period ``tick``; ``dsp_cycles`` are 50 ns DSP cycles."""

    tick: int
    dsp_cycles: int
    state: TargetState
    rejects: RejectCounts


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


# --------------------------------------------------------------------------- compiler
_INT_CODES = {
    (8, False): "B", (8, True): "b", (16, False): "H", (16, True): "h",
    (32, False): "I", (32, True): "i", (64, False): "Q", (64, True): "q",
}
_FLOAT_CODES = {32: "f", 64: "d"}
_FLOAT32_MAX = 3.4028234663852886e38


def _int_limits(length_bits: int, signed: bool) -> tuple[int, int]:
    if signed:
        return -(1 << (length_bits - 1)), (1 << (length_bits - 1)) - 1
    return 0, (1 << length_bits) - 1


def _limits(signal: Signal) -> tuple[float, float]:
    """The allowed [min, max] of a signal: its DBC range, else its type's."""
    if signal.is_float:
        full: tuple[float, float] = (-_FLOAT32_MAX, _FLOAT32_MAX)
    else:
        full = _int_limits(signal.length, signal.is_signed)
    low = full[0] if signal.minimum is None else signal.minimum
    high = full[1] if signal.maximum is None else signal.maximum
    return low, high


def _struct_code(message: Message, signal: Signal) -> str:
    """The struct code of a signal, or LayoutError if the fast codec cannot handle it."""
    where = f"{message.name}.{signal.name}"
    if signal.byte_order != "little_endian" or signal.start % 8:
        raise LayoutError(f"{where}: only byte-aligned little-endian signals are supported")
    if signal.scale != 1 or signal.offset != 0:
        raise LayoutError(f"{where}: scale {signal.scale}, offset {signal.offset}; only 1, 0")
    if signal.is_float:
        code = _FLOAT_CODES.get(signal.length)
    else:
        code = _INT_CODES.get((signal.length, signal.is_signed))
    if code is None:
        raise LayoutError(f"{where}: {signal.length}-bit signals are not supported")
    return code


def _range_terms(signals: Sequence[Signal]) -> list[str]:
    """Python conditions ``low <= v<i> <= high`` (false for NaN and inf), one per ranged value.

    Integer signals whose DBC range is their type's full range need none: ``struct``
    refuses what does not fit.
    """
    terms = []
    for index, signal in enumerate(signals):
        low, high = _limits(signal)
        if not signal.is_float and (low, high) == _int_limits(signal.length, signal.is_signed):
            continue
        terms.append(f"{low!r} <= v{index} <= {high!r}")
    return terms


#: Source of the functions compiled for each layout (filled with the layout's numbers
#: only: lengths, CRC seeds and DBC ranges, never with outside input).
_SOURCE = """
def encode(values):
    try:
        {unpack} = values
        if {condition}:
            body = pack({unpack})
            return BYTES[crc(body, {id_crc})] + body
    except (struct_error, TypeError, ValueError, OverflowError):
        pass
    raise range_error(values)


def in_range(values):
    {unpack} = values
    return {condition}


def verified(data):
    if len(data) != {length}:
        raise LengthError(f"{name}: {{len(data)}} bytes, expected {length}")
    if data[0] != crc(data[1:], {id_crc}):
        raise CrcError(f"{name}: CRC 0x{{data[0]:02X}} does not match the payload")
    return unpack_from(data, 1)


def decode(data):
    if len(data) != {length}:
        raise LengthError(f"{name}: {{len(data)}} bytes, expected {length}")
    if data[0] != crc(data[1:], {id_crc}):
        raise CrcError(f"{name}: CRC 0x{{data[0]:02X}} does not match the payload")
    values = unpack_from(data, 1)
    {unpack} = values
    if {condition}:
        return values
    raise range_error(values)
"""


class CompiledMessage:
    """One DBC message (or one multiplexer variant) compiled to a struct and range checks.

    Values are the message's signals after the Crc, in start-bit order (:attr:`names`).
    ``encode(values) -> bytes``, ``decode(data) -> values``, ``verified(data) -> values``
    (length and CRC only) and ``in_range(values) -> bool`` are generated at
    construction with the message's numbers inlined. Supported: byte-aligned
    little-endian integers of 8/16/32/64 bits and float32/float64, scale 1, offset 0,
    the 8-bit Crc in byte 0; anything else raises :class:`LayoutError`.
    """

    __slots__ = (
        "decode", "encode", "frame_id", "id_crc", "in_range", "length", "name", "names",
        "pack", "range_terms", "signals", "unpack_from", "verified",
    )

    def __init__(self, message: Message, mux_value: int | None = None) -> None:
        signals = sorted(
            (
                s for s in message.signals
                if s.multiplexer_ids is None or mux_value in s.multiplexer_ids
            ),
            key=lambda s: s.start,
        )
        crc, *rest = signals
        if (crc.name, crc.start, crc.length) != ("Crc", 0, 8):
            raise LayoutError(f"{message.name}: byte 0 must be the 8-bit Crc signal")
        self.name = message.name
        self.frame_id = message.frame_id
        self.length = message.length
        self.signals = tuple(rest)
        self.names = tuple(s.name for s in rest)
        compiled = struct.Struct(_struct_format(message, rest))
        self.pack = compiled.pack
        self.unpack_from = compiled.unpack_from
        self.id_crc = data_id_crc(message.frame_id)
        #: ``low <= v<i> <= high`` per ranged value (see :func:`_range_terms`).
        self.range_terms = tuple(_range_terms(rest))
        source = _SOURCE.format(
            unpack=", ".join(f"v{i}" for i in range(len(rest))) + ",",
            condition=" and ".join(self.range_terms) or "True",
            id_crc=self.id_crc,
            length=message.length,
            name=message.name,
        )
        namespace: dict[str, Any] = {
            "pack": compiled.pack, "unpack_from": compiled.unpack_from, "crc": _crc,
            "BYTES": _BYTES,
            "struct_error": struct.error, "range_error": self.range_error,
            "LengthError": LengthError, "CrcError": CrcError,
        }
        exec(compile(source, f"<codec {message.name} {mux_value}>", "exec"), namespace)
        self.encode: Callable[[Sequence[Any]], bytes] = namespace["encode"]
        self.decode: Callable[[Payload], tuple[Any, ...]] = namespace["decode"]
        self.verified: Callable[[Payload], tuple[Any, ...]] = namespace["verified"]
        self.in_range: Callable[[Sequence[Any]], bool] = namespace["in_range"]

    def expect(self, names: Iterable[str]) -> CompiledMessage:
        """Verify the DBC signal order the frame wrappers rely on."""
        expected = tuple(names)
        if self.names != expected:
            raise LayoutError(f"{self.name}: DBC signals {self.names}, codec expects {expected}")
        return self

    def range_error(self, values: Sequence[Any]) -> RangeError:
        """The error naming the first bad value (slow path, only after a failed check)."""
        if len(values) != len(self.names):
            return RangeError(f"{self.name}: {len(values)} values, allowed {len(self.names)}")
        for signal, value in zip(self.signals, values, strict=True):
            problem = _value_problem(signal, value)
            if problem:
                return RangeError(f"{self.name}.{signal.name} = {value!r} {problem}")
        return RangeError(f"{self.name}: values {tuple(values)!r} rejected")

    def signal_error(self, name: str, value: Any) -> RangeError:
        """The error for ``value`` of the signal ``name`` (e.g. a dispatching field)."""
        signal = self.signals[self.names.index(name)]
        problem = _value_problem(signal, value) or "is not allowed here"
        return RangeError(f"{self.name}.{name} = {value!r} {problem}")


def _struct_format(message: Message, signals: Sequence[Signal]) -> str:
    """``struct`` format of payload bytes 1..n-1 (``x`` for gaps and padding)."""
    fmt, next_byte = "<", 1
    for signal in signals:
        code = _struct_code(message, signal)
        first_byte = signal.start // 8
        if first_byte < next_byte:
            raise LayoutError(f"{message.name}.{signal.name} overlaps the signal before it")
        fmt += "x" * (first_byte - next_byte) + code
        next_byte = first_byte + signal.length // 8
    return fmt + "x" * (message.length - next_byte)


def _number_text(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else f"{value:g}"


def _value_problem(signal: Signal, value: Any) -> str:
    """Why ``value`` does not fit ``signal`` ("" if it does)."""
    low, high = _limits(signal)
    allowed = f"[{_number_text(low)}, {_number_text(high)}]"
    if signal.unit:
        allowed += f" {signal.unit}"
    if signal.choices:
        allowed += " (" + ", ".join(f"{k} {v}" for k, v in signal.choices.items()) + ")"
    try:
        if isinstance(value, str | bytes | bytearray):
            raise TypeError(value)
        number = float(value)
    except (TypeError, ValueError):
        return f"is not a number; allowed {allowed}"
    if not signal.is_float and not hasattr(value, "__index__"):
        return f"is not an integer; allowed integers in {allowed}"
    if not (math.isfinite(number) and low <= number <= high):
        return f"outside {allowed}"
    return ""


def _verify_choices(message: Message, signal_name: str, enum: type[IntEnum]) -> None:
    dbc_choices: dict[Any, Any] = dict(message.get_signal_by_name(signal_name).choices or {})
    choices = {int(k): str(v) for k, v in dbc_choices.items()}
    expected = {member.value: member.name for member in enum}
    if choices != expected:
        raise LayoutError(f"{message.name}.{signal_name}: DBC choices {choices}, codec {expected}")


def _joint_names(prefix: str, first: int, count: int) -> list[str]:
    return [f"{prefix}_J{j + 1}" for j in range(first, first + count)]


# --------------------------------------------------------------------------- frame codecs
class _Field(NamedTuple):
    """How one frame-tuple field maps to payload values.

    ``value`` 1 value as is; ``seq`` ``size`` values as a tuple; ``record`` ``size``
    values as the NamedTuple ``extra``; ``enum`` 1 value as a member of the IntEnum
    ``extra``; ``flag`` 1 value (0/1) as a bool; ``const`` no payload value, the frame
    field is ``extra`` (set by the ID); ``pinned`` 1 payload value that must equal
    ``extra`` (the ID decides it).
    """

    kind: str
    size: int = 1
    extra: Any = None


_VALUE, _FLAG = _Field("value"), _Field("flag")


def _seq(count: int) -> _Field:
    return _Field("seq", count)


def _enum(enum: type[IntEnum]) -> _Field:
    return _Field("enum", 1, enum)


#: Source of a frame codec; ``{...}`` parts are filled in from the DBC and the field
#: list only (numbers and generated names, never outside input).
_FRAME_SOURCE = """
def encode(frame):
    try:
        {frame_targets}, = frame
{encode_unpacks}
        if {condition}:
            body = pack({values})
            return {frame_id}, BYTES[crc(body, {id_crc})] + body
    except (struct_error, TypeError, ValueError, OverflowError):
        pass
    raise encode_error(frame)


def decode(data):
    if len(data) != {length}:
        raise LengthError(f"{name}: {{len(data)}} bytes, expected {length}")
    if data[0] != crc(data[1:], {id_crc}):
        raise CrcError(f"{name}: CRC 0x{{data[0]:02X}} does not match the payload")
    {values} = unpack_from(data, 1)
{decode_body}
    raise decode_error(({values}))
"""


class FrameCodec:
    """Encoder and decoder of one frame type for one DBC message, generated at import.

    ``encode(frame_tuple) -> (can_id, payload)`` and ``decode(payload) -> frame`` run
    the CRC, the range checks of every variant (a multiplexer value selects one) and
    the frame-field conversions in one generated function each.
    """

    def __init__(
        self,
        frame_type: type[tuple[Any, ...]],
        fields: Sequence[_Field],
        variants: dict[int | None, CompiledMessage],
        mux_index: int | None = None,
    ) -> None:
        self.frame_type = frame_type
        self.fields = tuple(fields)
        self.variants = variants
        self.mux_index = mux_index
        first = next(iter(variants.values()))
        self.layout = first
        self.name = first.name
        self.frame_id = first.frame_id
        namespace = self._namespace()
        exec(compile(self._source(), f"<frame codec {self.name}>", "exec"), namespace)
        self.encode: Callable[[Sequence[Any]], Encoded] = namespace["encode"]
        self.decode: Callable[[Payload], Any] = namespace["decode"]

    # ..................................................................... generation
    def _value_names(self, start: int, count: int) -> str:
        return ", ".join(f"v{k}" for k in range(start, start + count))

    def _source(self) -> str:
        targets, unpacks, expressions, pins = [], [], [], []
        k = 0
        for i, field in enumerate(self.fields):
            if field.kind == "const":
                targets.append("_")
                expressions.append(f"C{i}")
                continue
            if field.kind in ("seq", "record"):
                targets.append(f"f{i}")
                unpacks.append(f"        {self._value_names(k, field.size)}, = f{i}")
                group = self._value_names(k, field.size)
                expressions.append(
                    f"({group},)" if field.kind == "seq" else f"new(C{i}, ({group},))"
                )
                k += field.size
                continue
            if field.kind == "pinned":
                targets.append("_")
                unpacks.append(f"        v{k} = {int(field.extra)}")
                pins.append(f"v{k} == {int(field.extra)}")
                expressions.append(f"C{i}")
            else:
                targets.append(f"v{k}")
                expressions.append(
                    {"value": f"v{k}", "flag": f"v{k} == 1", "enum": f"C{i}[v{k}]"}[field.kind]
                )
            k += 1
        values = self._value_names(0, k) + ","
        build = f"return new(FRAME, ({', '.join(expressions)},))"
        if self.mux_index is None:
            condition = " and ".join([*pins, *self.layout.range_terms]) or "True"
            decode_body = f"    if {condition}:\n        {build}"
        else:
            branches = []
            for mux_value, layout in self.variants.items():
                condition = " and ".join([*pins, *layout.range_terms]) or "True"
                branches.append(
                    f"    if v{self.mux_index} == {mux_value}:\n"
                    f"        if {condition}:\n            {build}"
                )
            decode_body = "\n".join(branches)
        encode_condition = " and ".join(self.layout.range_terms) or "True"
        return _FRAME_SOURCE.format(
            frame_targets=", ".join(targets),
            encode_unpacks="\n".join(unpacks),
            condition=encode_condition,
            values=values,
            frame_id=self.frame_id,
            id_crc=self.layout.id_crc,
            length=self.layout.length,
            name=self.name,
            decode_body=decode_body,
        )

    def _namespace(self) -> dict[str, Any]:
        namespace: dict[str, Any] = {
            "pack": self.layout.pack, "unpack_from": self.layout.unpack_from, "crc": _crc,
            "BYTES": _BYTES,
            "new": tuple.__new__, "FRAME": self.frame_type, "struct_error": struct.error,
            "LengthError": LengthError, "CrcError": CrcError,
            "encode_error": self.encode_error, "decode_error": self.decode_error,
        }
        for i, field in enumerate(self.fields):
            if field.kind == "enum":
                namespace[f"C{i}"] = {member.value: member for member in field.extra}
            elif field.kind in ("record", "const", "pinned"):
                namespace[f"C{i}"] = field.extra
        return namespace

    # ..................................................................... slow paths
    def _flatten(self, frame: Sequence[Any]) -> list[Any]:
        """Payload values of ``frame`` (count errors named by frame field)."""
        names = getattr(self.frame_type, "_fields", ())
        if len(frame) != len(self.fields):
            raise RangeError(
                f"{self.name}: {len(frame)} frame fields, allowed {len(self.fields)} {names}"
            )
        values: list[Any] = []
        for i, (field, item) in enumerate(zip(self.fields, frame, strict=True)):
            if field.kind in ("seq", "record"):
                items = list(item) if isinstance(item, Iterable) else [item]
                if len(items) != field.size:
                    raise RangeError(
                        f"{self.name}.{names[i]} has {len(items)} values, "
                        f"allowed exactly {field.size}"
                    )
                values.extend(items)
            elif field.kind == "pinned":
                values.append(int(field.extra))
            elif field.kind != "const":
                values.append(item)
        return values

    def encode_error(self, frame: Sequence[Any]) -> RangeError:
        """Why ``frame`` could not be encoded."""
        try:
            values = self._flatten(frame)
        except RangeError as error:
            return error
        return self.layout.range_error(values)

    def decode_error(self, values: tuple[Any, ...]) -> RangeError:
        """Why received ``values`` were rejected."""
        k = 0
        for field in self.fields:
            if field.kind == "pinned" and values[k] != field.extra:
                name = self.layout.names[k]
                return RangeError(
                    f"{self.name}.{name} = {values[k]}: allowed {int(field.extra)} "
                    f"({field.extra.name}) in this frame"
                )
            k += 0 if field.kind == "const" else field.size
        layout = self.layout
        if self.mux_index is not None:
            variant = self.variants.get(values[self.mux_index])
            if variant is None:
                return layout.signal_error(layout.names[self.mux_index], values[self.mux_index])
            layout = variant
        return layout.range_error(values)


def _message(name: str) -> Message:
    return _DB.get_message_by_name(name)


_DB = load_database()
_REJECT_NAMES = ["RejectCrc", "RejectLength", "RejectUnknown", "RejectStale",
                 "RejectRepeated", "RejectMissing", "RejectRange"]

_SYNC = FrameCodec(
    SyncFrame, [_VALUE], {None: CompiledMessage(_message("SYNC")).expect(["Tick"])}
)
_SENSOR = FrameCodec(
    SensorFrame, [_VALUE, _seq(N_JOINTS)],
    {None: CompiledMessage(_message("SENSOR")).expect(
        ["Tick", *_joint_names("Count", 0, N_JOINTS)]
    )},
)
_REFERENCES = {
    first: FrameCodec(
        ReferenceFrame,
        [_VALUE, _Field("const", 0, first), *[_seq(JOINTS_PER_ARM)] * 3],
        {None: CompiledMessage(_message(name)).expect([
            "Tick", *_joint_names("QRef", first, JOINTS_PER_ARM),
            *_joint_names("QdRef", first, JOINTS_PER_ARM),
            *_joint_names("QddRef", first, JOINTS_PER_ARM),
        ])},
    )
    for name, first in (("REFERENCE_A", 0), ("REFERENCE_B", JOINTS_PER_ARM))
}
_COMMAND_VARIANTS: dict[int | None, CompiledMessage] = {
    DriveMode.CURRENT: CompiledMessage(_message("COMMAND"), DriveMode.CURRENT).expect(
        ["Tick", "Mode", *_joint_names("Current", 0, N_JOINTS)]
    ),
    DriveMode.PWM: CompiledMessage(_message("COMMAND"), DriveMode.PWM).expect(
        ["Tick", "Mode", *_joint_names("Duty", 0, N_JOINTS)]
    ),
}
_COMMAND_FIELDS = [_VALUE, _enum(DriveMode), _seq(N_JOINTS)]
#: One encoder per drive mode (each with its own ranges); the decoder selects by Mode.
_COMMANDS = {
    mode: FrameCodec(CommandFrame, _COMMAND_FIELDS, {mode: _COMMAND_VARIANTS[mode]})
    for mode in DriveMode
}
_COMMAND_DECODER = FrameCodec(CommandFrame, _COMMAND_FIELDS, _COMMAND_VARIANTS, mux_index=1)
_STATUS = FrameCodec(
    StatusFrame, [_VALUE, _VALUE, _enum(TargetState), _Field("record", 7, RejectCounts)],
    {None: CompiledMessage(_message("STATUS")).expect(
        ["Tick", "DspCycles", "State", *_REJECT_NAMES]
    )},
)
_ARM = FrameCodec(
    ArmFrame, [_VALUE, _enum(ArmCommand), _enum(Controller), _FLAG, _enum(DriveMode)],
    {None: CompiledMessage(_message("ARM")).expect(
        ["Alive", "Command", "Controller", "ResetAdaptation", "DriveMode"]
    )},
)
_HEARTBEATS = {
    node: FrameCodec(
        HeartbeatFrame, [_VALUE, _Field("pinned", 1, node), _enum(TargetState)],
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
    _verify_choices(_message(_name), _signal, _enum_type)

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
    mode: _limits(_COMMAND_VARIANTS[mode].signals[-1]) for mode in DriveMode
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
    """STATUS: tick echo, modelled DSP cycles, state, 7 reject counters (STATUS order)."""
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
