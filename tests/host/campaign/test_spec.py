"""The campaign file: axes, sampling, points and keys; bad files are one-line errors (exit 2)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dualarm_hil.host.campaign.spec import CampaignSpecError, load_campaign, run_config
from dualarm_hil.tools.cli import main

BASE = """
scenario = "paper-joint-4kg"
[run]
duration_s = 0.5
"""


def _spec(tmp_path: Path, text: str, name: str = "c") -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


def test_grid_times_samples_times_controllers_times_repetitions(tmp_path: Path) -> None:
    spec = load_campaign(_spec(tmp_path, """
samples = 4
repetitions = 2
controllers = ["adaptive", "pid"]
[run]
duration_s = 0.5
[axes.uncertainty]
values = [-0.1, 0.1]
[axes.payload_kg]
uniform = [0.0, 6.0]
"""))
    points = spec.points()
    assert len(points) == 2 * 4 * 2 * 2
    assert len({p.key for p in points}) == len(points)
    payloads = {p.values["payload_kg"] for p in points}
    assert len(payloads) == 4  # the same draws at every grid value and for each controller
    by_grid = {u: sorted(p.values["payload_kg"] for p in points if p.values["uncertainty"] == u)
               for u in (-0.1, 0.1)}
    assert by_grid[-0.1] == by_grid[0.1]
    second = next(p for p in points if p.repetition == 1)
    assert run_config(spec, second).seed == run_config(spec, points[0]).seed + 1
    assert {p.controller for p in points} == {"adaptive", "pid"}


def test_latin_hypercube_puts_one_draw_in_each_stratum(tmp_path: Path) -> None:
    spec = load_campaign(_spec(tmp_path, """
samples = 10
seed = 3
[axes.payload_kg]
uniform = [0.0, 5.0]
[axes.uncertainty]
log-uniform = [0.01, 0.1]
"""))
    payload = np.array([p.values["payload_kg"] for p in spec.points()])
    assert sorted(np.floor(payload / 0.5).astype(int)) == list(range(10))
    uncertainty = np.array([p.values["uncertainty"] for p in spec.points()])
    assert sorted(np.floor(np.log10(uncertainty / 0.01) * 10).astype(int)) == list(range(10))


def test_same_file_same_keys_and_a_fault_axis_reaches_the_run(tmp_path: Path) -> None:
    text = """
samples = 3
sampling = "random"
seed = 5
[run]
duration_s = 0.5
faults = ["sensor=noise:2"]
[axes.latency_ms]
fault = "latency={value}ms,dir=up"
normal = [1.0, 0.5]
clip = [0.0, 2.0]
[axes.seed]
choice = [11, 12]
"""
    first = load_campaign(_spec(tmp_path, text, "a")).points()
    again = load_campaign(_spec(tmp_path, text, "b")).points()
    assert [p.key for p in first] == [p.key for p in again]
    spec = load_campaign(_spec(tmp_path, text, "a"))
    config = run_config(spec, first[0])
    latency = first[0].values["latency_ms"]
    assert 0.0 <= latency <= 2.0
    assert config.fault_specs[0] == "sensor=noise:2"
    assert config.fault_specs[-1] == f"latency={latency:.6g}ms,dir=up"
    assert config.seed in (11, 12) and config.duration_s == 0.5


def test_zero_latency_is_no_fault(tmp_path: Path) -> None:
    spec = load_campaign(_spec(tmp_path, BASE + """
[axes.latency_ms]
fault = "latency={value}ms"
range = "0..1:2"
"""))
    configs = [run_config(spec, p) for p in spec.points()]
    assert [c.fault_specs for c in configs] == [[], ["latency=1ms"]]


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("[axes.payload_kg]\nuniform = [6.0, 0.0]", "needs LO < HI"),
        ("[axes.payload_kg]\nuniform = [0.0, 6.0]\nvalues = [1]", "exactly one of"),
        ("[axes.payload]\nvalues = [1.0]", "not a RunConfig key"),
        ("[axes.seed]\nuniform = [0, 9]", "is an integer"),
        ("[axes.x]\nfault = \"latency=1ms\"\nvalues = [1]", "holding {value}"),
        ("[axes.payload_kg]\nvalues = [99.0]", "payload_kg"),
        ("[axes.lat]\nfault = \"latency={value}ms\"\nvalues = [-1.0]", "must be >= 0"),
        ("samples = 0\n[axes.payload_kg]\nuniform = [0.0, 1.0]", "samples"),
        ("samples = 3\n[axes.payload_kg]\nvalues = [1.0]", "grid axes only"),
        ("controllers = [\"lqr\"]\n[axes.payload_kg]\nvalues = [1.0]", "controllers"),
        ("metrics = [\"speed\"]\n[axes.payload_kg]\nvalues = [1.0]", "metrics"),
        ("sampling = \"sobol\"\n[axes.payload_kg]\nvalues = [1.0]", "sampling"),
        ("colour = 1\n[axes.payload_kg]\nvalues = [1.0]", "unknown key"),
        ("[axes.payload_kg]\nrange = \"0..2\"", "A..B:N"),
        ("[axes.uncertainty]\nlog-uniform = [0.0, 0.1]", "0 < LO"),
        ("scenario = \"nope\"\n[axes.payload_kg]\nvalues = [1.0]", "scenario"),
        ("", "at least one axis"),
        ("[axes.payload_kg\n", "not valid TOML"),
    ],
    ids=["descending", "two-designs", "unknown-key-axis", "integer-uniform", "no-placeholder",
         "out-of-range-value", "bad-fault-value", "zero-samples", "samples-without-distribution",
         "unknown-controller", "unknown-metric", "unknown-sampling", "unknown-top-key",
         "bad-range", "log-of-zero", "unknown-scenario", "no-axes", "bad-toml"],
)
def test_bad_campaign_file_is_one_line_and_exit_2(text: str, problem: str, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    path = _spec(tmp_path, text)
    with pytest.raises(CampaignSpecError):
        load_campaign(path)
    with pytest.raises(SystemExit) as caught:
        main(["campaign", str(path), "--out", str(tmp_path / "out")])
    assert caught.value.code == 2
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1, lines
    assert lines[0].startswith("dualarm-hil: error: campaign") and problem in lines[0]
    assert not (tmp_path / "out").exists()


def test_missing_campaign_file_is_exit_2(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as caught:
        main(["campaign", str(tmp_path / "none.toml")])
    assert caught.value.code == 2
    assert "no such file" in capsys.readouterr().err


def test_shipped_campaigns_load() -> None:
    spec = load_campaign("montecarlo-100")
    assert len(spec.points()) >= 100
