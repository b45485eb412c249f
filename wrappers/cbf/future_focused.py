"""The collision CBF rows over future-focused barriers (thesis (2.28d) centralized, (2.7c) decentralized).

The barriers themselves — FF-CBF (2.17)–(2.20), RFF-CBF (2.23) and the turning prediction of
§2.2.2 — are constraint types in :mod:`safe_envs.constraints.future_focused` and
:mod:`safe_envs.constraints.turning`; :class:`CollisionCBF` evaluates many pairs at once
(vectorized over pairs; the same numbers as :class:`~wrappers.cbf.zeroing.ZeroingCBF` over the
barrier objects).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from safe_envs.constraints.future_focused import (
    FutureFocusedBarrier,
    Horizon,
    Relaxation,
    RelaxedFutureFocusedBarrier,
    _ff_core,
    _rff_core,
    ff_components,
    rff_components,
)
from safe_envs.constraints.collision import PairDistance
from safe_envs.constraints.turning import TurningFutureFocusedBarrier
from safe_envs.errors import ConfigError
from wrappers.cbf.base import Condition, ConditionRows, StepContext
from wrappers.cbf.class_k import ClassK, Linear
from wrappers.cbf.pairs import PairGeometry
from wrappers.float_step import FloatRows

ALPHA_MODES = ("linear", "h0_scaled")
#: zero-control predictions: straight lines (§2.2.1, (2.17)–(2.19)) or circles for turning agents (§2.2.2, (2.16))
PREDICTIONS = ("constant_velocity", "turning")

class CollisionCBF(Condition):
    """Rows L_g h·u ≥ −(L_f h + α(h)) for every pair constraint, h = h_τ̂ (2.17) or H (2.23).

    With all controls free this is the centralized row (2.28d) (both agents' inputs); with only
    the ego's controls free (the others fixed, e.g. to zero, in the drift) it is the decentralized
    row (2.7c). ``alpha_mode="h0_scaled"`` uses α(h) = h0·h (the CDC-era code, docs/sources.md §11 #6)
    instead of the class-K ``alpha`` (thesis α(h) = 10h).

    Evaluated for all pairs at once (:class:`~wrappers.cbf.pairs.PairGeometry`): bicycle bodies are
    stacked and every pair's kernel runs in one vectorized call.

    ``prediction="turning"`` replaces the straight-line prediction by the turning-agent prediction
    of §2.2.2 (:class:`~safe_envs.constraints.turning.TurningFutureFocusedBarrier`, τ* of (2.16) found
    numerically on ``turning_samples`` + 1 samples of [0, τ̄]); its rows are the generic
    L_f h + L_g h·u ≥ −α(h) over those barriers (a per-pair minimization, not vectorized).
    """

    def __init__(
        self,
        constraint_names: Sequence[str] | None = None,
        barrier: str = "rff",
        horizon: Horizon = Horizon(),
        relaxation: Relaxation = Relaxation(),
        alpha: ClassK | None = None,
        alpha_mode: str = "linear",
        name: str | None = None,
        prediction: str = "constant_velocity",
        turning_samples: int = 50,
    ) -> None:
        if prediction not in PREDICTIONS:
            raise ConfigError(f"prediction must be one of {PREDICTIONS}, got {prediction!r}")
        if barrier not in ("ff", "rff"):
            raise ConfigError(f"barrier must be 'ff' (2.17) or 'rff' (2.23), got {barrier!r}")
        if alpha_mode not in ALPHA_MODES:
            raise ConfigError(f"alpha_mode must be one of {ALPHA_MODES}, got {alpha_mode!r}")
        if prediction == "turning" and relaxation.saturated_rate != "zero":
            raise ConfigError("relaxation saturated_rate='kept' is the author's straight-line RFF row; the turning prediction uses exact gradients")
        self.constraint_names = constraint_names
        self.barrier, self.horizon, self.relaxation = barrier, horizon, relaxation
        self.alpha = alpha if alpha is not None else Linear(10.0)
        self.alpha_mode = alpha_mode
        self.prediction, self.turning_samples = prediction, int(turning_samples)
        self.name = name if name is not None else f"{barrier}-cbf"

    def bind(self, spec) -> None:
        if self.constraint_names is None:
            pairs = tuple(c for c in spec.constraints if isinstance(c, PairDistance))
        else:
            pairs = tuple(spec.constraint(n) for n in self.constraint_names)
        if not pairs or not all(isinstance(c, PairDistance) for c in pairs):
            raise ConfigError(
                f"{type(self).__name__} needs PairDistance (h0, (2.10)) constraints; "
                f"this spec has {[type(c).__name__ for c in spec.constraints]}"
            )
        self._pairs = pairs
        self._geometry = PairGeometry(pairs)
        self._dist = self._geometry.distance
        self._labels = tuple(f"{self.name}:{c.name}" for c in pairs)
        if self.prediction == "turning":
            if not all(hasattr(b, "predict") for c in pairs for b in (c.body_i, c.body_j)):
                raise ConfigError("the turning prediction needs bodies with a zero-control prediction (PlanarBody.predict)")
            relaxation = None if self.barrier == "ff" else self.relaxation
            self.barriers = tuple(TurningFutureFocusedBarrier(c, self.horizon.tau_bar, self.turning_samples, relaxation) for c in pairs)
        else:
            self.barriers = tuple(
                FutureFocusedBarrier(c, self.horizon) if self.barrier == "ff" else RelaxedFutureFocusedBarrier(c, self.horizon, self.relaxation)
                for c in pairs
            )

    def rows(self, ctx: StepContext) -> ConditionRows:
        if self.prediction == "turning":
            return self._rows_turning(ctx)
        if self._geometry.small:
            return self._rows_floats(ctx)
        return self._rows_vectorized(ctx)

    def _rows_floats(self, ctx: StepContext) -> ConditionRows:
        """The rows of a few pairs on Python floats (the same reference form as :meth:`_rows_vectorized`)."""
        lgs, lfs, hs, h0s = self._float_terms(ctx)
        h = np.array(hs)
        return self._finish(np.array(lgs).reshape(len(hs), ctx.g.shape[1]), np.array(lfs), h, np.array(h0s))

    def _float_terms(self, ctx: StepContext) -> tuple[list, list, list, list]:
        """Per pair: L_g h (a list over the free controls), L_f h, h and h0, on Python floats."""
        hz, rl, ff = self.horizon, self.relaxation, self.barrier == "ff"
        hs, h0s, lfs, lgs = [], [], [], []
        for (x0, x1, n0, n1, af0, af1, agx, agy), d2 in zip(self._geometry.evaluate_floats(ctx), self._geometry.distance_sq):
            if ff:
                h, h_xi, h_nu, h0 = ff_components(x0, x1, n0, n1, d2, hz, math.tanh)[:4]
            else:
                h, h_xi, h_nu, h0, _ = rff_components(x0, x1, n0, n1, d2, hz, rl, math.tanh, max)
            hs.append(h)
            h0s.append(h0)
            lfs.append(h_xi[0] * n0 + h_xi[1] * n1 + h_nu[0] * af0 + h_nu[1] * af1)  # (2.20)
            lgs.append([h_nu[0] * gx + h_nu[1] * gy for gx, gy in zip(agx, agy)])
        return lgs, lfs, hs, h0s

    def float_rows(self, ctx: StepContext) -> FloatRows | None:
        """:meth:`rows` as lists of floats, equal to it bit for bit (the same float terms, and α and
        b = −(L_f h + α) by the same elementwise operations); None where :meth:`rows` is not computed
        on floats (the turning prediction, large scenes) or α is not the linear class-K function."""
        if self.prediction == "turning" or not self._geometry.small:
            return None
        if self.alpha_mode != "h0_scaled" and type(self.alpha) is not Linear:
            return None
        lgs, lfs, hs, h0s = self._float_terms(ctx)
        if self.alpha_mode == "h0_scaled":
            alphas = [h0 * h for h0, h in zip(h0s, hs)]
        else:
            gain = self.alpha.gain
            alphas = [gain * h for h in hs]
        return FloatRows(A_u=lgs, A_z=None, b=[-(lf + a) for lf, a in zip(lfs, alphas)], labels=self._labels, values=hs)

    def _rows_turning(self, ctx: StepContext) -> ConditionRows:
        """L_f h = ∇h·f, L_g h = ∇h·g over the turning barriers (∇h by Danskin's theorem, see turning.py)."""
        h = np.empty(len(self.barriers))
        h0 = np.empty(len(self.barriers))
        grads = np.empty((len(self.barriers), ctx.x.shape[0]))
        for r, (barrier, base) in enumerate(zip(self.barriers, self._pairs)):
            h[r], grads[r] = barrier.value_and_grad(ctx.t, ctx.x)
            h0[r] = base.value(ctx.t, ctx.x)
        return self._finish(grads @ ctx.g, grads @ ctx.f, h, h0)

    def _rows_vectorized(self, ctx: StepContext) -> ConditionRows:
        ps = self._geometry.evaluate(ctx)
        xi, nu = ps.xi, ps.nu
        if self.barrier == "ff":
            h, h_xi, h_nu, h0, _, _, _ = _ff_core(xi, nu, self._dist, self.horizon)
        else:
            h, h_xi, h_nu, h0, _ = _rff_core(xi, nu, self._dist, self.horizon, self.relaxation)
        # ḣ = ∂h/∂ξ·ν + ∂h/∂ν·(α^f + α^g u)  (2.20)
        lf = (h_xi * nu + h_nu * ps.acc_f).sum(axis=0)
        lg = np.einsum("kp,kpm->pm", h_nu, ps.acc_g)
        return self._finish(lg, lf, h, h0)

    def _finish(self, lg: np.ndarray, lf: np.ndarray, h: np.ndarray, h0: np.ndarray) -> ConditionRows:
        alpha = h0 * h if self.alpha_mode == "h0_scaled" else self.alpha(h)
        return ConditionRows(
            A_u=lg,
            A_z=np.zeros((len(h), 0)),
            b=-(lf + alpha),
            labels=self._labels,
            values=h,
        )
