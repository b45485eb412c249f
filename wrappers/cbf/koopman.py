"""CBF conditions on a Koopman disturbance estimate d̂ (thesis §4.3) for plants (4.28).

For each barrier h (the future-focused form (2.17) of a static-circle constraint, or any
relative-degree-1 constraint) and the estimator's d̂(x) and bound ξ(t) (‖d − d̂‖∞ ≤ ξ):

* ``"naive"`` — d̂ taken as exact:  L_f h + L_g h u + ∂h/∂x d̂ ≥ −α(h)   (the literature's
  Koopman CBF, the DD-KM / DD-KG controllers of §4.4.2);
* ``"robust"`` — (4.48): L_f h + L_g h u + ∂h/∂x d̂ − b_c(t) ≥ −α(h), b_c = |∂h/∂x| ξ(t)·1 (4.49);
* ``"robust-adaptive"`` — (4.51) on h_r = h − ½ξᵀΩ⁻¹ξ, ξ = ξ(t)·1 (4.50):
  L_f h + L_g h u + ∂h/∂x d̂ − Tr(Ω⁻¹)ξξ̇ − b_c(t) ≥ −α(h_r), Ω diagonal (so ξᵀΩ⁻¹ξ = Tr(Ω⁻¹)ξ²).
  The ∂h/∂x d̂ term is kept as in the proof of Theorem 4.3 (the printed (4.51) folds it into r).

With ``estimator=None`` d̂ = 0 (the nominal model only).

``rows(...).extra["koopman"]`` (copied into ``info["safety"]`` by the filter) carries the d̂(x)
and ξ(t) the rows used: ``{"disturbance_estimate": [...] | None, "error_bound": float | None}``.

The rows are a pure function of the step (d̂(x) of the estimator's current L̂, and ξ(t), ξ̇(t) of
:meth:`~wrappers.estimators.koopman.KoopmanGeneratorEstimator.bound`, which changes no state).
:meth:`KoopmanCBF.float_rows` hands them to the filter's float step (:mod:`wrappers.float_step`);
they are kept for the step (:class:`~wrappers.cbf.step_rows.StepRows`, cleared when the estimator
has moved: ``observe`` runs after every estimator update) so the general path, asked after a failed
float solve, does not compute d̂ again.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from safe_envs.constraints.future_focused import Horizon
from safe_envs.constraints.static_obstacle import CircleExterior
from safe_envs.errors import ConfigError
from wrappers.cbf.base import Condition, ConditionRows, Measurement, StepContext
from wrappers.cbf.class_k import ClassK, Linear
from wrappers.cbf.step_rows import StepRows
from wrappers.float_step import FloatRows

MODES = ("naive", "robust", "robust-adaptive")


def koopman_barriers(spec, horizon: Horizon, names: Sequence[str] | None = None) -> tuple:
    """The barriers the conditions use: the FF form (2.17) of each :class:`CircleExterior`, and
    relative-degree-1 constraints as they are. Anything else is a :class:`ConfigError`."""
    chosen = spec.constraints if names is None else tuple(spec.constraint(n) for n in names)
    out = []
    for c in chosen:
        if isinstance(c, CircleExterior):
            out.append(c.future_focused(horizon))
        elif c.relative_degree == 1:
            out.append(c)
        else:
            raise ConfigError(f"constraint {c.name} has relative degree {c.relative_degree} and no future-focused form")
    if not out:
        raise ConfigError("no constraints to guard")
    return tuple(out)


class KoopmanCBF(Condition):
    """One row per barrier: L_g h·u ≥ −(L_f h + ∂h/∂x d̂ − robustness + α(h or h_r))."""

    #: the filter copies ``rows(...).extra`` (d̂ and ξ of this step) into ``info["safety"]``
    reports_extra = True

    def __init__(self, barriers: Sequence, estimator=None, mode: str = "naive", alpha: ClassK | None = None, omega=1e6) -> None:
        if mode not in MODES:
            raise ConfigError(f"Koopman CBF mode must be one of {MODES}, got {mode!r}")
        if mode != "naive" and not getattr(estimator, "has_error_bound", False):
            raise ConfigError(f"the {mode} Koopman CBF needs an estimator with an error bound ξ(t)")
        omega = np.atleast_1d(np.asarray(omega, dtype=float))
        if np.any(omega <= 0):
            raise ConfigError(f"Ω must be positive definite (diagonal), got {omega}")
        self.barriers = tuple(barriers)
        self.estimator, self.mode = estimator, mode
        self.alpha = alpha if alpha is not None else Linear(1.0)
        self._omega = omega
        self.name = f"koopman-{mode}"
        self._labels = tuple(f"{self.name}:{b.name}" for b in self.barriers)
        self._step_rows = StepRows()

    def bind(self, spec) -> None:
        n = spec.model.state_dim
        if self._omega.size not in (1, n):
            raise ConfigError(f"Ω must be a scalar or {n} diagonal entries, got {self._omega.size}")
        self._trace_omega_inv = float(np.sum(1.0 / np.broadcast_to(self._omega, (n,))))

    def reset(self, t: float, x: np.ndarray) -> None:
        self._step_rows.clear()

    def observe(self, measurement: Measurement) -> None:
        self._step_rows.clear()  # the estimator has just updated: d̂ and ξ̇ of the next step are new

    def rows(self, ctx: StepContext) -> ConditionRows:
        key = StepRows.key(ctx)
        cached = self._step_rows.get(key)
        if cached is not None:
            return cached
        t, x = ctx.t, ctx.x
        terms = [b.value_and_grad(t, x) if hasattr(b, "value_and_grad") else (float(b.value(t, x)), b.grad(t, x)) for b in self.barriers]
        h = np.array([v for v, _ in terms])
        grads = np.array([g for _, g in terms])
        drift = grads @ ctx.f
        d_hat, xi = None, None
        if self.estimator is not None:
            d_hat = self.estimator.disturbance(x)
            drift = drift + grads @ d_hat
        values = h
        if self.mode != "naive":
            xi, xi_rate = self.estimator.bound(t, x)
            drift = drift - np.abs(grads).sum(axis=1) * xi  # b_c(t) (4.49)
            if self.mode == "robust-adaptive":
                values = h - 0.5 * self._trace_omega_inv * xi * xi  # h_r (4.50)
                drift = drift - self._trace_omega_inv * xi * xi_rate
        return self._step_rows.put(key, ConditionRows(
            A_u=grads @ ctx.g, A_z=np.zeros((len(h), 0)), b=-(drift + self.alpha(values)), labels=self._labels, values=values,
            extra={"koopman": {"disturbance_estimate": None if d_hat is None else d_hat.tolist(), "error_bound": xi}},
        ))

    def float_rows(self, ctx: StepContext) -> FloatRows:
        """:meth:`rows` as lists of floats for the float step, with its report in ``extra``."""
        r = self.rows(ctx)
        return FloatRows(A_u=r.A_u.tolist(), A_z=None, b=r.b.tolist(), labels=self._labels, values=r.values.tolist(), extra=r.extra)
