"""The stochastic bicycle (5.24) of the highway merge: dz = (f(z) + g(z)u)dt + σ dw.

f, g are the dynamic bicycle's (2.8) (:class:`~safe_envs.dynamics.bicycle.DynamicBicycle`); the
diffusion is constant and diagonal, σ = diag(0, 0, 0, σ_ω, σ_a) in the thesis order [x y ψ β v]:
the thesis writes σ = [0 0 0 σ_a σ_ω] in the author's code order [x y ψ v β] (σ_a acts on v̇, σ_ω
on β̇; docs/highway_merge.md §Noise), with w the 5-D standard Wiener process.
"""

from __future__ import annotations

import numpy as np

from safe_envs.dynamics.bicycle import BETA, V, DynamicBicycle
from safe_envs.errors import ConfigError


class StochasticBicycle(DynamicBicycle):
    """(5.24): the bicycle (2.8) with σ(z) = diag(0, 0, 0, σ_ω, σ_a) (thesis order)."""

    noise_dim = 5
    constant_diffusion = True

    def __init__(self, sigma_omega: float, sigma_a: float, lr: float = 1.0) -> None:
        super().__init__(lr)
        if sigma_omega < 0 or sigma_a < 0:
            raise ConfigError(f"noise intensities must be non-negative, got σ_ω={sigma_omega}, σ_a={sigma_a}")
        self.sigma = np.zeros((5, 5))
        self.sigma[BETA, BETA] = float(sigma_omega)
        self.sigma[V, V] = float(sigma_a)

    def diffusion(self, x):
        return np.broadcast_to(self.sigma, np.shape(x)[:-1] + (5, 5))
