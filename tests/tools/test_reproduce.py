"""`dualarm-hil reproduce`: the report has every section, filled from real runs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from dualarm_hil.tools.reproduce import PROFILES, jobs_for

pytestmark = pytest.mark.hil

SECTIONS = ("Figs. 3–4", "Figs. 5–6", "Fig. 10", "Figs. 11–12", "Figs. 13–14", "Figs. 15–16",
            "Figs. 18–21", "Peg-in-hole", "Repeating precision")


def test_every_profile_runs_every_experiment(tmp_path: Path) -> None:
    for profile in PROFILES.values():
        keys = {job.key for job in jobs_for(profile, tmp_path)}
        assert {"C-4kg", "D-4kg", "PID-4kg", "C-6kg", "B-path", "disturbance",
                "repeatability"} <= keys
        assert any(key.startswith("peg-") for key in keys)
    assert len(jobs_for(PROFILES["full"], tmp_path)) > len(jobs_for(PROFILES["quick"], tmp_path))


def test_peg_trials_of_a_cell_differ_by_seed_and_the_curve_is_a_rate(tmp_path: Path) -> None:
    import tomllib

    from dualarm_hil.tools.reproduce import plot_peg_success

    full = PROFILES["full"]
    keys = full.peg_keys(0.5, 2.0)
    assert [seed for _, seed in keys] == list(range(full.peg_trials)) and full.peg_trials > 1
    assert keys[0][0] == "peg-c0.5-e2"  # the first trial keeps the plain key (its figures)
    jobs = {job.key: job for job in jobs_for(full, tmp_path)}
    seeds = {tomllib.loads(Path(jobs[key].scenario).read_text())["seed"] for key, _ in keys}
    assert seeds == set(range(full.peg_trials))
    rows = [{"clearance_mm": 0.5, "lateral_error_mm": e, "success": ok,
             "max_contact_force_n": 100.0} for e, ok in ((0, True), (0, False), (3, False),
                                                          (3, False))]
    path = plot_peg_success(rows, tmp_path / "peg.png")
    assert path.stat().st_size > 10_000


def test_smoke_reproduce_writes_every_section(tmp_path: Path) -> None:
    # The smoke profile: fractions of a second per run, the report's plumbing end to end.
    out = tmp_path / "repro"
    done = subprocess.run([sys.executable, "-m", "dualarm_hil", "reproduce", "--profile", "smoke",
                           "--out", str(out)], capture_output=True, text=True, timeout=900)
    report = (out / "REPORT.md").read_text()
    assert done.returncode in (0, 1), done.stderr
    for section in SECTIONS:
        heading = next((line for line in report.splitlines()
                        if line.startswith("## ") and section in line), None)
        assert heading is not None, f"no section for {section}"
    assert report.count("**Verdict:**") == len(SECTIONS)
    assert report.count("**Paper:**") == len(SECTIONS)
    # the joint-space sections are filled from the runs: numbers and figures
    assert "RMS position error per joint (mrad)" in report
    for figure in ("C-4kg-tracking.png", "adaptive-vs-pid.png", "B-path-cartesian.png"):
        assert (out / "figures" / figure).is_file()
