"""The two clocks of the bench.

* :class:`VirtualClock` (lock-step): simulated time advances only when the exchange
  of a tick is complete. The arrival time of COMMAND(k) is modelled: the end of
  SYNC(k) on the bus (the host's frames of the tick, queued at t_k and arbitrated
  by ID), plus the target's compute time (its modelled DSP cycles from STATUS),
  plus the wire time of COMMAND(k). Same seed ⇒ same telemetry, bit for bit.
* :class:`WallClock` (real time): SYNC(k) goes out at t0 + k·Ts on a drift-free
  schedule (sleep, then spin the last stretch); arrival is measured from t_k.

Both hand the host a :class:`ReplyWindow` per period: how long to wait for the
target's reply, and the offset of a reception from t_k.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:
    from dualarm_hil.host.faults import Fault
    from dualarm_hil.host.linktiming import LinkTiming

#: How long the virtual clock waits for a reply before calling it missing (wall s).
VIRTUAL_REPLY_TIMEOUT_S = 1.0
#: The wall clock stops waiting for a reply this long before the next SYNC, to step the plant.
WALL_PLANT_MARGIN_S = 0.25e-3
#: The wall clock sleeps until this long before a deadline, then spins.
WALL_SPIN_S = 0.4e-3


class ReplyWindow(Protocol):
    """The time a host waits for the replies of one tick."""

    def remaining_s(self) -> float | None:
        """Seconds left to wait (None: the window is closed)."""


class Clock(Protocol):
    """What the host asks of a clock."""

    name: str
    overruns: int  # periods the host began more than one period after their time

    def begin_period(self, tick: int) -> None:
        """Wall: wait for t_k. Virtual: nothing."""

    def reply_window(self, tick: int) -> ReplyWindow:
        """How long to wait for the replies of the tick."""

    def now_s(self) -> float:
        """Simulated time now (wall: time since t0; virtual: undefined, not used)."""

    def host_frame_ends_s(self, timing: LinkTiming, babblers: Sequence[Fault],
                          t_k_s: float) -> list[float]:
        """Due time of SENSOR, REF_A, REF_B, SYNC from t_k (end of each on the bus)."""

    def command_arrival_s(self, timing: LinkTiming, sync_end_s: float, compute_s: float,
                          babblers: Sequence[Fault]) -> float:
        """Virtual: modelled arrival (simulated s) of the COMMAND answering a SYNC."""

    def log_time(self, sim_time_s: float) -> float:
        """Time stamp of a frame in the bus log."""


@dataclass
class _WallDeadline:
    deadline: float

    def remaining_s(self) -> float | None:
        left = self.deadline - time.perf_counter()
        return left if left > 0 else None


@dataclass
class VirtualClock:
    """Lock-step clock with modelled arrival times (see :mod:`host.linktiming`).

    | field            | unit | meaning                                          |
    |------------------|------|--------------------------------------------------|
    | reply_timeout_s  | s    | wall time to wait for a reply before "missing"   |
    """

    reply_timeout_s: float = VIRTUAL_REPLY_TIMEOUT_S
    name: str = "virtual"
    overruns: int = 0  # lock-step never runs behind a schedule

    def begin_period(self, tick: int) -> None:
        return None

    def reply_window(self, tick: int) -> ReplyWindow:
        return _WallDeadline(time.perf_counter() + self.reply_timeout_s)

    def now_s(self) -> float:
        return math.nan

    def host_frame_ends_s(self, timing: LinkTiming, babblers: Sequence[Fault],
                          t_k_s: float) -> list[float]:
        return timing.host_frame_ends_s(babblers, t_k_s)

    def command_arrival_s(self, timing: LinkTiming, sync_end_s: float, compute_s: float,
                          babblers: Sequence[Fault]) -> float:
        return timing.command_end_s(sync_end_s + compute_s, babblers)

    def log_time(self, sim_time_s: float) -> float:
        return sim_time_s


@dataclass
class WallClock:
    """Real-time clock: SYNC(k) paced at t0 + k·Ts, arrival measured.

    Simulated time is wall time since t0, so fault delays and windows act in real time.
    """

    period_s: float
    frame_count: int = 4
    name: str = "wall"
    _t0: float = 0.0
    _epoch0: float = 0.0
    overruns: int = 0

    def start(self) -> None:
        """Fix t0: tick k goes out at t0 + k·Ts."""
        self._t0 = time.perf_counter() + 2 * self.period_s
        self._epoch0 = time.time() - time.perf_counter()

    def begin_period(self, tick: int) -> None:
        if self._t0 == 0.0:
            self.start()
        t_k = self._t0 + tick * self.period_s
        if time.perf_counter() > t_k + self.period_s:
            self.overruns += 1
        _sleep_until(t_k)

    def reply_window(self, tick: int) -> ReplyWindow:
        return _WallDeadline(self._t0 + (tick + 1) * self.period_s - WALL_PLANT_MARGIN_S)

    def now_s(self) -> float:
        return time.perf_counter() - self._t0

    def host_frame_ends_s(self, timing: LinkTiming, babblers: Sequence[Fault],
                          t_k_s: float) -> list[float]:
        return [0.0] * self.frame_count

    def command_arrival_s(self, timing: LinkTiming, sync_end_s: float, compute_s: float,
                          babblers: Sequence[Fault]) -> float:
        raise NotImplementedError("the wall clock measures arrival times")

    def log_time(self, sim_time_s: float) -> float:
        return self._epoch0 + time.perf_counter()


def _sleep_until(deadline: float) -> None:
    """Sleep until shortly before ``deadline``, then spin to it."""
    left = deadline - time.perf_counter()
    if left > WALL_SPIN_S:
        time.sleep(left - WALL_SPIN_S)
    while time.perf_counter() < deadline:
        pass
