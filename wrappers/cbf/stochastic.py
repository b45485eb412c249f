"""Stochastic (S-CBF) and risk-aware (RA-CBF) control barrier functions — thesis Chapter 5.

The plant is the SDE (5.1)  dx = (f(x) + g(x)u)dt + σ(x)dw.  The safe set is written with a
positive semi-definite barrier B as S = {0 ≤ B(x) < 1} (5.4); a spec constraint h ≥ 0 becomes such a
B through a :class:`StochasticBarrier` transform:

* ``"complement"``: B = 1 − h (for constraints with h ≤ 1, e.g. B = (x² + y²)/R_c² of Example 5.1);
* ``"exponential"``: B = exp(−k·h) (the B = e^{−h} form of the highway merge, §5.3.2).

Pieces (every function is batched over a leading axis of x):

* :func:`generator_terms` / :func:`generator` — the infinitesimal generator (5.3)
  Γ_B(x, u) = ∂B/∂t + L_f B + L_g B·u + ½Tr(σᵀ ∂²B/∂x² σ), and L_σB = ∂B/∂x·σ;
* :func:`scbf_risk_bound` — the S-CBF risk bound (5.7);
* :func:`level_crossing_scale`, :func:`racbf_margin`, :func:`racbf_risk_bound` (5.19),
  :func:`admissible_rho_interval` (Theorem 5.2), :func:`racbf_tighter_than_scbf` (5.21),
  :func:`level_risk_bounds` (5.23), :func:`cascaded_risk_bound` (5.22);
* :func:`eta_analytic` and :func:`eta_empirical` — η of (5.14) in closed form or from sampled states;
* :class:`StochasticCBF` — the S-CBF row (5.6) Γ_B ≤ −αB + β;
* :class:`RiskAwareCBF` — the RA-CBF row (5.12) L_f B + L_g B·u ≤ α(h(I_L)) with h of (5.13) and the
  integrator state I_L of (5.11), optionally over cascaded sub-level sets (Theorem 5.4).

Two inconsistencies of the printed thesis are resolved here, each a named option:

* (5.7)'s case conditions. As printed, the first case holds for α ≤ β; but Table 5.1's theoretical
  values (0.505 at (α, β) = (0.1, 0.01), 0.990 at (10, 4)) and Remark 5.1 (ρ_S-CBF ≥ γ for every α, β)
  both need the first case for α ≥ β (Kushner's bound with threshold 1). ``cases="table"``
  (default) follows the table; ``cases="printed"`` the printed conditions.
* The level-crossing scale. (5.13), (5.15) and (5.19) write √2·η·T; (5.21)–(5.23) write √(2T)·η,
  which is what Lemma 5.1 gives for a Brownian motion of variance η²t. ``convention="thesis"``
  (default) uses √2·η·T everywhere, ``"brownian"`` uses √(2T)·η everywhere; they agree at T = 1.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from scipy.special import erfc, erfcinv, erfinv

from safe_envs.constraints import ScalarFunction
from safe_envs.errors import ConfigError
from safe_envs.expressions import SourceContext, publishes
from wrappers.cbf.base import Condition, ConditionRows, LieRow, Measurement, StepContext
from wrappers.cbf.class_k import ClassK, Linear, parse_class_k

SCALE_CONVENTIONS = ("thesis", "brownian")
SCBF_CASES = ("table", "printed")
BARRIER_KINDS = ("complement", "exponential")


class RiskSpecificationError(ConfigError):
    """A risk specification outside its admissible range (ρ_d of Theorem 5.2, γ of (5.5), levels of Thm 5.4)."""


# ---------------------------------------------------------------------------------------- barrier
class StochasticBarrier(ScalarFunction):
    """B(t, x) = φ(h(t, x)) for a spec constraint h, with exact derivatives (chain rule):

    ∂B/∂x = φ'(h)∂h/∂x,   ∂²B/∂x² = φ''(h)(∂h/∂x)(∂h/∂x)ᵀ + φ'(h)∂²h/∂x²,   ∂B/∂t = φ'(h)∂h/∂t,

    φ(h) = 1 − h (``complement``) or φ(h) = e^{−k h} (``exponential``). Both map h > 0 to B < 1 and
    h = 0 to B = 1, so S = {B < 1} (5.4) is the constraint's safe set.

    :meth:`evaluate` and :meth:`expression` restate value, grad and time_derivative on floats for
    the compiled filter step, with the same floating-point operations as the array methods.
    """

    def __init__(self, constraint, kind: str = "complement", gain: float = 1.0) -> None:
        if kind not in BARRIER_KINDS:
            raise ConfigError(f"barrier kind must be one of {BARRIER_KINDS}, got {kind!r}")
        if kind == "exponential" and not gain > 0:
            raise ConfigError(f"exponential barrier gain must be positive, got {gain}")
        self.constraint = constraint
        self.kind = kind
        self.gain = float(gain)
        self.name = constraint.name
        self.time_varying = constraint.time_varying
        #: ∂²B/∂x² is constant when φ'' = 0 (complement) and the constraint says its Hessian is
        self.constant_hessian = kind == "complement" and bool(getattr(constraint, "constant_hessian", False))

    def _phi(self, h):
        """(φ, φ', φ'') at h."""
        if self.kind == "complement":
            return 1.0 - h, -np.ones_like(h), np.zeros_like(h)
        b = np.exp(-self.gain * h)
        return b, -self.gain * b, self.gain**2 * b

    def value(self, t, x):
        return self._phi(self.constraint.value(t, x))[0]

    def grad(self, t, x):
        if self.kind == "complement":  # φ' = −1: no need to evaluate h (the batched hot path)
            return -self.constraint.grad(t, x)
        _, d1, _ = self._phi(self.constraint.value(t, x))
        return np.asarray(d1)[..., None] * self.constraint.grad(t, x)

    def hessian(self, t, x):
        if self.kind == "complement":
            return -self.constraint.hessian(t, x)
        _, d1, d2 = self._phi(self.constraint.value(t, x))
        gh = self.constraint.grad(t, x)
        return np.asarray(d1)[..., None, None] * self.constraint.hessian(t, x) + np.asarray(d2)[..., None, None] * gh[..., :, None] * gh[..., None, :]

    def time_derivative(self, t, x):
        if not self.time_varying:
            return np.zeros(np.shape(x)[:-1])
        _, d1, _ = self._phi(self.constraint.value(t, x))
        return d1 * self.constraint.time_derivative(t, x)

    def evaluate(self, t: float, x: list[float]) -> tuple[float, list[float], float]:
        """(B, ∂B/∂x, ∂B/∂t) on floats from the constraint's own ``evaluate`` (the chain rule above)."""
        h, grad, dt = self.constraint.evaluate(t, x)
        if self.kind == "complement":
            return 1.0 - h, [-gi for gi in grad], (-dt if self.time_varying else 0.0)
        b = math.exp(-self.gain * h)
        d1 = -self.gain * b
        return b, [d1 * gi for gi in grad], (d1 * dt if self.time_varying else 0.0)

    def expression(self, x: list[str], code: SourceContext) -> tuple[str, list[str], str] | None:
        """(B, ∂B/∂x, ∂B/∂t) as source over the constraint's published expression (None without one)."""
        inner = self.constraint.expression(x, code) if publishes(self.constraint, "expression", "value", "grad", "time_derivative") else None
        if inner is None:
            return None
        h = code.once(("stochastic-barrier", id(self)), inner[0])
        if self.kind == "complement":
            value, d1 = f"1.0 - {h}", "-1.0"
        else:
            value = code.once(("stochastic-barrier-exp", id(self)), f"math.exp({code.constant(-self.gain)} * {h})")
            d1 = code.once(("stochastic-barrier-slope", id(self)), f"{code.constant(-self.gain)} * {value}")

        def times_slope(e: str) -> str:
            if e == "0.0":
                return e
            return f"-({e})" if d1 == "-1.0" else f"{d1} * ({e})"

        return value, [times_slope(e) for e in inner[1]], (times_slope(inner[2]) if self.time_varying else "0.0")


def parse_barrier(constraint, spec: Any) -> StochasticBarrier:
    """``"complement"``, ``"exponential"``, ``"exponential:0.25"`` or ``{"kind": ..., "gain": ...}``."""
    if isinstance(spec, StochasticBarrier):
        return spec
    if isinstance(spec, str):
        kind, _, gain = spec.partition(":")
        spec = {"kind": kind, "gain": float(gain) if gain else 1.0}
    if isinstance(spec, dict):
        return StochasticBarrier(constraint, spec.get("kind", "complement"), float(spec.get("gain", 1.0)))
    raise ConfigError(f"cannot build a stochastic barrier from {spec!r}")


# -------------------------------------------------------------------------------------- generator
def generator_terms(barrier: StochasticBarrier, t, x, f, g, sigma):
    """Parts of the generator (5.3) at x (any leading batch shape):

    ``drift`` = ∂B/∂t + L_f B,  ``lg`` = L_g B (…, m),  ``trace`` = ½Tr(σᵀ ∂²B/∂x² σ),  ``lsigma`` = L_σB (…, q).
    ``sigma`` may be None, in which case ``trace`` and ``lsigma`` are None (the RA-CBF row needs neither).
    """
    grad = barrier.grad(t, x)
    drift = np.einsum("...i,...i->...", grad, f) + barrier.time_derivative(t, x)
    lg = np.einsum("...i,...ij->...j", grad, g)
    if sigma is None:
        return drift, lg, None, None
    trace = ito_correction(barrier, t, x, sigma)
    lsigma = np.einsum("...i,...ij->...j", grad, sigma)
    return drift, lg, trace, lsigma


def ito_correction(barrier: StochasticBarrier, t, x, sigma):
    """The Itô term ½Tr(σᵀ ∂²B/∂x² σ) of the generator (5.3); batched over x."""
    return 0.5 * np.einsum("...ij,...ik,...kj->...", sigma, barrier.hessian(t, x), sigma)


class ItoCorrection:
    """E(t, x) = ½Tr(σ(x)ᵀ ∂²B/∂x² σ(x)) (5.3) at one state: the :class:`~wrappers.cbf.base.LieRow` term of the S-CBF row.

    With a constant σ (``model.constant_diffusion``) and a constant ∂²B/∂x² (``barrier.constant_hessian``)
    E is one number, computed once by the same :func:`ito_correction` and inlined as a literal."""

    def __init__(self, barrier: StochasticBarrier, model) -> None:
        self.barrier, self.model = barrier, model
        self.constant = None
        if getattr(model, "constant_diffusion", False) and barrier.constant_hessian:
            x0 = np.zeros(model.state_dim)
            self.constant = float(ito_correction(barrier, 0.0, x0, model.diffusion(x0)))

    def __call__(self, t: float, x: np.ndarray, grad: list[float]) -> float:
        if self.constant is not None:
            return self.constant
        return float(ito_correction(self.barrier, t, x, self.model.diffusion(x)))

    def expression(self, x: list[str], grad: list[str], code: SourceContext) -> str | None:
        return None if self.constant is None else code.constant(self.constant)


def generator(barrier: StochasticBarrier, model, t, x, u) -> np.ndarray:
    """Γ_B(x, u) = ∂B/∂t + L_f B(x) + L_g B(x)·u + ½Tr(σ(x)ᵀ ∂²B/∂x² σ(x))  (thesis (5.3))."""
    drift, lg, trace, _ = generator_terms(barrier, t, x, model.f(x), model.g(x), model.diffusion(x))
    return drift + np.einsum("...j,...j->...", lg, u) + trace


# ------------------------------------------------------------------------------------ risk bounds
def scbf_risk_bound(alpha: float, beta: float, gamma: float, horizon: float, cases: str = "table") -> float:
    """The S-CBF system-risk bound of Theorem 5.1, (5.7):

        1 − (1 − γ)e^{−βT}                  first case,
        (γ + (e^{βT} − 1)β/α)e^{−βT}          second case,
        γ + βT                              α = 0.

    ``cases="table"``: first case for α ≥ β (consistent with Table 5.1 and Remark 5.1);
    ``cases="printed"``: first case for α ≤ β, as (5.7) is printed. Values ≥ 1 are vacuous bounds.
    """
    if cases not in SCBF_CASES:
        raise ConfigError(f"cases must be one of {SCBF_CASES}, got {cases!r}")
    if alpha < 0 or beta < 0:
        raise RiskSpecificationError(f"S-CBF needs α, β ≥ 0 (Definition 5.4), got α={alpha}, β={beta}")
    if not 0.0 <= gamma <= 1.0:
        raise RiskSpecificationError(f"γ must lie in [0, 1] (5.5), got {gamma}")
    T = float(horizon)
    if alpha == 0:
        return gamma + beta * T
    first = alpha >= beta if cases == "table" else alpha <= beta
    if first:
        return 1.0 - (1.0 - gamma) * math.exp(-beta * T)
    return (gamma + math.expm1(beta * T) * beta / alpha) * math.exp(-beta * T)


def level_crossing_scale(eta, horizon: float, convention: str = "thesis"):
    """The scale s(η, T) in erf((·)/s): √2·η·T ((5.13), (5.19); ``"thesis"``) or √(2T)·η ((5.21)–(5.23); ``"brownian"``)."""
    if convention not in SCALE_CONVENTIONS:
        raise ConfigError(f"convention must be one of {SCALE_CONVENTIONS}, got {convention!r}")
    if convention == "thesis":
        return math.sqrt(2.0) * np.asarray(eta, dtype=float) * horizon
    return math.sqrt(2.0 * horizon) * np.asarray(eta, dtype=float)


def _erfc_ratio(numerator, scale):
    """1 − erf(numerator/scale), with the η = 0 limit (1 if numerator ≤ 0 else 0)."""
    numerator, scale = np.asarray(numerator, float), np.asarray(scale, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = erfc(numerator / scale)
    return np.where(scale > 0, out, np.where(numerator > 0, 0.0, 1.0))


def racbf_risk_bound(gamma, eta, horizon: float, drift_integral_max=0.0, convention: str = "thesis"):
    """ρ ≤ 1 − erf((1 − γ − Ī_L)/(√2ηT))  (thesis (5.19)), Ī_L = sup_t I_L(t); Ī_L = 0 gives Theorem 5.2's ρ_min."""
    return _erfc_ratio(1.0 - np.asarray(gamma, float) - drift_integral_max, level_crossing_scale(eta, horizon, convention))


def admissible_rho_interval(gamma: float, eta: float, horizon: float, convention: str = "thesis") -> tuple[float, float]:
    """ρ_d ∈ [1 − erf((1 − γ)/(√2ηT)), 1]  (Definition 5.5 / Theorem 5.2)."""
    return float(racbf_risk_bound(gamma, eta, horizon, 0.0, convention)), 1.0


def racbf_margin(rho_d, eta, horizon: float, convention: str = "thesis"):
    """(√2ηT)·erf⁻¹(1 − ρ_d) of (5.13), evaluated as s·erfc⁻¹(ρ_d) (accurate for small ρ_d)."""
    return level_crossing_scale(eta, horizon, convention) * erfcinv(np.asarray(rho_d, dtype=float))


def check_rho_d(rho_d: float, lower: float, what: str = "rho_d") -> None:
    """Raise :class:`RiskSpecificationError` unless lower ≤ ρ_d ≤ 1 and ρ_d > 0 (erf⁻¹(1 − ρ_d) finite)."""
    if not (rho_d >= lower and 0.0 < rho_d <= 1.0):
        raise RiskSpecificationError(
            f"{what} = {rho_d} is outside its admissible interval [{lower:.6g}, 1] (Theorem 5.2: "
            "ρ_d ≥ 1 − erf((1 − γ)/(√2ηT)), and ρ_d > 0)"
        )


def tighter_bound_eta_limit(gamma: float, horizon: float, convention: str = "thesis") -> float:
    """The η below which min ρ_d < γ ≤ ρ_S-CBF (Theorem 5.3, (5.21)): η < (1 − γ)/(c(T)·erf⁻¹(1 − γ)),

    c(T) = √2·T (``"thesis"``) or √(2T) (``"brownian"``, as (5.21) is printed); the same
    rearrangement of 1 − erf((1 − γ)/s(η, T)) < γ under either scale.
    """
    if not 0.0 < gamma < 1.0:
        raise RiskSpecificationError(f"(5.21) needs 0 < γ < 1, got {gamma}")
    return float((1.0 - gamma) / (level_crossing_scale(1.0, horizon, convention) * erfinv(1.0 - gamma)))


def racbf_tighter_than_scbf(eta: float, gamma: float, horizon: float, convention: str = "thesis") -> bool:
    """Theorem 5.3's sufficient condition (5.21) for an RA-CBF to certify a lower risk than any S-CBF."""
    return bool(eta < tighter_bound_eta_limit(gamma, horizon, convention))


def level_risk_bounds(levels: Sequence[float], etas: Sequence[float], horizon: float, convention: str = "thesis") -> np.ndarray:
    """ρ_{μ_i} ≤ 1 − erf((μ_i − μ_{i−1})/(√(2T)η_i)) per sub-level set S_{μ_i}  (thesis (5.23)).

    ``levels`` = (μ_0 = γ, μ_1, …, μ_k = 1), ``etas`` = (η_1, …, η_k).
    """
    mu = np.asarray(levels, dtype=float)
    eta = np.asarray(etas, dtype=float)
    check_levels(mu, eta)
    return _erfc_ratio(np.diff(mu), level_crossing_scale(eta, horizon, convention))


def cascaded_risk_bound(levels: Sequence[float], etas: Sequence[float], horizon: float, convention: str = "thesis") -> float:
    """min ρ_d = Π_i (1 − erf((μ_i − μ_{i−1})/(√(2T)η_i)))  (thesis (5.22), Theorem 5.4)."""
    return float(np.prod(level_risk_bounds(levels, etas, horizon, convention)))


def check_levels(mu: np.ndarray, eta: np.ndarray) -> None:
    if mu.ndim != 1 or len(mu) < 2 or np.any(np.diff(mu) <= 0) or mu[-1] != 1.0 or mu[0] < 0:
        raise RiskSpecificationError(f"levels must increase strictly from μ_0 = γ ≥ 0 to μ_k = 1 (Theorem 5.4), got {mu.tolist()}")
    if eta.shape != (len(mu) - 1,) or np.any(eta < 0):
        raise RiskSpecificationError(f"need one η_i ≥ 0 per sub-level set ({len(mu) - 1}), got {eta.tolist()}")


# --------------------------------------------------------------------------------------------- η
def eta_analytic(barrier: StochasticBarrier, model, level: float = 1.0) -> float:
    """η = sup_{B(x) < level} ‖L_σB(x)‖ (thesis (5.14)) in closed form.

    Possible when σ is constant (``model.constant_diffusion``), B = 1 − h and the constraint
    provides ``noise_gain_sup(σ, level)`` (e.g. the disc of Example 5.1: η = 2√level·‖σ‖/R_c).
    """
    constraint = barrier.constraint
    if not (barrier.kind == "complement" and getattr(model, "constant_diffusion", False) and hasattr(constraint, "noise_gain_sup")):
        raise ConfigError(
            f"η of (5.14) has no closed form for constraint {constraint.name!r} with a {barrier.kind} barrier on "
            f"{type(model).__name__} (needs a constant σ, B = 1 − h and a constraint with noise_gain_sup); "
            "use eta='empirical' or give a number"
        )
    return float(constraint.noise_gain_sup(model.diffusion(np.zeros(model.state_dim)), float(level)))


def eta_empirical(barrier: StochasticBarrier, model, states: np.ndarray, levels: Sequence[float] = (1.0,), t: float = 0.0) -> np.ndarray:
    """η_i = max ‖L_σB(x)‖ over the sampled states with B(x) < μ_i (the thesis's empirical η, §5.3.2).

    ``states`` (K, n) are visited states (e.g. of simulated trials). A level that no sample lies in
    raises :class:`ConfigError` (simulate more or longer trials).
    """
    x = np.asarray(states, dtype=float)
    B = barrier.value(t, x)
    gain = np.linalg.norm(np.einsum("...i,...ij->...j", barrier.grad(t, x), model.diffusion(x)), axis=-1)
    out = []
    for mu in levels:
        inside = B < mu
        if not np.any(inside):
            raise ConfigError(f"no sampled state lies in the sub-level set B < {mu} of {barrier.name!r}; cannot estimate η")
        out.append(float(np.max(gain[inside])))
    return np.asarray(out)


# ------------------------------------------------------------------------------------------ rows
def scbf_row(barrier: StochasticBarrier, t, x, f, g, sigma, alpha: float, beta: float):
    """The S-CBF row (5.6) Γ_B(x, u) ≤ −αB(x) + β in ``a·u ≥ b`` form: a = −L_g B, b = ∂B/∂t + L_f B + ½Tr(σᵀ∇²Bσ) + αB − β.

    Returns (a, b, B); batched over x.
    """
    drift, lg, trace, _ = generator_terms(barrier, t, x, f, g, sigma)
    B = barrier.value(t, x)
    return -lg, drift + trace + alpha * B - beta, B


def racbf_row(barrier: StochasticBarrier, t, x, f, g, drift_integral, gamma, levels: np.ndarray, margins: np.ndarray, alpha: ClassK):
    """The RA-CBF row (5.12) L_f B + L_g B·u ≤ α(h(I_L)) in ``a·u ≥ b`` form: a = −L_g B, b = ∂B/∂t + L_f B − α(h), with

        h = μ_i − γ − (√2η_iT)·erf⁻¹(1 − ρ_{d,i}) − I_L        (5.13); one level μ = 1 without cascading,

    where i is the sub-level set S_{μ_i} the state occupies (the smallest μ_i > B(x), Theorem 5.4);
    ``margins`` holds the (√2η_iT)·erf⁻¹(1 − ρ_{d,i}) per level, shape (k,) or per sub-env (…, k).
    Returns (a, b, h, drift, lg) — drift and lg also update I_L (5.11) after the step; batched over x.
    """
    drift, lg, _, _ = generator_terms(barrier, t, x, f, g, None)
    B = barrier.value(t, x)
    i = np.minimum(np.searchsorted(levels, B, side="right"), len(levels) - 1)
    margin = np.take_along_axis(margins, np.asarray(i)[..., None], axis=-1)[..., 0]
    h = levels[i] - gamma - margin - drift_integral
    return -lg, drift - alpha(h), h, drift, lg


def drift_integral_increment(barrier: StochasticBarrier, t, x, f, g, u, dt: float, drift, lg, second_order: bool):
    """The step's increment of I_L (5.11): Δt·(∂B/∂t + L_f B + L_g B·u), the left Riemann sum of (5.11),

    plus, with ``second_order``, the Euler step's second-order term ½ΔxᵀΔ(∂²B/∂x²)Δx with Δx = Δt·(f + g u)
    — the part of B(x + Δx) − B(x) that the first-order sum omits (for a quadratic B and σ = 0 the sum
    is then exact: B(x_k) = B(x₀) + I_L). ``drift``, ``lg`` are the row's ∂B/∂t + L_f B and L_g B at
    (t, x); batched over x.
    """
    increment = dt * (drift + np.einsum("...j,...j->...", lg, u))
    if not second_order:
        return increment
    dx = dt * (f + np.einsum("...ij,...j->...i", g, u))
    return increment + 0.5 * np.einsum("...i,...ij,...j->...", dx, barrier.hessian(t, x), dx)


# ------------------------------------------------------------------------------ risk-aware setup
@dataclass(frozen=True)
class RiskAwareSpec:
    """The numbers of one RA-CBF: ρ_d per level, η per level, the levels μ_1 < … < μ_k = 1 and T.

    Without cascading, ``levels = (1.0,)`` and ``rho_d``, ``eta`` have one entry (Definition 5.5).
    """

    rho_d: tuple[float, ...]
    eta: tuple[float, ...]
    levels: tuple[float, ...]
    horizon: float
    convention: str = "thesis"

    def __post_init__(self) -> None:
        k = len(self.levels)
        if len(self.rho_d) != k or len(self.eta) != k:
            raise RiskSpecificationError(
                f"need one ρ_d and one η per sub-level set ({k}), got {len(self.rho_d)} and {len(self.eta)}"
            )
        if not self.horizon > 0:
            raise RiskSpecificationError(f"the time interval T must be positive, got {self.horizon}")
        level_crossing_scale(1.0, self.horizon, self.convention)

    def check(self, gamma: float) -> np.ndarray:
        """Check γ (5.5), the levels and every ρ_{d,i} against its admissible interval; return the margins of (5.13).

        Without cascading the interval is Theorem 5.2's; with levels, ρ_{d,i} ≥ ρ_{μ_i} of (5.23).
        """
        if not 0.0 <= gamma < 1.0:
            raise RiskSpecificationError(f"γ (an upper bound on B(x₀), (5.5)) must lie in [0, 1), got {gamma}")
        mu = np.concatenate([[gamma], self.levels])
        lower = level_risk_bounds(mu, self.eta, self.horizon, self.convention)
        for i, (rho, lo) in enumerate(zip(self.rho_d, lower)):
            check_rho_d(rho, float(lo), "rho_d" if len(self.levels) == 1 else f"rho_d of level {i + 1} (μ = {self.levels[i]})")
        return np.asarray(racbf_margin(np.asarray(self.rho_d), np.asarray(self.eta), self.horizon, self.convention), dtype=float)

    def design_risk(self) -> float:
        """The certified bound ρ ≤ Π_i ρ_{d,i} (Theorem 5.2; Theorem 5.4 via Bayes' rule)."""
        return float(np.prod(self.rho_d))


def per_level(levels: Sequence[float] | None, rho_d: Any) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(levels, ρ_d per level): no levels means the single set S (μ = 1); one ρ_d is shared by every level."""
    mu = (1.0,) if levels is None else tuple(float(m) for m in levels)
    rho = np.atleast_1d(np.asarray(rho_d, dtype=float))
    return mu, tuple(float(r) for r in (np.full(len(mu), rho[0]) if rho.size == 1 else rho))


def resolve_eta(eta: Any, barrier: StochasticBarrier, model, levels: Sequence[float]) -> tuple[float, ...]:
    """η per level from a number, a list (one per level) or ``"analytic"`` (see :func:`eta_analytic`)."""
    if isinstance(eta, str):
        if eta != "analytic":
            raise ConfigError(f"eta must be a number, a list, 'analytic' or 'empirical', got {eta!r}")
        return tuple(eta_analytic(barrier, model, mu) for mu in levels)
    values = np.atleast_1d(np.asarray(eta, dtype=float))
    if values.size == 1:
        values = np.full(len(levels), float(values[0]))
    return tuple(float(v) for v in values)


def _require_stochastic(spec, who: str) -> None:
    if not spec.model.is_stochastic:
        raise ConfigError(
            f"{who} needs a stochastic model with a diffusion σ(x) (thesis (5.1)); "
            f"{type(spec.model).__name__} is deterministic"
        )


# ------------------------------------------------------------------------------------ conditions
class StochasticCBF(Condition):
    """One S-CBF row per constraint: Γ_B(x, u) ≤ −αB(x) + β  (thesis (5.6), Definition 5.4).

    Diagnostic value: B(x). The risk it certifies over [0, T] is :func:`scbf_risk_bound` (5.7).
    """

    name = "s-cbf"

    def __init__(self, constraint_names: Sequence[str] | None = None, alpha: float = 0.1, beta: float = 0.01, barrier: Any = "complement") -> None:
        if alpha < 0 or beta < 0:
            raise RiskSpecificationError(f"S-CBF needs α, β ≥ 0 (Definition 5.4), got α={alpha}, β={beta}")
        self.constraint_names = constraint_names
        self.alpha, self.beta = float(alpha), float(beta)
        self.barrier_spec = barrier

    def bind(self, spec) -> None:
        _require_stochastic(spec, "the S-CBF condition (5.6)")
        names = spec.names if self.constraint_names is None else tuple(self.constraint_names)
        if not names:
            raise ConfigError("StochasticCBF needs at least one constraint")
        self.barriers = tuple(parse_barrier(spec.constraint(n), self.barrier_spec) for n in names)
        self._model = spec.model

    def rows(self, ctx: StepContext) -> ConditionRows:
        sigma = self._model.diffusion(ctx.x)
        parts = [scbf_row(bar, ctx.t, ctx.x, ctx.f, ctx.g, sigma, self.alpha, self.beta) for bar in self.barriers]
        return ConditionRows(
            A_u=np.stack([p[0] for p in parts]),
            A_z=np.zeros((len(parts), 0)),
            b=np.array([float(p[1]) for p in parts]),
            labels=tuple(f"{self.name}:{bar.name}" for bar in self.barriers),
            values=np.array([float(p[2]) for p in parts]),
        )

    def lie_rows(self):
        """(5.6) as a Lyapunov-sign row on B: −L_g B·u ≥ ∂B/∂t + L_f B + ½Tr(σᵀ∂²B/∂x²σ) + αB − β."""
        rate = AffineRate(self.alpha, self.beta)
        return tuple(
            LieRow(bar, -1.0, None, rate, (), f"{self.name}:{bar.name}", term=ItoCorrection(bar, self._model)) for bar in self.barriers
        )


class AffineRate:
    """κ(B) = α·B − β, the right-hand side −(−αB + β) of the S-CBF row (5.6) as a LieRow rate."""

    def __init__(self, alpha: float, beta: float) -> None:
        self.alpha, self.beta = float(alpha), float(beta)

    def __call__(self, b: float) -> float:
        return self.alpha * b - self.beta

    def expression(self, b: str, code: SourceContext) -> str:
        return f"{code.constant(self.alpha)} * {b} - {code.constant(self.beta)}"


class RiskLevelTable:
    """The per-step floats h(I_L) of (5.13) needs, for one RA-CBF or several sharing the table (slot i
    each, the stacked rows): [I_L of every slot | (μ_j − γ) − margin_j of every slot, level by level].
    The conditions write their entries where they change (I_L after every step, the offsets at reset);
    the compiled step reads them with one call per step (a list, for the CPython step) or, in the
    native kernel, in place (:meth:`native_array`, the same floats). NaN until a condition writes
    them (γ taken at reset): the step is then non-finite and the general path decides."""

    def __init__(self, slots: int, levels: int) -> None:
        self.slots, self.levels = int(slots), int(levels)
        self.buffer = np.full(self.slots * (1 + self.levels), math.nan)
        self.floats = self.buffer.tolist()

    def offset_index(self, slot: int, level: int) -> int:
        return self.slots + slot * self.levels + level

    def set_integral(self, slot: int, value: float) -> None:
        self.buffer[slot] = self.floats[slot] = value

    def set_offsets(self, slot: int, offsets: list[float]) -> None:
        start = self.offset_index(slot, 0)
        self.buffer[start : start + self.levels] = offsets
        self.floats[start : start + self.levels] = offsets

    def __call__(self) -> list[float]:
        return self.floats

    def native_array(self) -> np.ndarray:
        return self.buffer


class RiskAwareLevel:
    """h(I_L) of (5.13) at B (:meth:`RiskAwareCBF.level_value`, which reads the condition's current I_L,
    γ and margins): the RA-CBF row's diagnostic value. Its source reads the condition's
    :class:`RiskLevelTable` (one call per step, shared with :class:`RiskAwareRate` and with every
    condition of the table) and picks the level with the comparisons ``bisect_right`` makes."""

    def __init__(self, condition: "RiskAwareCBF") -> None:
        self.condition = condition

    def __call__(self, b: float) -> float:
        return self.condition.level_value(b)

    def expression(self, b: str, code: SourceContext) -> str:
        """offset_i − I_L as source, i the first level with B < μ_i (the last level if none: NaN too),
        which is :meth:`RiskAwareCBF.level_value`'s ``bisect_right`` on the sorted levels."""
        cond = self.condition
        table, slot = cond.level_table, cond.level_slot
        floats = code.once(("ra-cbf-levels", id(table)), f"{code.bind('risk_levels', table)}()")
        offsets = [f"{floats}[{table.offset_index(slot, j)}]" for j in range(table.levels)]
        chosen = offsets[-1]
        for mu, offset in reversed(list(zip(cond.levels[:-1], offsets[:-1]))):
            chosen = f"({offset} if {b} < {code.constant(mu)} else {chosen})"
        return code.once(("ra-cbf-level", id(cond)), f"{chosen} - {floats}[{slot}]")


class RiskAwareRate:
    """κ(B) = −α(h(I_L)) of the RA-CBF row (5.12) as a LieRow rate (α inlined where it publishes its source)."""

    def __init__(self, condition: "RiskAwareCBF") -> None:
        self.condition = condition
        self.level = RiskAwareLevel(condition)

    def __call__(self, b: float) -> float:
        return -self.condition.alpha(self.level(b))

    def expression(self, b: str, code: SourceContext) -> str:
        h, alpha = self.level.expression(b, code), self.condition.alpha
        inline = alpha.expression(h, code) if publishes(alpha, "expression", "__call__") else None
        call = inline or f"{code.bind('alpha', alpha)}({h})"
        return f"-({call})"


class RiskAwareParameters:
    """The specification of an RA-CBF (5.12)–(5.13), shared by the single-env and batched conditions.

    ``rho_d``, ``eta``: one number (or one per level); ``horizon``: T; ``gamma``: the bound of (5.5)
    (None: B(x₀) at each reset); ``alpha``: the class-𝒦∞ α of (5.12) (default α(h) = h); ``levels``:
    μ_1 < … < μ_k = 1 (Theorem 5.4; None: the single set S); ``barrier``, ``convention``: see the
    module docstring; ``second_order_integral``: add the Euler step's ½ΔxᵀΔ∇²BΔx to I_L (see
    :func:`drift_integral_increment`; default False, the first-order sum of (5.11)).
    """

    def __init__(
        self,
        constraint_name: str | None = None,
        rho_d: Any = 0.01,
        eta: Any = "analytic",
        horizon: float = 1.0,
        gamma: float | None = None,
        alpha: Any = None,
        levels: Sequence[float] | None = None,
        barrier: Any = "complement",
        convention: str = "thesis",
        second_order_integral: bool = False,
    ) -> None:
        if not isinstance(second_order_integral, bool):
            raise ConfigError(f"second_order_integral must be true or false, got {second_order_integral!r}")
        self.second_order_integral = second_order_integral
        self.constraint_name = constraint_name
        self.levels, self.rho_d = per_level(levels, rho_d)
        self.eta_spec = eta
        self.horizon = float(horizon)
        self.gamma = None if gamma is None else float(gamma)
        self.alpha = Linear(1.0) if alpha is None else parse_class_k(alpha)
        self.barrier_spec = barrier
        self.convention = convention


class RiskAwareCBF(RiskAwareParameters, Condition):
    """The RA-CBF row (5.12)–(5.13) for one constraint, with its integrator state I_L (5.11).

    ``rho_d``, ``eta``: one number (or one per level); ``eta="analytic"`` computes (5.14) from the
    spec. ``gamma``: the bound of (5.5) (None: B(x₀) at each reset). ``levels``: μ_1 < … < μ_k = 1
    for cascaded sub-level sets (Theorem 5.4; None: the single set S). ``alpha``: the class-𝒦∞ α of
    (5.12) (the thesis does not give one for §5.3.1; this class's default is α(h) = h, the ``ra-cbf``
    filter's α(h) = 10h, docs/stochastic.md §Class-K gain). ρ_d outside its admissible
    interval raises :class:`RiskSpecificationError` (at bind when γ is given, else at reset).
    Diagnostic value: h(I_L) of (5.13).
    """

    name = "ra-cbf"

    def __init__(self, constraint_name: str | None = None, **parameters: Any) -> None:
        RiskAwareParameters.__init__(self, constraint_name, **parameters)
        self.share_level_table(RiskLevelTable(1, len(self.levels)), 0)
        self.drift_integral = 0.0

    @property
    def drift_integral(self) -> float:
        """I_L of (5.11)."""
        return self._drift_integral

    @drift_integral.setter
    def drift_integral(self, value: float) -> None:
        self._drift_integral = float(value)
        self.level_table.set_integral(self.level_slot, self._drift_integral)

    def share_level_table(self, table: RiskLevelTable, slot: int) -> None:
        """Keep this condition's per-step floats in ``table`` at ``slot`` (several conditions' rows then
        read one table per step: :class:`~wrappers.cbf.cascaded_risk.StackedRiskAwareCBF`)."""
        self.level_table, self.level_slot = table, int(slot)
        if hasattr(self, "_drift_integral"):
            table.set_integral(slot, self._drift_integral)
        if getattr(self, "_level_offsets", None) is not None:
            table.set_offsets(slot, self._level_offsets)

    def bind(self, spec) -> None:
        _require_stochastic(spec, "the RA-CBF condition (5.12)")
        if self.constraint_name is None:
            if len(spec.constraints) != 1:
                raise ConfigError(f"RiskAwareCBF covers one constraint; name one of {list(spec.names)} (one condition each)")
            constraint = spec.constraints[0]
        else:
            constraint = spec.constraint(self.constraint_name)
        self.barrier = parse_barrier(constraint, self.barrier_spec)
        self._model = spec.model
        self.risk = RiskAwareSpec(self.rho_d, resolve_eta(self.eta_spec, self.barrier, spec.model, self.levels), self.levels, self.horizon, self.convention)
        self._levels = np.asarray(self.levels)
        self._gamma_now = self.gamma
        self._set_margins(self.risk.check(self.gamma) if self.gamma is not None else None)

    @property
    def eta(self) -> tuple[float, ...]:
        return self.risk.eta

    def reset(self, t: float, x: np.ndarray) -> None:
        """I_L(0) = 0 (5.11); γ = B(x₀) unless given, which must then bound B(x₀) (5.5)."""
        b0 = float(self.barrier.value(t, x))
        if self.gamma is None:
            self._gamma_now = b0
            self._set_margins(self.risk.check(b0))
        elif b0 > self.gamma + 1e-12:
            raise RiskSpecificationError(f"B(x₀) = {b0:.6g} exceeds γ = {self.gamma} (5.5)")
        self.drift_integral = 0.0

    def observe(self, m: Measurement) -> None:
        """I_L ← I_L + Δt·(∂B/∂t + L_f B + L_g B·u) at the step's start (left Riemann sum of (5.11)) [+ ½ΔxᵀΔ∇²BΔx]."""
        f, g = self._model.f(m.x), self._model.g(m.x)
        drift, lg, _, _ = generator_terms(self.barrier, m.t, m.x, f, g, None)
        self.drift_integral += float(drift_integral_increment(self.barrier, m.t, m.x, f, g, m.u, m.dt, drift, lg, self.second_order_integral))

    def rows(self, ctx: StepContext) -> ConditionRows:
        if self._margins is None:
            raise RuntimeError("RiskAwareCBF: reset() must run before rows() when gamma is taken from B(x₀)")
        a, b, h, _, _ = racbf_row(
            self.barrier, ctx.t, ctx.x, ctx.f, ctx.g, self.drift_integral, self._gamma_now, self._levels, self._margins, self.alpha
        )
        return ConditionRows(
            A_u=np.atleast_2d(a),
            A_z=np.zeros((1, 0)),
            b=np.array([float(b)]),
            labels=(f"{self.name}:{self.barrier.name}",),
            values=np.array([float(h)]),
            extra={"drift_integral": self.drift_integral, "gamma": self._gamma_now},
        )

    def level_value(self, b: float) -> float:
        """h = μ_i − γ − (√2η_iT)·erf⁻¹(1 − ρ_{d,i}) − I_L (5.13) at B = b, i the level the state occupies
        (the same operations as :func:`racbf_row`, on floats: (μ_i − γ) − margin_i, fixed between
        resets, is kept per level, so a step costs one subtraction of I_L, and a level search only
        with cascaded levels)."""
        offsets = self._level_offsets
        if offsets is None:
            raise RuntimeError("RiskAwareCBF: reset() must run before rows() when gamma is taken from B(x₀)")
        if len(offsets) == 1:
            return offsets[0] - self.drift_integral
        i = bisect_right(self.levels, b)
        return offsets[i if i < len(offsets) else -1] - self.drift_integral

    def _set_margins(self, margins: np.ndarray | None) -> None:
        """The margins of (5.13) and, from them and γ, the per-level (μ_i − γ) − margin_i of :meth:`level_value`."""
        self._margins = margins
        self._level_offsets = None if margins is None else [
            level - self._gamma_now - margin for level, margin in zip(self.levels, margins.tolist())
        ]
        if self._level_offsets is not None:
            self.level_table.set_offsets(self.level_slot, self._level_offsets)

    def lie_rows(self):
        """(5.12) as a Lyapunov-sign row on B: −L_g B·u ≥ ∂B/∂t + L_f B − α(h(I_L)), reporting h(I_L)."""
        rate = RiskAwareRate(self)
        return (LieRow(self.barrier, -1.0, None, rate, (), f"{self.name}:{self.barrier.name}", reported=rate.level),)
