"""A channel holds one bench; a host alone waits for its target and says so; a hand-started
pair authenticates through a key file. Real processes over uvcan."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

CLI = [sys.executable, "-m", "dualarm_hil"]


def _channel(prefix: str) -> str:
    return f"{prefix}-{uuid.uuid4().hex[:8]}"


def _summary(out: Path) -> dict[str, object]:
    return json.loads((out / "summary.json").read_text())


def _wait_for(path: Path, process: subprocess.Popen[bytes], timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not (path.exists() and path.stat().st_size > 0):
        assert process.poll() is None, f"the first run ended with exit {process.returncode}"
        assert time.monotonic() < deadline, f"{path} never appeared"
        time.sleep(0.05)


@pytest.fixture
def private_uvcan() -> Iterator[dict[str, str]]:
    """The environment of processes with a uvcan directory of their own (a short path:
    AF_UNIX socket paths have at most 108 bytes)."""
    with tempfile.TemporaryDirectory(prefix="uv", dir="/tmp") as directory:
        yield {**os.environ, "DUALARM_UVCAN_DIR": directory}


@pytest.fixture
def long_run(tmp_path: Path, private_uvcan: dict[str, str]
             ) -> Iterator[tuple[str, dict[str, str]]]:
    """A 60 s run holding a fresh channel, stopped after the test."""
    channel, env = _channel("busy"), private_uvcan
    out = tmp_path / "first"
    process = subprocess.Popen([*CLI, "run", "--duration", "60", "--no-plot", "--bus",
                                f"uvcan:{channel}", "--out", str(out)], env=env,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_for(out / "telemetry.csv", process)
        yield channel, env
    finally:
        process.terminate()
        process.wait(timeout=60)


def test_a_second_run_on_a_busy_channel_is_refused(long_run: tuple[str, dict[str, str]],
                                                   tmp_path: Path) -> None:
    channel, env = long_run
    second = subprocess.run([*CLI, "run", "--duration", "0.2", "--no-plot", "--bus",
                             f"uvcan:{channel}", "--out", str(tmp_path / "second")],
                            env=env, capture_output=True, text=True, timeout=120)
    assert second.returncode == 3, second.stderr
    lines = second.stderr.strip().splitlines()
    assert len(lines) == 1 and f"channel {channel} already has an active bench" in lines[0]
    assert "--bus" in lines[0]
    assert not (tmp_path / "second").exists()


def test_a_second_target_on_a_busy_channel_is_refused(long_run: tuple[str, dict[str, str]]
                                                      ) -> None:
    channel, env = long_run
    second = subprocess.run([*CLI, "target", "--bus", f"uvcan:{channel}"], env=env,
                            capture_output=True, text=True, timeout=60)
    assert second.returncode != 0
    assert f"channel {channel} already has an active bench (target pid" in second.stderr


def test_bus_auto_moves_to_a_free_channel_and_says_which(
        tmp_path: Path, private_uvcan: dict[str, str]) -> None:
    env = private_uvcan
    first = subprocess.Popen([*CLI, "run", "--duration", "60", "--no-plot", "--bus", "auto",
                              "--out", str(tmp_path / "first")], env=env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_for(tmp_path / "first" / "telemetry.csv", first)
        second = subprocess.run([*CLI, "run", "--duration", "0.2", "--no-plot", "--bus", "auto",
                                 "--out", str(tmp_path / "second")], env=env,
                                capture_output=True, text=True, timeout=120)
    finally:
        first.terminate()
        first.wait(timeout=60)
    assert second.returncode == 0, second.stderr
    assert "channel vcan0 has an active bench; this run uses vcan1" in second.stderr
    assert "auto:vcan1," in (tmp_path / "second" / "config.toml").read_text()
    assert _summary(tmp_path / "second")["exit_reason"] == "completed"


def test_a_host_without_a_target_says_it_waits_then_gives_up(tmp_path: Path) -> None:
    channel, out = _channel("lonely"), tmp_path / "run"
    result = subprocess.run([*CLI, "host", "--duration", "0.2", "--no-plot", "--bus",
                             f"uvcan:{channel}", "--start-timeout", "1", "--out", str(out)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 3
    assert f"waiting for the target on uvcan:{channel}" in result.stderr
    assert "RMS pos err" not in result.stdout and "0.000" not in result.stdout  # no table
    summary = _summary(out)
    assert summary["exit_code"] == 3 and summary["complete"] is False
    assert summary["exit_reason"] == f"no target answered on uvcan:{channel},fd=1,bitrate=" \
        "1000000,dbitrate=5000000,own=0 within 1 s"
    assert summary["rms_position_error_rad"] == [None] * 8  # no error row of zeros
    assert summary["peak_current_a"] == [None] * 8


@pytest.fixture
def key_file(tmp_path: Path) -> Path:
    path = tmp_path / "pair.key"
    made = subprocess.run([*CLI, "keygen", str(path)], capture_output=True, text=True,
                          timeout=60)
    assert made.returncode == 0, made.stderr
    assert path.stat().st_mode & 0o777 == 0o600
    again = subprocess.run([*CLI, "keygen", str(path)], capture_output=True, text=True,
                           timeout=60)
    assert again.returncode == 2 and "never overwritten" in again.stderr
    return path


@pytest.mark.parametrize("same_key", [True, False], ids=["same-key", "other-key"])
def test_a_hand_started_pair_authenticates_with_a_key_file(key_file: Path, tmp_path: Path,
                                                          same_key: bool) -> None:
    channel, out = _channel("pair"), tmp_path / "run"
    host_key = key_file
    if not same_key:
        host_key = tmp_path / "other.key"
        subprocess.run([*CLI, "keygen", str(host_key)], check=True, capture_output=True)
    target = subprocess.Popen([*CLI, "target", "--bus", f"uvcan:{channel}", "--auth",
                               str(key_file)], stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True)
    try:
        assert target.stderr is not None and "ready on" in target.stderr.readline()
        result = subprocess.run([*CLI, "host", "--duration", "0.3", "--no-plot", "--bus",
                                 f"uvcan:{channel}", "--auth-key", str(host_key),
                                 "--start-timeout", "3", "--out", str(out)],
                                capture_output=True, text=True, timeout=120)
    finally:
        target.terminate()
        target.wait(timeout=60)
    summary = _summary(out)
    integrity = summary["integrity"]
    assert isinstance(integrity, dict)
    if same_key:
        assert result.returncode == 0, result.stderr
        assert integrity["auth"] is True and integrity["auth_rejects"] == 0
    else:  # every frame of the target fails the host's MAC check: it never arms
        assert result.returncode == 3
        assert integrity["auth_rejects"] > 0
