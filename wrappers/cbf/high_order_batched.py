"""Batched form of Breeden & Panagou's input-constrained high-order CBF (``ho-cbf``, thesis §6.4.1.2 baseline).

For every relative-degree-2 constraint h_i (L_g h_i ≡ 0) and every sub-env of a native vector env, the row of
:class:`wrappers.cbf.high_order.BreedenHighOrderCBF` on the stacked states:

    ψ = L_f h = ∇h·f,      ∂ψ/∂x = fᵀ∇²h + ∇hᵀ ∂f/∂x,
    H = h − max(−ψ, 0)²/(2a_max),
    ψ ≤ 0:  −(ψ/a_max)·(∂ψ/∂x·g)·u ≥ −(ψ − (ψ/a_max)·(∂ψ/∂x·f) + k·H),
    ψ > 0:   0·u ≥ −(ψ + k·h)                                                    (Ḣ ≥ −kH, the switch on sign ψ)

for time-invariant constraints (∂h/∂t = 0, so ∂ψ/∂t = 0; a time-varying constraint raises ConfigError: no vector
env publishes one). The constraint values, gradients, Hessians and the model's drift Jacobian are evaluated on
the stacked states in the single condition's order of operations; the products are numpy contractions over the
batch, so a row equals the single row up to the summation order of those products (tests: to 10⁻¹³).
"""

from __future__ import annotations

import numpy as np

from wrappers.cbf.exponential_batched import BatchedSecondOrderRows
from wrappers.cbf.high_order import BreedenHighOrderCBF


class BatchedBreedenHighOrderCBF(BatchedSecondOrderRows):
    """The rows of :class:`~wrappers.cbf.high_order.BreedenHighOrderCBF` for every sub-env (stateless)."""

    name = BreedenHighOrderCBF.name

    def __init__(self, single: BreedenHighOrderCBF) -> None:
        #: the single condition holds the validated gain k, a_max and, after bind, the checked constraints
        self._single = BreedenHighOrderCBF(single.constraint_names, single.gain, single.a_max)
        self.constraint_names, self.gain, self.a_max = single.constraint_names, single.gain, single.a_max

    def row(self, t: np.ndarray, x: np.ndarray, f: np.ndarray, g: np.ndarray):
        """(a (N, k, m), b (N, k), H (N, k)) for the k constraints."""
        jf = self.model.f_jacobian(x)  # (N, n, n)
        k = len(self._constraints)
        num, m = g.shape[0], g.shape[2]
        a = np.empty((num, k, m))
        b = np.empty((num, k))
        barrier = np.empty((num, k))
        for r, c in enumerate(self._constraints):
            grad = c.grad(t, x)  # (N, n)
            h = np.asarray(c.value(t, x), dtype=float)
            psi = np.einsum("ni,ni->n", grad, f)
            d_psi = np.einsum("nki,nk->ni", c.hessian(t, x), f) + np.einsum("nk,nki->ni", grad, jf)  # ∂ψ/∂x
            H = BreedenHighOrderCBF.barrier(h, psi, self.a_max)
            scale = np.where(psi <= 0.0, -psi / self.a_max, 0.0)  # ∂H/∂ψ
            a[:, r] = scale[:, None] * np.einsum("ni,nim->nm", d_psi, g)
            b[:, r] = -(psi + scale * np.einsum("ni,ni->n", d_psi, f) + self.gain * H)
            barrier[:, r] = H
        return a, b, barrier
