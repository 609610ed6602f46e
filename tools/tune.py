"""One tuner for every controller: the same objective, constraints, budget and seed.

``dualarm-hil tune --controller adaptive|pid|pid-ff|computed-torque --out GAINS.toml``

What every controller gets (in-process closed loop, :mod:`host.sim`: the PyBullet plant,
the resolvers' quantization, the drives' current limits, the target's float32 law):

* **objective**: the mean over the TUNING set (:data:`TUNING_SET`, disjoint from the
  evaluation set of :mod:`tools.evaluate`: other trajectories, other payloads) of the mean
  RMS position error over the joints, measured over the trajectory only (after the
  ``settle_s`` hold);
* **constraints**, a candidate failing any is refused (cost ∞): bounded (finite, max |E| <
  :data:`BOUND_RAD`), command chatter ≤ :data:`CHATTER_SHARE` (the RMS tick-to-tick command
  change of every joint, as a share of its full scale), on every tuning run and on the
  STRESS runs that an improving candidate must pass before it is taken: 6 kg with the PWM
  drive and armature inductance, and (where adaptation rates exist) every rate × 3, which
  must stay bounded with at most :data:`DEGRADATION_LIMIT` × the nominal cost;
* every run: +6 % plant inertia, the command applied one full period late (the latest the
  bus schedule allows), Ts = 1 ms;
* **search** (:func:`search`), the same for all: :data:`SOBOL_POINTS` scrambled Sobol points
  of the parameter box (scipy.stats.qmc, seeded) plus the start point, then a coordinate
  line search from the best feasible one that passes the stress runs (steps 1/4, 1/8, 1/16
  of the box, coordinate order shuffled by the seed); if none is feasible, from the least
  infeasible one, an infeasible candidate costing :data:`PENALTY_RAD` × (1 + its constraint
  violation); at most ``--budget`` candidate evaluations (stress runs included).

Parameters (:class:`Space` per controller kind):

| controller      | parameters (box)                                                      |
|-----------------|-----------------------------------------------------------------------|
| pid, pid-ff     | ω 5–150 rad/s (log), ξ 0.4–2, integral share r 0–0.9 (K_i = r·2ξ·ω·K_p) |
| computed-torque | the same three for the outer PID on the acceleration                  |
| adaptive        | the reference model ω, ξ (hence the initial PD), the P_I integral     |
|                 | share r (λ1 = r·2ξ·ω³ per kg·m²), the five rate groups A, B, C, P, V  |
|                 | (log10 multipliers −3…+9 on the paper's list), σ-leakage 0.01–10 /s   |
|                 | and the projection ratio 0.1–20 (both log)                            |

The output file is a complete gain set whose comments record the command, the settings,
every evaluated candidate and the checks.
"""

from __future__ import annotations

import dataclasses
import math
import random
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import click
import numpy as np
import tomli_w

from dualarm_hil.dsp_target.controller import KINDS, make_controller
from dualarm_hil.dsp_target.gains import (
    GAINS_DIR,
    ControllerError,
    GainSet,
    gains_to_mapping,
    load_gains,
)
from dualarm_hil.host.sim import SimResult

#: Largest RMS tick-to-tick change of the command, per joint, as a share of its full scale.
CHATTER_SHARE = 0.01
#: max |E| of a bounded run (rad).
BOUND_RAD = 0.5
RATE_MARGIN = 3.0
#: A rates × 3 run may cost at most this multiple of the nominal cost.
DEGRADATION_LIMIT = 2.0
SETTLE_S = 0.5
SOBOL_POINTS = 8
#: Cost of an infeasible candidate: PENALTY_RAD × (1 + its constraint violation), above any
#: feasible cost, so the line search can walk out of an infeasible region (it only ever
#: returns a feasible point that passed the stress runs).
PENALTY_RAD = 10.0
MAX_VIOLATION = 100.0
STEPS = (0.25, 0.125, 0.0625)
DEFAULT_BUDGET = 40
RATE_NAMES = ("a1", "a2", "b1", "b2", "c1", "c2", "p1", "p2", "v1", "v2")


# =========================================================================== scenarios
@dataclass(frozen=True)
class Scenario:
    """One in-process closed-loop setting (the run lasts settle_s + duration_s)."""

    name: str
    trajectory: str
    duration_s: float
    payload_kg: float
    params: tuple[tuple[str, Any], ...] = ()
    drive: str = "ideal"
    uncertainty: float = 0.06
    period_s: float = 0.001
    rate_multiplier: float = 1.0
    settle_s: float = SETTLE_S


#: Tuning set: trajectories and payloads the evaluation set does not use.
TUNING_SET = (
    Scenario("sine 5 kg", "sine", 3.0, 5.0,
             (("frequency_hz", (0.45, 0.55, 0.5, 0.8)), ("fade_s", 0.5))),
    Scenario("p2p 2 kg", "p2p", 2.5, 2.0),
)
_STRESS_BASE = TUNING_SET[0]
HEAVY_PWM = dataclasses.replace(_STRESS_BASE, name="6 kg, PWM drive with L", payload_kg=6.0,
                                drive="pwm")
RATES_X3 = dataclasses.replace(_STRESS_BASE, name=f"rates x{RATE_MARGIN:g}",
                               rate_multiplier=RATE_MARGIN)


class Runner:
    """Closed-loop runs on cached plants (one per payload, uncertainty and period)."""

    def __init__(self) -> None:
        self._plants: dict[tuple[float, float, float], Any] = {}
        self.runs = 0

    def _plant(self, scenario: Scenario) -> Any:
        from dualarm_hil.host.plant import DualArmPlant, PlantConfig

        key = (scenario.payload_kg, scenario.uncertainty, scenario.period_s)
        if key not in self._plants:
            self._plants[key] = DualArmPlant(PlantConfig(
                period_s=scenario.period_s, uncertainty_factor=1.0 + scenario.uncertainty,
                payload_kg=(scenario.payload_kg, scenario.payload_kg)))
        return self._plants[key]

    def run(self, kind: str, gains: GainSet, scenario: Scenario, structure: str) -> SimResult:
        from dualarm_hil.host.drives import make_drive
        from dualarm_hil.host.resolver import Resolvers
        from dualarm_hil.host.sim import simulate
        from dualarm_hil.host.trajectories import make_trajectory
        from dualarm_hil.paper.parameters import DRIVE_INDUCTANCE_H

        plant = self._plant(scenario)
        plant.reset()
        if scenario.rate_multiplier != 1.0:
            gains = scale_rates(gains, scenario.rate_multiplier)
        controller = make_controller(kind, gains, structure, scenario.drive,
                                     period_s=scenario.period_s)
        options = {"inductance_h": list(DRIVE_INDUCTANCE_H)} if scenario.drive == "pwm" else {}
        trajectory = make_trajectory(scenario.trajectory, scenario.duration_s,
                                     settle_s=scenario.settle_s, **dict(scenario.params))
        self.runs += 1
        return simulate(plant, make_drive(scenario.drive, **options), Resolvers(), trajectory,
                        controller, trajectory.duration_s, delay_s=scenario.period_s)

    def close(self) -> None:
        for plant in self._plants.values():
            plant.close()


def scale_rates(gains: GainSet, factor: float) -> GainSet:
    """Every adaptation rate of (28)–(30), (32), (33) × ``factor`` (λ1, λ2 of P_I, the law's
    integral action, stay: the PID's integral is not stressed either)."""
    a = gains.adaptation
    scaled = {name: getattr(a, name) * factor for name in RATE_NAMES}
    return dataclasses.replace(gains, adaptation=dataclasses.replace(a, **scaled))


# =========================================================================== metrics
def command_full_scale(drive: str, n_joints: int = 8) -> np.ndarray:
    """Full scale of the command per joint: the current limit (A) or duty 1."""
    from dualarm_hil.paper.parameters import drive_current_limit_a

    if drive == "pwm":
        return np.ones(n_joints)
    return np.array([drive_current_limit_a(j) for j in range(n_joints)])


def chatter_share(command: np.ndarray, drive: str) -> np.ndarray:
    """RMS tick-to-tick command change per joint / full scale."""
    steps = np.diff(command, axis=0)
    return np.sqrt(np.mean(steps**2, axis=0)) / command_full_scale(drive, command.shape[1])


@dataclass(frozen=True)
class Score:
    """What one run measured (errors over the trajectory only)."""

    rms_rad: np.ndarray
    max_rad: float
    chatter: float
    bounded: bool

    @property
    def mean_rms_rad(self) -> float:
        return float(np.mean(self.rms_rad)) if self.bounded else math.inf

    @property
    def feasible(self) -> bool:
        return self.bounded and self.chatter <= CHATTER_SHARE

    @property
    def violation(self) -> float:
        """How far the run is outside the constraints (0 when feasible; capped)."""
        excess = max(0.0, self.max_rad / BOUND_RAD - 1.0) + max(0.0, self.chatter / CHATTER_SHARE
                                                                 - 1.0)
        return min(excess if math.isfinite(excess) else MAX_VIOLATION, MAX_VIOLATION)


def score(result: SimResult, scenario: Scenario) -> Score:
    """The run's errors after the settle window, its chatter and whether it stayed bounded."""
    if result.diverged or not np.all(np.isfinite(result.q_rad)):
        return Score(np.full(8, math.inf), math.inf, math.inf, False)
    after = result.t_s - result.t_s[0] >= scenario.settle_s - 1e-9
    error = result.position_error_rad[after]
    rms = np.sqrt(np.mean(error**2, axis=0))
    worst = float(np.max(np.abs(error)))
    return Score(rms, worst, float(np.max(chatter_share(result.command, scenario.drive))),
                 worst < BOUND_RAD)


# =========================================================================== spaces
@dataclass(frozen=True)
class Parameter:
    """One searched parameter: its box, on a log10 scale when ``log``."""

    name: str
    low: float
    high: float
    log: bool = False
    start: float | None = None

    def value(self, u: float) -> float:
        """The parameter at the box coordinate u ∈ [0, 1]."""
        if self.log:
            return float(10.0 ** (math.log10(self.low) + u * math.log10(self.high / self.low)))
        return self.low + u * (self.high - self.low)

    def coordinate(self, value: float) -> float:
        if self.log:
            return math.log10(value / self.low) / math.log10(self.high / self.low)
        return (value - self.low) / (self.high - self.low)


FEEDBACK_PARAMETERS = (
    Parameter("omega_rad_s", 5.0, 150.0, log=True, start=10.0),
    Parameter("xi", 0.4, 2.0, start=1.0),
    Parameter("integral_share", 0.0, 0.9, start=1.0 / 6.0),
)


class Space:
    """A controller kind's searched parameters and how they make a gain set."""

    kind = ""
    base = ""
    parameters: tuple[Parameter, ...] = ()

    def gains(self, base: GainSet, values: dict[str, float]) -> GainSet:
        raise NotImplementedError

    def stress(self) -> tuple[Scenario, ...]:
        return (HEAVY_PWM,)


class FeedbackSpace(Space):
    """ω, ξ and the integral share of a ``[pid]`` or ``[computed_torque]`` table."""

    parameters = FEEDBACK_PARAMETERS

    def __init__(self, kind: str, table: str, base: str) -> None:
        self.kind, self.table, self.base = kind, table, base

    def gains(self, base: GainSet, values: dict[str, float]) -> GainSet:
        xi = values["xi"]
        feedback = dataclasses.replace(
            getattr(base, self.table), omega_rad_s=values["omega_rad_s"], xi=xi,
            integral_factor=values["integral_share"] * 2.0 * xi)
        return dataclasses.replace(base, **{self.table: feedback})


#: Log10 multipliers of the rate groups on the paper's list; start: the ω = 10 tuned set.
GROUPS = {"A": ("a1", "a2"), "B": ("b1", "b2"), "C": ("c1", "c2"), "P": ("p1", "p2"),
          "V": ("v1", "v2")}
_GROUP_START = {"A": 6.0, "B": 0.0, "C": 2.0, "P": 5.0, "V": 2.0}


class AdaptiveSpace(Space):
    """The reference model, the P_I integral share, the rate groups, leakage, projection."""

    kind, base = "adaptive", "paper"
    parameters = (
        *FEEDBACK_PARAMETERS,
        *(Parameter(f"log_{g}", -3.0, 9.0, start=_GROUP_START[g]) for g in GROUPS),
        Parameter("leakage_rate", 0.01, 10.0, log=True, start=0.1),
        Parameter("projection_ratio", 0.1, 20.0, log=True, start=15.0),
    )

    def __init__(self, reading: str = "printed") -> None:
        self.reading = reading

    def gains(self, base: GainSet, values: dict[str, float]) -> GainSet:
        from dualarm_hil.paper.parameters import PAPER_GAINS

        omega, xi = values["omega_rad_s"], values["xi"]
        rates = {name: getattr(PAPER_GAINS, name) * 10.0 ** values[f"log_{g}"]
                 for g, names in GROUPS.items() for name in names}
        adaptation = dataclasses.replace(
            base.adaptation, **rates, inertia_weighted=True, p_i1=1.0, p_i2=1.0,
            lambda1=values["integral_share"] * 2.0 * xi * omega**3, lambda2=0.0,
            reading=self.reading, leakage="sigma", leakage_rate=values["leakage_rate"],
            projection_ratio=values["projection_ratio"])
        initial = dataclasses.replace(base.initial, omega_rad_s=omega, xi=xi)
        return dataclasses.replace(base, adaptation=adaptation, initial=initial)

    def stress(self) -> tuple[Scenario, ...]:
        return (HEAVY_PWM, RATES_X3)


def make_space(kind: str, reading: str = "printed") -> Space:
    """The search space of a controller kind."""
    spaces: dict[str, Callable[[], Space]] = {
        "adaptive": lambda: AdaptiveSpace(reading),
        "pid": lambda: FeedbackSpace("pid", "pid", "pid-omega10"),
        "pid-ff": lambda: FeedbackSpace("pid-ff", "pid", "pid-omega10"),
        "computed-torque": lambda: FeedbackSpace("computed-torque", "computed_torque",
                                                 "pid-omega10"),
    }
    if kind not in spaces:
        raise ControllerError(f"controller: {kind!r} is not one of {', '.join(KINDS)}")
    return spaces[kind]()


# =========================================================================== search
@dataclass
class Trial:
    """One evaluated candidate."""

    point: tuple[float, ...]
    cost: float
    note: str = ""


@dataclass
class SearchLog:
    trials: list[Trial] = field(default_factory=list)
    accepted: list[Trial] = field(default_factory=list)
    evaluations: int = 0


class OutOfBudget(Exception):
    """The evaluation budget is spent."""


def search(
    cost: Callable[[tuple[float, ...]], float],
    stress_ok: Callable[[tuple[float, ...], float], bool],
    start: tuple[float, ...], budget: int, seed: int, log: SearchLog,
    echo: Callable[[str], None],
) -> tuple[float, ...] | None:
    """Sobol exploration then a coordinate line search in [0, 1]^d (module docstring).

    ``cost`` and ``stress_ok`` each use one evaluation of the budget. Returns the best
    point that passed the stress runs (None: none did)."""
    from scipy.stats import qmc

    cache: dict[tuple[float, ...], float] = {}

    def spend() -> None:
        if log.evaluations >= budget:
            raise OutOfBudget
        log.evaluations += 1

    def f(x: tuple[float, ...]) -> float:
        key = tuple(round(v, 6) for v in x)
        if key not in cache:
            spend()
            cache[key] = cost(key)
            log.trials.append(Trial(key, cache[key]))
            echo(f"  [{log.evaluations}/{budget}] {_fmt(key)} -> {cache[key] * 1e3:.3f} mrad")
        return cache[key]

    def ok(x: tuple[float, ...], c: float) -> bool:
        spend()
        verdict = stress_ok(x, c)
        log.trials[-1].note = "stress ok" if verdict else "stress REFUSED"
        return verdict

    def feasible(c: float) -> bool:
        return c < PENALTY_RAD

    dims = len(start)
    sobol = qmc.Sobol(dims, scramble=True, seed=seed).random(SOBOL_POINTS)
    best: tuple[float, ...] | None = None
    try:
        candidates = [start, *(tuple(float(v) for v in row) for row in sobol)]
        ranked = sorted(((f(x), x) for x in candidates), key=lambda item: item[0])
        current, current_cost = tuple(round(v, 6) for v in ranked[0][1]), ranked[0][0]
        for c, x in ranked:
            if feasible(c) and ok(x, c):
                best = tuple(round(v, 6) for v in x)
                current, current_cost = best, c
                log.accepted.append(Trial(best, c))
                break
        rng = random.Random(seed)
        for step in STEPS:
            order = list(range(dims))
            rng.shuffle(order)
            for d in order:
                for direction in (1.0, -1.0):
                    moved = False
                    while True:
                        trial = list(current)
                        trial[d] = round(current[d] + direction * step, 6)
                        if not 0.0 <= trial[d] <= 1.0:
                            break
                        t = tuple(trial)
                        c = f(t)
                        if c >= current_cost or (feasible(c) and not ok(t, c)):
                            break
                        current, current_cost, moved = t, c, True
                        if feasible(c):
                            best = t
                            log.accepted.append(Trial(best, c))
                    if moved:
                        break
    except OutOfBudget:
        echo(f"budget of {budget} evaluations spent")
    return best


def _fmt(x: Sequence[float]) -> str:
    return " ".join(f"{v:.3f}" for v in x)


# =========================================================================== tuner
@dataclass
class Tuner:
    """The tuner of one controller kind (module docstring)."""

    space: Space
    structure: str = "decentralized"
    runner: Runner = field(default_factory=Runner)
    echo: Callable[[str], None] = print

    def __post_init__(self) -> None:
        self.base = load_gains(self.space.base)

    def values(self, x: Sequence[float]) -> dict[str, float]:
        return {p.name: p.value(u) for p, u in zip(self.space.parameters, x, strict=True)}

    def gains(self, x: Sequence[float]) -> GainSet:
        return self.space.gains(self.base, self.values(x))

    def evaluate(self, gains: GainSet, scenario: Scenario) -> Score:
        result = self.runner.run(self.space.kind, gains, scenario, self.structure)
        return score(result, scenario)

    def cost(self, x: Sequence[float]) -> float:
        """Mean over the tuning set of the mean RMS error (rad); a candidate breaking a
        constraint on any run costs PENALTY_RAD × (1 + the summed violation)."""
        gains = self.gains(x)
        scores = [self.evaluate(gains, scenario) for scenario in TUNING_SET]
        for scenario, s in zip(TUNING_SET, scores, strict=True):
            if not s.feasible:
                self.echo(f"    {scenario.name}: max |E| {s.max_rad * 1e3:.0f} mrad, chatter "
                          f"{s.chatter:.2%}: REFUSED")
        if all(s.feasible for s in scores):
            return float(np.mean([s.mean_rms_rad for s in scores]))
        return PENALTY_RAD * (1.0 + sum(s.violation for s in scores))

    def stress_ok(self, x: Sequence[float], nominal: float) -> bool:
        gains = self.gains(x)
        for scenario in self.space.stress():
            s = self.evaluate(gains, scenario)
            if scenario.rate_multiplier != 1.0:
                ok = s.bounded and s.mean_rms_rad <= DEGRADATION_LIMIT * nominal
            else:
                ok = s.feasible
            self.echo(f"    {scenario.name}: mean RMS {s.mean_rms_rad * 1e3:.3f} mrad, chatter "
                      f"{s.chatter:.2%} {'ok' if ok else 'REFUSED'}")
            if not ok:
                return False
        return True

    def start(self) -> tuple[float, ...]:
        return tuple(p.coordinate(p.start if p.start is not None else p.value(0.5))
                     for p in self.space.parameters)

    def tune(self, budget: int, seed: int) -> tuple[GainSet | None, SearchLog]:
        log = SearchLog()
        best = search(self.cost, self.stress_ok, self.start(), budget, seed, log, self.echo)
        return (self.gains(best) if best is not None else None), log


def gain_file_text(
    tuner: Tuner, gains: GainSet, log: SearchLog, name: str, command: str, seed: int,
    budget: int, elapsed_s: float, checks: dict[str, Score],
) -> str:
    """The tuned gain set as TOML with the search recorded in comments."""
    names = [p.name for p in tuner.space.parameters]
    lines = [
        "# Written by `dualarm-hil tune` (tools/tune.py): do not edit by hand, rerun it.",
        f"# Command: {command}",
        f"# Controller {tuner.space.kind}, structure {tuner.structure}, seed {seed}, budget "
        f"{budget} evaluations ({log.evaluations} used, {tuner.runner.runs} runs, "
        f"{elapsed_s:.0f} s).",
        "# Objective: mean over the tuning set of the mean RMS position error over the joints "
        f"after a {SETTLE_S:g} s settle;",
        "#   tuning set: " + "; ".join(
            f"{s.name} ({s.trajectory} {s.duration_s:g} s)" for s in TUNING_SET),
        "#   every run: +6 % inertia, one period of command delay, Ts = 1 ms, resolvers, "
        "drive current limits.",
        f"# Constraints: max |E| < {BOUND_RAD} rad, chatter <= {CHATTER_SHARE:.0%} of full scale "
        "per tick on every run; stress runs of an accepted move: "
        + ", ".join(s.name for s in tuner.space.stress()) + ".",
        "# Search: scrambled Sobol points + coordinate line search, box coordinates of: "
        + ", ".join(names),
        "# Evaluated (box coordinates -> cost mrad, note):",
    ]
    for trial in log.trials:
        cost = f"{trial.cost * 1e3:.3f}" if trial.cost < PENALTY_RAD else (
            f"infeasible (violation {trial.cost / PENALTY_RAD - 1:.2f})")
        lines.append(f"#   {_fmt(trial.point)} -> {cost} {trial.note}".rstrip())
    values = tuner.values(log.accepted[-1].point)
    lines.append("# Chosen: " + ", ".join(f"{k} = {v:.6g}" for k, v in values.items()))
    for scenario, s in checks.items():
        lines.append(f"# check {scenario}: mean RMS {s.mean_rms_rad * 1e3:.3f} mrad, max |E| "
                     f"{s.max_rad * 1e3:.1f} mrad, chatter {s.chatter:.2%}")
    mapping = gains_to_mapping(dataclasses.replace(
        gains, name=name, description=f"{tuner.space.kind} tuned by `dualarm-hil tune` "
        f"(seed {seed}, budget {budget})"))
    return "\n".join(lines) + "\n" + tomli_w.dumps(mapping)


@click.command("tune")
@click.option("--controller", "kind", type=click.Choice(KINDS), required=True,
              help="Controller to tune.")
@click.option("--structure", type=click.Choice(("decentralized", "full")),
              default="decentralized", show_default=True, help="Adaptive gain structure.")
@click.option("--reading", type=click.Choice(("printed", "derived")), default="printed",
              show_default=True, help="Adaptive: (28)–(33) as printed or as (24)–(27) derive.")
@click.option("--budget", type=click.IntRange(4, 10_000), default=DEFAULT_BUDGET,
              show_default=True, help="Candidate evaluations (stress runs included).")
@click.option("--seed", type=int, default=0, show_default=True, help="Sobol and order seed.")
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Gain file to write (default: dsp_target/gains/<controller>.toml; "
                   "adaptive: tuned.toml).")
@click.option("--name", default=None, help="Gain-set name (default: the file's stem).")
@click.option("--dry-run", is_flag=True, help="Search and report; write nothing.")
def tune(kind: str, structure: str, reading: str, budget: int, seed: int, out: Path | None,
         name: str | None, dry_run: bool) -> int:
    """Tune one controller's gains by the common objective and constraints."""
    out = out or GAINS_DIR / f"{'tuned' if kind == 'adaptive' else kind}.toml"
    command = f"dualarm-hil tune --controller {kind} --structure {structure} " + (
        f"--reading {reading} " if kind == "adaptive" else "") + (
        f"--budget {budget} --seed {seed} --out {out.name}")
    tuner = Tuner(make_space(kind, reading), structure, echo=lambda m: click.echo(m))
    started = time.perf_counter()
    try:
        gains, log = tuner.tune(budget, seed)
        if gains is None:
            click.echo("dualarm-hil: error: no candidate passed the constraints; nothing written",
                       err=True)
            return 1
        checks = {s.name: tuner.evaluate(gains, s) for s in (*TUNING_SET, *tuner.space.stress())}
    finally:
        tuner.runner.close()
    elapsed_s = time.perf_counter() - started
    for label, s in checks.items():
        click.echo(f"{label:28s} mean RMS {s.mean_rms_rad * 1e3:8.3f} mrad  max |E| "
                   f"{s.max_rad * 1e3:7.1f} mrad  chatter {s.chatter:.2%}")
    text = gain_file_text(tuner, gains, log, name or out.stem, command, seed, budget, elapsed_s,
                          checks)
    if not dry_run:
        out.write_text(text)
        click.echo(f"wrote {out} ({log.evaluations} evaluations, {elapsed_s:.0f} s)")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(tune.main(standalone_mode=True))
