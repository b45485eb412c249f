"""The turning-agent prediction of thesis §2.2.2: FF-CBF / RFF-CBF for non-zero slip angles.

With β_i ≠ 0 the zero-control prediction (2.12) is no longer a straight line: under û = 0 a
bicycle keeps β and v, so ψ̇ = v tan β / l_r is constant and its c.g. runs on a circle
(:meth:`safe_envs.constraints.collision.BicycleBody.predict`, exact). The predicted distance is then nonlinear
in τ and the thesis takes the first minimizer of D² numerically (2.16):

    τ* = min 𝓜,  𝓜 = argmin_{τ ∈ [0, τ̄]} D²(ẑ_i(t + τ), ẑ_j(t + τ)),
    h_T,ij = D²(ẑ_i(t + τ*), ẑ_j(t + τ*)) − (2R)²                     (2.16), (2.17)

over the prediction interval 𝒯 = [t, t + τ̄] of (2.12); the RFF form adds α0(h0) = k0·h0 with
k0 = c·max(τ* − 1, ε0) as (2.23) does with τ̂. (The thesis prints ξ(t + τ) = ξ + ντ + ∫α ds and
an α(s) whose components are swapped; we use the exact prediction instead.)

Numerics: D² is sampled on ``samples`` + 1 points of [0, τ̄]; every sign change − → + of
dD²/dτ = 2ξ̂·ν̂ between samples is refined by safeguarded Newton steps (d²D²/dτ² = 2ν̂·ν̂ + 2ξ̂·α̂);
with the end points (τ = 0 if dD²/dτ(0) ≥ 0, τ̄ if dD²/dτ(τ̄) ≤ 0) these are the candidate
minimizers, and τ* is the smallest one attaining the least D² (ties within 1e-12 relative).

Derivatives. h_T(z) = min_τ D²(τ, z) − (2R)² is a value function, so by Danskin's theorem, where
the minimizer is unique, ∇h_T = ∂D²/∂z at fixed τ = τ* (at an interior minimizer ∂D²/∂τ = 0, at
an end point τ* is locally constant): exact, and tested against finite differences. Where two
minima tie, h_T is the minimum of two smooth branches (a kink); the gradient of the chosen
branch (the smaller τ, as (2.16) prescribes) is an element of the generalized gradient. The RFF
term needs ∂τ*/∂z: −(∂²D²/∂τ∂z)/(∂²D²/∂τ²) at an interior minimizer (implicit function
theorem), zero at an end point.

Zero slip reduces this to the constant-velocity prediction with τ* = clip(−ξ·ν/ν·ν, 0, τ̄), the
exact minimizer that (2.18)–(2.19) approximate smoothly.
"""

from __future__ import annotations

import numpy as np

from safe_envs.constraints.collision import PairDistance
from safe_envs.errors import ConfigError
from safe_envs.constraints import Constraint

#: D² values within this relative tolerance count as the same minimum (then the smaller τ wins, (2.16))
TIE_TOLERANCE = 1e-12


class TurningFutureFocusedBarrier(Constraint):
    """h_T,ij of (2.16)–(2.17) over the joint state (``relaxation`` given: the RFF form (2.23))."""

    relative_degree = 1

    def __init__(self, base: PairDistance, tau_bar: float = 5.0, samples: int = 50, relaxation=None, name: str | None = None) -> None:
        if not isinstance(base, PairDistance):
            raise ConfigError(f"the turning prediction transforms a PairDistance constraint, got {type(base).__name__}")
        if not (float(tau_bar) > 0 and int(samples) >= 2):
            raise ConfigError(f"turning prediction needs τ̄ > 0 and at least 2 samples, got {tau_bar}, {samples}")
        self.base = base
        self.tau_bar, self.samples = float(tau_bar), int(samples)
        self.relaxation = relaxation
        prefix = "ff-turn" if relaxation is None else "rff-turn"
        self.name = name if name is not None else f"{prefix}:{base.name}"
        self._grid = np.linspace(0.0, self.tau_bar, self.samples + 1)

    # ------------------------------------------------------------------ prediction
    def _relative(self, x, tau):
        """ξ̂(τ), ν̂(τ), α̂(τ) of the pair, each (K, 2)."""
        pi, vi, ai = self.base.body_i.predict(x, tau)
        pj, vj, aj = self.base.body_j.predict(x, tau)
        return pi - pj, vi - vj, ai - aj

    def _slope(self, x, tau: float) -> tuple[float, float]:
        """dD²/dτ = 2ξ̂·ν̂ and d²D²/dτ² = 2ν̂·ν̂ + 2ξ̂·α̂ at one τ."""
        xi, nu, acc = self._relative(x, np.array([tau]))
        return float(2.0 * xi[0] @ nu[0]), float(2.0 * (nu[0] @ nu[0] + xi[0] @ acc[0]))

    def _refine(self, x, lo: float, hi: float) -> float:
        """The root of dD²/dτ in [lo, hi] (negative at lo, positive at hi): Newton, bisection as safeguard."""
        tau = 0.5 * (lo + hi)
        for _ in range(100):
            g, dg = self._slope(x, tau)
            if g == 0.0:
                return tau
            if g < 0.0:
                lo = tau
            else:
                hi = tau
            step = tau - g / dg if dg > 0.0 else None
            if step is not None and lo < step < hi:
                converged = abs(step - tau) <= 1e-13 * (1.0 + tau)
                tau = step
                if converged:
                    return tau
            else:
                tau = 0.5 * (lo + hi)
            if hi - lo <= 1e-13 * (1.0 + hi):
                return tau
        return tau

    def minimizer(self, x: np.ndarray) -> tuple[float, float, bool]:
        """(τ*, D²(τ*), interior) of (2.16) for one state x."""
        x = np.asarray(x, dtype=float)
        grid = self._grid
        xi, nu, _ = self._relative(x, grid)
        d2 = np.sum(xi * xi, axis=1)
        slope = 2.0 * np.sum(xi * nu, axis=1)
        candidates = []
        if slope[0] >= 0.0:
            candidates.append((0.0, float(d2[0]), False))
        for k in np.flatnonzero((slope[:-1] < 0.0) & (slope[1:] > 0.0)):
            tau = self._refine(x, float(grid[k]), float(grid[k + 1]))
            xt = self._relative(x, np.array([tau]))[0][0]
            candidates.append((tau, float(xt @ xt), True))
        for k in np.flatnonzero((slope[1:-1] == 0.0) & (slope[:-2] < 0.0)):
            candidates.append((float(grid[k + 1]), float(d2[k + 1]), True))
        if slope[-1] <= 0.0:
            candidates.append((self.tau_bar, float(d2[-1]), False))
        # (never empty: a slope that starts negative and ends positive changes sign at some sample)
        best = min(c[1] for c in candidates)
        tol = TIE_TOLERANCE * (1.0 + abs(best))
        return min((c for c in candidates if c[1] <= best + tol), key=lambda c: c[0])

    # ------------------------------------------------------------------ Constraint API
    def _one(self, x: np.ndarray, with_grad: bool):
        tau, d2, interior = self.minimizer(x)
        h0 = float(self.base.value(0.0, x))
        h = d2 - self.base.distance**2
        k0, dk = self._gain(tau)
        value = h + k0 * h0
        if not with_grad:
            return value
        t = np.array([tau])
        xi, nu, acc = self._relative(x, t)
        xi, nu, acc = xi[0], nu[0], acc[0]
        bi, bj = self.base.body_i, self.base.body_j
        dpi, dvi = (a[0] for a in bi.predict_jacobians(x, t))
        dpj, dvj = (a[0] for a in bj.predict_jacobians(x, t))
        grad = np.zeros(x.shape)
        grad[bi.block] += 2.0 * xi @ dpi  # Danskin: ∂D²/∂z at fixed τ = τ*
        grad[bj.block] -= 2.0 * xi @ dpj
        if k0:
            grad = grad + k0 * self.base.grad(0.0, x)
        if dk and interior:
            # ∂τ*/∂z = −(∂g/∂z)/(∂g/∂τ), g = dD²/dτ = 2ξ̂·ν̂ (implicit function theorem at g(τ*) = 0)
            dg = np.zeros(x.shape)
            dg[bi.block] += 2.0 * (nu @ dpi + xi @ dvi)
            dg[bj.block] -= 2.0 * (nu @ dpj + xi @ dvj)
            curvature = 2.0 * (nu @ nu + xi @ acc)
            if curvature > 0.0:
                grad = grad - (dk * h0 / curvature) * dg
        return value, grad

    def _gain(self, tau: float) -> tuple[float, float]:
        """k0(τ*) and ∂k0/∂τ* of α0(h0) = k0·h0 (2.23); (0, 0) for the FF form."""
        r = self.relaxation
        if r is None:
            return 0.0, 0.0
        if r.mode == "constant":
            return r.gain, 0.0
        over = tau - r.offset
        return (r.gain * over, r.gain) if over > r.floor else (r.gain * r.floor, 0.0)

    def value(self, t, x):
        x = np.asarray(x, dtype=float)
        if x.ndim == 1:
            return np.float64(self._one(x, False))
        return np.array([self._one(xx, False) for xx in x.reshape(-1, x.shape[-1])]).reshape(x.shape[:-1])

    def grad(self, t, x):
        x = np.asarray(x, dtype=float)
        if x.ndim == 1:
            return self._one(x, True)[1]
        return np.array([self._one(xx, True)[1] for xx in x.reshape(-1, x.shape[-1])]).reshape(x.shape)

    def value_and_grad(self, t, x: np.ndarray) -> tuple[float, np.ndarray]:
        """(h, ∇h) at one state with one minimization (what a CBF row needs)."""
        return self._one(np.asarray(x, dtype=float), True)

    def tau_star(self, x: np.ndarray) -> float:
        """τ* of (2.16) at state x."""
        return self.minimizer(x)[0]
