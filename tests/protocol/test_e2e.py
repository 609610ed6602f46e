"""E2E CRC-8 (anycrc against crccheck), sequence guards, reject counters."""

from __future__ import annotations

import pytest
from crccheck.crc import Crc8SaeJ1850
from hypothesis import given
from hypothesis import strategies as st

from dualarm_hil.protocol import e2e
from dualarm_hil.protocol.errors import (
    ConfigError,
    CrcError,
    InfeasibleScheduleError,
    LayoutError,
    LengthError,
    MissingError,
    ProtocolError,
    RangeError,
    RejectCounters,
    RepeatedError,
    StaleError,
    UnknownIdError,
)

can_ids = st.integers(min_value=0, max_value=0x7FF)


def test_check_value_of_both_implementations() -> None:
    assert e2e.crc8(b"123456789") == 0x4B
    assert Crc8SaeJ1850.calc(b"123456789") == 0x4B


@given(st.binary(min_size=1, max_size=128))
def test_anycrc_matches_crccheck(data: bytes) -> None:
    assert e2e.crc8(data) == Crc8SaeJ1850.calc(data)


@given(st.binary(max_size=64), st.binary(min_size=1, max_size=64))
def test_init_continues_a_crc(head: bytes, tail: bytes) -> None:
    assert e2e.crc8(tail, e2e.crc8(head)) == Crc8SaeJ1850.calc(head + tail)


@given(can_ids, st.binary(min_size=1, max_size=64))
def test_frame_crc_covers_the_little_endian_data_id_and_bytes_after_the_crc(
    can_id: int, payload: bytes
) -> None:
    reference = Crc8SaeJ1850.calc(bytes([can_id & 0xFF, can_id >> 8]) + payload[1:])
    assert e2e.frame_crc(can_id, payload) == reference
    stamped = bytes([reference]) + payload[1:]
    assert e2e.crc_ok(can_id, stamped)
    assert not e2e.crc_ok(can_id, bytes([reference ^ 0x01]) + payload[1:])


def test_crc_ok_of_an_empty_payload_is_false() -> None:
    assert not e2e.crc_ok(0x10, b"")


@pytest.mark.parametrize("can_id", [-1, 0x800, 0x1FFFFFFF], ids=["negative", "12-bit", "29-bit"])
def test_data_id_must_be_an_11_bit_id(can_id: int) -> None:
    with pytest.raises(ConfigError, match="11-bit"):
        e2e.data_id_crc(can_id)


# --------------------------------------------------------------------------- sequence
@pytest.mark.parametrize(
    ("width_bits", "last", "value", "step"),
    [
        (8, 10, 11, 1),
        (8, 10, 15, 5),
        (8, 255, 0, 1),
        (8, 250, 3, 9),
        (32, 2**32 - 1, 0, 1),
        (8, 0, 127, 127),
    ],
    ids=["next", "gap-of-4", "wrap-8bit", "wrap-with-gap", "wrap-32bit", "half-minus-one"],
)
def test_guard_accepts_newer_counters(width_bits: int, last: int, value: int, step: int) -> None:
    guard = e2e.SequenceGuard(width_bits)
    guard.accept(last)
    assert guard.accept(value) == step
    assert guard.last == value


@pytest.mark.parametrize(
    ("width_bits", "last", "value", "error"),
    [
        (8, 10, 10, RepeatedError),
        (8, 10, 9, StaleError),
        (8, 0, 255, StaleError),
        (8, 0, 128, StaleError),
        (32, 5, 2**32 - 1, StaleError),
        (32, 7, 7, RepeatedError),
    ],
    ids=["repeat", "older", "older-across-wrap", "half-is-ambiguous", "older-32bit", "repeat-32"],
)
def test_guard_rejects_old_and_repeated_counters(
    width_bits: int, last: int, value: int, error: type[ProtocolError]
) -> None:
    guard = e2e.SequenceGuard(width_bits)
    guard.accept(last)
    with pytest.raises(error):
        guard.accept(value)
    assert guard.last == last  # a rejected value is not remembered


def test_guard_accepts_anything_first_and_after_reset() -> None:
    guard = e2e.SequenceGuard(8)
    assert guard.accept(200) == 1
    guard.reset()
    assert guard.accept(3) == 1


def test_check_does_not_commit() -> None:
    guard = e2e.SequenceGuard(8)
    guard.accept(1)
    assert guard.check(2) == 1
    assert guard.accept(2) == 1


@pytest.mark.parametrize("width_bits", [0, 1, 65], ids=["zero", "one", "65"])
def test_guard_width_is_validated(width_bits: int) -> None:
    with pytest.raises(ConfigError, match="width_bits"):
        e2e.SequenceGuard(width_bits)


def test_guards_are_kept_per_id_with_their_own_width() -> None:
    guards = e2e.SequenceGuards({0x10: 32, 0x60: 8})
    guards.accept(0x10, 300)
    guards.accept(0x60, 255)
    assert guards.accept(0x60, 0) == 1  # 8-bit wrap
    with pytest.raises(StaleError):
        guards.accept(0x10, 299)
    guards.reset()
    assert guards.accept(0x10, 0) == 1


# --------------------------------------------------------------------------- counters
def test_reject_counters_count_by_error_class() -> None:
    counters = RejectCounters()
    for error in (
        CrcError("x"), CrcError("y"), LengthError("x"), UnknownIdError("x"), RangeError("x"),
        StaleError("x"), RepeatedError("x"), MissingError("x"),
    ):
        counters.count(error)
    assert counters.as_dict() == {
        "crc": 2, "length": 1, "unknown": 1, "stale": 1, "repeated": 1, "missing": 1, "range": 1,
    }
    assert counters.total == 8


@pytest.mark.parametrize(
    "error",
    [LayoutError("x"), ConfigError("x"), InfeasibleScheduleError("x"), ProtocolError("x")],
    ids=["layout", "config", "infeasible", "base"],
)
def test_reject_counters_refuse_errors_that_are_not_frame_rejects(error: ProtocolError) -> None:
    with pytest.raises(TypeError, match="not a frame reject"):
        RejectCounters().count(error)


def test_status_counts_saturate_at_16_bits() -> None:
    counters = RejectCounters(crc=70000, range=3)
    assert counters.status_counts() == (65535, 0, 0, 0, 0, 0, 3)
