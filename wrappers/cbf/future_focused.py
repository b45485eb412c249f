"""Future-focused collision barriers (thesis §2.2): FF-CBF (2.17)–(2.20) and RFF-CBF (2.23).

Both are transformations of the physical pair constraint h0_ij = ‖ξ‖² − (2R)² (2.13)
(:class:`safe_envs.collision.PairDistance`), written in the relative position ξ = p_i − p_j and
velocity ν = ṗ_i − ṗ_j of two planar bodies (any pair of bicycles, or a bicycle and a moving
obstacle). Under the zero-control prediction (2.12) with zero slip, ξ(t + τ) = ξ + ντ, and

    τ̂* = −ξ·ν / (ν·ν + ε)                                      (2.19)
    τ̂  = τ̂*·K_0(τ̂*) + (τ̄ − τ̂*)·K_τ̄(τ̂*),  K_δ(s) = ½ + ½ tanh(k(s − δ))   (2.18)
    h_τ̂ = ‖ξ + ν τ̂‖² − (2R)² = h0 + 2τ̂ ξ·ν + τ̂² ν·ν            (2.17)
    H   = h_τ̂ + α0(h0),  α0(h0) = k0·h0,  k0 = c·max(τ̂ − 1, ε0)  (2.23), §2.3.1

Derivatives are exact (∂/∂ξ, ∂/∂ν incl. the τ̂ terms of (2.20)); the chain rule through
ṗ(z) and the model's drift gives ḣ = L_f h + L_g h·u, whose drift part holds the relative
acceleration α of (2.20). The gradient of k0 is that of τ̂ where τ̂ − 1 > ε0 and zero where the
max saturates (exact off the kink). ``relaxation="constant"`` gives the rover experiment's
constant relaxation H = h_τ̂ + c·h0 (SCENARIOS.md §2.7).

* :func:`future_focused_terms` / :func:`relaxed_terms` — batched (ξ, ν) kernels.
* :class:`FutureFocusedBarrier`, :class:`RelaxedFutureFocusedBarrier` — the barriers as
  :class:`~safe_envs.spec.Constraint` objects over the joint state (for any generic condition).
* :class:`CollisionCBF` — the CBF rows (2.28d) / (2.7c) of many pairs at once (vectorized over
  pairs; the same numbers as :class:`~wrappers.cbf.zeroing.ZeroingCBF` over the barrier objects).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from safe_envs.collision import PairDistance
from safe_envs.errors import ConfigError
from safe_envs.spec import Constraint
from wrappers.cbf.base import Condition, ConditionRows, StepContext
from wrappers.cbf.class_k import ClassK, Linear
from wrappers.cbf.pairs import PairGeometry
from wrappers.cbf.turning import TurningFutureFocusedBarrier

RELAXATIONS = ("tau_scaled", "constant")
ALPHA_MODES = ("linear", "h0_scaled")
#: zero-control predictions: straight lines (§2.2.1, (2.17)–(2.19)) or circles for turning agents (§2.2.2, (2.16))
PREDICTIONS = ("constant_velocity", "turning")


@dataclass(frozen=True)
class Horizon:
    """Look-ahead τ̄ and the smooth-saturation shape k, ε of (2.18)–(2.19); thesis/code values."""

    tau_bar: float = 5.0  # τ̄ (§2.3.1)
    k: float = 1000.0  # K_δ shape (SCENARIOS.md §0.3)
    eps: float = 1e-3  # ε of (2.19) (SCENARIOS.md §0.3)

    def __post_init__(self) -> None:
        if not (self.tau_bar > 0 and self.k > 0 and self.eps > 0):
            raise ConfigError(f"FF-CBF horizon needs τ̄ > 0, k > 0, ε > 0; got {self}")


@dataclass(frozen=True)
class Relaxation:
    """α0 of (2.23): k0 = gain·max(τ̂ − offset, floor) ("tau_scaled", §2.3.1) or k0 = gain ("constant")."""

    gain: float = 0.1
    offset: float = 1.0
    floor: float = 1e-3
    mode: str = "tau_scaled"

    def __post_init__(self) -> None:
        if self.mode not in RELAXATIONS:
            raise ConfigError(f"relaxation mode must be one of {RELAXATIONS}, got {self.mode!r}")
        if not (self.gain > 0 and self.floor > 0):
            raise ConfigError(f"relaxation needs gain > 0 and floor > 0; got {self}")


def smooth_step(s: np.ndarray, delta: float, k: float) -> tuple[np.ndarray, np.ndarray]:
    """K_δ(s) = ½ + ½ tanh(k(s − δ)) and K_δ'(s) = ½k·sech²(k(s − δ)) (2.18), (2.20)."""
    th = np.tanh(k * (s - delta))
    return 0.5 + 0.5 * th, 0.5 * k * (1.0 - th * th)


def _tau_core(xi: np.ndarray, nu: np.ndarray, horizon: Horizon):
    """τ̂ (2.18)–(2.19), ∂τ̂/∂ξ, ∂τ̂/∂ν and ξ·ν, ν·ν on component-first arrays ξ, ν of shape (2, ...)."""
    a = xi[0] * nu[0] + xi[1] * nu[1]
    b = nu[0] * nu[0] + nu[1] * nu[1]
    den = b + horizon.eps
    ts = -a / den  # τ̂* (2.19)
    k0, dk0 = smooth_step(ts, 0.0, horizon.k)
    tb = horizon.tau_bar - ts
    kb, dkb = smooth_step(ts, horizon.tau_bar, horizon.k)
    tau = ts * k0 + tb * kb
    dtau_dts = k0 - kb + ts * dk0 + tb * dkb
    # ∂τ̂*/∂ξ = −ν/den, ∂τ̂*/∂ν = −ξ/den + 2(ξ·ν)ν/den²
    c1 = -dtau_dts / den
    dt_xi = c1 * nu
    dt_nu = c1 * xi + (2.0 * a * dtau_dts / (den * den)) * nu
    return tau, dt_xi, dt_nu, a, b


def _ff_core(xi: np.ndarray, nu: np.ndarray, distance, horizon: Horizon):
    """(h_τ̂, ∂h/∂ξ, ∂h/∂ν, h0, τ̂, ∂τ̂/∂ξ, ∂τ̂/∂ν) of (2.17) on component-first arrays (2, ...)."""
    tau, dt_xi, dt_nu, a, b = _tau_core(xi, nu, horizon)
    h0 = xi[0] * xi[0] + xi[1] * xi[1] - distance**2
    h = h0 + 2.0 * tau * a + tau * tau * b
    w = 2.0 * a + 2.0 * tau * b  # ∂h/∂τ̂ = 2(ξ + ντ̂)·ν
    t2 = 2.0 * tau
    h_xi = 2.0 * xi + t2 * nu + w * dt_xi
    h_nu = t2 * xi + (t2 * tau) * nu + w * dt_nu
    return h, h_xi, h_nu, h0, tau, dt_xi, dt_nu


def _rff_core(xi: np.ndarray, nu: np.ndarray, distance, horizon: Horizon, relaxation: Relaxation):
    """(H, ∂H/∂ξ, ∂H/∂ν, h0, τ̂) of H = h_τ̂ + k0(τ̂)·h0 (2.23) on component-first arrays (2, ...)."""
    h, h_xi, h_nu, h0, tau, dt_xi, dt_nu = _ff_core(xi, nu, distance, horizon)
    if relaxation.mode == "constant":
        return h + relaxation.gain * h0, h_xi + (2.0 * relaxation.gain) * xi, h_nu, h0, tau
    over = tau - relaxation.offset
    k0 = relaxation.gain * np.maximum(over, relaxation.floor)  # 0.1·max(τ̂ − 1, ε) (§2.3.1)
    dkh = relaxation.gain * (over > relaxation.floor) * h0  # ∂k0/∂τ̂·h0 (zero where the max saturates)
    H = h + k0 * h0
    H_xi = h_xi + (2.0 * k0) * xi + dkh * dt_xi
    H_nu = h_nu + dkh * dt_nu
    return H, H_xi, H_nu, h0, tau


def _first(v: np.ndarray) -> np.ndarray:
    """(..., 2) → component-first (2, ...) view."""
    return np.moveaxis(np.asarray(v, dtype=float), -1, 0)


def _last(v: np.ndarray) -> np.ndarray:
    return np.moveaxis(v, 0, -1)


def tau_hat_terms(xi: np.ndarray, nu: np.ndarray, horizon: Horizon):
    """τ̂ (2.18) and its gradients ∂τ̂/∂ξ, ∂τ̂/∂ν; inputs (..., 2)."""
    tau, dt_xi, dt_nu, _, _ = _tau_core(_first(xi), _first(nu), horizon)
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


def _ff_scalar(x0: float, x1: float, n0: float, n1: float, d2: float, horizon: Horizon) -> tuple:
    """One pair's (h_τ̂, ∂h/∂ξ, ∂h/∂ν, h0, τ̂, ∂τ̂/∂ξ, ∂τ̂/∂ν) of (2.17)–(2.19) on floats (as :func:`_ff_core`)."""
    a = x0 * n0 + x1 * n1
    b = n0 * n0 + n1 * n1
    den = b + horizon.eps
    ts = -a / den  # τ̂* (2.19)
    k, tau_bar = horizon.k, horizon.tau_bar
    th0 = math.tanh(k * ts)  # K_0, K_τ̄ of (2.18)
    thb = math.tanh(k * (ts - tau_bar))
    k0, dk0 = 0.5 + 0.5 * th0, 0.5 * k * (1.0 - th0 * th0)
    kb, dkb = 0.5 + 0.5 * thb, 0.5 * k * (1.0 - thb * thb)
    tb = tau_bar - ts
    tau = ts * k0 + tb * kb
    dtau_dts = k0 - kb + ts * dk0 + tb * dkb
    c1 = -dtau_dts / den
    c2 = 2.0 * a * dtau_dts / (den * den)
    dxi = (c1 * n0, c1 * n1)
    dnu = (c1 * x0 + c2 * n0, c1 * x1 + c2 * n1)
    h0 = x0 * x0 + x1 * x1 - d2
    h = h0 + 2.0 * tau * a + tau * tau * b
    w = 2.0 * a + 2.0 * tau * b
    t2 = 2.0 * tau
    t22 = t2 * tau
    h_xi = (2.0 * x0 + t2 * n0 + w * dxi[0], 2.0 * x1 + t2 * n1 + w * dxi[1])
    h_nu = (t2 * x0 + t22 * n0 + w * dnu[0], t2 * x1 + t22 * n1 + w * dnu[1])
    return h, h_xi, h_nu, h0, tau, dxi, dnu


def _rff_scalar(x0: float, x1: float, n0: float, n1: float, d2: float, horizon: Horizon, relaxation: Relaxation) -> tuple:
    """One pair's (H, ∂H/∂ξ, ∂H/∂ν, h0, τ̂) of (2.23) on floats (as :func:`_rff_core`)."""
    h, h_xi, h_nu, h0, tau, dxi, dnu = _ff_scalar(x0, x1, n0, n1, d2, horizon)
    gain = relaxation.gain
    if relaxation.mode == "constant":
        g2 = 2.0 * gain
        return h + gain * h0, (h_xi[0] + g2 * x0, h_xi[1] + g2 * x1), h_nu, h0, tau
    over = tau - relaxation.offset
    if over > relaxation.floor:
        k0, dkh = gain * over, gain * h0
    else:
        k0, dkh = gain * relaxation.floor, 0.0
    k2 = 2.0 * k0
    H_xi = (h_xi[0] + k2 * x0 + dkh * dxi[0], h_xi[1] + k2 * x1 + dkh * dxi[1])
    H_nu = (h_nu[0] + dkh * dnu[0], h_nu[1] + dkh * dnu[1])
    return h + k0 * h0, H_xi, H_nu, h0, tau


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


class CollisionCBF(Condition):
    """Rows L_g h·u ≥ −(L_f h + α(h)) for every pair constraint, h = h_τ̂ (2.17) or H (2.23).

    With all controls free this is the centralized row (2.28d) (both agents' inputs); with only
    the ego's controls free (the others fixed, e.g. to zero, in the drift) it is the decentralized
    row (2.7c). ``alpha_mode="h0_scaled"`` uses α(h) = h0·h (the CDC-era code, SCENARIOS.md §11 #6)
    instead of the class-K ``alpha`` (thesis α(h) = 10h).

    Evaluated for all pairs at once (:class:`~wrappers.cbf.pairs.PairGeometry`): bicycle bodies are
    stacked and every pair's kernel runs in one vectorized call.

    ``prediction="turning"`` replaces the straight-line prediction by the turning-agent prediction
    of §2.2.2 (:class:`~wrappers.cbf.turning.TurningFutureFocusedBarrier`, τ* of (2.16) found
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
        """The rows of a few pairs on Python floats (the same formulas as :meth:`_rows_vectorized`)."""
        hz, rl, ff = self.horizon, self.relaxation, self.barrier == "ff"
        hs, h0s, lfs, lgs = [], [], [], []
        for (x0, x1, n0, n1, af0, af1, agx, agy), d2 in zip(self._geometry.evaluate_floats(ctx), self._geometry.distance_sq):
            if ff:
                h, h_xi, h_nu, h0 = _ff_scalar(x0, x1, n0, n1, d2, hz)[:4]
            else:
                h, h_xi, h_nu, h0, _ = _rff_scalar(x0, x1, n0, n1, d2, hz, rl)
            hs.append(h)
            h0s.append(h0)
            lfs.append(h_xi[0] * n0 + h_xi[1] * n1 + h_nu[0] * af0 + h_nu[1] * af1)  # (2.20)
            lgs.append([h_nu[0] * gx + h_nu[1] * gy for gx, gy in zip(agx, agy)])
        h = np.array(hs)
        return self._finish(np.array(lgs).reshape(len(hs), ctx.g.shape[1]), np.array(lfs), h, np.array(h0s))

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
