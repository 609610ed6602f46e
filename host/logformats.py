"""Bus logs in the formats CAN tools open, written through python-can's writers.

| format | file       | writer                                   | opened by                       |
|--------|------------|------------------------------------------|---------------------------------|
| log    | ``bus.log``| :class:`host.buslog.BusLog` (candump -L) | can-utils, cantools, python-can |
| asc    | ``bus.asc``| ``can.ASCWriter`` (Vector ASCII)         | CANoe/CANalyzer, python-can     |
| blf    | ``bus.blf``| ``can.BLFWriter`` (Vector binary)        | CANoe/CANalyzer, python-can     |
| mf4    | ``bus.mf4``| ``can.MF4Writer`` (ASAM MDF 4, asammdf)  | asammdf GUI, python-can         |

``bus.log`` is always written (the project's exact ``candump -L``: python-can's
``CanutilsLogWriter`` appends `` R``/`` T`` and rewrites a time stamp older than the
previous one); another format is a :class:`host.buslog.RecordSink` of it, fed each
flushed chunk of raw records, so the hot path does no more work. Every frame is stamped
on one time base, Unix time (see :mod:`host.clocks`).
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable, Sequence
from datetime import datetime, timezone
from pathlib import Path, PurePath
from typing import Any

import can

from dualarm_hil.host.buslog import BusLog, BusRecord

#: format name -> file suffix; one source for the names.
BUS_LOG_FORMATS: dict[str, str] = {"log": ".log", "asc": ".asc", "blf": ".blf", "mf4": ".mf4"}
DEFAULT_BUS_LOG = "bus.log"
MF4_EXTRA_HINT = "pip install 'dualarm-hil[mf4]' (asammdf)"


def bus_log_file_name(text: str) -> str:
    """The extra bus log's file name from a format name (``asc``) or a file name
    (``can.blf``); ``bus.log`` for ``log`` (the candump log, always written).

    Raises ValueError with a one-line reason for an unknown format or a path.
    """
    if text in BUS_LOG_FORMATS:
        return f"bus{BUS_LOG_FORMATS[text]}"
    name = PurePath(text)
    if name.name != text or not name.stem:
        raise ValueError(f"{text!r} is neither a format ({', '.join(BUS_LOG_FORMATS)}) "
                         "nor a plain file name (the log is written in the run directory)")
    if format_name(name) == "log" and text != DEFAULT_BUS_LOG:
        raise ValueError(f"{text!r}: the candump log is always {DEFAULT_BUS_LOG}")
    return text


def format_name(path: PurePath) -> str:
    """The format of a bus-log file from its suffix (ValueError if none matches)."""
    for name, suffix in BUS_LOG_FORMATS.items():
        if path.suffix.lower() == suffix:
            return name
    raise ValueError(f"{path.name}: the suffix must be one of "
                     f"{', '.join(BUS_LOG_FORMATS.values())}")


def format_available(name: str) -> str | None:
    """None if the format can be written here, else what to install."""
    if name == "mf4" and importlib.util.find_spec("asammdf") is None:
        return MF4_EXTRA_HINT
    return None


def open_bus_log(run_dir: Path, bus_log: str, channel: str, start_unix_s: float) -> BusLog:
    """``bus.log`` (candump -L) in ``run_dir``, plus ``bus_log`` in its own format if that is
    another one (a sink of the candump log's chunks)."""
    log = BusLog(run_dir / DEFAULT_BUS_LOG, channel)
    path = run_dir / bus_log_file_name(bus_log)
    name = format_name(path)
    if name != "log":
        log.add_sink(WriterSink(path, _WRITERS[name](path, start_unix_s)))
    return log


def _asc(path: Path, start_unix_s: float) -> Any:
    return can.ASCWriter(path)


def _blf(path: Path, start_unix_s: float) -> Any:
    return can.BLFWriter(path)


def _mf4(path: Path, start_unix_s: float) -> Any:
    writer = can.MF4Writer(path)
    # MF4 stores times relative to the header's start; python-can takes "now" when the
    # writer opens, after the run began: use the run's start so no stamp is negative.
    writer._mdf.header.start_time = datetime.fromtimestamp(start_unix_s, tz=timezone.utc)
    writer._start_time = writer.last_timestamp = start_unix_s
    return writer


_WRITERS: dict[str, Callable[[Path, float], Any]] = {"asc": _asc, "blf": _blf, "mf4": _mf4}


class WriterSink:
    """A python-can writer fed the bus log's chunks of raw records."""

    def __init__(self, path: Path, writer: Any) -> None:
        self.path = path
        self._writer = writer
        self._closed = False
        self.frames = 0

    def write_records(self, records: Sequence[BusRecord]) -> None:
        """Write a chunk of records through the writer."""
        receive = self._writer.on_message_received
        for record in records:
            receive(record.message())
        self.frames += len(records)

    def close(self) -> None:
        """Finish the file (idempotent)."""
        if not self._closed:
            self._closed = True
            self._writer.stop()


def read_bus_log(path: Path) -> list[can.Message]:
    """Every frame of a bus log in any of :data:`BUS_LOG_FORMATS`, by python-can's readers."""
    if format_name(path) == "asc":  # ASC times are relative unless asked for absolute ones
        with can.ASCReader(path, relative_timestamp=False) as asc:
            return list(asc)
    with can.LogReader(path) as reader:
        return list(reader)
