"""Batched form of the fixed-time CLF row (thesis (3.60d)) for every sub-env of a native vector env.

For the spec's Lyapunov function V and every sub-env, the row of :class:`wrappers.cbf.clf.FixedTimeCLF`:

    −L_g V·u + δ₀ ≥ ∂V/∂t + L_f V + φ_V + c₁V^γ₁ + c₂V^γ₂,    δ₀ ≥ 0, cost ½·w·δ₀²          (3.60d)

with c₁ = c₂ = μπ/(2T), γ₁ = 1 − 1/μ, γ₂ = 1 + 1/μ and φ_V the parametric term (max over Θ for
WorstCase, ∇V·Δ·θ̂ for KnownParameters, the estimate's error box (3.53) at its max for an adaptive filter:
the treatment's ``terms`` gets the sub-envs' times t). The single condition validates T, μ, w and supplies the
rate; V, ∇V and Δ are evaluated on the stacked states. The row is not safety-critical: the relax
fallback gives it no slack (δ₀ already relaxes it).
"""

from __future__ import annotations

import numpy as np

from wrappers.cbf.clf import FixedTimeCLF
from wrappers.cbf.uncertainty import ParameterTreatment
from wrappers.cbf.zeroing_batched import contract


class BatchedFixedTimeCLF:
    """The row (3.60d) of :class:`~wrappers.cbf.clf.FixedTimeCLF` for every sub-env (stateless)."""

    name = FixedTimeCLF.name
    safety_critical = False

    def __init__(self, settling_time: float = 4.0, mu: float = 5.0, weight: float = 100.0, parameters: ParameterTreatment | None = None) -> None:
        self._single = FixedTimeCLF(settling_time, mu, weight, parameters)
        self.rate, self.weight, self.parameters = self._single.rate, self._single.weight, parameters

    @classmethod
    def from_single(cls, single: FixedTimeCLF, parameters) -> BatchedFixedTimeCLF:
        """The batched row of a plan's single condition (its rate and weight), with the batched form of its
        parameter treatment (e.g. :class:`wrappers.cbf.robust_adaptive_batched.BatchedErrorBoxParameters`)."""
        out = cls.__new__(cls)
        out._single = single
        out.rate, out.weight, out.parameters = single.rate, single.weight, parameters
        return out

    def bind(self, spec, num_envs: int) -> None:
        self._single.bind(spec)
        self._V = spec.lyapunov
        self.model = spec.model
        self.labels = self._single._labels

    def extra_variables(self):
        return self._single.extra_variables()

    def reset(self, mask: np.ndarray, t: np.ndarray, x: np.ndarray) -> None:
        """Stateless."""

    def observe(self, stepped: np.ndarray, dt: float, u: np.ndarray) -> None:
        """Stateless."""

    def row(self, t: np.ndarray, x: np.ndarray, f: np.ndarray, g: np.ndarray):
        """(a_u (N, 1, m), a_z (N, 1, 1) = 1, b (N, 1), V (N, 1))."""
        V_fn = self._V
        V = np.asarray(V_fn.value(t, x), dtype=float)
        grad = V_fn.grad(t, x)[:, None, :]  # (N, 1, n)
        drift = np.einsum("nkj,nj->nk", grad, f)[:, 0]
        if V_fn.time_varying:
            drift = drift + V_fn.time_derivative(t, x)
        if self.parameters is not None:
            drift = drift + self.parameters.terms(t, contract(grad, self.model.regressor(x)), lower=False)[:, 0]
        a_u = -contract(grad, g)
        return a_u, np.ones((len(x), 1, 1)), (drift + self.rate(V))[:, None], V[:, None]
