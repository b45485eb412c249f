"""Conditions of the Chapter 3 literature baselines that are not the robust-adaptive CBF itself
(the formulas of the author's comparison code, docs/sources.md §3.6; LOP and LSM are
:class:`~wrappers.cbf.robust_adaptive.RobustAdaptiveCBF` rows with a box-valued estimator).

* :class:`AdaptiveBarrierCBF` — TAY [32] aCBF on the saturated barrier
      h_a = α_a² − (h − α_a)² for h < α_a, else α_a²   (∂h_a/∂x = 2(α_a − h)·∂h/∂x, or 0)
  with the row ∂h_a/∂x·(f + g u) + φ ≥ 0 (no class-K term), φ the parameter treatment of
  ∂h_a/∂x·Δ(x) (the code's worst case over Θ).
* :class:`DisturbanceRobustCBF` / :class:`DisturbanceRobustCLF` — ZHA [87] rows with the
  disturbance estimate d̂ and its bound γ(t):
      L_f h + L_g h·u + ∂h/∂x·d̂ − ‖∂h/∂x‖γ ≥ −δ_i h,   δ_i ≥ δ_min              (barrier)
      L_f V + L_g V·u + ∂V/∂x·d̂ ± ‖∂V/∂x‖γ ≤ δ₀ − c₁V^{1−1/μ} − c₂V^{1+1/μ}     (goal)
  The robust CLF adds +‖∂V/∂x‖γ (the worst case); ``clf_sign="code"`` subtracts it, as the
  author's code does (which relaxes the CLF instead).
* :class:`SoftenedInputBounds` — the author's TAY code's softened input bounds (docs/sources.md §3.6),
  an option of the ``tay`` filter; the thesis's QP (3.60b) keeps 𝒰 hard (the default).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from safe_envs.constraints import ScalarFunction
from safe_envs.errors import ConfigError
from safe_envs.expressions import SourceContext, publishes
from wrappers.cbf.base import Condition, ConditionRows, DecisionVariable, LieRow, StepContext, relaxation_gains
from wrappers.cbf.robust_adaptive import SEQUENTIAL_SUM_LIMIT
from wrappers.cbf.uncertainty import ParameterTreatment


def _bind(spec, names):
    names = spec.names if names is None else tuple(names)
    constraints = tuple(spec.constraint(n) for n in names)
    if not constraints:
        raise ConfigError("the condition needs at least one constraint")
    return constraints


class SaturatedBarrier(ScalarFunction):
    """TAY's saturated barrier h_a = α_a² − (h − α_a)² for h < α_a, else α_a² (docs/sources.md §3.6), as a
    function of (t, x) with ∂h_a/∂x = 2(α_a − h)·∂h/∂x (or 0) and ∂h_a/∂t = 2(α_a − h)·∂h/∂t (or 0).

    The float forms (:meth:`evaluate`, :meth:`expression`) perform the operations of
    :meth:`AdaptiveBarrierCBF.rows` in the same order, so the compiled step reproduces its rows.
    """

    def __init__(self, constraint, alpha_a: float) -> None:
        self.constraint, self.alpha_a = constraint, float(alpha_a)
        self.name, self.time_varying = constraint.name, constraint.time_varying

    def _saturate(self, h: float) -> tuple[float, float]:
        """(h_a, ∂h_a/∂h) at one value of h."""
        a = self.alpha_a
        return (a * a - (h - a) ** 2, 2.0 * (a - h)) if h < a else (a * a, 0.0)

    def _saturate_array(self, t, x) -> tuple[np.ndarray, np.ndarray]:
        a = self.alpha_a
        h = np.asarray(self.constraint.value(t, x), dtype=float)
        below = h < a
        return np.where(below, a * a - (h - a) ** 2, a * a), np.where(below, 2.0 * (a - h), 0.0)

    def value(self, t, x):
        return self._saturate_array(t, x)[0]

    def grad(self, t, x):
        return self._saturate_array(t, x)[1][..., None] * self.constraint.grad(t, x)

    def time_derivative(self, t, x):
        if not self.time_varying:
            return super().time_derivative(t, x)
        return self._saturate_array(t, x)[1] * self.constraint.time_derivative(t, x)

    def evaluate(self, t: float, x: list[float]) -> tuple[float, list[float], float]:
        h, grad, dt = self.constraint.evaluate(t, x)
        value, slope = self._saturate(h)
        return value, [slope * gi for gi in grad], (slope * dt if self.time_varying else 0.0)

    def expression(self, x: list[str], code: SourceContext) -> tuple[str, list[str], str] | None:
        inner = self.constraint.expression(x, code) if publishes(self.constraint, "expression", "value", "grad", "time_derivative") else None
        if inner is None:
            return None
        a = code.constant(self.alpha_a)
        h = code.once(("saturated-h", id(self)), inner[0])
        value = code.once(("saturated-value", id(self)), f"({a} * {a} - ({h} - {a}) ** 2 if {h} < {a} else {a} * {a})")
        slope = code.once(("saturated-slope", id(self)), f"(2.0 * ({a} - {h}) if {h} < {a} else 0.0)")
        scaled = [e if e == "0.0" else f"{slope} * ({e})" for e in inner[1]]
        return value, scaled, (f"{slope} * ({inner[2]})" if self.time_varying and inner[2] != "0.0" else "0.0")


class AdaptiveBarrierCBF(Condition):
    """TAY's aCBF rows on h_a (see the module docstring); α_a = 1.3 (docs/sources.md §3.6)."""

    name = "acbf"

    def __init__(self, parameters: ParameterTreatment, constraint_names: Sequence[str] | None = None, alpha_a: float = 1.3) -> None:
        if not alpha_a > 0:
            raise ConfigError(f"aCBF saturation level α_a must be positive, got {alpha_a}")
        self.parameters = parameters
        self.constraint_names = constraint_names
        self.alpha_a = float(alpha_a)

    def bind(self, spec):
        if not spec.model.has_regressor:
            raise ConfigError("the aCBF (TAY) treats parametric uncertainty Δ(x)θ; the model has no regressor")
        self._constraints = _bind(spec, self.constraint_names)

    def barrier(self, h):
        """h_a(h) and ∂h_a/∂h."""
        a = self.alpha_a
        h = np.asarray(h, float)
        below = h < a
        return np.where(below, a * a - (h - a) ** 2, a * a), np.where(below, 2.0 * (a - h), 0.0)

    def rows(self, ctx: StepContext) -> ConditionRows:
        Delta = ctx.spec.model.regressor(ctx.x)
        k = len(self._constraints)
        lg, b, vals = np.empty((k, ctx.g.shape[-1])), np.empty(k), np.empty(k)
        for i, c in enumerate(self._constraints):
            h = float(c.value(ctx.t, ctx.x))
            ha, slope = self.barrier(h)
            grad = float(slope) * c.grad(ctx.t, ctx.x)
            dt_term = float(slope) * c.time_derivative(ctx.t, ctx.x) if c.time_varying else 0.0
            lg[i] = grad @ ctx.g
            b[i] = -(grad @ ctx.f + dt_term + self.parameters.term(ctx, grad @ Delta, lower=True))
            vals[i] = ha
        return ConditionRows(lg, np.zeros((k, 0)), b, tuple(f"{self.name}:{c.name}" for c in self._constraints), vals)

    def lie_rows(self):
        """The rows above as LieRows on :class:`SaturatedBarrier` (no class-K term)."""
        return tuple(
            LieRow(SaturatedBarrier(c, self.alpha_a), 1.0, self.parameters, None, (), f"{self.name}:{c.name}") for c in self._constraints
        )


class DisturbanceRobustCBF(Condition):
    """ZHA's relaxed robust barrier rows with d̂ and γ(t) (module docstring)."""

    name = "arcbf"

    def __init__(self, estimator, constraint_names: Sequence[str] | None = None, delta_min: float = 1.0, weight: float = 10.0) -> None:
        self.estimator = estimator
        self.constraint_names = constraint_names
        self.delta_min, self.weight = relaxation_gains(delta_min, weight)

    def bind(self, spec):
        self._constraints = _bind(spec, self.constraint_names)

    def extra_variables(self):
        return tuple(DecisionVariable(f"delta:{c.name}", lower=self.delta_min, upper=np.inf, weight=self.weight) for c in self._constraints)

    def rows(self, ctx: StepContext) -> ConditionRows:
        est = self.estimator
        gam = est.disturbance_bound(ctx.t, ctx.x)
        k = len(self._constraints)
        lg, drift, h = np.empty((k, ctx.g.shape[-1])), np.empty(k), np.empty(k)
        for i, c in enumerate(self._constraints):
            grad = c.grad(ctx.t, ctx.x)
            h[i] = c.value(ctx.t, ctx.x)
            dt_term = c.time_derivative(ctx.t, ctx.x) if c.time_varying else 0.0
            drift[i] = grad @ ctx.f + dt_term + grad @ est.d_hat - np.linalg.norm(grad) * gam
            lg[i] = grad @ ctx.g
        return ConditionRows(lg, np.diag(h), -drift, tuple(f"{self.name}:{c.name}" for c in self._constraints), h)

    def lie_rows(self):
        """The relaxed rows above as LieRows: z coefficient h (δ_i·h), the d̂ and γ terms as the row's term."""
        term = DisturbanceTerm(self.estimator, -1.0)
        return tuple(LieRow(c, 1.0, None, None, ((i, None),), f"{self.name}:{c.name}", term=term) for i, c in enumerate(self._constraints))


class DisturbanceTerm:
    """E(t, x, ∂φ/∂x) = ∂φ/∂x·d̂ + s·‖∂φ/∂x‖γ(t, x) of ZHA's rows (module docstring), with the same
    numpy operations as their :meth:`rows`; s = −1 for the barrier rows, ±1 (``clf_sign``) for the CLF."""

    def __init__(self, estimator, sign: float) -> None:
        self.estimator, self.sign = estimator, float(sign)

    def __call__(self, t: float, x: np.ndarray, grad: list[float]) -> float:
        est, g = self.estimator, np.array(grad)
        return float(g @ est.d_hat + self.sign * np.linalg.norm(g) * est.disturbance_bound(t, x))

    def expression(self, x: list[str], grad: list[str], code: SourceContext) -> str:
        """The term as source: d̂ and γ(t, x) read once per step for all rows; written without outer
        parentheses so that the row's sum associates as in :meth:`DisturbanceRobustCBF.rows`
        ((drift + ∂φ/∂x·d̂) ∓ ‖∂φ/∂x‖γ)."""
        est = self.estimator
        magnitude = self._magnitude_expression(x, code)
        nonzero = [(i, g) for i, g in enumerate(grad) if g != "0.0"]
        # t₀ and d̂ from the estimator's one snapshot and γ written out, unless a subclass redefines what
        # the snapshot or the source restate (then the attribute and the float call, as before)
        snapshot = publishes(est, "step_floats", "reset", "update") and publishes(est, "bound_expression", "bound_from_magnitude")
        if snapshot:
            floats = code.once(("zha-step-floats", id(est)), f"{code.bind('zha_step_floats', est.step_floats)}()")
            d_hat = {i: code.once(("zha-d-hat", id(est), i), f"{floats}[{1 + i}]") for i, _ in nonzero}
        else:
            d_list = code.once(("zha-d-hat", id(est)), f"{code.bind('zha_estimator', est)}.d_hat.tolist()")
            d_hat = {i: f"{d_list}[{i}]" for i, _ in nonzero}
        if magnitude is None:
            gamma = code.once(("zha-bound", id(est)), f"{code.bind('disturbance_bound', est.disturbance_bound)}(t, x)")
        elif snapshot:
            t0 = code.once(("zha-t0", id(est)), f"{floats}[0]")
            gamma = code.once(("zha-bound", id(est)), est.bound_expression("t", t0, magnitude, code))
        else:
            gamma = code.once(("zha-bound", id(est)), f"{code.bind('bound_from_magnitude', est.bound_from_magnitude)}(t, {magnitude})")
        dot = " + ".join(f"{g} * {d_hat[i]}" for i, g in nonzero) or "0.0"
        norm = f"math.sqrt({' + '.join(f'{g} * {g}' for _, g in nonzero) or '0.0'})"
        return f"({dot}) + {code.constant(self.sign)} * {norm} * {gamma}"

    def _magnitude_expression(self, x: list[str], code: SourceContext) -> str | None:
        """D̄(x) of :meth:`~wrappers.estimators.baselines.PiecewiseConstantDisturbanceEstimator.disturbance_magnitude`
        as source on the model's regressor expressions, or None (then γ is one call on arrays).

        The array form sums |Δ_ij| over j and then squares over i; numpy adds fewer than
        :data:`~wrappers.cbf.robust_adaptive.SEQUENTIAL_SUM_LIMIT` terms left to right (and the norm of
        so short a vector is √(Σ v_i²) in order), so this is written only for such small Δ."""
        est = self.estimator
        model = est.spec.model
        terms = model.regressor_expressions(x, code) if publishes(model, "regressor_expressions", "regressor") else None
        if terms is None or len(terms) >= SEQUENTIAL_SUM_LIMIT or model.param_dim >= SEQUENTIAL_SUM_LIMIT:
            return None
        theta = code.constant(est.theta_abs_max)
        rows = []
        for i, row in enumerate(terms):
            entries = [f"abs({code.once(('zha-regressor', id(est), i, k), e)})" for k, e in enumerate(row) if e != "0.0"]
            total = " + ".join(entries) or "0.0"
            rows.append(code.once(("zha-magnitude", id(est), i), f"({total}) * {theta}"))
        return code.once(("zha-magnitude", id(est)), f"math.sqrt({' + '.join(f'{r} * {r}' for r in rows)})")


class ZhaRate:
    """κ(V) = c(V₊^{1−1/μ} + V₊^{1+1/μ}) of ZHA's FxT-CLF row (module docstring), V₊ = max(V, 0)."""

    def __init__(self, c: float, mu: float) -> None:
        self.c, self.mu = float(c), float(mu)

    def __call__(self, V: float) -> float:
        Vp = max(V, 0.0)
        return self.c * (Vp ** (1.0 - 1.0 / self.mu) + Vp ** (1.0 + 1.0 / self.mu))

    def expression(self, V: str, code: SourceContext) -> str:
        # V₊ once per step, as a branch with max(V, 0.0)'s result (a builtin call costs more)
        c, mu, Vp = code.constant, self.mu, code.once(("positive-part", V), f"(0.0 if 0.0 > {V} else {V})")
        return f"{c(self.c)} * ({Vp} ** {c(1.0 - 1.0 / mu)} + {Vp} ** {c(1.0 + 1.0 / mu)})"


class DisturbanceRobustCLF(Condition):
    """ZHA's FxT-CLF row (3.60d) with d̂ and ±‖∂V/∂x‖γ (module docstring); c₁ = c₂ = πμ/(2T)."""

    name = "clf"
    safety_critical = False

    def __init__(self, estimator, settling_time: float = 4.0, mu: float = 5.0, weight: float = 100.0, clf_sign: str = "robust") -> None:
        if not (settling_time > 0 and mu > 1 and weight > 0):
            raise ConfigError(f"FxT-CLF needs T > 0, μ > 1, weight > 0; got T={settling_time}, μ={mu}, weight={weight}")
        if clf_sign not in ("robust", "code"):
            raise ConfigError(f"clf_sign must be 'robust' or 'code', got {clf_sign!r}")
        self.estimator = estimator
        self.c = math.pi * mu / (2.0 * settling_time)
        self.mu = float(mu)
        self.weight = float(weight)
        self.sign = 1.0 if clf_sign == "robust" else -1.0

    def bind(self, spec):
        if spec.lyapunov is None:
            raise ConfigError("the FxT-CLF row needs a goal Lyapunov function (spec.lyapunov)")
        self._V = spec.lyapunov

    def extra_variables(self):
        return (DecisionVariable("delta0:clf", lower=0.0, upper=np.inf, weight=self.weight),)

    def rows(self, ctx: StepContext) -> ConditionRows:
        est, V_fn = self.estimator, self._V
        V = float(V_fn.value(ctx.t, ctx.x))
        grad = V_fn.grad(ctx.t, ctx.x)
        gam = est.disturbance_bound(ctx.t, ctx.x)
        dt_term = V_fn.time_derivative(ctx.t, ctx.x) if V_fn.time_varying else 0.0
        drift = grad @ ctx.f + dt_term + grad @ est.d_hat + self.sign * np.linalg.norm(grad) * gam
        rate = ZhaRate(self.c, self.mu)(V)
        return ConditionRows(-(grad @ ctx.g)[None, :], np.ones((1, 1)), np.array([drift + rate]), (f"{self.name}:{V_fn.name}",), np.array([V]))

    def lie_rows(self):
        """The row above as a Lyapunov-sign LieRow with δ₀ (coefficient 1), the d̂ and γ terms as its term."""
        term = DisturbanceTerm(self.estimator, self.sign)
        return (LieRow(self._V, -1.0, None, ZhaRate(self.c, self.mu), ((0, 1.0),), f"{self.name}:{self._V.name}", term=term),)


class SoftenedInputBounds(Condition):
    """The rows of ``conditions`` on a virtual input v that may leave 𝒰 at a price — the author's TAY
    code's softened input bounds (docs/sources.md §3.6 "|u_j| ≤ u_max + δ_{j+2}"; the δ's are the slots
    of the CBF relaxations of (3.60), δ_j ≥ 1 with weight p = 10, docs/sources.md §3.3):

        min ½vᵀWv + Σ_j ½p·δ_j²   s.t.  inner rows on v,   lo_j − δ_j ≤ v_j ≤ hi_j + δ_j,  δ_j ≥ δ_min.

    The SafetyFilter keeps u ∈ 𝒰 = [lo, hi] hard, so v is split as v = u + e⁺ − e⁻ with e± ≥ 0 extra
    variables, priced ½W_j(e⁺_j + hi_j)² and ½W_j(e⁻_j − lo_j)², and δ_j ≥ e⁺_j + e⁻_j. For every v
    the cheapest split is u = clip_𝒰(v), e± = the excess (moving mass from u to e± costs
    W_j(hi_j − v_j) ≥ 0 while v_j ≤ hi_j), and the split's cost is ½W_j v_j² + ½p·δ_j² + const: the
    QP above for the minimum-norm objective (zero nominal input, as in (3.60a)). With a nonzero
    nominal the excess is priced from 0 rather than from u_nom.

    The applied input is u = clip_𝒰(v): what the plant's saturation would make of the author's v.
    The inner rows hold for v, so for the applied input they hold only on steps without excess;
    on the other steps there is no CBF guarantee (as on a ``relax`` fallback step), although the QP
    reports "optimal". The excess |v_j − u_j| = e⁺_j + e⁻_j is recorded as the residual of the
    diagnostic row ``input_excess:<j>`` (e⁺_j + e⁻_j ≥ 0, always true).
    """

    name = "soft_input"

    def __init__(
        self,
        conditions: Sequence[Condition],
        delta_min: float = 1.0,
        weight: float = 10.0,
        control_weights: Sequence[float] | None = None,
        free_controls: Sequence[int] | None = None,
    ) -> None:
        if not conditions:
            raise ConfigError("SoftenedInputBounds needs at least one condition to soften")
        if not (weight > 0 and delta_min >= 0):
            raise ConfigError(f"input relaxation needs weight > 0 and delta_min ≥ 0, got weight={weight}, delta_min={delta_min}")
        self.conditions = tuple(conditions)
        self.delta_min, self.weight = float(delta_min), float(weight)
        self._control_weights = control_weights
        self._free_option = free_controls
        #: hard rows (softened by the ``relax`` fallback) if any inner condition is
        self.safety_critical = any(c.safety_critical for c in self.conditions)

    def bind(self, spec) -> None:
        for cond in self.conditions:
            cond.bind(spec)
        m_all = spec.model.control_dim
        free = np.arange(m_all) if self._free_option is None else np.asarray(sorted(set(int(i) for i in self._free_option)), dtype=int)
        W = np.ones(m_all) if self._control_weights is None else np.asarray(self._control_weights, dtype=float)
        if W.shape != (m_all,) or np.any(W <= 0):
            raise ConfigError(f"control_weights must be {m_all} positive numbers, got {self._control_weights}")
        lo, hi = spec.input_bounds.lower[free], spec.input_bounds.upper[free]
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ConfigError("softened input bounds need finite input bounds 𝒰")
        if np.any(lo > 0) or np.any(hi < 0):
            raise ConfigError(f"softened input bounds need 0 ∈ 𝒰 (the minimum-norm input), got [{lo.tolist()}, {hi.tolist()}]")
        self._lo, self._hi, self._W = lo, hi, W[free]
        self._inner_vars = [cond.extra_variables() for cond in self.conditions]
        self._n_inner = sum(len(v) for v in self._inner_vars)
        self._m = len(free)

    def extra_variables(self):
        m, W = self._m, self._W
        excess_up = tuple(DecisionVariable(f"excess+:{j}", 0.0, np.inf, float(W[j]), -float(self._hi[j])) for j in range(m))
        excess_down = tuple(DecisionVariable(f"excess-:{j}", 0.0, np.inf, float(W[j]), float(self._lo[j])) for j in range(m))
        deltas = tuple(DecisionVariable(f"delta_u:{j}", self.delta_min, np.inf, self.weight) for j in range(m))
        return tuple(v for vs in self._inner_vars for v in vs) + excess_up + excess_down + deltas

    def reset(self, t, x) -> None:
        for cond in self.conditions:
            cond.reset(t, x)

    def observe(self, measurement) -> None:
        for cond in self.conditions:
            cond.observe(measurement)

    def rows(self, ctx: StepContext) -> ConditionRows:
        parts = [cond.rows(ctx) for cond in self.conditions]
        m, n_in = self._m, self._n_inner
        k_in = sum(len(p.b) for p in parts)
        k = k_in + 2 * m
        A_u = np.zeros((k, m))
        A_z = np.zeros((k, n_in + 3 * m))
        b = np.zeros(k)
        r = c = 0
        for part in parts:
            kk, ee = len(part.b), part.A_z.shape[1]
            A_u[r : r + kk] = part.A_u
            A_z[r : r + kk, c : c + ee] = part.A_z
            A_z[r : r + kk, n_in : n_in + m] = part.A_u  # e⁺ adds to v
            A_z[r : r + kk, n_in + m : n_in + 2 * m] = -part.A_u  # e⁻ subtracts
            b[r : r + kk] = part.b
            r, c = r + kk, c + ee
        eye = np.eye(m)
        # δ_j − e⁺_j − e⁻_j ≥ 0  (|v_j| ≤ ū_j + δ_j)
        A_z[k_in : k_in + m, n_in : n_in + m] = -eye
        A_z[k_in : k_in + m, n_in + m : n_in + 2 * m] = -eye
        A_z[k_in : k_in + m, n_in + 2 * m :] = eye
        # e⁺_j + e⁻_j ≥ 0: always true; its residual is the excess |v_j − u_j|
        A_z[k_in + m :, n_in : n_in + m] = eye
        A_z[k_in + m :, n_in + m : n_in + 2 * m] = eye
        labels = tuple(label for p in parts for label in p.labels)
        labels += tuple(f"input_bound:{j}" for j in range(m)) + tuple(f"input_excess:{j}" for j in range(m))
        values = np.concatenate([*(p.values for p in parts), self._hi, self._hi])
        return ConditionRows(A_u, A_z, b, labels, values)
