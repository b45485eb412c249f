"""Conditions of the Chapter 3 literature baselines that are not the robust-adaptive CBF itself
(the formulas of the author's comparison code, SCENARIOS.md §3.6; LOP and LSM are
:class:`~wrappers.cbf.robust_adaptive.RobustAdaptiveCBF` rows with a box-valued estimator).

* :class:`AdaptiveBarrierCBF` — TAY [32] aCBF on the saturated barrier
      h_a = α_a² − (h − α_a)² for h < α_a, else α_a²   (∂h_a/∂x = 2(α_a − h)·∂h/∂x, or 0)
  with the row ∂h_a/∂x·(f + g u) + φ ≥ 0 (no class-K term), φ the parameter treatment of
  ∂h_a/∂x·Δ(x) (the code's worst case over Θ).
* :class:`DisturbanceRobustCBF` / :class:`DisturbanceRobustCLF` — ZHA [87] rows with the
  disturbance estimate d̂ and its bound γ(t):
      L_f h + L_g h·u + ∂h/∂x·d̂ − ‖∂h/∂x‖γ ≥ −δ_i h,   δ_i ≥ δ_min              (barrier)
      L_f V + L_g V·u + ∂V/∂x·d̂ ± ‖∂V/∂x‖γ ≤ δ₀ − c₁V^{1−1/μ} − c₂V^{1+1/μ}     (goal)
  The robust CLF adds +‖∂V/∂x‖γ (the worst case); ``clf_sign="code"`` subtracts it, as the
  author's code does (which relaxes the CLF instead).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from safe_envs.errors import ConfigError
from wrappers.cbf.base import Condition, ConditionRows, DecisionVariable, StepContext
from wrappers.cbf.uncertainty import ParameterTreatment


def _bind(spec, names):
    names = spec.names if names is None else tuple(names)
    constraints = tuple(spec.constraint(n) for n in names)
    if not constraints:
        raise ConfigError("the condition needs at least one constraint")
    return constraints


class AdaptiveBarrierCBF(Condition):
    """TAY's aCBF rows on h_a (see the module docstring); α_a = 1.3 (SCENARIOS.md §3.6)."""

    name = "acbf"

    def __init__(self, parameters: ParameterTreatment, constraint_names: Sequence[str] | None = None, alpha_a: float = 1.3) -> None:
        if not alpha_a > 0:
            raise ConfigError(f"aCBF saturation level α_a must be positive, got {alpha_a}")
        self.parameters = parameters
        self.constraint_names = constraint_names
        self.alpha_a = float(alpha_a)

    def bind(self, spec):
        if not spec.model.has_regressor:
            raise ConfigError("the aCBF (TAY) treats parametric uncertainty Δ(x)θ; the model has no regressor")
        self._constraints = _bind(spec, self.constraint_names)

    def barrier(self, h):
        """h_a(h) and ∂h_a/∂h."""
        a = self.alpha_a
        h = np.asarray(h, float)
        below = h < a
        return np.where(below, a * a - (h - a) ** 2, a * a), np.where(below, 2.0 * (a - h), 0.0)

    def rows(self, ctx: StepContext) -> ConditionRows:
        Delta = ctx.spec.model.regressor(ctx.x)
        k = len(self._constraints)
        lg, b, vals = np.empty((k, ctx.g.shape[-1])), np.empty(k), np.empty(k)
        for i, c in enumerate(self._constraints):
            h = float(c.value(ctx.t, ctx.x))
            ha, slope = self.barrier(h)
            grad = float(slope) * c.grad(ctx.t, ctx.x)
            dt_term = float(slope) * c.time_derivative(ctx.t, ctx.x) if c.time_varying else 0.0
            lg[i] = grad @ ctx.g
            b[i] = -(grad @ ctx.f + dt_term + self.parameters.term(ctx, grad @ Delta, lower=True))
            vals[i] = ha
        return ConditionRows(lg, np.zeros((k, 0)), b, tuple(f"{self.name}:{c.name}" for c in self._constraints), vals)


class DisturbanceRobustCBF(Condition):
    """ZHA's relaxed robust barrier rows with d̂ and γ(t) (module docstring)."""

    name = "arcbf"

    def __init__(self, estimator, constraint_names: Sequence[str] | None = None, delta_min: float = 1.0, weight: float = 10.0) -> None:
        if not weight > 0:
            raise ConfigError(f"relaxation weight must be positive, got {weight}")
        self.estimator = estimator
        self.constraint_names = constraint_names
        self.delta_min, self.weight = float(delta_min), float(weight)

    def bind(self, spec):
        self._constraints = _bind(spec, self.constraint_names)

    def extra_variables(self):
        return tuple(DecisionVariable(f"delta:{c.name}", lower=self.delta_min, upper=np.inf, weight=self.weight) for c in self._constraints)

    def rows(self, ctx: StepContext) -> ConditionRows:
        est = self.estimator
        gam = est.disturbance_bound(ctx.t, ctx.x)
        k = len(self._constraints)
        lg, drift, h = np.empty((k, ctx.g.shape[-1])), np.empty(k), np.empty(k)
        for i, c in enumerate(self._constraints):
            grad = c.grad(ctx.t, ctx.x)
            h[i] = c.value(ctx.t, ctx.x)
            dt_term = c.time_derivative(ctx.t, ctx.x) if c.time_varying else 0.0
            drift[i] = grad @ ctx.f + dt_term + grad @ est.d_hat - np.linalg.norm(grad) * gam
            lg[i] = grad @ ctx.g
        return ConditionRows(lg, np.diag(h), -drift, tuple(f"{self.name}:{c.name}" for c in self._constraints), h)


class DisturbanceRobustCLF(Condition):
    """ZHA's FxT-CLF row (3.60d) with d̂ and ±‖∂V/∂x‖γ (module docstring); c₁ = c₂ = πμ/(2T)."""

    name = "clf"
    safety_critical = False

    def __init__(self, estimator, settling_time: float = 4.0, mu: float = 5.0, weight: float = 100.0, clf_sign: str = "robust") -> None:
        if not (settling_time > 0 and mu > 1 and weight > 0):
            raise ConfigError(f"FxT-CLF needs T > 0, μ > 1, weight > 0; got T={settling_time}, μ={mu}, weight={weight}")
        if clf_sign not in ("robust", "code"):
            raise ConfigError(f"clf_sign must be 'robust' or 'code', got {clf_sign!r}")
        self.estimator = estimator
        self.c = math.pi * mu / (2.0 * settling_time)
        self.mu = float(mu)
        self.weight = float(weight)
        self.sign = 1.0 if clf_sign == "robust" else -1.0

    def bind(self, spec):
        if spec.lyapunov is None:
            raise ConfigError("the FxT-CLF row needs a goal Lyapunov function (spec.lyapunov)")
        self._V = spec.lyapunov

    def extra_variables(self):
        return (DecisionVariable("delta0:clf", lower=0.0, upper=np.inf, weight=self.weight),)

    def rows(self, ctx: StepContext) -> ConditionRows:
        est, V_fn = self.estimator, self._V
        V = float(V_fn.value(ctx.t, ctx.x))
        grad = V_fn.grad(ctx.t, ctx.x)
        gam = est.disturbance_bound(ctx.t, ctx.x)
        dt_term = V_fn.time_derivative(ctx.t, ctx.x) if V_fn.time_varying else 0.0
        drift = grad @ ctx.f + dt_term + grad @ est.d_hat + self.sign * np.linalg.norm(grad) * gam
        Vp = max(V, 0.0)
        rate = self.c * (Vp ** (1.0 - 1.0 / self.mu) + Vp ** (1.0 + 1.0 / self.mu))
        return ConditionRows(-(grad @ ctx.g)[None, :], np.ones((1, 1)), np.array([drift + rate]), (f"{self.name}:{V_fn.name}",), np.array([V]))
