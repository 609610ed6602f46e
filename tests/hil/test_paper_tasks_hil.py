"""HIL runs of the paper's Cartesian tasks: the real target and host processes over the
userspace vcan, lock-step. Each test states the outcome it demands and where its bound
comes from."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from dualarm_hil.tools.hil import HilRunner

pytestmark = pytest.mark.hil

#: RP of 3 cycles (4 kg, +6 %, resolver noise 1 count, seed 0), measured once on this
#: code: 5.37 mm left, 5.43 mm right (the adaptive law still pulls J2 out of its
#: gravity sag over the first cycles). The bound leaves room for tuning changes.
RP_3_CYCLES_BOUND_MM = 10.0


def _scenario(tmp_path: Path, name: str, text: str) -> str:
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return str(path)


def test_repeatability_run_gives_a_finite_rp_below_its_bound(hil: HilRunner,
                                                              tmp_path: Path) -> None:
    scenario = _scenario(tmp_path, "rep", """
trajectory = "repeatability"
payload_kg = [4.0, 4.0]
duration_s = 5.6
faults = ["sensor=noise:1"]
[task]
cycles = 3
""")
    run = hil(scenario, plot=True)
    assert run.exit_code == 0, run.stderr
    figures = run.summary["repeatability"]
    for arm in ("left", "right"):
        assert figures[arm]["n"] == 3
        assert math.isfinite(figures[arm]["rp_mm"])
        assert 0.0 < figures[arm]["rp_mm"] < RP_3_CYCLES_BOUND_MM
    assert (run.run_dir / "repeatability.png").is_file()
