"""HIL runs of the paper's Cartesian tasks: the real target and host processes over the
userspace vcan, lock-step. Each test states the outcome it demands and where its bound
comes from."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from dualarm_hil.tools.hil import HilRunner

pytestmark = pytest.mark.hil

#: RP of 3 cycles (4 kg, +6 %, resolver noise 1 count, seed 0, no settle hold), measured
#: once: 5.30 mm on each arm with the first tuned set, 10.17 mm with the retuned default
#: set of 1e4a647 (the adaptive law still pulls J2 out of its gravity sag over the first
#: cycles). The bound leaves room for tuning changes.
RP_3_CYCLES_BOUND_MM = 15.0


def _scenario(tmp_path: Path, name: str, text: str) -> str:
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return str(path)


def test_repeatability_run_gives_a_finite_rp_below_its_bound(hil: HilRunner,
                                                              tmp_path: Path) -> None:
    scenario = _scenario(tmp_path, "rep", """
trajectory = "repeatability"
settle_s = 0.0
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


def _peg_scenario(tmp_path: Path, lateral_error_mm: float, controller: str = "adaptive") -> str:
    return _scenario(tmp_path, f"peg{lateral_error_mm:g}{controller}", f"""
controller = "{controller}"
trajectory = "peg-in-hole"
settle_s = 0.0
payload_kg = [4.0, 0.0]
duration_s = 2.9
[task]
clearance_mm = 0.5
chamfer_mm = 1.0
lateral_error_mm = {lateral_error_mm}
""")


def test_peg_goes_in_at_zero_lateral_error(hil: HilRunner, tmp_path: Path) -> None:
    # With the tuned PID: the default adaptive set's J2 gravity sag brings the peg to the
    # mouth ~4 mm off axis, and it rests on the top (measured: depth 0.04 mm, 885 N).
    run = hil(_peg_scenario(tmp_path, 0.0, "pid"), plot=True)
    assert run.exit_code == 0, run.stderr
    peg = run.summary["peg"]
    assert peg["success"], peg
    assert peg["final_depth_mm"] >= 0.9 * 20.0
    assert 0.0 < peg["insertion_time_s"] < 1.1  # within the 1 s descent (+ its settling)
    assert peg["arm_contacts"] == 0
    assert (run.run_dir / "peg.png").is_file()


def test_peg_jams_on_the_fixture_at_a_large_lateral_error(hil: HilRunner,
                                                          tmp_path: Path) -> None:
    # 8 mm is far beyond clearance + chamfer (1.5 mm): the peg lands on the flat top.
    run = hil(_peg_scenario(tmp_path, 8.0))
    assert run.exit_code == 0, run.stderr
    peg = run.summary["peg"]
    assert not peg["success"], peg
    assert peg["jammed"], peg
    assert peg["max_contact_force_n"] > peg["jam_force_n"]
    assert abs(peg["final_depth_mm"]) < 1.0  # resting on the top, not in the bore


#: A 20 N·s push (100 N down on the left hand, half-sine over 0.8–1.0 s; trajectory C,
#: 4 kg, +6 %, no settle hold). Measured once with the default (retuned) adaptive set: the
#: push adds 18 mrad on J2 while it lasts; from 0.5 s after it the left arm's RMS error per
#: joint is 3.9 / 7.7 / 7.0 / 19.7 mrad against 4.8 / 6.7 / 6.1 / 17.8 undisturbed (at
#: most 1.16x). The adapted gains keep a trace of the push, so the error's time course
#: differs from the undisturbed run's while its size returns: recovery is judged on the RMS.
RECOVERED_RMS_RATIO = 1.5
RECOVERED_RMS_SLACK_RAD = 1e-3


def _rms_rad(error_rad: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(error_rad**2, axis=0))


def test_adaptive_law_recovers_from_a_20_ns_impulse(hil: HilRunner) -> None:
    push = "disturb=force:0:0:-100,arm=left,shape=impulse@0.8..1.0"
    free = hil("paper-joint-4kg", duration=2.5, settle=0)
    pushed = hil("paper-joint-4kg", duration=2.5, faults=[push], plot=True, settle=0)
    assert pushed.exit_code == 0 and pushed.summary["safe_state"] is None
    assert pushed.summary["disturbances"][0]["impulse"] == pytest.approx(20.0)
    kinds = [(e["kind"], e["event"], e["t_s"]) for e in pushed.summary["fault_events"]]
    assert kinds == [("disturb", "start", 0.8), ("disturb", "end", 1.0)]
    t = pushed.telemetry.column("t_s")
    e_pushed, e_free = pushed.telemetry.joints("e"), free.telemetry.joints("e")
    extra = np.abs(e_pushed - e_free)
    during, after = (t >= 0.8) & (t < 1.2), t >= 1.5
    assert extra[during, 1].max() > 3e-3  # the push moved J2 (left shoulder)
    rms_after, rms_free = _rms_rad(e_pushed[after, :4]), _rms_rad(e_free[after, :4])
    assert np.all(rms_after < RECOVERED_RMS_RATIO * rms_free + RECOVERED_RMS_SLACK_RAD)
    assert extra[:, 4:].max() < 1e-9  # the right arm felt nothing
    assert (pushed.run_dir / "errors.png").is_file()
