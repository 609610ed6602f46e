"""Run a click command as a process entry point: one-line errors, documented exit codes.

Shared by the root CLI and the target's ``python -m dualarm_hil.dsp_target`` (which must
not import the root CLI).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

import click

USAGE_EXIT_CODE = 2
INTERRUPTED_EXIT_CODE = 130


def run_click_main(command: click.Command, argv: Sequence[str] | None,
                   prog_name: str = "dualarm-hil") -> None:
    """Run ``command`` with ``argv`` and exit: click errors become ``dualarm-hil: error: …``
    with exit code 2 (usage) or the error's own code, Ctrl-C exit code 130."""
    try:
        result = command.main(args=list(argv) if argv is not None else None,
                              prog_name=prog_name, standalone_mode=False)
    except click.exceptions.Abort:
        click.echo("dualarm-hil: aborted", err=True)
        sys.exit(INTERRUPTED_EXIT_CODE)
    except click.UsageError as error:
        click.echo(f"dualarm-hil: error: {error.format_message()}", err=True)
        sys.exit(USAGE_EXIT_CODE)
    except click.ClickException as error:
        click.echo(f"dualarm-hil: error: {error.format_message()}", err=True)
        sys.exit(error.exit_code)
    sys.exit(result if isinstance(result, int) else 0)
