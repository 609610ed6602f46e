"""The command group: lazy subcommands and one-line usage errors."""

from __future__ import annotations

import subprocess
import sys

import pytest

from dualarm_hil.tools.cli import COMMANDS, main


def test_unknown_command_is_one_line_and_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["no-such-command"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith("dualarm-hil: error:")
    assert "no-such-command" in err[0]


def test_help_lists_every_registered_command() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "dualarm_hil", "--help"], capture_output=True, text=True, check=True
    ).stdout
    for name in COMMANDS:
        assert name in out
