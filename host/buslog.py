"""The run's bus log, in candump ``-L`` format, buffered raw and written in chunks.

Each line is ``(seconds.micros) channel ID#DATA`` (classic) or ``ID##FDATA``
(CAN FD, F = the flags nibble: 1 = bit-rate switch, 2 = error state indicator),
exactly as can-utils ``candump -L`` prints it, so ``canplayer``, ``log2asc``,
python-can's ``can.LogReader`` and ``cantools decode`` read it. Time stamps are Unix
time in both clocks (the virtual clock: the run's start + simulated time; see
:mod:`host.clocks`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import IO, NamedTuple, Protocol

import can

CANFD_BRS = 0x1
CANFD_ESI = 0x2
CAN_ERR_FLAG = 0x20000000


class BusRecord(NamedTuple):
    """One logged frame as the host saw it: time stamp, ID, payload and flags (raw)."""

    timestamp_s: float
    arbitration_id: int
    data: bytes
    flags: int  # RECORD_* bits

    def message(self) -> can.Message:
        """The frame as a python-can Message (for a python-can log writer)."""
        flags = self.flags
        return can.Message(
            timestamp=self.timestamp_s, arbitration_id=self.arbitration_id, data=self.data,
            is_extended_id=bool(flags & RECORD_EXTENDED), is_fd=bool(flags & RECORD_FD),
            bitrate_switch=bool(flags & RECORD_BRS),
            error_state_indicator=bool(flags & RECORD_ESI),
            is_remote_frame=bool(flags & RECORD_REMOTE), is_error_frame=bool(flags & RECORD_ERROR),
        )


RECORD_EXTENDED, RECORD_FD, RECORD_BRS, RECORD_ESI, RECORD_REMOTE, RECORD_ERROR = (
    1, 2, 4, 8, 16, 32)
#: The flags of the host's own frames (CAN FD with bit-rate switch, 11-bit ID).
FD_BRS_FLAGS = RECORD_FD | RECORD_BRS


def record_flags(msg: can.Message) -> int:
    """The RECORD_* bits of a python-can Message."""
    return ((RECORD_EXTENDED if msg.is_extended_id else 0) | (RECORD_FD if msg.is_fd else 0)
            | (RECORD_BRS if msg.bitrate_switch else 0)
            | (RECORD_ESI if msg.error_state_indicator else 0)
            | (RECORD_REMOTE if msg.is_remote_frame else 0)
            | (RECORD_ERROR if msg.is_error_frame else 0))


class RecordSink(Protocol):
    """Another log fed from the bus log's buffer (e.g. a python-can writer)."""

    def write_records(self, records: Sequence[BusRecord]) -> None:
        """A flushed chunk of records, in logging order."""

    def close(self) -> None:
        """The run's log is closed: finish the file."""


def candump_line(msg: can.Message, timestamp_s: float, channel: str) -> str:
    """One candump -L line for ``msg`` (without the newline)."""
    return record_line(timestamp_s, msg.arbitration_id, bytes(msg.data), record_flags(msg),
                       channel)


def record_line(timestamp_s: float, arbitration_id: int, data: bytes, flags: int,
                channel: str) -> str:
    """One candump -L line of a raw record (without the newline)."""
    seconds = int(timestamp_s)
    micros = round((timestamp_s - seconds) * 1e6)
    if micros == 1_000_000:
        seconds, micros = seconds + 1, 0
    stamp = f"({seconds:010d}.{micros:06d}) {channel} "
    if flags & RECORD_ERROR:
        return stamp + f"{CAN_ERR_FLAG | arbitration_id:08X}#{data.hex().upper()}"
    ident = f"{arbitration_id:08X}" if flags & RECORD_EXTENDED else f"{arbitration_id:03X}"
    if flags & RECORD_REMOTE:
        return stamp + f"{ident}#R"
    if flags & RECORD_FD:
        fd_flags = (CANFD_BRS if flags & RECORD_BRS else 0) | (
            CANFD_ESI if flags & RECORD_ESI else 0)
        return stamp + f"{ident}##{fd_flags:X}{data.hex().upper()}"
    return stamp + f"{ident}#{data.hex().upper()}"


class BusLog:
    """Buffers raw records; formats and appends them to a candump -L file every
    ``flush_every`` records and on close (every stop path of a run closes it).

    The file is byte for byte what formatting each frame as it comes would give; a killed
    process loses at most the records since the last flush. Each flushed chunk also goes
    to every :class:`RecordSink` added with :meth:`add_sink`.
    """

    def __init__(self, path: Path, channel: str, flush_every: int = 256) -> None:
        if flush_every < 1:
            raise ValueError(f"flush_every must be >= 1, got {flush_every}")
        self.path = path
        self.channel = channel
        self._file: IO[str] = path.open("w")
        self._flush_every = flush_every
        self._pending: list[BusRecord] = []
        self._sinks: list[RecordSink] = []
        self.lines = 0

    def add_sink(self, sink: RecordSink) -> None:
        """Feed ``sink`` every chunk from now on, and close it with the log."""
        self._sinks.append(sink)

    def write(self, msg: can.Message, timestamp_s: float) -> None:
        """Log one frame at ``timestamp_s``."""
        self.write_raw(timestamp_s, msg.arbitration_id, bytes(msg.data), record_flags(msg))

    def write_raw(self, timestamp_s: float, arbitration_id: int, data: bytes,
                  flags: int = FD_BRS_FLAGS) -> None:
        """Log one frame given as its raw parts (the hot path: no Message needed)."""
        pending = self._pending
        pending.append(BusRecord(timestamp_s, arbitration_id, data, flags))
        self.lines += 1
        if len(pending) >= self._flush_every:
            self.flush()

    def flush_if_due(self, headroom_records: int) -> None:
        """:meth:`flush` now if the chunk would fill within ``headroom_records`` records
        (same file: the records are written in order either way)."""
        if len(self._pending) + headroom_records >= self._flush_every:
            self.flush()

    def flush(self) -> None:
        """Format the buffered records, write them to disk and hand them to the sinks."""
        records, self._pending = self._pending, []
        if not records or self._file.closed:
            return
        channel = self.channel
        self._file.write("".join([record_line(*record, channel) + "\n" for record in records]))
        self._file.flush()
        for sink in self._sinks:
            sink.write_records(records)

    def close(self) -> None:
        """Flush, close the file and the sinks (idempotent)."""
        if not self._file.closed:
            self.flush()
            self._file.close()
            for sink in self._sinks:
                sink.close()
