"""``python -m dualarm_hil.dsp_target [OPTIONS]``: the DSP target, as ``dualarm-hil target``.

The host starts its target this way: the target process imports only ``dsp_target`` and
``protocol`` (no host code, no root CLI).
"""

from __future__ import annotations

import sys

import click

from dualarm_hil.dsp_target.commands import target

USAGE_EXIT_CODE = 2


def main(argv: list[str]) -> None:
    """Run the ``target`` command with ``argv``, errors as one line with exit code 2."""
    try:
        result = target.main(args=argv, prog_name="dualarm-hil target", standalone_mode=False)
    except click.exceptions.Abort:
        click.echo("dualarm-hil: aborted", err=True)
        sys.exit(130)
    except click.UsageError as error:
        click.echo(f"dualarm-hil: error: {error.format_message()}", err=True)
        sys.exit(USAGE_EXIT_CODE)
    except click.ClickException as error:
        click.echo(f"dualarm-hil: error: {error.format_message()}", err=True)
        sys.exit(error.exit_code)
    sys.exit(result if isinstance(result, int) else 0)


if __name__ == "__main__":
    main(sys.argv[1:])
