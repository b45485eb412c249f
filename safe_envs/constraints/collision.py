"""Planar bodies inside a joint state and the inter-agent collision constraint h0 (thesis (2.10)).

A :class:`PlanarBody` says where one agent (or a moving obstacle) sits in a joint state vector and
how its planar position p and velocity ṗ follow from its block, with the exact Jacobian ∂ṗ/∂z.
That is all the collision barriers of Chapter 2 need: h0 (2.13) depends on ξ = p_i − p_j, the
future-focused barriers (2.17), (2.23) on ξ and ν = ṗ_i − ṗ_j. So the same constraints serve any
pair of bicycles (intersection, warehouse) or a bicycle and a moving obstacle (highway merge).

:meth:`PlanarBody.predict` gives the body's motion under the zero-control policy û = 0 of (2.12)
and its exact Jacobians, for the turning-agent prediction of §2.2.2: a point mass keeps its
velocity; a bicycle keeps β and v, so ψ̇ = v tan β / l_r is constant and the c.g. runs on a circle
of radius l_r / |sin β| at speed v sec β (a straight line for β = 0).
"""

from __future__ import annotations

import abc

import numpy as np

from safe_envs.errors import ConfigError
from safe_envs.constraints import Constraint
from safe_envs.expressions import shared


class PlanarBody(abc.ABC):
    """One body's block ``x[offset : offset + size]`` of a joint state, with planar kinematics."""

    size: int

    def __init__(self, name: str, offset: int) -> None:
        if int(offset) < 0:
            raise ConfigError(f"body offset must be ≥ 0, got {offset}")
        self.name = name
        self.offset = int(offset)

    @property
    def block(self) -> slice:
        return slice(self.offset, self.offset + self.size)

    def position(self, x: np.ndarray) -> np.ndarray:
        """p = (x, y), the block's first two entries, shape (..., 2)."""
        return np.asarray(x, dtype=float)[..., self.offset : self.offset + 2]

    @abc.abstractmethod
    def velocity(self, x: np.ndarray) -> np.ndarray:
        """ṗ, shape (..., 2)."""

    @abc.abstractmethod
    def velocity_jacobian(self, x: np.ndarray) -> np.ndarray:
        """∂ṗ/∂(block), shape (..., 2, size)."""

    @abc.abstractmethod
    def predict(self, x: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p̂(τ), dp̂/dτ, d²p̂/dτ²) under the zero-control policy (2.12) from the single state x, each (K, 2) for τ of shape (K,)."""

    @abc.abstractmethod
    def predict_jacobians(self, x: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(∂p̂(τ)/∂(block), ∂(dp̂/dτ)/∂(block)) at fixed τ, each (K, 2, size)."""


def bicycle_velocity(b: np.ndarray) -> np.ndarray:
    """ṗ of bicycle blocks b = [x, y, ψ, β, v] (..., 5): v(cos ψ − sin ψ tan β, sin ψ + cos ψ tan β) (2.8a-b)."""
    psi, beta, v = b[..., 2], b[..., 3], b[..., 4]
    c, s, tb = np.cos(psi), np.sin(psi), np.tan(beta)
    return np.stack([v * (c - s * tb), v * (s + c * tb)], axis=-1)


def bicycle_velocity_jacobian(b: np.ndarray) -> np.ndarray:
    """∂ṗ/∂[x, y, ψ, β, v] of bicycle blocks (..., 5) → (..., 2, 5), from (2.8a-b)."""
    psi, beta, v = b[..., 2], b[..., 3], b[..., 4]
    c, s, tb = np.cos(psi), np.sin(psi), np.tan(beta)
    sec2 = 1.0 / np.cos(beta) ** 2
    J = np.zeros(b.shape[:-1] + (2, 5))
    J[..., 0, 2] = -v * (s + c * tb)
    J[..., 0, 3] = -v * s * sec2
    J[..., 0, 4] = c - s * tb
    J[..., 1, 2] = v * (c - s * tb)
    J[..., 1, 3] = v * c * sec2
    J[..., 1, 4] = s + c * tb
    return J


def _arc_factors(phi: np.ndarray):
    """S(φ) = sin φ / φ, C(φ) = (1 − cos φ)/φ and their derivatives, with series near φ = 0.

    ∫₀^τ e^{i(θ + ωs)} ds = τ e^{iθ} (S(ωτ) + i C(ωτ)): the arc of the turning prediction.
    """
    phi = np.asarray(phi, dtype=float)
    small = np.abs(phi) < 1e-2
    p = np.where(small, 1.0, phi)  # exact branch, guarded against 0
    sp, cp = np.sin(p), np.cos(p)
    one_minus_cos = 2.0 * np.sin(0.5 * p) ** 2
    S = np.where(small, 1.0 - phi**2 / 6.0 + phi**4 / 120.0, sp / p)
    C = np.where(small, phi / 2.0 - phi**3 / 24.0 + phi**5 / 720.0, one_minus_cos / p)
    dS = np.where(small, -phi / 3.0 + phi**3 / 30.0 - phi**5 / 840.0, (p * cp - sp) / p**2)
    dC = np.where(small, 0.5 - phi**2 / 8.0 + phi**4 / 144.0, (p * sp - one_minus_cos) / p**2)
    return S, C, dS, dC


class BicycleBody(PlanarBody):
    """A dynamic bicycle block [x, y, ψ, β, v]: ṗ = v(cos ψ − sin ψ tan β, sin ψ + cos ψ tan β) (2.8a-b).

    ``lr`` (l_r, for ψ̇ = v tan β / l_r (2.8c)) is only needed by :meth:`predict`.
    """

    size = 5

    def __init__(self, name: str, offset: int, lr: float = 1.0) -> None:
        super().__init__(name, offset)
        if not float(lr) > 0:
            raise ConfigError(f"l_r must be positive, got {lr}")
        self.lr = float(lr)

    def velocity(self, x):
        return bicycle_velocity(np.asarray(x, dtype=float)[..., self.block])

    def velocity_jacobian(self, x):
        return bicycle_velocity_jacobian(np.asarray(x, dtype=float)[..., self.block])

    def _arc(self, x, tau):
        b = np.asarray(x, dtype=float)[self.block]
        psi, beta, v = float(b[2]), float(b[3]), float(b[4])
        tau = np.asarray(tau, dtype=float)
        speed = v / np.cos(beta)  # ‖ṗ‖ = v sec β
        theta = psi + beta  # direction of ṗ: ṗ = v sec β (cos(ψ + β), sin(ψ + β))
        rate = v * np.tan(beta) / self.lr  # ψ̇ (2.8c), constant under û = 0
        return b, psi, beta, v, tau, speed, theta, rate

    def predict(self, x, tau):
        """p̂(τ) = p + v sec β · τ R(θ)(S(ψ̇τ), C(ψ̇τ)), θ = ψ + β: the exact solution of (2.12) with û = 0."""
        b, _, _, _, tau, speed, theta, rate = self._arc(x, tau)
        S, C, _, _ = _arc_factors(rate * tau)
        ct, st = np.cos(theta), np.sin(theta)
        E = tau[:, None] * np.stack([ct * S - st * C, st * S + ct * C], axis=-1)
        ang = theta + rate * tau
        u = np.stack([np.cos(ang), np.sin(ang)], axis=-1)
        perp = np.stack([-u[:, 1], u[:, 0]], axis=-1)
        return b[:2] + speed * E, speed * u, (speed * rate) * perp

    def predict_jacobians(self, x, tau):
        b, psi, beta, v, tau, speed, theta, rate = self._arc(x, tau)
        phi = rate * tau
        S, C, dS, dC = _arc_factors(phi)
        ct, st = np.cos(theta), np.sin(theta)
        sec = 1.0 / np.cos(beta)
        E = tau[:, None] * np.stack([ct * S - st * C, st * S + ct * C], axis=-1)  # p̂ − p = speed·E
        dE = tau[:, None] * np.stack([ct * dS - st * dC, st * dS + ct * dC], axis=-1)  # ∂E/∂φ
        rot = lambda w: np.stack([-w[:, 1], w[:, 0]], axis=-1)  # ∂/∂θ of R(θ)(·)
        dspeed_dbeta, dspeed_dv = speed * np.tan(beta), sec
        dphi_dbeta, dphi_dv = tau * v * sec**2 / self.lr, tau * np.tan(beta) / self.lr
        K = len(tau)
        dp = np.zeros((K, 2, 5))
        dp[:, 0, 0] = dp[:, 1, 1] = 1.0
        dp[:, :, 2] = speed * rot(E)
        dp[:, :, 3] = dspeed_dbeta * E + speed * rot(E) + speed * dE * dphi_dbeta[:, None]
        dp[:, :, 4] = dspeed_dv * E + speed * dE * dphi_dv[:, None]
        ang = theta + phi
        u = np.stack([np.cos(ang), np.sin(ang)], axis=-1)
        du = rot(u)
        dv_ = np.zeros((K, 2, 5))
        dv_[:, :, 2] = speed * du
        dv_[:, :, 3] = dspeed_dbeta * u + speed * du * (1.0 + dphi_dbeta)[:, None]
        dv_[:, :, 4] = dspeed_dv * u + speed * du * dphi_dv[:, None]
        return dp, dv_


class PointMassBody(PlanarBody):
    """A block [x, y, ẋ, ẏ] (double integrator, or a constant-velocity moving obstacle): ṗ = (ẋ, ẏ)."""

    size = 4

    def velocity(self, x):
        return np.asarray(x, dtype=float)[..., self.offset + 2 : self.offset + 4]

    def velocity_jacobian(self, x):
        x = np.asarray(x, dtype=float)
        J = np.zeros(x.shape[:-1] + (2, 4))
        J[..., 0, 2] = 1.0
        J[..., 1, 3] = 1.0
        return J

    def predict(self, x, tau):
        """Constant velocity: p̂(τ) = p + ṗτ."""
        b = np.asarray(x, dtype=float)[self.block]
        tau = np.asarray(tau, dtype=float)
        K = len(tau)
        return b[:2] + tau[:, None] * b[2:4], np.tile(b[2:4], (K, 1)), np.zeros((K, 2))

    def predict_jacobians(self, x, tau):
        tau = np.asarray(tau, dtype=float)
        K = len(tau)
        dp = np.zeros((K, 2, 4))
        dv = np.zeros((K, 2, 4))
        for k in range(2):
            dp[:, k, k] = 1.0
            dp[:, k, 2 + k] = tau
            dv[:, k, 2 + k] = 1.0
        return dp, dv


class PairDistance(Constraint):
    """h0_ij = (x_i − x_j)² + (y_i − y_j)² − (2R)² = D_ij² − (2R)²  (thesis (2.10), (2.13)).

    ``distance`` is the safe separation 2R (for an agent and an obstacle, the sum of their radii).
    Relative degree 2 in the accelerations: ḣ0 = 2ξ·ν does not contain u, ḧ0 does.
    """

    relative_degree = 2

    def __init__(self, name: str, body_i: PlanarBody, body_j: PlanarBody, distance: float, state_dim: int) -> None:
        if not float(distance) > 0:
            raise ConfigError(f"safe distance 2R must be positive, got {distance}")
        if body_i.offset == body_j.offset:
            raise ConfigError(f"{name}: a pair needs two different bodies")
        for body in (body_i, body_j):
            if body.offset + body.size > state_dim:
                raise ConfigError(f"{name}: body {body.name} does not fit in a {state_dim}-dimensional state")
        self.name = name
        self.body_i, self.body_j = body_i, body_j
        self.distance = float(distance)
        self.state_dim = int(state_dim)
        self._pi = slice(body_i.offset, body_i.offset + 2)
        self._pj = slice(body_j.offset, body_j.offset + 2)

    def relative_position(self, x: np.ndarray) -> np.ndarray:
        """ξ_ij = p_i − p_j, shape (..., 2)."""
        return self.body_i.position(x) - self.body_j.position(x)

    def relative_velocity(self, x: np.ndarray) -> np.ndarray:
        """ν_ij = ṗ_i − ṗ_j, shape (..., 2)."""
        return self.body_i.velocity(x) - self.body_j.velocity(x)

    def value(self, t, x):
        x = np.asarray(x, dtype=float)
        if x.ndim == 1:  # one state: plain floats (numpy on 2-vectors costs more than the arithmetic)
            i, j = self.body_i.offset, self.body_j.offset
            dx, dy = float(x[i] - x[j]), float(x[i + 1] - x[j + 1])
            return np.float64(dx * dx + dy * dy - self.distance**2)
        xi = self.relative_position(x)
        return xi[..., 0] ** 2 + xi[..., 1] ** 2 - self.distance**2

    def grad(self, t, x):
        x = np.asarray(x, dtype=float)
        xi = self.relative_position(x)
        out = np.zeros(x.shape)
        out[..., self._pi] = 2.0 * xi
        out[..., self._pj] = -2.0 * xi
        return out

    def expression(self, x, code):
        """h0 = dx² + dy² − d² (2.13) as source, the same float operations as :meth:`value`."""
        i, j = self.body_i.offset, self.body_j.offset
        # each difference is read four times: one variable per step
        dx = shared(code, ("difference", x[i], x[j]), f"{x[i]} - {x[j]}")
        dy = shared(code, ("difference", x[i + 1], x[j + 1]), f"{x[i + 1]} - {x[j + 1]}")
        grad = ["0.0"] * len(x)
        grad[i], grad[i + 1] = f"2.0 * {dx}", f"2.0 * {dy}"
        grad[j], grad[j + 1] = f"-2.0 * {dx}", f"-2.0 * {dy}"
        return f"{dx} * {dx} + {dy} * {dy} - {code.constant(self.distance**2)}", grad, "0.0"

    def hessian(self, t, x):
        x = np.asarray(x, dtype=float)
        out = np.zeros(x.shape + x.shape[-1:])
        i, j = self.body_i.offset, self.body_j.offset
        for k in range(2):
            out[..., i + k, i + k] = 2.0
            out[..., j + k, j + k] = 2.0
            out[..., i + k, j + k] = -2.0
            out[..., j + k, i + k] = -2.0
        return out
