"""Bus logs in candump -L, ASC, BLF and MF4, read back by python-can's readers frame for
frame; one time base (Unix time) for every frame of a run in both clocks."""

from __future__ import annotations

import json
import subprocess
import sys
import uuid
from datetime import datetime
from pathlib import Path

import can
import pytest

from dualarm_hil.host.config import ConfigError, RunConfig
from dualarm_hil.host.logformats import (
    BUS_LOG_FORMATS,
    bus_log_file_name,
    open_bus_log,
    read_bus_log,
)
from dualarm_hil.protocol import codec

START_UNIX_S = 1_797_000_000.25  # 2026-12-11 14:40 UTC: a converted log shows it, not 1970
#: How far each format keeps an absolute time stamp (ASC's start line has milliseconds).
ABSOLUTE_TOLERANCE_S = {"log": 1e-6, "asc": 1e-3, "blf": 1e-6, "mf4": 1e-6}


def _frames() -> list[tuple[float, can.Message]]:
    fd = [can.Message(arbitration_id=0x010 + i, data=bytes(range(i, i + 48)), is_fd=True,
                      bitrate_switch=True, is_extended_id=False) for i in range(6)]
    fd_no_brs = can.Message(arbitration_id=0x123, data=bytes(12), is_fd=True,
                            bitrate_switch=False, is_extended_id=False)
    classic = can.Message(arbitration_id=0x7FF, data=b"\x01\x02\x03", is_extended_id=False)
    frames = [*fd, fd_no_brs, classic]
    return [(START_UNIX_S + 0.000137 * i + 0.001 * (i // 3), m) for i, m in enumerate(frames)]


@pytest.mark.parametrize("name", list(BUS_LOG_FORMATS))
def test_every_format_reads_back_frame_for_frame(tmp_path: Path, name: str) -> None:
    written = _frames()
    log = open_bus_log(tmp_path, name, "vcan0", START_UNIX_S)
    log._flush_every = 3  # several chunks reach the sink
    for stamp, msg in written:
        log.write(msg, stamp)
    log.close()
    log.close()  # idempotent
    path = tmp_path / f"bus{BUS_LOG_FORMATS[name]}"
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted({"bus.log", path.name})
    read = read_bus_log(path)
    assert len(read) == len(written)
    for (stamp, sent), got in zip(written, read, strict=True):
        assert got.arbitration_id == sent.arbitration_id
        assert bytes(got.data) == bytes(sent.data)
        assert (got.is_fd, got.bitrate_switch) == (sent.is_fd, sent.bitrate_switch)
        assert got.timestamp == pytest.approx(stamp, abs=ABSOLUTE_TOLERANCE_S[name])
        assert got.timestamp - read[0].timestamp == pytest.approx(stamp - written[0][0],
                                                                  abs=2e-6)
    assert datetime.fromtimestamp(read[0].timestamp).year == 2026


def test_mf4_opens_in_asammdf_with_the_runs_start(tmp_path: Path) -> None:
    from asammdf import MDF

    written = _frames()
    log = open_bus_log(tmp_path, "mf4", "vcan0", START_UNIX_S)
    for stamp, msg in written:
        log.write(msg, stamp)
    log.close()
    mdf = MDF(tmp_path / "bus.mf4")
    assert mdf.header.start_time.timestamp() == pytest.approx(START_UNIX_S, abs=1e-6)
    ids = mdf.get("CAN_DataFrame.ID")
    assert list(ids.samples) == [m.arbitration_id for _, m in written]
    assert list(ids.timestamps) == pytest.approx([t - START_UNIX_S for t, _ in written],
                                                 abs=1e-6)
    assert list(mdf.get("CAN_DataFrame.EDL").samples) == [int(m.is_fd) for _, m in written]
    assert list(mdf.get("CAN_DataFrame.BRS").samples) == [int(m.bitrate_switch)
                                                          for _, m in written]
    assert list(mdf.get("CAN_DataFrame.DataLength").samples) == [len(m.data)
                                                                 for _, m in written]
    mdf.close()


@pytest.mark.parametrize(("text", "expected"), [
    ("log", "bus.log"), ("asc", "bus.asc"), ("blf", "bus.blf"), ("mf4", "bus.mf4"),
    ("can.BLF", "can.BLF"), ("run.asc", "run.asc"), ("bus.log", "bus.log"),
], ids=["log", "asc", "blf", "mf4", "upper-suffix", "named-asc", "candump"])
def test_bus_log_names(text: str, expected: str) -> None:
    assert bus_log_file_name(text) == expected


@pytest.mark.parametrize("text", ["trc", "bus.csv", "../bus.log", "sub/bus.asc", ".asc",
                                  "other.log"],
                         ids=["trc", "csv", "parent", "subdir", "no-stem", "second-candump"])
def test_bad_bus_log_is_a_config_error_naming_the_key(text: str) -> None:
    with pytest.raises(ConfigError, match=r"^bus_log: "):
        RunConfig(bus_log=text).validate()


# ---------------------------------------------------------------- end to end (real processes)
def _run(out: Path, *extra: str) -> dict[str, object]:
    done = subprocess.run(
        [sys.executable, "-m", "dualarm_hil", "run", "--bus", f"uvcan:t{uuid.uuid4().hex[:10]}",
         "--out", str(out), "--no-plot", "--settle", "0", *extra], capture_output=True,
        text=True, timeout=240)
    assert done.returncode == 0, done.stdout + done.stderr
    summary: dict[str, object] = json.loads((out / "summary.json").read_text())
    return summary


@pytest.mark.hil
def test_lockstep_blf_is_stamped_from_the_runs_start(tmp_path: Path) -> None:
    summary = _run(tmp_path / "run", "--duration", "0.2", "--bus-log", "blf")
    start = float(summary["start_unix_s"])  # type: ignore[arg-type]
    assert summary["bus_logs"] == ["bus.blf", "bus.log"]
    assert f"start_unix_s = {start!r}" in (tmp_path / "run" / "config.toml").read_text()
    period_s = float(summary["period_s"])  # type: ignore[arg-type]
    frames = read_bus_log(tmp_path / "run" / "bus.blf")
    candump = read_bus_log(tmp_path / "run" / "bus.log")
    assert [(m.arbitration_id, bytes(m.data)) for m in frames] == [
        (m.arbitration_id, bytes(m.data)) for m in candump]
    assert [m.timestamp for m in frames] == pytest.approx([m.timestamp for m in candump],
                                                          abs=1e-6)
    syncs = [m for m in frames if m.arbitration_id == codec.SYNC_ID]
    assert len(syncs) == summary["ticks"] == 200
    for k, sync in enumerate(syncs):  # SYNC(k) ends on the bus within period k
        assert k * period_s <= sync.timestamp - start < (k + 1) * period_s + 1e-6
    assert all(start - 1e-6 <= m.timestamp <= start + 0.25 for m in frames)


@pytest.mark.hil
def test_wall_clock_log_has_one_time_base(tmp_path: Path) -> None:
    summary = _run(tmp_path / "run", "--duration", "0.3", "--clock", "wall",
                   "--watchdog-periods", "5000")
    start = float(summary["start_unix_s"])  # type: ignore[arg-type]
    wall_s = float(summary["wall_time_s"])  # type: ignore[arg-type]
    frames = read_bus_log(tmp_path / "run" / "bus.log")
    arm = [m for m in frames if m.arbitration_id == codec.ARM_ID]
    assert arm, "no ARM frame logged"
    assert all(start <= m.timestamp <= start + wall_s for m in frames)
