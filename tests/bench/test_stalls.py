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


def test_usage_error_exits_2() -> None:
    done = subprocess.run([sys.executable, "-m", "bench.stalls", "--spin"], cwd=REPO,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "usage" in done.stderr


def test_stall_rows_show_alone_and_pair() -> None:
    phase = {"duration_s": 10.0, "max_gap_ms": 0.0, "watchdog_stalls_per_min": 0.0,
             "steal_ms_per_s": 0.0}
    pair = dict(phase, max_gap_ms=8.1, watchdog_stalls_per_min=42.0, steal_ms_per_s=4.0)
    rows = _stall_rows({"alone": phase, "pair": pair, "watchdog_stall_ms": 2.5})
    assert [row[1] for row in rows] == ["0 / 8.1", "0 / 42", "0 / 4"]
    assert "2.5 ms" in rows[1][0]
    assert _stall_rows(None) == []
