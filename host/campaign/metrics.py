"""The metrics a campaign can keep: each reduces a run's summary.json to one number."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

Summary = dict[str, Any]


def _finite(values: Any) -> list[float]:
    if not isinstance(values, list):
        return []
    return [float(v) for v in values if v is not None and math.isfinite(float(v))]


def _reduce(key: str, reduce: Callable[[list[float]], float]) -> Callable[[Summary], float]:
    def metric(summary: Summary) -> float:
        values = _finite(summary.get(key))
        return reduce(values) if values else math.nan

    return metric


def _number(key: str) -> Callable[[Summary], float]:
    def metric(summary: Summary) -> float:
        value = summary.get(key)
        return float(value) if isinstance(value, (int, float)) else math.nan

    return metric


def safe_state_entries(summary: Summary) -> float:
    """How often the run entered the safe state."""
    events = summary.get("safe_state_events")
    if isinstance(events, list):
        return float(sum(1 for event in events if event.get("event") == "enter"))
    return float(summary.get("safe_state") is not None)


def _frames_rejected(summary: Summary) -> float:
    rejected = summary.get("frames_rejected")
    return float(rejected.get("total", math.nan)) if isinstance(rejected, dict) else math.nan


#: name -> (unit for labels, reduction of a summary). One source for the campaign's metric names.
METRICS: dict[str, tuple[str, Callable[[Summary], float]]] = {
    "rms_error_max_rad": ("rad", _reduce("rms_position_error_rad", max)),
    "rms_error_mean_rad": ("rad", _reduce("rms_position_error_rad",
                                          lambda v: sum(v) / len(v))),
    "max_error_rad": ("rad", _reduce("max_position_error_rad", max)),
    "rms_velocity_error_max_rad_s": ("rad/s", _reduce("rms_velocity_error_rad_s", max)),
    "peak_current_max_a": ("A", _reduce("peak_current_a", max)),
    "late_commands": ("", _number("late_commands")),
    "missing_commands": ("", _number("missing_commands")),
    "safe_state_entries": ("", safe_state_entries),
    "frames_rejected": ("", _frames_rejected),
    "dsp_budget_fraction_max": ("", _number("dsp_budget_fraction_max")),
    "real_time_factor": ("", _number("real_time_factor")),
}


def metric_values(summary: Summary | None, names: tuple[str, ...]) -> dict[str, float]:
    """The named metrics of a summary (NaN for a run without one)."""
    return {name: METRICS[name][1](summary) if summary else math.nan for name in names}
