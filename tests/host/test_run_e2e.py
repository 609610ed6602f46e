"""End to end: `dualarm-hil run` starts the real target process and runs the real host
over the userspace vcan; the run directory, determinism, adaptive against PID, a killed
target, and the wall clock."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from dualarm_hil.host.logformats import read_bus_log
from dualarm_hil.host.rundir import SUMMARY_KEYS
from dualarm_hil.host.telemetry import Telemetry
from dualarm_hil.protocol import codec
from dualarm_hil.protocol.frames import StatusFrame
from tests.processes import alive, children

pytestmark = pytest.mark.hil

RUN_FILES = ("config.toml", "bus.log", "telemetry.csv", "summary.json", "tracking.png",
             "errors.png", "drive.png")


def _channel() -> str:
    return f"t{uuid.uuid4().hex[:10]}"


def _run_args(out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "dualarm_hil", "run", "--bus", f"uvcan:{_channel()}",
            "--out", str(out), *extra]


def _run(out: Path, *extra: str, timeout_s: float = 240) -> tuple[int, dict[str, Any]]:
    done = subprocess.run(_run_args(out, *extra), capture_output=True, text=True,
                          timeout=timeout_s)
    summary = json.loads((out / "summary.json").read_text())
    if done.returncode not in (0, 1):
        print(done.stdout, done.stderr)
    return done.returncode, summary


def _start_and_wait(out: Path) -> tuple[subprocess.Popen[bytes], int]:
    process = subprocess.Popen(_run_args(out, "--duration", "30", "--no-plot"),
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    telemetry = out / "telemetry.csv"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if telemetry.exists() and telemetry.stat().st_size > 100_000:
            break
        time.sleep(0.1)
    targets = children(process.pid)
    assert len(targets) == 1
    return process, targets[0]


def test_default_scenario_one_second(tmp_path: Path) -> None:
    out = tmp_path / "run"
    code, summary = _run(out, "--duration", "1")
    assert code == 0, summary["exit_reason"]
    for name in RUN_FILES:
        assert (out / name).is_file(), name
    for key in SUMMARY_KEYS:
        assert key in summary, key
    assert summary["complete"] is True
    assert summary["joints"] == 8 and summary["settle_s"] == 0.5
    assert summary["ticks"] == 1500  # the 0.5 s settle hold, then 1 s of trajectory
    for key in ("rms_position_error_rad", "max_position_error_rad", "rms_velocity_error_rad_s",
                "peak_current_a"):
        assert len(summary[key]) == 8
        assert all(math.isfinite(v) for v in summary[key])
    assert summary["missing_commands"] == 0
    assert summary["safe_state"] is None
    assert summary["dsp_cycles_max"] > 0
    telemetry = Telemetry(out / "telemetry.csv")
    assert len(telemetry) == 1500
    log = (out / "bus.log").read_text().splitlines()
    ids = [line.split()[2].split("#")[0] for line in log[:40]]
    assert "010" in ids and "030" in ids and "020" in ids  # SYNC, SENSOR, COMMAND


def test_same_seed_gives_identical_telemetry(tmp_path: Path) -> None:
    first, second = tmp_path / "a", tmp_path / "b"
    assert _run(first, "--duration", "0.5", "--seed", "7", "--no-plot")[0] == 0
    assert _run(second, "--duration", "0.5", "--seed", "7", "--no-plot")[0] == 0
    assert (first / "telemetry.csv").read_bytes() == (second / "telemetry.csv").read_bytes()


def test_summary_scores_the_trajectory_after_the_settle_hold(tmp_path: Path) -> None:
    code, summary = _run(tmp_path / "held", "--duration", "0.6", "--settle", "0.3", "--no-plot")
    assert code == 0 and summary["ticks"] == 900 and summary["settle_s"] == 0.3
    telemetry = Telemetry(tmp_path / "held" / "telemetry.csv")
    t, e = telemetry.column("t_s"), telemetry.joints("e")
    q_r = telemetry.joints("q_r")
    assert np.all(q_r[t < 0.3] == q_r[0])  # the start pose is held
    scored = np.sqrt(np.mean(e[t >= 0.3 - 1e-9] ** 2, axis=0))
    np.testing.assert_allclose(summary["rms_position_error_rad"], scored, rtol=1e-4)
    code, summary = _run(tmp_path / "at-once", "--duration", "0.6", "--settle", "0", "--no-plot")
    assert code == 0 and summary["ticks"] == 600 and summary["settle_s"] == 0.0
    moving = Telemetry(tmp_path / "at-once" / "telemetry.csv").joints("q_r")
    assert np.any(moving[100] != moving[0])  # the trajectory starts at t = 0


def test_killing_the_target_enters_the_safe_state(tmp_path: Path) -> None:
    out = tmp_path / "run"
    process, target = _start_and_wait(out)
    try:
        os.kill(target, signal.SIGKILL)
        code = process.wait(60)
    finally:
        if process.poll() is None:
            process.kill()
    assert code == 3
    summary = json.loads((out / "summary.json").read_text())
    assert summary["safe_state"] is not None
    assert summary["safe_state"]["cause"] == "target process died"
    rows = Telemetry(out / "telemetry.csv")
    safe = rows.column("safe")
    missing = rows.column("missing")
    first_missing = int(missing.argmax())
    first_safe = int(safe.argmax())
    assert safe[-1] == 1 and first_safe - first_missing <= 3  # within the watchdog's periods
    assert summary["ticks"] == len(rows)
    for name in ("config.toml", "bus.log", "telemetry.csv", "summary.json"):
        assert (out / name).is_file()
    assert not alive(target)


def test_wall_clock_two_seconds(tmp_path: Path) -> None:
    out = tmp_path / "run"
    # The watchdog is opened wide: this test is about the wall clock completing and
    # recording lateness on a shared machine, not about the safe state.
    code, summary = _run(out, "--clock", "wall", "--duration", "2", "--no-plot",
                         "--watchdog-periods", "5000")
    # Completing is the point; on a loaded machine the tracking may miss the scenario's pass
    # criteria, and then the run says so (exit 1) rather than pass.
    assert summary["complete"], summary["exit_reason"]
    assert code == 0 or summary["exit_reason"].startswith("pass criterion failed"), code
    assert summary["clock"] == "wall"
    assert summary["ticks"] == 2500  # settle 0.5 s + 2 s
    assert summary["commands_received"] > 0
    assert 0 <= summary["late_commands"] <= summary["commands_received"]
    rows = Telemetry(out / "telemetry.csv")
    latency = rows.column("latency_s")
    assert (latency[latency == latency] > 0).all()  # measured, positive where present
    # Each answered row carries the DSP cycles of its own period's STATUS: taken with
    # COMMAND(k), or amended into the row when both came late.
    status_cycles = {frame.tick: frame.dsp_cycles for frame in map(
        codec.decode_message, read_bus_log(out / "bus.log")) if isinstance(frame, StatusFrame)}
    ticks, cycles = rows.column("tick").astype(int), rows.column("dsp_cycles").astype(int)
    answered = [k for k in range(len(ticks)) if latency[k] == latency[k]
                and ticks[k] in status_cycles]
    matching = sum(cycles[k] == status_cycles[ticks[k]] for k in answered)
    assert matching >= 0.99 * len(answered) > 0, (matching, len(answered))


def test_bad_option_is_one_line_exit_2(tmp_path: Path) -> None:
    done = subprocess.run(_run_args(tmp_path / "x", "--payload", "-1"), capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "payload_kg" in lines[0]
    assert not (tmp_path / "x").exists()


def _gone_within(pid: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not alive(pid):
            return True
        time.sleep(0.05)
    return False


def test_ctrl_c_leaves_a_complete_run_directory_and_no_process(tmp_path: Path) -> None:
    out = tmp_path / "run"
    process, target = _start_and_wait(out)
    try:
        process.send_signal(signal.SIGINT)
        code = process.wait(60)
    finally:
        if process.poll() is None:
            process.kill()
    assert code == 130
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] is False
    assert summary["exit_reason"] == "interrupted by SIGINT"
    rows = Telemetry(out / "telemetry.csv")
    assert summary["ticks"] == len(rows) > 0
    assert (out / "bus.log").stat().st_size > 0
    assert _gone_within(target, 5)


def test_a_killed_host_takes_its_target_along(tmp_path: Path) -> None:
    out = tmp_path / "run"
    process, target = _start_and_wait(out)
    process.kill()
    process.wait(10)
    assert _gone_within(target, 10)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] is False  # the summary written at start says so
