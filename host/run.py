"""One run of the bench: the target as a child process, the host in this one.

Exit codes: 0 completed; 1 completed but the safe state was entered or a pass
criterion failed; 2 bad usage or configuration; 3 the target failed to start or died.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from types import FrameType
from typing import Any

import can
import click
import numpy as np

from dualarm_hil.host.clocks import CLOCKS, Clock, make_clock
from dualarm_hil.host.config import ConfigError, RunConfig
from dualarm_hil.host.faults import Babble, FaultInjector
from dualarm_hil.host.hostloop import (
    ControlPlan,
    FaultLayer,
    Host,
    Machine,
    Recorder,
    Recovery,
    TargetNotResponding,
)
from dualarm_hil.host.integrity import HostIntegrity
from dualarm_hil.host.linktiming import LinkTiming, link_timing
from dualarm_hil.host.logformats import bus_log_file_name, open_bus_log
from dualarm_hil.host.outcomes import LATE_HORIZON_PERIODS
from dualarm_hil.host.rundir import ERROR_ROWS, RunDirError, new_run_dir, write_summary
from dualarm_hil.host.target_proc import Babbler, ManagedTarget
from dualarm_hil.host.telemetry import TelemetryWriter
from dualarm_hil.paper.parameters import DSP_CYCLE_S, N_JOINTS
from dualarm_hil.protocol.benchlock import claim_free
from dualarm_hil.protocol.bus import BusSpec, open_bus
from dualarm_hil.protocol.codec import controller_named, drive_mode_named
from dualarm_hil.protocol.secoc import SecOc, new_key
from dualarm_hil.protocol.uvcan import set_spin

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_TARGET = 0, 1, 2, 3
#: Files a run writes per simulated second (paper-joint-4kg, 5 s: telemetry.csv 6.6 MB,
#: bus.log 4.4 MB), and the expected size above which a run warns.
LOG_MB_PER_SIM_S = 2.2
WARN_LOG_MB = 1000.0
#: Ticks between two checks of the run directory's size against max_log_mb.
LOG_CHECK_TICKS = 100

#: Keys of the run configuration that the target is started with (same option names).
TARGET_KEYS = ("controller", "structure", "drive", "period_s")


@dataclass
class RunResult:
    """What a run leaves: its directory, exit code and summary."""

    run_dir: Path
    exit_code: int
    summary: dict[str, Any]


class _Interrupted(Exception):
    """SIGTERM (or SIGINT) arrived during the run."""


class _StopSignals:
    """SIGTERM and SIGINT turned into :class:`_Interrupted`, so everything is flushed on the
    way out. Inside :meth:`between_ticks` the first one waits for the tick under way to end
    (:meth:`raise_if_pending`): a tick cut in half would count in the summary without its
    telemetry row. A second one while a tick is under way raises at once."""

    def __init__(self) -> None:
        self._deferring = False
        self._pending: str | None = None

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        name = signal.Signals(signum).name
        if self._deferring and self._pending is None:
            self._pending = name
            return
        self._raise(name)

    @staticmethod
    def _raise(name: str) -> None:
        for sig in (signal.SIGTERM, signal.SIGINT):  # a second one must not cut the clean-up
            signal.signal(sig, signal.SIG_IGN)
        raise _Interrupted(name)

    @contextlib.contextmanager
    def between_ticks(self) -> Iterator[None]:
        """Signals arriving in here are taken when the tick under way has ended."""
        self._deferring = True
        try:
            yield
        finally:
            self._deferring = False

    def raise_if_pending(self) -> None:
        """A signal that arrived during the last tick, raised now."""
        if self._pending is not None:
            self._raise(self._pending)


@contextlib.contextmanager
def _stop_on_signals() -> Iterator[_StopSignals]:
    """SIGTERM and SIGINT handled by a :class:`_StopSignals` while in here."""
    signals = _StopSignals()
    previous = {s: signal.signal(s, signals._handle) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield signals
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def parse_bus(config: RunConfig) -> BusSpec:
    """The run's bus spec, or a ConfigError naming ``bus``."""
    try:
        return BusSpec.parse(config.bus)
    except ValueError as error:
        raise ConfigError(f"bus: {error}") from error


def target_options(config: RunConfig, spec: BusSpec, clock: Clock) -> list[str]:
    """Command-line options of ``dualarm-hil target`` for this run."""
    keys = [*TARGET_KEYS, *(["gains"] if config.gains else []),
            *(["realtime_priority"] if config.realtime_priority else [])]
    auth = ["--auth", "stdin"] if config.auth else []  # the key goes through its stdin pipe
    return ["--bus", spec.to_text(), *config.to_argv(keys), *auth, *clock.target_options()]


def build_host(config: RunConfig, bus: Any, clock: Clock, run_dir: Path,
               target: ManagedTarget | None, channel: str, babbler: Babbler | None,
               gui: bool = False, auth_key: bytes | None = None) -> Host:
    """Plant, drive, resolvers, trajectory, faults and logs of the host, from the configuration."""
    from dualarm_hil.host.disturbance import plant_disturbances
    from dualarm_hil.host.drives import make_drive
    from dualarm_hil.host.plant import PlantConfig
    from dualarm_hil.host.resolver import Resolvers
    from dualarm_hil.host.tasks import task_for

    task = task_for(config)
    plant = task.make_plant(PlantConfig(
        period_s=config.period_s, substeps=config.substeps,
        uncertainty_factor=1.0 + config.uncertainty,
        payload_kg=config.payload_kg, gui=gui,
    ), run_dir)
    plant.reset(seed=config.seed)
    plant.disturbances = plant_disturbances(config.faults)
    machine = Machine(plant, make_drive(config.drive), Resolvers(seed=config.seed))
    plan = ControlPlan(
        trajectory=task.make_trajectory(), period_s=config.period_s,
        controller=controller_named(config.controller),
        drive_mode=drive_mode_named(config.drive),
        watchdog_periods=config.watchdog_periods,
        recovery=Recovery(config.recover, config.recover_reset_adaptation, config.reentry_s,
                          config.rearm_interval_periods),
        scored_from_s=task.settle_s,
    )
    faults = FaultLayer(FaultInjector(config.faults, seed=config.seed),
                        target=target, babbler=babbler)
    if babbler is not None:  # each babbler's process up and waiting before the loop
        babbler.prepare([fault for fault in config.faults if isinstance(fault, Babble)])
    recorder = Recorder(TelemetryWriter(run_dir / "telemetry.csv",
                                         hold_back_rows=LATE_HORIZON_PERIODS + 1),
                        open_bus_log(run_dir, config.bus_log, channel, config.start_unix_s))
    return Host(machine, bus, clock, plan, faults, recorder,
                integrity=lambda rejects: HostIntegrity(
                    rejects, plan.drive_mode, config.on_conflict,
                    None if auth_key is None else SecOc(auth_key)))


def _settle_s(config: RunConfig) -> float:
    """The run's settle hold (0 for tasks that bring their own start dwell)."""
    from dualarm_hil.host.tasks import task_class

    return config.settle_s if task_class(config.trajectory).SETTLES else 0.0


def summarize(config: RunConfig, host: Host | None, model: LinkTiming, wall_time_s: float,
              exit_reason: str, complete: bool) -> dict[str, Any]:
    """The summary.json of a run (also of an interrupted one)."""
    ticks = host.tick if host is not None else 0
    sim_time_s = ticks * config.period_s
    summary: dict[str, Any] = {
        "complete": complete,
        "scenario": config.scenario,
        "controller": config.controller,
        "structure": config.structure,
        "clock": config.clock,
        "drive": config.drive,
        "trajectory": config.trajectory,
        "settle_s": _settle_s(config),
        "payload_kg": list(config.payload_kg),
        "uncertainty": config.uncertainty,
        "seed": config.seed,
        "start_unix_s": config.start_unix_s,
        "start_utc": datetime.fromtimestamp(config.start_unix_s, tz=timezone.utc).isoformat(),
        "bus_logs": sorted({"bus.log", bus_log_file_name(config.bus_log)}),
        "period_s": config.period_s,
        "sim_time_s": sim_time_s,
        "wall_time_s": wall_time_s,
        "real_time_factor": sim_time_s / wall_time_s if wall_time_s > 0 else None,
        "loop_real_time_factor": (sim_time_s / host.loop_wall_s
                                  if host is not None and host.loop_wall_s > 0 else None),
        "joints": N_JOINTS,
        "ticks": ticks,
        "bus_load": model.load,
        "exit_reason": exit_reason,
    }
    if host is None:
        summary.update({key: [None] * N_JOINTS for key in ERROR_ROWS})
        summary.update(late_commands=0,
                       missing_commands=0, frames_rejected={"host": {}, "target": {}, "total": 0},
                       dsp_cycles_max=0, dsp_budget_fraction_max=0.0, safe_state=None)
        return summary
    counters = host.counters
    host_rejects = counters.rejects.as_dict()
    target_rejects = {k: v for k, v in counters.target_rejects.items() if k != "missing"}
    summary.update(host.stats.as_dict())
    summary.update(
        late_commands=counters.late_commands,
        missing_commands=max(0, ticks - counters.commands_received),
        commands_received=counters.commands_received,
        idle_commands=counters.idle_commands,
        frames_rejected={"host": host_rejects, "target": counters.target_rejects,
                         "total": sum(host_rejects.values()) + sum(target_rejects.values())},
        foreign_frames=counters.foreign_frames,
        dsp_cycles_max=counters.dsp_cycles_max,
        dsp_budget_fraction_max=counters.dsp_cycles_max * DSP_CYCLE_S / config.period_s,
        safe_state=host.safe_state,
        safe_state_events=host.safe_events,
        recovered=any(e["event"] == "recovered" for e in host.safe_events),
        in_safe_state_at_end=host.in_safe_state,
        faults=config.fault_specs,
        fault_events=host.faults.events,
        fault_counts={**dict(host.faults.counts),
                      "stall_dropped_frames": counters.stall_dropped_frames},
        babble_load_max=max((model.babble_load([f]) for f in host.faults.faults
                             if isinstance(f, Babble)), default=0.0),
        commands_discarded_stale=host.schedule.discarded_stale,
        integrity=host.integrity.summary(),
        clock_overruns=host.clock.overruns,
        host_overrun_periods=counters.host_overrun_periods,
    )
    return summary


def _pass_failed(config: RunConfig, summary: dict[str, Any]) -> str | None:
    for key, limit, what in (
        ("rms_position_error_rad", config.pass_max_rms_position_error_rad, "RMS position error"),
        ("max_position_error_rad", config.pass_max_position_error_rad, "max position error"),
    ):
        values = [v for v in summary[key] if v is not None]
        if limit > 0 and values and max(values) > limit:
            return f"pass criterion failed: {what} {max(values):.4g} rad > {limit:g} rad"
    return None


def _check_gains(config: RunConfig) -> None:
    """A bad gain set is a configuration error here, before the target starts (exit 2)."""
    from dualarm_hil.dsp_target.gains import ControllerError, load_gains

    if config.gains:
        try:
            load_gains(config.gains)
        except (ControllerError, OSError) as error:
            raise ConfigError(str(error)) from None


def _progress(ticks: int, enabled: bool, status: Callable[[], str]) -> Any:
    """A progress bar on stderr showing simulated time and the real-time factor."""
    if not enabled:
        return contextlib.nullcontext()
    return click.progressbar(length=ticks, label="simulating", file=sys.stderr, show_eta=True,
                             width=30, item_show_func=lambda _: status())


def with_start_time(config: RunConfig) -> RunConfig:
    """The configuration with the run's wall-clock start (kept if given and the clock keeps
    it: the virtual clock, whose bus-log stamps then repeat for the same seed and start)."""
    if config.start_unix_s and CLOCKS[config.clock].keeps_given_start:
        return config
    return dataclasses.replace(config, start_unix_s=round(time.time(), 6))


def execute_run(config: RunConfig, out: Path | None = None, progress: bool = True,
                plot: bool = True, with_target: bool = True, gui: bool = False,
                force: bool = False, auth_key: bytes | None = None) -> RunResult:
    """Run the bench once; never raises for a run-time failure (it is in the exit code).

    ``auth_key``: the key shared with a target started by hand (``host --auth-key``); a
    started target gets a new random key per run."""
    config = with_start_time(config.validate())
    if config.auth and not with_target and auth_key is None:
        raise ConfigError("auth: a target started by hand shares its key through a file: "
                          "`dualarm-hil keygen FILE`, then `target --auth FILE` and "
                          "`host --auth-key FILE`")
    if with_target:
        _check_gains(config)
    spec = parse_bus(config)
    timing = link_timing(spec, config.period_s)
    channel = claim_free(spec, "host", ("target",) if with_target else ())
    try:
        if channel.spec != spec:
            click.echo(f"dualarm-hil: channel {spec.channel} has an active bench; this run "
                       f"uses {channel.spec.channel}", err=True)
            spec = channel.spec
            config = dataclasses.replace(config, bus=spec.to_text())
        return _run_on_channel(config, spec, timing, out, progress, plot, with_target, gui,
                               force, auth_key)
    finally:
        channel.release()


def _run_on_channel(config: RunConfig, spec: BusSpec, timing: LinkTiming, out: Path | None,
                    progress: bool, plot: bool, with_target: bool, gui: bool, force: bool,
                    auth_key: bytes | None) -> RunResult:
    """:func:`execute_run` once this process holds the channel's host place."""
    try:
        run_dir = new_run_dir(out, config.scenario, force)
    except RunDirError as error:
        raise ConfigError(str(error)) from None
    (run_dir / "config.toml").write_text(config.to_toml())
    _warn_log_volume(config)
    write_summary(run_dir, summarize(config, None, timing, 0.0, "running", complete=False))
    started = time.perf_counter()
    host: Host | None = None
    target: ManagedTarget | None = None
    clock = make_clock(config.clock, timing, config.start_unix_s)
    babbler = clock.babble_processes(spec.to_text())
    if not config.auth:
        auth_key = None
    elif with_target:
        auth_key = new_key()  # in memory and the target's stdin only
    exit_code, reason, complete = EXIT_OK, "completed", False
    try:
        with _stop_on_signals() as signals:
            try:
                bus = open_bus(spec)
            except (can.CanError, OSError, ValueError) as error:
                raise _BusStartError(f"cannot open bus {spec.to_text()}: {error}") from None
            set_spin(bus, clock.bus_spin_s)
            try:
                if with_target:
                    target = ManagedTarget(target_options(config, spec, clock),
                                           run_dir / "target.log",
                                           ready_timeout_s=config.start_timeout_s,
                                           secret=None if auth_key is None
                                           else auth_key.hex().encode() + b"\n")
                    target.start()
                host = build_host(config, bus, clock, run_dir, target, spec.channel, babbler,
                                  gui, auth_key)
                if target is None:
                    click.echo(f"dualarm-hil host: waiting for the target on {spec.to_text()} "
                               f"(up to {config.start_timeout_s:g} s; start it with "
                               f"`dualarm-hil target --bus {spec.to_text()}`)", err=True)
                host.arm_target(timeout_s=config.start_timeout_s)
                clock.warm_up(host)
                exit_code, reason, complete = _loop(config, host, progress, signals, run_dir)
            finally:
                if host is not None:
                    host.disarm_target()
                bus.shutdown()
    except TargetNotResponding as error:
        exit_code, reason = EXIT_TARGET, (
            f"target failed to start: {error}" if with_target else
            f"no target answered on {spec.to_text()} within {config.start_timeout_s:g} s")
    except _BusStartError as error:
        exit_code, reason = EXIT_TARGET, str(error)
    except _Interrupted as error:
        exit_code, reason = 130, f"interrupted by {error}"
    except OSError as error:  # a full disk, a file size limit: the run cannot go on
        exit_code, reason, complete = EXIT_FAILED, f"run failed: {_one_line(error)}", False
    except Exception as error:  # a plant or codec error: said in one line, never "completed"
        exit_code, reason, complete = EXIT_FAILED, f"run failed: {_one_line(error)}", False
    finally:
        ignored = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGTERM, signal.SIGINT)}
        try:
            summary = _finish(config, host, target, babbler, timing, started, run_dir, plot,
                              exit_code, reason, complete)
        finally:
            for sig, handler in ignored.items():
                signal.signal(sig, handler)
    return RunResult(run_dir, summary["exit_code"], summary)


def _one_line(error: BaseException) -> str:
    text = " ".join(str(error).split())
    return f"{type(error).__name__}: {text}" if text else type(error).__name__


class _BusStartError(Exception):
    """The bus could not be opened (exit 3)."""


def _finish(config: RunConfig, host: Host | None, target: ManagedTarget | None,
            babbler: Babbler | None, timing: LinkTiming, started: float, run_dir: Path,
            plot: bool, exit_code: int, reason: str, complete: bool) -> dict[str, Any]:
    """Stop the target, close the logs, write the final summary (and plots); the summary."""
    try:
        if babbler is not None:
            babbler.stop_all()
    finally:
        target_code = target.stop() if target is not None else None
    try:
        _close_logs(host)
    except OSError as error:
        if exit_code == EXIT_OK:
            exit_code, reason, complete = EXIT_FAILED, f"run failed: {_one_line(error)}", False
    summary = summarize(config, host, timing, time.perf_counter() - started, reason, complete)
    summary["target_exit_code"] = target_code
    if complete and exit_code == EXIT_OK:
        failed = _pass_failed(config, summary)
        if failed:
            exit_code, summary["exit_reason"] = EXIT_FAILED, failed
    summary["exit_code"] = exit_code
    title = f"{config.scenario} ({config.controller})"
    try:
        if host is not None and host.tick > 0:
            from dualarm_hil.host.tasks import task_for, task_results
            summary.update(task_results(task_for(config), run_dir, title, plot))
        from dualarm_hil.host.disturbance import disturbance_summary
        summary["disturbances"] = disturbance_summary(config.faults)
        write_summary(run_dir, summary)
        if plot and host is not None and host.tick > 0:
            from dualarm_hil.host.plots import plot_run
            plot_run(run_dir, title)
    except OSError as error:  # e.g. the disk is full: the summary of the start stays
        click.echo(f"dualarm-hil: error: cannot finish {run_dir}: {_one_line(error)}", err=True)
    return summary


def _warn_log_volume(config: RunConfig) -> None:
    expected_mb = LOG_MB_PER_SIM_S * config.duration_s
    if expected_mb > WARN_LOG_MB and not 0 < config.max_log_mb < expected_mb:
        click.echo(f"dualarm-hil: warning: this run will write about {expected_mb:.0f} MB "
                   f"({LOG_MB_PER_SIM_S:g} MB per simulated second); --max-log-mb caps it",
                   err=True)


def _log_mb(run_dir: Path) -> float:
    return sum(entry.stat().st_size for entry in os.scandir(run_dir) if entry.is_file()) / 1e6


def _loop(config: RunConfig, host: Host, progress: bool, signals: _StopSignals,
          run_dir: Path | None = None) -> tuple[int, str, bool]:
    """Tick until the end; stop early at the safe state unless recovery is on, or at a
    signal once the tick under way has ended."""
    ticks = config.ticks
    if config.realtime_priority:
        from dualarm_hil.common.scheduling import apply_scheduling

        for note in apply_scheduling(config.realtime_priority, ()):
            click.echo(f"dualarm-hil host: {note}", err=True)
    started = time.perf_counter()

    def status() -> str:
        sim_s = host.tick * config.period_s
        return f"t = {sim_s:.2f} s, RTF {sim_s / max(time.perf_counter() - started, 1e-9):.2f}"

    with (_progress(ticks, progress, status) as bar, host.clock.pacing(),
          signals.between_ticks()):
        for tick in range(ticks):
            host.run_tick()
            signals.raise_if_pending()
            if bar is not None and tick % 100 == 99:
                bar.update(100, tick)
            if host.in_safe_state and not config.recover:
                return _safe_exit(host)
            if (config.max_log_mb and run_dir is not None and tick % LOG_CHECK_TICKS == 0
                    and _log_mb(run_dir) > config.max_log_mb):
                return (EXIT_FAILED, f"log cap reached at tick {tick}: the run directory "
                        f"passed {config.max_log_mb:g} MB (--max-log-mb)", False)
    if host.safe_state is not None:
        code, reason, _ = _safe_exit(host)
        return code, reason, True
    return EXIT_OK, "completed", True


def _safe_exit(host: Host) -> tuple[int, str, bool]:
    first = host.safe_state or {"tick": host.tick, "cause": "?"}
    died = not host.target_alive()
    reason = safe_state_text(first)
    if host.safe_events and host.safe_events[-1]["event"] == "recovered":
        reason += " (recovered)"
    return (EXIT_TARGET if died else EXIT_FAILED), reason, False


def _close_logs(host: Host | None) -> None:
    if host is None:
        return
    try:
        host.finish()
    finally:
        host.plant.close()


def safe_state_text(safe_state: dict[str, Any] | None) -> str:
    """``safe state: none`` or ``safe state at tick 1003: missing commands`` (no Python
    reprs on the console)."""
    if not safe_state:
        return "safe state: none"
    return f"safe state at tick {safe_state['tick']}: {safe_state['cause']}"


def summary_table(summary: dict[str, Any]) -> str:
    """The end-of-run table: per joint errors and current, then the counters (only the
    exit line when no tick ran: no table of zeros)."""
    if not summary["ticks"]:
        return f"no tick ran\nexit: {summary['exit_reason']}"
    lines = [f"{'joint':>5} {'RMS pos err (mrad)':>19} {'max pos err (mrad)':>19} "
             f"{'RMS vel err (rad/s)':>20} {'peak current (A)':>17}"]
    for j in range(summary["joints"]):
        values = [summary[k][j] for k in ("rms_position_error_rad", "max_position_error_rad",
                                         "rms_velocity_error_rad_s", "peak_current_a")]
        if any(v is None for v in values):
            continue
        lines.append(f"{j + 1:>5} {values[0] * 1e3:>19.3f} {values[1] * 1e3:>19.3f} "
                     f"{values[2]:>20.4f} {values[3]:>17.3f}")
    rms = [v for v in summary["rms_position_error_rad"] if v is not None]
    if rms:
        lines.append(f"{'mean':>5} {np.mean(rms) * 1e3:>19.3f}")
    lines.append(
        f"ticks {summary['ticks']}  sim {summary['sim_time_s']:.3f} s  wall "
        f"{summary['wall_time_s']:.2f} s  bus load "
        f"{summary['bus_load'] * 100:.1f} %  DSP max {summary['dsp_cycles_max']} cycles "
        f"({summary['dsp_budget_fraction_max'] * 100:.1f} % of Ts)"
    )
    lines.append(f"RTF {summary.get('loop_real_time_factor') or 0:.2f} (the tick loop alone; "
                 f"{summary['real_time_factor'] or 0:.2f} with start-up)")
    lines.append(
        f"commands late {summary['late_commands']}  missing {summary['missing_commands']}  "
        f"frames rejected {summary['frames_rejected']['total']}"
    )
    lines.append(safe_state_text(summary.get("safe_state")))
    lines.append(f"exit: {summary['exit_reason']}")
    return "\n".join(lines)
