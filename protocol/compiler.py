"""The DBC-to-Python compiler behind :mod:`protocol.codec`.

Each DBC message (each multiplexer variant for COMMAND) becomes one precompiled
``struct.Struct`` for payload bytes 1..n-1, built from cantools' signal definitions
(start bit, length, byte order, signedness, float flag, scale, offset), and its
[min, max] ranges become inlined comparisons ``low <= v <= high`` (false for NaN,
out of range for inf). :class:`CompiledMessage` is that for flat value tuples;
:class:`FrameCodec` generates, per frame type, one ``encode`` and one ``decode``
function that also map the typed frame tuple to and from the values (a list of
:class:`Field`). Byte 0 is the E2E CRC-8 (:mod:`protocol.e2e`), filled in by the
encoder, checked by the decoder.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterable, Sequence
from enum import IntEnum
from typing import Any, NamedTuple

import anycrc
from cantools.database.can import Message, Signal

from dualarm_hil.protocol.e2e import data_id_crc
from dualarm_hil.protocol.errors import (
    CrcError,
    LayoutError,
    LengthError,
    RangeError,
)
from dualarm_hil.protocol.frames import Encoded

_crc = anycrc.Model("CRC8-SAE-J1850").calc  # the E2E CRC of protocol.e2e, called directly
_BYTES = tuple(bytes((value,)) for value in range(256))  # CRC byte -> bytes, no allocation

Payload = bytes | bytearray | memoryview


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


def signal_limits(signal: Signal) -> tuple[float, float]:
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
        low, high = signal_limits(signal)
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


#: Signals of the SecOC trailer: padding to the codec, filled in by :mod:`protocol.secoc`.
SECOC_SIGNALS = frozenset({"Mac", "Freshness"})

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
                if (s.multiplexer_ids is None or mux_value in s.multiplexer_ids)
                and s.name not in SECOC_SIGNALS  # protocol.secoc writes them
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
    low, high = signal_limits(signal)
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


def verify_choices(message: Message, signal_name: str, enum: type[IntEnum]) -> None:
    dbc_choices: dict[Any, Any] = dict(message.get_signal_by_name(signal_name).choices or {})
    choices = {int(k): str(v) for k, v in dbc_choices.items()}
    expected = {member.value: member.name for member in enum}
    if choices != expected:
        raise LayoutError(f"{message.name}.{signal_name}: DBC choices {choices}, codec {expected}")


def joint_names(prefix: str, first: int, count: int) -> list[str]:
    return [f"{prefix}_J{j + 1}" for j in range(first, first + count)]


# --------------------------------------------------------------------------- frame codecs
class Field(NamedTuple):
    """How one frame-tuple field maps to payload values.

    ``value`` 1 value as is; ``seq`` ``size`` values as a tuple; ``record`` ``size``
    values as ``extra(*values)`` (iterated to encode); ``enum`` 1 value as a member of the IntEnum
    ``extra``; ``flag`` 1 value (0/1) as a bool; ``const`` no payload value, the frame
    field is ``extra`` (set by the ID); ``pinned`` 1 payload value that must equal
    ``extra`` (the ID decides it).
    """

    kind: str
    size: int = 1
    extra: Any = None


VALUE, FLAG = Field("value"), Field("flag")


def seq_field(count: int) -> Field:
    return Field("seq", count)


def enum_field(enum: type[IntEnum]) -> Field:
    return Field("enum", 1, enum)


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
        fields: Sequence[Field],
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
                    f"({group},)" if field.kind == "seq" else f"C{i}({group})"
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
