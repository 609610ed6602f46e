"""Bus timing model: wire time of CAN / CAN FD frames, arbitration, per-period bus load.

Frame layout in bits (ISO 11898-1:2015; the same field counts as Linux
``include/linux/can/length.h``):

=================  ==========================================  =================
part               classic (SFF / EFF)                         CAN FD (SFF / EFF)
=================  ==========================================  =================
arbitration        SOF 1, ID 11, RTR 1, IDE 1, r0 1, DLC 4     SOF 1, ID 11, RRS 1, IDE 1,
                   = 19;  EFF: + SRR, 18-bit ID, r1 = 39       FDF 1, res 1, BRS 1 = 17; EFF 36
data phase         -                                           ESI 1, DLC 4, data 8n,
                                                               stuff count 4, CRC 17 (n <= 16)
                                                               or 21, fixed stuff bits 6 or 7
data / CRC         data 8n, CRC 15                             (in the data phase)
trailer            CRC delimiter 1, ACK 1, ACK delimiter 1,    the same, at the nominal rate
                   EOF 7, intermission (IFS) 3 = 13
=================  ==========================================  =================

Dynamic bit stuffing (a complement bit after 5 equal bits) covers SOF .. CRC in
classic frames and SOF .. last data bit in FD frames (FD's CRC field has fixed stuff
bits instead). Worst case over ``g`` stuffable bits: ``(g - 1) // 4`` stuff bits
(Davis et al., "Controller Area Network (CAN) schedulability analysis: refuted,
revisited and revised", Real-Time Systems 35, 2007; used by can-utils
``canframelen`` CFL_WORSTCASE: 55 + 10n bits for classic SFF, and by Linux
``can_bitstuffing_len``). Exact stuffing builds the actual bit stream from the ID
and the payload (and, for classic frames, its CRC-15).

With the bit rate switch (FD, BRS set) the arbitration phase and the trailer run at
the nominal bit rate, ESI .. CRC at the data bit rate. The switch points (sample
points of BRS and of the CRC delimiter) are rounded to whole bits: BRS counts as
nominal, the CRC delimiter as nominal.
"""

from __future__ import annotations

import heapq
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Literal, NamedTuple

import anycrc

from dualarm_hil.paper.parameters import JOINTS_PER_ARM, N_JOINTS, SAMPLING_PERIOD_S
from dualarm_hil.protocol.errors import ConfigError, InfeasibleScheduleError

Stuffing = Literal["worst", "none", "exact"]
STUFFING_MODES: tuple[Stuffing, ...] = ("worst", "none", "exact")

CLASSIC_MAX_PAYLOAD = 8
FD_PAYLOAD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
_FD_DLC = {length: code for code, length in enumerate(FD_PAYLOAD_LENGTHS)}

INTERMISSION_BITS = 3
#: CRC delimiter, ACK slot, ACK delimiter, EOF (7), intermission (3).
TRAILER_BITS = 1 + 1 + 1 + 7 + INTERMISSION_BITS
CLASSIC_HEADER_BITS = {False: 19, True: 39}  # SOF .. DLC
FD_ARBITRATION_BITS = {False: 17, True: 36}  # SOF .. BRS
FD_CONTROL_BITS = 1 + 4  # ESI, DLC
CLASSIC_CRC_BITS = 15
STUFF_COUNT_BITS = 4  # 3-bit Gray-coded count + parity

_CRC15 = anycrc.Model("CRC15-CAN").calc
_RUN_OF_FOUR_OR_MORE = re.compile(r"0{4,}|1{4,}")


def fd_crc_field_bits(payload_len: int) -> int:
    """Stuff count + CRC + fixed stuff bits of an FD frame (27 up to 16 bytes, else 32)."""
    crc_bits = 17 if payload_len <= 16 else 21
    fixed_stuff_bits = 1 + (STUFF_COUNT_BITS + crc_bits) // 4
    return STUFF_COUNT_BITS + crc_bits + fixed_stuff_bits


def worst_case_stuff_bits(stuffable_bits: int) -> int:
    """Largest number of stuff bits in ``stuffable_bits`` bits: (g - 1) // 4 (Davis 2007)."""
    return max(stuffable_bits - 1, 0) // 4


class FrameBits(NamedTuple):
    """Bits of one frame on the wire, intermission included, split by bit rate."""

    nominal_bits: int  #: at the nominal (arbitration) bit rate
    data_bits: int  #: at the data bit rate (CAN FD with BRS); 0 otherwise

    @property
    def total_bits(self) -> int:
        return self.nominal_bits + self.data_bits

    def time_s(self, nominal_bitrate: float, data_bitrate: float) -> float:
        """Wire time in seconds."""
        return self.nominal_bits / nominal_bitrate + self.data_bits / data_bitrate


# --------------------------------------------------------------------------- exact stuffing
def count_stuff_bits(bits: str, split: int = 0, stuff_after_last: bool = True) -> tuple[int, int]:
    """Stuff bits a transmitter inserts into the bit string ``bits`` ('0'/'1').

    Returns ``(early, total)``: ``early`` counts the stuff bits that follow one of the
    first ``split`` bits. ``stuff_after_last`` False drops a stuff bit due after the
    last bit (CAN FD: the first fixed stuff bit of the CRC field takes its place).

    Works on runs of 4 or more equal bits: a run of ``L`` bits that starts right
    after a stuff bit of its own value (``carry``) gets ``(carry + L) // 5`` stuff
    bits, and passes a carry on when that sum is a multiple of 5.
    """
    early = total = 0
    carry_end = -1
    last_index = len(bits) - 1
    for match in _RUN_OF_FOUR_OR_MORE.finditer(bits):
        start, end = match.span()
        carry = 1 if start == carry_end else 0
        run = carry + end - start
        for k in range(1, run // 5 + 1):
            after = start - carry + 5 * k - 1  # index of the bit the stuff bit follows
            if after == last_index and not stuff_after_last:
                continue
            total += 1
            early += after < split
        carry_end = end if run % 5 == 0 else -1
    return early, total


def _bits_of(value: int, width: int) -> str:
    return format(value, f"0{width}b") if width else ""


def _id_bits(can_id: int, extended: bool, fd: bool) -> str:
    """SOF .. the bit before DLC (classic) or SOF .. BRS without BRS (FD)."""
    if extended:
        base, ext = can_id >> 18, can_id & 0x3FFFF
        head = "0" + _bits_of(base, 11) + "11" + _bits_of(ext, 18)  # SOF, base ID, SRR, IDE, ext
        return head + ("0" "1" "0" if fd else "0" "0" "0")  # RRS FDF res | RTR r1 r0
    head = "0" + _bits_of(can_id, 11)
    return head + ("0" "0" "1" "0" if fd else "0" "0" "0")  # RRS IDE FDF res | RTR IDE r0


def _exact_classic(can_id: int, payload: bytes, extended: bool) -> FrameBits:
    data = _bits_of(int.from_bytes(payload, "big"), 8 * len(payload))
    before_crc = _id_bits(can_id, extended, fd=False) + _bits_of(len(payload), 4) + data
    # CRC-15/CAN has init 0, so leading zero bits pad the stream to whole bytes harmlessly.
    crc = _CRC15(int(before_crc, 2).to_bytes((len(before_crc) + 7) // 8, "big"))
    stream = before_crc + _bits_of(crc, CLASSIC_CRC_BITS)
    _, stuff = count_stuff_bits(stream)
    return FrameBits(len(stream) + stuff + TRAILER_BITS, 0)


def _exact_fd(can_id: int, payload: bytes, extended: bool, brs: bool) -> FrameBits:
    arbitration = _id_bits(can_id, extended, fd=True) + ("1" if brs else "0")
    data_phase = "0" + _bits_of(_FD_DLC[len(payload)], 4)
    data_phase += _bits_of(int.from_bytes(payload, "big"), 8 * len(payload))
    early, total = count_stuff_bits(
        arbitration + data_phase, split=len(arbitration), stuff_after_last=False
    )
    nominal = len(arbitration) + early + TRAILER_BITS
    data = len(data_phase) + total - early + fd_crc_field_bits(len(payload))
    return FrameBits(nominal, data) if brs else FrameBits(nominal + data, 0)


# --------------------------------------------------------------------------- one frame
def _check_payload_len(payload_len: int, fd: bool) -> None:
    if fd and payload_len not in _FD_DLC:
        raise ConfigError(
            f"payload of {payload_len} bytes: allowed CAN FD lengths {FD_PAYLOAD_LENGTHS}"
        )
    if not fd and not 0 <= payload_len <= CLASSIC_MAX_PAYLOAD:
        raise ConfigError(f"payload of {payload_len} bytes: allowed 0..8 for classic CAN")


def frame_bits(
    payload: int | bytes,
    *,
    fd: bool,
    extended: bool = False,
    brs: bool = True,
    stuffing: Stuffing = "worst",
    can_id: int = 0,
) -> FrameBits:
    """Bits on the wire of one data frame, intermission included.

    ``payload`` is a length (bytes) or the payload itself. ``stuffing``: ``"none"``
    (no dynamic stuff bits), ``"worst"`` (the upper bound), ``"exact"`` (the actual
    stream of ``can_id`` and the payload bytes; for a bare length, the worst case).
    """
    payload_len = payload if isinstance(payload, int) else len(payload)
    _check_payload_len(payload_len, fd)
    if stuffing not in STUFFING_MODES:
        raise ConfigError(f"stuffing = {stuffing!r}: allowed {', '.join(STUFFING_MODES)}")
    if stuffing == "exact" and not isinstance(payload, int):
        _check_id(can_id, extended)
        if fd:
            return _exact_fd(can_id, bytes(payload), extended, brs)
        return _exact_classic(can_id, bytes(payload), extended)
    worst = stuffing != "none"
    if not fd:
        stuffable = CLASSIC_HEADER_BITS[extended] + 8 * payload_len + CLASSIC_CRC_BITS
        stuff = worst_case_stuff_bits(stuffable) if worst else 0
        return FrameBits(stuffable + stuff + TRAILER_BITS, 0)
    arbitration = FD_ARBITRATION_BITS[extended]
    data_phase = FD_CONTROL_BITS + 8 * payload_len
    total_stuff = worst_case_stuff_bits(arbitration + data_phase) if worst else 0
    early = min(worst_case_stuff_bits(arbitration), total_stuff)  # at the nominal rate
    nominal = arbitration + early + TRAILER_BITS
    data = data_phase + total_stuff - early + fd_crc_field_bits(payload_len)
    return FrameBits(nominal, data) if brs else FrameBits(nominal + data, 0)


def _check_id(can_id: int, extended: bool) -> None:
    limit = 0x1FFFFFFF if extended else 0x7FF
    if not 0 <= can_id <= limit:
        kind = "29-bit" if extended else "11-bit"
        raise ConfigError(f"can_id 0x{can_id:X}: allowed {kind} IDs 0..0x{limit:X}")


# --------------------------------------------------------------------------- configuration
def _rate_text(bitrate: float) -> str:
    if bitrate >= 1e6:
        return f"{bitrate / 1e6:g} Mbit/s"
    return f"{bitrate / 1e3:g} kbit/s"


def _ms_text(seconds: float) -> str:
    milliseconds = seconds * 1e3
    return f"{milliseconds:.1f}" if round(milliseconds, 1) == milliseconds else f"{milliseconds:g}"


@dataclass(frozen=True)
class BusConfig:
    """Physical layer and schedule of one bus.

    | field            | unit   | meaning                                         |
    |------------------|--------|-------------------------------------------------|
    | fd               | -      | CAN FD (True) or classic CAN                    |
    | nominal_bitrate  | bit/s  | arbitration bit rate (the only one for classic) |
    | data_bitrate     | bit/s  | FD data-phase bit rate (with BRS)               |
    | period_s         | s      | control period                                  |
    | joints           | -      | joints whose data the schedule carries          |
    | extended_ids     | -      | 29-bit IDs instead of 11-bit                    |
    | brs              | -      | FD bit rate switch                              |
    | stuffing         | -      | "worst", "none" or "exact" (see frame_bits)     |
    """

    fd: bool = True
    nominal_bitrate: float = 1e6
    data_bitrate: float = 5e6
    period_s: float = SAMPLING_PERIOD_S
    joints: int = N_JOINTS
    extended_ids: bool = False
    brs: bool = True
    stuffing: Stuffing = "worst"

    def __post_init__(self) -> None:
        if not 10e3 <= self.nominal_bitrate <= 1e6:
            raise ConfigError(
                f"nominal_bitrate = {self.nominal_bitrate:g} bit/s: allowed 10 kbit/s..1 Mbit/s"
            )
        if self.fd and not self.nominal_bitrate <= self.data_bitrate <= 16e6:
            raise ConfigError(
                f"data_bitrate = {self.data_bitrate:g} bit/s: allowed nominal_bitrate "
                f"({_rate_text(self.nominal_bitrate)})..16 Mbit/s"
            )
        if not 0 < self.period_s <= 1.0:
            raise ConfigError(f"period_s = {self.period_s!r}: allowed (0, 1] s")
        if not 1 <= self.joints <= 64:
            raise ConfigError(f"joints = {self.joints!r}: allowed 1..64")
        if self.stuffing not in STUFFING_MODES:
            raise ConfigError(
                f"stuffing = {self.stuffing!r}: allowed {', '.join(STUFFING_MODES)}"
            )

    @property
    def uses_brs(self) -> bool:
        return self.fd and self.brs

    @property
    def effective_data_bitrate(self) -> float:
        return self.data_bitrate if self.uses_brs else self.nominal_bitrate

    def describe(self) -> str:
        """E.g. ``1 Mbit/s classic`` or ``1/5 Mbit/s CAN FD``."""
        if not self.fd:
            return f"{_rate_text(self.nominal_bitrate)} classic"
        if not self.brs:
            return f"{_rate_text(self.nominal_bitrate)} CAN FD without BRS"
        if self.nominal_bitrate >= 1e6 or self.data_bitrate < 1e6:
            nominal = _rate_text(self.nominal_bitrate).split()[0]
        else:
            nominal = f"{self.nominal_bitrate / 1e6:g}"
        return f"{nominal}/{_rate_text(self.data_bitrate)} CAN FD"

    def frame_bits(self, payload: int | bytes, can_id: int = 0) -> FrameBits:
        """:func:`frame_bits` under this configuration."""
        return frame_bits(
            payload, fd=self.fd, extended=self.extended_ids, brs=self.brs,
            stuffing=self.stuffing, can_id=can_id,
        )

    def frame_time_s(self, payload: int | bytes, can_id: int = 0) -> float:
        """Wire time of one frame (intermission included), s."""
        return self.frame_bits(payload, can_id).time_s(
            self.nominal_bitrate, self.effective_data_bitrate
        )


DEFAULT_FD = BusConfig()
CLASSIC_1M = BusConfig(fd=False)


# --------------------------------------------------------------------------- arbitration
class Transmission(NamedTuple):
    """One frame on the bus: from its SOF (``start_s``) to the end of its EOF (``end_s``)."""

    can_id: int
    start_s: float
    end_s: float


def arbitrate(
    queued: Iterable[tuple[float, int, int | bytes]], config: BusConfig = DEFAULT_FD
) -> list[Transmission]:
    """Transmissions of frames queued at given times on one bus, in bus order.

    ``queued`` holds ``(queue_time_s, can_id, payload_len or payload bytes)``.
    Non-preemptive: whenever the bus is idle, the lowest ID among the frames queued
    by then wins arbitration (equal IDs: first queued first); a frame queued during
    a transmission waits for it and the intermission. ``end_s`` excludes the
    intermission, which the next SOF waits for.
    """
    pending = sorted(
        ((t, index, can_id, payload) for index, (t, can_id, payload) in enumerate(queued)),
        key=lambda item: (item[0], item[1]),
    )
    intermission_s = INTERMISSION_BITS / config.nominal_bitrate
    ready: list[tuple[int, float, int, int | bytes]] = []  # (ID, queued, order, payload)
    done: list[Transmission] = []
    bus_free_s = -math.inf
    next_item = 0
    while next_item < len(pending) or ready:
        if not ready:
            bus_free_s = max(bus_free_s, pending[next_item][0])
        while next_item < len(pending) and pending[next_item][0] <= bus_free_s:
            queue_s, index, can_id, payload = pending[next_item]
            heapq.heappush(ready, (can_id, queue_s, index, payload))
            next_item += 1
        can_id, _, _, payload = heapq.heappop(ready)
        duration_s = config.frame_time_s(payload, can_id)
        done.append(Transmission(can_id, bus_free_s, bus_free_s + duration_s - intermission_s))
        bus_free_s += duration_s
    return done


# --------------------------------------------------------------------------- schedule
class ScheduledFrame(NamedTuple):
    """One frame of the per-period schedule."""

    name: str
    can_id: int
    payload_bytes: int
    bits: FrameBits
    time_s: float


#: Bytes every per-period FD frame spends on E2E: CRC (1) and tick (4).
FD_HEADER_BYTES = 1 + 4
#: Bytes every classic frame spends on E2E: CRC (1) and the tick's low byte (1).
CLASSIC_HEADER_BYTES = 1 + 1
#: Bytes of per-joint data: SENSOR count (int32), REFERENCE q, q̇, q̈ (3 float32),
#: COMMAND command (float32).
SENSOR_BYTES_PER_JOINT = 4
REFERENCE_BYTES_PER_JOINT = 12
COMMAND_BYTES_PER_JOINT = 4
#: STATUS body: DSP cycles (4), state (1), 11 reject counters (2 each).
STATUS_BODY_BYTES = 4 + 1 + 11 * 2
#: SecOC trailer of every FD frame: the MAC truncated to 8 bytes (the tick is the
#: freshness value of per-period frames). Always on the wire (zero when authentication is
#: off), so the schedule and its load do not depend on ``--auth``. Classic frames have no
#: room for it.
FD_MAC_BYTES = 8
#: COMMAND body besides the commands: drive mode (1).
COMMAND_MODE_BYTES = 1
_BASE_IDS = {"SYNC": 0x010, "COMMAND": 0x020, "STATUS": 0x021, "SENSOR": 0x030,
             "REFERENCE": 0x040}


def _fd_length(payload_len: int) -> int:
    return next(length for length in FD_PAYLOAD_LENGTHS if length >= payload_len)


def _fd_kind(
    name: str, fixed: int, per_joint: int, joints: int, group: int
) -> list[tuple[str, int]]:
    """Frames of one kind: header + ``fixed`` bytes + at most ``group`` joints' data each."""
    fixed += FD_MAC_BYTES
    if per_joint == 0:
        return [(name, _fd_length(FD_HEADER_BYTES + fixed))]
    capacity = (max(FD_PAYLOAD_LENGTHS) - FD_HEADER_BYTES - fixed) // per_joint
    per_frame = min(group, capacity)
    counts = [min(per_frame, joints - first) for first in range(0, joints, per_frame)]
    if len(counts) == 1:
        return [(name, _fd_length(FD_HEADER_BYTES + fixed + per_joint * counts[0]))]
    return [
        (f"{name}_{chr(ord('A') + k)}", _fd_length(FD_HEADER_BYTES + fixed + per_joint * count))
        for k, count in enumerate(counts)
    ]


def schedule_frames(config: BusConfig) -> list[tuple[str, int, int]]:
    """``(name, can_id, payload_bytes)`` of every frame of one period, in bus (ID) order.

    CAN FD: the DBC layout (for 8 joints SYNC 16, COMMAND 48, STATUS 48, SENSOR 48,
    REFERENCE_A/B 64 bytes), each frame with CRC + 32-bit tick + the 8-byte SecOC MAC,
    REFERENCE split by arm. Classic CAN: 8-byte frames with CRC + the tick's low byte, 6
    data bytes each (SYNC keeps the full tick in 5 bytes). Heartbeats (every 100 ms) and ARM (on
    demand) are not per-period traffic and are left out.
    """
    joints = config.joints
    if config.fd:
        kinds = [
            ("SYNC", _fd_kind("SYNC", 0, 0, joints, joints)),  # tick only
            ("COMMAND", _fd_kind("COMMAND", COMMAND_MODE_BYTES, COMMAND_BYTES_PER_JOINT,
                                  joints, joints)),
            ("STATUS", _fd_kind("STATUS", STATUS_BODY_BYTES, 0, joints, joints)),
            ("SENSOR", _fd_kind("SENSOR", 0, SENSOR_BYTES_PER_JOINT, joints, joints)),
            ("REFERENCE", _fd_kind("REFERENCE", 0, REFERENCE_BYTES_PER_JOINT, joints,
                                    JOINTS_PER_ARM)),
        ]
    else:
        kinds = [
            ("SYNC", [("SYNC", 1 + 4)]),
            ("COMMAND", _classic_kind("COMMAND", COMMAND_MODE_BYTES + COMMAND_BYTES_PER_JOINT
                                      * joints)),
            ("STATUS", _classic_kind("STATUS", STATUS_BODY_BYTES)),
            ("SENSOR", _classic_kind("SENSOR", SENSOR_BYTES_PER_JOINT * joints)),
            ("REFERENCE", _classic_kind("REFERENCE", REFERENCE_BYTES_PER_JOINT * joints)),
        ]
    frames: list[tuple[str, int, int]] = []
    next_free_id = 0
    for kind, members in kinds:
        can_id = max(_BASE_IDS[kind], next_free_id)
        for name, payload_bytes in members:
            frames.append((name, can_id, payload_bytes))
            can_id += 1
        next_free_id = can_id
    return frames


def _classic_kind(name: str, body_bytes: int) -> list[tuple[str, int]]:
    per_frame = CLASSIC_MAX_PAYLOAD - CLASSIC_HEADER_BYTES
    chunks = [min(per_frame, body_bytes - first) for first in range(0, body_bytes, per_frame)]
    return [(f"{name}_{k}", CLASSIC_HEADER_BYTES + chunk) for k, chunk in enumerate(chunks)]


@dataclass(frozen=True)
class ScheduleLoad:
    """Bus time of one period's frames under a configuration."""

    config: BusConfig
    frames: tuple[ScheduledFrame, ...]

    @property
    def bus_time_s(self) -> float:
        return sum(frame.time_s for frame in self.frames)

    @property
    def load(self) -> float:
        """Bus time per period over the period (1.0 = saturated)."""
        return self.bus_time_s / self.config.period_s

    @property
    def stuffing(self) -> str:
        return "no stuffing" if self.config.stuffing == "none" else "worst-case stuffing"

    def summary(self) -> str:
        """One line: bus time, period, bitrates, load."""
        return (
            f"{len(self.frames)} frames need {self.bus_time_s * 1e3:.3f} ms of bus time per "
            f"{_ms_text(self.config.period_s)} ms period at {self.config.describe()} "
            f"({self.load:.0%} load, {self.stuffing})"
        )

    def table(self) -> str:
        """The frames, one per line: ID, name, bytes, bits, µs."""
        lines = [f"{'ID':>5}  {'frame':<12} {'bytes':>5} {'bits':>5} {'µs':>7}"]
        for frame in self.frames:
            lines.append(
                f"0x{frame.can_id:03X}  {frame.name:<12} {frame.payload_bytes:>5} "
                f"{frame.bits.total_bits:>5} {frame.time_s * 1e6:>7.1f}"
            )
        lines.append(self.summary())
        return "\n".join(lines)


def schedule_load(config: BusConfig = DEFAULT_FD) -> ScheduleLoad:
    """Per-period frames and bus time of ``config``'s schedule.

    Payload bytes are not known ahead, so ``"exact"`` stuffing is bounded by the worst
    case here; ``"none"`` gives the lower bound.
    """
    bound: Stuffing = "none" if config.stuffing == "none" else "worst"
    frames = []
    for name, can_id, payload_bytes in schedule_frames(config):
        bits = frame_bits(
            payload_bytes, fd=config.fd, extended=config.extended_ids, brs=config.brs,
            stuffing=bound,
        )
        time_s = bits.time_s(config.nominal_bitrate, config.effective_data_bitrate)
        frames.append(ScheduledFrame(name, can_id, payload_bytes, bits, time_s))
    return ScheduleLoad(config, tuple(frames))


def check_feasible(config: BusConfig = DEFAULT_FD, max_load: float = 1.0) -> ScheduleLoad:
    """The schedule load, or :class:`InfeasibleScheduleError` if it exceeds ``max_load``.

    The message has the numbers, e.g. "needs 4.3 ms of bus time per 1.0 ms period at
    1 Mbit/s classic (33 frames, 432% load, worst-case stuffing)".
    """
    result = schedule_load(config)
    if result.load > max_load:
        raise InfeasibleScheduleError(
            f"needs {result.bus_time_s * 1e3:.2f} ms of bus time per "
            f"{_ms_text(config.period_s)} ms period at {config.describe()} "
            f"({len(result.frames)} frames, {result.load:.0%} load, {result.stuffing}"
            f"{'' if max_load == 1.0 else f'; allowed {max_load:.0%}'})"
        )
    return result


def frame_times_s(
    frames: Sequence[tuple[int, bytes]], config: BusConfig = DEFAULT_FD
) -> list[float]:
    """Wire time of each ``(can_id, payload)``, e.g. the codec's encoded frames."""
    return [config.frame_time_s(payload, can_id) for can_id, payload in frames]
