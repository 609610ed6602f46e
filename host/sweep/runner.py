"""The sweep's runner: one ``dualarm-hil run`` per grid point, as tasks on the campaign engine.

Each point is a command line (``dualarm-hil run`` with the point's faults on its own
channel ``uvcan:sweep-<id>-<point>`` into ``<out>/points/pNNN``). The runner hands them
to a Dask ``LocalCluster`` of ``jobs`` single-thread workers (the engine of
``dualarm-hil campaign``), so at most ``jobs`` run at once; on Ctrl-C the cluster
closes and each worker first stops its runs and their detached descendants.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dualarm_hil.host.campaign.bench import BenchResult, CommandTask
from dualarm_hil.host.campaign.metrics import safe_state_entries as _entries
from dualarm_hil.host.config import config_argv
from dualarm_hil.host.sweep.grid import Grid, Point

POINT_OUTCOME_CODES = (0, 1)  # completed, or completed with the safe state entered
EXIT_LOST = -1  # the point's run never ended (timeout, or its workers were lost)
TASK_TIMEOUT_S = 3600.0


@dataclass(frozen=True)
class Task:
    """One point to run: its command line, channel and run directory."""

    point: Point
    args: tuple[str, ...]
    channel: str
    run_dir: Path


@dataclass
class PointResult:
    """The outcome of one point: exit code and the run's summary.json (None if absent)."""

    task: Task
    exit_code: int
    wall_time_s: float
    summary: dict[str, Any] | None

    def row(self, grid: Grid) -> dict[str, Any]:
        """The CSV row of this point."""
        summary = self.summary or {}
        rms = _floats(summary.get("rms_position_error_rad"))
        peak = _floats(summary.get("max_position_error_rad"))
        row: dict[str, Any] = {"point": self.task.point.index}
        row.update(zip(grid.columns(), self.task.point.values, strict=True))
        row.update(
            faults=";".join(self.task.point.faults),
            rms_position_error_mean_rad=float(np.mean(rms)) if rms.size else math.nan,
            rms_position_error_max_rad=float(np.max(rms)) if rms.size else math.nan,
            max_position_error_max_rad=float(np.max(peak)) if peak.size else math.nan,
            late_commands=summary.get("late_commands", ""),
            missing_commands=summary.get("missing_commands", ""),
            safe_state=int(summary.get("safe_state") is not None),
            safe_state_entries=safe_state_entries(summary),
            exit_code=self.exit_code,
            wall_time_s=round(self.wall_time_s, 3),
            channel=self.task.channel,
            run_dir=str(self.task.run_dir),
        )
        return row


def _floats(values: Any) -> np.ndarray:
    """The finite-or-NaN floats of a summary list (None → NaN); empty if absent."""
    if not isinstance(values, list):
        return np.zeros(0)
    return np.array([math.nan if v is None else float(v) for v in values])


def safe_state_entries(summary: dict[str, Any]) -> int:
    """How often the run entered the safe state."""
    return int(_entries(summary))


def run_options(scenario: str, options: dict[str, Any]) -> list[str]:
    """``run`` options forwarded to every point: the scenario, then the run-configuration
    keys in ``options`` serialized by :func:`host.config.config_argv` (None left out)."""
    return ["--scenario", scenario, *config_argv(options)]


def make_tasks(grid: Grid, forwarded: Sequence[str], out_dir: Path, sweep_id: str) -> list[Task]:
    """One task per point: ``dualarm-hil run`` on ``uvcan:sweep-<id>-<point>`` into points/pNNN."""
    tasks = []
    for point in grid.points:
        channel = f"sweep-{sweep_id}-{point.index:03d}"
        run_dir = out_dir / "points" / f"p{point.index:03d}"
        args = [sys.executable, "-m", "dualarm_hil", "run", *forwarded, "--bus", f"uvcan:{channel}",
                "--out", str(run_dir), "--force", "--no-plot"]  # run.log is in it
        for spec in point.faults:
            args += ["--fault", spec]
        tasks.append(Task(point, tuple(args), channel, run_dir))
    return tasks


@dataclass
class SweepRunner:
    """Runs the tasks on a LocalCluster of ``jobs`` workers; ``results`` fills as they end."""

    jobs: int
    on_done: Callable[[PointResult, int, int], None] = lambda result, done, total: None
    results: list[PointResult] = field(default_factory=list)

    def run(self, tasks: Sequence[Task]) -> list[PointResult]:
        """Run every task; on an exception (Ctrl-C, SIGTERM) the cluster stops the runs first."""
        from dualarm_hil.host.campaign.engine import open_client, run_tasks

        by_key = {f"p{t.point.index:03d}": t for t in tasks}
        commands = [CommandTask(key, task.args, str(task.run_dir), timeout_s=TASK_TIMEOUT_S)
                    for key, task in by_key.items()]

        def on_result(result: BenchResult) -> None:
            task = by_key[result.key]
            code = EXIT_LOST if result.exit_code is None else result.exit_code
            self.results.append(PointResult(task, code, result.task_wall_time_s,
                                            result.summary))
            self.on_done(self.results[-1], len(self.results), len(tasks))

        with open_client(None, self.jobs) as client:
            run_tasks(client, commands, on_result)
        return self.results
