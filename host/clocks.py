"""The two clocks of the bench, and everything that differs between them.

* :class:`VirtualClock` (lock-step): simulated time advances only when the exchange
  of a tick is complete. The arrival time of COMMAND(k) is modelled: the end of
  SYNC(k) on the bus (the host's frames of the tick, queued at t_k and arbitrated
  by ID), plus the target's compute time (its modelled DSP cycles from STATUS),
  plus the wire time of COMMAND(k). Same seed ⇒ same telemetry, bit for bit.
* :class:`WallClock` (real time): SYNC(k) goes out at t0 + k·Ts on a drift-free
  schedule (sleep, then spin the last stretch); arrival is measured from t_k.

A clock decides how the host waits for replies, what time a reception gets, how
periods are paced, how a run starts (warm-up) and which helpers it needs (the
target's SYNC timeout, babbling-node processes). The host loop asks; it never
checks which clock it has.
"""

from __future__ import annotations

import contextlib
import gc
import math
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar, Protocol

from dualarm_hil.protocol.uvcan import batch_of

if TYPE_CHECKING:
    import can

    from dualarm_hil.host.faults import Babble
    from dualarm_hil.host.hostloop import TickRecord
    from dualarm_hil.host.linktiming import LinkTiming
    from dualarm_hil.host.target_proc import Babbler

#: How long the virtual clock waits for a reply before calling it missing (wall s).
VIRTUAL_REPLY_TIMEOUT_S = 1.0
#: The target's SYNC timeout under the virtual clock (wall s): a lock-step host may be
#: slow (a loaded or emulated machine), and the timeout must not fire between two ticks.
VIRTUAL_TARGET_SYNC_TIMEOUT_S = 30.0
#: The wall clock stops waiting for a reply this long before the next SYNC, to step the plant.
WALL_PLANT_MARGIN_S = 0.25e-3
#: The wall clock's target wakes this long before SYNC is due and polls the bus.
WALL_TARGET_WAKE_EARLY_S = 0.3e-3
#: The wall clock sleeps until this long before a deadline, then spins.
WALL_SPIN_S = 0.4e-3
#: The wall clock runs the host's idle work (log formatting) only this long before t_k.
WALL_IDLE_MIN_S = 0.3e-3
#: The wall clock's host lost a period when it began it this share of a period late.
HOST_LOST_SHARE = 0.5
#: Frames already received that the wall clock takes right after COMMAND(k), without
#: waiting: STATUS(k) and what a heartbeat or a fault may have put beside it.
WALL_DRAIN_AFTER_COMMAND_FRAMES = 4
#: Lost ticks remembered (the watchdog asks about the current one).
LOST_TICKS_KEPT = 16
#: Lock-step: host and target spin this long of each wait on uvcan before they block (the
#: reply, and the next tick's frames, come within a few hundred µs; a blocked process's
#: wake-up costs more than that on the development VMs). Off on a single core.
LOCKSTEP_SPIN_S = 2e-3
#: Wall clock: the host spins this long of its wait for the reply before it blocks (the
#: reply comes within a period; its target wakes early and polls by itself). At 1 kHz on
#: the idle 2-core VM: late commands 1.4 % in 10 s and 0.95 % in the bench's 60 s, latency
#: p50 194-196 µs, against 1.7-4.2 % and 272 µs with the host blocking (10 s runs).
WALL_SPIN_BUDGET_S = 1e-3
#: Longest single wait on the bus (s), so the loop re-checks its conditions.
RECV_SLICE_S = 0.05


class Exchange(Protocol):
    """What a clock may ask of the host (see :class:`host.hostloop.Host`)."""

    @property
    def bus(self) -> can.BusABC: ...
    @property
    def period_s(self) -> float: ...
    def deliver_until(self, limit_s: float) -> None: ...
    def next_downlink_due_s(self) -> float | None: ...
    def awaiting_replies(self) -> bool: ...
    def use_wait(self, model: VirtualClock) -> None: ...
    def waiting_pointless(self) -> bool: ...
    def receive_measured(self, msg: can.Message, now_s: float, tick: int,
                         record: TickRecord) -> None: ...
    def receive_modelled(self, msg: can.Message, tick: int, record: TickRecord,
                         model: VirtualClock) -> None: ...
    def warm_up(self) -> int: ...


class Clock(Protocol):
    """What the host and the run ask of a clock."""

    name: str
    overruns: int  # periods the host began more than one period after their time
    #: Frames sent to a stopped (SIGSTOP) target are lost rather than buffered.
    drops_frames_to_stalled_target: ClassVar[bool]
    #: A configured start time (``start_unix_s``) is used rather than the time now.
    keeps_given_start: ClassVar[bool]
    #: The uvcan spin budget of the host's waits (s; 0: block at once); target_options pass
    #: the target its own.
    bus_spin_s: ClassVar[float]
    #: The host writes the last period's row while it waits for the replies (use_wait),
    #: not as the period begins.
    rows_written_while_waiting: ClassVar[bool]

    def target_options(self) -> list[str]:
        """Extra ``dualarm-hil target`` options this clock needs."""

    def babble_processes(self, bus_text: str) -> Babbler | None:
        """Processes for babble faults (None: babble is modelled on the wire)."""

    def warm_up(self, host: Exchange) -> None:
        """Before the first period (after ARM)."""

    def pacing(self) -> AbstractContextManager[None]:
        """Context of the run's loop (wall: no garbage collection)."""

    def begin_period(self, tick: int, idle: Callable[[], None] | None = None) -> None:
        """Wall: wait for t_k, running ``idle`` first when there is time for it (the
        host's log formatting, a little per period). Virtual: nothing."""

    def host_frame_ends_s(self, babblers: Sequence[Babble], t_k_s: float) -> list[float]:
        """Due time of SENSOR, REF_A, REF_B, SYNC from t_k (end of each on the bus)."""

    def before_replies(self, host: Exchange, t_k_s: float) -> None:
        """Deliver what goes out before the replies."""

    def host_lost_period(self, tick: int) -> bool:
        """The host itself began period ``tick`` too late for a reply in time (its own
        scheduling): the watchdog does not count it against the target."""

    def collect_replies(self, host: Exchange, tick: int, record: TickRecord) -> None:
        """Take the target's frames of this period into ``record``."""

    def log_time(self, sim_time_s: float) -> float:
        """Time stamp of a frame in the bus log."""


@dataclass
class VirtualClock:
    """Lock-step clock with modelled arrival times (see :mod:`host.linktiming`).

    | field            | unit | meaning                                          |
    |------------------|------|--------------------------------------------------|
    | timing           | —    | the wire timing of a period's frames             |
    | reply_timeout_s  | s    | wall time to wait for a reply before "missing"   |
    | start_unix_s     | s    | the run's wall-clock start: bus-log time of t = 0 |

    Bus-log stamps are ``start_unix_s`` + simulated time: one time base (Unix time) in
    both clocks, and a converted log shows the run's real date.
    """

    timing: LinkTiming
    reply_timeout_s: float = VIRTUAL_REPLY_TIMEOUT_S
    start_unix_s: float = 0.0
    name: str = "virtual"
    overruns: int = 0  # lock-step never runs behind a schedule
    # A frozen DSP reads nothing; buffered frames would be answered out of lock-step.
    drops_frames_to_stalled_target: ClassVar[bool] = True
    # A given start time is kept: the same seed and start give the same bus-log stamps.
    keeps_given_start: ClassVar[bool] = True
    bus_spin_s: ClassVar[float] = LOCKSTEP_SPIN_S
    # The target computes while the host waits: the row is off the reply-to-SYNC path.
    rows_written_while_waiting: ClassVar[bool] = True

    def target_options(self) -> list[str]:
        return ["--sync-timeout-s", repr(VIRTUAL_TARGET_SYNC_TIMEOUT_S),
                "--spin-us", repr(self.bus_spin_s * 1e6)]

    def babble_processes(self, bus_text: str) -> Babbler | None:
        return None

    def warm_up(self, host: Exchange) -> None:
        return None

    def pacing(self) -> AbstractContextManager[None]:
        return contextlib.nullcontext()

    def begin_period(self, tick: int, idle: Callable[[], None] | None = None) -> None:
        return None  # lock-step: the host formats its logs while it waits (use_wait)

    def host_frame_ends_s(self, babblers: Sequence[Babble], t_k_s: float) -> list[float]:
        return self.timing.host_frame_ends_s(babblers, t_k_s)

    def before_replies(self, host: Exchange, t_k_s: float) -> None:
        """Every host frame of the period goes out (one datagram on uvcan)."""
        with batch_of(host.bus):
            host.deliver_until(t_k_s + host.period_s)

    def host_lost_period(self, tick: int) -> bool:
        return False  # lock-step has no schedule to lose

    def collect_replies(self, host: Exchange, tick: int, record: TickRecord) -> None:
        """Wait until every awaited SYNC(j) has had its real COMMAND(j) and STATUS(j),
        whatever the fault layer then makes of them."""
        host.use_wait(self)  # the target computes now; its timing is modelled, not measured
        deadline = time.perf_counter() + self.reply_timeout_s
        pointless = host.waiting_pointless()  # looked at again after each empty wait
        while host.awaiting_replies() and not pointless:
            left_s = deadline - time.perf_counter()
            if left_s <= 0:
                break
            msg = host.bus.recv(min(left_s, RECV_SLICE_S))
            if msg is not None:
                host.receive_modelled(msg, tick, record, self)
            else:
                pointless = host.waiting_pointless()

    def command_arrival_s(self, sync_end_s: float, compute_s: float,
                          babblers: Sequence[Babble]) -> float:
        """Modelled arrival (simulated s) of the COMMAND answering a SYNC."""
        return self.timing.command_end_s(sync_end_s + compute_s, babblers)

    @property
    def status_wire_s(self) -> float:
        """STATUS ends this long after COMMAND (they are queued together)."""
        return self.timing.status_wire_s

    def log_time(self, sim_time_s: float) -> float:
        return self.start_unix_s + sim_time_s


@dataclass
class _WallDeadline:
    deadline: float

    def remaining_s(self) -> float | None:
        left = self.deadline - time.perf_counter()
        return left if left > 0 else None


@dataclass
class WallClock:
    """Real-time clock: SYNC(k) paced at t0 + k·Ts, arrival measured.

    Simulated time is wall time since t0, so fault delays and windows act in real time.
    Bus-log stamps are Unix time (``time.time()`` at construction + monotonic time since),
    also for the frames before :meth:`start` (ARM): one time base for every frame.
    """

    timing: LinkTiming
    frame_count: int = 4
    name: str = "wall"
    _t0: float = 0.0
    _epoch0: float = 0.0
    overruns: int = 0
    start_unix_s: float = 0.0  # the run's start, recorded; stamps are real time
    _lost_ticks: set[int] = field(default_factory=set)
    # The bus buffers frames for a stopped process; it reads them when it resumes.
    drops_frames_to_stalled_target: ClassVar[bool] = False
    # Stamps are real times: the run starts now.
    keeps_given_start: ClassVar[bool] = False
    bus_spin_s: ClassVar[float] = WALL_SPIN_BUDGET_S  # the host's bus (see target_options)
    # Written before t_k, while the host waits for its time (the reply's wait is measured).
    rows_written_while_waiting: ClassVar[bool] = False

    @property
    def period_s(self) -> float:
        """The control period Ts."""
        return self.timing.config.period_s

    def target_options(self) -> list[str]:
        """The target blocks until shortly before SYNC is due, then polls (no wake-up
        latency on the reply's critical path)."""
        return ["--wake-before-sync-us", repr(WALL_TARGET_WAKE_EARLY_S * 1e6)]

    def babble_processes(self, bus_text: str) -> Babbler | None:
        from dualarm_hil.host.target_proc import Babbler

        return Babbler(bus_text)

    def warm_up(self, host: Exchange) -> None:
        """Untimed exchanges, then a fresh ARM (see :meth:`Host.warm_up`)."""
        host.warm_up()

    def pacing(self) -> AbstractContextManager[None]:
        return _no_gc()

    def __post_init__(self) -> None:
        self._epoch0 = time.time() - time.perf_counter()

    def start(self) -> None:
        """Fix t0: tick k goes out at t0 + k·Ts."""
        self._t0 = time.perf_counter() + 2 * self.period_s

    def begin_period(self, tick: int, idle: Callable[[], None] | None = None) -> None:
        if self._t0 == 0.0:
            self.start()
        t_k = self._t0 + tick * self.period_s
        if idle is not None and t_k - time.perf_counter() > WALL_IDLE_MIN_S:
            idle()
        behind_s = time.perf_counter() - t_k
        if behind_s > self.period_s:
            self.overruns += 1
        if behind_s > HOST_LOST_SHARE * self.period_s:
            self._lost_ticks.add(tick)
            self._lost_ticks.discard(tick - LOST_TICKS_KEPT)
        _sleep_until(t_k)

    def now_s(self) -> float:
        """Simulated time now: wall time since t0."""
        return time.perf_counter() - self._t0

    def host_frame_ends_s(self, babblers: Sequence[Babble], t_k_s: float) -> list[float]:
        return [0.0] * self.frame_count

    def before_replies(self, host: Exchange, t_k_s: float) -> None:
        """The period's frames due now go out together (one datagram on uvcan); delayed
        ones as their time comes, while the replies are taken."""
        with batch_of(host.bus):
            host.deliver_until(self.now_s())

    def host_lost_period(self, tick: int) -> bool:
        """Period ``tick`` began more than half a period after t_k: SYNC(k) went out too
        late for COMMAND(k) to be expected in time."""
        return tick in self._lost_ticks

    def collect_replies(self, host: Exchange, tick: int, record: TickRecord) -> None:
        """Take what arrives until the window closes (shortly before SYNC(k+1)),
        delivering delayed downlink frames as their time comes; stop as soon as
        COMMAND(k) is in and nothing of this period is left to send."""
        window = _WallDeadline(self._t0 + (tick + 1) * self.period_s - WALL_PLANT_MARGIN_S)
        period_end_s = (tick + 1) * self.period_s
        while True:
            host.deliver_until(self.now_s())
            due_s = host.next_downlink_due_s()
            if not record.missing and not (due_s is not None and due_s < period_end_s):
                # COMMAND(k) is in: step the plant now, not at the window's end; STATUS(k),
                # queued with it, is taken now too (its stamp, this period's telemetry).
                self._drain(host, tick, record, WALL_DRAIN_AFTER_COMMAND_FRAMES)
                break
            left_s = window.remaining_s()
            if left_s is None:
                self._drain(host, tick, record)  # behind schedule: take what is there
                break
            wait_s = min(left_s, RECV_SLICE_S)
            if due_s is not None:
                wait_s = min(wait_s, max(0.0, due_s - self.now_s()))
            msg = host.bus.recv(wait_s)
            if msg is not None:
                host.receive_measured(msg, self.now_s(), tick, record)

    def _drain(self, host: Exchange, tick: int, record: TickRecord,
               max_frames: float = math.inf) -> None:
        """Take the frames already received (up to ``max_frames``), without waiting."""
        taken = 0
        while taken < max_frames and (msg := host.bus.recv(0.0)) is not None:
            host.receive_measured(msg, self.now_s(), tick, record)
            taken += 1

    def log_time(self, sim_time_s: float) -> float:
        return self._epoch0 + time.perf_counter()


#: The clocks by name (``clock`` key of a run configuration).
CLOCKS: dict[str, type[VirtualClock] | type[WallClock]] = {
    "virtual": VirtualClock, "wall": WallClock,
}
CLOCK_NAMES = tuple(CLOCKS)


def make_clock(name: str, timing: LinkTiming, start_unix_s: float = 0.0) -> Clock:
    """The clock called ``name`` for a bus with ``timing``, for a run started at
    ``start_unix_s`` (Unix s)."""
    return CLOCKS[name](timing, start_unix_s=start_unix_s)


@contextlib.contextmanager
def _no_gc() -> Iterator[None]:
    """Keep the garbage collector out of a real-time loop (objects so far are frozen)."""
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        gc.enable()
        gc.unfreeze()


def _sleep_until(deadline: float) -> None:
    """Sleep until shortly before ``deadline``, then spin to it."""
    left = deadline - time.perf_counter()
    if left > WALL_SPIN_S:
        time.sleep(left - WALL_SPIN_S)
    while time.perf_counter() < deadline:
        pass

