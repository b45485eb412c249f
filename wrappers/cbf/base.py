"""The condition protocol every CBF variant implements.

A :class:`Condition` contributes linear rows over the decision vector ``[u; z]`` of one QP, where
``u`` is the control and ``z`` the condition's own extra variables (slacks, relaxation
multipliers). The :class:`~wrappers.filter.SafetyFilter` stacks the rows of all its conditions
into one QP, so several conditions compose into one jointly safe action.

Rows are in "greater-equal" form ``A_u u + A_z z ≥ b``, as CBF conditions are written.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field

import numpy as np

from safe_envs.spec import SafetySpec


@dataclass(frozen=True)
class DecisionVariable:
    """An extra QP variable z with bounds and cost ½·weight·(z − target)²."""

    name: str
    lower: float = 0.0
    upper: float = np.inf
    weight: float = 1.0
    target: float = 0.0


@dataclass
class StepContext:
    """Everything a condition may read at one filter step; f(x), g(x) are computed once and shared."""

    t: float
    x: np.ndarray
    u_nominal: np.ndarray
    spec: SafetySpec
    f: np.ndarray
    g: np.ndarray
    dt: float

    @classmethod
    def build(cls, spec: SafetySpec, t: float, x: np.ndarray, u_nominal: np.ndarray, dt: float) -> "StepContext":
        model = spec.model
        return cls(t=t, x=x, u_nominal=u_nominal, spec=spec, f=model.f(x), g=model.g(x), dt=dt)


@dataclass
class ConditionRows:
    """Rows ``A_u u + A_z z ≥ b`` with one label and one diagnostic value (e.g. h) per row."""

    A_u: np.ndarray  # (k, m)
    A_z: np.ndarray  # (k, e) on this condition's own variables
    b: np.ndarray  # (k,)
    labels: tuple[str, ...]
    values: np.ndarray  # (k,) the function value each row protects (h_i, V, ...)
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Measurement:
    """Data measured over one env step, handed to estimators and stateful conditions."""

    t: float  # time at the start of the step
    x: np.ndarray  # state at t
    u: np.ndarray  # control applied over [t, t + dt]
    x_next: np.ndarray  # state at t + dt
    dt: float
    #: the env's perfect rate sensor (true ẋ at (x, u)); only estimators that say so by name use it
    xdot: np.ndarray | None = None


class Condition(abc.ABC):
    """A CBF (or CLF) condition contributing rows to the filter's QP."""

    #: short label used in diagnostics, e.g. "cbf" or "clf"
    name: str = "condition"
    #: True for hard safety rows (softened only by the "relax" fallback); False for performance rows
    safety_critical: bool = True

    def bind(self, spec: SafetySpec) -> None:
        """Check the condition applies to ``spec`` (raise a clear error if not) and cache what it needs."""

    def extra_variables(self) -> tuple[DecisionVariable, ...]:
        return ()

    def reset(self, t: float, x: np.ndarray) -> None:
        """Called at every env reset (stateful conditions re-initialize here)."""

    def observe(self, measurement: Measurement) -> None:
        """Called once after every env step with what was measured."""

    @abc.abstractmethod
    def rows(self, ctx: StepContext) -> ConditionRows:
        """The linear rows of this condition at the current step."""
