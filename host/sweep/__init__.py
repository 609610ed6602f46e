"""Robustness sweep: a 1-D or 2-D grid of fault values, one real ``dualarm-hil run`` per point.

A ``--fault`` holding one range ``A..B:N`` is an axis: N evenly spaced values from A
to B, in the units of the fault grammar (``latency=0..2ms:9`` is 0, 0.25 ms, …, 2 ms;
A takes B's unit when it has none). One or two axes make the grid; a ``--fault``
without a range is a fixed fault added at every point. A latency of 0, or a jitter
whose parameters are all 0, means "no fault" at that point: the fault is omitted.

Every point is a ``dualarm-hil run`` subprocess (its own host–target pair) on its
own channel ``uvcan:sweep-<id>-<point>`` with its own run directory
``<out>/points/pNNN``, run as a task of the campaign engine (a Dask LocalCluster of
``jobs`` single-thread workers, see ``host.campaign``): a sweep is a grid campaign. The
modules: ``grid`` (the range grammar), ``runner`` (the points as engine tasks) and
``report`` (the files below). The sweep writes

* ``sweep.csv``: one row per point: the axis values (in their units), the RMS position
  error (mean and max over the joints, rad), late and missing commands, safe state
  entered (0/1) and its entries, exit code, channel and run directory;
* ``heatmap.png``: 2-D: mean RMS position error (mrad) and safe-state entries per cell;
  1-D: the same as lines, also written as ``sweep.png`` (integer ticks for a count axis);
* ``sweep.json``: the grid definition and the forwarded run options.

Exit codes: 0 every point ran (a point's exit code 0 or 1 is its outcome, in the CSV);
2 bad usage; 3 some point could not run (target failed to start, no summary); 130
interrupted (the children are stopped, the finished points are written).
"""

from __future__ import annotations

import json
import os
import time
import uuid
from collections.abc import Sequence
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click
import numpy as np

from dualarm_hil.host.campaign.command import sigterm_interrupts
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
from dualarm_hil.host.sweep.report import (
    grid_arrays,
    plot_sweep,
    summary_table,
    use_log_scale,
    write_csv,
)
from dualarm_hil.host.sweep.runner import (
    POINT_OUTCOME_CODES,
    PointResult,
    SweepRunner,
    Task,
    _floats,
    make_tasks,
    run_options,
    safe_state_entries,
)
from dualarm_hil.protocol.frames import CONTROLLER_NAMES, DRIVE_MODE_NAMES

if TYPE_CHECKING:
    from dualarm_hil.host.config import RunConfig

EXIT_OK, EXIT_POINT_FAILED, EXIT_INTERRUPTED = 0, 3, 130

__all__ = ["MAX_AXES", "MAX_VALUES_PER_AXIS", "POINT_OUTCOME_CODES", "RANGE_GRAMMAR", "Axis",
           "Grid", "Point", "PointResult", "SweepError", "SweepRunner", "SweepSpecError", "Task",
           "expand_grid", "grid_arrays", "is_null_fault", "make_tasks", "parse_axis",
           "plot_sweep", "run_options", "safe_state_entries", "summary_table", "sweep",
           "use_log_scale", "write_csv"]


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
        if len(grid.axes) == 1:
            plot_sweep(grid, results, out_dir / "sweep.png", title)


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
@click.option("--controller", type=click.Choice(CONTROLLER_NAMES), help="Control law.")
@click.option("--duration", "duration_s", type=float, help="Simulated time of each run, s.")
@click.option("--drive", type=click.Choice(DRIVE_MODE_NAMES), help="Drive: current or pwm.")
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
    forwarded = run_options(scenario, overrides)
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
        with sigterm_interrupts():
            runner.run(tasks)
    except KeyboardInterrupt:
        _write_outputs(grid, runner.results, out_dir, title)
        click.echo(f"sweep: interrupted; {len(runner.results)} of {len(tasks)} points written "
                   f"to {out_dir / 'sweep.csv'}", err=True)
        return EXIT_INTERRUPTED
    _write_outputs(grid, runner.results, out_dir, title)
    click.echo(summary_table(grid, runner.results))
    click.echo(f"sweep.csv: {out_dir / 'sweep.csv'}\nheatmap:   {out_dir / 'heatmap.png'}"
               + (f"\nsweep:     {out_dir / 'sweep.png'}" if len(grid.axes) == 1 else ""))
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
