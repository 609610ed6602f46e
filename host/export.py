"""MCAP export of a run for robotics tools (Foxglove, ``mcap`` CLI, ROS 2 tooling).

``dualarm-hil export RUN --mcap FILE`` writes one MCAP file of JSON messages, each
channel with a JSON schema, stamped on the run's one time base (Unix time: the run's
start + the tick's simulated time; CAN frames with their bus-log stamps):

| topic           | schema                | one message per    | content                        |
|-----------------|-----------------------|--------------------|--------------------------------|
| /joint_states   | dualarm.JointStates   | tick               | per joint J1..J8: reference,   |
|                 |                       |                    | position, true and estimated   |
|                 |                       |                    | velocity, error, command, current |
| /target         | dualarm.TargetState   | tick               | state, DSP cycles, safe        |
| /link           | dualarm.Link          | tick               | latency, late, missing         |
| /events         | foxglove.Log          | fault/safe event   | level, message, name           |
| /can            | dualarm.CanFrame      | frame of bus.log   | id, DBC name, FD flags, data   |

Units are in the field names (rad, rad/s, A, s). ``foxglove.Log`` is Foxglove's own
schema, so its Log panel lists the events; the others plot in its Plot panel
(``/joint_states.position_rad[1]``).
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import click

from dualarm_hil.host.telemetry import Telemetry
from dualarm_hil.protocol.codec import TargetState

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on 3.10 only
    import tomli as tomllib

NS_PER_S = 1_000_000_000
#: Telemetry columns (per joint) -> field of /joint_states.
JOINT_FIELDS = {
    "q_r": "reference_rad", "q": "position_rad", "qd_r": "reference_velocity_rad_s",
    "qd": "velocity_rad_s", "qd_est": "velocity_estimate_rad_s", "e": "error_rad",
    "cmd": "command", "current": "current_a",
}
LOG_LEVEL = {"info": 2, "warning": 3, "error": 4}  # foxglove.Log levels


def _number_array(description: str) -> dict[str, Any]:
    return {"type": "array", "items": {"type": "number"}, "description": description}


_TIME = {"type": "object", "title": "time",
         "properties": {"sec": {"type": "integer", "minimum": 0},
                        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}

SCHEMAS: dict[str, dict[str, Any]] = {
    "dualarm.JointStates": {
        "type": "object", "title": "dualarm.JointStates",
        "properties": {
            "timestamp": _TIME, "tick": {"type": "integer"}, "t_s": {"type": "number"},
            "name": {"type": "array", "items": {"type": "string"}},
            "reference_rad": _number_array("reference position q_r"),
            "position_rad": _number_array("plant position q"),
            "reference_velocity_rad_s": _number_array("reference velocity"),
            "velocity_rad_s": _number_array("plant (true) velocity"),
            "velocity_estimate_rad_s": _number_array("velocity from resolver counts, as the "
                                                     "target estimates it"),
            "error_rad": _number_array("position error q_r - q"),
            "command": _number_array("command in effect (A, or duty for the PWM drive)"),
            "current_a": _number_array("motor current"),
        },
    },
    "dualarm.TargetState": {
        "type": "object", "title": "dualarm.TargetState",
        "properties": {"timestamp": _TIME, "tick": {"type": "integer"},
                       "state": {"type": "integer"}, "state_name": {"type": "string"},
                       "dsp_cycles": {"type": "integer"}, "safe": {"type": "boolean"}},
    },
    "dualarm.Link": {
        "type": "object", "title": "dualarm.Link",
        "properties": {"timestamp": _TIME, "tick": {"type": "integer"},
                       "latency_s": {"type": ["number", "null"]}, "late": {"type": "boolean"},
                       "missing": {"type": "boolean"}},
    },
    "foxglove.Log": {  # Foxglove's well-known schema
        "type": "object", "title": "foxglove.Log",
        "properties": {"timestamp": _TIME,
                       "level": {"type": "integer", "enum": [0, 1, 2, 3, 4, 5]},
                       "message": {"type": "string"}, "name": {"type": "string"},
                       "file": {"type": "string"}, "line": {"type": "integer", "minimum": 0}},
    },
    "dualarm.CanFrame": {
        "type": "object", "title": "dualarm.CanFrame",
        "properties": {"timestamp": _TIME, "id": {"type": "integer"},
                       "name": {"type": "string"}, "is_fd": {"type": "boolean"},
                       "bitrate_switch": {"type": "boolean"},
                       "is_extended_id": {"type": "boolean"}, "dlc": {"type": "integer"},
                       "data_hex": {"type": "string"}},
    },
}
TOPICS = {"/joint_states": "dualarm.JointStates", "/target": "dualarm.TargetState",
          "/link": "dualarm.Link", "/events": "foxglove.Log", "/can": "dualarm.CanFrame"}


def time_of(ns: int) -> dict[str, int]:
    """``{sec, nsec}`` of a Unix time in ns."""
    return {"sec": ns // NS_PER_S, "nsec": ns % NS_PER_S}


def to_ns(t_s: float) -> int:
    """Seconds to integer nanoseconds."""
    return round(t_s * NS_PER_S)


@dataclass
class RunFiles:
    """What the export reads from a run directory."""

    telemetry: Telemetry
    summary: dict[str, Any]
    config: dict[str, Any]
    bus_log: Path | None

    @classmethod
    def read(cls, run_dir: Path) -> RunFiles:
        summary = json.loads((run_dir / "summary.json").read_text())
        config = tomllib.loads((run_dir / "config.toml").read_text())
        bus_log = run_dir / "bus.log"
        return cls(Telemetry(run_dir / "telemetry.csv"), summary, config,
                   bus_log if bus_log.is_file() else None)

    @property
    def start_ns(self) -> int:
        """The run's start (Unix ns): simulated time 0."""
        return to_ns(float(self.summary.get("start_unix_s")
                           or self.config.get("start_unix_s") or 0.0))


def joint_names(n_joints: int) -> list[str]:
    from dualarm_hil.host.plots import joint_label

    return [joint_label(j) for j in range(n_joints)]


def _float(value: float) -> float | None:
    return value if math.isfinite(value) else None


def tick_messages(run: RunFiles) -> Iterator[tuple[str, int, dict[str, Any]]]:
    """(topic, Unix ns, message) of every tick: joint states, target state, link."""
    telemetry, start_ns = run.telemetry, run.start_ns
    names = joint_names(telemetry.n_joints)
    per_joint = {field: telemetry.joints(column) for column, field in JOINT_FIELDS.items()}
    columns = {name: telemetry.column(name) for name in
               ("tick", "t_s", "latency_s", "late", "missing", "dsp_cycles", "target_state",
                "safe")}
    for row in range(len(telemetry)):
        t_s = float(columns["t_s"][row])
        ns = start_ns + to_ns(t_s)
        stamp = time_of(ns)
        tick = int(columns["tick"][row])
        joints = {field: values[row].tolist() for field, values in per_joint.items()}
        yield "/joint_states", ns, {"timestamp": stamp, "tick": tick, "t_s": t_s,
                                               "name": names, **joints}
        state = int(columns["target_state"][row])
        yield "/target", ns, {
            "timestamp": stamp, "tick": tick, "state": state,
            "state_name": _state_name(state),
            "dsp_cycles": int(columns["dsp_cycles"][row]), "safe": bool(columns["safe"][row])}
        yield "/link", ns, {
            "timestamp": stamp, "tick": tick,
            "latency_s": _float(float(columns["latency_s"][row])),
            "late": bool(columns["late"][row]), "missing": bool(columns["missing"][row])}


def _state_name(code: int) -> str:
    try:
        return TargetState(code).name
    except ValueError:
        return "UNKNOWN"


def event_messages(run: RunFiles) -> list[tuple[str, int, dict[str, Any]]]:
    """foxglove.Log messages of the fault and safe-state events, in time order."""
    start_ns = run.start_ns
    events: list[tuple[str, int, dict[str, Any]]] = []
    for event in run.summary.get("fault_events") or []:
        t = start_ns + to_ns(float(event.get("t_s", 0.0)))
        events.append(("/events", t, {
            "timestamp": time_of(t), "level": LOG_LEVEL["warning"], "name": "fault",
            "message": f"fault {event.get('event', '?')}: {event.get('fault', '?')}",
            "file": "", "line": 0}))
    for event in run.summary.get("safe_state_events") or []:
        t = start_ns + to_ns(float(event.get("t_s", 0.0)))
        entered = event.get("event") == "enter"
        text = f"safe state {event.get('event', '?')}"
        if event.get("cause"):
            text += f": {event['cause']}"
        events.append(("/events", t, {
            "timestamp": time_of(t), "level": LOG_LEVEL["error" if entered else "info"],
            "name": "safe_state", "message": text, "file": "", "line": 0}))
    return sorted(events, key=lambda item: item[1])


def frame_messages(bus_log: Path) -> Iterator[tuple[str, int, dict[str, Any]]]:
    """One /can message per frame of the candump log."""
    from dualarm_hil.protocol.database import load_database

    names = {m.frame_id: m.name for m in load_database().messages}
    with can.LogReader(bus_log) as reader:
        for msg in reader:
            ns = to_ns(msg.timestamp)
            yield "/can", ns, {
                "timestamp": time_of(ns), "id": msg.arbitration_id,
                "name": names.get(msg.arbitration_id, ""), "is_fd": msg.is_fd,
                "bitrate_switch": msg.bitrate_switch, "is_extended_id": msg.is_extended_id,
                "dlc": msg.dlc, "data_hex": bytes(msg.data).hex()}


def export_mcap(run_dir: Path, path: Path) -> dict[str, int]:
    """Write the run as an MCAP file; the number of messages per topic."""
    from mcap.writer import Writer

    run = RunFiles.read(run_dir)
    counts = dict.fromkeys(TOPICS, 0)
    with path.open("wb") as stream:
        writer = Writer(stream)
        writer.start(profile="", library="dualarm-hil")
        channels = _register(writer)
        sources: list[Any] = [tick_messages(run), event_messages(run)]
        if run.bus_log is not None:
            sources.append(frame_messages(run.bus_log))
        for source in sources:
            for topic, ns, message in source:
                writer.add_message(channels[topic], log_time=ns, publish_time=ns,
                                   sequence=counts[topic],
                                   data=json.dumps(message, separators=(",", ":")).encode())
                counts[topic] += 1
        writer.finish()
    return counts


def _register(writer: Any) -> dict[str, int]:
    schema_ids = {name: writer.register_schema(name=name, encoding="jsonschema",
                                               data=json.dumps(schema).encode())
                  for name, schema in SCHEMAS.items()}
    return {topic: writer.register_channel(topic=topic, message_encoding="json",
                                           schema_id=schema_ids[schema])
            for topic, schema in TOPICS.items()}


def read_mcap(path: Path) -> dict[str, list[dict[str, Any]]]:
    """Every message of an MCAP file by topic, decoded (for tests and checks)."""
    from mcap.reader import make_reader

    by_topic: dict[str, list[dict[str, Any]]] = {}
    with path.open("rb") as stream:
        for _schema, channel, message in make_reader(stream).iter_messages(log_time_order=False):
            by_topic.setdefault(channel.topic, []).append(json.loads(message.data))
    return by_topic


def _check_run_dir(run_dir: Path) -> Path:
    for name in ("telemetry.csv", "summary.json", "config.toml"):
        if not (run_dir / name).is_file():
            raise click.BadParameter(f"{run_dir} has no {name}", param_hint="RUN_DIR")
    return run_dir


@click.command("export")
@click.argument("run_dir", type=click.Path(path_type=Path, exists=True, file_okay=False))
@click.option("--mcap", "mcap_path", type=click.Path(path_type=Path, dir_okay=False),
              help="MCAP file to write (default: RUN_DIR/run.mcap).")
def export(run_dir: Path, mcap_path: Path | None) -> None:
    """Export a run as MCAP (joint states, target state, latency, events, CAN frames)."""
    out = mcap_path or run_dir / "run.mcap"
    counts = export_mcap(_check_run_dir(run_dir), out)
    click.echo(summary_line(counts, out))


def summary_line(counts: dict[str, int], path: Path) -> str:
    """``mcap: FILE (topic n, ...)``."""
    return f"mcap: {path} (" + ", ".join(f"{t} {n}" for t, n in counts.items()) + ")"
