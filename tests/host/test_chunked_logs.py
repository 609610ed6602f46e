"""Telemetry and bus log written in chunks: the same bytes as row-by-row writing, and
nothing lost on a stop path (close after an exception; a kill loses only the last chunk)."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import can
import numpy as np
import pytest

from dualarm_hil.host.buslog import BusLog, BusRecord, candump_line
from dualarm_hil.host.telemetry import PER_JOINT, Telemetry, TelemetryWriter

ROWS = 23


def _rows(count: int = ROWS) -> list[tuple[int, float, list[np.ndarray], list[float]]]:
    rng = np.random.default_rng(2)
    rows = []
    for tick in range(count):
        per_joint = [rng.normal(0.0, 10.0 ** rng.integers(-6, 3), 8) for _ in PER_JOINT]
        latency = float("nan") if tick % 5 == 3 else float(rng.uniform(0, 2e-3))
        rows.append((tick, tick * 1e-3, per_joint,
                     [latency, tick % 2, int(tick % 5 == 3), 40000 + tick, 2, int(tick > 20)]))
    return rows


def _csv_reference(rows: list[tuple[int, float, list[np.ndarray], list[float]]]) -> bytes:
    """What csv.writer makes of each row as it comes (the unbuffered file)."""
    text = io.StringIO(newline="")
    writer = csv.writer(text)
    for tick, t_s, per_joint, scalars in rows:
        writer.writerow([tick, t_s, *np.concatenate(per_joint).tolist(), *scalars])
    return text.getvalue().encode()


@pytest.mark.parametrize("flush_every", [1, 7, 500], ids=["each-row", "chunks-of-7", "at-close"])
def test_telemetry_bytes_do_not_depend_on_the_chunk(tmp_path: Path, flush_every: int) -> None:
    rows = _rows()
    path = tmp_path / "t.csv"
    with TelemetryWriter(path, flush_every=flush_every) as writer:
        for row in rows:
            writer.write(*row)
    header, body = path.read_bytes().split(b"\r\n", 1)
    assert header.startswith(b"tick,t_s,q_r_1")
    assert body == _csv_reference(rows)


def test_telemetry_is_complete_after_an_exception_in_the_loop(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    with pytest.raises(RuntimeError), TelemetryWriter(path, flush_every=100) as writer:
        for row in _rows():
            writer.write(*row)
        raise RuntimeError("the loop failed")
    assert len(Telemetry(path)) == ROWS


def test_a_killed_writer_leaves_every_flushed_chunk(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    writer = TelemetryWriter(path, flush_every=10)
    for row in _rows():
        writer.write(*row)
    # no close: what a SIGKILL leaves behind is what was flushed
    assert len(Telemetry(path)) == 20
    writer.close()
    assert len(Telemetry(path)) == ROWS


def test_rows_written_a_few_at_a_time_keep_the_bytes_and_the_held_back_rows(
        tmp_path: Path) -> None:
    """The wall clock's idle work: flush_some writes at most the asked rows, never a
    held-back one; the file is the same as one written at close."""
    rows = _rows()
    path = tmp_path / "t.csv"
    writer = TelemetryWriter(path, flush_every=50, hold_back_rows=5)
    written = 0
    for row in rows:
        writer.write(*row)
        written += writer.flush_some(2)
        assert writer.rows - written >= min(5, writer.rows)  # the held-back rows stay
    assert len(Telemetry(path)) == written == ROWS - 5
    writer.close()
    assert path.read_bytes().split(b"\r\n", 1)[1] == _csv_reference(rows)


def test_held_back_rows_are_amended_and_written_in_order(tmp_path: Path) -> None:
    """A late command marks its (older) row; rows stay in order, the bytes as if the row
    had been written with the final flags."""
    rows = _rows()
    path = tmp_path / "t.csv"
    writer = TelemetryWriter(path, flush_every=4, hold_back_rows=5)
    for row in rows:
        tick = row[0]
        if tick >= 5:  # in period `tick`, COMMAND(tick - 5) and its STATUS arrive late
            assert writer.amend(tick - 5, 1.5e-3, 1, 0)
            assert writer.amend_cycles(tick - 5, 4000 + tick)
        writer.write(*row)
    assert not writer.amend(0, 1.5e-3, 1, 0)  # long written
    assert not writer.amend_cycles(0, 1)
    assert not writer.amend(ROWS + 3, 1.5e-3, 1, 0)  # no such row
    writer.close()
    expected = [(tick, t_s, per_joint, [1.5e-3, 1, 0, 4005 + tick, *scalars[4:]]
                 if tick < ROWS - 5 else scalars) for tick, t_s, per_joint, scalars in rows]
    assert path.read_bytes().split(b"\r\n", 1)[1] == _csv_reference(expected)


def _frames() -> list[can.Message]:
    return [
        can.Message(arbitration_id=0x10, data=b"\x01\x02", is_extended_id=False),
        can.Message(arbitration_id=0x123, data=bytes(range(12)) + bytes(4), is_fd=True,
                    bitrate_switch=True, is_extended_id=False),
        can.Message(arbitration_id=0x124, data=bytes(8), is_fd=True, bitrate_switch=False,
                    error_state_indicator=True, is_extended_id=False),
        can.Message(arbitration_id=0x1ABCDE, data=b"", is_extended_id=True),
        can.Message(arbitration_id=0x7, is_remote_frame=True, is_extended_id=False),
        can.Message(arbitration_id=0x4, data=bytes(8), is_error_frame=True),
    ] * 5


class _Sink:
    def __init__(self) -> None:
        self.records: list[BusRecord] = []
        self.chunks = 0
        self.closed = 0

    def write_records(self, records: list[BusRecord]) -> None:
        self.records += records
        self.chunks += 1

    def close(self) -> None:
        self.closed += 1


@pytest.mark.parametrize("flush_every", [1, 4, 1000], ids=["each-frame", "chunks-of-4",
                                                          "at-close"])
def test_bus_log_bytes_and_sink_records(tmp_path: Path, flush_every: int) -> None:
    frames = _frames()
    stamps = [1.5 + 0.0012345 * i for i in range(len(frames))]
    log = BusLog(tmp_path / "bus.log", "vcan0", flush_every=flush_every)
    sink = _Sink()
    log.add_sink(sink)
    for msg, stamp in zip(frames, stamps, strict=True):
        log.write(msg, stamp)
    log.close()
    log.close()
    expected = "".join(candump_line(m, s, "vcan0") + "\n"
                       for m, s in zip(frames, stamps, strict=True))
    assert (tmp_path / "bus.log").read_text() == expected
    assert sink.closed == 1 and sink.chunks == -(-len(frames) // flush_every)
    assert [r.timestamp_s for r in sink.records] == stamps
    for record, msg in zip(sink.records, frames, strict=True):
        assert record.message().equals(msg, timestamp_delta=None)


def test_bus_log_read_back_after_an_exception(tmp_path: Path) -> None:
    path = tmp_path / "bus.log"
    log = BusLog(path, "vcan0", flush_every=256)
    try:
        with pytest.raises(RuntimeError):
            for i, msg in enumerate(_frames()[:2] * 10):
                log.write(msg, 0.001 * i)
            raise RuntimeError("the loop failed")
    finally:
        log.close()
    assert len(list(can.LogReader(path))) == 20


@pytest.mark.parametrize("headroom", [0, 2, 6], ids=["never-early", "2-rows", "6-rows"])
def test_early_flushes_while_waiting_change_no_byte(tmp_path: Path, headroom: int) -> None:
    """``flush_if_due`` (the host calls it while it awaits the target) writes the rows
    beyond the held-back ones early; rows are still amended and the file is the same."""
    rows = _rows()
    path = tmp_path / "t.csv"
    with TelemetryWriter(path, flush_every=5, hold_back_rows=3) as writer:
        for row in rows:
            writer.write(*row)
            writer.flush_if_due(headroom)
            writer.amend(row[0] - 2, 1e-3, 1, 0)  # a late command two ticks back
    amended = [(tick, t_s, per_joint, [1e-3, 1, 0, *scalars[3:]] if tick < ROWS - 2 else scalars)
               for tick, t_s, per_joint, scalars in rows]
    assert path.read_bytes().split(b"\r\n", 1)[1] == _csv_reference(amended)
    frames = _frames()
    log = BusLog(tmp_path / "bus.log", "vcan0", flush_every=4)
    for i, msg in enumerate(frames):
        log.write(msg, 1.0 + i * 1e-3)
        log.flush_if_due(headroom)
    log.close()
    assert (tmp_path / "bus.log").read_text() == "".join(
        candump_line(m, 1.0 + i * 1e-3, "vcan0") + "\n" for i, m in enumerate(frames))
