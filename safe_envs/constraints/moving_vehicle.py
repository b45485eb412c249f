"""The ego-vs-vehicle collision barrier of the highway merge: the rff-CBF (2.23) against a sensed vehicle.

The ego's state is z = [x y ψ β v] (5.24); vehicle j is not part of it. A :class:`TrafficView`
(updated by the env after every step) holds the sensed positions p_j, velocities ṗ_j and
accelerations p̈_j at time t_s; between updates vehicle j is predicted as

    p_j(t) = p_j + ṗ_j·s + ½p̈_j·s²,   ṗ_j(t) = ṗ_j + p̈_j·s,   s = t − t_s,

so the barrier is an explicit function of (t, z) with exact ∂/∂t. With ξ = p_e − p_j(t) and
ν = ṗ_e(z) − ṗ_j(t), ṗ_e(z) = (ẋ, ẏ) of (5.24), the barrier is the relaxed future-focused CBF

    h_ej(t, z) = h_τ̂(ξ, ν) + γ(h0),   γ(h0) = 0.1·h0 (§5.3.2; ``Relaxation(mode="constant")``),
    h0 = ‖ξ‖² − d²  (2.13),  h_τ̂ of (2.17)–(2.19),

computed by :func:`safe_envs.constraints.future_focused.relaxed_terms`; the chain rule gives

    ∂h/∂z = ∂h/∂ξ·∂p_e/∂z + ∂h/∂ν·∂ṗ_e/∂z,   ∂h/∂t = −∂h/∂ξ·ṗ_j(t) − ∂h/∂ν·p̈_j.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from safe_envs.constraints.base import Constraint
from safe_envs.constraints.future_focused import Horizon, Relaxation, relaxed_terms

X, Y, PSI, BETA, V = range(5)


class TrafficView(Protocol):
    """What the barriers read of the traffic: ``t`` and arrays ``positions``, ``velocities``, ``accelerations`` (N, 2)."""

    t: float
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray


def planar_velocity(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ṗ_e = (ẋ, ẏ) of (5.24) and ∂ṗ_e/∂z, shapes (..., 2) and (..., 2, 5)."""
    psi, beta, v = z[..., PSI], z[..., BETA], z[..., V]
    c, s, tb = np.cos(psi), np.sin(psi), np.tan(beta)
    sec2 = 1.0 / np.cos(beta) ** 2
    vel = np.stack([v * (c - s * tb), v * (s + c * tb)], axis=-1)
    J = np.zeros(z.shape[:-1] + (2, 5))
    J[..., 0, PSI] = -v * (s + c * tb)
    J[..., 0, BETA] = -v * s * sec2
    J[..., 0, V] = c - s * tb
    J[..., 1, PSI] = v * (c - s * tb)
    J[..., 1, BETA] = v * c * sec2
    J[..., 1, V] = s + c * tb
    return vel, J


class TrafficBarrierTerms:
    """The rff-CBF terms against every vehicle at once, for the last (t, z) asked (one batched
    :func:`relaxed_terms` call serves the value, gradient and ∂/∂t of all N barriers of a step)."""

    def __init__(self, traffic: TrafficView, distance: float, horizon: Horizon, relaxation: Relaxation) -> None:
        self.traffic = traffic
        self.distance = float(distance)
        self.horizon = horizon
        self.relaxation = relaxation
        self._key = None
        self._terms = None

    def vehicles_at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p_j(t), ṗ_j(t), p̈_j), arrays (N, 2), of the constant-acceleration prediction."""
        tr = self.traffic
        s = float(t) - tr.t
        a = tr.accelerations
        return tr.positions + tr.velocities * s + 0.5 * a * s * s, tr.velocities + a * s, a

    def terms(self, t, z):
        """(H, ∂H/∂ξ, ∂H/∂ν, h0, ∂ṗ_e/∂z, ṗ_j(t), p̈_j) with a vehicle axis before the last: H (..., N), ∂H/∂ξ (..., N, 2)."""
        z = np.asarray(z, dtype=float)
        key = (float(t), self.traffic.t, z.shape, z.tobytes(), self.traffic.positions.tobytes())
        if key != self._key:
            p, vj, a = self.vehicles_at(t)
            vel, J = planar_velocity(z)
            H, H_xi, H_nu, h0, _ = relaxed_terms(z[..., None, :2] - p, vel[..., None, :] - vj, self.distance, self.horizon, self.relaxation)
            self._terms, self._key = (H, H_xi, H_nu, h0, J, vj, a), key
        return self._terms


class VehicleCollisionBarrier(Constraint):
    """h_ej(t, z): the rff-CBF between the ego and traffic vehicle ``index`` (module docstring)."""

    time_varying = True

    def __init__(self, name: str, bank: TrafficBarrierTerms, index: int) -> None:
        self.name = name
        self.bank = bank
        self.index = int(index)

    def value(self, t, x):
        return self.bank.terms(t, x)[0][..., self.index]

    def separation(self, t, x):
        """h0 = ‖p_e − p_j‖² − d² (2.13): the physical collision constraint."""
        return self.bank.terms(t, x)[3][..., self.index]

    def grad(self, t, x):
        _, H_xi, H_nu, _, J, _, _ = self.bank.terms(t, x)
        j = self.index
        out = np.einsum("...k,...kn->...n", H_nu[..., j, :], J)
        out[..., :2] += H_xi[..., j, :]
        return out

    def time_derivative(self, t, x):
        _, H_xi, H_nu, _, _, vj, a = self.bank.terms(t, x)
        j = self.index
        return -(H_xi[..., j, :] @ vj[j]) - H_nu[..., j, :] @ a[j]
