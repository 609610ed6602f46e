"""``dualarm-hil evaluate --quick``: every controller over the quick set on the real bus."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from dualarm_hil.dsp_target.controller import DEFAULT_GAINS
from dualarm_hil.tools.evaluate import BOUND_RAD, CONTROLLERS, QUICK_SET, available
from dualarm_hil.tools.tune import CHATTER_SHARE


@pytest.fixture(scope="module")
def quick(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("evaluate")
    done = subprocess.run(
        [sys.executable, "-m", "dualarm_hil", "evaluate", "--quick", "--json", "--jobs", "2",
         "--out", str(out)], capture_output=True, text=True, timeout=1800,
        stdin=subprocess.DEVNULL)
    assert done.returncode == 0, done.stderr[-2000:]
    return out, json.loads((out / "evaluation.json").read_text())


TUNED = {e.label for e in CONTROLLERS if e.gains == DEFAULT_GAINS[e.controller]}


@pytest.mark.hil
@pytest.mark.slow
def test_every_controller_stays_bounded_smooth_and_out_of_the_safe_state(
    quick: tuple[Path, dict[str, Any]],
) -> None:
    """Each controller with its default (tuned) gains; the other sets are only run (the
    ω = 10 PID leaves the 0.5 rad bound on D at 6 kg, the ω = 10 adaptive set and the
    derived reading chatter above 1 %: the table reports it)."""
    _, data = quick
    runs = data["runs"]
    assert len(runs) == len(available(CONTROLLERS)) * len(QUICK_SET)
    assert {r["controller"] for r in runs} >= TUNED
    for run in runs:
        where = f"{run['controller']} on {run['scenario']}"
        assert run["exit_code"] in (0, 1), where
        assert len(run["rms_rad"]) == 8 and max(run["rms_rad"]) > 0, where
        if run["controller"] not in TUNED:
            continue
        assert run["exit_code"] == 0, where
        assert run["safe_state"] is None, where
        assert run["max_abs_error_rad"] < BOUND_RAD, where
        assert run["chatter_share"] <= CHATTER_SHARE, f"{where}: {run['chatter_share']:.2%}"


@pytest.mark.hil
@pytest.mark.slow
def test_table_and_figure_are_written(quick: tuple[Path, dict[str, Any]]) -> None:
    out, data = quick
    table = (out / "evaluation.md").read_text()
    for entry in available(CONTROLLERS):
        assert f"| {entry.label} | `{entry.gains}` |" in table
    for case in QUICK_SET:
        assert f"| {case.name} |" in table
    assert (out / "evaluation.png").stat().st_size > 10_000
    rows = {row["controller"]: row for row in data["summary"]}
    for run in data["runs"]:  # the summary's worst is the worst run's mean
        row = rows[run["controller"]]
        assert row["worst_rms_mrad"] >= 1e3 * sum(run["rms_rad"]) / 8 - 1e-9
