"""Real-time faithfulness: the default scenario on the wall clock at 1 kHz, then 2 kHz.

Each run is ``dualarm-hil run --clock wall`` (through :mod:`bench.runner`) with the
watchdog set to its maximum (10 000 periods) so that a run that misses deadlines still
completes and its misses are counted instead of ending it in the safe state; the default
watchdog's verdict is reported apart from one short run. 2 kHz needs a faster data phase
(CAN FD 1/12 Mbit/s: 0.463 ms of bus time per 0.5 ms period, 93 % load; the default 1/5
Mbit/s schedule needs about 0.8 ms and 1/10 Mbit/s 0.51 ms since the 8-byte MAC field was
added, so both are refused at Ts = 0.5 ms).

Figures per run, from the run directory:

* late and missing shares: ``late_commands`` and ``missing_commands`` of summary.json
  over the ticks;
* command latency: ``latency_s`` of telemetry.csv (the measured offset of COMMAND(k) from
  t_k, commands that arrived within their window); ``p99_all_ticks`` counts late and
  missing commands as infinitely late;
* SYNC period jitter: |Δt − Ts| between consecutive SYNC frames of bus.log (the host
  logs a frame right after ``bus.send``; epoch stamps, 1 µs resolution).
"""

from __future__ import annotations

import csv
import math
import time
from pathlib import Path
from typing import Any

from bench import stalls
from bench.lockstep import SCENARIO, channel
from bench.report import (
    BenchError,
    candump_stamps_s,
    latency_figures,
    percentile,
    period_jitter_s,
    summarize,
    telemetry_columns,
)
from bench.runner import launch
from dualarm_hil.host.linktiming import data_bitrate_for
from dualarm_hil.protocol import codec

#: (rate Hz, duration s) of the runs, and of ``--quick``; each runs at the lowest CAN FD data
#: rate whose schedule fits its period (host.linktiming.data_bitrate_for).
RATES = ((1000, 60.0), (2000, 30.0))
QUICK_RATES = ((1000, 2.0), (2000, 1.0))
WATCHDOG_MAX_PERIODS = 10_000
DEFAULT_WATCHDOG_DURATION_S = 2.0
RUN_MARGIN_S = 120.0


def run_spec(label: str, rate_hz: float, duration_s: float, data_bitrate: int,
             watchdog_periods: int | None = WATCHDOG_MAX_PERIODS) -> dict[str, Any]:
    """Runner spec of a wall-clock run at ``rate_hz``."""
    overrides: dict[str, Any] = {
        "clock": "wall", "duration_s": duration_s, "period_s": 1.0 / rate_hz,
        "bus": f"{channel(label)},fd=1,bitrate=1000000,dbitrate={data_bitrate}",
    }
    if watchdog_periods is not None:
        overrides["watchdog_periods"] = watchdog_periods
    return {"scenario": SCENARIO, "overrides": overrides}


def analyse(run_dir: Path, period_s: float, summary: dict[str, Any]) -> dict[str, Any]:
    """Late/missing shares, latency and SYNC jitter of one wall-clock run directory."""
    with (run_dir / "telemetry.csv").open() as handle:
        columns = telemetry_columns(csv.DictReader(handle), ("latency_s", "late", "missing"))
    figures = latency_figures(columns["latency_s"], columns["late"], columns["missing"])
    ticks = summary["ticks"] or figures["ticks"]
    figures["late_share"] = summary["late_commands"] / ticks if ticks else math.nan
    figures["missing_share"] = summary["missing_commands"] / ticks if ticks else math.nan
    all_ticks = [v if not math.isnan(v) else math.inf for v in columns["latency_s"]]
    figures["latency_us"]["p99_all_ticks"] = percentile(all_ticks, 99.0) * 1e6
    with (run_dir / "bus.log").open() as handle:
        stamps = candump_stamps_s(handle, codec.SYNC_ID)
    figures["sync_frames"] = len(stamps)
    figures["sync_jitter_us"] = summarize(period_jitter_s(stamps, period_s), 1e6)
    return figures


def one_run(workdir: Path, rate_hz: float, duration_s: float, data_bitrate: int) -> dict[str, Any]:
    """One wall-clock run and its figures (an ``error`` entry when the run failed)."""
    label = f"wall{int(rate_hz)}"
    entry: dict[str, Any] = {"rate_hz": rate_hz, "duration_s": duration_s,
                             "data_bitrate": data_bitrate}
    try:
        figures = launch(run_spec(label, rate_hz, duration_s, data_bitrate),
                         workdir / label).wait(duration_s * 3 + RUN_MARGIN_S)
    except BenchError as error:
        return entry | {"error": str(error)}
    summary = figures["summary"]
    entry.update(analyse(Path(figures["run_dir"]), 1.0 / rate_hz, summary))
    entry.update(wall_s=figures["wall_s"], safe_state=summary["safe_state"],
                 exit_reason=summary["exit_reason"])
    return entry


def default_watchdog(workdir: Path) -> dict[str, Any]:
    """A short 1 kHz run with the scenario's own watchdog: does it finish?"""
    figures = launch(run_spec("walldog", 1000, DEFAULT_WATCHDOG_DURATION_S, 5_000_000, None),
                     workdir / "walldog").wait(RUN_MARGIN_S)
    summary = figures["summary"]
    return {"duration_s": DEFAULT_WATCHDOG_DURATION_S, "ticks": summary["ticks"],
            "safe_state": summary["safe_state"], "exit_reason": summary["exit_reason"]}


def run(workdir: Path, rates: tuple[tuple[int, float], ...] = RATES,
        stall_duration_s: float = stalls.DURATION_S) -> dict[str, Any]:
    """The wall-clock part of the benchmark: the machine's own stalls (:mod:`bench.stalls`),
    then the runs."""
    started = time.perf_counter()
    machine_stalls = stalls.run(stall_duration_s)
    runs = [one_run(workdir, rate, duration, data_bitrate_for(1.0 / rate))
            for rate, duration in rates]
    try:
        watchdog = default_watchdog(workdir)
    except BenchError as error:
        watchdog = {"error": str(error)}
    return {"runs": runs, "default_watchdog": watchdog, "watchdog_periods": WATCHDOG_MAX_PERIODS,
            "machine_stalls": machine_stalls, "elapsed_s": round(time.perf_counter() - started, 1)}
