"""python-can's own tools (can.logger, can.player) on the userspace vcan, as subprocesses."""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from dualarm_hil.protocol.uvcan import ENV_BASE_DIR, UserspaceVcanBus, channel_dir

CHANNEL = "tools0"
# One line of python-can's CanutilsLogWriter (candump -L plus a direction mark).
LOG_LINE = re.compile(
    r"\((\d+\.\d+)\) (\S+) ([0-9A-F]{3}|[0-9A-F]{8})(##[0-9A-F]|#)([0-9A-FR]*) ([RT])"
)

TRAFFIC = [
    can.Message(
        arbitration_id=0x010,
        is_extended_id=False,
        is_fd=True,
        bitrate_switch=True,
        data=bytes(range(64)),
    ),
    can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x01\x02\xff"),
    can.Message(arbitration_id=0x1ABCDEF, is_extended_id=True, is_fd=True, data=bytes(range(12))),
    can.Message(
        arbitration_id=0x020,
        is_extended_id=False,
        is_fd=True,
        bitrate_switch=True,
        error_state_indicator=True,
        data=b"\x5a" * 48,
    ),
]
EXPECTED_LINES = [
    ("010", "##1", bytes(range(64)).hex().upper()),
    ("123", "#", "0102FF"),
    ("01ABCDEF", "##0", bytes(range(12)).hex().upper()),
    ("020", "##3", "5A" * 48),
]


@pytest.fixture
def base_dir(monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    path = tempfile.mkdtemp(prefix="uvt", dir="/tmp")
    monkeypatch.setenv(ENV_BASE_DIR, path)
    yield path
    shutil.rmtree(path, ignore_errors=True)


def tool_command(tool: str, *args: str) -> list[str]:
    return [sys.executable, "-m", f"can.{tool}", "-i", "uvcan", "-c", CHANNEL, *args]


def sockets(directory: Path) -> set[str]:
    return {name for name in os.listdir(directory) if name.endswith(".sock")}


def wait_for_new_socket(directory: Path, before: set[str], process: subprocess.Popen[str]) -> None:
    deadline = time.monotonic() + 30
    while not sockets(directory) - before:
        assert process.poll() is None, process.communicate()[0]
        assert time.monotonic() < deadline, "the tool never opened the bus"
        time.sleep(0.02)


def run_logger(base_dir: str, log_path: Path, fd_flag: bool, batched: bool = False) -> str:
    """Start can.logger, send TRAFFIC (frame by frame, or as one batch as the bench's own
    processes do), stop it with SIGINT; return the log's text."""
    directory = channel_dir(CHANNEL, base_dir)
    before = sockets(directory)
    args = ["--fd"] if fd_flag else []
    logger = subprocess.Popen(
        tool_command("logger", *args, "-f", str(log_path)),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        wait_for_new_socket(directory, before, logger)
        with UserspaceVcanBus(CHANNEL, fd=True, base_dir=base_dir) as sender:
            with sender.batch() if batched else contextlib.nullcontext():
                for msg in TRAFFIC:
                    sender.send(msg)
            time.sleep(0.3)
        logger.send_signal(signal.SIGINT)
        output, _ = logger.communicate(timeout=20)
    finally:
        if logger.poll() is None:
            logger.kill()
            logger.wait()
    assert logger.returncode == 0, output
    assert sockets(directory) == before  # the logger's bus shut down cleanly
    return log_path.read_text()


@pytest.mark.parametrize("batched", [False, True], ids=["frame-by-frame", "batched"])
def test_logger_records_fd_traffic_in_candump_format(base_dir: str, tmp_path: Path,
                                                     batched: bool) -> None:
    log_path = tmp_path / "run.log"
    text = run_logger(base_dir, log_path, fd_flag=True, batched=batched)
    parsed = [LOG_LINE.fullmatch(line) for line in text.splitlines()]
    assert all(parsed), text
    lines = [(m.group(3), m.group(4), m.group(5)) for m in parsed if m]
    assert lines == EXPECTED_LINES
    assert {m.group(2) for m in parsed if m} == {CHANNEL}
    read_back = list(can.LogReader(log_path))
    assert [bytes(m.data) for m in read_back] == [bytes(m.data) for m in TRAFFIC]
    assert [m.is_fd for m in read_back] == [m.is_fd for m in TRAFFIC]


def test_logger_without_fd_flag_sees_the_fd_frames_too(base_dir: str, tmp_path: Path) -> None:
    """A tool opened without --fd (can.viewer's default) still shows the bench's FD frames."""
    text = run_logger(base_dir, tmp_path / "classic.log", fd_flag=False, batched=True)
    lines = [(m.group(3), m.group(4), m.group(5))
             for m in map(LOG_LINE.fullmatch, text.splitlines()) if m]
    assert lines == EXPECTED_LINES


def test_player_replays_a_log(base_dir: str, tmp_path: Path) -> None:
    log_path = tmp_path / "replay.log"
    writer = can.Logger(log_path)
    for index, msg in enumerate(TRAFFIC):
        msg.timestamp = 1000.0 + 0.01 * index
        msg.channel = CHANNEL
        writer(msg)
    writer.stop()
    with UserspaceVcanBus(CHANNEL, fd=True, base_dir=base_dir) as receiver:
        result = subprocess.run(
            tool_command("player", "--fd", str(log_path)),
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert result.returncode == 0, result.stderr
        received: list[can.Message] = []
        while (frame := receiver.recv(0.2)) is not None:
            received.append(frame)
    assert [(m.arbitration_id, m.is_extended_id, m.is_fd, bytes(m.data)) for m in received] == [
        (m.arbitration_id, m.is_extended_id, m.is_fd, bytes(m.data)) for m in TRAFFIC
    ]
    assert [m.bitrate_switch for m in received] == [m.bitrate_switch for m in TRAFFIC]
