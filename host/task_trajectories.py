"""Trajectories of the tasks (host.tasks), registered into ``host.trajectories.TRAJECTORIES``.

The factories import their task modules on call: those modules import
``host.trajectories``, which imports this one at its end.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any


def trajectory_repeatability(cycles: int = 30, move_s: float = 0.55, dwell_s: float = 0.3,
                             duration_s: float | None = None) -> Any:
    """ISO 9283 cycles, see :class:`host.repeatability.RepeatabilityCycles` (the cycles set
    the duration; ``duration_s`` is ignored)."""
    from dualarm_hil.host.repeatability import RepeatabilityCycles

    return RepeatabilityCycles(int(cycles), move_s, dwell_s).trajectory()


def trajectory_peg_in_hole(clearance_mm: float = 0.5, chamfer_mm: float = 1.0,
                           duration_s: float | None = None) -> Any:
    """Approach, descent and hold of a peg-in-hole trial at the nominal hole, see
    :class:`host.peg.PegInsertion` (``duration_s`` is ignored)."""
    from dualarm_hil.host.peg import PegGeometry, PegInsertion

    return PegInsertion(PegGeometry(clearance_mm, chamfer_mm))


TASK_TRAJECTORIES: dict[str, Callable[..., Any]] = {
    "repeatability": trajectory_repeatability,
    "peg-in-hole": trajectory_peg_in_hole,
}
