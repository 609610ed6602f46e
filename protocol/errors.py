"""Typed errors of the protocol layer, and the counters a process keeps of them.

Hierarchy (every class has a ``kind``, the name of its reject counter)::

    ProtocolError
    ├── FrameError                 a frame that cannot be accepted as received
    │   ├── UnknownIdError         "unknown"  ID not in the DBC (or not standard/data)
    │   ├── LengthError            "length"   payload length differs from the DBC's
    │   ├── CrcError               "crc"      E2E CRC-8 mismatch
    │   └── RangeError             "range"    NaN, inf, or beyond the signal's DBC range
    ├── SequenceError              a valid frame out of sequence
    │   ├── StaleError             "stale"    older than the last accepted one
    │   ├── RepeatedError          "repeated" same tick / alive counter again
    │   ├── MissingError           "missing"  expected for a tick, never arrived
    │   └── SequenceJumpError      "sequence" a jump beyond the counter's acceptance window
    ├── ConflictError              "conflict" a second, different frame for an ID and counter,
    │                                         a frame of my own ID I did not send, or a reply
    │                                         before its request could have been answered
    ├── AuthError                  "auth"     SecOC MAC or freshness value wrong
    ├── RefusedError               "refused"  a valid frame that does not fit the state or the
    │                                         run's configuration (ARM, COMMAND.Mode)
    ├── LayoutError                the DBC has a layout the fast codec cannot compile
    └── ConfigError (ValueError)   a bad configuration value (bus, schedule, scenario, CLI)
        └── InfeasibleScheduleError  the per-period frames do not fit the period

Decoding raises; the caller catches :class:`ProtocolError`, counts it with
:meth:`RejectCounters.count` and goes on: a malformed frame never crashes a process.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, fields
from typing import ClassVar

#: Largest value of STATUS's 16-bit reject counters.
STATUS_COUNTER_MAX = 0xFFFF


class ProtocolError(Exception):
    """Base of every protocol error."""

    kind: ClassVar[str] = "protocol"


class FrameError(ProtocolError):
    """A received frame that is rejected as such (wrong ID, length, CRC or values)."""

    kind = "frame"


class UnknownIdError(FrameError):
    """Arbitration ID not defined in the DBC (or an extended / remote / error frame)."""

    kind = "unknown"


class LengthError(FrameError):
    """Payload length differs from the DBC message length."""

    kind = "length"


class CrcError(FrameError):
    """The E2E CRC-8 in byte 0 does not match the frame's data ID and payload."""

    kind = "crc"


class RangeError(FrameError):
    """A signal value that is NaN, infinite or outside its DBC [min, max]."""

    kind = "range"


class SequenceError(ProtocolError):
    """A frame whose tick or alive counter is out of sequence."""

    kind = "sequence"


class StaleError(SequenceError):
    """Tick / alive counter older than the last accepted one."""

    kind = "stale"


class RepeatedError(SequenceError):
    """Tick / alive counter equal to the last accepted one."""

    kind = "repeated"


class MissingError(SequenceError):
    """A frame expected for a tick that did not arrive (raised by the receiver's logic)."""

    kind = "missing"


class SequenceJumpError(SequenceError):
    """A counter ahead of the last accepted one by more than the acceptance window
    (AUTOSAR E2E MaxDeltaCounter); not trusted until confirmed by consistent frames."""

    kind = "sequence"


class ConflictError(ProtocolError):
    """Two different frames claim the same ID and counter, or a frame of this node's own
    ID arrives from someone else: a second sender is on the bus."""

    kind = "conflict"


class AuthError(ProtocolError):
    """The frame's truncated MAC (SecOC) does not verify, or its freshness value is old."""

    kind = "auth"


class RefusedError(ProtocolError):
    """A valid frame the receiver refuses in its state (an ARM while running, another
    controller or drive mode than the run's, a COMMAND.Mode other than the armed one)."""

    kind = "refused"


class LayoutError(ProtocolError):
    """The DBC describes a layout the fast codec does not support."""

    kind = "layout"


class ConfigError(ProtocolError, ValueError):
    """A configuration value outside its allowed values (bus, schedule, scenario file or
    command line); the one-line message starts with the key."""

    kind = "config"


class InfeasibleScheduleError(ConfigError):
    """The schedule's bus time per period exceeds the period."""

    kind = "infeasible"


@dataclass
class RejectCounters:
    """Rejected frames, counted by kind (the ``kind`` of the error that rejected them).

    A process increments it with :meth:`count`; STATUS carries the eleven counters
    (saturated at 65535) through :meth:`status_counts` (also its iteration order), and
    a decoded STATUS holds them as a ``RejectCounters`` again.
    """

    crc: int = 0
    length: int = 0
    unknown: int = 0
    stale: int = 0
    repeated: int = 0
    missing: int = 0
    range: int = 0
    sequence: int = 0
    conflict: int = 0
    auth: int = 0
    refused: int = 0

    #: Order of the counters in STATUS (RejectCrc ... RejectRange).
    STATUS_ORDER: ClassVar[tuple[str, ...]] = (
        "crc", "length", "unknown", "stale", "repeated", "missing", "range",
        "sequence", "conflict", "auth", "refused",
    )

    def count(self, error: ProtocolError) -> None:
        """Add one to the counter of ``error``'s kind.

        Raises ``TypeError`` for a kind without a counter (a layout or
        configuration error is a bug or bad setup, not a rejected frame).
        """
        kind = error.kind
        if kind not in self.STATUS_ORDER:
            raise TypeError(f"{type(error).__name__} (kind {kind!r}) is not a frame reject")
        setattr(self, kind, getattr(self, kind) + 1)

    @property
    def total(self) -> int:
        """All rejects together."""
        return sum(getattr(self, name) for name in self.STATUS_ORDER)

    def as_dict(self) -> dict[str, int]:
        """Counters by kind, e.g. for ``summary.json`` (the host takes it every tick)."""
        return {name: getattr(self, name) for name in _COUNTER_NAMES}

    def __iter__(self) -> Iterator[int]:
        """The STATUS counts (so a decoded STATUS encodes again)."""
        return iter(self.status_counts())

    def status_counts(self) -> tuple[int, ...]:
        """The counters in STATUS order, each saturated at 65535 (16-bit fields)."""
        return tuple(min(getattr(self, name), STATUS_COUNTER_MAX) for name in self.STATUS_ORDER)


#: The counters' names in field order (:meth:`RejectCounters.as_dict`).
_COUNTER_NAMES = tuple(f.name for f in fields(RejectCounters))
