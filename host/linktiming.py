"""The bus timing of one period's exchange, from the timing model of ``protocol.timing``.

The host queues SENSOR, REFERENCE_A and REFERENCE_B at t_k (they are arbitrated by
ID), and SYNC only once they are on the wire (it would win arbitration otherwise and
interrupt the target before its data arrived). The target queues COMMAND and STATUS
together after its compute time; COMMAND wins. Frame times use worst-case stuffing,
so they do not depend on the data and the virtual clock stays deterministic.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from dualarm_hil.protocol import codec
from dualarm_hil.protocol.bus import BusSpec
from dualarm_hil.protocol.database import load_database
from dualarm_hil.protocol.errors import ConfigError
from dualarm_hil.protocol.timing import (
    INTERMISSION_BITS,
    BusConfig,
    Transmission,
    arbitrate,
    check_feasible,
)

if TYPE_CHECKING:
    from dualarm_hil.host.faults import Babble


def _length(name: str) -> int:
    return int(load_database().get_message_by_name(name).length)


@dataclass(frozen=True)
class LinkTiming:
    """Wire timing of a period's frames.

    | field            | unit | meaning                                             |
    |------------------|------|-----------------------------------------------------|
    | frame_ends_s     | s    | end of SENSOR, REF_A, REF_B, SYNC from t_k          |
    | command_wire_s   | s    | COMMAND's wire time once queued (it beats STATUS)   |
    | load             | 1    | bus time of the period's frames over the period     |
    | description      | —    | one line: frames, bus time, bit rates, load         |
    """

    frame_ends_s: list[float]
    command_wire_s: float
    status_wire_s: float
    load: float
    description: str
    config: BusConfig = field(repr=False, default_factory=BusConfig)

    def host_frame_ends_s(self, babblers: Sequence[Babble], t_k_s: float) -> list[float]:
        """Ends of SENSOR, REF_A, REF_B, SYNC from t_k, delayed by babbling nodes."""
        if not babblers:
            return self.frame_ends_s
        horizon = (t_k_s - 2 * self.config.period_s, t_k_s + 4 * self.config.period_s)
        noise = _babble(babblers, *horizon)
        data = _ours(arbitrate([*noise, (t_k_s, codec.SENSOR_ID, _length("SENSOR")),
                                (t_k_s, codec.REFERENCE_A_ID, _length("REFERENCE_A")),
                                (t_k_s, codec.REFERENCE_B_ID, _length("REFERENCE_B"))],
                               self.config))
        sync_queued_s = data[-1].end_s + INTERMISSION_BITS / self.config.nominal_bitrate
        sync = _ours(arbitrate([*noise, (sync_queued_s, codec.SYNC_ID, _length("SYNC"))],
                               self.config))[0]
        return [t.end_s - t_k_s for t in data] + [sync.end_s - t_k_s]

    def command_end_s(self, queued_s: float, babblers: Sequence[Babble]) -> float:
        """End of COMMAND on the bus when COMMAND and STATUS are queued at ``queued_s``."""
        if not babblers:
            return queued_s + self.command_wire_s
        noise = _babble(babblers, queued_s - 2 * self.config.period_s,
                        queued_s + 4 * self.config.period_s)
        reply = arbitrate([*noise, (queued_s, codec.COMMAND_ID, _length("COMMAND")),
                           (queued_s, codec.STATUS_ID, _length("STATUS"))], self.config)
        return next(t.end_s for t in reply if t.can_id == codec.COMMAND_ID)

    def babble_load(self, babblers: Sequence[Babble]) -> float:
        """Share of the bus the babbling nodes take (may exceed 1: the bus saturates)."""
        return sum(f.rate_hz * self.config.frame_time_s(f.length, f.can_id) for f in babblers)


_OUR_IDS = frozenset({codec.SENSOR_ID, codec.REFERENCE_A_ID, codec.REFERENCE_B_ID,
                      codec.SYNC_ID, codec.COMMAND_ID, codec.STATUS_ID})


def _ours(transmissions: list[Transmission]) -> list[Transmission]:
    return [t for t in transmissions if t.can_id in _OUR_IDS]


def _babble(babblers: Sequence[Babble], start_s: float, end_s: float) -> list[
        tuple[float, int, int]]:
    """Babble frames queued in [start, end): every 1/rate s from t = 0."""
    frames = []
    for fault in babblers:
        rate = fault.rate_hz
        first = max(math.ceil(start_s * rate), math.ceil(fault.start_s * rate))
        last = math.floor(min(end_s, fault.end_s) * rate)
        frames += [(n / rate, fault.can_id, fault.length) for n in range(first, last + 1)]
    return frames


def bus_config(spec: BusSpec, period_s: float) -> BusConfig:
    """The timing model's configuration of a bus spec."""
    return BusConfig(fd=spec.fd, nominal_bitrate=spec.nominal_bitrate,
                     data_bitrate=spec.data_bitrate, period_s=period_s)


#: CAN FD data-phase bit rates tried by :func:`data_bitrate_for` (bit/s).
DATA_BITRATES = (5_000_000, 8_000_000, 10_000_000, 12_000_000, 15_000_000)


def data_bitrate_for(period_s: float, nominal_bitrate: int = 1_000_000) -> int:
    """The lowest of :data:`DATA_BITRATES` whose schedule fits ``period_s`` (1 ms: the
    default 5 Mbit/s; 0.5 ms: 12 Mbit/s); ConfigError when none does."""
    for data_bitrate in DATA_BITRATES:
        spec = BusSpec(interface="uvcan", channel="schedule", nominal_bitrate=nominal_bitrate,
                       data_bitrate=data_bitrate)
        try:
            link_timing(spec, period_s)
        except ConfigError:
            continue
        return data_bitrate
    raise ConfigError(f"bus: no CAN FD data rate up to {DATA_BITRATES[-1] / 1e6:g} Mbit/s "
                      f"fits a {period_s * 1e3:g} ms period")


def link_timing(spec: BusSpec, period_s: float) -> LinkTiming:
    """Timing of the exchange on ``spec``'s bus; an infeasible schedule is refused."""
    try:
        config = bus_config(spec, period_s)
        load = check_feasible(config)
    except ConfigError as error:
        raise ConfigError(f"bus: {error}") from error
    data = arbitrate([(0.0, codec.SENSOR_ID, _length("SENSOR")),
                      (0.0, codec.REFERENCE_A_ID, _length("REFERENCE_A")),
                      (0.0, codec.REFERENCE_B_ID, _length("REFERENCE_B"))], config)
    sync_queued_s = data[-1].end_s + INTERMISSION_BITS / config.nominal_bitrate
    sync = arbitrate([(sync_queued_s, codec.SYNC_ID, _length("SYNC"))], config)[0]
    reply = arbitrate([(0.0, codec.COMMAND_ID, _length("COMMAND")),
                       (0.0, codec.STATUS_ID, _length("STATUS"))], config)
    command = next(t for t in reply if t.can_id == codec.COMMAND_ID)
    status = next(t for t in reply if t.can_id == codec.STATUS_ID)
    return LinkTiming(
        frame_ends_s=[t.end_s for t in data] + [sync.end_s],
        command_wire_s=command.end_s,
        status_wire_s=status.end_s - command.end_s,
        load=load.load,
        description=load.summary(),
        config=config,
    )
