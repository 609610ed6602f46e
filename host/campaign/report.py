"""Campaign results: per-controller statistics by axis (a table) and plots.

For each controller and each axis the runs are grouped into bins (each value of an axis
with few distinct values, else equal-width bins) and the first metric is summarised: mean,
95th percentile and worst (max) over the runs that ran, with the failure rate (runs that did
not complete: safe state, pass criterion, could not run) and the safe-state rate.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dualarm_hil.host.campaign.metrics import METRICS
from dualarm_hil.host.campaign.table import as_float

MAX_DISTINCT_BINS = 8
CONTINUOUS_BINS = 4
_DISPLAY = {"rad": (1e3, "mrad"), "rad/s": (1e3, "mrad/s")}


@dataclass(frozen=True)
class Stat:
    """The metric's statistics over one group of runs."""

    controller: str
    axis: str
    bin: str
    runs: int
    mean: float
    p95: float
    worst: float
    failure_rate: float
    safe_rate: float


def display_scale(metric: str) -> tuple[float, str]:
    """Factor and unit the metric is shown in (rad as mrad)."""
    unit = METRICS[metric][0]
    return _DISPLAY.get(unit, (1.0, unit))


def _controllers(rows: Sequence[dict[str, Any]]) -> list[str]:
    return sorted({str(r["controller"]) for r in rows})


def _bins(values: list[Any]) -> list[tuple[str, list[int]]]:
    """(label, row indices) of each bin of an axis's values."""
    numbers = [as_float(v) for v in values]
    if any(math.isnan(n) for n in numbers):  # text values: one bin per value
        distinct = sorted({str(v) for v in values})
        return [(d, [i for i, v in enumerate(values) if str(v) == d]) for d in distinct]
    distinct_numbers = sorted(set(numbers))
    if len(distinct_numbers) <= MAX_DISTINCT_BINS:
        return [(f"{d:.4g}", [i for i, n in enumerate(numbers) if n == d])
                for d in distinct_numbers]
    edges = np.linspace(min(numbers), max(numbers), CONTINUOUS_BINS + 1)
    bins = []
    for b in range(CONTINUOUS_BINS):
        last = b == CONTINUOUS_BINS - 1
        members = [i for i, n in enumerate(numbers)
                   if edges[b] <= n and (n < edges[b + 1] or (last and n <= edges[b + 1]))]
        bins.append((f"[{edges[b]:.3g}, {edges[b + 1]:.3g}{']' if last else ')'}", members))
    return bins


def _stat(controller: str, axis: str, label: str, rows: Sequence[dict[str, Any]],
          metric: str) -> Stat:
    values = np.array([as_float(r[metric]) for r in rows if r["status"] != "error"])
    values = values[np.isfinite(values)]
    runs = len(rows)
    failed = sum(1 for r in rows if r["status"] != "completed")
    safe = sum(1 for r in rows if as_float(r["safe_state"]) > 0)
    if values.size:
        mean, p95, worst = (float(np.mean(values)), float(np.percentile(values, 95)),
                            float(np.max(values)))
    else:
        mean = p95 = worst = math.nan
    return Stat(controller, axis, label, runs, mean, p95, worst,
                failed / runs if runs else math.nan, safe / runs if runs else math.nan)


def statistics(rows: Sequence[dict[str, Any]], axes: Sequence[str], metric: str) -> list[Stat]:
    """Per controller: all runs, then each bin of each axis."""
    stats = []
    for controller in _controllers(rows):
        mine = [r for r in rows if str(r["controller"]) == controller]
        stats.append(_stat(controller, "all", "", mine, metric))
        for axis in axes:
            for label, members in _bins([r[axis] for r in mine]):
                stats.append(_stat(controller, axis, label, [mine[i] for i in members], metric))
    return stats


def stats_table(stats: Sequence[Stat], metric: str) -> str:
    """The statistics as a fixed-width text table (metric in its display unit)."""
    scale, unit = display_scale(metric)
    name = f"{metric} ({unit})" if unit else metric
    heads = ("controller", "axis", "bin", "runs", "mean", "p95", "worst", "fail %", "safe %")
    cells = [[s.controller, s.axis, s.bin, str(s.runs), _num(s.mean * scale),
              _num(s.p95 * scale), _num(s.worst * scale), _num(s.failure_rate * 100, ".1f"),
              _num(s.safe_rate * 100, ".1f")] for s in stats]
    widths = [max(len(h), *(len(c[i]) for c in cells)) if cells else len(h)
              for i, h in enumerate(heads)]
    lines = [f"metric: {name}",
             "  ".join(h.rjust(w) if i > 2 else h.ljust(w)
                       for i, (h, w) in enumerate(zip(heads, widths, strict=True)))]
    for row in cells:
        lines.append("  ".join(c.rjust(w) if i > 2 else c.ljust(w)
                               for i, (c, w) in enumerate(zip(row, widths, strict=True))))
    return "\n".join(lines)


def _num(value: float, fmt: str = ".4g") -> str:
    return "n/a" if not math.isfinite(value) else format(value, fmt)


def write_stats_csv(stats: Sequence[Stat], path: Path) -> Path:
    """stats.csv: the statistics table as CSV (metric in its own unit)."""
    import csv

    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["controller", "axis", "bin", "runs", "mean", "p95", "worst",
                         "failure_rate", "safe_state_rate"])
        for s in stats:
            writer.writerow([s.controller, s.axis, s.bin, s.runs, s.mean, s.p95, s.worst,
                             s.failure_rate, s.safe_rate])
    return path


# --------------------------------------------------------------------------- plots
def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def numeric_axes(rows: Sequence[dict[str, Any]], axes: Sequence[str]) -> list[str]:
    """The axes whose values are all numbers and not all equal."""
    found = []
    for axis in axes:
        numbers = [as_float(r[axis]) for r in rows]
        if numbers and not any(math.isnan(n) for n in numbers) and len(set(numbers)) > 1:
            found.append(axis)
    return found


def _metric_array(rows: Sequence[dict[str, Any]], metric: str) -> np.ndarray:
    scale, _ = display_scale(metric)
    return np.array([as_float(r[metric]) * scale if r["status"] != "error" else math.nan
                     for r in rows])


def _label(metric: str) -> str:
    _, unit = display_scale(metric)
    return f"{metric} ({unit})" if unit else metric


def plot_scatter(rows: Sequence[dict[str, Any]], axes: Sequence[str], metric: str, path: Path,
                 title: str) -> Path | None:
    """scatter.png: the metric against each numeric axis, one colour per controller;
    runs that did not complete are drawn as crosses."""
    numeric = numeric_axes(rows, axes)
    if not numeric:
        return None
    plt = _pyplot()
    fig, panels = plt.subplots(1, len(numeric), figsize=(5 * len(numeric), 4.2), squeeze=False,
                               sharey=True)
    values = _metric_array(rows, metric)
    for ax, axis in zip(panels[0], numeric, strict=True):
        for number, controller in enumerate(_controllers(rows)):
            color = f"C{number}"
            for failed, marker in ((False, "o"), (True, "x")):
                picked = [i for i, r in enumerate(rows) if str(r["controller"]) == controller
                          and (r["status"] != "completed") == failed]
                if picked:
                    ax.scatter([as_float(rows[i][axis]) for i in picked], values[picked],
                               s=18, marker=marker, color=color, alpha=0.75,
                               label=f"{controller}{' (not completed)' if failed else ''}")
        ax.set_xlabel(axis)
        ax.grid(True, alpha=0.3)
    finite = values[np.isfinite(values) & (values > 0)]
    if finite.size > 1 and finite.max() / finite.min() >= 10:
        panels[0][0].set_yscale("log")
    panels[0][0].set_ylabel(_label(metric))
    panels[0][-1].legend(fontsize=8)
    return _save(plt, fig, path, title)


def plot_violin(rows: Sequence[dict[str, Any]], metrics: Sequence[str], path: Path,
                title: str) -> Path | None:
    """violin.png: each metric's spread per controller."""
    controllers = _controllers(rows)
    plt = _pyplot()
    fig, panels = plt.subplots(1, len(metrics), figsize=(4 * len(metrics), 4), squeeze=False)
    drawn = False
    for ax, metric in zip(panels[0], metrics, strict=True):
        data = []
        for controller in controllers:
            values = _metric_array([r for r in rows if str(r["controller"]) == controller],
                                   metric)
            data.append(values[np.isfinite(values)])
        positions = [i for i, d in enumerate(data) if d.size]
        spread = any(np.ptp(data[i]) > 0 for i in positions)
        if positions and not spread:  # a violin of one value is a line: say the value
            drawn = True
            constants = sorted({float(data[i][0]) for i in positions})
            ax.text(0.5, 0.5, "every run: " + ", ".join(f"{c:.4g}" for c in constants),
                    ha="center", va="center", transform=ax.transAxes)
            ax.set_xlim(-0.5, len(controllers) - 0.5)
            ax.set_yticks([])
        elif positions:
            drawn = True
            ax.violinplot([data[i] for i in positions], positions=positions, showmedians=True)
        ax.set_xticks(range(len(controllers)), controllers)
        ax.set_ylabel(_label(metric))
        ax.grid(True, axis="y", alpha=0.3)
    if not drawn:
        plt.close(fig)
        return None
    return _save(plt, fig, path, title)


def plot_heatmap(rows: Sequence[dict[str, Any]], axes: Sequence[str], metric: str, path: Path,
                 title: str, bins: int = 5) -> Path | None:
    """heatmap.png: the metric's mean in bins of the first two numeric axes, per controller."""
    numeric = numeric_axes(rows, axes)
    if len(numeric) < 2:
        return None
    x_axis, y_axis = numeric[:2]
    controllers = _controllers(rows)
    plt = _pyplot()
    fig, panels = plt.subplots(1, len(controllers), figsize=(5.5 * len(controllers), 4.5),
                               squeeze=False)
    x_all = np.array([as_float(r[x_axis]) for r in rows])
    y_all = np.array([as_float(r[y_axis]) for r in rows])
    x_edges = np.linspace(x_all.min(), x_all.max(), bins + 1)
    y_edges = np.linspace(y_all.min(), y_all.max(), bins + 1)
    grids = [_binned_mean([r for r in rows if str(r["controller"]) == c], x_axis, y_axis,
                          metric, x_edges, y_edges) for c in controllers]
    from matplotlib.colors import LogNorm, Normalize

    finite = np.concatenate([g[np.isfinite(g)] for g in grids])
    vmin, vmax = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    log = vmin > 0 and vmax / vmin >= 10  # one shared scale, logarithmic across decades
    norm = LogNorm(vmin=vmin, vmax=vmax) if log else Normalize(vmin=vmin, vmax=vmax)
    for ax, controller, grid in zip(panels[0], controllers, grids, strict=True):
        image = ax.pcolormesh(x_edges, y_edges, np.ma.masked_invalid(grid), norm=norm,
                              cmap="viridis")
        for (row, col), value in np.ndenumerate(grid):
            if np.isfinite(value):
                ax.text((x_edges[col] + x_edges[col + 1]) / 2,
                        (y_edges[row] + y_edges[row + 1]) / 2, f"{value:.3g}", ha="center",
                        va="center", fontsize=7,
                        color="white" if norm(value) < 0.5 else "black")
        ax.set_xlabel(x_axis)
        ax.set_ylabel(y_axis)
        ax.set_title(controller, fontsize=10)
        fig.colorbar(image, ax=ax, label=f"mean {_label(metric)}")
    return _save(plt, fig, path, title)


def _binned_mean(rows: Sequence[dict[str, Any]], x_axis: str, y_axis: str, metric: str,
                 x_edges: np.ndarray, y_edges: np.ndarray) -> np.ndarray:
    values = _metric_array(rows, metric)
    x = np.array([as_float(r[x_axis]) for r in rows])
    y = np.array([as_float(r[y_axis]) for r in rows])
    ok = np.isfinite(values)
    sums, _, _ = np.histogram2d(y[ok], x[ok], bins=[y_edges, x_edges], weights=values[ok])
    counts, _, _ = np.histogram2d(y[ok], x[ok], bins=[y_edges, x_edges])
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def _save(plt: Any, fig: Any, path: Path, title: str) -> Path:
    fig.suptitle(title, fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def write_plots(rows: Sequence[dict[str, Any]], axes: Sequence[str], metrics: Sequence[str],
                out_dir: Path, title: str) -> list[Path]:
    """Every plot that the rows support, in ``out_dir``."""
    if not rows:
        return []
    made = [plot_scatter(rows, axes, metrics[0], out_dir / "scatter.png", title),
            plot_violin(rows, metrics, out_dir / "violin.png", title),
            plot_heatmap(rows, axes, metrics[0], out_dir / "heatmap.png", title)]
    return [p for p in made if p is not None]
