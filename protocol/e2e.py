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

As AUTOSAR E2E means it, "newer" is bounded: a counter may move ahead by at most
``max_delta_counter`` (MaxDeltaCounter; :data:`MAX_DELTA_COUNTER_TICKS` for the 32-bit
ticks, :data:`MAX_DELTA_COUNTER_ALIVE` for the 8-bit alive counters). A jump beyond it is
rejected as ``sequence`` and does not move the guard, so one forged or bit-flipped frame
with a far-future counter cannot lock the genuine sender out. A new sequence is trusted
only after ``confirm_frames`` (:data:`CONFIRM_FRAMES`) consecutive frames consistent with
each other (each within the window of the previous one) and none from the old sequence in
between: a sender that really jumped (a long stall) is followed again after a few frames.
Guards are reset on re-ARM and on recovery (a peer that restarts its counters).
"""

from __future__ import annotations

from functools import cache

import anycrc

from dualarm_hil.protocol.errors import (
    ConfigError,
    RepeatedError,
    SequenceJumpError,
    StaleError,
)

#: MaxDeltaCounter of the 32-bit tick frames: 1 s of periods at 1 kHz may be lost (a
#: stall, a burst of drops) before a jump needs confirming.
MAX_DELTA_COUNTER_TICKS = 1000
#: MaxDeltaCounter of the 8-bit alive counters (ARM, heartbeats; half the range is 128).
MAX_DELTA_COUNTER_ALIVE = 64
#: Consecutive consistent frames before a jumped-to sequence is trusted.
CONFIRM_FRAMES = 3


def max_delta_counter(width_bits: int) -> int:
    """The acceptance window of a counter of ``width_bits``: ticks or alive counters."""
    limit = (1 << (width_bits - 1)) - 1
    return min(limit, MAX_DELTA_COUNTER_TICKS if width_bits > 8 else MAX_DELTA_COUNTER_ALIVE)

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
    """Accepts only newer counters of one frame ID, within an acceptance window.

    A counter of ``width_bits`` is newer than the last accepted one when
    ``(value - last) mod 2**width_bits`` lies in ``1 .. max_delta``; 0 is a repeat,
    the upper half is stale (older, or so far ahead that it cannot be told from older),
    and a step between ``max_delta`` and the half is a jump (:class:`SequenceJumpError`),
    trusted once ``confirm_frames`` consecutive jumped frames agree. The first value after
    construction or :meth:`reset` is always accepted.
    """

    __slots__ = ("_candidate", "_half", "_mask", "_run", "confirm_frames", "last",
                 "max_delta", "width_bits")

    def __init__(self, width_bits: int, max_delta: int | None = None,
                 confirm_frames: int = CONFIRM_FRAMES) -> None:
        if not 2 <= width_bits <= 64:
            raise ConfigError(f"width_bits = {width_bits}: allowed 2..64")
        self.width_bits = width_bits
        self._mask = (1 << width_bits) - 1
        self._half = 1 << (width_bits - 1)
        self.max_delta = self._half - 1 if max_delta is None else max_delta
        if not 1 <= self.max_delta < self._half:
            raise ConfigError(f"max_delta = {max_delta}: allowed 1..{self._half - 1}")
        if confirm_frames < 1:
            raise ConfigError(f"confirm_frames = {confirm_frames}: allowed >= 1")
        self.confirm_frames = confirm_frames
        self.last: int | None = None
        self._candidate: int | None = None
        self._run = 0

    def check(self, value: int) -> int:
        """Steps from the last accepted value to ``value`` (1 = the next one), not committing.

        Raises :class:`RepeatedError`, :class:`StaleError` or :class:`SequenceJumpError`.
        """
        last = self.last
        if last is None:
            return 1
        step = (value - last) & self._mask
        if step == 0:
            raise RepeatedError(f"counter {value} repeated")
        if step >= self._half:
            raise StaleError(f"counter {value} is not newer than {last}")
        if step > self.max_delta:
            raise SequenceJumpError(
                f"counter {value} jumps {step} ahead of {last} (window {self.max_delta})"
            )
        return step

    def accept(self, value: int) -> int:
        """:meth:`check` ``value`` and remember it; returns the step (``step - 1`` were lost).

        A jump is remembered as a candidate sequence and accepted (returning its step) once
        ``confirm_frames`` consecutive consistent frames have come; until then it raises.
        """
        try:
            step = self.check(value)
        except SequenceJumpError:
            if not self._confirms(value):
                raise
            step = (value - (self.last or 0)) & self._mask
        self.last = value & self._mask
        self._candidate, self._run = None, 0
        return step

    def _confirms(self, value: int) -> bool:
        """Count ``value`` into the candidate sequence; True once it is confirmed."""
        candidate = self._candidate
        step = None if candidate is None else (value - candidate) & self._mask
        self._run = self._run + 1 if step is not None and 1 <= step <= self.max_delta else 1
        self._candidate = value & self._mask
        return self._run >= self.confirm_frames

    def reset(self) -> None:
        """Forget the last value (e.g. when the peer restarts or the target is re-armed)."""
        self.last = None
        self._candidate, self._run = None, 0


class SequenceGuards:
    """One :class:`SequenceGuard` per arbitration ID, created on first use.

    ``width_bits_of`` maps an ID to its counter width (32 for the tick, 8 for
    alive counters): :data:`protocol.codec.COUNTER_WIDTH_BITS` is the usual choice. Each
    guard's window is :func:`max_delta_counter` of its width unless ``windowed`` is false
    (then any newer counter in the forward half is accepted, the pre-E2E-window rule).
    """

    def __init__(self, width_bits_of: dict[int, int], windowed: bool = True) -> None:
        self._width_bits_of = dict(width_bits_of)
        self._windowed = windowed
        self._guards: dict[int, SequenceGuard] = {}

    def guard(self, can_id: int) -> SequenceGuard:
        """The guard of ``can_id`` (KeyError for an ID without a counter width)."""
        guard = self._guards.get(can_id)
        if guard is None:
            width = self._width_bits_of[can_id]
            window = max_delta_counter(width) if self._windowed else None
            guard = self._guards[can_id] = SequenceGuard(width, window)
        return guard

    def accept(self, can_id: int, value: int) -> int:
        """Accept ``value`` for ``can_id`` or raise a :class:`~protocol.errors.SequenceError`."""
        return self.guard(can_id).accept(value)

    def reset(self) -> None:
        """Forget every ID's last value."""
        for guard in self._guards.values():
            guard.reset()
