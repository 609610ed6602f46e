"""External disturbances acting on the plant (the paper's "some external disturbances").

Fault spec (``--fault``, or ``faults = [...]`` in a scenario)::

    disturb=force:FX:FY:FZ,arm=left|right[,shape=step|impulse]@T0..T1
    disturb=torque:J:TAU[,shape=step|impulse]@T0..T1

| kind   | meaning                                                        | unit |
|--------|----------------------------------------------------------------|------|
| force  | a force at the hand (end effector) of ``arm``, world frame      | N    |
| torque | a torque on joint J (1..8)                                      | N·m  |
| step   | the value held over [T0, T1)                                    |      |
| impulse| half-sine over [T0, T1), peak (π/2)·value: the step's impulse   |      |

A hand force F acts on the joints as τ = Jᵀ(q)·F (J the hand's 3×4 position
Jacobian at the true joint angles of the sub-step): the plant adds it to the drives'
torque before its rotor-inertia solve, so the disturbance sees the full joint inertia
(M + N²·Jm) — PyBullet's ``applyExternalForce`` would push the links alone, past the
rotors. It acts in the plant, so the same way in both clocks.

Example: ``disturb=force:0:0:-100,arm=left,shape=impulse@2.0..2.2`` is a 20 N·s push
down on the left hand.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dualarm_hil.host import kinematics
from dualarm_hil.paper.parameters import JOINTS_PER_ARM, N_JOINTS

Vector = NDArray[np.float64]
SHAPES = ("step", "impulse")
ARMS = {"left": 0, "right": 1}


class DisturbanceSpecError(ValueError):
    """A malformed disturbance value; the message says what is expected."""


@dataclass(frozen=True)
class Disturbance:
    """One disturbance: a hand force (``arm`` ≥ 0) or a joint torque (``joint`` ≥ 0)."""

    start_s: float
    end_s: float
    force_n: tuple[float, float, float] = (0.0, 0.0, 0.0)
    arm: int = -1
    joint: int = -1
    torque_nm: float = 0.0
    shape: str = "step"

    def __post_init__(self) -> None:
        if self.shape not in SHAPES:
            raise DisturbanceSpecError(f"shape={self.shape!r} is not one of {', '.join(SHAPES)}")
        if not (math.isfinite(self.end_s) and self.end_s > self.start_s >= 0.0):
            raise DisturbanceSpecError("a disturbance needs a finite window @T0..T1 with T1 > T0")

    def scale(self, t_s: float) -> float:
        """The shape's factor at ``t_s`` (0 outside the window)."""
        if not self.start_s <= t_s < self.end_s:
            return 0.0
        if self.shape == "step":
            return 1.0
        phase = (t_s - self.start_s) / (self.end_s - self.start_s)
        return 0.5 * math.pi * math.sin(math.pi * phase)

    @property
    def impulse(self) -> float:
        """∫ value dt over the window: N·s for a force (its magnitude), N·m·s for a torque."""
        magnitude = float(np.linalg.norm(self.force_n)) if self.arm >= 0 else abs(self.torque_nm)
        return magnitude * (self.end_s - self.start_s)

    def joint_torque_nm(self, t_s: float, q_rad: Vector) -> Vector:
        """The 8 joint torques the disturbance exerts at ``t_s`` with the joints at ``q_rad``."""
        torque = np.zeros(N_JOINTS)
        factor = self.scale(t_s)
        if factor == 0.0:
            return torque
        if self.arm >= 0:
            arm = slice(self.arm * JOINTS_PER_ARM, (self.arm + 1) * JOINTS_PER_ARM)
            jacobian = kinematics.position_jacobian(q_rad[arm])
            torque[arm] = jacobian.T @ (np.asarray(self.force_n) * factor)
        else:
            torque[self.joint] = self.torque_nm * factor
        return torque


def parse_disturbance(value: str, arm: str | None, shape: str | None, start_s: float,
                      end_s: float) -> Disturbance:
    """A Disturbance from the parts of a ``disturb=VALUE,arm=..,shape=..@T0..T1`` spec."""
    name, *numbers = value.split(":")
    try:
        values = [float(v) for v in numbers]
    except ValueError:
        raise DisturbanceSpecError(f"disturb {value!r}: the values must be numbers") from None
    if not all(math.isfinite(v) for v in values):
        raise DisturbanceSpecError(f"disturb {value!r}: the values must be finite")
    common = {"start_s": start_s, "end_s": end_s, "shape": shape or "step"}
    if name == "force" and len(values) == 3:
        if arm not in ARMS:
            raise DisturbanceSpecError("disturb=force needs arm=left or arm=right")
        force = (values[0], values[1], values[2])
        return Disturbance(force_n=force, arm=ARMS[arm], **common)  # type: ignore[arg-type]
    if name == "torque" and len(values) == 2:
        if arm is not None:
            raise DisturbanceSpecError("disturb=torque takes no arm (the joint says it)")
        joint = int(values[0])
        if joint != values[0] or not 1 <= joint <= N_JOINTS:
            raise DisturbanceSpecError(f"disturb=torque: joint {numbers[0]} is not 1..{N_JOINTS}")
        return Disturbance(joint=joint - 1, torque_nm=values[1], **common)  # type: ignore[arg-type]
    raise DisturbanceSpecError(f"disturb {value!r} is force:FX:FY:FZ (N, with arm=) or "
                               "torque:J:TAU (N·m)")


def total_torque_nm(disturbances: list[Disturbance], t_s: float, q_rad: Vector) -> Vector:
    """The sum of the active disturbances' joint torques."""
    torque = np.zeros(N_JOINTS)
    for disturbance in disturbances:
        torque += disturbance.joint_torque_nm(t_s, q_rad)
    return torque


def plant_disturbances(faults: Iterable[Any]) -> list[Disturbance]:
    """The disturbances among typed faults (``host.faults.Disturb``), for
    ``plant.disturbances``: the plant applies each over its window, in plant time."""
    return [f.disturbance for f in faults if getattr(f, "kind", "") == "disturb"]


def disturbance_summary(faults: Iterable[Any]) -> list[dict[str, Any]]:
    """summary.json's ``disturbances``: each disturbance's window, shape and impulse."""
    return [{"spec": str(f), "start_s": d.start_s, "end_s": d.end_s, "shape": d.shape,
             "impulse": d.impulse, "unit": "N·s" if d.arm >= 0 else "N·m·s"}
            for f in faults if getattr(f, "kind", "") == "disturb"
            for d in [f.disturbance]]
