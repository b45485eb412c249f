"""Batched forms of the Chapter 3 literature baselines' adaptation laws (:mod:`wrappers.estimators.baselines`,
thesis Table 3.1; formulas of the author's comparison code, docs/sources.md §3.6), per sub-env of a native
vector env:

* :class:`BatchedRaCBFAdaptation` — LOP/LSM [198]: θ̂̇ = −Γ(∂h_r/∂x·Δ(x))ᵀ on the smallest h_r, clipped to
  the current box; with SMID (LSM) the set-membership boxes from the filters (3.18), one box and one
  window of the last samples per sub-env.
* :class:`BatchedCLFGradientAdaptation` — TAY [32]: θ̂̇ = Γ(∂V/∂x·Δ(x))ᵀ (Euler, not clipped).
* :class:`BatchedPiecewiseConstantDisturbanceEstimator` — ZHA [87]: the state predictor with a
  piecewise-constant d̂ resampled every T_s, and the bound γ(t, x).

Each is built from the plan's single estimator (same options) and evaluates its formulas on the rows of
the sub-envs that step or reset (see :mod:`wrappers.estimators.base_batched`).
"""

from __future__ import annotations

import math

import numpy as np

from safe_envs.errors import ConfigError
from wrappers.cbf.zeroing_batched import contract
from wrappers.estimators.base_batched import (
    BatchedDiagonalGainEstimator,
    BatchedMeasurement,
)
from wrappers.estimators.baselines import (
    CLFGradientAdaptation,
    PiecewiseConstantDisturbanceEstimator,
    RaCBFAdaptation,
)
from wrappers.estimators.fixed_time import CriticallyDampedFilter


def _matvec(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(k, i, j) · (k, j) → (k, i)."""
    return np.einsum("kij,kj->ki", A, v)


def _step_rows(f: CriticallyDampedFilter, idx: np.ndarray, xi, dt: float, slope=0.0) -> CriticallyDampedFilter:
    """Step the rows ``idx`` of a batched (3.18) filter with the single filter's own arithmetic; returns
    a filter holding just those rows."""
    rows = CriticallyDampedFilter(f.k_e)
    rows.value, rows.rate = f.value[idx], f.rate[idx]
    rows.step(xi, dt, slope)
    f.value[idx], f.rate[idx] = rows.value, rows.rate
    return rows


class BatchedRaCBFAdaptation(BatchedDiagonalGainEstimator):
    """:class:`~wrappers.estimators.baselines.RaCBFAdaptation` per sub-env: its box [θ_min, θ_max] (N, p)
    (shrunk by SMID), its error bound = the box width (N, p), ``singular_samples`` (N,)."""

    def __init__(self, single: RaCBFAdaptation, num_envs: int) -> None:
        super().__init__(single, num_envs)
        self.smid = None if single.smid is None else dict(single.smid)
        N, p, n = self.num_envs, self.p, self.spec.model.state_dim
        self._lo = np.tile(self.theta_lower, (N, 1))
        self._hi = np.tile(self.theta_upper, (N, 1))
        self.t0 = np.zeros(N)
        self.singular_samples = np.zeros(N, dtype=np.int64)
        if self.smid is not None:
            self._filters = tuple(CriticallyDampedFilter(self.smid["k_e"]) for _ in range(3))
            for f, shape in zip(self._filters, ((N, n), (N, n), (N, n, p))):
                f.reset(np.zeros(shape))
            window = int(self.smid["window"])
            # the last ``window`` sample boxes of each sub-env (a ring; empty slots never bind the max / min)
            self._sample_lo = np.full((N, window, p), -np.inf)
            self._sample_hi = np.full((N, window, p), np.inf)
            self._count = np.zeros(N, dtype=np.int64)

    @property
    def lower(self) -> np.ndarray:
        return self._lo

    @property
    def upper(self) -> np.ndarray:
        return self._hi

    def error_bound(self, t: np.ndarray) -> np.ndarray:
        """(N, p) |θ̃_i| ≤ θ_max,i − θ_min,i: θ̂ and θ* both lie in the box."""
        return self._hi - self._lo

    def reset(self, mask: np.ndarray, t: np.ndarray, x: np.ndarray) -> None:
        idx = np.flatnonzero(mask)
        if not idx.size:
            return
        self._reset_gain(idx, t[idx], x[idx])
        self._lo[idx], self._hi[idx] = self.theta_lower, self.theta_upper
        self.t0[idx] = t[idx]
        self.singular_samples[idx] = 0
        if self.smid is not None:
            for f in self._filters:
                f.value[idx] = 0.0
                f.rate[idx] = 0.0
            self._sample_lo[idx], self._sample_hi[idx] = -np.inf, np.inf
            self._count[idx] = 0

    def update(self, mask: np.ndarray, measurement: BatchedMeasurement) -> None:
        idx = np.flatnonzero(mask)
        if not idx.size:
            return
        m = measurement.rows(idx)
        spec, model = self.spec, self.spec.model
        # the smallest h_r is the smallest h (the same shrink for all), with ∂h_r/∂x = ∂h/∂x
        values = np.stack([np.asarray(c.value(m.t, m.x), dtype=float) for c in spec.constraints], axis=1)
        grads = np.stack([c.grad(m.t, m.x) for c in spec.constraints], axis=1)
        smallest = np.argmin(values, axis=1)
        grad = grads[np.arange(idx.size), smallest]
        row = contract(grad[:, None, :], model.regressor(m.x))[:, 0]
        theta = self.theta[idx] - m.dt * (self.gamma_diag[idx] * row)
        if self.smid is not None:
            self._identify(idx, m)
        self.theta[idx] = np.clip(theta, self._lo[idx], self._hi[idx])

    def _identify(self, idx: np.ndarray, m: BatchedMeasurement) -> None:
        model, smid = self.spec.model, self.smid
        xf_all, phif_all, Phif_all = self._filters
        xf = _step_rows(xf_all, idx, m.x, m.dt, (m.x_next - m.x) / m.dt)
        phif = _step_rows(phif_all, idx, model.f(m.x) + _matvec(model.g(m.x), m.u), m.dt)
        Phif = _step_rows(Phif_all, idx, model.regressor(m.x), m.dt)
        started = (m.t + m.dt) - self.t0[idx] > smid["start_time"]
        Phi = Phif.value
        singular = started & (np.linalg.cond(Phi) > 1e8)
        self.singular_samples[idx[singular]] += 1
        use = np.flatnonzero(started & ~singular)
        if not use.size:
            return
        rows = idx[use]
        inv = np.linalg.inv(Phi[use])
        center = _matvec(inv, xf.rate[use] - phif.value[use])
        half = _matvec(np.abs(inv), np.full((use.size, Phi.shape[1]), smid["D"]))
        slot = self._count[rows] % self._sample_lo.shape[1]
        self._sample_lo[rows, slot] = center - half
        self._sample_hi[rows, slot] = center + half
        self._count[rows] += 1
        lows = np.max(self._sample_lo[rows], axis=1)
        highs = np.min(self._sample_hi[rows], axis=1)
        lo, hi = self._lo[rows], self._hi[rows]
        accept = (lows <= highs) & (lows >= lo) & (highs <= hi) & (highs - lows >= smid["D"])
        self._lo[rows] = np.where(accept, lows, lo)
        self._hi[rows] = np.where(accept, highs, hi)

    @classmethod
    def from_single(cls, single: RaCBFAdaptation, num_envs: int) -> BatchedRaCBFAdaptation:
        return cls(single, num_envs)


class BatchedCLFGradientAdaptation(BatchedDiagonalGainEstimator):
    """:class:`~wrappers.estimators.baselines.CLFGradientAdaptation` per sub-env (error bound infinite, the base's)."""

    def __init__(self, single: CLFGradientAdaptation, num_envs: int) -> None:
        super().__init__(single, num_envs)
        if self.spec.lyapunov is None:
            raise ConfigError("the aCLF adaptation needs a goal Lyapunov function (spec.lyapunov)")

    def reset(self, mask: np.ndarray, t: np.ndarray, x: np.ndarray) -> None:
        idx = np.flatnonzero(mask)
        if idx.size:
            self._reset_gain(idx, t[idx], x[idx])

    def update(self, mask: np.ndarray, measurement: BatchedMeasurement) -> None:
        idx = np.flatnonzero(mask)
        if not idx.size:
            return
        m = measurement.rows(idx)
        c = contract(self.spec.lyapunov.grad(m.t, m.x)[:, None, :], self.spec.model.regressor(m.x))[:, 0]
        self.theta[idx] = self.theta[idx] + m.dt * (self.gamma_diag[idx] * c)

    @classmethod
    def from_single(cls, single: CLFGradientAdaptation, num_envs: int) -> BatchedCLFGradientAdaptation:
        return cls(single, num_envs)


class BatchedPiecewiseConstantDisturbanceEstimator:
    """:class:`~wrappers.estimators.baselines.PiecewiseConstantDisturbanceEstimator` (ZHA [87]) per sub-env:
    x̂ (N, n), d̂ (N, n), the next resampling time (N,), and the bound γ(t, x) (N,)."""

    def __init__(self, single: PiecewiseConstantDisturbanceEstimator, num_envs: int) -> None:
        self.single = single
        self.name = single.name
        self.spec = single.spec
        self.num_envs = int(num_envs)
        self.a, self.sample_time, self.xi, self.span, self.horizon = single.a, single.sample_time, single.xi, single.span, single.horizon
        self.theta_abs_max, self.u_norm = single.theta_abs_max, single.u_norm
        n = self.spec.model.state_dim
        self.x_hat = np.zeros((self.num_envs, n))
        self.d_hat = np.zeros((self.num_envs, n))
        self.t0 = np.zeros(self.num_envs)
        self._next_sample = np.zeros(self.num_envs)

    def reset(self, mask: np.ndarray, t: np.ndarray, x: np.ndarray) -> None:
        idx = np.flatnonzero(mask)
        self.x_hat[idx] = x[idx]
        self.d_hat[idx] = 0.0
        self.t0[idx] = t[idx]
        self._next_sample[idx] = self.t0[idx] + self.sample_time

    def update(self, mask: np.ndarray, measurement: BatchedMeasurement) -> None:
        idx = np.flatnonzero(mask)
        if not idx.size:
            return
        m = measurement.rows(idx)
        model = self.spec.model
        x_err = self.x_hat[idx] - m.x
        x_hat = self.x_hat[idx] + m.dt * (model.f(m.x) + _matvec(model.g(m.x), m.u) + self.d_hat[idx] - self.a * x_err)
        self.x_hat[idx] = x_hat
        due = (m.t + m.dt) >= self._next_sample[idx] - 1e-12
        rows = idx[due]
        self.d_hat[rows] = -self.a / math.expm1(self.a * self.sample_time) * (x_hat[due] - m.x_next[due])
        self._next_sample[rows] += self.sample_time

    def disturbance_bound(self, t: np.ndarray, x: np.ndarray) -> np.ndarray:
        """(N,) γ(t) with the disturbance magnitude D̄ at each sub-env's x (the single estimator's formula)."""
        Delta = self.spec.model.regressor(x)
        d_max = np.sqrt(np.sum((np.sum(np.abs(Delta), axis=-1) * self.theta_abs_max) ** 2, axis=-1))
        l_d = d_max / self.span * self.xi
        l_t = d_max / self.horizon * self.xi
        theta_z = l_d * self.span + self.xi * d_max
        eta = l_t + l_d * (self.u_norm + theta_z)
        n = self.spec.model.state_dim
        later = 2.0 * np.sqrt(eta) * eta * self.sample_time + math.sqrt(n) * (1.0 - math.exp(-self.a * self.sample_time)) * theta_z
        return np.where(t - self.t0 < self.sample_time, theta_z, later)

    @classmethod
    def from_single(cls, single: PiecewiseConstantDisturbanceEstimator, num_envs: int) -> BatchedPiecewiseConstantDisturbanceEstimator:
        return cls(single, num_envs)
