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


def test_quick_reproduce_fills_every_section_from_measured_runs(tmp_path: Path) -> None:
    """``reproduce --quick`` (about 80 s on two idle cores): every run completes and every
    section has its figure, the paper's claim, numbers and a verdict from the runs."""
    out = tmp_path / "repro"
    done = subprocess.run([sys.executable, "-m", "dualarm_hil", "reproduce", "--quick",
                           "--out", str(out)], capture_output=True, text=True, timeout=1800)
    assert done.returncode == 0, done.stderr[-2000:]
    report = (out / "REPORT.md").read_text()
    lines = report.splitlines()
    for section in SECTIONS:
        heading = next((line for line in lines if line.startswith("## ") and section in line),
                       None)
        assert heading is not None, f"no section for {section}"
    verdicts = [line for line in lines if line.startswith("**Verdict:**")]
    assert len(verdicts) == len(SECTIONS) and report.count("**Paper:**") == len(SECTIONS)
    assert not [v for v in verdicts if "not run" in v], verdicts
    figures = [line.split("(", 1)[1].rstrip(")") for line in lines if line.startswith("![")]
    assert len(figures) >= len(SECTIONS)
    assert all((out / figure).is_file() for figure in figures), figures
    assert "RMS position error per joint (mrad)" in report
    assert "RP = " in report and "trials inserted" in report
