"""Plant fidelity: the event-driven plant against a fine reference, and where commands act.

* plant accuracy: the same closed loop (adaptive law, 4 kg, +6 %, COMMAND(k) arriving
  0.83 ms into its period, 2 s) integrated by today's scheme (one Heun step from t_k to
  the arrival and one to t_{k+1}), by the previous fixed grid (4 Euler sub-steps, the
  arrival quantized up to the grid) and by a reference of >= 40 Heun steps per period cut
  at the exact arrival (:mod:`host.plant_accuracy`); max |q − q_ref| over every tick and
  joint;
* command-arrival error: the arrival times of a lock-step run of the default scenario
  (``latency_s`` of its telemetry) against the instant they act: exactly at the arrival
  in the segmented plant (a segment ends at the arrival's float), at the next 0.25 ms
  sub-step start on the old grid.
"""

from __future__ import annotations

import csv
import math
import time
from pathlib import Path
from typing import Any

from bench.lockstep import RUN_TIMEOUT_S, spec
from bench.report import summarize, telemetry_columns
from bench.runner import launch

DURATION_S = 2.0
GRID_SUBSTEPS = 4
ARRIVAL_RUN_S = 1.0


def plant_accuracy(duration_s: float = DURATION_S) -> dict[str, Any]:
    """max |q − q_ref| (rad) of the segmented plant and of the old fixed grid."""
    from dualarm_hil.dsp_target.controller import make_controller
    from dualarm_hil.host.plant_accuracy import REFERENCE_STEPS, LoopSetup, scheme_errors_rad

    started = time.perf_counter()
    errors = scheme_errors_rad(lambda: make_controller("adaptive", "tuned"),
                               LoopSetup(duration_s=duration_s, grid_substeps=GRID_SUBSTEPS))
    return {"duration_s": duration_s, "reference_steps_per_period": REFERENCE_STEPS,
            "segments_max_error_rad": errors["segments"], "grid_max_error_rad": errors["grid"],
            "grid_over_segments": errors["grid"] / errors["segments"],
            "elapsed_s": round(time.perf_counter() - started, 1)}


def arrival_error(workdir: Path, duration_s: float = ARRIVAL_RUN_S) -> dict[str, Any]:
    """Where the commands of a lock-step run act, against their arrival (µs)."""
    figures = launch(spec("arrival", duration_s), workdir / "arrival").wait(RUN_TIMEOUT_S)
    with (Path(figures["run_dir"]) / "telemetry.csv").open() as handle:
        latency = telemetry_columns(csv.DictReader(handle), ("latency_s",))["latency_s"]
    period_s = figures["summary"]["period_s"]
    substep_s = period_s / GRID_SUBSTEPS
    arrivals = [v for v in latency if not math.isnan(v)]
    grid = [math.ceil(v / substep_s - 1e-9) * substep_s - v for v in arrivals]
    return {"commands": len(arrivals), "arrival_us": summarize(arrivals, 1e6),
            "grid_delay_us": summarize(grid, 1e6), "exact_delay_us": 0.0}


def run(workdir: Path, duration_s: float = DURATION_S) -> dict[str, Any]:
    """The accuracy part of the benchmark."""
    return {"plant": plant_accuracy(duration_s), "arrival": arrival_error(workdir)}
