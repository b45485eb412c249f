"""The QP-based weight adaptation law of Theorem 6.2 (thesis (6.21)–(6.26)), a :class:`WeightAdaptation`.

Each step, with p = ∂φ/∂h (6.22) and the constituents' control matrix 𝐋_g (6.20), the weight rate
ẇ = v* (6.25) solves

    v* = argmin_v ½(v − v₀)ᵀP(v − v₀)                                              (6.21a)
    s.t.  v_i + α_w(w_i − w_min) ≥ 0                      (lower-bound CBF, (6.21b))
          −v_i + α_w(w_max − w_i) ≥ 0                     (upper-bound CBF, (6.21c))
          ḣ_p(v) + α_p·h_p ≥ 0                            (controllability CBF, (6.21d))

with h_p = ½pᵀQp − ε (6.26) and Q = (I − NNᵀ)ᵀ(I − NNᵀ), N an orthonormal basis of 𝒩(𝐋_gᵀ)
(6.23)–(6.24). Then ½pᵀQp = ½‖(I − NNᵀ)p‖², so h_p ≥ 0 implies ∂H/∂x·g = −pᵀ𝐋_g ≠ 0
(6.19) (proof of Theorem 6.2). Where this differs from the printed equations (docs/warehouse.md §Filter):

* (6.23) prints "− (NNᵀ)ᵀNNᵀ"; the expansion of (I − NNᵀ)ᵀ(I − NNᵀ) has "+", and with the
  minus sign Q would not be positive semi-definite. We use the expansion (for orthonormal N it is
  the orthogonal projector I − NNᵀ onto the range of 𝐋_g).
* (6.21c) prints "v_i + α_w(w_max − w_i) ≥ 0", which bounds nothing; the upper-bound CBF of
  w_max − w_i is −v_i + α_w(w_max − w_i) ≥ 0.
* (6.21d) prints pᵀQṗ + pᵀQ̇p; the time derivative of h_p is pᵀQṗ + ½pᵀQ̇p (Q symmetric), used here.
* ṗ = ∂p/∂h ∘ ḣ + ∂p/∂w ∘ v; ḣ is taken along the zero-input prediction (ḣ ≈ ∂h/∂t + L_f h,
  the law runs before the control is known), and Q̇ by a forward difference of Q along that same
  prediction (Remark 6.1: "Q̇ was approximated numerically using finite-difference methods").
  The control-dependent part of the row, ∂h_p/∂w = pᵀQ·diag(∂p/∂w), is exact
  (:meth:`QPWeightAdaptation.controllability` returns it; tested against finite differences).

v₀ = clip(−k_w(w − w_nom), ±v₀_max) (the author's nominal weight dynamics, docs/warehouse.md
§Filter), P = I (a scalar multiple of P does not change v*). If the QP is infeasible, v* is v₀
projected onto the bound constraints (6.21b)–(6.21c); ``diagnostics["weight_qp_status"]`` says so.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import null_space

from safe_envs.errors import ConfigError
from wrappers.cbf.consolidated import ConsolidatedState, WeightAdaptation, WeightRates
from wrappers.qp import make_solver


@dataclass(frozen=True)
class Controllability:
    """h_p (6.26), its weight gradient ∂h_p/∂w, and the pieces of (6.21d) at one (t, x, w)."""

    h_p: float
    grad_w: np.ndarray  # ∂h_p/∂w = pᵀQ·diag(∂p/∂w), (c,)
    grad_h: np.ndarray  # ∂h_p/∂h = pᵀQ·diag(∂p/∂h), (c,)
    Q: np.ndarray  # (6.23), (c, c)
    p: np.ndarray  # (6.22), (c,)


def projector(Lg: np.ndarray, rank_tol: float = 1e-10) -> np.ndarray:
    """Q = (I − NNᵀ)ᵀ(I − NNᵀ) of (6.23) with N an orthonormal basis of 𝒩(𝐋_gᵀ) (6.24)."""
    c = Lg.shape[0]
    scale = max(1.0, float(np.max(np.abs(Lg)))) if Lg.size else 1.0
    N = null_space(Lg.T, rcond=rank_tol * scale) if Lg.size else np.eye(c)
    M = np.eye(c) - N @ N.T
    return M.T @ M


class QPWeightAdaptation(WeightAdaptation):
    """ẇ = v* of (6.21)/(6.25) (see the module docstring); ν = 0, the law does not depend on u."""

    name = "qp"

    def __init__(
        self,
        alpha_w: float = 10.0,
        alpha_p: float = 1.0,
        controllability_epsilon: float = 1e-8,
        weight_rate_gain: float = 0.1,
        nominal_weight: float = 1.0,
        weight_rate_limit: float = 5.0,
        rate_bound: float | None = None,
        difference_step: float = 1e-6,
        solver: str = "daqp",
    ) -> None:
        for label, value in (("alpha_w", alpha_w), ("alpha_p", alpha_p), ("controllability_epsilon", controllability_epsilon),
                             ("weight_rate_limit", weight_rate_limit), ("difference_step", difference_step)):
            if not value > 0:
                raise ConfigError(f"QP weight adaptation: {label} must be positive, got {value}")
        if weight_rate_gain < 0:
            raise ConfigError(f"QP weight adaptation: weight_rate_gain must be ≥ 0, got {weight_rate_gain}")
        if rate_bound is not None and not rate_bound > 0:
            raise ConfigError(f"QP weight adaptation: rate_bound must be positive or None, got {rate_bound}")
        self.alpha_w, self.alpha_p, self.eps = float(alpha_w), float(alpha_p), float(controllability_epsilon)
        self.k_w, self.w_nom, self.v0_max = float(weight_rate_gain), float(nominal_weight), float(weight_rate_limit)
        self.rate_bound = None if rate_bound is None else float(rate_bound)
        self.delta = float(difference_step)
        self.solver = make_solver(solver)

    # ------------------------------------------------------------------ the pieces of (6.21d)
    def controllability(self, state: ConsolidatedState, Lg: np.ndarray | None = None) -> Controllability:
        """h_p = ½pᵀQp − ε (6.26) and its exact gradients in w and h at ``state`` (𝐋_g overridable)."""
        k = state.k
        p = k.h  # ∂φ/∂h (6.22)
        Q = projector(state.jet.Lg if Lg is None else Lg)
        Qp = Q @ p
        return Controllability(0.5 * float(p @ Qp) - self.eps, Qp * k.hw, Qp * k.hh, Q, p)

    def _q_dot(self, state: ConsolidatedState, Q: np.ndarray) -> np.ndarray:
        """Q̇ by a forward difference along the zero-input prediction x + δf (Remark 6.1)."""
        jet, d = state.jet, self.delta
        t2, x2 = jet.t + d, jet.x + d * jet.f
        grads = np.array([c.grad(t2, x2) for c in jet.constraints], dtype=float)
        g2 = jet.model.g(x2)
        if jet.g_columns is not None:
            g2 = g2[:, jet.g_columns]
        return (projector(grads @ g2) - Q) / d

    def nominal_rate(self, w: np.ndarray) -> np.ndarray:
        """v₀ = clip(−k_w(w − w_nom), ±v₀_max)."""
        return np.clip(-self.k_w * (w - self.w_nom), -self.v0_max, self.v0_max)

    def bounds(self, state: ConsolidatedState) -> tuple[np.ndarray, np.ndarray]:
        """(6.21b)–(6.21c) as bounds on v (and the optional |v_i| ≤ rate_bound)."""
        w = state.w
        lo = -self.alpha_w * (w - state.w_min)
        hi = self.alpha_w * (state.w_max - w)
        if self.rate_bound is not None:
            lo, hi = np.maximum(lo, -self.rate_bound), np.minimum(hi, self.rate_bound)
        return lo, np.maximum(hi, lo)

    # ------------------------------------------------------------------ the law
    def rates(self, state: ConsolidatedState) -> WeightRates:
        w = state.w
        c, m = w.shape[0], state.jet.Lg.shape[1]
        ctl = self.controllability(state)
        q_dot = self._q_dot(state, ctl.Q)
        # ḣ_p = ∂h_p/∂h·ḣ + ∂h_p/∂w·v + ½pᵀQ̇p ≥ −α_p h_p   (6.21d)
        drift = float(ctl.grad_h @ state.jet.a) + 0.5 * float(ctl.p @ q_dot @ ctl.p)
        v0 = self.nominal_rate(w)
        lo, hi = self.bounds(state)
        sol = self.solver.solve(np.eye(c), -v0, ctl.grad_w[None, :], np.array([-(drift + self.alpha_p * ctl.h_p)]), lo, hi)
        v = sol.x if sol.status == "optimal" else np.clip(v0, lo, hi)
        diagnostics = {
            "weight_qp_status": sol.status,
            "h_p": ctl.h_p,
            "controllability": float(np.linalg.norm(ctl.p @ state.jet.Lg)),  # ‖∂H/∂x·g‖ (6.19)
        }
        return WeightRates(v, np.zeros((c, m)), diagnostics)
