"""Lock-step speed: the default scenario over uvcan, logging on, plots off.

``RUNS`` runs of ``DURATION_S`` simulated seconds in each mode (:data:`MODE_ENV`: the
default spin budget, blocking waits, the polling mode), each in a fresh process
(:mod:`bench.runner`), interleaved: wall time per tick of the loop (median of the runs),
the real-time factor Ts / tick time, the ratio tick time / floor, CPU per tick of host and
target (a spinning wait's CPU included), peak RSS of both. Then one shorter run under
cProfile (host and target, blocking waits) whose top items go into the report.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path
from typing import Any

from bench.report import BenchError, median, profile_top, ratio
from bench.runner import launch

SCENARIO = "paper-joint-4kg"
RUNS = 5
DURATION_S = 10.0
PROFILE_DURATION_S = 3.0
PROFILE_TOP = 15
RUN_TIMEOUT_S = 240.0


def channel(label: str) -> str:
    """A uvcan channel of its own for each run (runs never see each other's frames)."""
    return f"uvcan:bench-{label}-{os.getpid()}"


def spec(label: str, duration_s: float, **extra: Any) -> dict[str, Any]:
    """A runner spec of the default scenario for ``duration_s`` on its own channel."""
    return {"scenario": SCENARIO,
            "overrides": {"duration_s": duration_s, "bus": channel(label)}, **extra}


def timed_runs(workdir: Path, runs: int = RUNS, duration_s: float = DURATION_S,
               **extra: Any) -> list[dict[str, Any]]:
    """``runs`` runs one after the other; each run's figures."""
    return [launch(spec(f"ls{i}", duration_s, **extra), workdir / f"run{i}").wait(RUN_TIMEOUT_S)
            for i in range(runs)]


def aggregate(figures: list[dict[str, Any]], floor_us: float, period_s: float = 1e-3
              ) -> dict[str, Any]:
    """Medians over runs: tick time, RTF, cost / floor, CPU split, memory."""
    tick_us = [f["tick_us_mean"] for f in figures]
    tick = median(tick_us)
    host_cpu = median([f["host_cpu_us_per_tick"] for f in figures])
    target_values = [f["target_cpu_us_per_tick"] for f in figures
                     if f["target_cpu_us_per_tick"] is not None]
    target_cpu = median(target_values) if target_values else float("nan")
    target_hwm = [f["target_hwm_kib"] or f["children_maxrss_kib"] for f in figures]
    return {
        "runs": len(figures),
        "duration_s": figures[0]["summary"]["sim_time_s"],
        "tick_us_per_run": [round(v, 1) for v in tick_us],
        "tick_us_median": tick,
        "tick_us_p50_median": median([f["tick_us_p50"] for f in figures]),
        "tick_us_p99_median": median([f["tick_us_p99"] for f in figures]),
        "rtf_median": ratio(period_s * 1e6, tick),
        "rtf_summary_median": median([f["summary"]["real_time_factor"] for f in figures]),
        "floor_us": floor_us,
        "cost_over_floor": ratio(tick, floor_us),
        "host_cpu_us_per_tick": host_cpu,
        "target_cpu_us_per_tick": target_cpu,
        "host_path_us_p50": _median_of(figures, "host_path_us_p50"),
        "target_side_us_p50": _median_of(figures, "target_side_us_p50"),
        "host_wait_work_us_p50": _median_of(figures, "host_wait_work_us_p50"),
        "exit_codes": [f["exit_code"] for f in figures],
        "late_commands": [f["summary"]["late_commands"] for f in figures],
        "memory_mib": {
            "host": max(f["host_maxrss_kib"] for f in figures) / 1024,
            "target": max(target_hwm) / 1024,
        },
    }


def _median_of(figures: list[dict[str, Any]], key: str) -> float:
    values = [f[key] for f in figures if f.get(key) is not None]
    return median(values) if values else math.nan


def profile(workdir: Path, duration_s: float = PROFILE_DURATION_S) -> dict[str, Any]:
    """One run under cProfile: the top items of host and target by own time."""
    profile_dir = workdir / "profile"
    figures = launch(spec("prof", duration_s, profile_dir=str(profile_dir),
                          env=MODE_ENV["block"]),  # the spin would fill the table
                     workdir / "profile-run").wait(RUN_TIMEOUT_S)
    result: dict[str, Any] = {"duration_s": duration_s, "ticks": figures["ticks_timed"],
                              "tick_us_under_profile": figures["tick_us_mean"]}
    for side in ("host", "target"):
        path = profile_dir / f"{side}.prof"
        deadline = time.monotonic() + 5.0
        while not path.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        result[side] = profile_top(path, PROFILE_TOP) if path.exists() else None
        result[f"{side}_file"] = str(path)
    return result


#: The modes of the lock-step runs, by the environment of host and target: the product's
#: default (uvcan's adaptive spin budget, ``host.clocks.LOCKSTEP_SPIN_S``), blocking waits
#: (spin budget 0), and the opt-in polling mode (both spin all the time).
MODE_ENV: dict[str, dict[str, str]] = {
    "spin": {},
    "block": {"DUALARM_UVCAN_SPIN_US": "0"},
    "poll": {"DUALARM_UVCAN_POLL": "1"},
}


def interleaved_runs(workdir: Path, runs: int, duration_s: float
                     ) -> dict[str, list[dict[str, Any]]]:
    """``runs`` runs of each mode, one of each per round (the order rotates each round), so
    that the machine's other load hits all alike. A mode that spins may crawl on a loaded
    machine: its failed runs are recorded, not fatal (the default mode's are)."""
    results: dict[str, list[dict[str, Any]]] = {mode: [] for mode in MODE_ENV}
    modes = list(MODE_ENV)
    for i in range(runs):
        for mode in modes[i % len(modes):] + modes[:i % len(modes)]:
            extra = {"env": MODE_ENV[mode]} if MODE_ENV[mode] else {}
            launched = launch(spec(f"{mode}{i}", duration_s, **extra), workdir / f"{mode}{i}")
            if mode == "spin":
                results[mode].append(launched.wait(RUN_TIMEOUT_S))
                continue
            try:
                results[mode].append(launched.wait(RUN_TIMEOUT_S))
            except BenchError as error:
                results[mode].append({"error": str(error)})
    return results


def _aggregate_mode(figures: list[dict[str, Any]], floor_us: float) -> dict[str, Any]:
    done = [f for f in figures if "error" not in f]
    result = aggregate(done, floor_us) if done else {"tick_us_median": math.nan,
                                                     "rtf_median": math.nan}
    result["failed_runs"] = [f["error"] for f in figures if "error" in f]
    return result


def run(workdir: Path, floor_us: float, runs: int = RUNS, duration_s: float = DURATION_S,
        with_profile: bool = True) -> dict[str, Any]:
    """The lock-step part of the benchmark: the default mode (spin budget), blocking and
    polling mode, interleaved."""
    from dualarm_hil.protocol.uvcan import polling_advice

    started = time.perf_counter()
    by_mode = interleaved_runs(workdir, runs, duration_s)
    result = aggregate(by_mode["spin"], floor_us)
    result["blocking"] = _aggregate_mode(by_mode["block"], floor_us)
    result["polling"] = _aggregate_mode(by_mode["poll"], floor_us)
    result["polling"]["advice"] = polling_advice(2)
    if with_profile:
        result["profile"] = profile(workdir)
    result["elapsed_s"] = round(time.perf_counter() - started, 1)
    return result
