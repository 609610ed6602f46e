"""The host's checks of what it receives beyond CRC and ranges: authentication, sequence
windows, conflicts, and frames that do not fit the armed configuration.

CAN has no sender identity; what the host can know (AUTOSAR E2E / SecOC as anchors):

* its own IDs (SYNC, SENSOR, REFERENCE_A/B, ARM, HEARTBEAT_HOST) are sent by nobody
  else: receiving one is a second sender on the bus — a ``conflict`` (with ``--auth``
  it is an ``auth`` reject: the target verifies, a forged or replayed frame is harmless);
* the target answers SYNC(k) only after SYNC(k) went out: a COMMAND or STATUS of a tick
  whose SYNC is not on the bus yet is a ``conflict``;
* two different frames with the same ID and tick are a ``conflict``; a copy is
  ``repeated``;
* counters move within their E2E window (:mod:`protocol.e2e`): a far-future tick is a
  ``sequence`` reject and cannot lock the genuine target out;
* COMMAND.Mode other than the armed drive mode is ``refused``;
* the target reports its own conflicts in STATUS: they count as conflicts here too.

A conflict is recorded (tick, frame, side, reason) and, with ``on_conflict = "safe"``
(the default), sends the bench to its safe state with cause
:data:`CONFLICT_CAUSE`; ``"count"`` only counts.
"""

from __future__ import annotations

from typing import Any

import can

from dualarm_hil.host.config import ON_CONFLICT
from dualarm_hil.protocol import codec
from dualarm_hil.protocol.codec import CommandFrame, DriveMode, NodeId, StatusFrame
from dualarm_hil.protocol.e2e import SequenceGuards
from dualarm_hil.protocol.errors import (
    AuthError,
    ConflictError,
    ProtocolError,
    RefusedError,
    RejectCounters,
    RepeatedError,
)
from dualarm_hil.protocol.secoc import SecOc

CONFLICT_CAUSE = "conflicting frames on the bus"
#: Conflicts kept in the summary (all are counted).
MAX_RECORDED = 50

HOST_IDS = frozenset({codec.SYNC_ID, codec.SENSOR_ID, codec.REFERENCE_A_ID,
                      codec.REFERENCE_B_ID, codec.ARM_ID, codec.HEARTBEAT_IDS[NodeId.HOST]})
REPLY_IDS = frozenset({codec.COMMAND_ID, codec.STATUS_ID})
TARGET_IDS = REPLY_IDS | {codec.HEARTBEAT_IDS[NodeId.TARGET]}
_NAMES = {m.frame_id: m.name for m in codec._DB.messages}
#: Ticks of replies remembered for duplicate detection.
_SEEN_TICKS = 8


def frame_tick(msg: can.Message) -> int:
    """The tick (E2E counter) of a SYNC, COMMAND or STATUS frame, read without decoding
    (bytes 1-4 after the CRC byte, little endian, as the DBC lays them out)."""
    return int.from_bytes(msg.data[1:5], "little")


class HostIntegrity:
    """Protects what the host sends; checks, counts and records what it receives."""

    def __init__(self, rejects: RejectCounters, drive_mode: DriveMode,
                 on_conflict: str = "safe", secoc: SecOc | None = None) -> None:
        if on_conflict not in ON_CONFLICT:
            raise ValueError(f"on_conflict = {on_conflict!r}: allowed {', '.join(ON_CONFLICT)}")
        self.rejects = rejects
        self.drive_mode = drive_mode
        self.on_conflict = on_conflict
        self.secoc = secoc
        self.guards = SequenceGuards(codec.COUNTER_WIDTH_BITS)
        self.conflicts: list[dict[str, Any]] = []
        self.conflict_count = 0
        self.last_sync_sent = -1
        self._seen: dict[tuple[int, int], bytes] = {}
        self._target_conflicts = 0
        self._pending_cause: str | None = None
        self.tick = 0

    # ------------------------------------------------------------------ sending
    def protect(self, encoded: codec.Encoded) -> codec.Encoded:
        """The frame as it goes on the bus (with its MAC when authentication is on)."""
        return encoded if self.secoc is None else self.secoc.protect(encoded)

    def sent(self, msg: can.Message) -> None:
        """A frame the host put on the bus (SYNC: its replies may come from now on)."""
        if msg.arbitration_id == codec.SYNC_ID and len(msg.data) >= 5:
            self.last_sync_sent = max(self.last_sync_sent,
                                      frame_tick(msg))

    # ------------------------------------------------------------------ receiving
    def admit_reply(self, msg: can.Message) -> bool:
        """Lock-step pairing: may this raw COMMAND/STATUS stand for its tick's reply?

        False (counted) for a frame that fails authentication or arrives before its SYNC.
        """
        try:
            if self.secoc is not None and not self.secoc.authentic(msg.arbitration_id,
                                                                   msg.data):
                raise AuthError(f"0x{msg.arbitration_id:03X}: MAC does not verify")
            self._check_not_early(msg.arbitration_id, frame_tick(msg))
        except ProtocolError as error:
            self._reject(error, msg)
            return False
        return True

    def second_reply(self, first: can.Message, second: can.Message) -> None:
        """Lock-step pairing: a second frame of an ID for the same tick (the first is kept)."""
        tick = frame_tick(second)
        name = _NAMES[second.arbitration_id]
        if bytes(first.data) == bytes(second.data):
            self._reject(RepeatedError(f"{name}({tick}) again"), second)
        else:
            self._reject(ConflictError(f"two different {name}({tick}) frames"), second)

    def decode(self, msg: can.Message, decoded: codec.Frame | None = None
               ) -> codec.Frame | None:
        """The checked frame, or None (the reason counted; a conflict recorded);
        ``decoded``: ``msg`` already decoded by the codec (the checks still run)."""
        try:
            frame = decoded if decoded is not None else codec.decode_message(msg)
            if self.secoc is not None:
                self.secoc.verify(msg.arbitration_id, msg.data)
            self._check(msg, frame)
        except ProtocolError as error:
            self._reject(error, msg)
            return None
        return frame

    def _check(self, msg: can.Message, frame: codec.Frame) -> None:
        can_id = msg.arbitration_id
        if can_id in HOST_IDS:
            raise ConflictError(f"{_NAMES[can_id]} sent by another node")
        if can_id in REPLY_IDS:
            self._check_not_early(can_id, frame[0])
            self._check_duplicate(can_id, frame[0], bytes(msg.data))
        self.guards.accept(can_id, frame[0])
        if isinstance(frame, CommandFrame) and frame.mode != self.drive_mode:
            raise RefusedError(
                f"COMMAND.Mode {frame.mode.name}; the target was armed for {self.drive_mode.name}"
            )
        if isinstance(frame, StatusFrame):
            self._note_target_conflicts(frame)
        if can_id in REPLY_IDS:
            self._remember(can_id, frame[0], bytes(msg.data))

    def _check_not_early(self, can_id: int, tick: int) -> None:
        if tick > self.last_sync_sent and (tick - self.last_sync_sent) < 1 << 31:
            raise ConflictError(
                f"{_NAMES[can_id]}({tick}) before SYNC({tick}) was sent "
                f"(last SYNC {self.last_sync_sent})"
            )

    def _check_duplicate(self, can_id: int, tick: int, data: bytes) -> None:
        first = self._seen.get((can_id, tick))
        if first is None:
            return
        if first == data:
            raise RepeatedError(f"{_NAMES[can_id]}({tick}) again")
        raise ConflictError(f"two different {_NAMES[can_id]}({tick}) frames")

    def _remember(self, can_id: int, tick: int, data: bytes) -> None:
        self._seen[(can_id, tick)] = data
        if len(self._seen) > 2 * _SEEN_TICKS:
            oldest = tick - _SEEN_TICKS
            self._seen = {key: value for key, value in self._seen.items() if key[1] > oldest}

    def _note_target_conflicts(self, status: StatusFrame) -> None:
        reported = status.rejects.conflict
        if reported > self._target_conflicts:
            self._record("target", codec.STATUS_ID,
                         f"the target counted {reported - self._target_conflicts} conflicting "
                         f"frame(s) (total {reported})")
        self._target_conflicts = max(self._target_conflicts, reported)

    def _reject(self, error: ProtocolError, msg: can.Message) -> None:
        if isinstance(error, AuthError | ConflictError) and msg.arbitration_id in HOST_IDS:
            # with --auth a frame of our own IDs is somebody's forgery or replay: the
            # target's verification makes it harmless, so it is counted, not a conflict
            error = AuthError(str(error)) if self.secoc is not None else error
        self.rejects.count(error)
        if isinstance(error, ConflictError):
            self._record("host", msg.arbitration_id, str(error))

    def _record(self, side: str, can_id: int, reason: str) -> None:
        self.conflict_count += 1
        if len(self.conflicts) < MAX_RECORDED:
            self.conflicts.append({"tick": self.tick, "side": side,
                                   "frame": _NAMES.get(can_id, f"0x{can_id:03X}"),
                                   "reason": reason})
        if self.on_conflict == "safe" and self._pending_cause is None:
            self._pending_cause = CONFLICT_CAUSE

    # ------------------------------------------------------------------ the host loop
    def take_safe_cause(self) -> str | None:
        """The cause to enter the safe state with, once per conflict burst (or None)."""
        cause, self._pending_cause = self._pending_cause, None
        return cause

    def reset(self) -> None:
        """Re-ARM or recovery: the target's counters may restart (E2E guards forget)."""
        self.guards.reset()
        self._seen.clear()

    def target_restarted(self) -> None:
        """A new target process: counters and its freshness values start again."""
        self.reset()
        self._target_conflicts = 0
        if self.secoc is not None:
            self.secoc.forget(TARGET_IDS)

    def summary(self) -> dict[str, Any]:
        """The ``integrity`` section of summary.json."""
        return {"on_conflict": self.on_conflict, "auth": self.secoc is not None,
                "conflicts": self.conflict_count, "conflict_events": self.conflicts,
                "sequence": self.rejects.sequence, "auth_rejects": self.rejects.auth,
                "refused": self.rejects.refused}
