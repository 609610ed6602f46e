"""E2E CRC-8 (anycrc against crccheck), sequence guards, reject counters."""

from __future__ import annotations

import pytest
from crccheck.crc import Crc8SaeJ1850
from hypothesis import given
from hypothesis import strategies as st

from dualarm_hil.protocol import e2e
from dualarm_hil.protocol.errors import (
    AuthError,
    ConfigError,
    ConflictError,
    CrcError,
    InfeasibleScheduleError,
    LayoutError,
    LengthError,
    MissingError,
    ProtocolError,
    RangeError,
    RefusedError,
    RejectCounters,
    RepeatedError,
    SequenceJumpError,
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


# --------------------------------------------------------------------------- windows
def test_a_far_future_counter_is_a_sequence_reject_and_does_not_move_the_guard() -> None:
    guard = e2e.SequenceGuard(32, max_delta=1000)
    guard.accept(10)
    with pytest.raises(SequenceJumpError, match="jumps 100000 ahead"):
        guard.accept(100010)
    assert guard.last == 10
    assert guard.accept(11) == 1  # the genuine sender goes on: no lock-out


def test_a_jump_within_the_window_counts_the_lost_frames() -> None:
    guard = e2e.SequenceGuard(32, max_delta=1000)
    guard.accept(10)
    assert guard.accept(1010) == 1000


@pytest.mark.parametrize("confirm", [1, 3, 5], ids=lambda n: f"confirm-{n}")
def test_a_new_sequence_is_trusted_after_n_consistent_frames(confirm: int) -> None:
    guard = e2e.SequenceGuard(32, max_delta=100, confirm_frames=confirm)
    guard.accept(0)
    for k in range(confirm - 1):
        with pytest.raises(SequenceJumpError):
            guard.accept(50000 + k)
    assert guard.accept(50000 + confirm - 1) > 100
    assert guard.last == 50000 + confirm - 1
    assert guard.accept(50000 + confirm) == 1


def test_a_genuine_frame_between_jumps_restarts_the_confirmation() -> None:
    guard = e2e.SequenceGuard(32, max_delta=100, confirm_frames=3)
    guard.accept(0)
    for k in range(1, 20):  # a forger's far-future frames interleaved with the genuine ones
        with pytest.raises(SequenceJumpError):
            guard.accept(90000 + k)
        with pytest.raises(SequenceJumpError):
            guard.accept(90000 + k)  # not consistent with itself: a repeat is no step
        assert guard.accept(k) == 1


def test_reset_forgets_the_candidate_sequence() -> None:
    guard = e2e.SequenceGuard(8, max_delta=16, confirm_frames=2)
    guard.accept(0)
    with pytest.raises(SequenceJumpError):
        guard.accept(100)
    guard.reset()
    assert guard.accept(101) == 1  # first value after a reset
    with pytest.raises(StaleError):
        guard.accept(100)


def test_guards_use_the_window_of_their_counter_width() -> None:
    guards = e2e.SequenceGuards({0x10: 32, 0x60: 8})
    assert guards.guard(0x10).max_delta == e2e.MAX_DELTA_COUNTER_TICKS
    assert guards.guard(0x60).max_delta == e2e.MAX_DELTA_COUNTER_ALIVE
    unbounded = e2e.SequenceGuards({0x10: 32}, windowed=False)
    assert unbounded.guard(0x10).max_delta == 2**31 - 1


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"max_delta": 0}, "max_delta = 0"), ({"max_delta": 128}, "max_delta = 128"),
    ({"confirm_frames": 0}, "confirm_frames = 0"),
], ids=["window-0", "window-half", "confirm-0"])
def test_bad_windows_are_refused(kwargs: dict[str, int], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        e2e.SequenceGuard(8, **kwargs)


# --------------------------------------------------------------------------- counters
def test_reject_counters_count_by_error_class() -> None:
    counters = RejectCounters()
    for error in (
        CrcError("x"), CrcError("y"), LengthError("x"), UnknownIdError("x"), RangeError("x"),
        StaleError("x"), RepeatedError("x"), MissingError("x"), SequenceJumpError("x"),
        ConflictError("x"), ConflictError("y"), AuthError("x"), RefusedError("x"),
    ):
        counters.count(error)
    assert counters.as_dict() == {
        "crc": 2, "length": 1, "unknown": 1, "stale": 1, "repeated": 1, "missing": 1, "range": 1,
        "sequence": 1, "conflict": 2, "auth": 1, "refused": 1,
    }
    assert counters.total == 13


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
    assert counters.status_counts() == (65535, 0, 0, 0, 0, 0, 3, 0, 0, 0, 0)
