"""Commands that run the bench: ``run``, ``host``, ``plot``, ``compare``, ``doctor``."""

from __future__ import annotations

import json
import sys
import textwrap
from pathlib import Path
from typing import Any

import click
from click.shell_completion import CompletionItem

from dualarm_hil.host.config import (
    CLOCK_NAMES,
    CONTROLLER_NAMES,
    DRIVE_MODE_NAMES,
    ON_CONFLICT,
    STRUCTURE_NAMES,
    ConfigError,
    build_config,
    list_scenarios,
)
from dualarm_hil.host.payload import PayloadType

DEFAULT_SCENARIO = "paper-joint-4kg"


def complete_scenario(ctx: click.Context, param: click.Parameter,
                      incomplete: str) -> list[CompletionItem]:
    """Shell completion of ``--scenario``: the shipped scenario names."""
    return [CompletionItem(name) for name in list_scenarios() if name.startswith(incomplete)]


def _run_options(command: Any) -> Any:
    """The options shared by ``run`` and ``host`` (command-line values override the scenario)."""
    options = [
        click.option("--scenario", default=DEFAULT_SCENARIO, show_default=True,
                     shell_complete=complete_scenario,
                     help="Scenario name (scenarios/NAME.toml) or a TOML file."),
        click.option("--controller", type=click.Choice(CONTROLLER_NAMES), help="Control law."),
        click.option("--structure", type=click.Choice(STRUCTURE_NAMES),
                     help="Adaptive gain structure."),
        click.option("--gains", help="Gain set name (paper, tuned, pid) or TOML file."),
        click.option("--payload", "payload_kg", metavar=PayloadType.name,
                     help="Payload at the end effectors, kg: one value for both arms or "
                          "LEFT,RIGHT (checked with the scenario's values)."),
        click.option("--uncertainty", type=float,
                     help="Plant inertia scale - 1, e.g. 0.06 for the paper's +6 %."),
        click.option("--trajectory", help="Command-generator trajectory (C, D, b-shape, ...)."),
        click.option("--duration", "duration_s", type=float,
                     help="Simulated time of the trajectory, s (the run adds --settle)."),
        click.option("--settle", "settle_s", type=float,
                     help="Hold of the start pose before the trajectory, s (scenario default "
                          "0.5; 0 starts the trajectory at t = 0)."),
        click.option("--period", "period_s", type=float, help="Control period Ts, s."),
        click.option("--drive", type=click.Choice(DRIVE_MODE_NAMES),
                     help="Drive: current (ideal current drive) or pwm (PWM voltage drive)."),
        click.option("--clock", type=click.Choice(CLOCK_NAMES),
                     help="virtual (lock-step) or wall."),
        click.option("--seed", type=int, help="Seed of every random source."),
        click.option("--bus", help="Bus spec: auto, uvcan:CHANNEL, socketcan:vcan0, ..."),
        click.option("--fault", "extra_faults", multiple=True, metavar="SPEC",
                     help="Inject a fault (repeatable; added to the scenario's faults). "
                          "See `dualarm-hil faults`."),
        click.option("--watchdog-periods", type=int,
                     help="Periods without a valid command before the safe state."),
        click.option("--realtime", "realtime_priority", type=int,
                     help="SCHED_FIFO priority for host and target where permitted (0: off)."),
        click.option("--start-timeout", "start_timeout_s", type=float,
                     help="Seconds the target has to start and arm (default 15; slow machines "
                          "and emulators need more)."),
        click.option("--auth/--no-auth", default=None,
                     help="Authenticate every frame (SecOC style: AES-CMAC, 8 bytes, with a "
                          "freshness value; a random key per run, handed to the target "
                          "through a pipe). See the README's threat model."),
        click.option("--on-conflict", type=click.Choice(ON_CONFLICT),
                     help="What conflicting frames on the bus do: safe (the safe state, "
                          "default) or count."),
        click.option("--recover/--no-recover", default=None,
                     help="Leave the safe state when the target answers again."),
        click.option("--out", callback=_out_dir, metavar="DIR",
                     help="Run directory, new or empty (default: a new folder under runs/). "
                          "A run writes about 2.2 MB per simulated second (telemetry 1.3, "
                          "bus log 0.9)."),
        click.option("--force", is_flag=True, help="Write into a non-empty --out directory."),
        click.option("--max-log-mb", "max_log_mb", type=float,
                     help="End the run cleanly (exit 1) once its files pass this many MB "
                          "(default: no cap; a warning above 1000 MB expected)."),
        click.option("--bus-log", "bus_log", metavar="FORMAT|FILE",
                     help="Bus-log format: log (candump -L, default), asc, blf, mf4; or a file "
                          "name in the run directory whose suffix gives it (can.blf)."),
        click.option("--plot/--no-plot", default=True, show_default=True, help="Draw the PNGs."),
        click.option("--mcap", "mcap", is_flag=True,
                     help="Also export the run as RUN_DIR/run.mcap (see `dualarm-hil export`)."),
        click.option("--gui", "gui", is_flag=True,
                     help="Show the plant in PyBullet's GUI (needs a display; untested where "
                          "there is none)."),
        click.option("--json", "as_json", is_flag=True, help="Print summary.json on stdout."),
    ]
    for option in reversed(options):
        command = option(command)
    return command


def _out_dir(ctx: click.Context, param: click.Parameter, value: str | None) -> Path | None:
    if value is None:
        return None
    if not value.strip():
        raise click.BadParameter("an empty path is no directory", param_hint="--out")
    return Path(value)


class _BusUnavailable(click.ClickException):
    """The run's channel has an active bench: a bus start failure (exit 3)."""

    exit_code = 3


def _execute(scenario: str, out: Path | None, plot: bool, as_json: bool,
             with_target: bool, overrides: dict[str, Any], auth_key: Path | None = None) -> int:
    from dualarm_hil.host.run import execute_run, summary_table
    from dualarm_hil.protocol.benchlock import ChannelBusyError

    mcap, gui = bool(overrides.pop("mcap", False)), bool(overrides.pop("gui", False))
    force = bool(overrides.pop("force", False))
    try:
        key = None
        if auth_key is not None:
            from dualarm_hil.protocol.secoc import read_key_file

            key = read_key_file(auth_key)
            overrides["auth"] = True
        config = build_config(scenario, overrides)
        result = execute_run(config, out=out, progress=not as_json and sys.stderr.isatty(),
                             plot=plot, with_target=with_target, gui=gui, force=force,
                             auth_key=key)
    except ConfigError as error:
        raise click.UsageError(str(error)) from error
    except ChannelBusyError as error:
        raise _BusUnavailable(str(error)) from error
    if mcap and result.summary.get("ticks"):
        from dualarm_hil.host.export import export_mcap, summary_line

        path = result.run_dir / "run.mcap"
        click.echo(summary_line(export_mcap(result.run_dir, path), path), err=as_json)
    if as_json:
        click.echo(json.dumps(result.summary, indent=2))
    else:
        click.echo(summary_table(result.summary))
        click.echo(f"run directory: {result.run_dir}")
    return result.exit_code


@click.command("run")
@_run_options
def run(scenario: str, out: Path | None, plot: bool, as_json: bool, **overrides: Any) -> int:
    """Run the bench: start the DSP target as a child process and run the host."""
    return _execute(scenario, out, plot, as_json, True, overrides)


@click.command("host")
@_run_options
@click.option("--auth-key", "auth_key", type=click.Path(path_type=Path, dir_okay=False),
              help="Authenticate every frame with the key in FILE (made by `dualarm-hil keygen "
                   "FILE`, readable by you only), the one the target got with `--auth FILE`.")
def host(scenario: str, out: Path | None, plot: bool, as_json: bool, auth_key: Path | None,
         **overrides: Any) -> int:
    """Run the host alone against a target started by hand (`dualarm-hil target`)."""
    return _execute(scenario, out, plot, as_json, False, overrides, auth_key)


@click.command("keygen")
@click.argument("path", type=click.Path(path_type=Path, dir_okay=False))
def keygen(path: Path) -> None:
    """Write a new random SecOC key to PATH (mode 0600) for a hand-started pair:
    `dualarm-hil target --auth PATH` and `dualarm-hil host --auth-key PATH`."""
    from dualarm_hil.protocol.secoc import new_key, write_key_file

    try:
        write_key_file(path, new_key())
    except FileExistsError:
        raise click.UsageError(f"{path} exists; a key file is never overwritten") from None
    except OSError as error:
        raise click.UsageError(f"cannot write {path}: {error.strerror}") from None
    click.echo(f"key written to {path} (readable by you only)")


def _run_dir(path: Path) -> Path:
    if not (path / "telemetry.csv").is_file():
        raise click.BadParameter(f"{path} has no telemetry.csv", param_hint="RUN_DIR")
    return path


@click.command("plot")
@click.argument("run_dir", type=click.Path(path_type=Path, exists=True, file_okay=False))
def plot(run_dir: Path) -> None:
    """Redraw tracking.png and errors.png of a run directory."""
    from dualarm_hil.host.plots import plot_run

    for path in plot_run(_run_dir(run_dir)):
        click.echo(str(path))


@click.command("compare")
@click.argument("run_dirs", nargs=-1, required=True,
                type=click.Path(path_type=Path, exists=True, file_okay=False))
@click.option("--out", type=click.Path(path_type=Path), default=Path("compare.png"),
              show_default=True, help="PNG to write.")
def compare(run_dirs: tuple[Path, ...], out: Path) -> None:
    """Errors of several runs on common axes, and their table side by side."""
    from dualarm_hil.host.plots import plot_compare
    from dualarm_hil.host.rundir import read_summary

    dirs = [_run_dir(d) for d in run_dirs]
    summaries = [read_summary(d) for d in dirs]
    labels = [f"{s.get('controller', '?')}:{d.name}" for s, d in zip(summaries, dirs, strict=True)]
    plot_compare(dirs, labels, out)
    click.echo(compare_table(summaries, labels))
    click.echo(f"plot: {out}")


def _mean_or_nan(values: list[float | None]) -> float:
    """The mean of a run's per-joint row (NaN when it scored no tick: the row is null)."""
    known = [v for v in values if v is not None]
    return sum(known) / len(known) if len(known) == len(values) and known else float("nan")


def compare_table(summaries: list[dict[str, Any]], labels: list[str]) -> str:
    """RMS position error (mrad) per joint, one column per run, and the mean."""
    width = max(14, *(len(label) + 2 for label in labels))
    lines = ["joint" + "".join(f"{label:>{width}}" for label in labels)]
    n_joints = min(int(s["joints"]) for s in summaries)
    for j in range(n_joints):
        cells = [s["rms_position_error_rad"][j] for s in summaries]
        lines.append(f"{j + 1:>5}" + "".join(
            f"{(c * 1e3 if c is not None else float('nan')):>{width}.3f}" for c in cells))
    means = [_mean_or_nan(s["rms_position_error_rad"][:n_joints]) for s in summaries]
    lines.append(" mean" + "".join(f"{m * 1e3:>{width}.3f}" for m in means))
    lines.append("(RMS position error, mrad)")
    return "\n".join(lines)


@click.command("doctor")
def doctor() -> None:
    """Versions, PyBullet, the buses available, and the default schedule's bus load."""
    import platform
    from importlib import metadata

    from dualarm_hil.host.linktiming import link_timing
    from dualarm_hil.protocol.bus import (
        BusSpec,
        kernel_can_available,
        resolve_interface,
        vcan_interface_up,
    )

    click.echo(f"python {platform.python_version()} on {platform.system()} {platform.release()}")
    for package in ("dualarm-hil", "numpy", "pybullet", "python-can", "cantools", "anycrc",
                    "matplotlib", "click"):
        try:
            click.echo(f"  {package:<12} {metadata.version(package)}")
        except metadata.PackageNotFoundError:
            click.echo(f"  {package:<12} MISSING")
    try:
        from dualarm_hil.host.quiet_pybullet import pybullet

        client = pybullet.connect(pybullet.DIRECT)
        pybullet.disconnect(client)
        click.echo("pybullet: DIRECT connection ok")
    except Exception as error:  # report, don't crash: this is a diagnostic
        click.echo(f"pybullet: FAILED ({error})")
    kernel = kernel_can_available()
    click.echo(f"kernel SocketCAN (AF_CAN): {'yes' if kernel else 'no'}")
    click.echo(f"vcan0 up: {'yes' if vcan_interface_up('vcan0') else 'no'}")
    spec = BusSpec.parse("auto")
    click.echo(f"bus 'auto' resolves to: {resolve_interface(spec)} on {spec.channel}")
    timing = link_timing(spec, 1e-3)
    click.echo("\n".join(textwrap.wrap(f"default schedule: {timing.description}", width=98,
                                        subsequent_indent="  ")))
    click.echo(f"SYNC ends {timing.frame_ends_s[-1] * 1e6:.1f} µs after t_k; COMMAND wire "
               f"{timing.command_wire_s * 1e6:.1f} µs")


@click.command("faults")
def faults() -> None:
    """List the faults that --fault and scenario files accept, with examples."""
    from dualarm_hil.host.faults import describe_faults

    click.echo(describe_faults())
