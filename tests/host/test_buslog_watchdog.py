"""candump -L lines and the command watchdog."""

from __future__ import annotations

from pathlib import Path

import can
import pytest

from dualarm_hil.host.buslog import BusLog, candump_line
from dualarm_hil.host.watchdog import Watchdog


@pytest.mark.parametrize(
    ("msg", "expected"),
    [
        (can.Message(arbitration_id=0x10, data=b"\x01\x02", is_extended_id=False),
         "(0000000001.500000) vcan0 010#0102"),
        (can.Message(arbitration_id=0x123, data=bytes(range(12)) + bytes(4), is_fd=True,
                     bitrate_switch=True, is_extended_id=False),
         "(0000000001.500000) vcan0 123##1000102030405060708090A0B00000000"),
        (can.Message(arbitration_id=0x1ABCDE, data=b"", is_extended_id=True),
         "(0000000001.500000) vcan0 001ABCDE#"),
        (can.Message(arbitration_id=0x7, is_remote_frame=True, is_extended_id=False),
         "(0000000001.500000) vcan0 007#R"),
    ],
    ids=["classic", "fd-brs", "extended", "remote"],
)
def test_candump_line_format(msg: can.Message, expected: str) -> None:
    assert candump_line(msg, 1.5, "vcan0") == expected


def test_bus_log_is_read_back_by_python_can(tmp_path: Path) -> None:
    log = BusLog(tmp_path / "bus.log", "vcan0", flush_every=2)
    sent = [can.Message(arbitration_id=0x100 + i, data=bytes([i] * 48), is_fd=True,
                        bitrate_switch=True, is_extended_id=False) for i in range(5)]
    for i, msg in enumerate(sent):
        log.write(msg, 0.001 * i)
    log.close()
    read = list(can.LogReader(tmp_path / "bus.log"))
    assert [m.arbitration_id for m in read] == [m.arbitration_id for m in sent]
    assert [bytes(m.data) for m in read] == [bytes(m.data) for m in sent]
    assert all(m.is_fd and m.bitrate_switch for m in read)
    assert read[3].timestamp == pytest.approx(0.003)


def test_watchdog_trips_after_limit_and_keeps_cause() -> None:
    dog = Watchdog(limit_periods=3, startup_limit_periods=100)
    assert not dog.period(0, True, "")
    assert not dog.period(1, False, "missing command")
    assert not dog.period(2, False, "missing command")
    assert dog.period(3, False, "missing command")
    assert dog.tripped and dog.tripped_tick == 3 and dog.cause == "missing command"
    assert not dog.period(4, False, "other")  # trips once
    assert dog.cause == "missing command"
    dog.rearm()
    assert not dog.tripped


def test_watchdog_allows_start_up_but_not_forever() -> None:
    dog = Watchdog(limit_periods=3, startup_limit_periods=10)
    for tick in range(9):
        assert not dog.period(tick, False, "no command since start")
    assert dog.period(9, False, "no command since start")
    assert dog.cause == "no command since start"


def test_watchdog_resets_on_a_valid_command() -> None:
    dog = Watchdog(limit_periods=2)
    for tick in range(10):
        assert not dog.period(tick, tick % 2 == 0, "late")
    assert not dog.tripped
