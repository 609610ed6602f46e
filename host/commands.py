"""``dualarm-hil urdf`` and ``dualarm-hil plant-info``: the plant model, printed.

``urdf`` prints the generated URDF (nominal links unless ``--uncertainty``).
``plant-info`` prints joints, limits, nominal and applied link parameters, motors,
gear reductions, reflected inertias N²·Jm, resolver resolution 2π/(8096·N) per
joint, and the mass-matrix diagonal at the neutral pose (links only, and with
N²·Jm: the nominal inertia a joint controller starts from); ``--json`` for JSON.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any

import click
import numpy as np

from dualarm_hil.host.payload import PayloadType
from dualarm_hil.host.urdf import ARM_NAMES, JOINT_AXES_XYZ, joint_name, link_inertia, urdf_text
from dualarm_hil.paper.parameters import (
    GRAVITY_M_S2,
    INERTIA_UNCERTAINTY,
    JOINTS_PER_ARM,
    N_JOINTS,
    RESOLVER_COUNTS_PER_REV,
    joint_limits_rad,
    link,
    motor,
    neutral_pose_rad,
    reduction,
    reflected_rotor_inertia_kgm2,
)

#: The plant's default (host.plant.PlantConfig); host.plant is imported only when
#: needed: importing pybullet prints a banner on stderr, which would make a usage
#: error two lines long.
DEFAULT_UNCERTAINTY = 1.0 + INERTIA_UNCERTAINTY


class FactorType(click.ParamType):
    """A finite number > 0."""

    name = "FACTOR"

    def convert(
        self, value: Any, param: click.Parameter | None, ctx: click.Context | None
    ) -> float:
        try:
            factor = float(value)
        except (TypeError, ValueError):
            factor = math.nan
        if not (math.isfinite(factor) and factor > 0):
            self.fail(f"must be a finite number > 0 (1.06 = +6 %), got {value!r}", param, ctx)
        return factor


def _payload_option(default: tuple[float, float]) -> Any:
    return click.option(
        "--payload-kg", type=PayloadType(), default=default, show_default=True,
        help="Point mass at the end effectors, kg: one value for both arms or LEFT,RIGHT.",
    )


@click.command()
@click.option(
    "--uncertainty", "uncertainty_factor", type=FactorType(), default=1.0, show_default=True,
    help="Scale of every link mass and inertia (1.06 = the plant's +6 %).",
)
@_payload_option((0.0, 0.0))
def urdf(uncertainty_factor: float, payload_kg: tuple[float, float]) -> None:
    """Print the robot's URDF (generated from paper.parameters)."""
    click.echo(urdf_text(uncertainty_factor, payload_kg), nl=False)


def _diagonal_kgm2(uncertainty_factor: float, payload_kg: tuple[float, float]) -> np.ndarray:
    from dualarm_hil.host.plant import RobotModel  # late: see DEFAULT_UNCERTAINTY

    with RobotModel(uncertainty_factor, payload_kg, gravity=False) as model:
        return np.diag(model.mass_matrix(neutral_pose_rad()))


def plant_summary(uncertainty_factor: float, payload_kg: tuple[float, float]) -> dict[str, Any]:
    """Everything ``plant-info --json`` prints, as a JSON-ready dict."""
    reflected = [reflected_rotor_inertia_kgm2(j) for j in range(N_JOINTS)]
    nominal_diag = _diagonal_kgm2(1.0, payload_kg)
    applied_diag = _diagonal_kgm2(uncertainty_factor, payload_kg)
    joints = []
    for j in range(N_JOINTS):
        lower, upper = joint_limits_rad(j)
        number = j % JOINTS_PER_ARM + 1
        joints.append({
            "name": joint_name(j),
            "index": j,
            "arm": ARM_NAMES[j // JOINTS_PER_ARM],
            "axis": list(JOINT_AXES_XYZ[j % JOINTS_PER_ARM]),
            "lower_limit_rad": lower,
            "upper_limit_rad": upper,
            "neutral_rad": neutral_pose_rad()[j],
            "gear_ratio": link(j).gear_ratio,
            "reduction": reduction(j),
            "link_nominal": dataclasses.asdict(link(j)),
            "link_inertia_nominal": dataclasses.asdict(link_inertia(number, 1.0)),
            "link_inertia_applied": dataclasses.asdict(link_inertia(number, uncertainty_factor)),
            "motor": dataclasses.asdict(motor(j)),
            "reflected_inertia_kgm2": float(reflected[j]),
            "resolver_resolution_rad": 2 * math.pi / (RESOLVER_COUNTS_PER_REV * reduction(j)),
            "mass_matrix_diagonal_kgm2": {
                "links_nominal": float(nominal_diag[j]),
                "links_applied": float(applied_diag[j]),
                "with_rotor_nominal": float(nominal_diag[j] + reflected[j]),
                "with_rotor_applied": float(applied_diag[j] + reflected[j]),
            },
        })
    return {
        "joints": joints,
        "uncertainty_factor": uncertainty_factor,
        "payload_kg": list(payload_kg),
        "mass_matrix_pose": "neutral (links only, payloads included, rotors added as N^2*Jm)",
        "resolver_counts_per_rev": RESOLVER_COUNTS_PER_REV,
        "gravity_m_s2": GRAVITY_M_S2,
    }


def _table(summary: dict[str, Any]) -> str:
    header = (
        f"{'joint':5} {'arm':5} {'axis':5} {'limits rad':>15} {'N':>4} {'N2Jm kgm2':>10} "
        f"{'resolver rad':>12} {'Mjj nom':>8} {'+N2Jm':>8} {'Mjj app':>8} {'+N2Jm':>8}"
    )
    lines = [
        f"uncertainty factor {summary['uncertainty_factor']}, payload {summary['payload_kg']} kg; "
        "M diagonal at the neutral pose, kg·m²",
        header,
    ]
    for joint in summary["joints"]:
        axis = "xyz"[joint["axis"].index(1)]
        diag = joint["mass_matrix_diagonal_kgm2"]
        limits = f"{joint['lower_limit_rad']:+.3f}..{joint['upper_limit_rad']:+.3f}"
        lines.append(
            f"{joint['name']:5} {joint['arm']:5} {axis:5} {limits:>15} {joint['reduction']:4.0f} "
            f"{joint['reflected_inertia_kgm2']:10.5f} {joint['resolver_resolution_rad']:12.3e} "
            f"{diag['links_nominal']:8.4f} {diag['with_rotor_nominal']:8.4f} "
            f"{diag['links_applied']:8.4f} {diag['with_rotor_applied']:8.4f}"
        )
    return "\n".join(lines)


@click.command()
@click.option(
    "--uncertainty", "uncertainty_factor", type=FactorType(), default=DEFAULT_UNCERTAINTY,
    show_default=True, help="Scale of the applied (true) link masses and inertias.",
)
@_payload_option((0.0, 0.0))
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of a table.")
def plant_info(uncertainty_factor: float, payload_kg: tuple[float, float], as_json: bool) -> None:
    """Print the plant's joints, parameters, reflected inertias and resolver steps."""
    summary = plant_summary(uncertainty_factor, payload_kg)
    click.echo(json.dumps(summary, indent=2) if as_json else _table(summary))
