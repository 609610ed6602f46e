"""The DSP target's interrupt loop: frames in, the controller, COMMAND and STATUS out.

The target is the device under test: it never imports host code and never learns about
faults. It blocks on the bus; every received frame is decoded and checked (CRC, length,
range, tick / alive sequence) and either kept for its tick or rejected and counted by
kind. On SYNC(k), the interrupt, it takes the tick-k SENSOR and REFERENCE frames,
computes, and replies COMMAND(k) and STATUS(k).

States (STATUS.State)::

    DISARMED --ARM--> ARMED --first SYNC--> RUNNING --no SYNC for the timeout--> SAFE
        ^                ^                                                        |
        |                +-------------------------ARM----------------------------+
        +-------------------------DISARM (from any state)

* Every accepted SYNC is answered with COMMAND(k) and STATUS(k), in every state; the
  command is zero unless the state is RUNNING and the tick was computed. So the host always
  sees the state and the counters, and a disarmed or safe target drives nothing.
* ARM: arms from DISARMED or SAFE (and again while ARMED, the host repeating itself); an
  ARM while RUNNING is refused and counted ``refused``. The frame says which controller and
  drive mode to run: one that differs from the target's configuration is refused
  (``refused``) unless the target was built switchable (``make_controller``, then only from
  DISARMED or SAFE); an unknown or unavailable controller, e.g. COMPUTED_TORQUE, is a
  range reject. ``ResetAdaptation``: RESET gives the initial gains, KEEP keeps what was
  learnt. Arming always restarts the velocity estimator and the tick sequence (the host
  may restart its ticks) and unfreezes. DISARM is accepted in every state.
* SYNC timeout (RUNNING only): no SYNC for ``max(sync_timeout_periods · period_s,
  sync_timeout_min_s)`` of wall time (``time.monotonic``) → SAFE: output zero, adaptation
  frozen. The floor (default 0.5 s) keeps a lock-step host, which may run slower than real
  time, from tripping it; give ``sync_timeout_min_s = 0`` for a pure N-period timeout.

Missing, stale and corrupt frames. A SENSOR or REFERENCE frame is kept if it passes the
decoder and its ID's sequence guard (newer tick than the last accepted). On SYNC(k), a kept
frame of tick k is used; one of an older tick is counted ``stale``; none is counted
``missing``. The last good values are then held for at most one period: a held REFERENCE
is the tick k−1 values; a held SENSOR is the tick k−1 counts advanced by their last
difference (so the M-method estimator sees the last velocity, not a false stop). Older
than one period: the tick is not computed (zero command), and the velocity estimator is
restarted so the next computed tick does not see a count jump over several periods.
Only RUNNING (and the first SYNC after ARM) count missing frames.

Malformed or unknown frames never raise: decode errors are counted by kind (STATUS
carries crc, length, unknown, stale, repeated, missing, range, sequence, conflict, auth,
refused); remote and extended-ID frames count as unknown; CAN error frames are counted
apart (``error_frames``, not a frame reject). Counters move within their E2E window
(:mod:`protocol.e2e`). Integrity: a frame of the target's own IDs (COMMAND, STATUS,
HEARTBEAT_TARGET) is somebody else's, a ``conflict``; so is a second, different SENSOR or
REFERENCE frame of a tick (neither is then used for the tick). With a
:class:`~protocol.secoc.SecOc` every received frame's MAC and freshness are verified
(``auth``) and every sent frame is protected.

Cycles. :class:`dsp_target.budget.TickMeter` charges every frame handled since the last
SYNC up to the stage it reached, the interrupt, the controller (when computed) and the
replies; STATUS.DspCycles carries the cycles from the SYNC interrupt to COMMAND queued
(the total without SecOC; with it, every frame but the tick's SYNC is handled in a receive
interrupt of its own and STATUS is signed after COMMAND is queued, so those are off that
path: ``budget.OFF_REPLY_PATH_PARTS``). An overrun (total cycles · cycle_s >
max_share · period_s) is counted; with ``hold_compute`` the reply is held until the SYNC's
arrival plus the modelled time to COMMAND, so an overrun makes it late by the excess.
"""

from __future__ import annotations

import gc
import math
import operator
import os
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field
from typing import Protocol

import can
import numpy as np
import numpy.typing as npt

from dualarm_hil.common.scheduling import apply_scheduling
from dualarm_hil.dsp_target.budget import (
    C80_COSTS,
    DEFAULT_CLOCK,
    CostTable,
    DspClock,
    TickMeter,
    law_options,
)
from dualarm_hil.dsp_target.controller import ControlLaw
from dualarm_hil.paper.parameters import JOINTS_PER_ARM, N_JOINTS, SAMPLING_PERIOD_S
from dualarm_hil.protocol import codec
from dualarm_hil.protocol.codec import (
    ArmCommand,
    ArmFrame,
    DriveMode,
    NodeId,
    ReferenceFrame,
    SensorFrame,
    SyncFrame,
    TargetState,
)
from dualarm_hil.protocol.database import load_database
from dualarm_hil.protocol.e2e import SequenceGuards
from dualarm_hil.protocol.errors import (
    ConflictError,
    MissingError,
    ProtocolError,
    RangeError,
    RefusedError,
    RejectCounters,
    StaleError,
)
from dualarm_hil.protocol.secoc import SecOc
from dualarm_hil.protocol.uvcan import batch_of, set_spin

F32 = np.float32
TICK_MASK = 0xFFFFFFFF
ALIVE_MASK = 0xFF
#: Frames the target takes; anything else that decodes is another node's traffic.
REFERENCE_IDS = (codec.REFERENCE_A_ID, codec.REFERENCE_B_ID)
PERIOD_IDS = (codec.SENSOR_ID, *REFERENCE_IDS)
OTHER_NODES_IDS = frozenset(
    {codec.COMMAND_ID, codec.STATUS_ID, codec.HEARTBEAT_IDS[NodeId.TARGET]}
)
KIND_OF_CONTROLLER = {value: name for name, value in codec.CONTROLLER_KINDS.items()}
DRIVE_OF_MODE = {DriveMode.CURRENT: "current", DriveMode.PWM: "pwm"}
MODE_OF_DRIVE = {name: mode for mode, name in DRIVE_OF_MODE.items()}
#: python-can / FrameError kind → the budget's receive stage.
STAGE_OF_KIND = {
    "unknown": "unknown", "length": "length", "crc": "crc", "range": "range",
    "stale": "stale", "repeated": "repeated", "sequence": "stale", "auth": "auth",
    "conflict": "repeated", "refused": "range",
}
#: States an ARM may arm from (ARMED: the host repeating its ARM until it sees ARMED).
ARMABLE_STATES = (TargetState.DISARMED, TargetState.SAFE, TargetState.ARMED)
#: The float-error context of a tick inside run(), which silences them for the whole loop.
_SILENCED = nullcontext()


class TargetError(Exception):
    """Base of the target's configuration errors."""


class TargetConfigError(TargetError, ValueError):
    """A bad target setting; the message names it and its allowed values."""


class TimeSource(Protocol):
    """Time source of the target (injected so tests can drive it)."""

    def now(self) -> float:
        """Monotonic time, s."""
        ...

    def sleep_until(self, deadline_s: float) -> None:
        """Return at (or just after) ``deadline_s`` of :meth:`now`."""
        ...


class MonotonicClock:
    """``time.monotonic``; :meth:`sleep_until` sleeps, then spins the last 0.3 ms."""

    SPIN_S = 3e-4

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, deadline_s: float) -> None:
        remaining = deadline_s - time.monotonic()
        if remaining > self.SPIN_S:
            time.sleep(remaining - self.SPIN_S)
        while time.monotonic() < deadline_s:
            pass


ControllerFactory = Callable[[str, str], ControlLaw]


@dataclass(frozen=True)
class TargetConfig:
    """Settings of the interrupt loop.

    | field                  | unit | meaning                                            |
    |------------------------|------|----------------------------------------------------|
    | period_s               | s    | control period Ts (budget, timeout)                |
    | sync_timeout_periods   | 1    | periods without SYNC before SAFE                   |
    | sync_timeout_min_s     | s    | floor of the timeout (lock-step hosts are slow)    |
    | hold_compute           | —    | hold replies until the modelled compute time       |
    | max_share              | 1    | share of the period the tick may use               |
    | heartbeat_period_s     | s    | HEARTBEAT_TARGET interval; 0 = none                |
    | structure              | —    | adaptive gain structure (for the cycle model)      |
    | realtime_priority      | 1    | SCHED_FIFO priority of the loop, 1..99; 0 = normal |
    | cpus                   | —    | CPUs the loop may run on; () = any                 |
    | wake_before_sync_s     | s    | block until this long before SYNC is due, then poll |
    | spin_s                 | s    | uvcan: spin this long of each wait before blocking |
    """

    period_s: float = SAMPLING_PERIOD_S
    sync_timeout_periods: int = 5
    sync_timeout_min_s: float = 0.5
    hold_compute: bool = False
    max_share: float = 1.0
    heartbeat_period_s: float = 0.1
    structure: str = "decentralized"
    costs: CostTable = C80_COSTS
    dsp_clock: DspClock = DEFAULT_CLOCK
    realtime_priority: int = 0
    cpus: tuple[int, ...] = ()
    wake_before_sync_s: float = 0.0
    spin_s: float = 0.0

    def __post_init__(self) -> None:
        _positive("period_s", self.period_s)
        _non_negative("wake_before_sync_s", self.wake_before_sync_s)
        _non_negative("spin_s", self.spin_s)
        if not isinstance(self.realtime_priority, int) or not 0 <= self.realtime_priority <= 99:
            raise TargetConfigError(
                f"realtime_priority: {self.realtime_priority!r}; allowed an integer 0..99"
            )
        if not all(isinstance(cpu, int) and cpu >= 0 for cpu in self.cpus):
            raise TargetConfigError(f"cpus: {self.cpus!r}; allowed CPU numbers >= 0")
        if not isinstance(self.sync_timeout_periods, int) or self.sync_timeout_periods < 1:
            raise TargetConfigError(
                f"sync_timeout_periods: {self.sync_timeout_periods!r}; allowed an integer >= 1"
            )
        _non_negative("sync_timeout_min_s", self.sync_timeout_min_s)
        _non_negative("heartbeat_period_s", self.heartbeat_period_s)
        if not (math.isfinite(self.max_share) and 0.0 < self.max_share <= 1.0):
            raise TargetConfigError(f"max_share: {self.max_share!r}; allowed (0, 1]")

    @property
    def sync_timeout_s(self) -> float:
        """Wall time without SYNC that sends a running target to SAFE."""
        return max(self.sync_timeout_periods * self.period_s, self.sync_timeout_min_s)


def _positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise TargetConfigError(f"{name}: {value!r}; allowed a number > 0")


def _non_negative(name: str, value: float) -> None:
    if not (math.isfinite(value) and value >= 0.0):
        raise TargetConfigError(f"{name}: {value!r}; allowed a number >= 0")


@dataclass
class TargetStats:
    """What the target did, for the exit line and tests."""

    syncs: int = 0
    computed: int = 0
    held_sensor: int = 0
    held_reference: int = 0
    not_computed: int = 0
    overruns: int = 0
    error_frames: int = 0
    ignored_frames: int = 0
    last_cycles: int = 0
    timeouts: int = 0
    non_finite_commands: int = 0
    tx_failed: int = 0
    rejects: RejectCounters = field(default_factory=RejectCounters)


@dataclass
class _Held:
    """Last good values of one per-period frame and their tick."""

    tick: int | None = None
    frame: SensorFrame | ReferenceFrame | None = None
    #: SENSOR only: the frame of the tick before ``frame``'s (its last count difference is
    #: taken from the two only when a held value needs it)
    previous: SensorFrame | None = None


class Target:
    """The interrupt loop on any python-can bus, with a controller and a clock handed in.

    :meth:`handle` processes one received message; :meth:`poll` applies the SYNC timeout
    and the heartbeat; :meth:`run` loops over both until ``stop()`` is true.
    """

    def __init__(
        self,
        bus: can.BusABC,
        controller: ControlLaw,
        config: TargetConfig | None = None,
        clock: TimeSource | None = None,
        make_controller: ControllerFactory | None = None,
        log: Callable[[str], None] | None = None,
        secoc: SecOc | None = None,
    ) -> None:
        self.bus = bus
        self.log = log or _log_to_stderr
        self.clock: TimeSource = clock or MonotonicClock()
        self._last_sync_s: float | None = None
        self._next_heartbeat_s = self.clock.now()
        self.state = TargetState.DISARMED
        self.config = config or TargetConfig()
        self.controller = controller
        self._make_controller = make_controller
        self._secoc = secoc
        self._last_accepted: dict[int, SensorFrame | ReferenceFrame] = {}
        self._set_drive_mode(controller.output.drive_mode)
        self.stats = TargetStats()
        self.meter = TickMeter(
            controller.kind, self.config.structure, self.drive_mode, N_JOINTS,
            self.config.costs, self.config.dsp_clock, law_options(controller.gains),
            auth=secoc is not None,
        )
        self._guards = SequenceGuards(codec.COUNTER_WIDTH_BITS)
        #: The guards of the sequenced IDs, looked up once (each is reset in place).
        self._guard_of = {frame_id: self._guards.guard(frame_id)
                          for frame_id in (codec.SYNC_ID, codec.ARM_ID, *PERIOD_IDS)}
        self._pending: dict[int, SensorFrame | ReferenceFrame] = {}
        self._held = {frame_id: _Held() for frame_id in PERIOD_IDS}
        self._heartbeat_alive = 0
        self._status_counts: tuple[int, ...] | None = None  # STATUS's counters, until a reject
        self._zero = np.zeros(N_JOINTS, dtype=F32)
        self._names = {m.frame_id: m.name for m in load_database().messages}
        self._float_errors_silenced = False
        self._after_reply: Callable[[], None] | None = None
        self._prepared: dict[int, can.Message] = {}

    @property
    def config(self) -> TargetConfig:
        return self._config

    @config.setter
    def config(self, config: TargetConfig) -> None:
        """The settings, and what the loop derives from them once (per tick it only reads)."""
        self._config = config
        self._sync_timeout_s = config.sync_timeout_s
        self._max_tick_s = config.max_share * config.period_s
        self._refresh_poll_due()

    def _set_drive_mode(self, drive_mode: str) -> None:
        """The drive of the controller, and COMMAND's mode and clip range for it."""
        self.drive_mode = drive_mode
        self._command_mode = MODE_OF_DRIVE[drive_mode]
        low, high = codec.COMMAND_RANGE[self._command_mode]
        self._command_low, self._command_high = F32(low), F32(high)
        self._command_buffer = np.zeros(N_JOINTS, dtype=F32)

    @property
    def rejects(self) -> RejectCounters:
        return self.stats.rejects

    def _count(self, error: ProtocolError) -> None:
        """Count a reject (the only way the target's counters change: STATUS's tuple of
        them is built again only after one)."""
        self.stats.rejects.count(error)
        self._status_counts = None

    # ------------------------------------------------------------------ the loop
    def run(self, stop: Callable[[], bool], poll_s: float = 0.05) -> None:
        """Receive and handle frames until ``stop()`` returns true (checked every poll_s).

        Real-time measures for the loop (each undone on return): the scheduling of
        ``config.realtime_priority`` / ``config.cpus`` when permitted (one line in the log
        either way); the garbage collector frozen and off, a young collection run right
        after a reply when due (the target is idle until the next tick's frames); float
        warnings of a diverging law silenced once for the loop instead of per tick. The bus
        keeps the uvcan spin budget ``config.spin_s`` (no-op on other buses).
        """
        with _scheduling(self.config.realtime_priority, self.config.cpus, self.log), \
                _collector_off() as collect_when_due, np.errstate(all="ignore"):
            self._float_errors_silenced = True
            self._after_reply = collect_when_due
            set_spin(self.bus, self.config.spin_s)
            receive = self._receive_waking_early if self.config.wake_before_sync_s else (
                self.bus.recv)
            now = self.clock.now
            try:
                while not stop():
                    now_s = now()
                    if now_s >= self._poll_due_s:
                        self.poll()
                    message = receive(max(min(poll_s, self._poll_due_s - now_s), 0.0))
                    if message is not None:
                        self.handle(message)
            finally:
                self._float_errors_silenced = False
                self._after_reply = None

    def _receive_waking_early(self, timeout_s: float) -> can.Message | None:
        """Block until ``wake_before_sync_s`` before the next SYNC is due, then poll the
        bus (no wake-up latency when it comes) until a period after it is due."""
        if self.state != TargetState.RUNNING or self._last_sync_s is None:
            return self.bus.recv(timeout_s)
        due_s = self._last_sync_s + self.config.period_s
        now = self.clock.now()
        wake_s = due_s - self.config.wake_before_sync_s
        if now < wake_s:
            message = self.bus.recv(min(timeout_s, wake_s - now))
            if message is not None or self.clock.now() < wake_s:
                return message
        give_up_s = due_s + self.config.period_s
        if now >= give_up_s:  # the host is late: wait as usual
            return self.bus.recv(timeout_s)
        recv = self.bus.recv
        give_up_s = min(give_up_s, now + timeout_s)
        while self.clock.now() < give_up_s:
            message = recv(0.0)
            if message is not None:
                return message
        return None

    def _refresh_poll_due(self) -> None:
        """The earliest time :meth:`poll` can have something to do: the heartbeat or the
        SYNC timeout of a running target (before it, the loop does not call it)."""
        due_s = math.inf
        if self._config.heartbeat_period_s > 0.0:
            due_s = self._next_heartbeat_s
        if self.state == TargetState.RUNNING and self._last_sync_s is not None:
            due_s = min(due_s, self._last_sync_s + self._sync_timeout_s)
        self._poll_due_s = due_s

    def poll(self) -> None:
        """Apply the SYNC timeout and send the heartbeat when due."""
        now = self.clock.now()
        if (
            self.state == TargetState.RUNNING and self._last_sync_s is not None
            and now - self._last_sync_s > self._sync_timeout_s
        ):
            self._enter_safe()
        if self.config.heartbeat_period_s > 0.0 and now >= self._next_heartbeat_s:
            self._send(codec.encode_heartbeat(self._heartbeat_alive, NodeId.TARGET, self.state))
            self._heartbeat_alive = (self._heartbeat_alive + 1) & ALIVE_MASK
            self._next_heartbeat_s = max(self._next_heartbeat_s + self.config.heartbeat_period_s,
                                         now)
        self._refresh_poll_due()

    def _enter_safe(self) -> None:
        self.state = TargetState.SAFE
        self.controller.freeze(True)
        self.stats.timeouts += 1

    # ------------------------------------------------------------------ one frame
    def handle(self, message: can.Message) -> None:
        """Process one received message; never raises for bad frame content."""
        if message.is_error_frame:
            self.stats.error_frames += 1
            return
        frame_id = message.arbitration_id
        name = self._names.get(frame_id) if not message.is_extended_id else None
        length = len(message.data)
        try:
            frame = codec.decode_message(message)
            if self._secoc is not None:
                self._secoc.verify(frame_id, message.data)
            if frame_id in OTHER_NODES_IDS:
                self.stats.ignored_frames += 1
                raise ConflictError(f"{name} is this target's own ID: another sender")
            self._accept(frame_id, frame)
        except ProtocolError as error:
            self._reject(error, name, length)
            return
        self.meter.frame_in(name, length, "accepted")
        if isinstance(frame, SyncFrame):
            self._on_sync(frame.tick)

    def _reject(self, error: ProtocolError, name: str | None, length: int) -> None:
        self._count(error)
        stage = STAGE_OF_KIND.get(error.kind, "unknown")
        self.meter.frame_in(name if stage != "unknown" else None, length, stage)

    def _accept(self, frame_id: int, frame: codec.Frame) -> None:
        """Sequence check and bookkeeping of a decoded frame (raises to reject it)."""
        if isinstance(frame, (SensorFrame, ReferenceFrame)):  # the most frequent first
            self._check_conflict(frame_id, frame)
            self._guard_of[frame_id].accept(frame.tick)
            self._pending[frame_id] = self._last_accepted[frame_id] = frame
        elif isinstance(frame, SyncFrame):
            self._guard_of[frame_id].accept(frame.tick)
        elif isinstance(frame, ArmFrame):
            self._check_arm(frame)
            self._guard_of[frame_id].accept(frame.alive)
            self._on_arm(frame)
        # HEARTBEAT_HOST: accepted without a sequence check (a restarted host restarts it)

    def _check_conflict(self, frame_id: int, frame: SensorFrame | ReferenceFrame) -> None:
        """A second, different frame of the last accepted tick: two senders. Neither is
        used (the pending one is dropped: the tick is not computed from a forgery)."""
        last = self._last_accepted.get(frame_id)
        if last is not None and last.tick == frame.tick and last != frame:
            self._pending.pop(frame_id, None)
            raise ConflictError(f"two different 0x{frame_id:03X} frames of tick {frame.tick}")

    # ------------------------------------------------------------------ ARM
    def _check_arm(self, frame: ArmFrame) -> None:
        if frame.command != ArmCommand.ARM:
            return
        kind = KIND_OF_CONTROLLER.get(frame.controller)
        if kind is None:
            raise RangeError(
                f"ARM.Controller = {frame.controller.name}: this target runs "
                + ", ".join(c.name for c in KIND_OF_CONTROLLER)
            )
        if self.state not in ARMABLE_STATES:
            raise RefusedError(f"ARM while {self.state.name}: allowed from DISARMED or SAFE")
        drive = DRIVE_OF_MODE[frame.drive_mode]
        if (kind, drive) == (self.controller.kind, self.drive_mode):
            return
        if not self._make_controller:
            raise RefusedError(
                f"ARM asks for {kind}/{drive}; this target was started with "
                f"{self.controller.kind}/{self.drive_mode} and cannot switch"
            )
        if self.state == TargetState.ARMED:
            raise RefusedError(f"ARM asks for {kind}/{drive} while ARMED: disarm first")

    def _on_arm(self, frame: ArmFrame) -> None:
        if frame.command == ArmCommand.DISARM:
            self.state = TargetState.DISARMED
            self.controller.freeze(True)
            return
        kind = KIND_OF_CONTROLLER[frame.controller]
        drive = DRIVE_OF_MODE[frame.drive_mode]
        if (kind, drive) != (self.controller.kind, self.drive_mode) and self._make_controller:
            self.controller = self._make_controller(kind, drive)
            self._set_drive_mode(drive)
            self.meter.configure(kind, self.config.structure, drive,
                                 law_options(self.controller.gains))
        elif frame.reset_adaptation:
            self.controller.reset()
        self.controller.estimator.reset()
        self.controller.freeze(False)
        self._restart_sequence()
        self.state = TargetState.ARMED

    def _restart_sequence(self) -> None:
        for frame_id in (codec.SYNC_ID, *PERIOD_IDS):
            self._guard_of[frame_id].reset()
        self._pending.clear()
        for held in self._held.values():
            held.tick, held.frame, held.previous = None, None, None
        self._last_accepted.clear()

    # ------------------------------------------------------------------ SYNC
    def _on_sync(self, tick: int) -> None:
        arrival_s = self.clock.now()
        self._last_sync_s = arrival_s
        self.stats.syncs += 1
        if self.state == TargetState.ARMED:
            self.state = TargetState.RUNNING
        self._refresh_poll_due()
        command, saturated, computed = self._zero, 0, False
        if self.state == TargetState.RUNNING:
            inputs = self._tick_inputs(tick)
            if inputs is None:
                self.stats.not_computed += 1
                self.controller.estimator.reset()
            else:
                command, saturated = self._compute(*inputs)
                computed = True
        else:
            self._pending.clear()
        cycles = self.meter.tick(computed, saturated)
        self.stats.last_cycles = cycles.cycles
        config = self._config  # overrun_s(...) > 0, without re-checking the validated config
        if config.dsp_clock.time_s(cycles.cycles) > self._max_tick_s:
            self.stats.overruns += 1
        if config.hold_compute:
            self.clock.sleep_until(arrival_s + cycles.reply_time_s)
        self._reply(tick, command, cycles.reply_cycles)
        if self._after_reply is not None:
            self._after_reply()

    def _tick_inputs(
        self, tick: int
    ) -> tuple[tuple[int, ...], npt.NDArray[np.float32], npt.NDArray[np.float32],
               npt.NDArray[np.float32]] | None:
        """Counts and reference of tick k (fresh or held one period), or None."""
        take = self._take  # each one counts its own missing or stale frame
        sensor, first, second = (take(codec.SENSOR_ID, tick), take(REFERENCE_IDS[0], tick),
                                 take(REFERENCE_IDS[1], tick))
        if sensor is None or first is None or second is None:
            return None
        assert isinstance(sensor, SensorFrame)
        q_r, qd_r, qdd_r = _reference_rows([first, second])  # type: ignore[list-item]
        return sensor.counts, q_r, qd_r, qdd_r

    def _take(self, frame_id: int, tick: int) -> SensorFrame | ReferenceFrame | None:
        """The frame of ``frame_id`` for ``tick``: received, else held for one period."""
        held = self._held[frame_id]
        frame = self._pending.get(frame_id)
        if frame is not None and frame.tick == tick:
            del self._pending[frame_id]
            self._remember(frame_id, held, frame)
            return frame
        if frame is not None and _older(frame.tick, tick):
            del self._pending[frame_id]
            self._count(StaleError(f"0x{frame_id:03X} of tick {frame.tick} at {tick}"))
        else:
            self._count(MissingError(f"0x{frame_id:03X} of tick {tick}"))
        if held.frame is None or held.tick is None or (tick - held.tick) & TICK_MASK != 1:
            return None
        return self._hold(frame_id, held, tick)

    def _remember(
        self, frame_id: int, held: _Held, frame: SensorFrame | ReferenceFrame
    ) -> None:
        if frame_id == codec.SENSOR_ID:
            previous = held.frame
            consecutive = held.tick is not None and (frame.tick - held.tick) & TICK_MASK == 1
            held.previous = (previous if consecutive and isinstance(previous, SensorFrame)
                             else None)
        held.tick, held.frame = frame.tick, frame

    def _hold(self, frame_id: int, held: _Held, tick: int) -> SensorFrame | ReferenceFrame:
        frame = held.frame
        assert frame is not None
        if isinstance(frame, SensorFrame):
            self.stats.held_sensor += 1
            previous = held.previous
            delta = (map(operator.sub, frame.counts, previous.counts) if previous is not None
                     else (0,) * N_JOINTS)
            frame = SensorFrame(tick, tuple(c + d for c, d in zip(frame.counts, delta,
                                                                  strict=True)))
        else:
            self.stats.held_reference += 1
            frame = frame._replace(tick=tick)
        # a held value is good for one period only: it is not remembered as fresh
        held.tick, held.frame, held.previous = None, None, None
        return frame

    def _compute(
        self, counts: tuple[int, ...], q_r: npt.NDArray[np.float32],
        qd_r: npt.NDArray[np.float32], qdd_r: npt.NDArray[np.float32],
    ) -> tuple[npt.NDArray[np.float32], int]:
        # a diverging gain set gives inf/NaN (see below); run() holds np.errstate(all="ignore")
        with _SILENCED if self._float_errors_silenced else np.errstate(all="ignore"):
            out = self.controller.step(counts, q_r, qd_r, qdd_r)
            # a finite sum means finite values; else (or an overflowing sum) look at each
            all_finite = math.isfinite(np.add.reduce(out.command))
        self.stats.computed += 1
        command = out.command
        if not all_finite:
            finite = np.isfinite(command)
            if not finite.all():
                self.stats.non_finite_commands += 1
                command = np.where(finite, command, F32(0.0)).astype(F32)
        return command, int(np.count_nonzero(out.saturated))

    def _reply(self, tick: int, command: npt.NDArray[np.float32], cycles: int) -> None:
        clipped = self._command_buffer  # command is finite: max then min is the clip
        np.maximum(command, self._command_low, out=clipped)
        np.minimum(clipped, self._command_high, out=clipped)
        counts = self._status_counts
        if counts is None:
            counts = self._status_counts = self.rejects.status_counts()
        with batch_of(self.bus):  # uvcan: COMMAND and STATUS in one wake-up of the host
            self._send(codec.encode_command(tick, self._command_mode, clipped.tolist()))
            self._send(codec.encode_status(tick, min(cycles, TICK_MASK), self.state, counts))

    def _send(self, encoded: codec.Encoded) -> None:
        """Send through a message prepared once per ID (the bus encodes it at once)."""
        if self._secoc is not None:
            encoded = self._secoc.protect(encoded)
        can_id, data = encoded
        message = self._prepared.get(can_id)
        if message is None:
            message = self._prepared[can_id] = codec.to_can_message(encoded)
        else:
            message.data, message.dlc = bytearray(data), len(data)
        try:
            self.bus.send(message)
        except can.CanError:  # a full or closed bus drops it, as a controller's TX overflow
            self.stats.tx_failed += 1


def _reference_rows(
    references: list[ReferenceFrame],
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """q_r, q̇_r, q̈_r of the 8 joints from the per-arm REFERENCE frames, in float32."""
    first, second = references
    if second.first_joint < first.first_joint:  # sorted by first joint
        first, second = second, first
    if first.first_joint == 0 and second.first_joint == JOINTS_PER_ARM == N_JOINTS // 2:
        rows = np.array((first.q_rad + second.q_rad, first.qd_rad_s + second.qd_rad_s,
                         first.qdd_rad_s2 + second.qdd_rad_s2), dtype=F32)
        return rows[0], rows[1], rows[2]
    rows = np.zeros((3, N_JOINTS), dtype=F32)
    for reference in references:
        arm = slice(reference.first_joint, reference.first_joint + JOINTS_PER_ARM)
        rows[0, arm], rows[1, arm], rows[2, arm] = (
            reference.q_rad, reference.qd_rad_s, reference.qdd_rad_s2
        )
    return rows[0], rows[1], rows[2]


def _log_to_stderr(line: str) -> None:
    print(f"dualarm-hil target: {line}", file=sys.stderr, flush=True)


@contextmanager
def _collector_off() -> Iterator[Callable[[], None]]:
    """The cyclic garbage collector frozen (what exists now is never scanned again) and
    disabled; yields ``collect_when_due()``, which runs the collection the collector would
    have run by now (the oldest generation whose count passed its threshold), if any."""
    was_enabled = gc.isenabled()
    gc.collect()
    gc.freeze()
    gc.disable()
    thresholds = gc.get_threshold()

    def collect_when_due() -> None:
        counts = gc.get_count()
        if counts[0] < thresholds[0]:
            return
        generation = 0
        while generation < 2 and counts[generation + 1] + 1 >= thresholds[generation + 1]:
            generation += 1
        gc.collect(generation)

    try:
        yield collect_when_due
    finally:
        gc.unfreeze()
        if was_enabled:
            gc.enable()


@contextmanager
def _scheduling(priority: int, cpus: Sequence[int], log: Callable[[str], None]) -> Iterator[None]:
    """:func:`apply_scheduling` for the block; the previous scheduling restored after it."""
    if not priority and not cpus:
        yield
        return
    previous_affinity = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    previous_policy = os.sched_getscheduler(0) if hasattr(os, "sched_getscheduler") else None
    previous_param = os.sched_getparam(0) if hasattr(os, "sched_getparam") else None
    for note in apply_scheduling(priority, cpus):
        log(note)
    try:
        yield
    finally:
        try:
            if previous_policy is not None and previous_param is not None:
                os.sched_setscheduler(0, previous_policy, previous_param)
            if previous_affinity is not None:
                os.sched_setaffinity(0, previous_affinity)
        except OSError:
            pass


def _older(tick: int, than: int) -> bool:
    """True when ``tick`` precedes ``than`` (32-bit wraparound)."""
    return (than - tick) & TICK_MASK < 1 << 31 and tick != than

