"""Future-focused collision barriers (thesis §2.2): FF-CBF (2.17)–(2.20) and RFF-CBF (2.23).

Both are transformations of the physical pair constraint h0_ij = ‖ξ‖² − (2R)² (2.13)
(:class:`safe_envs.constraints.collision.PairDistance`), written in the relative position ξ = p_i − p_j and
velocity ν = ṗ_i − ṗ_j of two planar bodies (any pair of bicycles, or a bicycle and a moving
obstacle). Under the zero-control prediction (2.12) with zero slip, ξ(t + τ) = ξ + ντ, and

    τ̂* = −ξ·ν / (ν·ν + ε)                                      (2.19)
    τ̂  = τ̂*·K_0(τ̂*) + (τ̄ − τ̂*)·K_τ̄(τ̂*),  K_δ(s) = ½ + ½ tanh(k(s − δ))   (2.18)
    h_τ̂ = ‖ξ + ν τ̂‖² − (2R)² = h0 + 2τ̂ ξ·ν + τ̂² ν·ν            (2.17)
    H   = h_τ̂ + α0(h0),  α0(h0) = k0·h0,  k0 = c·max(τ̂ − 1, ε0)  (2.23), §2.3.1

Derivatives are exact (∂/∂ξ, ∂/∂ν incl. the τ̂ terms of (2.20)); the chain rule through
ṗ(z) and the model's drift gives ḣ = L_f h + L_g h·u, whose drift part holds the relative
acceleration α of (2.20). The gradient of k0 is that of τ̂ where τ̂ − 1 > ε0 and zero where the
max saturates (exact off the kink; ``Relaxation.saturated_rate="kept"`` keeps it, the author's
code). ``relaxation="constant"`` gives the rover experiment's constant relaxation H = h_τ̂ + c·h0 (docs/sources.md §2.7).

* :func:`future_focused_terms` / :func:`relaxed_terms` — batched (ξ, ν) kernels.
* :class:`FutureFocusedBarrier`, :class:`RelaxedFutureFocusedBarrier` — the barriers as
  :class:`~safe_envs.spec.Constraint` objects over the joint state (for any generic condition).
The CBF rows over these barriers are :class:`wrappers.cbf.future_focused.CollisionCBF`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from safe_envs.constraints.base import Constraint
from safe_envs.constraints.collision import PairDistance
from safe_envs.errors import ConfigError

RELAXATIONS = ("tau_scaled", "constant")
#: where k0 = gain·max(τ̂ − offset, floor) saturates: its rate term is "zero" (the exact gradient) or "kept"
SATURATED_RATES = ("zero", "kept")


@dataclass(frozen=True)
class Horizon:
    """Look-ahead τ̄ and the smooth-saturation shape k, ε of (2.18)–(2.19); thesis/code values."""

    tau_bar: float = 5.0  # τ̄ (§2.3.1)
    k: float = 1000.0  # K_δ shape (docs/sources.md §0.3)
    eps: float = 1e-3  # ε of (2.19) (docs/sources.md §0.3)

    def __post_init__(self) -> None:
        if not (self.tau_bar > 0 and self.k > 0 and self.eps > 0):
            raise ConfigError(f"FF-CBF horizon needs τ̄ > 0, k > 0, ε > 0; got {self}")


@dataclass(frozen=True)
class Relaxation:
    """α0 of (2.23): k0 = gain·max(τ̂ − offset, floor) ("tau_scaled", §2.3.1) or k0 = gain ("constant").

    ``saturated_rate``: the term (∂k0/∂τ̂)·h0·∂τ̂ of ∂H where the max saturates (τ̂ − offset ≤ floor):
    ``"zero"`` (default, the exact gradient of (2.23)) or ``"kept"`` (gain·h0·∂τ̂ everywhere, as the
    author's table code computed it, docs/intersection.md §Author-code profile).
    """

    gain: float = 0.1
    offset: float = 1.0
    floor: float = 1e-3
    mode: str = "tau_scaled"
    saturated_rate: str = "zero"

    def __post_init__(self) -> None:
        if self.mode not in RELAXATIONS:
            raise ConfigError(f"relaxation mode must be one of {RELAXATIONS}, got {self.mode!r}")
        if self.saturated_rate not in SATURATED_RATES:
            raise ConfigError(f"relaxation saturated_rate must be one of {SATURATED_RATES}, got {self.saturated_rate!r}")
        if not (self.gain > 0 and self.floor > 0):
            raise ConfigError(f"relaxation needs gain > 0 and floor > 0; got {self}")


def smooth_step(s: np.ndarray, delta: float, k: float) -> tuple[np.ndarray, np.ndarray]:
    """K_δ(s) = ½ + ½ tanh(k(s − δ)) and K_δ'(s) = ½k·sech²(k(s − δ)) (2.18), (2.20)."""
    th = np.tanh(k * (s - delta))
    return 0.5 + 0.5 * th, 0.5 * k * (1.0 - th * th)


def ff_components(x0, x1, n0, n1, d2, horizon: Horizon, tanh=np.tanh) -> tuple:
    """(h_τ̂, ∂h/∂ξ, ∂h/∂ν, h0, τ̂, ∂τ̂/∂ξ, ∂τ̂/∂ν) of the FF-CBF (2.17)–(2.20), component by component.

    The one reference form of the barrier: ξ = (x0, x1), ν = (n0, n1) and d2 = (2R)² are floats (with
    ``tanh=math.tanh``, the single-state hot path) or arrays of one batch shape (``np.tanh``); the
    gradients come back as (component 0, component 1) pairs.
    """
    a = x0 * n0 + x1 * n1  # ξ·ν
    b = n0 * n0 + n1 * n1  # ν·ν
    den = b + horizon.eps
    ts = -a / den  # τ̂* (2.19)
    k, tau_bar = horizon.k, horizon.tau_bar
    th0 = tanh(k * ts)  # K_0, K_τ̄ of (2.18): K_δ(s) = ½ + ½ tanh(k(s − δ))
    thb = tanh(k * (ts - tau_bar))
    k0, dk0 = 0.5 + 0.5 * th0, 0.5 * k * (1.0 - th0 * th0)
    kb, dkb = 0.5 + 0.5 * thb, 0.5 * k * (1.0 - thb * thb)
    tb = tau_bar - ts
    tau = ts * k0 + tb * kb
    dtau_dts = k0 - kb + ts * dk0 + tb * dkb
    # ∂τ̂*/∂ξ = −ν/den, ∂τ̂*/∂ν = −ξ/den + 2(ξ·ν)ν/den²
    c1 = -dtau_dts / den
    c2 = 2.0 * a * dtau_dts / (den * den)
    dxi = (c1 * n0, c1 * n1)
    dnu = (c1 * x0 + c2 * n0, c1 * x1 + c2 * n1)
    h0 = x0 * x0 + x1 * x1 - d2
    h = h0 + 2.0 * tau * a + tau * tau * b
    w = 2.0 * a + 2.0 * tau * b  # ∂h/∂τ̂ = 2(ξ + ντ̂)·ν
    t2 = 2.0 * tau
    t22 = t2 * tau
    h_xi = (2.0 * x0 + t2 * n0 + w * dxi[0], 2.0 * x1 + t2 * n1 + w * dxi[1])
    h_nu = (t2 * x0 + t22 * n0 + w * dnu[0], t2 * x1 + t22 * n1 + w * dnu[1])
    return h, h_xi, h_nu, h0, tau, dxi, dnu


def rff_components(x0, x1, n0, n1, d2, horizon: Horizon, relaxation: Relaxation, tanh=np.tanh, maximum=np.maximum) -> tuple:
    """(H, ∂H/∂ξ, ∂H/∂ν, h0, τ̂) of the RFF-CBF H = h_τ̂ + k0(τ̂)·h0 (2.23), as :func:`ff_components`
    (floats with ``math.tanh``, ``max``; arrays with the numpy defaults).

    k0 = c·max(τ̂ − 1, ε0) (§2.3.1); its gradient is that of τ̂ where the max does not saturate and
    zero where it does (exact off the kink; ``saturated_rate="kept"`` keeps it there, the author's
    code). ``mode="constant"``: k0 = c (the rover experiment).
    """
    h, h_xi, h_nu, h0, tau, dxi, dnu = ff_components(x0, x1, n0, n1, d2, horizon, tanh)
    gain = relaxation.gain
    if relaxation.mode == "constant":
        g2 = 2.0 * gain
        return h + gain * h0, (h_xi[0] + g2 * x0, h_xi[1] + g2 * x1), h_nu, h0, tau
    over = tau - relaxation.offset
    k0 = gain * maximum(over, relaxation.floor)
    # ∂k0/∂τ̂·h0: zero where the max saturates, unless the author's kept rate term is asked for
    active = (over > relaxation.floor) | (relaxation.saturated_rate == "kept")
    dkh = gain * active * h0
    k2 = 2.0 * k0
    H_xi = (h_xi[0] + k2 * x0 + dkh * dxi[0], h_xi[1] + k2 * x1 + dkh * dxi[1])
    H_nu = (h_nu[0] + dkh * dnu[0], h_nu[1] + dkh * dnu[1])
    return h + k0 * h0, H_xi, H_nu, h0, tau


def _pairs(*components) -> tuple:
    """Component pairs (c0, c1) of arrays → component-first arrays (2, ...)."""
    return tuple(np.stack(c) if isinstance(c, tuple) else c for c in components)


def _ff_core(xi: np.ndarray, nu: np.ndarray, distance, horizon: Horizon):
    """:func:`ff_components` on component-first arrays ξ, ν of shape (2, ...)."""
    return _pairs(*ff_components(xi[0], xi[1], nu[0], nu[1], np.asarray(distance, dtype=float) ** 2, horizon))


def _rff_core(xi: np.ndarray, nu: np.ndarray, distance, horizon: Horizon, relaxation: Relaxation):
    """:func:`rff_components` on component-first arrays ξ, ν of shape (2, ...)."""
    return _pairs(*rff_components(xi[0], xi[1], nu[0], nu[1], np.asarray(distance, dtype=float) ** 2, horizon, relaxation))


def _first(v: np.ndarray) -> np.ndarray:
    """(..., 2) → component-first (2, ...) view."""
    return np.moveaxis(np.asarray(v, dtype=float), -1, 0)


def _last(v: np.ndarray) -> np.ndarray:
    return np.moveaxis(v, 0, -1)


def tau_hat_terms(xi: np.ndarray, nu: np.ndarray, horizon: Horizon):
    """τ̂ (2.18) and its gradients ∂τ̂/∂ξ, ∂τ̂/∂ν; inputs (..., 2)."""
    _, _, _, _, tau, dt_xi, dt_nu = _ff_core(_first(xi), _first(nu), 0.0, horizon)
    return tau, _last(dt_xi), _last(dt_nu)


def future_focused_terms(xi: np.ndarray, nu: np.ndarray, distance, horizon: Horizon):
    """(h_τ̂, ∂h/∂ξ, ∂h/∂ν, h0, τ̂, ∂τ̂/∂ξ, ∂τ̂/∂ν) of the FF-CBF (2.17), batched over leading axes.

    ``distance`` (2R) is a number or an array of the batch shape.
    """
    h, h_xi, h_nu, h0, tau, dt_xi, dt_nu = _ff_core(_first(xi), _first(nu), distance, horizon)
    return h, _last(h_xi), _last(h_nu), h0, tau, _last(dt_xi), _last(dt_nu)


def relaxed_terms(xi: np.ndarray, nu: np.ndarray, distance, horizon: Horizon, relaxation: Relaxation):
    """(H, ∂H/∂ξ, ∂H/∂ν, h0, τ̂) of the RFF-CBF H = h_τ̂ + k0(τ̂)·h0 (2.23)."""
    H, H_xi, H_nu, h0, tau = _rff_core(_first(xi), _first(nu), distance, horizon, relaxation)
    return H, _last(H_xi), _last(H_nu), h0, tau


def _state_gradient(base: PairDistance, x: np.ndarray, g_xi: np.ndarray, g_nu: np.ndarray) -> np.ndarray:
    """Chain rule to the joint state: ∂h/∂x = g_ξ·∂ξ/∂x + g_ν·∂ν/∂x."""
    x = np.asarray(x, dtype=float)
    out = np.zeros(x.shape)
    bi, bj = base.body_i, base.body_j
    out[..., bi.block] += np.einsum("...k,...kn->...n", g_nu, bi.velocity_jacobian(x))
    out[..., bj.block] -= np.einsum("...k,...kn->...n", g_nu, bj.velocity_jacobian(x))
    out[..., bi.offset : bi.offset + 2] += g_xi
    out[..., bj.offset : bj.offset + 2] -= g_xi
    return out


class FutureFocusedBarrier(Constraint):
    """h_τ̂,ij of (2.17) over the joint state, built from a pair constraint h0_ij (2.13)."""

    relative_degree = 1

    def __init__(self, base: PairDistance, horizon: Horizon = Horizon(), name: str | None = None) -> None:
        if not isinstance(base, PairDistance):
            raise ConfigError(f"future-focused barriers transform a PairDistance constraint, got {type(base).__name__}")
        self.base = base
        self.horizon = horizon
        self.name = name if name is not None else f"ff:{base.name}"

    def _terms(self, x):
        return future_focused_terms(self.base.relative_position(x), self.base.relative_velocity(x), self.base.distance, self.horizon)

    def tau_hat(self, x: np.ndarray) -> np.ndarray:
        """The smoothly saturated time of closest approach τ̂ (2.18)."""
        return tau_hat_terms(self.base.relative_position(x), self.base.relative_velocity(x), self.horizon)[0]

    def value(self, t, x):
        return self._terms(x)[0]

    def grad(self, t, x):
        _, g_xi, g_nu, *_ = self._terms(x)
        return _state_gradient(self.base, x, g_xi, g_nu)


class RelaxedFutureFocusedBarrier(FutureFocusedBarrier):
    """H_ij = h_τ̂,ij + α0(h0,ij) of (2.23)."""

    def __init__(
        self, base: PairDistance, horizon: Horizon = Horizon(), relaxation: Relaxation = Relaxation(), name: str | None = None
    ) -> None:
        super().__init__(base, horizon, name if name is not None else f"rff:{base.name}")
        self.relaxation = relaxation

    def _terms(self, x):
        return relaxed_terms(
            self.base.relative_position(x), self.base.relative_velocity(x), self.base.distance, self.horizon, self.relaxation
        )
