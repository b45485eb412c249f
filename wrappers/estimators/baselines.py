"""Adaptation and identification laws of the Chapter 3 literature baselines (thesis Table 3.1).

The thesis cites the methods and reports their outcomes; the formulas and numbers below are those
of the author's comparison code (docs/sources.md §3.6), rewritten for the plant class (3.4)
ẋ = f + g u + Δ(x)θ*.

* :class:`CLFGradientAdaptation` — TAY [32] aCLF law θ̂̇ = Γ(∂V/∂x·Δ(x))ᵀ, the gradient that
  cancels ∂V/∂x·Δθ̃ in the derivative of V + ½θ̃ᵀΓ⁻¹θ̃.
* :class:`RaCBFAdaptation` — LOP [198] RaCBF law on the smallest shrunk barrier h_r, clipped to
  the admissible box; with ``smid`` it is LSM: set-membership identification shrinks the box.
* :class:`PiecewiseConstantDisturbanceEstimator` — ZHA [87]: an L1-style state predictor with a
  piecewise-constant disturbance estimate d̂ and its error bound γ(t).

Each exposes the same ``lower``/``upper`` box and ``gamma`` as the fixed-time estimators where it
has them, so :mod:`wrappers.cbf.robust_adaptive` conditions can use it.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from safe_envs.errors import ConfigError
from safe_envs.spec import SafetySpec
from wrappers.cbf.base import Measurement
from wrappers.estimators.base import Estimator, refreshes_step_floats
from wrappers.estimators.fixed_time import CriticallyDampedFilter, DiagonalGainEstimator, _theta_box


class _GainEstimator(DiagonalGainEstimator):
    """θ̂ ∈ ℝᵖ with a diagonal gain Γ and no error bound tighter than the box Θ."""

    def error_bound(self, t: float) -> np.ndarray:
        """|θ̃_i| ≤ θ_max,i − θ_min,i: θ̂ and θ* both lie in the box."""
        return self.upper - self.lower

    def error_bound_floats(self, t: float) -> tuple[list[float], list[float]]:
        lo, hi = self.box_floats()
        return list(map(float.__sub__, hi, lo)), [0.0] * self.p  # θ_max,i − θ_min,i


class CLFGradientAdaptation(_GainEstimator):
    """TAY [32]: the aCLF adaptation θ̂̇ = Γ·(∂V/∂x·Δ(x))ᵀ on the spec's goal Lyapunov function (Euler).

    Default Γ: the initial-state rule with k_Γ = 1 (docs/sources.md §3.6). θ̂ is not clipped (as in
    [32] and the author's code), so the reported error bound is infinite.
    """

    name = "acbf-clf-gradient"

    def __init__(self, spec, gamma="auto", k_gamma: float = 1.0, theta0=None) -> None:
        super().__init__(spec, gamma, k_gamma, theta0)
        if spec.lyapunov is None:
            raise ConfigError("the aCLF adaptation needs a goal Lyapunov function (spec.lyapunov)")

    @refreshes_step_floats
    def reset(self, t, x):
        self._reset_gain(t, x)

    @refreshes_step_floats
    def update(self, m: Measurement) -> None:
        V = self.spec.lyapunov
        c = V.grad(m.t, m.x) @ self.spec.model.regressor(m.x)
        self._theta = self._theta + m.dt * (self.gamma @ c)

    def error_bound(self, t: float) -> np.ndarray:
        return np.full(self.p, np.inf)

    def error_bound_floats(self, t: float) -> tuple[list[float], list[float]]:
        return [math.inf] * self.p, [0.0] * self.p


class RaCBFAdaptation(_GainEstimator):
    """LOP/LSM [198]: RaCBF adaptation with optional set-membership identification (SMID).

    Adaptation: θ̂̇ = −Γ(∂h_r/∂x·Δ(x))ᵀ for the currently smallest h_r = h − ½ϑᵀΓ⁻¹ϑ (the gradient
    cancelling ∂h/∂x·Δθ̃ in the derivative of h − ½θ̃ᵀΓ⁻¹θ̃ for the plant's +Δθ convention; the
    author's code writes +Γ for [198]'s −Δθ convention), then clipped to the current box.

    SMID (``smid={...}``, LSM): with the filters (3.18) (``k_e``) on x, φ = f + g u and Δ, every
    sample gives Φ_f θ* ∈ ẋ_f − φ_f ± D per axis; when Φ_f is invertible that is the box
    Φ_f⁻¹(ẋ_f − φ_f) ± |Φ_f⁻¹|·D·1 (the exact bounding box of the parallelogram). Once
    t > ``start_time`` the intersection of the last ``window`` samples replaces a component of
    [θ_min, θ_max] if it is non-empty, inside the old interval and at least D wide. A singular Φ_f
    (a rank-deficient Δ) cannot be inverted: such samples are counted in ``singular_samples`` and
    give no information. Defaults: D = 0.1/√2, window 100, start 0.05 s, k_e = 0.001.

    Filtering φ and Δ with the same (3.18) filter as x keeps Φ_fθ* = ẋ_f − φ_f exact (the author's
    code filters ẋ only, which adds a lag error of order k_e·ẍ to each sample).
    """

    name = "racbf-gradient"

    def __init__(self, spec, gamma="auto", k_gamma: float = 1.2, theta0=None, smid: dict | None = None) -> None:
        super().__init__(spec, gamma, k_gamma, theta0)
        self.smid = None
        if smid is not None:
            defaults = {"k_e": 0.001, "D": 0.1 / math.sqrt(2.0), "window": 100, "start_time": 0.05}
            unknown = set(smid) - set(defaults)
            if unknown:
                raise ConfigError(f"smid options are {sorted(defaults)}, got unknown {sorted(unknown)}")
            self.smid = {**defaults, **smid}
            if not (self.smid["D"] > 0 and int(self.smid["window"]) >= 1):
                raise ConfigError(f"smid needs D > 0 and window ≥ 1, got {self.smid}")
            self.name = "racbf-smid"
            self._filters = tuple(CriticallyDampedFilter(self.smid["k_e"]) for _ in range(3))

    @property
    def lower(self) -> np.ndarray:
        return self._lo

    @property
    def upper(self) -> np.ndarray:
        return self._hi

    def box_floats(self) -> tuple[list[float], list[float]]:
        return self._box_floats

    def fixed_box_floats(self) -> tuple[list[float], list[float]] | None:
        """Θ itself without SMID (reset restores it and nothing moves it); None with SMID."""
        return None if self.smid is not None else (self.theta_lower.tolist(), self.theta_upper.tolist())

    @refreshes_step_floats
    def reset(self, t, x):
        self._reset_gain(t, x)
        self._lo, self._hi = self.theta_lower.copy(), self.theta_upper.copy()
        self._box_floats = (self._lo.tolist(), self._hi.tolist())
        self.t0 = float(t)
        self.singular_samples = 0
        if self.smid is not None:
            n = self.spec.model.state_dim
            xf, phif, Phif = self._filters
            xf.reset(np.zeros(n))
            phif.reset(np.zeros(n))
            Phif.reset(np.zeros((n, self.p)))
            self._samples: deque = deque(maxlen=int(self.smid["window"]))

    @refreshes_step_floats
    def update(self, m: Measurement) -> None:
        model, spec = self.spec.model, self.spec
        # the smallest h_r = h − ½ϑᵀΓ⁻¹ϑ is the smallest h (same shrink for all), with ∂h_r/∂x = ∂h/∂x
        values = [float(c.value(m.t, m.x)) for c in spec.constraints]
        c = spec.constraints[int(np.argmin(values))]
        row = c.grad(m.t, m.x) @ model.regressor(m.x)
        theta = self._theta - m.dt * (self.gamma @ row)
        if self.smid is not None:
            self._identify(m)
        self._theta = np.clip(theta, self._lo, self._hi)

    def _identify(self, m: Measurement) -> None:
        model = self.spec.model
        xf, phif, Phif = self._filters
        xf.step(m.x, m.dt, (m.x_next - m.x) / m.dt)
        phif.step(model.f(m.x) + model.g(m.x) @ m.u, m.dt)
        Phif.step(model.regressor(m.x), m.dt)
        t = m.t + m.dt
        if t - self.t0 <= self.smid["start_time"]:
            return
        Phi = Phif.value
        if np.linalg.cond(Phi) > 1e8:
            self.singular_samples += 1
            return
        inv = np.linalg.inv(Phi)
        center = inv @ (xf.rate - phif.value)
        half = np.abs(inv) @ np.full(Phi.shape[0], self.smid["D"])
        self._samples.append((center - half, center + half))
        lows = np.max([s[0] for s in self._samples], axis=0)
        highs = np.min([s[1] for s in self._samples], axis=0)
        accept = (lows <= highs) & (lows >= self._lo) & (highs <= self._hi) & (highs - lows >= self.smid["D"])
        self._lo = np.where(accept, lows, self._lo)
        self._hi = np.where(accept, highs, self._hi)
        self._box_floats = (self._lo.tolist(), self._hi.tolist())


class PiecewiseConstantDisturbanceEstimator(Estimator):
    """ZHA [87]: piecewise-constant estimate d̂ of the whole disturbance d = Δ(x)θ* (not of θ).

        x̂̇ = f + g u + d̂ − a·x̃,  x̃ = x̂ − x,  x̂(0) = x(0)
        d̂(t) = −a/(e^{aT_s} − 1)·x̃(iT_s)  for t ∈ [iT_s, (i + 1)T_s)

    and the robust bound ‖d − d̂‖ ≤ γ(t) (docs/sources.md §3.6 constants, from [87]):
        D̄ = ‖(Σ_j|Δ_1j(x)|·θ̄, …)‖ (θ̄ = max|Θ|),  l_d = ξD̄/span,  l_t = ξD̄/horizon,  b_d = ξD̄,
        θ_z = l_d·span + b_d,  φ = ‖ū‖ + θ_z,  η_z = l_t + l_d·φ,
        γ = θ_z for t < T_s,  else  2√η_z·η_z·T_s + √n(1 − e^{−aT_s})·θ_z.
    Defaults a = 1, T_s = 0.001 s, ξ = 2, span = 10, horizon = 4 s. The author's code resamples
    on ``t % T_s != 0`` (almost every step, an inverted test); this one resamples every T_s.
    """

    name = "l1-piecewise-constant"

    def __init__(self, spec: SafetySpec, a: float = 1.0, sample_time: float = 0.001, xi: float = 2.0, span: float = 10.0, horizon: float = 4.0) -> None:
        if not (a > 0 and sample_time > 0 and xi > 0 and span > 0 and horizon > 0):
            raise ConfigError("ZHA needs a, sample_time, xi, span, horizon > 0")
        self.spec = spec
        self.theta_lower, self.theta_upper = _theta_box(spec)
        self.a, self.sample_time, self.xi, self.span, self.horizon = float(a), float(sample_time), float(xi), float(span), float(horizon)
        self.theta_abs_max = float(np.max(np.maximum(np.abs(self.theta_lower), np.abs(self.theta_upper))))
        self.u_norm = float(np.linalg.norm(np.maximum(np.abs(spec.input_bounds.lower), np.abs(spec.input_bounds.upper))))
        # the factor √n(1 − e^{−aT_s}) of γ's second term, as the formula evaluates it
        self._sampling_factor = math.sqrt(spec.model.state_dim) * (1.0 - math.exp(-self.a * self.sample_time))
        self.d_hat: np.ndarray | None = None
        #: (t₀, d̂ as floats): what :meth:`step_floats` returns, rebuilt where t₀ or d̂ change; None before reset
        self._step_floats: tuple[float, ...] | None = None

    @property
    def theta_hat(self) -> np.ndarray:
        raise ConfigError("ZHA estimates the disturbance d(x) = Δ(x)θ* directly (d_hat), not θ")

    def error_bound(self, t: float) -> np.ndarray:
        raise ConfigError("ZHA bounds the disturbance error ‖d − d̂‖ (disturbance_bound), not θ̃")

    def error_bound_rate(self, t: float) -> np.ndarray:
        raise ConfigError("ZHA bounds the disturbance error ‖d − d̂‖ (disturbance_bound), not θ̃")

    def reset(self, t, x):
        n = self.spec.model.state_dim
        self.x_hat = np.array(x, dtype=float)
        self.d_hat = np.zeros(n)
        self.t0 = float(t)
        self._next_sample = self.t0 + self.sample_time
        self._step_floats = (self.t0, *self.d_hat.tolist())

    def update(self, m: Measurement) -> None:
        model = self.spec.model
        x_err = self.x_hat - m.x
        self.x_hat = self.x_hat + m.dt * (model.f(m.x) + model.g(m.x) @ m.u + self.d_hat - self.a * x_err)
        t = m.t + m.dt
        if t >= self._next_sample - 1e-12:
            self.d_hat = -self.a / math.expm1(self.a * self.sample_time) * (self.x_hat - m.x_next)
            self._next_sample += self.sample_time
            # d̂ changes only here, once per T_s (every 10th step at T_s = 10Δt): its floats with it
            self._step_floats = (self.t0, *self.d_hat.tolist())

    def step_floats(self) -> tuple[float, ...]:
        """(t₀, d̂₁, …, d̂ₙ) on floats, the per-step state the compiled filter step reads (one call; see
        :class:`~wrappers.cbf.baselines.DisturbanceTerm`). A snapshot taken where :meth:`reset` and
        :meth:`update` set t₀ and d̂, so the compiled step reads it only from an estimator whose class
        defines those two with this method (:func:`~safe_envs.expressions.publishes`)."""
        floats = self._step_floats
        if floats is None:
            raise RuntimeError(f"{self.name}: call reset() before reading the step floats")
        return floats

    def disturbance_bound(self, t: float, x: np.ndarray) -> float:
        """γ(t) with the disturbance magnitude D̄ evaluated at the current x."""
        return self.bound_from_magnitude(t, self.disturbance_magnitude(x))

    def disturbance_magnitude(self, x: np.ndarray) -> float:
        """D̄(x) = ‖(Σ_j|Δ_ij(x)|·θ̄)_i‖ (class docstring); :class:`~wrappers.cbf.baselines.DisturbanceTerm`
        writes the same operations as source for the compiled step."""
        Delta = self.spec.model.regressor(x)
        return float(np.linalg.norm(np.sum(np.abs(Delta), axis=-1) * self.theta_abs_max))

    def bound_from_magnitude(self, t: float, d_max: float) -> float:
        """γ(t) from the disturbance magnitude D̄ (class docstring), on floats."""
        l_d = d_max / self.span * self.xi
        l_t = d_max / self.horizon * self.xi
        theta_z = l_d * self.span + self.xi * d_max
        eta = l_t + l_d * (self.u_norm + theta_z)
        if t - self.t0 < self.sample_time:
            return theta_z
        return 2.0 * math.sqrt(eta) * eta * self.sample_time + self._sampling_factor * theta_z

    def bound_expression(self, t: str, t0: str, d_max: str, code) -> str:
        """γ of :meth:`bound_from_magnitude` as source on the step's variables ``t``, ``t0`` (t₀) and
        ``d_max`` (D̄): the same float operations in the same order, its constants as literals, the
        intermediate values once per step."""
        c = code.constant
        l_d = code.once(("zha-l_d", id(self)), f"{d_max} / {c(self.span)} * {c(self.xi)}")
        l_t = code.once(("zha-l_t", id(self)), f"{d_max} / {c(self.horizon)} * {c(self.xi)}")
        theta_z = code.once(("zha-theta_z", id(self)), f"{l_d} * {c(self.span)} + {c(self.xi)} * {d_max}")
        eta = code.once(("zha-eta", id(self)), f"{l_t} + {l_d} * ({c(self.u_norm)} + {theta_z})")
        sampled = f"2.0 * math.sqrt({eta}) * {eta} * {c(self.sample_time)} + {c(self._sampling_factor)} * {theta_z}"
        return f"({theta_z} if {t} - {t0} < {c(self.sample_time)} else {sampled})"
