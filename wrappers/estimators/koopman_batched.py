"""Batched forms of the Chapter 4 Koopman estimators per sub-env of a native vector env.

Each is built from the single estimator of the plan (:mod:`wrappers.estimators.koopman`,
:mod:`wrappers.estimators.data_driven_koopman`), so it has the same basis, gains and options, and it
keeps that estimator's state on stacked arrays, one row per sub-env:

* :class:`BatchedKoopmanGeneratorEstimator` — the FxT law (4.39)–(4.40) on L̂ (N, M, M), the input last
  applied (N, m), and per sub-env the constants of the bound ξ(t) (4.43)–(4.47) (Ξ depends on σ_min(W(0))
  at its own x₀) and the σ_max(W) of the last update for the backward difference of Remark 4.1;
* :class:`BatchedDataDrivenKoopman` — DD-KM / DD-KG: a ring of the last ``window`` + 1 lifted samples
  (N, window + 1, M), sample counts, L̂ (N, M, M).

**Exact batching.** Everything elementwise (the bases' cos/sin and monomials, the law's scalar factors,
the bound's arctan/tan/pow) runs on the stacked rows with the same ufuncs in the same order as the single
estimator, and every small product the single estimator forms with ``@`` (L̂ᵀψ, (∂ψ/∂x)†(·), ∂ψ/∂x·ẋ,
JᵀJ, ψ·ψ, ‖ν‖) is ``np.matmul`` over the stack, which runs the same BLAS kernel per sub-env (an
``einsum`` would sum in another order: measured to differ in the last bit). So sub-env i's numbers equal
the single estimator's bit for bit on the same data (tested). A per-sub-env loop remains only where each
sub-env needs its own factorization: the SVD of ∂ψ/∂x for a basis whose JᵀJ is not diagonal
(:meth:`LiftedState.of`, never for the two bases here), and the DD fits (a least-squares solve, and for
DD-KM the matrix logarithm (4.27)) of the sub-envs due for a refit.

``reset(mask, t, x)`` restarts the masked sub-envs (λ̂(0) = 0 of Corollary 4.2, the window emptied);
``update(mask, measurement)`` advances the sub-envs that stepped. When the env is noisy, the estimator
reads the vector env's sensor reading (``x``, ``xdot``: (N, n)), as the single one reads its env's.
"""

from __future__ import annotations

import math

import numpy as np

from safe_envs.errors import ConfigError
from wrappers.estimators.base_batched import BatchedMeasurement
from wrappers.estimators.koopman import (
    Basis,
    KoopmanErrorBound,
    KoopmanGeneratorEstimator,
    LiftedState,
    MonomialBasis,
    SinusoidBasis,
)


def _mv(M: np.ndarray, v: np.ndarray) -> np.ndarray:
    """M_i @ v_i for every row i: (N, a, b) with (N, b) → (N, a), one BLAS call per row (the single ``@``)."""
    return np.matmul(M, v[:, :, None])[:, :, 0]


def _dot(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """u_i · v_i for every row i: (N, a) with (N, a) → (N,), as the single ``u @ v``."""
    return np.matmul(u[:, None, :], v[:, :, None])[:, 0, 0]


# ---------------------------------------------------------------------------------------------
# the lift (ψ, ∂ψ/∂x, (∂ψ/∂x)†, σ_min, σ_max) on stacked states


def basis_values_and_jacobians(basis: Basis, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(ψ (N, M), ∂ψ/∂x (N, M, n)) of the single basis at every row of x (N, n).

    The sinusoid and monomial bases are evaluated on the stack with the single basis's own index maps and
    the same elementwise operations; any other basis is called row by row.
    """
    x = np.asarray(x, dtype=float)
    num, M, n = len(x), basis.size, basis.state_dim
    if type(basis) is SinusoidBasis:
        a = x[:, basis._coordinate] * basis._w  # kπ z_j per pair (coordinate j, frequency k)
        c, s = np.cos(a), np.sin(a)
        psi = np.empty((num, M))
        psi[:, 0::2] = c
        psi[:, 1::2] = s
        psi = math.sqrt(2.0) * psi
        J = np.zeros((num, M * n))
        J[:, basis._flat_cos] = -math.sqrt(2.0) * basis._w * s
        J[:, basis._flat_sin] = math.sqrt(2.0) * basis._w * c
        return psi, J.reshape(num, M, n)
    if type(basis) is MonomialBasis:
        z = x / basis.scale
        psi = np.concatenate([z, z * z, np.ones((num, 1))], axis=1)
        J = np.zeros((num, M, n))
        J[:, np.arange(n), np.arange(n)] = 1.0 / basis.scale
        J[:, n + np.arange(n), np.arange(n)] = 2.0 * z / basis.scale
        return psi, J
    pairs = [basis.values_and_jacobian(row) for row in x]
    return np.stack([p for p, _ in pairs]), np.stack([j for _, j in pairs])


class BatchedLift:
    """:class:`~wrappers.estimators.koopman.LiftedState` of every row of a stacked state.

    (∂ψ/∂x)† = (JᵀJ)⁻¹Jᵀ from the diagonal of JᵀJ where that matrix is diagonal (every observable of one
    coordinate), else from the row's own SVD (a per-row loop through :meth:`LiftedState.of`).
    """

    def __init__(self, basis: Basis, x: np.ndarray) -> None:
        psi, J = basis_values_and_jacobians(basis, x)
        gram = np.matmul(np.swapaxes(J, 1, 2), J)
        squared = np.diagonal(gram, axis1=1, axis2=2).copy()
        off = gram.copy()
        n = J.shape[2]
        off[:, np.arange(n), np.arange(n)] = 0.0
        diagonal = ~np.any(off != 0.0, axis=(1, 2))
        self.psi, self.jacobian = psi, J
        self.psi_norm = np.sqrt(_dot(psi, psi))
        self.sigma_min = np.sqrt(squared.min(axis=1))
        self.sigma_max = np.sqrt(squared.max(axis=1))
        bad = diagonal & ~(self.sigma_min > 1e-12 * np.maximum(self.sigma_max, 1.0))
        if np.any(bad):
            raise ConfigError(
                f"∂ψ/∂x is not full column rank at the state of sub-envs {np.flatnonzero(bad).tolist()}; (4.41) needs it (choose another basis)"
            )
        self.pinv = np.swapaxes(J, 1, 2) / np.where(diagonal[:, None], squared, 1.0)[:, :, None]
        for i in np.flatnonzero(~diagonal):  # a basis with coupled observables: its own SVD per row (it checks the rank)
            one = LiftedState.of(basis, x[i])
            self.pinv[i], self.sigma_min[i], self.sigma_max[i] = one.pinv, one.sigma_min, one.sigma_max

    @property
    def sigma_max_w(self) -> np.ndarray:
        """σ_max(W) = ‖ψ‖/σ_min(∂ψ/∂x) (4.45), (N,)."""
        return self.psi_norm / self.sigma_min


class _BatchedDisturbanceEstimator:
    """What both batched Koopman estimators share: L̂ and u_last per sub-env, the lift of the last stacked
    state asked for, and d̂(x) of (4.41)."""

    has_error_bound = False

    def __init__(self, single, num_envs: int) -> None:
        self.single = single
        self.name = single.name
        self.spec = single.spec
        self.basis = single.basis
        self.sensor = single.sensor
        self.num_envs = int(num_envs)
        M, m = self.basis.size, self.spec.model.control_dim
        self.L = np.zeros((self.num_envs, M, M))
        self.u_last = np.zeros((self.num_envs, m))
        self._lift_cache: tuple[bytes, BatchedLift] | None = None

    def lift(self, x: np.ndarray) -> BatchedLift:
        """The lift of the stacked state x (the last one is kept: the rows and the update lift the same x)."""
        x = np.ascontiguousarray(x, dtype=float)
        key = x.tobytes()
        cache = self._lift_cache
        if cache is None or cache[0] != key:
            cache = (key, BatchedLift(self.basis, x))
            self._lift_cache = cache
        return cache[1]

    def disturbance(self, x: np.ndarray) -> np.ndarray:
        """d̂(x) = (∂ψ/∂x)† L̂ᵀψ(x) − f(x) − g(x)u_last (4.41) per sub-env, (N, n)."""
        model = self.spec.model
        lifted = self.lift(x)
        drift = model.f(x) + _mv(model.g(x), self.u_last)
        return _mv(lifted.pinv, _mv(np.swapaxes(self.L, 1, 2), lifted.psi)) - drift

    def bound(self, t: np.ndarray, x: np.ndarray):
        return None

    @property
    def generator(self) -> np.ndarray:
        """L̂ (N, M, M)."""
        return self.L

    def _measured_states(self, idx: np.ndarray, m: BatchedMeasurement) -> np.ndarray:
        """The states the identification reads for the sub-envs idx: the env's noisy sensor reading, or x."""
        return np.asarray(self.sensor.x, dtype=float)[idx] if self.sensor is not None else m.x[idx]


class BatchedKoopmanGeneratorEstimator(_BatchedDisturbanceEstimator):
    """:class:`~wrappers.estimators.koopman.KoopmanGeneratorEstimator` (law (4.39), reconstruction (4.41),
    bound (4.43)) per sub-env."""

    has_error_bound = True

    def __init__(self, single: KoopmanGeneratorEstimator, num_envs: int) -> None:
        super().__init__(single, num_envs)
        self.law = single.law
        self.rate_source = single.rate_source
        n = self.num_envs
        self.t0 = np.zeros(n)
        self.xi_angle = np.full(n, np.nan)  # Ξ (4.47) per sub-env, set at reset from its x₀
        self._tau_before = np.zeros(n)  # (τ, σ_max(W)) at the last update's state, for ξ̇ (Remark 4.1)
        self._sigma_before = np.zeros(n)
        self._has_before = np.zeros(n, dtype=bool)
        self._bound_model: KoopmanErrorBound | None = None  # the constants every sub-env shares (Λ, c₁, c₂, rate)

    @property
    def settling_time(self) -> float:
        """T of (4.38) (the same for every sub-env)."""
        return self.single.settling_time

    def reset(self, mask: np.ndarray, t: np.ndarray, x: np.ndarray) -> None:
        idx = np.flatnonzero(mask)
        if not idx.size:
            return
        self.L[idx] = 0.0  # λ̂(0) = 0 (Corollary 4.2)
        self.u_last[idx] = 0.0
        self.t0[idx] = t[idx]
        lifted = BatchedLift(self.basis, x[idx])
        single = self.single
        k_v = 1.0 if single.bound_form == "printed" else single.k_v
        for j, i in enumerate(idx):  # Ξ depends on σ_min(W(0)) at each sub-env's own x₀: the single bound's constants
            model = KoopmanErrorBound(
                self.law.a, self.law.b, self.law.w, single.gamma_max, single._gamma_inverse_sum, single.C,
                sigma_min_w0=float(lifted.psi_norm[j] / lifted.sigma_max[j]), k_v=k_v,
            )
            self.xi_angle[i] = model.xi_angle
            self._bound_model = model
        self._has_before[idx] = False

    def update(self, mask: np.ndarray, m: BatchedMeasurement) -> None:
        idx = np.flatnonzero(mask)
        if not idx.size:
            return
        # σ_max(W) at the state the rows used this step: the next step's ξ̇ differences against it
        self._tau_before[idx] = m.t[idx] - self.t0[idx]
        self._sigma_before[idx] = self.lift(m.x).sigma_max_w[idx]
        self._has_before[idx] = True
        x, xdot = self._rates(idx, m)
        if self.sensor is None:  # x is the state the rows just lifted (a cache hit)
            full = self.lift(m.x)
            psi, J = full.psi[idx], full.jacobian[idx]
        else:
            lifted = BatchedLift(self.basis, x)
            psi, J = lifted.psi, lifted.jacobian
        self.L[idx] = self._law_step(self.L[idx], psi, _mv(J, xdot), m.dt)  # target ∂ψ/∂x·ẋ (4.40)
        self.u_last[idx] = m.u[idx]

    def _rates(self, idx: np.ndarray, m: BatchedMeasurement) -> tuple[np.ndarray, np.ndarray]:
        """(x, ẋ) of :func:`wrappers.estimators.koopman.read_rate` for the sub-envs idx."""
        if self.sensor is not None:
            return np.asarray(self.sensor.x, dtype=float)[idx], np.asarray(self.sensor.xdot, dtype=float)[idx]
        if self.rate_source == "perfect-rate":
            if m.xdot is None:
                raise ConfigError("rate='perfect-rate' needs the env's rate sensor (BatchedMeasurement.xdot)")
            return m.x[idx], m.xdot[idx]
        return m.x[idx], (m.x_next[idx] - m.x[idx]) / m.dt

    def _law_step(self, L: np.ndarray, psi: np.ndarray, target: np.ndarray, dt: float) -> np.ndarray:
        """:meth:`FixedTimeKoopmanLaw.step` on the rows: L̂ after dt with ψ and the target held."""
        law = self.law
        if law.integration == "euler":
            h = dt / int(law.substeps)
            for _ in range(int(law.substeps)):
                L = L + h * self._law_rate(L, psi, target)
            return L
        nu = target - _mv(np.swapaxes(L, 1, 2), psi)
        r0 = np.sqrt(_dot(nu, nu))
        p2 = _dot(psi, psi)
        moving = (r0 != 0.0) & (p2 != 0.0)
        r0_safe, p2_safe = np.where(moving, r0, 1.0), np.where(moving, p2, 1.0)
        gamma = float(law.gain.flat[0])
        s0 = r0_safe ** (2.0 / law.w)
        ratio = math.sqrt(law.a / law.b)
        # the closed-form solution of ṙ = −γ‖ψ‖²r(a r^{2/w} + b r^{−2/w}) over dt (module docstring of koopman.py)
        angle = np.arctan(ratio * s0) - (2.0 / law.w) * gamma * p2_safe * math.sqrt(law.a * law.b) * dt
        r1 = np.where(angle > 0.0, (np.tan(np.maximum(angle, 0.0)) / ratio) ** (law.w / 2.0), 0.0)
        factor = (1.0 - r1 / r0_safe) / p2_safe
        step = psi[:, :, None] * nu[:, None, :] * factor[:, None, None]
        return np.where(moving[:, None, None], L + step, L)

    def _law_rate(self, L: np.ndarray, psi: np.ndarray, target: np.ndarray) -> np.ndarray:
        """:meth:`FixedTimeKoopmanLaw.rate` (4.39) on the rows."""
        law = self.law
        nu = target - _mv(np.swapaxes(L, 1, 2), psi)
        r = np.sqrt(_dot(nu, nu))
        moving = r != 0.0
        r_safe = np.where(moving, r, 1.0)
        e = 2.0 / law.w
        scale = law.a * r_safe**e + law.b / r_safe**e
        rate = law.gain * (psi[:, :, None] * nu[:, None, :]) * scale[:, None, None]
        return np.where(moving[:, None, None], rate, 0.0)

    def sigma_max_w(self, x: np.ndarray) -> np.ndarray:
        """σ_max(W(x)) per sub-env (4.45)."""
        return self.lift(x).sigma_max_w

    def _angle(self, tau: np.ndarray) -> np.ndarray:
        """A(t) = max(Ξ − √(c₁c₂)t/w, 0) (4.46) per sub-env."""
        return np.maximum(self.xi_angle - self._bound_model.decay_rate * tau, 0.0)

    def _value(self, tau: np.ndarray, sigma: np.ndarray) -> np.ndarray:
        """ξ (4.43) per sub-env: Λσ_max(W)tan^{w/2}(A)."""
        A = self._angle(tau)
        w = self.law.w
        return np.where(A > 0.0, self._bound_model.big_lambda * sigma * np.tan(A) ** (w / 2.0), 0.0)

    def disturbance_error_bound(self, t: np.ndarray, x: np.ndarray) -> np.ndarray:
        """ξ(t) (4.43) per sub-env at x (an observer's read; the backward difference is untouched)."""
        return self._value(t - self.t0, self.sigma_max_w(x))

    def bound(self, t: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(ξ, ξ̇) of (4.43), (4.52) per sub-env, (N,) each; σ̇_max(W) by the backward difference of Remark 4.1
        against the last update's state (0 before the first update), as the single :meth:`bound` — no state
        changes."""
        sigma = self.sigma_max_w(x)
        tau = t - self.t0
        later = self._has_before & (tau > self._tau_before)
        elapsed = np.where(later, tau - self._tau_before, 1.0)
        sigma_rate = np.where(later, (sigma - self._sigma_before) / elapsed, 0.0)
        model, w = self._bound_model, self.law.w
        A = self._angle(tau)
        tA = np.tan(A)
        sec2 = 1.0 + tA * tA
        lam = model.big_lambda
        rate = lam * sigma_rate * tA ** (w / 2.0) - lam * sigma * model.decay_rate * (w / 2.0) * tA ** (w / 2.0 - 1.0) * sec2
        return self._value(tau, sigma), np.where(A > 0.0, rate, 0.0)


class BatchedDataDrivenKoopman(_BatchedDisturbanceEstimator):
    """:class:`~wrappers.estimators.data_driven_koopman.DataDrivenKoopmanMatrix` (DD-KM) or
    :class:`~wrappers.estimators.data_driven_koopman.DataDrivenKoopmanGenerator` (DD-KG) per sub-env.

    The window is a ring (N, window + 1, M) with a write position and a fill count per sub-env; a refit
    hands the sub-env's samples, oldest first, to the single estimator's own fit (least squares, and (4.27)
    for DD-KM), one sub-env at a time.
    """

    def __init__(self, single, num_envs: int) -> None:
        super().__init__(single, num_envs)
        self.window, self.refit_every = single.window, single.refit_every
        n, M = self.num_envs, self.basis.size
        self._ring = np.zeros((n, self.window + 1, M))
        self._head = np.zeros(n, dtype=int)  # where the next sample goes
        self._filled = np.zeros(n, dtype=int)
        self.count = np.zeros(n, dtype=int)

    def reset(self, mask: np.ndarray, t: np.ndarray, x: np.ndarray) -> None:
        idx = np.flatnonzero(mask)
        self.L[idx] = 0.0
        self.u_last[idx] = 0.0
        self._head[idx] = 0
        self._filled[idx] = 0
        self.count[idx] = 0

    def samples(self, i: int) -> np.ndarray:
        """Sub-env i's lifted samples in the window, oldest first ((filled, M))."""
        filled, head = int(self._filled[i]), int(self._head[i])
        ring = self._ring[i]
        if filled < ring.shape[0]:
            return ring[:filled].copy()
        return np.concatenate([ring[head:], ring[:head]])

    def update(self, mask: np.ndarray, m: BatchedMeasurement) -> None:
        idx = np.flatnonzero(mask)
        if not idx.size:
            return
        psi, _ = basis_values_and_jacobians(self.basis, self._measured_states(idx, m))
        self._ring[idx, self._head[idx]] = psi
        self._head[idx] = (self._head[idx] + 1) % self._ring.shape[1]
        self._filled[idx] = np.minimum(self._filled[idx] + 1, self._ring.shape[1])
        self.u_last[idx] = m.u[idx]
        self.count[idx] += 1
        due = idx[(self._filled[idx] > self.basis.size + 1) & (self.count[idx] % self.refit_every == 0)]
        for i in due:  # a least-squares fit (and logm for DD-KM) per sub-env: its own factorization
            P = self.samples(int(i))
            L = self.single._fit(P[:-1], P[1:], m.dt)
            if L is not None:
                self.L[i] = L

