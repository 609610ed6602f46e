"""The counting reference of the DSP budget model (:mod:`dsp_target.budget`).

:class:`ScalarReference` performs the target's per-tick computation as explicit scalar
float32 loops through a :class:`Tally` that counts every primitive operation as it
executes it. Tests check that its output equals the numpy controller's and that its
tally equals the budget's closed forms (:func:`dsp_target.budget.compute_ops`); the
product never runs it.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, TypeVar

import numpy as np

from dualarm_hil.dsp_target.budget import (
    DRIVE_MODES,
    N_GAINS,
    OP_NAMES,
    REFERENCE_KINDS,
    BudgetError,
    OpCount,
    _check_choice,
    gain_block_size,
)
from dualarm_hil.dsp_target.gains import GainSet
from dualarm_hil.paper.parameters import (
    DRIVE_BUS_VOLTAGE_V,
    RESOLVER_COUNTS_PER_REV,
    SAMPLING_PERIOD_S,
    drive_current_limit_a,
    motor,
    reduction,
)

T = TypeVar("T")


# =========================================================================== tally
F32 = np.float32


class Tally:
    """Counts primitive operations as the scalar reference executes them, per part.

    Every arithmetic step goes through a method that does it in float32 (IEEE single,
    as the MP's FPU) and counts it; :meth:`loop` charges one int_alu (index) and one
    branch per iteration. Memory rule: a stage loads its inputs and per-element
    constants from memory (:meth:`ld`) and stores its outputs (:meth:`st`); per-gain
    scalars are loaded once per gain; temporaries live in registers (the MP has 31).
    """

    def __init__(self) -> None:
        self._counts: dict[str, dict[str, int]] = {}
        self._part = "law"

    @contextmanager
    def part(self, name: str) -> Iterator[None]:
        """Charge the operations inside the block to ``name``."""
        previous, self._part = self._part, name
        try:
            yield
        finally:
            self._part = previous

    def count(self, op: str, times: int = 1) -> None:
        """Charge ``times`` operations ``op`` to the current part."""
        if op not in OP_NAMES:
            raise BudgetError(f"op: {op!r} is not one of {', '.join(OP_NAMES)}")
        part = self._counts.setdefault(self._part, {})
        part[op] = part.get(op, 0) + times

    def ops(self) -> dict[str, OpCount]:
        """Operations counted so far, per part."""
        return {part: OpCount(**counts) for part, counts in self._counts.items()}

    # arithmetic -----------------------------------------------------------------
    def add(self, a: np.float32, b: np.float32) -> np.float32:
        self.count("fadd")
        return F32(F32(a) + F32(b))

    def sub(self, a: np.float32, b: np.float32) -> np.float32:
        self.count("fadd")
        return F32(F32(a) - F32(b))

    def mul(self, a: np.float32, b: np.float32) -> np.float32:
        self.count("fmul")
        return F32(F32(a) * F32(b))

    def div(self, a: np.float32, b: np.float32) -> np.float32:
        self.count("fdiv")
        return F32(F32(a) / F32(b))

    def sqrt(self, a: np.float32) -> np.float32:
        self.count("fsqrt")
        return F32(np.sqrt(F32(a)))

    def less(self, a: np.float32, b: np.float32) -> bool:
        self.count("fcmp")
        return bool(F32(a) < F32(b))

    def differs(self, a: np.float32, b: np.float32) -> bool:
        self.count("fcmp")
        return bool(F32(a) != F32(b))

    def clamp(self, x: np.float32, low: np.float32, high: np.float32) -> np.float32:
        """max(low, min(x, high)): two compares with selects."""
        high_x = high if self.less(high, x) else x
        return low if self.less(high_x, low) else F32(high_x)

    def to_float(self, value: int) -> np.float32:
        self.count("convert")
        return F32(value)

    def isub(self, a: int, b: int) -> int:
        self.count("int_alu")
        return a - b

    def ialu(self, times: int = 1) -> None:
        self.count("int_alu", times)

    def branch(self) -> None:
        self.count("branch")

    # memory -------------------------------------------------------------------------
    def ld(self, value: T) -> T:
        """A value read from memory."""
        self.count("load")
        return value

    def st(self, target: list[Any], index: int, value: Any) -> None:
        self.count("store")
        target[index] = value

    def loop(self, n: int) -> Iterator[int]:
        """range(n), charging the loop overhead of each iteration."""
        for i in range(n):
            self.count("int_alu")
            self.count("branch")
            yield i


class ScalarReference:
    """The target's per-tick computation as explicit scalar loops that tally each op.

    It performs what :meth:`dsp_target.controller.ControlLaw.step` performs (counts →
    angle, M-method velocity with the first-order filter step, E and Ė, the adaptive law
    of eq. (9) with (28)–(33) or the PID, τ → current or duty with the drive limits, the
    conditional-integration commit), in float32 and in the same order of operations per
    element, with constants built here from the gain set (independently of the numpy
    code). Its output must equal the numpy controller's (a test checks it): that ties
    the operation count to real arithmetic. It is slow and meant for checks only.
    """

    def __init__(
        self,
        kind: str,
        gains: GainSet,
        n_joints: int,
        structure: str = "decentralized",
        drive_mode: str = "current",
        period_s: float = SAMPLING_PERIOD_S,
    ) -> None:
        _check_choice("kind", kind, REFERENCE_KINDS)
        _check_choice("drive_mode", drive_mode, DRIVE_MODES)
        self.kind, self.n, self.drive_mode = kind, n_joints, drive_mode
        self.size = gain_block_size(n_joints, structure)
        self.ts = F32(period_s)
        self.frozen = False
        self._velocity_constants(gains, period_s)
        self._output_constants()
        if kind == "adaptive":
            self._adaptive_constants(gains)
        else:
            self._pid_constants(gains)
        n = n_joints
        self.previous_counts = [0] * n
        self.primed = False
        self.angle = [F32(0)] * n
        self.velocity = [F32(0)] * n
        self.error = [F32(0)] * n
        self.error_rate = [F32(0)] * n
        self.torque = [F32(0)] * n
        self.command = [F32(0)] * n
        self.saturated = [False] * n
        self.integral = [[[F32(0)] * self.size for _ in range(n)] for _ in range(N_GAINS)]
        self.integral_next = [[[F32(0)] * self.size for _ in range(n)] for _ in range(N_GAINS)]
        self.pi_integral = [F32(0)] * n
        self.pi_integral_next = [F32(0)] * n

    # constants ----------------------------------------------------------------------
    def _velocity_constants(self, gains: GainSet, period_s: float) -> None:
        joints = range(self.n)
        self.scale_rad = [
            F32(2.0 * math.pi / (RESOLVER_COUNTS_PER_REV * reduction(j))) for j in joints
        ]
        self.rate_scale = [F32(s / F32(period_s)) for s in self.scale_rad]
        cutoff_hz = gains.velocity.filter_cutoff_hz
        self.alpha = F32(
            1.0 - math.exp(-2.0 * math.pi * cutoff_hz * period_s) if cutoff_hz > 0.0 else 1.0
        )

    def _output_constants(self) -> None:
        joints = range(self.n)
        volts = DRIVE_BUS_VOLTAGE_V
        self.limit_a = [F32(drive_current_limit_a(j)) for j in joints]
        self.negative_limit_a = [F32(-limit) for limit in self.limit_a]
        self.amps_per_nm = [
            F32(1.0 / (reduction(j) * motor(j).torque_constant_nm_per_a)) for j in joints
        ]
        self.duty_per_amp = [F32(motor(j).resistance_ohm / volts) for j in joints]
        self.duty_per_rad_s = [
            F32(motor(j).back_emf_v_s_per_rad * reduction(j) / volts) for j in joints
        ]

    def _adaptive_constants(self, gains: GainSet) -> None:
        a, init = gains.adaptation, gains.initial
        inertia = [F32(j) for j in init.nominal_inertia_kgm2[: self.n]]
        weight = inertia if a.inertia_weighted else [F32(1.0)] * self.n
        rates = ((a.a1, a.a2), (a.b1, a.b2), (a.c1, a.c2), (a.p1, a.p2), (a.v1, a.v2))
        self.outer_rate = [[F32(F32(r1) * w) for w in weight] for r1, _ in rates]
        self.integral_rate = [[F32(F32(r2) * w) for w in weight] for _, r2 in rates]
        self.weight_e = [F32(v) for v in (a.p_a1, a.p_b1, a.p_c1, a.p_p1, a.p_v1)]
        self.weight_ed = [F32(v) for v in (a.p_a2, a.p_b2, a.p_c2, a.p_p2, a.p_v2)]
        self.pi_proportional = [F32(F32(a.lambda2 * a.p_i2) * w) for w in weight]
        self.pi_rate = [F32(F32(F32(a.lambda1 * a.p_i1) * self.ts) * w) for w in weight]
        omega, xi = init.omega_rad_s, init.xi
        nominal = init.nominal_inertia_kgm2
        diagonals = (
            [init.feedforward_inertia_factor * j for j in nominal],
            init.p_b0_nm_s_per_rad,
            init.p_c0_nm_per_rad,
            [j * omega**2 for j in nominal],
            [2.0 * xi * omega * j for j in nominal],
        )
        # initial[k][row][column within the row's block]
        self.initial = [
            [
                [F32(d[row]) if row % self.size == c else F32(0.0) for c in range(self.size)]
                for row in range(self.n)
            ]
            for d in diagonals
        ]

    def _pid_constants(self, gains: GainSet) -> None:
        nominal = gains.initial.nominal_inertia_kgm2[: self.n]
        kp, kd, ki = gains.pid.gains(nominal)
        self.kp, self.kd, self.ki = ([F32(v) for v in values] for values in (kp, kd, ki))
        self.inertia = [F32(j) for j in nominal]

    # one tick -----------------------------------------------------------------------
    def step(
        self,
        tally: Tally,
        counts: list[int],
        q_r_rad: list[float],
        qd_r_rad_s: list[float],
        qdd_r_rad_s2: list[float],
    ) -> list[np.float32]:
        """One control period; returns the drive command (A or duty) per joint."""
        reference = [[F32(v) for v in values] for values in (q_r_rad, qd_r_rad_s, qdd_r_rad_s2)]
        with tally.part("convert"):
            self._angles(tally, counts)
        with tally.part("velocity"):
            self._velocities(tally, counts)
        with tally.part("errors"):
            self._errors(tally, reference[0], reference[1])
        with tally.part("law"):
            if self.kind == "adaptive":
                self._adaptive(tally, reference)
            else:
                self._pid(tally)
            if self.kind == "pid-ff":
                self._feedforward(tally, reference[2])
        with tally.part("output"):
            self._output(tally)
        with tally.part("anti_windup"):
            self._commit(tally)
        return list(self.command)

    def _angles(self, t: Tally, counts: list[int]) -> None:
        for j in t.loop(self.n):
            count = t.ld(int(counts[j]))
            t.st(self.angle, j, t.mul(t.to_float(count), t.ld(self.scale_rad[j])))

    def _velocities(self, t: Tally, counts: list[int]) -> None:
        if not self.primed:
            for j in t.loop(self.n):
                t.st(self.previous_counts, j, t.ld(int(counts[j])))
            self.primed = True
            return
        alpha = t.ld(self.alpha)
        for j in t.loop(self.n):
            count = t.ld(int(counts[j]))
            delta = t.isub(count, t.ld(self.previous_counts[j]))
            raw = t.mul(t.to_float(delta), t.ld(self.rate_scale[j]))
            velocity = t.ld(self.velocity[j])
            step = t.mul(t.sub(raw, velocity), alpha)
            t.st(self.velocity, j, t.add(velocity, step))
            t.st(self.previous_counts, j, count)

    def _errors(self, t: Tally, q_r: list[np.float32], qd_r: list[np.float32]) -> None:
        for j in t.loop(self.n):
            t.st(self.error, j, t.sub(t.ld(q_r[j]), t.ld(self.angle[j])))
            t.st(self.error_rate, j, t.sub(t.ld(qd_r[j]), t.ld(self.velocity[j])))

    def _adaptive(self, t: Tally, reference: list[list[np.float32]]) -> None:
        q_r, qd_r, qdd_r = reference
        signals = (qdd_r, qd_r, q_r, self.error, self.error_rate)
        ts = t.ld(self.ts)
        size = self.size
        for k in t.loop(N_GAINS):
            x = signals[k]
            weight_e, weight_ed = t.ld(self.weight_e[k]), t.ld(self.weight_ed[k])
            for row in t.loop(self.n):
                first = row - row % size
                weighted = t.add(
                    t.mul(weight_e, t.ld(self.error[row])),
                    t.mul(weight_ed, t.ld(self.error_rate[row])),
                )
                rate1 = t.ld(self.outer_rate[k][row])
                rate2 = t.ld(self.integral_rate[k][row])
                product = F32(0.0)
                for c in self._columns(t):
                    signal = t.ld(x[first + c])
                    outer = t.mul(weighted, signal)
                    integral = t.add(t.mul(outer, ts), t.ld(self.integral[k][row][c]))
                    t.st(self.integral_next[k][row], c, integral)
                    gain = t.add(t.mul(outer, rate1), t.mul(integral, rate2))
                    gain = t.add(gain, t.ld(self.initial[k][row][c]))
                    term = t.mul(gain, signal)
                    product = term if c == 0 else t.add(product, term)
                torque = product if k == 0 else t.add(t.ld(self.torque[row]), product)
                t.st(self.torque, row, torque)
        for j in t.loop(self.n):
            e = t.ld(self.error[j])
            integral = t.add(t.mul(e, t.ld(self.pi_rate[j])), t.ld(self.pi_integral[j]))
            t.st(self.pi_integral_next, j, integral)
            pi = t.add(t.mul(e, t.ld(self.pi_proportional[j])), integral)
            t.st(self.torque, j, t.add(t.ld(self.torque[j]), pi))

    def _columns(self, t: Tally) -> Iterator[int]:
        """Columns of a row's block; a 1-wide block is unrolled (no loop overhead)."""
        return iter((0,)) if self.size == 1 else t.loop(self.size)

    def _pid(self, t: Tally) -> None:
        ts = t.ld(self.ts)
        for j in t.loop(self.n):
            e, ed = t.ld(self.error[j]), t.ld(self.error_rate[j])
            integral = t.add(t.mul(e, ts), t.ld(self.pi_integral[j]))
            t.st(self.pi_integral_next, j, integral)
            torque = t.add(t.mul(t.ld(self.kp[j]), e), t.mul(t.ld(self.kd[j]), ed))
            t.st(self.torque, j, t.add(torque, t.mul(t.ld(self.ki[j]), integral)))

    def _feedforward(self, t: Tally, qdd_r: list[np.float32]) -> None:
        for j in t.loop(self.n):
            term = t.mul(t.ld(self.inertia[j]), t.ld(qdd_r[j]))
            t.st(self.torque, j, t.add(t.ld(self.torque[j]), term))

    def _output(self, t: Tally) -> None:
        pwm = self.drive_mode == "pwm"
        if pwm:
            one, minus_one = t.ld(F32(1.0)), t.ld(F32(-1.0))
        for j in t.loop(self.n):
            current = t.mul(t.ld(self.torque[j]), t.ld(self.amps_per_nm[j]))
            clipped = t.clamp(current, t.ld(self.negative_limit_a[j]), t.ld(self.limit_a[j]))
            saturated = t.differs(clipped, current)
            command = clipped
            if pwm:
                duty = t.mul(clipped, t.ld(self.duty_per_amp[j]))
                back_emf = t.mul(t.ld(self.velocity[j]), t.ld(self.duty_per_rad_s[j]))
                duty = t.add(duty, back_emf)
                command = t.clamp(duty, minus_one, one)
                t.ialu()  # saturated |= (command != duty)
                saturated = t.differs(command, duty) or saturated
            t.st(self.command, j, command)
            t.st(self.saturated, j, saturated)

    def _commit(self, t: Tally) -> None:
        t.branch()  # frozen?
        if self.frozen:
            return
        adaptive = self.kind == "adaptive"
        for j in t.loop(self.n):
            t.branch()
            if t.ld(self.saturated[j]):
                continue
            if adaptive:
                for k in range(N_GAINS):  # unrolled over the 5 gains
                    for c in self._columns(t):
                        t.st(self.integral[k][j], c, t.ld(self.integral_next[k][j][c]))
            t.st(self.pi_integral, j, t.ld(self.pi_integral_next[j]))
