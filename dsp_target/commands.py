"""Commands of the DSP target: ``dualarm-hil budget`` and ``dualarm-hil target``."""

from __future__ import annotations

import json
import math
import signal
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import can
import click

from dualarm_hil.dsp_target.budget import (
    C80_COSTS,
    BudgetError,
    CycleCount,
    DspClock,
    aes128_block_ops,
    cycles_per_tick,
)
from dualarm_hil.paper.parameters import DSP_CYCLE_S, JOINTS_PER_ARM, SAMPLING_PERIOD_S
from dualarm_hil.protocol.frames import CONTROLLER_NAMES, DRIVE_MODE_NAMES, STRUCTURE_NAMES

if TYPE_CHECKING:
    from dualarm_hil.dsp_target.controller import ControlLaw
    from dualarm_hil.dsp_target.target import TargetConfig
    from dualarm_hil.protocol.bus import BusSpec
    from dualarm_hil.protocol.secoc import SecOc

#: (label, kind, structure) of the budget table's controllers.
BUDGET_CONTROLLERS = (
    ("adaptive/full", "adaptive", "full"),
    ("adaptive/decentralized", "adaptive", "decentralized"),
    ("pid", "pid", "decentralized"),
    ("pid-ff", "pid-ff", "decentralized"),
    ("computed-torque", "computed-torque", "decentralized"),
)
BUDGET_JOINTS = (2, 4, 8)


def _cpu_list(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(cpu) for cpu in text.split(",") if cpu.strip())
    except ValueError:
        raise click.BadParameter(f"{text!r}: allowed CPU numbers like 1 or 0,1",
                                 param_hint="--cpus") from None


def _positive(name: str, value: float) -> float:
    if not (math.isfinite(value) and value > 0.0):
        raise click.BadParameter(f"{value!r}: allowed is a number > 0", param_hint=name)
    return value


def _budget_rows(
    period_s: float, clock: DspClock, drive_mode: str, max_share: float, auth: bool = False
) -> list[dict[str, object]]:
    rows: list[dict[str, object]] = []
    for label, kind, structure in BUDGET_CONTROLLERS:
        for n in BUDGET_JOINTS:
            if kind == "computed-torque" and n % JOINTS_PER_ARM:
                continue  # the RNE models whole arms
            count: CycleCount = cycles_per_tick(kind, n, structure, drive_mode, C80_COSTS, clock,
                                                auth)
            rows.append({
                "controller": label,
                "n": n,
                "cycles": count.cycles,
                "time_us": count.time_s * 1e6,
                "reply_us": clock.time_s(count.reply_cycles) * 1e6,
                "share_of_period": count.share_of_period(period_s),
                "shortest_period_us": count.shortest_period_s(max_share) * 1e6,
                "fits": count.fits(period_s, max_share),
                "cycles_by_part": count.cycles_by_part(),
            })
    return rows


def _print_table(rows: list[dict[str, object]], period_s: float, clock: DspClock,
                 auth: bool = False) -> None:
    click.echo(
        f"DSP cycle budget per tick (TMS320C80 MP cost table, {clock.cycle_s * 1e9:g} ns/cycle, "
        f"period {period_s * 1e3:g} ms{', SecOC on every frame' if auth else ''})"
    )
    header = f"{'controller':<24}{'n':>3}{'cycles':>9}{'time µs':>10}{'share':>8}"
    click.echo(header + f"{'SYNC→COMMAND µs':>17}{'shortest period µs':>20}{'fits':>6}")
    for row in rows:
        click.echo(
            f"{row['controller']!s:<24}{row['n']:>3}{row['cycles']:>9}{row['time_us']:>10.1f}"
            f"{row['share_of_period']:>8.1%}{row['reply_us']:>17.1f}"
            f"{row['shortest_period_us']:>20.1f}{'yes' if row['fits'] else 'NO':>6}"
        )
    if auth:
        block = C80_COSTS.cycles(aes128_block_ops())
        click.echo(f"SecOC: AES-128-CMAC, {block} cycles per AES block; the MACs of SENSOR and "
                   "REFERENCE are checked in their own receive interrupts and STATUS is signed "
                   "after COMMAND, off the SYNC→COMMAND path")


@click.command()
@click.option("--period", "period_s", type=float, default=SAMPLING_PERIOD_S, show_default=True,
              help="Control period (s): the budget.")
@click.option("--clock-ns", type=float, default=DSP_CYCLE_S * 1e9, show_default=True,
              help="DSP instruction cycle (ns).")
@click.option("--drive", "drive_mode", type=click.Choice(DRIVE_MODE_NAMES), default="current",
              show_default=True, help="Output stage: current drive or PWM duty.")
@click.option("--max-share", type=float, default=1.0, show_default=True,
              help="Share of the period the tick may use (0..1].")
@click.option("--auth", is_flag=True,
              help="Add SecOC (AES-128-CMAC) on every frame, as `run --auth`.")
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of the table.")
def budget(
    period_s: float, clock_ns: float, drive_mode: str, max_share: float, auth: bool,
    as_json: bool,
) -> None:
    """Cycles per tick of each controller for n = 2, 4, 8 joints, against the period."""
    _positive("--period", period_s)
    _positive("--clock-ns", clock_ns)
    if not 0.0 < max_share <= 1.0:
        raise click.BadParameter(f"{max_share!r}: allowed is (0, 1]", param_hint="--max-share")
    clock = DspClock(cycle_s=clock_ns * 1e-9)
    try:
        rows = _budget_rows(period_s, clock, drive_mode, max_share, auth)
    except BudgetError as error:
        raise click.UsageError(str(error)) from error
    if as_json:
        click.echo(json.dumps({
            "period_s": period_s,
            "cycle_s": clock.cycle_s,
            "drive_mode": drive_mode,
            "max_share": max_share,
            "auth": auth,
            "aes_block_cycles": C80_COSTS.cycles(aes128_block_ops()),
            "cost_table": dict(C80_COSTS.rows()),
            "rows": rows,
        }, indent=2))
        return
    _print_table(rows, period_s, clock, auth)


# --------------------------------------------------------------------------- target
#: Exit code after SIGINT (Ctrl-C), as ``run``; SIGTERM (the host stopping it) exits 0.
EXIT_INTERRUPTED = 130


class _StopFlag:
    """Set by SIGTERM / SIGINT; the loop checks it between frames."""

    def __init__(self) -> None:
        self.reason: str | None = None

    def __call__(self) -> bool:
        return self.reason is not None

    def handler(self, signum: int, _frame: object) -> None:
        self.reason = signal.Signals(signum).name


@click.command()
@click.option("--bus", "bus_spec", default="auto", show_default=True,
              help="Bus spec: interface[:channel][,fd=1,bitrate=..,dbitrate=..] "
                   "(auto, uvcan, socketcan or another python-can interface).")
@click.option("--controller", "kind", type=click.Choice(CONTROLLER_NAMES), default="adaptive",
              show_default=True,
              help="Controller of this target (an ARM for another is refused).")
@click.option("--gains", default=None,
              help="Gain set name (paper, tuned) or TOML file; default per controller.")
@click.option("--structure", type=click.Choice(STRUCTURE_NAMES), default="decentralized",
              show_default=True, help="Adaptive gains: diagonal or one 4x4 block per arm.")
@click.option("--drive", "drive_mode", type=click.Choice(DRIVE_MODE_NAMES), default="current",
              show_default=True,
              help="Drive command of this target (an ARM for another is refused).")
@click.option("--period", "period_s", type=float, default=SAMPLING_PERIOD_S, show_default=True,
              help="Control period Ts (s): integration step and cycle budget.")
@click.option("--sync-timeout-periods", type=int, default=5, show_default=True,
              help="Periods without SYNC before the safe state.")
@click.option("--sync-timeout-s", "sync_timeout_min_s", type=float, default=0.5,
              show_default=True,
              help="Floor of the SYNC timeout (s): a lock-step host may be slower than real time.")
@click.option("--hold-compute", is_flag=True,
              help="Hold each reply until the SYNC's arrival plus the modelled compute time.")
@click.option("--max-share", type=float, default=1.0, show_default=True,
              help="Share of the period the tick may use before it counts as an overrun.")
@click.option("--clock-ns", type=float, default=DSP_CYCLE_S * 1e9, show_default=True,
              help="DSP instruction cycle (ns).")
@click.option("--heartbeat-s", "heartbeat_period_s", type=float, default=0.1, show_default=True,
              help="HEARTBEAT_TARGET interval (s); 0 = none.")
@click.option("--realtime", "realtime_priority", type=click.IntRange(0, 99), default=0,
              show_default=True,
              help="SCHED_FIFO priority of the loop where permitted (0: normal scheduling).")
@click.option("--cpus", default="", help="CPUs the loop may run on, e.g. 1 or 0,1 (default: any).")
@click.option("--wake-before-sync-us", type=click.FloatRange(0.0, 1e6), default=0.0,
              show_default=True,
              help="Block until this long before the next SYNC is due, then poll (0: block).")
@click.option("--spin-us", type=click.FloatRange(0.0, 1e6), default=0.0, show_default=True,
              help="uvcan: spin this long of each wait before blocking (a frame that comes "
                   "soon is taken without a wake-up; off on a single core; 0: block).")
@click.option("--auth", "auth_key_source", default=None, metavar="stdin|FILE",
              help="Authenticate frames (SecOC-style): the key as hex from standard input "
                   "(`stdin`: how `run` hands it over) or from a file only you can read.")
def target(
    bus_spec: str, kind: str, gains: str | None, structure: str, drive_mode: str,
    period_s: float, sync_timeout_periods: int, sync_timeout_min_s: float,
    hold_compute: bool, max_share: float, clock_ns: float, heartbeat_period_s: float,
    realtime_priority: int, cpus: str, wake_before_sync_us: float, spin_us: float,
    auth_key_source: str | None,
) -> int:
    """Run the DSP target: block on the bus, answer each SYNC with COMMAND and STATUS."""
    from dualarm_hil.dsp_target.controller import make_controller
    from dualarm_hil.dsp_target.gains import ControllerError
    from dualarm_hil.dsp_target.target import TargetConfig, TargetConfigError
    from dualarm_hil.protocol.benchlock import ChannelBusyError, claim
    from dualarm_hil.protocol.bus import BusError, BusSpec, open_bus
    from dualarm_hil.protocol.errors import ConfigError
    from dualarm_hil.protocol.secoc import SecOc, parse_key, read_key_file

    _positive("--clock-ns", clock_ns)
    try:
        spec = BusSpec.parse(bus_spec)
        config = TargetConfig(
            period_s=period_s, sync_timeout_periods=sync_timeout_periods,
            sync_timeout_min_s=sync_timeout_min_s, hold_compute=hold_compute,
            max_share=max_share, heartbeat_period_s=heartbeat_period_s, structure=structure,
            dsp_clock=DspClock(cycle_s=clock_ns * 1e-9),
            realtime_priority=realtime_priority, cpus=_cpu_list(cpus),
            wake_before_sync_s=wake_before_sync_us * 1e-6, spin_s=spin_us * 1e-6,
        )

        def build(controller_kind: str, drive: str) -> ControlLaw:
            return make_controller(controller_kind, gains, structure, drive, period_s=period_s)

        controller = build(kind, drive_mode)
        secoc = None
        if auth_key_source is not None:
            key = (parse_key(sys.stdin.readline()) if auth_key_source == "stdin"
                   else read_key_file(Path(auth_key_source)))
            secoc = SecOc(key)
    except (BusError, ControllerError, TargetConfigError, BudgetError, ConfigError) as error:
        raise click.UsageError(str(error)) from error
    try:
        channel = claim(spec, "target")
    except ChannelBusyError as error:
        raise click.ClickException(str(error)) from error
    try:
        bus = open_bus(spec)
    except (can.CanError, OSError, ValueError) as error:
        channel.release()
        raise click.ClickException(f"cannot open bus {bus_spec!r}: {error}") from error
    with channel:
        return _serve(bus, spec, controller, config, secoc, kind, structure, drive_mode,
                      period_s)


def _serve(bus: can.BusABC, spec: BusSpec, controller: ControlLaw, config: TargetConfig,
           secoc: SecOc | None, kind: str, structure: str, drive_mode: str,
           period_s: float) -> int:
    """Answer SYNCs until SIGTERM or SIGINT; the exit code."""
    from dualarm_hil.dsp_target.target import Target

    stop = _StopFlag()
    previous = {sig: signal.signal(sig, stop.handler) for sig in (signal.SIGTERM, signal.SIGINT)}
    runner = Target(bus, controller, config, secoc=secoc)
    click.echo(
        f"dualarm-hil target: ready on {spec} ({kind}/{structure}, {drive_mode} drive, "
        f"period {period_s * 1e3:g} ms, SYNC timeout {config.sync_timeout_s:g} s)", err=True,
    )
    sys.stderr.flush()
    try:
        runner.run(stop)
    finally:
        bus.shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    stats = runner.stats
    click.echo(
        f"dualarm-hil target: stopped by {stop.reason} after {stats.syncs} ticks "
        f"({stats.computed} computed, {stats.rejects.total} rejected frames, "
        f"{stats.overruns} overruns)",
        err=True,
    )
    return EXIT_INTERRUPTED if stop.reason == signal.SIGINT.name else 0
