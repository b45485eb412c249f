"""The relaxed robust-adaptive rows of the quadrotor controller (3.62c–d), written as the thesis prints them.

For each constraint h_i, with the estimator's Ĉ_d, Γ and error bound η(t) (Theorem 3.5):

    ∂h_i/∂t + L_f h_i + ν_i(Ĉ_d) − ηᵀΓ⁻¹η̇ + L_g h_i·u ≥ −δ_i·h_{r,i},   δ_i ≥ δ̲,     (3.62c–d), (3.51), (3.53)
    h_{r,i} = h_i − ½ηᵀΓ⁻¹η,  cost p_i δ_i² (3.62a)

i.e. :class:`~wrappers.cbf.robust_adaptive.RobustAdaptiveCBF`'s relaxed first-order row (the sign
of r(t, Ĉ_d) as in its module docstring) applied to *every* constraint, whatever its relative
degree. That is the point of this class: (3.62) states first-order rows for h₁ (3.63) and
h₂ (3.64), which have relative degree 2, so L_g h_i = 0 and each row only bounds its own slack,
δ_i ≥ −ḣ_{r,i}/h_{r,i}; the QP then returns the nominal input. docs/quadrotor.md §Controllers
says what this reproduces and what it does not.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from safe_envs.errors import ConfigError
from wrappers.cbf.base import Condition, ConditionRows, DecisionVariable, LieRow, StepContext
from wrappers.cbf.robust_adaptive import ErrorBoxParameters, ShrinkShift, shrink_terms
from wrappers.cbf.uncertainty import ParameterTreatment
from wrappers.estimators.fixed_time import AssumptionError


class RelaxedFirstOrderCBF(Condition):
    """Rows (3.62c–d) for the named constraints (default: all); one slack δ_i ≥ ``delta_min`` each,
    cost ½·``weight``·δ_i² (``weight`` = 2p_i of (3.62a)). x₀ must lie in the shrunk set (3.9)."""

    name = "rfo-cbf"

    def __init__(
        self,
        estimator,
        constraint_names: Sequence[str] | None = None,
        delta_min: float = 1.0,
        weight: float = 10.0,
        parameters: ParameterTreatment | None = None,
    ) -> None:
        if not (delta_min > 0 and weight > 0):
            raise ConfigError(f"(3.62) needs δ̲ > 0 and p_i > 0, got delta_min={delta_min}, weight={weight}")
        self.estimator = estimator
        self.constraint_names = constraint_names
        self.delta_min, self.weight = float(delta_min), float(weight)
        self.parameters = parameters if parameters is not None else ErrorBoxParameters(estimator)

    def bind(self, spec) -> None:
        if not spec.model.has_regressor:
            raise ConfigError(f"(3.62) treats parametric uncertainty Δ(x)θ; {type(spec.model).__name__} has no regressor")
        names = spec.names if self.constraint_names is None else tuple(self.constraint_names)
        self._constraints = tuple(spec.constraint(n) for n in names)
        if not self._constraints:
            raise ConfigError("RelaxedFirstOrderCBF needs at least one constraint")

    def extra_variables(self):
        return tuple(DecisionVariable(f"delta:{c.name}", lower=self.delta_min, upper=np.inf, weight=self.weight) for c in self._constraints)

    def _shift(self, t: float) -> tuple[float, float]:
        """(½ηᵀΓ⁻¹η, ηᵀΓ⁻¹η̇) (3.10), (3.55), on floats (:func:`~wrappers.cbf.robust_adaptive.shrink_terms`)."""
        return shrink_terms(self.estimator, t)[:2]

    def lie_rows(self):
        shift = ShrinkShift(self.estimator)  # one shift for all rows: the compiled step evaluates it once per step
        return tuple(
            LieRow(c, 1.0, self.parameters, None, ((i, None),), f"{self.name}:{c.name}", shift) for i, c in enumerate(self._constraints)
        )

    def reset(self, t, x):
        shrink, _ = self._shift(t)
        for c in self._constraints:
            h = float(c.value(t, x))
            if h < shrink:
                raise AssumptionError(
                    f"x₀ is outside the shrunk set S_r (3.9) for {c.name!r}: h(x₀) = {h:.4g} < ½η(0)ᵀΓ⁻¹η(0) = {shrink:.4g}"
                )

    def rows(self, ctx: StepContext) -> ConditionRows:
        shrink, rate = self._shift(ctx.t)
        k = len(self._constraints)
        h_r, drift, lg = np.empty(k), np.empty(k), np.empty((k, ctx.g.shape[-1]))
        for i, c in enumerate(self._constraints):
            grad = c.grad(ctx.t, ctx.x)
            h_r[i] = float(c.value(ctx.t, ctx.x)) - shrink
            dh = float(grad @ ctx.f) + (float(c.time_derivative(ctx.t, ctx.x)) if c.time_varying else 0.0)
            drift[i] = dh + self.parameters.term(ctx, grad @ ctx.regressor, lower=True) - rate
            lg[i] = grad @ ctx.g
        labels = tuple(f"{self.name}:{c.name}" for c in self._constraints)
        return ConditionRows(A_u=lg, A_z=np.diag(h_r), b=-drift, labels=labels, values=h_r)
