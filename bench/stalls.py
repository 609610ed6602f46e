"""The machine's own stalls: how long a process that never blocks goes without its CPU.

A wall-clock run needs host and target each to get a core within a fraction of a period.
This part measures what the machine gives, with no project code in the way: a spinner
(a loop that reads ``perf_counter`` and never sleeps) records every gap between two reads
longer than :data:`GAP_THRESHOLD_S`. One spinner runs alone, then two run at once (one per
core of a 2-core machine, as host and target at their busiest). The CPU time the hypervisor
took from the VM (``steal`` of ``/proc/stat``) is read around each phase.

A process that blocks between periods pays the other price: a sleeper (blocks 0.6 ms, works
0.3 ms, in a loop) records how late each ``time.sleep`` returns.

On the development VMs a lone spinner sees no gap of 2.5 ms (at most ~1-2 ms), two see gaps
of 2-10 ms about once a second each, with steal time accounting for them; a lone sleeper wakes
~90-100 µs late at the median and up to 1.5-6.5 ms late in 10 s. A target that stalls 3 ms misses 3
periods at 1 kHz, which is all the scenario's watchdog allows, whether it spins or sleeps.

Run as ``python -m bench.stalls --spin|--wake SECONDS``: one spinner or sleeper ("spinning" on
stderr when it starts), its gaps or wake-up lateness (s) as a JSON list on stdout.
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
#: The sleeper's period: it blocks this long, then works this long (a target between SYNCs).
SLEEP_S = 0.6e-3
BUSY_S = 0.3e-3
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


def wake_lateness_s(duration_s: float, sleep_s: float = SLEEP_S,
                    busy_s: float = BUSY_S) -> list[float]:
    """Sleep ``sleep_s`` then spin ``busy_s``, for ``duration_s``: how late each
    ``time.sleep`` returned (s), as a process that blocks between periods sees it."""
    clock = time.perf_counter
    lateness: list[float] = []
    end = clock() + duration_s
    while (now := clock()) < end:
        due = now + sleep_s
        time.sleep(sleep_s)
        woke = clock()
        lateness.append(woke - due)
        while clock() < woke + busy_s:
            pass
    return lateness


def steal_s() -> float | None:
    """CPU time stolen from this (virtual) machine so far, all CPUs, s (None: unknown)."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def _children(mode: str, count: int, duration_s: float) -> list[list[float]]:
    """``count`` processes of ``mode`` (``--spin``, ``--wake``) at once; each one's list."""
    processes = [subprocess.Popen([sys.executable, "-m", "bench.stalls", mode,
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
    gaps = _children("--spin", count, duration_s)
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


def sleeper(duration_s: float) -> dict[str, Any]:
    """One process that sleeps between short bursts of work: its wake-up lateness."""
    from bench.report import summarize

    lateness = _children("--wake", 1, duration_s)[0]
    return {"duration_s": duration_s, "sleep_ms": SLEEP_S * 1e3, "wakes": len(lateness),
            "late_us": summarize(lateness, 1e6),
            "watchdog_stalls_per_min": sum(x >= WATCHDOG_STALL_S for x in lateness)
            / (duration_s / 60.0)}


def run(duration_s: float = DURATION_S) -> dict[str, Any]:
    """One spinner alone, two at once, then one sleeper."""
    return {"alone": phase(1, duration_s), "pair": phase(2, duration_s),
            "sleeper": sleeper(duration_s),
            "threshold_ms": GAP_THRESHOLD_S * 1e3, "watchdog_stall_ms": WATCHDOG_STALL_S * 1e3}


def main(argv: list[str]) -> int:
    modes = {"--spin": spin_gaps_s, "--wake": wake_lateness_s}
    if len(argv) != 2 or argv[0] not in modes:
        print("usage: python -m bench.stalls --spin|--wake SECONDS", file=sys.stderr)
        return 2
    print("spinning", file=sys.stderr, flush=True)
    print(json.dumps(modes[argv[0]](float(argv[1]))))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
