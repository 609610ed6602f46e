"""The cycle cost of SecOC (``--auth``) in the DSP budget: every frame's MAC is charged, and
only SYNC's check and COMMAND's signature lie between the SYNC interrupt and COMMAND."""

from __future__ import annotations

import pytest

from dualarm_hil.dsp_target.budget import (
    C80_COSTS,
    OFF_REPLY_PATH_PARTS,
    TX_FRAME_NAMES,
    TickMeter,
    aes128_block_ops,
    cmac_ops,
    cycles_per_tick,
    database_message,
    mac_sign_ops,
    mac_verify_ops,
    rx_frame_names,
    rx_frame_ops,
)
from dualarm_hil.protocol.secoc import layouts

KINDS = ("adaptive", "pid", "pid-ff", "computed-torque")


def test_an_aes_block_costs_what_a_32_bit_t_table_aes_costs() -> None:
    """Published 32-bit T-table AES-128 takes roughly 500-700 cycles a block."""
    block = C80_COSTS.cycles(aes128_block_ops())
    assert 500 <= block <= 700
    assert C80_COSTS.cycles(cmac_ops(3)) > 3 * block


@pytest.mark.parametrize("name", ["SENSOR", "REFERENCE_A", "SYNC", "COMMAND", "STATUS"])
def test_a_mac_costs_one_aes_block_per_16_authenticated_bytes(name: str) -> None:
    blocks = layouts()[database_message(name).frame_id].cmac_blocks
    block = C80_COSTS.cycles(aes128_block_ops())
    sign = C80_COSTS.cycles(mac_sign_ops(name))
    assert blocks * block < sign < (blocks + 1) * block


@pytest.mark.parametrize("kind", KINDS)
def test_auth_adds_every_frames_mac_and_the_receive_interrupts_to_the_tick(kind: str) -> None:
    plain = cycles_per_tick(kind, 8)
    secured = cycles_per_tick(kind, 8, auth=True)
    macs = sum(C80_COSTS.cycles(mac_verify_ops(name)) for name in rx_frame_names(8))
    macs += sum(C80_COSTS.cycles(mac_sign_ops(name)) for name in TX_FRAME_NAMES)
    interrupts = (len(rx_frame_names(8)) - 1) * (C80_COSTS.interrupt_entry
                                                  + C80_COSTS.interrupt_exit)
    assert secured.cycles - plain.cycles == macs + interrupts
    assert plain.reply_cycles == plain.cycles  # without SecOC the whole tick is on the path


def _rx_cycles(name: str, auth: bool) -> int:
    length = database_message(name).length
    return sum(C80_COSTS.cycles(ops) for ops in rx_frame_ops(name, length, auth=auth).values())


@pytest.mark.parametrize("kind", KINDS)
def test_only_the_sync_its_mac_and_commands_signature_lie_before_the_reply(kind: str) -> None:
    plain = cycles_per_tick(kind, 8)
    secured = cycles_per_tick(kind, 8, auth=True)
    before_sync = [name for name in rx_frame_names(8) if name != "SYNC"]
    moved = sum(_rx_cycles(name, auth=False) for name in before_sync)  # now in their own IRQs
    on_path = C80_COSTS.cycles(mac_verify_ops("SYNC")) + C80_COSTS.cycles(mac_sign_ops("COMMAND"))
    assert secured.reply_cycles == plain.cycles - moved + on_path
    assert set(secured.ops) >= OFF_REPLY_PATH_PARTS | {"auth"}


@pytest.mark.parametrize("stage", ["auth", "crc", "accepted"])
def test_with_auth_a_frame_other_than_the_ticks_sync_is_off_the_reply_path(stage: str) -> None:
    """A forged SYNC (failing its MAC) or a SENSOR is handled in its own receive interrupt."""
    for name in ("SYNC", "SENSOR"):
        if name == "SYNC" and stage == "accepted":
            continue
        parts = rx_frame_ops(name, database_message(name).length, stage, auth=True)
        assert set(parts) == {"rx_interrupt"}
    failed = rx_frame_ops("SENSOR", database_message("SENSOR").length, "auth", auth=True)
    plain_crc = rx_frame_ops("SENSOR", database_message("SENSOR").length, "crc")
    assert C80_COSTS.cycles(failed["rx_interrupt"]) > sum(  # the MAC check, no decode
        C80_COSTS.cycles(ops) for ops in plain_crc.values()) + C80_COSTS.cycles(
        aes128_block_ops())
    sync = rx_frame_ops("SYNC", database_message("SYNC").length, "accepted", auth=True)
    assert "auth" in sync and "decode" in sync  # the tick's SYNC stays in the SYNC interrupt


@pytest.mark.parametrize("auth", [False, True], ids=["plain", "auth"])
def test_the_meter_charges_what_the_nominal_model_says(auth: bool) -> None:
    meter = TickMeter("adaptive", auth=auth)
    for name in rx_frame_names(8):
        meter.frame_in(name, database_message(name).length, "accepted")
    tick = meter.tick(computed=True)
    nominal = cycles_per_tick("adaptive", 8, auth=auth)
    assert (tick.cycles, tick.reply_cycles) == (nominal.cycles, nominal.reply_cycles)
    assert tick.breakdown().reply_cycles == tick.reply_cycles
    assert tick.reply_time_s == pytest.approx(tick.reply_cycles * 50e-9)
