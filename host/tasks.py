"""Tasks: a trajectory that brings its own world, parameters and metrics.

The paper's Cartesian experiments are runs like any other (target process, bus,
lock-step) whose trajectory names a task here. A task may build the plant (the
peg-in-hole world), builds the trajectory from the scenario's ``[task]`` table,
and adds its figures to summary.json and its PNGs to the run directory.

| trajectory    | task                    | ``[task]`` keys (defaults)                  |
|---------------|-------------------------|---------------------------------------------|
| b-shape       | B path in mm (Fig. 10)  | none                                        |
| repeatability | ISO 9283 pose repeatability | cycles (30), move_s (0.55), dwell_s (0.3) |
| peg-in-hole   | peg-in-hole trial       | see :class:`host.peg.PegTask`               |
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from dualarm_hil.host.telemetry import Telemetry

if TYPE_CHECKING:
    from dualarm_hil.host.config import RunConfig
    from dualarm_hil.host.plant import DualArmPlant, PlantConfig
    from dualarm_hil.host.trajectories import Trajectory


class TaskParameterError(ValueError):
    """A bad ``[task]`` key or value; the message names it."""


class Task:
    """A plain run: the plain plant, the named trajectory, no extra metrics."""

    #: key -> (default, low, high)
    PARAMS: ClassVar[dict[str, tuple[float, float, float]]] = {}
    #: Whether the task's trajectory and metrics take the settle hold before the trajectory
    #: (tasks with their own start dwell and timing run with settle_s = 0).
    SETTLES: ClassVar[bool] = True

    def __init__(self, trajectory: str, params: Mapping[str, float],
                 settle_s: float = 0.0, seed: int = 0) -> None:
        self.trajectory_name = trajectory
        self.params = self.check(trajectory, params)
        #: The settle hold this run really has (s).
        self.settle_s = settle_s if self.SETTLES else 0.0
        self.seed = seed

    @classmethod
    def check(cls, trajectory: str, params: Mapping[str, float]) -> dict[str, float]:
        """The parameters with defaults filled in; TaskParameterError names a bad one."""
        unknown = sorted(set(params) - set(cls.PARAMS))
        if unknown:
            allowed = ", ".join(sorted(cls.PARAMS)) or "none"
            raise TaskParameterError(
                f"task: {', '.join(unknown)} unknown for trajectory {trajectory!r} "
                f"(allowed: {allowed})")
        values = {key: default for key, (default, _, _) in cls.PARAMS.items()}
        for key, value in params.items():
            _, low, high = cls.PARAMS[key]
            if not (math.isfinite(value) and low <= value <= high):
                raise TaskParameterError(f"task: {key} = {value!r} is out of range [{low}, {high}]")
            values[key] = float(value)
        return values

    def make_plant(self, config: PlantConfig, run_dir: Path) -> DualArmPlant:
        """The plant of the run."""
        from dualarm_hil.host.plant import DualArmPlant

        return DualArmPlant(config)

    def make_trajectory(self) -> Trajectory:
        """The command generator's trajectory (after the settle hold)."""
        from dualarm_hil.host.trajectories import make_trajectory

        return make_trajectory(self.trajectory_name, settle_s=self.settle_s)

    def summary(self, run_dir: Path, telemetry: Telemetry) -> dict[str, Any]:
        """Entries added to summary.json after the run."""
        return {}

    def plot(self, run_dir: Path, telemetry: Telemetry, summary: dict[str, Any],
             title: str) -> list[Path]:
        """PNGs added to the run directory."""
        return []


class BPathTask(Task):
    """``b-shape``: the hands' Cartesian error in mm (Fig. 10)."""

    def summary(self, run_dir: Path, telemetry: Telemetry) -> dict[str, Any]:
        from dualarm_hil.host.cartesian import cartesian_summary

        return cartesian_summary(telemetry, self._path())

    def plot(self, run_dir: Path, telemetry: Telemetry, summary: dict[str, Any],
             title: str) -> list[Path]:
        from dualarm_hil.host.cartesian import plot_cartesian

        return [plot_cartesian(telemetry, self._path(), run_dir / "cartesian.png", title)]

    def _path(self) -> Any:
        return self.make_trajectory()


class RepeatabilityTask(Task):
    """``repeatability``: ISO 9283 pose repeatability of both hands."""

    PARAMS: ClassVar[dict[str, tuple[float, float, float]]] = {
        "cycles": (30.0, 2.0, 1000.0), "move_s": (0.55, 0.05, 60.0),
        "dwell_s": (0.3, 0.05, 60.0),
    }
    SETTLES: ClassVar[bool] = False  # the cycles start with their own dwell

    def _test(self) -> Any:
        from dualarm_hil.host.repeatability import RepeatabilityCycles

        p = self.params
        return RepeatabilityCycles(int(p["cycles"]), p["move_s"], p["dwell_s"])

    def make_trajectory(self) -> Trajectory:
        from dualarm_hil.host.trajectories import make_trajectory

        p = self.params
        return make_trajectory("repeatability", cycles=int(p["cycles"]), move_s=p["move_s"],
                               dwell_s=p["dwell_s"])

    def summary(self, run_dir: Path, telemetry: Telemetry) -> dict[str, Any]:
        from dualarm_hil.host.repeatability import repeatability_summary

        return {"repeatability": repeatability_summary(telemetry, self._test())}

    def plot(self, run_dir: Path, telemetry: Telemetry, summary: dict[str, Any],
             title: str) -> list[Path]:
        from dualarm_hil.host.repeatability import plot_repeatability

        path = plot_repeatability(summary.get("repeatability", {}),
                                  run_dir / "repeatability.png", title)
        return [] if path is None else [path]


#: trajectory name -> "module:Task class" (imported on use).
TASKS: dict[str, str] = {
    "b-shape": "dualarm_hil.host.tasks:BPathTask",
    "repeatability": "dualarm_hil.host.tasks:RepeatabilityTask",
    "peg-in-hole": "dualarm_hil.host.peg:PegTask",
}


def task_class(trajectory: str) -> type[Task]:
    """The task class of a trajectory (the plain :class:`Task` if none)."""
    target = TASKS.get(trajectory)
    if target is None:
        return Task
    module, name = target.split(":")
    cls = getattr(importlib.import_module(module), name)
    assert issubclass(cls, Task)
    return cls


def task_for(config: RunConfig) -> Task:
    """The task of a run configuration."""
    return task_class(config.trajectory)(config.trajectory, config.task, config.settle_s,
                                         config.seed)


def task_results(task: Task, run_dir: Path, title: str, plot: bool) -> dict[str, Any]:
    """The task's summary entries (and PNGs) from a finished run's telemetry."""
    telemetry = Telemetry(run_dir / "telemetry.csv")
    if len(telemetry) < 2:
        return {}
    summary = task.summary(run_dir, telemetry)
    if plot:
        task.plot(run_dir, telemetry, summary, title)
    return summary
