"""The DBC: well-formed for cantools' tools, priorities, E2E fields, units and ranges."""

from __future__ import annotations

import itertools
import subprocess
import sys
from pathlib import Path

import can
import pytest

from dualarm_hil.protocol import codec
from dualarm_hil.protocol.codec import DriveMode, NodeId, TargetState
from dualarm_hil.protocol.database import DBC_PATH, load_database, message, messages
from dualarm_hil.protocol.errors import UnknownIdError

CANTOOLS = Path(sys.executable).with_name("cantools")
FD_LENGTHS = {0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64}
NAMES = [m.name for m in messages()]


def test_cantools_dump_lists_every_message() -> None:
    result = subprocess.run(
        [str(CANTOOLS), "dump", str(DBC_PATH)], capture_output=True, text=True, timeout=60,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    for name in NAMES:
        assert f"Name:           {name}" in result.stdout


def _cantools_decode(log_text: str) -> str:
    result = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", "--single-line", str(DBC_PATH)],
        input=log_text, capture_output=True, text=True, timeout=60, check=False,
    )
    assert result.returncode == 0, result.stderr
    return result.stdout


def test_hand_written_candump_fd_lines_decode_with_cantools() -> None:
    # candump -L prints CAN FD frames as ID##<flags nibble><data>; flags 1 = BRS.
    frames = [
        codec.encode_sync(42),
        codec.encode_command(42, DriveMode.PWM, [0.5] * 8),
        codec.encode_heartbeat(7, NodeId.TARGET, TargetState.RUNNING),
    ]
    log = "".join(
        f"(1700000000.{k:06d}) vcan0 {can_id:03X}##1{data.hex().upper()}\n"
        for k, (can_id, data) in enumerate(frames)
    )
    lines = _cantools_decode(log).splitlines()
    assert len(lines) == 3
    assert f"SYNC(Crc: {frames[0][1][0]}, Tick: 42 tick, Mac: 0)" in lines[0]
    assert "COMMAND(" in lines[1]
    assert "Mode: PWM" in lines[1]
    assert "Duty_J8: 0.5" in lines[1]
    assert "HEARTBEAT_TARGET(" in lines[2]
    assert "NodeId: TARGET, State: RUNNING" in lines[2]


def test_a_python_can_log_of_our_frames_decodes_with_cantools(tmp_path: Path) -> None:
    log_path = tmp_path / "run.log"
    writer = can.CanutilsLogWriter(str(log_path), channel="vcan0")
    frames = [
        codec.encode_sensor(3, [-5, 0, 5, 10, 8096, -8096, 2**31 - 1, -(2**31)]),
        *codec.encode_references(3, [0.5] * 8, [-1.25] * 8, [100.0] * 8),
        codec.encode_sync(3),
        codec.encode_status(3, 4321, TargetState.ARMED, [1, 0, 0, 0, 0, 0, 2, 0, 5, 0, 0]),
    ]
    for k, encoded in enumerate(frames):
        writer.on_message_received(codec.to_can_message(encoded, timestamp=1700000000 + k / 1e3))
    writer.stop()
    lines = _cantools_decode(log_path.read_text()).splitlines()
    assert [line.split(" :: ")[1].split("(")[0] for line in lines] == [
        "SENSOR", "REFERENCE_A", "REFERENCE_B", "SYNC", "STATUS",
    ]
    assert "Count_J7: 2147483647 counts, Count_J8: -2147483648 counts" in lines[0]
    assert "QdRef_J5: -1.25 rad/s" in lines[2]
    assert "DspCycles: 4321 cycles, State: ARMED, RejectCrc: 1 frames" in lines[4]
    assert "RejectConflict: 5 frames" in lines[4]


def test_every_message_is_standard_can_fd_with_a_valid_length() -> None:
    for m in messages():
        assert m.is_fd, m.name
        assert not m.is_extended_frame, m.name
        assert m.frame_id <= 0x7FF, m.name
        assert m.length in FD_LENGTHS, m.name


def test_every_message_has_the_crc_then_a_tick_or_alive_counter() -> None:
    for m in messages():
        first, second = sorted(m.signals, key=lambda s: s.start)[:2]
        assert (first.name, first.start, first.length) == ("Crc", 0, 8), m.name
        assert (second.name, second.start) in (("Tick", 8), ("Alive", 8)), m.name
        assert (second.length, second.is_signed) in ((32, False), (8, False)), m.name


def test_ids_follow_the_priorities() -> None:
    ids = {m.name: m.frame_id for m in messages()}
    order = [
        ["SYNC"], ["COMMAND", "STATUS"], ["SENSOR", "REFERENCE_A", "REFERENCE_B"], ["ARM"],
        ["HEARTBEAT_HOST", "HEARTBEAT_TARGET"],
    ]
    for higher, lower in itertools.pairwise(order):
        assert max(ids[n] for n in higher) < min(ids[n] for n in lower), (higher, lower)
    assert {ids["HEARTBEAT_HOST"], ids["HEARTBEAT_TARGET"]} == {0x700 + n for n in NodeId}


def test_every_signal_has_a_range_and_physical_ones_a_unit() -> None:
    units = {"Tick": "tick", "Count": "counts", "QRef": "rad", "QdRef": "rad/s",
             "QddRef": "rad/s^2", "Current": "A", "DspCycles": "cycles", "Reject": "frames"}
    for m in messages():
        for s in m.signals:
            assert s.minimum is not None and s.maximum is not None, (m.name, s.name)
            assert s.minimum < s.maximum, (m.name, s.name)
            prefix = s.name.split("_")[0]
            prefix = "Reject" if prefix.startswith("Reject") else prefix
            if prefix in units:
                assert s.unit == units[prefix], (m.name, s.name)


def test_enums_have_value_tables() -> None:
    for name, signal in [("COMMAND", "Mode"), ("STATUS", "State"), ("ARM", "Command"),
                         ("ARM", "Controller"), ("ARM", "DriveMode"), ("ARM", "ResetAdaptation"),
                         ("HEARTBEAT_HOST", "State"), ("HEARTBEAT_TARGET", "NodeId")]:
        choices = message(name).get_signal_by_name(signal).choices
        assert choices, (name, signal)
    specifics = load_database().dbc
    assert specifics is not None
    assert {"TargetState", "DriveMode"} <= set(specifics.value_tables)


def test_the_reference_is_split_by_arm_in_float32() -> None:
    for name, joints in [("REFERENCE_A", range(1, 5)), ("REFERENCE_B", range(5, 9))]:
        floats = {s.name for s in message(name).signals if s.is_float and s.length == 32}
        assert floats == {f"{p}_J{j}" for p in ("QRef", "QdRef", "QddRef") for j in joints}


@pytest.mark.parametrize("key", ["NOPE", 0x123], ids=["name", "id"])
def test_unknown_messages_are_named_in_the_error(key: str | int) -> None:
    with pytest.raises(UnknownIdError, match="known: SYNC \\(0x010\\)"):
        message(key)


def test_database_is_loaded_once() -> None:
    assert load_database() is load_database()
