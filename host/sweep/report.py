"""The sweep's outputs: sweep.csv, the map (heatmap.png; sweep.png too for one axis) and the
printed table."""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dualarm_hil.host.sweep.grid import Grid
from dualarm_hil.host.sweep.runner import POINT_OUTCOME_CODES, PointResult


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
    _integer_ticks(ax_safe.yaxis)  # entries are a count
    if is_count_axis(axis.values):
        _integer_ticks(ax_safe.xaxis)
    for ax in (ax_err, ax_safe):
        ax.grid(True, alpha=0.3)
    return fig


def is_count_axis(values: Sequence[float]) -> bool:
    """Every value a whole number (e.g. bit flips, counts of noise): ticks at integers only."""
    return all(float(v).is_integer() for v in values)


def _integer_ticks(axis: Any) -> None:
    from matplotlib.ticker import MaxNLocator

    axis.set_major_locator(MaxNLocator(integer=True))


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


