"""Pure helpers of the benchmark: statistics, log parsing, the machine, tables, BENCHMARKS.md.

Nothing here times anything; every function takes numbers or text and returns numbers
or text, so the smoke test can check them on synthetic data.
"""

from __future__ import annotations

import itertools
import math
import os
import platform
import sys
from collections.abc import Iterable, Mapping, Sequence
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

#: Packages whose versions go into results.json.
PACKAGES = ("numpy", "pybullet", "python-can", "cantools", "anycrc", "click", "matplotlib")


class BenchError(RuntimeError):
    """A benchmark step could not produce its figure (the message says which and why)."""


# ----------------------------------------------------------------------------- statistics
def percentile(values: Sequence[float], q: float) -> float:
    """The q-th percentile (0..100) with linear interpolation between order statistics
    (numpy's default); NaN for an empty sequence."""
    if not 0.0 <= q <= 100.0:
        raise ValueError(f"q: {q!r}; allowed 0..100")
    ordered = sorted(v for v in values if not math.isnan(v))
    if not ordered:
        return math.nan
    position = (len(ordered) - 1) * q / 100.0
    low = math.floor(position)
    high = min(low + 1, len(ordered) - 1)
    if ordered[high] == ordered[low] or position == low:  # also inf == inf
        return ordered[low]
    return ordered[low] + (ordered[high] - ordered[low]) * (position - low)


def median(values: Sequence[float]) -> float:
    """The median (NaN for none)."""
    return percentile(values, 50.0)


def summarize(values: Sequence[float], scale: float = 1.0) -> dict[str, float | int]:
    """n, mean, p50, p99, p99.9 and max of ``values`` (NaNs dropped), each times ``scale``."""
    finite = [v for v in values if not math.isnan(v)]
    if not finite:
        return {"n": 0, "mean": math.nan, "p50": math.nan, "p99": math.nan,
                "p99_9": math.nan, "max": math.nan}
    return {
        "n": len(finite),
        "mean": sum(finite) / len(finite) * scale,
        "p50": percentile(finite, 50.0) * scale,
        "p99": percentile(finite, 99.0) * scale,
        "p99_9": percentile(finite, 99.9) * scale,
        "max": max(finite) * scale,
    }


def ratio(numerator: float, denominator: float) -> float:
    """numerator / denominator, NaN when the denominator is 0 or either is NaN."""
    if denominator == 0 or math.isnan(numerator) or math.isnan(denominator):
        return math.nan
    return numerator / denominator


def period_jitter_s(stamps_s: Sequence[float], period_s: float) -> list[float]:
    """|Δt − Ts| of consecutive time stamps: the deviation of each period from Ts."""
    return [abs(b - a - period_s) for a, b in itertools.pairwise(stamps_s)]


# ----------------------------------------------------------------------------- run outputs
def candump_stamps_s(lines: Iterable[str], can_id: int) -> list[float]:
    """Time stamps of the frames with ``can_id`` in candump -L lines
    ``(seconds.micros) channel ID#DATA`` (or ``ID##FDATA``); other lines are skipped."""
    wanted = f"{can_id:03X}"
    stamps = []
    for line in lines:
        parts = line.split()
        if len(parts) != 3 or not parts[0].startswith("("):
            continue
        ident = parts[2].split("#", 1)[0]
        if ident.upper() == wanted:
            stamps.append(float(parts[0].strip("()")))
    return stamps


def telemetry_columns(rows: Iterable[Mapping[str, str]],
                      names: Sequence[str]) -> dict[str, list[float]]:
    """The named columns of telemetry rows (csv.DictReader) as floats ("nan" → NaN)."""
    columns: dict[str, list[float]] = {name: [] for name in names}
    for row in rows:
        for name in names:
            columns[name].append(float(row[name]))
    return columns


def latency_figures(latency_s: Sequence[float], late: Sequence[float],
                    missing: Sequence[float]) -> dict[str, Any]:
    """Late and missing shares and the latency distribution in µs (arrived commands only)."""
    ticks = len(latency_s)
    return {
        "ticks": ticks,
        "late_share": ratio(sum(late), ticks),
        "missing_share": ratio(sum(missing), ticks),
        "latency_us": summarize(latency_s, 1e6),
    }


# ----------------------------------------------------------------------------- machine
def package_versions(names: Sequence[str] = PACKAGES) -> dict[str, str | None]:
    """Installed version of each package (None if absent)."""
    found: dict[str, str | None] = {}
    for name in names:
        try:
            found[name] = version(name)
        except PackageNotFoundError:
            found[name] = None
    return found


def machine() -> dict[str, Any]:
    """Cores, CPU model, Python, OS, load and package versions of this machine."""
    model = None
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    affinity = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    return {
        "cores": os.cpu_count(),
        "affinity": affinity,
        "cpu_model": model,
        "python": sys.version.split()[0],
        "implementation": platform.python_implementation(),
        "platform": platform.platform(),
        "load_average": list(os.getloadavg()),
        "packages": package_versions(),
    }


# ----------------------------------------------------------------------------- tables
def fmt(value: Any, digits: int = 3) -> str:
    """A number for a table: NaN/None as "n/a", floats with ``digits`` significant digits."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "n/a"
    if isinstance(value, bool):
        return "yes" if value else "NO"
    if isinstance(value, float):
        return f"{value:.{digits}g}" if abs(value) < 10 ** digits else f"{value:.0f}"
    return str(value)


def verdict(value: float, goal: float, higher_is_better: bool) -> str:
    """"met" / "MISSED" / "n/a" of a figure against its goal."""
    if value is None or math.isnan(value):
        return "n/a"
    good = value >= goal if higher_is_better else value <= goal
    return "met" if good else "MISSED"


Row = tuple[str, str, str, str]


def text_table(rows: Sequence[Row], header: Row = ("figure", "value", "goal", "")) -> str:
    """Fixed-width columns of (figure, value, goal, verdict) rows."""
    all_rows = [header, *rows]
    widths = [max(len(r[i]) for r in all_rows) for i in range(4)]
    lines = []
    for i, row in enumerate(all_rows):
        lines.append("  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)).rstrip())
        if i == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)


def markdown_table(rows: Sequence[Row], header: Row = ("figure", "value", "goal", "")) -> str:
    """The same rows as a Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell.replace("|", "\\|") for cell in row) + " |" for row in rows]
    return "\n".join(lines)


def goal_rows(results: Mapping[str, Any]) -> list[Row]:
    """The headline figures of results.json with their goals (missing parts skipped)."""
    rows: list[Row] = []
    floor = results.get("floor")
    if floor and "error" not in floor:
        rows += [
            ("floor a: Unix datagram round trip p50 (µs, both block)",
             fmt(floor["round_trip_us"]["blocking_p50"]), "", ""),
            ("floor b: plant period, 2 Heun segments (µs)", fmt(floor["plant_period_us"]), "", ""),
            ("floor c: adaptive law tick (µs)", fmt(floor["law_tick_us"]), "", ""),
            ("floor d: codec, one period's 6 frames (µs)", fmt(floor["codec_period_us"]), "", ""),
            ("floor a+b+c+d (µs)", fmt(floor["sum_us"]), "", ""),
        ]
    lock = results.get("lockstep")
    if lock and "error" not in lock:
        rows += [
            ("lock-step wall time per tick, median of runs (µs)",
             fmt(lock["tick_us_median"]), "<= 250", verdict(lock["tick_us_median"], 250.0,
                                                            False)),
            ("lock-step per-tick times p50 / p99, median of runs (µs)",
             f"{fmt(lock.get('tick_us_p50_median', math.nan))} / "
             f"{fmt(lock.get('tick_us_p99_median', math.nan))}", "",
             "the row above is their mean (1 / RTF)"),
            ("lock-step real-time factor (loop)", fmt(lock["rtf_median"]), ">= 4",
             verdict(lock["rtf_median"], 4.0, True)),
            ("lock-step per-tick cost / floor", fmt(lock["cost_over_floor"]), "<= 1.5",
             verdict(lock["cost_over_floor"], 1.5, False)),
            ("lock-step critical path, medians: replies → next SYNC (host) / SYNC → "
             "replies (µs)",
             f"{fmt(lock.get('host_path_us_p50', math.nan))} / "
             f"{fmt(lock.get('target_side_us_p50', math.nan))}", "", ""),
            ("lock-step host's own work while it waits for the replies, median (µs)",
             fmt(lock.get("host_wait_work_us_p50", math.nan)), "", ""),
            ("lock-step CPU per tick host / target, spin included (µs)",
             f"{fmt(lock['host_cpu_us_per_tick'])} / {fmt(lock['target_cpu_us_per_tick'])}",
             "", ""),
        ]
        blocking = lock.get("blocking")
        if blocking and "host_cpu_us_per_tick" in blocking:
            rows += [
                ("lock-step, blocking waits (spin 0): tick (µs) / RTF",
                 f"{fmt(blocking['tick_us_median'])} / {fmt(blocking['rtf_median'])}", "", ""),
                ("lock-step, blocking waits: CPU per tick host / target (µs)",
                 f"{fmt(blocking['host_cpu_us_per_tick'])} / "
                 f"{fmt(blocking['target_cpu_us_per_tick'])}", "<= 150 / <= 100",
                 "met" if blocking["host_cpu_us_per_tick"] <= 150
                 and blocking["target_cpu_us_per_tick"] <= 100 else "MISSED"),
            ]
        polling = lock.get("polling")
        if polling:
            rows += [("lock-step, uvcan polling mode: tick (µs) / RTF",
                      f"{fmt(polling['tick_us_median'])} / {fmt(polling['rtf_median'])}",
                      "RTF >= 8", verdict(polling["rtf_median"], 8.0, True))]
        memory = lock.get("memory_mib")
        if memory:
            rows += [("peak RSS host / target (MiB)",
                      f"{fmt(memory['host'])} / {fmt(memory['target'])}", "", "")]
    rows += _stall_rows((results.get("wallclock") or {}).get("machine_stalls"))
    for entry in (results.get("wallclock") or {}).get("runs", []):
        label = f"wall {entry['rate_hz']:g} Hz, {entry['duration_s']:g} s"
        if "error" in entry:
            rows.append((label, entry["error"], "", "n/a"))
            continue
        goal_1k = entry["rate_hz"] == 1000
        latency = entry["latency_us"]
        rows += [
            (f"{label}: late commands (%)", fmt(entry["late_share"] * 100),
             "<= 0.5" if goal_1k else "",
             verdict(entry["late_share"] * 100, 0.5, False) if goal_1k else ""),
            (f"{label}: missing commands (%)", fmt(entry["missing_share"] * 100), "", ""),
            (f"{label}: latency p50/p99/p99.9/max (µs)",
             "/".join(fmt(latency[k]) for k in ("p50", "p99", "p99_9", "max")),
             "p99 <= 400" if goal_1k else "",
             verdict(latency["p99"], 400.0, False) if goal_1k else ""),
            (f"{label}: SYNC period jitter p99 (µs)", fmt(entry["sync_jitter_us"]["p99"]),
             "", ""),
        ]
    watchdog = (results.get("wallclock") or {}).get("default_watchdog")
    if watchdog and "error" not in watchdog:
        rows.append((f"wall 1 kHz, {watchdog['duration_s']:g} s with the scenario's watchdog",
                     watchdog["exit_reason"], "completed",
                     verdict(float(watchdog["safe_state"] is None), 1.0, True)))
    accuracy = results.get("accuracy")
    if accuracy and "error" not in accuracy:
        plant = accuracy["plant"]
        rows += [
            (f"plant vs >= {plant['reference_steps_per_period']}-step reference, "
             f"{plant['duration_s']:g} s closed loop: max |q − q_ref| segments / 4-step grid "
             "(rad)", f"{plant['segments_max_error_rad']:.2g} / {plant['grid_max_error_rad']:.2g}",
             "segments <= grid",
             verdict(plant["segments_max_error_rad"], plant["grid_max_error_rad"], False)),
        ]
        arrival = accuracy["arrival"]
        rows.append(("command acts after its arrival: exact / old grid, mean (max) (µs)",
                     f"{fmt(arrival['exact_delay_us'])} / {fmt(arrival['grid_delay_us']['mean'])}"
                     f" ({fmt(arrival['grid_delay_us']['max'])})", "exact", ""))
    budget = results.get("budget")
    if budget and "error" not in budget:
        rows += [
            ("DSP budget adaptive n=8 (cycles, share of 1 ms)",
             f"{budget['adaptive']['cycles']}, {budget['adaptive']['share'] * 100:.1f} %",
             "<= 10 %", verdict(budget["adaptive"]["share"], 0.10, False)),
        ]
        if "compute_share" in budget["adaptive"]:
            rows.append(("  of which the controller's computation (no frame I/O, CRC)",
                         f"{budget['adaptive']['compute_cycles']}, "
                         f"{budget['adaptive']['compute_share'] * 100:.1f} %", "<= 10 %",
                         verdict(budget["adaptive"]["compute_share"], 0.10, False)))
        rows += [
            ("DSP budget PID n=8 (cycles, share of 1 ms)",
             f"{budget['pid']['cycles']}, {budget['pid']['share'] * 100:.1f} %", "", ""),
        ]
    return rows


def scaling_rows(scaling: Mapping[str, Any]) -> list[Row]:
    """Rows of the scaling part: per joints (plant, law) and per concurrent scenarios."""
    rows: list[Row] = []
    for entry in scaling.get("joints", []):
        rows.append((f"{entry['joints']} joints: plant period / law tick (µs)",
                     f"{fmt(entry['plant_period_us'])} / {fmt(entry['law_tick_us'])}",
                     "", entry.get("note", "")))
    for entry in scaling.get("scenarios", []):
        rows.append((f"{entry['scenarios']} scenario(s) at once: RTF each / aggregate",
                     f"{fmt(entry['rtf_each_median'])} / {fmt(entry['rtf_aggregate'])}", "",
                     f"tick {fmt(entry['tick_us_median'])} µs"))
    return rows


# ----------------------------------------------------------------------------- profiles
def profile_top(path: str | Path, count: int = 12) -> dict[str, Any]:
    """The ``count`` functions with the most own time in a cProfile file: name, calls,
    own and cumulative seconds, own share of the profile's total."""
    import pstats

    stats = pstats.Stats(str(path))
    total_s = float(getattr(stats, "total_tt", 0.0)) or 1e-12
    entries = []
    for (filename, line, function), (_, calls, own_s, cumulative_s, _) in (
        stats.stats.items()  # type: ignore[attr-defined]
    ):
        short = filename.split("site-packages/")[-1].replace(str(Path.cwd()) + "/", "")
        where = function if filename == "~" else f"{short}:{line}({function})"
        entries.append({"function": where, "calls": calls, "own_s": round(own_s, 4),
                        "cumulative_s": round(cumulative_s, 4),
                        "own_share": round(own_s / total_s, 4)})
    entries.sort(key=lambda e: e["own_s"], reverse=True)
    return {"total_s": round(total_s, 3), "top": entries[:count]}


def profile_rows(top: Mapping[str, Any], ticks: int) -> list[str]:
    """Lines "share  µs/tick  calls  function" of a :func:`profile_top` result."""
    lines = []
    for entry in top["top"]:
        per_tick_us = entry["own_s"] / ticks * 1e6 if ticks else math.nan
        lines.append(f"{entry['own_share'] * 100:5.1f} %  {per_tick_us:7.1f} µs/tick  "
                     f"{entry['calls']:>8}  {entry['function']}")
    return lines


def _stall_rows(machine: dict[str, Any] | None) -> list[tuple[str, str, str, str]]:
    """The machine's own stalls (bench.stalls): one spinning process alone, two at once."""
    if not machine:
        return []
    alone, pair = machine["alone"], machine["pair"]

    def both(key: str) -> str:
        return f"{fmt(alone[key])} / {fmt(pair[key])}"

    label = (f"machine, a process that never blocks, {fmt(alone['duration_s'])} s, "
             "alone / two at once")
    return [
        (f"{label}: longest stall (ms)", both("max_gap_ms"), "", ""),
        (f"{label}: stalls >= {fmt(machine['watchdog_stall_ms'])} ms per minute",
         both("watchdog_stalls_per_min"), "", ""),
        (f"{label}: CPU time stolen by the hypervisor (ms per s)", both("steal_ms_per_s"), "",
         ""),
        *_sleeper_rows(machine.get("sleeper"), machine["watchdog_stall_ms"]),
    ]


def _sleeper_rows(sleeper: dict[str, Any] | None,
                  stall_ms: float) -> list[tuple[str, str, str, str]]:
    if not sleeper:
        return []
    late = sleeper["late_us"]
    label = (f"machine, a process that sleeps {fmt(sleeper['sleep_ms'])} ms between bursts of "
             f"work, {fmt(sleeper['duration_s'])} s")
    return [
        (f"{label}: wake-up late p50/p99/p99.9/max (µs)",
         "/".join(fmt(late[k]) for k in ("p50", "p99", "p99_9", "max")), "", ""),
        (f"{label}: wake-ups >= {fmt(stall_ms)} ms late per minute",
         fmt(sleeper["watchdog_stalls_per_min"]), "", ""),
    ]
