"""Gain sets of the DSP target: the adaptive law's rates and initial values, the PID rule.

A gain set is a TOML file in ``dsp_target/gains/`` (or any path) with these tables:

| table          | keys                                                                |
|----------------|---------------------------------------------------------------------|
| ``adaptation`` | scalars of (28)–(33): ``lambda1 lambda2 a1 a2 b1 b2 c1 c2 p1 p2 v1 v2``, |
|                | inner weights ``p_a1 .. p_v2``, ``p_i1 p_i2``; ``inertia_weighted``; |
|                | ``reading`` (printed/derived), ``leakage`` (none/sigma/e),           |
|                | ``leakage_rate``, ``projection_ratio`` (robust options, 0/none = off) |
| ``initial``    | ``omega_rad_s xi nominal_inertia_kgm2 feedforward_inertia_factor``,  |
|                | ``p_b0_nm_s_per_rad p_c0_nm_per_rad``                               |
| ``pid``        | ``omega_rad_s xi integral_factor``: the PID (and pid-ff) baseline,   |
|                | K_p = J_nom ω², K_d = 2ξω J_nom, K_i = factor · ω · K_p              |
| ``computed_torque`` | the same three keys for the outer PID of computed torque (J = 1) |
| ``velocity``   | ``filter_cutoff_hz`` (0 = no filter)                                |

plus optional top-level ``name`` and ``description``. A key left out takes its default:
the adaptation scalars default to the paper's list (:data:`paper.parameters.PAPER_GAINS`),
ω and ξ to the reference model (:data:`paper.parameters.REFERENCE_MODEL`). ``p_i1`` and
``p_i2`` of eq. (31) are not given by the paper; they appear only in the products λ1·p_i1
and λ2·p_i2, so they are redundant with λ1, λ2 and default to 1: λ1 and λ2 are then
directly the integral (N·m/(rad·s)) and proportional (N·m/rad) gains of the P_I term
(per kg·m² of J_nom when ``inertia_weighted``).

Unknown keys, wrong types and out-of-range values are refused with a one-line
:class:`GainsError` naming the key.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dualarm_hil.common.named_files import list_names, resolve_named_toml
from dualarm_hil.paper.parameters import (
    JOINTS_PER_ARM,
    N_JOINTS,
    PAPER_GAINS,
    REFERENCE_MODEL,
    reflected_rotor_inertia_kgm2,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on 3.10 only
    import tomli as tomllib

GAINS_DIR = Path(__file__).resolve().parent / "gains"


class ControllerError(ValueError):
    """Base of the target controller's configuration errors."""


class GainsError(ControllerError):
    """A gain-set value is wrong; the message names the key."""


def _paper(name: str) -> Any:
    return field(default=getattr(PAPER_GAINS, name))


@dataclass(frozen=True)
class AdaptationGains:
    """Scalars of eqs. (28)–(33) (typos mapped: list's P1,P2 → p1,p2; u1,u2 → v1,v2).

    Each gain X ∈ {A, B, C, P, V} is ``x1·w xᵀ + x2·∫ w xᵀ dt + X(0)`` with the weighted
    error ``w = p_x1·E + p_x2·Ė``; P_I = λ2·p_i2·E + λ1·∫ p_i1·E dt + P_I(0).
    """

    lambda1: float = _paper("lambda1")
    lambda2: float = _paper("lambda2")
    a1: float = _paper("a1")
    a2: float = _paper("a2")
    b1: float = _paper("b1")
    b2: float = _paper("b2")
    c1: float = _paper("c1")
    c2: float = _paper("c2")
    p1: float = _paper("p1")
    p2: float = _paper("p2")
    v1: float = _paper("v1")
    v2: float = _paper("v2")
    p_a1: float = _paper("p_a1")
    p_a2: float = _paper("p_a2")
    p_b1: float = _paper("p_b1")
    p_b2: float = _paper("p_b2")
    p_c1: float = _paper("p_c1")
    p_c2: float = _paper("p_c2")
    p_p1: float = _paper("p_p1")
    p_p2: float = _paper("p_p2")
    p_v1: float = _paper("p_v1")
    p_v2: float = _paper("p_v2")
    p_i1: float = 1.0
    p_i2: float = 1.0
    #: Multiply the rates of joint i by J_nom,i (not in the paper; see dsp_target.adaptive).
    inertia_weighted: bool = False
    #: Which scalar of each pair is the integral rate: ``printed`` (28)–(33) as printed,
    #: x1 proportional, x2 integral; ``derived`` as (24)–(27) give it, x1 integral, x2
    #: proportional, and P_P, P_V from the transposed outer product (see dsp_target.adaptive).
    reading: str = "printed"
    #: Leakage of the gain integrals (not in the paper): ``none``, ``sigma``
    #: (σ-modification, S decays at ``leakage_rate`` 1/s) or ``e`` (e-modification, at
    #: ``leakage_rate``·|w_i| for row i).
    leakage: str = "none"
    leakage_rate: float = 0.0
    #: Projection bound (0 = off): each adapted element |x2·S| stays ≤ ratio × the gain's
    #: reference scale of its row (J_nom; 2ξω·J_nom; ω²·J_nom; ω²·J_nom; 2ξω·J_nom for A..V).
    projection_ratio: float = 0.0


#: M_jj of the nominal links at the neutral pose, joints 1–4 (kg·m²), as measured by
#: ``dualarm-hil plant-info --json`` ("links_nominal"); the target never imports host.
NOMINAL_LINK_INERTIA_KGM2 = (0.6176, 0.8629, 0.1014, 0.0016)


def _nominal_inertia_kgm2() -> tuple[float, ...]:
    """J_nom per joint (kg·m²) = link inertia at the neutral pose + N²·Jm."""
    return tuple(
        round(NOMINAL_LINK_INERTIA_KGM2[j % JOINTS_PER_ARM] + reflected_rotor_inertia_kgm2(j), 4)
        for j in range(N_JOINTS)
    )


@dataclass(frozen=True)
class InitialGains:
    """Initial values P_X(0) of the law; P_P(0), P_V(0) are the reference model's PD.

    | quantity                    | unit        | meaning                                  |
    |-----------------------------|-------------|------------------------------------------|
    | omega_rad_s, xi             | rad/s, 1    | reference model (12): P_P(0) = J ω²,     |
    |                             |             | P_V(0) = 2ξωJ                            |
    | nominal_inertia_kgm2        | kg·m²       | J_nom per joint: M_jj(neutral) + N²·Jm   |
    | feedforward_inertia_factor  | 1           | P_A(0) = factor · J_nom                  |
    | p_b0_nm_s_per_rad           | N·m·s/rad   | P_B(0) diagonal                          |
    | p_c0_nm_per_rad             | N·m/rad     | P_C(0) diagonal                          |

    P_I(0) = 0 always.
    """

    omega_rad_s: float = REFERENCE_MODEL.omega_rad_s
    xi: float = REFERENCE_MODEL.xi
    nominal_inertia_kgm2: tuple[float, ...] = field(default_factory=_nominal_inertia_kgm2)
    feedforward_inertia_factor: float = 1.0
    p_b0_nm_s_per_rad: tuple[float, ...] = (0.0,) * N_JOINTS
    p_c0_nm_per_rad: tuple[float, ...] = (0.0,) * N_JOINTS


@dataclass(frozen=True)
class FeedbackGains:
    """A PID written by its bandwidth: K_p = J ω², K_d = 2ξω·J, K_i = integral_factor·ω·K_p.

    J is J_nom per joint (``pid``, ``pid-ff``) or 1 (``computed-torque``, whose PID acts on
    the acceleration). The loop J s³ + K_d s² + K_p s + K_i is stable (Routh) iff
    integral_factor < 2ξ; the default 1/3 keeps a factor 6 from that bound at ξ = 1.

    | quantity        | unit  |
    |-----------------|-------|
    | omega_rad_s     | rad/s |
    | xi              | 1     |
    | integral_factor | 1     |
    """

    omega_rad_s: float = REFERENCE_MODEL.omega_rad_s
    xi: float = REFERENCE_MODEL.xi
    integral_factor: float = 1.0 / 3.0

    def gains(self, inertia: tuple[float, ...]) -> tuple[list[float], list[float], list[float]]:
        """(K_p, K_d, K_i) per joint for the inertias ``inertia``."""
        w, xi, f = self.omega_rad_s, self.xi, self.integral_factor
        return ([j * w**2 for j in inertia], [2.0 * xi * w * j for j in inertia],
                [f * w**3 * j for j in inertia])


@dataclass(frozen=True)
class VelocitySettings:
    """Velocity estimate: first-order low-pass cut-off (Hz) after the M-method; 0 = none."""

    filter_cutoff_hz: float = 0.0


@dataclass(frozen=True)
class GainSet:
    """One named gain set (a TOML file)."""

    name: str = "paper"
    description: str = ""
    adaptation: AdaptationGains = field(default_factory=AdaptationGains)
    initial: InitialGains = field(default_factory=InitialGains)
    pid: FeedbackGains = field(default_factory=FeedbackGains)
    computed_torque: FeedbackGains = field(default_factory=FeedbackGains)
    velocity: VelocitySettings = field(default_factory=VelocitySettings)

    def pd_gains(self, n_joints: int) -> tuple[list[float], list[float]]:
        """(K_p N·m/rad, K_d N·m·s/rad) per joint: the reference model's PD on J_nom."""
        omega, xi = self.initial.omega_rad_s, self.initial.xi
        inertia = self.initial.nominal_inertia_kgm2[:n_joints]
        return [j * omega**2 for j in inertia], [2.0 * xi * omega * j for j in inertia]


# --------------------------------------------------------------------------- validation
_NON_NEGATIVE = (0.0, math.inf)
_RANGES: dict[str, tuple[float, float]] = {
    "omega_rad_s": (1e-3, 1e4),
    "xi": (1e-3, 100.0),
    "feedforward_inertia_factor": (0.0, 10.0),
    "filter_cutoff_hz": _NON_NEGATIVE,
    "nominal_inertia_kgm2": (1e-6, 1e3),
    "p_c0_nm_per_rad": (-math.inf, math.inf),
}
_BOOL_KEYS = ("inertia_weighted",)
#: Keys whose value is a name, with the allowed names.
_CHOICE_KEYS: dict[str, tuple[str, ...]] = {
    "reading": ("printed", "derived"),
    "leakage": ("none", "sigma", "e"),
}
_VECTOR_KEYS = ("nominal_inertia_kgm2", "p_b0_nm_s_per_rad", "p_c0_nm_per_rad")
_TABLES: dict[str, type] = {
    "adaptation": AdaptationGains,
    "initial": InitialGains,
    "pid": FeedbackGains,
    "computed_torque": FeedbackGains,
    "velocity": VelocitySettings,
}


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _check_range(where: str, key: str, value: float) -> None:
    low, high = _RANGES.get(key, _NON_NEGATIVE)
    if not math.isfinite(value) or not low <= value <= high:
        raise GainsError(f"{where}: {value!r} is out of range [{low}, {high}]")


def _coerce(table: str, key: str, value: Any) -> Any:
    """Check one value's type and range; ints become floats, lists tuples."""
    where = f"{table}.{key}"
    if key in _CHOICE_KEYS:
        if value not in _CHOICE_KEYS[key]:
            raise GainsError(f"{where}: {value!r} is not one of {', '.join(_CHOICE_KEYS[key])}")
        return value
    if key in _BOOL_KEYS:
        if not isinstance(value, bool):
            raise GainsError(f"{where}: expected true or false, got {value!r}")
        return value
    if key in _VECTOR_KEYS:
        if not isinstance(value, list) or len(value) != N_JOINTS:
            raise GainsError(f"{where}: expected a list of {N_JOINTS} numbers, got {value!r}")
        if not all(_is_number(v) for v in value):
            raise GainsError(f"{where}: expected numbers, got {value!r}")
        for v in value:
            _check_range(where, key, float(v))
        return tuple(float(v) for v in value)
    if not _is_number(value):
        raise GainsError(f"{where}: expected a number, got {type(value).__name__} {value!r}")
    _check_range(where, key, float(value))
    return float(value)


def _table(table: str, values: Any) -> Any:
    cls = _TABLES[table]
    if not isinstance(values, Mapping):
        raise GainsError(f"{table}: expected a table, got {type(values).__name__}")
    names = {f.name for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in values.items():
        if key not in names:
            raise GainsError(f"{table}.{key}: unknown key (allowed: {', '.join(sorted(names))})")
        kwargs[key] = _coerce(table, key, value)
    return cls(**kwargs)


def gains_from_mapping(values: Mapping[str, Any], name: str = "custom") -> GainSet:
    """A validated GainSet from a TOML-like mapping."""
    parts: dict[str, Any] = {"name": name}
    for key, value in values.items():
        if key in ("name", "description"):
            if not isinstance(value, str):
                raise GainsError(f"{key}: expected a string, got {value!r}")
            parts[key] = value
        elif key in _TABLES:
            parts[key] = _table(key, value)
        else:
            allowed = ", ".join(["name", "description", *_TABLES])
            raise GainsError(f"{key}: unknown key (allowed: {allowed})")
    gain_set = GainSet(**parts)
    _check_pid_stable(gain_set)
    return gain_set


def _check_pid_stable(gain_set: GainSet) -> None:
    for table in ("pid", "computed_torque"):
        feedback: FeedbackGains = getattr(gain_set, table)
        bound = 2.0 * feedback.xi
        if feedback.integral_factor >= bound:
            raise GainsError(
                f"{table}.integral_factor: {feedback.integral_factor!r} must be < 2·xi = "
                f"{bound} (Routh bound of the PID loop)"
            )


def list_gain_sets() -> list[str]:
    """Names of the gain sets shipped in ``dsp_target/gains/``."""
    return list_names(GAINS_DIR)


def resolve_gains_path(name_or_path: str | Path) -> Path:
    """A shipped gain-set name or a path to a TOML file."""
    return resolve_named_toml(name_or_path, GAINS_DIR, "gains", GainsError)


def load_gains(name_or_path: str | Path) -> GainSet:
    """Read and validate a gain set by name (``paper``, ``tuned``) or path."""
    path = resolve_gains_path(name_or_path)
    try:
        values = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as error:
        raise GainsError(f"gains: {path} is not valid TOML: {error}") from error
    return gains_from_mapping(values, name=values.get("name", path.stem))


def gains_to_mapping(gain_set: GainSet) -> dict[str, Any]:
    """The gain set as a TOML-ready mapping (every table, every key): the inverse of
    :func:`gains_from_mapping`."""
    values: dict[str, Any] = {"name": gain_set.name, "description": gain_set.description}
    for table in _TABLES:
        part = dataclasses.asdict(getattr(gain_set, table))
        values[table] = {k: list(v) if isinstance(v, tuple) else v for k, v in part.items()}
    return values
