"""Fixed-step integrators for the simulated plants.

``dynamics(x, u)`` is any callable returning ẋ (batched or not). The thesis's published code used
forward Euler everywhere (docs/sources.md §0.2), which is therefore every scenario's default.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

Dynamics = Callable[[np.ndarray, np.ndarray], np.ndarray]


def euler_step(dynamics: Dynamics, x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """Forward Euler: x + dt·ẋ(x, u)."""
    return x + dt * dynamics(x, u)


def rk4_step(dynamics: Dynamics, x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """Classical fourth-order Runge–Kutta with the input held constant over the step (zero-order hold)."""
    k1 = dynamics(x, u)
    k2 = dynamics(x + 0.5 * dt * k1, u)
    k3 = dynamics(x + 0.5 * dt * k2, u)
    k4 = dynamics(x + dt * k3, u)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def euler_maruyama_step(
    dynamics: Dynamics,
    diffusion: Callable[[np.ndarray], np.ndarray],
    x: np.ndarray,
    u: np.ndarray,
    dt: float,
    rng: np.random.Generator,
    per_step_noise: bool = False,
) -> np.ndarray:
    """Euler–Maruyama for dx = (f + g u) dt + σ(x) dW (thesis (5.1)).

    With ``per_step_noise=False`` (proper Euler–Maruyama) the increment is σ(x)·√dt·N(0, I).
    With ``per_step_noise=True`` it is σ(x)·N(0, I), independent of dt: the convention of the
    thesis's published code, under which a σ such as 0.3·v_max·Δt is a per-step standard deviation
    (docs/sources.md §0.2).
    """
    sigma = diffusion(x)
    xi = rng.standard_normal(sigma.shape[:-2] + sigma.shape[-1:])
    scale = 1.0 if per_step_noise else np.sqrt(dt)
    return x + dt * dynamics(x, u) + scale * np.einsum("...ij,...j->...i", sigma, xi)
