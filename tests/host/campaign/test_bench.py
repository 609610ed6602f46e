"""The worker side of a task: fresh run directory, exit code and reason, archive."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from dualarm_hil.host.campaign.bench import CommandTask, run_bench, unzip_into


def _task(run_dir: Path, code: str, **kwargs: object) -> CommandTask:
    return CommandTask("k", (sys.executable, "-c", code), str(run_dir), **kwargs)  # type: ignore[arg-type]


def test_a_leftover_directory_is_emptied_and_the_exit_code_and_output_come_back(
        tmp_path: Path) -> None:
    run_dir = tmp_path / "out" / "runs" / "k"
    run_dir.mkdir(parents=True)
    (run_dir / "stale.txt").write_text("from a lost attempt")
    result = run_bench(_task(run_dir, "import sys; print('no summary here'); sys.exit(3)"))
    assert result.exit_code == 3
    assert result.summary is None
    assert result.reason == "exit 3: no summary here"
    assert not (run_dir / "stale.txt").exists()


def test_a_run_dir_that_cannot_be_made_falls_back_to_the_temporary_folder() -> None:
    result = run_bench(_task(Path("/proc/no-such/out/runs/k"), "pass"))
    assert result.exit_code == 0
    assert result.run_dir.startswith(tempfile.gettempdir())
    assert result.run_dir.endswith("out/runs/k")


def test_timeout_stops_the_run(tmp_path: Path) -> None:
    result = run_bench(_task(tmp_path / "r", "import time; time.sleep(60)", timeout_s=0.5))
    assert result.exit_code is None and "timed out" in result.reason
    assert result.task_wall_time_s < 15


def test_gathered_directory_unpacks(tmp_path: Path) -> None:
    summary = tmp_path / "w" / "summary.json"
    code = f"import pathlib; pathlib.Path({str(summary)!r}).write_text('{{\"ticks\": 3}}')"
    result = run_bench(CommandTask("k", (sys.executable, "-c", code), str(tmp_path / "w"),
                                   gather=True))
    assert result.summary == {"ticks": 3}
    assert result.archive is not None
    unzip_into(result.archive, tmp_path / "local")
    assert (tmp_path / "local" / "run.log").is_file()
    assert (tmp_path / "local" / "summary.json").read_text() == '{"ticks": 3}'
