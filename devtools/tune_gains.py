"""Reproducible gain search for the adaptive law; writes ``dsp_target/gains/tuned.toml``.

Run: ``.venv/bin/python -m devtools.tune_gains --seed 0`` (about two minutes on one core).

What is searched: five log10 multipliers on the paper's list (Section IV), one per gain
group, the inner weights p_x1, p_x2 and hence their ratios kept as printed:

| group | scaled together | eq.  |
|-------|-----------------|------|
| A     | a1, a2          | (28) |
| B     | b1, b2          | (29) |
| C     | c1, c2          | (30) |
| P     | p1, p2          | (32) |
| V     | v1, v2          | (33) |

with ``inertia_weighted = true`` (rates of joint i × J_nom,i, see dsp_target.adaptive) so
one set of scalars fits joints whose inertias differ by a factor 80, p_i1 = p_i2 = 1, and
the initial values of the paper set (the reference model's PD on J_nom, P_A(0) = J_nom).

Not searched, by a fairness rule: the fixed part of P_I (31). λ1 is set so that
λ1·p_i1·J_nom equals the PID baseline's integral gain (integral_factor·ω³·J_nom), and λ2
keeps the paper's 0.02 (negligible next to P_P(0) = 100·J_nom). With every adaptation
rate at zero the tuned law is then exactly the PID baseline plus the feed-forward
P_A(0)·q̈_r, so what it gains over the PID is what adaptation adds. (Searching λ1, λ2 as
well drives them to a high-gain fixed PI — λ2·p_i2 ≈ 2·10⁴·J_nom N·m/rad — that beats
the PID by stiffness alone; that is not the comparison the paper makes.)

Objective: mean over the 8 joints of the RMS position error on trajectory C (5 s) with a
4 kg payload on each arm and +6 % link inertia, ideal current drive, Ts = 1 ms, 4 plant
sub-steps, decentralized structure (the default scenario), and the command applied one
full period late (``DELAY_S``): the worst arrival the bus schedule allows. Tuned without
that delay the law finds very high adaptive stiffness that the bus delay then destabilizes
(4.6 → 27 mrad on J2 with 0.5 ms), so the delay is part of the objective.

Smoothness: a candidate whose command changes by more than ``CHATTER_SHARE`` (1 %) of
its full scale per tick (RMS, any joint) is refused, like an unstable one.

Stability margin, two parts:

* a priori (no simulation): with the adaptation frozen at its initial values the loop of
  joint i is J s³ + P_V(0) s² + (P_P(0) + λ2 p_i2 J_nom) s + λ1 p_i1 J_nom; it must be
  stable (Routh) for a plant inertia up to ``ROUTH_MARGIN`` × J_nom — 3, above the
  2.5 × J_nom that joints 1–2 reach with 6 kg and +6 % on trajectory C;
* during the search, a move that lowers the cost is taken only if the same gains with
  every adaptation rate × ``RATE_MARGIN`` (3) stay bounded (max |E| < 0.5 rad) and their
  mean RMS error is at
  most ``DEGRADATION_LIMIT`` (2) × the nominal one: a gain margin of 3 on the rates;
* a posteriori, on the last accepted point (else the one before, …): bounded (finite,
  max |E| < ``BOUND_RAD``) with 6 kg, with the rates × 3, with no and with half a period
  of delay, and with the PWM drive (armature inductance on), at 4 kg and one period of
  delay unless stated.

Search: coordinate line search from the paper's values (multipliers 10⁰), steps of 1,
0.5 and 0.25 decades, coordinates visited in an order shuffled by ``--seed``, box
[−3, 9] decades. Every evaluation is deterministic (the plant has no random part).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import random
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dualarm_hil.dsp_target.controller import make_controller
from dualarm_hil.dsp_target.gains import GAINS_DIR, AdaptationGains, GainSet, load_gains
from dualarm_hil.host.drives import make_drive
from dualarm_hil.host.plant import DualArmPlant, PlantConfig
from dualarm_hil.host.resolver import Resolvers
from dualarm_hil.host.sim import SimResult, simulate
from dualarm_hil.host.trajectories import make_trajectory
from dualarm_hil.protocol.parameters import (
    DRIVE_INDUCTANCE_H,
    INERTIA_UNCERTAINTY,
    N_JOINTS,
    PAYLOADS_KG,
    SAMPLING_PERIOD_S,
    drive_current_limit_a,
)

GROUPS: dict[str, tuple[str, ...]] = {
    "A": ("a1", "a2"), "B": ("b1", "b2"), "C": ("c1", "c2"), "P": ("p1", "p2"),
    "V": ("v1", "v2"),
}
RATE_NAMES = tuple(name for names in GROUPS.values() for name in names)
STEPS_DECADES = (1.0, 0.5, 0.25)
BOX_DECADES = (-3.0, 9.0)
ROUTH_MARGIN = 3.0
RATE_MARGIN = 3.0
#: A move is refused when the run with every rate × RATE_MARGIN has a mean RMS error
#: above this multiple of the nominal one (a sign of the loop nearing instability).
DEGRADATION_LIMIT = 2.0
#: Largest RMS tick-to-tick change of the command, per joint, as a share of its full scale
#: (current limit or duty 1). The PID stays under 0.3 %; without this bound the search
#: finds a P_A whose proportional part (a1·(p_a1 E + p_a2 Ė)·q̈_r², fed by the quantized
#: velocity) rattles J3's current by 0.6 A per tick for a 4 % lower error.
CHATTER_SHARE = 0.01
#: max |E| of a bounded run in the final checks (rad); the tuned law stays near 15 mrad.
BOUND_RAD = 0.1
#: max |E| beyond which a search run counts as unstable (rad): the paper's own gains
#: reach 0.24 rad on trajectory C, so the final bound would refuse the start point.
SEARCH_BOUND_RAD = 0.5
TRAJECTORY = "C"
DURATION_S = 5.0
NOMINAL_PAYLOAD_KG, HEAVY_PAYLOAD_KG = PAYLOADS_KG
#: Command delay of every run unless stated: one full period, the latest a command can
#: arrive before SYNC(k+1) (the HIL's bus delay is below it); see host.sim.
DELAY_S = SAMPLING_PERIOD_S
_PWM_OPTIONS = {"inductance_h": list(DRIVE_INDUCTANCE_H)}


@dataclass(frozen=True)
class Case:
    """One closed-loop evaluation setting."""

    payload_kg: float = NOMINAL_PAYLOAD_KG
    rate_multiplier: float = 1.0
    delay_s: float = DELAY_S
    kind: str = "adaptive"
    structure: str = "decentralized"
    drive: str = "ideal"


def candidate(base: GainSet, log_scales: dict[str, float], rate_multiplier: float = 1.0) -> GainSet:
    """The base set with each group's rates × 10^scale × ``rate_multiplier`` and λ1 by the
    fairness rule (module docstring)."""
    rates: dict[str, Any] = {}
    for group, names in GROUPS.items():
        factor = 10.0 ** log_scales.get(group, 0.0) * rate_multiplier
        for name in names:
            rates[name] = getattr(base.adaptation, name) * factor
    init = base.initial
    lambda1 = base.pid.integral_factor * init.omega_rad_s**3
    adaptation = dataclasses.replace(
        base.adaptation, inertia_weighted=True, lambda1=lambda1, p_i1=1.0, p_i2=1.0
    )
    adaptation = dataclasses.replace(adaptation, **rates)
    return dataclasses.replace(base, adaptation=adaptation)


def without_adaptation(gains: GainSet) -> GainSet:
    """The same set with every adaptation rate of (28)–(30), (32), (33) at zero."""
    zero: dict[str, Any] = dict.fromkeys(RATE_NAMES, 0.0)
    return dataclasses.replace(gains, adaptation=dataclasses.replace(gains.adaptation, **zero))


def routh_margin(gains: GainSet) -> float:
    """Largest plant/nominal inertia ratio for which every joint's frozen initial loop
    (see the module docstring) is still stable, minimum over the joints."""
    a, init = gains.adaptation, gains.initial
    margins = []
    for inertia in init.nominal_inertia_kgm2:
        weight = inertia if a.inertia_weighted else 1.0
        damping = 2.0 * init.xi * init.omega_rad_s * inertia
        stiffness = init.omega_rad_s**2 * inertia + a.lambda2 * a.p_i2 * weight
        integral = a.lambda1 * a.p_i1 * weight
        # J s³ + d s² + k s + i stable iff d k > J i, i.e. J < d k / i
        margins.append(math.inf if integral == 0.0 else damping * stiffness / integral / inertia)
    return min(margins)


class Evaluator:
    """Closed-loop runs on reusable plants (one per payload)."""

    def __init__(self, duration_s: float = DURATION_S) -> None:
        self.duration_s = duration_s
        self.trajectory = make_trajectory(TRAJECTORY, duration_s)
        self._plants: dict[float, DualArmPlant] = {}
        self.runs = 0

    def plant(self, payload_kg: float) -> DualArmPlant:
        if payload_kg not in self._plants:
            config = PlantConfig(
                payload_kg=(payload_kg, payload_kg), uncertainty_factor=1.0 + INERTIA_UNCERTAINTY
            )
            self._plants[payload_kg] = DualArmPlant(config)
        return self._plants[payload_kg]

    def run(self, gains: GainSet, case: Case) -> SimResult:
        plant = self.plant(case.payload_kg)
        plant.reset()
        gains = candidate(gains, {}, case.rate_multiplier) if case.rate_multiplier != 1 else gains
        controller = make_controller(case.kind, gains, case.structure, case.drive)
        self.runs += 1
        drive = make_drive(case.drive, **(_PWM_OPTIONS if case.drive == "pwm" else {}))
        return simulate(
            plant, drive, Resolvers(), self.trajectory, controller,
            self.duration_s, delay_s=case.delay_s,
        )

    def close(self) -> None:
        for plant in self._plants.values():
            plant.close()


def objective(result: SimResult) -> float:
    """Mean RMS position error over the joints (rad); inf for a diverged run."""
    if result.diverged or not np.all(np.isfinite(result.q_rad)):
        return math.inf
    return float(np.mean(result.rms_position_error_rad))


def command_limit(drive: str) -> np.ndarray:
    """Full scale of the command per joint: the current limit (A) or duty 1."""
    if drive == "pwm":
        return np.ones(N_JOINTS)
    return np.array([drive_current_limit_a(j) for j in range(N_JOINTS)])


def chatter(result: SimResult, drive: str) -> np.ndarray:
    """RMS tick-to-tick command change per joint, as a share of the command's full scale."""
    steps = np.diff(result.command, axis=0)
    return np.sqrt(np.mean(steps**2, axis=0)) / command_limit(drive)


def chatter_ok(result: SimResult, drive: str) -> bool:
    return bool(np.all(chatter(result, drive) <= CHATTER_SHARE))


def bounded(result: SimResult, bound_rad: float = BOUND_RAD) -> bool:
    """Finite and max |E| below ``bound_rad`` on every joint."""
    return not result.diverged and float(np.max(result.max_position_error_rad)) < bound_rad


def line_search(
    cost: Callable[[dict[str, float]], float],
    margin_ok: Callable[[dict[str, float], float], bool],
    seed: int,
    log: Callable[[str], None],
) -> list[dict[str, float]]:
    """Coordinate line search in log10 multipliers (module docstring).

    A move is taken when it lowers the cost and ``margin_ok(point, cost)`` holds (checked
    only for moves that lower the cost). Returns the accepted points, best last."""
    rng = random.Random(seed)
    cache: dict[tuple[float, ...], float] = {}

    def f(x: dict[str, float]) -> float:
        key = tuple(round(x[g], 6) for g in GROUPS)
        if key not in cache:
            cache[key] = cost(x)
            log(f"  {_fmt(x)} -> {cache[key] * 1e3:.3f} mrad")
        return cache[key]

    best = dict.fromkeys(GROUPS, 0.0)
    best_cost = f(best)
    accepted = [best]
    for step in STEPS_DECADES:
        order = list(GROUPS)
        rng.shuffle(order)
        log(f"step {step} decade(s), order {' '.join(order)}")
        for group in order:
            for direction in (1.0, -1.0):
                moved = False
                while True:
                    trial = dict(best)
                    trial[group] = best[group] + direction * step
                    if not BOX_DECADES[0] <= trial[group] <= BOX_DECADES[1]:
                        break
                    trial_cost = f(trial)
                    if trial_cost >= best_cost or not margin_ok(trial, trial_cost):
                        break
                    best, best_cost, moved = trial, trial_cost, True
                    accepted.append(best)
                if moved:
                    break
    return accepted


def _fmt(x: dict[str, float]) -> str:
    return " ".join(f"{g}={x[g]:+.2f}" for g in GROUPS)


MARGIN_CASE = Case(rate_multiplier=RATE_MARGIN)
VALIDATION_CASES = {
    f"{HEAVY_PAYLOAD_KG:g} kg": Case(payload_kg=HEAVY_PAYLOAD_KG),
    f"rates x{RATE_MARGIN:g}": MARGIN_CASE,
    "no delay": Case(delay_s=0.0),
    "half-period delay": Case(delay_s=SAMPLING_PERIOD_S / 2),
    "pwm drive with L": Case(drive="pwm"),
}


def validate(evaluator: Evaluator, gains: GainSet) -> dict[str, tuple[SimResult, bool]]:
    """Each validation case's run and verdict: bounded, and (but for the rate-margin
    stress case) a command no rougher than ``CHATTER_SHARE``."""
    checks = {}
    for name, case in VALIDATION_CASES.items():
        result = evaluator.run(gains, case)
        smooth = case is MARGIN_CASE or chatter_ok(result, case.drive)
        checks[name] = (result, bounded(result) and smooth)
    return checks


def toml_text(
    gains: GainSet, scales: dict[str, float], seed: int, results: dict[str, SimResult],
    checks: dict[str, tuple[SimResult, bool]],
) -> str:
    """The tuned set as TOML, with its provenance in comments."""
    a = gains.adaptation
    lines = [
        "# Written by devtools/tune_gains.py: do not edit by hand, rerun the script.",
        f"# Command: .venv/bin/python -m devtools.tune_gains --seed {seed}",
        f"# Objective: mean RMS position error over the joints, trajectory {TRAJECTORY} "
        f"({DURATION_S:g} s),",
        f"#   {NOMINAL_PAYLOAD_KG:g} kg per arm, +{INERTIA_UNCERTAINTY:.0%} inertia, "
        f"ideal drive, Ts = 1 ms, decentralized, command delay {DELAY_S * 1e3:g} ms.",
        "# log10 multipliers on the paper's list: " + _fmt(scales),
        f"# Frozen-initial-loop Routh margin: {routh_margin(gains):.2f} x J_nom "
        f"(required {ROUTH_MARGIN:g}).",
    ]
    for name, result in results.items():
        values = ", ".join(f"{v * 1e3:.2f}" for v in result.rms_position_error_rad)
        lines.append(f"# RMS error {name} (mrad, J1..J8): {values}")
    for name in ("adaptive", "pid"):
        values = ", ".join(f"{v:.2%}" for v in chatter(results[name], Case().drive)[:4])
        lines.append(f"# command chatter {name} (RMS step per tick / full scale, J1..J4): {values}")
    for name, (result, _) in checks.items():
        lines.append(
            f"# check {name}: max |E| {np.max(result.max_position_error_rad) * 1e3:.1f} mrad, "
            f"mean RMS {np.mean(result.rms_position_error_rad) * 1e3:.2f} mrad"
        )
    lines += [
        'name = "tuned"',
        'description = "paper list rescaled per gain group by devtools/tune_gains.py; '
        'inertia-weighted rates"',
        "",
        "[adaptation]",
    ]
    for field in dataclasses.fields(AdaptationGains):
        value = getattr(a, field.name)
        lines.append(f"{field.name} = {_toml_value(value)}")
    init = gains.initial
    lines += [
        "",
        "[initial]",
        "nominal_inertia_kgm2 = [" + ", ".join(repr(v) for v in init.nominal_inertia_kgm2) + "]",
        f"feedforward_inertia_factor = {init.feedforward_inertia_factor!r}",
        "",
        "[pid]",
        f"integral_factor = {gains.pid.integral_factor!r}",
        "",
        "[velocity]",
        f"filter_cutoff_hz = {gains.velocity.filter_cutoff_hz!r}",
        "",
    ]
    return "\n".join(lines)


def _toml_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(float(f"{value:.6g}")) if isinstance(value, float) else repr(value)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0, help="shuffles the coordinate order")
    parser.add_argument("--out", type=Path, default=GAINS_DIR / "tuned.toml")
    parser.add_argument("--dry-run", action="store_true", help="search and report, write nothing")
    args = parser.parse_args(argv)
    started = time.perf_counter()
    base = load_gains("paper")
    evaluator = Evaluator()

    def log(message: str) -> None:
        print(message, flush=True)

    def cost(x: dict[str, float]) -> float:
        gains = candidate(base, x)
        if routh_margin(gains) < ROUTH_MARGIN:
            return math.inf
        result = evaluator.run(gains, Case())
        if not chatter_ok(result, Case().drive):
            worst = float(np.max(chatter(result, Case().drive)))
            log(f"    command chatter {worst:.1%} of full scale per tick: REFUSED")
            return math.inf
        return objective(result)

    def margin_ok(x: dict[str, float], nominal_cost: float) -> bool:
        result = evaluator.run(candidate(base, x), MARGIN_CASE)
        ok = bounded(result, SEARCH_BOUND_RAD) and (
            objective(result) <= DEGRADATION_LIMIT * nominal_cost
        )
        verdict = "ok" if ok else "REFUSED"
        log(f"    rates x{RATE_MARGIN:g}: {objective(result) * 1e3:.3f} mrad, {verdict}")
        return ok

    try:
        accepted = line_search(cost, margin_ok, args.seed, log)
        for scales in reversed(accepted):
            gains = candidate(base, scales)
            checks = validate(evaluator, gains)
            verdict = {name: ok for name, (_, ok) in checks.items()}
            log(f"validate {_fmt(scales)}: {verdict}")
            if all(verdict.values()):
                break
        else:
            log("no candidate passed the stability checks; nothing written")
            return 1
        results = {
            "adaptive": evaluator.run(gains, Case()),
            "pid": evaluator.run(gains, Case(kind="pid")),
            "adaptation off": evaluator.run(without_adaptation(gains), Case()),
            "paper": evaluator.run(base, Case()),
        }
        for name, result in results.items():
            rms = result.rms_position_error_rad
            per_joint = np.round(rms * 1e3, 2).tolist()
            log(f"{name:14s} RMS mrad: {per_joint} mean {rms.mean() * 1e3:.2f}")
        text = toml_text(gains, scales, args.seed, results, checks)
        if not args.dry_run:
            args.out.write_text(text)
            log(f"wrote {args.out}")
    finally:
        evaluator.close()
    log(f"{evaluator.runs} closed-loop runs in {time.perf_counter() - started:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
