"""A seeded, spatially varying gust (wind) velocity field: a sum of random Fourier modes.

The thesis's gust data (§4.4.1, its wind-field model [218]) is not published, so scenarios that need
gusts draw one from this model instead (docs/quadrotor.md §Gusts states the choice):

    v_G(t, p) = A·√(2/N) · Σ_{k=1..N} a_k · cos(κ_k·p − ω_k t + φ_k),      p ∈ ℝ^d,  v_G ∈ ℝ^c

with, for each mode k, independent draws a_k ~ N(0, I_c) (direction and size), κ_k ~ N(0, I_d/L²)
(wavevector; L the correlation length), ω_k ~ N(0, 1/τ²) (temporal frequency; τ = ∞ freezes the
field) and φ_k ~ U[0, 2π). This is the random-Fourier-feature form of a stationary Gaussian field:
over the draws each component has mean 0, variance A² and, as N → ∞, covariance
A²·exp(−‖Δp‖²/(2L²))·exp(−Δt²/(2τ²)). For one draw the field is smooth, bounded by
:attr:`GustField.speed_bound` and deterministic in (t, p): the same seed gives the same field.
"""

from __future__ import annotations

import math

import numpy as np

from safe_envs.errors import ConfigError

SeedLike = int | np.random.SeedSequence | np.random.Generator | None


class GustField:
    """One draw of the random-Fourier-mode gust field of the module docstring.

    Parameters: ``seed`` (an int, a ``SeedSequence`` or a ``Generator`` — the only randomness, used
    once at construction), ``amplitude`` A (m/s, per-component RMS over draws), ``n_modes`` N,
    ``length_scale`` L (m), ``time_scale`` τ (s; ``math.inf`` = frozen field), ``dim`` d (position
    dimension), ``components`` c (velocity dimension; default d).

    ``velocity(t, p)`` takes positions of shape ``(..., d)`` and returns ``(..., c)``;
    ``jacobian(t, p)`` returns ∂v_G/∂p, shape ``(..., c, d)``; ``time_derivative(t, p)`` ∂v_G/∂t.
    """

    def __init__(
        self,
        seed: SeedLike = None,
        amplitude: float = 1.0,
        n_modes: int = 32,
        length_scale: float = 2.0,
        time_scale: float = math.inf,
        dim: int = 3,
        components: int | None = None,
    ) -> None:
        if not (amplitude >= 0 and math.isfinite(amplitude)):
            raise ConfigError(f"gust amplitude must be finite and ≥ 0, got {amplitude}")
        if int(n_modes) != n_modes or n_modes < 1:
            raise ConfigError(f"n_modes must be a positive integer, got {n_modes}")
        if not length_scale > 0:
            raise ConfigError(f"length_scale must be positive, got {length_scale}")
        if not time_scale > 0:
            raise ConfigError(f"time_scale must be positive (math.inf for a frozen field), got {time_scale}")
        if int(dim) != dim or dim < 1:
            raise ConfigError(f"dim must be a positive integer, got {dim}")
        c = dim if components is None else components
        if int(c) != c or c < 1:
            raise ConfigError(f"components must be a positive integer, got {components}")
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        n, d, c = int(n_modes), int(dim), int(c)
        self.amplitude, self.n_modes, self.length_scale, self.time_scale = float(amplitude), n, float(length_scale), float(time_scale)
        self.dim, self.components = d, c
        scale = self.amplitude * math.sqrt(2.0 / n)
        #: (N, c) mode amplitudes A·√(2/N)·a_k
        self.weights = scale * rng.standard_normal((n, c))
        #: (N, d) wavevectors κ_k
        self.wavevectors = rng.standard_normal((n, d)) / self.length_scale
        omega = rng.standard_normal(n)
        #: (N,) temporal frequencies ω_k (zero for a frozen field)
        self.frequencies = omega / self.time_scale if math.isfinite(self.time_scale) else np.zeros(n)
        #: (N,) phases φ_k
        self.phases = rng.uniform(0.0, 2.0 * math.pi, size=n)

    @property
    def component_bounds(self) -> np.ndarray:
        """sup over (t, p) of |v_G,c| ≤ Σ_k |A√(2/N) a_k,c| per component c (|cos| ≤ 1; a sure bound)."""
        return np.sum(np.abs(self.weights), axis=0)

    @property
    def speed_bound(self) -> float:
        """sup over (t, p) of ‖v_G‖ ≤ Σ_k ‖A√(2/N) a_k‖ (the triangle inequality; a sure bound)."""
        return float(np.sum(np.linalg.norm(self.weights, axis=1)))

    def _arguments(self, t: float, p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, dtype=float)
        if p.shape[-1:] != (self.dim,):
            raise ConfigError(f"positions must have shape (..., {self.dim}), got {p.shape}")
        return p @ self.wavevectors.T - self.frequencies * float(t) + self.phases

    def velocity(self, t: float, p: np.ndarray) -> np.ndarray:
        """v_G(t, p), shape ``(..., c)`` for positions ``(..., d)``."""
        return np.cos(self._arguments(t, p)) @ self.weights

    def jacobian(self, t: float, p: np.ndarray) -> np.ndarray:
        """∂v_G/∂p = −Σ_k w_k κ_kᵀ sin(·), shape ``(..., c, d)``."""
        s = np.sin(self._arguments(t, p))
        return -np.einsum("...k,kc,kd->...cd", s, self.weights, self.wavevectors)

    def time_derivative(self, t: float, p: np.ndarray) -> np.ndarray:
        """∂v_G/∂t = Σ_k w_k ω_k sin(·), shape ``(..., c)``."""
        s = np.sin(self._arguments(t, p))
        return (s * self.frequencies) @ self.weights
