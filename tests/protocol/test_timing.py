"""Bus timing model against published frame lengths and hand-computed figures.

Bit counts per field (ISO 11898-1:2015; Linux include/linux/can/length.h):

classic SFF: SOF 1 + ID 11 + RTR 1 + IDE 1 + r0 1 + DLC 4 = 19, data 8n, CRC 15,
             then CRC delimiter 1 + ACK 1 + ACK delimiter 1 + EOF 7 + IFS 3 = 13.
CAN FD SFF:  SOF 1 + ID 11 + RRS 1 + IDE 1 + FDF 1 + res 1 + BRS 1 = 17 (nominal rate),
             ESI 1 + DLC 4 + data 8n + stuff count 4 + CRC 17|21 + fixed stuff 6|7
             (data rate), then the same 13 trailer bits (nominal rate).
"""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dualarm_hil.protocol import codec, timing
from dualarm_hil.protocol.database import messages
from dualarm_hil.protocol.errors import ConfigError, InfeasibleScheduleError
from dualarm_hil.protocol.timing import BusConfig, FrameBits, arbitrate, frame_bits

US = 1e-6


# --------------------------------------------------------------------------- one frame
@pytest.mark.parametrize(
    ("fd", "extended", "payload_len", "none", "worst"),
    [
        # 19 + 64 + 15 + 13 = 111; stuffable 19 + 64 + 15 = 98 bits -> (98 - 1) // 4 = 24
        # stuff bits -> 135 = can-utils canframelen CFL_WORSTCASE 55 + 10n (Davis et al.
        # 2007). The older canframelen formula, Tindell's (34 + 8n) / 5 + 47 + 8n = 130,
        # is the "about 130" often quoted; Davis et al. showed it underestimates.
        (False, False, 8, 111, 135),
        # 39 + 64 + 15 + 13 = 131; stuffable 118 -> 29 -> 160 = 80 + 10n.
        (False, True, 8, 131, 160),
        # 19 + 0 + 15 + 13 = 47; stuffable 34 -> 8 -> 55 = 55 + 10 * 0.
        (False, False, 0, 47, 55),
        # 17 + (1 + 4 + 512 + 4 + 21 + 7) + 13 = 579; stuffable 17 + 5 + 512 = 534 -> 133
        # -> 712 (Linux length.h: "CAN-FD SFF no-bitstuffing 579, bitstuffing 712").
        (True, False, 64, 579, 712),
        # 36 + 549 + 13 = 598; stuffable 36 + 517 = 553 -> 138 -> 736 (length.h: 598, 736).
        (True, True, 64, 598, 736),
        # 17 + (1 + 4 + 64 + 4 + 17 + 6) + 13 = 126; stuffable 86 -> 21 -> 147.
        (True, False, 8, 126, 147),
    ],
    ids=["classic-sff-8", "classic-eff-8", "classic-sff-0", "fd-sff-64", "fd-eff-64", "fd-sff-8"],
)
def test_frame_lengths_match_the_published_ones(
    fd: bool, extended: bool, payload_len: int, none: int, worst: int
) -> None:
    kwargs = {"fd": fd, "extended": extended}
    assert frame_bits(payload_len, stuffing="none", **kwargs).total_bits == none
    assert frame_bits(payload_len, stuffing="worst", **kwargs).total_bits == worst


def test_classic_8_byte_frame_time_at_1_mbit() -> None:
    config = BusConfig(fd=False)
    assert config.frame_time_s(8) == pytest.approx(135 * US)
    assert BusConfig(fd=False, stuffing="none").frame_time_s(8) == pytest.approx(111 * US)


def test_fd_64_byte_frame_time_at_1_and_5_mbit() -> None:
    # No stuffing: nominal 17 + 13 = 30 bits = 30 µs; data 549 bits / 5 Mbit/s = 109.8 µs.
    bits = frame_bits(64, fd=True, stuffing="none")
    assert bits == FrameBits(30, 549)
    assert bits.time_s(1e6, 5e6) == pytest.approx(139.8 * US)
    # Worst case: 133 stuff bits, (17 - 1) // 4 = 4 of them in the arbitration phase:
    # 34 bits = 34 µs + (549 + 129) / 5 Mbit/s = 135.6 µs -> 169.6 µs.
    worst = frame_bits(64, fd=True)
    assert worst == FrameBits(34, 678)
    assert worst.time_s(1e6, 5e6) == pytest.approx(169.6 * US)


def test_without_brs_the_whole_fd_frame_runs_at_the_nominal_rate() -> None:
    bits = frame_bits(64, fd=True, brs=False, stuffing="none")
    assert bits == FrameBits(579, 0)
    assert BusConfig(brs=False, stuffing="none").frame_time_s(64) == pytest.approx(579 * US)


@pytest.mark.parametrize(
    ("fd", "payload_len", "message"),
    [(False, 9, "allowed 0..8"), (True, 9, "allowed CAN FD lengths"), (True, 65, "64")],
    ids=["classic-9", "fd-9", "fd-65"],
)
def test_invalid_payload_lengths_are_refused(fd: bool, payload_len: int, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        frame_bits(payload_len, fd=fd)


# --------------------------------------------------------------------------- exact stuffing
def test_exact_stuffing_of_an_all_zero_classic_frame() -> None:
    # ID 0, no data: SOF..DLC are 19 zero bits and CRC-15 of zeros (init 0) is 0, so 34
    # zero bits in a row: a stuff bit after every 5th -> 6 stuff bits; 34 + 6 + 13 = 53.
    assert frame_bits(b"", fd=False, stuffing="exact", can_id=0) == FrameBits(53, 0)


def test_exact_stuffing_of_an_fd_frame_by_hand() -> None:
    # ID 0, FD, no data: SOF + ID + RRS + IDE = 14 zeros (stuff after the 5th and 10th),
    # FDF 1, res 0, BRS 1, then ESI 0 + DLC 0000: 5 zeros ending the dynamic region; their
    # stuff bit is replaced by the first fixed stuff bit. Nominal 17 + 2 + 13 = 32 bits,
    # data phase 5 + 27 = 32 bits -> 32 µs + 6.4 µs.
    bits = frame_bits(b"", fd=True, stuffing="exact", can_id=0)
    assert bits == FrameBits(32, 32)
    assert bits.time_s(1e6, 5e6) == pytest.approx(38.4 * US)


def _naive_stuffing(bits: str, split: int, stuff_after_last: bool) -> tuple[int, int]:
    """Bit-by-bit transmitter: after 5 equal bits insert the complement (a new run)."""
    early = total = run = 0
    value = ""
    for index, bit in enumerate(bits):
        run = run + 1 if bit == value else 1
        value = bit
        if run == 5:
            if index == len(bits) - 1 and not stuff_after_last:
                break
            total += 1
            early += index < split
            value, run = ("1" if bit == "0" else "0"), 1
    return early, total


@settings(max_examples=300, deadline=None)
@given(
    st.text(alphabet="01", max_size=200).map(lambda s: s.replace("01", "0000011111")),
    st.integers(0, 200),
    st.booleans(),
)
def test_run_based_stuffing_equals_a_bit_by_bit_stuffer(
    bits: str, split: int, stuff_after_last: bool
) -> None:
    assert timing.count_stuff_bits(bits, split, stuff_after_last) == _naive_stuffing(
        bits, split, stuff_after_last
    )


@settings(max_examples=200, deadline=None)
@given(
    st.booleans(),
    st.booleans(),
    st.integers(0, 0x7FF),
    st.sampled_from(timing.FD_PAYLOAD_LENGTHS).flatmap(lambda n: st.binary(min_size=n, max_size=n)),
)
def test_exact_stuffing_lies_between_none_and_worst(
    fd: bool, extended: bool, can_id: int, payload: bytes
) -> None:
    if not fd:
        payload = payload[:8]
    kwargs = {"fd": fd, "extended": extended}
    exact = frame_bits(payload, stuffing="exact", can_id=can_id, **kwargs)
    none = frame_bits(len(payload), stuffing="none", **kwargs)
    worst = frame_bits(len(payload), stuffing="worst", **kwargs)
    assert none.nominal_bits <= exact.nominal_bits <= worst.nominal_bits
    assert none.total_bits <= exact.total_bits <= worst.total_bits


def test_exact_stuffing_for_a_bare_length_is_the_worst_case() -> None:
    assert frame_bits(48, fd=True, stuffing="exact") == frame_bits(48, fd=True)


def test_exact_stuffing_needs_a_valid_id() -> None:
    with pytest.raises(ConfigError, match="11-bit"):
        frame_bits(b"\0", fd=True, stuffing="exact", can_id=0x800)


# --------------------------------------------------------------------------- arbitration
def test_arbitration_sends_the_lowest_id_first_back_to_back() -> None:
    config = BusConfig(stuffing="none")
    t8 = config.frame_time_s(8)  # 30 µs + 96 / 5 µs = 49.2 µs, intermission included
    result = arbitrate([(0.0, 0x30, 8), (0.0, 0x10, 8), (0.0, 0x20, 8)], config)
    assert [r.can_id for r in result] == [0x10, 0x20, 0x30]
    assert [r.start_s for r in result] == pytest.approx([0.0, t8, 2 * t8])
    assert result[0].end_s == pytest.approx(t8 - 3 * US)  # end of EOF, before the 3-bit IFS
    assert t8 == pytest.approx(49.2 * US)


def test_arbitration_is_not_preemptive() -> None:
    config = BusConfig(stuffing="none")
    t64 = config.frame_time_s(64)
    result = arbitrate([(0.0, 0x40, 64), (10 * US, 0x10, 5)], config)
    assert [r.can_id for r in result] == [0x40, 0x10]
    assert result[1].start_s == pytest.approx(t64)


def test_a_frame_queued_on_an_idle_bus_starts_at_once() -> None:
    result = arbitrate([(0.0, 0x10, 5), (1e-3, 0x40, 64)])
    assert result[1].start_s == pytest.approx(1e-3)


def test_equal_ids_go_first_queued_first() -> None:
    # Both 0x20 frames wait for the 0x10 frame; the one queued earlier (listed last) wins.
    result = arbitrate([(0.0, 0x10, 64), (5 * US, 0x20, 48), (1 * US, 0x20, 24)])
    durations_s = [r.end_s - r.start_s for r in result]
    assert [r.can_id for r in result] == [0x10, 0x20, 0x20]
    assert durations_s[1] < durations_s[2]  # the 24-byte frame went first


def test_arbitration_of_payload_bytes_uses_exact_stuffing() -> None:
    can_id, payload = codec.encode_reference(3, 0, [0.5] * 4, [0.0] * 4, [1.0] * 4)
    config = BusConfig(stuffing="exact")
    (only,) = arbitrate([(0.0, can_id, payload)], config)
    bits = frame_bits(payload, fd=True, stuffing="exact", can_id=can_id)
    assert only.end_s == pytest.approx(bits.time_s(1e6, 5e6) - 3 * US)
    assert only.end_s < frame_bits(64, fd=True).time_s(1e6, 5e6)


def test_sync_queued_with_the_data_frames_overtakes_them() -> None:
    # Why the host must queue SYNC(k) only once SENSOR and REFERENCE are on the wire:
    # SYNC has the highest priority and wins any arbitration it takes part in.
    frames = [codec.encode_sensor(1, range(8)), *codec.encode_references(1, [0] * 8, [0] * 8,
                                                                         [0] * 8)]
    sync = codec.encode_sync(1)
    together = arbitrate([(0.0, i, p) for i, p in [*frames, sync]])
    assert together[0].can_id == codec.SYNC_ID
    data_done_s = arbitrate([(0.0, i, p) for i, p in frames])[-1].end_s + 3 * US
    after = arbitrate([(0.0, i, p) for i, p in frames] + [(data_done_s, *sync)])
    assert after[-1].can_id == codec.SYNC_ID


# --------------------------------------------------------------------------- schedule
def test_fd_schedule_is_the_dbc_layout() -> None:
    per_period = [m for m in messages() if m.cycle_time == 1]
    assert [(n, i, b) for n, i, b in timing.schedule_frames(BusConfig())] == [
        (m.name, m.frame_id, m.length) for m in per_period
    ]


def test_default_fd_schedule_fits_with_margin() -> None:
    # Worst-case stuffing, µs: SYNC (16 B with the SecOC MAC) 34 + 193/5 = 72.6, COMMAND,
    # STATUS (48 B) and SENSOR 34 + 518/5 = 137.6 each, REFERENCE_A/B 169.6 each -> 824.6 µs.
    worst = timing.check_feasible(BusConfig())
    assert worst.bus_time_s == pytest.approx(824.6 * US)
    assert worst.load == pytest.approx(0.8246)
    # Without stuffing: 62.0 + 3 x 114.2 + 2 x 139.8 = 684.2 µs.
    nominal = timing.schedule_load(BusConfig(stuffing="none"))
    assert nominal.bus_time_s == pytest.approx(684.2 * US)
    assert "6 frames need 0.825 ms of bus time per 1.0 ms period at 1/5 Mbit/s CAN FD" in (
        worst.summary()
    )


def test_classic_schedule_carries_the_same_data_in_8_byte_frames() -> None:
    frames = timing.schedule_frames(BusConfig(fd=False))
    assert len(frames) == 34
    assert all(size <= 8 for _, _, size in frames)
    assert len({can_id for _, can_id, _ in frames}) == 34
    body = sum(size - 2 for name, _, size in frames if name != "SYNC")
    assert body == 4 * 8 + 12 * 8 + (1 + 4 * 8) + (4 + 1 + 22)  # sensor, ref, command, status


def test_classic_1_mbit_is_refused_with_the_numbers() -> None:
    # 30 frames of 8 bytes x 135 µs; SYNC, the last COMMAND and the last STATUS frame (5
    # bytes: 74 + 18 + 13 = 105 µs each); the last SENSOR (4 bytes: 95 µs):
    # 4050 + 315 + 95 = 4460 µs.
    with pytest.raises(InfeasibleScheduleError) as raised:
        timing.check_feasible(BusConfig(fd=False))
    assert str(raised.value) == (
        "needs 4.46 ms of bus time per 1.0 ms period at 1 Mbit/s classic "
        "(34 frames, 446% load, worst-case stuffing)"
    )


@pytest.mark.parametrize(
    "config",
    [BusConfig(brs=False), BusConfig(nominal_bitrate=500e3, data_bitrate=1e6),
     BusConfig(period_s=0.5e-3)],
    ids=["fd-without-brs", "fd-500k-1M", "fd-half-ms-period"],
)
def test_other_infeasible_configurations_are_refused(config: BusConfig) -> None:
    with pytest.raises(InfeasibleScheduleError, match=r"needs .* ms of bus time per"):
        timing.check_feasible(config)


def test_a_load_limit_below_one_can_be_asked_for() -> None:
    with pytest.raises(InfeasibleScheduleError, match="allowed 50%"):
        timing.check_feasible(BusConfig(), max_load=0.5)


def test_schedule_grows_with_the_joints() -> None:
    names = [name for name, _, _ in timing.schedule_frames(BusConfig(joints=12))]
    assert names == ["SYNC", "COMMAND", "STATUS", "SENSOR", "REFERENCE_A", "REFERENCE_B",
                     "REFERENCE_C"]
    four = {name: size for name, _, size in timing.schedule_frames(BusConfig(joints=4))}
    assert four == {"SYNC": 16, "COMMAND": 32, "STATUS": 48, "SENSOR": 32, "REFERENCE": 64}


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"nominal_bitrate": 2e6}, "nominal_bitrate = 2e\\+06 bit/s: allowed"),
        ({"data_bitrate": 500e3}, "data_bitrate = 500000 bit/s: allowed"),
        ({"period_s": 0.0}, "period_s = 0.0: allowed"),
        ({"joints": 0}, "joints = 0: allowed 1..64"),
        ({"stuffing": "some"}, "stuffing = 'some': allowed worst, none, exact"),
    ],
    ids=["nominal", "data", "period", "joints", "stuffing"],
)
def test_bad_configurations_name_the_field(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        BusConfig(**kwargs)  # type: ignore[arg-type]


def test_frame_times_of_encoded_frames() -> None:
    frames = [codec.encode_sync(1), codec.encode_sensor(1, range(8))]
    times = timing.frame_times_s(frames, BusConfig(stuffing="none"))
    assert times == pytest.approx([62.0 * US, 114.2 * US])
