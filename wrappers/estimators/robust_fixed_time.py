"""Theorem 4.1: the robust fixed-time bounds of the law (3.35) under a bounded perturbation.

When the regression of Assumption 4.1 holds only up to an unknown δ(t), ‖δ‖ ≤ Υ
(Mθ̃ = v − δ, (4.6)) — measurement noise, time-varying parameters, a disturbance outside the
model — the law (3.35) no longer drives θ̃_R to zero but into D = {V(θ̃_R) ≤ 1} within a fixed
time. This module computes that result's numbers, reusable by any estimator built on (3.35)
(the Koopman law (4.39), the quadrotor's state-predictor law):

* k_V = σ̲(M)√(2λ_max(Γ)) (3.34) — or σ̲(M)√(2λ_min(Γ)), which the proof's step
  ‖Mθ̃‖ ≥ σ̲√(2λ_min(Γ)V) needs (``gamma_min``; see
  :class:`~wrappers.estimators.fixed_time.RegressionFixedTimeEstimator`); equal for a scalar Γ;
* α₁ = 2^{−2/μ} a k_V^{2+2/μ} (4.18), α₂ = 2^{2/μ} b k_V^{2−2/μ} (4.19),
  α₃ = aΥk_V^{1+2/μ} + 2^{2/μ} bΥk_V^{1−2/μ} (4.20);
* Y = 2k_V²√(ab) / (a k_V^{1+2/μ} + 2^{2/μ} b k_V^{1−2/μ}) (4.21);
* the settling-time bound (4.17) and the domain of attraction D₀ (4.16):
  Υ < Y: T ≤ μ/(α₁k₁)(π/2 − arctan k₂), D₀ = ℝᵖ, with k₁, k₂ of Lemma 4.1 (4.11)–(4.12);
  Υ ≥ Y: T ≤ μk/((1 − k)√(α₁α₂)), D₀ = {V ≤ (k(α₃ − √(α₃² − 4α₁α₂))/(2α₁))^μ};
* the gain condition λ_min(Γ) ≥ 2(Υ/σ̲(M))² of the theorem;
* the size of D: V ≤ 1 gives θ̃_i² ≤ 2γ_i, so ‖θ̃_R‖∞ ≤ √(2λ_max(Γ)) inside D.

This is the one home of these quantities: the Koopman law and the quadrotor's state-predictor
estimator (:meth:`~wrappers.estimators.state_predictor.StatePredictorEstimator.robust_bound`) call
:func:`robust_fxts_bounds`.

Lemma 4.1's case split is on c₃ = α₃ versus 2√(α₁α₂); (4.21) restates it as Υ versus Y, and
:func:`robust_fxts_bounds` uses the c₃ form (the two agree: :func:`critical_perturbation` is Y).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from safe_envs.errors import ConfigError


def k_v(sigma_min: float, gamma_max: float) -> float:
    """k_V = σ̲(M)√(2λ_max(Γ)) (3.34)."""
    return sigma_min * math.sqrt(2.0 * gamma_max)


def critical_perturbation(a: float, b: float, mu: float, kv: float) -> float:
    """Y of (4.21): the perturbation size below which D₀ is all of ℝᵖ."""
    e = 2.0 / mu
    return 2.0 * kv * kv * math.sqrt(a * b) / (a * kv ** (1.0 + e) + 2.0**e * b * kv ** (1.0 - e))


def lemma_4_1_constants(c1: float, c2: float, c3: float) -> tuple[float, float]:
    """k₁ = √((4c₁c₂ − c₃²)/(4c₁²)) (4.11) and k₂ = (2c₁ − c₃)/√(4c₁c₂ − c₃²) (4.12), for c₃ < 2√(c₁c₂)."""
    disc = 4.0 * c1 * c2 - c3 * c3
    if not disc > 0:
        raise ConfigError(f"Lemma 4.1 (i) needs c₃ < 2√(c₁c₂); got c₁={c1}, c₂={c2}, c₃={c3}")
    return math.sqrt(disc / (4.0 * c1 * c1)), (2.0 * c1 - c3) / math.sqrt(disc)


@dataclass(frozen=True)
class RobustFxTSBounds:
    """The numbers of Theorem 4.1 for one choice of gains and perturbation bound Υ."""

    alpha1: float
    alpha2: float
    alpha3: float
    critical_perturbation: float  # Y (4.21)
    perturbation: float  # Υ
    settling_time: float  # T of (4.17)
    #: level of V bounding D₀ (4.16): math.inf when D₀ = ℝᵖ
    attraction_level: float
    #: the smallest λ_min(Γ) the theorem allows, 2(Υ/σ̲(M))²
    gamma_min_required: float
    #: ‖θ̃_R‖∞ ≤ radius inside D = {V ≤ 1}: √(2λ_max(Γ)) (math.nan when not computed)
    radius: float = math.nan

    @property
    def global_attraction(self) -> bool:
        """True in the case Υ < Y (c₃ < 2√(α₁α₂)): D₀ = ℝᵖ."""
        return math.isinf(self.attraction_level)


def robust_fxts_bounds(
    a: float,
    b: float,
    mu: float,
    sigma_min: float,
    gamma_max: float,
    perturbation: float,
    k: float = 0.5,
    gamma_min: float | None = None,
) -> RobustFxTSBounds:
    """Theorem 4.1's α₁, α₂, α₃ (4.18)–(4.20), Y (4.21), T (4.17), D₀ (4.16) and the radius of D.

    ``mu`` > 2 is the law's exponent (w in (4.39)), ``sigma_min`` = σ̲(M), ``gamma_max`` = λ_max(Γ),
    ``perturbation`` = Υ ≥ 0, ``k`` ∈ (0, 1) the free constant of the case Υ ≥ Y. ``gamma_min``
    (λ_min(Γ)), when given, replaces λ_max in k_V (module docstring).
    """
    if gamma_min is not None and not 0 < gamma_min <= gamma_max:
        raise ConfigError(f"Theorem 4.1 needs 0 < λ_min(Γ) ≤ λ_max(Γ); got λ_min={gamma_min}, λ_max={gamma_max}")
    if not (a > 0 and b > 0 and mu > 2 and sigma_min > 0 and gamma_max > 0 and perturbation >= 0 and 0 < k < 1):
        raise ConfigError(
            f"Theorem 4.1 needs a, b > 0, μ > 2, σ̲(M) > 0, Γ > 0, Υ ≥ 0 and 0 < k < 1; got a={a}, b={b}, "
            f"μ={mu}, σ̲={sigma_min}, λ_max(Γ)={gamma_max}, Υ={perturbation}, k={k}"
        )
    kv = k_v(sigma_min, gamma_max if gamma_min is None else gamma_min)
    e = 2.0 / mu
    alpha1 = 2.0 ** (-e) * a * kv ** (2.0 + e)
    alpha2 = 2.0**e * b * kv ** (2.0 - e)
    alpha3 = a * perturbation * kv ** (1.0 + e) + 2.0**e * b * perturbation * kv ** (1.0 - e)
    if alpha3 < 2.0 * math.sqrt(alpha1 * alpha2):
        k1, k2 = lemma_4_1_constants(alpha1, alpha2, alpha3)
        settling = mu / (alpha1 * k1) * (math.pi / 2.0 - math.atan(k2))
        level = math.inf
    else:
        settling = mu * k / ((1.0 - k) * math.sqrt(alpha1 * alpha2))
        level = (k * (alpha3 - math.sqrt(alpha3 * alpha3 - 4.0 * alpha1 * alpha2)) / (2.0 * alpha1)) ** mu
    return RobustFxTSBounds(
        alpha1, alpha2, alpha3, critical_perturbation(a, b, mu, kv), float(perturbation), settling, level,
        2.0 * (perturbation / sigma_min) ** 2, math.sqrt(2.0 * gamma_max),
    )
