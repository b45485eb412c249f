"""Fixed-time stable (FxTS) parameter estimators of thesis Chapter 3, with their error bounds.

Plant class (3.4):  ẋ = f(x) + g(x)u + Δ(x)θ*,  θ* ∈ Θ (a box), θ̃ = θ* − θ̂ (3.5).

* :class:`FilteredFixedTimeEstimator` — Theorem 3.3 ("BLA", Proposed Method 1): the second-order
  filters (3.18) on x, φ = f + g u and Φ = Δ, the auxiliary P, Q (3.19)–(3.20), W = Pθ̂ − Q (3.21)
  and the law (3.22). Needs a persistently exciting regressor (Assumption 3.4): while P is not
  invertible the law is not defined and θ̂ is held (never a solve with a singular P).
* :class:`RegressionFixedTimeEstimator` — Theorem 3.4 ("PRO", Proposed Method 2): the law (3.35)
  on a linear system M θ̃ = v (Assumption 3.5) built by one of

  - ``"perfect-rate"``: the rate measurement (3.25), M = Δ(x), v = ẋ − f − g u − Δθ̂ with the
    env's *perfect rate sensor* ẋ (``Measurement.xdot``; Assumption 3.6) — the one scheme that
    reads what a filter otherwise never sees;
  - ``"finite-difference"``: the same (3.25) with ẋ ≈ (x(t + dt) − x(t))/dt from state
    measurements (the approximation §3.2.2.1 suggests);
  - ``"predictor"``: the state predictor (3.26)–(3.27), M = W, v = e = x − z (3.32).

  (3.35) only ever multiplies by Mᵀ: a rank-deficient Δ is fine, and θ̂ converges to the set
  Ω (3.13) rather than to θ*.

Both expose the time-varying error bound η(t) (Corollaries 3.1/3.2, (3.44)–(3.50)), its rate η̇
(3.52) and second derivative (for the Remark 3.7 high-order condition), and the settling-time
bounds (3.23)/(3.33) plus the warm-up T_w of Remark 3.5.

Gains: the thesis gives none for §3.4.1; the defaults are the values of the author's study code
(docs/sources.md §3.3–3.5) — Γ = k_Γ·‖θ_max − θ_min‖²/(2 min_i h_i(x₀))·I with k_Γ = 1.2, BLA
k_e = 0.001, ℓ_e = 100, c₁ = c₂ = 50, γ = 0.8/1.2; PRO a = b = 0.5, μ = 5, σ̲ = 1.
"""

from __future__ import annotations

import abc
import math
from typing import Sequence

import numpy as np

from safe_envs.errors import ConfigError
from safe_envs.spec import SafetySpec
from wrappers.cbf.base import Measurement
from wrappers.estimators.base import Estimator, refreshes_step_floats


class AssumptionError(ConfigError):
    """A premise of a Chapter 3 result (Γ diagonal, h(x₀) ≥ ½ϑᵀΓ⁻¹ϑ, μ > 2, ...) does not hold."""


# ---------------------------------------------------------------------------------------------
# gains and helpers


def diagonal_gain(gamma, p: int) -> np.ndarray:
    """Γ as a (p, p) matrix from a scalar, a length-p diagonal or a matrix; must be diagonal and
    positive definite (Corollaries 3.1/3.2 (ii))."""
    G = np.asarray(gamma, dtype=float)
    if G.ndim == 0:
        G = float(G) * np.eye(p)
    elif G.ndim == 1:
        if G.shape != (p,):
            raise ConfigError(f"Γ diagonal must have {p} entries, got {G.shape}")
        G = np.diag(G)
    if G.shape != (p, p):
        raise ConfigError(f"Γ must be a scalar, a length-{p} diagonal or a {p}x{p} matrix, got shape {G.shape}")
    if np.any(np.abs(G - np.diag(np.diag(G))) > 0):
        raise AssumptionError("Corollaries 3.1/3.2 (ii) need a diagonal Γ; got off-diagonal entries")
    if not np.all(np.diag(G) > 0) or not np.all(np.isfinite(G)):
        raise AssumptionError(f"Γ must be positive definite, got diagonal {np.diag(G).tolist()}")
    return G


def initial_state_gain(spec: SafetySpec, t: float, x0: np.ndarray, k_gamma: float) -> float:
    """The scalar Γ = k_Γ·‖θ_max − θ_min‖²/(2 min_i h_i(t, x₀)) of the author's study code.

    With ϑ = θ_max − θ_min this gives ½ϑᵀΓ⁻¹ϑ ≤ min_i h_i(x₀)/k_Γ (equality for a cube Θ), so
    k_Γ ≥ 1 enforces the premise h(x₀) ≥ ½ϑᵀΓ⁻¹ϑ of the shrunk set (3.9).
    """
    lo, hi = _theta_box(spec)
    h0 = min(float(c.value(t, x0)) for c in spec.constraints)
    if not h0 > 0:
        raise AssumptionError(f"Γ from the initial state needs x₀ strictly safe (min h(x₀) > 0), got {h0:.4g}")
    if not k_gamma > 0:
        raise ConfigError(f"k_gamma must be positive, got {k_gamma}")
    return float(k_gamma) * float(np.sum((hi - lo) ** 2)) / (2.0 * h0)


def _theta_box(spec: SafetySpec) -> tuple[np.ndarray, np.ndarray]:
    if not spec.model.has_regressor:
        raise ConfigError(f"{type(spec.model).__name__} has no parametric regressor Δ(x): nothing to estimate")
    if spec.parameter_bounds is None:
        raise ConfigError("the fixed-time error bounds need the admissible box Θ (spec.parameter_bounds)")
    return spec.parameter_bounds.lower, spec.parameter_bounds.upper


def smallest_nonzero_singular_value(M: np.ndarray, rtol: float = 1e-9) -> float:
    """σ̲(M), the smallest singular value above rtol·σ_max (0 for M = 0) — Theorem 3.4's σ̲."""
    s = np.linalg.svd(M, compute_uv=False)
    if s.size == 0 or s[0] == 0:
        return 0.0
    return float(s[s > rtol * s[0]].min())


class CriticallyDampedFilter:
    """The second-order filter (3.18)  k_e²ξ̈_f + 2k_eξ̇_f + ξ_f = ξ  (ω_n = 1/k_e), for arrays ξ.

    Discretized exactly, so it is stable for any dt: over one step the input is
    ξ(s) = ξ_k + r·(s − t_k) (r = 0: held constant; r = (x_{k+1} − x_k)/dt: the piecewise-linear
    path of a sampled state, whose derivative is then exactly the sampled rate). The particular
    solution for a ramp is ξ_f = ξ − 2k_e r, ξ̇_f = r; the rest decays with
    e^{At} = e^{−t/k_e}[[1 + t/k_e, t], [−t/k_e², 1 − t/k_e]].
    """

    def __init__(self, k_e: float) -> None:
        if not k_e > 0:
            raise ConfigError(f"filter constant k_e must be positive, got {k_e}")
        self.k_e = float(k_e)
        self.value: np.ndarray | None = None
        self.rate: np.ndarray | None = None

    def reset(self, value: np.ndarray) -> None:
        """Initial ξ_f = value, ξ̇_f = 0 (the thesis uses value = 0)."""
        self.value = np.array(value, dtype=float)
        self.rate = np.zeros_like(self.value)

    def step(self, xi: np.ndarray, dt: float, slope: np.ndarray | float = 0.0) -> None:
        k, a = self.k_e, 1.0 / self.k_e
        e0 = self.value - (xi - 2.0 * k * slope)
        e1 = self.rate - slope
        E = math.exp(-a * dt)
        n0 = E * ((1.0 + a * dt) * e0 + dt * e1)
        n1 = E * (-(a * a) * dt * e0 + (1.0 - a * dt) * e1)
        end = xi + slope * dt
        self.value = end - 2.0 * k * slope + n0
        self.rate = slope + n1


# ---------------------------------------------------------------------------------------------
# error bounds


class FixedTimeErrorBound:
    """η(t) of Corollaries 3.1/3.2 for V̇ ≤ −c_lo·V^{1−1/μ} − c_hi·V^{1+1/μ}, V = ½θ̃ᵀΓ⁻¹θ̃:

        η(t) = √(2λ_max(Γ)·(√(c_lo/c_hi)·tan A(t))^μ)                       (3.44)/(3.48)
        A(t) = max{Ξ − √(c_lo·c_hi)/μ·τ, 0},  τ = max(t − t_start, 0)      (3.45)/(3.49)
        Ξ = atan(√(c_hi/c_lo)·(½η(0)ᵀΓ⁻¹η(0))^{1/μ}),  η(0) = ϑ·1          (3.46)/(3.50)
        η̇(t) = −c_lo·√(λ_max/2)·(√(c_lo/c_hi) tan A)^{μ/2−1}·sec²A          (3.52)

    c_lo multiplies the power 1 − 1/μ (it is Corollary 3.1's c₁; for Theorem 3.4 it is (3.43)'s
    b·k_V^{2−2/μ}). η(0) = ϑ = max_i(θ_max,i − θ_min,i): θ̂(0) ∈ Θ (Corollary (i)).

    ``cap`` (default) also bounds η by ϑ, the bound ‖θ̃‖∞ ≤ ϑ the thesis derives from θ̂, θ* ∈ Θ
    (§3.1.2) and uses for η(0) in (3.46); the raw (3.44) starts at √(2λ_max V₀) ≥ ϑ, which would
    put x₀ outside the shrunk set whenever h(x₀) < ½η(0)ᵀΓ⁻¹η(0)·p (the author's code caps the
    same way). It is exact for estimators that keep θ̂ in Θ (``project=True``).

    ``t_start`` = reset time + warm-up T_w (Remark 3.5); before it η stays at its initial value.
    """

    def __init__(
        self, c_lo: float, c_hi: float, mu: float, gamma_diag: np.ndarray, width: np.ndarray, t_start: float, cap: bool = True
    ) -> None:
        if not (c_lo > 0 and c_hi > 0 and mu > 1):
            raise AssumptionError(f"the error bound needs c₁, c₂ > 0 and μ > 1, got {c_lo}, {c_hi}, {mu}")
        self.c_lo, self.c_hi, self.mu = float(c_lo), float(c_hi), float(mu)
        self.lam_max = float(np.max(gamma_diag))
        self.theta_range = float(np.max(width))
        eta0 = np.full(len(gamma_diag), self.theta_range)
        v0 = 0.5 * float(np.sum(eta0**2 / gamma_diag))
        self.xi = math.atan(math.sqrt(self.c_hi / self.c_lo) * v0 ** (1.0 / self.mu))
        self.rate = math.sqrt(self.c_lo * self.c_hi) / self.mu
        self.t_start = float(t_start)
        self.cap = bool(cap)
        self.p = len(gamma_diag)
        # constant factors of η (3.44) and η̇ (3.52), evaluated as the formulas evaluate them
        self._x_scale = math.sqrt(self.c_lo / self.c_hi)
        self._two_lam_max = 2.0 * self.lam_max
        self._rate_gain = -self.c_lo * math.sqrt(self.lam_max / 2.0)
        self._rate_power = self.mu / 2.0 - 1.0
        self._initial = self._capped(self._shape(self._A(self.t_start - 1.0))[1]), 0.0  # A = Ξ: the bound before t_start
        self.settled_from = self._first_settled_time()

    def _first_settled_time(self) -> float:
        """A time T from which A(t) = 0, hence η = η̇ = 0, for every t ≥ T exactly in float arithmetic
        (math.inf for a non-finite zero time): :attr:`zero_time`, moved up in growing steps until A(T) == 0.

        Every operation of :meth:`_A` is monotone in t under rounding (t − t_start, the branches, the
        product with rate > 0 and Ξ minus it), so A(T) == 0 gives A(t) == 0 for all t ≥ T."""
        T = self.zero_time
        if not math.isfinite(T):
            return math.inf
        step = math.ulp(T)
        while self._A(T) != 0.0:
            T += step
            step *= 2.0
        return T

    @property
    def zero_time(self) -> float:
        """The time at which A(t) (hence η) reaches 0: t_start + μΞ/√(c_lo c_hi) ≤ t_start + μπ/(2√(c_lo c_hi))."""
        return self.t_start + self.xi / self.rate

    def _A(self, t: float) -> float:
        """A(t) = max{Ξ − √(c_lo c_hi)/μ·max(t − t_start, 0), 0} (3.45)/(3.49).

        The max are branches with max's results (NaN and −0.0 included) and the constant factors of η
        are precomputed: the compiled filter step reads η every step, where a builtin call costs more
        than this arithmetic; the values are those of the plain formulas (left-to-right products).
        """
        elapsed = t - self.t_start
        A = self.xi - self.rate * (0.0 if 0.0 > elapsed else elapsed)
        return 0.0 if 0.0 > A else A

    def _shape(self, A: float) -> tuple[float, float]:
        """(X = √(c_lo/c_hi)·tan A, the uncapped η = √(2λ_max·X^μ) of (3.44)/(3.48))."""
        X = self._x_scale * math.tan(A)
        return X, math.sqrt(self._two_lam_max * X**self.mu)

    def _capped(self, raw: float) -> float:
        """min(raw, ϑ) with the cap, as a branch."""
        return (self.theta_range if self.theta_range < raw else raw) if self.cap else raw

    def constant_span(self, t: float) -> tuple[float, float, float, float] | None:
        """(η, η̇, lo, hi) when t lies in one of the two spans where the bound does not move — before
        t_start (η(0), 0) and from :attr:`settled_from` on (0, 0) —, with that span [lo, hi); None in
        the transient (and for a NaN t). :meth:`eta_and_rate` is exactly (η, η̇) at every t of the span."""
        if t < self.t_start:
            return (*self._initial, -math.inf, self.t_start)
        if t >= self.settled_from:
            return 0.0, 0.0, self.settled_from, math.inf
        return None

    def eta(self, t: float) -> float:
        """η(t) (3.44)/(3.48), capped by ϑ."""
        return self.eta_and_rate(t)[0]

    def eta_rate(self, t: float) -> float:
        """η̇(t) (3.52); 0 before t_start, while the cap is active, and after η reached 0."""
        return self.eta_and_rate(t)[1]

    def eta_and_rate(self, t: float) -> tuple[float, float]:
        """(η(t), η̇(t)) in one pass (the compiled filter step reads both every step):

            η̇ = −c_lo·√(λ_max/2)·X^{μ/2−1}/cos²A                                   (3.52)

        Outside the transient the bound is constant: before t_start A = Ξ (η(0) with η̇ = 0, computed
        once at construction) and from the zero time on A = 0, where tan 0 = 0 makes η = η̇ = 0 exactly.
        """
        if t < self.t_start:
            return self._initial
        A = self._A(t)
        if A == 0.0:
            return 0.0, 0.0
        X, raw = self._shape(A)
        eta = self._capped(raw)
        if self.cap and raw >= self.theta_range:
            return eta, 0.0
        return eta, self._rate_gain * X**self._rate_power / math.cos(A) ** 2

    def eta_accel(self, t: float) -> float:
        """η̈(t), the derivative of (3.52) (Remark 3.7 differentiates η once more):

            η̈ = c_lo·√(λ_max/2)/μ·sec²A·[(μ/2 − 1)·c_lo·X^{μ/2−2}·sec²A + 2√(c_lo c_hi)·tanA·X^{μ/2−1}],
            X = √(c_lo/c_hi)·tan A.

        0 before t_start, while the cap is active, and after η reached 0 (as η̇).
        """
        A = self._A(t)
        if t < self.t_start or A <= 0.0:
            return 0.0
        X, raw = self._shape(A)
        if self.cap and raw >= self.theta_range:
            return 0.0
        sec2 = 1.0 / math.cos(A) ** 2
        m = self.mu
        return (
            self.c_lo
            * math.sqrt(self.lam_max / 2.0)
            / m
            * sec2
            * ((m / 2.0 - 1.0) * self.c_lo * X ** (m / 2.0 - 2.0) * sec2 + 2.0 * math.sqrt(self.c_lo * self.c_hi) * math.tan(A) * X ** (m / 2.0 - 1.0))
        )


def _same_subspace(a: np.ndarray | None, b: np.ndarray | None, tol: float = 1e-9) -> bool:
    """Whether two orthonormal row bases span the same subspace (None: the whole space)."""
    if a is None or b is None:
        return a is None and b is None
    return a.shape == b.shape and float(np.max(np.abs(a.T @ a - b.T @ b))) <= tol


class SampledErrorBound:
    """A bound on V = ½θ̃ᵀΓ⁻¹θ̃ that is valid for the *sampled* loop (discrete analogue of Corollary 3.2).

    Why: (3.44)/(3.48) bound the continuous-time error. The filter runs the law (3.35) as an Euler
    step of length Δt, and with a large Γ (the automatic Γ of a start near the boundary) the
    continuous settling time T of (3.33) can be shorter than one step: the Euler step then
    overshoots (θ̂ jumps across Θ each step) while (3.44) has already reached 0, and the
    robust-adaptive condition (3.51) trusts a wrong θ̂ (docs/reliability.md §Error bound).

    The sampled loop of every regression scheme is, when its premise v = Mθ̃ holds at the samples
    (Assumption 3.5 sampled; see :class:`RegressionFixedTimeEstimator`),

        θ̃_{k+1} = P_Θ-step of (I − Δt·s_k·Γ·M_kᵀM_k)·θ̃_k,   s_k = a‖v_k‖^{2/μ} + b/‖v_k‖^{2/μ}   (3.35)

    With y = Γ^{-1/2}θ̃ (V = ½‖y‖²) the linear part is y ↦ (I − Δt·s_k·K_k)y, K_k = Γ^{1/2}M_kᵀM_kΓ^{1/2}, so

        V_{k+1} ≤ ρ_k²·V_k,   ρ_k = max_i |1 − Δt·s_k·λ_i(K_k)|

    (clipping θ̂ onto the box Θ ∋ θ* never increases any |θ̃_i|, so the projection keeps it). The
    measurement gives a second, a-posteriori bound: ‖y_k‖ ≤ ‖v_k‖/σ_min(M_kΓ^{1/2}) when M_k has full
    column rank. The recursion keeps V̄_{k+1} = ρ_k²·min(V̄_k, ½‖v_k‖²/σ_min²), V̄_0 = ½η(0)ᵀΓ⁻¹η(0),
    and η = √(2λ_max(Γ)·V̄) (the form of (3.44)), capped by ϑ as :class:`FixedTimeErrorBound`.
    When a step overshoots (ρ_k > 1) the bound grows with it, up to the cap ϑ, where (3.53) is the
    purely robust worst case over Θ. η is piecewise constant, so η̇ = η̈ = 0 in (3.51): dropping the
    −ηᵀΓ⁻¹η̇ ≥ 0 term only tightens the condition.
    """

    def __init__(self, gamma_diag: np.ndarray, width: np.ndarray, cap: bool = True, rank_rtol: float = 1e-9) -> None:
        self.gamma_diag = np.asarray(gamma_diag, dtype=float)
        self.lam_max = float(np.max(self.gamma_diag))
        self.theta_range = float(np.max(width))
        self.cap = bool(cap)
        self.rank_rtol = float(rank_rtol)
        #: V̄ at the start (and after any step the recursion cannot follow): max V over θ̂, θ* ∈ Θ
        self.v_cap = 0.5 * float(np.sum(self.theta_range**2 / self.gamma_diag))
        #: the current bound V̄ on ½θ̃ᵀΓ⁻¹θ̃ — or, for a rank-deficient M, on its row-space part
        self.v_bar = self.v_cap
        #: orthonormal basis (rows, in y = Γ^{-1/2}θ̃ coordinates) of the row space V̄ refers to; None: all of ℝᵖ
        self._basis: np.ndarray | None = None

    def advance(self, M: np.ndarray, step_gain: float, v: np.ndarray, projected: bool = False) -> None:
        """Account for one Euler step θ̂ ← θ̂ + Δt·s·Γ·Mᵀv of the law, with ``step_gain`` = Δt·s;
        ``projected``: the step's θ̂ was clipped onto Θ.

        Full column rank: the recursion of the class docstring. Rank r < p (a rank-deficient Δ):
        the step moves only y's component y_R in the row space R of MΓ^{1/2}, v = MΓ^{1/2}y_R, and
        the same recursion bounds V_R = ½‖y_R‖² over the nonzero eigenvalues — while R stays the
        same subspace. Then C·θ̃ = C·Γ^{1/2}y_R for every row C in the row space of M (C = ∂h/∂x·Δ
        when M = Δ), and η = √(2λ_max V̄_R) bounds what (3.53) needs, the row-space error θ̃_R of
        Corollary 3.2. When R changes, or the clipping onto Θ moved θ̂ (which can turn null-space
        error into row-space error), V̄ restarts from its cap.
        """
        root = np.sqrt(self.gamma_diag)
        MG = M * root  # M Γ^{1/2}
        _, sv, Vt = np.linalg.svd(MG)
        rank = int(np.sum(sv > self.rank_rtol * sv[0])) if sv.size and sv[0] > 0 else 0
        p = MG.shape[1]
        if rank == 0:  # no information this step, and θ̂ does not move (θ̂̇ ∝ Mᵀv = 0)
            return
        basis = None if rank == p else Vt[:rank]
        if not _same_subspace(basis, self._basis) or (projected and basis is not None):
            self._basis, self.v_bar = basis, self.v_cap
            if basis is not None:
                return  # restarted: this step's contraction is not tracked
        lam = sv[:rank] ** 2
        rho = float(np.max(np.abs(1.0 - step_gain * lam)))
        posterior = 0.5 * float(v @ v) / float(sv[rank - 1]) ** 2
        v_next = rho * rho * min(self.v_bar, posterior)
        # with the cap (θ̂ kept in Θ), V ≤ V_cap always: the recursion never needs to exceed it
        self.v_bar = min(self.v_cap, v_next) if self.cap else v_next

    def eta(self) -> float:
        val = math.sqrt(2.0 * self.lam_max * self.v_bar)
        # min(val, ϑ) as a branch (read every step by the compiled filter step; the same value)
        return (self.theta_range if self.theta_range < val else val) if self.cap else val


# ---------------------------------------------------------------------------------------------
# estimators


class DiagonalGainEstimator(Estimator):
    """Shared by every parametric estimator here and in :mod:`wrappers.estimators.baselines`:
    θ̂ ∈ ℝᵖ started at θ̂(0) (default: the centre of Θ) with a diagonal gain Γ, which ``"auto"`` sets
    at reset by the initial-state rule of the author's code (:func:`initial_state_gain`)."""

    def __init__(self, spec: SafetySpec, gamma="auto", k_gamma: float = 1.0, theta0: Sequence[float] | None = None) -> None:
        self.spec = spec
        self.theta_lower, self.theta_upper = _theta_box(spec)
        self.p = spec.model.param_dim
        self._gamma_option = gamma
        if not (isinstance(gamma, str) and gamma == "auto"):
            diagonal_gain(gamma, self.p)  # fail at construction, not at the first reset
        self.k_gamma = float(k_gamma)
        self.theta0 = 0.5 * (self.theta_lower + self.theta_upper) if theta0 is None else np.asarray(theta0, dtype=float)
        if self.theta0.shape != (self.p,):
            raise ConfigError(f"theta0 must have {self.p} entries, got {self.theta0.shape}")
        self.gamma: np.ndarray | None = None
        self._theta: np.ndarray | None = None
        self._box_floats = (self.theta_lower.tolist(), self.theta_upper.tolist())
        #: the snapshot :meth:`step_floats` returns, rebuilt by :meth:`_publish_floats`; None before reset
        self._step_floats: tuple[float, ...] | None = None

    def _reset_gain(self, t: float, x: np.ndarray) -> None:
        opt = self._gamma_option
        g = initial_state_gain(self.spec, t, x, self.k_gamma) if isinstance(opt, str) and opt == "auto" else opt
        self.gamma = diagonal_gain(g, self.p)
        # Γ is fixed for the episode: its inverse diagonal and trace Tr(Γ⁻¹) on floats, once
        inverse = 1.0 / np.diag(self.gamma)
        self._gamma_inverse, self._gamma_inverse_trace = inverse.tolist(), float(np.sum(inverse))
        self._theta = self.theta0.copy()

    @property
    def theta_hat(self) -> np.ndarray:
        if self._theta is None:
            raise RuntimeError(f"{self.name}: call reset() before reading θ̂")
        return self._theta.copy()

    def theta_hat_floats(self) -> list[float]:
        if self._theta is None:
            raise RuntimeError(f"{self.name}: call reset() before reading θ̂")
        return self._theta.tolist()

    def gamma_inverse_floats(self) -> list[float]:
        if self.gamma is None:
            raise RuntimeError(f"{self.name}: Γ is set at reset() (it may depend on x₀); call reset() first")
        return self._gamma_inverse

    def gamma_inverse_trace(self) -> float:
        if self.gamma is None:
            raise RuntimeError(f"{self.name}: Γ is set at reset() (it may depend on x₀); call reset() first")
        return self._gamma_inverse_trace

    def box_floats(self) -> tuple[list[float], list[float]]:
        """The box Θ of :attr:`lower`/:attr:`upper` as lists (a subclass whose box moves overrides these
        and :meth:`fixed_box_floats`)."""
        return self._box_floats

    def step_floats(self, t: float) -> tuple[float, ...]:
        """(η(t), η̇(t), θ̂, diag Γ⁻¹, Tr Γ⁻¹, lower, upper) in one flat tuple, p entries per form
        (:data:`~wrappers.estimators.base.STEP_FLOATS`): the values of the separate float forms,
        read by the compiled step once per step. Here a snapshot taken at the end of the last
        reset or update (:func:`~wrappers.estimators.base.refreshes_step_floats`): θ̂, Γ, the box
        and — unless :meth:`_FixedTimeEstimator.step_floats` says otherwise — η, η̇ only change there."""
        floats = self._step_floats
        if floats is None:
            raise RuntimeError(f"{self.name}: call reset() before reading the step floats")
        return floats

    def _bound_moves_with_time(self) -> bool:
        """Whether η(t), η̇(t) change between updates (then :meth:`step_floats` evaluates them at t)."""
        return False

    def _publish_floats(self, t: float) -> None:
        """Rebuild the :meth:`step_floats` snapshot from the float forms (after a reset or update at time
        t); without η, η̇ when they move with time."""
        lower, upper = self.box_floats()
        tail = (*self.theta_hat_floats(), *self._gamma_inverse, self._gamma_inverse_trace, *lower, *upper)
        if self._bound_moves_with_time():
            self._step_floats = tail
        else:
            eta, rate = self.error_bound_floats(t)
            self._step_floats = (*eta, *rate, *tail)

    def fixed_box_floats(self) -> tuple[list[float], list[float]] | None:
        return self._box_floats

    @property
    def lower(self) -> np.ndarray:
        """The admissible box Θ the estimate lives in (lower corner)."""
        return self.theta_lower

    @property
    def upper(self) -> np.ndarray:
        return self.theta_upper


class _FixedTimeEstimator(DiagonalGainEstimator):
    """Shared state: Γ, θ̂, the box Θ, optional projection, the error bound and a log of assumption checks."""

    def __init__(
        self,
        spec: SafetySpec,
        gamma="auto",
        k_gamma: float = 1.2,
        theta0: Sequence[float] | None = None,
        project: bool = True,
        cap_error_bound: bool = True,
        warmup: float = 0.0,
    ) -> None:
        super().__init__(spec, gamma, k_gamma, theta0)
        if np.any(self.theta0 < self.lower) or np.any(self.theta0 > self.upper):
            raise AssumptionError(f"Corollaries 3.1/3.2 (i) need θ̂(0) ∈ Θ, got {self.theta0.tolist()}")
        #: keep θ̂ in Θ by clipping after each step (never increases any |θ̃_i| since θ* ∈ Θ);
        #: False is the plain law, as in the author's code
        self.project = bool(project)
        self.cap_error_bound = bool(cap_error_bound)
        if not warmup >= 0:
            raise ConfigError(f"warm-up time must be ≥ 0, got {warmup}")
        self.warmup = float(warmup)
        self._bound: FixedTimeErrorBound | None = None
        self.t0 = 0.0
        #: assumption checks that failed during the episode: {name: first time it failed}
        self.violations: dict[str, float] = {}

    def _reset_common(self, t: float, x: np.ndarray) -> None:
        self._reset_gain(t, x)
        self.t0 = float(t)
        self.violations = {}
        self._bound = None

    def _advance(self, theta_dot: np.ndarray, dt: float) -> None:
        """Euler step of θ̂ (then the optional projection onto Θ)."""
        theta = self._theta + dt * theta_dot
        self._theta = np.clip(theta, self.lower, self.upper) if self.project else theta

    def _violate(self, name: str, t: float) -> None:
        self.violations.setdefault(name, float(t))

    @property
    def gamma_diag(self) -> np.ndarray:
        if self.gamma is None:
            raise RuntimeError(f"{self.name}: Γ is set at reset() (it may depend on x₀); call reset() first")
        return np.diag(self.gamma)

    def error_bound_model(self) -> FixedTimeErrorBound:
        if self._bound is None:
            if self.gamma is None:
                raise RuntimeError(f"{self.name}: call reset() before asking for the error bound")
            c_lo, c_hi, mu = self._bound_gains()
            self._bound = FixedTimeErrorBound(
                c_lo, c_hi, mu, self.gamma_diag, self.upper - self.lower, self.t0 + self.warmup, self.cap_error_bound
            )
        return self._bound

    def error_bound(self, t: float) -> np.ndarray:
        """η(t)·1 (Corollaries 3.1/3.2): componentwise bound on |θ̃| (on |θ̃_R| for Theorem 3.4)."""
        return np.full(self.p, self.error_bound_model().eta(t))

    def error_bound_rate(self, t: float) -> np.ndarray:
        """η̇(t)·1 (3.52)."""
        return np.full(self.p, self.error_bound_model().eta_rate(t))

    def error_bound_accel(self, t: float) -> np.ndarray:
        """η̈(t)·1 (for the high-relative-degree condition of Remark 3.7)."""
        return np.full(self.p, self.error_bound_model().eta_accel(t))

    def error_bound_floats(self, t: float) -> tuple[list[float], list[float]]:
        bound = self._bound if self._bound is not None else self.error_bound_model()
        eta, rate = bound.eta_and_rate(t)
        return [eta] * self.p, [rate] * self.p

    def error_bound_accel_floats(self, t: float) -> list[float]:
        return [self.error_bound_model().eta_accel(t)] * self.p

    def _bound_moves_with_time(self) -> bool:
        """The continuous η (3.44)/(3.48) moves with t between updates; the sampled one does not."""
        return getattr(self, "error_bound_kind", "continuous") == "continuous"

    def step_floats(self, t: float) -> tuple[float, ...]:
        """As :meth:`DiagonalGainEstimator.step_floats`; with the continuous bound, η(t) and η̇(t) are
        evaluated at t (:meth:`FixedTimeErrorBound.eta_and_rate`, as :meth:`error_bound_floats`) in
        front of the snapshot's θ̂, Γ⁻¹ and box — except for a t in the span where the bound stood
        still at the snapshot's time (:meth:`FixedTimeErrorBound.constant_span`), whose whole tuple
        the snapshot holds."""
        floats = self._step_floats
        if floats is None:
            raise RuntimeError(f"{self.name}: call reset() before reading the step floats")
        if not self._snapshot_moves:
            return floats
        if self._span_lower <= t < self._span_upper:
            return self._span_floats
        bound = self._bound if self._bound is not None else self.error_bound_model()
        eta, rate = bound.eta_and_rate(t)
        p = self.p
        return (eta,) * p + (rate,) * p + floats

    def _publish_floats(self, t: float) -> None:
        super()._publish_floats(t)
        #: whether the snapshot lacks η, η̇ (the continuous bound, evaluated by step_floats at t)
        self._snapshot_moves = self._bound_moves_with_time()
        # Before t_start and after η reached 0 the bound stands still: then the whole tuple for the
        # span containing t is built here, once per update, and step_floats at any t of that span
        # (the next filter step's) returns it without evaluating η. Only from a bound model that
        # exists already (a reader made it): building one here would check its premises at reset.
        self._span_lower, self._span_upper, self._span_floats = math.inf, -math.inf, None
        span = self._bound.constant_span(t) if self._snapshot_moves and self._bound is not None else None
        if span is not None:
            eta, rate, self._span_lower, self._span_upper = span
            p = self.p
            self._span_floats = (eta,) * p + (rate,) * p + self._step_floats

    @abc.abstractmethod
    def _bound_gains(self) -> tuple[float, float, float]:
        """(c_lo, c_hi, μ) of the Lyapunov decrease the law guarantees."""


class FilteredFixedTimeEstimator(_FixedTimeEstimator):
    """Theorem 3.3 ("BLA"): law (3.22) on the filtered regression (3.18)–(3.21).

        k_e²ξ̈_f + 2k_eξ̇_f + ξ_f = ξ,  ξ ∈ {x, φ = f + g u, Φ = Δ}                        (3.18)
        Ṗ = −ℓ_e P + Φ_fᵀΦ_f,   Q̇ = −ℓ_e Q + Φ_fᵀ(ẋ_f − φ_f),   P(0) = Q(0) = 0           (3.19), (3.20)
        W = Pθ̂ − Q = −Pθ̃                                                                  (3.21)
        θ̂̇ = −Γ W (WᵀP⁻ᵀW)⁻¹ (c₁ν^γ₁ + c₂ν^γ₂),   ν = ½WᵀP⁻ᵀΓ⁻¹P⁻¹W                         (3.22)
        T_θ ≤ 1/(c₁(1 − γ₁)) + 1/(c₂(γ₂ − 1))                                              (3.23)

    Discretization: the state filter is driven by the piecewise-linear path of the sampled x
    (so ẋ_f is exactly the filtered sampled rate), φ and Φ are held over the step, P and Q are
    integrated exactly with Φ_f, ẋ_f, φ_f at the step's end, and θ̂ by Euler.

    P is inverted only when it is numerically positive definite (λ_min > ``excitation_rtol``·λ_max);
    otherwise θ̂ is held and, once past the warm-up, the missing excitation (Assumption 3.4) is
    logged in ``violations["persistent_excitation"]`` — the case of a rank-deficient Δ.

    ``filter_init="zero"`` is (3.18)'s zero initial conditions; ``"state"`` starts the state filter
    at x(0), which removes the transient ẋ_f − (ẋ)_f = (t/k_e²)e^{−t/k_e}x(0) of the zero start.
    The warm-up (default: ten time constants of the slowest transient that breaks (3.21) — 10·k_e
    for the ``"state"`` start, 10·max(k_e, 1/ℓ_e) for the zero start) is added to T_θ (Remark 3.5).
    """

    name = "fxts-filter"

    def __init__(
        self,
        spec: SafetySpec,
        k_e: float = 0.001,
        l_e: float = 100.0,
        c1: float = 50.0,
        c2: float = 50.0,
        gamma1: float = 0.8,
        gamma2: float = 1.2,
        gamma="auto",
        k_gamma: float = 1.2,
        theta0: Sequence[float] | None = None,
        project: bool = True,
        cap_error_bound: bool = True,
        warmup: float | None = None,
        filter_init: str = "zero",
        excitation_rtol: float = 1e-8,
    ) -> None:
        if warmup is None:
            # ten time constants of the slowest transient that breaks W = −Pθ̃: the filters' own
            # (k_e) and, from a zero start, the x(0) transient stored in Q, forgotten at rate ℓ_e
            warmup = 10.0 * (max(k_e, 1.0 / l_e) if filter_init == "zero" else k_e)
        super().__init__(spec, gamma, k_gamma, theta0, project, cap_error_bound, warmup)
        if not (c1 > 0 and c2 > 0 and 0 < gamma1 < 1 and gamma2 > 1 and l_e > 0):
            raise AssumptionError(
                f"Theorem 3.3 needs c₁, c₂, ℓ_e > 0, 0 < γ₁ < 1, γ₂ > 1; got c1={c1}, c2={c2}, l_e={l_e}, γ1={gamma1}, γ2={gamma2}"
            )
        if filter_init not in ("zero", "state"):
            raise ConfigError(f"filter_init must be 'zero' or 'state', got {filter_init!r}")
        self.k_e, self.l_e = float(k_e), float(l_e)
        self.c1, self.c2, self.gamma1, self.gamma2 = float(c1), float(c2), float(gamma1), float(gamma2)
        self.filter_init = filter_init
        self.excitation_rtol = float(excitation_rtol)
        self._xf, self._phif, self._Phif = CriticallyDampedFilter(k_e), CriticallyDampedFilter(k_e), CriticallyDampedFilter(k_e)

    @property
    def settling_time_bound(self) -> float:
        """T_θ of (3.23), counted from the end of the warm-up (Remark 3.5): an absolute time."""
        return self.t0 + self.warmup + 1.0 / (self.c1 * (1.0 - self.gamma1)) + 1.0 / (self.c2 * (self.gamma2 - 1.0))

    def _bound_gains(self):
        mu = 1.0 / (1.0 - self.gamma1)
        if abs(self.gamma2 - (1.0 + 1.0 / mu)) > 1e-9:
            raise AssumptionError(
                f"Corollary 3.1 (iii) needs γ₁ = 1 − 1/μ and γ₂ = 1 + 1/μ; got γ₁ = {self.gamma1}, γ₂ = {self.gamma2}"
            )
        return self.c1, self.c2, mu

    @refreshes_step_floats
    def reset(self, t, x):
        self._reset_common(t, x)
        n, p = self.spec.model.state_dim, self.p
        self._xf.reset(np.asarray(x, float) if self.filter_init == "state" else np.zeros(n))
        self._phif.reset(np.zeros(n))
        self._Phif.reset(np.zeros((n, p)))
        self.P = np.zeros((p, p))
        self.Q = np.zeros(p)

    @refreshes_step_floats
    def update(self, m: Measurement) -> None:
        model = self.spec.model
        phi = model.f(m.x) + model.g(m.x) @ m.u
        self._xf.step(m.x, m.dt, (m.x_next - m.x) / m.dt)
        self._phif.step(phi, m.dt)
        self._Phif.step(model.regressor(m.x), m.dt)
        Phi_f, xdot_f, phi_f = self._Phif.value, self._xf.rate, self._phif.value
        decay = math.exp(-self.l_e * m.dt)
        gain = (1.0 - decay) / self.l_e
        self.P = decay * self.P + gain * (Phi_f.T @ Phi_f)
        self.Q = decay * self.Q + gain * (Phi_f.T @ (xdot_f - phi_f))
        self._advance(self.theta_rate(), m.dt)
        if not self.excited and m.t + m.dt > self.t0 + self.warmup:
            self._violate("persistent_excitation", m.t + m.dt)

    @property
    def excited(self) -> bool:
        """P numerically positive definite (the law (3.22) is defined)."""
        lam = np.linalg.eigvalsh(self.P)
        return bool(lam[-1] > 0 and lam[0] > self.excitation_rtol * lam[-1])

    def theta_rate(self) -> np.ndarray:
        """θ̂̇ of (3.22) at the current P, Q, θ̂ (zero while P is singular or W = 0)."""
        if not self.excited:
            return np.zeros(self.p)
        W = self.P @ self._theta - self.Q
        PinvW = np.linalg.solve(self.P, W)  # P is symmetric: P⁻ᵀ = P⁻¹
        denom = float(W @ PinvW)
        nu = 0.5 * float(PinvW @ (PinvW / self.gamma_diag))
        if not (denom > 0 and nu > 0):
            return np.zeros(self.p)
        return -(self.gamma @ W) / denom * (self.c1 * nu**self.gamma1 + self.c2 * nu**self.gamma2)


RATE_SCHEMES = ("perfect-rate", "finite-difference", "predictor")
ERROR_BOUNDS = ("sampled", "continuous")


class RegressionFixedTimeEstimator(_FixedTimeEstimator):
    """Theorem 3.4 ("PRO"): law (3.35) on M θ̃ = v (Assumption 3.5).

        θ̂̇ = Γ Mᵀv (a‖v‖^{2/μ} + b/‖v‖^{2/μ}),   μ > 2   (θ̂̇ = 0 at v = 0)                (3.35)
        T = μπ/(2k_V²√(ab)),  k_V = σ̲·√(2λ_min(Γ))                                        (3.33), (3.34)
        c₁ = a·k_V^{2+2/μ} (on V^{1+1/μ}),  c₂ = b·k_V^{2−2/μ} (on V^{1−1/μ})               (3.42), (3.43)

    Schemes (see the module docstring): ``"perfect-rate"`` (3.25) with ``Measurement.xdot``;
    ``"finite-difference"`` (3.25) with (x_next − x)/dt; ``"predictor"`` (3.26)–(3.32)
    ż = f + g u + Δθ̂ + k_e(x − z) + Wθ̂̇, Ẇ = −k_eW + Δ, z(0) = x(0), W(0) = 0 (Euler, like the
    plant), M = W, v = x − z.

    (3.34) prints λ_max(Γ); the proof's step ‖Mθ̃_R‖ ≥ σ̲‖θ̃_R‖ ≥ σ̲√(2λ_min(Γ)V) needs λ_min
    (the author's code uses λ_min too); they agree for the scalar Γ of every thesis study.
    ``sigma_min`` is the known lower bound s of Corollary 3.2 (iii) (the author's code assumes 1);
    while t ≤ T a step with σ̲(M) < s is logged in ``violations["sigma_min"]``.

    ``error_bound`` chooses η: ``"sampled"`` (default) is :class:`SampledErrorBound`, valid for the
    Euler-stepped law the filter actually runs; ``"continuous"`` is the thesis's (3.48)
    (:class:`FixedTimeErrorBound`), which is a bound of the sampled loop only while T of (3.33)
    spans many steps. The sampled bound's premise is v_k = M_kθ̃_k at every sample: exact for
    ``"perfect-rate"`` (ẋ is the true rate), for ``"finite-difference"`` when the plant is stepped
    by forward Euler (x_{k+1} = x_k + Δt·ẋ_k), and for ``"predictor"`` with the same plant because the
    predictor is discretized so that e_k = W_kθ̃_k holds exactly (see :meth:`update`). With a
    rank-deficient M the sampled η bounds the row-space error θ̃_R (as Corollary 3.2 does) while
    the row space stays the same (:meth:`SampledErrorBound.advance`).
    """

    name = "fxts-regression"

    def __init__(
        self,
        spec: SafetySpec,
        scheme: str = "perfect-rate",
        a: float = 0.5,
        b: float = 0.5,
        mu: float = 5.0,
        sigma_min: float = 1.0,
        k_e: float = 10.0,
        gamma="auto",
        k_gamma: float = 1.2,
        theta0: Sequence[float] | None = None,
        project: bool = True,
        cap_error_bound: bool = True,
        warmup: float | None = None,
        error_bound: str = "sampled",
    ) -> None:
        if error_bound not in ERROR_BOUNDS:
            raise ConfigError(f"error_bound must be one of {ERROR_BOUNDS}, got {error_bound!r}")
        self.error_bound_kind = error_bound
        self._sampled: SampledErrorBound | None = None
        if scheme not in RATE_SCHEMES:
            raise ConfigError(f"scheme must be one of {RATE_SCHEMES}, got {scheme!r}")
        # the predictor needs σ̲(W) to build up (Remark 3.5); 0.1 s is the thesis's quadrotor T_w
        default_warmup = 0.1 if scheme == "predictor" else 0.0
        super().__init__(spec, gamma, k_gamma, theta0, project, cap_error_bound, default_warmup if warmup is None else warmup)
        if not (a > 0 and b > 0):
            raise AssumptionError(f"Theorem 3.4 needs a, b > 0, got a={a}, b={b}")
        if not mu > 2:
            raise AssumptionError(f"Theorem 3.4 needs μ > 2 for (3.35) to be well defined at v = 0, got μ = {mu}")
        if not sigma_min > 0:
            raise AssumptionError(f"Corollary 3.2 (iii) needs a positive lower bound on σ̲(M), got {sigma_min}")
        if scheme == "predictor" and not k_e > 0:
            raise ConfigError(f"predictor gain k_e must be positive, got {k_e}")
        self.scheme = scheme
        self.name = f"fxts-{scheme}"
        self.a, self.b, self.mu, self.sigma_min, self.k_e = float(a), float(b), float(mu), float(sigma_min), float(k_e)

    @property
    def k_v(self) -> float:
        """k_V of (3.34) (with λ_min, see the class docstring)."""
        return self.sigma_min * math.sqrt(2.0 * float(np.min(self.gamma_diag)))

    @property
    def settling_time_bound(self) -> float:
        """T of (3.33) plus the warm-up (Remark 3.5), as an absolute time."""
        return self.t0 + self.warmup + self.mu * math.pi / (2.0 * self.k_v**2 * math.sqrt(self.a * self.b))

    def _bound_gains(self):
        kv, mu = self.k_v, self.mu
        return self.b * kv ** (2.0 - 2.0 / mu), self.a * kv ** (2.0 + 2.0 / mu), mu

    @refreshes_step_floats
    def reset(self, t, x):
        self._reset_common(t, x)
        n = self.spec.model.state_dim
        self.z = np.array(x, dtype=float)
        self.W = np.zeros((n, self.p))
        self._sampled = SampledErrorBound(self.gamma_diag, self.upper - self.lower, self.cap_error_bound)

    def _sampled_bound(self) -> SampledErrorBound:
        if self._sampled is None:
            raise RuntimeError(f"{self.name}: call reset() before asking for the error bound")
        return self._sampled

    def error_bound(self, t: float) -> np.ndarray:
        if self.error_bound_kind == "continuous":
            return super().error_bound(t)
        return np.full(self.p, self._sampled_bound().eta())

    def error_bound_rate(self, t: float) -> np.ndarray:
        """η̇·1: (3.52) for the continuous bound; 0 for the piecewise-constant sampled one."""
        if self.error_bound_kind == "continuous":
            return super().error_bound_rate(t)
        return np.zeros(self.p)

    def error_bound_accel(self, t: float) -> np.ndarray:
        if self.error_bound_kind == "continuous":
            return super().error_bound_accel(t)
        return np.zeros(self.p)

    def error_bound_floats(self, t: float) -> tuple[list[float], list[float]]:
        if self.error_bound_kind == "continuous":
            return super().error_bound_floats(t)
        return [self._sampled_bound().eta()] * self.p, [0.0] * self.p

    def error_bound_accel_floats(self, t: float) -> list[float]:
        if self.error_bound_kind == "continuous":
            return super().error_bound_accel_floats(t)
        return [0.0] * self.p

    def law_gain(self, v: np.ndarray) -> float:
        """The scalar s = a‖v‖^{2/μ} + b/‖v‖^{2/μ} of (3.35) (0 at v = 0, where θ̂̇ = 0)."""
        nv = float(np.linalg.norm(v))
        if nv == 0.0:
            return 0.0
        e = 2.0 / self.mu
        return self.a * nv**e + self.b / nv**e

    def law(self, M: np.ndarray, v: np.ndarray) -> np.ndarray:
        """θ̂̇ of (3.35): Γ Mᵀv·s."""
        return (self.gamma @ (M.T @ v)) * self.law_gain(v)

    def regression(self, m: Measurement) -> tuple[np.ndarray, np.ndarray]:
        """(M, v) of Assumption 3.5 for this step's data."""
        model = self.spec.model
        if self.scheme == "predictor":
            return self.W, m.x - self.z
        if self.scheme == "perfect-rate":
            if m.xdot is None:
                raise ConfigError("the perfect-rate scheme needs the env's rate sensor (Measurement.xdot), which is None")
            xdot = m.xdot
        else:
            xdot = (m.x_next - m.x) / m.dt
        Delta = model.regressor(m.x)
        return Delta, xdot - model.f(m.x) - model.g(m.x) @ m.u - Delta @ self._theta

    @refreshes_step_floats
    def update(self, m: Measurement) -> None:
        model = self.spec.model
        M, v = self.regression(m)
        if self.t0 + self.warmup <= m.t <= self.settling_time_bound and smallest_nonzero_singular_value(M) < self.sigma_min:
            self._violate("sigma_min", m.t)
        s = self.law_gain(v)
        theta_dot = (self.gamma @ (M.T @ v)) * s
        theta_before = self._theta
        self._advance(theta_dot, m.dt)
        if self._sampled is not None:
            unclipped = theta_before + m.dt * theta_dot
            self._sampled.advance(M, m.dt * s, v, projected=bool(np.any(self._theta != unclipped)))
        if self.scheme == "predictor":
            # (3.26)–(3.27) by Euler, with W stepped first and z fed the increment θ̂ actually
            # made (after projection): then e_{k+1} = W_{k+1}θ̃_{k+1} exactly whenever e_k = W_kθ̃_k
            # and the plant is Euler-stepped — the sampled premise of SampledErrorBound.
            Delta = model.regressor(m.x)
            e = m.x - self.z
            self.W = self.W + m.dt * (-self.k_e * self.W + Delta)
            drift = model.f(m.x) + model.g(m.x) @ m.u + Delta @ theta_before + self.k_e * e
            self.z = self.z + m.dt * drift + self.W @ (self._theta - theta_before)
