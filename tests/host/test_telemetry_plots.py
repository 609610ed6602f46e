"""Telemetry CSV round trip and the PNG plots drawn from it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dualarm_hil.host.plots import (
    joint_label,
    plot_compare,
    plot_run,
    run_title,
    run_windows,
)
from dualarm_hil.host.telemetry import (
    PER_JOINT,
    SCALARS_AFTER,
    Telemetry,
    TelemetryWriter,
    rms,
    telemetry_columns,
)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _write_run(run_dir: Path, ticks: int, amplitude: float) -> None:
    run_dir.mkdir()
    with TelemetryWriter(run_dir / "telemetry.csv", flush_every=7) as writer:
        for tick in range(ticks):
            t = tick * 1e-3
            q_r = np.sin(np.arange(1, 9) * t)
            e = amplitude * np.cos(np.arange(1, 9) * t)
            per_joint = [q_r, q_r - e, q_r, q_r, q_r, e, e, e]
            writer.write(tick, t, per_joint, [1e-4, 0, 0, 1234, 2, 0])


def test_columns_match_the_documented_layout() -> None:
    columns = telemetry_columns(8)
    assert columns[:2] == ["tick", "t_s"]
    assert len(columns) == 2 + 8 * len(PER_JOINT) + len(SCALARS_AFTER)
    assert "qd_est_8" in columns and columns[-1] == "safe"


def test_round_trip_is_exact(tmp_path: Path) -> None:
    _write_run(tmp_path / "run", ticks=50, amplitude=0.01)
    telemetry = Telemetry(tmp_path / "run" / "telemetry.csv")
    assert len(telemetry) == 50
    t = telemetry.column("t_s")
    expected = 0.01 * np.cos(np.outer(t, np.arange(1, 9)))
    np.testing.assert_array_equal(telemetry.joints("e"), expected)
    assert telemetry.column("dsp_cycles")[0] == 1234
    np.testing.assert_allclose(rms(telemetry.joints("e"))[0], 0.01, rtol=1e-3)


def test_reader_ignores_a_torn_last_line(tmp_path: Path) -> None:
    _write_run(tmp_path / "run", ticks=10, amplitude=0.01)
    path = tmp_path / "run" / "telemetry.csv"
    with path.open("a") as handle:
        handle.write("10,0.01,0.5")  # a row cut short by a killed writer
    assert len(Telemetry(path)) == 10


def test_plots_are_pngs_that_show_the_data(tmp_path: Path) -> None:
    _write_run(tmp_path / "small", ticks=300, amplitude=0.001)
    _write_run(tmp_path / "large", ticks=300, amplitude=0.05)
    paths = plot_run(tmp_path / "small")
    assert [p.name for p in paths] == ["tracking.png", "errors.png", "drive.png"]
    for path in paths:
        assert path.read_bytes()[:8] == PNG_MAGIC
        assert path.stat().st_size > 20_000
    compare = plot_compare([tmp_path / "small", tmp_path / "large"], ["adaptive", "pid"],
                           tmp_path / "compare.png")
    assert compare.read_bytes()[:8] == PNG_MAGIC


def test_empty_telemetry_draws_nothing(tmp_path: Path) -> None:
    _write_run(tmp_path / "empty", ticks=0, amplitude=0.0)
    assert plot_run(tmp_path / "empty") == []


@pytest.mark.parametrize("flush_every", [1, 1000])
def test_rows_are_on_disk_after_close(tmp_path: Path, flush_every: int) -> None:
    writer = TelemetryWriter(tmp_path / "t.csv", flush_every=flush_every)
    writer.write(0, 0.0, [np.zeros(8)] * len(PER_JOINT), [0.0, 0, 0, 0, 0, 0])
    writer.close()
    writer.close()
    assert len(Telemetry(tmp_path / "t.csv")) == 1


def test_joint_labels_name_the_arm() -> None:
    assert [joint_label(j) for j in (0, 3, 4, 7)] == ["J1 left", "J4 left", "J5 right",
                                                      "J8 right"]


def test_plot_keeps_the_runs_own_title() -> None:
    assert run_title({"scenario": "b-shape", "controller": "pid"}, "dirname") == "b-shape (pid)"
    assert run_title({}, "dirname") == "dirname"


def test_windows_come_from_fault_events_safe_column_and_recovery(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    with TelemetryWriter(run_dir / "telemetry.csv") as writer:
        for tick in range(100):
            safe = int(40 <= tick < 50)
            writer.write(tick, tick * 1e-3, [np.zeros(8)] * 8, [1e-4, 0, safe, 0, 2, safe])
    summary = {
        "fault_events": [
            {"t_s": 0.01, "fault": "latency=1ms@0.01..0.02", "event": "start"},
            {"t_s": 0.02, "fault": "latency=1ms@0.01..0.02", "event": "end"},
            {"t_s": 0.07, "fault": "drop=1@0.07..", "event": "start"},
            {"t_s": 0.03, "fault": "crash@0.03", "event": "crash"},
        ],
        "safe_state_events": [{"t_s": 0.04, "event": "enter"},
                              {"t_s": 0.05, "event": "recovered"}],
    }
    windows = run_windows(Telemetry(run_dir / "telemetry.csv"), summary, {"reentry_s": 0.02})
    assert windows.spans["fault"] == [(0.01, 0.02), (0.07, pytest.approx(0.1))]
    assert windows.spans["safe"] == [(0.04, pytest.approx(0.05))]
    assert windows.spans["settle"] == [(0.05, pytest.approx(0.07))]
    assert windows.instants == [(0.03, "crash@0.03")]
    labels = [h.get_label() for h in windows.legend_handles()]
    assert labels == ["fault active", "safe state", "re-entry after recovery", "fault event"]
