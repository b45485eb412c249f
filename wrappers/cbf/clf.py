"""The fixed-time CLF condition (thesis (3.60d)), a soft performance row of a CLF-CBF-QP.

    ∂V/∂t + L_f V + φ_V + L_g V·u ≤ δ₀ − c₁V^γ₁ − c₂V^γ₂,   δ₀ ≥ 0 penalized by ½q₀δ₀²,

with γ₁ = 1 − 1/μ, γ₂ = 1 + 1/μ and c₁ = c₂ = πμ/(2T), which renders the goal fixed-time stable
with settling time ≤ T when δ₀ = 0 (the FxT-CLF of [65]; docs/sources.md §3.3: T = 4, μ = 5).
"""

from __future__ import annotations

import math

import numpy as np

from safe_envs.errors import ConfigError
from wrappers.cbf.base import Condition, ConditionRows, DecisionVariable, LieRow, StepContext
from wrappers.cbf.class_k import ClassK
from wrappers.cbf.uncertainty import ParameterTreatment


class FixedTimeRate(ClassK):
    """The fixed-time decay rate κ(V) = c₁V^γ₁ + c₂V^γ₂ of (3.60d), with V clipped at 0 against round-off."""

    def __init__(self, c1: float, c2: float, gamma1: float, gamma2: float) -> None:
        self.c1, self.c2, self.gamma1, self.gamma2 = float(c1), float(c2), float(gamma1), float(gamma2)

    def __call__(self, V):
        Vp = np.maximum(V, 0.0)
        return self.c1 * Vp**self.gamma1 + self.c2 * Vp**self.gamma2

    def derivative(self, V):
        Vp = np.maximum(V, 0.0)
        return self.c1 * self.gamma1 * Vp ** (self.gamma1 - 1.0) + self.c2 * self.gamma2 * Vp ** (self.gamma2 - 1.0)

    def expression(self, V, code):
        # the positive part once per row, as a branch (max's value, without a builtin call per use)
        c, Vp = code.constant, code.once(("positive-part", V), f"(0.0 if 0.0 > {V} else {V})")
        return f"{c(self.c1)} * {Vp} ** {c(self.gamma1)} + {c(self.c2)} * {Vp} ** {c(self.gamma2)}"


class FixedTimeCLF(Condition):
    """Row  −L_g V·u + δ₀ ≥ ∂V/∂t + L_f V + φ_V + c₁V^γ₁ + c₂V^γ₂  on the spec's Lyapunov function."""

    name = "clf"
    safety_critical = False

    def __init__(
        self,
        settling_time: float = 4.0,
        mu: float = 5.0,
        weight: float = 100.0,
        parameters: ParameterTreatment | None = None,
    ) -> None:
        if not (settling_time > 0 and mu > 1 and weight > 0):
            raise ConfigError(f"FxT-CLF needs T > 0, μ > 1, weight > 0; got T={settling_time}, μ={mu}, weight={weight}")
        self.c1 = self.c2 = math.pi * mu / (2.0 * settling_time)
        self.gamma1, self.gamma2 = 1.0 - 1.0 / mu, 1.0 + 1.0 / mu
        self.rate = FixedTimeRate(self.c1, self.c2, self.gamma1, self.gamma2)
        self.weight = float(weight)
        self.parameters = parameters

    def bind(self, spec) -> None:
        if spec.lyapunov is None:
            raise ConfigError("FixedTimeCLF needs a scenario that publishes a goal Lyapunov function (spec.lyapunov)")
        if spec.model.has_regressor and self.parameters is None:
            raise ConfigError("FixedTimeCLF: the model has an unknown-parameter term; pass parameters=...")
        self._V = spec.lyapunov
        self._labels = (f"{self.name}:{self._V.name}",)
        self._one = np.ones((1, 1))

    def extra_variables(self):
        return (DecisionVariable("delta0:clf", lower=0.0, upper=np.inf, weight=self.weight),)

    def lie_rows(self):
        return (LieRow(self._V, -1.0, self.parameters, self.rate, ((0, 1.0),), self._labels[0]),)

    def rows(self, ctx: StepContext) -> ConditionRows:
        V_fn = self._V
        V = float(V_fn.value(ctx.t, ctx.x))
        grad = V_fn.grad(ctx.t, ctx.x)
        drift = grad @ ctx.f + (V_fn.time_derivative(ctx.t, ctx.x) if V_fn.time_varying else 0.0)
        if self.parameters is not None:
            drift += self.parameters.term(ctx, grad @ ctx.regressor, lower=False)
        return ConditionRows(
            A_u=-(grad @ ctx.g)[None, :],
            A_z=self._one,
            b=np.array([drift + float(self.rate(V))]),
            labels=self._labels,
            values=np.array([V]),
        )
