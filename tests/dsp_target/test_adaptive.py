"""The adaptive law against a plain-Python computation of eq. (9) and (28)–(33)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dualarm_hil.dsp_target.adaptive import AdaptiveLaw, block_size
from dualarm_hil.dsp_target.gains import AdaptationGains, ControllerError, GainSet, InitialGains

TS = 0.001
GAIN_ORDER = ("A", "B", "C", "P", "V")

# Every rate distinct and non-zero so a swapped term shows.
RATES = AdaptationGains(
    lambda1=3.0, lambda2=0.7, a1=0.2, a2=40.0, b1=0.5, b2=30.0, c1=0.3, c2=20.0,
    p1=2.0, p2=50.0, v1=0.9, v2=10.0, p_a1=1.5, p_a2=0.25, p_b1=2.5, p_b2=0.35,
    p_c1=1.2, p_c2=0.45, p_p1=3.5, p_p2=0.55, p_v1=0.8, p_v2=0.65, p_i1=1.3, p_i2=2.1,
)
INITIAL = InitialGains(
    omega_rad_s=10.0, xi=1.0,
    nominal_inertia_kgm2=(1.2, 0.8, 0.5, 0.1, 1.1, 0.9, 0.4, 0.05),
    feedforward_inertia_factor=0.9,
    p_b0_nm_s_per_rad=(0.3, 0.2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    p_c0_nm_per_rad=(-0.4, 0.6, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
)
GAINS = GainSet(name="test", adaptation=RATES, initial=INITIAL)


class HandLaw:
    """Eq. (9), (28)–(33) in plain Python lists, written independently of the code under test."""

    def __init__(self, gains: GainSet, n: int, full: bool) -> None:
        a, init = gains.adaptation, gains.initial
        self.n, self.full = n, full
        self.rates = {
            "A": (a.a1, a.a2, a.p_a1, a.p_a2), "B": (a.b1, a.b2, a.p_b1, a.p_b2),
            "C": (a.c1, a.c2, a.p_c1, a.p_c2), "P": (a.p1, a.p2, a.p_p1, a.p_p2),
            "V": (a.v1, a.v2, a.p_v1, a.p_v2),
        }
        j = init.nominal_inertia_kgm2
        w, xi = init.omega_rad_s, init.xi
        diag = {
            "A": [init.feedforward_inertia_factor * j[i] for i in range(n)],
            "B": list(init.p_b0_nm_s_per_rad[:n]), "C": list(init.p_c0_nm_per_rad[:n]),
            "P": [j[i] * w * w for i in range(n)], "V": [2 * xi * w * j[i] for i in range(n)],
        }
        self.initial = {
            g: [[diag[g][r] if r == c else 0.0 for c in range(n)] for r in range(n)]
            for g in GAIN_ORDER
        }
        self.integral = {g: [[0.0] * n for _ in range(n)] for g in GAIN_ORDER}
        self.pi_integral = [0.0] * n
        self.a = a
        if a.reading == "derived":  # (24)–(27): x1 integral, x2 proportional
            self.rates = {g: (x2, x1, pe, ped) for g, (x1, x2, pe, ped) in self.rates.items()}
        scale = {"A": 1.0, "B": 2 * xi * w, "C": w * w, "P": w * w, "V": 2 * xi * w}
        self.reference = {g: [scale[g] * j[i] for i in range(n)] for g in GAIN_ORDER}

    def coupled(self, r: int, c: int) -> bool:
        return r == c or (self.full and r // 4 == c // 4)

    def step(self, e: list[float], ed: list[float], qr: list[float], qdr: list[float],
             qddr: list[float], saturated: list[bool] | None = None) -> list[float]:
        n, a = self.n, self.a
        saturated = saturated or [False] * n
        signal = {"A": qddr, "B": qdr, "C": qr, "P": e, "V": ed}
        tau = [0.0] * n
        for g in GAIN_ORDER:
            x1, x2, pe, ped = self.rates[g]
            x = signal[g]
            weighted = [pe * e[i] + ped * ed[i] for i in range(n)]
            transposed = a.reading == "derived" and g in ("P", "V")
            for r in range(n):
                decay = 1.0 - TS * a.leakage_rate * {
                    "none": 0.0, "sigma": 1.0, "e": abs(weighted[r])}[a.leakage]
                for c in range(n):
                    outer = (x[r] * weighted[c] if transposed else weighted[r] * x[c]
                             ) if self.coupled(r, c) else 0.0
                    integral = max(decay, 0.0) * self.integral[g][r][c] + TS * outer
                    if a.projection_ratio > 0 and x2 != 0:
                        bound = a.projection_ratio * self.reference[g][r] / abs(x2)
                        integral = min(max(integral, -bound), bound)
                    gain = x1 * outer + x2 * integral + self.initial[g][r][c]
                    tau[r] += gain * x[c]
                    if not saturated[r]:
                        self.integral[g][r][c] = integral
        for i in range(n):
            pi_integral = self.pi_integral[i] + TS * a.p_i1 * e[i]
            tau[i] += a.lambda2 * a.p_i2 * e[i] + a.lambda1 * pi_integral
            if not saturated[i]:
                self.pi_integral[i] = pi_integral
        return tau


def _signals(tick: int, n: int) -> list[np.ndarray]:
    """E, Ė, q_r, q̇_r, q̈_r for one tick: distinct, signed, changing from tick to tick."""
    base = np.arange(1, n + 1, dtype=np.float64)
    return [
        np.float32(0.01) * (base * (1 + tick) * (-1) ** base).astype(np.float32),
        np.float32(0.05) * (base - 0.3 * tick).astype(np.float32),
        np.float32(0.2) * (base + 0.1 * tick).astype(np.float32),
        np.float32(0.7) * (0.5 * base - tick).astype(np.float32),
        np.float32(1.9) * (tick - 0.4 * base).astype(np.float32),
    ]


STRUCTURE_CASES = [
    pytest.param("full", id="full"),
    pytest.param("decentralized", id="decentralized"),
]


@pytest.mark.parametrize("structure", STRUCTURE_CASES)
def test_one_tick_matches_hand_computation(structure: str) -> None:
    law = AdaptiveLaw(GAINS, n_joints=2, period_s=TS, structure=structure)
    hand = HandLaw(GAINS, 2, full=structure == "full")
    signals = _signals(0, 2)
    torque = law.compute(*signals)
    expected = hand.step(*[s.tolist() for s in signals])
    np.testing.assert_allclose(torque, expected, rtol=2e-6, atol=1e-6)


@pytest.mark.parametrize("structure", STRUCTURE_CASES)
def test_integrals_over_three_ticks(structure: str) -> None:
    law = AdaptiveLaw(GAINS, n_joints=2, period_s=TS, structure=structure)
    hand = HandLaw(GAINS, 2, full=structure == "full")
    for tick in range(3):
        signals = _signals(tick, 2)
        torque = law.compute(*signals)
        law.commit(np.zeros(2, dtype=bool))
        expected = hand.step(*[s.tolist() for s in signals])
        np.testing.assert_allclose(torque, expected, rtol=2e-6, atol=1e-6, err_msg=f"tick {tick}")


def _only(**rates: float) -> AdaptationGains:
    """Every rate zero but the given ones."""
    zero = {f.name: 0.0 for f in dataclasses.fields(AdaptationGains) if f.type == "float"}
    return dataclasses.replace(AdaptationGains(**zero), **rates)  # type: ignore[arg-type]


def test_integral_rule_is_right_rectangle() -> None:
    """Only ∫ P_P active: after 3 ticks P_P = P_P(0) + p2·Ts·Σ_k (p_p1 E_k) E_k."""
    rates = _only(p2=50.0, p_p1=2.0)
    gains = GainSet(adaptation=rates, initial=INITIAL)
    law = AdaptiveLaw(gains, n_joints=1, period_s=TS, structure="decentralized")
    zero = np.zeros(1, dtype=np.float32)
    errors = [0.1, 0.2, -0.3]
    for e in errors:
        law.compute(np.array([e], np.float32), zero, zero, zero, zero)
        law.commit(np.zeros(1, dtype=bool))
    # by hand: 1.2·100 + 50·0.001·2·(0.01 + 0.04 + 0.09) = 120 + 0.014
    assert law.gain_matrix("P")[0, 0] == pytest.approx(120.014, rel=1e-6)


def test_eq28_uses_qdd_r_transposed() -> None:
    """P_A's outer product takes q̈_r (the paper's q̇_r in (28) is a typo)."""
    rates = _only(a1=1.0, p_a1=1.0)
    law = AdaptiveLaw(GainSet(adaptation=rates, initial=INITIAL), 1, TS, "decentralized")
    e, qdd = np.array([0.5], np.float32), np.array([4.0], np.float32)
    qd = np.array([100.0], np.float32)
    law.compute(e, np.zeros(1, np.float32), np.zeros(1, np.float32), qd, qdd)
    # by hand: P_A = a1·(p_a1·E)·q̈_r + 0.9·1.2 = 0.5·4 + 1.08
    assert law.gain_matrix("A")[0, 0] == pytest.approx(3.08, rel=1e-6)


def test_float32_kept_with_float64_inputs() -> None:
    law = AdaptiveLaw(GAINS, n_joints=8, period_s=TS, structure="full")
    signals64 = [s.astype(np.float64) for s in _signals(1, 8)]
    torque = law.compute(*[s.astype(np.float32) for s in signals64])
    law.commit(np.zeros(8, dtype=bool))
    assert torque.dtype == np.float32
    for name in ("A", "B", "C", "P", "V"):
        assert law.gain_matrix(name).dtype == np.float32
    arrays = [v for v in vars(law).values() if isinstance(v, np.ndarray) and v.dtype.kind == "f"]
    assert arrays and all(a.dtype == np.float32 for a in arrays)


def _adapted(structure: str) -> AdaptiveLaw:
    law = AdaptiveLaw(GAINS, n_joints=8, period_s=TS, structure=structure)
    for tick in range(3):
        law.compute(*_signals(tick, 8))
        law.commit(np.zeros(8, dtype=bool))
    return law


@pytest.mark.parametrize("name", list(GAIN_ORDER))
def test_decentralized_gains_are_diagonal(name: str) -> None:
    gain = _adapted("decentralized").gain_matrix(name)
    off_diagonal = gain - np.diag(np.diag(gain))
    assert np.all(off_diagonal == 0.0)
    assert np.any(np.diag(gain) != _initial_diagonal(name))


def _initial_diagonal(name: str) -> np.ndarray:
    law = AdaptiveLaw(GAINS, n_joints=8, period_s=TS, structure="decentralized")
    zero = np.zeros(8, dtype=np.float32)
    law.compute(zero, zero, zero, zero, zero)
    return np.diag(law.gain_matrix(name))


@pytest.mark.parametrize("name", list(GAIN_ORDER))
def test_full_gains_couple_within_an_arm_not_across(name: str) -> None:
    gain = _adapted("full").gain_matrix(name)
    within = np.concatenate([gain[:4, :4].ravel(), gain[4:, 4:].ravel()])
    mask = ~np.eye(4, dtype=bool).ravel()
    assert np.all(np.concatenate([within[:16][mask], within[16:][mask]]) != 0.0)
    assert np.all(gain[:4, 4:] == 0.0) and np.all(gain[4:, :4] == 0.0)


def test_saturated_joint_keeps_its_integrals() -> None:
    """Conditional integration: the saturated joint's rows do not integrate, the others do."""
    law = AdaptiveLaw(GAINS, n_joints=2, period_s=TS, structure="full")
    hand = HandLaw(GAINS, 2, full=True)
    saturated = [True, False]
    for tick in range(3):
        signals = _signals(tick, 2)
        torque = law.compute(*signals)
        law.commit(np.array(saturated))
        e, ed, qr, qdr, qddr = (s.tolist() for s in signals)
        expected = hand.step(e, ed, qr, qdr, qddr, saturated=saturated)
        np.testing.assert_allclose(torque, expected, rtol=2e-6, atol=1e-6)
    zero = np.zeros(2, dtype=np.float32)
    law.compute(zero, zero, zero, zero, zero)
    p_gain = law.gain_matrix("P")
    assert p_gain[0, 0] == pytest.approx(1.2 * 100.0) and p_gain[0, 1] == 0.0
    assert p_gain[1, 1] > 0.8 * 100.0 + 1e-4


def test_frozen_law_does_not_integrate_and_reset_restores() -> None:
    law = AdaptiveLaw(GAINS, n_joints=2, period_s=TS, structure="full")
    zero = np.zeros(2, dtype=np.float32)
    law.frozen = True
    for tick in range(3):
        law.compute(*_signals(tick, 2))
        law.commit(np.zeros(2, dtype=bool))
    law.compute(zero, zero, zero, zero, zero)
    assert law.gain_matrix("P")[1, 1] == pytest.approx(80.0)
    law.frozen = False
    law.compute(*_signals(0, 2))
    law.commit(np.zeros(2, dtype=bool))
    law.compute(zero, zero, zero, zero, zero)
    assert law.gain_matrix("P")[1, 1] != pytest.approx(80.0)
    law.reset()
    law.compute(zero, zero, zero, zero, zero)
    assert law.gain_matrix("P")[1, 1] == pytest.approx(80.0)


def test_inertia_weighted_scales_each_joints_rates() -> None:
    fast = dataclasses.replace(RATES, p2=1e5)  # learned part well above float32 rounding
    weighted = GainSet(adaptation=dataclasses.replace(fast, inertia_weighted=True), initial=INITIAL)
    plain = AdaptiveLaw(GainSet(adaptation=fast, initial=INITIAL), 2, TS, "decentralized")
    scaled = AdaptiveLaw(weighted, 2, TS, "decentralized")
    signals = _signals(0, 2)
    zero = np.zeros(2, dtype=np.float32)
    for law in (plain, scaled):
        law.compute(*signals)
        law.commit(np.zeros(2, dtype=bool))
        law.compute(zero, zero, zero, zero, zero)
    initial_p = np.array([1.2, 0.8]) * 100.0
    learned_plain = np.diag(plain.gain_matrix("P")) - initial_p
    learned_scaled = np.diag(scaled.gain_matrix("P")) - initial_p
    np.testing.assert_allclose(learned_scaled, learned_plain * np.array([1.2, 0.8]), rtol=1e-3)


@pytest.mark.parametrize(
    ("n_joints", "structure", "size"),
    [(8, "full", 4), (8, "decentralized", 1), (2, "full", 2), (4, "full", 4)],
    ids=["8-full", "8-decentralized", "2-full", "4-full"],
)
def test_block_size(n_joints: int, structure: str, size: int) -> None:
    assert block_size(n_joints, structure) == size


@pytest.mark.parametrize(
    ("n_joints", "structure", "key"),
    [(6, "full", "n_joints"), (8, "diagonal", "structure"), (0, "full", "n_joints")],
    ids=["6-full", "bad-structure", "zero-joints"],
)
def test_bad_structure_refused(n_joints: int, structure: str, key: str) -> None:
    with pytest.raises(ControllerError, match=fr"^{key}: "):
        block_size(n_joints, structure)


ROBUST_CASES = [
    pytest.param({"reading": "derived"}, id="derived-reading"),
    pytest.param({"leakage": "sigma", "leakage_rate": 40.0}, id="sigma-leakage"),
    pytest.param({"leakage": "e", "leakage_rate": 300.0}, id="e-leakage"),
    pytest.param({"projection_ratio": 1e-4}, id="projection"),
    pytest.param({"reading": "derived", "leakage": "sigma", "leakage_rate": 5.0,
                  "projection_ratio": 3e-4}, id="all"),
]


@pytest.mark.parametrize("options", ROBUST_CASES)
@pytest.mark.parametrize("structure", STRUCTURE_CASES)
def test_reading_leakage_projection_match_hand_computation(options: dict, structure: str) -> None:
    gains = dataclasses.replace(GAINS, adaptation=dataclasses.replace(RATES, **options))
    law = AdaptiveLaw(gains, n_joints=4, period_s=TS, structure=structure)
    hand = HandLaw(gains, 4, full=structure == "full")
    plain = AdaptiveLaw(GAINS, n_joints=4, period_s=TS, structure=structure)
    differs = False
    for tick in range(4):
        signals = _signals(tick, 4)
        torque = law.compute(*signals).copy()
        law.commit(np.zeros(4, dtype=bool))
        differs |= not np.allclose(torque, plain.compute(*signals), rtol=1e-5)
        plain.commit(np.zeros(4, dtype=bool))
        expected = hand.step(*[s.tolist() for s in signals])
        np.testing.assert_allclose(torque, expected, rtol=2e-5, atol=1e-5, err_msg=f"tick {tick}")
    assert differs, "the option changed nothing"


def test_sigma_leakage_relaxes_the_gain_to_its_initial_value() -> None:
    """After excitation stops, P_P's integral decays as (1 − σTs)^k; without leakage it stays."""
    rates = _only(p2=5e4, p_p1=2.0)
    zero = np.zeros(1, dtype=np.float32)
    finals = {}
    for leakage, sigma in (("none", 0.0), ("sigma", 2.0)):
        gains = GainSet(adaptation=dataclasses.replace(rates, leakage=leakage, leakage_rate=sigma),
                        initial=INITIAL)
        law = AdaptiveLaw(gains, n_joints=1, period_s=TS, structure="decentralized")
        for _ in range(200):  # excite
            law.compute(np.full(1, 0.1, np.float32), zero, zero, zero, zero)
            law.commit(np.zeros(1, dtype=bool))
        excited = float(law.gain_matrix("P")[0, 0])
        for _ in range(1000):  # 1 s at zero error
            law.compute(zero, zero, zero, zero, zero)
            law.commit(np.zeros(1, dtype=bool))
        finals[leakage] = (excited, float(law.gain_matrix("P")[0, 0]))
    initial = INITIAL.nominal_inertia_kgm2[0] * INITIAL.omega_rad_s**2
    assert finals["none"][1] == pytest.approx(finals["none"][0])
    adapted = finals["sigma"][0] - initial
    assert finals["sigma"][1] - initial == pytest.approx(adapted * (1 - 2.0 * TS) ** 1000, rel=1e-3)


def test_projection_bounds_the_adapted_gain_for_any_excitation() -> None:
    rates = dataclasses.replace(_only(p2=5e4, v2=5e4, p_p1=2.0, p_v1=2.0), projection_ratio=0.5)
    law = AdaptiveLaw(GainSet(adaptation=rates, initial=INITIAL), n_joints=1, period_s=TS,
                      structure="decentralized")
    zero = np.zeros(1, dtype=np.float32)
    j, w = INITIAL.nominal_inertia_kgm2[0], INITIAL.omega_rad_s
    for tick in range(3000):
        e = np.full(1, 0.5 * (-1) ** (tick // 700), np.float32)
        law.compute(e, -e, zero, zero, zero)
        law.commit(np.zeros(1, dtype=bool))
        assert abs(law.gain_matrix("P")[0, 0] - j * w * w) <= 0.5 * j * w * w * (1 + 1e-5)
        # P_V(0) = 2ξωJ: with ρ < 1 the adapted damping stays positive
        assert law.gain_matrix("V")[0, 0] >= 0.5 * 2 * w * j * (1 - 1e-5)
