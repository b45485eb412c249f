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

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from safe_envs.collision import BicycleBody, PairDistance, bicycle_velocity, bicycle_velocity_jacobian
from safe_envs.errors import ConfigError
from safe_envs.spec import Constraint
from wrappers.cbf.base import Condition, ConditionRows, StepContext
from wrappers.cbf.class_k import ClassK, Linear

RELAXATIONS = ("tau_scaled", "constant")
ALPHA_MODES = ("linear", "h0_scaled")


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


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise 2-D dot product (cheaper than np.sum over a length-2 axis)."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]


def smooth_step(s: np.ndarray, delta: float, k: float) -> tuple[np.ndarray, np.ndarray]:
    """K_δ(s) = ½ + ½ tanh(k(s − δ)) and K_δ'(s) = ½k·sech²(k(s − δ)) (2.18), (2.20)."""
    th = np.tanh(k * (s - delta))
    return 0.5 + 0.5 * th, 0.5 * k * (1.0 - th * th)


def tau_hat_terms(xi: np.ndarray, nu: np.ndarray, horizon: Horizon):
    """τ̂ (2.18) and its gradients ∂τ̂/∂ξ, ∂τ̂/∂ν; inputs (..., 2)."""
    a = _dot(xi, nu)
    den = _dot(nu, nu) + horizon.eps
    ts = -a / den  # τ̂* (2.19)
    k0, dk0 = smooth_step(ts, 0.0, horizon.k)
    kb, dkb = smooth_step(ts, horizon.tau_bar, horizon.k)
    tau = ts * k0 + (horizon.tau_bar - ts) * kb
    dtau_dts = k0 - kb + ts * dk0 + (horizon.tau_bar - ts) * dkb
    dts_dxi = -nu / den[..., None]
    dts_dnu = -xi / den[..., None] + (2.0 * a / den**2)[..., None] * nu
    return tau, dtau_dts[..., None] * dts_dxi, dtau_dts[..., None] * dts_dnu


def future_focused_terms(xi: np.ndarray, nu: np.ndarray, distance, horizon: Horizon):
    """(h_τ̂, ∂h/∂ξ, ∂h/∂ν, h0, τ̂, ∂τ̂/∂ξ, ∂τ̂/∂ν) of the FF-CBF (2.17), batched over leading axes.

    ``distance`` (2R) is a number or an array of the batch shape.
    """
    tau, dt_xi, dt_nu = tau_hat_terms(xi, nu, horizon)
    a = _dot(xi, nu)
    b = _dot(nu, nu)
    h0 = _dot(xi, xi) - distance**2
    h = h0 + 2.0 * tau * a + tau * tau * b
    w = (2.0 * a + 2.0 * tau * b)[..., None]  # ∂h/∂τ̂ = 2(ξ + ντ̂)·ν
    t1 = tau[..., None]
    h_xi = 2.0 * xi + 2.0 * t1 * nu + w * dt_xi
    h_nu = 2.0 * t1 * xi + 2.0 * t1 * t1 * nu + w * dt_nu
    return h, h_xi, h_nu, h0, tau, dt_xi, dt_nu


def relaxed_terms(xi: np.ndarray, nu: np.ndarray, distance, horizon: Horizon, relaxation: Relaxation):
    """(H, ∂H/∂ξ, ∂H/∂ν, h0, τ̂) of the RFF-CBF H = h_τ̂ + k0(τ̂)·h0 (2.23)."""
    h, h_xi, h_nu, h0, tau, dt_xi, dt_nu = future_focused_terms(xi, nu, distance, horizon)
    if relaxation.mode == "constant":
        k0 = np.full_like(h0, relaxation.gain)
        dk = np.zeros_like(h0)
    else:
        over = tau - relaxation.offset
        active = over > relaxation.floor
        k0 = relaxation.gain * np.where(active, over, relaxation.floor)
        dk = np.where(active, relaxation.gain, 0.0)
    H = h + k0 * h0
    H_xi = h_xi + k0[..., None] * 2.0 * xi + (dk * h0)[..., None] * dt_xi
    H_nu = h_nu + (dk * h0)[..., None] * dt_nu
    return H, H_xi, H_nu, h0, tau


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

    Evaluated for all pairs at once: bicycle bodies are stacked and every pair's kernel runs in one
    vectorized call.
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
    ) -> None:
        if barrier not in ("ff", "rff"):
            raise ConfigError(f"barrier must be 'ff' (2.17) or 'rff' (2.23), got {barrier!r}")
        if alpha_mode not in ALPHA_MODES:
            raise ConfigError(f"alpha_mode must be one of {ALPHA_MODES}, got {alpha_mode!r}")
        self.constraint_names = constraint_names
        self.barrier, self.horizon, self.relaxation = barrier, horizon, relaxation
        self.alpha = alpha if alpha is not None else Linear(10.0)
        self.alpha_mode = alpha_mode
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
        bodies = {}
        for c in pairs:
            bodies.setdefault(c.body_i.offset, c.body_i)
            bodies.setdefault(c.body_j.offset, c.body_j)
        self._bodies = [bodies[o] for o in sorted(bodies)]
        slot = {b.offset: k for k, b in enumerate(self._bodies)}
        self._I = np.array([slot[c.body_i.offset] for c in pairs])
        self._J = np.array([slot[c.body_j.offset] for c in pairs])
        self._dist = np.array([c.distance for c in pairs])
        self._bicycles = all(isinstance(b, BicycleBody) for b in self._bodies)
        if self._bicycles:
            self._block_idx = np.array([np.arange(b.offset, b.offset + 5) for b in self._bodies])
        self._labels = tuple(f"{self.name}:{c.name}" for c in pairs)
        self.barriers = tuple(
            FutureFocusedBarrier(c, self.horizon) if self.barrier == "ff" else RelaxedFutureFocusedBarrier(c, self.horizon, self.relaxation)
            for c in pairs
        )

    def _body_kinematics(self, ctx: StepContext):
        """Per body: p, ṗ, and the drift/control parts of p̈ = J_ṗ(f + g u)."""
        if self._bicycles:
            idx = self._block_idx
            blocks = ctx.x[idx]
            J = bicycle_velocity_jacobian(blocks)
            vel = bicycle_velocity(blocks)
            acc_f = np.einsum("bkn,bn->bk", J, ctx.f[idx])
            acc_g = np.einsum("bkn,bnm->bkm", J, ctx.g[idx])
            return blocks[:, :2], vel, acc_f, acc_g
        pos, vel, acc_f, acc_g = [], [], [], []
        for b in self._bodies:
            J = b.velocity_jacobian(ctx.x)
            pos.append(b.position(ctx.x))
            vel.append(b.velocity(ctx.x))
            acc_f.append(J @ ctx.f[b.block])
            acc_g.append(J @ ctx.g[b.block])
        return np.array(pos), np.array(vel), np.array(acc_f), np.array(acc_g)

    def rows(self, ctx: StepContext) -> ConditionRows:
        pos, vel, acc_f, acc_g = self._body_kinematics(ctx)
        I, J = self._I, self._J
        xi, nu = pos[I] - pos[J], vel[I] - vel[J]
        if self.barrier == "ff":
            h, h_xi, h_nu, h0, _, _, _ = future_focused_terms(xi, nu, self._dist, self.horizon)
        else:
            h, h_xi, h_nu, h0, _ = relaxed_terms(xi, nu, self._dist, self.horizon, self.relaxation)
        lf = _dot(h_xi, nu) + _dot(h_nu, acc_f[I] - acc_f[J])
        lg = np.einsum("pk,pkm->pm", h_nu, acc_g[I] - acc_g[J])
        alpha = h0 * h if self.alpha_mode == "h0_scaled" else self.alpha(h)
        return ConditionRows(
            A_u=lg,
            A_z=np.zeros((len(h), 0)),
            b=-(lf + alpha),
            labels=self._labels,
            values=h,
        )
