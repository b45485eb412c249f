"""Batched forms of the fixed-time estimators of thesis Chapter 3 (:mod:`wrappers.estimators.fixed_time`):
θ̂, Γ, the error bounds and every filter state on stacked arrays over the sub-envs of a native vector env.

* :class:`BatchedRegressionFixedTimeEstimator` — Theorem 3.4 ("PRO", and the default
  ``fxts-predictor`` of ``robust-adaptive-cbf``): the law (3.35) θ̂̇ = ΓMᵀv(a‖v‖^{2/μ} + b/‖v‖^{2/μ}) on
  M θ̃ = v built by the perfect rate measurement (3.25), its finite-difference form, or the state
  predictor (3.26)–(3.32); error bound ``"sampled"`` (:class:`BatchedSampledErrorBound`) or
  ``"continuous"`` (3.48) (:class:`BatchedFixedTimeErrorBound`).
* :class:`BatchedFilteredFixedTimeEstimator` — Theorem 3.3 ("BLA"): the filters (3.18), P and Q
  (3.19)–(3.20), W = Pθ̂ − Q (3.21) and the law (3.22), with the continuous bound (3.44).

Each is built from the single estimator the plan made (``from_single``), takes its options and gains,
and evaluates the single estimator's formulas on the rows of the sub-envs that step (or reset), so
sub-env i follows the single estimator of a single env given the same data: the same float operations
where numpy's elementwise functions are used on both sides (batched LAPACK calls — SVD, eigvalsh, solve —
run the single call's routine once per sub-env), and sums over the few state or parameter coordinates
that may round differently from a matrix product (≈ 10⁻¹⁶ relative; tests/test_vector_adaptive.py).
Γ differs per sub-env when it is ``"auto"`` (set from each sub-env's x₀).
"""

from __future__ import annotations

import math

import numpy as np

from safe_envs.errors import ConfigError
from wrappers.estimators.base_batched import (
    BatchedDiagonalGainEstimator,
    BatchedMeasurement,
)
from wrappers.estimators.fixed_time import (
    AssumptionError,
    CriticallyDampedFilter,
    FilteredFixedTimeEstimator,
    RegressionFixedTimeEstimator,
)


class BatchedFixedTimeErrorBound:
    """η(t), η̇(t), η̈(t) of :class:`~wrappers.estimators.fixed_time.FixedTimeErrorBound` per sub-env
    ((3.44)–(3.46) / (3.48)–(3.50), rate (3.52)), with c_lo, c_hi, λ_max(Γ) and t_start of each sub-env:

        η = √(2λ_max·(√(c_lo/c_hi)·tan A)^μ) (capped by ϑ),   A = max{Ξ − √(c_lo c_hi)/μ·max(t − t_start, 0), 0}.
    """

    def __init__(self, mu: float, width: np.ndarray, cap: bool, num_envs: int) -> None:
        self.mu = float(mu)
        self.theta_range = float(np.max(width))
        self.cap = bool(cap)
        shape = (int(num_envs),)
        self.c_lo, self.c_hi, self.lam_max = np.ones(shape), np.ones(shape), np.ones(shape)
        self.xi, self.rate, self.t_start = np.zeros(shape), np.ones(shape), np.zeros(shape)

    def reset(self, idx: np.ndarray, c_lo: np.ndarray, c_hi: np.ndarray, gamma_diag: np.ndarray, t_start: np.ndarray) -> None:
        """The bound of the sub-envs ``idx`` (their gains c_lo, c_hi (k,), Γ diagonals (k, p), start times)."""
        if not (np.all(c_lo > 0) and np.all(c_hi > 0) and self.mu > 1):
            raise AssumptionError(f"the error bound needs c₁, c₂ > 0 and μ > 1, got {c_lo}, {c_hi}, {self.mu}")
        p = gamma_diag.shape[1]
        v0 = np.array([0.5 * float(np.sum(np.full(p, self.theta_range) ** 2 / g)) for g in gamma_diag])  # the single's sum
        self.c_lo[idx], self.c_hi[idx] = c_lo, c_hi
        self.lam_max[idx] = np.max(gamma_diag, axis=1)
        self.xi[idx] = np.arctan(np.sqrt(c_hi / c_lo) * v0 ** (1.0 / self.mu))
        self.rate[idx] = np.sqrt(c_lo * c_hi) / self.mu
        self.t_start[idx] = t_start

    def _A(self, t: np.ndarray) -> np.ndarray:
        return np.maximum(self.xi - self.rate * np.maximum(t - self.t_start, 0.0), 0.0)

    def _raw(self, A: np.ndarray) -> np.ndarray:
        X = np.sqrt(self.c_lo / self.c_hi) * np.tan(A)
        return np.sqrt(2.0 * self.lam_max * X**self.mu)

    def eta(self, t: np.ndarray) -> np.ndarray:
        """(N,) η(t) (3.44)/(3.48), capped by ϑ."""
        val = self._raw(self._A(t))
        return np.minimum(val, self.theta_range) if self.cap else val

    def _moving(self, t: np.ndarray):
        """(A, where η moves: t ≥ t_start, A > 0 and not capped)."""
        A = self._A(t)
        moving = (t >= self.t_start) & (A > 0.0)
        if self.cap:
            moving &= self._raw(A) < self.theta_range
        return A, moving

    def eta_rate(self, t: np.ndarray) -> np.ndarray:
        """(N,) η̇(t) (3.52); 0 before t_start, while capped and after η reached 0."""
        A, moving = self._moving(t)
        out = np.zeros_like(A)
        i = np.flatnonzero(moving)
        if i.size:
            a, c_lo = A[i], self.c_lo[i]
            X = np.sqrt(c_lo / self.c_hi[i]) * np.tan(a)
            out[i] = -c_lo * np.sqrt(self.lam_max[i] / 2.0) * X ** (self.mu / 2.0 - 1.0) / np.cos(a) ** 2
        return out

    def eta_accel(self, t: np.ndarray) -> np.ndarray:
        """(N,) η̈(t), the derivative of (3.52) (as the single bound)."""
        A, moving = self._moving(t)
        out = np.zeros_like(A)
        i = np.flatnonzero(moving)
        if i.size:
            a, c_lo, c_hi, m = A[i], self.c_lo[i], self.c_hi[i], self.mu
            X = np.sqrt(c_lo / c_hi) * np.tan(a)
            sec2 = 1.0 / np.cos(a) ** 2
            out[i] = (
                c_lo
                * np.sqrt(self.lam_max[i] / 2.0)
                / m
                * sec2
                * ((m / 2.0 - 1.0) * c_lo * X ** (m / 2.0 - 2.0) * sec2 + 2.0 * np.sqrt(c_lo * c_hi) * np.tan(a) * X ** (m / 2.0 - 1.0))
            )
        return out


class BatchedSampledErrorBound:
    """:class:`~wrappers.estimators.fixed_time.SampledErrorBound` per sub-env: V̄_{k+1} = ρ_k²·min(V̄_k,
    ½‖v_k‖²/σ_min²) with ρ_k = max_i |1 − Δt·s_k·λ_i(Γ^{1/2}MᵀMΓ^{1/2})| over the nonzero eigenvalues, restarted
    from its cap when the row space of MΓ^{1/2} changes (a rank-deficient Δ) or a projection moved θ̂, and
    η = √(2λ_max(Γ)·V̄) capped by ϑ.

    The row space a sub-env's V̄ refers to is kept as its rank and its orthogonal projector BᵀB (the single
    bound compares two bases by max|BᵀB − B'ᵀB'| ≤ 10⁻⁹, the same test).
    """

    def __init__(self, width: np.ndarray, cap: bool, num_envs: int, p: int, rank_rtol: float = 1e-9) -> None:
        self.theta_range = float(np.max(width))
        self.cap = bool(cap)
        self.rank_rtol = float(rank_rtol)
        self.p = int(p)
        n = int(num_envs)
        self.gamma_diag = np.ones((n, p))
        self.lam_max = np.ones(n)
        self.v_cap = np.ones(n)
        self.v_bar = np.ones(n)
        #: rank of the row space V̄ refers to (p: all of ℝᵖ, the single bound's ``None``) and its projector
        self.rank = np.full(n, p, dtype=np.int64)
        self.projector = np.zeros((n, p, p))

    def reset(self, idx: np.ndarray, gamma_diag: np.ndarray) -> None:
        self.gamma_diag[idx] = gamma_diag
        self.lam_max[idx] = np.max(gamma_diag, axis=1)
        self.v_cap[idx] = [0.5 * float(np.sum(self.theta_range**2 / g)) for g in gamma_diag]  # the single's sum
        self.v_bar[idx] = self.v_cap[idx]
        self.rank[idx] = self.p
        self.projector[idx] = 0.0

    def advance(self, idx: np.ndarray, M: np.ndarray, step_gain: np.ndarray, v: np.ndarray, projected: np.ndarray) -> None:
        """One Euler step of the law for the sub-envs ``idx``: M (k, n, p), step_gain = Δt·s (k,), v (k, n),
        projected (k,) — :meth:`SampledErrorBound.advance` row by row."""
        MG = M * np.sqrt(self.gamma_diag[idx])[:, None, :]  # M Γ^{1/2}
        _, sv, Vt = np.linalg.svd(MG)
        top = sv[:, 0]
        rank = np.where(top > 0, np.sum(sv > self.rank_rtol * top[:, None], axis=1), 0)
        informed = rank > 0  # rank 0: no information this step, and θ̂ does not move
        p = self.p
        partial = rank < p
        new_projector = np.zeros_like(Vt)
        for r in np.unique(rank[informed & partial]):  # the projector BᵀB of the rows B = Vt[:r]
            sel = informed & partial & (rank == r)
            basis = Vt[sel, :r]
            new_projector[sel] = np.einsum("kri,krj->kij", basis, basis)
        old_rank, old_projector = self.rank[idx], self.projector[idx]
        same = (rank == old_rank) & (~partial | (np.max(np.abs(new_projector - old_projector), axis=(1, 2)) <= 1e-9))
        restart = informed & (~same | (projected & partial))
        v_bar = self.v_bar[idx]
        v_bar = np.where(restart, self.v_cap[idx], v_bar)
        self.rank[idx] = np.where(restart, rank, old_rank)
        self.projector[idx] = np.where(restart[:, None, None], new_projector, old_projector)
        track = informed & ~(restart & partial)  # a restarted row-space bound does not track this step
        k = np.flatnonzero(track)
        if k.size:
            r = rank[k]
            s = sv[k]
            lam = s**2
            within = np.arange(s.shape[1])[None, :] < r[:, None]
            rho = np.max(np.where(within, np.abs(1.0 - step_gain[k, None] * lam), -np.inf), axis=1)
            vk = v[k]
            sigma = s[np.arange(k.size), r - 1]
            posterior = 0.5 * np.sum(vk * vk, axis=1) / sigma**2
            v_next = rho * rho * np.minimum(v_bar[k], posterior)
            v_bar[k] = np.minimum(self.v_cap[idx][k], v_next) if self.cap else v_next
        self.v_bar[idx] = v_bar

    def eta(self) -> np.ndarray:
        """(N,) η = √(2λ_max(Γ)·V̄), capped by ϑ."""
        val = np.sqrt(2.0 * self.lam_max * self.v_bar)
        return np.minimum(val, self.theta_range) if self.cap else val


class _BatchedFixedTimeEstimator(BatchedDiagonalGainEstimator):
    """Shared: the projection onto Θ, the warm-up, t₀ per sub-env, the continuous bound and the log of
    assumption checks (``violations``: name → (N,) first time it failed in the episode, NaN if never)."""

    def __init__(self, single, num_envs: int) -> None:
        super().__init__(single, num_envs)
        self.project = single.project
        self.cap_error_bound = single.cap_error_bound
        self.warmup = single.warmup
        self.t0 = np.zeros(self.num_envs)
        self.violations: dict[str, np.ndarray] = {}
        self._bound: BatchedFixedTimeErrorBound | None = None

    def _reset_common(self, idx, t, x) -> None:
        self._reset_gain(idx, t, x)
        self.t0[idx] = t
        for first in self.violations.values():
            first[idx] = np.nan

    def _advance(self, idx: np.ndarray, theta_dot: np.ndarray, dt: float) -> np.ndarray:
        """Euler step of θ̂ of the sub-envs ``idx`` (then the optional projection onto Θ); returns the
        unprojected step."""
        theta = self.theta[idx] + dt * theta_dot
        self.theta[idx] = np.clip(theta, self.lower, self.upper) if self.project else theta
        return theta

    def _violate(self, name: str, idx: np.ndarray, t: np.ndarray) -> None:
        first = self.violations.setdefault(name, np.full(self.num_envs, np.nan))
        fresh = np.isnan(first[idx])
        first[idx[fresh]] = t[fresh]

    def _continuous_reset(self, idx: np.ndarray, c_lo: np.ndarray, c_hi: np.ndarray, mu: float) -> None:
        if self._bound is None:
            self._bound = BatchedFixedTimeErrorBound(mu, self.upper - self.lower, self.cap_error_bound, self.num_envs)
        self._bound.reset(idx, c_lo, c_hi, self.gamma_diag[idx], self.t0[idx] + self.warmup)

    def error_bound(self, t: np.ndarray) -> np.ndarray:
        """(N, p) η(t)·1 per sub-env."""
        return np.repeat(self._bound.eta(t)[:, None], self.p, axis=1)

    def error_bound_rate(self, t: np.ndarray) -> np.ndarray:
        return np.repeat(self._bound.eta_rate(t)[:, None], self.p, axis=1)

    def error_bound_accel(self, t: np.ndarray) -> np.ndarray:
        return np.repeat(self._bound.eta_accel(t)[:, None], self.p, axis=1)

    def continuous_bound(self) -> BatchedFixedTimeErrorBound | None:
        """The scalar-per-sub-env bound η(t)·1 when the estimator uses (3.44)/(3.48), else None."""
        return self._bound


class BatchedRegressionFixedTimeEstimator(_BatchedFixedTimeEstimator):
    """Theorem 3.4 (law (3.35)) per sub-env, from a single
    :class:`~wrappers.estimators.fixed_time.RegressionFixedTimeEstimator` (see its docstring for the schemes,
    the bounds and the discretization); state θ̂ (N, p), and for the predictor z (N, n), W (N, n, p)."""

    def __init__(self, single: RegressionFixedTimeEstimator, num_envs: int) -> None:
        super().__init__(single, num_envs)
        self.scheme = single.scheme
        self.error_bound_kind = single.error_bound_kind
        self.a, self.b, self.mu, self.sigma_min, self.k_e = single.a, single.b, single.mu, single.sigma_min, single.k_e
        n = self.spec.model.state_dim
        self.z = np.zeros((self.num_envs, n))
        self.W = np.zeros((self.num_envs, n, self.p))
        self._sampled = BatchedSampledErrorBound(self.upper - self.lower, self.cap_error_bound, self.num_envs, self.p)
        self.settling_time_bound = np.zeros(self.num_envs)

    def reset(self, mask: np.ndarray, t: np.ndarray, x: np.ndarray) -> None:
        idx = np.flatnonzero(mask)
        if not idx.size:
            return
        self._reset_common(idx, t[idx], x[idx])
        self.z[idx] = x[idx]
        self.W[idx] = 0.0
        self._sampled.reset(idx, self.gamma_diag[idx])
        # (3.33)–(3.34) with λ_min(Γ) (the single estimator's k_V), and the bound's gains (3.42)–(3.43)
        kv = self.sigma_min * np.sqrt(2.0 * np.min(self.gamma_diag[idx], axis=1))
        self.settling_time_bound[idx] = self.t0[idx] + self.warmup + self.mu * math.pi / (2.0 * kv**2 * math.sqrt(self.a * self.b))
        mu = self.mu
        self._continuous_reset(idx, self.b * kv ** (2.0 - 2.0 / mu), self.a * kv ** (2.0 + 2.0 / mu), mu)

    def error_bound(self, t: np.ndarray) -> np.ndarray:
        if self.error_bound_kind == "continuous":
            return super().error_bound(t)
        return np.repeat(self._sampled.eta()[:, None], self.p, axis=1)

    def error_bound_rate(self, t: np.ndarray) -> np.ndarray:
        """η̇·1: (3.52) for the continuous bound; 0 for the piecewise-constant sampled one."""
        if self.error_bound_kind == "continuous":
            return super().error_bound_rate(t)
        return np.zeros((self.num_envs, self.p))

    def error_bound_accel(self, t: np.ndarray) -> np.ndarray:
        if self.error_bound_kind == "continuous":
            return super().error_bound_accel(t)
        return np.zeros((self.num_envs, self.p))

    def continuous_bound(self):
        return self._bound if self.error_bound_kind == "continuous" else None

    def law_gain(self, v: np.ndarray) -> np.ndarray:
        """(k,) s = a‖v‖^{2/μ} + b/‖v‖^{2/μ} of (3.35) per row of v (0 at v = 0)."""
        nv = np.sqrt(np.sum(v * v, axis=1))
        out = np.zeros_like(nv)
        moving = nv != 0.0
        e = 2.0 / self.mu
        out[moving] = self.a * nv[moving] ** e + self.b / nv[moving] ** e
        return out

    def _regression(self, idx: np.ndarray, m: BatchedMeasurement):
        """(M (k, n, p), v (k, n)) of Assumption 3.5 for the sub-envs ``idx`` (m holds their rows)."""
        model = self.spec.model
        if self.scheme == "predictor":
            return self.W[idx], m.x - self.z[idx]
        if self.scheme == "perfect-rate":
            if m.xdot is None:
                raise ConfigError("the perfect-rate scheme needs the env's rate sensor (state_derivative), which is None")
            xdot = m.xdot
        else:
            xdot = (m.x_next - m.x) / m.dt
        Delta = model.regressor(m.x)
        g_u = np.einsum("kij,kj->ki", model.g(m.x), m.u)
        return Delta, xdot - model.f(m.x) - g_u - np.einsum("kij,kj->ki", Delta, self.theta[idx])

    def update(self, mask: np.ndarray, measurement: BatchedMeasurement) -> None:
        """One step of (3.35) (and of the predictor (3.26)–(3.27)) for the sub-envs of ``mask``."""
        idx = np.flatnonzero(mask)
        if not idx.size:
            return
        m = measurement.rows(idx)
        model = self.spec.model
        M, v = self._regression(idx, m)
        window = (self.t0[idx] + self.warmup <= m.t) & (m.t <= self.settling_time_bound[idx])
        if window.any():
            w = np.flatnonzero(window)
            sv = np.linalg.svd(M[w], compute_uv=False)
            top = sv[:, 0]
            # σ̲(M): the smallest singular value above 10⁻⁹·σ_max (0 for M = 0)
            smallest = np.where(top > 0, np.min(np.where(sv > 1e-9 * top[:, None], sv, np.inf), axis=1), 0.0)
            low = smallest < self.sigma_min
            if low.any():
                self._violate("sigma_min", idx[w[low]], m.t[w[low]])
        s = self.law_gain(v)
        theta_dot = self.gamma_diag[idx] * np.einsum("kij,ki->kj", M, v) * s[:, None]
        theta_before = self.theta[idx]
        unclipped = self._advance(idx, theta_dot, m.dt)
        self._sampled.advance(idx, M, m.dt * s, v, np.any(self.theta[idx] != unclipped, axis=1))
        if self.scheme == "predictor":
            # the single estimator's discretization: W first, z fed the increment θ̂ actually made
            Delta = model.regressor(m.x)
            e = m.x - self.z[idx]
            W = self.W[idx] + m.dt * (-self.k_e * self.W[idx] + Delta)
            self.W[idx] = W
            drift = model.f(m.x) + np.einsum("kij,kj->ki", model.g(m.x), m.u) + np.einsum("kij,kj->ki", Delta, theta_before) + self.k_e * e
            self.z[idx] = self.z[idx] + m.dt * drift + np.einsum("kij,kj->ki", W, self.theta[idx] - theta_before)

    @classmethod
    def from_single(cls, single: RegressionFixedTimeEstimator, num_envs: int) -> BatchedRegressionFixedTimeEstimator:
        return cls(single, num_envs)


class BatchedFilteredFixedTimeEstimator(_BatchedFixedTimeEstimator):
    """Theorem 3.3 (filters (3.18), P, Q (3.19)–(3.20), law (3.22)) per sub-env, from a single
    :class:`~wrappers.estimators.fixed_time.FilteredFixedTimeEstimator` (its discretization: the state filter
    on the piecewise-linear sampled path, φ and Φ held, P and Q integrated exactly, θ̂ by Euler). The
    filters are the single estimator's :class:`~wrappers.estimators.fixed_time.CriticallyDampedFilter`
    stepped on the stacked rows (it is elementwise)."""

    def __init__(self, single: FilteredFixedTimeEstimator, num_envs: int) -> None:
        super().__init__(single, num_envs)
        self.k_e, self.l_e = single.k_e, single.l_e
        self.c1, self.c2, self.gamma1, self.gamma2 = single.c1, single.c2, single.gamma1, single.gamma2
        self.filter_init = single.filter_init
        self.excitation_rtol = single.excitation_rtol
        self._mu = single._bound_gains()[2]  # raises AssumptionError unless γ₁ = 1 − 1/μ, γ₂ = 1 + 1/μ
        n, p, N = self.spec.model.state_dim, self.p, self.num_envs
        self._xf, self._phif, self._Phif = (CriticallyDampedFilter(self.k_e) for _ in range(3))
        self._xf.reset(np.zeros((N, n)))
        self._phif.reset(np.zeros((N, n)))
        self._Phif.reset(np.zeros((N, n, p)))
        self.P = np.zeros((N, p, p))
        self.Q = np.zeros((N, p))
        self.settling_time_bound = np.zeros(N)

    def reset(self, mask: np.ndarray, t: np.ndarray, x: np.ndarray) -> None:
        idx = np.flatnonzero(mask)
        if not idx.size:
            return
        self._reset_common(idx, t[idx], x[idx])
        for f in (self._xf, self._phif, self._Phif):
            f.value[idx] = 0.0
            f.rate[idx] = 0.0
        if self.filter_init == "state":
            self._xf.value[idx] = x[idx]
        self.P[idx] = 0.0
        self.Q[idx] = 0.0
        self.settling_time_bound[idx] = (
            self.t0[idx] + self.warmup + 1.0 / (self.c1 * (1.0 - self.gamma1)) + 1.0 / (self.c2 * (self.gamma2 - 1.0))
        )
        k = idx.size
        self._continuous_reset(idx, np.full(k, self.c1), np.full(k, self.c2), self._mu)

    def _step_filter(self, f: CriticallyDampedFilter, idx, xi, dt, slope=0.0) -> np.ndarray:
        """Step the filter's rows ``idx`` (the single filter's arithmetic on those rows); returns their values."""
        rows = CriticallyDampedFilter(self.k_e)
        rows.value, rows.rate = f.value[idx], f.rate[idx]
        rows.step(xi, dt, slope)
        f.value[idx], f.rate[idx] = rows.value, rows.rate
        return rows

    def update(self, mask: np.ndarray, measurement: BatchedMeasurement) -> None:
        idx = np.flatnonzero(mask)
        if not idx.size:
            return
        m = measurement.rows(idx)
        model = self.spec.model
        phi = model.f(m.x) + np.einsum("kij,kj->ki", model.g(m.x), m.u)
        xf = self._step_filter(self._xf, idx, m.x, m.dt, (m.x_next - m.x) / m.dt)
        phif = self._step_filter(self._phif, idx, phi, m.dt)
        Phif = self._step_filter(self._Phif, idx, model.regressor(m.x), m.dt)
        Phi_f, xdot_f, phi_f = Phif.value, xf.rate, phif.value
        decay = math.exp(-self.l_e * m.dt)
        gain = (1.0 - decay) / self.l_e
        self.P[idx] = decay * self.P[idx] + gain * np.einsum("kni,knj->kij", Phi_f, Phi_f)
        self.Q[idx] = decay * self.Q[idx] + gain * np.einsum("kni,kn->ki", Phi_f, xdot_f - phi_f)
        excited = self._excited(idx)
        self._advance(idx, self._theta_rate(idx, excited), m.dt)
        late = ~excited & (m.t + m.dt > self.t0[idx] + self.warmup)
        if late.any():
            self._violate("persistent_excitation", idx[late], (m.t + m.dt)[late])

    def _excited(self, idx: np.ndarray) -> np.ndarray:
        """P numerically positive definite (λ_min > excitation_rtol·λ_max) for the sub-envs ``idx``."""
        lam = np.linalg.eigvalsh(self.P[idx])
        return (lam[:, -1] > 0) & (lam[:, 0] > self.excitation_rtol * lam[:, -1])

    def _theta_rate(self, idx: np.ndarray, excited: np.ndarray) -> np.ndarray:
        """θ̂̇ of (3.22) for the sub-envs ``idx`` (zero where P is singular or W = 0)."""
        out = np.zeros((idx.size, self.p))
        e = np.flatnonzero(excited)
        if not e.size:
            return out
        rows = idx[e]
        P, theta = self.P[rows], self.theta[rows]
        W = np.einsum("kij,kj->ki", P, theta) - self.Q[rows]
        PinvW = np.linalg.solve(P, W[:, :, None])[:, :, 0]  # P symmetric: P⁻ᵀ = P⁻¹
        denom = np.sum(W * PinvW, axis=1)
        nu = 0.5 * np.sum(PinvW * (PinvW / self.gamma_diag[rows]), axis=1)
        ok = (denom > 0) & (nu > 0)
        k = np.flatnonzero(ok)
        rate = -(self.gamma_diag[rows][k] * W[k]) / denom[k, None] * (self.c1 * nu[k] ** self.gamma1 + self.c2 * nu[k] ** self.gamma2)[:, None]
        out[e[k]] = rate
        return out

    @classmethod
    def from_single(cls, single: FilteredFixedTimeEstimator, num_envs: int) -> BatchedFilteredFixedTimeEstimator:
        return cls(single, num_envs)
