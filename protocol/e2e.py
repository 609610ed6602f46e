"""End-to-end protection of frames: the CRC-8 and the sequence (tick / alive) checks.

CRC, exactly (AUTOSAR E2E profile 1 style; the polynomial of profile 1, not bit
compatible with its counter nibble layout):

* algorithm CRC-8/SAE-J1850: polynomial 0x1D, init 0xFF, not reflected,
  xorout 0xFF; check value 0x4B for ASCII ``123456789``;
* input: the data ID, i.e. the 11-bit CAN ID as 2 bytes little endian
  (``id & 0xFF``, ``id >> 8``), followed by payload bytes ``1 .. n-1`` (every byte
  after the CRC, padding included);
* stored in payload byte 0.

The hot path uses anycrc (C); ``tests/protocol/test_e2e.py`` checks it against
crccheck's ``Crc8SaeJ1850``.

Sequence checks are stateful and kept apart from the pure decoder: one
:class:`SequenceGuard` per arbitration ID remembers the last accepted tick or
alive counter and rejects a frame that is not newer (modulo the counter width).
"""

from __future__ import annotations

from functools import cache

import anycrc

from dualarm_hil.protocol.errors import ConfigError, RepeatedError, StaleError

_CRC8 = anycrc.Model("CRC8-SAE-J1850")
_calc = _CRC8.calc

Payload = bytes | bytearray | memoryview


def crc8(data: Payload, init: int | None = None) -> int:
    """CRC-8/SAE-J1850 of ``data``; ``init`` continues from a previous CRC result."""
    return _calc(data) if init is None else _calc(data, init)


@cache
def data_id_crc(can_id: int) -> int:
    """CRC of the 2-byte little-endian data ID alone (the start of every frame's CRC)."""
    if not 0 <= can_id <= 0x7FF:
        raise ConfigError(f"can_id 0x{can_id:X} is not an 11-bit standard ID (0..0x7FF)")
    return _calc(can_id.to_bytes(2, "little"))


def frame_crc(can_id: int, payload: Payload) -> int:
    """The E2E CRC of a frame: over the data ID and ``payload[1:]``."""
    return _calc(memoryview(payload)[1:], data_id_crc(can_id))


def crc_ok(can_id: int, payload: Payload) -> bool:
    """True when byte 0 of a non-empty ``payload`` holds its E2E CRC."""
    return len(payload) > 0 and payload[0] == frame_crc(can_id, payload)


class SequenceGuard:
    """Accepts only newer counters of one frame ID, wraparound-aware.

    A counter of ``width_bits`` is newer than the last accepted one when
    ``(value - last) mod 2**width_bits`` lies in ``1 .. 2**(width_bits-1) - 1``;
    0 is a repeat, the upper half is stale (older, or so far ahead that it cannot
    be told from older). The first value after construction or :meth:`reset` is
    always accepted.
    """

    __slots__ = ("_half", "_mask", "last", "width_bits")

    def __init__(self, width_bits: int) -> None:
        if not 2 <= width_bits <= 64:
            raise ConfigError(f"width_bits = {width_bits}: allowed 2..64")
        self.width_bits = width_bits
        self._mask = (1 << width_bits) - 1
        self._half = 1 << (width_bits - 1)
        self.last: int | None = None

    def check(self, value: int) -> int:
        """Steps from the last accepted value to ``value`` (1 = the next one), not committing.

        Raises :class:`RepeatedError` or :class:`StaleError`.
        """
        last = self.last
        if last is None:
            return 1
        step = (value - last) & self._mask
        if step == 0:
            raise RepeatedError(f"counter {value} repeated")
        if step >= self._half:
            raise StaleError(f"counter {value} is not newer than {last}")
        return step

    def accept(self, value: int) -> int:
        """:meth:`check` ``value`` and remember it; returns the step (``step - 1`` were lost)."""
        step = self.check(value)
        self.last = value & self._mask
        return step

    def reset(self) -> None:
        """Forget the last value (e.g. when the peer restarts or the target is re-armed)."""
        self.last = None


class SequenceGuards:
    """One :class:`SequenceGuard` per arbitration ID, created on first use.

    ``width_bits_of`` maps an ID to its counter width (32 for the tick, 8 for
    alive counters): :func:`protocol.codec.counter_width_bits` is the usual choice.
    """

    def __init__(self, width_bits_of: dict[int, int]) -> None:
        self._width_bits_of = dict(width_bits_of)
        self._guards: dict[int, SequenceGuard] = {}

    def guard(self, can_id: int) -> SequenceGuard:
        """The guard of ``can_id`` (KeyError for an ID without a counter width)."""
        guard = self._guards.get(can_id)
        if guard is None:
            guard = self._guards[can_id] = SequenceGuard(self._width_bits_of[can_id])
        return guard

    def accept(self, can_id: int, value: int) -> int:
        """Accept ``value`` for ``can_id`` or raise a :class:`~protocol.errors.SequenceError`."""
        return self.guard(can_id).accept(value)

    def reset(self) -> None:
        """Forget every ID's last value."""
        for guard in self._guards.values():
            guard.reset()
