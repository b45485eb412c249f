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

:class:`DriftDerivative` is φ. Its float path (:meth:`DriftDerivative.evaluate`, what the general
path's Remark 3.7 rows read) needs the constraint's sparse derivatives on floats
(``sparse_derivatives_floats``) and the model's rows of ∂f/∂x on floats (``drift_jacobian_rows_floats``);
without them it goes through the array methods. Its expression form (:meth:`DriftDerivative.expression`,
what the compiled step inlines) writes the same chain as source from the constraint's
``sparse_derivatives_expression``, the model's ``expressions`` (f) and ``drift_jacobian_rows_expressions``,
term by term in the float path's order, so both give the same floats.
"""

from __future__ import annotations

import numpy as np

from safe_envs.constraints.base import Constraint, ScalarFunction
from safe_envs.expressions import SourceContext, is_literal, publishes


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

    def expression(self, x: list[str], code: SourceContext) -> tuple[str, list[str], str] | None:
        """(φ, ∂φ/∂x, 0) as source: :meth:`evaluate`'s sums written out, or None when the constraint or
        the model lacks a source form of what :meth:`evaluate` reads.

        φ = Σᵢ ∂h/∂xᵢ·fᵢ + λh and, per state k, ∂φ/∂x_k = Σᵢ ∂h/∂xᵢ·∂fᵢ/∂x_k (+ λ∂h/∂x_k) + Σⱼ ∂²h/∂x_k∂xⱼ·fⱼ,
        the terms in :meth:`evaluate`'s order over the nonzero entries (module docstring); every entry
        of ∂h/∂x, ∂²h/∂x² and f is a once-per-step variable, shared with the rows that read it."""
        c, model = self.constraint, self.model
        if not (
            publishes(c, "sparse_derivatives_expression", "sparse_derivatives_floats")
            and publishes(model, "drift_jacobian_rows_expressions", "drift_jacobian_rows_floats")
            and publishes(model, "expressions", "f", "g")
        ):
            return None
        terms = model.expressions(x, code)
        if terms is None:
            return None
        f = terms[0]

        def name(e: str) -> str:  # a variable (or literal) for a factor used in products
            return e if e.isidentifier() or is_literal(e) else code.once(("drift-derivative", e), e)

        h, grad_h, hess_h = c.sparse_derivatives_expression(x, code)
        rows = model.drift_jacobian_rows_expressions(x, [i for i, _ in grad_h], code)
        lam = None if self.lam == 0.0 else code.constant(self.lam)

        def scaled(e: str) -> str:  # λ·e (1.0·e is e exactly)
            return e if lam == "1.0" else f"{lam} * {e}"
        out: list[list[str]] = [[] for _ in x]
        lf_h = []
        for (i, gi), row in zip(grad_h, rows):
            gi = name(gi)
            lf_h.append(f"{gi} * {name(f[i])}")
            for k, jk in enumerate(row):
                if jk == "0.0":
                    continue
                out[k].append(gi if jk == "1.0" else f"{gi} * ({jk})")
            if lam is not None:
                out[i].append(scaled(gi))
        for i, j, hij in hess_h:
            out[i].append(f"{name(hij)} * {name(f[j])}")
        value = " + ".join(lf_h) or "0.0"
        if lam is not None:
            value = f"{value} + {scaled(name(h))}"
        return value, [" + ".join(t) or "0.0" for t in out], "0.0"
