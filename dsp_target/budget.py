"""Cycle-budget model of the DSP target (TMS320C80 master processor).

What one control period costs on the paper's board: the operations the interrupt
handler performs each tick (frame I/O, CRC, decode, count→angle, velocity, the law,
the output stage, encode), each costed at a documented number of cycles, at the
paper's 50 ns instruction cycle (:data:`paper.parameters.DSP_CYCLE_S`). The budget
is the period; the excess over it (or over a configured share of it) is the overrun
that the target turns into lateness of its reply.

Cost table (:class:`CostTable`, cycles per operation)
-----------------------------------------------------
The C80's master processor (MP) is a 32-bit RISC with an IEEE single/double precision
FPU whose instruction set has ``fadd``, ``fsub``, ``fmpy``, ``fdiv``, ``fsqrt``,
``fcmp``, ``frnd`` (convert) and vector multiply-accumulate with a parallel
load/store (as in MAME's emulation of the MP instruction set, ``tms32082/mp_ops.cpp``).
The cycle numbers are ours, labelled by how firm they are:

| operation        | cycles | basis                                                       |
|------------------|-------:|-------------------------------------------------------------|
| fadd / fsub      | 1      | pipelined FPU, one issue per cycle (throughput; the latency |
|                  |        | is hidden by interleaving independent joints)               |
| fmul             | 1      | same                                                        |
| fdiv             | 10     | ESTIMATE: iterative, not pipelined (stalls the FPU)         |
| fsqrt            | 14     | ESTIMATE: iterative, not pipelined                          |
| fcmp (min/max)   | 1      | one FPU compare                                             |
| convert          | 1      | ``frnd`` int↔float, pipelined                               |
| int_alu          | 1      | integer add/sub/shift/mask/xor, single cycle RISC           |
| load / store     | 1      | on-chip RAM/cache hit                                       |
| branch           | 2      | ESTIMATE: taken branch incl. the delay slot                 |
| io_word          | 4      | ESTIMATE: one 32-bit access to the CAN controller's         |
|                  |        | memory-mapped buffer over the external bus                  |
| interrupt entry  | 24     | ESTIMATE: vector, save ~16 registers, pipeline refill       |
| interrupt exit   | 16     | ESTIMATE: restore registers, return from interrupt          |

Composite costs are built from these primitives, not given their own numbers: a CRC-8
byte by table lookup is ``ld.ub`` data + ``xor`` + ``ld.ub`` table + loop count =
2 loads + 2 int_alu = 4 cycles; a received frame is its FIFO loop step, header (2 io
words: ID, DLC/flags), dispatch on the ID, length check, payload words copied to RAM,
CRC, tick check and its signals (the DBC's are raw float32 and int32 at scale 1, so a
signal is a load and a store, plus 2 fcmp and a branch of range check for a float, shift
and mask for a field under 32 bits); a sent frame is its encoded signals, CRC, header,
payload words and the transmit request. Every loop iteration costs an int_alu (index)
and a branch; one interrupt (SYNC) per tick drains the receive FIFO.

SecOC (``--auth``) is a composite too: one AES-128 block by 32-bit T-tables is 9 rounds of 4
columns × (4 byte extracts, 4 table loads, 4 xors, a round-key load) plus the S-box last
round, the initial AddRoundKey and the round loop = 578 cycles (:func:`aes128_block_ops`);
a frame's CMAC is one block per 16 authenticated bytes (its DBC layout) plus the subkey xor
(:func:`cmac_ops`); checking a MAC adds the 8-byte compare and the freshness check, signing
the 2 stores. With SecOC every frame but the tick's SYNC is handled whole (I/O, CRC, MAC,
decode) in a receive interrupt of its own as it arrives (entry and exit charged), and
STATUS is signed after COMMAND is queued: :data:`OFF_REPLY_PATH_PARTS`, charged in the
tick's total but not between SYNC and the reply. Without SecOC the SYNC interrupt drains
every frame, as above.

How the counts are tied to the code
-----------------------------------
:class:`dsp_target.budget_reference.ScalarReference` (the counting reference, a module
of its own used by the tests) performs the controller's tick (:mod:`dsp_target.controller`)
as explicit scalar loops in float32 through a ``Tally`` that counts every
operation as it executes it. A test checks that its output equals the numpy
controller's and that its tally equals the closed forms (:func:`compute_ops`) for
n = 4 and 8, both structures, both controllers, both drives. The law has no division
or square root per tick (1/(N·Kt), Ts-scaled rates etc. are precomputed constants), so
those rows of the table are 0 in every count today.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field, fields

from cantools.database.can import Message, Signal

from dualarm_hil.dsp_target.gains import GainSet
from dualarm_hil.dsp_target.rne import rne_ops_per_arm
from dualarm_hil.paper.parameters import (
    DSP_CYCLE_S,
    JOINTS_PER_ARM,
    N_JOINTS,
)
from dualarm_hil.protocol.database import message as dbc_message
from dualarm_hil.protocol.frames import CONTROLLER_NAMES, DRIVE_MODE_NAMES, STRUCTURE_NAMES

#: Names of the primitive operations, in table order.
OP_NAMES: tuple[str, ...] = (
    "fadd", "fmul", "fdiv", "fsqrt", "fcmp", "convert", "int_alu",
    "load", "store", "branch", "io_word", "interrupt_entry", "interrupt_exit",
)


class BudgetError(ValueError):
    """A bad argument of the budget model (unknown controller, structure, n …)."""


@dataclass(frozen=True)
class OpCount:
    """How many of each primitive operation (see :data:`OP_NAMES`)."""

    fadd: int = 0
    fmul: int = 0
    fdiv: int = 0
    fsqrt: int = 0
    fcmp: int = 0
    convert: int = 0
    int_alu: int = 0
    load: int = 0
    store: int = 0
    branch: int = 0
    io_word: int = 0
    interrupt_entry: int = 0
    interrupt_exit: int = 0

    def __add__(self, other: OpCount) -> OpCount:
        return OpCount(**{name: getattr(self, name) + getattr(other, name) for name in OP_NAMES})

    def __mul__(self, times: int) -> OpCount:
        return OpCount(**{name: getattr(self, name) * times for name in OP_NAMES})

    __rmul__ = __mul__

    def items(self) -> Iterator[tuple[str, int]]:
        """(name, count) of every operation, in table order."""
        for name in OP_NAMES:
            yield name, getattr(self, name)

    def total(self) -> int:
        """Number of operations of any kind."""
        return sum(count for _, count in self.items())

    def nonzero(self) -> dict[str, int]:
        """Only the operations that occur."""
        return {name: count for name, count in self.items() if count}


ZERO_OPS = OpCount()


@dataclass(frozen=True)
class CostTable:
    """Cycles per primitive operation of the C80's master processor (see module doc)."""

    fadd: int = 1
    fmul: int = 1
    fdiv: int = 10
    fsqrt: int = 14
    fcmp: int = 1
    convert: int = 1
    int_alu: int = 1
    load: int = 1
    store: int = 1
    branch: int = 2
    io_word: int = 4
    interrupt_entry: int = 24
    interrupt_exit: int = 16

    def __post_init__(self) -> None:
        for item in fields(self):
            value = getattr(self, item.name)
            if not isinstance(value, int) or value < 0:
                raise BudgetError(f"cost of {item.name} must be an integer >= 0, got {value!r}")

    def cycles(self, ops: OpCount) -> int:
        """Cycles of a set of operations: Σ count × cost."""
        return sum(count * getattr(self, name) for name, count in ops.items())

    def rows(self) -> list[tuple[str, int]]:
        """(operation, cycles) in table order."""
        return [(name, getattr(self, name)) for name in OP_NAMES]


C80_COSTS = CostTable()


@dataclass(frozen=True)
class DspClock:
    """The DSP's instruction clock; ``cycle_s`` defaults to the paper's 50 ns."""

    cycle_s: float = DSP_CYCLE_S

    def __post_init__(self) -> None:
        if not (math.isfinite(self.cycle_s) and self.cycle_s > 0.0):
            raise BudgetError(f"cycle_s must be a finite time > 0 s, got {self.cycle_s!r}")

    def time_s(self, cycles: int | float) -> float:
        """Wall time of ``cycles`` instruction cycles."""
        return float(cycles) * self.cycle_s


DEFAULT_CLOCK = DspClock()


@dataclass(frozen=True)
class CycleCount:
    """The modelled cost of one tick, broken down by part of the handler.

    | quantity  | unit  |
    |-----------|-------|
    | ops       | operations per part            |
    | cycles    | instruction cycles (total)     |
    | time_s    | s at the clock's cycle time    |
    """

    ops: Mapping[str, OpCount]
    costs: CostTable = C80_COSTS
    clock: DspClock = DEFAULT_CLOCK
    _cycles: int = field(init=False, repr=False, compare=False, default=0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_cycles", sum(self.cycles_by_part().values()))

    def cycles_by_part(self) -> dict[str, int]:
        """Cycles of each part of the handler."""
        return {part: self.costs.cycles(ops) for part, ops in self.ops.items()}

    @property
    def cycles(self) -> int:
        """Total cycles of the tick."""
        return self._cycles

    @property
    def reply_cycles(self) -> int:
        """Cycles from the SYNC interrupt to COMMAND queued (all but
        :data:`OFF_REPLY_PATH_PARTS`; the total without SecOC)."""
        return self._cycles - off_path_cycles(self.ops, self.costs)

    def total_ops(self) -> OpCount:
        """All operations of the tick, summed over the parts."""
        total = ZERO_OPS
        for ops in self.ops.values():
            total = total + ops
        return total

    @property
    def time_s(self) -> float:
        """Modelled compute time of the tick."""
        return self.clock.time_s(self.cycles)

    def share_of_period(self, period_s: float) -> float:
        """Compute time as a fraction of the control period."""
        _check_period(period_s)
        return self.time_s / period_s

    def shortest_period_s(self, max_share: float = 1.0) -> float:
        """The shortest period whose ``max_share`` still holds this tick."""
        _check_share(max_share)
        return self.time_s / max_share

    def fits(self, period_s: float, max_share: float = 1.0) -> bool:
        """True when cycles · cycle_s ≤ max_share · period."""
        return overrun_s(self.cycles, period_s, max_share, self.clock) == 0.0

    def __add__(self, other: CycleCount) -> CycleCount:
        merged = dict(self.ops)
        for part, ops in other.ops.items():
            merged[part] = merged.get(part, ZERO_OPS) + ops
        return CycleCount(merged, self.costs, self.clock)


def _check_period(period_s: float) -> None:
    if not (math.isfinite(period_s) and period_s > 0.0):
        raise BudgetError(f"period_s must be a finite time > 0 s, got {period_s!r}")


def _check_share(max_share: float) -> None:
    if not (math.isfinite(max_share) and 0.0 < max_share <= 1.0):
        raise BudgetError(f"max_share must be in (0, 1], got {max_share!r}")


def overrun_s(
    cycles: int, period_s: float, max_share: float = 1.0, clock: DspClock = DEFAULT_CLOCK
) -> float:
    """Excess of the compute time over the budget ``max_share · period_s`` (0 when it fits)."""
    _check_period(period_s)
    _check_share(max_share)
    if cycles < 0:
        raise BudgetError(f"cycles must be >= 0, got {cycles!r}")
    return max(0.0, clock.time_s(cycles) - max_share * period_s)


# =========================================================================== choices
#: Controllers costed; the scalar reference performs all but computed torque, whose RNE is
#: counted in closed form (:func:`computed_torque_law_ops`).
KINDS = CONTROLLER_NAMES
REFERENCE_KINDS = ("adaptive", "pid", "pid-ff")
LEAKAGES = ("none", "sigma", "e")
STRUCTURES = STRUCTURE_NAMES
DRIVE_MODES = DRIVE_MODE_NAMES
#: Gains in the law's order: P_A, P_B, P_C, P_P, P_V (signals q̈_r, q̇_r, q_r, E, Ė).
N_GAINS = 5


def _check_choice(name: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise BudgetError(f"{name}: {value!r} is not one of {', '.join(allowed)}")


def gain_block_size(n_joints: int, structure: str) -> int:
    """Joints per gain block: 1 (decentralized) or one arm of 4 (full; n if n < 4)."""
    _check_choice("structure", structure, STRUCTURES)
    if n_joints < 1:
        raise BudgetError(f"n: {n_joints!r} must be >= 1")
    if structure == "decentralized":
        return 1
    size = min(JOINTS_PER_ARM, n_joints)
    if n_joints % size:
        raise BudgetError(f"n: {n_joints} is not a whole number of {JOINTS_PER_ARM}-joint arms")
    return size


# =========================================================================== analytic
LOOP = OpCount(int_alu=1, branch=1)


def convert_ops(n: int) -> OpCount:
    """counts → angle: per joint load count, convert, load scale, multiply, store."""
    return n * (LOOP + OpCount(load=2, convert=1, fmul=1, store=1))


def velocity_ops(n: int) -> OpCount:
    """M-method difference and the filter step ``y += α (v − y)`` (steady state)."""
    per_joint = OpCount(load=4, int_alu=1, convert=1, fmul=2, fadd=2, store=2)
    return OpCount(load=1) + n * (LOOP + per_joint)


def error_ops(n: int) -> OpCount:
    """E = q_r − q and Ė = q̇_r − q̇."""
    return n * (LOOP + OpCount(load=4, fadd=2, store=2))


def adaptive_law_ops(n: int, structure: str) -> OpCount:
    """Eq. (9) with (28)–(33): per gain, row and block column: outer product, integral
    step, gain = rate·O + rate·∫ + initial, τ term; then P_I of eq. (31)."""
    s = gain_block_size(n, structure)
    column = OpCount(load=3, store=1, fmul=5, fadd=3) + (LOOP if s > 1 else ZERO_OPS)
    row = LOOP + OpCount(load=4, fmul=2, fadd=1 + (s - 1), store=1) + s * column
    gain = LOOP + OpCount(load=2) + n * row
    torque_sums = OpCount(load=(N_GAINS - 1) * n, fadd=(N_GAINS - 1) * n)
    integral_term = n * (LOOP + OpCount(load=5, fmul=2, fadd=3, store=2))
    return OpCount(load=1) + N_GAINS * gain + torque_sums + integral_term


def pid_law_ops(n: int) -> OpCount:
    """τ = K_p E + K_d Ė + K_i ∫E per joint."""
    return OpCount(load=1) + n * (LOOP + OpCount(load=6, fmul=4, fadd=3, store=2))


def pid_ff_law_ops(n: int) -> OpCount:
    """The PID plus J_nom·q̈_r per joint."""
    return pid_law_ops(n) + n * (LOOP + OpCount(load=3, fmul=1, fadd=1, store=1))


def computed_torque_law_ops(n: int) -> OpCount:
    """Outer PID a = q̈_r + K_d Ė + K_p E + K_i ∫E, q and q̇ from E, Ė, then the RNE of
    each arm (:func:`dsp_target.rne.rne_ops_per_arm`: sin/cos as polynomials, the 3×3
    rotations, crosses and sums of the forward and backward passes, the rotor term)."""
    if n % JOINTS_PER_ARM:
        raise BudgetError(f"n: computed torque needs whole {JOINTS_PER_ARM}-joint arms, got {n}")
    outer = pid_law_ops(n) + n * (LOOP + OpCount(load=3, fmul=0, fadd=3, store=3))
    arm = rne_ops_per_arm()
    rne = OpCount(fmul=arm["fmul"], fadd=arm["fadd"], load=arm["load"], store=arm["store"])
    per_arm = rne + JOINTS_PER_ARM * LOOP
    return outer + (n // JOINTS_PER_ARM) * per_arm


def robust_ops(n: int, structure: str, leakage: str, projected: bool) -> OpCount:
    """The adaptive law's options per tick: leakage multiplies every integral element by
    its decay (e-modification: |w| and 1 − σTs|w| per row first); the projection clips
    every element (2 fcmp, 2 loads of the bounds)."""
    _check_choice("leakage", leakage, LEAKAGES)
    s = gain_block_size(n, structure)
    elements = N_GAINS * n * s
    ops = ZERO_OPS
    if leakage != "none":
        ops = ops + OpCount(fmul=elements, load=1)
    if leakage == "e":
        ops = ops + N_GAINS * n * OpCount(fcmp=1, fmul=1, fadd=1)
    if projected:
        ops = ops + OpCount(fcmp=2 * elements, load=2 * elements)
    return ops


def output_ops(n: int, drive_mode: str) -> OpCount:
    """τ → i = τ/(N·Kt) clipped at ±limit; PWM: duty = R·i/V + Kb·N·q̇/V clipped at ±1."""
    _check_choice("drive_mode", drive_mode, DRIVE_MODES)
    per_joint = LOOP + OpCount(load=4, fmul=1, fcmp=3, store=2)
    if drive_mode == "current":
        return n * per_joint
    pwm = OpCount(load=3, fmul=2, fadd=1, fcmp=3, int_alu=1)
    return OpCount(load=2) + n * (per_joint + pwm)


def anti_windup_ops(kind: str, n: int, structure: str, saturated: int = 0) -> OpCount:
    """Conditional integration: keep the integral steps of the joints not saturated."""
    _check_choice("kind", kind, KINDS)
    if not 0 <= saturated <= n:
        raise BudgetError(f"saturated: {saturated!r} must be in 0..{n}")
    s = gain_block_size(n, structure)
    kept = OpCount(load=1, store=1)  # P_I (or the PID's, or the outer PID's) integral
    if kind == "adaptive":
        kept = kept + N_GAINS * s * (OpCount(load=1, store=1) + (LOOP if s > 1 else ZERO_OPS))
    return OpCount(branch=1) + n * (LOOP + OpCount(branch=1, load=1)) + (n - saturated) * kept


@dataclass(frozen=True)
class LawOptions:
    """The adaptive law's robust options that cost cycles (``adaptation.leakage`` and
    whether ``projection_ratio`` > 0)."""

    leakage: str = "none"
    projected: bool = False


def law_options(gains: GainSet) -> LawOptions:
    """The options of a gain set."""
    a = gains.adaptation
    return LawOptions(a.leakage, a.projection_ratio > 0.0)


def _adaptive_ops(n: int, structure: str, options: LawOptions) -> OpCount:
    return adaptive_law_ops(n, structure) + robust_ops(
        n, structure, options.leakage, options.projected)


#: Each controller kind's law operations (n, structure, options).
LAW_OPS: dict[str, Callable[[int, str, LawOptions], OpCount]] = {
    "adaptive": lambda n, s, o: _adaptive_ops(n, s, o),
    "pid": lambda n, s, o: pid_law_ops(n),
    "pid-ff": lambda n, s, o: pid_ff_law_ops(n),
    "computed-torque": lambda n, s, o: computed_torque_law_ops(n),
}


def compute_ops(
    kind: str, n: int, structure: str = "decentralized", drive_mode: str = "current",
    saturated: int = 0, options: LawOptions = LawOptions(),
) -> dict[str, OpCount]:
    """The controller's operations of one steady-state tick, per part."""
    _check_choice("kind", kind, KINDS)
    gain_block_size(n, structure)  # validates the name
    law = LAW_OPS[kind](n, structure, options)
    return {
        "convert": convert_ops(n),
        "velocity": velocity_ops(n),
        "errors": error_ops(n),
        "law": law,
        "output": output_ops(n, drive_mode),
        "anti_windup": anti_windup_ops(kind, n, structure, saturated),
    }


# =========================================================================== frames
#: How far the handler got with a received frame before accepting or rejecting it.
RX_STAGES = ("unknown", "length", "crc", "range", "auth", "stale", "repeated", "accepted")
#: Stages a frame reaches after its MAC was checked (with SecOC on).
_MAC_CHECKED_STAGES = frozenset({"auth", "stale", "repeated", "accepted"})
_JOINT_SUFFIX = re.compile(r"_J(\d+)$")
_CHECKED_FIELDS = ("Crc",)
_COUNTER_FIELDS = ("Tick", "Alive")


def _words(length_bytes: int) -> int:
    return -(-length_bytes // 4)


def _crc_ops(length_bytes: int) -> OpCount:
    """Table-driven CRC-8 over the 2 data-ID bytes and payload bytes 1..n−1."""
    per_byte = OpCount(load=2, int_alu=2)  # ld.ub data, xor, ld.ub table[crc ^ byte], count
    return (2 + max(length_bytes - 1, 0)) * per_byte


def _joint_of(signal_name: str) -> int | None:
    match = _JOINT_SUFFIX.search(signal_name)
    return int(match.group(1)) if match else None


def _used_signals(message: Message, n: int, drive_mode: str) -> list[Signal]:
    """The signals the handler reads or writes for n joints (the drive mode's only)."""
    mode_signal = "Current_" if drive_mode == "current" else "Duty_"
    used = []
    for signal in message.signals:
        joint = _joint_of(signal.name)
        if signal.name in _CHECKED_FIELDS or (joint is not None and joint > n):
            continue
        if signal.multiplexer_ids and not signal.name.startswith(mode_signal):
            continue
        used.append(signal)
    return used


def _signal_decode_ops(signal: Signal) -> OpCount:
    ops = OpCount(load=1, store=1)
    if signal.is_float:
        return ops + OpCount(fcmp=2, branch=1)  # min ≤ x ≤ max, false for NaN
    if signal.length < 32:
        ops = ops + OpCount(int_alu=2)  # shift, mask
    raw_max = (1 << (signal.length - 1)) - 1 if signal.is_signed else (1 << signal.length) - 1
    if signal.maximum is not None and signal.maximum < raw_max:
        ops = ops + OpCount(int_alu=2, branch=1)
    return ops


def _signal_encode_ops(signal: Signal) -> OpCount:
    ops = OpCount(load=1, store=1)
    return ops + OpCount(int_alu=2) if signal.length < 32 and not signal.is_float else ops


def _add_parts(total: dict[str, OpCount], more: Mapping[str, OpCount]) -> dict[str, OpCount]:
    for part, ops in more.items():
        total[part] = total.get(part, ZERO_OPS) + ops
    return total


def rx_frame_ops(
    name: str | None, length_bytes: int, stage: str = "accepted", n: int = N_JOINTS,
    drive_mode: str = "current", auth: bool = False,
) -> dict[str, OpCount]:
    """One received frame up to ``stage`` (:data:`RX_STAGES`; ``name`` None = unknown ID),
    in parts ``frame_io``, ``crc``, ``decode`` (and ``auth``, the MAC check, with SecOC).

    frame_io: the FIFO loop, header (ID, DLC/flags: 2 io words), dispatch on the ID,
    length check, payload words copied from the controller to RAM. crc: table CRC over
    data ID and payload, compare with byte 0. decode: tick/alive check, then each used
    signal loaded, range-checked and stored.

    With ``auth`` every frame but the SYNC that starts the tick is handled in a receive
    interrupt of its own as it arrives (a MAC check per frame would not fit the SYNC
    drain): its whole cost is one part, ``rx_interrupt``, with the interrupt's entry and
    exit, off the SYNC→COMMAND path (:data:`OFF_REPLY_PATH_PARTS`)."""
    parts = _rx_parts(name, length_bytes, stage, n, drive_mode, auth)
    if auth and not (name == "SYNC" and stage == "accepted"):
        total = OpCount(interrupt_entry=1, interrupt_exit=1)
        for ops in parts.values():
            total = total + ops
        return {"rx_interrupt": total}
    return parts


def _rx_parts(name: str | None, length_bytes: int, stage: str, n: int, drive_mode: str,
              auth: bool) -> dict[str, OpCount]:
    _check_choice("stage", stage, RX_STAGES)
    frame_io = LOOP + OpCount(io_word=2, load=1, int_alu=1, branch=1)
    if stage == "unknown" or name is None:
        return {"frame_io": frame_io}
    frame_io = frame_io + OpCount(int_alu=1, branch=1)
    if stage == "length":
        return {"frame_io": frame_io}
    words = _words(length_bytes)
    frame_io = frame_io + OpCount(io_word=words, store=words)
    crc = _crc_ops(length_bytes) + OpCount(load=1, int_alu=1, branch=1)
    parts = {"frame_io": frame_io, "crc": crc}
    if auth and stage in _MAC_CHECKED_STAGES:
        parts["auth"] = mac_verify_ops(name)
    if stage in ("crc", "auth"):
        return parts
    decode = OpCount(load=1, int_alu=2, branch=1)
    if stage in ("stale", "repeated"):
        return {**parts, "decode": decode}
    for signal in _used_signals(database_message(name), n, drive_mode):
        if signal.name not in _COUNTER_FIELDS:
            decode = decode + _signal_decode_ops(signal)
    decode = decode + OpCount(store=1)  # the accepted counter
    return {**parts, "decode": decode}


def tx_frame_ops(name: str, n: int = N_JOINTS, drive_mode: str = "current",
                 auth: bool = False) -> dict[str, OpCount]:
    """One sent frame, in parts ``encode`` (the used signals), ``crc`` (and its store),
    ``frame_io`` (header, payload words and the transmit request to the controller) and,
    with ``auth``, its MAC (:func:`mac_sign_ops`: part ``auth`` for COMMAND,
    ``auth_status`` for STATUS, which is signed after COMMAND is queued)."""
    message = database_message(name)
    encode = ZERO_OPS
    for signal in _used_signals(message, n, drive_mode):
        encode = encode + _signal_encode_ops(signal)
    parts = {
        "encode": encode,
        "crc": _crc_ops(message.length) + OpCount(store=1),
        "frame_io": OpCount(io_word=2 + _words(message.length) + 1),
    }
    if auth:
        parts["auth" if name == "COMMAND" else "auth_status"] = mac_sign_ops(name)
    return parts


# =========================================================================== SecOC
#: Parts of an authenticated tick that are not on the way from SYNC to COMMAND: every frame
#: but the tick's SYNC is handled in its own receive interrupt as it arrives (SENSOR and
#: REFERENCE while the DSP idles before SYNC; a forged or repeated frame whenever it comes),
#: and STATUS is signed once COMMAND is queued.
OFF_REPLY_PATH_PARTS = frozenset({"rx_interrupt", "auth_status"})


def off_path_cycles(parts: Mapping[str, OpCount], costs: CostTable = C80_COSTS) -> int:
    """Cycles of the parts in :data:`OFF_REPLY_PATH_PARTS` (0 without SecOC)."""
    return sum(costs.cycles(ops) for part, ops in parts.items() if part in OFF_REPLY_PATH_PARTS)


def aes128_block_ops() -> OpCount:
    """One AES-128 block encryption by 32-bit T-tables (key schedule and tables made at ARM).

    9 full rounds × 4 columns × (4 byte extracts, one MP rotate-and-mask each; 4 table
    loads; 3 xors; the round-key word loaded and xored); the last round by S-box bytes:
    16 × (extract, byte load, shift into place, or) plus 4 round-key words; the initial
    AddRoundKey (4 loads, 4 xors); the round loop (10 iterations). 578 cycles at the C80
    table, in line with published 32-bit T-table AES (roughly 500–700 cycles a block)."""
    full_round = 4 * OpCount(int_alu=4 + 3 + 1, load=4 + 1)
    last_round = 16 * OpCount(int_alu=3, load=1) + OpCount(load=4, int_alu=4)
    add_round_key = OpCount(load=4, int_alu=4)
    return 9 * full_round + last_round + add_round_key + 10 * LOOP


def cmac_ops(blocks: int) -> OpCount:
    """AES-CMAC over ``blocks`` blocks (subkeys K1/K2 made at ARM): each block loaded and
    xored into the state, then encrypted; the last one also xored with its subkey."""
    per_block = OpCount(load=4, int_alu=4) + aes128_block_ops() + LOOP
    return blocks * per_block + OpCount(load=4, int_alu=4)


def _cmac_blocks(name: str) -> int:
    from dualarm_hil.protocol.secoc import layouts  # late: it imports the crypto library

    return layouts()[database_message(name).frame_id].cmac_blocks


def mac_verify_ops(name: str) -> OpCount:
    """Check one received frame's truncated MAC (compare 2 words) and its freshness (newer
    than the last verified: load, subtract, compare, store)."""
    return cmac_ops(_cmac_blocks(name)) + OpCount(load=3, int_alu=4, branch=2, store=1)


def mac_sign_ops(name: str) -> OpCount:
    """Sign one sent frame: its CMAC and the 2 MAC words stored (the CRC is then taken over
    the signed payload, as without SecOC)."""
    return cmac_ops(_cmac_blocks(name)) + OpCount(store=2)


def database_message(name: str) -> Message:
    """The DBC message ``name`` (its length and signals)."""
    return dbc_message(name)


def rx_frame_names(n: int) -> tuple[str, ...]:
    """Frames the target receives each tick for n joints (REFERENCE_B only beyond joint 4)."""
    if not 1 <= n <= N_JOINTS:
        raise BudgetError(f"n: {n!r} must be in 1..{N_JOINTS} (the DBC carries 8 joints)")
    reference = ("REFERENCE_A",) if n <= JOINTS_PER_ARM else ("REFERENCE_A", "REFERENCE_B")
    return ("SENSOR", *reference, "SYNC")


TX_FRAME_NAMES = ("COMMAND", "STATUS")


def interrupt_ops() -> OpCount:
    """Entry and exit of the SYNC interrupt and the final empty-FIFO check."""
    return OpCount(interrupt_entry=1, interrupt_exit=1, io_word=1, branch=1)


def io_ops(n: int, drive_mode: str = "current", auth: bool = False) -> dict[str, OpCount]:
    """Interrupt and frame work of one nominal tick (the expected frames, all accepted),
    in parts ``interrupt``, ``frame_io``, ``crc``, ``decode``, ``encode`` (and the MAC parts
    with ``auth``)."""
    parts: dict[str, OpCount] = {"interrupt": interrupt_ops()}
    for name in rx_frame_names(n):
        length = database_message(name).length
        _add_parts(parts, rx_frame_ops(name, length, "accepted", n, drive_mode, auth))
    for name in TX_FRAME_NAMES:
        _add_parts(parts, tx_frame_ops(name, n, drive_mode, auth))
    return parts


def cycles_per_tick(
    kind: str, n: int, structure: str = "decentralized", drive_mode: str = "current",
    costs: CostTable = C80_COSTS, clock: DspClock = DEFAULT_CLOCK, auth: bool = False,
) -> CycleCount:
    """Modelled cycles of one nominal tick: interrupt, frames in and out, the controller
    (and, with ``auth``, every frame's MAC)."""
    parts = io_ops(n, drive_mode, auth)
    _add_parts(parts, compute_ops(kind, n, structure, drive_mode))
    return CycleCount(parts, costs, clock)


def shortest_period_s(
    kind: str, n: int, structure: str = "decentralized", drive_mode: str = "current",
    max_share: float = 1.0, costs: CostTable = C80_COSTS, clock: DspClock = DEFAULT_CLOCK,
) -> float:
    """Shortest period whose ``max_share`` holds one nominal tick."""
    return cycles_per_tick(kind, n, structure, drive_mode, costs, clock).shortest_period_s(
        max_share
    )


# =========================================================================== per tick
RxKey = tuple[str | None, int, str]


@dataclass(frozen=True)
class TickCycles:
    """The modelled cost of one actual tick (from :class:`TickMeter`).

    | quantity      | unit                                                   |
    |---------------|--------------------------------------------------------|
    | cycles        | instruction cycles (total)                             |
    | time_s        | s at the meter's cycle time                            |
    | reply_cycles  | cycles from SYNC to COMMAND queued (= cycles w/o SecOC) |

    :meth:`breakdown` gives the same tick as a :class:`CycleCount` with its operations per
    part (built on demand: the hot path only adds precomputed integers).
    """

    cycles: int
    time_s: float
    meter: TickMeter = field(repr=False, compare=False)
    frames: tuple[RxKey, ...] = field(repr=False, compare=False)
    computed: bool = False
    saturated: int = 0
    reply_cycles: int = 0

    @property
    def reply_time_s(self) -> float:
        """Modelled time from the SYNC interrupt until COMMAND is queued."""
        return self.meter.clock.time_s(self.reply_cycles)

    def breakdown(self) -> CycleCount:
        """Operations per part of this tick; its ``cycles`` equal :attr:`cycles`."""
        return self.meter.breakdown(self.frames, self.computed, self.saturated)


class TickMeter:
    """The modelled cycles of the target's actual ticks: every frame handled since the
    last SYNC (garbage included, each up to the stage it reached), the SYNC interrupt,
    the controller when the tick is computed, and the frames sent.

    Each frame kind (ID, length, stage), the interrupt, the frames sent and the compute
    of each saturation count are costed once, when first met; a tick then adds integers.
    """

    def __init__(
        self, kind: str, structure: str = "decentralized", drive_mode: str = "current",
        n: int = N_JOINTS, costs: CostTable = C80_COSTS, clock: DspClock = DEFAULT_CLOCK,
        options: LawOptions = LawOptions(), auth: bool = False,
    ) -> None:
        self.n, self.costs, self.clock = n, costs, clock
        self.options, self.auth = options, auth
        self._interrupt: dict[str, OpCount] = {"interrupt": interrupt_ops()}
        self._interrupt_cycles = self._cycles(self._interrupt)
        self.configure(kind, structure, drive_mode)
        self._pending_cycles = self._pending_off_path = 0
        self._pending_frames: list[RxKey] = []

    def _cycles(self, parts: Mapping[str, OpCount]) -> int:
        return sum(self.costs.cycles(ops) for ops in parts.values())

    def configure(self, kind: str, structure: str, drive_mode: str,
                  options: LawOptions | None = None) -> None:
        """Switch the controller whose compute cost is charged."""
        self.kind, self.structure, self.drive_mode = kind, structure, drive_mode
        self.options = options if options is not None else self.options
        self._compute_ops: dict[int, dict[str, OpCount]] = {}
        self._compute_cycles: dict[int, int] = {}
        self._rx_ops: dict[RxKey, dict[str, OpCount]] = {}
        self._rx_cycles: dict[RxKey, int] = {}  # the rx cost depends on the drive mode
        self._rx_off_path: dict[RxKey, int] = {}
        tx: dict[str, OpCount] = {}
        for name in TX_FRAME_NAMES:
            _add_parts(tx, tx_frame_ops(name, self.n, drive_mode, self.auth))
        self._tx = tx
        self._fixed_cycles = self._interrupt_cycles + self._cycles(tx)
        self._fixed_off_path = off_path_cycles(tx, self.costs)

    def _rx(self, key: RxKey) -> int:
        ops = self._rx_ops[key] = rx_frame_ops(key[0], key[1], key[2], self.n, self.drive_mode,
                                               self.auth)
        self._rx_off_path[key] = off_path_cycles(ops, self.costs)
        cycles = self._rx_cycles[key] = self._cycles(ops)
        return cycles

    def _compute(self, saturated: int) -> int:
        ops = self._compute_ops[saturated] = compute_ops(
            self.kind, self.n, self.structure, self.drive_mode, saturated, self.options
        )
        cycles = self._compute_cycles[saturated] = self._cycles(ops)
        return cycles

    def frame_in(self, name: str | None, length_bytes: int, stage: str) -> None:
        """Charge one received frame (``name`` None: an ID the handler does not take)."""
        key = (name, length_bytes, stage)
        cycles = self._rx_cycles.get(key)
        self._pending_cycles += cycles if cycles is not None else self._rx(key)
        self._pending_off_path += self._rx_off_path[key]
        self._pending_frames.append(key)

    def tick(self, computed: bool, saturated: int = 0) -> TickCycles:
        """Close the tick: its cycles, from the frames charged since the last call."""
        cycles = self._pending_cycles + self._fixed_cycles
        if computed:
            compute = self._compute_cycles.get(saturated)
            cycles += compute if compute is not None else self._compute(saturated)
        frames = tuple(self._pending_frames)
        reply_cycles = cycles - self._pending_off_path - self._fixed_off_path
        self._pending_cycles = self._pending_off_path = 0
        self._pending_frames.clear()
        return TickCycles(cycles, self.clock.time_s(cycles), self, frames, computed, saturated,
                          reply_cycles)

    def breakdown(self, frames: tuple[RxKey, ...], computed: bool, saturated: int) -> CycleCount:
        """The tick of ``frames`` (and the compute, when ``computed``) per part."""
        parts: dict[str, OpCount] = {}
        for key in frames:
            if key not in self._rx_ops:
                self._rx(key)
            _add_parts(parts, self._rx_ops[key])
        _add_parts(parts, self._interrupt)
        if computed:
            if saturated not in self._compute_ops:
                self._compute(saturated)
            _add_parts(parts, self._compute_ops[saturated])
        _add_parts(parts, self._tx)
        return CycleCount(parts, self.costs, self.clock)
