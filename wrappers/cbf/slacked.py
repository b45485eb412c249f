"""A zeroing CBF row softened by a bounded, penalized slack (the author's speed-limit rows).

    L_f h + L_g h·u + s_i ≥ −α(h),   0 ≤ s_i ≤ s_max,   cost ½·w·s_i²

The thesis's intersection code softened its linear speed-limit CBF this way with s ∈ [0, 1] and
weight 1 (docs/sources.md §2.4, §11 #8); a slack bounded by s_max lets the speed exceed the limit only
at a bounded rate (v̇ ≤ α(v_max − v) + s_max), unlike the unbounded "relax" fallback.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from safe_envs.errors import ConfigError
from wrappers.cbf.base import Condition, ConditionRows, DecisionVariable, StepContext
from wrappers.cbf.class_k import ClassK, Linear
from wrappers.float_step import FloatRows, single_entry_lie_terms, unit_slope_forms


class SlackedCBF(Condition):
    """One row per constraint with its own slack s_i ∈ [0, s_max] (a soft performance row)."""

    name = "slacked-cbf"
    safety_critical = False

    def __init__(self, constraint_names: Sequence[str], alpha: ClassK | None = None, slack_max: float = 1.0, weight: float = 1.0) -> None:
        if not (float(slack_max) > 0 and float(weight) > 0):
            raise ConfigError(f"slack bound and weight must be positive, got {slack_max}, {weight}")
        self.constraint_names = tuple(constraint_names)
        self.alpha = alpha if alpha is not None else Linear(10.0)
        self.slack_max, self.weight = float(slack_max), float(weight)

    def bind(self, spec) -> None:
        self._constraints = tuple(spec.constraint(n) for n in self.constraint_names)
        if not self._constraints:
            raise ConfigError("SlackedCBF needs at least one constraint")
        self._labels = tuple(f"{self.name}:{c.name}" for c in self._constraints)
        self._unit_forms = unit_slope_forms(self._constraints)

    def extra_variables(self):
        return tuple(DecisionVariable(f"slack:{c.name}", 0.0, self.slack_max, self.weight) for c in self._constraints)

    def rows(self, ctx: StepContext) -> ConditionRows:
        k = len(self._constraints)
        h = np.empty(k)
        lf = np.empty(k)
        lg = np.empty((k, ctx.g.shape[1]))
        for r, c in enumerate(self._constraints):
            grad = c.grad(ctx.t, ctx.x)
            h[r] = c.value(ctx.t, ctx.x)
            lf[r] = grad @ ctx.f
            lg[r] = grad @ ctx.g
        return ConditionRows(A_u=lg, A_z=np.eye(k), b=-(lf + self.alpha(h)), labels=self._labels, values=h)

    def float_rows(self, ctx: StepContext) -> FloatRows | None:
        """:meth:`rows` on Python floats for the filter's float step (:mod:`wrappers.float_step`), equal
        to it bit for bit where every gradient has one non-zero entry (the linear speed-limit rows);
        None otherwise, or for a class-K α other than the linear one."""
        if type(self.alpha) is not Linear:
            return None
        terms = single_entry_lie_terms(self._constraints, self._unit_forms, ctx)
        if terms is None:
            return None
        hs, _, lfs, lgs = terms
        gain, k = self.alpha.gain, len(hs)
        eye = [[1.0 if j == r else 0.0 for j in range(k)] for r in range(k)]
        return FloatRows(A_u=lgs, A_z=eye, b=[-(lf + gain * h) for lf, h in zip(lfs, hs)], labels=self._labels, values=hs)
