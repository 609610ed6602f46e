"""Bus specs, auto resolution, and opening buses (protocol.bus)."""

from __future__ import annotations

import shutil
import socket
import tempfile
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from dualarm_hil.protocol import bus as bus_module
from dualarm_hil.protocol.bus import (
    BusError,
    BusSpec,
    BusSpecError,
    bus_kwargs,
    kernel_can_available,
    open_bus,
    resolve_interface,
    vcan_interface_up,
)
from dualarm_hil.protocol.uvcan import ENV_BASE_DIR, UserspaceVcanBus


@pytest.fixture
def base_dir(monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    path = tempfile.mkdtemp(prefix="uvt", dir="/tmp")
    monkeypatch.setenv(ENV_BASE_DIR, path)
    yield path
    shutil.rmtree(path, ignore_errors=True)


VALID_SPECS = {
    "auto": ("auto", BusSpec()),
    "uvcan-vcan0": ("uvcan:vcan0", BusSpec(interface="uvcan")),
    "socketcan-vcan0": ("socketcan:vcan0", BusSpec(interface="socketcan")),
    "all-options": (
        "uvcan:test1,fd=1,bitrate=1000000,dbitrate=5000000",
        BusSpec(interface="uvcan", channel="test1"),
    ),
    "classic-500k": (
        "uvcan:c,fd=0,bitrate=500_000",
        BusSpec(interface="uvcan", channel="c", fd=False, nominal_bitrate=500_000),
    ),
    "own-spaces-case": (
        " auto:bench , own=yes , FD=true ",
        BusSpec(channel="bench", receive_own_messages=True),
    ),
    "pcan": (
        "pcan:PCAN_USBBUS1,fd=no",
        BusSpec(interface="pcan", channel="PCAN_USBBUS1", fd=False),
    ),
    "socketcand-host-port": (
        "socketcand:localhost:29536",
        BusSpec(interface="socketcand", channel="localhost:29536"),
    ),
}


@pytest.mark.parametrize("name", list(VALID_SPECS))
def test_parse_valid_spec(name: str) -> None:
    text, expected = VALID_SPECS[name]
    spec = BusSpec.parse(text)
    assert spec == expected
    assert BusSpec.parse(spec.to_text()) == spec


INVALID_SPECS = {
    "empty": ("", "interface"),
    "unknown-interface": ("kvasar:0", "interface"),
    "udp-multicast": ("udp_multicast:239.0.0.1", "interface"),
    "empty-channel": ("uvcan:", "channel"),
    "slash-channel": ("uvcan:a/b", "channel"),
    "fd-value": ("uvcan:x,fd=2", "fd"),
    "own-value": ("uvcan:x,own=maybe", "own"),
    "negative-bitrate": ("uvcan:x,bitrate=-1", "bitrate"),
    "zero-dbitrate": ("uvcan:x,dbitrate=0", "dbitrate"),
    "text-bitrate": ("uvcan:x,bitrate=1M", "bitrate"),
    "dbitrate-below-bitrate": ("uvcan:x,bitrate=1000000,dbitrate=500000", "dbitrate"),
    "unknown-key": ("uvcan:x,speed=1", "speed"),
    "missing-value": ("uvcan:x,fd", "fd"),
    "repeated-key": ("uvcan:x,fd=1,fd=0", "fd"),
}


@pytest.mark.parametrize("name", list(INVALID_SPECS))
def test_parse_invalid_spec_names_the_field(name: str) -> None:
    text, field = INVALID_SPECS[name]
    with pytest.raises(BusSpecError) as info:
        BusSpec.parse(text)
    message = str(info.value)
    assert "\n" not in message
    assert field in message
    assert isinstance(info.value, ValueError) and isinstance(info.value, BusError)


def test_unknown_interface_error_lists_allowed_values() -> None:
    with pytest.raises(BusSpecError, match=r"allowed: auto, .*socketcan.*uvcan"):
        BusSpec.parse("foo")


def test_classic_spec_does_not_check_dbitrate_against_bitrate() -> None:
    spec = BusSpec.parse("uvcan:x,fd=0,bitrate=1000000,dbitrate=500000")
    assert not spec.fd


# --- auto resolution ----------------------------------------------------------------------


def fake_netdev(root: Path, name: str, device_type: int, flags: int) -> None:
    (root / name).mkdir()
    (root / name / "type").write_text(f"{device_type}\n")
    (root / name / "flags").write_text(f"0x{flags:x}\n")


@pytest.mark.parametrize(
    ("device_type", "flags", "expected"),
    [(280, 0x1, True), (280, 0xC1, True), (280, 0x0, False), (1, 0x1, False)],
    ids=["can-up", "can-up-running", "can-down", "ethernet-up"],
)
def test_vcan_interface_up_reads_type_and_flags(
    tmp_path: Path, device_type: int, flags: int, expected: bool
) -> None:
    fake_netdev(tmp_path, "vcan0", device_type, flags)
    assert vcan_interface_up("vcan0", tmp_path) is expected


@pytest.mark.parametrize("name", ["missing0", "../vcan0", "", "a" * 16])
def test_vcan_interface_up_false_for_missing_or_bad_names(tmp_path: Path, name: str) -> None:
    fake_netdev(tmp_path, "vcan0", 280, 0x1)
    assert not vcan_interface_up(name, tmp_path / "sub")


def test_loopback_is_not_a_can_interface() -> None:
    assert not vcan_interface_up("lo")  # exists and is up on every Linux, but is not CAN


def test_kernel_can_false_when_socket_creation_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*args: object, **kwargs: object) -> socket.socket:
        raise OSError(97, "Address family not supported by protocol")

    monkeypatch.setattr(socket, "AF_CAN", 29, raising=False)
    monkeypatch.setattr(socket, "CAN_RAW", 1, raising=False)
    monkeypatch.setattr(socket, "socket", refuse)
    assert not kernel_can_available()


def test_kernel_can_false_without_af_can_constant(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delattr(socket, "AF_CAN", raising=False)
    assert not kernel_can_available()


@pytest.mark.parametrize(
    ("kernel", "up", "expected"),
    [(True, True, "socketcan"), (True, False, "uvcan"), (False, True, "uvcan")],
    ids=["kernel-and-vcan-up", "vcan-down", "no-kernel-can"],
)
def test_auto_resolution(
    monkeypatch: pytest.MonkeyPatch, kernel: bool, up: bool, expected: str
) -> None:
    asked: list[str] = []

    def fake_up(name: str) -> bool:
        asked.append(name)
        return up

    monkeypatch.setattr(bus_module, "kernel_can_available", lambda: kernel)
    monkeypatch.setattr(bus_module, "vcan_interface_up", fake_up)
    assert resolve_interface(BusSpec.parse("auto:vcan7")) == expected
    assert asked == ["vcan7"]
    assert resolve_interface(BusSpec.parse("uvcan:vcan7")) == "uvcan"
    assert resolve_interface(BusSpec.parse("socketcan:vcan7")) == "socketcan"


def test_bus_kwargs_pass_bitrates_only_to_hardware_interfaces() -> None:
    hardware = bus_kwargs(BusSpec.parse("pcan:PCAN_USBBUS1,bitrate=500000,dbitrate=2000000"))
    assert hardware["bitrate"] == 500_000 and hardware["data_bitrate"] == 2_000_000
    userspace = bus_kwargs(BusSpec.parse("uvcan:x,own=1,fd=0"))
    assert userspace == {
        "interface": "uvcan",
        "channel": "x",
        "fd": False,
        "receive_own_messages": True,
    }


# --- opening ---------------------------------------------------------------------------------


@pytest.mark.skipif(
    kernel_can_available() and vcan_interface_up("vcan0"),
    reason="this machine has kernel CAN and vcan0 up: auto picks socketcan",
)
def test_open_auto_gives_uvcan_here(base_dir: str) -> None:
    with open_bus("auto") as bus:
        assert isinstance(bus, UserspaceVcanBus)
        assert bus.channel == "vcan0"
        assert bus.protocol is can.CanProtocol.CAN_FD


def test_open_bus_applies_spec_to_uvcan(base_dir: str) -> None:
    with open_bus(BusSpec.parse("uvcan:spec1,own=1")) as own, open_bus("uvcan:spec1") as peer:
        own.send(can.Message(arbitration_id=0x42, is_extended_id=False, is_fd=True, data=bytes(64)))
        echo, seen = own.recv(1.0), peer.recv(1.0)
        assert echo is not None and not echo.is_rx
        assert seen is not None and seen.is_rx and len(seen.data) == 64
    with open_bus("uvcan:spec1,fd=0") as classic:
        assert classic.protocol is can.CanProtocol.CAN_20


def test_open_bus_other_python_can_interface() -> None:
    with open_bus("virtual:dualarm-test") as a, open_bus("virtual:dualarm-test") as b:
        a.send(can.Message(arbitration_id=1, is_extended_id=False, data=b"x"))
        assert b.recv(1.0) is not None


def socketcan_skip_reason() -> str | None:
    if not kernel_can_available():
        return "kernel has no CAN: socket(AF_CAN, SOCK_RAW, CAN_RAW) fails"
    if not vcan_interface_up("vcan0"):
        return (
            "vcan0 missing or down: modprobe vcan; ip link add dev vcan0 type vcan; "
            "ip link set vcan0 mtu 72 up"
        )
    return None


@pytest.mark.socketcan
@pytest.mark.skipif(socketcan_skip_reason() is not None, reason=str(socketcan_skip_reason()))
def test_socketcan_vcan0_fd_round_trip() -> None:
    with open_bus("socketcan:vcan0,own=1") as a, open_bus("socketcan:vcan0") as b:
        assert type(a).__name__ == "SocketcanBus"
        sent = can.Message(
            arbitration_id=0x10,
            is_extended_id=False,
            is_fd=True,
            bitrate_switch=True,
            data=bytes(range(64)),
        )
        a.send(sent)
        for receiver in (a, b):
            got = receiver.recv(1.0)
            assert got is not None and bytes(got.data) == bytes(range(64)) and got.is_fd


# --- python-can conventions ---------------------------------------------------------------
PCAN_FD = ("pcan:PCAN_USBBUS1,fd=1,f_clock_mhz=80,nom_brp=1,nom_tseg1=59,nom_tseg2=20,"
           "nom_sjw=10,data_brp=1,data_tseg1=11,data_tseg2=4,data_sjw=2")


@pytest.mark.parametrize(
    ("text", "value"),
    [("80", 80), ("0x10", 16), ("1_000", 1000), ("2.5", 2.5), ("true", True), ("off", False),
     ("PCAN_USBBUS1", "PCAN_USBBUS1")],
    ids=["int", "hex", "underscores", "float", "true", "off", "text"],
)
def test_other_keys_pass_through_with_python_can_coercion(text: str, value: object) -> None:
    kwargs = bus_kwargs(BusSpec.parse(f"pcan:PCAN_USBBUS1,some_option={text}"))
    assert kwargs["some_option"] == value and type(kwargs["some_option"]) is type(value)


def test_pcan_fd_timing_keys_pass_through_and_round_trip() -> None:
    spec = BusSpec.parse(PCAN_FD)
    kwargs = bus_kwargs(spec)
    assert kwargs["f_clock_mhz"] == 80 and kwargs["nom_brp"] == 1 and kwargs["data_sjw"] == 2
    assert BusSpec.parse(spec.to_text()) == spec


def test_bit_timing_fd_keys_become_python_cans_timing_object() -> None:
    spec = BusSpec.parse("pcan:PCAN_USBBUS1,f_clock=80000000,nom_brp=1,nom_tseg1=59,"
                         "nom_tseg2=20,nom_sjw=10,data_brp=1,data_tseg1=11,data_tseg2=4,"
                         "data_sjw=2")
    kwargs = bus_kwargs(spec)
    assert isinstance(kwargs["timing"], can.BitTimingFd)
    assert "bitrate" not in kwargs and "nom_brp" not in kwargs
    # the timing model uses the bit rates the timing object gives
    assert (spec.nominal_bitrate, spec.data_bitrate) == (1_000_000, 5_000_000)


def test_bad_bit_timing_is_a_spec_error() -> None:
    with pytest.raises(BusSpecError, match="bit timing"):
        BusSpec.parse("pcan:x,f_clock=80000000,brp=0,tseg1=1,tseg2=1,sjw=1")


def test_config_file_is_ignored_unless_asked(monkeypatch: pytest.MonkeyPatch,
                                             base_dir: str) -> None:
    import dualarm_hil.protocol.bus as bus_module

    seen: list[bool] = []

    def fake_bus(*, ignore_config: bool, **kwargs: object) -> object:
        seen.append(ignore_config)
        return object()

    monkeypatch.setattr(bus_module.can, "Bus", fake_bus)
    open_bus("uvcan:cfg")
    open_bus("uvcan:cfg,config=1")
    assert seen == [True, False]
    assert BusSpec.parse("uvcan:cfg,config=yes").to_text().endswith(",config=1")


def test_our_buses_check_their_keys() -> None:
    with pytest.raises(BusSpecError, match=r"field speed: not a parameter of the uvcan bus"):
        BusSpec.parse("uvcan:x,speed=1")
    assert dict(BusSpec.parse("uvcan:x,tx_queue_frames=8").extra) == {"tx_queue_frames": 8}


def test_errors_do_not_offer_virtual_but_it_still_opens_in_process() -> None:
    with pytest.raises(BusSpecError) as info:
        BusSpec.parse("foo")
    assert "virtual" not in str(info.value)
    assert BusSpec.parse("virtual:x").interface == "virtual"
