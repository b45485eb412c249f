"""Batched forms of the Chapter 3 literature baselines' rows (:mod:`wrappers.cbf.baselines`, formulas of the
author's comparison code, docs/sources.md §3.6) for every sub-env of a native vector env:

* :class:`BatchedAdaptiveBarrierCBF` — TAY [32] aCBF on h_a = α_a² − (h − α_a)² (h < α_a, else α_a²):
      ∂h_a/∂x·(f + g u) + ∂h_a/∂t + φ(∂h_a/∂x·Δ) ≥ 0,   ∂h_a/∂x = 2(α_a − h)·∂h/∂x (or 0)
* :class:`BatchedDisturbanceRobustCBF` — ZHA [87]:
      L_f h + L_g h·u + ∂h/∂x·d̂ − ‖∂h/∂x‖γ ≥ −δ_i h,   δ_i ≥ δ_min,  cost ½p·δ_i²
* :class:`BatchedDisturbanceRobustCLF` — ZHA's FxT-CLF row (3.60d) with d̂ and ±‖∂V/∂x‖γ:
      −L_g V·u + δ₀ ≥ L_f V + ∂V/∂x·d̂ ± ‖∂V/∂x‖γ + c(V₊^{1−1/μ} + V₊^{1+1/μ})

Each is built from the plan's single condition (``from_single``: its options) and reads the batched
estimator that replaces the single one. TAY's softened input bounds (``input_relaxation``, the author's
code) have no batched form.
"""

from __future__ import annotations

import numpy as np

from safe_envs.errors import ConfigError
from wrappers.cbf.base import DecisionVariable
from wrappers.cbf.baselines import (
    AdaptiveBarrierCBF,
    DisturbanceRobustCBF,
    DisturbanceRobustCLF,
)
from wrappers.cbf.zeroing_batched import contract


def _constraints(spec, names):
    names = spec.names if names is None else tuple(names)
    constraints = tuple(spec.constraint(n) for n in names)
    if not constraints:
        raise ConfigError("the condition needs at least one constraint")
    return constraints


class BatchedAdaptiveBarrierCBF:
    """The rows of :class:`~wrappers.cbf.baselines.AdaptiveBarrierCBF` for every sub-env (stateless)."""

    def __init__(self, single: AdaptiveBarrierCBF, parameters) -> None:
        self.name = single.name
        self.constraint_names = single.constraint_names
        self.alpha_a = single.alpha_a
        self.parameters = parameters

    def bind(self, spec, num_envs: int) -> None:
        self._constraints = _constraints(spec, self.constraint_names)
        self.model = spec.model
        self.labels = tuple(f"{self.name}:{c.name}" for c in self._constraints)

    def reset(self, mask, t, x) -> None:
        """Stateless."""

    def observe(self, stepped, dt, u) -> None:
        """Stateless."""

    def row(self, t: np.ndarray, x: np.ndarray, f: np.ndarray, g: np.ndarray):
        """(a (N, k, m), b (N, k), h_a (N, k))."""
        a = self.alpha_a
        Delta = self.model.regressor(x)
        grads, drift, values = [], [], []
        for c in self._constraints:
            h = np.asarray(c.value(t, x), dtype=float)
            below = h < a
            slope = np.where(below, 2.0 * (a - h), 0.0)
            grad = slope[:, None] * c.grad(t, x)
            dh = np.einsum("nj,nj->n", grad, f) + (slope * c.time_derivative(t, x) if c.time_varying else 0.0)
            grads.append(grad)
            drift.append(dh)
            values.append(np.where(below, a * a - (h - a) ** 2, a * a))
        grads = np.stack(grads, axis=1)
        drift = np.stack(drift, axis=1) + self.parameters.terms(t, contract(grads, Delta), lower=True)
        return contract(grads, g), -drift, np.stack(values, axis=1)


class BatchedDisturbanceRobustCBF:
    """The relaxed rows of :class:`~wrappers.cbf.baselines.DisturbanceRobustCBF` for every sub-env."""

    def __init__(self, single: DisturbanceRobustCBF, estimator) -> None:
        self.name = single.name
        self.constraint_names = single.constraint_names
        self.delta_min, self.weight = single.delta_min, single.weight
        self.estimator = estimator

    def bind(self, spec, num_envs: int) -> None:
        self._constraints = _constraints(spec, self.constraint_names)
        self.labels = tuple(f"{self.name}:{c.name}" for c in self._constraints)

    def extra_variables(self) -> tuple[DecisionVariable, ...]:
        return tuple(DecisionVariable(f"delta:{c.name}", lower=self.delta_min, upper=np.inf, weight=self.weight) for c in self._constraints)

    def reset(self, mask, t, x) -> None:
        """Stateless (the estimator holds d̂)."""

    def observe(self, stepped, dt, u) -> None:
        """Stateless."""

    def row(self, t: np.ndarray, x: np.ndarray, f: np.ndarray, g: np.ndarray):
        """(a_u (N, k, m), a_z = diag(h), b (N, k), h (N, k))."""
        est = self.estimator
        gam = est.disturbance_bound(t, x)
        grads = np.stack([c.grad(t, x) for c in self._constraints], axis=1)
        h = np.stack([np.asarray(c.value(t, x), dtype=float) for c in self._constraints], axis=1)
        drift = np.einsum("nkj,nj->nk", grads, f)
        if any(c.time_varying for c in self._constraints):
            drift = drift + np.stack([c.time_derivative(t, x) if c.time_varying else np.zeros(len(x)) for c in self._constraints], axis=1)
        drift = drift + np.einsum("nkj,nj->nk", grads, est.d_hat) - np.sqrt(np.sum(grads * grads, axis=2)) * gam[:, None]
        k = h.shape[1]
        a_z = np.zeros(h.shape + (k,))
        a_z[:, np.arange(k), np.arange(k)] = h
        return contract(grads, g), a_z, -drift, h


class BatchedDisturbanceRobustCLF:
    """The row of :class:`~wrappers.cbf.baselines.DisturbanceRobustCLF` for every sub-env (not safety-critical)."""

    safety_critical = False

    def __init__(self, single: DisturbanceRobustCLF, estimator) -> None:
        self.name = single.name
        self.c, self.mu, self.weight, self.sign = single.c, single.mu, single.weight, single.sign
        self.estimator = estimator

    def bind(self, spec, num_envs: int) -> None:
        if spec.lyapunov is None:
            raise ConfigError("the FxT-CLF row needs a goal Lyapunov function (spec.lyapunov)")
        self._V = spec.lyapunov
        self.labels = (f"{self.name}:{self._V.name}",)

    def extra_variables(self) -> tuple[DecisionVariable, ...]:
        return (DecisionVariable("delta0:clf", lower=0.0, upper=np.inf, weight=self.weight),)

    def reset(self, mask, t, x) -> None:
        """Stateless."""

    def observe(self, stepped, dt, u) -> None:
        """Stateless."""

    def row(self, t: np.ndarray, x: np.ndarray, f: np.ndarray, g: np.ndarray):
        """(a_u (N, 1, m), a_z (N, 1, 1) = 1, b (N, 1), V (N, 1))."""
        est, V_fn = self.estimator, self._V
        V = np.asarray(V_fn.value(t, x), dtype=float)
        grad = V_fn.grad(t, x)
        drift = np.einsum("nj,nj->n", grad, f)
        if V_fn.time_varying:
            drift = drift + V_fn.time_derivative(t, x)
        gam = est.disturbance_bound(t, x)
        drift = drift + np.einsum("nj,nj->n", grad, est.d_hat) + self.sign * np.sqrt(np.sum(grad * grad, axis=1)) * gam
        Vp = np.maximum(V, 0.0)
        rate = self.c * (Vp ** (1.0 - 1.0 / self.mu) + Vp ** (1.0 + 1.0 / self.mu))  # ZhaRate
        a_u = -contract(grad[:, None, :], g)
        return a_u, np.ones((len(x), 1, 1)), (drift + rate)[:, None], V[:, None]
