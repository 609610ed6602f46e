"""Robustness sweep: a 1-D or 2-D grid of fault values, one real ``dualarm-hil run`` per point.

A ``--fault`` holding one range ``A..B:N`` is an axis: N evenly spaced values from A
to B, in the units of the fault grammar (``latency=0..2ms:9`` is 0, 0.25 ms, …, 2 ms;
A takes B's unit when it has none). One or two axes make the grid; a ``--fault``
without a range is a fixed fault added at every point. A latency of 0, or a jitter
whose parameters are all 0, means "no fault" at that point: the fault is omitted.

Every point is a ``dualarm-hil run`` subprocess (its own host–target pair) on its
own channel ``uvcan:sweep-<id>-<point>`` with its own run directory
``<out>/points/pNNN``; at most ``jobs`` run at once. The sweep writes

* ``sweep.csv``: one row per point: the axis values (in their units), the RMS position
  error (mean and max over the joints, rad), late and missing commands, safe state
  entered (0/1) and its entries, exit code, channel and run directory;
* ``heatmap.png``: 2-D: mean RMS position error (mrad) and safe-state entries per cell;
  1-D: the same as lines;
* ``sweep.json``: the grid definition and the forwarded run options.

Exit codes: 0 every point ran (a point's exit code 0 or 1 is its outcome, in the CSV);
2 bad usage; 3 some point could not run (target failed to start, no summary); 130
interrupted (the children are stopped, the finished points are written).
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

import click
import numpy as np

from dualarm_hil.host.sweep.grid import (
    MAX_AXES,
    MAX_VALUES_PER_AXIS,
    RANGE_GRAMMAR,
    Axis,
    Grid,
    Point,
    SweepError,
    SweepSpecError,
    expand_grid,
    is_null_fault,
    parse_axis,
)

if TYPE_CHECKING:
    from dualarm_hil.host.config import RunConfig

EXIT_OK, EXIT_POINT_FAILED, EXIT_INTERRUPTED = 0, 3, 130
POINT_OUTCOME_CODES = (0, 1)  # completed, or completed with the safe state entered
STOP_GRACE_S = 10.0

__all__ = ["MAX_AXES", "MAX_VALUES_PER_AXIS", "RANGE_GRAMMAR", "Axis", "Grid", "Point",
           "SweepError", "SweepSpecError", "expand_grid", "is_null_fault", "parse_axis"]

# --------------------------------------------------------------------------- running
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
    events = summary.get("safe_state_events")
    if isinstance(events, list):
        return sum(1 for event in events if event.get("event") == "enter")
    return int(summary.get("safe_state") is not None)


def run_options(scenario: str, options: dict[str, Any]) -> list[str]:
    """``run`` options forwarded to every point (None values are left out)."""
    args = ["--scenario", scenario]
    for name, value in options.items():
        if value is not None:
            args += [f"--{name}", str(value)]
    return args


def make_tasks(grid: Grid, forwarded: Sequence[str], out_dir: Path, sweep_id: str) -> list[Task]:
    """One task per point: ``dualarm-hil run`` on ``uvcan:sweep-<id>-<point>`` into points/pNNN."""
    tasks = []
    for point in grid.points:
        channel = f"sweep-{sweep_id}-{point.index:03d}"
        run_dir = out_dir / "points" / f"p{point.index:03d}"
        args = [sys.executable, "-m", "dualarm_hil", "run", *forwarded, "--bus", f"uvcan:{channel}",
                "--out", str(run_dir), "--no-plot"]
        for spec in point.faults:
            args += ["--fault", spec]
        tasks.append(Task(point, tuple(args), channel, run_dir))
    return tasks


@dataclass
class _Running:
    task: Task
    process: subprocess.Popen[bytes]
    started_s: float


def _descendants(pid: int) -> set[int]:
    """Every live descendant of ``pid`` (from /proc; empty where it is unavailable)."""
    found: set[int] = set()
    stack = [pid]
    while stack:
        for task_dir in Path(f"/proc/{stack.pop()}/task").glob("*"):
            with contextlib.suppress(OSError, ValueError):
                children = {int(c) for c in (task_dir / "children").read_text().split()}
                stack.extend(children - found)
                found |= children
    return found


def _signal(pid: int, sig: signal.Signals, group: bool) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        if group:
            os.killpg(pid, sig)
        else:
            os.kill(pid, sig)


def stop_processes(processes: Sequence[subprocess.Popen[bytes]],
                   grace_s: float = STOP_GRACE_S) -> None:
    """SIGTERM each process group (``run`` then stops its target), wait, then SIGKILL what is left.

    The targets live in their own sessions, so their pids are collected from /proc first
    and killed too if still alive after the grace time.
    """
    tree = {p.pid: _descendants(p.pid) for p in processes}
    for process in processes:
        _signal(process.pid, signal.SIGTERM, group=True)
    deadline = time.monotonic() + grace_s
    for process in processes:
        try:
            process.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            tree[process.pid] |= _descendants(process.pid)
            _signal(process.pid, signal.SIGKILL, group=True)
            process.wait()
    for pids in tree.values():
        for pid in pids:
            _signal(pid, signal.SIGKILL, group=False)


def _launch(task: Task) -> subprocess.Popen[bytes]:
    from dualarm_hil.host.target_proc import _die_with_parent

    task.run_dir.mkdir(parents=True, exist_ok=True)
    with (task.run_dir / "run.log").open("ab") as log:
        return subprocess.Popen(
            task.args, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
            start_new_session=True,  # Ctrl-C reaches the sweep only; it stops the children
            preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None,
        )


def _read_summary(run_dir: Path) -> dict[str, Any] | None:
    try:
        summary = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    return summary if isinstance(summary, dict) else None


@dataclass
class SweepRunner:
    """Runs tasks as child processes, at most ``jobs`` at once; ``results`` fills as they end."""

    jobs: int
    on_done: Callable[[PointResult, int, int], None] = lambda result, done, total: None
    launch: Callable[[Task], subprocess.Popen[bytes]] = _launch
    poll_s: float = 0.05
    results: list[PointResult] = field(default_factory=list)

    def run(self, tasks: Sequence[Task]) -> list[PointResult]:
        """Run every task; on an exception (Ctrl-C, SIGTERM) stop the running children first."""
        pending = list(reversed(tasks))
        running: list[_Running] = []
        try:
            while pending or running:
                while pending and len(running) < self.jobs:
                    task = pending.pop()
                    running.append(_Running(task, self.launch(task), time.monotonic()))
                running = [r for r in running if not self._finished(r, len(tasks))]
                time.sleep(self.poll_s)
        finally:
            stop_processes([r.process for r in running if r.process.poll() is None])
        return self.results

    def _finished(self, entry: _Running, total: int) -> bool:
        code = entry.process.poll()
        if code is None:
            return False
        result = PointResult(entry.task, code, time.monotonic() - entry.started_s,
                             _read_summary(entry.task.run_dir))
        self.results.append(result)
        self.on_done(result, len(self.results), total)
        return True


@contextlib.contextmanager
def _sigterm_interrupts() -> Iterator[None]:
    """SIGTERM raises KeyboardInterrupt, so the children are stopped as on Ctrl-C."""
    def interrupt(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt(signal.Signals(signum).name)

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


# --------------------------------------------------------------------------- outputs
def write_csv(grid: Grid, results: Sequence[PointResult], path: Path) -> Path:
    """sweep.csv: one row per finished point, in grid order."""
    rows = [r.row(grid) for r in sorted(results, key=lambda r: r.task.point.index)]
    fields = ["point", *grid.columns(), "faults", "rms_position_error_mean_rad",
              "rms_position_error_max_rad", "max_position_error_max_rad", "late_commands",
              "missing_commands", "safe_state", "safe_state_entries", "exit_code", "wall_time_s",
              "channel", "run_dir"]
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)
    return path


def grid_arrays(grid: Grid, results: Sequence[PointResult]) -> dict[str, np.ndarray]:
    """Per-point metrics on the grid's shape, axis 2 first (rows) when 2-D.

    NaN where a point is missing or could not run (exit code other than 0 or 1: its
    errors are not a measurement of the fault).
    """
    shape = tuple(reversed(grid.shape))
    arrays = {name: np.full(shape, math.nan) for name in
              ("rms_mean_rad", "rms_max_rad", "safe_entries", "late", "exit_code")}
    for result in results:
        row = result.row(grid)
        cell = tuple(reversed(result.task.point.coords))
        arrays["exit_code"][cell] = row["exit_code"]
        if result.exit_code not in POINT_OUTCOME_CODES or result.summary is None:
            continue
        arrays["rms_mean_rad"][cell] = row["rms_position_error_mean_rad"]
        arrays["rms_max_rad"][cell] = row["rms_position_error_max_rad"]
        arrays["safe_entries"][cell] = row["safe_state_entries"]
        arrays["late"][cell] = row["late_commands"] if row["late_commands"] != "" else math.nan
    return arrays


def use_log_scale(values: np.ndarray) -> bool:
    """Log colour/axis scale when the finite positive values span a decade or more."""
    positive = values[np.isfinite(values) & (values > 0)]
    return positive.size > 1 and float(positive.max() / positive.min()) >= 10.0


def plot_sweep(grid: Grid, results: Sequence[PointResult], path: Path, title: str) -> Path:
    """heatmap.png: 2-D heat maps of mean RMS position error and safe-state entries, 1-D lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    arrays = grid_arrays(grid, results)
    fig = _heatmaps(plt, grid, arrays) if len(grid.axes) == 2 else _lines(plt, grid, arrays)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _heatmaps(plt: Any, grid: Grid, arrays: dict[str, np.ndarray]) -> Any:
    from matplotlib.colors import LogNorm, Normalize

    x_axis, y_axis = grid.axes
    error_mrad = arrays["rms_mean_rad"] * 1e3
    fig, (ax_err, ax_safe) = plt.subplots(1, 2, figsize=(12, 5))
    finite = error_mrad[np.isfinite(error_mrad)]
    norm = (LogNorm(vmin=finite[finite > 0].min(), vmax=finite.max()) if use_log_scale(error_mrad)
            else Normalize(vmin=finite.min() if finite.size else 0, vmax=finite.max()
                           if finite.size else 1))
    panels = (
        (ax_err, error_mrad, "viridis", norm, "mean RMS position error (mrad)", "{:.3g}"),
        (ax_safe, arrays["safe_entries"], "Reds",
         Normalize(vmin=0, vmax=max(1.0, float(np.nanmax(arrays["safe_entries"], initial=0)))),
         "safe-state entries", "{:.0f}"),
    )
    for ax, values, cmap_name, cell_norm, label, fmt in panels:
        cmap = plt.get_cmap(cmap_name).with_extremes(bad="lightgrey")
        image = ax.imshow(np.ma.masked_invalid(values), origin="lower", aspect="auto",
                          cmap=cmap, norm=cell_norm)
        fig.colorbar(image, ax=ax, label=label)
        _annotate(ax, values, arrays["exit_code"], fmt, cmap, cell_norm)
        ax.set_xticks(range(len(x_axis.values)), [f"{v:.3g}" for v in x_axis.values])
        ax.set_yticks(range(len(y_axis.values)), [f"{v:.3g}" for v in y_axis.values])
        ax.set_xlabel(x_axis.label)
        ax.set_ylabel(y_axis.label)
        ax.set_title(label, fontsize=10)
    return fig


def _annotate(ax: Any, values: np.ndarray, exit_codes: np.ndarray, fmt: str, cmap: Any,
              norm: Any) -> None:
    for (row, col), value in np.ndenumerate(values):
        if not np.isfinite(value):
            code = exit_codes[row, col]
            text = "n/a" if not np.isfinite(code) else f"exit {code:.0f}"
            ax.text(col, row, text, ha="center", va="center", fontsize=8)
            continue
        red, green, blue, _ = cmap(norm(value))
        dark = 0.299 * red + 0.587 * green + 0.114 * blue < 0.5
        ax.text(col, row, fmt.format(value), ha="center", va="center", fontsize=8,
                color="white" if dark else "black")


def _lines(plt: Any, grid: Grid, arrays: dict[str, np.ndarray]) -> Any:
    (axis,) = grid.axes
    fig, (ax_err, ax_safe) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    ax_err.plot(axis.values, arrays["rms_mean_rad"] * 1e3, "o-", label="mean over joints")
    ax_err.plot(axis.values, arrays["rms_max_rad"] * 1e3, "s--", label="max over joints")
    if use_log_scale(arrays["rms_max_rad"]):
        ax_err.set_yscale("log")
    ax_err.set_ylabel("RMS position error (mrad)")
    ax_err.legend(fontsize=8)
    ax_safe.plot(axis.values, arrays["safe_entries"], "o-", color="tab:red")
    ax_safe.set_ylabel("safe-state entries")
    ax_safe.set_xlabel(axis.label)
    for ax in (ax_err, ax_safe):
        ax.grid(True, alpha=0.3)
    return fig


def summary_table(grid: Grid, results: Sequence[PointResult]) -> str:
    """One line per point: axis values, RMS errors (mrad), counters, exit code."""
    heads = [axis.label for axis in grid.axes]
    widths = [max(12, len(h)) for h in heads]
    lines = ["  ".join(f"{h:>{w}}" for h, w in zip(heads, widths, strict=True))
             + f"  {'mean RMS (mrad)':>15}  {'max RMS (mrad)':>14}  {'late':>6}  {'missing':>7}"
             f"  {'safe':>4}  {'exit':>4}"]
    for result in sorted(results, key=lambda r: r.task.point.index):
        row = result.row(grid)
        cells = "  ".join(f"{v:>{w}.4g}" for v, w in zip(result.task.point.values, widths,
                                                         strict=True))
        lines.append(f"{cells}  {row['rms_position_error_mean_rad'] * 1e3:>15.3f}  "
                     f"{row['rms_position_error_max_rad'] * 1e3:>14.3f}  "
                     f"{row['late_commands']!s:>6}  {row['missing_commands']!s:>7}  "
                     f"{row['safe_state_entries']:>4}  {row['exit_code']:>4}")
    return "\n".join(lines)


# --------------------------------------------------------------------------- the command
def _progress_line(result: PointResult, done: int, total: int, started_s: float) -> str:
    point = result.task.point
    values = " ".join(f"{v:.4g}" for v in point.values)
    rms = _floats((result.summary or {}).get("rms_position_error_rad"))
    rms_text = f"{np.mean(rms) * 1e3:.3f} mrad" if rms.size else "n/a"
    elapsed_s = time.monotonic() - started_s
    eta_s = elapsed_s / done * (total - done)
    late = (result.summary or {}).get("late_commands", "?")
    return (f"sweep: [{done}/{total}] p{point.index:03d} ({values}): mean RMS {rms_text}, late "
            f"{late}, exit {result.exit_code}, {result.wall_time_s:.1f} s | elapsed "
            f"{elapsed_s:.0f} s, eta {eta_s:.0f} s")


def _default_jobs() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _validate_points(grid: Grid, scenario: str, overrides: dict[str, Any]) -> RunConfig:
    """Every point's configuration is checked before anything starts; the first is returned."""
    from dualarm_hil.host.config import ConfigError
    from dualarm_hil.host.run_commands import build_config

    try:
        configs = [build_config(scenario, {**overrides, "extra_faults": list(point.faults)})
                   for point in grid.points]
    except ConfigError as error:
        raise click.UsageError(str(error)) from error
    return configs[0]


def _write_outputs(grid: Grid, results: Sequence[PointResult], out_dir: Path,
                   title: str) -> None:
    write_csv(grid, results, out_dir / "sweep.csv")
    if results:
        plot_sweep(grid, results, out_dir / "heatmap.png", title)


def _sweep_dir(out: Path | None, sweep_id: str) -> Path:
    if out is None:
        stamp = datetime.now(timezone.utc).strftime("%Y%m%d-%H%M%S")
        out = Path("runs") / f"sweep-{stamp}-{sweep_id}"
    out.mkdir(parents=True, exist_ok=True)
    return out.resolve()


@click.command("sweep")
@click.option("--fault", "fault_specs", multiple=True, required=True, metavar="SPEC",
              help="A fault; with one range A..B:N (e.g. latency=0..2ms:9) it is a grid axis "
                   "(1 or 2 axes), without one it is applied at every point.")
@click.option("--scenario", default="paper-joint-4kg", show_default=True,
              help="Scenario name (scenarios/NAME.toml) or a TOML file.")
@click.option("--controller", type=click.Choice(("adaptive", "pid")), help="Control law.")
@click.option("--duration", "duration_s", type=float, help="Simulated time of each run, s.")
@click.option("--drive", type=click.Choice(("ideal", "pwm")), help="Drive model.")
@click.option("--seed", type=int, help="Seed of every run (the same at every point).")
@click.option("--payload", "payload_kg", type=float, help="Payload at each end effector, kg.")
@click.option("--jobs", type=click.IntRange(min=1), help="Runs at once (default: the cores).")
@click.option("--out", type=click.Path(path_type=Path),
              help="Sweep directory (default: a new folder runs/sweep-...).")
def sweep(fault_specs: tuple[str, ...], scenario: str, jobs: int | None, out: Path | None,
          **overrides: Any) -> int:
    """Run a 1-D or 2-D grid of fault values in parallel; write sweep.csv and heatmap.png."""
    try:
        grid = expand_grid(fault_specs)
    except SweepSpecError as error:
        raise click.UsageError(str(error)) from error
    if Path(scenario).suffix == ".toml" or Path(scenario).exists():
        scenario = str(Path(scenario).resolve())
    config = _validate_points(grid, scenario, overrides)
    sweep_id = uuid.uuid4().hex[:8]
    out_dir = _sweep_dir(out, sweep_id)
    names = {"controller": "controller", "duration_s": "duration", "drive": "drive",
             "seed": "seed", "payload_kg": "payload"}
    forwarded = run_options(scenario, {names[k]: v for k, v in overrides.items()})
    tasks = make_tasks(grid, forwarded, out_dir, sweep_id)
    jobs = jobs or _default_jobs()
    _write_definition(grid, out_dir, forwarded, jobs)
    shape = " x ".join(str(n) for n in grid.shape)
    click.echo(f"sweep {sweep_id}: {len(tasks)} points ({shape}), {jobs} jobs, out {out_dir}",
               err=True)
    started_s = time.monotonic()
    runner = SweepRunner(jobs, on_done=lambda r, d, t: click.echo(
        _progress_line(r, d, t, started_s), err=True))
    title = (f"{config.scenario}, {config.controller}, {len(tasks)} runs of "
             f"{config.duration_s:g} s, seed {config.seed}"
             + (f", fixed: {', '.join(grid.fixed)}" if grid.fixed else ""))
    try:
        with _sigterm_interrupts():
            runner.run(tasks)
    except KeyboardInterrupt:
        _write_outputs(grid, runner.results, out_dir, title)
        click.echo(f"sweep: interrupted; {len(runner.results)} of {len(tasks)} points written "
                   f"to {out_dir / 'sweep.csv'}", err=True)
        return EXIT_INTERRUPTED
    _write_outputs(grid, runner.results, out_dir, title)
    click.echo(summary_table(grid, runner.results))
    click.echo(f"sweep.csv: {out_dir / 'sweep.csv'}\nheatmap:   {out_dir / 'heatmap.png'}")
    click.echo(f"wall time: {time.monotonic() - started_s:.1f} s for {len(tasks)} runs", err=True)
    failed = [r for r in runner.results if r.exit_code not in POINT_OUTCOME_CODES or not r.summary]
    for result in failed:
        click.echo(f"sweep: point p{result.task.point.index:03d} failed (exit {result.exit_code}); "
                   f"see {result.task.run_dir / 'run.log'}", err=True)
    return EXIT_POINT_FAILED if failed else EXIT_OK


def _write_definition(grid: Grid, out_dir: Path, forwarded: Sequence[str], jobs: int) -> None:
    definition = {
        "axes": [{"spec": a.spec, "label": a.label, "unit": a.unit, "values": list(a.values),
                  "column": c} for a, c in zip(grid.axes, grid.columns(), strict=True)],
        "fixed_faults": list(grid.fixed),
        "run_options": list(forwarded),
        "jobs": jobs,
        "points": len(grid.points),
    }
    (out_dir / "sweep.json").write_text(json.dumps(definition, indent=2) + "\n")
