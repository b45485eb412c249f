"""The robust-adaptive CBF condition (thesis Theorem 3.5, (3.51)) and the estimator-based
parameter treatments it and the Chapter 3 CLF rows use.

With an estimator providing θ̂, Γ (diagonal) and a componentwise error bound η(t) (‖θ̃‖∞ ≤ η):

* shrunk barrier (3.10) with ϑ → η(t):   h_r(t, x) = h(x) − ½ηᵀΓ⁻¹η
* worst case over the estimate's box (3.53), projected onto Θ:
      ν(θ̂) = Σ_i min{C_i·P_Θ(θ̂_i − η_i), C_i·P_Θ(θ̂_i + η_i)},   C = L_Δh = ∂h/∂x·Δ(x)
* condition (3.51):
      ∂h/∂t + L_f h + ν(θ̂) − ηᵀΓ⁻¹η̇ + L_g h·u ≥ −α(h_r)          (ηᵀΓ⁻¹η̇ = Tr(Γ⁻¹)ηη̇ for η·1)
  or, relaxed as in the §3.4.1 QP (3.60e),  … ≥ −δ_i·h_r with δ_i ≥ δ_min.

Sign note: (3.51) prints r = Tr(Γ⁻¹)ηη̇ + ν on the right-hand side; its proof needs ν as a lower
bound of L_Δh·θ* on the *left* (L_F h ≥ L_f h + ν), which is what is implemented (as in the
author's code).

Remark 3.7 (``high_order``): for a constraint of relative degree 2 whose first derivative sees
neither u nor θ (∂h/∂x·g(x) = 0 and ∂h/∂x·Δ(x) = 0, e.g. drag entering a velocity row and h on
position), h_r is differentiated once more ("continuing to differentiate h and η"):
      ḣ_r = L_f h − ηᵀΓ⁻¹η̇                                        (exactly known)
      ḧ_r = ∂(L_f h)/∂x·(f + g u + Δθ*) − (η̇ᵀΓ⁻¹η̇ + ηᵀΓ⁻¹η̈)
and the row is ḧ_r + k₁ḣ_r + k₀h_r ≥ 0 with ∂(L_f h)/∂x·Δθ* replaced by its (3.53) worst case ν₂(θ̂)
(the same argument as the proof of Theorem 3.5, applied to the row C = ∂(L_f h)/∂x·Δ):
      L_f²h + L_g L_f h·u + ν₂(θ̂) − (η̇ᵀΓ⁻¹η̇ + ηᵀΓ⁻¹η̈) + k₁(L_f h − ηᵀΓ⁻¹η̇) + k₀·h_r ≥ 0.
It needs ∂f/∂x and ∂²h/∂x². Why it keeps h_r ≥ 0: write s² + k₁s + k₀ = (s + λ₁)(s + λ₂) with real
roots λ₁ ≥ λ₂ > 0 (k₁² ≥ 4k₀; complex roots let h_r oscillate through zero, so they are refused) and
ψ = ḣ_r + λ₁h_r. The row is ψ̇ + λ₂ψ ≥ 0, so ψ(0) ≥ 0 gives ψ ≥ 0, i.e. ḣ_r ≥ −λ₁h_r, and h_r(0) ≥ 0
gives h_r ≥ 0. Both premises, h_r(x₀) ≥ 0 and ψ(x₀) ≥ 0, are checked at reset. A Remark 3.7 row
reports ψ as its diagnostic value (the function it keeps ≥ 0).

Unmodelled disturbance (``disturbance_bound``, robust CBF (4.30)): for ẋ = … + d(t, x) with a known
componentwise bound |d_j| ≤ C_j(x), each row adds the worst case of L_d: −Σ_j|∂h/∂x_j|·C_j (b_c of
(4.30), with a state-dependent C — its proof needs |L_d h| ≤ b_c only pointwise), and a Remark 3.7
row −Σ_j|∂(L_f h)/∂x_j|·C_j (d must not enter ḣ: ∂h/∂x_j·C_j = 0, checked). These rows take the
general path.

Compiled form: ψ̇ + λ₂ψ ≥ 0 is the first-order row of φ = L_f h + λ₁h shifted by s(t)
(:mod:`wrappers.cbf.second_order`), which :meth:`RobustAdaptiveCBF.lie_rows` states for constraints
that publish their derivatives on floats (``sparse_derivatives_floats``, e.g. the quadrotor's
altitude and tilt barriers) on a model with ``drift_jacobian_rows_floats``; for those the premise
∂h/∂x·g = ∂h/∂x·Δ = 0 is structural and checked at reset. Other relative-degree-2 constraints take
the general path, which checks it every step.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from safe_envs.errors import ConfigError
from safe_envs.expressions import clipped, publishes
from wrappers.cbf.base import Condition, ConditionRows, DecisionVariable, LieRow, StepContext, relaxation_gains
from wrappers.cbf.class_k import ClassK, Linear
from wrappers.cbf.second_order import DriftDerivative
from wrappers.cbf.uncertainty import ParameterTreatment, box_extremum
from wrappers.estimators.base import STEP_FLOATS, reads_step_floats, step_float_index
from wrappers.estimators.fixed_time import AssumptionError


def project_onto_box(theta: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """P_Θ of (3.53) for a box Θ: the Euclidean projection, i.e. componentwise clipping."""
    return np.minimum(np.maximum(theta, lower), upper)


def has_scalar_error_bound(estimator) -> bool:
    """Whether the estimator's error bound is the scalar η(t)·1 of Corollaries 3.1/3.2 (a structural
    fact, fixed at construction): then ½ηᵀΓ⁻¹η = ½Tr(Γ⁻¹)η²."""
    return hasattr(estimator, "error_bound_model") and getattr(estimator, "error_bound_kind", "continuous") == "continuous"


def _estimator_box(estimator) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(estimator.lower, float), np.asarray(estimator.upper, float)


SEQUENTIAL_SUM_LIMIT = 8
"""numpy adds fewer than 8 float64 left to right (more with 8 partial sums), so a float sum of fewer
terms written left to right equals ``float(np.sum(...))`` of the same array bit for bit."""


def _array_sum(terms: list[float]) -> float:
    """``float(np.sum(np.array(terms)))`` bit for bit: left to right below :data:`SEQUENTIAL_SUM_LIMIT`."""
    if len(terms) >= SEQUENTIAL_SUM_LIMIT:
        return float(np.sum(terms))
    total = terms[0]
    for v in terms[1:]:
        total += v
    return total


def shrink_terms(estimator, t: float, second: bool = False) -> tuple[float, float, float]:
    """s = ½ηᵀΓ⁻¹η (3.10), its rate ṡ = ηᵀΓ⁻¹η̇ (3.55) and (``second``, Remark 3.7) s̈ = η̇ᵀΓ⁻¹η̇ + ηᵀΓ⁻¹η̈,
    on floats from the estimator's float forms (s̈ = 0.0 unless ``second``).

    For the scalar bound η(t)·1 these are ½Tr(Γ⁻¹)η², Tr(Γ⁻¹)ηη̇ and Tr(Γ⁻¹)(η̇² + ηη̈); otherwise the
    componentwise sums, in numpy's summation order (:func:`_array_sum`) so that they equal the array
    forms Σ_i Γ⁻¹_ii η_i² etc. :class:`ShrinkShift` writes the same operations as source.
    """
    eta, eta_dot = estimator.error_bound_floats(t)
    if has_scalar_error_bound(estimator):
        trace, e, ed = estimator.gamma_inverse_trace(), eta[0], eta_dot[0]
        accel = trace * (ed * ed + e * estimator.error_bound_accel_floats(t)[0]) if second else 0.0
        return 0.5 * trace * e * e, trace * e * ed, accel
    ginv = estimator.gamma_inverse_floats()
    shrink = 0.5 * _array_sum([g * e * e for g, e in zip(ginv, eta)])
    rate = _array_sum([g * e * ed for g, e, ed in zip(ginv, eta, eta_dot)])
    if not second:
        return shrink, rate, 0.0
    eta_ddot = estimator.error_bound_accel_floats(t)
    return shrink, rate, _array_sum([g * (ed * ed + e * ea) for g, e, ed, ea in zip(ginv, eta, eta_dot, eta_ddot)])


class ShrinkShift:
    """The :class:`~wrappers.cbf.base.LieRow` shift of the shrunk barrier h_r = h − ½ηᵀΓ⁻¹η (3.10):
    (s, ṡ) = (½ηᵀΓ⁻¹η, ηᵀΓ⁻¹η̇) of :func:`shrink_terms`, or, with ``lambda1`` (the compiled Remark 3.7
    row, :mod:`wrappers.cbf.second_order`), (ṡ + λ₁s, s̈ + λ₁ṡ) so that φ − s = ψ.

    Its :meth:`expression` writes the arithmetic of :func:`shrink_terms` into the compiled step, on
    the estimator's float forms read once per step and shared with :class:`ErrorBoxParameters`."""

    def __init__(self, estimator, lambda1: float | None = None) -> None:
        self.estimator = estimator
        self.lambda1 = None if lambda1 is None else float(lambda1)

    def __call__(self, t: float) -> tuple[float, float]:
        shrink, rate, accel = shrink_terms(self.estimator, t, second=self.lambda1 is not None)
        if self.lambda1 is None:
            return shrink, rate
        return rate + self.lambda1 * shrink, accel + self.lambda1 * rate

    def expression(self, code) -> tuple[str, str] | None:
        """(s, ṡ) as source, or None (then the compiled step calls this object) for p ≥ 8 parameters;
        the literals ("0.0", "0.0") for an error bound fixed at η = η̇ (= η̈) = +0.0, where every term
        of :func:`shrink_terms` is a product with a finite Γ⁻¹ entry (Γ is positive definite,
        :func:`~wrappers.estimators.fixed_time.diagonal_gain`) and a +0.0, so s and ṡ are +0.0 at
        every step (and ṡ + λ₁s, s̈ + λ₁ṡ with them)."""
        est, second = self.estimator, self.lambda1 is not None
        fixed = fixed_error_bound(est)
        if fixed is not None and all(v == 0.0 and math.copysign(1.0, v) > 0 for v in [*fixed[0], *fixed[1], *(fixed[2] if second else ())]):
            return "0.0", "0.0"
        p = getattr(est, "p", None)
        if has_scalar_error_bound(est):
            trace = estimator_entry(est, "gamma_inverse_trace", code)
            e, ed = estimator_entry(est, "eta", code), estimator_entry(est, "eta_rate", code)
            shrink = code.once(("shrink", id(est)), f"0.5 * {trace} * {e} * {e}")
            rate = code.once(("shrink-rate", id(est)), f"{trace} * {e} * {ed}")
            if second:
                ea = estimator_entry(est, "eta_accel", code)
                accel = code.once(("shrink-accel", id(est)), f"{trace} * ({ed} * {ed} + {e} * {ea})")
        else:
            if p is None or p >= SEQUENTIAL_SUM_LIMIT:
                return None
            k = range(p)
            g = [estimator_entry(est, "gamma_inverse", code, i) for i in k]
            e = [estimator_entry(est, "eta", code, i) for i in k]
            ed = [estimator_entry(est, "eta_rate", code, i) for i in k]
            shrink = code.once(("shrink", id(est)), f"0.5 * ({' + '.join(f'{g[i]} * {e[i]} * {e[i]}' for i in k)})")
            rate = code.once(("shrink-rate", id(est)), " + ".join(f"{g[i]} * {e[i]} * {ed[i]}" for i in k))
            if second:
                ea = [estimator_entry(est, "eta_accel", code, i) for i in k]
                accel = code.once(("shrink-accel", id(est)), " + ".join(f"{g[i]} * ({ed[i]} * {ed[i]} + {e[i]} * {ea[i]})" for i in k))
        if not second:
            return shrink, rate
        lam = code.constant(self.lambda1)
        return f"{rate} + {lam} * {shrink}", f"{accel} + {lam} * {rate}"

    def __repr__(self) -> str:
        return f"ShrinkShift({self.estimator.name}{'' if self.lambda1 is None else f', lambda1={self.lambda1}'})"


_FLOAT_FORMS = {
    # name → (the estimator's float method, the call's arguments): per-step state of the compiled step
    "theta_hat": ("theta_hat_floats", ""),
    "error_bound": ("error_bound_floats", "t"),
    "error_bound_accel": ("error_bound_accel_floats", "t"),
    "box": ("box_floats", ""),
    "gamma_inverse": ("gamma_inverse_floats", ""),
    "gamma_inverse_trace": ("gamma_inverse_trace", ""),
}


def estimator_floats(estimator, name: str, code) -> str:
    """The variable of the compiled step holding the estimator's float form ``name`` (:data:`_FLOAT_FORMS`),
    read once per step and shared by every row and treatment that uses it."""
    method, args = _FLOAT_FORMS[name]
    return code.once((name, id(estimator)), f"{code.bind(name, getattr(estimator, method))}({args})")


_ENTRIES = {
    # entry name → (the float form holding it, its index into that form's value given the entry's i)
    "eta": ("error_bound", "[0][{i}]"),
    "eta_rate": ("error_bound", "[1][{i}]"),
    "eta_accel": ("error_bound_accel", "[{i}]"),
    "theta_hat": ("theta_hat", "[{i}]"),
    "gamma_inverse": ("gamma_inverse", "[{i}]"),
    "gamma_inverse_trace": ("gamma_inverse_trace", ""),
    "lower": ("box", "[0][{i}]"),
    "upper": ("box", "[1][{i}]"),
}


def fixed_error_bound(estimator) -> tuple[list[float], list[float], list[float]] | None:
    """The estimator's :meth:`~wrappers.estimators.base.Estimator.fixed_error_bound_floats` (η, η̇, η̈), or
    None — also when a subclass redefines the bound but inherits that statement of it."""
    if not publishes(estimator, "fixed_error_bound_floats", "error_bound", "error_bound_rate", "error_bound_floats", "error_bound_accel_floats"):
        return None
    return estimator.fixed_error_bound_floats()


_FIXED_BOUND_ENTRIES = {"eta": 0, "eta_rate": 1, "eta_accel": 2}


def estimator_entry(estimator, name: str, code, i: int = 0) -> str:
    """A local of the compiled step holding entry ``i`` of the estimator's per-step quantity ``name``
    (:data:`_ENTRIES`: η_i, η̇_i, η̈_i, θ̂_i, (Γ⁻¹)_ii, Tr Γ⁻¹, the box's lower_i / upper_i), set once per step.

    From an estimator that pushes its floats (:func:`~wrappers.estimators.base.reads_step_floats`) the
    step makes one call, ``step_floats(t)``, and unpacks the entries it uses from that tuple; from any
    other, it calls each float form once (:func:`estimator_floats`) and indexes it. η, η̇ and η̈ of an
    error bound that never moves (:func:`fixed_error_bound`) are constants of the step."""
    if name in _FIXED_BOUND_ENTRIES:
        fixed = fixed_error_bound(estimator)
        if fixed is not None:
            return code.constant(fixed[_FIXED_BOUND_ENTRIES[name]][i])
    key = ("estimator-entry", id(estimator), name, i)
    if name in STEP_FLOATS and reads_step_floats(estimator):
        floats = code.once(("step-floats", id(estimator)), f"{code.bind('step_floats', estimator.step_floats)}(t)")
        return code.once(key, f"{floats}[{step_float_index(name, i, estimator.p)}]")
    form, index = _ENTRIES[name]
    return code.once(key, f"{estimator_floats(estimator, form, code)}{index.format(i=i)}")


class ErrorBoxParameters(ParameterTreatment):
    """ν of (3.53): the worst case of c·θ over [P_Θ(θ̂ − η), P_Θ(θ̂ + η)] (min for a barrier, max for a CLF).

    Θ is the estimator's current admissible box (``estimator.lower/upper``: the scenario's Θ, or a
    set-membership estimate of it). With η ≥ width of Θ this is the purely robust worst case over Θ.
    """

    def __init__(self, estimator) -> None:
        self.estimator = estimator

    def interval(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        est = self.estimator
        lo, hi = _estimator_box(est)
        theta, eta = est.theta_hat, est.error_bound(t)
        return project_onto_box(theta - eta, lo, hi), project_onto_box(theta + eta, lo, hi)

    def _step_interval(self, ctx: StepContext) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`interval` at this step, computed once for all the rows that use it."""
        key = ("error_box", id(self))
        if key not in ctx.memo:
            ctx.memo[key] = self.interval(ctx.t)
        return ctx.memo[key]

    def term(self, ctx: StepContext, c: np.ndarray, lower: bool) -> float:
        a, b = self._step_interval(ctx)
        ca, cb = c * a, c * b
        return float(np.sum(np.minimum(ca, cb)) if lower else np.sum(np.maximum(ca, cb)))

    def terms(self, ctx: StepContext, C: np.ndarray, lower: bool) -> np.ndarray:
        a, b = self._step_interval(ctx)
        ca, cb = C * a, C * b
        return (np.minimum(ca, cb) if lower else np.maximum(ca, cb)).sum(axis=-1)

    def expression(self, c, lower, code):
        """(3.53) on the estimator's float forms: P_Θ(θ̂ ∓ η) per component written out (the clipping of
        :func:`project_onto_box`), once per step for all rows."""
        est = self.estimator
        fixed = est.fixed_box_floats()
        ends = []
        for i in range(len(c)):
            if fixed is not None:  # Θ never moves: its bounds are constants of the generated step
                lo, hi = code.constant(fixed[0][i]), code.constant(fixed[1][i])
            else:
                lo, hi = estimator_entry(est, "lower", code, i), estimator_entry(est, "upper", code, i)
            theta, eta = estimator_entry(est, "theta_hat", code, i), estimator_entry(est, "eta", code, i)
            for side, op in (("lower", "-"), ("upper", "+")):
                shifted = code.once(("error-box-shifted", id(est), side, i), f"{theta} {op} {eta}")
                ends.append(code.once(("error-box", id(est), side, i), clipped(shifted, lo, hi)))
        return box_extremum(c, ends[0::2], ends[1::2], lower)

    def __repr__(self) -> str:
        return f"ErrorBoxParameters({self.estimator.name})"


class EstimatedParameters(ParameterTreatment):
    """Certainty equivalence: c·θ̂ with the estimator's current θ̂ (aCLF of [32], RaCBF of [198])."""

    def __init__(self, estimator) -> None:
        self.estimator = estimator

    def term(self, ctx, c, lower):
        return float(c @ self.estimator.theta_hat)

    def expression(self, c, lower, code):
        return " + ".join(f"{ci} * {estimator_entry(self.estimator, 'theta_hat', code, i)}" for i, ci in enumerate(c) if ci != "0.0") or "0.0"

    def __repr__(self) -> str:
        return f"EstimatedParameters({self.estimator.name})"


class RobustAdaptiveCBF(Condition):
    """Condition (3.51) on the shrunk barrier h_r = h − ½η(t)ᵀΓ⁻¹η(t) (see the module docstring).

    ``estimator`` provides ``theta_hat``, ``gamma`` (diagonal Γ), ``error_bound(t)``,
    ``error_bound_rate(t)`` (and ``error_bound_accel(t)`` for ``high_order``) and its box
    ``lower``/``upper``. ``parameters`` defaults to :class:`ErrorBoxParameters` (3.53).
    ``disturbance_bound`` (x ↦ C(x)) adds the robust term of (4.30) for an unmodelled disturbance.

    At every reset the premise x₀ ∈ S_r (h(x₀) ≥ ½η(0)ᵀΓ⁻¹η(0), (3.9)) is checked and an
    :class:`~wrappers.estimators.fixed_time.AssumptionError` raised if it fails.
    """

    name = "racbf"

    def __init__(
        self,
        estimator,
        constraint_names: Sequence[str] | None = None,
        alpha: ClassK | None = None,
        relaxation: dict | None = None,
        high_order: dict | None = None,
        parameters: ParameterTreatment | None = None,
        disturbance_bound=None,
    ) -> None:
        self.estimator = estimator
        #: x ↦ C(x) ≥ 0 (n,), |d_j| ≤ C_j for an unmodelled disturbance d (module docstring), or None
        self.disturbance_bound = disturbance_bound
        self.constraint_names = constraint_names
        self.alpha = alpha if alpha is not None else Linear(1.0)
        if relaxation is not None:
            unknown = set(relaxation) - {"delta_min", "weight"}
            if unknown:
                raise ConfigError(f"relaxation takes delta_min and weight, got {sorted(unknown)}")
            self.delta_min, self.weight = relaxation_gains(relaxation.get("delta_min", 1.0), relaxation.get("weight", 10.0))
        self.relaxed = relaxation is not None
        if high_order is not None:
            unknown = set(high_order) - {"k0", "k1"}
            if unknown:
                raise ConfigError(f"high_order takes k0 and k1, got {sorted(unknown)}")
            self.k0, self.k1 = float(high_order.get("k0", 1.0)), float(high_order.get("k1", 2.0))
            if not (self.k0 > 0 and self.k1 > 0):
                raise ConfigError(f"high_order gains must be positive, got k0={self.k0}, k1={self.k1}")
            disc = self.k1 * self.k1 - 4.0 * self.k0
            if disc < 0:
                raise ConfigError(
                    f"high_order needs real roots of s² + k1·s + k0 (k1² ≥ 4·k0), got k1={self.k1}, k0={self.k0}: "
                    "with complex roots ḧ_r + k1ḣ_r + k0h_r ≥ 0 lets h_r oscillate below zero"
                )
            #: the roots λ₁ ≥ λ₂ of s² + k₁s + k₀; the row keeps ψ = ḣ_r + λ₁h_r ≥ 0 (module docstring)
            self.lambda1 = 0.5 * (self.k1 + float(np.sqrt(disc)))
            self.lambda2 = 0.5 * (self.k1 - float(np.sqrt(disc)))
        self.high_order = high_order is not None
        self.parameters = parameters if parameters is not None else ErrorBoxParameters(estimator)

    def bind(self, spec) -> None:
        if not spec.model.has_regressor:
            raise ConfigError(
                f"the robust-adaptive CBF treats parametric uncertainty Δ(x)θ; {type(spec.model).__name__} has no regressor"
            )
        names = spec.names if self.constraint_names is None else tuple(self.constraint_names)
        self._constraints = tuple(spec.constraint(n) for n in names)
        if not self._constraints:
            raise ConfigError("RobustAdaptiveCBF needs at least one constraint")
        for c in self._constraints:
            if c.relative_degree == 2 and not self.high_order:
                raise ConfigError(f"constraint {c.name!r} has relative degree 2: pass high_order={{'k1': ..., 'k0': ...}} (Remark 3.7)")
            if c.relative_degree == 2 and c.time_varying:
                raise ConfigError(f"high_order (Remark 3.7) is implemented for time-invariant constraints; {c.name!r} varies with t")
            if c.relative_degree > 2:
                raise ConfigError(f"constraint {c.name!r} has relative degree {c.relative_degree} > 2, which this condition does not treat")
        self._spec = spec
        #: ∂(L_f h)/∂x on floats (DriftDerivative with λ = 0) for the constraints that publish their derivatives
        self._lf_floats = {
            c.name: DriftDerivative(c, spec.model, 0.0) for c in self._constraints if c.relative_degree == 2 and self._compiles_second_order(c)
        }

    def extra_variables(self):
        if not self.relaxed:
            return ()
        return tuple(
            DecisionVariable(f"delta:{c.name}", lower=self.delta_min, upper=np.inf, weight=self.weight) for c in self._constraints
        )

    def _shrink(self, t: float) -> tuple[float, float, float]:
        """½ηᵀΓ⁻¹η, its rate ηᵀΓ⁻¹η̇ (3.55) and (for high_order) its second derivative (:func:`shrink_terms`)."""
        return shrink_terms(self.estimator, t, second=self.high_order)

    def _compiles_second_order(self, c) -> bool:
        return hasattr(c, "sparse_derivatives_floats") and hasattr(self._spec.model, "drift_jacobian_rows_floats")

    def lie_rows(self):
        if self.disturbance_bound is not None:  # its |∂h/∂x|·C term has no LieRow form: the general path
            return None
        kappa = None if self.relaxed else self.alpha
        # one shift object per kind for all rows: the compiled step evaluates it once per step
        shift = ShrinkShift(self.estimator)
        shift2 = ShrinkShift(self.estimator, self.lambda1) if self.high_order else None
        rows = []
        for i, c in enumerate(self._constraints):
            label = f"{self.name}:{c.name}"
            if c.relative_degree == 2:
                if not self._compiles_second_order(c):  # the general path (module docstring)
                    return None
                phi = DriftDerivative(c, self._spec.model, self.lambda1)
                rows.append(LieRow(phi, 1.0, self.parameters, Linear(self.lambda2), (), label, shift2))
            else:
                rows.append(LieRow(c, 1.0, self.parameters, kappa, ((i, None),) if self.relaxed else (), label, shift))
        return tuple(rows)

    def reset(self, t, x):
        shrink, shrink_rate, _ = self._shrink(t)
        model = self._spec.model
        for c in self._constraints:
            h = float(c.value(t, x))
            if h < shrink:
                raise AssumptionError(
                    f"x₀ is outside the shrunk set S_r (3.9) for {c.name!r}: h(x₀) = {h:.4g} < ½η(0)ᵀΓ⁻¹η(0) = {shrink:.4g}; "
                    "increase Γ (k_gamma) or start further from the boundary"
                )
            if c.relative_degree == 2:
                grad = c.grad(t, x)
                self._check_second_order(c, grad, model.g(x), model.regressor(x))
                psi = float(grad @ model.f(x)) - shrink_rate + self.lambda1 * (h - shrink)
                if psi < 0:
                    raise AssumptionError(
                        f"x₀ is outside the set the Remark 3.7 row keeps invariant for {c.name!r}: "
                        f"ψ = ḣ_r + λ₁h_r = {psi:.4g} < 0 (λ₁ = {self.lambda1:.4g}); start moving away from the boundary "
                        "or raise k1/k0"
                    )

    def rows(self, ctx: StepContext) -> ConditionRows:
        shrink, shrink_rate, shrink_accel = self._shrink(ctx.t)
        Delta = ctx.regressor
        bound_d = None if self.disturbance_bound is None else np.asarray(self.disturbance_bound(ctx.x), dtype=float)
        k = len(self._constraints)
        h_r = np.empty(k)
        drift = np.empty(k)
        lg = np.empty((k, ctx.g.shape[-1]))
        for i, c in enumerate(self._constraints):
            grad = c.grad(ctx.t, ctx.x)
            h = float(c.value(ctx.t, ctx.x))
            h_r[i] = h - shrink
            if c.relative_degree == 2:
                drift[i], lg[i], h_r[i] = self._second_order_terms(ctx, c, grad, Delta, h_r[i], shrink_rate, shrink_accel, bound_d)
                continue
            dh = grad @ ctx.f + (c.time_derivative(ctx.t, ctx.x) if c.time_varying else 0.0)
            drift[i] = dh + self.parameters.term(ctx, grad @ Delta, lower=True) - shrink_rate
            if bound_d is not None:
                drift[i] -= float(np.abs(grad) @ bound_d)  # b_c of (4.30)
            lg[i] = grad @ ctx.g
        labels = tuple(f"{self.name}:{c.name}" for c in self._constraints)
        second = np.array([c.relative_degree == 2 for c in self._constraints])
        if self.relaxed:
            # the δ_i·h_r relaxation (3.60e) applies to first-order rows; Remark 3.7 rows carry k₀h_r in the drift
            A_z = np.diag(np.where(second, 0.0, h_r))
            return ConditionRows(A_u=lg, A_z=A_z, b=-drift, labels=labels, values=h_r)
        b = -(drift + np.where(second, 0.0, self.alpha(h_r)))
        return ConditionRows(A_u=lg, A_z=np.zeros((k, 0)), b=b, labels=labels, values=h_r)

    def _second_order_terms(self, ctx, c, grad, Delta, h_r, shrink_rate, shrink_accel, bound_d=None):
        """Remark 3.7: drift and L_gL_f h of  ḧ_r + k₁ḣ_r + k₀h_r ≥ 0  (θ enters only at the second
        derivative), and the row's value ψ = ḣ_r + λ₁h_r."""
        self._check_second_order(c, grad, ctx.g, Delta)
        lf_h = float(grad @ ctx.f)
        d_lf_h = self._drift_gradient(ctx, c, grad)
        lf2_h = float(d_lf_h @ ctx.f)
        nu2 = self.parameters.term(ctx, d_lf_h @ Delta, lower=True)
        drift = lf2_h + nu2 - shrink_accel + self.k1 * (lf_h - shrink_rate) + self.k0 * h_r
        if bound_d is not None:
            if float(np.abs(grad) @ bound_d) > 0.0:
                raise AssumptionError(f"the disturbance bound of {c.name!r} enters ḣ (∂h/∂x_j·C_j ≠ 0), which the Remark 3.7 row treats as known")
            drift -= float(np.abs(d_lf_h) @ bound_d)  # (4.30)'s b_c at the second derivative
        return drift, d_lf_h @ ctx.g, lf_h - shrink_rate + self.lambda1 * h_r

    def _drift_gradient(self, ctx: StepContext, c, grad: np.ndarray) -> np.ndarray:
        """∂(L_f h)/∂x = (∂²h/∂x²)f + (∂f/∂x)ᵀ∂h/∂x: closed forms on floats where the constraint
        publishes them (module docstring, compiled form), else the array methods."""
        if c.name in self._lf_floats:
            return np.array(self._lf_floats[c.name].evaluate(ctx.t, ctx.x.tolist())[1])
        return ctx.f @ c.hessian(ctx.t, ctx.x) + grad @ ctx.drift_jacobian()

    @staticmethod
    def _check_second_order(c, grad, g, Delta) -> None:
        """The premise of the Remark 3.7 row: neither u nor θ enters ḣ (∂h/∂x·g = 0, ∂h/∂x·Δ = 0)."""
        tol = 1e-9 * (1.0 + float(np.max(np.abs(grad))))
        if np.max(np.abs(grad @ g), initial=0.0) > tol:
            raise AssumptionError(
                f"{c.name!r} is declared relative degree 2, but u enters its first derivative (∂h/∂x·g(x) ≠ 0)"
            )
        if np.max(np.abs(grad @ Delta), initial=0.0) > tol:
            raise AssumptionError(
                f"high_order (Remark 3.7) needs θ to enter only the second derivative of {c.name!r}, "
                "but ∂h/∂x·Δ(x) ≠ 0: θ enters ḣ, which the row treats as exactly known"
            )
