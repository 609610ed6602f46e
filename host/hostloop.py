"""The host of the bench: plant, drives, resolvers, command generator, the fault
layer, the watchdog, and the exchange of each control period with the DSP target.

Period k (Ts = ``period_s``, simulated time t_k = k·Ts):

1. fault actions due at t_k (stall, crash, sensor, payload) are applied;
2. the resolvers are sampled, SENSOR(k), REFERENCE_A/B(k), then SYNC(k) are queued
   for the downlink with their due times (the bus timing model in the virtual
   clock, now in the wall clock), passing through the fault layer (delay, drop,
   corruption, bus-off);
3. queued frames are put on the bus in due order — in the virtual clock every
   frame due before t_{k+1}, in the wall clock each when its time comes;
4. the target's replies are taken (rejecting corrupt, stale and unknown frames,
   counted by kind): in the virtual clock the host waits (lock-step) for COMMAND(j)
   and STATUS(j) of every SYNC(j) it delivered; the arrival time of COMMAND(j) is
   the end of SYNC(j) + the target's modelled compute time (from STATUS) + the
   wire time of COMMAND (+ uplink fault delay); in the wall clock it is measured;
5. the plant runs from t_k to t_{k+1} in segments cut at every command arrival
   (:mod:`host.stepping`): a command acts from its exact arrival instant; one arriving
   after SYNC(k+1) is late, one that never does is missing (:mod:`host.outcomes`);
6. the watchdog trips after ``watchdog_periods`` periods without a new valid
   command: drives off, brakes on, the target disarmed, the cause recorded. With
   recovery on, the host re-arms the target every ``rearm_interval_periods`` and,
   once it answers again, resumes tracking through a smooth re-entry trajectory.
"""

from __future__ import annotations

import contextlib
import heapq
import itertools
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import can
import numpy as np
from numpy.typing import NDArray

from dualarm_hil.host.actuation import Brakes, CommandSchedule, PendingCommand
from dualarm_hil.host.buslog import BusLog
from dualarm_hil.host.clocks import Clock, VirtualClock
from dualarm_hil.host.drives import Drive
from dualarm_hil.host.faults import Action, Babble, FaultInjector
from dualarm_hil.host.integrity import HOST_IDS, HostIntegrity, frame_tick
from dualarm_hil.host.outcomes import CommandOutcomes
from dualarm_hil.host.rundir import ErrorStats
from dualarm_hil.host.stepping import PlantStepper
from dualarm_hil.host.telemetry import TelemetryWriter
from dualarm_hil.host.trajectories import Reference, Trajectory, smoothstep
from dualarm_hil.host.watchdog import Watchdog
from dualarm_hil.paper.parameters import DSP_CYCLE_S, N_JOINTS
from dualarm_hil.protocol import codec
from dualarm_hil.protocol.codec import (
    ArmCommand,
    CommandFrame,
    Controller,
    DriveMode,
    HeartbeatFrame,
    StatusFrame,
    TargetState,
)
from dualarm_hil.protocol.errors import ProtocolError, RejectCounters

if TYPE_CHECKING:
    from dualarm_hil.host.plant import DualArmPlant

Vector = NDArray[np.float64]

TARGET_FRAME_IDS = frozenset({codec.COMMAND_ID, codec.STATUS_ID,
                              codec.HEARTBEAT_IDS[codec.NodeId.TARGET]})
RUNNING_STATES = (TargetState.ARMED, TargetState.RUNNING)
#: Periods in a row the host itself may lose (wall clock) before it enters the safe state
#: with the cause "host overrun" (the target is not blamed, the arm is not left unattended);
#: a watchdog opened wider than this (``watchdog_periods``) widens it too.
HOST_OVERRUN_LIMIT_PERIODS = 100
#: A log chunk that would fill within this many periods is written while the host waits.
WAIT_FLUSH_HEADROOM_ROWS = 4
#: Telemetry rows the wall clock's host formats in its idle time before a period.
IDLE_FLUSH_ROWS = 4
#: Frames the bus log gets per period (4 down, 2 up).
FRAMES_PER_PERIOD = 6


class TargetNotResponding(RuntimeError):
    """The target did not answer the ARM frame in time."""


class TargetControl(Protocol):
    """What the fault layer may do to the target process (see host.target_proc)."""

    def alive(self) -> bool: ...
    def pause(self) -> None: ...
    def resume(self) -> None: ...
    def kill(self) -> None: ...
    def restart(self) -> None: ...


@dataclass
class Recovery:
    """Recovery from the safe state (scenario keys ``recover``, ``recover_reset_adaptation``,
    ``reentry_s``, ``rearm_interval_periods``)."""

    enabled: bool = False
    reset_adaptation: bool = False
    reentry_s: float = 0.5
    rearm_interval_periods: int = 10


@dataclass
class HostCounters:
    """What the host counts over a run."""

    late_commands: int = 0
    commands_received: int = 0
    host_overrun_periods: int = 0  # periods the host itself lost (not the target's fault)
    idle_commands: int = 0
    foreign_frames: int = 0
    stall_dropped_frames: int = 0
    rejects: RejectCounters = field(default_factory=RejectCounters)
    dsp_cycles_max: int = 0
    target_rejects: dict[str, int] = field(default_factory=dict)
    target_state: int = -1


@dataclass
class TickRecord:
    """What one period leaves in the telemetry (see :mod:`host.telemetry`)."""

    latency_s: float = float("nan")
    late: bool = False
    missing: bool = True
    dsp_cycles: int = 0


@dataclass(frozen=True)
class _PeriodRow:
    """What one period leaves for its telemetry row and the error statistics, taken as it
    ends (the arrays are replaced, never mutated, by the plant, schedule and drives)."""

    tick: int
    t_k: float
    state: Any
    counts: NDArray[np.int64]
    ref: Reference
    record: TickRecord
    in_effect: Vector
    current_a: Vector
    target_state: int
    tripped: bool


@dataclass
class _Reentry:
    start_s: float
    q_start_rad: Vector


@dataclass
class Machine:
    """The simulated robot the host runs: plant, drives and resolvers."""

    plant: DualArmPlant
    drive: Drive
    resolvers: Any


@dataclass
class ControlPlan:
    """What the host asks of the target: the trajectory, period, control law, drive
    mode, and the safe-state rules (watchdog, recovery)."""

    trajectory: Trajectory
    period_s: float
    controller: Controller
    drive_mode: DriveMode
    watchdog_periods: int = 3
    recovery: Recovery = field(default_factory=Recovery)
    #: The summary's error and current figures count from this time on (the settle hold
    #: before the trajectory is not scored).
    scored_from_s: float = 0.0


@dataclass
class FaultLayer:
    """The fault injector and what its faults act on (the target process, babblers)."""

    injector: FaultInjector = field(default_factory=lambda: FaultInjector([]))
    target: TargetControl | None = None
    babbler: Callable[[Babble, bool], None] | None = None


@dataclass
class Recorder:
    """Where a run's periods and frames are written (None: not recorded)."""

    telemetry: TelemetryWriter | None = None
    bus_log: BusLog | None = None

    def close(self) -> None:
        """Flush and close both logs."""
        for log in (self.telemetry, self.bus_log):
            if log is not None:
                log.close()


class Host:
    """One host: handed its machine, bus, clock, control plan, fault layer and recorder."""

    def __init__(self, machine: Machine, bus: can.BusABC, clock: Clock, plan: ControlPlan,
                 faults: FaultLayer | None = None, recorder: Recorder | None = None,
                 integrity: Callable[[RejectCounters], HostIntegrity] | None = None) -> None:
        faults = faults or FaultLayer()
        self.recorder = recorder or Recorder()
        self.plant, self.drive, self.resolvers = machine.plant, machine.drive, machine.resolvers
        self.trajectory = plan.trajectory
        self._bus = bus
        self.clock = clock
        self._period_s = plan.period_s
        self.substeps = self.plant.config.substeps
        self.substep_s = plan.period_s / self.substeps
        self.drive_mode = plan.drive_mode
        self.controller = plan.controller
        self.watchdog = Watchdog(plan.watchdog_periods)
        self.recovery = plan.recovery
        self._scored_from_s = plan.scored_from_s - 1e-12
        self.faults = faults.injector
        self.target = faults.target
        self.babbler = faults.babbler
        self.telemetry = self.recorder.telemetry
        self.bus_log = self.recorder.bus_log
        self.counters = HostCounters()
        self.stats = ErrorStats(N_JOINTS)
        self.schedule = CommandSchedule(N_JOINTS)
        self.stepper = PlantStepper(self.plant, self.drive, self.schedule, plan.period_s,
                                    self.substeps)
        self.outcomes = CommandOutcomes(plan.period_s)
        self.loop_wall_s = 0.0  # wall time inside run_tick (the tick loop alone)
        self._host_lost_streak = 0
        self._last_down_due_s = -1.0  # per-sender order: a frame never overtakes the last
        self._last_up_arrival_s = -1.0
        self.brakes = Brakes(inertia_kgm2=np.ones(N_JOINTS))
        self.integrity = (integrity or (lambda rejects: HostIntegrity(rejects, plan.drive_mode)))(
            self.counters.rejects)
        self.safe_events: list[dict[str, Any]] = []
        self.tick = 0
        self._alive = 0
        self._order = itertools.count()
        self._downlink: list[tuple[float, int, can.Message, bool]] = []
        self._awaiting: dict[int, float] = {}  # SYNC tick -> its end on the bus (sim s)
        # tick -> ID -> the real frame and its decoding
        self._replies: dict[int, dict[int, tuple[can.Message, codec.Frame]]] = {}
        self._last_synced = -1
        self._last_cycles = 0
        self._last_status_state: TargetState | None = None
        self._last_counts: NDArray[np.int64] | None = None
        self._paused = False
        self._reentry: _Reentry | None = None
        self._next_tick: _TickFrames | None = None  # the next tick's sample, see use_wait
        self._rearm_tick: int | None = None
        self._missing_in_streak = False
        self._idle_state: TargetState | None = None
        self._row_due: _PeriodRow | None = None  # the last period's telemetry, see use_wait

    @property
    def bus(self) -> can.BusABC:
        """The bus to the target."""
        return self._bus

    @property
    def period_s(self) -> float:
        """The control period Ts."""
        return self._period_s

    # ------------------------------------------------------------------ target
    def target_alive(self) -> bool:
        """True while the target process runs (always, for a target started by hand)."""
        return self.target is None or self.target.alive()

    def waiting_pointless(self) -> bool:
        """No reply can come: the target is stopped or dead."""
        return self._paused or not self.target_alive()

    def arm_target(self, timeout_s: float = 15.0, reset_adaptation: bool = True) -> None:
        """Send ARM until the target reports ARMED (in STATUS or its heartbeat)."""
        deadline = time.monotonic() + timeout_s
        next_send = 0.0
        while time.monotonic() < deadline:
            if not self.target_alive():
                raise TargetNotResponding("the target process exited before it was armed")
            now = time.monotonic()
            if now >= next_send:
                self._put_on_bus(self._message(self._arm_frame(ArmCommand.ARM, reset_adaptation)),
                                 self.tick * self.period_s)
                next_send = now + 0.2
            msg = self.bus.recv(0.05)
            if msg is None:
                continue
            frame = self._decode(msg)
            if isinstance(frame, (StatusFrame, HeartbeatFrame)) and frame.state in RUNNING_STATES:
                self.integrity.reset()
                return
        raise TargetNotResponding(f"the target did not report ARMED within {timeout_s:g} s")

    def warm_up(self, periods: int = 200, timeout_s: float = 0.2) -> int:
        """Untimed exchanges before a wall-clock run, then a fresh ARM: the target's first
        ticks (cold caches, first numpy calls) are slow and would count as late. The
        plant does not move; nothing is logged. Returns the replies received."""
        state = self.plant.state
        counts = self.resolvers.counts(state.q_rad)
        ref = self.trajectory.sample(0.0)
        replies = 0
        for tick in range(-periods & 0xFFFFFFFF, 1 << 32):  # ticks before 0 (mod 2^32):
            # the run's tick 0 is newer than all of them (E2E counters, SecOC freshness)
            for encoded in (codec.encode_sensor(tick, counts.tolist()),
                            *codec.encode_references(tick, ref.q_rad.tolist(),
                                                     ref.qd_rad_s.tolist(),
                                                     ref.qdd_rad_s2.tolist()),
                            codec.encode_sync(tick)):
                self.bus.send(self._message(encoded))
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                msg = self.bus.recv(timeout_s)
                if msg is not None and msg.arbitration_id == codec.STATUS_ID:
                    replies += 1
                    break
        self.disarm_target()  # a RUNNING target refuses ARM
        self.arm_target(reset_adaptation=True)
        return replies

    def disarm_target(self) -> None:
        """Tell the target to stop (best effort, bypassing the fault layer)."""
        with contextlib.suppress(can.CanError):
            self._put_on_bus(self._message(self._arm_frame(ArmCommand.DISARM, False)),
                             self.tick * self.period_s)

    def _arm_frame(self, command: ArmCommand, reset_adaptation: bool) -> codec.Encoded:
        self._alive = (self._alive + 1) % (1 << codec.COUNTER_WIDTH_BITS[codec.ARM_ID])
        return codec.encode_arm(self._alive, command, self.controller, reset_adaptation,
                                self.drive_mode)

    # ------------------------------------------------------------------ frames
    def _message(self, encoded: codec.Encoded) -> can.Message:
        encoded = self.integrity.protect(encoded)
        return can.Message(arbitration_id=encoded[0], data=encoded[1], is_fd=True,
                           bitrate_switch=True, is_extended_id=False)

    def _put_on_bus(self, msg: can.Message, t_s: float) -> None:
        self.bus.send(msg)
        self.integrity.sent(msg)
        if self.bus_log is not None:
            self.bus_log.write(msg, self.clock.log_time(t_s))

    def _queue_down(self, encoded: codec.Encoded, due_s: float) -> None:
        """A host frame, through the fault layer, into the downlink queue."""
        verdict = self.faults.frame("down", self._message(encoded), due_s)
        if verdict.message is None:
            return
        due_s += verdict.delay_s
        if not verdict.reorder:  # one sender's frames leave in order (a CAN TX queue)
            due_s = self._last_down_due_s = max(due_s, self._last_down_due_s)
        heapq.heappush(self._downlink, (due_s, next(self._order), verdict.message,
                                        verdict.corrupted))

    def deliver_until(self, limit_s: float) -> None:
        """Put every queued frame due before ``limit_s`` on the bus, in due order."""
        while self._downlink and self._downlink[0][0] < limit_s:
            due_s, _, msg, corrupted = heapq.heappop(self._downlink)
            if self._paused and self.clock.drops_frames_to_stalled_target:
                self.counters.stall_dropped_frames += 1  # a frozen DSP reads nothing
                continue
            self._put_on_bus(msg, due_s)
            if msg.arbitration_id == codec.SYNC_ID and not corrupted:
                self._note_sync(msg, due_s)

    def _note_sync(self, msg: can.Message, due_s: float) -> None:
        """The target answers a SYNC it accepts: one newer than the last (lock-step)."""
        sync_tick = frame_tick(msg)  # our own, uncorrupted SYNC: no decoding needed
        if sync_tick > self._last_synced and self.target_alive():
            self._awaiting[sync_tick] = due_s
        self._last_synced = max(self._last_synced, sync_tick)

    def _decode(self, msg: can.Message, decoded: codec.Frame | None = None,
                decoded_from: can.Message | None = None) -> codec.Frame | None:
        """Decode and check a received frame (host.integrity); count and drop bad ones.
        ``decoded``: the frame already decoded from ``decoded_from``, reused when the fault
        layer passed that very message on."""
        if msg.arbitration_id in HOST_IDS:
            self.counters.foreign_frames += 1
        return self.integrity.decode(msg, decoded if msg is decoded_from else None)

    def _queue_tick_frames(self, tick: int, counts: NDArray[np.int64], ref: Reference) -> None:
        t_k = tick * self.period_s
        if self._wants_rearm(tick):
            self._rearm_tick = tick
            self._queue_down(self._arm_frame(ArmCommand.ARM, self.recovery.reset_adaptation), t_k)
        ready, self._next_tick = self._next_tick, None
        if ready is None or ready.tick != tick or ready.ref is not ref:  # e.g. a re-entry blend
            ready = _TickFrames.encode(tick, t_k, ref)
        frames = [codec.encode_sensor(tick, counts.tolist()), *ready.frames]
        ends_s = self.clock.host_frame_ends_s(self.faults.babblers(t_k), t_k)
        for encoded, end_s in zip(frames, ends_s, strict=True):
            self._queue_down(encoded, t_k + end_s)

    # ------------------------------------------------------------------ replies
    def next_downlink_due_s(self) -> float | None:
        """Due time of the next queued host frame (None: nothing queued)."""
        return self._downlink[0][0] if self._downlink else None

    def awaiting_replies(self) -> bool:
        """A delivered SYNC still awaits its COMMAND and STATUS."""
        return bool(self._awaiting)

    def use_wait(self, model: VirtualClock) -> None:
        """Work that does not depend on the target's replies, done while they are awaited in
        lock-step (the target computes meanwhile): M and h at t_k, the period's first plant
        segment (speculative, :mod:`host.stepping`), the trajectory at t_{k+1}, and log
        chunks that are about to fill. It changes no result and no byte."""
        self.write_period_row()
        self.plant.prepare_step()
        if not self.watchdog.tripped:
            self._speculate(model)
            self.plant.prepare_step()  # M and h where the next segment starts, if it is kept
        next_tick = self.tick + 1
        next_t_s = next_tick * self.period_s
        self._next_tick = _TickFrames.encode(next_tick, next_t_s, self.trajectory.sample(next_t_s))
        if self.telemetry is not None:
            self.telemetry.flush_if_due(WAIT_FLUSH_HEADROOM_ROWS)
        if self.bus_log is not None:
            self.bus_log.flush_if_due(WAIT_FLUSH_HEADROOM_ROWS * FRAMES_PER_PERIOD)

    def use_idle(self) -> None:
        """Wall clock, before t_k when there is time: a few telemetry rows and the bus
        log's frames formatted and written, so that no period pays for a whole chunk
        (same files)."""
        if self.telemetry is not None:
            self.telemetry.flush_some(IDLE_FLUSH_ROWS)
        if self.bus_log is not None:
            self.bus_log.flush()

    def _speculate(self, model: VirtualClock) -> None:
        """The first segment, to where COMMAND(k) arrives if the target's cycle count is
        the last one's and the uplink adds no delay."""
        sync_end_s = self._awaiting.get(self.tick)
        if sync_end_s is None:
            return
        arrival_s = model.command_arrival_s(sync_end_s, self._last_cycles * DSP_CYCLE_S,
                                            self.faults.babblers(sync_end_s))
        self.stepper.speculate((self.tick + 1) * self.period_s,
                               max(arrival_s, self._last_up_arrival_s))

    def _collect_replies(self, tick: int) -> TickRecord:
        """The target's frames of this period (as the clock takes them); COMMAND(k)'s record."""
        record = TickRecord()
        self.clock.collect_replies(self, tick, record)
        self._awaiting.clear()
        self._replies.clear()
        return record

    def receive_measured(self, msg: can.Message, now_s: float, tick: int,
                         record: TickRecord) -> None:
        """One real frame received at ``now_s``: fault layer, decode, use it."""
        verdict = self.faults.frame("up", msg, now_s)
        if verdict.message is None:
            return
        arrival_s = self._uplink_order(now_s + verdict.delay_s, verdict.reorder)
        self._log(verdict.message, arrival_s)
        frame = self._decode(verdict.message)
        if isinstance(frame, StatusFrame):
            self._note_status(frame)
            self._last_cycles = frame.dsp_cycles
            if frame.tick == tick:  # this period's STATUS: its cycles go into its row
                record.dsp_cycles = frame.dsp_cycles
            elif self.telemetry is not None:  # an earlier period's, late: into that row
                self.telemetry.amend_cycles(frame.tick, frame.dsp_cycles)
        elif isinstance(frame, CommandFrame):
            self._accept_command(frame, arrival_s, tick, record)

    def _uplink_order(self, arrival_s: float, reorder: bool) -> float:
        """The target's frames arrive in the order it sent them, unless ``reorder``."""
        if not reorder:
            arrival_s = self._last_up_arrival_s = max(arrival_s, self._last_up_arrival_s)
        return arrival_s

    def receive_modelled(self, msg: can.Message, tick: int, record: TickRecord,
                         model: VirtualClock) -> None:
        """One real frame in lock-step: COMMAND and STATUS of an awaited SYNC are paired
        and given their modelled arrival; anything else is logged at t_k and counted."""
        reply = _decoded_reply(msg)
        real_tick = None if reply is None else reply[0]
        if reply is None or real_tick not in self._awaiting:
            self._log(msg, tick * self.period_s)  # heartbeat, foreign or garbage: on the bus too
            frame = self._decode(msg)  # counted by _decode
            if isinstance(frame, StatusFrame):
                self._note_status(frame)
            return
        if not self.integrity.admit_reply(msg):
            return
        pair = self._replies.setdefault(real_tick, {})
        if msg.arbitration_id in pair:  # a second sender answered this SYNC too
            self.integrity.second_reply(pair[msg.arbitration_id][0], msg)
            return
        pair[msg.arbitration_id] = (msg, reply)
        if len(pair) == 2:
            self._resolve_pair(real_tick, pair, tick, record, model)

    def _resolve_pair(self, j: int, pair: dict[int, tuple[can.Message, codec.Frame]],
                      tick: int, record: TickRecord, model: VirtualClock) -> None:
        """COMMAND(j) and STATUS(j) are in; give COMMAND its modelled arrival."""
        sync_end_s = self._awaiting.pop(j)
        (status_msg, status_frame), (command_msg, command_frame) = (
            pair[codec.STATUS_ID], pair[codec.COMMAND_ID])
        status_verdict = self.faults.frame("up", status_msg, sync_end_s)
        status = (self._decode(status_verdict.message, status_frame, status_msg)
                  if status_verdict.message else None)
        cycles = self._last_cycles
        if isinstance(status, StatusFrame):
            self._note_status(status)
            cycles = self._last_cycles = status.dsp_cycles
        arrival_s = model.command_arrival_s(sync_end_s, cycles * DSP_CYCLE_S,
                                            self.faults.babblers(sync_end_s))
        verdict = self.faults.frame("up", command_msg, arrival_s)
        if verdict.message is None:
            return
        arrival_s = self._uplink_order(arrival_s + verdict.delay_s, verdict.reorder)
        self._log(verdict.message, arrival_s)
        if status_verdict.message is not None:
            self._log(status_verdict.message, arrival_s + model.status_wire_s)
        command = self._decode(verdict.message, command_frame, command_msg)
        if isinstance(command, CommandFrame):
            state = status.state if isinstance(status, StatusFrame) else None
            self._accept_command(command, arrival_s, tick, record, cycles, state)

    def _log(self, msg: can.Message, t_s: float) -> None:
        if self.bus_log is not None:
            self.bus_log.write(msg, self.clock.log_time(t_s))

    def _accept_command(self, frame: CommandFrame, arrival_s: float, tick: int,
                        record: TickRecord, cycles: int = 0,
                        state: TargetState | None = None) -> None:
        state = state if state is not None else self._last_status_state
        if state is not None and state != TargetState.RUNNING and not self.watchdog.tripped:
            # A disarmed or safe target answers with zeros: no valid command.
            self.counters.idle_commands += 1
            self._idle_state = state
            return
        self._idle_state = None
        outcome = self.outcomes.classify(frame.tick, arrival_s, tick)
        if outcome is None:
            return  # a repeat, or beyond the late horizon: it stays missing and does not act
        late = outcome == "late"
        self.counters.commands_received = self.outcomes.received
        self.counters.late_commands = self.outcomes.late
        latency_s = arrival_s - frame.tick * self.period_s
        if frame.tick == tick:
            record.latency_s = latency_s
            record.late, record.missing = late, False
            record.dsp_cycles = cycles or self._last_cycles
        elif self.telemetry is not None:  # an earlier tick's command, late: its row says so
            self.telemetry.amend(frame.tick, latency_s, int(late), 0)
        if self._recovering(frame):
            self._recover(tick)
        if not self.watchdog.tripped:
            self.schedule.add(PendingCommand(arrival_s, frame.tick,
                                             np.asarray(frame.commands, dtype=float), late))

    def _note_status(self, status: StatusFrame) -> None:
        self.counters.dsp_cycles_max = max(self.counters.dsp_cycles_max, status.dsp_cycles)
        self.counters.target_state = int(status.state)
        self.counters.target_rejects = status.rejects.as_dict()
        self._last_status_state = status.state

    # ------------------------------------------------------------------ period
    def run_tick(self) -> TickRecord:
        """One control period (its wall time adds to :attr:`loop_wall_s`)."""
        started = time.perf_counter()
        try:
            return self._run_tick()
        finally:
            self.loop_wall_s += time.perf_counter() - started

    def _run_tick(self) -> TickRecord:
        if not self.clock.rows_written_while_waiting:
            self.write_period_row()
        tick = self.integrity.tick = self.tick
        t_k = tick * self.period_s
        for action in self.faults.actions(tick, t_k):
            self._apply_action(action)
        state = self.plant.state
        counts = self.resolvers.counts(state.q_rad)
        ref = self._reference(t_k)
        self._queue_tick_frames(tick, counts, ref)
        self.clock.begin_period(tick, self.use_idle)  # wall: the frames are ready at t_k
        self.clock.before_replies(self, t_k)
        record = self._collect_replies(tick)
        applied = self.stepper.advance_until(
            t_k + self.period_s, self.brakes if self.watchdog.tripped else None)
        self._account(tick, applied, record)
        self._row_due = _PeriodRow(tick, t_k, state, counts, ref, record,
                                   self.schedule.in_effect, self.drive.current_a,
                                   self.counters.target_state, self.watchdog.tripped)
        self.outcomes.close_period(tick)
        self.tick += 1
        return record

    def _account(self, tick: int, applied: int, record: TickRecord) -> None:
        conflict = self.integrity.take_safe_cause()
        if conflict is not None and not self.watchdog.tripped:
            self.watchdog.trip(tick, conflict)
            self.enter_safe_state(tick, conflict)
        if self.watchdog.tripped:
            return
        if applied == 0 and self.clock.host_lost_period(tick):
            # The host began this period late (its own scheduling): not the target's fault.
            # A host that stays behind is not safe either: its own cause, after a while.
            self.counters.host_overrun_periods += 1
            self._host_lost_streak += 1
            if self._host_lost_streak >= max(HOST_OVERRUN_LIMIT_PERIODS,
                                             self.watchdog.limit_periods):
                self.watchdog.tripped_tick, self.watchdog.cause = tick, "host overrun"
                self.enter_safe_state(tick, "host overrun")
            return
        self._host_lost_streak = 0
        self._missing_in_streak = (record.missing or self._missing_in_streak) and applied == 0
        cause = "" if applied > 0 else self._cause_of_no_command()
        if self.watchdog.period(tick, applied > 0, cause):
            self.enter_safe_state(tick, self.watchdog.cause)

    def _cause_of_no_command(self) -> str:
        """Why a period had no command (the watchdog's cause, if it trips now)."""
        if not self.target_alive():
            return "target process died"
        if self._paused:
            return "target stalled"
        if self._idle_state is not None:
            return f"target {self._idle_state.name.lower()}"
        if not self.watchdog.started:
            return "no command since start"
        return "missing commands" if self._missing_in_streak else "late commands"

    def enter_safe_state(self, tick: int, cause: str) -> None:
        """Drives off, brakes on, target disarmed, cause recorded."""
        q = self.plant.state.q_rad
        inertia = np.diag(self.plant.mass_matrix(q)) + self.plant.reflected_inertia_kgm2
        self.brakes = Brakes(inertia_kgm2=inertia)
        self.brakes.engage(q)
        self.schedule.clear(N_JOINTS)
        self._reentry = None
        self.safe_events.append({"tick": tick, "t_s": tick * self.period_s, "event": "enter",
                                 "cause": cause})
        if self.target_alive() and not self._paused:
            self.disarm_target()

    def _wants_rearm(self, tick: int) -> bool:
        if not (self.watchdog.tripped and self.recovery.enabled) or not self.target_alive():
            return False
        since = tick - (self.watchdog.tripped_tick or 0)
        return since > 0 and since % self.recovery.rearm_interval_periods == 0

    def _recovering(self, frame: CommandFrame) -> bool:
        return (self.watchdog.tripped and self._rearm_tick is not None
                and frame.tick > self._rearm_tick
                and self._last_status_state == TargetState.RUNNING)

    def _recover(self, tick: int) -> None:
        """The target answers again: release the brakes, re-enter the trajectory smoothly."""
        q = self.plant.state.q_rad.copy()
        self.brakes.release()
        self.watchdog.rearm()
        self.integrity.reset()
        self._rearm_tick = None
        self._reentry = _Reentry((tick + 1) * self.period_s, q)
        self.safe_events.append({"tick": tick, "t_s": tick * self.period_s,
                                 "event": "recovered", "cause": ""})

    @property
    def safe_state(self) -> dict[str, Any] | None:
        """None, or {"tick", "cause"} of the first safe-state entry."""
        first = next((e for e in self.safe_events if e["event"] == "enter"), None)
        return None if first is None else {"tick": first["tick"], "cause": first["cause"]}

    @property
    def in_safe_state(self) -> bool:
        """True while the drives are off and the brakes hold."""
        return self.watchdog.tripped

    def _reference(self, t_s: float) -> Reference:
        """The trajectory's reference, blended from the brake position after a recovery."""
        ready = self._next_tick  # taken with its frames by _queue_tick_frames
        ref = ready.ref if ready is not None and ready.t_s == t_s else self.trajectory.sample(t_s)
        if self._reentry is None:
            return ref
        if self.watchdog.tripped:
            return ref
        tau = (t_s - self._reentry.start_s) / self.recovery.reentry_s
        if tau >= 1.0:
            self._reentry = None
            return ref
        s, ds, dds = smoothstep(max(tau, 0.0))
        ds, dds = ds / self.recovery.reentry_s, dds / self.recovery.reentry_s**2
        gap = ref.q_rad - self._reentry.q_start_rad
        return Reference(
            q_rad=self._reentry.q_start_rad + s * gap,
            qd_rad_s=s * ref.qd_rad_s + ds * gap,
            qdd_rad_s2=s * ref.qdd_rad_s2 + 2 * ds * ref.qd_rad_s + dds * gap,
        )

    # ------------------------------------------------------------------ faults
    def _apply_action(self, action: Action) -> None:
        action.fault.act(self, action.event)

    def stall_target(self, stalled: bool) -> None:
        """Freeze (SIGSTOP) or resume the target process (stall fault)."""
        if self.target is None:
            return
        (self.target.pause if stalled else self.target.resume)()
        self._paused = stalled

    def crash_target(self) -> None:
        """Kill the target process (crash fault)."""
        if self.target is not None:
            self.target.kill()

    def restart_target(self) -> None:
        """Start a fresh target process (crash fault with restart)."""
        if self.target is not None:
            self.target.restart()
            self.integrity.target_restarted()  # its heartbeats count from 0 again

    def babble(self, fault: Babble, start: bool) -> None:
        """Start or stop a babbling node where the clock needs one (babble fault)."""
        if self.babbler is not None:
            self.babbler(fault, start)

    # ------------------------------------------------------------------ telemetry
    def write_period_row(self) -> None:
        """The last period's error statistics and telemetry row, if not written yet. Its
        values are taken when the period ends; the row is written while the next one
        waits for the target (lock-step), or when it begins (wall clock); the run calls
        this once more before the logs close (:meth:`finish`)."""
        row, self._row_due = self._row_due, None
        if row is None:
            return
        state, ref = row.state, row.ref
        qd_est = self._velocity_estimate(row.counts)
        e = ref.q_rad - state.q_rad
        if row.t_k >= self._scored_from_s:
            self.stats.add(e, ref.qd_rad_s - state.qd_rad_s, row.current_a)
        if self.telemetry is None:
            return
        record = row.record
        per_joint = [ref.q_rad, state.q_rad, ref.qd_rad_s, state.qd_rad_s, qd_est, e,
                     row.in_effect, row.current_a]
        scalars = [record.latency_s, int(record.late), int(record.missing), record.dsp_cycles,
                   row.target_state, int(row.tripped)]
        self.telemetry.write(row.tick, row.t_k, per_joint, scalars)

    def finish(self) -> None:
        """The last period's row written, then both logs flushed and closed."""
        try:
            self.write_period_row()
        finally:
            self.recorder.close()

    def _velocity_estimate(self, counts: NDArray[np.int64]) -> Vector:
        previous = self._last_counts if self._last_counts is not None else counts
        self._last_counts = counts
        return np.asarray(
            self.resolvers.counts_to_joint_rad(counts - previous), dtype=float
        ) / self.period_s


@dataclass(frozen=True)
class _TickFrames:
    """A tick's reference ``ref`` (the trajectory at ``t_s``) and its REFERENCE_A,
    REFERENCE_B and SYNC frames (lock-step: prepared in the wait before the tick, off the
    reply-to-SYNC path)."""

    tick: int
    t_s: float
    ref: Reference
    frames: tuple[codec.Encoded, ...]

    @classmethod
    def encode(cls, tick: int, t_s: float, ref: Reference) -> _TickFrames:
        references = codec.encode_references(tick, ref.q_rad.tolist(), ref.qd_rad_s.tolist(),
                                             ref.qdd_rad_s2.tolist())
        return cls(tick, t_s, ref, (*references, codec.encode_sync(tick)))


def _decoded_reply(msg: can.Message) -> codec.Frame | None:
    """A real COMMAND or STATUS frame decoded as the target sent it (None otherwise); its
    tick is ``frame[0]``."""
    if msg.arbitration_id not in (codec.COMMAND_ID, codec.STATUS_ID) or msg.is_error_frame:
        return None
    try:
        return codec.decode_message(msg)
    except ProtocolError:
        return None
