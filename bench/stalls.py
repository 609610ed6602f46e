"""The machine's own stalls: how long a process that never blocks goes without its CPU.

A wall-clock run needs host and target each to get a core within a fraction of a period.
This part measures what the machine gives, with no project code in the way: a spinner
(a loop that reads ``perf_counter`` and never sleeps) records every gap between two reads
longer than :data:`GAP_THRESHOLD_S`. One spinner runs alone, then two run at once (one per
core of a 2-core machine, as host and target at their busiest). The CPU time the hypervisor
took from the VM (``steal`` of ``/proc/stat``) is read around each phase.

On the development VMs a lone spinner sees no gap above ~1 ms, two see gaps of 2-9 ms
about once a second each, with steal time accounting for them: a target that stalls
3 ms misses 3 periods at 1 kHz, which is all the scenario's watchdog allows.

Run as ``python -m bench.stalls --spin SECONDS``: one spinner ("spinning" on stderr when it
starts), its gaps (s) as a JSON list on stdout.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

#: A gap between two reads of the clock longer than this is a stall (s).
GAP_THRESHOLD_S = 1e-3
#: Stalls at least this long are counted apart: 3 periods at 1 kHz, the default watchdog.
WATCHDOG_STALL_S = 2.5e-3
DURATION_S = 10.0
QUICK_DURATION_S = 2.0


def spin_gaps_s(duration_s: float, threshold_s: float = GAP_THRESHOLD_S) -> list[float]:
    """Spin for ``duration_s``; the gaps longer than ``threshold_s`` between clock reads."""
    clock = time.perf_counter
    gaps: list[float] = []
    last = clock()
    end = last + duration_s
    while last < end:
        now = clock()
        if now - last > threshold_s:
            gaps.append(now - last)
        last = now
    return gaps


def steal_s() -> float | None:
    """CPU time stolen from this (virtual) machine so far, all CPUs, s (None: unknown)."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def _spinners(count: int, duration_s: float) -> list[list[float]]:
    """``count`` spinner processes at once; each one's gaps (s)."""
    processes = [subprocess.Popen([sys.executable, "-m", "bench.stalls", "--spin",
                                   repr(duration_s)], stdout=subprocess.PIPE,
                                  stderr=subprocess.DEVNULL,
                                  cwd=Path(__file__).resolve().parent.parent)
                 for _ in range(count)]
    outputs = [p.communicate(timeout=duration_s + 60)[0] for p in processes]
    return [json.loads(out) for out in outputs]


def phase(count: int, duration_s: float) -> dict[str, Any]:
    """Gaps of ``count`` concurrent spinners: the longest, how many per minute and process,
    and the machine's stolen CPU time per second of the phase."""
    steal_before = steal_s()
    gaps = _spinners(count, duration_s)
    steal_after = steal_s()
    every = [g for per_process in gaps for g in per_process]
    minutes = count * duration_s / 60.0
    stolen = (None if steal_before is None or steal_after is None
              else steal_after - steal_before)
    return {
        "processes": count, "duration_s": duration_s,
        "max_gap_ms": max(every, default=0.0) * 1e3,
        "gaps_per_min": len(every) / minutes,
        "watchdog_stalls_per_min": sum(g >= WATCHDOG_STALL_S for g in every) / minutes,
        "steal_ms_per_s": None if stolen is None else stolen / duration_s * 1e3,
    }


def run(duration_s: float = DURATION_S) -> dict[str, Any]:
    """One spinner alone, then two at once."""
    return {"alone": phase(1, duration_s), "pair": phase(2, duration_s),
            "threshold_ms": GAP_THRESHOLD_S * 1e3, "watchdog_stall_ms": WATCHDOG_STALL_S * 1e3}


def main(argv: list[str]) -> int:
    if len(argv) != 2 or argv[0] != "--spin":
        print("usage: python -m bench.stalls --spin SECONDS", file=sys.stderr)
        return 2
    print("spinning", file=sys.stderr, flush=True)
    print(json.dumps(spin_gaps_s(float(argv[1]))))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
