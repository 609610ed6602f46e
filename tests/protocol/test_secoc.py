"""SecOC frames in process: protect, verify, tamper, replay, keys and key files."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from dualarm_hil.protocol import codec
from dualarm_hil.protocol.errors import AuthError, ConfigError
from dualarm_hil.protocol.secoc import SecOc, layouts, new_key, read_key_file, write_key_file


def _sync(tick: int) -> tuple[int, bytes]:
    return codec.encode_sync(tick)


def test_a_protected_frame_verifies_with_the_same_key_only() -> None:
    key = new_key()
    frame_id, data = SecOc(key).protect(_sync(7))
    SecOc(key).verify(frame_id, data)
    with pytest.raises(AuthError, match="MAC"):
        SecOc(new_key()).verify(frame_id, data)


@pytest.mark.parametrize("byte", [1, 3], ids=["tick", "tick-high"])
def test_a_changed_byte_fails_the_mac(byte: int) -> None:
    sender, receiver = SecOc(b"k" * 16), SecOc(b"k" * 16)
    frame_id, data = sender.protect(_sync(7))
    forged = bytearray(data)
    forged[byte] ^= 0x01
    with pytest.raises(AuthError):
        receiver.verify(frame_id, bytes(forged))


def test_a_replayed_or_older_frame_is_not_fresh() -> None:
    sender, receiver = SecOc(b"k" * 16), SecOc(b"k" * 16)
    old, new = sender.protect(_sync(7)), sender.protect(_sync(8))
    receiver.verify(*old)
    receiver.verify(*new)
    for frame in (new, old):
        with pytest.raises(AuthError, match="freshness"):
            receiver.verify(*frame)


def test_every_dbc_message_has_room_for_its_mac() -> None:
    for layout in layouts().values():
        assert layout.mac_offset + 8 <= layout.length
        assert layout.cmac_blocks >= 1


def test_a_key_file_must_be_private(tmp_path: Path) -> None:
    key = new_key()
    path = tmp_path / "run.key"
    write_key_file(path, key)
    assert read_key_file(path) == key
    os.chmod(path, 0o644)
    with pytest.raises(ConfigError, match="readable by others"):
        read_key_file(path)
    with pytest.raises(ConfigError, match="bytes"):
        SecOc(b"short")
