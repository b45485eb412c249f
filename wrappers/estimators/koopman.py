"""Koopman-generator fixed-time identification of an unknown disturbance (thesis §4.2).

Plant class (4.28): ẋ = f(x) + g(x)u + d(x), f and g known, d unknown with ‖d‖∞ ≤ C.

Lifting. A basis ψ: ℝⁿ → ℝᴺ (:class:`SinusoidBasis` — the thesis's √2 cos(kπz), √2 sin(kπz),
k ∈ {1, 2}, for every state coordinate z; :class:`MonomialBasis` — [z_i, z_i², 1], the basis the
author's code actually ran, docs/koopman.md §Differences). The Koopman generator L ∈ ℝᴺˣᴺ satisfies
Lᵀψ(x) = ∂ψ/∂x·ẋ (4.26); with λ = vec(L) column by column (4.32) and Ψ(x) = I_N ⊗ ψᵀ(x) (4.37),
Ψ(x)λ = Lᵀψ(x) (4.36). Since ΨΨᵀ = ‖ψ‖²I, the smallest singular value of Ψ is ‖ψ(x)‖
(Assumption 4.3) and everything below is computed on the N×N matrix L̂, never on Ψ.

* Law (4.39)–(4.40): λ̂̇ = ΓΨᵀν(a‖ν‖^{2/w} + b‖ν‖^{−2/w}), ν = ∂ψ/∂x·ẋ − Ψλ̂, i.e.
  L̂̇ = G ⊙ ψνᵀ·(a‖ν‖^{2/w} + b/‖ν‖^{2/w}) with G = Γ's diagonal laid out like L.
  Integration over one sampling interval (x held): ``"exact"`` — for Γ = γI, ν keeps its direction
  and r = ‖ν‖ obeys ṙ = −γ‖ψ‖² r(a r^{2/w} + b r^{−2/w}), whose solution is closed form
  (s = r^{2/w}: arctan(√(a/b)s) decreases at the rate (2/w)γ‖ψ‖²√(ab)); ``"euler"`` — forward
  Euler in ``substeps`` sub-intervals (any diagonal Γ).
* Reconstruction (4.41): d̂(x) = (∂ψ/∂x)† L̂ᵀψ(x) − f(x) − g(x)u, with u the input applied while
  the data were taken (the last step's).
* Fixed time (4.38): T = wπ / (4 s λ_max(Γ) √(ab)), s a lower bound of σ_N(Ψ) = ‖ψ‖.
* Error bound (4.43)–(4.47) (Corollary 4.2, λ̂(0) = 0, Γ diagonal): ‖d̃‖∞ ≤ ξ(t) =
  Λ σ_max(W(t)) tan^{w/2}(A(t)), W = (∂ψ/∂x)†Ψ, so σ_max(W) = ‖ψ‖/σ_min(∂ψ/∂x) and σ_min(W) =
  ‖ψ‖/σ_max(∂ψ/∂x). ``bound_form="printed"`` is (4.44)–(4.47) verbatim; ``"corollary-3.2"`` keeps
  the gain k_V = s√(2λ_max(Γ)) of (3.34) in c₁ = a k_V^{2+2/w}, c₂ = b k_V^{2−2/w} (3.42)–(3.43),
  from which (4.44)–(4.47) follow with k_V = 1 (docs/koopman.md §Differences).
"""

from __future__ import annotations

import abc
import functools
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from safe_envs.errors import ConfigError
from safe_envs.spec import SafetySpec
from wrappers.cbf.base import Measurement
from wrappers.estimators.base import Estimator

BOUND_FORMS = ("printed", "corollary-3.2")
INTEGRATIONS = ("exact", "euler")
RATE_SOURCES = ("finite-difference", "perfect-rate")  # a noisy env's sensor reading overrides both


# ---------------------------------------------------------------------------------------------
# bases


class Basis(abc.ABC):
    """Observables ψ: ℝⁿ → ℝᴺ with their exact Jacobian ∂ψ/∂x (N × n)."""

    size: int
    state_dim: int

    @abc.abstractmethod
    def values(self, x: np.ndarray) -> np.ndarray:
        """ψ(x), shape (N,)."""

    @abc.abstractmethod
    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """∂ψ/∂x, shape (N, n)."""

    def values_and_jacobian(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(ψ(x), ∂ψ/∂x) together (a basis overrides this when the two share work)."""
        return self.values(x), self.jacobian(x)

    @abc.abstractmethod
    def norm_floor(self) -> float:
        """A lower bound s ≤ ‖ψ(x)‖ = σ_N(Ψ(x)) over all x (Assumption 4.3)."""


class SinusoidBasis(Basis):
    """ψ = [√2 cos(kπz_j), √2 sin(kπz_j)] for every coordinate z_j and k in ``frequencies`` (§4.4.2).

    Ordered coordinate by coordinate, then frequency, cos before sin. ‖ψ(x)‖² = 2·n·|frequencies|
    for every x, and ∂ψ/∂x has orthogonal columns of squared norm 2π²Σk², so it is full column rank
    everywhere (the premise of (4.41)).
    """

    def __init__(self, state_dim: int, frequencies: Sequence[float] = (1.0, 2.0)) -> None:
        self.state_dim = int(state_dim)
        self.frequencies = np.asarray(frequencies, dtype=float)
        if self.frequencies.ndim != 1 or self.frequencies.size == 0 or np.any(self.frequencies <= 0):
            raise ConfigError(f"sinusoid frequencies must be positive numbers, got {frequencies}")
        self.size = 2 * self.state_dim * self.frequencies.size

        n, K = self.state_dim, self.frequencies.size
        # pair p = jK + k (coordinate j, frequency k): row 2p is √2 cos(kπz_j), row 2p + 1 √2 sin(kπz_j)
        self._coordinate = np.repeat(np.arange(n), K)  # j of each pair
        self._w = np.tile(math.pi * self.frequencies, n)  # kπ of each pair
        # flat indices into the row-major N × n Jacobian of the pairs' two nonzero entries (column j)
        self._flat_cos = 2 * np.arange(n * K) * n + self._coordinate
        self._flat_sin = self._flat_cos + n

    def _cos_sin(self, x) -> tuple[np.ndarray, np.ndarray]:
        a = np.asarray(x, dtype=float)[self._coordinate] * self._w  # kπ z_j per pair
        return np.cos(a), np.sin(a)

    def _values(self, c, s) -> np.ndarray:
        out = np.empty(self.size)
        out[0::2] = c
        out[1::2] = s
        return math.sqrt(2.0) * out

    def _jacobian(self, c, s) -> np.ndarray:
        J = np.zeros(self.size * self.state_dim)
        J[self._flat_cos] = -math.sqrt(2.0) * self._w * s  # ∂/∂z_j √2 cos(kπz_j)
        J[self._flat_sin] = math.sqrt(2.0) * self._w * c  # ∂/∂z_j √2 sin(kπz_j)
        return J.reshape(self.size, self.state_dim)

    def values(self, x):
        return self._values(*self._cos_sin(x))

    def jacobian(self, x):
        return self._jacobian(*self._cos_sin(x))

    def values_and_jacobian(self, x):
        c, s = self._cos_sin(x)
        return self._values(c, s), self._jacobian(c, s)

    def norm_floor(self):
        return math.sqrt(2.0 * self.state_dim * self.frequencies.size)


class MonomialBasis(Basis):
    """ψ = [z₁ … z_n, z₁² … z_n², 1] of the scaled state z = x/scale (the author's code, scale 100)."""

    def __init__(self, state_dim: int, scale: float = 1.0) -> None:
        if not scale > 0:
            raise ConfigError(f"monomial scale must be positive, got {scale}")
        self.state_dim = int(state_dim)
        self.scale = float(scale)
        self.size = 2 * self.state_dim + 1

    def values(self, x):
        z = np.asarray(x, dtype=float) / self.scale
        return np.concatenate([z, z * z, [1.0]])

    def jacobian(self, x):
        z = np.asarray(x, dtype=float) / self.scale
        n = self.state_dim
        J = np.zeros((self.size, n))
        J[np.arange(n), np.arange(n)] = 1.0 / self.scale
        J[n + np.arange(n), np.arange(n)] = 2.0 * z / self.scale
        return J

    def norm_floor(self):
        return 1.0  # the constant observable


def make_basis(name: str, state_dim: int, options: dict | None = None) -> Basis:
    """``"sinusoid"`` (thesis, options ``frequencies``) or ``"monomial"`` (author's code, ``scale``)."""
    options = dict(options or {})
    try:
        if name == "sinusoid":
            return SinusoidBasis(state_dim, **options)
        if name == "monomial":
            return MonomialBasis(state_dim, **options)
    except TypeError as exc:
        raise ConfigError(f"bad options for the {name!r} basis: {exc}") from exc
    raise ConfigError(f"unknown Koopman basis {name!r}; choose 'sinusoid' (thesis) or 'monomial' (author's code)")


@dataclass(frozen=True)
class LiftedState:
    """ψ(x), ‖ψ(x)‖, ∂ψ/∂x, its pseudoinverse (∂ψ/∂x)† and extreme singular values at one state."""

    psi: np.ndarray
    psi_norm: float
    jacobian: np.ndarray
    pinv: np.ndarray
    sigma_min: float
    sigma_max: float

    @classmethod
    def of(cls, basis: Basis, x: np.ndarray) -> "LiftedState":
        """Lift x; (∂ψ/∂x)† = (JᵀJ)⁻¹Jᵀ in closed form when JᵀJ is diagonal, else from the SVD.

        JᵀJ is exactly diagonal when every observable depends on one coordinate (both bases here:
        the columns of J then have disjoint supports); its diagonal holds the squared singular
        values, and the closed form saves an SVD per step.
        """
        psi, J = basis.values_and_jacobian(x)
        gram = J.T @ J
        squared = np.diag(gram).copy()
        diagonal = np.count_nonzero(gram - np.diag(squared)) == 0
        if diagonal:
            sigma_min, sigma_max = math.sqrt(squared.min()), math.sqrt(squared.max())
        else:
            U, S, Vt = np.linalg.svd(J, full_matrices=False)
            sigma_min, sigma_max = float(S[-1]), float(S[0])
        if not sigma_min > 1e-12 * max(sigma_max, 1.0):
            raise ConfigError("∂ψ/∂x is not full column rank at this state; (4.41) needs it (choose another basis)")
        pinv = J.T / squared[:, None] if diagonal else (Vt.T / S) @ U.T
        return cls(psi, math.sqrt(float(psi @ psi)), J, pinv, sigma_min, sigma_max)


def reconstruct_disturbance(lifted: LiftedState, L: np.ndarray, drift: np.ndarray) -> np.ndarray:
    """d̂(x) = (∂ψ/∂x)† L̂ᵀψ(x) − a(x, u) of (4.41); ``drift`` = a(x, u) = f(x) + g(x)u."""
    return lifted.pinv @ (L.T @ lifted.psi) - drift


# ---------------------------------------------------------------------------------------------
# the law (4.39), its fixed time (4.38) and error bound (4.43)–(4.47)


def koopman_settling_time(a: float, b: float, w: float, gamma_max: float, s: float) -> float:
    """T = wπ / (4 s λ_max(Γ) √(ab)) (4.38)."""
    return w * math.pi / (4.0 * s * gamma_max * math.sqrt(a * b))


@dataclass(frozen=True)
class FixedTimeKoopmanLaw:
    """The adaptation law (4.39) on L̂ with gains a, b > 0, w > 2 and diagonal Γ (as an N×N array G)."""

    a: float
    b: float
    w: float
    gain: np.ndarray  # G: Γ's diagonal laid out like L (column j of L ↔ entries jN … (j+1)N − 1 of λ)
    integration: str = "exact"
    substeps: int = 1

    def __post_init__(self) -> None:
        if not (self.a > 0 and self.b > 0 and self.w > 2):
            raise ConfigError(f"the law (4.39) needs a, b > 0 and w > 2, got a={self.a}, b={self.b}, w={self.w}")
        if self.integration not in INTEGRATIONS:
            raise ConfigError(f"integration must be one of {INTEGRATIONS}, got {self.integration!r}")
        if np.any(self.gain <= 0):
            raise ConfigError("Γ must be positive definite")
        if self.integration == "exact" and not np.all(self.gain == self.gain.flat[0]):
            raise ConfigError("exact integration of (4.39) needs Γ = γI; use integration='euler' for another diagonal Γ")
        if int(self.substeps) < 1:
            raise ConfigError(f"substeps must be ≥ 1, got {self.substeps}")

    def rate(self, L: np.ndarray, psi: np.ndarray, target: np.ndarray) -> np.ndarray:
        """L̂̇ of (4.39) for ν = target − L̂ᵀψ (4.40), target = ∂ψ/∂x·ẋ."""
        nu = target - L.T @ psi
        r = float(np.linalg.norm(nu))
        if r == 0.0:
            return np.zeros_like(L)
        e = 2.0 / self.w
        return self.gain * np.outer(psi, nu) * (self.a * r**e + self.b / r**e)

    def step(self, L: np.ndarray, psi: np.ndarray, target: np.ndarray, dt: float) -> np.ndarray:
        """L̂ after one sampling interval dt with ψ and the target held."""
        if self.integration == "euler":
            h = dt / int(self.substeps)
            for _ in range(int(self.substeps)):
                L = L + h * self.rate(L, psi, target)
            return L
        nu = target - L.T @ psi
        r0 = float(np.linalg.norm(nu))
        p2 = float(psi @ psi)
        if r0 == 0.0 or p2 == 0.0:
            return L
        gamma = float(self.gain.flat[0])
        s0 = r0 ** (2.0 / self.w)
        ratio = math.sqrt(self.a / self.b)
        angle = math.atan(ratio * s0) - (2.0 / self.w) * gamma * p2 * math.sqrt(self.a * self.b) * dt
        r1 = (math.tan(angle) / ratio) ** (self.w / 2.0) if angle > 0.0 else 0.0
        return L + np.outer(psi, nu) * ((1.0 - r1 / r0) / p2)


@dataclass(frozen=True)
class KoopmanErrorBound:
    """ξ(t) = Λ σ_max(W(t)) tan^{w/2}(A(t)) of (4.43)–(4.47), with the gain k_V (k_V = 1: as printed).

    c₁ = a k_V^{2+2/w}, c₂ = b k_V^{2−2/w} (3.42)–(3.43); Λ = √(2λ_max(Γ))(c₁/c₂)^{w/4} (4.44);
    A(t) = max(Ξ − √(c₁c₂)t/w, 0) (4.46); Ξ = arctan(√(c₂/c₁)(½lᵀΓ⁻¹l)^{1/w}) (4.47) with
    l = 2C/σ_min(W(0))·1.
    """

    a: float
    b: float
    w: float
    gamma_max: float
    gamma_inverse_sum: float  # Σ_i 1/Γ_ii, so that ½lᵀΓ⁻¹l = ½ l² Σ 1/Γ_ii
    disturbance_bound: float  # C
    sigma_min_w0: float  # σ_min(W(0))
    k_v: float = 1.0

    # the constants below are cached: ξ(t) and ξ̇(t) are asked for at every step

    @functools.cached_property
    def c1(self) -> float:
        return self.a * self.k_v ** (2.0 + 2.0 / self.w)

    @functools.cached_property
    def c2(self) -> float:
        return self.b * self.k_v ** (2.0 - 2.0 / self.w)

    @functools.cached_property
    def big_lambda(self) -> float:
        """Λ (4.44)."""
        return math.sqrt(2.0 * self.gamma_max) * (self.c1 / self.c2) ** (self.w / 4.0)

    @functools.cached_property
    def xi_angle(self) -> float:
        """Ξ (4.47)."""
        l = 2.0 * self.disturbance_bound / self.sigma_min_w0
        v0 = 0.5 * l * l * self.gamma_inverse_sum
        return math.atan(math.sqrt(self.c2 / self.c1) * v0 ** (1.0 / self.w))

    @functools.cached_property
    def decay_rate(self) -> float:
        """−Ȧ = √(c₁c₂)/w."""
        return math.sqrt(self.c1 * self.c2) / self.w

    @functools.cached_property
    def zero_time(self) -> float:
        """The time at which A(t) and ξ(t) reach 0."""
        return self.xi_angle / self.decay_rate

    def angle(self, t: float) -> float:
        """A(t) (4.46)."""
        return max(self.xi_angle - self.decay_rate * t, 0.0)

    def value(self, t: float, sigma_max_w: float) -> float:
        """ξ(t) (4.43) at a state where σ_max(W) = ``sigma_max_w``."""
        A = self.angle(t)
        return 0.0 if A <= 0.0 else self.big_lambda * sigma_max_w * math.tan(A) ** (self.w / 2.0)

    def rate(self, t: float, sigma_max_w: float, sigma_max_w_rate: float) -> float:
        """ξ̇(t) (4.52): Λσ̇_max tan^{w/2}(A) − Λσ_max (√(c₁c₂)/w)(w/2) tan^{w/2−1}(A) sec²(A)."""
        A = self.angle(t)
        if A <= 0.0:
            return 0.0
        tA = math.tan(A)
        sec2 = 1.0 + tA * tA
        lam = self.big_lambda
        return lam * sigma_max_w_rate * tA ** (self.w / 2.0) - lam * sigma_max_w * self.decay_rate * (self.w / 2.0) * tA ** (self.w / 2.0 - 1.0) * sec2


# ---------------------------------------------------------------------------------------------
# the estimator


class DisturbanceEstimator(Estimator):
    """An estimator of an additive disturbance d(x) (4.28): ``disturbance(x)`` = d̂(x) and a bound.

    ``bound(t, x)`` = (ξ, ξ̇) with ‖d(x) − d̂(x)‖∞ ≤ ξ when :attr:`has_error_bound`, else None (the
    data-driven baselines).
    """

    #: True when :meth:`bound` returns ξ(t) (the robust filters need it)
    has_error_bound = False

    _lift_cache: tuple[bytes, LiftedState] | None = None

    def lift(self, x: np.ndarray) -> LiftedState:
        """The :class:`LiftedState` at x (the last one is kept: the filter asks for d̂ and ξ at one state)."""
        key = np.asarray(x, dtype=float).tobytes()
        cache = self._lift_cache
        if cache is None or cache[0] != key:
            cache = (key, LiftedState.of(self.basis, x))
            self._lift_cache = cache
        return cache[1]

    def disturbance(self, x: np.ndarray) -> np.ndarray:
        """d̂(x) of (4.41) with the input last applied."""
        model = self.spec.model
        drift = model.f(x) + model.g(x) @ self._u_last
        return reconstruct_disturbance(self.lift(x), self.generator, drift)

    def bound(self, t: float, x: np.ndarray) -> tuple[float, float] | None:
        return None

    @property
    @abc.abstractmethod
    def generator(self) -> np.ndarray:
        """L̂ (N × N)."""

    @property
    def theta_hat(self) -> np.ndarray:
        """λ̂ = vec(L̂) column by column (4.34)."""
        return self.generator.flatten(order="F")


def read_rate(m: Measurement, source: str, sensor) -> tuple[np.ndarray, np.ndarray]:
    """(x, ẋ) the identification reads: the env's (noisy) sensor, its perfect rate sensor, or
    the finite difference (x(t + dt) − x(t))/dt of state measurements."""
    if sensor is not None:
        return np.asarray(sensor.x, dtype=float), np.asarray(sensor.xdot, dtype=float)
    if source == "perfect-rate":
        if m.xdot is None:
            raise ConfigError("rate='perfect-rate' needs the env's rate sensor (Measurement.xdot)")
        return m.x, m.xdot
    return m.x, (m.x_next - m.x) / m.dt


class KoopmanGeneratorEstimator(DisturbanceEstimator):
    """The Koopman-generator FxT identification of Theorem 4.2 / Corollaries 4.1–4.2.

    Defaults: a = b = 1, w = 10, Γ = 100·I (the author's Koopman code, docs/koopman.md
    §Parameters), λ̂(0) = 0 (Corollary 4.2), the sinusoid basis (§4.4.2), ẋ from the finite
    difference of consecutive states (``rate="perfect-rate"`` reads the env's rate sensor; a
    ``sensor`` object with ``.x``, ``.xdot`` — the env's noisy reading — overrides both), and
    C = ``disturbance_bound`` for l of (4.47).
    """

    name = "koopman-fxts"
    has_error_bound = True

    def __init__(
        self,
        spec: SafetySpec,
        basis: str = "sinusoid",
        basis_options: dict | None = None,
        a: float = 1.0,
        b: float = 1.0,
        w: float = 10.0,
        gamma: float | Sequence[float] = 100.0,
        integration: str = "exact",
        substeps: int = 1,
        rate: str = "finite-difference",
        disturbance_bound: float = 10.0,
        bound_form: str = "printed",
        sensor=None,
    ) -> None:
        self.spec = spec
        n = spec.model.state_dim
        self.basis = make_basis(basis, n, basis_options)
        N = self.basis.size
        G = np.asarray(gamma, dtype=float)
        if G.ndim == 0:
            G = np.full(N * N, float(G))
        if G.shape != (N * N,):
            raise ConfigError(f"Γ must be a scalar or its {N * N} diagonal entries, got shape {G.shape}")
        self.law = FixedTimeKoopmanLaw(float(a), float(b), float(w), G.reshape((N, N), order="F"), integration, int(substeps))
        if rate not in RATE_SOURCES:
            raise ConfigError(f"rate must be one of {RATE_SOURCES}, got {rate!r}")
        if bound_form not in BOUND_FORMS:
            raise ConfigError(f"bound_form must be one of {BOUND_FORMS}, got {bound_form!r}")
        if not disturbance_bound > 0:
            raise ConfigError(f"disturbance_bound C must be positive, got {disturbance_bound}")
        self.rate_source, self.bound_form, self.sensor = rate, bound_form, sensor
        self.C = float(disturbance_bound)
        self.gamma_max = float(G.max())
        self._gamma_inverse_sum = float(np.sum(1.0 / G))
        self.s = self.basis.norm_floor()
        self._L = np.zeros((N, N))
        self._u_last = np.zeros(spec.model.control_dim)
        self.error_bound_model: KoopmanErrorBound | None = None
        #: (τ, σ_max(W)) at the state of the last update (the previous step), for ξ̇'s backward difference
        self._sigma_before: tuple[float, float] | None = None

    @property
    def settling_time(self) -> float:
        """T of (4.38) with s = the basis's floor of ‖ψ‖."""
        return koopman_settling_time(self.law.a, self.law.b, self.law.w, self.gamma_max, self.s)

    @property
    def k_v(self) -> float:
        """k_V = s√(2λ_max(Γ)) (3.34) with M = Ψ."""
        return self.s * math.sqrt(2.0 * self.gamma_max)

    @property
    def generator(self) -> np.ndarray:
        return self._L

    def reset(self, t, x):
        self._L = np.zeros_like(self._L)  # λ̂(0) = 0 (Corollary 4.2)
        self._u_last = np.zeros_like(self._u_last)
        self._t0 = float(t)
        lifted = self.lift(x)
        self.error_bound_model = KoopmanErrorBound(
            self.law.a, self.law.b, self.law.w, self.gamma_max, self._gamma_inverse_sum, self.C,
            sigma_min_w0=lifted.psi_norm / lifted.sigma_max, k_v=1.0 if self.bound_form == "printed" else self.k_v,
        )
        self._sigma_before = None

    def update(self, m: Measurement) -> None:
        # σ_max(W) at the state the filter used this step (m.x, a cache hit): the next step's ξ̇ differences against it
        self._sigma_before = (float(m.t) - self._t0, self.sigma_max_w(m.x))
        x, xdot = read_rate(m, self.rate_source, self.sensor)
        lifted = self.lift(x)  # without noise x is the state the filter just lifted (a cache hit)
        self._L = self.law.step(self._L, lifted.psi, lifted.jacobian @ xdot, m.dt)  # target ∂ψ/∂x·ẋ (4.40)
        self._u_last = np.asarray(m.u, dtype=float).copy()

    def sigma_max_w(self, x: np.ndarray) -> float:
        """σ_max(W(x)) = ‖ψ(x)‖/σ_min(∂ψ/∂x) (4.45)."""
        lifted = self.lift(x)
        return lifted.psi_norm / lifted.sigma_min

    def disturbance_error_bound(self, t: float, x: np.ndarray) -> float:
        """ξ(t) (4.43) at x alone (an observer's read: the backward difference of :meth:`bound` is untouched)."""
        return self.error_bound_model.value(float(t) - self._t0, self.sigma_max_w(x))

    def bound(self, t, x):
        """(ξ(t), ξ̇(t)) of (4.43), (4.52); σ̇_max(W) by a backward difference (Remark 4.1).

        A pure function of (t, x) and the estimator's state: the difference is taken against the
        σ_max(W) recorded by the last :meth:`update` (the previous step's state), so asking any number
        of times in a step (an observer, the float step, the general path) returns the same (ξ, ξ̇)
        and changes nothing. Before the first update, or at a time not after it, σ̇_max = 0.
        """
        sigma = self.sigma_max_w(x)
        tau = float(t) - self._t0
        before = self._sigma_before
        sigma_rate = (sigma - before[1]) / (tau - before[0]) if before is not None and tau > before[0] else 0.0
        model = self.error_bound_model
        return model.value(tau, sigma), model.rate(tau, sigma, sigma_rate)
