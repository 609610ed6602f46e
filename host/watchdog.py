"""The host's command watchdog: trips after N periods without a valid command."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class Watchdog:
    """Counts consecutive periods without a valid command; trips at ``limit_periods``.

    It starts counting at the first valid command (a target is allowed its start-up),
    but trips after ``startup_limit_periods`` if no command ever comes. Once tripped it
    stays tripped until :meth:`rearm`; the cause and the tick are kept.
    """

    limit_periods: int
    startup_limit_periods: int = 1000
    started: bool = False
    periods_without_command: int = 0
    tripped_tick: int | None = None
    cause: str = ""

    def period(self, tick: int, got_valid_command: bool, cause_if_missing: str) -> bool:
        """Account for one period; True exactly when the watchdog trips at this tick."""
        if got_valid_command:
            self.started = True
            self.periods_without_command = 0
            return False
        self.periods_without_command += 1
        limit = self.limit_periods if self.started else self.startup_limit_periods
        if self.tripped_tick is None and self.periods_without_command >= limit:
            self.tripped_tick = tick
            self.cause = cause_if_missing
            return True
        return False

    def trip(self, tick: int, cause: str) -> None:
        """Trip now for a reason of its own (e.g. conflicting frames on the bus)."""
        if self.tripped_tick is None:
            self.tripped_tick, self.cause = tick, cause

    @property
    def tripped(self) -> bool:
        """True while in the safe state."""
        return self.tripped_tick is not None

    def rearm(self) -> None:
        """Leave the safe state (after recovery)."""
        self.started = False
        self.periods_without_command = 0
        self.tripped_tick = None
        self.cause = ""
