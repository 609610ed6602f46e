"""``dualarm-hil campaign SPEC.toml``: many real benches on Dask, resumable.

Writes into the campaign directory (``--out``, default ``runs/campaign-NAME``):

* ``results.csv``: one row per run, appended as each run ends (``results.parquet`` at the end);
* ``stats.csv`` and the printed table: per-controller statistics by axis;
* ``scatter.png``, ``violin.png``, ``heatmap.png`` (two numeric axes or more);
* ``campaign.toml`` (the file as given) and ``runs/KEY/`` (the runs' directories).

Exit codes: 0 every run ran (a run that failed its pass criterion or entered the safe state
is a result, in the table); 2 bad campaign file or usage; 3 some run could not run (in the
table with its reason); 130 interrupted (what finished is in the table; ``--resume`` runs the
rest).
"""

from __future__ import annotations

import contextlib
import json
import shutil
import signal
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

import click

from dualarm_hil.host.campaign.bench import BenchResult, BenchTask, unzip_into
from dualarm_hil.host.campaign.spec import (
    CampaignSpec,
    CampaignSpecError,
    Point,
    load_campaign,
    run_config,
)
from dualarm_hil.host.campaign.table import (
    BASE_COLUMNS,
    TAIL_COLUMNS,
    ResultTable,
    RowIdentity,
    TableError,
    make_row,
    status_of,
)

if TYPE_CHECKING:
    from dualarm_hil.host.config import RunConfig

EXIT_OK, EXIT_RUNS_FAILED, EXIT_INTERRUPTED = 0, 3, 130
TASK_TIMEOUT_MARGIN_S = 300.0


@contextlib.contextmanager
def sigterm_interrupts() -> Iterator[None]:
    """SIGTERM raises KeyboardInterrupt, so a campaign stops as on Ctrl-C."""
    def interrupt(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt(signal.Signals(signum).name)

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@dataclass
class Progress:
    """Completed / failed / total and the aggregate real-time factor, on a progress bar."""

    total: int
    started_s: float = field(default_factory=time.monotonic)
    done: int = 0
    failed: int = 0
    sim_time_s: float = 0.0
    run_wall_s: float = 0.0
    task_wall_s: float = 0.0
    finished_s: float | None = None

    def stop(self) -> None:
        """Freeze the wall time (the last result is in; the report is not the runs' time)."""
        self.finished_s = time.monotonic()

    def add(self, row: dict[str, Any], result: BenchResult) -> None:
        self.done += 1
        self.failed += row["status"] == "error"
        self.sim_time_s += float((result.summary or {}).get("sim_time_s") or 0.0)
        self.run_wall_s += float((result.summary or {}).get("wall_time_s") or 0.0)
        self.task_wall_s += result.task_wall_time_s

    @property
    def elapsed_s(self) -> float:
        return (self.finished_s or time.monotonic()) - self.started_s

    @property
    def aggregate_rtf(self) -> float:
        """Simulated seconds of the finished runs per wall second of the campaign."""
        return self.sim_time_s / self.elapsed_s if self.elapsed_s > 0 else 0.0

    def status(self) -> str:
        return (f"{self.done}/{self.total} done, {self.failed} failed, aggregate RTF "
                f"{self.aggregate_rtf:.2f}")


def campaign_columns(spec: CampaignSpec) -> list[str]:
    """The result table's columns: identity, axes, metrics, outcome."""
    return [*BASE_COLUMNS, *(a.name for a in spec.axes), *spec.metrics, *TAIL_COLUMNS]


def _configs(spec: CampaignSpec, points: Sequence[Point]) -> dict[str, RunConfig]:
    """Every point's configuration, checked before anything is written or started."""
    from dualarm_hil.host.config import ConfigError

    configs = {}
    for point in points:
        try:
            configs[point.key] = run_config(spec, point)
        except ConfigError as error:
            raise click.UsageError(f"campaign {spec.name}: point {point.index} "
                                   f"({point.values}): {error}") from error
    return configs


def _task(point: Point, config: RunConfig, out_dir: Path, gather: bool) -> BenchTask:
    return BenchTask(point.key, config.to_toml(), str(out_dir / "runs" / point.key), gather,
                     config.duration_s * 20 + TASK_TIMEOUT_MARGIN_S)


def _out_dir(out: Path | None, spec: CampaignSpec, resume: bool) -> Path:
    out_dir = (out or Path("runs") / f"campaign-{spec.name}").resolve()
    table = out_dir / "results.csv"
    if table.is_file() and not resume:
        raise click.UsageError(f"{table} exists: pass --resume to run the missing points, "
                               f"or another --out")
    if resume and not table.is_file():
        raise click.UsageError(f"--resume: no results.csv in {out_dir}")
    return out_dir


def _record(table: ResultTable, point: Point, result: BenchResult, spec: CampaignSpec,
            out_dir: Path) -> dict[str, Any] | None:
    """Append the result's row; None for an interrupted run (not a result) or a duplicate."""
    if result.interrupted:
        return None
    if result.archive is not None:
        local = out_dir / "runs" / point.key
        shutil.rmtree(local, ignore_errors=True)
        unzip_into(result.archive, local)
        result.run_dir = str(local)
    identity = RowIdentity(point.key, point.index, point.controller, point.repetition,
                           point.values)
    row = make_row(identity, result, spec.metrics)
    return row if table.append(row) else None


def report(spec: CampaignSpec, table: ResultTable, out_dir: Path) -> str:
    """Statistics table (returned), stats.csv, plots and results.parquet."""
    from dualarm_hil.host.campaign.report import (
        statistics,
        stats_table,
        write_plots,
        write_stats_csv,
    )

    rows = sorted(table.rows(), key=lambda r: int(r["index"]))
    if not rows:
        return "no results yet"
    table.write_parquet(out_dir / "results.parquet")
    axes = [a.name for a in spec.axes]
    stats = statistics(rows, axes, spec.metrics[0])
    write_stats_csv(stats, out_dir / "stats.csv")
    title = f"campaign {spec.name}: {len(rows)} runs" + (f" — {spec.description}"
                                                       if spec.description else "")
    write_plots(rows, axes, spec.metrics, out_dir, title)
    return stats_table(stats, spec.metrics[0])


def _echo(text: str) -> None:
    click.echo(text, err=True)


def execute(spec: CampaignSpec, out_dir: Path, scheduler: str | None, workers: int | None,
            gather: bool, resume: bool, source: Path) -> int:
    """Run the campaign's missing points on the cluster; return the exit code."""
    from dualarm_hil.host.campaign.engine import (
        dashboard_link,
        open_client,
        run_tasks,
        worker_threads,
    )

    points = spec.points()
    configs = _configs(spec, points)
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        table = ResultTable(out_dir / "results.csv", campaign_columns(spec))
    except TableError as error:
        raise click.UsageError(str(error)) from error
    todo = [p for p in points if p.key not in table]
    tasks = [_task(p, configs[p.key], out_dir, gather) for p in todo]
    if not resume:
        shutil.copyfile(source, out_dir / "campaign.toml")
    _echo(f"campaign {spec.name}: {len(points)} runs, {len(points) - len(todo)} already in "
          f"the table, {len(todo)} to run; out {out_dir}")
    by_key = {p.key: p for p in todo}
    progress, threads = Progress(len(todo)), 0
    try:
        with sigterm_interrupts(), open_client(scheduler, workers) as client:
            threads = worker_threads(client)
            link = dashboard_link(client)
            _echo(f"cluster: {scheduler or 'LocalCluster'}, {threads} worker threads"
                  + (f", dashboard {link}" if link else ""))
            progress = Progress(len(todo))
            _run(client, tasks, table, by_key, spec, out_dir, progress, run_tasks)
    except KeyboardInterrupt:
        click.echo(report(spec, table, out_dir))
        _echo(f"campaign: interrupted; {len(table.keys())} of {len(points)} runs in "
              f"{out_dir / 'results.csv'} (--resume runs the rest)")
        return EXIT_INTERRUPTED
    click.echo(report(spec, table, out_dir))
    _summary_lines(progress, threads, out_dir)
    errors = [r for r in table.rows() if r["status"] == "error"]
    for row in errors[:10]:
        _echo(f"campaign: run {row['key']} could not run: {row['reason']}")
    return EXIT_RUNS_FAILED if errors else EXIT_OK


def _run(client: Any, tasks: list[BenchTask], table: ResultTable, by_key: dict[str, Point],
         spec: CampaignSpec, out_dir: Path, progress: Progress, run_tasks: Any) -> None:
    tty = sys.stderr.isatty()
    bar: Any
    with click.progressbar(length=len(tasks), label="campaign", file=sys.stderr, width=30,
                           item_show_func=lambda _: progress.status()) as bar:
        def on_result(result: BenchResult) -> None:
            row = _record(table, by_key[result.key], result, spec, out_dir)
            if row is None:
                return
            progress.add(row, result)
            bar.update(1)
            if not tty:
                _echo(f"campaign: [{progress.status()}] {result.key} {status_of(result)}"
                      f" exit {result.exit_code} ({result.task_wall_time_s:.1f} s on "
                      f"{result.worker or '?'})")

        run_tasks(client, tasks, on_result)
    progress.stop()


def _summary_lines(progress: Progress, threads: int, out_dir: Path) -> None:
    """Wall time, the runs' own time and the overhead per run, split in two: the process start
    (a task's wall time minus its run's own) and the engine (worker-seconds held minus the
    tasks' wall times: Dask's scheduling, result transfer, the synced table appends)."""
    runs = max(1, progress.done)
    start_s = (progress.task_wall_s - progress.run_wall_s) / runs
    engine_s = (progress.elapsed_s * threads - progress.task_wall_s) / runs
    _echo(f"wall {progress.elapsed_s:.1f} s for {progress.done} runs on {threads} workers; "
          f"runs' own wall {progress.run_wall_s:.1f} s, tasks' {progress.task_wall_s:.1f} s; "
          f"overhead per run: process start {start_s:.2f} s + engine {engine_s:.2f} s; "
          f"aggregate RTF {progress.aggregate_rtf:.2f}")
    (out_dir / "timing.json").write_text(json.dumps({
        "campaign_wall_s": progress.elapsed_s, "runs": progress.done, "workers": threads,
        "sum_run_wall_s": progress.run_wall_s, "sum_task_wall_s": progress.task_wall_s,
        "sum_sim_s": progress.sim_time_s, "aggregate_rtf": progress.aggregate_rtf,
        "process_start_per_run_s": start_s, "engine_per_run_s": engine_s}, indent=2) + "\n")
    _echo(f"table: {out_dir / 'results.csv'} (and results.parquet), stats: {out_dir / 'stats.csv'}")


@click.command("campaign")
@click.argument("spec_file", metavar="SPEC.toml")
@click.option("--scheduler", metavar="tcp://HOST:PORT",
              help="Run on this Dask cluster (default: a LocalCluster in this process).")
@click.option("--workers", type=click.IntRange(min=1),
              help="LocalCluster workers (default: one per core; ignored with --scheduler).")
@click.option("--out", type=click.Path(path_type=Path),
              help="Campaign directory (default: runs/campaign-NAME).")
@click.option("--resume", is_flag=True, help="Run only the points not yet in results.csv.")
@click.option("--gather-runs/--no-gather-runs", default=None,
              help="Copy each run directory back from its worker (default: the file's "
                   "gather_runs; without it run directories stay where the worker ran).")
def campaign(spec_file: str, scheduler: str | None, workers: int | None, out: Path | None,
             resume: bool, gather_runs: bool | None) -> int:
    """Run a campaign (grid and sampled axes x controllers x repetitions) on Dask."""
    try:
        spec = load_campaign(spec_file)
    except CampaignSpecError as error:
        text = str(error).removeprefix("campaign: ")
        raise click.UsageError(f"campaign {spec_file}: {text}") from error
    from dualarm_hil.host.campaign.spec import resolve_campaign_path

    if scheduler is not None and workers is not None:
        _echo("campaign: --workers is for the LocalCluster; the cluster at --scheduler has its own")
    out_dir = _out_dir(out, spec, resume)
    gather = spec.gather_runs if gather_runs is None else gather_runs
    return execute(spec, out_dir, scheduler, workers, gather, resume,
                   resolve_campaign_path(spec_file))
