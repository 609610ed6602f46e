"""Run directories: what --out accepts, and scenario names made safe for a folder name."""

from __future__ import annotations

from pathlib import Path

import pytest

from dualarm_hil.host.rundir import MAX_NAME_CHARS, RunDirError, new_run_dir, safe_name


@pytest.mark.parametrize(("scenario", "expected"), [
    ("paper-joint-4kg", "paper-joint-4kg"),
    ("../../etc/passwd", "etc_passwd"),
    ("a/b\\c", "a_b_c"),
    ("bell\x07\nnewline", "bell_newline"),
    ("..", "scenario"),
    ("", "scenario"),
], ids=["plain", "dotdot", "separators", "control", "only-dots", "empty"])
def test_scenario_names_are_sanitized(scenario: str, expected: str) -> None:
    assert safe_name(scenario) == expected


def test_an_over_long_name_is_cut() -> None:
    assert len(safe_name("x" * 1000)) == MAX_NAME_CHARS


def test_a_new_or_empty_directory_is_used(tmp_path: Path) -> None:
    assert new_run_dir(tmp_path / "new" / "run", "s") == tmp_path / "new" / "run"
    (tmp_path / "empty").mkdir()
    assert new_run_dir(tmp_path / "empty", "s").is_dir()


def test_a_non_empty_directory_needs_force(tmp_path: Path) -> None:
    (tmp_path / "old.txt").write_text("kept")
    with pytest.raises(RunDirError, match=r"not empty .*--force"):
        new_run_dir(tmp_path, "s")
    assert new_run_dir(tmp_path, "s", force=True) == tmp_path
    assert (tmp_path / "old.txt").read_text() == "kept"


@pytest.mark.parametrize("where", ["file", "under-file"])
def test_files_in_the_way_are_one_line_errors(where: str, tmp_path: Path) -> None:
    (tmp_path / "f").write_text("")
    out = tmp_path / "f" if where == "file" else tmp_path / "f" / "run"
    with pytest.raises(RunDirError, match="is a file") as raised:
        new_run_dir(out, "s")
    assert "\n" not in str(raised.value)
