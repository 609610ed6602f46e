"""``dualarm-hil watch``: a live dashboard of a running bench, from its bus alone.

Joins the bench's channel as a listener (it never sends a frame: the bus is wrapped in
:class:`ListenOnly`, which has no ``send``), decodes every frame with the project's codec
(compiled from the DBC) and shows, refreshed a few times a second with rich: the target
state, the tick, per joint the reference, the measured position (resolver counts), the
error and the command, the command latency, late/missing/rejected counters and the bus load.

Everything is as seen on the bus by this listener, on its own (wall) clock: latency is
COMMAND(k)'s arrival − SYNC(k)'s; a COMMAND(k) arriving after SYNC(k+1) is late, one not seen
by SYNC(k+2) missing; the load is the frames' wire time over the last second. In the virtual
(lock-step) clock these are wall times of a bench that runs slower than real time.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import click
import numpy as np
from numpy.typing import NDArray
from rich.console import Console, Group
from rich.live import Live
from rich.table import Table
from rich.text import Text

from dualarm_hil.paper.parameters import JOINTS_PER_ARM, N_JOINTS
from dualarm_hil.protocol import codec
from dualarm_hil.protocol.codec import (
    CommandFrame,
    DriveMode,
    HeartbeatFrame,
    ReferenceFrame,
    SensorFrame,
    StatusFrame,
    SyncFrame,
    TargetState,
)
from dualarm_hil.protocol.errors import ProtocolError, RejectCounters
from dualarm_hil.protocol.timing import BusConfig

LOAD_WINDOW_S = 1.0
LATENCY_WINDOW = 1000  # latencies kept for the percentiles
HISTORY_TICKS = 16  # SYNC/COMMAND arrivals kept for matching
LATE_MARGIN = 0.25  # of the SYNC spacing: a COMMAND within it of SYNC(k+1) is not late
RAD_TO_MRAD = 1e3


class ListenOnly:
    """A bus that can only receive: the dashboard cannot put a frame on the bench's bus."""

    def __init__(self, bus: Any) -> None:
        self._bus = bus

    def recv(self, timeout: float | None = None) -> Any:
        return self._bus.recv(timeout)

    def shutdown(self) -> None:
        self._bus.shutdown()


@dataclass
class BusView:
    """What the frames seen so far say about the bench."""

    bus_config: BusConfig = field(default_factory=BusConfig)
    tick: int | None = None
    target_state: TargetState | None = None
    dsp_cycles: int = 0
    q_ref_rad: NDArray[np.float64] = field(default_factory=lambda: np.full(N_JOINTS, np.nan))
    q_rad: NDArray[np.float64] = field(default_factory=lambda: np.full(N_JOINTS, np.nan))
    command: NDArray[np.float64] = field(default_factory=lambda: np.full(N_JOINTS, np.nan))
    command_mode: DriveMode | None = None
    frames: int = 0
    late: int = 0
    missing: int = 0
    rejects: RejectCounters = field(default_factory=RejectCounters)
    target_rejects: dict[str, int] = field(default_factory=dict)
    latencies_s: deque[float] = field(default_factory=lambda: deque(maxlen=LATENCY_WINDOW))
    _sync_s: dict[int, float] = field(default_factory=dict)  # tick -> SYNC's arrival
    _command_s: dict[int, float] = field(default_factory=dict)  # tick -> COMMAND's arrival
    _wire: deque[tuple[float, float]] = field(default_factory=deque)  # (arrival, wire s)

    def feed(self, msg: Any) -> None:
        """Account for one received frame."""
        self.frames += 1
        arrival_s = float(msg.timestamp) if msg.timestamp else time.time()
        self._account_wire(msg, arrival_s)
        try:
            frame = codec.decode_message(msg)
        except ProtocolError as error:
            self.rejects.count(error)
            return
        self._apply(frame, arrival_s)

    def _account_wire(self, msg: Any, arrival_s: float) -> None:
        try:
            wire_s = self.bus_config.frame_time_s(bytes(msg.data), msg.arbitration_id)
        except Exception:  # a frame the timing model cannot size (error frame): no load
            return
        self._wire.append((arrival_s, wire_s))
        while self._wire and self._wire[0][0] < arrival_s - LOAD_WINDOW_S:
            self._wire.popleft()

    def _apply(self, frame: Any, arrival_s: float) -> None:
        if isinstance(frame, SyncFrame):
            self._sync(frame.tick, arrival_s)
        elif isinstance(frame, SensorFrame):
            from dualarm_hil.host.resolver import counts_to_joint_rad

            self.q_rad = counts_to_joint_rad(np.asarray(frame.counts, dtype=np.int64))
        elif isinstance(frame, ReferenceFrame):
            end = frame.first_joint + len(frame.q_rad)
            self.q_ref_rad[frame.first_joint:end] = frame.q_rad
        elif isinstance(frame, CommandFrame):
            self._command(frame, arrival_s)
        elif isinstance(frame, StatusFrame):
            self.target_state, self.dsp_cycles = frame.state, frame.dsp_cycles
            self.target_rejects = {k: int(v) for k, v in frame.rejects.as_dict().items()}
        elif isinstance(frame, HeartbeatFrame) and frame.node == codec.NodeId.TARGET:
            self.target_state = frame.state

    def _sync(self, tick: int, arrival_s: float) -> None:
        # Frames of two senders reach this listener in no guaranteed order (the target may
        # answer SYNC(k) before the host's copy of SYNC(k) lands here): match by tick.
        self.tick = tick
        self._sync_s[tick] = arrival_s
        if tick - 2 in self._sync_s and tick - 2 not in self._command_s:
            self.missing += 1
        for table in (self._sync_s, self._command_s):
            for old in [j for j in table if j < tick - HISTORY_TICKS]:
                del table[old]

    def _command(self, frame: CommandFrame, arrival_s: float) -> None:
        self.command = np.asarray(frame.commands, dtype=float)
        self.command_mode = frame.mode
        self._command_s[frame.tick] = arrival_s
        sync_s = self._sync_s.get(frame.tick)
        if sync_s is not None:
            self.latencies_s.append(arrival_s - sync_s)
        if self._after_next_sync(frame.tick, arrival_s):
            self.late += 1

    def _after_next_sync(self, tick: int, arrival_s: float) -> bool:
        """COMMAND(k) came after SYNC(k+1), by more than the race of two senders: a quarter
        of the time between SYNC(k) and SYNC(k+1) (a period in the wall clock)."""
        this_s, next_s = self._sync_s.get(tick), self._sync_s.get(tick + 1)
        if next_s is None:
            return False
        margin_s = LATE_MARGIN * (next_s - this_s) if this_s is not None else 0.0
        return arrival_s > next_s + margin_s

    def bus_load(self) -> float:
        """Wire time of the frames of the last second over that second."""
        return sum(wire_s for _, wire_s in self._wire) / LOAD_WINDOW_S

    @property
    def error_rad(self) -> NDArray[np.float64]:
        return self.q_ref_rad - self.q_rad


def dashboard(view: BusView, bus_text: str) -> Group:
    """The screen: a header, the joint table and the counters."""
    state = view.target_state.name if view.target_state is not None else "?"
    colour = {"RUNNING": "green", "ARMED": "yellow", "SAFE": "red"}.get(state, "white")
    tick = view.tick if view.tick is not None else "-"
    header = Text.assemble(("watch ", "bold"), f"{bus_text}   target ",
                           (state, f"bold {colour}"),
                           f"   tick {tick}   DSP {view.dsp_cycles} cycles   frames {view.frames}")
    unit = "duty" if view.command_mode == DriveMode.PWM else "A"
    table = Table(show_edge=False, pad_edge=False, header_style="bold")
    for name, justify in (("joint", "left"), ("arm", "left"), ("reference (rad)", "right"),
                          ("position (rad)", "right"), ("error (mrad)", "right"),
                          (f"command ({unit})", "right")):
        table.add_column(name, justify=justify)  # type: ignore[arg-type]
    for j in range(N_JOINTS):
        table.add_row(f"J{j + 1}", "left" if j < JOINTS_PER_ARM else "right",
                      _number(view.q_ref_rad[j], "+.4f"), _number(view.q_rad[j], "+.4f"),
                      _number(view.error_rad[j] * RAD_TO_MRAD, "+.3f"),
                      _number(view.command[j], "+.3f"))
    return Group(header, table, _counters(view))


def _counters(view: BusView) -> Text:
    latencies = np.asarray(view.latencies_s) * 1e6
    latency = (f"latency p50 {np.percentile(latencies, 50):.0f} µs, max {latencies.max():.0f} µs"
               if latencies.size else "latency -")
    rejects = view.rejects.as_dict()
    target = {k: v for k, v in view.target_rejects.items() if v}
    return Text(f"{latency}   late {view.late}   missing {view.missing}   bus load "
                f"{view.bus_load() * 100:.1f} % (last {LOAD_WINDOW_S:g} s)\n"
                f"rejected here {sum(rejects.values())} {_nonzero(rejects)}   by the target "
                f"{sum(target.values())} {_nonzero(target)}")


def _nonzero(counts: dict[str, int]) -> str:
    shown = {k: v for k, v in counts.items() if v}
    return "(" + ", ".join(f"{k} {v}" for k, v in shown.items()) + ")" if shown else ""


def _number(value: float, spec: str) -> str:
    return format(value, spec) if np.isfinite(value) else "-"


def watch_bus(bus: ListenOnly, view: BusView, bus_text: str, refresh_hz: float,
              duration_s: float | None, console: Console | None = None) -> BusView:
    """Receive until ``duration_s`` (None: until Ctrl-C), redrawing ``refresh_hz`` times/s."""
    period_s = 1.0 / refresh_hz
    started = time.monotonic()
    with Live(dashboard(view, bus_text), console=console, auto_refresh=False,
              screen=False, transient=False) as live:
        next_draw = started
        while duration_s is None or time.monotonic() - started < duration_s:
            msg = bus.recv(min(period_s, 0.05))
            while msg is not None:  # drain what is queued before drawing
                view.feed(msg)
                msg = bus.recv(0.0)
            now = time.monotonic()
            if now >= next_draw:
                live.update(dashboard(view, bus_text), refresh=True)
                next_draw = now + period_s
    return view


@click.command("watch")
@click.option("--bus", "bus_text", default="auto", show_default=True,
              help="The bench's bus spec (auto, uvcan:CHANNEL, socketcan:vcan0, ...).")
@click.option("--refresh", "refresh_hz", type=click.FloatRange(0.5, 30), default=4.0,
              show_default=True, help="Screen refreshes per second.")
@click.option("--duration", "duration_s", type=click.FloatRange(min=0.1),
              help="Stop after this many seconds (default: until Ctrl-C).")
def watch(bus_text: str, refresh_hz: float, duration_s: float | None) -> int:
    """Live dashboard of a running bench (a listener: it never sends a frame)."""
    from dualarm_hil.host.linktiming import bus_config
    from dualarm_hil.protocol.bus import BusSpec, open_bus

    try:
        spec = BusSpec.parse(bus_text)
    except ValueError as error:
        raise click.UsageError(f"bus: {error}") from error
    try:
        bus = ListenOnly(open_bus(spec))
    except Exception as error:  # any interface's failure to open: exit 3, one line
        click.echo(f"dualarm-hil: error: cannot open bus {bus_text}: {error}", err=True)
        return 3
    view = BusView(bus_config=bus_config(spec, 1e-3))
    try:
        watch_bus(bus, view, bus_text, refresh_hz, duration_s)
    except KeyboardInterrupt:
        return 130
    finally:
        bus.shutdown()
    return 0
