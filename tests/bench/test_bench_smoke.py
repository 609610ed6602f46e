"""The benchmark harness's pure parts on synthetic data (no timing is asserted here)."""

from __future__ import annotations

import cProfile
import json
import math
from pathlib import Path

import numpy as np
import pytest

from bench import report
from bench.__main__ import BEGIN, END, markdown, write_benchmarks
from bench.lockstep import aggregate
from bench.runner import proc_cpu_s, proc_hwm_kib
from bench.scaling import cut_urdf
from bench.wallclock import analyse


@pytest.mark.parametrize("q", [0.0, 10.0, 50.0, 99.0, 99.9, 100.0], ids=lambda q: f"q{q:g}")
def test_percentile_matches_numpy(q: float) -> None:
    values = list(np.random.default_rng(1).exponential(100.0, 537))
    assert report.percentile(values, q) == pytest.approx(np.percentile(values, q))


def test_percentile_drops_nan_and_handles_infinity() -> None:
    assert report.percentile([math.nan, 3.0, 1.0, 2.0], 50.0) == 2.0
    assert report.percentile([1.0, math.inf, math.inf], 99.0) == math.inf
    assert math.isnan(report.percentile([], 50.0))
    with pytest.raises(ValueError, match="q"):
        report.percentile([1.0], 101.0)


def test_summarize_scales_and_counts_finite_values() -> None:
    summary = report.summarize([1e-6, 2e-6, math.nan, 3e-6], scale=1e6)
    assert summary["n"] == 3
    assert summary["p50"] == pytest.approx(2.0)
    assert summary["max"] == pytest.approx(3.0)
    assert summary["mean"] == pytest.approx(2.0)
    assert report.summarize([])["n"] == 0


def test_period_jitter_is_the_deviation_from_the_period() -> None:
    stamps = [0.0, 0.001, 0.0021, 0.0029]
    assert report.period_jitter_s(stamps, 0.001) == pytest.approx([0.0, 1e-4, 2e-4])


def test_candump_stamps_pick_one_id() -> None:
    lines = [
        "(1700000000.000100) ch 010##1000000",
        "(1700000000.000200) ch 030##1AB",
        "(1700000000.001100) ch 010##1000001",
        "garbage line",
        "(1700000000.002000) ch 12345678#00",
    ]
    assert report.candump_stamps_s(lines, 0x010) == pytest.approx(
        [1700000000.0001, 1700000000.0011])


def test_latency_figures_shares_and_percentiles() -> None:
    latency = [100e-6, 200e-6, math.nan, 300e-6]
    figures = report.latency_figures(latency, late=[0, 0, 1, 0], missing=[0, 0, 1, 0])
    assert figures["late_share"] == 0.25
    assert figures["latency_us"]["n"] == 3
    assert figures["latency_us"]["p50"] == pytest.approx(200.0)


@pytest.mark.parametrize(("value", "goal", "higher", "expected"), [
    (12.0, 10.0, True, "met"), (9.0, 10.0, True, "MISSED"),
    (1.5, 2.0, False, "met"), (2.5, 2.0, False, "MISSED"), (math.nan, 2.0, False, "n/a"),
], ids=["rtf-met", "rtf-missed", "ratio-met", "ratio-missed", "nan"])
def test_verdict(value: float, goal: float, higher: bool, expected: str) -> None:
    assert report.verdict(value, goal, higher) == expected


def test_tables_have_one_line_per_row() -> None:
    rows = [("a", "1", "<= 2", "met"), ("b|c", "n/a", "", "")]
    text = report.text_table(rows)
    assert len(text.splitlines()) == 4 and "met" in text
    md = report.markdown_table(rows)
    assert md.splitlines()[0].startswith("| figure") and "b\\|c" in md


def _figures(tick_us: float, host_cpu: float, target_cpu: float) -> dict[str, object]:
    return {"tick_us_mean": tick_us, "tick_us_p50": tick_us, "tick_us_p99": 2 * tick_us,
            "host_cpu_us_per_tick": host_cpu, "target_cpu_us_per_tick": target_cpu,
            "target_hwm_kib": 51200, "children_maxrss_kib": 40000, "host_maxrss_kib": 102400,
            "exit_code": 0, "summary": {"sim_time_s": 10.0, "real_time_factor": 0.9,
                                        "late_commands": 0}}


def test_lockstep_aggregate_takes_medians_and_ratios() -> None:
    runs = [_figures(1000.0, 600, 300), _figures(2000.0, 700, 350), _figures(1100.0, 650, 320)]
    result = aggregate(runs, floor_us=200.0)
    assert result["tick_us_median"] == 1100.0
    assert result["rtf_median"] == pytest.approx(1000.0 / 1100.0)
    assert result["cost_over_floor"] == pytest.approx(5.5)
    assert result["memory_mib"] == {"host": 100.0, "target": 50.0}
    rows = report.goal_rows({"lockstep": result})
    assert any("MISSED" in row for row in rows)


def test_lockstep_cpu_goal_is_judged_on_the_blocking_runs() -> None:
    """The default runs spin while they wait: their CPU is not the work; the CPU goal is
    judged on the blocking runs (spin budget 0)."""
    result = aggregate([_figures(400.0, 390, 380)], floor_us=200.0)
    result["blocking"] = aggregate([_figures(700.0, 140, 90)], floor_us=200.0)
    rows = report.goal_rows({"lockstep": result})
    cpu = [row for row in rows if row[0].startswith("lock-step, blocking waits: CPU")]
    assert cpu == [("lock-step, blocking waits: CPU per tick host / target (µs)",
                    "140 / 90", "<= 150 / <= 100", "met")]
    spin_cpu = [row for row in rows if "spin included" in row[0]]
    assert spin_cpu and spin_cpu[0][3] == ""


def test_wallclock_analysis_of_a_synthetic_run_dir(tmp_path: Path) -> None:
    header = "tick,latency_s,late,missing\n"
    rows = "".join(f"{k},{'nan' if k == 3 else 1e-4 * (k + 1)},{int(k == 3)},{int(k == 3)}\n"
                   for k in range(5))
    (tmp_path / "telemetry.csv").write_text(header + rows)
    stamps = [1e9 + k * 1e-3 + (2e-5 if k == 2 else 0.0) for k in range(5)]
    (tmp_path / "bus.log").write_text("".join(
        f"({int(s):010d}.{round((s % 1) * 1e6):06d}) ch 010##100000{k}\n"
        for k, s in enumerate(stamps)))
    summary = {"ticks": 5, "late_commands": 1, "missing_commands": 0}
    figures = analyse(tmp_path, 1e-3, summary)
    assert figures["late_share"] == 0.2 and figures["missing_share"] == 0.0
    assert figures["latency_us"]["n"] == 4
    assert figures["latency_us"]["p99_all_ticks"] == math.inf
    assert figures["sync_frames"] == 5
    assert figures["sync_jitter_us"]["max"] == pytest.approx(20.0, abs=1.5)


@pytest.mark.parametrize("n_joints", [2, 4, 8], ids=lambda n: f"{n}-joints")
def test_cut_urdf_keeps_the_first_joints(n_joints: int) -> None:
    import xml.etree.ElementTree as ET

    from dualarm_hil.host.urdf import urdf_text

    root = ET.fromstring(cut_urdf(urdf_text(), n_joints))
    revolute = [j.get("name") for j in root.iter("joint") if j.get("type") == "revolute"]
    assert len(revolute) == n_joints
    links = {link.get("name") for link in root.iter("link")}
    for joint in root.iter("joint"):  # every joint's links are still there
        assert joint.find("parent").get("link") in links  # type: ignore[union-attr]
        assert joint.find("child").get("link") in links  # type: ignore[union-attr]


def test_profile_top_orders_by_own_time(tmp_path: Path) -> None:
    def slow() -> int:
        return sum(i * i for i in range(20000))

    def fast() -> int:
        return 1

    profiler = cProfile.Profile()
    profiler.enable()
    for _ in range(5):
        slow()
        fast()
    profiler.disable()
    path = tmp_path / "p.prof"
    profiler.dump_stats(str(path))
    top = report.profile_top(path, count=3)
    own = [entry["own_s"] for entry in top["top"]]
    assert own == sorted(own, reverse=True) and len(own) == 3
    assert any("genexpr" in entry["function"] for entry in top["top"])
    assert len(report.profile_rows(top, ticks=5)) == 3


def test_proc_readers_see_this_process() -> None:
    import os

    assert (proc_cpu_s(os.getpid()) or 0.0) >= 0.0
    assert (proc_hwm_kib(os.getpid()) or 0) > 1000
    assert proc_cpu_s(2**22 + 12345) is None


def test_benchmarks_markdown_replaces_only_the_generated_block(tmp_path: Path) -> None:
    path = tmp_path / "BENCHMARKS.md"
    path.write_text(f"# Benchmarks\nhand-written\n{BEGIN}\nold table\n{END}\nafter\n")
    results = {"started": "now", "elapsed_s": 1.0, "quick": True,
               "machine": report.machine(),
               "budget": {"adaptive": {"cycles": 3393, "share": 0.17},
                          "pid": {"cycles": 2328, "share": 0.116}}}
    write_benchmarks(markdown(results), path)
    text = path.read_text()
    assert "hand-written" in text and "after" in text and "old table" not in text
    assert "3393, 17.0 %" in text and "MISSED" in text
    assert "re-run alone" not in text
    json.dumps(results)  # the results stay serialisable
    results["updated_parts"] = {"wallclock": "later"}  # a partial run says which part is newer
    assert "; wallclock re-run alone at later" in markdown(results).splitlines()[1]


def test_campaign_rows_split_the_overhead_per_task() -> None:
    from bench import campaign

    entry = {"workers": 2, "runs": 16, "duration_s": 1.0, "campaign_wall_s": 40.0,
             "command_wall_s": 50.0, "aggregate_rtf": 0.4, "process_start_per_task_s": 1.5,
             "engine_per_task_s": 0.25}
    rows = campaign.rows({"campaigns": [entry]})
    assert rows[0][1] == "0.40" and "2 worker(s)" in rows[0][0]
    assert rows[1][1] == "1.75" and "engine 0.25 s" in rows[1][3]


def test_codec_floor_encodes_the_current_frames(monkeypatch: pytest.MonkeyPatch) -> None:
    """The floor's codec period builds every frame the DBC has now (it broke once when
    STATUS grew from 7 to 11 reject counters)."""
    from bench import floor

    monkeypatch.setattr(floor, "CODEC_PERIODS", 5)
    result = floor.codec_period()
    assert result["frames"] == 6
    assert result["codec_period_us"] > 0.0


def test_every_wall_clock_rate_of_the_bench_has_a_feasible_schedule() -> None:
    """The frames grew once (the MAC field) and the 2 kHz schedule stopped fitting."""
    from bench.wallclock import QUICK_RATES, RATES
    from dualarm_hil.host.linktiming import data_bitrate_for, link_timing
    from dualarm_hil.protocol.bus import BusSpec

    for rate_hz, _ in (*RATES, *QUICK_RATES):
        spec = BusSpec(interface="uvcan", channel="x",
                       data_bitrate=data_bitrate_for(1.0 / rate_hz))
        assert link_timing(spec, 1.0 / rate_hz).load < 1.0


def test_target_launcher_runs_the_target_command(tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """An A/B of target versions (``target_path``) starts the target through a launcher
    that puts the other sources first; it runs ``dualarm-hil target`` itself."""
    import subprocess
    import sys

    import dualarm_hil.host.target_proc as target_proc
    from bench.runner import _wrap_target

    monkeypatch.setattr(target_proc, "target_command", target_proc.target_command)
    _wrap_target(None, str(Path.cwd()), tmp_path)
    line = target_proc.target_command(["--help"])
    assert line[:2] == [sys.executable, str(tmp_path / "target_launcher.py")]
    shown = subprocess.run(line, capture_output=True, text=True, timeout=60, check=True)
    assert "dualarm-hil target" in shown.stdout and "--spin-us" in shown.stdout


def test_path_stamps_split_the_tick_into_host_and_target_side() -> None:
    from bench.runner import PathStamps

    stamps = PathStamps()
    for k in range(5):  # frames out at k ms, replies in 0.3 ms later
        stamps.out_s[k] = k * 1e-3
        stamps.in_s[k] = k * 1e-3 + 0.3e-3
        stamps.wait_work_s.append((1 + k % 2) * 0.1e-3)
    figures = stamps.result()
    assert figures["target_side_us_p50"] == pytest.approx(300.0)
    assert figures["host_path_us_p50"] == pytest.approx(700.0)
    assert figures["host_wait_work_us_p50"] == pytest.approx(100.0)  # 3 of 5 took 0.1 ms
    assert PathStamps().result() == {"target_side_us_p50": None, "host_path_us_p50": None,
                                     "host_wait_work_us_p50": None}
