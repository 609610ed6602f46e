"""The robustness sweep: grid expansion, outputs, the process runner, and real sweeps end to end."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import matplotlib.image
import pytest

from dualarm_hil.host.config import load_scenario
from dualarm_hil.host.faults import parse_fault
from dualarm_hil.host.sweep import (
    Grid,
    PointResult,
    SweepRunner,
    SweepSpecError,
    Task,
    expand_grid,
    grid_arrays,
    parse_axis,
    plot_sweep,
    use_log_scale,
    write_csv,
)
from dualarm_hil.tools.cli import main
from tests.processes import alive, survivors

# --------------------------------------------------------------------------- grid expansion


@pytest.mark.parametrize(
    ("spec", "values", "unit", "texts"),
    [
        ("latency=0..2ms:9", [0, 0.25, 0.5, 0.75, 1, 1.25, 1.5, 1.75, 2], "ms",
         ["0ms", "0.25ms", "0.5ms", "0.75ms", "1ms", "1.25ms", "1.5ms", "1.75ms", "2ms"]),
        ("jitter=normal:0:0..0.5ms:6", [0, 0.1, 0.2, 0.3, 0.4, 0.5], "ms",
         ["0ms", "0.1ms", "0.2ms", "0.3ms", "0.4ms", "0.5ms"]),
        ("latency=500us..2ms:4", [0.5, 1.0, 1.5, 2.0], "ms", ["0.5ms", "1ms", "1.5ms", "2ms"]),
        ("latency=0..300us:3", [0, 150, 300], "us", ["0us", "150us", "300us"]),
        ("drop=0..0.1:3", [0, 0.05, 0.1], "", ["0", "0.05", "0.1"]),
    ],
    ids=["latency-ms", "jitter-std", "mixed-units", "microseconds", "unitless-rate"],
)
def test_axis_values_and_units(spec: str, values: list[float], unit: str,
                               texts: list[str]) -> None:
    axis = parse_axis(spec)
    assert axis is not None
    assert axis.values == pytest.approx(values)
    assert axis.unit == unit
    assert list(axis.texts) == texts


@pytest.mark.parametrize(
    ("spec", "label"),
    [("latency=0..2ms:9", "latency (ms)"), ("latency=0..2ms:9,dir=up", "latency=·,dir=up (ms)"),
     ("jitter=normal:0:0..0.5ms:6", "jitter=normal:0:STD (ms)"),
     ("jitter=normal:0..0.5ms:6:0.1ms,dir=up", "jitter=normal:MEAN:0.1ms,dir=up (ms)"),
     ("jitter=uniform:0:0..1ms:3", "jitter=uniform:0:HI (ms)"), ("drop=0..0.1:3", "drop")],
    ids=["latency", "latency-with-key", "jitter-std", "jitter-mean", "jitter-hi", "unitless"],
)
def test_axis_labels_name_the_swept_parameter(spec: str, label: str) -> None:
    axis = parse_axis(spec)
    assert axis is not None and axis.label == label


def test_axis_values_reach_the_fault_in_seconds() -> None:
    axis = parse_axis("latency=0..2ms:9,dir=up")
    assert axis is not None
    assert axis.spec_at(1) == "latency=0.25ms,dir=up"
    fault = parse_fault(axis.spec_at(1))
    assert fault.params["delay_s"] == pytest.approx(0.25e-3)
    assert fault.params["dir"] == "up"
    jitter = parse_axis("jitter=normal:0:0..0.5ms:6")
    assert jitter is not None
    assert parse_fault(jitter.spec_at(5)).params["args"] == pytest.approx((0.0, 0.5e-3))


def test_window_is_kept_and_not_taken_for_a_range() -> None:
    grid = expand_grid(["latency=0..1ms:2,dir=up@0.1..0.2"])
    assert len(grid.axes) == 1
    assert grid.points[1].faults == ("latency=1ms,dir=up@0.1..0.2",)
    assert parse_fault(grid.points[1].faults[0]).end_s == pytest.approx(0.2)


def test_a_spec_without_a_range_is_not_an_axis() -> None:
    assert parse_axis("latency=0.3ms,dir=both@1.0..2.0") is None


def test_two_axes_make_the_grid_with_axis_one_fastest() -> None:
    grid = expand_grid(["latency=0..2ms:3", "jitter=normal:0:0..0.5ms:2"])
    assert grid.shape == (3, 2)
    assert [p.coords for p in grid.points] == [(0, 0), (1, 0), (2, 0), (0, 1), (1, 1), (2, 1)]
    assert [p.index for p in grid.points] == list(range(6))
    assert grid.points[4].values == pytest.approx((1.0, 0.5))
    assert grid.columns() == ["latency_ms", "jitter_ms"]


def test_zero_latency_and_zero_jitter_mean_no_fault() -> None:
    grid = expand_grid(["latency=0..1ms:2", "jitter=normal:0:0..0.2ms:2"])
    faults = {p.coords: p.faults for p in grid.points}
    assert faults[(0, 0)] == ()
    assert faults[(1, 0)] == ("latency=1ms",)
    assert faults[(0, 1)] == ("jitter=normal:0:0.2ms",)
    assert faults[(1, 1)] == ("latency=1ms", "jitter=normal:0:0.2ms")


def test_zero_std_with_a_nonzero_mean_is_still_a_fault() -> None:
    grid = expand_grid(["jitter=normal:0.2ms:0..0.1ms:2"])
    assert grid.points[0].faults == ("jitter=normal:0.2ms:0ms",)


def test_fixed_faults_apply_at_every_point() -> None:
    grid = expand_grid(["drop=0.01", "latency=0..1ms:3", "sensor=noise:2"])
    assert grid.fixed == ("drop=0.01", "sensor=noise:2")
    assert len(grid.points) == 3
    for point in grid.points:
        assert point.faults[:2] == ("drop=0.01", "sensor=noise:2")
    assert grid.points[0].faults == ("drop=0.01", "sensor=noise:2")
    assert grid.points[2].faults[-1] == "latency=1ms"


def test_same_kind_twice_gets_distinct_columns() -> None:
    grid = expand_grid(["latency=0..1ms:2,dir=up", "latency=0..1ms:2,dir=down"])
    assert grid.columns() == ["latency_ms", "latency_ms_2"]


@pytest.mark.parametrize(
    ("specs", "problem"),
    [
        (["latency=0..2ms:9", "jitter=normal:0:0..0.5ms:6", "drop=0..0.1:3"], "3 ranges given"),
        (["latency=0.3ms"], "needs at least one range"),
        (["latency=0..2ms"], "bad range"),
        (["latency=0..2ms:1"], "N=1 must be in [2, 100]"),
        (["latency=0..2ms:1000"], "N=1000"),
        (["latency=2..1ms:3"], "A < B"),
        (["latency=1..1ms:3"], "A < B"),
        (["latency=0ms..2:3"], "give B's unit"),
        (["latency=0..2ms:3x"], "bad range"),
        (["jitter=uniform:0..1ms:2:0..2ms:2"], "one range per --fault"),
        (["lat=0..2ms:3"], "unknown kind 'lat'"),
        (["latency=-1..2ms:3"], "must be >= 0"),
        (["latency=0..2ms:3", "drop=2"], "drop rate 2 is out of range"),
        (["latency=0..2ms:3,dir=sideways"], "dir='sideways'"),
    ],
    ids=["three-axes", "no-axis", "no-count", "one-value", "too-many-values", "descending",
         "empty-range", "unit-on-a-only", "trailing-garbage", "two-ranges-in-one",
         "unknown-kind", "negative-latency", "bad-fixed-fault", "bad-key-in-axis"],
)
def test_bad_specs_are_refused_in_one_line(specs: list[str], problem: str) -> None:
    with pytest.raises(SweepSpecError) as caught:
        expand_grid(specs)
    message = str(caught.value)
    assert problem in message
    assert "\n" not in message


@pytest.mark.parametrize(
    ("args", "problem"),
    [
        (["--fault", "latency=0..1ms:2", "--fault", "jitter=normal:0:0..1ms:2",
          "--fault", "drop=0..0.1:2"], "3 ranges given"),
        (["--fault", "latency=0..1ms"], "bad range"),
        (["--fault", "latency=0..1ms:2", "--duration", "-1"], "duration_s"),
        (["--fault", "latency=0..1ms:2", "--scenario", "no-such-scenario"], "scenario"),
        (["--fault", "latency=0..1ms:2", "--jobs", "0"], "--jobs"),
    ],
    ids=["three-axes", "bad-range", "bad-duration", "bad-scenario", "zero-jobs"],
)
def test_cli_refuses_bad_input_with_exit_2(args: list[str], problem: str, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as caught:
        main(["sweep", *args, "--out", str(tmp_path / "sweep")])
    assert caught.value.code == 2
    err_lines = [line for line in capsys.readouterr().err.splitlines()
                 if line.startswith("dualarm-hil:")]
    assert len(err_lines) == 1
    assert err_lines[0].startswith("dualarm-hil: error:") and problem in err_lines[0]
    assert not (tmp_path / "sweep" / "points").exists()


# --------------------------------------------------------------------------- outputs


def _result(grid: Grid, index: int, rms: list[float], safe_events: int = 0,
            exit_code: int = 0) -> PointResult:
    point = grid.points[index]
    events = [{"tick": 10 * k, "event": "enter", "cause": "no command"} for k in range(safe_events)]
    summary: dict[str, Any] = {
        "rms_position_error_rad": rms, "max_position_error_rad": [2 * v for v in rms],
        "late_commands": 7 * index, "missing_commands": index,
        "safe_state": events[0] if events else None, "safe_state_events": events,
    }
    task = Task(point, ("true",), f"ch-{index}", Path(f"/runs/p{index:03d}"))
    return PointResult(task, exit_code, 1.0, summary)


def test_csv_rows_hold_the_axis_values_and_the_reduced_errors(tmp_path: Path) -> None:
    grid = expand_grid(["latency=0..1ms:2", "jitter=normal:0:0..0.2ms:2"])
    results = [_result(grid, 3, [1e-3, 2e-3, 6e-3], safe_events=2, exit_code=1),
               _result(grid, 0, [1e-3, 1e-3, 1e-3])]
    rows = list(csv.DictReader(write_csv(grid, results, tmp_path / "s.csv").open()))
    assert [int(r["point"]) for r in rows] == [0, 3]
    last = rows[1]
    assert float(last["latency_ms"]) == 1.0 and float(last["jitter_ms"]) == pytest.approx(0.2)
    assert float(last["rms_position_error_mean_rad"]) == pytest.approx(3e-3)
    assert float(last["rms_position_error_max_rad"]) == pytest.approx(6e-3)
    assert float(last["max_position_error_max_rad"]) == pytest.approx(12e-3)
    assert (last["safe_state"], last["safe_state_entries"], last["exit_code"]) == ("1", "2", "1")
    assert last["faults"] == "latency=1ms;jitter=normal:0:0.2ms"
    assert (rows[0]["faults"], rows[0]["safe_state"], rows[0]["late_commands"]) == ("", "0", "0")


def test_a_point_without_summary_has_nan_errors(tmp_path: Path) -> None:
    grid = expand_grid(["latency=0..1ms:2"])
    task = Task(grid.points[0], ("true",), "ch", tmp_path)
    rows = list(csv.DictReader(write_csv(grid, [PointResult(task, 3, 0.1, None)],
                                         tmp_path / "s.csv").open()))
    assert math.isnan(float(rows[0]["rms_position_error_mean_rad"]))
    assert rows[0]["exit_code"] == "3"


def test_points_that_could_not_run_are_left_out_of_the_map() -> None:
    grid = expand_grid(["latency=0..1ms:2", "jitter=normal:0:0..0.2ms:2"])
    results = [_result(grid, 0, [1e-3] * 8), _result(grid, 1, [0.5] * 8, exit_code=3),
               _result(grid, 2, [2e-3] * 8, safe_events=1, exit_code=1)]
    arrays = grid_arrays(grid, results)
    assert arrays["rms_mean_rad"][0, 0] == pytest.approx(1e-3)
    assert math.isnan(arrays["rms_mean_rad"][0, 1]) and arrays["exit_code"][0, 1] == 3
    assert arrays["rms_mean_rad"][1, 0] == pytest.approx(2e-3)  # row = jitter, column = latency
    assert arrays["safe_entries"][1, 0] == 1
    assert math.isnan(arrays["rms_mean_rad"][1, 1]) and math.isnan(arrays["exit_code"][1, 1])


@pytest.mark.parametrize(
    ("values", "log"),
    [([1.0, 5.0], False), ([1.0, 20.0], True), ([1.0, float("nan"), 9.9], False),
     ([0.0, 1.0, 5.0], False), ([3.0], False)],
    ids=["within-a-decade", "spans-a-decade", "nan-ignored", "zero-ignored", "single"],
)
def test_log_scale_when_the_errors_span_a_decade(values: list[float], log: bool) -> None:
    import numpy as np

    assert use_log_scale(np.array(values)) is log


@pytest.mark.parametrize("specs", [["latency=0..1ms:3", "jitter=normal:0:0..0.2ms:2"],
                                   ["latency=0..1ms:3"]], ids=["2d", "1d"])
def test_plot_writes_a_png(specs: list[str], tmp_path: Path) -> None:
    grid = expand_grid(specs)
    results = [_result(grid, i, [1e-4 * 10 ** i] * 8, safe_events=i % 2)
               for i in range(len(grid.points) - 1)]  # one point missing: drawn as n/a
    path = plot_sweep(grid, results, tmp_path / "heatmap.png", "title")
    image = matplotlib.image.imread(path)
    assert image.shape[0] > 200 and image.shape[1] > 300


# --------------------------------------------------------------------------- the runner


def _python_task(grid: Grid, index: int, code: str, run_dir: Path) -> Task:
    return Task(grid.points[index], (sys.executable, "-c", code), f"ch-{index}", run_dir)


def test_runner_keeps_at_most_jobs_children_running(tmp_path: Path) -> None:
    grid = expand_grid(["latency=0..1ms:4"])

    def span_code(path: Path) -> str:
        return ("import time, pathlib; t = time.monotonic(); time.sleep(0.4); "
                f"pathlib.Path({str(path)!r}).write_text(f'{{t}} {{time.monotonic()}}')")

    tasks = [_python_task(grid, i, span_code(tmp_path / f"p{i}" / "span"), tmp_path / f"p{i}")
             for i in range(4)]
    done: list[int] = []
    results = SweepRunner(2, on_done=lambda r, d, total: done.append(d)).run(tasks)
    assert sorted(r.task.point.index for r in results) == [0, 1, 2, 3]
    assert done == [1, 2, 3, 4]
    assert all(r.exit_code == 0 for r in results)
    spans = [tuple(map(float, (t.run_dir / "span").read_text().split())) for t in tasks]
    overlap = max(sum(1 for s, e in spans if s <= t < e) for t, _ in spans)
    assert overlap == 2


def test_interrupt_stops_children_and_their_detached_grandchildren(tmp_path: Path) -> None:
    grid = expand_grid(["latency=0..1ms:2"])
    pid_file = tmp_path / "grandchild.pid"
    long_code = ("import subprocess, sys, time, pathlib; "
                 "p = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'], "
                 "start_new_session=True); "
                 f"pathlib.Path({str(pid_file)!r}).write_text(str(p.pid)); time.sleep(60)")
    quick_code = f"import time, pathlib\nwhile not pathlib.Path({str(pid_file)!r}).exists(): " \
                 "time.sleep(0.05)"
    tasks = [_python_task(grid, 0, long_code, tmp_path / "p0"),
             _python_task(grid, 1, quick_code, tmp_path / "p1")]

    def interrupt(result: PointResult, done: int, total: int) -> None:
        raise KeyboardInterrupt

    runner = SweepRunner(2, on_done=interrupt)
    started = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        runner.run(tasks)
    assert time.monotonic() - started < 20
    grandchild = int(pid_file.read_text())
    deadline = time.monotonic() + 5
    while alive(grandchild) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not alive(grandchild)
    assert [r.task.point.index for r in runner.results] == [1]


# --------------------------------------------------------------------------- end to end


def _sweep_command(out: Path, *args: str) -> list[str]:
    return [sys.executable, "-m", "dualarm_hil", "sweep", "--out", str(out), *args]


@pytest.mark.hil
def test_small_sweep_end_to_end(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    done = subprocess.run(
        _sweep_command(out, "--fault", "latency=0..1.5ms:2", "--fault",
                       "jitter=normal:0:0..0.2ms:2", "--duration", "0.3", "--jobs", "2"),
        capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    rows = list(csv.DictReader((out / "sweep.csv").open()))
    assert len(rows) == 4
    for row in rows:
        assert math.isfinite(float(row["rms_position_error_mean_rad"]))
        assert 0 < float(row["rms_position_error_mean_rad"]) <= float(
            row["rms_position_error_max_rad"])
        assert row["exit_code"] == "0"
    assert (out / "heatmap.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert matplotlib.image.imread(out / "heatmap.png").shape[1] > 300
    assert len({r["channel"] for r in rows}) == 4 and len({r["run_dir"] for r in rows}) == 4
    for row in rows:
        config = load_scenario(str(Path(row["run_dir"]) / "config.toml"))
        assert config.bus == f"uvcan:{row['channel']}"
        assert config.duration_s == pytest.approx(0.3)
        assert ";".join(config.fault_specs) == row["faults"]
        summary = json.loads((Path(row["run_dir"]) / "summary.json").read_text())
        assert summary["complete"] is True
    late = {(float(r["latency_ms"]), float(r["jitter_ms"])): int(r["late_commands"])
            for r in rows}
    assert late[(0.0, 0.0)] == 0
    for jitter_ms in (0.0, 0.2):
        assert late[(1.5, jitter_ms)] > late[(0.0, jitter_ms)]
    assert late[(1.5, 0.0)] >= 0.9 * 300  # 1.5 ms > one 1 ms period: every command late
    assert rows[0]["faults"] == ""  # 0 latency and 0 jitter: no fault at all
    assert done.stdout.count("\n") >= 5  # the summary table: a header and 4 rows
    assert done.stderr.count("sweep: [") == 4  # one progress line per point


def _descendants(pid: int) -> set[int]:
    found: set[int] = set()
    stack = [pid]
    while stack:
        for task in Path(f"/proc/{stack.pop()}/task").glob("*"):
            try:
                children = {int(c) for c in (task / "children").read_text().split()}
            except OSError:
                continue
            stack.extend(children - found)
            found |= children
    return found


@pytest.mark.hil
def test_ctrl_c_stops_every_run_and_target(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    sweep = subprocess.Popen(
        _sweep_command(out, "--fault", "latency=0..1ms:2", "--duration", "30", "--jobs", "2"),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        seen: set[int] = set()
        while time.monotonic() < deadline and len(seen) < 4:  # 2 runs + their 2 targets
            seen |= _descendants(sweep.pid)
            time.sleep(0.2)
        assert len(seen) >= 4, "the runs and targets did not start"
        targets_up = [out / "points" / f"p{i:03d}" / "target.log" for i in range(2)]
        while time.monotonic() < deadline and not all(p.exists() for p in targets_up):
            time.sleep(0.2)
        seen |= _descendants(sweep.pid)
        sweep.send_signal(signal.SIGINT)
        _, stderr = sweep.communicate(timeout=30)
    finally:
        if sweep.poll() is None:
            os.killpg(sweep.pid, signal.SIGKILL)
    assert sweep.returncode == 130, stderr
    assert "interrupted" in stderr
    assert not survivors(seen, 10.0)
    assert (out / "sweep.csv").is_file()


@pytest.mark.parametrize(("values", "count"), [([0.0, 1.0, 4.0], True), ([0.0, 0.5, 1.0], False)],
                         ids=["counts", "fractions"])
def test_count_axes_get_integer_ticks(values: list[float], count: bool, tmp_path: Path) -> None:
    from dualarm_hil.host.sweep.report import is_count_axis

    assert is_count_axis(values) is count
    grid = expand_grid(["corrupt=0.01,bits=1..3:3"] if count else ["drop=0..0.1:3"])
    results = [_result(grid, i, [1e-3 * (i + 1)] * 8, safe_events=i) for i in range(3)]
    path = plot_sweep(grid, results, tmp_path / "sweep.png", "t")
    assert matplotlib.image.imread(path).shape[1] > 300
