"""The author's-code details of the quadrotor's cascaded HO-CBF controller (docs/sources.md §4.2), as options.

The code's controller (two cascaded QPs, a thrust QP for the altitude barrier h₁ and a torque QP for
the tilt barrier h₂) differs from the Remark 3.7 rows of
:class:`~wrappers.cbf.robust_adaptive.RobustAdaptiveCBF` in three details, each an option here:

* ``multipliers`` — a decision variable a ∈ [lower, upper] on the k₀ term of a row, cost ½·weight·a²:
      ḧ_r + k₁ḣ_r + k₀·a·h_r ≥ 0,
  the code's thrust row with k₁ = 1, k₀ = 1e3, a ∈ [1, 1e6], cost 1e3·a² (weight 2e3 in ½·w·a²);
  docs/sources.md §4.2. With a free, the row can always be met while h_r > 0 (a grows), so it
  binds only near h_r = 0.
* ``k1_schedule`` — a time-varying k₁(t) of one row: k₁ until t_s, then
      k₁(t) = k₁,end + (k₁ − k₁,end)·exp(−rate·(t − t_s)),
  the code's attitude gain K1 = 2 decaying towards 1 after t = 1 s at rate 10 (docs/sources.md §4.2).
* the rows |τφ|, |τθ| ≤ r·F (r = 0.17 m, the arm) — a separate condition, :class:`TorqueThrustCone`.

Neither the multiplier (k₀a ≫ k₁²/4) nor k₁ → 1 with k₀ = 1 (k₁² < 4k₀) keeps the real roots that
the invariance argument of Remark 3.7 needs (see RobustAdaptiveCBF's module docstring), so with
these options the rows carry no forward-invariance guarantee: they are what the code ran. Both
options take the general path.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from safe_envs.errors import ConfigError
from wrappers.cbf.base import Condition, ConditionRows, DecisionVariable, StepContext
from wrappers.cbf.robust_adaptive import RobustAdaptiveCBF
from wrappers.cbf.uncertainty import ParameterTreatment

_MULTIPLIER_KEYS = {"k1", "k0", "lower", "upper", "weight"}
_SCHEDULE_KEYS = {"k1_end", "start", "rate"}


class CodeCascadeCBF(RobustAdaptiveCBF):
    """Remark 3.7 rows with the code's ``multipliers`` and ``k1_schedule`` (module docstring), per
    constraint name: ``multipliers = {name: {k1, k0, lower, upper, weight}}``,
    ``k1_schedule = {name: {k1_end, start, rate}}``. Other constraints keep ``high_order``'s gains.
    A row's diagnostic value is h_r."""

    name = "code-hocbf"

    def __init__(
        self,
        estimator,
        constraint_names: Sequence[str] | None = None,
        high_order: dict | None = None,
        parameters: ParameterTreatment | None = None,
        multipliers: dict | None = None,
        k1_schedule: dict | None = None,
    ) -> None:
        super().__init__(estimator, constraint_names, high_order=high_order if high_order is not None else {}, parameters=parameters)
        self.multipliers = {name: self._check(name, m, _MULTIPLIER_KEYS, "multipliers") for name, m in (multipliers or {}).items()}
        self.k1_schedule = {name: self._check(name, s, _SCHEDULE_KEYS, "k1_schedule") for name, s in (k1_schedule or {}).items()}
        for name, m in self.multipliers.items():
            if not (m["k1"] > 0 and m["k0"] > 0 and 0 <= m["lower"] <= m["upper"] and m["weight"] > 0):
                raise ConfigError(f"multipliers.{name} needs k1, k0, weight > 0 and 0 ≤ lower ≤ upper, got {m}")
        for name, s in self.k1_schedule.items():
            if not (s["k1_end"] > 0 and s["rate"] >= 0 and math.isfinite(s["start"])):
                raise ConfigError(f"k1_schedule.{name} needs k1_end > 0, rate ≥ 0 and a finite start, got {s}")

    @staticmethod
    def _check(name: str, opts: dict, keys: set, what: str) -> dict:
        if not isinstance(opts, dict) or set(opts) != keys:
            raise ConfigError(f"{what}.{name} takes exactly {sorted(keys)}, got {opts!r}")
        return {k: float(v) for k, v in opts.items()}

    def bind(self, spec) -> None:
        super().bind(spec)
        names = {c.name for c in self._constraints}
        for name in (*self.multipliers, *self.k1_schedule):
            if name not in names:
                raise ConfigError(f"{self.name}: no constraint {name!r} among {sorted(names)}")
        for name in self.multipliers:
            if name in self.k1_schedule:
                raise ConfigError(f"{self.name}: {name!r} has both a multiplier (with its own k1) and a k1 schedule")
        for c in self._constraints:
            if c.name in self.multipliers and c.relative_degree != 2:
                raise ConfigError(f"{self.name}: multipliers apply to Remark 3.7 rows; {c.name!r} has relative degree {c.relative_degree}")

    def extra_variables(self):
        return tuple(
            DecisionVariable(f"a:{name}", lower=m["lower"], upper=m["upper"], weight=m["weight"]) for name, m in self.multipliers.items()
        )

    def lie_rows(self):
        return None  # time-varying gains and multipliers: the general path

    def gains(self, name: str, t: float) -> tuple[float, float]:
        """(k₁(t), k₀) of the row of constraint ``name`` (k₀ multiplies a for a multiplier row)."""
        if name in self.multipliers:
            m = self.multipliers[name]
            return m["k1"], m["k0"]
        if name in self.k1_schedule:
            s = self.k1_schedule[name]
            if t <= s["start"]:
                return self.k1, self.k0
            return s["k1_end"] + (self.k1 - s["k1_end"]) * math.exp(-s["rate"] * (t - s["start"])), self.k0
        return self.k1, self.k0

    def _second_order_terms(self, ctx, c, grad, Delta, h_r, shrink_rate, shrink_accel, bound_d=None):
        """Remark 3.7's drift with this row's gains; a multiplier row leaves k₀·a·h_r to the QP (rows)."""
        self._check_second_order(c, grad, ctx.g, Delta)
        k1, k0 = self.gains(c.name, ctx.t)
        lf_h = float(grad @ ctx.f)
        d_lf_h = self._drift_gradient(ctx, c, grad)
        lf2_h = float(d_lf_h @ ctx.f)
        nu2 = self.parameters.term(ctx, d_lf_h @ Delta, lower=True)
        drift = lf2_h + nu2 - shrink_accel + k1 * (lf_h - shrink_rate) + (0.0 if c.name in self.multipliers else k0 * h_r)
        return drift, d_lf_h @ ctx.g, h_r

    def rows(self, ctx: StepContext) -> ConditionRows:
        out = super().rows(ctx)
        if not self.multipliers:
            return out
        A_z = np.zeros((len(out.b), len(self.multipliers)))
        index = {c.name: i for i, c in enumerate(self._constraints)}
        for j, (name, m) in enumerate(self.multipliers.items()):
            A_z[index[name], j] = m["k0"] * out.values[index[name]]
        return ConditionRows(A_u=out.A_u, A_z=A_z, b=out.b, labels=out.labels, values=out.values)


class TorqueThrustCone(Condition):
    """|τφ| ≤ r·F and |τθ| ≤ r·F as four linear input rows (the code's torque QP, r = 0.17 m;
    docs/sources.md §4.2). In one QP with the barrier rows F and τ are decided together, so F may
    rise to allow a torque the code's cascade (F fixed first) would have cut; docs/quadrotor.md says
    what this changes. Input order [F, τφ, τθ, τψ]."""

    name = "torque-cone"

    def __init__(self, ratio: float) -> None:
        if not ratio > 0:
            raise ConfigError(f"torque_thrust_ratio must be positive, got {ratio}")
        self.ratio = float(ratio)
        r = self.ratio
        self._A = np.array([[r, -1.0, 0.0, 0.0], [r, 1.0, 0.0, 0.0], [r, 0.0, -1.0, 0.0], [r, 0.0, 1.0, 0.0]])
        self._labels = ("torque-cone:tau_phi<=rF", "torque-cone:-tau_phi<=rF", "torque-cone:tau_theta<=rF", "torque-cone:-tau_theta<=rF")

    def bind(self, spec) -> None:
        if spec.model.control_dim != 4:
            raise ConfigError(f"the torque/thrust cone needs the input [F, τφ, τθ, τψ]; this model has {spec.model.control_dim} inputs")

    def rows(self, ctx: StepContext) -> ConditionRows:
        if ctx.free is not None:
            raise ConfigError("the torque/thrust cone decides F, τφ and τθ: it cannot run with fixed controls")
        return ConditionRows(A_u=self._A.copy(), A_z=np.zeros((4, 0)), b=np.zeros(4), labels=self._labels, values=self._A @ ctx.u_nominal)
