"""The standard zeroing CBF condition (thesis (2.4)) and its relaxed form (3.60e).

For each constraint h_i of the spec (or the chosen subset):

* :class:`ZeroingCBF` — ∂h/∂t + L_f h + φ_h + L_g h·u ≥ −α(h)                               (2.4)
* :class:`RelaxedCBF` — ∂h/∂t + L_f h + φ_h + L_g h·u ≥ −δ_i·h,  δ_i ≥ δ_min, cost ½·p·δ_i²   (3.60c, e)

φ_h is the parametric term of models with a regressor Δ(x) (see :mod:`wrappers.cbf.uncertainty`);
it is zero for models without one.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from safe_envs.errors import ConfigError
from wrappers.cbf.base import Condition, ConditionRows, DecisionVariable, LieRow, StepContext, relaxation_gains
from wrappers.cbf.class_k import ClassK, Linear
from wrappers.cbf.uncertainty import ParameterTreatment
from wrappers.float_step import FloatRows, single_entry_lie_terms, unit_slope_forms


class _ConstraintRowsMixin:
    """Shared Lie-derivative evaluation for conditions built on a list of spec constraints."""

    constraint_names: Sequence[str] | None
    parameters: ParameterTreatment | None

    def _bind_constraints(self, spec) -> None:
        names = spec.names if self.constraint_names is None else tuple(self.constraint_names)
        self._constraints = tuple(spec.constraint(n) for n in names)
        self._time_varying = any(c.time_varying for c in self._constraints)
        self._labels = tuple(f"{self.name}:{c.name}" for c in self._constraints)
        if not self._constraints:
            raise ConfigError(f"{type(self).__name__} needs at least one constraint")
        if self.parameters is not None and not spec.model.has_regressor:
            raise ConfigError(f"{type(self).__name__}: parameters given but the model has no regressor Δ(x)")
        if self.parameters is None and spec.model.has_regressor:
            raise ConfigError(
                f"{type(self).__name__}: the model has an unknown-parameter term Δ(x)θ; "
                "say how to treat it (parameters=KnownParameters(...) or WorstCaseParameters(...))"
            )

    def _lie_terms(self, ctx: StepContext):
        """Per constraint: h, drift part ∂h/∂t + L_f h + φ_h, and L_g h (one matmul each for all rows)."""
        t, x = ctx.t, ctx.x
        cons = self._constraints
        grads = np.array([c.grad(t, x) for c in cons])
        h = np.array([c.value(t, x) for c in cons], dtype=float)
        drift = grads @ ctx.f
        if self._time_varying:
            drift = drift + np.array([c.time_derivative(t, x) if c.time_varying else 0.0 for c in cons])
        if self.parameters is not None:
            drift = drift + self.parameters.terms(ctx, grads @ ctx.regressor, lower=True)
        return h, drift, grads @ ctx.g


class ZeroingCBF(_ConstraintRowsMixin, Condition):
    """One hard row per constraint: L_g h·u ≥ −(∂h/∂t + L_f h + φ_h + α(h)) (thesis (2.4))."""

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

    def bind(self, spec) -> None:
        self._bind_constraints(spec)
        #: per constraint its float (h, ∂h/∂x_index) where its gradient has one structural non-zero entry
        self._unit_forms = unit_slope_forms(self._constraints)

    def rows(self, ctx: StepContext) -> ConditionRows:
        h, drift, lg = self._lie_terms(ctx)
        b = -(drift + self.alpha(h))
        return ConditionRows(
            A_u=lg,
            A_z=np.zeros((len(h), 0)),
            b=b,
            labels=self._labels,
            values=h,
        )

    def lie_rows(self):
        return tuple(LieRow(c, 1.0, self.parameters, self.alpha, (), label) for c, label in zip(self._constraints, self._labels))

    def float_rows(self, ctx: StepContext) -> FloatRows | None:
        """:meth:`rows` on Python floats for the filter's float step (:mod:`wrappers.float_step`),
        equal to it bit for bit where every gradient has at most one non-zero entry (e.g. the speed
        rows (2.28c), :func:`~wrappers.float_step.single_entry_lie_terms`). Any other gradient, a
        parameter term or a class-K α other than the linear one gives None (the general path).
        """
        if self.parameters is not None or type(self.alpha) is not Linear:
            return None
        terms = single_entry_lie_terms(self._constraints, self._unit_forms, ctx)
        if terms is None:
            return None
        hs, dts, lfs, lgs = terms
        gain = self.alpha.gain
        if self._time_varying:  # as rows(): drift + [∂h/∂t or 0] for every row
            lfs = [lf + (dt if c.time_varying else 0.0) for lf, dt, c in zip(lfs, dts, self._constraints)]
        b_ = [-(lf + gain * h) for lf, h in zip(lfs, hs)]
        return FloatRows(A_u=lgs, A_z=None, b=b_, labels=self._labels, values=hs)


class RelaxedRowOptions:
    """The options and the extra variables of the relaxed rows (3.60e), shared by the single
    :class:`RelaxedCBF` and the batched :class:`~wrappers.cbf.zeroing_batched.BatchedRelaxedCBF`: one
    δ_i ≥ ``delta_min`` per constraint, cost ½·``weight``·δ_i² (the host binds ``_constraints``)."""

    def __init__(
        self,
        constraint_names: Sequence[str] | None = None,
        delta_min: float = 1.0,
        weight: float = 10.0,
        parameters: ParameterTreatment | None = None,
    ) -> None:
        self.constraint_names = constraint_names
        self.delta_min, self.weight = relaxation_gains(delta_min, weight)
        self.parameters = parameters

    def extra_variables(self) -> tuple[DecisionVariable, ...]:
        return tuple(DecisionVariable(f"delta:{c.name}", lower=self.delta_min, upper=np.inf, weight=self.weight) for c in self._constraints)


class RelaxedCBF(RelaxedRowOptions, _ConstraintRowsMixin, Condition):
    """Rows L_g h·u + h·δ_i ≥ −(∂h/∂t + L_f h + φ_h) with δ_i ≥ δ_min penalized by ½p·δ_i² (3.60e).

    δ_i lets ḣ be more negative far from the boundary, which eases feasibility; on the boundary
    (h = 0) the row is the Nagumo condition (2.3) itself.
    """

    name = "rcbf"

    def bind(self, spec) -> None:
        self._bind_constraints(spec)

    def rows(self, ctx: StepContext) -> ConditionRows:
        h, drift, lg = self._lie_terms(ctx)
        return ConditionRows(
            A_u=lg,
            A_z=np.diag(h),
            b=-drift,
            labels=self._labels,
            values=h,
        )

    def lie_rows(self):
        return tuple(
            LieRow(c, 1.0, self.parameters, None, ((i, None),), label)
            for i, (c, label) in enumerate(zip(self._constraints, self._labels))
        )
