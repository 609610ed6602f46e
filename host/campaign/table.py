"""The campaign's result table: one row per run, appended (and synced) as each run ends.

``results.csv`` is the table of record: a row is written and flushed to disk the moment
its result arrives, so an interrupted campaign keeps everything that finished, and a
resumed one reads the keys already there. ``results.parquet`` (pyarrow) is written from
it at the end, and on interruption, for analysis tools.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dualarm_hil.host.campaign.bench import BenchResult
from dualarm_hil.host.campaign.metrics import metric_values, safe_state_entries

#: status of a recorded run: it ran to the end, it ran and failed (safe state, pass
#: criterion: a measurement), or it could not run (exit 2/3, timeout, workers lost).
STATUSES = ("completed", "run-failed", "error")
BASE_COLUMNS = ("key", "index", "controller", "repetition")
TAIL_COLUMNS = ("status", "exit_code", "reason", "safe_state", "sim_time_s", "run_wall_time_s",
                "task_wall_time_s", "worker", "run_dir")


class TableError(ValueError):
    """The existing table does not belong to this campaign (other columns)."""


def status_of(result: BenchResult) -> str:
    """completed / run-failed / error, from the exit code and the summary."""
    summary = result.summary or {}
    if result.exit_code == 0 and summary.get("complete"):
        return "completed"
    if result.exit_code == 1 and summary.get("ticks", 0) > 0:
        return "run-failed"
    return "error"


@dataclass(frozen=True)
class RowIdentity:
    """The point a row belongs to (the table's leading columns)."""

    key: str
    index: int
    controller: str
    repetition: int
    values: dict[str, Any]


def make_row(point: RowIdentity, result: BenchResult, metrics: Sequence[str]) -> dict[str, Any]:
    """The table row of one result."""
    summary = result.summary
    row: dict[str, Any] = {"key": point.key, "index": point.index,
                           "controller": point.controller or (summary or {}).get("controller", ""),
                           "repetition": point.repetition, **point.values}
    row.update(metric_values(summary, tuple(metrics)))
    row.update(
        status=status_of(result), exit_code="" if result.exit_code is None else result.exit_code,
        reason=result.reason,
        safe_state=int(summary is not None and safe_state_entries(summary) > 0),
        sim_time_s=(summary or {}).get("sim_time_s", math.nan),
        run_wall_time_s=(summary or {}).get("wall_time_s", math.nan),
        task_wall_time_s=round(result.task_wall_time_s, 3), worker=result.worker,
        run_dir=result.run_dir,
    )
    return row


class ResultTable:
    """results.csv, appended one synced row at a time; rows are unique by key."""

    def __init__(self, path: Path, columns: Sequence[str]) -> None:
        self.path = path
        self.columns = list(columns)
        self._rows: dict[str, dict[str, Any]] = {}
        if path.is_file() and path.stat().st_size:
            self._load()
        else:
            with path.open("w", newline="") as handle:
                csv.writer(handle).writerow(self.columns)

    def _load(self) -> None:
        with self.path.open(newline="") as handle:
            reader = csv.DictReader(handle)
            if list(reader.fieldnames or []) != self.columns:
                raise TableError(f"{self.path} has other columns than this campaign "
                                 f"({', '.join(reader.fieldnames or [])}); use another --out")
            for row in reader:
                if row.get("key") and None not in row and row.get(self.columns[-1]) is not None:
                    self._rows.setdefault(row["key"], row)  # a torn last line is skipped

    def __contains__(self, key: object) -> bool:
        return key in self._rows

    def keys(self) -> set[str]:
        """Keys of the recorded runs."""
        return set(self._rows)

    def rows(self) -> list[dict[str, Any]]:
        """Every recorded row (values as read: strings for loaded rows)."""
        return list(self._rows.values())

    def append(self, row: dict[str, Any]) -> bool:
        """Record a row (flushed and synced); False, and nothing written, if its key is there."""
        if row["key"] in self._rows:
            return False
        with self.path.open("a", newline="") as handle:
            csv.DictWriter(handle, fieldnames=self.columns).writerow(
                {k: _text(row.get(k, "")) for k in self.columns})
            handle.flush()
            os.fsync(handle.fileno())
        self._rows[row["key"]] = row
        return True

    def write_parquet(self, path: Path) -> Path:
        """The table as Parquet (numbers typed, via pyarrow)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        records = sorted(self.rows(), key=lambda r: int(r["index"]))
        columns = {name: _column([r.get(name, "") for r in records]) for name in self.columns}
        pq.write_table(pa.table(columns), path)
        return path


def _text(value: Any) -> Any:
    return f"{value:.9g}" if isinstance(value, float) else value


def _column(values: list[Any]) -> list[Any]:
    """Numbers where every value is one (or empty), else text."""
    numbers: list[float | None] = []
    for value in values:
        if value in ("", None):
            numbers.append(None)
            continue
        try:
            numbers.append(float(value))
        except (TypeError, ValueError):
            return ["" if v is None else str(v) for v in values]
    return numbers


def as_float(value: Any) -> float:
    """A table cell as a float (NaN when empty or text)."""
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan
