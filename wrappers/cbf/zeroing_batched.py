"""Batched forms of the standard zeroing CBF condition (thesis (2.4)) and its relaxed form (3.60e): one
row per constraint for every sub-env of a native vector env.

For each constraint h_i of the spec (or the chosen subset) and every sub-env:

* :class:`BatchedZeroingCBF` — L_g h_i·u ≥ −(∂h_i/∂t + L_f h_i + φ_h,i + α(h_i))                 (2.4)
* :class:`BatchedRelaxedCBF` — L_g h_i·u + h_i·δ_i ≥ −(∂h_i/∂t + L_f h_i + φ_h,i),  δ_i ≥ δ_min,
  cost ½·p·δ_i²                                                                            (3.60c, e)

with φ_h the parametric term of models with a regressor Δ(x) (KnownParameters: ∇h·Δ·θ̂; WorstCase:
min over Θ of ∇h·Δ·θ). Built on the same constraint functions (value, grad, time derivative, evaluated
on the stacked states) and the same parameter treatments as :class:`wrappers.cbf.zeroing.ZeroingCBF` /
:class:`~wrappers.cbf.zeroing.RelaxedCBF`, so their rows equal N single-env rows. The vector front-end
(:mod:`wrappers.vector_filter`) solves them exactly over the batch. Only relative-degree-1 constraints
have a row here (L_g h ≢ 0).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from safe_envs.errors import ConfigError
from wrappers.cbf.class_k import ClassK, Linear
from wrappers.cbf.uncertainty import KnownParameters, ParameterTreatment
from wrappers.cbf.zeroing import RelaxedRowOptions


class _BatchedConstraintRows:
    """Binding and the Lie terms (h, ∂h/∂t + L_f h + φ_h, L_g h) of the named constraints, batched."""

    name = "cbf"
    constraint_names: Sequence[str] | None
    parameters: ParameterTreatment | None

    def bind(self, spec, num_envs: int) -> None:
        names = spec.names if self.constraint_names is None else tuple(self.constraint_names)
        self._constraints = tuple(spec.constraint(n) for n in names)
        if not self._constraints:
            raise ConfigError(f"{type(self).__name__} needs at least one constraint")
        second = [c.name for c in self._constraints if c.relative_degree != 1]
        if second:
            raise ConfigError(f"constraints {second} have relative degree 2 (L_g h = 0): {type(self).__name__} has rows (2.4) only")
        if (self.parameters is None) == spec.model.has_regressor:
            raise ConfigError(
                f"{type(self).__name__}: give a parameter treatment exactly when the model has a regressor Δ(x)θ "
                f"(model has one: {spec.model.has_regressor}, treatment: {self.parameters!r})"
            )
        self.model = spec.model
        self.labels = tuple(f"{self.name}:{c.name}" for c in self._constraints)
        #: KnownParameters with θ̂ = 0 makes φ_h = ∇h·Δ·θ̂ exactly 0: no regressor evaluation then
        self._parametric = self.parameters is not None and not (
            isinstance(self.parameters, KnownParameters) and not np.any(self.parameters.theta)
        )

    def reset(self, mask: np.ndarray, t: np.ndarray, x: np.ndarray) -> None:
        """Stateless."""

    def observe(self, stepped: np.ndarray, dt: float, u: np.ndarray) -> None:
        """Stateless."""

    def _lie_terms(self, t: np.ndarray, x: np.ndarray, f: np.ndarray, g: np.ndarray):
        """(h (N, k), ∂h/∂t + L_f h + φ_h (N, k), L_g h (N, k, m)) for the k constraints."""
        grads = np.stack([c.grad(t, x) for c in self._constraints], axis=1)  # (N, k, n)
        h = np.stack([np.asarray(c.value(t, x), dtype=float) for c in self._constraints], axis=1)
        drift = np.einsum("nkj,nj->nk", grads, f)
        if any(c.time_varying for c in self._constraints):
            drift = drift + np.stack(
                [c.time_derivative(t, x) if c.time_varying else np.zeros(len(x)) for c in self._constraints], axis=1
            )
        if self._parametric:
            drift = drift + self.parameters.terms(None, contract(grads, self.model.regressor(x)), lower=True)
        return h, drift, contract(grads, g)


class BatchedZeroingCBF(_BatchedConstraintRows):
    """The rows (2.4) of :class:`wrappers.cbf.zeroing.ZeroingCBF` for every sub-env (stateless)."""

    name = "cbf"

    def __init__(
        self,
        constraint_names: Sequence[str] | None = None,
        alpha: ClassK | None = None,
        parameters: ParameterTreatment | None = None,
    ) -> None:
        self.constraint_names = constraint_names
        self.alpha = alpha if alpha is not None else Linear(1.0)
        self.parameters = parameters

    def row(self, t: np.ndarray, x: np.ndarray, f: np.ndarray, g: np.ndarray):
        """(a (N, k, m), b (N, k), h (N, k)) for the k constraints."""
        h, drift, lg = self._lie_terms(t, x, f, g)
        return lg, -(drift + self.alpha(h)), h


class BatchedRelaxedCBF(RelaxedRowOptions, _BatchedConstraintRows):
    """The relaxed rows (3.60e) of :class:`wrappers.cbf.zeroing.RelaxedCBF` for every sub-env: one extra
    variable δ_i ≥ ``delta_min`` per constraint, cost ½·``weight``·δ_i² (stateless)."""

    name = "rcbf"

    def row(self, t: np.ndarray, x: np.ndarray, f: np.ndarray, g: np.ndarray):
        """(a_u (N, k, m), a_z (N, k, k) = diag(h), b (N, k), h (N, k))."""
        h, drift, lg = self._lie_terms(t, x, f, g)
        k = h.shape[1]
        a_z = np.zeros(h.shape + (k,))
        a_z[:, np.arange(k), np.arange(k)] = h
        return lg, a_z, -drift, h


def contract(grads: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Σ_j grads[:, :, j]·M[:, j, :]: (N, k, n) with (N, n, p) → (N, k, p). A sum over the few state
    coordinates of broadcast products runs over the batch; numpy's einsum for these shapes is ≈ 4× slower."""
    out = grads[:, :, 0, None] * M[:, None, 0, :]
    for j in range(1, grads.shape[2]):
        out += grads[:, :, j, None] * M[:, None, j, :]
    return out
