"""Batched form of the robust-adaptive CBF condition (thesis Theorem 3.5, (3.51)) and of the estimator-based
parameter treatments, for every sub-env of a native vector env.

With a batched estimator giving θ̂ (N, p), Γ (N, p) and η(t) (N, p) per sub-env (the batched forms of
:mod:`wrappers.estimators.fixed_time_batched`), for every constraint h_i (relative degree 1) and sub-env
the row of :class:`wrappers.cbf.robust_adaptive.RobustAdaptiveCBF`:

    h_r = h − ½ηᵀΓ⁻¹η                                                                    (3.10) with ϑ → η(t)
    ∂h/∂t + L_f h + ν(θ̂) − ηᵀΓ⁻¹η̇ + L_g h·u ≥ −α(h_r)                                   (3.51)
    ν(θ̂) = Σ_i min{C_i·P_Θ(θ̂_i − η_i), C_i·P_Θ(θ̂_i + η_i)},  C = ∂h/∂x·Δ(x)              (3.53)

or relaxed as in the §3.4.1 QP (3.60e), … ≥ −δ_i·h_r with δ_i ≥ δ_min and cost ½·p·δ_i². The FxT-CLF row
(3.60d) takes the same error box at its worst (the max) through :class:`BatchedErrorBoxParameters`.

Built from the single condition and treatment of the plan, with the single condition's options (also from
``sp-cbf``'s :class:`~wrappers.cbf.relaxed_first_order.RelaxedFirstOrderCBF`, the same relaxed row); the
Remark 3.7 rows for relative-degree-2 constraints and the disturbance term of (4.30) have no batched form
here (ConfigError: the scenarios with native vector envs have relative-degree-1 constraints; ``high_order``
gains change nothing on those, as in the single condition).
"""

from __future__ import annotations

import numpy as np

from safe_envs.errors import ConfigError
from wrappers.cbf.base import DecisionVariable
from wrappers.cbf.relaxed_first_order import RelaxedFirstOrderCBF
from wrappers.cbf.robust_adaptive import (
    ErrorBoxParameters,
    EstimatedParameters,
    RobustAdaptiveCBF,
)
from wrappers.cbf.zeroing_batched import contract
from wrappers.estimators.fixed_time import AssumptionError


def batched_error_box(estimator, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """[P_Θ(θ̂ − η), P_Θ(θ̂ + η)] of (3.53) per sub-env, each (N, p), on the estimator's current box Θ."""
    lo, hi = estimator.lower, estimator.upper
    theta, eta = estimator.theta, estimator.error_bound(t)
    return np.minimum(np.maximum(theta - eta, lo), hi), np.minimum(np.maximum(theta + eta, lo), hi)


class BatchedErrorBoxParameters:
    """ν of (3.53) per sub-env: the worst case of C·θ over the estimate's box (min for a barrier, max for a
    CLF) — :class:`~wrappers.cbf.robust_adaptive.ErrorBoxParameters` on a batched estimator. ``terms`` takes
    the sub-envs' times t (N,) where the single treatment takes its step context."""

    def __init__(self, estimator) -> None:
        self.estimator = estimator

    def terms(self, t: np.ndarray, C: np.ndarray, lower: bool) -> np.ndarray:
        """C (N, k, p) → (N, k)."""
        a, b = batched_error_box(self.estimator, t)
        ca, cb = C * a[:, None, :], C * b[:, None, :]
        return (np.minimum(ca, cb) if lower else np.maximum(ca, cb)).sum(axis=-1)


class BatchedEstimatedParameters:
    """Certainty equivalence C·θ̂ per sub-env (:class:`~wrappers.cbf.robust_adaptive.EstimatedParameters`)."""

    def __init__(self, estimator) -> None:
        self.estimator = estimator

    def terms(self, t: np.ndarray, C: np.ndarray, lower: bool) -> np.ndarray:
        return contract(C, self.estimator.theta[:, :, None])[:, :, 0]


def batched_treatment(treatment, estimators: dict):
    """The batched form of a single estimator-based treatment, on the batched estimator that replaces its
    estimator (``estimators``: id(single estimator) → batched estimator); other treatments (known θ̂, the
    worst case over Θ) are already batched and come back unchanged."""
    if isinstance(treatment, (ErrorBoxParameters, EstimatedParameters)):
        batched = estimators.get(id(treatment.estimator))
        if batched is None:
            raise ConfigError(f"{treatment!r}: its estimator is not one of the plan's estimators, so it has no batched form")
        return (BatchedErrorBoxParameters if isinstance(treatment, ErrorBoxParameters) else BatchedEstimatedParameters)(batched)
    return treatment


class BatchedRobustAdaptiveCBF:
    """The rows (3.51) (or their relaxed form (3.60e)) of :class:`~wrappers.cbf.robust_adaptive.RobustAdaptiveCBF`
    for every sub-env, on a batched estimator. Stateful only through the estimator (the filter resets and
    updates it); ``reset`` checks the premise x₀ ∈ S_r (3.9) of every resetting sub-env, as the single condition."""

    def __init__(self, single: RobustAdaptiveCBF, estimator, parameters) -> None:
        if single.disturbance_bound is not None:
            raise ConfigError("the robust-adaptive CBF with a disturbance bound (4.30) has no batched form")
        self.name = single.name
        self.constraint_names = single.constraint_names
        self.alpha = single.alpha
        self.relaxed = single.relaxed
        if self.relaxed:
            self.delta_min, self.weight = single.delta_min, single.weight
        self.estimator = estimator
        self.parameters = parameters

    @classmethod
    def from_relaxed_first_order(cls, single: RelaxedFirstOrderCBF, estimator, parameters) -> BatchedRobustAdaptiveCBF:
        """The rows (3.62c–d) of :class:`~wrappers.cbf.relaxed_first_order.RelaxedFirstOrderCBF` (``sp-cbf``'s):
        the relaxed row (3.51)/(3.60e) on every constraint — here on relative-degree-1 constraints only."""
        out = cls.__new__(cls)
        out.name, out.constraint_names = single.name, single.constraint_names
        out.alpha, out.relaxed = None, True
        out.delta_min, out.weight = single.delta_min, single.weight
        out.estimator, out.parameters = estimator, parameters
        return out

    def bind(self, spec, num_envs: int) -> None:
        names = spec.names if self.constraint_names is None else tuple(self.constraint_names)
        self._constraints = tuple(spec.constraint(n) for n in names)
        if not self._constraints:
            raise ConfigError("BatchedRobustAdaptiveCBF needs at least one constraint")
        second = [c.name for c in self._constraints if c.relative_degree != 1]
        if second:
            raise ConfigError(
                f"constraints {second} have relative degree ≠ 1: the batched robust-adaptive CBF has the first-order rows (3.51) "
                "only (no Remark 3.7 rows)"
            )
        self.model = spec.model
        self.labels = tuple(f"{self.name}:{c.name}" for c in self._constraints)

    def extra_variables(self) -> tuple[DecisionVariable, ...]:
        if not self.relaxed:
            return ()
        return tuple(DecisionVariable(f"delta:{c.name}", lower=self.delta_min, upper=np.inf, weight=self.weight) for c in self._constraints)

    def _shrink(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N,) ½ηᵀΓ⁻¹η and its rate ηᵀΓ⁻¹η̇ (3.55), in the single condition's float order."""
        est = self.estimator
        ginv = 1.0 / est.gamma_diag
        bound = est.continuous_bound() if hasattr(est, "continuous_bound") else None
        if bound is not None:  # η(t)·1: Tr(Γ⁻¹) times the scalar bound
            trace = np.sum(ginv, axis=1)
            eta, eta_dot = bound.eta(t), bound.eta_rate(t)
            return 0.5 * trace * eta * eta, trace * eta * eta_dot
        eta, eta_dot = est.error_bound(t), est.error_bound_rate(t)
        return 0.5 * np.sum(ginv * eta * eta, axis=1), np.sum(ginv * eta * eta_dot, axis=1)

    def reset(self, mask: np.ndarray, t: np.ndarray, x: np.ndarray) -> None:
        """The premise h(x₀) ≥ ½η(0)ᵀΓ⁻¹η(0) (3.9) for every resetting sub-env (the estimator is reset first)."""
        idx = np.flatnonzero(mask)
        if not idx.size:
            return
        shrink = self._shrink(t)[0][idx]
        for c in self._constraints:
            h = np.asarray(c.value(t[idx], x[idx]), dtype=float)
            bad = h < shrink
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise AssumptionError(
                    f"sub-env {int(idx[i])}: x₀ is outside the shrunk set S_r (3.9) for {c.name!r}: h(x₀) = {h[i]:.4g} < "
                    f"½η(0)ᵀΓ⁻¹η(0) = {shrink[i]:.4g}; increase Γ (k_gamma) or start further from the boundary"
                )

    def observe(self, stepped: np.ndarray, dt: float, u: np.ndarray) -> None:
        """Stateless (the estimator holds the state)."""

    def row(self, t: np.ndarray, x: np.ndarray, f: np.ndarray, g: np.ndarray):
        """(a (N, k, m), b (N, k), h_r (N, k)), or relaxed (a_u, a_z = diag(h_r), b, h_r)."""
        shrink, rate = self._shrink(t)
        grads = np.stack([c.grad(t, x) for c in self._constraints], axis=1)  # (N, k, n)
        h = np.stack([np.asarray(c.value(t, x), dtype=float) for c in self._constraints], axis=1)
        h_r = h - shrink[:, None]
        drift = np.einsum("nkj,nj->nk", grads, f)
        if any(c.time_varying for c in self._constraints):
            drift = drift + np.stack([c.time_derivative(t, x) if c.time_varying else np.zeros(len(x)) for c in self._constraints], axis=1)
        drift = drift + self.parameters.terms(t, contract(grads, self.model.regressor(x)), lower=True) - rate[:, None]
        lg = contract(grads, g)
        if self.relaxed:
            k = h_r.shape[1]
            a_z = np.zeros(h_r.shape + (k,))
            a_z[:, np.arange(k), np.arange(k)] = h_r
            return lg, a_z, -drift, h_r
        return lg, -(drift + self.alpha(h_r)), h_r
