"""Open the CAN bus for host or target from one spec (the one place buses are created).

Spec grammar (command line, ``--bus``)::

    spec      := interface [ ":" channel ] { "," key "=" value }
    interface := "auto" | "uvcan" | "socketcan" | <any python-can interface name>
    key       := "fd" | "bitrate" | "dbitrate" | "own"
    fd, own   := 1 | 0 | true | false | yes | no | on | off
    bitrate, dbitrate := positive integer in bit/s (underscores allowed)

Examples: ``auto``, ``uvcan:vcan0``, ``socketcan:vcan0``,
``uvcan:test1,fd=1,bitrate=1000000,dbitrate=5000000``, ``pcan:PCAN_USBBUS1,fd=0``.
The channel defaults to ``vcan0``; ``own`` is ``receive_own_messages``.

``auto`` resolves to ``socketcan`` when the kernel has AF_CAN and ``/sys/class/net/<channel>``
is a CAN interface that is up, else to ``uvcan`` (:mod:`protocol.uvcan`) on the channel of the
same name. python-can's ``udp_multicast`` is refused: it sends off the machine.
"""

from __future__ import annotations

import dataclasses
import re
import socket
from pathlib import Path
from typing import Any

import can

from dualarm_hil.protocol.uvcan import UvcanChannelError, validate_channel

AUTO = "auto"
UVCAN = "uvcan"
SOCKETCAN = "socketcan"
FORBIDDEN_INTERFACES = frozenset({"udp_multicast"})
SYS_CLASS_NET = Path("/sys/class/net")
ARPHRD_CAN = 280
IFF_UP = 0x1
_TRUE_WORDS = frozenset({"1", "true", "yes", "on"})
_FALSE_WORDS = frozenset({"0", "false", "no", "off"})
_BOOL_ALLOWED = "1, 0, true, false, yes, no, on, off"
_KEYS = ("fd", "bitrate", "dbitrate", "own")
_NET_NAME = re.compile(r"[A-Za-z0-9_.:-]{1,15}")


class BusError(Exception):
    """Base class of bus-opening errors."""


class BusSpecError(BusError, ValueError):
    """A bus spec is invalid; the message names the field and the allowed values."""


def allowed_interfaces() -> list[str]:
    """Interface names a spec may use: ``auto`` then python-can's (minus forbidden ones)."""
    names = sorted(set(can.VALID_INTERFACES) - FORBIDDEN_INTERFACES)
    return [AUTO, *names]


@dataclasses.dataclass(frozen=True)
class BusSpec:
    """Which bus to open, and how.

    ============================  =====  =================================================
    field                         unit   meaning
    ============================  =====  =================================================
    interface                     —      ``auto``, ``uvcan``, ``socketcan`` or a python-can name
    channel                       —      channel (``vcan0``, a uvcan channel, ``can0`` ...)
    fd                            —      CAN FD frames allowed
    nominal_bitrate               bit/s  arbitration-phase bitrate
    data_bitrate                  bit/s  FD data-phase bitrate
    receive_own_messages          —      deliver own frames back to this bus
    ============================  =====  =================================================
    """

    interface: str = AUTO
    channel: str = "vcan0"
    fd: bool = True
    nominal_bitrate: int = 1_000_000
    data_bitrate: int = 5_000_000
    receive_own_messages: bool = False

    def __post_init__(self) -> None:
        _check_interface(self.interface)
        if not self.channel:
            raise BusSpecError("bus spec field channel: empty; allowed is a non-empty name")
        if self.interface in (AUTO, UVCAN):
            try:
                validate_channel(self.channel)
            except UvcanChannelError as exc:
                raise BusSpecError(f"bus spec field channel: {exc}") from None
        for name, value in (("bitrate", self.nominal_bitrate), ("dbitrate", self.data_bitrate)):
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise BusSpecError(
                    f"bus spec field {name}: {value!r}; allowed is a positive integer in bit/s"
                )
        if self.fd and self.data_bitrate < self.nominal_bitrate:
            raise BusSpecError(
                f"bus spec field dbitrate: {self.data_bitrate} < bitrate "
                f"{self.nominal_bitrate}; allowed is dbitrate >= bitrate"
            )

    @classmethod
    def parse(cls, text: str) -> BusSpec:
        """Parse the command-line grammar of the module docstring."""
        head, *options = [part.strip() for part in text.strip().split(",")]
        interface, _, channel = head.partition(":")
        fields: dict[str, Any] = {"interface": interface.strip()}
        if channel.strip():
            fields["channel"] = channel.strip()
        elif ":" in head:
            raise BusSpecError(f"bus spec {text!r} field channel: empty after ':'")
        seen: set[str] = set()
        for option in options:
            key, value = _split_option(text, option)
            if key in seen:
                raise BusSpecError(f"bus spec {text!r} field {key}: given twice")
            seen.add(key)
            fields.update(_parse_option(key, value))
        return cls(**fields)

    def to_text(self) -> str:
        """The canonical spec text; ``BusSpec.parse(spec.to_text()) == spec``."""
        return (
            f"{self.interface}:{self.channel},fd={int(self.fd)},bitrate={self.nominal_bitrate},"
            f"dbitrate={self.data_bitrate},own={int(self.receive_own_messages)}"
        )

    def __str__(self) -> str:
        return self.to_text()


def _check_interface(interface: str) -> None:
    if interface in FORBIDDEN_INTERFACES:
        raise BusSpecError(
            f"bus spec field interface: {interface!r} is refused (it sends multicast off the "
            "machine); allowed: auto, uvcan, socketcan, or another python-can interface"
        )
    if interface not in allowed_interfaces():
        raise BusSpecError(
            f"bus spec field interface: {interface!r} unknown; allowed: "
            + ", ".join(allowed_interfaces())
        )


def _split_option(text: str, option: str) -> tuple[str, str]:
    key, sep, value = option.partition("=")
    key = key.strip().lower()
    if not sep or key not in _KEYS:
        raise BusSpecError(
            f"bus spec {text!r} option {option!r}: allowed are key=value with key in "
            + ", ".join(_KEYS)
        )
    return key, value.strip()


def _parse_option(key: str, value: str) -> dict[str, Any]:
    if key in ("fd", "own"):
        word = value.lower()
        if word not in _TRUE_WORDS | _FALSE_WORDS:
            raise BusSpecError(f"bus spec field {key}: {value!r}; allowed: {_BOOL_ALLOWED}")
        return {"fd" if key == "fd" else "receive_own_messages": word in _TRUE_WORDS}
    digits = value.replace("_", "")
    if not digits.isdigit() or int(digits) <= 0:
        raise BusSpecError(
            f"bus spec field {key}: {value!r}; allowed is a positive integer in bit/s"
        )
    return {"nominal_bitrate" if key == "bitrate" else "data_bitrate": int(digits)}


def kernel_can_available() -> bool:
    """True if this kernel really opens a raw CAN socket (the AF_CAN constant is not enough)."""
    family = getattr(socket, "AF_CAN", None)
    raw = getattr(socket, "CAN_RAW", None)
    if family is None or raw is None:
        return False
    try:
        sock = socket.socket(family, socket.SOCK_RAW, raw)
    except OSError:
        return False
    sock.close()
    return True


def vcan_interface_up(name: str, sys_class_net: Path = SYS_CLASS_NET) -> bool:
    """True if network interface ``name`` exists, is a CAN device (vcan or real) and is up."""
    if not _NET_NAME.fullmatch(name) or name in (".", ".."):
        return False
    device = sys_class_net / name
    try:
        device_type = int((device / "type").read_text().strip())
        flags = int((device / "flags").read_text().strip(), 16)
    except (OSError, ValueError):
        return False
    return device_type == ARPHRD_CAN and bool(flags & IFF_UP)


def resolve_interface(spec: BusSpec) -> str:
    """The concrete python-can interface ``spec`` opens (``auto`` decided here)."""
    if spec.interface != AUTO:
        return spec.interface
    if vcan_interface_up(spec.channel) and kernel_can_available():
        return SOCKETCAN
    return UVCAN


def bus_kwargs(spec: BusSpec) -> dict[str, Any]:
    """Keyword arguments of ``can.Bus`` for ``spec`` (interface resolved)."""
    interface = resolve_interface(spec)
    kwargs: dict[str, Any] = {
        "interface": interface,
        "channel": spec.channel,
        "fd": spec.fd,
        "receive_own_messages": spec.receive_own_messages,
    }
    # socketcan takes bitrates from `ip link`; the userspace bus has no wire timing.
    if interface not in (SOCKETCAN, UVCAN):
        kwargs["bitrate"] = spec.nominal_bitrate
        if spec.fd:
            kwargs["data_bitrate"] = spec.data_bitrate
    return kwargs


def open_bus(spec: BusSpec | str) -> can.BusABC:
    """Open the bus described by ``spec`` (a :class:`BusSpec` or its text)."""
    if isinstance(spec, str):
        spec = BusSpec.parse(spec)
    return can.Bus(ignore_config=True, **bus_kwargs(spec))
