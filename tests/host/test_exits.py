"""Exit paths of ``dualarm-hil run``: configuration errors are one line with exit 2 and
nothing left behind or overwritten; failures after the run directory exists (bus, plant,
disk, Ctrl-C twice) say so in summary.json with the right exit code."""

from __future__ import annotations

import json
import resource
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from dualarm_hil.protocol.bus import kernel_can_available


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "dualarm_hil", "run", "--duration", "0.1",
                           "--no-plot", *args], capture_output=True, text=True, timeout=120)


def _one_line_error(result: subprocess.CompletedProcess[str], text: str) -> None:
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "error" in lines[0] and text in lines[0], result.stderr


def test_bad_gains_are_a_configuration_error_before_the_target_starts(tmp_path: Path) -> None:
    result = _run("--gains", "nonexistent", "--out", str(tmp_path / "run"))
    _one_line_error(result, "nonexistent")
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("case", ["non-empty", "file", "under-file", "empty-path"])
def test_unusable_out_directories_are_refused(case: str, tmp_path: Path) -> None:
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "summary.json").write_text("{}")
    (tmp_path / "f").write_text("")
    out = {"non-empty": tmp_path / "old", "file": tmp_path / "f",
           "under-file": tmp_path / "f" / "run", "empty-path": ""}[case]
    result = _run("--out", str(out))
    _one_line_error(result, "--out")
    assert (tmp_path / "old" / "summary.json").read_text() == "{}"


def test_the_log_cap_ends_the_run_cleanly(tmp_path: Path) -> None:
    out = tmp_path / "run"
    result = subprocess.run([sys.executable, "-m", "dualarm_hil", "run", "--duration", "2",
                             "--no-plot", "--max-log-mb", "0.5", "--out", str(out), "--bus",
                             f"uvcan:cap-{tmp_path.name[-12:]}"],
                            capture_output=True, text=True, timeout=120)
    summary = json.loads((out / "summary.json").read_text())
    assert result.returncode == summary["exit_code"] == 1
    assert summary["complete"] is False
    assert summary["exit_reason"].startswith("log cap reached at tick")
    assert 0 < summary["ticks"] < 2000
    assert sum(f.stat().st_size for f in out.iterdir()) < 2e6


def _summary(out: Path) -> dict[str, object]:
    return json.loads((out / "summary.json").read_text())


def _bench(out: Path, *args: str, **popen: object) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "dualarm_hil", "run", "--no-plot", "--out", str(out), "--bus",
         f"uvcan:ex-{uuid.uuid4().hex[:8]}", *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen)  # type: ignore[call-overload]


@pytest.mark.skipif(kernel_can_available(), reason="this kernel has CAN: vcan0 may open")
def test_a_bus_that_cannot_open_is_exit_3_with_the_reason(tmp_path: Path) -> None:
    result = _run("--bus", "socketcan:vcan0", "--out", str(tmp_path / "run"))
    summary = _summary(tmp_path / "run")
    assert result.returncode == summary["exit_code"] == 3
    assert summary["complete"] is False
    assert str(summary["exit_reason"]).startswith("cannot open bus socketcan:vcan0")
    assert "Traceback" not in result.stderr


def test_a_plant_error_is_a_run_failure_not_completed(tmp_path: Path) -> None:
    process = _bench(tmp_path / "run", "--duration", "0.3", "--fault",
                     "sensor=offset:2:2147483647")
    _, stderr = process.communicate(timeout=120)
    summary = _summary(tmp_path / "run")
    assert process.returncode == summary["exit_code"] == 1
    assert summary["complete"] is False
    assert str(summary["exit_reason"]).startswith("run failed: RangeError: SENSOR.Count_J")
    assert "Traceback" not in stderr


def _small_file_limit() -> None:  # pragma: no cover - runs in the child
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes fail with EFBIG instead
    resource.setrlimit(resource.RLIMIT_FSIZE, (1_000_000, 1_000_000))


def test_a_full_disk_ends_the_run_with_the_reason(tmp_path: Path) -> None:
    process = _bench(tmp_path / "run", "--duration", "3", preexec_fn=_small_file_limit)
    _, stderr = process.communicate(timeout=120)
    summary = _summary(tmp_path / "run")
    assert process.returncode == summary["exit_code"] == 1
    assert summary["complete"] is False
    assert "File too large" in str(summary["exit_reason"])
    assert 0 < int(summary["ticks"]) < 3000  # type: ignore[call-overload]
    assert "Traceback" not in stderr


def test_a_second_ctrl_c_during_shutdown_still_leaves_the_final_summary(tmp_path: Path) -> None:
    out = tmp_path / "run"
    process = _bench(out, "--duration", "60")
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and (not (out / "telemetry.csv").exists()
                                            or (out / "telemetry.csv").stat().st_size < 10_000):
        time.sleep(0.05)
    process.send_signal(signal.SIGINT)
    time.sleep(0.05)
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=60)
    summary = _summary(out)
    assert process.returncode == summary["exit_code"] == 130
    assert summary["complete"] is False
    assert summary["exit_reason"] == "interrupted by SIGINT"
    assert int(summary["ticks"]) > 0  # type: ignore[call-overload]
    assert "Traceback" not in stderr
