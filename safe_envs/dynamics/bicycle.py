"""Dynamic extension of the kinematic bicycle model (thesis (2.8)), batched, with exact Jacobians.

State (thesis order) z = [x, y, ψ, β, v], input u = [ω, a]:

    ẋ = v (cos ψ − sin ψ tan β)       (2.8a)
    ẏ = v (sin ψ + cos ψ tan β)       (2.8b)
    ψ̇ = v tan β / l_r                  (2.8c)
    β̇ = ω                             (2.8d)
    v̇ = a                             (2.8e)

The thesis author's code orders the state [x, y, ψ, v, β] (docs/sources.md §0.1);
:func:`from_code_order` / :func:`to_code_order` convert.
"""

from __future__ import annotations

import numpy as np

from safe_envs.dynamics.model import ControlAffineModel

X, Y, PSI, BETA, V = range(5)
OMEGA, ACCEL = range(2)


def to_code_order(z: np.ndarray) -> np.ndarray:
    """[x, y, ψ, β, v] (thesis) → [x, y, ψ, v, β] (author's code)."""
    return np.asarray(z)[..., [0, 1, 2, 4, 3]]


def from_code_order(z: np.ndarray) -> np.ndarray:
    """[x, y, ψ, v, β] (author's code) → [x, y, ψ, β, v] (thesis). The permutation is its own inverse."""
    return np.asarray(z)[..., [0, 1, 2, 4, 3]]


class DynamicBicycle(ControlAffineModel):
    """One vehicle, z ∈ ℝ⁵, u = [ω, a] ∈ ℝ² (thesis (2.8))."""

    state_dim = 5
    control_dim = 2

    def __init__(self, lr: float = 1.0) -> None:
        self.lr = float(lr)

    def velocity(self, z: np.ndarray) -> np.ndarray:
        """(ẋ, ẏ) of the c.g., shape (..., 2)."""
        z = np.asarray(z, dtype=float)
        psi, beta, v = z[..., PSI], z[..., BETA], z[..., V]
        c, s, tb = np.cos(psi), np.sin(psi), np.tan(beta)
        return np.stack([v * (c - s * tb), v * (s + c * tb)], axis=-1)

    def f(self, z):
        z = np.asarray(z, dtype=float)
        out = np.zeros(z.shape)
        out[..., :2] = self.velocity(z)
        out[..., PSI] = z[..., V] * np.tan(z[..., BETA]) / self.lr
        return out

    def g(self, z):
        z = np.asarray(z)
        out = np.zeros(z.shape[:-1] + (5, 2))
        out[..., BETA, OMEGA] = 1.0
        out[..., V, ACCEL] = 1.0
        return out

    def f_jacobian(self, z):
        z = np.asarray(z, dtype=float)
        psi, beta, v = z[..., PSI], z[..., BETA], z[..., V]
        c, s, tb = np.cos(psi), np.sin(psi), np.tan(beta)
        sec2 = 1.0 / np.cos(beta) ** 2
        J = np.zeros(z.shape + (5,))
        J[..., X, PSI] = v * (-s - c * tb)
        J[..., X, BETA] = -v * s * sec2
        J[..., X, V] = c - s * tb
        J[..., Y, PSI] = v * (c - s * tb)
        J[..., Y, BETA] = v * c * sec2
        J[..., Y, V] = s + c * tb
        J[..., PSI, BETA] = v * sec2 / self.lr
        J[..., PSI, V] = tb / self.lr
        return J

    def g_jacobian(self, z):
        z = np.asarray(z)
        return np.zeros(z.shape[:-1] + (5, 2, 5))

    def acceleration_map(self, z: np.ndarray) -> np.ndarray:
        """S(z) of Appendix A: (ẍ, ÿ) = S·[ω, a] + ψ̇·(−ẏ, ẋ), shape (..., 2, 2)."""
        z = np.asarray(z, dtype=float)
        psi, beta, v = z[..., PSI], z[..., BETA], z[..., V]
        c, s, tb = np.cos(psi), np.sin(psi), np.tan(beta)
        sec2 = 1.0 / np.cos(beta) ** 2
        S = np.empty(z.shape[:-1] + (2, 2))
        S[..., 0, 0] = -v * s * sec2
        S[..., 0, 1] = c - s * tb
        S[..., 1, 0] = v * c * sec2
        S[..., 1, 1] = s + c * tb
        return S
