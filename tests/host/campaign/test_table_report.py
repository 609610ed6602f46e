"""The result table (append, dedupe, torn line, Parquet) and the statistics and plots."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib.image
import pyarrow.parquet as pq
import pytest

from dualarm_hil.host.campaign.bench import BenchResult
from dualarm_hil.host.campaign.report import statistics, stats_table, write_plots
from dualarm_hil.host.campaign.table import ResultTable, RowIdentity, TableError, make_row

COLUMNS = ["key", "index", "controller", "repetition", "payload_kg", "rms_error_max_rad",
           "status", "exit_code", "reason", "safe_state", "sim_time_s", "run_wall_time_s",
           "task_wall_time_s", "worker", "run_dir"]


def _summary(rms: float, safe: bool = False) -> dict[str, Any]:
    events = [{"event": "enter", "tick": 3}] if safe else []
    return {"complete": not safe, "ticks": 100, "rms_position_error_rad": [rms, rms / 2],
            "safe_state": events[0] if events else None, "safe_state_events": events,
            "sim_time_s": 0.1, "wall_time_s": 0.2, "exit_reason": "completed"}


def _row(index: int, payload: float, rms: float, controller: str = "adaptive",
         code: int | None = 0, safe: bool = False) -> dict[str, Any]:
    summary = None if code is None else _summary(rms, safe)
    result = BenchResult(f"k{index}-{controller}", code, "why", summary, 1.0, "host", "/r")
    identity = RowIdentity(result.key, index, controller, 0, {"payload_kg": payload})
    return make_row(identity, result, ("rms_error_max_rad",))


def test_rows_are_appended_once_per_key_and_survive_a_torn_line(tmp_path: Path) -> None:
    path = tmp_path / "results.csv"
    table = ResultTable(path, COLUMNS)
    assert table.append(_row(0, 1.0, 0.01))
    assert not table.append(_row(0, 1.0, 0.02))  # the same key again: not recorded twice
    assert table.append(_row(1, 2.0, 0.03, code=1, safe=True))
    with path.open("a") as handle:
        handle.write("k9-adaptive,9,adaptive,0,")  # a write cut short by a kill
    again = ResultTable(path, COLUMNS)
    assert again.keys() == {"k0-adaptive", "k1-adaptive"}
    rows = {r["key"]: r for r in again.rows()}
    assert float(rows["k0-adaptive"]["rms_error_max_rad"]) == pytest.approx(0.01)
    assert rows["k1-adaptive"]["status"] == "run-failed"
    assert rows["k1-adaptive"]["safe_state"] == "1"
    with pytest.raises(TableError):
        ResultTable(path, [*COLUMNS, "other"])


def test_a_run_that_could_not_run_is_an_error_with_its_reason(tmp_path: Path) -> None:
    row = _row(0, 1.0, 0.0, code=3)
    assert (row["status"], row["reason"], row["exit_code"]) == ("error", "why", 3)
    lost = _row(1, 1.0, 0.0, code=None)
    assert lost["status"] == "error" and math.isnan(lost["rms_error_max_rad"])


def test_parquet_has_typed_columns(tmp_path: Path) -> None:
    table = ResultTable(tmp_path / "results.csv", COLUMNS)
    for i in range(3):
        table.append(_row(i, float(i), 0.01 * (i + 1)))
    parquet = pq.read_table(table.write_parquet(tmp_path / "results.parquet"))
    assert parquet.num_rows == 3
    assert parquet.column("rms_error_max_rad").to_pylist() == pytest.approx([0.01, 0.02, 0.03])
    assert parquet.column("controller").to_pylist() == ["adaptive"] * 3


def test_statistics_per_controller_and_bin() -> None:
    rows = [_row(i, float(i % 2), 0.01 * (i + 1)) for i in range(4)]
    rows += [_row(10, 0.0, 0.5, "pid", code=1, safe=True), _row(11, 1.0, 0.0, "pid", code=3)]
    stats = {(s.controller, s.axis, s.bin): s for s in statistics(rows, ["payload_kg"],
                                                                  "rms_error_max_rad")}
    everything = stats[("adaptive", "all", "")]
    assert everything.runs == 4 and everything.worst == pytest.approx(0.04)
    assert everything.mean == pytest.approx(0.025) and everything.failure_rate == 0
    light = stats[("adaptive", "payload_kg", "0")]
    assert light.runs == 2 and light.worst == pytest.approx(0.03)
    pid = stats[("pid", "all", "")]
    assert pid.failure_rate == 1.0 and pid.safe_rate == 0.5
    assert pid.mean == pytest.approx(0.5)  # the run that could not run has no error value
    text = stats_table(list(stats.values()), "rms_error_max_rad")
    assert "mrad" in text and "500" in text


def test_plots_are_written(tmp_path: Path) -> None:
    rows = [_row(i, i * 0.7, 0.01 * (1 + i % 3), "adaptive" if i % 2 else "pid")
            for i in range(12)]
    for row, latency in zip(rows, [0.1 * i for i in range(12)], strict=True):
        row["latency_ms"] = latency
    made = write_plots(rows, ["payload_kg", "latency_ms"], ["rms_error_max_rad"], tmp_path, "t")
    assert {p.name for p in made} == {"scatter.png", "violin.png", "heatmap.png"}
    for path in made:
        assert matplotlib.image.imread(path).shape[1] > 300
