"""Open the CAN bus for host or target from one spec (the one place buses are created).

Spec grammar (command line, ``--bus``)::

    spec      := interface [ ":" channel ] { "," key "=" value }
    interface := "auto" | "uvcan" | "socketcan" | <any python-can interface name>
    key       := "fd" | "bitrate" | "dbitrate" | "own" | "config" | <any can.Bus keyword>
    fd, own, config := 1 | 0 | true | false | yes | no | on | off
    bitrate, dbitrate := positive integer in bit/s (underscores allowed)

Examples: ``auto``, ``uvcan:vcan0``, ``socketcan:vcan0``,
``uvcan:test1,fd=1,bitrate=1000000,dbitrate=5000000``, ``pcan:PCAN_USBBUS1,fd=0``,
``pcan:PCAN_USBBUS1,fd=1,f_clock_mhz=80,nom_brp=1,nom_tseg1=59,nom_tseg2=20,nom_sjw=10,
data_brp=1,data_tseg1=11,data_tseg2=4,data_sjw=2``.
The channel defaults to ``vcan0``; ``own`` is ``receive_own_messages``.

Any other key goes to ``can.Bus`` as a keyword, its value coerced the python-can way
(integers, floats, true/false words, else text), as python-can's own config files do:
interface options such as PCAN's ``f_clock_mhz``/``nom_brp``… pass straight through.
The keys of python-can's :class:`can.BitTimingFd` (``f_clock, nom_brp, nom_tseg1,
nom_tseg2, nom_sjw, data_brp, data_tseg1, data_tseg2, data_sjw``; or :class:`can.BitTiming`'s
``f_clock, brp, tseg1, tseg2, sjw``) together become its ``timing=`` object, and its bit
rates are the ones the timing model uses. ``config=1`` honours the user's python-can
configuration file (``~/.canrc``, ``can.ini``, ``CAN_*`` variables) for what the spec leaves
out; by default it is ignored, so a run does not depend on the machine's files. For
``uvcan`` and ``socketcan`` the keys are checked against the bus class's parameters.
``virtual`` (python-can's in-process bus) opens, but it cannot reach another process, so
the error messages do not offer it.

``auto`` resolves to ``socketcan`` when the kernel has AF_CAN and ``/sys/class/net/<channel>``
is a CAN interface that is up, else to ``uvcan`` (:mod:`protocol.uvcan`) on the channel of the
same name. python-can's ``udp_multicast`` is refused: it sends off the machine.
"""

from __future__ import annotations

import dataclasses
import inspect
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
#: Opens, but useless between two processes: not offered in error messages.
UNLISTED_INTERFACES = frozenset({"virtual"})
SYS_CLASS_NET = Path("/sys/class/net")
ARPHRD_CAN = 280
IFF_UP = 0x1
_TRUE_WORDS = frozenset({"1", "true", "yes", "on"})
_FALSE_WORDS = frozenset({"0", "false", "no", "off"})
_BOOL_ALLOWED = "1, 0, true, false, yes, no, on, off"
_KEYS = ("fd", "bitrate", "dbitrate", "own", "config")
_BIT_TIMING_FD_KEYS = ("f_clock", "nom_brp", "nom_tseg1", "nom_tseg2", "nom_sjw", "data_brp",
                       "data_tseg1", "data_tseg2", "data_sjw")
_BIT_TIMING_KEYS = ("f_clock", "brp", "tseg1", "tseg2", "sjw")
_KEY = re.compile(r"[a-z_][a-z0-9_]*")
Extra = tuple[tuple[str, "bool | int | float | str"], ...]
_NET_NAME = re.compile(r"[A-Za-z0-9_.:-]{1,15}")


class BusError(Exception):
    """Base class of bus-opening errors."""


class BusSpecError(BusError, ValueError):
    """A bus spec is invalid; the message names the field and the allowed values."""


def allowed_interfaces() -> list[str]:
    """Interface names offered to a spec: ``auto`` then python-can's (minus forbidden ones
    and ``virtual``, which opens but cannot reach another process)."""
    names = sorted(set(can.VALID_INTERFACES) - FORBIDDEN_INTERFACES - UNLISTED_INTERFACES)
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
    use_config                    —      let python-can's config file fill in the rest
    extra                         —      further ``can.Bus`` keywords (key, typed value)
    ============================  =====  =================================================
    """

    interface: str = AUTO
    channel: str = "vcan0"
    fd: bool = True
    nominal_bitrate: int = 1_000_000
    data_bitrate: int = 5_000_000
    receive_own_messages: bool = False
    use_config: bool = False
    extra: Extra = ()

    def __post_init__(self) -> None:
        _check_interface(self.interface)
        _check_extra(self.interface, self.extra)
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
        extra: dict[str, bool | int | float | str] = {}
        for option in options:
            key, value = _split_option(text, option)
            if key in seen:
                raise BusSpecError(f"bus spec {text!r} field {key}: given twice")
            seen.add(key)
            if key in _KEYS:
                fields.update(_parse_option(key, value))
            else:
                extra[key] = coerce_value(value)
        fields.update(_bit_rates_of_timing(extra))
        return cls(**fields, extra=tuple(extra.items()))

    def to_text(self) -> str:
        """The canonical spec text; ``BusSpec.parse(spec.to_text()) == spec``."""
        text = (
            f"{self.interface}:{self.channel},fd={int(self.fd)},bitrate={self.nominal_bitrate},"
            f"dbitrate={self.data_bitrate},own={int(self.receive_own_messages)}"
        )
        if self.use_config:
            text += ",config=1"
        return text + "".join(f",{key}={_value_text(value)}" for key, value in self.extra)

    def __str__(self) -> str:
        return self.to_text()


def _check_interface(interface: str) -> None:
    if interface in FORBIDDEN_INTERFACES:
        raise BusSpecError(
            f"bus spec field interface: {interface!r} is refused (it sends multicast off the "
            "machine); allowed: auto, uvcan, socketcan, or another python-can interface"
        )
    if interface not in allowed_interfaces() and interface not in UNLISTED_INTERFACES:
        raise BusSpecError(
            f"bus spec field interface: {interface!r} unknown; allowed: "
            + ", ".join(allowed_interfaces())
        )


def _split_option(text: str, option: str) -> tuple[str, str]:
    key, sep, value = option.partition("=")
    key = key.strip().lower()
    if not sep or not _KEY.fullmatch(key):
        raise BusSpecError(
            f"bus spec {text!r} option {option!r}: allowed are key=value with key in "
            + ", ".join(_KEYS) + " or a can.Bus keyword of the interface"
        )
    return key, value.strip()


def coerce_value(text: str) -> bool | int | float | str:
    """A ``--bus`` value typed as python-can's config files are: integer (``80``,
    ``0x10``, ``1_000``), float, true/false words, else the text."""
    word = text.strip()
    if word.lower() in _TRUE_WORDS - {"1"}:
        return True
    if word.lower() in _FALSE_WORDS - {"0"}:
        return False
    for parse in (lambda w: int(w, 0), float):
        try:
            return parse(word)
        except ValueError:
            continue
    return word


def _value_text(value: bool | int | float | str) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value) if isinstance(value, float) else str(value)


def _check_extra(interface: str, extra: Extra) -> None:
    """For our own buses, every extra key must be a parameter of the bus class."""
    allowed = _own_bus_parameters(interface)
    if allowed is None:
        return
    for key, _ in extra:
        if key not in allowed and key not in (*_BIT_TIMING_FD_KEYS, *_BIT_TIMING_KEYS):
            raise BusSpecError(
                f"bus spec field {key}: not a parameter of the {interface} bus; allowed: "
                + ", ".join([*_KEYS, *sorted(allowed)])
            )


def _own_bus_parameters(interface: str) -> frozenset[str] | None:
    if interface in (AUTO, UVCAN):
        from dualarm_hil.protocol.uvcan import UserspaceVcanBus as bus_class
    elif interface == SOCKETCAN:
        from can.interfaces.socketcan import SocketcanBus as bus_class  # type: ignore[assignment]
    else:
        return None
    names = inspect.signature(bus_class.__init__).parameters
    handled = {"self", "kwargs", "channel", "fd", "receive_own_messages", "can_filters"}
    return frozenset(names) - handled


def bit_timing(extra: Extra) -> can.BitTiming | can.BitTimingFd | None:
    """python-can's bit-timing object when the spec gives all of its keys."""
    values: dict[str, Any] = dict(extra)
    try:
        if all(key in values for key in _BIT_TIMING_FD_KEYS):
            fd_args: dict[str, Any] = {key: int(values[key]) for key in _BIT_TIMING_FD_KEYS}
            return can.BitTimingFd(**fd_args)
        if all(key in values for key in _BIT_TIMING_KEYS):
            args: dict[str, Any] = {key: int(values[key]) for key in _BIT_TIMING_KEYS}
            return can.BitTiming(**args)
    except (TypeError, ValueError) as error:
        raise BusSpecError(f"bus spec bit timing: {error}") from None
    return None


def _bit_rates_of_timing(extra: dict[str, bool | int | float | str]) -> dict[str, int]:
    timing = bit_timing(tuple(extra.items()))
    if isinstance(timing, can.BitTimingFd):
        return {"nominal_bitrate": timing.nom_bitrate, "data_bitrate": timing.data_bitrate}
    if isinstance(timing, can.BitTiming):
        return {"nominal_bitrate": timing.bitrate, "fd": False}
    return {}


def _parse_option(key: str, value: str) -> dict[str, Any]:
    if key in ("fd", "own", "config"):
        word = value.lower()
        if word not in _TRUE_WORDS | _FALSE_WORDS:
            raise BusSpecError(f"bus spec field {key}: {value!r}; allowed: {_BOOL_ALLOWED}")
        name = {"fd": "fd", "own": "receive_own_messages", "config": "use_config"}[key]
        return {name: word in _TRUE_WORDS}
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
    timing = bit_timing(spec.extra)
    timing_keys = set(_BIT_TIMING_FD_KEYS if isinstance(timing, can.BitTimingFd)
                      else _BIT_TIMING_KEYS if timing is not None else ())
    if interface not in (SOCKETCAN, UVCAN):
        if timing is not None:
            kwargs["timing"] = timing
        else:
            kwargs["bitrate"] = spec.nominal_bitrate
            if spec.fd:
                kwargs["data_bitrate"] = spec.data_bitrate
    kwargs.update((key, value) for key, value in spec.extra if key not in timing_keys)
    return kwargs


def open_bus(spec: BusSpec | str) -> can.BusABC:
    """Open the bus described by ``spec`` (a :class:`BusSpec` or its text)."""
    if isinstance(spec, str):
        spec = BusSpec.parse(spec)
    return can.Bus(ignore_config=not spec.use_config, **bus_kwargs(spec))
