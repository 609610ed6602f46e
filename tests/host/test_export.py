"""MCAP export: a real run (with a fault window and a recovered safe state) exported by
``run --mcap`` and ``export``, read back with the mcap reader, checked against telemetry,
the bus log and the summary, every message valid against its channel's JSON schema."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import uuid
from pathlib import Path
from typing import Any

import can
import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from dualarm_hil.host.export import JOINT_FIELDS, NS_PER_S, TOPICS, read_mcap
from dualarm_hil.host.telemetry import Telemetry

pytestmark = pytest.mark.hil


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("export") / "run"
    done = subprocess.run(
        [sys.executable, "-m", "dualarm_hil", "run", "--bus", f"uvcan:t{uuid.uuid4().hex[:10]}",
         "--out", str(out), "--duration", "0.4", "--settle", "0", "--no-plot", "--mcap",
         "--fault", "bus-off@0.1..0.12", "--recover"],
        capture_output=True, text=True, timeout=240)
    assert done.returncode in (0, 1), done.stdout + done.stderr
    assert "mcap: " in done.stdout
    return out


def _summary(run_dir: Path) -> dict[str, Any]:
    result: dict[str, Any] = json.loads((run_dir / "summary.json").read_text())
    return result


def test_counts_match_telemetry_bus_log_and_events(run_dir: Path) -> None:
    messages = read_mcap(run_dir / "run.mcap")
    summary = _summary(run_dir)
    ticks = len(Telemetry(run_dir / "telemetry.csv"))
    assert ticks == summary["ticks"] == 400
    assert {t: len(messages.get(t, [])) for t in ("/joint_states", "/target", "/link")} == {
        "/joint_states": ticks, "/target": ticks, "/link": ticks}
    frames = list(can.LogReader(run_dir / "bus.log"))
    assert len(messages["/can"]) == len(frames)
    assert [m["id"] for m in messages["/can"]] == [f.arbitration_id for f in frames]
    assert [m["data_hex"] for m in messages["/can"]] == [bytes(f.data).hex() for f in frames]
    assert summary["safe_state_events"], "the bus-off window should trip the watchdog"
    expected_events = len(summary["fault_events"]) + len(summary["safe_state_events"])
    assert len(messages["/events"]) == expected_events
    texts = [m["message"] for m in messages["/events"]]
    assert any(t.startswith("fault start: bus-off") for t in texts)
    assert any(t.startswith("safe state enter") for t in texts)


def test_joint_values_are_the_telemetrys(run_dir: Path) -> None:
    telemetry = Telemetry(run_dir / "telemetry.csv")
    messages = read_mcap(run_dir / "run.mcap")
    for column, field in JOINT_FIELDS.items():
        got = np.array([m[field] for m in messages["/joint_states"]])
        np.testing.assert_array_equal(got, telemetry.joints(column), err_msg=field)
    latency = [m["latency_s"] for m in messages["/link"]]
    for value, expected in zip(latency, telemetry.column("latency_s"), strict=True):
        assert (value is None) if math.isnan(expected) else value == expected
    assert [m["safe"] for m in messages["/target"]] == [bool(v) for v in
                                                        telemetry.column("safe")]
    assert messages["/joint_states"][0]["name"][4] == "J5 right"


def test_log_times_are_the_runs_start_plus_simulated_time(run_dir: Path) -> None:
    start_ns = round(_summary(run_dir)["start_unix_s"] * NS_PER_S)
    t_s = Telemetry(run_dir / "telemetry.csv").column("t_s")
    with (run_dir / "run.mcap").open("rb") as stream:
        reader = make_reader(stream)
        times = [m.log_time for _, channel, m in reader.iter_messages(topics=["/joint_states"])]
        summary = reader.get_summary()
    assert summary is not None
    assert times == [start_ns + round(t * NS_PER_S) for t in t_s]
    schemas = {s.name: s.encoding for s in summary.schemas.values()}
    assert schemas["foxglove.Log"] == "jsonschema"
    assert all(c.message_encoding == "json" for c in summary.channels.values())
    assert sorted(c.topic for c in summary.channels.values()) == sorted(TOPICS)


def test_every_message_is_valid_against_its_schema(run_dir: Path) -> None:
    with (run_dir / "run.mcap").open("rb") as stream:
        for schema, _, message in make_reader(stream).iter_messages():
            assert schema is not None
            jsonschema.validate(json.loads(message.data), json.loads(schema.data))


def test_export_command_writes_the_same_file(run_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "again.mcap"
    done = subprocess.run([sys.executable, "-m", "dualarm_hil", "export", str(run_dir),
                           "--mcap", str(out)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert read_mcap(out) == read_mcap(run_dir / "run.mcap")


def test_export_of_a_directory_without_a_run_is_exit_2(tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, "-m", "dualarm_hil", "export", str(tmp_path)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert done.stderr.strip().count("\n") == 0 and "telemetry.csv" in done.stderr
