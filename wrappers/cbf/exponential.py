"""Exponential CBF condition for constraints of relative degree 2 (the thesis's "0-CBF", §2.3.1).

For h(x) with L_g h = 0 (e.g. h0_ij (2.13) in the accelerations), the condition

    ḧ + l1·ḣ + l0·h ≥ 0,   i.e.   L_f²h + L_gL_f h·u + l1·L_f h + l0·h ≥ 0,

keeps h ≥ 0 when s² + l1 s + l0 is Hurwitz and the initial condition ḣ(0) + λh(0) ≥ 0 holds for its
slower root (Nguyen & Sreenath's exponential CBF). The thesis's author implemented the "0-CBF" of
Tables 2.1–2.2 this way with l0 = 10, l1 = √(6·l0) = √60 (SCENARIOS.md §2.4, §11 #5). With
x' = f(x) + g(x)u (f, g the filter's effective drift and free-control input matrix):

    L_f h    = ∇h·f
    L_f²h    = fᵀ∇²h f + ∇hᵀ(∂f/∂x) f
    L_gL_f h = (fᵀ∇²h + ∇hᵀ ∂f/∂x) g

It needs each constraint's Hessian and the model's drift Jacobian (``StepContext.drift_jacobian``);
it is generic in the model and the constraint.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from safe_envs.errors import ConfigError, MissingModelTermError
from wrappers.cbf.base import Condition, ConditionRows, StepContext


class ExponentialCBF(Condition):
    """Rows L_gL_f h·u ≥ −(L_f²h + l1·L_f h + l0·h), one per relative-degree-2 constraint."""

    name = "e-cbf"

    def __init__(self, constraint_names: Sequence[str] | None = None, l0: float = 10.0, l1: float = float(np.sqrt(60.0))) -> None:
        if not (float(l0) > 0 and float(l1) > 0):
            raise ConfigError(f"exponential CBF gains must be positive (s² + l1 s + l0 Hurwitz), got l0={l0}, l1={l1}")
        self.constraint_names = constraint_names
        self.l0, self.l1 = float(l0), float(l1)

    def bind(self, spec) -> None:
        if spec.model.has_regressor:
            raise ConfigError("ExponentialCBF uses the known model only; this model has an unknown-parameter term Δ(x)θ")
        names = spec.names if self.constraint_names is None else tuple(self.constraint_names)
        self._constraints = tuple(spec.constraint(n) for n in names)
        if not self._constraints:
            raise ConfigError("ExponentialCBF needs at least one constraint")
        for c in self._constraints:
            if c.relative_degree != 2:
                raise ConfigError(f"ExponentialCBF is for relative-degree-2 constraints; {c.name} has relative degree {c.relative_degree}")
            if c.time_varying:
                raise ConfigError(f"ExponentialCBF handles time-invariant constraints; {c.name} depends on t")
        # Fail at construction, not at the first step, when a needed term is missing.
        x0 = np.zeros(spec.model.state_dim)
        for c in self._constraints:
            c.hessian(0.0, x0)
        try:
            spec.model.f_jacobian(x0)
        except MissingModelTermError as exc:
            raise ConfigError(f"ExponentialCBF needs ∂f/∂x: {exc}") from exc
        self._labels = tuple(f"{self.name}:{c.name}" for c in self._constraints)

    def rows(self, ctx: StepContext) -> ConditionRows:
        k = len(self._constraints)
        Jf = ctx.drift_jacobian()
        f, g, t, x = ctx.f, ctx.g, ctx.t, ctx.x
        h = np.empty(k)
        b = np.empty(k)
        A = np.empty((k, g.shape[1]))
        for r, c in enumerate(self._constraints):
            grad = c.grad(t, x)
            d_lf = f @ c.hessian(t, x) + grad @ Jf  # ∂(L_f h)/∂x
            h[r] = c.value(t, x)
            lf = grad @ f
            A[r] = d_lf @ g
            b[r] = -(d_lf @ f + self.l1 * lf + self.l0 * h[r])
        return ConditionRows(A_u=A, A_z=np.zeros((k, 0)), b=b, labels=self._labels, values=h)
