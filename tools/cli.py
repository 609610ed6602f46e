"""The ``dualarm-hil`` command: one click group, subcommands loaded lazily.

Each subcommand lives beside the code it drives (``host.commands``,
``dsp_target.commands`` …) and is imported only when it runs, so that
``dualarm-hil target`` never imports host code.

Errors are one line on stderr: ``dualarm-hil: error: …`` with exit code 2 for bad
usage or configuration.
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence

import click

from dualarm_hil.common.click_main import run_click_main

#: name -> "module:attribute" of a click command.
COMMANDS: dict[str, str] = {
    "urdf": "dualarm_hil.host.commands:urdf",
    "plant-info": "dualarm_hil.host.commands:plant_info",
    "budget": "dualarm_hil.dsp_target.commands:budget",
    "target": "dualarm_hil.dsp_target.commands:target",
    "keygen": "dualarm_hil.host.run_commands:keygen",
    "run": "dualarm_hil.host.run_commands:run",
    "host": "dualarm_hil.host.run_commands:host",
    "plot": "dualarm_hil.host.run_commands:plot",
    "compare": "dualarm_hil.host.run_commands:compare",
    "doctor": "dualarm_hil.host.run_commands:doctor",
    "faults": "dualarm_hil.host.run_commands:faults",
    "export": "dualarm_hil.host.export:export",
    "render": "dualarm_hil.host.render:render",
    "watch": "dualarm_hil.tools.watch:watch",
    "sweep": "dualarm_hil.host.sweep:sweep",
    "campaign": "dualarm_hil.host.campaign.command:campaign",
    "tune": "dualarm_hil.tools.tune:tune",
    "evaluate": "dualarm_hil.tools.evaluate:evaluate",
    "reproduce": "dualarm_hil.tools.reproduce:reproduce",
}



class LazyGroup(click.Group):
    """A group whose subcommands are imported on first use."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(COMMANDS)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        target = COMMANDS.get(cmd_name)
        if target is None:
            return None
        module_name, attribute = target.split(":")
        command = getattr(importlib.import_module(module_name), attribute)
        if not isinstance(command, click.Command):
            raise TypeError(f"{target} is not a click command")
        return command


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="dualarm-hil")
def cli() -> None:
    """Hardware-in-the-loop bench: a dual-arm robot plant, a DSP target, CAN between them."""


def main(argv: Sequence[str] | None = None) -> None:
    """Console entry point: run the group, turning click errors into one-line messages."""
    run_click_main(cli, argv)


if __name__ == "__main__":
    main()
