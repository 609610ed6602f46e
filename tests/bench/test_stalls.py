"""bench.stalls: a spinner process sees the time it was kept off its CPU."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from bench import stalls
from bench.report import _stall_rows

REPO = Path(__file__).resolve().parents[2]


def test_a_stopped_spinner_reports_the_stall() -> None:
    process = subprocess.Popen([sys.executable, "-m", "bench.stalls", "--spin", "1.5"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO)
    assert process.stderr is not None and process.stderr.readline().strip() == b"spinning"
    time.sleep(0.2)
    os.kill(process.pid, signal.SIGSTOP)  # what a hypervisor does to a vCPU, by hand
    time.sleep(0.06)
    os.kill(process.pid, signal.SIGCONT)
    out, _ = process.communicate(timeout=60)
    gaps_s = json.loads(out)
    assert process.returncode == 0
    assert max(gaps_s) >= 0.055
    assert all(gap > stalls.GAP_THRESHOLD_S for gap in gaps_s)


def test_spin_gaps_of_a_short_spin_are_few_and_short() -> None:
    gaps_s = stalls.spin_gaps_s(0.05, threshold_s=0.5)  # no stall of 0.5 s in a 50 ms spin
    assert gaps_s == []


def test_a_sleeper_reports_how_late_it_woke() -> None:
    lateness_s = stalls.wake_lateness_s(0.05, sleep_s=0.002, busy_s=0.001)
    assert 10 <= len(lateness_s) <= 17  # 50 ms of 3 ms periods, whatever the wake-ups cost
    assert all(late >= 0.0 for late in lateness_s)  # sleep never returns early


def test_usage_error_exits_2() -> None:
    done = subprocess.run([sys.executable, "-m", "bench.stalls", "--spin"], cwd=REPO,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "usage" in done.stderr


def test_stall_rows_show_alone_and_pair() -> None:
    phase = {"duration_s": 10.0, "max_gap_ms": 0.0, "watchdog_stalls_per_min": 0.0,
             "steal_ms_per_s": 0.0}
    pair = dict(phase, max_gap_ms=8.1, watchdog_stalls_per_min=42.0, steal_ms_per_s=4.0)
    sleeper = {"duration_s": 10.0, "sleep_ms": 0.6, "watchdog_stalls_per_min": 1.2,
               "late_us": {"p50": 90.0, "p99": 215.0, "p99_9": 721.0, "max": 4133.0}}
    rows = _stall_rows({"alone": phase, "pair": pair, "sleeper": sleeper,
                        "watchdog_stall_ms": 2.5})
    assert [row[1] for row in rows] == ["0 / 8.1", "0 / 42", "0 / 4", "90/215/721/4133", "1.2"]
    assert "2.5 ms" in rows[1][0] and "0.6 ms" in rows[3][0]
    assert _stall_rows(None) == []
