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
def test_auth_adds_every_frames_mac_to_the_tick(kind: str) -> None:
    plain = cycles_per_tick(kind, 8)
    secured = cycles_per_tick(kind, 8, auth=True)
    macs = sum(C80_COSTS.cycles(mac_verify_ops(name)) for name in rx_frame_names(8))
    macs += sum(C80_COSTS.cycles(mac_sign_ops(name)) for name in TX_FRAME_NAMES)
    assert secured.cycles - plain.cycles == macs
    assert plain.reply_cycles == plain.cycles  # without SecOC the whole tick is on the path


@pytest.mark.parametrize("kind", KINDS)
def test_only_syncs_check_and_commands_signature_delay_the_reply(kind: str) -> None:
    plain = cycles_per_tick(kind, 8)
    secured = cycles_per_tick(kind, 8, auth=True)
    on_path = C80_COSTS.cycles(mac_verify_ops("SYNC")) + C80_COSTS.cycles(mac_sign_ops("COMMAND"))
    assert secured.reply_cycles - plain.cycles == on_path
    assert set(secured.ops) >= OFF_REPLY_PATH_PARTS | {"auth"}


def test_a_frame_failing_its_mac_costs_the_check_but_no_decode() -> None:
    length = database_message("SENSOR").length
    failed = rx_frame_ops("SENSOR", length, "auth", auth=True)
    assert "decode" not in failed and "auth_rx" in failed
    assert "auth_rx" not in rx_frame_ops("SENSOR", length, "range", auth=True)  # before the MAC
    assert "auth_rx" not in rx_frame_ops("SENSOR", length, "accepted")  # SecOC off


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
