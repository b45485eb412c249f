"""The state-predictor FxT estimator "SP" of the quadrotor study (thesis §3.2.2.2, §3.4.2.2),
its settling-time bounds (3.33) and Theorem 4.1 (4.16)–(4.21), and the frozen estimate of "0-CW".

* :class:`StatePredictorEstimator` — law (3.35) on the state predictor (3.26)–(3.32):
      ż = f + g u + Δĉ + k_e e + WĊ_d,  Ẇ = −k_eW + Δ,  e = χ − z,  Ċ_d = ΓWᵀe(a‖e‖^{2/μ} + b‖e‖^{−2/μ})
  with the quadrotor's gains a = b = μ = 5, k_e = 10 (§3.4.2.2), Γ = k_Γ c²/(2 min_i h_i(χ₀))·I with
  k_Γ = 2 (= 63.16·I at χ₀ = 0, the λ_min(Γ) of §4.4.1), σ̲(M) ≥ 0.19 after T_w (§4.4.1) and the
  warm-up T_w = 0.1 s added to (3.33) (§3.4.2.2, Remark 3.5). It is
  :class:`~wrappers.estimators.fixed_time.RegressionFixedTimeEstimator` with scheme "predictor"
  and these defaults, plus :meth:`StatePredictorEstimator.robust_bound` (Theorem 4.1).
* :class:`FrozenEstimate` — no adaptation (Ċ_d = 0, the thesis's "0-CW"): Ĉ_d stays at θ̂(0) and
  the error bound stays at its initial value (the width of Θ, ``error_bound="box"``) or at 0
  (``"none"``: a purely robust filter that treats the uncertainty only through its parameter
  treatment, e.g. the worst case over Θ of ``robust-cbf``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from safe_envs.errors import ConfigError
from safe_envs.spec import SafetySpec
from wrappers.cbf.base import Measurement
from wrappers.estimators.fixed_time import AssumptionError, DiagonalGainEstimator, RegressionFixedTimeEstimator, smallest_nonzero_singular_value


@dataclass(frozen=True)
class RobustFixedTimeBound:
    """Theorem 4.1 for law (3.35) under a disturbance δ of the regression (‖δ‖ ≤ Υ).

    ``Y`` (4.21), the regime (``Upsilon < Y``: D₀ = ℝᵖ), the settling-time bound ``T`` (4.17) to the
    neighbourhood D = {V ≤ 1}, V = ½θ̃_RᵀΓ⁻¹θ̃_R, i.e. ‖θ̃_R‖∞ ≤ ``radius`` = √(2λ_max(Γ)) inside D,
    and the gain premise λ_min(Γ) ≥ 2(Υ/σ̲)² (``gamma_required``).
    """

    upsilon: float
    Y: float
    T: float
    radius: float
    gamma_required: float
    alpha1: float
    alpha2: float
    alpha3: float

    @property
    def global_region(self) -> bool:
        """Υ < Y: D₀ = ℝᵖ (4.16)."""
        return self.upsilon < self.Y


def robust_fixed_time_bound(a: float, b: float, mu: float, k_v: float, upsilon: float, lam_max: float, sigma_min: float, k: float = 0.5) -> RobustFixedTimeBound:
    """Theorem 4.1's quantities (4.16)–(4.21) for gains a, b, μ, k_V (3.34) and disturbance bound Υ.

        α₁ = 2^{−2/μ} a k_V^{2+2/μ}, α₂ = 2^{2/μ} b k_V^{2−2/μ},                   (4.18), (4.19)
        α₃ = aΥk_V^{1+2/μ} + 2^{2/μ} bΥk_V^{1−2/μ},                               (4.20)
        Y = 2k_V²√(ab)/(a k_V^{1+2/μ} + 2^{2/μ} b k_V^{1−2/μ})                    (4.21)
        T ≤ μ/(α₁k₁)(π/2 − atan k₂)  (Υ < Y),   μk/((1 − k)√(α₁α₂))  (Υ ≥ Y)   (4.17)
    with k₁, k₂ of (4.11)–(4.12) for c₁ = α₁, c₂ = α₂, c₃ = α₃; ``k`` ∈ (0, 1) is the free constant
    of the Υ ≥ Y branch.
    """
    if not (a > 0 and b > 0 and mu > 2 and k_v > 0 and upsilon >= 0 and 0 < k < 1):
        raise AssumptionError(f"Theorem 4.1 needs a, b, k_V > 0, μ > 2, Υ ≥ 0, 0 < k < 1; got {a}, {b}, {mu}, {k_v}, {upsilon}, {k}")
    e = 2.0 / mu
    a1 = 2.0 ** (-e) * a * k_v ** (2.0 + e)
    a2 = 2.0**e * b * k_v ** (2.0 - e)
    a3 = a * upsilon * k_v ** (1.0 + e) + 2.0**e * b * upsilon * k_v ** (1.0 - e)
    Y = 2.0 * k_v**2 * math.sqrt(a * b) / (a * k_v ** (1.0 + e) + 2.0**e * b * k_v ** (1.0 - e))
    if upsilon < Y:
        disc = 4.0 * a1 * a2 - a3 * a3
        k1 = math.sqrt(disc / (4.0 * a1 * a1))
        k2 = (2.0 * a1 - a3) / math.sqrt(disc)
        T = mu / (a1 * k1) * (math.pi / 2.0 - math.atan(k2))
    else:
        T = mu * k / ((1.0 - k) * math.sqrt(a1 * a2))
    return RobustFixedTimeBound(upsilon, Y, T, math.sqrt(2.0 * lam_max), 2.0 * (upsilon / sigma_min) ** 2, a1, a2, a3)


class StatePredictorEstimator(RegressionFixedTimeEstimator):
    """"SP": law (3.35) on the state predictor (3.26)–(3.32) with the quadrotor's defaults (module docstring).

    ``settling_time_bound`` is (3.33) + T_w; ``error_bound`` the Corollary 3.2 bound η(t) (3.48);
    :meth:`robust_bound` Theorem 4.1's neighbourhood and time for a given Υ (gust case).
    """

    def __init__(
        self,
        spec: SafetySpec,
        a: float = 5.0,
        b: float = 5.0,
        mu: float = 5.0,
        k_e: float = 10.0,
        sigma_min: float = 0.19,
        gamma="auto",
        k_gamma: float = 2.0,
        theta0: Sequence[float] | None = None,
        project: bool = True,
        cap_error_bound: bool = True,
        warmup: float = 0.1,
    ) -> None:
        if theta0 is None:
            theta0 = np.zeros(spec.model.param_dim) if spec.model.has_regressor else None
        super().__init__(spec, "predictor", a, b, mu, sigma_min, k_e, gamma, k_gamma, theta0, project, cap_error_bound, warmup)
        self.name = "sp"

    def reset(self, t, x):
        super().reset(t, x)
        self._z = [float(v) for v in x]
        self._W = [[0.0] * self.p for _ in range(len(self._z))]
        self._gamma_list = self.gamma_diag.tolist()

    @property
    def predicted_state(self) -> np.ndarray:
        """z of (3.26)."""
        return np.array(self._z)

    @property
    def regressor_filter(self) -> np.ndarray:
        """W of (3.27), shape (n, p)."""
        return np.array(self._W)

    def update(self, m: Measurement) -> None:
        """One Euler step of (3.26), (3.27) and (3.35) with M = W, v = e = χ − z, on floats
        (the same arithmetic as the parent's array update; 150 000 steps per study run)."""
        model = self.spec.model
        x = m.x.tolist()
        u = m.u.tolist()
        W, z, p, n = self._W, self._z, self.p, len(self._z)
        if self.t0 + self.warmup <= m.t <= self.settling_time_bound and smallest_nonzero_singular_value(np.array(W)) < self.sigma_min:
            self._violate("sigma_min", m.t)
        e = [x[i] - z[i] for i in range(n)]
        ne = math.sqrt(sum(v * v for v in e))
        rate = [0.0] * p
        if ne > 0.0:
            ex = 2.0 / self.mu
            scale = self.a * ne**ex + self.b / ne**ex
            for i in range(n):
                if e[i] != 0.0:
                    Wi, ei = W[i], e[i]
                    for j in range(p):
                        rate[j] += Wi[j] * ei
            rate = [self._gamma_list[j] * scale * rate[j] for j in range(p)]
        f, g = model.evaluate(x)
        D = model.evaluate_regressor(x)
        theta = self._theta.tolist()
        dt, ke, m_u = m.dt, self.k_e, len(u)
        for i in range(n):
            zdot = f[i] + ke * e[i]
            gi = g[i]
            for k in range(m_u):
                if gi[k] != 0.0:
                    zdot += gi[k] * u[k]
            Di, Wi = D[i], W[i]
            for j in range(p):
                if Di[j] != 0.0 or Wi[j] != 0.0:
                    zdot += Di[j] * theta[j] + Wi[j] * rate[j]
                    Wi[j] += dt * (-ke * Wi[j] + Di[j])
            z[i] += dt * zdot
        self._advance(np.array(rate), dt)

    def robust_bound(self, upsilon: float, k: float = 0.5) -> RobustFixedTimeBound:
        """Theorem 4.1 at this estimator's gains for the disturbance bound Υ (time T excludes T_w)."""
        return robust_fixed_time_bound(self.a, self.b, self.mu, self.k_v, upsilon, float(np.max(self.gamma_diag)), self.sigma_min, k)


ERROR_BOUNDS = ("box", "none")


class FrozenEstimate(DiagonalGainEstimator):
    """No adaptation (Ċ_d = 0): θ̂ ≡ θ̂(0); η ≡ width of Θ (``"box"``) or ≡ 0 (``"none"``).

    With ``"box"`` and the robust-adaptive rows, the (3.53) worst case covers all of Θ and the
    barrier is shrunk by the constant ½ϑᵀΓ⁻¹ϑ: the thesis's 0-CW comparison (the same controller,
    Ĉ_d held at 0). Γ only sets that shrink (``"auto"``: the SP rule, k_Γ = 2).
    """

    name = "frozen"

    def __init__(self, spec: SafetySpec, gamma="auto", k_gamma: float = 2.0, theta0: Sequence[float] | None = None, error_bound: str = "box") -> None:
        if theta0 is None and spec.model.has_regressor:
            theta0 = np.zeros(spec.model.param_dim)
        super().__init__(spec, gamma, k_gamma, theta0)
        if error_bound not in ERROR_BOUNDS:
            raise ConfigError(f"error_bound must be one of {ERROR_BOUNDS}, got {error_bound!r}")
        self.bound_kind = error_bound
        width = float(np.max(self.upper - self.lower))
        self._eta = width if error_bound == "box" else 0.0

    def reset(self, t: float, x: np.ndarray) -> None:
        self._reset_gain(t, x)

    def update(self, measurement: Measurement) -> None:
        """Ċ_d = 0: nothing to do."""

    def error_bound(self, t: float) -> np.ndarray:
        return np.full(self.p, self._eta)

    def error_bound_rate(self, t: float) -> np.ndarray:
        return np.zeros(self.p)

    def error_bound_accel(self, t: float) -> np.ndarray:
        return np.zeros(self.p)
