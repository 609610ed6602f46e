"""The live dashboard: decoding and counting in-process (fake frames, a recorded rich
console), and under tmux against a real running bench, which it must never send to."""

from __future__ import annotations

import json
import re
import shutil
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path
from typing import Any

import can
import pytest
from rich.console import Console

from dualarm_hil.protocol import codec
from dualarm_hil.protocol.codec import DriveMode, TargetState
from dualarm_hil.tools.watch import BusView, ListenOnly, dashboard, watch_bus


def _message(encoded: codec.Encoded, t_s: float) -> can.Message:
    return can.Message(arbitration_id=encoded[0], data=encoded[1], is_fd=True,
                       bitrate_switch=True, is_extended_id=False, timestamp=t_s)


def _tick(view: BusView, tick: int, t_s: float, command: bool = True,
          command_first: bool = False) -> None:
    q_ref = [0.1 * (j + 1) for j in range(8)]
    frames = [codec.encode_sensor(tick, [1000 * (j + 1) for j in range(8)]),
              *codec.encode_references(tick, q_ref, [0.0] * 8, [0.0] * 8)]
    reply = [codec.encode_command(tick, DriveMode.CURRENT, [0.5] * 8),
             codec.encode_status(tick, 1234, TargetState.RUNNING,
                                 [0] * len(codec.RejectCounters.STATUS_ORDER))] if command else []
    sync = [codec.encode_sync(tick)]
    ordered = frames + (reply + sync if command_first else sync + reply)
    for i, encoded in enumerate(ordered):
        view.feed(_message(encoded, t_s + 1e-4 * i))


def test_frames_are_decoded_into_the_view() -> None:
    from dualarm_hil.host.resolver import counts_to_joint_rad

    view = BusView()
    for tick in range(5):
        _tick(view, tick, tick * 1e-3)
    assert view.tick == 4 and view.target_state == TargetState.RUNNING
    assert view.q_ref_rad[7] == pytest.approx(0.8)
    q_rad = counts_to_joint_rad([1000 * (j + 1) for j in range(8)])
    assert list(view.q_rad) == pytest.approx(list(q_rad))
    assert view.error_rad[1] == pytest.approx(0.2 - q_rad[1])
    assert list(view.command) == [0.5] * 8
    assert view.latencies_s[-1] == pytest.approx(1e-4)  # COMMAND right after SYNC
    assert (view.late, view.missing) == (0, 0)
    assert view.bus_load() > 0


def test_late_missing_and_rejected_frames_are_counted() -> None:
    view = BusView()
    _tick(view, 0, 0.0)
    _tick(view, 1, 1e-3, command=False)  # COMMAND(1) never comes
    _tick(view, 2, 2e-3, command_first=True)  # the target's answer overtakes SYNC(2)
    _tick(view, 3, 3e-3)
    _tick(view, 4, 4e-3)
    assert view.missing == 1  # tick 1 only: tick 2's COMMAND came before its SYNC
    view.feed(_message(codec.encode_command(3, DriveMode.CURRENT, [0.1] * 8), 4.35e-3))
    assert view.late == 0  # just behind SYNC(4) (at 4.3 ms): within the race of two senders
    view.feed(_message(codec.encode_command(3, DriveMode.CURRENT, [0.1] * 8), 5e-3))
    assert view.late == 1  # COMMAND(3) well after SYNC(4)
    encoded = codec.encode_sensor(5, [0] * 8)
    corrupt = bytes([encoded[1][0] ^ 0xFF]) + bytes(encoded[1][1:])
    view.feed(_message((encoded[0], corrupt), 6e-3))
    assert sum(view.rejects.as_dict().values()) == 1


def test_dashboard_shows_state_tick_and_a_row_per_joint() -> None:
    view = BusView()
    for tick in range(3):
        _tick(view, tick, tick * 1e-3)
    console = Console(record=True, width=120, color_system=None)
    console.print(dashboard(view, "uvcan:test"))
    text = console.export_text()
    assert "target RUNNING" in text and "tick 2" in text
    for j in range(1, 9):
        arm = "left" if j <= 4 else "right"
        assert re.search(rf"J{j}\s+.\s+{arm}\s", text), f"no row for J{j}"
    assert "command (A)" in text and "bus load" in text


class _NoSendBus:
    """A bus with frames to give and a send that fails the test."""

    def __init__(self, messages: list[can.Message]) -> None:
        self.messages = messages
        self.shut = False

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return self.messages.pop(0) if self.messages else None

    def send(self, msg: Any, timeout: float | None = None) -> None:
        raise AssertionError("watch sent a frame")

    def shutdown(self) -> None:
        self.shut = True


def test_the_listener_has_no_way_to_send() -> None:
    fake = _NoSendBus([_message(codec.encode_sync(7), 0.0)])
    bus = ListenOnly(fake)
    assert not hasattr(bus, "send")
    view = watch_bus(bus, BusView(), "fake", refresh_hz=20, duration_s=0.2,
                     console=Console(file=open("/dev/null", "w")))  # noqa: SIM115
    assert view.tick == 7


@pytest.mark.hil
@pytest.mark.skipif(shutil.which("tmux") is None,
                    reason="tmux is not installed (the in-process tests above cover the screen)")
def test_watch_under_tmux_shows_a_rising_tick_and_sends_nothing(tmp_path: Path) -> None:
    channel = f"t{uuid.uuid4().hex[:10]}"
    out = tmp_path / "run"
    run = subprocess.Popen([sys.executable, "-m", "dualarm_hil", "run", "--bus",
                            f"uvcan:{channel}", "--out", str(out), "--duration", "60",
                            "--no-plot"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    session = f"watch-{channel}"
    try:
        _wait_for(lambda: (out / "telemetry.csv").is_file()
                  and (out / "telemetry.csv").stat().st_size > 20_000, 90)
        command = (f"{sys.executable} -m dualarm_hil watch --bus uvcan:{channel} "
                   "--duration 8; echo WATCH-EXIT=$?; sleep 30")
        subprocess.run(["tmux", "new-session", "-d", "-s", session, "-x", "130", "-y", "30",
                        command], check=True)
        first = _wait_for(lambda: _tick_on_screen(session), 30)
        time.sleep(1.5)
        second = _tick_on_screen(session)
        screen = _capture(session)
        assert second is not None and second > first, screen
        for j in range(1, 9):
            assert re.search(rf"J{j}\s+.\s+(left|right)", screen), screen
        assert "target RUNNING" in screen
        _wait_for(lambda: "WATCH-EXIT=0" in _capture(session), 30)
    finally:
        subprocess.run(["tmux", "kill-session", "-t", session], check=False,
                       capture_output=True)
        run.send_signal(signal.SIGINT)
        run.wait(60)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["foreign_frames"] == 0  # the host saw no frame from the watcher
    assert summary["frames_rejected"]["total"] == 0


def _capture(session: str) -> str:
    done = subprocess.run(["tmux", "capture-pane", "-p", "-t", session], capture_output=True,
                          text=True, check=False)
    return done.stdout


def _tick_on_screen(session: str) -> int | None:
    match = re.search(r"tick (\d+)", _capture(session))
    return int(match.group(1)) if match else None


def _wait_for(condition: Any, timeout_s: float) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"condition not met within {timeout_s} s")
