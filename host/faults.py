"""Fault injection on the host side of the bus (the target does not cooperate).

Grammar of one fault (``--fault SPEC`` on ``run``, or a string in a scenario's
``faults = [...]``)::

    SPEC    := KIND [ "=" VALUE ] { "," KEY "=" VALUE } [ "@" START [ ".." END ] ]
               (the keys may also follow the window: crash@2.0,restart=0.1s)
    times   := seconds, with an optional unit: 1.5, 1.5s, 300ms, 250us

| kind     | value                                  | keys                     | window     |
|----------|----------------------------------------|--------------------------|------------|
| latency  | extra delay, e.g. 0.3ms                | dir=up/down/both, ids=0x020+0x021 | optional |
| jitter   | uniform:LO:HI, normal:MEAN:STD, exp:MEAN | dir, ids               | optional   |
| drop     | RATE, or ge:P_GB:P_BG:LOSS_GOOD:LOSS_BAD | dir, ids               | optional   |
| corrupt  | RATE (frames with bit flips)           | bits=N (default 1), dir, ids | optional |
| bus-off  | —                                      | —                        | required   |
| babble   | RATE in frames/s                       | id=0x001, len=64         | optional   |
| stall    | —  (SIGSTOP, then SIGCONT)             | —                        | required   |
| crash    | —  (SIGKILL at START)                  | restart=DELAY            | START only |
| sensor   | noise:STD_COUNTS, stuck:JOINT, offset:JOINT:COUNTS | —            | optional   |
| payload  | KG (0 releases)                        | arm=left/right/both      | START only |
| disturb  | force:FX:FY:FZ (N, at the hand) or torque:J:TAU (N·m) | arm, shape | required |

``dir`` is the direction of the frames: ``down`` host → target (SENSOR,
REFERENCE, SYNC, ARM), ``up`` target → host (COMMAND, STATUS, heartbeat). The
window defaults to the whole run. Normal jitter is truncated at 0. The
Gilbert–Elliott drop model has a good and a bad state: P_GB and P_BG are the
per-frame transition probabilities good→bad and bad→good, LOSS_GOOD and LOSS_BAD
the loss rates in each state. Every random fault draws from its own generator,
seeded from the run's seed and the fault's position, so a run is reproducible.

Each kind is one class (registered with :func:`register_fault`): its grammar (value,
keys, window rule), its validation (:meth:`Fault.from_text`) and its behaviour —
:meth:`FrameFault.apply` on a frame, or :meth:`TickFault.act` on the host at the
start and end of its window. Parsing happens once, at the edge (the run
configuration); everything after it handles typed faults.
"""

from __future__ import annotations

import dataclasses
import math
import re
import textwrap
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, ClassVar, Protocol, TypeVar

import can
import numpy as np

from dualarm_hil.host.disturbance import (
    SHAPES,
    Disturbance,
    DisturbanceSpecError,
    parse_disturbance,
)
from dualarm_hil.host.payload import MAX_PAYLOAD_KG

DIRECTIONS = ("both", "up", "down")
ARMS = {"left": (0,), "right": (1,), "both": (0, 1)}
#: Default babble frame: ID 0x001 (above every frame of ours), 64 bytes.
BABBLE_ID = 0x001
BABBLE_LEN = 64


class FaultSpecError(ValueError):
    """A malformed fault spec; the message shows the grammar."""


class Window(Enum):
    """Which time window a kind takes."""

    OPTIONAL = "optional"  # @START[..END], default the whole run
    REQUIRED = "required"  # @START..END
    INSTANT = "instant"  # @START only


#: kind -> class, in the order of registration (the order of ``dualarm-hil faults``).
FAULT_KINDS: dict[str, type[Fault]] = {}
F = TypeVar("F", bound="type[Fault]")


def register_fault(cls: F) -> F:
    """Class decorator: make ``cls.kind`` a fault kind of the grammar."""
    FAULT_KINDS[cls.kind] = cls
    return cls


def grammar() -> str:
    """The one-line grammar shown with every spec error."""
    return ("KIND[=VALUE][,KEY=VALUE...][@START[..END]] with KIND one of "
            + ", ".join(FAULT_KINDS) + " (see `dualarm-hil faults`)")


def _fail(spec: str, problem: str) -> FaultSpecError:
    return FaultSpecError(f"fault {spec!r}: {problem}; expected {grammar()}")


_TIME = re.compile(r"^([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(s|ms|us|µs)?$")
_TIME_UNITS = {None: 1.0, "s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6}


def parse_time_s(text: str, spec: str, what: str) -> float:
    """Seconds from ``1.5``, ``1.5s``, ``300ms`` or ``250us``."""
    match = _TIME.match(text.strip())
    if match is None:
        raise _fail(spec, f"{what} {text!r} is not a time (e.g. 0.3ms, 250us, 1.5s)")
    value = float(match.group(1)) * _TIME_UNITS[match.group(2)]
    if not math.isfinite(value) or value < 0:
        raise _fail(spec, f"{what} {text!r} must be >= 0")
    return value


def parse_number(text: str, spec: str, what: str, low: float = 0.0,
                 high: float = math.inf) -> float:
    """A finite number in [low, high]."""
    try:
        value = float(text)
    except ValueError:
        raise _fail(spec, f"{what} {text!r} is not a number") from None
    if not (math.isfinite(value) and low <= value <= high):
        raise _fail(spec, f"{what} {value:g} is out of range [{low:g}, {high:g}]")
    return value


def parse_int(text: str, spec: str, what: str, low: int, high: int) -> int:
    """An integer (decimal or 0x…) in [low, high]."""
    try:
        value = int(text, 0)
    except ValueError:
        raise _fail(spec, f"{what} {text!r} is not an integer") from None
    if not low <= value <= high:
        raise _fail(spec, f"{what} {value} is out of range [{low}, {high}]")
    return value


def _choice(name: str, allowed: Iterable[str]) -> Callable[[str, str], str]:
    options = tuple(allowed)

    def parse(spec: str, text: str) -> str:
        if text not in options:
            raise _fail(spec, f"{name}={text!r} is not one of {', '.join(options)}")
        return text

    return parse


def _ids(spec: str, text: str) -> frozenset[int]:
    return frozenset(parse_int(v, spec, "ids", 0, 0x7FF) for v in text.split("+"))


#: A key's parser: (spec, text) -> value, raising FaultSpecError.
KeyParser = Callable[[str, str], Any]


@dataclass(frozen=True, kw_only=True)
class Fault:
    """One parsed fault: its spec text and time window (s); subclasses add their values.

    A kind declares its grammar in class variables: ``kind``, ``takes_value``, ``window``
    and ``keys`` (grammar key -> (field name, parser)), and ``examples`` for the listing.
    """

    kind: ClassVar[str] = ""
    takes_value: ClassVar[bool] = True
    window: ClassVar[Window] = Window.OPTIONAL
    keys: ClassVar[dict[str, tuple[str, KeyParser]]] = {}
    examples: ClassVar[tuple[tuple[str, str], ...]] = ()

    spec: str
    start_s: float = 0.0
    end_s: float = math.inf

    @classmethod
    def parse_value(cls, spec: str, value: str) -> dict[str, Any]:
        """The fields given by the spec's VALUE (validated)."""
        return {}

    @classmethod
    def build(cls, spec: str, start_s: float, end_s: float, fields: dict[str, Any]) -> Fault:
        """The fault from its validated fields (the VALUE's and the keys')."""
        return cls(spec=spec, start_s=start_s, end_s=end_s, **fields)

    def active(self, t_s: float) -> bool:
        """True inside the window [start, end)."""
        return self.start_s <= t_s < self.end_s

    @property
    def params(self) -> dict[str, Any]:
        """The kind's values by name (grammar key names where a key sets them)."""
        names = {field_name: key for key, (field_name, _) in self.keys.items()}
        return {names.get(f.name, f.name): getattr(self, f.name)
                for f in dataclasses.fields(self) if f.name not in ("spec", "start_s", "end_s")}

    def __str__(self) -> str:
        return self.spec


@dataclass
class FrameVerdict:
    """What the fault layer does to one frame."""

    message: can.Message | None  # None: lost
    delay_s: float = 0.0
    corrupted: bool = False
    reorder: bool = False  # the delay may let the sender's later frames overtake this one


@dataclass(frozen=True, kw_only=True)
class FrameFault(Fault):
    """A fault that acts on frames in flight (``dir`` and ``ids`` select them)."""

    keys: ClassVar[dict[str, tuple[str, KeyParser]]] = {
        "dir": ("dir", _choice("dir", DIRECTIONS)), "ids": ("ids", _ids),
    }

    dir: str = "both"
    ids: frozenset[int] | None = None

    def applies_to(self, direction: str, can_id: int) -> bool:
        """Does it act on this direction and ID?"""
        if self.dir != "both" and self.dir != direction:
            return False
        return self.ids is None or can_id in self.ids

    def apply(self, verdict: FrameVerdict, direction: str, rng: np.random.Generator,
              memory: dict[str, Any]) -> None:
        """Act on one frame (``memory``: this fault's state across frames)."""
        raise NotImplementedError

    def count(self, verdict: FrameVerdict, direction: str, counts: Counter[str]) -> None:
        """Count a frame it acted on and did not lose (losses are counted for every kind)."""


class FaultSubject(Protocol):
    """What tick faults act on: the host (see :class:`host.hostloop.Host`)."""

    @property
    def plant(self) -> Any: ...
    @property
    def resolvers(self) -> Any: ...
    def stall_target(self, stalled: bool) -> None: ...
    def crash_target(self) -> None: ...
    def restart_target(self) -> None: ...
    def babble(self, fault: Babble, start: bool) -> None: ...


@dataclass(frozen=True, kw_only=True)
class TickFault(Fault):
    """A fault on the processes, the plant or the sensors, acting at its window's edges."""

    def act(self, host: FaultSubject, event: str) -> None:
        """``event`` is ``start``, ``end`` or (crash) ``restart``."""
        raise NotImplementedError

    def restart_due(self, t_s: float) -> bool:
        """A third event after the start (crash with restart)."""
        return False


# --------------------------------------------------------------------------- frame kinds
_FLAG_WORDS = {"1": True, "yes": True, "on": True, "true": True,
               "0": False, "no": False, "off": False, "false": False}


def _flag(spec: str, value: str) -> bool:
    if value not in _FLAG_WORDS:
        raise _fail(spec, f"reorder={value!r} is not one of 1, 0, yes, no, on, off")
    return _FLAG_WORDS[value]


#: Keys of the delaying kinds: a delayed frame delays the sender's frames queued behind it
#: (CAN: one node's frames leave in order), unless ``reorder=1``.
_DELAY_KEYS: dict[str, tuple[str, KeyParser]] = {
    **FrameFault.keys, "reorder": ("reorder", _flag)}


@register_fault
@dataclass(frozen=True, kw_only=True)
class Latency(FrameFault):
    """A constant extra delay."""

    kind: ClassVar[str] = "latency"
    keys: ClassVar[dict[str, tuple[str, KeyParser]]] = _DELAY_KEYS
    examples = (("latency=0.3ms,dir=both@1.0..2.0", "0.3 ms extra each way from 1 s to 2 s"),
                ("latency=1ms,dir=up,ids=0x020", "COMMAND frames 1 ms late"))
    delay_s: float
    reorder: bool = False

    @classmethod
    def parse_value(cls, spec: str, value: str) -> dict[str, Any]:
        return {"delay_s": parse_time_s(value, spec, "latency")}

    def apply(self, verdict: FrameVerdict, direction: str, rng: np.random.Generator,
              memory: dict[str, Any]) -> None:
        verdict.delay_s += self.delay_s
        verdict.reorder |= self.reorder

    def count(self, verdict: FrameVerdict, direction: str, counts: Counter[str]) -> None:
        counts["latency_delayed"] += 1


_JITTER_ARITY = {"uniform": 2, "normal": 2, "exp": 1}
_JITTER_DRAW: dict[str, Callable[[np.random.Generator, tuple[float, ...]], float]] = {
    "uniform": lambda rng, a: float(rng.uniform(a[0], a[1])),
    "normal": lambda rng, a: max(0.0, float(rng.normal(a[0], a[1]))),
    "exp": lambda rng, a: float(rng.exponential(a[0])),
}


@register_fault
@dataclass(frozen=True, kw_only=True)
class Jitter(FrameFault):
    """A random extra delay per frame (normal truncated at 0)."""

    kind: ClassVar[str] = "jitter"
    keys: ClassVar[dict[str, tuple[str, KeyParser]]] = _DELAY_KEYS
    examples = (("jitter=normal:0.2ms:0.1ms",
                 "each frame delayed by N(0.2 ms, 0.1 ms), truncated at 0; in order"),
                ("jitter=uniform:0:0.5ms,dir=down", "host frames delayed by U(0, 0.5 ms)"),
                ("jitter=uniform:0:2ms,reorder=1", "delays that may reorder a sender's frames"))
    dist: str
    args: tuple[float, ...]
    reorder: bool = False

    @classmethod
    def parse_value(cls, spec: str, value: str) -> dict[str, Any]:
        name, *args = value.split(":")
        if name not in _JITTER_ARITY or len(args) != _JITTER_ARITY[name]:
            raise _fail(spec, "jitter is uniform:LO:HI, normal:MEAN:STD or exp:MEAN")
        values = [parse_time_s(a, spec, f"jitter {name}") for a in args]
        if name == "uniform" and values[1] < values[0]:
            raise _fail(spec, "jitter uniform needs LO <= HI")
        return {"dist": name, "args": tuple(values)}

    def apply(self, verdict: FrameVerdict, direction: str, rng: np.random.Generator,
              memory: dict[str, Any]) -> None:
        verdict.delay_s += _JITTER_DRAW[self.dist](rng, self.args)
        verdict.reorder |= self.reorder

    def count(self, verdict: FrameVerdict, direction: str, counts: Counter[str]) -> None:
        counts["jitter_delayed"] += 1


@dataclass
class _GilbertElliott:
    bad: bool = False

    def lost(self, rng: np.random.Generator, fault: Drop) -> bool:
        flip = fault.p_bg if self.bad else fault.p_gb
        if rng.random() < flip:
            self.bad = not self.bad
        return bool(rng.random() < (fault.loss_bad if self.bad else fault.loss_good))


_GE_NAMES = ("p_gb", "p_bg", "loss_good", "loss_bad")


@register_fault
@dataclass(frozen=True, kw_only=True)
class Drop(FrameFault):
    """Lost frames: independently at ``rate``, or in Gilbert–Elliott bursts (``model="ge"``)."""

    kind: ClassVar[str] = "drop"
    examples = (("drop=0.05", "5 % of the frames lost, independently"),
                ("drop=ge:0.01:0.5:0.05:0.3", "Gilbert-Elliott bursts"))
    model: str = "independent"
    rate: float = 0.0
    p_gb: float = 0.0
    p_bg: float = 0.0
    loss_good: float = 0.0
    loss_bad: float = 0.0

    @classmethod
    def parse_value(cls, spec: str, value: str) -> dict[str, Any]:
        if not value.startswith("ge:"):
            return {"model": "independent",
                    "rate": parse_number(value, spec, "drop rate", 0.0, 1.0)}
        args = value.split(":")[1:]
        if len(args) != 4:
            raise _fail(spec, "drop=ge needs 4 numbers: ge:P_GB:P_BG:LOSS_GOOD:LOSS_BAD")
        return {"model": "ge", **{n: parse_number(a, spec, n, 0.0, 1.0)
                                  for n, a in zip(_GE_NAMES, args, strict=True)}}

    @property
    def params(self) -> dict[str, Any]:
        names = ("rate",) if self.model == "independent" else _GE_NAMES
        return {"model": self.model, "dir": self.dir, "ids": self.ids,
                **{n: getattr(self, n) for n in names}}

    def apply(self, verdict: FrameVerdict, direction: str, rng: np.random.Generator,
              memory: dict[str, Any]) -> None:
        if self.model == "independent":
            lost = bool(rng.random() < self.rate)
        else:
            lost = memory.setdefault(direction, _GilbertElliott()).lost(rng, self)
        if lost:
            verdict.message = None


@register_fault
@dataclass(frozen=True, kw_only=True)
class Corrupt(FrameFault):
    """Frames with ``bits`` distinct payload bits flipped, at ``rate``."""

    kind: ClassVar[str] = "corrupt"
    keys: ClassVar[dict[str, tuple[str, KeyParser]]] = {
        **FrameFault.keys, "bits": ("bits", lambda spec, v: parse_int(v, spec, "bits", 1, 8)),
    }
    examples = (("corrupt=0.01,bits=1", "1 % of the frames with one flipped payload bit"),)
    rate: float
    bits: int = 1

    @classmethod
    def parse_value(cls, spec: str, value: str) -> dict[str, Any]:
        return {"rate": parse_number(value, spec, "corrupt rate", 0.0, 1.0)}

    def apply(self, verdict: FrameVerdict, direction: str, rng: np.random.Generator,
              memory: dict[str, Any]) -> None:
        if rng.random() < self.rate and verdict.message is not None:
            verdict.message = _flip_bits(verdict.message, rng, self.bits)
            verdict.corrupted = True

    def count(self, verdict: FrameVerdict, direction: str, counts: Counter[str]) -> None:
        if verdict.corrupted:
            counts[f"corrupt_{direction}"] += 1


@register_fault
@dataclass(frozen=True, kw_only=True)
class BusOff(FrameFault):
    """The bus delivers nothing."""

    kind: ClassVar[str] = "bus-off"
    takes_value: ClassVar[bool] = False
    window: ClassVar[Window] = Window.REQUIRED
    keys: ClassVar[dict[str, tuple[str, KeyParser]]] = {}
    examples = (("bus-off@1.0..1.02", "the bus delivers nothing for 20 ms"),)

    def apply(self, verdict: FrameVerdict, direction: str, rng: np.random.Generator,
              memory: dict[str, Any]) -> None:
        verdict.message = None


# --------------------------------------------------------------------------- tick kinds
@register_fault
@dataclass(frozen=True, kw_only=True)
class Babble(TickFault):
    """A node flooding the bus with high-priority frames (modelled on the wire in
    lock-step, a real process with the wall clock)."""

    kind: ClassVar[str] = "babble"
    keys: ClassVar[dict[str, tuple[str, KeyParser]]] = {
        "id": ("can_id", lambda spec, v: parse_int(v, spec, "id", 0, 0x7FF)),
        "len": ("length", lambda spec, v: parse_int(v, spec, "len", 0, 64)),
    }
    examples = (("babble=8000,id=0x001,len=64", "a node floods 8000 high-priority frames/s"),)
    rate_hz: float
    can_id: int = BABBLE_ID
    length: int = BABBLE_LEN

    @classmethod
    def parse_value(cls, spec: str, value: str) -> dict[str, Any]:
        return {"rate_hz": parse_number(value, spec, "babble rate", 1.0, 1e6)}

    def act(self, host: FaultSubject, event: str) -> None:
        host.babble(self, event == "start")


@register_fault
@dataclass(frozen=True, kw_only=True)
class Stall(TickFault):
    """The target frozen (SIGSTOP, then SIGCONT)."""

    kind: ClassVar[str] = "stall"
    takes_value: ClassVar[bool] = False
    window: ClassVar[Window] = Window.REQUIRED
    examples = (("stall@2.0..2.05", "the target frozen (SIGSTOP) for 50 ms"),)

    def act(self, host: FaultSubject, event: str) -> None:
        host.stall_target(event == "start")


@register_fault
@dataclass(frozen=True, kw_only=True)
class Crash(TickFault):
    """The target killed (SIGKILL) at START, restarted ``restart_s`` later if given."""

    kind: ClassVar[str] = "crash"
    takes_value: ClassVar[bool] = False
    window: ClassVar[Window] = Window.INSTANT
    keys: ClassVar[dict[str, tuple[str, KeyParser]]] = {
        "restart": ("restart_s", lambda spec, v: parse_time_s(v, spec, "restart")),
    }
    examples = (("crash@2.0,restart=0.1s", "the target killed at 2 s and restarted 0.1 s later"),)
    restart_s: float | None = None

    @property
    def params(self) -> dict[str, Any]:
        return {} if self.restart_s is None else {"restart": self.restart_s}

    def act(self, host: FaultSubject, event: str) -> None:
        if event == "start":
            host.crash_target()
        elif event == "restart":
            host.restart_target()

    def restart_due(self, t_s: float) -> bool:
        return self.restart_s is not None and t_s >= self.start_s + self.restart_s


@register_fault
@dataclass(frozen=True, kw_only=True)
class Sensor(TickFault):
    """A resolver fault; the VALUE picks the mode (one subclass each)."""

    kind: ClassVar[str] = "sensor"
    examples = (("sensor=noise:2", "resolver noise, 2 counts std"),
                ("sensor=stuck:3@1.0..1.5", "joint 3's resolver stuck for 0.5 s"),
                ("sensor=offset:2:50", "joint 2's resolver reads 50 counts high"))
    mode: ClassVar[str] = ""
    arity: ClassVar[int] = 0

    @classmethod
    def parse_value(cls, spec: str, value: str) -> dict[str, Any]:
        name, *args = value.split(":")
        mode = _SENSOR_MODES.get(name)
        if mode is None or len(args) != mode.arity:
            raise _fail(spec, "sensor is noise:STD, stuck:JOINT or offset:JOINT:COUNTS "
                              "(JOINT 1..8)")
        return {"mode_class": mode, **mode.parse_args(spec, args)}

    @classmethod
    def build(cls, spec: str, start_s: float, end_s: float, fields: dict[str, Any]) -> Fault:
        mode = fields.pop("mode_class")
        return mode(spec=spec, start_s=start_s, end_s=end_s, **fields)

    @classmethod
    def parse_args(cls, spec: str, args: list[str]) -> dict[str, Any]:
        """The mode's fields from the VALUE's arguments after ``mode:``."""
        raise NotImplementedError

    @property
    def params(self) -> dict[str, Any]:
        return {"mode": self.mode, **super().params}


def _joint(spec: str, text: str) -> int:
    return parse_int(text, spec, "joint", 1, 8) - 1


@dataclass(frozen=True, kw_only=True)
class SensorNoise(Sensor):
    """Gaussian resolver noise, ``std_counts`` std."""

    mode: ClassVar[str] = "noise"
    arity: ClassVar[int] = 1
    std_counts: float

    @classmethod
    def parse_args(cls, spec: str, args: list[str]) -> dict[str, Any]:
        return {"std_counts": parse_number(args[0], spec, "noise", 0.0, 1e6)}

    def act(self, host: FaultSubject, event: str) -> None:
        host.resolvers.noise_counts_std = self.std_counts if event == "start" else 0.0


@dataclass(frozen=True, kw_only=True)
class SensorStuck(Sensor):
    """One joint's resolver keeps its last reading (``joint`` 0-based)."""

    mode: ClassVar[str] = "stuck"
    arity: ClassVar[int] = 1
    joint: int

    @classmethod
    def parse_args(cls, spec: str, args: list[str]) -> dict[str, Any]:
        return {"joint": _joint(spec, args[0])}

    def act(self, host: FaultSubject, event: str) -> None:
        resolvers = host.resolvers
        (resolvers.stick if event == "start" else resolvers.unstick)(self.joint)


@dataclass(frozen=True, kw_only=True)
class SensorOffset(Sensor):
    """One joint's resolver reads ``counts`` high (``joint`` 0-based)."""

    mode: ClassVar[str] = "offset"
    arity: ClassVar[int] = 2
    joint: int
    counts: int

    @classmethod
    def parse_args(cls, spec: str, args: list[str]) -> dict[str, Any]:
        return {"joint": _joint(spec, args[0]),
                "counts": parse_int(args[1], spec, "counts", -(2**31), 2**31 - 1)}

    def act(self, host: FaultSubject, event: str) -> None:
        offsets = host.resolvers.offset_counts
        offsets[self.joint] += self.counts if event == "start" else -self.counts
        host.resolvers.offset_counts = offsets


_SENSOR_MODES: dict[str, type[Sensor]] = {
    mode.mode: mode for mode in (SensorNoise, SensorStuck, SensorOffset)
}


@register_fault
@dataclass(frozen=True, kw_only=True)
class Payload(TickFault):
    """A mass grasped at START (0 releases it)."""

    kind: ClassVar[str] = "payload"
    window: ClassVar[Window] = Window.INSTANT
    keys: ClassVar[dict[str, tuple[str, KeyParser]]] = {
        "arm": ("arm", _choice("arm", ARMS)),
    }
    examples = (("payload=4,arm=left@2.5", "the left hand grasps 4 kg at 2.5 s"),)
    mass_kg: float
    arm: str = "both"

    @classmethod
    def parse_value(cls, spec: str, value: str) -> dict[str, Any]:
        return {"mass_kg": parse_number(value, spec, "payload", 0.0, MAX_PAYLOAD_KG)}

    def act(self, host: FaultSubject, event: str) -> None:
        if event == "start":
            for arm in ARMS[self.arm]:
                host.plant.attach_payload(arm, self.mass_kg)


@register_fault
@dataclass(frozen=True, kw_only=True)
class Disturb(TickFault):
    """An external force at a hand (world frame) or torque on a joint (host.disturbance).

    The plant applies it in its own time over the exact window (``build_host`` hands every
    disturbance to the plant before the run), so nothing is left to do at the tick edges.
    """

    kind: ClassVar[str] = "disturb"
    window: ClassVar[Window] = Window.REQUIRED
    keys: ClassVar[dict[str, tuple[str, KeyParser]]] = {
        "arm": ("arm", _choice("arm", ("left", "right"))),
        "shape": ("shape", _choice("shape", SHAPES)),
    }
    examples = (("disturb=force:0:0:-100,arm=left,shape=impulse@2..2.2",
                 "a 20 N·s push down on the left hand (half-sine)"),
                ("disturb=torque:2:5@1..1.5", "5 N·m on joint 2 for 0.5 s"))
    value: str
    arm: str | None = None
    shape: str = "step"

    @classmethod
    def parse_value(cls, spec: str, value: str) -> dict[str, Any]:
        return {"value": value}

    @classmethod
    def build(cls, spec: str, start_s: float, end_s: float, fields: dict[str, Any]) -> Fault:
        fault = cls(spec=spec, start_s=start_s, end_s=end_s, **fields)
        try:
            fault.disturbance  # noqa: B018 - validates the value with the keys and window
        except DisturbanceSpecError as error:
            raise _fail(spec, str(error)) from None
        return fault

    @property
    def disturbance(self) -> Disturbance:
        """What the plant applies."""
        return parse_disturbance(self.value, self.arm, self.shape, self.start_s, self.end_s)

    def act(self, host: FaultSubject, event: str) -> None:
        """Nothing: the plant has it from the start (see the class doc)."""


# --------------------------------------------------------------------------- parsing
def parse_fault(spec: str) -> Fault:
    """Parse one SPEC (see the module docstring); FaultSpecError names the problem."""
    text = spec.strip()
    body, _, window = text.partition("@")
    head, *options = body.split(",")
    window, *late_options = window.split(",")  # keys may also follow the window
    options += late_options
    kind, has_value, value = head.partition("=")
    cls = FAULT_KINDS.get(kind.strip())
    if cls is None:
        raise _fail(spec, f"unknown kind {kind.strip()!r}")
    if cls.takes_value and not (has_value and value):
        raise _fail(spec, f"{cls.kind} needs a value ({cls.kind}=...)")
    if not cls.takes_value and has_value:
        raise _fail(spec, f"{cls.kind} takes no value")
    keys = _parse_keys(spec, cls, options)
    fields = {**cls.parse_value(spec, value.strip()), **keys}
    start_s, end_s = _parse_window(spec, cls, window.strip())
    return cls.build(text, start_s, end_s, fields)


def _parse_keys(spec: str, cls: type[Fault], options: list[str]) -> dict[str, Any]:
    keys: dict[str, Any] = {}
    for option in options:
        key, has_eq, value = option.partition("=")
        key = key.strip()
        if key not in cls.keys or not has_eq:
            allowed = ", ".join(cls.keys) or "none"
            raise _fail(spec, f"key {key!r} is not allowed for {cls.kind} (allowed: {allowed})")
        field_name, parse = cls.keys[key]
        keys[field_name] = parse(spec, value.strip())
    return keys


def _parse_window(spec: str, cls: type[Fault], window: str) -> tuple[float, float]:
    kind, rule = cls.kind, cls.window
    if not window:
        if rule is not Window.OPTIONAL:
            raise _fail(spec, f"{kind} needs a time: @START"
                        + ("..END" if rule is Window.REQUIRED else ""))
        return 0.0, math.inf
    start_text, dots, end_text = window.partition("..")
    start_s = parse_time_s(start_text, spec, "start")
    if rule is Window.INSTANT:
        if dots:
            raise _fail(spec, f"{kind} takes a single time @START, not a window")
        return start_s, math.inf
    if not dots:
        if rule is Window.REQUIRED:
            raise _fail(spec, f"{kind} needs a window @START..END")
        return start_s, math.inf
    end_s = parse_time_s(end_text, spec, "end")
    if end_s <= start_s:
        raise _fail(spec, f"window end {end_s:g} s must be after its start {start_s:g} s")
    return start_s, end_s


def parse_faults(specs: Iterable[str | Fault]) -> tuple[Fault, ...]:
    """Parse every spec (faults already parsed are kept as they are)."""
    return tuple(spec if isinstance(spec, Fault) else parse_fault(spec) for spec in specs)


# --------------------------------------------------------------------------- injection
@dataclass
class Action:
    """A process, plant or sensor event due at a tick."""

    kind: str
    event: str
    fault: TickFault


@dataclass
class FaultInjector:
    """Applies a list of faults: per frame (:class:`FrameFault`) and per tick (the rest).

    Counters (``counts``) say how many frames each kind delayed, dropped or
    corrupted; ``events`` lists every start and end with its tick.
    """

    faults: Sequence[Fault]
    seed: int = 0
    counts: Counter[str] = field(default_factory=Counter)
    events: list[dict[str, Any]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.faults = tuple(self.faults)
        indices = range(len(self.faults))
        self._rngs = [np.random.default_rng([self.seed, index]) for index in indices]
        self._memory: list[dict[str, Any]] = [{} for _ in indices]
        self._frame_faults = [(i, f) for i, f in enumerate(self.faults)
                              if isinstance(f, FrameFault)]
        self._state: dict[int, str] = {}

    def frame(self, direction: str, msg: can.Message, t_s: float) -> FrameVerdict:
        """The fate of a frame sent (down) or received (up) at simulated time ``t_s``."""
        verdict = FrameVerdict(msg)
        for index, fault in self._frame_faults:
            if not fault.active(t_s) or not fault.applies_to(direction, msg.arbitration_id):
                continue
            fault.apply(verdict, direction, self._rngs[index], self._memory[index])
            if verdict.message is None:
                self.counts[f"{fault.kind}_dropped"] += 1
                return verdict
            fault.count(verdict, direction, self.counts)
        return verdict

    def actions(self, tick: int, t_s: float) -> list[Action]:
        """Tick faults that start, end or restart at this tick (frame faults: events only)."""
        due: list[Action] = []
        for index, fault in enumerate(self.faults):
            if not isinstance(fault, TickFault):
                self._note_window(index, fault, tick, t_s)
                continue
            state = self._state.get(index, "pending")
            event = None
            if state == "pending" and t_s >= fault.start_s:
                self._state[index], event = "started", "start"
            elif state == "started" and t_s >= fault.end_s:
                self._state[index], event = "ended", "end"
            elif state == "started" and fault.restart_due(t_s):
                self._state[index], event = "ended", "restart"
            if event is not None:
                due.append(Action(fault.kind, event, fault))
                self._event(tick, t_s, fault, event)
        return due

    def _note_window(self, index: int, fault: Fault, tick: int, t_s: float) -> None:
        state = self._state.get(index, "pending")
        if state == "pending" and fault.active(t_s):
            self._state[index] = "started"
            self._event(tick, t_s, fault, "start")
        elif state == "started" and not fault.active(t_s):
            self._state[index] = "ended"
            self._event(tick, t_s, fault, "end")

    def _event(self, tick: int, t_s: float, fault: Fault, event: str) -> None:
        self.events.append({"tick": tick, "t_s": round(t_s, 9), "fault": fault.spec,
                            "kind": fault.kind, "event": event})

    def babblers(self, t_s: float) -> list[Babble]:
        """Babble faults active at ``t_s``."""
        return [f for f in self.faults if isinstance(f, Babble) and f.active(t_s)]


def _flip_bits(msg: can.Message, rng: np.random.Generator, bits: int) -> can.Message:
    """A copy of ``msg`` with ``bits`` distinct payload bits flipped."""
    data = bytearray(msg.data)
    if not data:
        return msg
    for position in rng.choice(len(data) * 8, size=min(bits, len(data) * 8), replace=False):
        data[int(position) // 8] ^= 1 << (int(position) % 8)
    return can.Message(arbitration_id=msg.arbitration_id, data=data, is_fd=msg.is_fd,
                       bitrate_switch=msg.bitrate_switch, is_extended_id=msg.is_extended_id,
                       timestamp=msg.timestamp)


def examples() -> list[tuple[str, str]]:
    """(spec, meaning) of every kind's examples, in registration order."""
    return [example for cls in FAULT_KINDS.values() for example in cls.examples]


def describe_faults() -> str:
    """The table printed by ``dualarm-hil faults``."""
    lines = ["Faults (repeat --fault SPEC; or faults = [...] in a scenario file)", "",
             *textwrap.wrap(f"grammar: {grammar()}", width=96, initial_indent="  ",
                            subsequent_indent="           "),
             "  times: 1.5, 1.5s, 300ms, 250us; window @START..END (default: the whole run)",
             ""]
    listed = examples()
    width = max(len(example) for example, _ in listed)
    lines += [f"  --fault {example:<{width}}  {meaning}" for example, meaning in listed]
    return "\n".join(lines)


#: The kinds registered in this module (a kind registered later is in FAULT_KINDS).
KINDS = tuple(FAULT_KINDS)
GRAMMAR = grammar()
EXAMPLES = tuple(examples())
