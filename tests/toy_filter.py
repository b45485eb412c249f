"""A filter defined outside the package, as a user would write one (used by tests/test_filter_plan.py).

The condition keeps the first state coordinate below a ceiling: h(x) = c − x₀, row L_g h·u ≥ −(L_f h + k·h).
"""

from __future__ import annotations

import numpy as np

from wrappers.cbf.base import Condition, ConditionRows
from wrappers.plan import FilterPlan, QPOptions, qp_option_defaults, resolve_plan_options


class CeilingCBF(Condition):
    name = "ceiling"

    def __init__(self, ceiling: float, gain: float) -> None:
        self.ceiling, self.gain = float(ceiling), float(gain)

    def rows(self, ctx) -> ConditionRows:
        h = self.ceiling - ctx.x[0]
        grad = np.zeros_like(ctx.x)
        grad[0] = -1.0
        return ConditionRows(
            A_u=(grad @ ctx.g)[None, :],
            A_z=np.zeros((1, 0)),
            b=np.array([-(grad @ ctx.f + self.gain * h)]),
            labels=("ceiling",),
            values=np.array([h]),
        )


def plan_ceiling(env, **options) -> FilterPlan:
    opts = resolve_plan_options(env, "toy-ceiling", {**qp_option_defaults(), "ceiling": 1.5, "gain": 5.0}, options, groups=("toy",))
    return FilterPlan("toy-ceiling", (CeilingCBF(opts["ceiling"], opts["gain"]),), qp=QPOptions.from_options(opts))
