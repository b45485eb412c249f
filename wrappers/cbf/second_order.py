"""The Remark 3.7 row of a relative-degree-2 barrier as a first-order row of an auxiliary function.

For a barrier h with ∂h/∂x·g = 0 and ∂h/∂x·Δ = 0 (u and θ enter only ḧ) and gains k₁, k₀ of
s² + k₁s + k₀ = (s + λ₁)(s + λ₂) with real roots λ₁ ≥ λ₂ > 0, the row of Remark 3.7 on the shrunk
barrier h_r = h − ½ηᵀΓ⁻¹η,

    ḧ_r + k₁ḣ_r + k₀h_r ≥ 0,      ḣ_r = L_f h − ηᵀΓ⁻¹η̇,                                  (Remark 3.7)

is, with ψ = ḣ_r + λ₁h_r, exactly ψ̇ + λ₂ψ ≥ 0 (expand: ψ̇ + λ₂ψ = ḧ_r + (λ₁ + λ₂)ḣ_r + λ₁λ₂h_r).
ψ = φ(x) − s(t) with the time-invariant function

    φ(x) = L_f h(x) + λ₁h(x),   ∂φ/∂x = (∂²h/∂x²)f + (∂f/∂x)ᵀ∂h/∂x + λ₁∂h/∂x

and the shift s(t) = ηᵀΓ⁻¹η̇ + ½λ₁ηᵀΓ⁻¹η, ṡ = η̇ᵀΓ⁻¹η̇ + ηᵀΓ⁻¹η̈ + λ₁ηᵀΓ⁻¹η̇. So the Remark 3.7 row is
the robust-adaptive first-order row (3.51) of φ with class-K gain λ₂ and the shift s — the
:class:`~wrappers.cbf.base.LieRow` form the compiled filter step fuses (∂φ/∂x·g = L_gL_f h, and
∂φ/∂x·Δ = ∂(L_f h)/∂x·Δ because ∂h/∂x·Δ = 0, so the (3.53) worst case is the same term).

:class:`DriftDerivative` is φ. Its float path (:meth:`DriftDerivative.evaluate`, what the compiled
step calls) needs the constraint's sparse derivatives on floats (``sparse_derivatives_floats``) and
the model's rows of ∂f/∂x on floats (``drift_jacobian_rows_floats``); without them it goes through
the array methods.
"""

from __future__ import annotations

import numpy as np

from safe_envs.constraints.base import Constraint, ScalarFunction


class DriftDerivative(ScalarFunction):
    """φ(x) = L_f h(x) + λ·h(x) for a time-invariant constraint h and the known drift f (module docstring)."""

    time_varying = False

    def __init__(self, constraint: Constraint, model, lam: float) -> None:
        self.constraint, self.model, self.lam = constraint, model, float(lam)
        self.name = f"{constraint.name}:Lf+{self.lam:g}"
        self._fast = hasattr(constraint, "sparse_derivatives_floats") and hasattr(model, "drift_jacobian_rows_floats")

    def value(self, t, x):
        x = np.asarray(x, dtype=float)
        c = self.constraint
        return np.sum(c.grad(t, x) * self.model.f(x), axis=-1) + self.lam * c.value(t, x)

    def grad(self, t, x):
        x = np.asarray(x, dtype=float)
        c = self.constraint
        grad = c.grad(t, x)
        f, J, H = self.model.f(x), self.model.f_jacobian(x), c.hessian(t, x)
        return np.einsum("...ij,...j->...i", H, f) + np.einsum("...ji,...j->...i", J, grad) + self.lam * grad

    def evaluate(self, t: float, x: list[float]) -> tuple[float, list[float], float]:
        """(φ, ∂φ/∂x, 0) at one state on floats, from the nonzero entries of ∂h/∂x and ∂²h/∂x² and
        the matching rows of ∂f/∂x (the altitude barrier needs one row, the tilt barrier two)."""
        if not self._fast:
            return super().evaluate(t, x)
        h, grad_h, hess_h = self.constraint.sparse_derivatives_floats(x)
        f = self.model.evaluate(x)[0]
        rows = self.model.drift_jacobian_rows_floats(x, [i for i, _ in grad_h])
        lam = self.lam
        out = [0.0] * len(f)
        lf_h = 0.0
        for (i, gi), row in zip(grad_h, rows):
            lf_h += gi * f[i]
            for k, jk in enumerate(row):
                if jk != 0.0:
                    out[k] += gi * jk
            out[i] += lam * gi
        for i, j, hij in hess_h:
            out[i] += hij * f[j]
        return lf_h + lam * h, out, 0.0
