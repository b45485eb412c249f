"""The state-predictor FxT estimator "SP" of the quadrotor study (thesis §3.2.2.2, §3.4.2.2),
its settling-time bounds (3.33) and Theorem 4.1 (4.16)–(4.21), and the frozen estimate of "0-CW".

* :class:`StatePredictorEstimator` — law (3.35) on the state predictor (3.26)–(3.32):
      ż = f + g u + Δĉ + k_e e + WĊ_d,  Ẇ = −k_eW + Δ,  e = χ − z,  Ċ_d = ΓWᵀe(a‖e‖^{2/μ} + b‖e‖^{−2/μ})
  with the quadrotor's gains a = b = μ = 5, k_e = 10 (§3.4.2.2), Γ = k_Γ c²/(2 min_i h_i(χ₀))·I with
  k_Γ = 2 (= 63.16·I at χ₀ = 0, the λ_min(Γ) of §4.4.1), σ̲(M) ≥ 0.19 after T_w (§4.4.1) and the
  warm-up T_w = 0.1 s added to (3.33) (§3.4.2.2, Remark 3.5). It is
  :class:`~wrappers.estimators.fixed_time.RegressionFixedTimeEstimator` with scheme "predictor"
  and these defaults, with its update on floats, the error bound η(t) of Corollary 3.2 (3.48)
  (``error_bound="continuous"``, the thesis's; ``"sampled"`` is the project's bound for the
  Euler-stepped loop) and :meth:`StatePredictorEstimator.robust_bound` (Theorem 4.1, computed by
  :func:`~wrappers.estimators.robust_fixed_time.robust_fxts_bounds`).
* :class:`FrozenEstimate` — no adaptation (Ċ_d = 0, the thesis's "0-CW"): Ĉ_d stays at θ̂(0) and
  the error bound stays at its initial value (the width of Θ, ``error_bound="box"``) or at 0
  (``"none"``: a purely robust filter that treats the uncertainty only through its parameter
  treatment, e.g. the worst case over Θ of ``robust-cbf``).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from safe_envs.errors import ConfigError
from safe_envs.spec import SafetySpec
from wrappers.cbf.base import Measurement
from wrappers.estimators.base import refreshes_step_floats
from wrappers.estimators.fixed_time import DiagonalGainEstimator, RegressionFixedTimeEstimator, smallest_nonzero_singular_value
from wrappers.estimators.robust_fixed_time import RobustFxTSBounds, robust_fxts_bounds


class StatePredictorEstimator(RegressionFixedTimeEstimator):
    """"SP": law (3.35) on the state predictor (3.26)–(3.32) with the quadrotor's defaults (module docstring).

    ``settling_time_bound`` is (3.33) + T_w; ``error_bound`` the Corollary 3.2 bound η(t) (3.48) by
    default (``error_bound="sampled"``: the parent's sampled bound); :meth:`robust_bound` Theorem
    4.1's neighbourhood and time for a given Υ (gust case). The predictor's z and W live on floats:
    read them as :attr:`predicted_state` and :attr:`regressor_filter` (the parent's array
    attributes ``z``, ``W`` keep their reset values).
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
        error_bound: str = "continuous",
    ) -> None:
        if theta0 is None:
            theta0 = np.zeros(spec.model.param_dim) if spec.model.has_regressor else None
        super().__init__(spec, "predictor", a, b, mu, sigma_min, k_e, gamma, k_gamma, theta0, project, cap_error_bound, warmup, error_bound)
        self.name = "sp"

    @refreshes_step_floats
    def reset(self, t, x):
        super().reset(t, x)
        self._z = [float(v) for v in x]
        self._W = [[0.0] * self.p for _ in range(len(self._z))]
        self._gamma_list = self.gamma_diag.tolist()
        self._lower, self._upper = self.lower.tolist(), self.upper.tolist()
        if self.error_bound_kind != "sampled":
            self._sampled = None  # only the sampled bound needs the per-step SVD of its recursion
        #: the σ̲(M) premise is checked on [t₀ + T_w, T]; T (3.33) + T_w is fixed once Γ is
        self._check_until = self.settling_time_bound

    @property
    def predicted_state(self) -> np.ndarray:
        """z of (3.26)."""
        return np.array(self._z)

    @property
    def regressor_filter(self) -> np.ndarray:
        """W of (3.27), shape (n, p)."""
        return np.array(self._W)

    @refreshes_step_floats
    def update(self, m: Measurement) -> None:
        """One Euler step of (3.35), (3.27), (3.26) with M = W, v = e = χ − z, on floats, in the
        order of the parent's array update (it runs 150 000 times per study run):

            θ̂⁺ = P_Θ(θ̂ + Δt·(ΓWᵀe)·s),  s = a‖e‖^{2/μ} + b‖e‖^{−2/μ}                   (3.35)
            W⁺ = W + Δt(−k_eW + Δ(χ))                                                   (3.27)
            z⁺ = z + Δt(f + g u + Δ(χ)θ̂ + k_e e) + W⁺(θ̂⁺ − θ̂)                          (3.26)

        (z is fed the increment θ̂ actually made, after the projection, so that e = Wθ̃ holds at
        every sample when the plant is Euler-stepped: the premise of the sampled bound.)"""
        model = self.spec.model
        x = m.x.tolist()
        u = m.u.tolist()
        W, z, p, n = self._W, self._z, self.p, len(self._z)
        if self.t0 + self.warmup <= m.t <= self._check_until and smallest_nonzero_singular_value(np.array(W)) < self.sigma_min:
            self._violate("sigma_min", m.t)
        e = [x[i] - z[i] for i in range(n)]
        ne = math.sqrt(sum(v * v for v in e))
        wte = [0.0] * p
        s = 0.0
        if ne > 0.0:
            ex = 2.0 / self.mu
            s = self.a * ne**ex + self.b / ne**ex
            for i in range(n):
                ei = e[i]
                if ei != 0.0:
                    Wi = W[i]
                    for j in range(p):
                        wte[j] += Wi[j] * ei
        gam, dt = self._gamma_list, m.dt
        theta_dot = [gam[j] * wte[j] * s for j in range(p)]
        before = self._theta.tolist()
        unclipped = [before[j] + dt * theta_dot[j] for j in range(p)]
        after = [min(max(unclipped[j], self._lower[j]), self._upper[j]) for j in range(p)] if self.project else unclipped
        if self._sampled is not None:
            self._sampled.advance(np.array(W), dt * s, np.array(e), projected=after != unclipped)
        step = [after[j] - before[j] for j in range(p)]
        f, g = model.evaluate(x)
        D = model.evaluate_regressor(x)
        ke, m_u = self.k_e, len(u)
        for i in range(n):
            drift = f[i]
            gi = g[i]
            for k in range(m_u):
                if gi[k] != 0.0:
                    drift += gi[k] * u[k]
            Di, Wi = D[i], W[i]
            corr = 0.0
            for j in range(p):
                if Di[j] != 0.0 or Wi[j] != 0.0:
                    drift += Di[j] * before[j]
                    Wi[j] += dt * (-ke * Wi[j] + Di[j])
                    corr += Wi[j] * step[j]
            z[i] = (z[i] + dt * (drift + ke * e[i])) + corr
        self._theta = np.array(after)

    def robust_bound(self, upsilon: float, k: float = 0.5) -> RobustFxTSBounds:
        """Theorem 4.1 at this estimator's gains for the disturbance bound Υ (its time T excludes T_w);
        k_V with λ_min(Γ), as :attr:`k_v`."""
        gam = self.gamma_diag
        return robust_fxts_bounds(self.a, self.b, self.mu, self.sigma_min, float(np.max(gam)), upsilon, k, gamma_min=float(np.min(gam)))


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

    @refreshes_step_floats
    def reset(self, t: float, x: np.ndarray) -> None:
        self._reset_gain(t, x)

    @refreshes_step_floats
    def update(self, measurement: Measurement) -> None:
        """Ċ_d = 0: nothing to do."""

    def error_bound(self, t: float) -> np.ndarray:
        return np.full(self.p, self._eta)

    def error_bound_rate(self, t: float) -> np.ndarray:
        return np.zeros(self.p)

    def error_bound_accel(self, t: float) -> np.ndarray:
        return np.zeros(self.p)

    def error_bound_floats(self, t: float) -> tuple[list[float], list[float]]:
        return [self._eta] * self.p, [0.0] * self.p

    def error_bound_accel_floats(self, t: float) -> list[float]:
        return [0.0] * self.p

    def fixed_error_bound_floats(self) -> tuple[list[float], list[float], list[float]]:
        """η, η̇ = η̈ = 0 never move (``"none"``: η ≡ 0, the shrink of ``robust-cbf`` vanishes)."""
        return [self._eta] * self.p, [0.0] * self.p, [0.0] * self.p
