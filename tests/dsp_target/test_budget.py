"""The cycle-budget model: counts tied to the controller's code, cost sums, overrun math."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from dualarm_hil.dsp_target.budget import (
    C80_COSTS,
    OP_NAMES,
    RX_STAGES,
    BudgetError,
    CostTable,
    CycleCount,
    DspClock,
    OpCount,
    compute_ops,
    cycles_per_tick,
    database_message,
    overrun_s,
    rx_frame_names,
    rx_frame_ops,
    shortest_period_s,
)
from dualarm_hil.dsp_target.budget_reference import ScalarReference, Tally
from dualarm_hil.dsp_target.controller import make_controller
from dualarm_hil.dsp_target.gains import load_gains
from dualarm_hil.tools.cli import main

CASES = [
    pytest.param(kind, structure, drive, n, id=f"{kind}-{structure}-{drive}-n{n}")
    for kind, structure in (("adaptive", "full"), ("adaptive", "decentralized"),
                            ("pid", "decentralized"), ("pid-ff", "decentralized"))
    for drive in ("current", "pwm")
    for n in (4, 8)
]
TICKS = 5
SATURATING_TICK = 3


def _inputs(rng: np.random.Generator, n: int, tick: int, counts: np.ndarray):
    """Counts and a reference; on SATURATING_TICK the reference is far off (drives clip)."""
    counts = counts + rng.integers(-60, 60, n)
    spread = 3.0 if tick == SATURATING_TICK else 0.05
    q_r = rng.uniform(-spread, spread, n).astype(np.float32)
    qd_r = rng.uniform(-0.5, 0.5, n).astype(np.float32)
    qdd_r = rng.uniform(-5.0, 5.0, n).astype(np.float32)
    return counts, q_r, qd_r, qdd_r


@pytest.mark.parametrize(("kind", "structure", "drive", "n"), CASES)
def test_scalar_reference_computes_what_the_controller_computes_and_counts_match(
    kind: str, structure: str, drive: str, n: int
) -> None:
    # the scalar reference has no leakage or projection (robust_ops counts them in closed
    # form): a set without them, whose rates are large enough to show in a few ticks
    gains = load_gains("adaptive-omega10")
    controller = make_controller(kind, gains, structure, drive, n_joints=n, period_s=0.001)
    reference = ScalarReference(kind, gains, n, structure, drive, period_s=0.001)
    rng = np.random.default_rng(7)
    counts = rng.integers(-40_000, 40_000, n)
    saw_saturation = False
    for tick in range(TICKS):
        counts, q_r, qd_r, qdd_r = _inputs(rng, n, tick, counts)
        out = controller.step(counts, q_r, qd_r, qdd_r)
        tally = Tally()
        command = np.array(
            reference.step(tally, list(counts), list(q_r), list(qd_r), list(qdd_r)),
            dtype=np.float32,
        )
        assert command.dtype == np.float32
        # full blocks: numpy's matmul may sum in another order (an ULP or so)
        np.testing.assert_allclose(command, out.command, rtol=1e-5, atol=1e-7)
        assert reference.saturated == out.saturated.tolist()
        saturated = int(out.saturated.sum())
        saw_saturation |= saturated > 0
        if tick == 0:
            continue  # the first tick has no previous count: no velocity step
        assert tally.ops() == compute_ops(kind, n, structure, drive, saturated)
    assert saw_saturation, "the saturating tick did not clip any drive"


def test_reference_differs_when_the_law_differs() -> None:
    """The comparison above can fail: another gain set gives another command."""
    gains = load_gains("adaptive-omega10")
    other = dataclasses.replace(
        gains, adaptation=dataclasses.replace(gains.adaptation, p1=gains.adaptation.p1 * 2.0)
    )
    controller = make_controller("adaptive", gains, "full", n_joints=4)
    reference = ScalarReference("adaptive", other, 4, "full")
    # Small errors: no drive saturates, so the gains show in the command.
    values = ([0, 0, 0, 0], [2e-3] * 4, [0.0] * 4, [0.0] * 4)
    for _ in range(2):
        out = controller.step(*values).command
        command = reference.step(Tally(), *values)
    assert not np.allclose(command, out, rtol=1e-5)


@pytest.mark.parametrize("n", [4, 8], ids=["n4", "n8"])
def test_full_structure_costs_more_than_decentralized_by_the_block_terms(n: int) -> None:
    full = compute_ops("adaptive", n, "full")["law"]
    diagonal = compute_ops("adaptive", n, "decentralized")["law"]
    # 5 gains × n rows × (s − 1) extra columns, 5 multiplies each
    assert full.fmul - diagonal.fmul == 5 * n * 3 * 5
    assert compute_ops("adaptive", n, "full")["law"].fdiv == 0


def test_cost_table_sums_count_times_cost() -> None:
    ops = OpCount(fadd=3, fmul=2, fdiv=1, fsqrt=1, load=5, branch=2, io_word=1,
                  interrupt_entry=1, interrupt_exit=1)
    expected = 3 * 1 + 2 * 1 + 10 + 14 + 5 * 1 + 2 * 2 + 4 + 24 + 16
    assert C80_COSTS.cycles(ops) == expected
    slower = dataclasses.replace(C80_COSTS, fdiv=30)
    assert slower.cycles(ops) == expected + 20


def test_cycle_count_is_the_sum_of_its_parts_and_follows_the_table() -> None:
    count = cycles_per_tick("adaptive", 8, "full")
    assert count.cycles == sum(count.cycles_by_part().values())
    total = count.total_ops()
    assert count.cycles == C80_COSTS.cycles(total)
    dearer = dataclasses.replace(C80_COSTS, fmul=C80_COSTS.fmul + 1)
    assert cycles_per_tick("adaptive", 8, "full", costs=dearer).cycles == (
        count.cycles + total.fmul
    )


def test_crc_part_is_four_cycles_per_byte_of_the_dbc_frames() -> None:
    n = 8
    count = cycles_per_tick("pid", n)
    frames = [*rx_frame_names(n), "COMMAND", "STATUS"]
    crc_bytes = sum(2 + database_message(name).length - 1 for name in frames)
    rx_compare = len(rx_frame_names(n)) * (1 + 1 + 2)  # load, int_alu, branch
    tx_store = 2
    assert count.cycles_by_part()["crc"] == 4 * crc_bytes + rx_compare + tx_store


def test_rx_stages_cost_more_the_further_the_handler_gets() -> None:
    length = database_message("SENSOR").length
    cycles = [
        C80_COSTS.cycles(sum(rx_frame_ops("SENSOR", length, stage).values(), OpCount()))
        for stage in ("unknown", "length", "crc", "stale", "accepted")
    ]
    assert cycles == sorted(cycles) and len(set(cycles)) == len(cycles)
    assert set(RX_STAGES) >= {"unknown", "length", "crc", "stale", "accepted"}


def test_more_joints_cost_more_and_clock_scales_time() -> None:
    for kind, structure in (("adaptive", "full"), ("pid", "decentralized")):
        cycles = [cycles_per_tick(kind, n, structure).cycles for n in (2, 4, 8)]
        assert cycles == sorted(cycles) and len(set(cycles)) == 3
    slow = cycles_per_tick("pid", 4, clock=DspClock(cycle_s=100e-9))
    fast = cycles_per_tick("pid", 4)
    assert slow.cycles == fast.cycles
    assert slow.time_s == pytest.approx(2.0 * fast.time_s)
    assert fast.time_s == pytest.approx(fast.cycles * 50e-9)


def test_overrun_is_the_excess_over_the_budget() -> None:
    assert overrun_s(20_000, 1e-3) == 0.0  # exactly 1 ms at 50 ns
    assert overrun_s(20_001, 1e-3) == pytest.approx(50e-9)
    assert overrun_s(30_000, 1e-3) == pytest.approx(0.5e-3)
    assert overrun_s(12_000, 1e-3, max_share=0.5) == pytest.approx(0.1e-3)
    assert overrun_s(10_000, 1e-3, max_share=0.5) == 0.0
    assert overrun_s(10_000, 1e-3, clock=DspClock(cycle_s=200e-9)) == pytest.approx(1e-3)


def test_share_fits_and_shortest_period_agree() -> None:
    count = cycles_per_tick("adaptive", 8, "full")
    shortest = count.shortest_period_s()
    assert count.share_of_period(shortest) == pytest.approx(1.0)
    assert count.fits(shortest * 1.001) and not count.fits(shortest * 0.999)
    assert shortest_period_s("adaptive", 8, "full", max_share=0.5) == pytest.approx(2 * shortest)


@pytest.mark.parametrize(
    ("call", "field"),
    [
        pytest.param(lambda: overrun_s(10, 0.0), "period_s", id="period"),
        pytest.param(lambda: overrun_s(10, 1e-3, max_share=1.5), "max_share", id="share"),
        pytest.param(lambda: overrun_s(-1, 1e-3), "cycles", id="cycles"),
        pytest.param(lambda: DspClock(cycle_s=0.0), "cycle_s", id="clock"),
        pytest.param(lambda: CostTable(fmul=-1), "fmul", id="cost"),
        pytest.param(lambda: cycles_per_tick("lqr", 4), "kind", id="kind"),
        pytest.param(lambda: cycles_per_tick("adaptive", 4, "banded"), "structure", id="structure"),
        pytest.param(lambda: cycles_per_tick("adaptive", 6, "full"), "n", id="n-arms"),
        pytest.param(lambda: cycles_per_tick("pid", 9), "n", id="n-dbc"),
        pytest.param(lambda: cycles_per_tick("pid", 4, drive_mode="volts"), "drive_mode",
                     id="drive"),
    ],
)
def test_bad_arguments_are_one_line_errors_naming_the_field(call, field: str) -> None:
    with pytest.raises(BudgetError) as error:
        call()
    assert str(error.value).startswith(field) or f" {field} " in str(error.value)
    assert "\n" not in str(error.value)


def test_op_names_and_table_agree() -> None:
    assert [name for name, _ in C80_COSTS.rows()] == list(OP_NAMES)
    assert isinstance(cycles_per_tick("pid", 2), CycleCount)


def test_budget_command_json_matches_the_model(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["budget", "--json", "--period", "0.0005", "--clock-ns", "25"])
    assert exit_info.value.code == 0
    data = json.loads(capsys.readouterr().out)
    assert len(data["rows"]) == 14  # 4 controllers × n = 2, 4, 8; computed torque 4, 8 only
    clock = DspClock(cycle_s=25e-9)
    for row in data["rows"]:
        kind, _, structure = row["controller"].partition("/")
        structure = structure or "decentralized"
        expected = cycles_per_tick(kind, row["n"], structure, clock=clock)
        assert row["cycles"] == expected.cycles
        assert row["share_of_period"] == pytest.approx(expected.share_of_period(0.0005))
        assert row["fits"] == expected.fits(0.0005)


def test_budget_command_table_and_bad_option(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["budget"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 2 + 14
    last = out[-1].split()
    assert last[0] == "computed-torque"
    assert last[2] == str(cycles_per_tick("computed-torque", 8).cycles)
    with pytest.raises(SystemExit) as exit_info:
        main(["budget", "--clock-ns", "0"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--clock-ns" in err[0]
