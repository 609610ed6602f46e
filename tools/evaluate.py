"""Every controller over one evaluation set, on the real bench: ``dualarm-hil evaluate``.

Each (controller, scenario) pair is one ``dualarm-hil run``: the host and the DSP target as
separate processes over a userspace vcan bus, lock-step virtual clock (reproducible), the
scenario's settle hold first (:data:`SETTLE_S`). Runs go in parallel (``--jobs``, default
the number of cores, at most 2 per core's worth of processes).

The evaluation set (:data:`EVALUATION_SET`) is disjoint from the tuner's tuning set
(:data:`tools.tune.TUNING_SET`): trajectories C, D, the B path and C repeated for 60 s at
0, 4 and 6 kg, +20 % inertia, a 4 kg grasp during the motion, 1 ms of extra latency, and
Ts = 0.5 and 2 ms. ``--quick`` runs :data:`QUICK_SET` (three shortened scenarios).

Per run, over the trajectory only (t ≥ settle): RMS position error per joint, max |E|,
peak current as a share of the drive's limit, command chatter (RMS tick-to-tick change of
the command over the whole run, as a share of full scale: the tuner's constraint, bound
:data:`tools.tune.CHATTER_SHARE`), and whether the run reached a safe state.

Outputs in ``--out`` (default ``runs/evaluate``): ``evaluation.json`` (every run),
``evaluation.md`` (the tables the README's comparison section is made of) and
``evaluation.png``. ``--resume`` reads back the runs an earlier (interrupted) evaluation
finished in the same directory with the same gain files and scenarios.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import time
import uuid
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import click
import numpy as np

from dualarm_hil.tools.tune import CHATTER_SHARE, chatter_share

SETTLE_S = 0.5
#: max |E| below which a run counts as bounded (rad), as in the tuner.
BOUND_RAD = 0.5


@dataclass(frozen=True)
class Entry:
    """One controller of the comparison: a kind and a gain set."""

    label: str
    controller: str
    gains: str


CONTROLLERS = (
    Entry("adaptive (tuned)", "adaptive", "tuned"),
    Entry("adaptive ω=10 (old tuned)", "adaptive", "adaptive-omega10"),
    Entry("adaptive, derived reading", "adaptive", "tuned-derived"),
    Entry("PID (tuned)", "pid", "pid"),
    Entry("PID ω=10 (old baseline)", "pid", "pid-omega10"),
    Entry("PID + J·q̈_r (tuned)", "pid-ff", "pid-ff"),
    Entry("computed torque (tuned)", "computed-torque", "computed-torque"),
)


@dataclass(frozen=True)
class Case:
    """One evaluation scenario: ``dualarm-hil run`` options on the base scenario."""

    name: str
    trajectory: str = "C"
    payload_kg: float = 4.0
    duration_s: float = 5.0
    uncertainty: float = 0.06
    period_s: float = 0.001
    faults: tuple[str, ...] = ()

    def options(self) -> dict[str, Any]:
        return {"trajectory": self.trajectory, "payload": self.payload_kg,
                "duration": self.duration_s, "uncertainty": self.uncertainty,
                "period": self.period_s, "settle": SETTLE_S}


def _grasp_at(t_s: float) -> str:
    return f"payload=4,arm=both@{SETTLE_S + t_s:g}"


EVALUATION_SET = (
    Case("C 0 kg", payload_kg=0.0),
    Case("C 4 kg"),
    Case("C 6 kg", payload_kg=6.0),
    Case("D 0 kg", "D", 0.0),
    Case("D 4 kg", "D", 4.0),
    Case("D 6 kg", "D", 6.0),
    Case("B path 4 kg", "b-shape", duration_s=6.0),
    Case("C +20 % inertia", uncertainty=0.2),
    Case("C grasp 4 kg at 1.5 s", payload_kg=0.0, faults=(_grasp_at(1.5),)),
    Case("C +1 ms latency", faults=("latency=1ms,dir=up",)),
    Case("C Ts 0.5 ms", period_s=0.0005),
    Case("C Ts 2 ms", period_s=0.002),
    Case("C periodic 60 s", "C-periodic", duration_s=60.0),
)
QUICK_SET = (
    Case("C 4 kg (2.5 s)", duration_s=2.5),
    Case("D 6 kg (2.5 s)", "D", 6.0, duration_s=2.5),
    Case("C grasp 4 kg at 1 s (2.5 s)", payload_kg=0.0, duration_s=2.5,
         faults=(_grasp_at(1.0),)),
)


@dataclass
class Result:
    """One run's figures (errors over the trajectory only)."""

    controller: str
    scenario: str
    exit_code: int
    rms_rad: list[float]
    max_abs_error_rad: float
    peak_current_share: float
    chatter_share: float
    safe_state: str | None
    run_dir: str
    wall_s: float
    reused: bool = False

    @property
    def mean_rms_rad(self) -> float:
        return float(np.mean(self.rms_rad)) if self.rms_rad else math.inf

    @property
    def bounded(self) -> bool:
        return math.isfinite(self.max_abs_error_rad) and self.max_abs_error_rad < BOUND_RAD


def _current_limits() -> np.ndarray:
    from dualarm_hil.paper.parameters import N_JOINTS, drive_current_limit_a

    return np.array([drive_current_limit_a(j) for j in range(N_JOINTS)])


def _fingerprint(entry: Entry, case: Case) -> str:
    """What a run's result depends on besides the code: the gain file's bytes and the case."""
    from dualarm_hil.dsp_target.gains import resolve_gains_path

    gains = hashlib.sha256(resolve_gains_path(entry.gains).read_bytes()).hexdigest()
    return json.dumps({"gains": gains, "controller": entry.controller, "case": asdict(case)},
                      sort_keys=True)


def run_one(entry: Entry, case: Case, out_dir: Path, resume: bool = False) -> Result:
    """One real-bus run of ``entry`` on ``case``; its figures from telemetry.csv.

    With ``resume``, a finished run of the same gain file and case in ``out_dir`` is read
    back instead of run again."""
    from dualarm_hil.tools.hil import HilRun, run_scenario

    run_dir = out_dir / "runs" / f"{entry.gains}__{_slug(case.name)}"
    stamp, fingerprint = run_dir / "evaluate.json", _fingerprint(entry, case)
    started = time.perf_counter()
    if resume and stamp.is_file() and json.loads(stamp.read_text())["fingerprint"] == fingerprint:
        previous = json.loads(stamp.read_text())
        run = HilRun(run_dir, previous["exit_code"],
                     json.loads((run_dir / "summary.json").read_text()), "", "")
        wall_s, reused = float(previous["wall_s"]), True
    else:
        reused = False
        run = run_scenario("paper-joint-4kg", out=run_dir, faults=case.faults,
                           controller=entry.controller, gains=entry.gains, bus=_bus(case),
                           **case.options())
        wall_s = time.perf_counter() - started
        stamp.write_text(json.dumps({"fingerprint": fingerprint, "exit_code": run.exit_code,
                                     "wall_s": wall_s}))
    telemetry = run.telemetry
    t = telemetry.column("t_s")
    after = t >= SETTLE_S - 1e-9
    error = np.abs(telemetry.joints("e")[after])
    finite = error.size > 0 and bool(np.all(np.isfinite(error)))
    rms = np.sqrt(np.mean(error**2, axis=0)).tolist() if finite else []
    current = np.abs(telemetry.joints("current"))
    command = telemetry.joints("cmd")
    return Result(
        controller=entry.label, scenario=case.name, exit_code=run.exit_code, rms_rad=rms,
        max_abs_error_rad=float(error.max()) if finite else math.inf,
        peak_current_share=float(np.max(current / _current_limits())),
        chatter_share=float(np.max(chatter_share(command, "ideal"))) if len(command) > 1 else 0.0,
        safe_state=(run.summary.get("safe_state") or {}).get("cause") if isinstance(
            run.summary.get("safe_state"), dict) else run.summary.get("safe_state"),
        run_dir=str(run_dir), wall_s=wall_s, reused=reused,
    )


def _bus(case: Case) -> str:
    """A channel of its own, at the lowest CAN FD data rate whose schedule fits the period
    (the default 5 Mbit/s at 1 and 2 ms, 12 Mbit/s at 0.5 ms)."""
    from dualarm_hil.host.linktiming import data_bitrate_for

    return (f"uvcan:ev{uuid.uuid4().hex[:10]},fd=1,bitrate=1000000,"
            f"dbitrate={data_bitrate_for(case.period_s)}")


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() else "-" for c in text).strip("-").lower()


@dataclass
class Evaluation:
    """Every run of one evaluation, and the tables made from them."""

    cases: Sequence[Case]
    entries: Sequence[Entry]
    results: list[Result] = field(default_factory=list)
    wall_s: float = 0.0

    def of(self, entry: Entry) -> list[Result]:
        return [r for r in self.results if r.controller == entry.label]

    def summary_rows(self) -> list[dict[str, Any]]:
        rows = []
        for entry in self.entries:
            runs = self.of(entry)
            means = [r.mean_rms_rad for r in runs]
            worst = max(range(len(runs)), key=lambda i: means[i])
            rows.append({
                "controller": entry.label, "gains": entry.gains,
                "mean_rms_mrad": float(np.mean(means)) * 1e3,
                "worst_rms_mrad": means[worst] * 1e3, "worst_scenario": runs[worst].scenario,
                "max_abs_error_mrad": max(r.max_abs_error_rad for r in runs) * 1e3,
                "peak_current_share": max(r.peak_current_share for r in runs),
                "chatter_max_share": max(r.chatter_share for r in runs),
                "runs_over_chatter_bound": sum(r.chatter_share > CHATTER_SHARE for r in runs),
                "safe_states": sum(r.safe_state is not None for r in runs),
                "unbounded_runs": sum(not r.bounded for r in runs),
            })
        return rows

    def markdown(self, command: str) -> str:
        reused = sum(r.reused for r in self.results)
        runs_wall_s = sum(r.wall_s for r in self.results)
        lines = [
            f"`{command}` — {len(self.results)} real-bus runs (lock-step, seed 0), "
            f"{self.wall_s:.0f} s wall"
            + (f" ({reused} runs read back from an earlier invocation; all runs' own wall "
               f"time {runs_wall_s:.0f} s)" if reused else "")
            + f". Errors over the trajectory only (after the {SETTLE_S:g} s settle).", "",
            "| controller | gain set | mean RMS (mrad) | worst RMS (mrad), scenario | "
            "max \\|E\\| (mrad) | peak current (% of limit) | chatter max | safe states |",
            "|---|---|---:|---|---:|---:|---:|---:|",
        ]
        for row in self.summary_rows():
            lines.append(
                f"| {row['controller']} | `{row['gains']}` | {row['mean_rms_mrad']:.2f} | "
                f"{row['worst_rms_mrad']:.2f} ({row['worst_scenario']}) | "
                f"{row['max_abs_error_mrad']:.1f} | {row['peak_current_share']:.0%} | "
                f"{row['chatter_max_share']:.2%} | {row['safe_states']} |")
        lines += ["", "Mean RMS position error over the joints per scenario (mrad); best "
                  "in bold:", "",
                  "| scenario | " + " | ".join(e.label for e in self.entries) + " |",
                  "|---|" + "---:|" * len(self.entries)]
        for case in self.cases:
            values = [self._cell(e, case) for e in self.entries]
            best = min(values)
            cells = [(f"**{v * 1e3:.2f}**" if v == best else f"{v * 1e3:.2f}")
                     if math.isfinite(v) else "unbounded" for v in values]
            lines.append(f"| {case.name} | " + " | ".join(cells) + " |")
        return "\n".join(lines) + "\n"

    def _cell(self, entry: Entry, case: Case) -> float:
        for r in self.results:
            if r.controller == entry.label and r.scenario == case.name:
                return r.mean_rms_rad if r.bounded else math.inf
        return math.inf

    def plot(self, path: Path) -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, (ax, ax2) = plt.subplots(2, 1, figsize=(13, 9.5),
                                      gridspec_kw={"height_ratios": [3, 1.3]})
        width = 0.8 / len(self.entries)
        x = np.arange(len(self.cases))
        colors = [plt.get_cmap("tab10")(k) for k in range(10)]
        for k, entry in enumerate(self.entries):
            values = [self._cell(entry, c) * 1e3 for c in self.cases]
            shown = [v if math.isfinite(v) else np.nan for v in values]
            ax.bar(x + (k - (len(self.entries) - 1) / 2) * width, shown, width,
                   label=entry.label, color=colors[k % len(colors)])
            chatter = [next((r.chatter_share for r in self.of(entry) if r.scenario == c.name),
                            np.nan) * 100 for c in self.cases]
            ax2.bar(x + (k - (len(self.entries) - 1) / 2) * width, chatter, width,
                    color=colors[k % len(colors)])
        ax.set_yscale("log")
        ax.set_ylabel("mean RMS position error (mrad, log)")
        ax.set_title("Every controller on the evaluation set (real bus, lock-step; "
                     "errors after the settle; × = left the 0.5 rad bound)")
        ax.set_xticks(x, [c.name for c in self.cases], rotation=25, ha="right", fontsize=8)
        ax.grid(axis="y", which="both", alpha=0.3)
        ax.legend(fontsize=8, ncol=4, loc="upper center", bbox_to_anchor=(0.5, -0.32))
        for k, entry in enumerate(self.entries):  # unbounded runs get a mark, not a bar
            for i, case in enumerate(self.cases):
                if not math.isfinite(self._cell(entry, case)):
                    ax.annotate("×", (i + (k - (len(self.entries) - 1) / 2) * width,
                                      ax.get_ylim()[0]), ha="center", va="bottom",
                                color=colors[k % len(colors)], fontsize=12)
        ax2.axhline(CHATTER_SHARE * 100, color="k", ls="--", lw=1,
                    label=f"bound {CHATTER_SHARE:.0%}")
        ax2.set_ylabel("chatter (% FS/tick)")
        ax2.set_xticks(x, [c.name for c in self.cases], rotation=25, ha="right", fontsize=8)
        ax2.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)


def evaluate_all(cases: Sequence[Case], entries: Sequence[Entry], out_dir: Path, jobs: int,
                 progress: bool = True, resume: bool = False) -> Evaluation:
    """Run every (controller, case) pair, ``jobs`` at a time, longest first."""
    evaluation = Evaluation(cases, entries)
    pairs = [(e, c) for c in sorted(cases, key=lambda c: -c.duration_s / c.period_s)
             for e in entries]
    started = time.perf_counter()
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        futures = [pool.submit(run_one, e, c, out_dir, resume) for e, c in pairs]
        with click.progressbar(length=len(futures), label="evaluate",
                               file=sys.stderr if progress else open(os.devnull, "w")) as bar:
            for future in futures:
                evaluation.results.append(future.result())
                bar.update(1)
    evaluation.wall_s = time.perf_counter() - started
    return evaluation


def available(entries: Sequence[Entry]) -> list[Entry]:
    """The entries whose gain set is shipped; the others are reported and left out."""
    from dualarm_hil.dsp_target.gains import list_gain_sets

    shipped = set(list_gain_sets())
    for entry in entries:
        if entry.gains not in shipped:
            click.echo(f"evaluate: {entry.label} left out: no gain set {entry.gains!r} (make it "
                       f"with dualarm-hil tune)", err=True)
    return [e for e in entries if e.gains in shipped]


BLOCK_BEGIN, BLOCK_END = "<!-- evaluate:begin -->", "<!-- evaluate:end -->"


def replace_block(path: Path, text: str) -> None:
    """Put ``text`` between the evaluate markers of ``path`` (a README)."""
    content = path.read_text()
    if BLOCK_BEGIN not in content or BLOCK_END not in content:
        raise click.UsageError(f"--readme: {path} has no {BLOCK_BEGIN} … {BLOCK_END} block")
    head, rest = content.split(BLOCK_BEGIN, 1)
    _, tail = rest.split(BLOCK_END, 1)
    path.write_text(f"{head}{BLOCK_BEGIN}\n{text}{BLOCK_END}{tail}")


@click.command("evaluate")
@click.option("--quick", is_flag=True, help="The short evaluation set (three 2.5 s scenarios).")
@click.option("--json", "as_json", is_flag=True, help="Print the summary rows as JSON.")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path),
              default=Path("runs/evaluate"), show_default=True, help="Output directory.")
@click.option("--jobs", type=click.IntRange(1, 64), default=None,
              help="Runs in parallel (default: the number of CPUs).")
@click.option("--controller", "only", multiple=True,
              help="Evaluate only these gain sets (repeatable), e.g. --controller pid.")
@click.option("--readme", type=click.Path(dir_okay=False, exists=True, path_type=Path),
              default=None, help="Replace the README's evaluate block with the tables.")
@click.option("--resume", is_flag=True,
              help="Reuse finished runs in --out made with the same gain file and scenario.")
def evaluate(quick: bool, as_json: bool, out: Path, jobs: int | None,
             only: tuple[str, ...], readme: Path | None, resume: bool) -> int:
    """Run every controller over the evaluation set on the real bus; write table and plot."""
    entries = available([e for e in CONTROLLERS if not only or e.gains in only])
    if not entries:
        raise click.UsageError(f"--controller: none of {', '.join(only)} is one of "
                               + ", ".join(e.gains for e in CONTROLLERS))
    cases = QUICK_SET if quick else EVALUATION_SET
    out.mkdir(parents=True, exist_ok=True)
    jobs = jobs or os.cpu_count() or 1
    evaluation = evaluate_all(cases, entries, out, jobs, progress=not as_json, resume=resume)
    command = "dualarm-hil evaluate" + (" --quick" if quick else "")
    (out / "evaluation.json").write_text(json.dumps({
        "command": command, "wall_s": evaluation.wall_s, "settle_s": SETTLE_S,
        "chatter_bound": CHATTER_SHARE, "summary": evaluation.summary_rows(),
        "runs": [asdict(r) for r in evaluation.results]}, indent=2))
    (out / "evaluation.md").write_text(evaluation.markdown(command))
    evaluation.plot(out / "evaluation.png")
    if readme is not None:
        replace_block(readme, evaluation.markdown(command))
    if as_json:
        click.echo(json.dumps(evaluation.summary_rows(), indent=2))
    else:
        click.echo(evaluation.markdown(command))
        click.echo(f"written: {out / 'evaluation.md'}, evaluation.json, evaluation.png")
    failed = [r for r in evaluation.results if r.exit_code not in (0, 1)]
    return 1 if failed else 0
