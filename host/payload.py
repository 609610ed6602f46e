"""The payload at the end effectors: one rule for every way it is given.

``4`` (both arms), ``4,6`` (left, right), a TOML number or ``[4, 6]``: each mass is a
finite number of kilograms in [0, :data:`MAX_PAYLOAD_KG`]. The CLI (``--payload`` on
``run``, ``--payload-kg`` on ``urdf`` and ``plant-info``), scenario files and the
``payload`` fault all go through :func:`parse_payload_kg` / :func:`check_mass_kg`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import click

#: Largest payload per arm, kg (the arms' rated load is far below; beyond it the model is
#: no longer a robot arm).
MAX_PAYLOAD_KG = 50.0
PAYLOAD_FORMS = "KG or LEFT,RIGHT"


class PayloadError(ValueError):
    """A payload outside the rule; the message says what is allowed."""


def check_mass_kg(mass_kg: float) -> float:
    """One arm's payload, checked."""
    if isinstance(mass_kg, bool) or not isinstance(mass_kg, (int, float)):
        raise PayloadError(f"{mass_kg!r} is not a number of kg")
    if not (math.isfinite(mass_kg) and 0.0 <= mass_kg <= MAX_PAYLOAD_KG):
        raise PayloadError(f"{mass_kg!r} kg is out of range [0, {MAX_PAYLOAD_KG:g}] kg")
    return float(mass_kg)


def parse_payload_kg(value: str | float | Sequence[float]) -> tuple[float, float]:
    """(left, right) kg from ``4``, ``"4"``, ``"4,6"``, ``[4, 6]`` or ``(4, 6)`` (a list
    always has two values)."""
    if isinstance(value, str):
        try:
            masses: list[float] = [float(part) for part in value.split(",")]
        except ValueError:
            raise PayloadError(f"{value!r} is not {PAYLOAD_FORMS} (kg)") from None
    elif isinstance(value, bool):
        raise PayloadError(f"{value!r} is not a number of kg")
    elif isinstance(value, (int, float)):
        masses = [float(value)]
    else:
        masses = list(value)
        if len(masses) != 2:
            raise PayloadError(f"expected 2 values [left, right], got {value!r}")
    if len(masses) == 1:
        masses *= 2
    if len(masses) != 2:
        raise PayloadError(f"{value!r}: expected {PAYLOAD_FORMS} (one value or two)")
    return check_mass_kg(masses[0]), check_mass_kg(masses[1])


def format_payload_kg(payload_kg: tuple[float, float]) -> str:
    """The command-line form: ``4`` when both arms carry the same, else ``4,6``."""
    left, right = payload_kg
    return repr(left) if left == right else f"{left!r},{right!r}"


class PayloadType(click.ParamType):
    """``--payload`` / ``--payload-kg``: one value for both arms, or ``LEFT,RIGHT``."""

    name = "KG|LEFT,RIGHT"

    def convert(self, value: Any, param: click.Parameter | None,
                ctx: click.Context | None) -> tuple[float, float]:
        try:
            return parse_payload_kg(value)
        except (PayloadError, TypeError) as error:
            self.fail(f"payload: {error}", param, ctx)
