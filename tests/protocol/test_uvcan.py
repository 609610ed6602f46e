"""Userspace vcan (protocol.uvcan): frames, semantics, cleanup, and cross-process traffic."""

from __future__ import annotations

import importlib.metadata
import inspect
import multiprocessing
import os
import shutil
import socket
import stat
import struct
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dualarm_hil.protocol import uvcan
from dualarm_hil.protocol.uvcan import (
    ENV_BASE_DIR,
    ENV_SPIN_US,
    FLAG_FD,
    FLAG_REMOTE,
    MESSAGE_POSITIONAL_PARAMETERS,
    WIRE_HEADER,
    WIRE_MAGIC,
    UserspaceVcanBus,
    UvcanChannelError,
    UvcanConfigError,
    UvcanDirectoryError,
    UvcanFrameError,
    UvcanStateError,
    channel_dir,
    decode_frame,
    encode_frame,
    polling_advice,
    set_spin,
    socket_root,
)

BusFactory = Callable[..., UserspaceVcanBus]


@pytest.fixture
def base_dir(monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    # Short path: AF_UNIX socket paths are limited to ~104 bytes.
    path = tempfile.mkdtemp(prefix="uvt", dir="/tmp")
    monkeypatch.setenv(ENV_BASE_DIR, path)
    yield path
    shutil.rmtree(path, ignore_errors=True)


@pytest.fixture
def make_bus(base_dir: str) -> Iterator[BusFactory]:
    buses: list[UserspaceVcanBus] = []

    def make(channel: str = "t0", fd: bool = True, **kwargs: Any) -> UserspaceVcanBus:
        bus = UserspaceVcanBus(channel, fd=fd, base_dir=base_dir, **kwargs)
        buses.append(bus)
        return bus

    yield make
    for bus in buses:
        bus.shutdown()


def drain(bus: can.BusABC, timeout_s: float = 0.05) -> list[can.Message]:
    """Every message until none arrives for ``timeout_s``."""
    messages = []
    while (msg := bus.recv(timeout_s)) is not None:
        messages.append(msg)
    return messages


def same_frame(a: can.Message, b: can.Message) -> bool:
    return (
        a.arbitration_id == b.arbitration_id
        and a.is_extended_id == b.is_extended_id
        and a.is_fd == b.is_fd
        and a.bitrate_switch == b.bitrate_switch
        and a.error_state_indicator == b.error_state_indicator
        and a.is_remote_frame == b.is_remote_frame
        and a.is_error_frame == b.is_error_frame
        and a.dlc == b.dlc
        and bytes(a.data) == bytes(b.data)
    )


# --- registration --------------------------------------------------------------------------


def test_entry_point_registers_uvcan_interface(base_dir: str) -> None:
    names = {ep.name: ep.value for ep in importlib.metadata.entry_points(group="can.interface")}
    assert names.get("uvcan") == "dualarm_hil.protocol.uvcan:UserspaceVcanBus"
    with can.Bus(interface="uvcan", channel="ep0", fd=True) as bus:
        assert isinstance(bus, UserspaceVcanBus)
        assert bus.protocol is can.CanProtocol.CAN_FD
        root = Path(base_dir) / f"dualarm-uvcan-{os.getuid()}"
        assert Path(bus.socket_path).parent == root / "ep0"


def test_classic_bus_reports_can20_protocol(make_bus: BusFactory) -> None:
    assert make_bus(fd=False).protocol is can.CanProtocol.CAN_20


# --- frames over the bus -------------------------------------------------------------------

FRAMES = {
    "classic-std": can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x01\x02\x03"),
    "classic-ext-8": can.Message(arbitration_id=0x1ABCDEF0, is_extended_id=True, data=bytes(8)),
    "classic-empty": can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b""),
    "fd-64-brs-esi": can.Message(
        arbitration_id=0x010,
        is_extended_id=False,
        is_fd=True,
        bitrate_switch=True,
        error_state_indicator=True,
        data=bytes(range(64)),
    ),
    "fd-ext-12": can.Message(
        arbitration_id=0x18DAF110, is_extended_id=True, is_fd=True, data=bytes(range(12))
    ),
    "remote": can.Message(arbitration_id=0x321, is_extended_id=False, is_remote_frame=True, dlc=4),
    "error-frame": can.Message(
        arbitration_id=0x0000_0004, is_error_frame=True, is_extended_id=False, data=bytes(8)
    ),
}


@pytest.mark.parametrize("name", list(FRAMES))
def test_frame_crosses_bus_intact(make_bus: BusFactory, name: str) -> None:
    sender, receiver = make_bus(), make_bus()
    sent = FRAMES[name]
    before_s = time.time()
    sender.send(sent)
    received = receiver.recv(1.0)
    after_s = time.time()
    assert received is not None
    assert same_frame(received, sent)
    assert received.channel == "t0"
    assert received.is_rx
    assert before_s <= received.timestamp <= after_s  # receive time, python-can convention


def test_preserve_timestamps_keeps_sender_time(make_bus: BusFactory) -> None:
    sender, receiver = make_bus(), make_bus(preserve_timestamps=True)
    before_s = time.time()
    sender.send(FRAMES["classic-std"])
    time.sleep(0.02)
    received = receiver.recv(1.0)
    assert received is not None
    assert before_s <= received.timestamp < before_s + 0.015


def test_fd_payload_padded_to_valid_fd_length(make_bus: BusFactory) -> None:
    sender, receiver = make_bus(), make_bus()
    sender.send(can.Message(arbitration_id=1, is_extended_id=False, is_fd=True, data=b"\xaa" * 10))
    received = receiver.recv(1.0)
    assert received is not None
    assert received.dlc == 12
    assert bytes(received.data) == b"\xaa" * 10 + b"\x00\x00"


INVALID_SENDS = {
    "classic-9-bytes": (True, can.Message(arbitration_id=1, is_extended_id=False, data=bytes(9))),
    "fd-65-bytes": (
        True,
        can.Message(arbitration_id=1, is_extended_id=False, is_fd=True, data=bytes(65)),
    ),
    "std-id-0x800": (True, can.Message(arbitration_id=0x800, is_extended_id=False)),
    "ext-id-30-bits": (True, can.Message(arbitration_id=0x2000_0000, is_extended_id=True)),
    "fd-remote": (
        True,
        can.Message(arbitration_id=1, is_fd=True, is_remote_frame=True, is_extended_id=False),
    ),
    "fd-on-classic-bus": (
        False,
        can.Message(arbitration_id=1, is_extended_id=False, is_fd=True, data=bytes(8)),
    ),
}


@pytest.mark.parametrize("name", list(INVALID_SENDS))
def test_invalid_frame_refused_with_frame_error(make_bus: BusFactory, name: str) -> None:
    fd, msg = INVALID_SENDS[name]
    sender, receiver = make_bus(fd=fd), make_bus()
    with pytest.raises(UvcanFrameError):
        sender.send(msg)
    assert receiver.recv(0.02) is None


def test_classic_bus_delivers_and_counts_fd_frames(make_bus: BusFactory) -> None:
    """A tool opened without fd=True (can.viewer's default) still sees this bench's FD
    traffic; it only cannot send FD itself."""
    sender, classic = make_bus(fd=True), make_bus(fd=False)
    sender.send(FRAMES["fd-64-brs-esi"])
    sender.send(FRAMES["classic-std"])
    received = drain(classic)
    assert [m.arbitration_id for m in received] == [FRAMES["fd-64-brs-esi"].arbitration_id,
                                                    0x123]
    assert received[0].is_fd and same_frame(received[0], FRAMES["fd-64-brs-esi"])
    assert classic.rx_fd_on_classic == 1
    with pytest.raises(UvcanFrameError):
        classic.send(FRAMES["fd-64-brs-esi"])


def test_a_batch_is_one_datagram_and_every_frame_arrives(make_bus: BusFactory) -> None:
    sender, receiver = make_bus(), make_bus()
    frames = list(FRAMES.values())
    with sender.batch():
        for msg in frames:
            sender.send(msg)
        assert receiver.recv(0.0) is None  # nothing goes out before the block ends
    # one datagram in the receiver's socket: it is read once, the rest comes from memory
    first = receiver.recv(1.0)
    assert first is not None
    assert len(receiver._rx_queue) == len(frames) - 1
    received = [first, *drain(receiver)]
    assert len(received) == len(frames)
    assert all(same_frame(a, b) for a, b in zip(received, frames, strict=True))


def test_a_truncated_batch_is_dropped_whole_and_counted(make_bus: BusFactory) -> None:
    receiver = make_bus()
    frames = [encode_frame(FRAMES["classic-std"], True), encode_frame(FRAMES["fd-64-brs-esi"],
                                                                      True)]
    datagram = b"".join(frames)[:-5]
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as raw:
        raw.sendto(datagram, receiver.socket_path)
        raw.sendto(frames[0], receiver.socket_path)
    received = drain(receiver)
    assert [m.arbitration_id for m in received] == [0x123]  # only the whole frame after it
    assert receiver.rx_malformed == 1


def test_polling_mode_receives_and_times_out(make_bus: BusFactory) -> None:
    sender, receiver = make_bus(), make_bus(poll=True)
    assert receiver.poll
    started = time.perf_counter()
    assert receiver.recv(0.02) is None
    assert time.perf_counter() - started >= 0.02
    threading.Timer(0.01, sender.send, (FRAMES["classic-std"],)).start()
    msg = receiver.recv(2.0)
    assert msg is not None and msg.arbitration_id == 0x123


class SelectCounter:
    """Counts uvcan's blocking waits (its ``_select``)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.calls = 0
        original = uvcan._select

        def counted(*args: Any) -> Any:
            self.calls += 1
            return original(*args)

        monkeypatch.setattr(uvcan, "_select", counted)


@pytest.fixture
def two_cores(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(uvcan, "available_cores", lambda: 2)
    monkeypatch.delenv(ENV_SPIN_US, raising=False)


def test_spin_budget_takes_a_soon_frame_without_blocking(
        make_bus: BusFactory, monkeypatch: pytest.MonkeyPatch, two_cores: None) -> None:
    sender, receiver = make_bus(), make_bus(spin_us=200_000)
    waits = SelectCounter(monkeypatch)
    threading.Timer(0.01, sender.send, (FRAMES["classic-std"],)).start()
    msg = receiver.recv(2.0)
    assert msg is not None and msg.arbitration_id == 0x123
    assert waits.calls == 0  # taken while spinning


def test_spin_budget_then_blocks_for_the_rest_of_the_timeout(
        make_bus: BusFactory, monkeypatch: pytest.MonkeyPatch, two_cores: None) -> None:
    sender, receiver = make_bus(), make_bus(spin_us=5_000)
    waits = SelectCounter(monkeypatch)
    started = time.perf_counter()
    assert receiver.recv(0.05) is None
    assert time.perf_counter() - started >= 0.05
    assert waits.calls >= 1  # the spin ended, the wait blocked
    threading.Timer(0.05, sender.send, (FRAMES["classic-std"],)).start()
    msg = receiver.recv(2.0)
    assert msg is not None and msg.arbitration_id == 0x123


def test_spin_budget_grows_back_from_the_floor(
        make_bus: BusFactory, monkeypatch: pytest.MonkeyPatch, two_cores: None) -> None:
    """Waits with nothing shrink the spin to its floor; frames that then come within the
    full budget, just after each too-short spin, grow it back until they are taken while
    spinning (a budget at the floor used to stay there: every spin ended empty)."""
    sender, receiver = make_bus(), make_bus(spin_us=20_000)
    for _ in range(12):  # 20 ms halved 12 times: at the floor (20 µs)
        assert receiver.recv(0.03) is None
    waits = SelectCounter(monkeypatch)
    blocked_per_round = []
    for _ in range(14):  # 20 µs doubled 7 times passes 2 ms
        before = waits.calls
        threading.Timer(0.002, sender.send, (FRAMES["classic-std"],)).start()
        assert receiver.recv(1.0) is not None
        blocked_per_round.append(waits.calls - before)
    assert blocked_per_round[0] >= 1  # at first the spin is too short and the wait blocks
    assert blocked_per_round[-3:] == [0, 0, 0], blocked_per_round  # then taken spinning


def test_set_spin_sets_uvcan_and_leaves_other_buses(make_bus: BusFactory,
                                                     two_cores: None) -> None:
    bus = make_bus()
    assert bus.spin_s == 0.0
    set_spin(bus, 2e-3)
    assert bus.spin_s == pytest.approx(2e-3)
    other = can.Bus(interface="virtual", channel="spin-test")
    try:
        set_spin(other, 2e-3)
        assert not hasattr(other, "spin_s")
    finally:
        other.shutdown()


def test_spin_budget_is_off_on_one_core(make_bus: BusFactory,
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(uvcan, "available_cores", lambda: 1)
    monkeypatch.delenv(ENV_SPIN_US, raising=False)
    assert make_bus(spin_us=2000).spin_s == 0.0


@pytest.mark.parametrize(("value", "spin_s"), [("0", 0.0), ("500", 5e-4)], ids=["off", "500us"])
def test_spin_budget_environment_wins(make_bus: BusFactory, monkeypatch: pytest.MonkeyPatch,
                                      two_cores: None, value: str, spin_s: float) -> None:
    monkeypatch.setenv(ENV_SPIN_US, value)
    bus = make_bus(spin_us=2000)
    assert bus.spin_s == pytest.approx(spin_s)
    set_spin(bus, 3e-3)
    assert bus.spin_s == pytest.approx(spin_s)


@pytest.mark.parametrize("value", ["fast", "-1"], ids=["word", "negative"])
def test_spin_budget_bad_environment_is_refused(make_bus: BusFactory,
                                                monkeypatch: pytest.MonkeyPatch,
                                                value: str) -> None:
    monkeypatch.setenv(ENV_SPIN_US, value)
    with pytest.raises(UvcanConfigError, match="spin"):
        make_bus()


def test_polling_advice_names_the_cores() -> None:
    cores = len(os.sched_getaffinity(0))
    assert polling_advice(cores) is None
    advice = polling_advice(cores + 1)
    assert advice is not None and f"{cores} core(s)" in advice


def classic_messages() -> st.SearchStrategy[can.Message]:
    def build(extended: bool, can_id: int, data: bytes) -> can.Message:
        return can.Message(arbitration_id=can_id, is_extended_id=extended, data=data)

    return st.booleans().flatmap(
        lambda ext: st.builds(
            build,
            st.just(ext),
            st.integers(0, 0x1FFFFFFF if ext else 0x7FF),
            st.binary(max_size=8),
        )
    )


def fd_messages() -> st.SearchStrategy[can.Message]:
    def build(ext: bool, can_id: int, brs: bool, esi: bool, data: bytes) -> can.Message:
        return can.Message(
            arbitration_id=can_id & (0x1FFFFFFF if ext else 0x7FF),
            is_extended_id=ext,
            is_fd=True,
            bitrate_switch=brs,
            error_state_indicator=esi,
            data=data,
        )

    lengths = st.sampled_from((0, 1, 7, 8, 12, 16, 20, 24, 32, 48, 64))
    return st.builds(
        build,
        st.booleans(),
        st.integers(0, 0x1FFFFFFF),
        st.booleans(),
        st.booleans(),
        lengths.flatmap(lambda n: st.binary(min_size=n, max_size=n)),
    )


def test_message_positional_order_matches_python_can() -> None:
    names = list(inspect.signature(can.Message.__init__).parameters)[1:]
    assert tuple(names[: len(MESSAGE_POSITIONAL_PARAMETERS)]) == MESSAGE_POSITIONAL_PARAMETERS


@settings(max_examples=300, deadline=None)
@given(classic_messages() | fd_messages())
def test_wire_codec_round_trips(msg: can.Message) -> None:
    decoded = decode_frame(encode_frame(msg, fd_enabled=True), "c", 1.0)
    assert decoded is not None
    assert same_frame(decoded, msg)


# --- semantics: own messages, filters, timeouts, state ------------------------------------


def test_receive_own_messages_echoes_as_tx(make_bus: BusFactory) -> None:
    own, other = make_bus(receive_own_messages=True), make_bus()
    own.send(FRAMES["fd-ext-12"])
    echo, seen = own.recv(1.0), other.recv(1.0)
    assert echo is not None and seen is not None
    assert same_frame(echo, FRAMES["fd-ext-12"]) and not echo.is_rx
    assert seen.is_rx
    other.send(FRAMES["classic-std"])
    assert own.recv(1.0) is not None
    assert other.recv(0.05) is None  # no echo without receive_own_messages


FILTER_CASES = {
    "std-mask-std-only": (
        [{"can_id": 0x100, "can_mask": 0x7F0, "extended": False}],
        [(0x105, False)],
    ),
    "mask-any-kind": ([{"can_id": 0x100, "can_mask": 0x7F0}], [(0x105, False), (0x105, True)]),
    "ext-exact": (
        [{"can_id": 0x1ABCDEF0, "can_mask": 0x1FFFFFFF, "extended": True}],
        [(0x1ABCDEF0, True)],
    ),
    "two-filters": (
        [{"can_id": 0x205, "can_mask": 0x7FF}, {"can_id": 0x105, "can_mask": 0x7FF}],
        [(0x105, False), (0x205, False), (0x105, True)],
    ),
}
FILTER_TRAFFIC = [(0x105, False), (0x205, False), (0x105, True), (0x1ABCDEF0, True)]


@pytest.mark.parametrize("name", list(FILTER_CASES))
def test_can_filters_select_frames(make_bus: BusFactory, name: str) -> None:
    filters, expected = FILTER_CASES[name]
    sender, receiver = make_bus(), make_bus(can_filters=filters)
    for can_id, extended in FILTER_TRAFFIC:
        sender.send(can.Message(arbitration_id=can_id, is_extended_id=extended, data=b"x"))
    got = [(m.arbitration_id, m.is_extended_id) for m in drain(receiver)]
    assert got == [t for t in FILTER_TRAFFIC if t in expected]


def test_set_filters_at_runtime_and_reset(make_bus: BusFactory) -> None:
    sender, receiver = make_bus(), make_bus()
    receiver.set_filters([{"can_id": 0x205, "can_mask": 0x7FF, "extended": False}])
    for can_id, ext in FILTER_TRAFFIC:
        sender.send(can.Message(arbitration_id=can_id, is_extended_id=ext))
    assert [m.arbitration_id for m in drain(receiver)] == [0x205]
    receiver.set_filters(None)
    for can_id, ext in FILTER_TRAFFIC:
        sender.send(can.Message(arbitration_id=can_id, is_extended_id=ext))
    assert len(drain(receiver)) == len(FILTER_TRAFFIC)


def test_recv_with_timeout_returns_none_after_timeout(make_bus: BusFactory) -> None:
    bus = make_bus()
    start = time.monotonic()
    assert bus.recv(0.05) is None
    elapsed_s = time.monotonic() - start
    assert 0.05 <= elapsed_s < 0.5


def test_recv_zero_polls(make_bus: BusFactory) -> None:
    sender, bus = make_bus(), make_bus()
    start = time.monotonic()
    assert bus.recv(0) is None
    assert time.monotonic() - start < 0.04
    sender.send(FRAMES["classic-std"])
    assert bus.recv(0) is not None


def test_recv_none_blocks_until_a_frame(make_bus: BusFactory) -> None:
    sender, bus = make_bus(), make_bus()
    timer = threading.Timer(0.1, sender.send, args=(FRAMES["classic-std"],))
    start = time.monotonic()
    timer.start()
    msg = bus.recv(None)
    timer.join()
    assert msg is not None and time.monotonic() - start >= 0.09


def test_filtered_frames_do_not_end_the_wait(make_bus: BusFactory) -> None:
    sender = make_bus()
    bus = make_bus(can_filters=[{"can_id": 0x205, "can_mask": 0x7FF}])

    def traffic() -> None:
        for can_id in (0x100, 0x101, 0x205):
            time.sleep(0.03)
            sender.send(can.Message(arbitration_id=can_id, is_extended_id=False))

    thread = threading.Thread(target=traffic)
    thread.start()
    msg = bus.recv(2.0)
    thread.join()
    assert msg is not None and msg.arbitration_id == 0x205


def test_notifier_reads_through_fileno(make_bus: BusFactory) -> None:
    sender, bus = make_bus(), make_bus()
    reader = can.BufferedReader()
    notifier = can.Notifier(bus, [reader], timeout=0.1)
    try:
        sender.send(FRAMES["fd-64-brs-esi"])
        msg = reader.get_message(1.0)
    finally:
        notifier.stop()
    assert msg is not None and same_frame(msg, FRAMES["fd-64-brs-esi"])


def test_passive_bus_refuses_to_send(make_bus: BusFactory) -> None:
    bus = make_bus()
    bus.state = can.BusState.PASSIVE
    with pytest.raises(UvcanStateError):
        bus.send(FRAMES["classic-std"])
    bus.state = can.BusState.ACTIVE
    bus.send(FRAMES["classic-std"])


def test_shutdown_removes_socket_and_is_idempotent(make_bus: BusFactory) -> None:
    bus, peer = make_bus(), make_bus()
    path = bus.socket_path
    assert stat.S_ISSOCK(os.lstat(path).st_mode)
    bus.shutdown()
    bus.shutdown()
    assert not os.path.exists(path)
    with pytest.raises(UvcanStateError):
        bus.send(FRAMES["classic-std"])
    with pytest.raises(can.CanOperationError):
        bus.recv(0)
    peer.send(FRAMES["classic-std"])  # the peer that left is no error
    assert peer.peer_paths == ()
    assert peer.stale_removed == 0


# --- channels and directories ---------------------------------------------------------------


@pytest.mark.parametrize("channel", ["", ".", "..", "a/b", "-x", "a b", "x" * 65, "café", "a\x00"])
def test_invalid_channel_names_refused(base_dir: str, channel: str) -> None:
    with pytest.raises(UvcanChannelError) as info:
        UserspaceVcanBus(channel, base_dir=base_dir)
    assert isinstance(info.value, ValueError)
    assert "allowed" in str(info.value)


def test_numeric_channel_becomes_its_name(make_bus: BusFactory) -> None:
    assert make_bus(channel=7).channel == "7"


def test_directories_are_private_0700(make_bus: BusFactory, base_dir: str) -> None:
    bus = make_bus(channel="perm")
    root = Path(base_dir) / f"dualarm-uvcan-{os.getuid()}"
    for directory in (root, root / "perm"):
        info = os.lstat(directory)
        assert stat.S_ISDIR(info.st_mode) and stat.S_IMODE(info.st_mode) == 0o700
    assert Path(bus.socket_path).parent == root / "perm"


def test_loose_directory_permissions_are_tightened(base_dir: str) -> None:
    root = Path(base_dir) / f"dualarm-uvcan-{os.getuid()}"
    root.mkdir(mode=0o755)
    os.chmod(root, 0o755)
    socket_root(base_dir)
    assert stat.S_IMODE(os.lstat(root).st_mode) == 0o700


def test_symlinked_directory_refused(base_dir: str, tmp_path: Path) -> None:
    (Path(base_dir) / f"dualarm-uvcan-{os.getuid()}").symlink_to(tmp_path)
    with pytest.raises(UvcanDirectoryError):
        socket_root(base_dir)


@pytest.mark.skipif(os.getuid() != 0, reason="needs root to chown a directory to another uid")
def test_directory_of_another_user_refused(base_dir: str) -> None:
    root = Path(base_dir) / f"dualarm-uvcan-{os.getuid()}"
    root.mkdir(mode=0o700)
    os.chown(root, 12345, 12345)
    with pytest.raises(UvcanDirectoryError, match="owned by uid 12345"):
        socket_root(base_dir)


def test_unusable_base_directory_is_a_directory_error(tmp_path: Path) -> None:
    not_a_directory = tmp_path / "file"
    not_a_directory.write_text("x")
    with pytest.raises(UvcanDirectoryError, match=ENV_BASE_DIR):
        UserspaceVcanBus("t0", base_dir=not_a_directory)


def test_negative_transmit_queue_refused(base_dir: str) -> None:
    with pytest.raises(UvcanConfigError, match="tx_queue_frames"):
        UserspaceVcanBus("t0", base_dir=base_dir, tx_queue_frames=-1)


def test_xdg_runtime_dir_used_when_writable(monkeypatch: pytest.MonkeyPatch, base_dir: str) -> None:
    monkeypatch.delenv(ENV_BASE_DIR)
    monkeypatch.setenv("XDG_RUNTIME_DIR", base_dir)
    assert channel_dir("x").parent == Path(base_dir) / f"dualarm-uvcan-{os.getuid()}"
    fallback = Path(base_dir) / "tmp"
    fallback.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(fallback))  # what gettempdir() returns
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(Path(base_dir) / "missing"))
    assert channel_dir("x").parent.parent == fallback


def test_detect_available_configs_lists_open_channels(make_bus: BusFactory) -> None:
    make_bus(channel="seen")
    configs = UserspaceVcanBus._detect_available_configs()
    assert {"interface": "uvcan", "channel": "seen"} in configs


# --- peers joining, leaving, dying ----------------------------------------------------------


def test_new_peer_receives_the_next_frame_at_once(make_bus: BusFactory) -> None:
    sender = make_bus()
    for index in range(30):
        sender.send(FRAMES["classic-std"])  # caches the current listing
        newcomer = make_bus()
        sender.send(can.Message(arbitration_id=index, is_extended_id=False))
        msg = newcomer.recv(1.0)
        assert msg is not None and msg.arbitration_id == index, f"newcomer {index} missed it"


def test_stale_socket_file_removed_on_discovery(make_bus: BusFactory, base_dir: str) -> None:
    directory = channel_dir("t0", base_dir)
    dead = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    dead.bind(str(directory / "999999-dead.sock"))
    dead.close()  # leaves the file, as a killed process would
    not_a_socket = directory / "junk.sock"
    not_a_socket.write_text("x")
    bus = make_bus()
    bus.send(FRAMES["classic-std"])
    assert not (directory / "999999-dead.sock").exists()
    assert bus.stale_removed == 1
    assert not_a_socket.exists()  # never delete what is not a socket
    assert bus.peer_paths == ()


def _idle_bus_process(base_dir: str, channel: str, paths: Any) -> None:
    bus = UserspaceVcanBus(channel, fd=True, base_dir=base_dir)
    paths.put(bus.socket_path)
    time.sleep(120)


def test_peer_killed_with_sigkill_is_cleaned_up(make_bus: BusFactory, base_dir: str) -> None:
    ctx = multiprocessing.get_context("spawn")
    paths = ctx.Queue()
    child = ctx.Process(target=_idle_bus_process, args=(base_dir, "t0", paths), daemon=True)
    child.start()
    try:
        child_path = paths.get(timeout=30)
        sender, listener = make_bus(), make_bus()
        sender.send(FRAMES["classic-std"])
        assert child_path in sender.peer_paths
    finally:
        child.kill()  # SIGKILL
        child.join(10)
    assert os.path.exists(child_path)  # the killed process left its socket file
    sender.send(FRAMES["fd-64-brs-esi"])  # no error
    assert not os.path.exists(child_path)
    assert sender.stale_removed == 1
    assert sender.peer_paths == (listener.socket_path,)
    assert len(drain(listener)) == 2


# --- malformed input ---------------------------------------------------------------------------


def _datagram(flags: int, dlc: int, can_id: int, data: bytes, magic: int = WIRE_MAGIC) -> bytes:
    return WIRE_HEADER.pack(magic, flags, dlc, 0, can_id, 0.0) + data


MALFORMED = {
    "empty": b"",
    "short-header": _datagram(0, 0, 1, b"")[:10],
    "bad-magic": _datagram(0, 1, 1, b"x", magic=0x00),
    "unknown-flag": _datagram(0x40, 1, 1, b"x"),
    "dlc-mismatch": _datagram(0, 3, 1, b"x"),
    "classic-9-bytes": _datagram(0, 9, 1, bytes(9)),
    "std-id-0x800": _datagram(0, 1, 0x800, b"x"),
    "fd-length-10": _datagram(FLAG_FD, 10, 1, bytes(10)),
    "fd-remote": _datagram(FLAG_FD | FLAG_REMOTE, 0, 1, b""),
    "too-long": _datagram(FLAG_FD, 64, 1, bytes(65)),
    "garbage": b"\xff" * 40,
}


@pytest.mark.parametrize("name", list(MALFORMED))
def test_malformed_datagram_dropped_and_counted(make_bus: BusFactory, name: str) -> None:
    bus = make_bus()
    raw = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        raw.sendto(MALFORMED[name], bus.socket_path)
        raw.sendto(encode_frame(FRAMES["classic-std"], fd_enabled=False), bus.socket_path)
    finally:
        raw.close()
    msg = bus.recv(1.0)
    assert msg is not None and same_frame(msg, FRAMES["classic-std"])
    assert bus.rx_malformed == 1


# --- full peers ------------------------------------------------------------------------------


def numbered(seq: int) -> can.Message:
    return can.Message(arbitration_id=0x10, is_extended_id=False, data=struct.pack("<Q", seq))


def seqs(messages: list[can.Message]) -> list[int]:
    return [struct.unpack("<Q", bytes(m.data))[0] for m in messages]


def test_peer_that_never_reads_is_dropped_and_counted_without_blocking(
    make_bus: BusFactory,
) -> None:
    total = 300
    sender = make_bus(tx_queue_frames=5)
    stalled, reader = make_bus(), make_bus()
    read: list[can.Message] = []

    def blast() -> None:
        for seq in range(total):
            sender.send(numbered(seq))
            while (msg := reader.recv(0)) is not None:
                read.append(msg)

    thread = threading.Thread(target=blast, daemon=True)
    thread.start()
    thread.join(10)
    assert not thread.is_alive(), "send() blocked on a full peer"
    assert seqs(read) == list(range(total))  # a stalled peer does not starve the others
    assert sender.tx_dropped_full > 0
    assert sender.tx_queued_frames == 5
    got = drain(stalled, 0.01)
    sender.recv(0)  # flushes the queue now that the peer has room
    got += drain(stalled, 0.01)
    assert seqs(got) == list(range(len(got)))  # oldest kept, newest dropped, order intact
    assert len(got) + sender.tx_dropped_full == total
    assert sender.tx_queued_frames == 0


def test_burst_beyond_kernel_queue_is_delivered_by_waiting_recv(make_bus: BusFactory) -> None:
    total = 120
    sender, receiver = make_bus(), make_bus()
    for seq in range(total):
        sender.send(numbered(seq))
    assert sender.tx_queued_frames > 0  # the kernel queue alone could not hold the burst
    got: list[can.Message] = []
    reader = threading.Thread(target=lambda: got.extend(drain(receiver, 0.3)))
    reader.start()
    assert sender.recv(1.0) is None  # waiting in recv flushes the queue as the peer drains
    reader.join()
    assert seqs(got) == list(range(total))
    assert sender.tx_dropped_full == 0 and sender.tx_queued_frames == 0


# --- cross-process traffic -------------------------------------------------------------------

PROCESSES = 3
TOTAL_FRAMES = 100_000
# Each node sends a burst of 8 frames every 4 ms: 6000 frames/s on the bus, about the HIL's
# 1 kHz schedule, at a CPU cost the processes keep up with on two busy cores.
BURST_FRAMES = 8
PERIOD_S = 0.004
_PATTERN = bytes(range(256)) * 2


def traffic_payload(sender: int, seq: int) -> bytes:
    offset = (seq * 7 + sender * 13) % 256
    return struct.pack("<BI", sender, seq) + _PATTERN[offset : offset + 59]


def traffic_id(sender: int, seq: int) -> int:
    return 0x100 + 0x10 * sender + seq % 16


class SequenceChecker:
    """Per-sender check of order, loss and content of numbered FD frames."""

    def __init__(self, expected_counts: dict[int, int]) -> None:
        self.expected_counts = expected_counts
        self.next_seq = dict.fromkeys(expected_counts, 0)
        self.received = dict.fromkeys(expected_counts, 0)
        self.lost = 0
        self.out_of_order = 0
        self.errors: list[str] = []

    def check(self, msg: can.Message) -> None:
        sender, seq = struct.unpack_from("<BI", msg.data)
        if sender not in self.next_seq:
            self.errors.append(f"unknown sender {sender}")
            return
        self.received[sender] += 1
        if not (msg.is_fd and msg.bitrate_switch and msg.dlc == 64):
            self.errors.append(f"{sender}/{seq}: not a 64-byte FD frame with BRS")
        if bytes(msg.data) != traffic_payload(sender, seq) or msg.arbitration_id != traffic_id(
            sender, seq
        ):
            self.errors.append(f"{sender}/{seq}: content differs")
        expected = self.next_seq[sender]
        if seq > expected:
            self.lost += seq - expected
        elif seq < expected:
            self.out_of_order += 1
        self.next_seq[sender] = max(expected, seq + 1)

    @property
    def complete(self) -> bool:
        return self.received == self.expected_counts


def _traffic_process(
    index: int, counts: list[int], base_dir: str, barrier: Any, results: Any
) -> None:
    bus = UserspaceVcanBus("x3", fd=True, base_dir=base_dir)
    checker = SequenceChecker({i: n for i, n in enumerate(counts) if i != index})
    try:
        barrier.wait(60)
        max_queued = _send_paced(bus, index, counts[index], checker)
        deadline = time.monotonic() + 60
        while (not checker.complete or bus.tx_queued_frames) and time.monotonic() < deadline:
            if (msg := bus.recv(0.01)) is not None:
                checker.check(msg)
        barrier.wait(60)  # stay on the bus until every process has everything
        results.put({**_report(index, bus, checker), "max_tx_queued": max_queued})
    finally:
        bus.shutdown()


def _send_paced(bus: UserspaceVcanBus, index: int, count: int, checker: SequenceChecker) -> int:
    """Send ``count`` numbered frames in periodic bursts; return the deepest transmit queue."""
    next_s = time.monotonic()
    max_queued = 0
    for start in range(0, count, BURST_FRAMES):
        for seq in range(start, min(start + BURST_FRAMES, count)):
            bus.send(
                can.Message(
                    arbitration_id=traffic_id(index, seq),
                    is_extended_id=False,
                    is_fd=True,
                    bitrate_switch=True,
                    data=traffic_payload(index, seq),
                )
            )
        max_queued = max(max_queued, bus.tx_queued_frames)
        next_s += PERIOD_S
        now_s = time.monotonic()
        if now_s - next_s > 5 * PERIOD_S:
            next_s = now_s  # a periodic node does not catch up after a stall
        while (left_s := next_s - time.monotonic()) > 0:
            if (msg := bus.recv(left_s)) is not None:
                checker.check(msg)
    return max_queued


def _report(index: int, bus: UserspaceVcanBus, checker: SequenceChecker) -> dict[str, Any]:
    return {
        "index": index,
        "received": checker.received,
        "expected": checker.expected_counts,
        "lost": checker.lost,
        "out_of_order": checker.out_of_order,
        "errors": checker.errors[:5],
        "tx_dropped_full": bus.tx_dropped_full,
        "rx_malformed": bus.rx_malformed,
    }


@pytest.mark.slow
def test_three_processes_exchange_100k_fd_frames_without_loss(base_dir: str) -> None:
    counts = [TOTAL_FRAMES // PROCESSES + (i < TOTAL_FRAMES % PROCESSES) for i in range(PROCESSES)]
    assert sum(counts) == TOTAL_FRAMES
    ctx = multiprocessing.get_context("spawn")
    barrier, results = ctx.Barrier(PROCESSES), ctx.Queue()
    workers = [
        ctx.Process(target=_traffic_process, args=(i, counts, base_dir, barrier, results))
        for i in range(PROCESSES)
    ]
    for worker in workers:
        worker.start()
    try:
        reports = sorted((results.get(timeout=120) for _ in workers), key=lambda r: r["index"])
    finally:
        for worker in workers:
            worker.join(10)
            if worker.is_alive():
                worker.kill()
    for report in reports:
        assert report["errors"] == [], report
        assert report["lost"] == 0 and report["out_of_order"] == 0, report
        assert report["received"] == report["expected"], report
        assert report["tx_dropped_full"] == 0 and report["rx_malformed"] == 0, report
