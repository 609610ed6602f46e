"""Kernel SocketCAN on ``vcan0`` through the project's bus function (``make test-vcan``).

These run where the kernel has AF_CAN and ``vcan0`` is up: inside the VM that
``devtools/vcan_vm.py`` boots on machines without kernel CAN, or directly on a Linux host.
Elsewhere they are skipped with the reason.
"""

from __future__ import annotations

import collections
import json
import math
import os
import re
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import pytest

from devtools import vcan_vm
from dualarm_hil.protocol.bus import BusSpec, kernel_can_available, open_bus, vcan_interface_up

PROJECT_DIR = Path(__file__).resolve().parents[2]
CHANNEL = "vcan0"
SPEC_TEXT = f"socketcan:{CHANNEL}"
DBC_PATH = PROJECT_DIR / "protocol" / "dualarm.dbc"
FD_PAYLOAD_BYTES = 64
RECEIVE_TIMEOUT_S = 5.0
#: Probe frames that tell a listener is live; outside the DBC's ID range.
PROBE_ID = 0x7FF
#: Bit rate switch flag of a candump FD line (linux/can.h CANFD_BRS).
CANFD_BRS = 0x01

pytestmark = [
    pytest.mark.socketcan,
    pytest.mark.skipif(
        not kernel_can_available(),
        reason="this kernel has no AF_CAN; `make test-vcan` runs these tests inside a VM",
    ),
    pytest.mark.skipif(
        not vcan_interface_up(CHANNEL),
        reason=f"{CHANNEL} is absent or down; create it: sudo modprobe vcan && sudo ip link add "
        f"dev {CHANNEL} type vcan && sudo ip link set {CHANNEL} mtu 72 up",
    ),
]

ECHO_PROCESS = """
import sys
from dualarm_hil.protocol.bus import open_bus
count = int(sys.argv[1])
with open_bus("socketcan:vcan0") as bus:
    print("ready", flush=True)
    for _ in range(count):
        message = bus.recv(timeout=10.0)
        if message is None:
            sys.exit("echo: timed out")
        message.arbitration_id ^= 0x100
        bus.send(message)
"""


@pytest.fixture
def bus() -> Iterator[can.BusABC]:
    with open_bus(BusSpec.parse(SPEC_TEXT)) as opened:
        yield opened


@pytest.fixture
def second_bus() -> Iterator[can.BusABC]:
    with open_bus(BusSpec.parse(SPEC_TEXT)) as opened:
        yield opened


def fd_frame(arbitration_id: int, seed: int, extended: bool = False) -> can.Message:
    data = bytes((seed * 31 + index * 7) & 0xFF for index in range(FD_PAYLOAD_BYTES))
    return can.Message(
        arbitration_id=arbitration_id,
        is_extended_id=extended,
        is_fd=True,
        bitrate_switch=True,
        data=data,
    )


def receive_all(bus: can.BusABC, count: int) -> list[can.Message]:
    received: list[can.Message] = []
    for _ in range(count):
        message = bus.recv(timeout=RECEIVE_TIMEOUT_S)
        assert message is not None, f"timed out after {len(received)} of {count} frames"
        received.append(message)
    return received


def drain(bus: can.BusABC, quiet_s: float = 0.2) -> list[can.Message]:
    received: list[can.Message] = []
    while (message := bus.recv(timeout=quiet_s)) is not None:
        received.append(message)
    return received


def test_opened_through_the_spec_is_kernel_socketcan(bus: can.BusABC) -> None:
    assert type(bus).__name__ == "SocketcanBus"
    assert bus.channel_info.endswith(CHANNEL) or CHANNEL in bus.channel_info


def test_fd_64_byte_frames_round_trip_between_two_processes(bus: can.BusABC) -> None:
    sent = [fd_frame(0x120 + index, index, extended=index % 2 == 1) for index in range(20)]
    echo = subprocess.Popen(
        [sys.executable, "-c", ECHO_PROCESS, str(len(sent))],
        cwd=PROJECT_DIR,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert echo.stdout is not None and echo.stdout.readline().strip() == "ready"
        for message in sent:
            bus.send(message)
        echoed = receive_all(bus, len(sent))
    finally:
        assert echo.wait(timeout=30) == 0
    for original, back in zip(sent, echoed, strict=True):
        assert back.arbitration_id == original.arbitration_id ^ 0x100
        assert back.is_extended_id == original.is_extended_id
        assert back.is_fd and back.bitrate_switch
        assert back.dlc == FD_PAYLOAD_BYTES
        assert bytes(back.data) == bytes(original.data)


def test_kernel_filters_pass_only_matching_ids(bus: can.BusABC, second_bus: can.BusABC) -> None:
    second_bus.set_filters([{"can_id": 0x100, "can_mask": 0x7F0, "extended": False}])
    ids_and_extended = [
        (0x100, False),
        (0x105, False),
        (0x200, False),
        (0x10F, False),
        (0x100, True),
        (0x1F0, False),
    ]
    for seed, (arbitration_id, extended) in enumerate(ids_and_extended):
        bus.send(fd_frame(arbitration_id, seed, extended))
    received = drain(second_bus)
    assert [(m.arbitration_id, m.is_extended_id) for m in received] == [
        (0x100, False),
        (0x105, False),
        (0x10F, False),
    ]


def test_error_frames_are_received(bus: can.BusABC, second_bus: can.BusABC) -> None:
    # CAN_ERR_BUSOFF (0x40) with a controller-status byte; vcan passes error frames on.
    error = can.Message(
        arbitration_id=0x40,
        is_error_frame=True,
        is_extended_id=False,
        data=bytes([0, 0x10, 0, 0, 0, 0, 0, 0]),
    )
    bus.send(error)
    received = drain(second_bus)
    assert len(received) == 1
    assert received[0].is_error_frame
    assert received[0].arbitration_id & 0x1FFFFFFF == 0x40
    assert bytes(received[0].data)[1] == 0x10


# --------------------------------------------------------------------------- candump


@dataclass
class CandumpRecorder:
    """``candump -L`` of vcan0, line-buffered into a list by a reader thread."""

    process: subprocess.Popen[str]
    lines: list[str]
    reader: threading.Thread

    def wait_for(self, fragment: str, timeout_s: float, poke: can.BusABC | None = None) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if any(fragment in line for line in self.lines):
                return
            if poke is not None:
                poke.send(can.Message(arbitration_id=PROBE_ID, is_extended_id=False, data=b""))
            time.sleep(0.05)
        raise AssertionError(f"candump never showed {fragment!r}; got {self.lines[-5:]}")

    def stop(self) -> list[str]:
        self.process.terminate()
        self.process.wait(timeout=10)
        self.reader.join(timeout=5)
        return list(self.lines)


def start_candump() -> CandumpRecorder:
    """``candump -L vcan0`` line-buffered (stdbuf) so lines arrive as frames do."""
    candump_path = shutil.which("candump")
    stdbuf_path = shutil.which("stdbuf")
    if candump_path is None or stdbuf_path is None:
        pytest.skip("candump (Debian package can-utils) or stdbuf is not installed")
    process = subprocess.Popen(
        [stdbuf_path, "-oL", candump_path, "-L", CHANNEL], stdout=subprocess.PIPE, text=True
    )
    lines: list[str] = []

    def read() -> None:
        assert process.stdout is not None
        for line in process.stdout:
            lines.append(line.rstrip("\n"))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    return CandumpRecorder(process, lines, reader)


@pytest.fixture
def candump() -> Iterator[CandumpRecorder]:
    recorder = start_candump()
    yield recorder
    if recorder.process.poll() is None:
        recorder.stop()


def test_candump_records_fd_frames_byte_exact(bus: can.BusABC, candump: CandumpRecorder) -> None:
    candump.wait_for(f"{PROBE_ID:03X}#", timeout_s=5.0, poke=bus)
    sent = [fd_frame(0x321, seed) for seed in range(3)]
    for message in sent:
        bus.send(message)
    candump.wait_for(bytes(sent[-1].data).hex().upper(), timeout_s=5.0)
    # FD lines are "(time) vcan0 321##<flags nibble><data>"; newer kernels add FDF (0x4).
    recorded = [
        re.fullmatch(r"\(\d+\.\d+\) vcan0 321##([0-9A-F])([0-9A-F]*)", line)
        for line in candump.stop()
        if " 321#" in line
    ]
    assert all(recorded), recorded
    flags = [int(match.group(1), 16) for match in recorded if match]
    assert all(flag & CANFD_BRS for flag in flags), flags
    assert [match.group(2) for match in recorded if match] == [
        bytes(message.data).hex().upper() for message in sent
    ]


@dataclass(frozen=True)
class DbcFrame:
    """A frame encoded by cantools from chosen signal values, and those values decoded back."""

    name: str
    message: can.Message
    values: dict[str, float]


def load_dbc() -> Any:
    """The project's DBC as a cantools CAN database."""
    import cantools

    database = cantools.database.load_file(str(DBC_PATH))
    assert isinstance(database, cantools.database.can.Database)
    return database


def dbc_sample_frames() -> list[DbcFrame]:
    """One frame per DBC message, signals spread over their ranges (multiplexer at its first)."""
    database = load_dbc()
    frames = []
    for dbc_message in database.messages:
        values = _sample_values(dbc_message)
        data = dbc_message.encode(values)
        frame = can.Message(
            arbitration_id=dbc_message.frame_id,
            is_extended_id=dbc_message.is_extended_frame,
            is_fd=dbc_message.is_fd,
            bitrate_switch=dbc_message.is_fd,
            data=data,
        )
        decoded = dbc_message.decode(data, decode_choices=False)
        frames.append(DbcFrame(dbc_message.name, frame, {k: float(v) for k, v in decoded.items()}))
    return frames


def _sample_values(dbc_message: Any) -> dict[str, float]:
    multiplexer_ids = [
        min(signal.multiplexer_ids) for signal in dbc_message.signals if signal.multiplexer_ids
    ]
    selected = min(multiplexer_ids) if multiplexer_ids else None
    values: dict[str, float] = {}
    for index, signal in enumerate(dbc_message.signals):
        if signal.multiplexer_ids and selected not in signal.multiplexer_ids:
            continue
        if signal.is_multiplexer and selected is not None:
            values[signal.name] = selected
        elif signal.choices:
            values[signal.name] = min(int(key) for key in signal.choices)
        else:
            values[signal.name] = _spread_value(signal, index)
    return values


def _spread_value(signal: Any, index: int) -> float:
    fraction = ((index * 37) % 89 + 5) / 100  # 0.05 .. 0.93, different per signal
    minimum = 0.0 if signal.minimum is None else signal.minimum
    maximum = 100.0 if signal.maximum is None else signal.maximum
    value = minimum + fraction * (maximum - minimum)
    if signal.is_float:
        return value
    steps = round((value - signal.offset) / signal.scale)
    return signal.offset + steps * signal.scale


def parse_cantools_line(line: str) -> tuple[str, dict[str, float]]:
    """``... :: NAME(sig: value unit, ...)`` printed by ``cantools decode --single-line``."""
    match = re.search(r"::\s*(\w+)\((.*)\)\s*$", line)
    assert match is not None, f"cantools did not decode: {line}"
    signals = dict(re.findall(r"(\w+): (\S+?)(?: [^,]*)?(?:, |$)", match.group(2)))
    return match.group(1), {name: float(value) for name, value in signals.items()}


def cantools_decode(log: list[str], monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """``cantools decode --single-line --no-decode-choices <DBC> < log``: the CLI's own entry
    point, run in this process with matplotlib hidden (only ``cantools plot`` needs it, and a
    fresh interpreter importing cantools and matplotlib costs over a minute under emulation)."""
    import contextlib
    import io

    import cantools

    arguments = ["cantools", "decode", "--single-line", "--no-decode-choices", str(DBC_PATH)]
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    monkeypatch.setattr(sys, "argv", arguments)
    monkeypatch.setattr(sys, "stdin", io.StringIO("\n".join(log) + "\n"))
    plot_was_loaded = "cantools.subparsers.plot" in sys.modules
    output = io.StringIO()
    with contextlib.redirect_stdout(output):
        cantools._main()
    if not plot_was_loaded:  # loaded without matplotlib: let a later import see the real one
        sys.modules.pop("cantools.subparsers.plot", None)
    return output.getvalue().splitlines()


def test_candump_log_decodes_with_cantools_and_the_project_dbc(
    bus: can.BusABC, candump: CandumpRecorder, monkeypatch: pytest.MonkeyPatch
) -> None:
    if not DBC_PATH.exists():
        pytest.skip(f"{DBC_PATH.relative_to(PROJECT_DIR)} does not exist yet")
    frames = dbc_sample_frames()
    candump.wait_for(f"{PROBE_ID:03X}#", timeout_s=5.0, poke=bus)
    for frame in frames:
        bus.send(frame.message)
    candump.wait_for(f" {frames[-1].message.arbitration_id:03X}#", timeout_s=5.0)
    log = [line for line in candump.stop() if f" {PROBE_ID:03X}#" not in line]
    decoded = cantools_decode(log, monkeypatch)
    assert len(decoded) == len(frames)
    for line, frame in zip(decoded, frames, strict=True):
        name, values = parse_cantools_line(line)
        assert name == frame.name, line
        assert values.keys() == frame.values.keys(), line
        for signal_name, expected in frame.values.items():
            assert math.isclose(values[signal_name], expected, rel_tol=1e-6, abs_tol=1e-9), (
                signal_name,
                line,
            )


# --------------------------------------------------------------------------- HIL run


def _run_command_exists() -> bool:
    from dualarm_hil.tools.cli import COMMANDS

    return "run" in COMMANDS


@dataclass(frozen=True)
class HilRun:
    """A short ``dualarm-hil run`` over socketcan:vcan0, and the kernel's candump of it."""

    exit_code: int
    out_dir: Path
    candump_log: Path


def hil_run_command(out_dir: Path) -> list[str]:
    return [
        str(Path(sys.executable).with_name("dualarm-hil")),
        *vcan_vm.hil_run_arguments(out_dir),
    ]


@pytest.fixture(scope="module")
def hil_run(tmp_path_factory: pytest.TempPathFactory) -> HilRun:
    """The VM's HIL run (results handed in by devtools/vcan_vm.py), or one made here."""
    if not _run_command_exists():
        pytest.skip("`dualarm-hil run` does not exist yet")
    results = os.environ.get(vcan_vm.RESULTS_ENV)
    if results:
        results_dir = Path(results)
        status = vcan_vm.read_status(results_dir, vcan_vm.HIL_STATUS_FILE)
        assert status is not None, f"no HIL run status in {results_dir}"
        return HilRun(
            status, results_dir / vcan_vm.HIL_RUN_DIR, results_dir / vcan_vm.HIL_CANDUMP_FILE
        )
    work = tmp_path_factory.mktemp("hil")
    recorder = start_candump()
    with open_bus(BusSpec.parse(SPEC_TEXT)) as poke:
        recorder.wait_for(f"{PROBE_ID:03X}#", timeout_s=5.0, poke=poke)
    completed = subprocess.run(hil_run_command(work / "run"), cwd=PROJECT_DIR, timeout=600)
    (work / "candump.log").write_text("\n".join(recorder.stop()) + "\n")
    return HilRun(completed.returncode, work / "run", work / "candump.log")


def test_hil_run_exits_zero(hil_run: HilRun) -> None:
    assert hil_run.exit_code == 0


def test_hil_run_summary_is_complete(hil_run: HilRun) -> None:
    summary = json.loads((hil_run.out_dir / "summary.json").read_text())
    assert summary["complete"] is True
    assert summary["exit_reason"] == "completed"
    assert summary["ticks"] == round(summary["sim_time_s"] / summary["period_s"]) > 0
    assert summary["commands_received"] == summary["ticks"]
    assert summary["missing_commands"] == 0
    assert len(summary["rms_position_error_rad"]) == summary["joints"] == 8
    assert all(math.isfinite(error) for error in summary["rms_position_error_rad"])
    # The target really controlled the arm: currents flowed and it tracked (a target that
    # fell into its safe state answers zeros and the arm drops by ~1 rad).
    assert summary["safe_state"] is None
    assert max(summary["peak_current_a"]) > 0.5
    assert max(summary["rms_position_error_rad"]) < 0.05


def decode_log(path: Path) -> list[tuple[str, int]]:
    """(message name, tick) of every DBC frame of a candump -L log, in timestamp order.

    Timestamp, not line order: with two vCPUs the kernel may hand candump a frame that was
    sent earlier on one CPU after a later one from the other (seen: SYNC stamped 10 ms before
    a COMMAND but printed after it). A stable sort keeps line order for equal timestamps.
    """
    database = load_dbc()
    frames = []
    for line in path.read_text().splitlines():
        match = re.match(r"\((\d+\.\d+)\)\s+\S+\s+([0-9A-F]+)(?:##[0-9A-F]|#)([0-9A-F]*)$", line)
        if match is None or int(match.group(2), 16) == PROBE_ID:
            continue
        message = database.get_message_by_frame_id(int(match.group(2), 16))
        decoded = message.decode(bytes.fromhex(match.group(3)), decode_choices=False)
        if "Tick" in decoded:
            frames.append((float(match.group(1)), message.name, int(decoded["Tick"])))
    frames.sort(key=lambda frame: frame[0])
    return [(name, tick) for _, name, tick in frames]


@pytest.mark.parametrize("log", ["run-bus-log", "kernel-candump"])
def test_hil_run_log_shows_sensor_sync_command_in_order_every_tick(
    hil_run: HilRun, log: str
) -> None:
    path = hil_run.out_dir / "bus.log" if log == "run-bus-log" else hil_run.candump_log
    frames = decode_log(path)
    ticks = json.loads((hil_run.out_dir / "summary.json").read_text())["ticks"]
    position: dict[tuple[str, int], int] = {}
    for index, frame in enumerate(frames):
        position.setdefault(frame, index)
    for tick in range(ticks):
        # The DBC's schedule: SENSOR and REFERENCE of tick k, then SYNC (the interrupt), then
        # the target's COMMAND of tick k.
        names = ("SENSOR", "SYNC", "COMMAND")
        missing = [name for name in names if (name, tick) not in position]
        assert not missing, f"tick {tick}: no {missing} in {path}"
        order = [position[(name, tick)] for name in names]
        assert order == sorted(order), f"tick {tick}: SENSOR/SYNC/COMMAND at {order} in {path}"


def id_and_data(path: Path) -> list[str]:
    """``ID#DATA`` of every frame in a candump -L log, FD flags dropped, probes left out."""
    frames = []
    for line in path.read_text().splitlines():
        match = re.search(r" ([0-9A-F]+)(##[0-9A-F]|#)([0-9A-F]*)$", line)
        if match and int(match.group(1), 16) != PROBE_ID:
            frames.append(f"{match.group(1)}#{match.group(3)}")
    return frames


def test_kernel_saw_every_frame_the_run_logged(hil_run: HilRun) -> None:
    kernel = collections.Counter(id_and_data(hil_run.candump_log))
    logged = collections.Counter(id_and_data(hil_run.out_dir / "bus.log"))
    assert logged, f"the run logged no frames: {hil_run.out_dir / 'bus.log'}"
    assert logged - kernel == collections.Counter(), "frames logged but not on vcan0"
    # The run's log leaves out the wall-timed heartbeats; nothing else may be missing from it.
    names = {message.frame_id: message.name for message in load_dbc().messages}
    extra = {names.get(int(frame.split("#")[0], 16), frame) for frame in kernel - logged}
    assert extra <= {"HEARTBEAT_HOST", "HEARTBEAT_TARGET"}, extra
