"""The condition protocol every CBF variant implements.

A :class:`Condition` contributes linear rows over the decision vector ``[u; z]`` of one QP, where
``u`` is the control and ``z`` the condition's own extra variables (slacks, relaxation
multipliers). The :class:`~wrappers.filter.SafetyFilter` stacks the rows of all its conditions
into one QP, so several conditions compose into one jointly safe action.

Rows are in "greater-equal" form ``A_u u + A_z z ≥ b``, as CBF conditions are written.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable

import numpy as np

from safe_envs.errors import ConfigError
from safe_envs.spec import SafetySpec
from safe_envs.constraints import ScalarFunction

if TYPE_CHECKING:
    from wrappers.cbf.class_k import ClassK
    from wrappers.cbf.uncertainty import ParameterTreatment


@dataclass(frozen=True)
class DecisionVariable:
    """An extra QP variable z with bounds and cost ½·weight·(z − target)²."""

    name: str
    lower: float = 0.0
    upper: float = np.inf
    weight: float = 1.0
    target: float = 0.0


def relaxation_gains(delta_min, weight) -> tuple[float, float]:
    """(δ_min, p) of a relaxed row ḣ ≥ −δ·h, δ ≥ δ_min with cost ½p(δ − 0)² (thesis (3.60e)), checked:
    δ_min a finite number ≥ 0 (a negative floor lets δ < 0 demand ḣ > 0 — not the thesis's row — and
    NaN silently removes the bound), p a finite number > 0."""
    try:
        d, w = float(delta_min), float(weight)
    except (TypeError, ValueError):
        raise ConfigError(f"relaxation delta_min and weight must be numbers, got {delta_min!r}, {weight!r}") from None
    if not (math.isfinite(d) and d >= 0):
        raise ConfigError(f"relaxation delta_min must be a finite number ≥ 0, got {delta_min!r}")
    if not (math.isfinite(w) and w > 0):
        raise ConfigError(f"relaxation weight must be a finite positive number, got {weight!r}")
    return d, w


@dataclass
class StepContext:
    """Everything a condition may read at one filter step; f(x), g(x) are computed once and shared.

    When the filter decides only some controls (``free``), the others are fixed to their bounded
    nominal values and move into the drift: ``f = f(x) + g_fixed(x)·u_fixed`` and ``g = g_free(x)``
    (e.g. the intersection controller (2.26)–(2.28) fixes ω to its nominal value and decides only a).
    ``u_fixed`` is the full-length control with the fixed entries set and the free ones zero.
    """

    t: float
    x: np.ndarray
    u_nominal: np.ndarray  # nominal values of the free controls
    spec: SafetySpec
    f: np.ndarray  # effective drift, (n,)
    g: np.ndarray  # effective input matrix over the free controls, (n, m_free)
    dt: float
    free: np.ndarray | None = None  # indices of the decided controls (None: all)
    u_fixed: np.ndarray | None = None
    _regressor: np.ndarray | None = field(default=None, repr=False)
    #: per-step memo for values several conditions share (e.g. an estimator's error box); dies with the step
    memo: dict = field(default_factory=dict, repr=False)

    @property
    def regressor(self) -> np.ndarray:
        """Δ(x) of the known model, evaluated once per step and shared by all conditions."""
        if self._regressor is None:
            self._regressor = self.spec.model.regressor(self.x)
        return self._regressor

    @classmethod
    def build(
        cls,
        spec: SafetySpec,
        t: float,
        x: np.ndarray,
        u_nominal: np.ndarray,
        dt: float,
        free: np.ndarray | None = None,
        fixed: np.ndarray | None = None,
    ) -> "StepContext":
        return cls.from_plan(spec, t, x, u_nominal, dt, cls.split_plan(spec, free, fixed))

    @staticmethod
    def split_plan(spec: SafetySpec, free: np.ndarray | None, fixed: np.ndarray | None) -> tuple | None:
        """What :meth:`build` needs about a free/fixed split, computed once (a filter keeps it)."""
        if free is None:
            return None
        fixed = np.asarray(fixed, dtype=int)
        return free, fixed, spec.input_bounds.lower[fixed], spec.input_bounds.upper[fixed]

    @classmethod
    def from_plan(cls, spec: SafetySpec, t: float, x: np.ndarray, u_nominal: np.ndarray, dt: float, split: tuple | None) -> "StepContext":
        model = spec.model
        f, g = model.f(x), model.g(x)
        if split is None:
            return cls(t=t, x=x, u_nominal=u_nominal, spec=spec, f=f, g=g, dt=dt)
        free, fixed, lo, hi = split
        u_fixed = np.zeros(u_nominal.shape)
        u_fixed[fixed] = np.minimum(np.maximum(u_nominal[fixed], lo), hi)
        return cls(
            t=t, x=x, u_nominal=u_nominal[free], spec=spec, f=f + g @ u_fixed, g=g[:, free], dt=dt, free=free, u_fixed=u_fixed
        )

    def drift_jacobian(self) -> np.ndarray:
        """∂f_eff/∂x = ∂f/∂x + ∂g/∂x·u_fixed (needed by higher-order conditions)."""
        model = self.spec.model
        J = model.f_jacobian(self.x)
        if self.u_fixed is not None and np.any(self.u_fixed):
            J = J + np.einsum("ijk,j->ik", model.g_jacobian(self.x), self.u_fixed)
        return J


@dataclass
class ConditionRows:
    """Rows ``A_u u + A_z z ≥ b`` with one label and one diagnostic value (e.g. h) per row."""

    A_u: np.ndarray  # (k, m)
    A_z: np.ndarray  # (k, e) on this condition's own variables
    b: np.ndarray  # (k,)
    labels: tuple[str, ...]
    values: np.ndarray  # (k,) the function value each row protects (h_i, V, ...)
    extra: dict = field(default_factory=dict)


def diagnostic_labels(labels) -> list[str]:
    """The ``info["safety"]["conditions"]`` keys of a filter's rows, in row order: a label already
    used (two conditions guarding the same constraint, as in a composite filter) gets ``#row``."""
    out: list[str] = []
    for r, label in enumerate(labels):
        out.append(f"{label}#{r}" if label in out else label)
    return out


@dataclass(frozen=True)
class LieRow:
    """One row in the Lie-derivative form shared by the standard CBF and CLF conditions:

        s·L_g φ·u + Σ_j c_j·z_j ≥ −s·(∂φ/∂t + L_f φ + T(φ) + κ(φ)),

    with s = +1 for a barrier h (T is the parameter treatment's lower bound of ∂h/∂x·Δ(x)θ, κ the
    class-K α of (2.4), or None for the relaxed row (3.60e)) and s = −1 for a Lyapunov function V
    (T the upper bound, κ the decay rate of (3.60d)). Each c_j multiplies one of the condition's own
    extra variables: a constant, or None for φ itself (the h·δ_i of (3.60e)).

    ``shift`` (optional) replaces φ by φ − s(t) throughout, value and ∂φ/∂t alike: it returns
    (s(t), ṡ(t)) — the shrunk barrier h_r = h − ½ηᵀΓ⁻¹η of the robust-adaptive CBF (3.10), (3.51).

    ``term`` (optional) is one more state-dependent drift term E(t, x, ∂φ/∂x) inside the
    parentheses, after T and before κ — the Itô correction ½Tr(σᵀ∂²φ/∂x²σ) of the generator (5.3)
    in the S-CBF row (5.6), ZHA's disturbance terms ∂φ/∂x·d̂ ∓ ‖∂φ/∂x‖γ; it is called with the state
    as an array and the gradient as a list of floats and returns a float.

    ``reported`` (optional) maps φ to the row's diagnostic value when that is not φ itself — the
    RA-CBF row (5.12) on B reports h(I_L) of (5.13).

    A condition that states its rows this way (:meth:`Condition.lie_rows`) lets the filter compile
    its whole step into one fused function (:mod:`wrappers.compiled_step`).
    """

    function: ScalarFunction
    sign: float
    parameters: "ParameterTreatment | None"
    kappa: "ClassK | None"
    z_coefficients: tuple[tuple[int, float | None], ...]
    label: str
    shift: "Callable[[float], tuple[float, float]] | None" = None
    term: "Callable[[float, np.ndarray, list[float]], float] | None" = None
    reported: "Callable[[float], float] | None" = None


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

    def lie_rows(self) -> tuple[LieRow, ...] | None:
        """The same rows as :meth:`rows` in the declarative :class:`LieRow` form, or None.

        Asked once after :meth:`bind`. The filter compiles the rows when every condition returns
        them and every parameter treatment can be written as an expression (see
        :meth:`~wrappers.cbf.uncertainty.ParameterTreatment.expression`); the test suite checks the
        compiled step agrees with :meth:`rows`.
        """
        return None
