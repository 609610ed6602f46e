"""SecOC-style authentication of frames: a truncated AES-128-CMAC and a freshness value.

CAN has no sender identity: the E2E CRC and counters catch corruption and loss, not a
deliberate sender. With authentication on (``--auth`` / ``auth = true``) every frame
carries, in its DBC ``Mac`` signal (the last 8 bytes of every message):

    MAC = AES-128-CMAC(key, data ID (2 bytes, little endian) || payload[1 : Mac])[:8]

``payload[1 : Mac]`` holds the frame's freshness value: the 32-bit ``Tick`` of the
per-period frames, the 32-bit ``Freshness`` signal of ARM and the heartbeats (the sender
counts it up, never reset while the key lives). The E2E CRC in byte 0 is computed last,
over the MAC too. The receiver checks the MAC (:class:`~protocol.errors.AuthError`,
counted ``auth``) and that the freshness value is newer than the last one it authenticated
for that ID, across re-ARMs: a recorded frame of this run or of an older run never
verifies again.

The key is 16 random bytes per run (:func:`new_key`), handed to the target at its start
through its standard input (an inherited pipe): never on the bus, never in the run
directory, never on a command line. A hand-started pair shares it through a file only the
user can read (:func:`read_key_file`).

Cost on the target: :data:`AES_BLOCK_BYTES`-byte blocks (:attr:`SecOcLayout.cmac_blocks`),
costed in :mod:`dsp_target.budget` (``aes128_block_ops``, ``mac_verify_ops``,
``mac_sign_ops``; ``dualarm-hil budget --auth``).
"""

from __future__ import annotations

import hmac
import os
import secrets
import stat
from dataclasses import dataclass
from functools import cache
from pathlib import Path

from cryptography.hazmat.primitives.ciphers import algorithms
from cryptography.hazmat.primitives.cmac import CMAC

from dualarm_hil.protocol.database import load_database
from dualarm_hil.protocol.e2e import frame_crc
from dualarm_hil.protocol.errors import AuthError, ConfigError

KEY_BYTES = 16
MAC_BYTES = 8
FRESHNESS_BYTES = 4
AES_BLOCK_BYTES = 16
#: Bytes of the tick (the freshness value of per-period frames) after the CRC.
_TICK = slice(1, 1 + FRESHNESS_BYTES)

#: Freshness values compare modulo 2^32 (newer: up to half the range ahead).
_FRESHNESS_MOD = 1 << (8 * FRESHNESS_BYTES)
Encoded = tuple[int, bytes]
Payload = bytes | bytearray | memoryview


@dataclass(frozen=True)
class SecOcLayout:
    """Where one message keeps its MAC and freshness value (from the DBC)."""

    length: int
    mac_offset: int
    freshness_offset: int | None  # None: the Tick (bytes 1-4) is the freshness value

    @property
    def authenticated_bytes(self) -> int:
        """Bytes the CMAC runs over: the 2-byte data ID and payload[1 : Mac]."""
        return 2 + self.mac_offset - 1

    @property
    def cmac_blocks(self) -> int:
        """AES blocks of one MAC (the cost the target's budget charges per frame)."""
        return -(-self.authenticated_bytes // AES_BLOCK_BYTES)


@cache
def layouts() -> dict[int, SecOcLayout]:
    """The SecOC layout of every DBC message, by arbitration ID."""
    result = {}
    for message in load_database().messages:
        signals = {s.name: s for s in message.signals}
        mac = signals["Mac"]
        fresh = signals.get("Freshness")
        result[message.frame_id] = SecOcLayout(
            message.length, mac.start // 8, None if fresh is None else fresh.start // 8)
    return result


def new_key() -> bytes:
    """A fresh random key for one run."""
    return secrets.token_bytes(KEY_BYTES)


def parse_key(text: str) -> bytes:
    """The key from its hex text (one line); ConfigError if it is not 16 bytes of hex."""
    try:
        key = bytes.fromhex(text.strip())
    except ValueError:
        raise ConfigError("auth key: not hex text") from None
    if len(key) != KEY_BYTES:
        raise ConfigError(f"auth key: {len(key)} bytes, allowed {KEY_BYTES}")
    return key


def write_key_file(path: Path, key: bytes) -> None:
    """Write ``key`` as hex to a new file readable by the user only (mode 0600)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as file:
        file.write(key.hex() + "\n")


def read_key_file(path: Path) -> bytes:
    """The key of a file only its owner may read or write; ConfigError otherwise."""
    try:
        mode = path.stat().st_mode
        text = path.read_text()
    except OSError as error:
        raise ConfigError(f"auth key file {path}: {error.strerror}") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ConfigError(f"auth key file {path}: readable by others (chmod 600 it)")
    return parse_key(text)


class SecOc:
    """Protects sent frames and verifies received ones with one run's key."""

    def __init__(self, key: bytes) -> None:
        if len(key) != KEY_BYTES:
            raise ConfigError(f"auth key: {len(key)} bytes, allowed {KEY_BYTES}")
        self._cipher = algorithms.AES(key)
        self._layouts = layouts()
        self._sent: dict[int, int] = {}  # freshness counters of the alive frames we send
        self._verified: dict[int, int] = {}  # newest authenticated freshness per ID

    def mac(self, can_id: int, payload: Payload) -> bytes:
        """The truncated CMAC of a frame as laid out in the DBC."""
        layout = self._layouts[can_id]
        cmac = CMAC(self._cipher)
        cmac.update(can_id.to_bytes(2, "little"))
        cmac.update(bytes(payload[1:layout.mac_offset]))
        return cmac.finalize()[:MAC_BYTES]

    def protect(self, encoded: Encoded) -> Encoded:
        """The frame with its freshness value (alive frames), MAC and a new CRC."""
        can_id, payload = encoded
        layout = self._layouts.get(can_id)
        if layout is None or len(payload) != layout.length:
            return encoded  # not a frame of ours: nothing to protect
        data = bytearray(payload)
        if layout.freshness_offset is not None:
            fresh = self._sent[can_id] = self._sent.get(can_id, 0) + 1
            offset = layout.freshness_offset
            data[offset:offset + FRESHNESS_BYTES] = fresh.to_bytes(FRESHNESS_BYTES, "little")
        data[layout.mac_offset:layout.mac_offset + MAC_BYTES] = self.mac(can_id, data)
        data[0] = frame_crc(can_id, data)
        return can_id, bytes(data)

    def authentic(self, can_id: int, payload: Payload) -> bool:
        """True when the MAC verifies (freshness not checked, nothing remembered)."""
        layout = self._layouts.get(can_id)
        if layout is None or len(payload) != layout.length:
            return False
        received = bytes(payload[layout.mac_offset:layout.mac_offset + MAC_BYTES])
        return hmac.compare_digest(received, self.mac(can_id, payload))

    def verify(self, can_id: int, payload: Payload) -> None:
        """Check the MAC and that the freshness value is new; remember it. AuthError if not."""
        if not self.authentic(can_id, payload):
            raise AuthError(f"0x{can_id:03X}: MAC does not verify")
        fresh = self.freshness(can_id, payload)
        last = self._verified.get(can_id)
        if last is not None and not 0 < (fresh - last) % _FRESHNESS_MOD < _FRESHNESS_MOD // 2:
            raise AuthError(f"0x{can_id:03X}: freshness {fresh} not newer than {last}")
        self._verified[can_id] = fresh

    def freshness(self, can_id: int, payload: Payload) -> int:
        """The frame's freshness value: its Tick or its Freshness signal."""
        offset = self._layouts[can_id].freshness_offset
        where = _TICK if offset is None else slice(offset, offset + FRESHNESS_BYTES)
        return int.from_bytes(payload[where], "little")

    def forget(self, can_ids: frozenset[int] | set[int]) -> None:
        """Forget the freshness of ``can_ids`` (their sender restarted with this key)."""
        for can_id in can_ids:
            self._verified.pop(can_id, None)
