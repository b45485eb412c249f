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

import math
from collections.abc import Sequence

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

    def input_for_acceleration(
        self, z: Sequence[float], mu_x: float, mu_y: float, low_speed_eps: float, signed_low_speed: bool
    ) -> tuple[float, float]:
        """(ω, a) giving the c.g. acceleration μ = (μ_x, μ_y) at one state z (thesis Appendix A), on floats.

        [ω, a]ᵀ = S⁻¹ [μ_x + ẏψ̇, μ_y − ẋψ̇]ᵀ with ψ̇ = v tan β / l_r, S = :meth:`acceleration_map`,
        written out with det S = −v sec²β. S is singular at v = 0: for |v| < ``low_speed_eps`` the law
        assigns ω = 0 and a = ‖μ‖ (thesis), or −‖μ‖ when μ points behind the heading and
        ``signed_low_speed`` (the author's code, docs/sources.md §10). This is the one form of the map;
        every Appendix-A controller calls it.
        """
        psi, beta, v = float(z[PSI]), float(z[BETA]), float(z[V])
        c, s = math.cos(psi), math.sin(psi)
        if abs(v) < low_speed_eps:
            return self.low_speed_input(c, s, mu_x, mu_y, signed_low_speed)
        tb = math.tan(beta)
        return self.input_for_acceleration_terms(beta, v, c, s, tb, v * (c - s * tb), v * (s + c * tb), mu_x, mu_y, low_speed_eps, signed_low_speed)

    @staticmethod
    def low_speed_input(c: float, s: float, mu_x: float, mu_y: float, signed_low_speed: bool) -> tuple[float, float]:
        """The low-speed law of :meth:`input_for_acceleration`: ω = 0, a = ‖μ‖ (or −‖μ‖ when μ points
        behind the heading (c, s) = (cos ψ, sin ψ) and ``signed_low_speed``)."""
        mag = math.hypot(mu_x, mu_y)
        if signed_low_speed and mu_x * c + mu_y * s < 0.0:
            mag = -mag
        return 0.0, mag

    def input_for_acceleration_terms(
        self, beta: float, v: float, c: float, s: float, tb: float, vx: float, vy: float, mu_x: float, mu_y: float,
        low_speed_eps: float, signed_low_speed: bool,
    ) -> tuple[float, float]:
        """:meth:`input_for_acceleration` from the terms a caller has already computed at z: β, v,
        c = cos ψ, s = sin ψ, tb = tan β and the velocity (vx, vy) = v(c − s·tb, s + c·tb) of (2.8a–b)
        (the same doubles, so the same result)."""
        if abs(v) < low_speed_eps:
            return self.low_speed_input(c, s, mu_x, mu_y, signed_low_speed)
        sec2 = 1.0 / math.cos(beta) ** 2
        psi_dot = v * tb / self.lr
        r0, r1 = mu_x + vy * psi_dot, mu_y - vx * psi_dot
        s00, s01, s10, s11 = -v * s * sec2, c - s * tb, v * c * sec2, s + c * tb
        det = -v * sec2
        return (r0 * s11 - s01 * r1) / det, (s00 * r1 - s10 * r0) / det
