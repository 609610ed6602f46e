"""Campaign engine: aggregate RTF of a 16-run campaign on 1 and 2 LocalCluster workers, and
the engine's overhead per task.

Each campaign is ``dualarm-hil campaign`` (a real command, its own LocalCluster) over a grid
of 16 seeds of the default scenario, lock-step. From its ``timing.json``:

* aggregate RTF: simulated seconds of all runs / the campaign's wall time (cluster up to last
  result; the cluster's start is reported apart as the command's total wall time);
* overhead per task, split in two: the **process start** (the task's wall time minus the
  run's own wall time: a fresh Python, imports, the run directory) and the **engine** (the
  worker-seconds the campaign held, ``wall x workers``, minus the tasks' wall times: Dask's
  scheduling, result transfer, the table's synced appends), both per run.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

RUNS = 16
DURATION_S = 1.0
WORKER_COUNTS = (1, 2)
TIMEOUT_S = 900.0

CAMPAIGN = """
description = "bench: {runs} seeds of the default scenario"
scenario = "paper-joint-4kg"
metrics = ["rms_error_max_rad"]
[run]
duration_s = {duration}
faults = ["sensor=noise:2"]
[axes.seed]
range = "1..{runs}:{runs}"
"""


def run_one(workdir: Path, workers: int, runs: int, duration_s: float) -> dict[str, Any]:
    """One campaign with ``workers`` workers; its timing figures."""
    workdir.mkdir(parents=True, exist_ok=True)
    spec = workdir / "bench.toml"
    spec.write_text(CAMPAIGN.format(runs=runs, duration=duration_s))
    out = workdir / f"workers-{workers}"
    command = [str(Path(sys.executable).with_name("dualarm-hil")), "campaign", str(spec),
               "--workers", str(workers), "--out", str(out)]
    started = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, timeout=TIMEOUT_S,
                          stdin=subprocess.DEVNULL)
    command_wall_s = time.perf_counter() - started
    if done.returncode != 0:
        raise ValueError(f"campaign with {workers} workers exited {done.returncode}: "
                         f"{done.stderr.strip().splitlines()[-1:] }")
    timing = json.loads((out / "timing.json").read_text())
    n = max(1, timing["runs"])
    return {
        "workers": workers, "runs": timing["runs"], "duration_s": duration_s,
        "campaign_wall_s": timing["campaign_wall_s"], "command_wall_s": command_wall_s,
        "aggregate_rtf": timing["aggregate_rtf"],
        "sum_run_wall_s": timing["sum_run_wall_s"], "sum_task_wall_s": timing["sum_task_wall_s"],
        "process_start_per_task_s": (timing["sum_task_wall_s"] - timing["sum_run_wall_s"]) / n,
        "engine_per_task_s": (timing["campaign_wall_s"] * timing["workers"]
                              - timing["sum_task_wall_s"]) / n,
    }


def run(workdir: Path, worker_counts: tuple[int, ...] = WORKER_COUNTS, runs: int = RUNS,
        duration_s: float = DURATION_S) -> dict[str, Any]:
    """The campaign part of ``make bench``."""
    return {"campaigns": [run_one(workdir, w, runs, duration_s) for w in worker_counts]}


def rows(result: dict[str, Any]) -> list[tuple[str, str, str, str]]:
    """Rows of the bench table."""
    table = []
    for entry in result.get("campaigns", []):
        table.append((
            f"campaign {entry['runs']} x {entry['duration_s']:g} s, {entry['workers']} "
            f"worker(s): aggregate RTF",
            f"{entry['aggregate_rtf']:.2f}", "",
            f"wall {entry['campaign_wall_s']:.0f} s (+ cluster start and report: command "
            f"{entry['command_wall_s']:.0f} s)"))
        table.append((
            f"campaign, {entry['workers']} worker(s): overhead per task (s)",
            f"{entry['process_start_per_task_s'] + entry['engine_per_task_s']:.2f}", "",
            f"process start {entry['process_start_per_task_s']:.2f} s + engine "
            f"{entry['engine_per_task_s']:.2f} s"))
    return table
