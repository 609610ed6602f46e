"""One meaning of late and missing: the telemetry flags, the summary's counts and the
watchdog agree, on runs with injected delay and drops (real processes over uvcan)."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest

from dualarm_hil.host.clocks import WallClock
from dualarm_hil.host.linktiming import link_timing
from dualarm_hil.host.outcomes import CommandOutcomes
from dualarm_hil.host.telemetry import Telemetry
from dualarm_hil.protocol.bus import BusSpec
from tests.host.test_run_e2e import _run

pytestmark = pytest.mark.hil

#: COMMAND's ID (0x020): uplink faults on it only.
COMMAND = "0x020"


def _agree(out: Path, summary: dict[str, object]) -> Telemetry:
    rows = Telemetry(out / "telemetry.csv")
    late, missing = rows.column("late"), rows.column("missing")
    assert len(rows) == summary["ticks"]
    assert int(late.sum()) == summary["late_commands"]
    assert int(missing.sum()) == summary["missing_commands"]
    assert not np.any((late == 1) & (missing == 1))  # one outcome per tick
    assert summary["commands_received"] == summary["ticks"] - summary["missing_commands"]
    latency = rows.column("latency_s")
    assert np.all(np.isnan(latency) == (missing == 1))  # a latency exactly when it came
    assert np.all((latency > 1e-3 * (1 + 1e-9)) == (late == 1))
    return rows


def test_lock_step_late_and_dropped_commands_agree_with_the_watchdog(tmp_path: Path) -> None:
    out = tmp_path / "run"
    code, summary = _run(out, "--duration", "0.8", "--no-plot",
                         "--fault", f"latency=0.5ms,dir=up,ids={COMMAND}@0.1..0.2",
                         "--fault", f"drop=0.05,dir=up,ids={COMMAND}@0.3..0.5",
                         "--fault", f"drop=1,dir=up,ids={COMMAND}@0.6..0.7")
    assert code == 1  # the 100 ms without any command ends in the safe state
    rows = _agree(out, summary)
    late, missing = rows.column("late"), rows.column("missing")
    assert late[100:200].all() and not late[:100].any()  # 0.83 + 0.5 ms > 1 ms
    assert 0 < missing[300:500].sum() < 200
    safe = summary["safe_state"]
    assert isinstance(safe, dict) and safe["cause"] == "missing commands"
    # the watchdog tripped on the 3rd period in a row without a command, and not before
    tick = safe["tick"]
    assert tick == 602 and missing[600:603].all()
    streaks = np.convolve(missing[:tick], np.ones(3), "valid")
    assert streaks.max() < 3 or np.flatnonzero(streaks == 3)[0] + 2 == tick


def test_wall_clock_late_and_missing_agree(tmp_path: Path) -> None:
    """Late ones come from the delay, from this loaded machine too (marked late in their
    row when they arrive after it was written); missing ones from the drops."""
    out = tmp_path / "run"
    code, summary = _run(out, "--clock", "wall", "--duration", "1.5", "--no-plot",
                         "--watchdog-periods", "5000",
                         "--fault", f"latency=1.2ms,dir=up,ids={COMMAND}@0.3..0.4",
                         "--fault", f"drop=0.05,dir=up,ids={COMMAND}")
    # completed (exit 1 only from the scenario's pass criterion: not what this test is about)
    assert code in (0, 1) and summary["complete"], summary["exit_reason"]
    rows = _agree(out, summary)
    t = rows.column("t_s")
    assert rows.column("late")[(t >= 0.3) & (t < 0.4)].mean() > 0.8
    assert summary["missing_commands"] > 0


def test_commands_have_one_outcome_each() -> None:
    outcomes = CommandOutcomes(1e-3)
    assert outcomes.classify(0, 0.8e-3, 0) == "on_time"
    assert outcomes.classify(0, 0.9e-3, 0) is None  # a repeat does not count twice
    assert outcomes.classify(1, 2.2e-3, 2) == "late"
    assert outcomes.classify(2, math.nan, 2) == "late"
    assert outcomes.classify(3, 0.2, 200) is None  # beyond the horizon: stays missing
    for tick in range(5):
        outcomes.close_period(tick)
    assert (outcomes.on_time, outcomes.late, outcomes.missing) == (1, 2, 2)


def test_a_host_that_starts_a_period_late_lost_it() -> None:
    clock = WallClock(link_timing(BusSpec.parse("uvcan:lost"), 1e-3))
    clock.start()
    time.sleep(0.004)  # the host is busy elsewhere: tick 1 was due 1 ms before now
    clock.begin_period(1)
    assert clock.host_lost_period(1)
    clock.begin_period(int((time.perf_counter() - clock._t0) / 1e-3) + 3)  # on time
    assert not clock.host_lost_period(2)
