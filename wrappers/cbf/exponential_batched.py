"""Batched form of the exponential CBF condition for relative-degree-2 constraints (§2.3.1): one row per
constraint for every sub-env of a native vector env.

For each constraint h_i (L_g h_i ≡ 0) and every sub-env, the row of
:class:`wrappers.cbf.exponential.ExponentialCBF`:

    L_gL_f h_i·u ≥ −(L_f²h_i + l1·L_f h_i + l0·h_i),     L_f h = ∇h·f,
    ∂(L_f h)/∂x = fᵀ∇²h + ∇hᵀ ∂f/∂x,   L_f²h = ∂(L_f h)/∂x · f,   L_gL_f h = ∂(L_f h)/∂x · g

for time-invariant constraints (a time-varying h raises ConfigError: no vector env publishes one). The
constraint values, gradients, Hessians and the model's drift Jacobian are evaluated on the stacked
states, so the rows equal N single-env rows up to the summation order of the products (≈ 10⁻¹⁵
relative). The gains l0, l1 make s² + l1 s + l0 Hurwitz (the single condition's check).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from safe_envs.errors import ConfigError
from wrappers.cbf.exponential import ExponentialCBF


class BatchedSecondOrderRows:
    """What the stateless batched conditions on relative-degree-2 constraints share: the single condition
    (``self._single``, set by the subclass) validates the gains and, at bind, the constraints and the model's
    terms; only time-invariant constraints are batched (no vector env publishes a time-varying one); one row
    per constraint, labelled as the single condition labels it."""

    name: str
    _single: object

    def bind(self, spec, num_envs: int) -> None:
        self._single.bind(spec)
        self._constraints = self._single._constraints
        varying = [c.name for c in self._constraints if c.time_varying]
        if varying:
            raise ConfigError(f"the batched {self.name} has rows for time-invariant constraints only; {varying} vary in time")
        self.model = spec.model
        self.labels = tuple(f"{self.name}:{c.name}" for c in self._constraints)

    def reset(self, mask: np.ndarray, t: np.ndarray, x: np.ndarray) -> None:
        """Stateless."""

    def observe(self, stepped: np.ndarray, dt: float, u: np.ndarray) -> None:
        """Stateless."""


class BatchedExponentialCBF(BatchedSecondOrderRows):
    """The rows of :class:`~wrappers.cbf.exponential.ExponentialCBF` for every sub-env (stateless)."""

    name = ExponentialCBF.name

    def __init__(self, constraint_names: Sequence[str] | None = None, l0: float = 10.0, l1: float = float(np.sqrt(60.0))) -> None:
        #: the single condition validates the gains and, at bind, the constraints and model terms
        self._single = ExponentialCBF(constraint_names, l0, l1)
        self.l0, self.l1 = self._single.l0, self._single.l1

    def row(self, t: np.ndarray, x: np.ndarray, f: np.ndarray, g: np.ndarray):
        """(a (N, k, m), b (N, k), h (N, k)) for the k constraints."""
        jf = self.model.f_jacobian(x)  # (N, n, n)
        k = len(self._constraints)
        num, m = g.shape[0], g.shape[2]
        a = np.empty((num, k, m))
        b = np.empty((num, k))
        h = np.empty((num, k))
        for r, c in enumerate(self._constraints):
            grad = c.grad(t, x)  # (N, n)
            d_lf = np.einsum("ni,nij->nj", f, c.hessian(t, x)) + np.einsum("ni,nij->nj", grad, jf)  # ∂(L_f h)/∂x
            h[:, r] = c.value(t, x)
            lf = np.einsum("ni,ni->n", grad, f)
            lf2 = np.einsum("ni,ni->n", d_lf, f)
            a[:, r] = np.einsum("ni,nim->nm", d_lf, g)
            b[:, r] = -(lf2 + self.l1 * lf + self.l0 * h[:, r])
        return a, b, h
