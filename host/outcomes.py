"""One meaning of *late* and *missing*, shared by the telemetry flags, the summary's counts
and the watchdog's cause.

Every tick k has one COMMAND(k) and exactly one outcome:

| outcome  | meaning                                                                      |
|----------|------------------------------------------------------------------------------|
| on time  | a valid COMMAND(k) arrived by t_{k+1} (when SYNC(k+1) is due)                |
| late     | it arrived after t_{k+1}, within ``LATE_HORIZON_PERIODS`` periods of t_k      |
| missing  | it never arrived valid (dropped, corrupt, rejected, idle target, beyond the horizon) |

A late command still takes effect at its arrival (zero-order hold). The telemetry row of
tick k is written at the end of period k: a command still on its way is *missing* there
until it arrives, when the row (held in memory for the horizon) is amended to *late*.
The summary's ``late_commands`` and ``missing_commands`` count the same outcomes, so
they equal the sums of the telemetry's ``late`` and ``missing`` columns. The watchdog
counts periods in which no new command took effect; its cause says "late commands"
when some command of the streak did arrive (late), "missing commands" when none did.
"""

from __future__ import annotations

from dataclasses import dataclass

from dualarm_hil.host.actuation import is_late

#: How long after t_{k+1} a COMMAND(k) still counts as late rather than missing (periods).
LATE_HORIZON_PERIODS = 64


@dataclass
class CommandOutcomes:
    """Counts of the outcomes so far and which recent ticks' commands have arrived."""

    period_s: float
    on_time: int = 0
    late: int = 0
    closed_ticks: int = 0  # ticks whose period has ended (their rows are written)

    def __post_init__(self) -> None:
        self._arrived: set[int] = set()

    def classify(self, tick: int, arrival_s: float, now_tick: int) -> str | None:
        """The outcome of a valid COMMAND(``tick``) arriving at ``arrival_s`` during period
        ``now_tick``: ``"on_time"``, ``"late"``, or None (a repeat, or beyond the horizon:
        it stays missing and must not act)."""
        if tick in self._arrived or not 0 <= now_tick - tick <= LATE_HORIZON_PERIODS:
            return None
        self._arrived.add(tick)
        if is_late(arrival_s, tick * self.period_s, self.period_s):
            self.late += 1
            return "late"
        self.on_time += 1
        return "on_time"

    def close_period(self, tick: int) -> None:
        """Period ``tick`` ended; forget arrivals beyond the horizon."""
        self.closed_ticks = tick + 1
        self._arrived.discard(tick - LATE_HORIZON_PERIODS - 1)

    @property
    def received(self) -> int:
        """Commands that arrived (on time or late)."""
        return self.on_time + self.late

    @property
    def missing(self) -> int:
        """Ticks so far whose command has not arrived (or never will)."""
        return max(0, self.closed_ticks - self.received)
