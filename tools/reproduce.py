"""``dualarm-hil reproduce``: every experiment of the paper's section IV on the real bench.

Each experiment is one or more ``dualarm-hil run`` processes (the real target and host
over the userspace vcan, lock-step), as many at once as there are cores; then
``DIR/REPORT.md`` has one section per paper figure or task: our figure, the paper's
claim in one line, our numbers, and a verdict (reproduced / differs, and how).

| profile | what it is for                                   | typical wall time, 2 cores |
|---------|--------------------------------------------------|----------------------------|
| full    | the paper's durations, 30 ISO cycles, 48 peg trials | see docs/reproduce/REPORT.md |
| quick   | shorter runs, 8 cycles, 6 peg trials              | (same)                     |
| smoke   | fractions of a second: checks the report's plumbing; numbers meaningless | |

Exit code 0 when every run completed (a verdict "differs" is a result, not a failure),
1 when a run failed, 2 on bad usage.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import click
import numpy as np
import tomli_w

from dualarm_hil.tools.hil import HilRun, run_scenario

#: A verdict's words.
REPRODUCED, DIFFERS, NOT_RUN = "reproduced", "differs", "not run"
#: "Small error" (the paper's words) made a number: max |e| on every joint.
SMALL_ERROR_RAD = np.deg2rad(3.0)
MIN_PEAK_VELOCITY_RAD_S = 0.1
#: Wall time one run may take (a loaded machine runs the 51 s repeatability test slowly).
RUN_TIMEOUT_S = 7200.0


@dataclass(frozen=True)
class Profile:
    """Durations and campaign sizes of one reproduction."""

    name: str
    joint_s: float
    b_s: float
    disturbance_s: float
    cycles: int
    peg_clearances_mm: tuple[float, ...]
    peg_errors_mm: tuple[float, ...]
    peg_s: float
    #: Simulated time of the repeatability run (None: the cycles' own duration).
    repeatability_s: float | None = None
    #: Peg trials per (clearance, lateral error) cell, each with its own seed (the error's
    #: direction is drawn from the run's seed).
    peg_trials: int = 1

    def peg_keys(self, clearance_mm: float, error_mm: float) -> list[tuple[str, int]]:
        """(run key, seed) of each trial of one cell (seed 0 keeps the plain key)."""
        base = f"peg-c{clearance_mm:g}-e{error_mm:g}"
        return [(base if seed == 0 else f"{base}-s{seed}", seed)
                for seed in range(self.peg_trials)]


PROFILES = {
    "full": Profile("full", 5.0, 8.0, 4.0, 30, (0.5, 1.0), (0.0, 1.0, 2.0, 3.0, 5.0, 8.0), 2.9,
                    peg_trials=4),
    "quick": Profile("quick", 2.5, 6.5, 2.5, 8, (0.5, 1.0), (0.0, 3.0, 8.0), 2.9),
    "smoke": Profile("smoke", 0.3, 0.3, 0.3, 2, (0.5,), (0.0,), 0.3, 0.3),
}


@dataclass
class Job:
    """One run: its key, scenario (shipped name or a TOML written in DIR) and options."""

    key: str
    scenario: str
    options: dict[str, Any] = field(default_factory=dict)
    faults: tuple[str, ...] = ()


def _toml(out: Path, key: str, values: dict[str, Any]) -> str:
    path = out / "scenarios" / f"{key}.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(tomli_w.dumps(values))
    return str(path)


#: The 20 N·s disturbance of the HIL test: 100 N along −z at the left hand for 0.2 s.
DISTURBANCE = "disturb=force:0:0:-100,arm=left,shape=impulse@{start}..{end}"


def jobs_for(profile: Profile, out: Path) -> list[Job]:
    """Every run of a reproduction."""
    p = profile
    jobs = [
        Job("C-4kg", "paper-joint-4kg", {"duration": p.joint_s}),
        Job("D-4kg", "paper-velocity-D", {"duration": p.joint_s}),
        Job("PID-4kg", "paper-pid-4kg", {"duration": p.joint_s}),
        Job("C-6kg", "paper-joint-6kg", {"duration": p.joint_s}),
        Job("B-path", "b-shape", {"duration": p.b_s}),
        Job("disturbance", "paper-joint-4kg", {"duration": p.disturbance_s},
            (DISTURBANCE.format(start=0.4 * p.disturbance_s, end=0.4 * p.disturbance_s + 0.2),)),
        Job("repeatability", _toml(out, "repeatability", {
            "description": "ISO 9283 cycles", "trajectory": "repeatability",
            "payload_kg": [4.0, 4.0], "uncertainty": 0.06, "faults": ["sensor=noise:1"],
            "duration_s": p.repeatability_s or 0.5 + p.cycles * 1.7,
            "task": {"cycles": p.cycles}})),
    ]
    for clearance in p.peg_clearances_mm:
        for error in p.peg_errors_mm:
            for key, seed in p.peg_keys(clearance, error):
                jobs.append(Job(key, _toml(out, key, {
                    "trajectory": "peg-in-hole", "payload_kg": [4.0, 0.0], "uncertainty": 0.06,
                    "duration_s": p.peg_s, "seed": seed,
                    "task": {"clearance_mm": clearance, "chamfer_mm": 1.0,
                             "lateral_error_mm": error}})))
    return jobs


def run_jobs(jobs: Sequence[Job], out: Path, workers: int,
             on_done: Callable[[Job, HilRun | None], None]) -> dict[str, HilRun | None]:
    """All runs, ``workers`` at a time; a run that leaves no summary maps to None."""
    results: dict[str, HilRun | None] = {}

    def one(job: Job) -> HilRun | None:
        try:
            return run_scenario(job.scenario, out=out / "runs" / job.key, faults=job.faults,
                                plot=True, timeout_s=RUN_TIMEOUT_S, **job.options)
        except (RuntimeError, subprocess.TimeoutExpired):
            return None  # reported as "not run", the other sections still get written

    with ThreadPoolExecutor(max_workers=workers) as pool:
        futures = {pool.submit(one, job): job for job in jobs}
        for future in as_completed(futures):
            job = futures[future]
            results[job.key] = future.result()
            on_done(job, results[job.key])
    return results


def _finished_run(run_dir: Path) -> HilRun | None:
    """A run directory left by an earlier reproduction (None unless it completed)."""
    path = run_dir / "summary.json"
    if not path.is_file():
        return None
    summary = json.loads(path.read_text())
    if not summary.get("complete"):
        return None
    return HilRun(run_dir, int(summary.get("exit_code", 1)), summary, "", "")


# --------------------------------------------------------------------- the report
@dataclass
class Section:
    """One section of REPORT.md."""

    title: str
    claim: str
    figures: list[str]
    numbers: list[str]
    verdict: str

    def markdown(self) -> str:
        lines = [f"## {self.title}", "", f"**Paper:** {self.claim}", ""]
        lines += [f"![{Path(f).stem}]({f})" for f in self.figures]
        lines += ["", *self.numbers, "", f"**Verdict:** {self.verdict}", ""]
        return "\n".join(lines)


class Report:
    """Figures copied next to REPORT.md, sections built from the runs' summaries."""

    def __init__(self, out: Path, runs: dict[str, HilRun | None]) -> None:
        self.out = out
        self.runs = runs
        (out / "figures").mkdir(parents=True, exist_ok=True)

    def figure(self, key: str, name: str) -> list[str]:
        """Copy run ``key``'s ``name`` PNG as figures/KEY-NAME; its relative path."""
        run = self.runs.get(key)
        source = run.run_dir / name if run is not None else None
        if source is None or not source.is_file():
            return []
        target = self.out / "figures" / f"{key}-{name}"
        shutil.copyfile(source, target)
        return [str(target.relative_to(self.out))]

    def summary(self, key: str) -> dict[str, Any] | None:
        run = self.runs.get(key)
        return None if run is None else run.summary


def _mrad(values: Sequence[float | None]) -> str:
    return ", ".join("—" if v is None else f"{v * 1e3:.2f}" for v in values)


def _joint_numbers(summary: dict[str, Any]) -> list[str]:
    return [
        f"- RMS position error per joint (mrad): {_mrad(summary['rms_position_error_rad'])}",
        f"- max position error per joint (mrad): {_mrad(summary['max_position_error_rad'])}",
        f"- RMS velocity error per joint (mrad/s): {_mrad(summary['rms_velocity_error_rad_s'])}",
        f"- safe state: {summary['safe_state']}; late {summary['late_commands']}, missing "
        f"{summary['missing_commands']}; {summary['sim_time_s']:.2f} s simulated, "
        f"exit: {summary['exit_reason']}",
    ]


def _tracking_verdict(summary: dict[str, Any] | None) -> str:
    if summary is None:
        return f"{NOT_RUN}: the run left no summary"
    worst = max(v for v in summary["max_position_error_rad"] if v is not None)
    if summary["safe_state"] is None and worst < SMALL_ERROR_RAD:
        return (f"{REPRODUCED}: tracked without a safe state; worst max |e| "
                f"{np.rad2deg(worst):.2f}° < 3°")
    return (f"{DIFFERS}: worst max |e| {np.rad2deg(worst):.2f}° (bound 3°), safe state "
            f"{summary['safe_state']}")


def _tracking_section(report: Report, key: str, title: str, claim: str) -> Section:
    summary = report.summary(key)
    numbers = _joint_numbers(summary) if summary else []
    figures = report.figure(key, "tracking.png") + report.figure(key, "errors.png")
    return Section(title, claim, figures, numbers, _tracking_verdict(summary))


def section_velocity(report: Report) -> Section:
    key = "D-4kg"
    summary = report.summary(key)
    numbers: list[str] = []
    verdict = f"{NOT_RUN}: the run left no summary"
    run = report.runs.get(key)
    if summary and run is not None:
        telemetry = run.telemetry
        qd_r, qd, qd_est = (telemetry.joints(n) for n in ("qd_r", "qd", "qd_est"))
        peak = np.abs(qd_r).max(axis=0)
        rms = np.sqrt(np.mean((qd_r - qd) ** 2, axis=0))
        rms_est = np.sqrt(np.mean((qd_est - qd) ** 2, axis=0))
        numbers = [f"- RMS velocity error (true) per joint (mrad/s): {_mrad(list(rms))}",
                   f"- RMS error of the target's estimate (counts/Ts) against the true velocity "
                   f"(mrad/s): {_mrad(list(rms_est))}",
                   f"- peak reference velocity per joint (rad/s): "
                   f"{', '.join(f'{v:.2f}' for v in peak)}"]
        # joints that barely move are judged against 0.1 rad/s, not their tiny peak
        ratio = float(np.max(rms / np.maximum(peak, MIN_PEAK_VELOCITY_RAD_S)))
        good = summary["safe_state"] is None and ratio < 0.1
        verdict = (f"{REPRODUCED if good else DIFFERS}: worst RMS velocity error is "
                   f"{ratio * 100:.1f} % of the joint's peak reference velocity (bound 10 %)")
    return Section("IV.1 Figs. 5–6 — velocity tracking, trajectory D, 4 kg, +6 % inertia",
                   "the adaptive controller tracks the velocity trajectories D with good "
                   "performance despite payload and inertia uncertainty.",
                   report.figure(key, "tracking.png") + report.figure(key, "errors.png"),
                   numbers, verdict)


def section_b_path(report: Report) -> Section:
    key = "B-path"
    summary = report.summary(key)
    numbers: list[str] = []
    verdict = f"{NOT_RUN}: the run left no summary"
    if summary and "rms_cartesian_error_mm" in summary:
        rms, peak = summary["rms_cartesian_error_mm"], summary["max_cartesian_error_mm"]
        numbers = [f"- RMS Cartesian error (left, right): {rms[0]:.2f}, {rms[1]:.2f} mm",
                   f"- max Cartesian error (left, right): {peak[0]:.2f}, {peak[1]:.2f} mm",
                   "- the B is 160 mm high; the error is the FK of the true joints against "
                   "the commanded Cartesian path"]
        verdict = (f"{REPRODUCED} (the B is drawn; the paper gives no error to compare): "
                   f"RMS {max(rms):.2f} mm = {max(rms) / 160 * 100:.1f} % of the letter's height")
    return Section("IV.2 Fig. 10 — the B-shaped path in Cartesian space, 4 kg",
                   "the dual-arm robot follows the B-shaped reference trajectory in Cartesian "
                   "space.", report.figure(key, "cartesian.png"), numbers, verdict)


def section_pid(report: Report) -> Section:
    adaptive, pid = report.summary("C-4kg"), report.summary("PID-4kg")
    figures: list[str] = []
    numbers: list[str] = []
    verdict = f"{NOT_RUN}: a run left no summary"
    if adaptive and pid:
        from dualarm_hil.host.plots import plot_compare

        runs = [report.runs["C-4kg"], report.runs["PID-4kg"]]
        path = report.out / "figures" / "adaptive-vs-pid.png"
        plot_compare([r.run_dir for r in runs if r is not None], ["adaptive", "PID"], path)
        figures = [str(path.relative_to(report.out)), *report.figure("PID-4kg", "tracking.png")]
        a = np.array(adaptive["rms_position_error_rad"], dtype=float)
        b = np.array(pid["rms_position_error_rad"], dtype=float)
        numbers = [f"- RMS position error, adaptive (mrad): {_mrad(list(a))}",
                   f"- RMS position error, PID (mrad): {_mrad(list(b))}",
                   f"- mean over joints: adaptive {a.mean() * 1e3:.2f} mrad, PID "
                   f"{b.mean() * 1e3:.2f} mrad; joints where the adaptive law is better: "
                   f"{int(np.sum(a < b))} of {len(a)}"]
        ratio = b.mean() / a.mean()
        verdict = (f"{REPRODUCED}: the PID's mean RMS error is {ratio:.2f}× the adaptive law's"
                   if ratio > 1 else
                   f"{DIFFERS}: here the PID's mean RMS error is {1 / ratio:.2f}× LOWER than "
                   f"the adaptive law's (same plant, each with its shipped gains)")
    return Section("IV.2 Figs. 13–14, 17 — PID against the adaptive law, trajectory C, 4 kg",
                   "the adaptive scheme shows better control performance than the existing PID "
                   "controller (smaller tracking error, fast adaptation).", figures, numbers,
                   verdict)


#: The extra error (against the undisturbed run) a recovered law may keep from 0.5 s after
#: the push on: the HIL test's bound (tests/hil/test_paper_tasks_hil.py).
RECOVERED_EXTRA_ERROR_RAD = 2e-3
DISTURBANCE_TITLE = "IV.2 Figs. 15–16 — external disturbances, trajectory C, 4 kg"
DISTURBANCE_CLAIM = ("the DSP-based adaptive controller is very robust and adapts fast to "
                     "external disturbances.")


def section_disturbance(report: Report) -> Section:
    key = "disturbance"
    summary = report.summary(key)
    run, reference = report.runs.get(key), report.runs.get("C-4kg")
    numbers: list[str] = []
    verdict = f"{NOT_RUN}: the run (or the undisturbed C-4kg run) left no summary"
    pushes = (summary or {}).get("disturbances") or []
    if summary and run is not None and reference is not None and pushes:
        rows = min(len(run.telemetry), len(reference.telemetry))
        t = run.telemetry.column("t_s")[:rows]
        extra = np.abs(run.telemetry.joints("e")[:rows] - reference.telemetry.joints("e")[:rows])
        start_s, end_s = pushes[0]["start_s"], pushes[0]["end_s"]
        during, after = (t >= start_s) & (t < end_s + 0.5), t >= end_s + 0.5
        if not (during.any() and after.any()):
            return Section(DISTURBANCE_TITLE, DISTURBANCE_CLAIM, report.figure(key, "errors.png"),
                           [f"- the run ended at {t[-1]:.2f} s, before 0.5 s after the push"],
                           f"{NOT_RUN}: the run is too short to judge the recovery")
        peak, kept = extra[during].max(axis=0), extra[after].max(axis=0)
        numbers = [f"- disturbance: `{pushes[0]['spec']}` ({pushes[0]['impulse']:.1f} "
                   f"{pushes[0]['unit']})",
                   f"- extra |e| against the undisturbed run, peak during the push and 0.5 s "
                   f"after (mrad): {_mrad(list(peak))}",
                   f"- extra |e| from 0.5 s after the push to the end (mrad): {_mrad(list(kept))}"]
        good = summary["safe_state"] is None and float(kept.max()) < RECOVERED_EXTRA_ERROR_RAD
        verdict = (f"{REPRODUCED if good else DIFFERS}: the push added up to "
                   f"{peak.max() * 1e3:.2f} mrad; from 0.5 s after it the extra error is at most "
                   f"{kept.max() * 1e3:.2f} mrad (bound {RECOVERED_EXTRA_ERROR_RAD * 1e3:g} mrad)")
    return Section(DISTURBANCE_TITLE, DISTURBANCE_CLAIM, report.figure(key, "errors.png"),
                   numbers, verdict)


def section_peg(report: Report, profile: Profile) -> Section:
    rows = []
    for clearance in profile.peg_clearances_mm:
        for error in profile.peg_errors_mm:
            for key, seed in profile.peg_keys(clearance, error):
                summary = report.summary(key)
                if summary and "peg" in summary:
                    rows.append({**summary["peg"], "seed": seed})
    figures: list[str] = []
    numbers = ["| clearance (mm) | lateral error (mm) | seed | inserted | insertion time (s) | "
               "max contact force (N) | stalled under force | final depth (mm) |",
               "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        time_s = "—" if r["insertion_time_s"] is None else f"{r['insertion_time_s']:.2f}"
        depth = "—" if r["final_depth_mm"] is None else f"{r['final_depth_mm']:.1f}"
        numbers.append(f"| {r['clearance_mm']:g} | {r['lateral_error_mm']:g} | {r['seed']} | "
                       f"{'yes' if r['success'] else 'no'} | {time_s} | "
                       f"{r['max_contact_force_n']:.0f} | {'yes' if r['jammed'] else 'no'} | "
                       f"{depth} |")
    verdict = f"{NOT_RUN}: no trial left a summary"
    if rows:
        path = report.out / "figures" / "peg-success.png"
        plot_peg_success(rows, path)
        first = f"peg-c{profile.peg_clearances_mm[0]:g}-e{profile.peg_errors_mm[0]:g}"
        figures = [str(path.relative_to(report.out)), *report.figure(first, "peg.png")]
        contact = rows[0]["contact"]
        numbers += ["", f"- contact: friction {contact['friction']}, restitution "
                        f"{contact['restitution']}, stiffness {contact['stiffness_n_m']:.0e} N/m, "
                        f"damping {contact['damping_n_s_m']:.0e} N·s/m (ERP "
                        f"{contact['erp_at_0.25ms']:.2f} at a 0.25 ms step, "
                        f"{contact.get('erp_at_1ms', float('nan')):.2f} at 1 ms); chamfer 1 mm; "
                        f"{profile.peg_trials} trial(s) per cell, the direction of the lateral "
                        "error drawn from each trial's seed"]
        done = sum(r["success"] for r in rows)
        verdict = (f"{REPRODUCED} (the task runs; the paper gives no rate): {done} of "
                   f"{len(rows)} trials inserted; see the table for where it stops working")
    return Section("IV.2 Peg-in-hole tasks", "the adaptive controller was tested on peg-in-hole "
                   "tasks in Cartesian space (no figure, no number).", figures, numbers, verdict)


def plot_peg_success(rows: Sequence[dict[str, Any]], path: Path) -> Path:
    """Success rate (over a cell's trials) and mean max contact force against the lateral
    error, one line per clearance."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ok_ax, force_ax) = plt.subplots(1, 2, figsize=(10, 3.8))
    trials = max(sum(1 for r in rows if (r["clearance_mm"], r["lateral_error_mm"]) == key)
                 for key in {(r["clearance_mm"], r["lateral_error_mm"]) for r in rows})
    for index, clearance in enumerate(sorted({r["clearance_mm"] for r in rows})):
        mine = [r for r in rows if r["clearance_mm"] == clearance]
        errors = sorted({r["lateral_error_mm"] for r in mine})
        cells = [[r for r in mine if r["lateral_error_mm"] == e] for e in errors]
        ok_ax.plot(errors, [np.mean([float(r["success"]) for r in c]) for c in cells],
                   f"C{index}o-", label=f"clearance {clearance:g} mm")
        force_ax.plot(errors, [np.mean([r["max_contact_force_n"] for r in c]) for c in cells],
                      f"C{index}o-", label=f"clearance {clearance:g} mm")
    ok_ax.set_ylim(-0.05, 1.05)
    ok_ax.set_ylabel(f"success rate ({trials} trial(s) per point)")
    force_ax.set_ylabel("max contact force (N), mean of the trials")
    for ax in (ok_ax, force_ax):
        ax.set_xlabel("lateral error of the hole (mm)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Peg-in-hole: success rate against the hole's lateral error (chamfer 1 mm)",
                 fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def section_repeatability(report: Report) -> Section:
    key = "repeatability"
    summary = report.summary(key)
    numbers: list[str] = []
    verdict = f"{NOT_RUN}: the run left no summary"
    figures = report.figure(key, "repeatability.png")
    measured = (summary or {}).get("repeatability") or {}
    if summary and any(measured.get(arm) for arm in ("left", "right")):
        for arm in ("left", "right"):
            r = summary["repeatability"].get(arm)
            if r:
                numbers.append(f"- {arm} arm: n = {r['n']}, l̄ = {r['l_mean_mm'] * 1e3:.1f} µm, "
                               f"S_l = {r['s_l_mm'] * 1e3:.1f} µm, **RP = {r['rp_mm']:.3f} mm**"
                               f", AP = {r['ap_mm']:.2f} mm, RP_a/b/c = "
                               f"{', '.join(f'±{v:.2f}' for v in r['rp_abc_mrad'])} mrad")
        numbers.append("- 4 kg per hand, +6 % inertia, resolver noise 1 count std, the pose "
                       "measured as the FK of the true joints at the end of each 0.3 s dwell")
        rp = max(summary["repeatability"][a]["rp_mm"] for a in ("left", "right")
                 if summary["repeatability"].get(a))
        verdict = (f"{REPRODUCED} (the task runs; the paper gives no number): RP = {rp:.3f} mm "
                   "(ISO 9283 RP = l̄ + 3·S_l)")
    return Section("IV.2 Repeating precision tasks (ISO 9283 pose repeatability)",
                   "the controller improves repeating precision (no figure, no number).",
                   figures, numbers, verdict)


def build_report(out: Path, runs: dict[str, HilRun | None], profile: Profile,
                 wall_s: float, workers: int) -> Path:
    """Write DIR/REPORT.md."""
    report = Report(out, runs)
    sections = [
        _tracking_section(report, "C-4kg", "IV.1 Figs. 3–4 — position tracking, trajectory C, "
                          "4 kg, +6 % inertia", "the adaptive controller tracks the position "
                          "trajectories C of each joint with a 4 kg payload and 6 % inertia "
                          "error with small error."),
        section_velocity(report),
        section_b_path(report),
        _tracking_section(report, "C-4kg", "IV.2 Figs. 11–12 — adaptive law, joints 1–2, 4 kg "
                          "(the experiment: the same run as Figs. 3–4)", "position and velocity "
                          "control at joints 1 and 2 with 4 kg show extremely good performance."),
        section_pid(report),
        section_disturbance(report),
        _tracking_section(report, "C-6kg", "IV.2 Figs. 18–21 — all eight joints, 6 kg",
                          "the adaptive controller tracks all eight joints with a 6 kg payload."),
        section_peg(report, profile),
        section_repeatability(report),
    ]
    header = [
        "# Reproduction of the paper's section IV", "",
        f"`dualarm-hil reproduce --profile {profile.name}`: {len(runs)} runs of the real bench "
        f"(target and host processes, userspace vcan, lock-step), {workers} at a time, "
        f"{wall_s:.0f} s wall. Each section: our figure, the paper's claim, our numbers, "
        "a verdict. The paper's Figs. 3–21 are not in its text: only their captions and claims.",
        "", "| section | verdict |", "|---|---|",
        *[f"| {s.title} | {s.verdict.split(':')[0]} |" for s in sections], "",
    ]
    path = out / "REPORT.md"
    path.write_text("\n".join(header + [s.markdown() for s in sections]))
    (out / "verdicts.json").write_text(json.dumps(
        {s.title: s.verdict for s in sections}, indent=2) + "\n")
    return path


@click.command("reproduce")
@click.option("--quick", is_flag=True, help="Shorter runs (profile quick).")
@click.option("--profile", "profile_name", type=click.Choice(sorted(PROFILES)),
              help="full (default), quick, or smoke (plumbing check; numbers meaningless).")
@click.option("--out", type=click.Path(path_type=Path), default=Path("reproduce"),
              show_default=True, help="Directory for REPORT.md, figures and the runs.")
@click.option("--jobs", type=int, default=None, help="Runs at once (default: the cores).")
@click.option("--report-only", is_flag=True,
              help="Run nothing: write REPORT.md from the runs already in DIR/runs.")
def reproduce(quick: bool, profile_name: str | None, out: Path, jobs: int | None,
              report_only: bool) -> int:
    """Run every experiment of the paper's section IV and write DIR/REPORT.md."""
    profile = PROFILES[profile_name or ("quick" if quick else "full")]
    workers = max(1, jobs if jobs is not None else (os.cpu_count() or 1))
    out.mkdir(parents=True, exist_ok=True)
    job_list = jobs_for(profile, out)
    started = time.perf_counter()
    if report_only:
        runs = {job.key: _finished_run(out / "runs" / job.key) for job in job_list}
    else:
        with click.progressbar(length=len(job_list), label=f"reproduce ({profile.name})",
                               file=sys.stderr, show_pos=True) as bar:
            def done(job: Job, run: HilRun | None) -> None:
                bar.update(1)

            runs = run_jobs(job_list, out, workers, done)
    wall_s = time.perf_counter() - started
    path = build_report(out, runs, profile, wall_s, workers)
    failed = [key for key, run in runs.items() if run is None or run.exit_code not in (0, 1)]
    width = max(len(j.key) for j in job_list)
    for job in job_list:
        run = runs.get(job.key)
        state = "no summary" if run is None else run.summary.get("exit_reason", "?")
        click.echo(f"  {job.key:<{width}}  {state}")
    click.echo(f"report: {path}  ({wall_s:.0f} s wall)")
    return 1 if failed else 0
